//! Pose input: this test process plays an external tracker publishing `StampedPose`s on
//! `<prefix>/pose`, and a `rascened --sim` process with `[pose] source = "service"` stamps
//! each radio frame with the pose interpolated at the frame's hardware timestamp.
//!
//! Needs the `rascened` binary built (see `rascene_tests::processes`).

use std::time::Duration;

use iceoryx2::prelude::*;
use rascene_proto::pose::{open_or_create_service, StampedPose, POSE_SERVICE};
use rascene_proto::radio_frame::{service_name, FLAG_POSE_VALID};
use rascene_tests::processes::{wait_for_radio_frame_service, DaemonProcess, ScratchDir};
use rascene_tests::{unique_prefix, FrameSubscriber};

const STARTUP_TIMEOUT: Duration = Duration::from_secs(60);
const RECEIVE_TIMEOUT: Duration = Duration::from_secs(60);
const MS: u64 = 1_000_000;

/// Poses from 400 ms after the first received frame, every 37 ms (not a divisor of the 100 ms
/// frame period, so frames fall between poses), 41 of them: to 1880 ms.
const FIRST_POSE_MS: u64 = 400;
const POSE_STEP_MS: u64 = 37;
const POSES: u64 = 41;
/// `[pose] max_gap_s`, ms.
const MAX_GAP_MS: u64 = 200;
/// The tracker's path, tau s after the first frame: a 1 m circle at 0.5 rad/s, climbing
/// 0.1 m/s, yawing at 0.5 rad/s from 0.3 rad. A circle is not linear: a pose from the wrong
/// pair of samples (or extrapolated) misses by millimetres, far above the tolerance.
const OMEGA: f64 = 0.5;
const YAW0: f64 = 0.3;

fn position_at(tau: f64) -> [f64; 3] {
    [(OMEGA * tau).cos(), (OMEGA * tau).sin(), 0.1 * tau]
}

fn yaw_at(tau: f64) -> f64 {
    YAW0 + OMEGA * tau
}

/// A publisher of `<prefix>/pose`, created before the daemon (which then opens it).
fn pose_publisher(
    node: &Node<ipc::Service>,
    prefix: &str,
) -> iceoryx2::port::publisher::Publisher<ipc::Service, StampedPose, ()> {
    let name: ServiceName = service_name(prefix, POSE_SERVICE).as_str().try_into().expect("name");
    let service = open_or_create_service(node, &name).expect("the pose service");
    service.publisher_builder().create().expect("pose publisher")
}

