//! Where each frame's sensor pose comes from (`[pose]` in the configuration).
//!
//! A pose source answers, per frame, the sensor's pose in the world frame at the frame's start
//! (its hardware timestamp), or nothing (then the header's pose-valid bit stays clear):
//! - `board::sim::SimGroundTruth`: under `--sim`, the simulator's exact pose of every frame;
//! - [`ServicePoseSource`]: poses stamped on the board clock by an external tracker (SLAM,
//!   motion capture), received on `<prefix>/pose` ([`rascene_proto::pose`]) and interpolated
//!   at the frame's timestamp by a [`PoseHistory`].
//!
//! Interpolation never extrapolates: a frame outside the received span, or between two poses
//! further apart than `max_gap_s`, has no pose.
//!
//! When the lookup happens: the processing thread asks for a frame's pose after its DSP, just
//! before the frame is published, so a tracker's poses have had the burst, the acquisition and
//! the processing time (about 8 ms on the device, more under `--sim`) to arrive. If the frame
//! is newer than the newest pose but within `max_gap_s` of it (a live stream that has not caught
//! up yet), the thread polls for up to `max_wait_ms` more; that wait is added to the frame's
//! publish latency. A stream that stopped (newest pose more than `max_gap_s` old) costs no wait.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use rascene_driver::FrameInfo;
use rascene_proto::error::check_range;
use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::pose::{
    open_or_create_service, qos, StampedPose, FLAG_RESET, MAGIC, POSE_SERVICE, UNIT_NORM_TOLERANCE, VERSION,
};
use rascene_proto::radio_frame::service_name;
use rascene_proto::ConfigError;
use serde::{Deserialize, Serialize};
use tracing::warn;

use rascene_proto::ipc::{service_node, setup_error, PublishError};

/// A sensor pose in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub position_m: [f64; 3],
    /// Unit quaternion x, y, z, w.
    pub orientation_xyzw: [f64; 4],
}

impl Pose {
    pub fn from_parts(position: &Vector3<f64>, orientation: &UnitQuaternion<f64>) -> Pose {
        let q = orientation.quaternion();
        Pose { position_m: [position.x, position.y, position.z], orientation_xyzw: [q.i, q.j, q.k, q.w] }
    }
}

/// Lives on the processing thread; a source handed over by the board setup is also `Send`.
pub trait PoseSource {
    fn pose(&mut self, frame: &FrameInfo) -> Option<Pose>;

    /// What the source received and refused so far, when it receives anything.
    fn counters(&self) -> Option<PoseCounters> {
        None
    }
}

/// `[pose] source`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PoseSourceKind {
    /// `sim_ground_truth` under `--sim`, else `none`.
    #[default]
    Auto,
    /// No pose: the pose-valid bit stays clear.
    None,
    /// Poses received on `<prefix>/pose`, interpolated at each frame's timestamp.
    Service,
    /// The simulator's exact pose (only with `--sim`).
    SimGroundTruth,
}

/// `[pose]` in the config file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PoseConfig {
    pub source: PoseSourceKind,
    /// Two received poses further apart than this bracket no frame, s.
    pub max_gap_s: f64,
    /// Received poses kept (the newest), for frames that wait in the Rx buffers.
    pub history: usize,
    /// How long a frame newer than the newest pose may wait for the pose that brackets it, ms.
    pub max_wait_ms: u64,
}

impl Default for PoseConfig {
    fn default() -> Self {
        PoseConfig { source: PoseSourceKind::Auto, max_gap_s: 0.2, history: 256, max_wait_ms: 20 }
    }
}

impl PoseConfig {
    pub fn validate(&self, numerology: &OfdmNumerology) -> Result<(), ConfigError> {
        check_range("pose.max_gap_s", self.max_gap_s, 0.001, 10.0, "s")?;
        check_range("pose.history", self.history, 2, 65_536, "poses")?;
        // A longer wait would hold the processing thread past the next frame.
        let half_period_ms = (500.0 / numerology.frame_rate_hz).floor() as u64;
        check_range("pose.max_wait_ms", self.max_wait_ms, 0, half_period_ms, "ms (half the frame period)")
    }

    fn max_gap_ns(&self) -> u64 {
        (self.max_gap_s * 1e9).round() as u64
    }
}

