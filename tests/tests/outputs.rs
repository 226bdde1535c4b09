//! End-to-end outputs derived from the radio frame, on the simulated board: the voxel grid
//! (`<prefix>/voxel_grid`) and the point cloud (`<prefix>/points`), received by a subscriber
//! as any other process would.

use std::fmt::Debug;
use std::mem::{align_of, size_of, MaybeUninit};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use nalgebra::Vector3;
use rascene_dsp::link_budget::predicted_peak_snr_db;
use rascene_dsp::voxel_grid::VoxelResampler;
use rascene_hwsim::{RfParams, Scene};
use rascene_proto::geometry::{spherical, ELEMENTS_PER_ARRAY};
use rascene_proto::ipc::{consumer_node, subscribe, SampleSubscriber};
use rascene_proto::points::{
    Point, PointsHeader, MAGIC as POINTS_MAGIC, POINTS_SERVICE, POINT_FLAG_AZIMUTH_EDGE, POINT_FLAG_RANGE_EDGE,
    VERSION as POINTS_VERSION,
};
use rascene_proto::radio_frame::{RadioFrameHeader, FLAG_POSE_VALID, FLAG_SIMULATED, RADIO_FRAME_SERVICE};
use rascene_proto::voxel_grid::{VoxelGridHeader, MAGIC, VERSION, VOXEL_GRID_SERVICE};
use rascene_tests::processes::ScratchDir;
use rascene_tests::{at, point_scene, radio_link, start_sim_daemon, test_config};
use rascened::board::sim::open_sim_board;
use rascened::calibration::{self, CalibrationStep};
use rascened::config::DaemonConfig;
use rascened::daemon::RunLimits;

const RECEIVE_TIMEOUT: Duration = Duration::from_secs(60);

/// A subscriber of one of the daemon's services, opened as an external process would.
struct OutputSubscriber<T: Debug + ZeroCopySend + Clone + 'static, H: Debug + ZeroCopySend + Copy + 'static> {
    subscriber: SampleSubscriber<T, H>,
    _node: Node<ipc::Service>,
}

impl<T: Debug + ZeroCopySend + Clone + 'static, H: Debug + ZeroCopySend + Copy + 'static> OutputSubscriber<T, H> {
    /// `None` when the daemon has not created the service.
    fn open(prefix: &str, suffix: &str) -> Option<Self> {
        let node = consumer_node(SignalHandlingMode::Disabled).expect("node");
        let subscriber = subscribe(&node, prefix, suffix).expect("subscribe")?;
        Some(OutputSubscriber { subscriber, _node: node })
    }

    fn try_receive(&self) -> Option<(H, Vec<T>)> {
        let sample = self.subscriber.receive().expect("receive")?;
        Some((*sample.user_header(), sample.payload().to_vec()))
    }
}

type RadioFrame = (RadioFrameHeader, Vec<f32>);
type VoxelGrid = (VoxelGridHeader, Vec<f32>);

/// Radio frames and voxel grids of the same frames (same `sequence`), at least `count` pairs.
fn matching_frames(prefix: &str, count: usize) -> Vec<(RadioFrame, VoxelGrid)> {
    let frames = OutputSubscriber::<f32, RadioFrameHeader>::open(prefix, RADIO_FRAME_SERVICE).unwrap();
    let grids = OutputSubscriber::<f32, VoxelGridHeader>::open(prefix, VOXEL_GRID_SERVICE).unwrap();
    let (mut received_frames, mut received_grids) = (Vec::new(), Vec::new());
    let mut pairs = Vec::new();
    let deadline = Instant::now() + RECEIVE_TIMEOUT;
    while pairs.len() < count {
        assert!(Instant::now() < deadline, "{} matching frames within {RECEIVE_TIMEOUT:?}", pairs.len());
        let (frame, grid) = (frames.try_receive(), grids.try_receive());
        if frame.is_none() && grid.is_none() {
            std::thread::sleep(Duration::from_millis(2));
        }
        received_frames.extend(frame);
        received_grids.extend(grid);
        while let Some(g) = received_grids.iter().position(|(gh, _): &VoxelGrid| {
            received_frames.iter().any(|(fh, _): &RadioFrame| fh.stamp.sequence == gh.stamp.sequence)
        }) {
            let grid = received_grids.remove(g);
            let f = received_frames.iter().position(|(fh, _)| fh.stamp.sequence == grid.0.stamp.sequence).unwrap();
            pairs.push((received_frames.remove(f), grid));
        }
    }
    pairs
}