#[test]
fn frames_carry_the_pose_interpolated_at_their_hardware_timestamp() {
    let scratch = ScratchDir::new("pose-service");
    let prefix = unique_prefix("pose-service");
    set_log_level_from_env_or(LogLevel::Error);
    let node = rascene_proto::ipc::consumer_node(SignalHandlingMode::Disabled).expect("node");
    let publisher = pose_publisher(&node, &prefix);

    let config = scratch.path().join("rascened.toml");
    std::fs::write(
        &config,
        format!(
            "[payload]\nenabled = false\n\n[pose]\nsource = \"service\"\nmax_gap_s = {}\nmax_wait_ms = 20\n\n[outputs.window]\nenabled = false\n",
            MAX_GAP_MS as f64 / 1e3
        ),
    )
    .unwrap();
    let scene = scratch.path().join("point.toml");
    std::fs::write(&scene, "[[point]]\nposition_m = [0.0, 3.0, 0.0]\nrcs_dbsm = 0.0\n").unwrap();
    let scene = scene.to_str().unwrap();
    let mut daemon =
        DaemonProcess::start(scratch.path(), "rascened.log", &config, &prefix, &["--sim", "--scene", scene]);
    wait_for_radio_frame_service(&prefix, STARTUP_TIMEOUT, &mut daemon);
    let frames = FrameSubscriber::open(&prefix);
    let t0 = frames.receive(1, RECEIVE_TIMEOUT)[0].header.stamp.hw_timestamp_ns;

    // The tracker's poses, on the board clock; every other quaternion negated (the same
    // rotation: the interpolation must take the shorter arc).
    let samples: Vec<(u64, [f64; 3])> = (0..POSES)
        .map(|j| {
            let tau_ns = (FIRST_POSE_MS + j * POSE_STEP_MS) * MS;
            (t0 + tau_ns, position_at(tau_ns as f64 * 1e-9))
        })
        .collect();
    for (j, &(t_ns, position_m)) in samples.iter().enumerate() {
        let half = yaw_at((t_ns - t0) as f64 * 1e-9) / 2.0;
        let sign = if j % 2 == 1 { -1.0 } else { 1.0 };
        let pose = StampedPose {
            sequence: j as u64,
            timestamp_ns: t_ns,
            position_m,
            orientation_xyzw: [0.0, 0.0, sign * half.sin(), sign * half.cos()],
            ..StampedPose::default()
        };
        publisher.send_copy(pose).expect("send a pose");
        if j == 20 {
            // Refused and counted: a non-unit quaternion, then a pose older than the newest.
            publisher.send_copy(StampedPose { orientation_xyzw: [0.0, 0.0, 0.0, 2.0], ..pose }).unwrap();
            publisher.send_copy(StampedPose { timestamp_ns: t_ns - MS, ..pose }).unwrap();
        }
    }
    let last_pose_ns = samples.last().unwrap().0;

    // Frames until 2.5 s: before, inside and after the poses' span.
    let mut received = Vec::new();
    while received.last().is_none_or(|&(tau, _, _)| tau < 2500 * MS) {
        let f = frames.receive(1, RECEIVE_TIMEOUT).remove(0).header;
        received.push((f.stamp.hw_timestamp_ns - t0, f.stamp.flags, (f.stamp.position_m, f.stamp.orientation_xyzw)));
    }
    daemon.signal("TERM");
    let exit = daemon.wait_exit(Duration::from_secs(20));
    assert!(exit.success(), "rascened exits with 0 on SIGTERM, got {exit}; its log:\n{}", daemon.log());

    let (mut valid, mut worst_position_m, mut worst_angle_rad) = (0, 0.0f64, 0.0f64);
    for &(tau_ns, flags, (position, q)) in &received {
        let t_ns = t0 + tau_ns;
        let inside = t_ns >= samples[0].0 && t_ns <= last_pose_ns;
        let pose_valid = flags & FLAG_POSE_VALID != 0;
        assert_eq!(pose_valid, inside, "frame at {} ms: pose valid {pose_valid}", tau_ns / MS);
        if !inside {
            continue;
        }
        valid += 1;
        // Position: linear between the two poses around the frame time.
        let after = samples.partition_point(|&(t, _)| t < t_ns);
        let expected = if samples[after].0 == t_ns {
            samples[after].1
        } else {
            let ((ta, pa), (tb, pb)) = (samples[after - 1], samples[after]);
            let s = (t_ns - ta) as f64 / (tb - ta) as f64;
            [0, 1, 2].map(|k| pa[k] + s * (pb[k] - pa[k]))
        };
        let error = (0..3).map(|k| (position[k] - expected[k]).powi(2)).sum::<f64>().sqrt();
        worst_position_m = worst_position_m.max(error);
        // Within the chord's sag of the true circle: 1 m * (0.0185 rad)^2 / 8 = 43 um.
        let tau = tau_ns as f64 * 1e-9;
        let truth = position_at(tau);
        let off_path = (0..3).map(|k| (position[k] - truth[k]).powi(2)).sum::<f64>().sqrt();
        assert!(off_path < 5e-5, "frame at {} ms: {off_path} m from the path", tau_ns / MS);
        // Orientation: slerp of two yaws is the yaw at the interpolated angle (constant rate).
        // The angle of expected^-1 * q, by atan2 (exact near 0, unlike acos of a dot product).
        let (sp, cp) = (yaw_at(tau) / 2.0).sin_cos();
        let [x, y, z, w] = q;
        let r = [cp * x + sp * y, cp * y - sp * x, cp * z - sp * w, cp * w + sp * z];
        let angle = 2.0 * (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt().atan2(r[3].abs());
        assert!((q.iter().map(|c| c * c).sum::<f64>().sqrt() - 1.0).abs() < 1e-12, "unit quaternion {q:?}");
        worst_angle_rad = worst_angle_rad.max(angle);
    }
    // Frames at 400, 500, ..., 1800 ms lie in the span 400 to 1880 ms.
    assert_eq!(
        valid,
        15,
        "frames with a pose; received at {:?} ms",
        received.iter().map(|r| r.0 / MS).collect::<Vec<_>>()
    );
    eprintln!(
        "15 frames with a pose: worst position error {worst_position_m:e} m, worst angle {worst_angle_rad:e} rad"
    );
    assert!(worst_position_m < 1e-9, "position off the interpolation by {worst_position_m:e} m");
    assert!(worst_angle_rad < 1e-9, "orientation off the interpolated yaw by {worst_angle_rad:e} rad");

    // The refused poses were counted, on the status line.
    let log = std::fs::read_to_string(scratch.path().join("rascened.log")).unwrap();
    let status = log.lines().rfind(|l| l.contains(" | poses ")).expect("a status line with pose counters");
    assert!(status.contains(&format!("poses {POSES} (2 rejected)")), "{status}");
}