/// What a [`PoseHistory`] accepted and refused.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PoseCounters {
    pub accepted: u64,
    /// Wrong magic or version.
    pub rejected_header: u64,
    /// A NaN or infinite timestamp-free field (position, orientation).
    pub rejected_non_finite: u64,
    /// A quaternion whose norm is not within [`UNIT_NORM_TOLERANCE`] of 1.
    pub rejected_not_unit: u64,
    /// A timestamp not later than the newest kept pose's.
    pub rejected_out_of_order: u64,
    /// Poses with [`FLAG_RESET`] (each cleared the history).
    pub resets: u64,
}

impl PoseCounters {
    pub fn rejected(&self) -> u64 {
        self.rejected_header + self.rejected_non_finite + self.rejected_not_unit + self.rejected_out_of_order
    }
}

/// Why a pose was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    Header,
    NonFinite,
    NotUnit,
    OutOfOrder,
}

/// Why a frame has no pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NoPose {
    /// No pose received yet (or since a reset).
    Empty,
    /// The frame is older than the oldest kept pose.
    BeforeSpan,
    /// The frame is newer than the newest pose by more than `max_gap_s`: no later pose can
    /// bracket it (poses arrive in time order).
    Stale,
    /// The two poses around the frame are more than `max_gap_s` apart.
    Gap,
}

/// The answer of [`PoseHistory::lookup`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Lookup {
    Pose(Pose),
    /// The frame is newer than the newest pose, within `max_gap_s`: a pose that brackets it may
    /// still arrive.
    Pending,
    None(NoPose),
}

#[derive(Debug, Clone, Copy)]
struct Stamped {
    t_ns: u64,
    position: Vector3<f64>,
    orientation: UnitQuaternion<f64>,
}

/// A bounded, time-ordered history of received poses, interpolated at frame timestamps.
/// Allocated once: pushing and looking up allocate nothing.
pub struct PoseHistory {
    poses: VecDeque<Stamped>,
    capacity: usize,
    max_gap_ns: u64,
    counters: PoseCounters,
}

impl PoseHistory {
    pub fn new(capacity: usize, max_gap_ns: u64) -> Self {
        assert!(capacity >= 2, "a pose history needs two poses to interpolate");
        PoseHistory {
            poses: VecDeque::with_capacity(capacity),
            capacity,
            max_gap_ns,
            counters: PoseCounters::default(),
        }
    }

    pub fn counters(&self) -> PoseCounters {
        self.counters
    }

    pub fn len(&self) -> usize {
        self.poses.len()
    }

    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Adds a received pose (the oldest goes when full), or refuses it and counts why.
    pub fn push(&mut self, pose: &StampedPose) -> Result<(), Rejection> {
        let result = self.check(pose);
        let c = &mut self.counters;
        match result {
            Err(Rejection::Header) => c.rejected_header += 1,
            Err(Rejection::NonFinite) => c.rejected_non_finite += 1,
            Err(Rejection::NotUnit) => c.rejected_not_unit += 1,
            Err(Rejection::OutOfOrder) => c.rejected_out_of_order += 1,
            Ok(orientation) => {
                c.accepted += 1;
                if pose.flags & FLAG_RESET != 0 {
                    c.resets += 1;
                    self.poses.clear();
                }
                if self.poses.len() == self.capacity {
                    self.poses.pop_front();
                }
                let position = Vector3::from(pose.position_m);
                self.poses.push_back(Stamped { t_ns: pose.timestamp_ns, position, orientation });
            }
        }
        result.map(|_| ())
    }

    fn check(&self, pose: &StampedPose) -> Result<UnitQuaternion<f64>, Rejection> {
        if pose.magic != MAGIC || pose.version != VERSION {
            return Err(Rejection::Header);
        }
        if !pose.position_m.iter().chain(&pose.orientation_xyzw).all(|v| v.is_finite()) {
            return Err(Rejection::NonFinite);
        }
        let [x, y, z, w] = pose.orientation_xyzw;
        let q = Quaternion::new(w, x, y, z);
        // The components are finite here: a plain comparison lets no NaN through.
        if (q.norm() - 1.0).abs() > UNIT_NORM_TOLERANCE {
            return Err(Rejection::NotUnit);
        }
        let continues = pose.flags & FLAG_RESET == 0;
        if continues && self.poses.back().is_some_and(|newest| pose.timestamp_ns <= newest.t_ns) {
            return Err(Rejection::OutOfOrder);
        }
        Ok(UnitQuaternion::from_quaternion(q))
    }