#[test]
fn voxel_grid_header_layout_is_pinned() {
    assert_eq!((size_of::<VoxelGridHeader>(), align_of::<VoxelGridHeader>()), (128, 8));
    assert_eq!(std::mem::offset_of!(VoxelGridHeader, dims), 96);
    assert_eq!(std::mem::offset_of!(VoxelGridHeader, origin_m), 112);
    assert_eq!(std::mem::offset_of!(VoxelGridHeader, voxel_m), 124);
}

#[test]
fn a_10_dbsm_point_lights_the_voxel_that_contains_it() {
    let config = test_config("voxel");
    let target = [1.0, 3.0, 0.5];
    let sim = start_sim_daemon(config.clone(), point_scene(&[(target, 10.0)]), RunLimits::default());
    let pairs = matching_frames(&config.publish.service_prefix, 3);
    let grid_config = &config.outputs.voxel_grid;
    let resampler = VoxelResampler::new(grid_config, &config.grid.resolve(&config.numerology).unwrap());
    for ((frame, cells), (h, voxels)) in &pairs {
        assert_eq!((h.magic, h.version), (MAGIC, VERSION));
        assert_eq!(h.dims, [64, 64, 32]);
        assert_eq!(h.number_of_elements as usize, voxels.len());
        assert_eq!(voxels.len(), 64 * 64 * 32);
        assert_eq!((h.origin_m, h.voxel_m), ([-3.84, 0.0, -1.92], 0.12));
        // The per-frame fields are the radio frame's.
        assert_eq!(
            (h.stamp.hw_timestamp_ns, h.stamp.sys_timestamp_ns, h.stamp.flags),
            (frame.stamp.hw_timestamp_ns, frame.stamp.sys_timestamp_ns, frame.stamp.flags)
        );
        assert_eq!(h.stamp.flags & (FLAG_SIMULATED | FLAG_POSE_VALID), FLAG_SIMULATED | FLAG_POSE_VALID);
        assert_eq!(
            (h.stamp.position_m, h.stamp.orientation_xyzw),
            (frame.stamp.position_m, frame.stamp.orientation_xyzw)
        );

        // The payload is this very radio frame resampled.
        let mut expected = vec![MaybeUninit::<f32>::uninit(); resampler.voxels()];
        resampler.resample(cells, &mut expected);
        // SAFETY: `resample` writes every voxel.
        let expected: Vec<f32> = expected.into_iter().map(|v| unsafe { v.assume_init() }).collect();
        assert!(expected == *voxels, "frame {}: voxels differ from the resampled radio frame", h.stamp.sequence);

        // Beyond the Tx->Rx leakage (1 m), the strongest voxel is the target's (+-1 voxel).
        let (best, peak) = voxels
            .iter()
            .enumerate()
            .filter(|&(i, _)| {
                let (ix, iy, iz) = h.voxel(i);
                spherical(h.centre_m(ix, iy, iz).map(f64::from)).0 >= 1.0
            })
            .max_by(|a, b| a.1.total_cmp(b.1))
            .unwrap();
        let want = h.voxel_containing(target.map(|c| c as f32)).unwrap();
        assert_eq!(want, (40, 25, 20));
        let got = h.voxel(best);
        let off = [got.0 as i64 - 40, got.1 as i64 - 25, got.2 as i64 - 20];
        assert!(off.iter().all(|d| d.abs() <= 1), "frame {}: strongest voxel {got:?}, want {want:?}", h.stamp.sequence);
        assert!(
            *peak > 30.0 * frame.noise_floor,
            "{:.1} dB above the noise floor",
            20.0 * (peak / frame.noise_floor).log10()
        );
        assert!(*peak <= frame.peak, "interpolation never exceeds the frame's peak");
        // Outside the 120 x 60 degree field of view: 0. Voxel (0, 0, 16) is at azimuth -88 deg.
        assert_eq!(voxels[h.index(0, 0, 16)], 0.0);
        assert_eq!(voxels[h.index(32, 10, 0)], 0.0, "elevation -61 deg");
    }
    drop(sim);
}