    /// The pose at board time `t_ns`: position linear, orientation slerp along the shorter arc,
    /// between the two poses around it.
    pub fn lookup(&self, t_ns: u64) -> Lookup {
        let (Some(oldest), Some(newest)) = (self.poses.front(), self.poses.back()) else {
            return Lookup::None(NoPose::Empty);
        };
        if t_ns < oldest.t_ns {
            return Lookup::None(NoPose::BeforeSpan);
        }
        if t_ns > newest.t_ns {
            return if t_ns - newest.t_ns <= self.max_gap_ns { Lookup::Pending } else { Lookup::None(NoPose::Stale) };
        }
        // The first pose at or after t: one exists (t <= newest).
        let after = self.poses.partition_point(|p| p.t_ns < t_ns);
        let b = &self.poses[after];
        if b.t_ns == t_ns {
            return Lookup::Pose(Pose::from_parts(&b.position, &b.orientation));
        }
        let a = &self.poses[after - 1];
        let span = b.t_ns - a.t_ns;
        if span > self.max_gap_ns {
            return Lookup::None(NoPose::Gap);
        }
        let s = (t_ns - a.t_ns) as f64 / span as f64;
        let position = a.position.lerp(&b.position, s);
        // try_slerp takes the shorter arc (q and -q are one rotation); it declines only for
        // (nearly) equal rotations, whose interpolation is either end. Its result is unit only
        // to rounding (~1e-13): renormalised, as the header promises a unit quaternion.
        let mut orientation = a.orientation.try_slerp(&b.orientation, s, 1e-12).unwrap_or(a.orientation);
        orientation.renormalize();
        Lookup::Pose(Pose::from_parts(&position, &orientation))
    }
}

/// How often a frame waiting for its pose looks at the subscriber.
const WAIT_POLL: Duration = Duration::from_micros(500);

/// Poses from `<prefix>/pose`, interpolated at each frame's hardware timestamp.
pub struct ServicePoseSource {
    history: PoseHistory,
    max_wait: Duration,
    subscriber: Subscriber<ipc::Service, StampedPose, ()>,
    service: String,
    warned: [bool; 4],
    // Dropped last: the subscriber needs its node.
    _node: Node<ipc::Service>,
}

impl ServicePoseSource {
    /// Opens `<prefix>/pose`, or creates it when no producer has yet (with the QoS of
    /// [`rascene_proto::pose::qos`] either way), and subscribes.
    pub fn open(prefix: &str, config: &PoseConfig) -> Result<Self, PublishError> {
        let service = service_name(prefix, POSE_SERVICE);
        let (node, name) = service_node(&service)?;
        let service_name = service.as_str();
        let setup = |what| move |e: &dyn std::fmt::Debug| setup_error(service_name, what, e);
        let poses = open_or_create_service(&node, &name).map_err(|e| {
            setup("cannot open or create the pose service (does its producer use the QoS of MESSAGES.md?)")(&e)
        })?;
        let subscriber = poses
            .subscriber_builder()
            .buffer_size(qos::SUBSCRIBER_MAX_BUFFER_SIZE)
            .create()
            .map_err(|e| setup("cannot create the pose subscriber")(&e))?;
        Ok(ServicePoseSource {
            history: PoseHistory::new(config.history, config.max_gap_ns()),
            max_wait: Duration::from_millis(config.max_wait_ms),
            subscriber,
            service,
            warned: [false; 4],
            _node: node,
        })
    }

    pub fn service(&self) -> &str {
        &self.service
    }

    /// Moves every pose waiting in the subscriber into the history.
    fn drain(&mut self) {
        loop {
            let pose = match self.subscriber.receive() {
                Ok(Some(sample)) => *sample.payload(),
                Ok(None) => return,
                Err(e) => {
                    warn!(service = self.service.as_str(), "cannot receive poses: {e:?}");
                    return;
                }
            };
            if let Err(why) = self.history.push(&pose) {
                // The first refusal of each kind is logged; the counters (status line) carry the rest.
                let kind = why as usize;
                if !self.warned[kind] {
                    self.warned[kind] = true;
                    warn!(
                        service = self.service.as_str(),
                        "pose refused ({why:?}; further refusals are only counted): {pose:?}"
                    );
                }
            }
        }
    }