#[test]
fn a_disabled_voxel_grid_is_not_offered() {
    let mut config = test_config("novoxel");
    config.outputs.voxel_grid.enabled = false;
    // The scene fuses voxel grids: left unset, it is off without them.
    let sim = start_sim_daemon(config.clone(), point_scene(&[]), RunLimits::default());
    let prefix = &config.publish.service_prefix;
    assert!(OutputSubscriber::<f32, RadioFrameHeader>::open(prefix, RADIO_FRAME_SERVICE).is_some());
    let grids = OutputSubscriber::<f32, VoxelGridHeader>::open(prefix, VOXEL_GRID_SERVICE);
    assert!(grids.is_none(), "the voxel grid service exists although disabled");
    drop(sim);
}

/// Point clouds of `count` consecutive received frames.
fn receive_points(prefix: &str, count: usize) -> Vec<(PointsHeader, Vec<Point>)> {
    let subscriber = OutputSubscriber::<Point, PointsHeader>::open(prefix, POINTS_SERVICE).unwrap();
    let deadline = Instant::now() + RECEIVE_TIMEOUT;
    let mut clouds = Vec::new();
    while clouds.len() < count {
        assert!(Instant::now() < deadline, "{} point clouds within {RECEIVE_TIMEOUT:?}", clouds.len());
        match subscriber.try_receive() {
            Some(cloud) => clouds.push(cloud),
            None => std::thread::sleep(Duration::from_millis(2)),
        }
    }
    clouds
}