    /// The frame's pose: looks up, and while a bracketing pose may still arrive, waits for it
    /// up to `max_wait_ms`.
    pub fn pose_at(&mut self, t_ns: u64) -> Option<Pose> {
        let deadline = Instant::now() + self.max_wait;
        loop {
            self.drain();
            match self.history.lookup(t_ns) {
                Lookup::Pose(pose) => return Some(pose),
                Lookup::Pending if Instant::now() < deadline => std::thread::sleep(WAIT_POLL),
                Lookup::Pending | Lookup::None(_) => return None,
            }
        }
    }
}

impl PoseSource for ServicePoseSource {
    fn pose(&mut self, frame: &FrameInfo) -> Option<Pose> {
        self.pose_at(frame.hw_timestamp_ns)
    }

    fn counters(&self) -> Option<PoseCounters> {
        Some(self.history.counters())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    const MS: u64 = 1_000_000;

    fn stamped(t_ns: u64, position_m: [f64; 3], q: UnitQuaternion<f64>) -> StampedPose {
        let c = q.quaternion();
        StampedPose { timestamp_ns: t_ns, position_m, orientation_xyzw: [c.i, c.j, c.k, c.w], ..Default::default() }
    }

    fn yaw(angle_rad: f64) -> UnitQuaternion<f64> {
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), angle_rad)
    }

    fn history() -> PoseHistory {
        PoseHistory::new(8, 200 * MS)
    }

    fn pose_of(lookup: Lookup) -> Pose {
        match lookup {
            Lookup::Pose(p) => p,
            other => panic!("expected a pose, got {other:?}"),
        }
    }

    fn orientation(p: &Pose) -> UnitQuaternion<f64> {
        let [x, y, z, w] = p.orientation_xyzw;
        UnitQuaternion::new_unchecked(Quaternion::new(w, x, y, z))
    }

    #[test]
    fn the_midpoint_is_halfway_in_position_and_angle() {
        let mut h = history();
        // 0 -> 90 deg about z, 1 m along x and 2 m along y, over 100 ms.
        h.push(&stamped(1000 * MS, [0.0, 0.0, 1.0], yaw(0.0))).unwrap();
        h.push(&stamped(1100 * MS, [1.0, 2.0, 1.0], yaw(PI / 2.0))).unwrap();
        let p = pose_of(h.lookup(1050 * MS));
        assert_eq!(p.position_m, [0.5, 1.0, 1.0]);
        let q = orientation(&p);
        assert!((q.angle() - PI / 4.0).abs() < 1e-12, "angle {} rad", q.angle());
        assert!((q.axis().unwrap().z - 1.0).abs() < 1e-12);
        // Quarter way: 22.5 deg, exactly where a constant yaw rate puts it.
        let p = pose_of(h.lookup(1025 * MS));
        assert!((p.position_m[0] - 0.25).abs() < 1e-15 && (p.position_m[1] - 0.5).abs() < 1e-15);
        assert!((orientation(&p).angle() - PI / 8.0).abs() < 1e-12);
        // At a received pose: that pose.
        let p = pose_of(h.lookup(1100 * MS));
        assert_eq!(p.position_m, [1.0, 2.0, 1.0]);
        assert!(orientation(&p).angle_to(&yaw(PI / 2.0)) < 1e-12);
    }

    #[test]
    fn slerp_takes_the_shorter_arc() {
        let mut h = history();
        // 170 deg then -170 deg yaw: 20 deg apart through 180, not 340 deg through 0. The second
        // is also sent with its quaternion negated (the same rotation).
        h.push(&stamped(0, [0.0; 3], yaw(170f64.to_radians()))).unwrap();
        let far = yaw(-170f64.to_radians());
        let mut negated = stamped(100 * MS, [0.0; 3], far);
        negated.orientation_xyzw = negated.orientation_xyzw.map(|c| -c);
        h.push(&negated).unwrap();
        let q = orientation(&pose_of(h.lookup(50 * MS)));
        assert!(q.angle_to(&yaw(PI)) < 1e-12, "midpoint {} deg off 180 deg yaw", q.angle_to(&yaw(PI)).to_degrees());
        let q = orientation(&pose_of(h.lookup(75 * MS)));
        assert!(q.angle_to(&yaw(-175f64.to_radians())) < 1e-12);
        let n = q.quaternion().norm();
        assert!((n - 1.0).abs() < 1e-14, "normalised: {n}");
    }

    #[test]
    fn a_nearly_unit_quaternion_is_normalised() {
        let mut h = history();
        let mut p = stamped(0, [0.0; 3], yaw(0.3));
        p.orientation_xyzw = p.orientation_xyzw.map(|c| c * 1.0005);
        h.push(&p).unwrap();
        let q = pose_of(h.lookup(0)).orientation_xyzw;
        assert!((q.iter().map(|c| c * c).sum::<f64>().sqrt() - 1.0).abs() < 1e-15);
    }

    #[test]
    fn no_pose_across_a_gap_or_outside_the_span() {
        let mut h = history();
        assert_eq!(h.lookup(0), Lookup::None(NoPose::Empty));
        h.push(&stamped(1000 * MS, [0.0; 3], yaw(0.0))).unwrap();
        h.push(&stamped(1200 * MS, [1.0, 0.0, 0.0], yaw(0.0))).unwrap(); // 200 ms: the gap allowed
        h.push(&stamped(1401 * MS, [2.0, 0.0, 0.0], yaw(0.0))).unwrap(); // 201 ms: too far apart
        assert_eq!(pose_of(h.lookup(1100 * MS)).position_m, [0.5, 0.0, 0.0]);
        assert_eq!(h.lookup(1300 * MS), Lookup::None(NoPose::Gap));
        assert_eq!(h.lookup(999 * MS), Lookup::None(NoPose::BeforeSpan));
        // After the newest: no extrapolation; within max_gap a later pose may still come.
        assert_eq!(h.lookup(1401 * MS + 1), Lookup::Pending);
        assert_eq!(h.lookup(1601 * MS), Lookup::Pending);
        assert_eq!(h.lookup(1601 * MS + 1), Lookup::None(NoPose::Stale));
    }

    #[test]
    fn refused_poses_are_counted_and_change_nothing() {
        let mut h = history();
        h.push(&stamped(100 * MS, [0.0; 3], yaw(0.0))).unwrap();
        h.push(&stamped(200 * MS, [1.0, 0.0, 0.0], yaw(0.0))).unwrap();
        let good = stamped(300 * MS, [2.0, 0.0, 0.0], yaw(0.0));
        assert_eq!(h.push(&stamped(150 * MS, [9.0; 3], yaw(0.0))), Err(Rejection::OutOfOrder));
        assert_eq!(h.push(&stamped(200 * MS, [9.0; 3], yaw(0.0))), Err(Rejection::OutOfOrder));
        assert_eq!(h.push(&StampedPose { position_m: [f64::NAN, 0.0, 0.0], ..good }), Err(Rejection::NonFinite));
        let inf = StampedPose { orientation_xyzw: [0.0, 0.0, f64::INFINITY, 1.0], ..good };
        assert_eq!(h.push(&inf), Err(Rejection::NonFinite));
        let long = StampedPose { orientation_xyzw: [0.0, 0.0, 0.0, 1.01], ..good };
        assert_eq!(h.push(&long), Err(Rejection::NotUnit));
        assert_eq!(h.push(&StampedPose { orientation_xyzw: [0.0; 4], ..good }), Err(Rejection::NotUnit));
        assert_eq!(h.push(&StampedPose { magic: 0, ..good }), Err(Rejection::Header));
        assert_eq!(h.push(&StampedPose { version: 2, ..good }), Err(Rejection::Header));
        assert_eq!(
            h.counters(),
            PoseCounters {
                accepted: 2,
                rejected_header: 2,
                rejected_non_finite: 2,
                rejected_not_unit: 2,
                rejected_out_of_order: 2,
                resets: 0
            }
        );
        assert_eq!(h.counters().rejected(), 8);
        assert_eq!(h.len(), 2);
        assert_eq!(pose_of(h.lookup(150 * MS)).position_m, [0.5, 0.0, 0.0]);
        h.push(&good).unwrap();
        assert_eq!(pose_of(h.lookup(250 * MS)).position_m, [1.5, 0.0, 0.0]);
    }

    #[test]
    fn a_reset_forgets_the_earlier_poses() {
        let mut h = history();
        h.push(&stamped(100 * MS, [0.0; 3], yaw(0.0))).unwrap();
        h.push(&stamped(200 * MS, [1.0, 0.0, 0.0], yaw(0.0))).unwrap();
        // A restarted producer: earlier than the newest, accepted because it says so.
        let restart = StampedPose { flags: FLAG_RESET, ..stamped(50 * MS, [5.0, 0.0, 0.0], yaw(0.0)) };
        h.push(&restart).unwrap();
        assert_eq!(h.len(), 1);
        assert_eq!(h.lookup(150 * MS), Lookup::Pending);
        assert_eq!(h.lookup(40 * MS), Lookup::None(NoPose::BeforeSpan));
        assert_eq!(h.counters().resets, 1);
    }

    #[test]
    fn the_history_keeps_the_newest_poses() {
        let mut h = PoseHistory::new(4, 200 * MS);
        for i in 0..10u64 {
            h.push(&stamped(i * 10 * MS, [i as f64, 0.0, 0.0], yaw(0.0))).unwrap();
        }
        assert_eq!(h.len(), 4);
        assert_eq!(h.lookup(55 * MS), Lookup::None(NoPose::BeforeSpan));
        assert_eq!(pose_of(h.lookup(65 * MS)).position_m, [6.5, 0.0, 0.0]);
    }

    #[test]
    fn config_errors_name_the_key_and_range() {
        let n = OfdmNumerology::default();
        assert!(PoseConfig::default().validate(&n).is_ok());
        let e = PoseConfig { max_gap_s: 0.0, ..Default::default() }.validate(&n).unwrap_err().to_string();
        assert!(e.contains("pose.max_gap_s") && e.contains("0.001 to 10 s"), "{e}");
        let e = PoseConfig { max_gap_s: f64::NAN, ..Default::default() }.validate(&n).unwrap_err().to_string();
        assert!(e.contains("pose.max_gap_s"), "{e}");
        let e = PoseConfig { history: 1, ..Default::default() }.validate(&n).unwrap_err().to_string();
        assert!(e.contains("pose.history") && e.contains("2 to 65536"), "{e}");
        let e = PoseConfig { max_wait_ms: 51, ..Default::default() }.validate(&n).unwrap_err().to_string();
        assert!(e.contains("pose.max_wait_ms") && e.contains("0 to 50 ms"), "{e}");
    }

    /// The service source end to end in one process: the daemon's side creates the service,
    /// a producer opens it afterwards, and a frame time between two poses gets their midpoint.
    #[test]
    fn the_service_source_interpolates_what_a_producer_sends() {
        let prefix = format!("rascene-test-{}-pose-source", std::process::id());
        let config = PoseConfig { max_wait_ms: 0, ..Default::default() };
        let mut source = ServicePoseSource::open(&prefix, &config).unwrap();
        assert_eq!(source.pose_at(0), None);

        let node = NodeBuilder::new().create::<ipc::Service>().unwrap();
        let name: ServiceName = service_name(&prefix, POSE_SERVICE).as_str().try_into().unwrap();
        let service = open_or_create_service(&node, &name).unwrap();
        let publisher = service.publisher_builder().create().unwrap();
        for pose in [
            stamped(1000 * MS, [0.0, 0.0, 0.0], yaw(0.0)),
            stamped(1040 * MS, [0.4, 0.0, 0.0], yaw(0.4)),
            stamped(1020 * MS, [9.0, 0.0, 0.0], yaw(0.0)), // out of order
        ] {
            publisher.send_copy(pose).unwrap();
        }
        let p = source.pose_at(1010 * MS).expect("bracketed");
        assert!((p.position_m[0] - 0.1).abs() < 1e-12, "{p:?}");
        assert!((orientation(&p).angle() - 0.1).abs() < 1e-12);
        assert_eq!(source.counters().unwrap().accepted, 2);
        assert_eq!(source.counters().unwrap().rejected_out_of_order, 1);
        // Newer than the newest pose: no extrapolation, and with max_wait_ms = 0 no waiting.
        assert_eq!(source.pose_at(1041 * MS), None);
    }
}