#[test]
fn two_points_at_4m_are_exactly_two_detections_at_their_positions() {
    let config = test_config("points2");
    let targets = [at(4.0, -20.0, 0.0), at(4.0, 20.0, 0.0)];
    let sim =
        start_sim_daemon(config.clone(), point_scene(&[(targets[0], 0.0), (targets[1], 0.0)]), RunLimits::default());
    for (h, points) in receive_points(&config.publish.service_prefix, 4) {
        assert_eq!((h.magic, h.version), (POINTS_MAGIC, POINTS_VERSION));
        assert_eq!(h.stamp.flags & (FLAG_SIMULATED | FLAG_POSE_VALID), FLAG_SIMULATED | FLAG_POSE_VALID);
        assert_eq!((h.threshold_db, h.min_range_m), (18.0, 1.0));
        assert_eq!(
            (h.number_of_elements as usize, h.detections),
            (points.len(), 2),
            "frame {}: {points:?}",
            h.stamp.sequence
        );
        for target in targets {
            let nearest = points
                .iter()
                .map(|p| {
                    let d = [p.x_m as f64 - target[0], p.y_m as f64 - target[1], p.z_m as f64 - target[2]];
                    ((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt(), p)
                })
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .unwrap();
            eprintln!(
                "frame {}: target {target:.3?} detected {:.3} m off: {:?}",
                h.stamp.sequence, nearest.0, nearest.1
            );
            assert!(
                nearest.0 < 0.15,
                "frame {}: nearest point {:.3} m from {target:?}: {points:?}",
                h.stamp.sequence,
                nearest.0
            );
            let p = nearest.1;
            let (range, azimuth, elevation) = spherical([p.x_m, p.y_m, p.z_m].map(f64::from));
            assert!((range - p.range_m as f64).abs() < 1e-4, "xyz and range agree: {p:?}");
            assert!((azimuth.to_degrees() - p.azimuth_deg as f64).abs() < 1e-3, "{p:?}");
            assert!((elevation.to_degrees() - p.elevation_deg as f64).abs() < 1e-3, "{p:?}");
        }
    }
    drop(sim);
}

#[test]
fn an_empty_scene_has_no_points_beyond_the_leakage_zone() {
    let config = test_config("points0");
    let sim = start_sim_daemon(config.clone(), point_scene(&[]), RunLimits::default());
    // No point in 20 frames (the detector's measured false-alarm rate on noise is far lower:
    // proto/MESSAGES.md).
    for (h, points) in receive_points(&config.publish.service_prefix, EMPTY_SCENE_FRAMES) {
        assert_eq!((h.number_of_elements, h.detections), (0, 0), "frame {}: {points:?}", h.stamp.sequence);
        assert!(points.is_empty());
    }
    drop(sim);
    // Searched from 0 m, the same empty scene shows the Tx->Rx leakage: what min_range_m is for.
    let mut config = test_config("points0near");
    config.outputs.points.min_range_m = 0.0;
    let sim = start_sim_daemon(config.clone(), point_scene(&[]), RunLimits::default());
    for (h, points) in receive_points(&config.publish.service_prefix, 3) {
        assert!(h.detections >= 1, "frame {}: no leakage detection", h.stamp.sequence);
        assert!(points.iter().all(|p| p.range_m < 1.0), "frame {}: {points:?}", h.stamp.sequence);
    }
    drop(sim);
}

/// Frames of the empty scene that must be free of points.
const EMPTY_SCENE_FRAMES: usize = 20;

/// Frames over which each detection probability is measured: 20, so >= 95 % is at most one miss.
const DETECTION_FRAMES: usize = 20;

/// How far a point may lie from its target: range, azimuth, elevation (the two-way beam is
/// 9.2 deg wide in azimuth and some 40 deg in elevation, with three virtual rows).
const POINT_TOLERANCE: (f64, f64, f64) = (0.1, 2.0, 4.0);

/// The point of `points` nearest `target` (range, azimuth deg, elevation deg) within
/// [`POINT_TOLERANCE`].
fn point_of(points: &[Point], target: (f64, f64, f64)) -> Option<&Point> {
    point_within(points, target, POINT_TOLERANCE)
}

/// [`point_of`] within `tolerance` (range m, azimuth deg, elevation deg).
fn point_within(points: &[Point], target: (f64, f64, f64), tolerance: (f64, f64, f64)) -> Option<&Point> {
    points
        .iter()
        .filter(|p| {
            (p.range_m as f64 - target.0).abs() <= tolerance.0
                && (p.azimuth_deg as f64 - target.1).abs() <= tolerance.1
                && (p.elevation_deg as f64 - target.2).abs() <= tolerance.2
        })
        .min_by(|a, b| (a.range_m as f64 - target.0).abs().total_cmp(&(b.range_m as f64 - target.0).abs()))
}

/// Runs the default configuration on point targets (range m, azimuth deg, elevation deg, RCS
/// dBsm) for [`DETECTION_FRAMES`] frames; per target, the frames in which a point of its own
/// (no other target's) lies within [`POINT_TOLERANCE`]. Also returns the point clouds.
fn detected_frames(test: &str, targets: &[(f64, f64, f64, f64)]) -> (Vec<usize>, Vec<Vec<Point>>) {
    detected_frames_with(test_config(test), targets)
}

/// [`detected_frames`] with `config`.
fn detected_frames_with(config: DaemonConfig, targets: &[(f64, f64, f64, f64)]) -> (Vec<usize>, Vec<Vec<Point>>) {
    detected_in(config, targets, DETECTION_FRAMES)
}

/// [`detected_frames_with`] over `frames` frames.
fn detected_in(config: DaemonConfig, targets: &[(f64, f64, f64, f64)], frames: usize) -> (Vec<usize>, Vec<Vec<Point>>) {
    let test = config.publish.service_prefix.clone();
    let scene = point_scene(&targets.iter().map(|&(r, az, el, rcs)| (at(r, az, el), rcs)).collect::<Vec<_>>());
    let sim = start_sim_daemon(config.clone(), scene, RunLimits::default());
    let clouds: Vec<Vec<Point>> =
        receive_points(&config.publish.service_prefix, frames).into_iter().map(|(_, p)| p).collect();
    drop(sim);
    let mut detected = vec![0; targets.len()];
    for points in &clouds {
        let found: Vec<Option<&Point>> = targets.iter().map(|&(r, az, el, _)| point_of(points, (r, az, el))).collect();
        for (i, point) in found.iter().enumerate() {
            let own =
                point.is_some_and(|p| found.iter().enumerate().all(|(j, q)| j == i || !q.is_some_and(|q| q == p)));
            detected[i] += usize::from(own);
        }
    }
    eprintln!("{test}: detected in {detected:?} of {frames} frames");
    (detected, clouds)
}

/// Points of `clouds` that are no target's (off every target by more than [`POINT_TOLERANCE`]).
fn stray_points(clouds: &[Vec<Point>], targets: &[(f64, f64, f64, f64)]) -> usize {
    let is_target =
        |p: &Point| targets.iter().any(|&(r, az, el, _)| point_of(std::slice::from_ref(p), (r, az, el)).is_some());
    clouds.iter().flatten().filter(|p| !is_target(p)).count()
}

/// Stray points allowed in [`DETECTION_FRAMES`] frames: 0.05 per frame.
const MAX_STRAY_POINTS: usize = 1;

/// At least 95 % of the frames.
fn most_frames(frames: usize) -> bool {
    frames * 100 >= 95 * DETECTION_FRAMES
}

#[test]
fn two_equal_targets_0_3_and_0_9_m_apart_in_range_are_both_points() {
    // 0 dBsm at 3.5 m, 10 deg azimuth: 43 dB above the noise; each in the other's range profile.
    for (test, separation) in [("pair03", 0.3), ("pair09", 0.9)] {
        let targets = [(3.5, 10.0, 0.0, 0.0), (3.5 + separation, 10.0, 0.0, 0.0)];
        let (detected, clouds) = detected_frames(test, &targets);
        assert!(stray_points(&clouds, &targets) <= MAX_STRAY_POINTS, "{clouds:?}");
        assert!(
            detected.iter().all(|&d| most_frames(d)),
            "{separation} m apart: detected in {detected:?} of {DETECTION_FRAMES}"
        );
    }
}

#[test]
fn two_equal_targets_16_deg_apart_in_azimuth_are_both_points() {
    let targets = [(4.0, -8.0, 0.0, 0.0), (4.0, 8.0, 0.0, 0.0)];
    let (detected, clouds) = detected_frames("pair16deg", &targets);
    assert!(stray_points(&clouds, &targets) <= MAX_STRAY_POINTS, "{clouds:?}");
    assert!(detected.iter().all(|&d| most_frames(d)), "detected in {detected:?} of {DETECTION_FRAMES}");
}

#[test]
fn targets_from_1_0_m_are_points_without_a_background_calibration() {
    // Inside the leakage's range skirt (the default configuration has no calibration file); 1 m
    // is `min_range_m`.
    let targets = [(1.0, 0.0, 0.0, 0.0), (1.15, -25.0, 0.0, 0.0), (1.5, 25.0, 0.0, 0.0)];
    let (detected, clouds) = detected_frames("near", &targets);
    assert!(stray_points(&clouds, &targets) <= MAX_STRAY_POINTS, "{clouds:?}");
    assert!(detected.iter().all(|&d| most_frames(d)), "detected in {detected:?} of {DETECTION_FRAMES}");
}

/// Frames of the empty scene averaged into the background calibration.
const BACKGROUND_FRAMES: u32 = 10;

#[test]
fn targets_from_1_0_m_are_points_with_a_background_calibration() {
    // The leakage measured on the empty scene and subtracted (`rascened calibrate background`).
    let scratch = ScratchDir::new("points-background");
    let file = scratch.path().join("background.bin");
    let mut config = test_config("nearcalibrated");
    let (setup, _) = open_sim_board(&config, Scene::empty()).expect("simulated board opens");
    calibration::run(&config, setup, &CalibrationStep::Background, BACKGROUND_FRAMES, None, &file).unwrap();
    config.sensing.calibration_file = Some(file);
    let targets = [(1.0, 0.0, 0.0, 0.0), (1.15, -25.0, 0.0, 0.0), (1.5, 25.0, 0.0, 0.0)];
    let (detected, clouds) = detected_frames_with(config, &targets);
    assert!(stray_points(&clouds, &targets) <= MAX_STRAY_POINTS, "{clouds:?}");
    assert!(detected.iter().all(|&d| most_frames(d)), "detected in {detected:?} of {DETECTION_FRAMES}");
}

#[test]
fn a_weak_target_45_deg_from_a_strong_one_at_the_same_range_is_a_point() {
    // 0 dBsm 45 deg from 20 dBsm, both at 4 m: 20 dB apart, where the array pattern is -46 dB.
    let targets = [(4.0, -20.0, 0.0, 20.0), (4.0, 25.0, 0.0, 0.0)];
    let (detected, clouds) = detected_frames("weak45", &targets);
    assert!(stray_points(&clouds, &targets) <= MAX_STRAY_POINTS, "{clouds:?}");
    assert!(detected.iter().all(|&d| most_frames(d)), "detected in {detected:?} of {DETECTION_FRAMES}");
}

#[test]
fn targets_beyond_the_grid_are_flagged_at_its_edge() {
    // 70 deg azimuth (the grid ends at 60) at 3 m, and 10.0 m (the last range cell is 9.88 m).
    let targets = [(3.0, 70.0, 0.0, 10.0), (10.0, 0.0, 0.0, 10.0)];
    let (_, clouds) = detected_frames("edges", &targets);
    for points in &clouds {
        // At the 60 deg edge, and (the grating lobe of the half-wavelength virtual array, 0.2 in
        // sine from 70 deg's mirror) possibly at the -60 deg one: both flagged, at the limit.
        let outside = points.iter().filter(|p| p.azimuth_deg.abs() > 50.0).collect::<Vec<_>>();
        assert!(outside.iter().any(|p| p.azimuth_deg == 60.0), "the 70 deg target shows at the edge: {points:?}");
        for p in outside {
            assert_eq!(p.flags & POINT_FLAG_AZIMUTH_EDGE, POINT_FLAG_AZIMUTH_EDGE, "{p:?}");
            assert_eq!(p.azimuth_deg.abs(), 60.0, "not interpolated past the edge: {p:?}");
        }
        let far = points.iter().filter(|p| p.range_m > 9.5).collect::<Vec<_>>();
        assert!(!far.is_empty(), "the 10 m target shows at the last range cell: {points:?}");
        for p in far {
            assert_eq!(p.flags & POINT_FLAG_RANGE_EDGE, POINT_FLAG_RANGE_EDGE, "{p:?}");
        }
        // Every other point is unflagged and not at an edge.
        for p in points.iter().filter(|p| p.azimuth_deg.abs() <= 50.0 && p.range_m <= 9.5) {
            assert_eq!(p.flags, 0, "{p:?}");
        }
    }
}

/// Frames over which each target's probability of detection is measured.
const PD_FRAMES: usize = 60;

/// Probability that a cell of mean noise power 1 holding a steady echo of power `snr` (a
/// Swerling 0 target: hwsim's point targets do not fluctuate) exceeds the power `threshold`:
/// one minus the mass of the complex Gaussian about the echo inside the threshold's circle
/// (Marcum's Q function), integrated on a polar grid.
fn steady_target_detection_probability(snr: f64, threshold: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    const STEPS: usize = 400;
    let (echo, edge) = (snr.sqrt(), threshold.sqrt());
    let (dr, dphi) = (edge / STEPS as f64, TAU / STEPS as f64);
    let mut inside = 0.0;
    for i in 0..STEPS {
        let r = (i as f64 + 0.5) * dr;
        for j in 0..STEPS {
            let phi = (j as f64 + 0.5) * dphi;
            inside += (-(r * r + echo * echo - 2.0 * r * echo * phi.cos())).exp() * r;
        }
    }
    1.0 - inside * dr * dphi / PI
}

#[test]
fn the_probability_of_detection_follows_the_threshold_for_a_steady_target() {
    let config = test_config("pd");
    let rf = RfParams::default();
    let bin = config.numerology.range_bin_m();
    // Six targets 18 deg apart in azimuth and 1 m apart in range, each on a cell centre (no
    // straddle in angle; the prediction holds range's), at radar-equation peak-to-noise ratios
    // from 4 dB under the 18 dB threshold to 8 dB over it.
    let levels_db = [14.0, 16.0, 18.0, 20.0, 22.0, 26.0];
    let targets: Vec<(f64, f64, f64, f64)> = levels_db
        .iter()
        .enumerate()
        .map(|(i, &snr_db)| {
            let range = ((3.0 + i as f64) / bin).round() * bin;
            let azimuth = -45.0 + 18.0 * i as f64;
            let at_0_dbsm = predicted_peak_snr_db(
                &config.numerology,
                &radio_link(&rf, azimuth),
                config.sensing.window,
                ELEMENTS_PER_ARRAY * ELEMENTS_PER_ARRAY,
                0.0,
                range,
            );
            (range, azimuth, 0.0, snr_db - at_0_dbsm)
        })
        .collect();
    let (_, clouds) = detected_in(config.clone(), &targets, PD_FRAMES);
    // Near the threshold the elevation, measured by three virtual rows, scatters by some 4 deg
    // (its 40 deg beam over the square root of twice the SNR): a detection may lie 10 deg off.
    let tolerance = (POINT_TOLERANCE.0, POINT_TOLERANCE.1, 10.0);
    let detected: Vec<usize> = targets
        .iter()
        .map(|&(r, az, el, _)| {
            clouds.iter().filter(|points| point_within(points, (r, az, el), tolerance).is_some()).count()
        })
        .collect();
    let stray = clouds
        .iter()
        .flatten()
        .filter(|p| {
            targets
                .iter()
                .all(|&(r, az, el, _)| point_within(std::slice::from_ref(p), (r, az, el), tolerance).is_none())
        })
        .count();
    assert!(stray <= MAX_STRAY_POINTS, "{stray} points off every target: {clouds:?}");
    let threshold_db = config.outputs.points.threshold_db;
    let theory =
        |snr_db: f64| steady_target_detection_probability(10f64.powf(snr_db / 10.0), 10f64.powf(threshold_db / 10.0));
    // The radar equation holds the peak to 1.5 dB (tests/tests/fidelity.rs); 60 frames hold a
    // probability to about 0.06 (one standard deviation at 0.5).
    const SNR_MARGIN_DB: f64 = 1.5;
    const PROBABILITY_MARGIN: f64 = 0.1;
    eprintln!("peak-to-noise  measured Pd  Swerling 0 ({threshold_db} dB threshold)");
    for (&snr_db, &d) in levels_db.iter().zip(&detected) {
        let measured = d as f64 / PD_FRAMES as f64;
        eprintln!("{snr_db:>9.1} dB  {measured:>11.2}  {:>10.3}", theory(snr_db));
        let (low, high) =
            (theory(snr_db - SNR_MARGIN_DB) - PROBABILITY_MARGIN, theory(snr_db + SNR_MARGIN_DB) + PROBABILITY_MARGIN);
        assert!(
            (low..=high).contains(&measured),
            "{snr_db} dB: Pd {measured:.2}, expected {low:.2} to {high:.2} (Swerling 0, {SNR_MARGIN_DB} dB margin)"
        );
    }
}

/// Frames of the default room over which the false points are counted.
const ROOM_FRAMES: usize = 20;

/// A point is false when it is farther than this from every surface of the scene, m (two
/// range cells), and off every point-like truth (below) by more than [`TRUTH_RANGE_M`] in range
/// or [`TRUTH_DIRECTION_COSINE`] in u_x = cos(el) sin(az) or u_z = sin(el), the coordinates the
/// array measures: 0.09 is 5 deg of azimuth (the two-way beam is 9.2 deg wide), 0.17 10 deg of
/// elevation (three virtual rows: a beam some 40 deg wide).
const TRUTH_TOLERANCE_M: f64 = 0.25;
const TRUTH_RANGE_M: f64 = 0.25;
const TRUTH_DIRECTION_COSINE: (f64, f64) = (0.09, 0.17);

/// Where the default grid ends, deg: a point flagged at an edge stands for a truth beyond it.
const GRID_AZIMUTH_DEG: f64 = 60.0;
const GRID_ELEVATION_DEG: f64 = 30.0;

/// A point-like truth: range, m, and direction cosines u_x, u_z.
type Truth = (f64, f64, f64);

fn truth_of(v: &Vector3<f64>) -> Truth {
    let range = v.norm();
    (range, v.x / range, v.z / range)
}

/// The point-like truths of `scene`: its point scatterers and, with `multipath`, hwsim's
/// first-order target-surface paths (`hwsim/src/propagation.rs`): the image C' of a scatterer C
/// across a surface, seen at C' itself, and the mixed paths Tx -> W -> C -> Rx, whose legs point
/// to C and to C', at the mean range (R + R') / 2 and direction cosines between the two.
fn point_truths(scene: &Scene, multipath: bool) -> Vec<Truth> {
    let objects: Vec<Vector3<f64>> = scene.points.iter().map(|t| Vector3::from(t.position_m)).collect();
    let mut truths: Vec<Truth> = objects.iter().map(truth_of).collect();
    if multipath {
        for s in scene.surfaces() {
            for c in &objects {
                let image = c - s.normal * (2.0 * s.height(c));
                let (direct, mirrored) = (truth_of(c), truth_of(&image));
                truths.push(mirrored);
                for step in 0..=10 {
                    let t = step as f64 / 10.0;
                    let between = |a: f64, b: f64| a * (1.0 - t) + b * t;
                    truths.push((
                        0.5 * (direct.0 + mirrored.0),
                        between(direct.1, mirrored.1),
                        between(direct.2, mirrored.2),
                    ));
                }
            }
        }
    }
    truths
}

/// Whether `p` lies within the tolerances of a surface of `scene` or of one of `truths`. A truth
/// beyond the grid's edge shows at the edge with its u_x (elevation) or u_z (azimuth) kept:
/// it is compared there.
fn explained(scene: &Scene, truths: &[Truth], p: &Point) -> bool {
    let position = Vector3::new(p.x_m as f64, p.y_m as f64, p.z_m as f64);
    let on_surface = scene.surfaces().into_iter().any(|s| {
        let h = s.height(&position);
        let d = position - s.normal * h - s.origin;
        let (mut u, mut v) = (d.dot(&s.axis_u), d.dot(&s.axis_v));
        if let Some([a, b]) = s.half_extent_m {
            (u, v) = (u.clamp(-a, a), v.clamp(-b, b));
        }
        (s.origin + s.axis_u * u + s.axis_v * v - position).norm() <= TRUTH_TOLERANCE_M
    });
    let (range, ux, uz) = truth_of(&position);
    on_surface
        || truths.iter().any(|&(truth_range, truth_ux, truth_uz)| {
            let max_uz = GRID_ELEVATION_DEG.to_radians().sin();
            let uz_at_edge = truth_uz.clamp(-max_uz, max_uz);
            let max_ux = (1.0 - uz_at_edge * uz_at_edge).sqrt() * GRID_AZIMUTH_DEG.to_radians().sin();
            (range - truth_range).abs() <= TRUTH_RANGE_M
                && (ux - truth_ux.clamp(-max_ux, max_ux)).abs() <= TRUTH_DIRECTION_COSINE.0
                && (uz - uz_at_edge).abs() <= TRUTH_DIRECTION_COSINE.1
        })
}

#[test]
fn the_default_room_has_at_most_0_2_false_points_per_frame() {
    let config = test_config("room");
    let scene = Scene::default_room();
    let sim = start_sim_daemon(config.clone(), scene.clone(), RunLimits::default());
    let clouds = receive_points(&config.publish.service_prefix, ROOM_FRAMES);
    drop(sim);
    let (with_multipath, scatterers_only) = (point_truths(&scene, true), point_truths(&scene, false));
    let (mut points, mut false_points, mut off_surfaces) = (0, 0, 0);
    for (h, cloud) in &clouds {
        for p in cloud {
            let (truth, scatterer) = (explained(&scene, &with_multipath, p), explained(&scene, &scatterers_only, p));
            false_points += usize::from(!truth);
            off_surfaces += usize::from(!scatterer);
            if !truth {
                eprintln!(
                    "frame {}: false point at {:.2} m, azimuth {:.1}, elevation {:.1} deg, flags {}, intensity {:.0}",
                    h.stamp.sequence, p.range_m, p.azimuth_deg, p.elevation_deg, p.flags, p.intensity
                );
            }
        }
        points += cloud.len();
    }
    let per_frame = |n: usize| n as f64 / ROOM_FRAMES as f64;
    eprintln!(
        "default room: {:.2} points per frame; false {:.2} per frame ({:.2} with the multipath counted false)",
        per_frame(points),
        per_frame(false_points),
        per_frame(off_surfaces)
    );
    assert!(per_frame(false_points) <= 0.2, "{:.2} false points per frame", per_frame(false_points));
}
