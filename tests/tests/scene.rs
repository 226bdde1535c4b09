//! `<prefix>/scene` on the simulated board: each window's voxel grids carried into the newest
//! keyframe's sensor frame by the simulator's poses of a sensor that moves and turns, and fused
//! there. The targets must be occupied where they are in the reference frame, by every keyframe's
//! consensus, and the depth map must read their range along their rays.

use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use nalgebra::Point3;
use rascene_dsp::keyframe_window::isometry;
use rascene_hwsim::motion::{Trajectory, Waypoint};
use rascene_proto::geometry::spherical;
use rascene_proto::ipc::{consumer_node, subscribe_when_created, SampleSubscriber};
use rascene_proto::scene::{section, SceneHeader, MAGIC, SCENE_SERVICE, VERSION};
use rascene_proto::window::{WindowHeader, WINDOW_SERVICE};
use rascene_tests::{point_scene, start_sim_daemon, test_config};
use rascened::daemon::RunLimits;
use rascened::pose::PoseSourceKind;

const TIMEOUT: Duration = Duration::from_secs(90);
const FRAMES: usize = 3;
/// Two point targets in the world frame, and their RCS.
const TARGETS: [([f64; 3], f64); 2] = [([0.8, 3.2, 0.3], 0.0), ([-1.1, 4.4, -0.2], 0.0)];

/// The sensor drives 1.2 m forward and to the right over 3 s while it turns 18 deg to the right.
fn turning_trajectory() -> Trajectory {
    let yaw = |deg: f64| {
        let (s, c) = (deg.to_radians() / 2.0).sin_cos();
        [0.0, 0.0, s, c]
    };
    Trajectory {
        waypoints: vec![
            Waypoint { time_s: 0.0, position_m: [0.0, 0.0, 0.0], orientation_xyzw: yaw(0.0) },
            Waypoint { time_s: 3.0, position_m: [0.4, 1.1, 0.05], orientation_xyzw: yaw(-18.0) },
            Waypoint { time_s: 600.0, position_m: [0.4, 1.1, 0.05], orientation_xyzw: yaw(-18.0) },
        ],
        ..Trajectory::default()
    }
}

fn subscriber<H: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    node: &Node<ipc::Service>,
    prefix: &str,
    suffix: &str,
) -> SampleSubscriber<f32, H> {
    subscribe_when_created(node, prefix, suffix, TIMEOUT).expect("the daemon creates the service")
}

/// Scenes (with the windows they were fused from) until `full` of them fused `FRAMES` frames.
type Received = (SceneHeader, Vec<f32>, Option<WindowHeader>);

fn receive_scenes(prefix: &str, full: usize) -> Vec<Received> {
    let node = consumer_node(SignalHandlingMode::Disabled).expect("node");
    let scenes = subscriber::<SceneHeader>(&node, prefix, SCENE_SERVICE);
    let windows = subscriber::<WindowHeader>(&node, prefix, WINDOW_SERVICE);
    let (mut received, mut window_headers) = (Vec::new(), Vec::new());
    let deadline = Instant::now() + TIMEOUT;
    let full_scenes =
        |received: &[Received]| received.iter().filter(|(h, _, _)| h.window_frames as usize == FRAMES).count();
    while full_scenes(&received) < full {
        assert!(Instant::now() < deadline, "{} scenes within {TIMEOUT:?}", received.len());
        let scene = scenes.receive().expect("receive");
        let window = windows.receive().expect("receive");
        if let Some(w) = &window {
            window_headers.push(*w.user_header());
        }
        match scene {
            Some(s) => received.push((*s.user_header(), s.payload().to_vec(), None)),
            None if window.is_none() => std::thread::sleep(Duration::from_millis(2)),
            None => {}
        }
    }
    for (h, _, window) in &mut received {
        *window = window_headers.iter().find(|w| w.stamp.sequence == h.stamp.sequence).copied();
    }
    received
}

#[test]
fn a_moving_sensor_fuses_its_keyframes_where_the_targets_are_in_the_newest_frame() {
    let mut config = test_config("scene");
    config.outputs.window.period_s = 0.5;
    config.outputs.window.frames = FRAMES;
    let mut scene = point_scene(&TARGETS);
    scene.trajectory = Some(turning_trajectory());
    let sim = start_sim_daemon(config.clone(), scene, RunLimits::default());
    let received = receive_scenes(&config.publish.service_prefix, 3);
    drop(sim);

    let mut checked = 0;
    for (h, payload, window) in received.iter().filter(|(h, _, _)| h.window_frames as usize == FRAMES) {
        assert_eq!((h.magic, h.version), (MAGIC, VERSION));
        assert_eq!((h.dims, h.voxel_m, h.origin_m), ([64, 64, 32], 0.12, [-3.84, 0.0, -1.92]));
        assert_eq!(payload.len(), h.payload_len());
        assert_eq!(h.number_of_elements as usize, 4 * 64 * 64 * 32 + 121 * 61);
        assert_eq!((h.frames, h.fused_slots), (FRAMES as u32, 0b111), "every keyframe has a pose");
        assert_eq!(h.windows_skipped, 0);
        // The scene is its window's, in the window's reference frame.
        let window = window.expect("the window of the scene's reference keyframe was received");
        assert_eq!(h.stamp, window.stamp);
        let reference = isometry(h.stamp.position_m, h.stamp.orientation_xyzw);
        let level = h.voxel_section(payload, section::LEVEL_DB);
        let occupied = h.voxel_section(payload, section::OCCUPIED);
        let observing = h.voxel_section(payload, section::OBSERVING);
        let agreeing = h.voxel_section(payload, section::AGREEING);
        let depth = h.depth_map(payload);
        let grid = h.grid();
        let centre = |v: usize| {
            let (ix, iy, iz) = grid.voxel(v);
            Point3::from(grid.centre_m(ix, iy, iz).map(f64::from))
        };
        for (world, _) in TARGETS {
            let expected = reference.inverse() * Point3::from(world);
            // The strongest voxel within half a metre of where the target is now.
            let v = (0..level.len())
                .filter(|&v| (centre(v) - expected).norm() < 0.5)
                .max_by(|&a, &b| level[a].total_cmp(&level[b]))
                .unwrap();
            // Where the keyframes were carried: across the boresight (the sensor turned 6 deg and
            // moved 0.4 m between the oldest and the newest keyframe) within a voxel and a half;
            // in elevation the 4 effective rows' broad lobe lets the peak wander more.
            let off = centre(v) - expected;
            let across = (off.x * off.x + off.y * off.y).sqrt();
            assert!(
                across <= 0.18 && off.z.abs() <= 0.3,
                "scene {}: target fused at {} ({across:.3} m across, {:.3} m up) from {expected}",
                h.stamp.sequence,
                centre(v),
                off.z
            );
            assert_eq!(
                (occupied[v], observing[v], agreeing[v]),
                (1.0, FRAMES as f32, FRAMES as f32),
                "scene {}: the target's voxel is occupied by all keyframes' consensus",
                h.stamp.sequence
            );
            assert!(level[v] > 30.0, "scene {}: the target {} dB over the noise", h.stamp.sequence, level[v]);
            // Its ray in the depth map reads its range.
            let (range, azimuth, elevation) = spherical([expected.x, expected.y, expected.z]);
            let a = ((azimuth.to_degrees() - h.depth_azimuth_deg[0] as f64) / h.depth_azimuth_deg[1] as f64).round();
            let e =
                ((elevation.to_degrees() - h.depth_elevation_deg[0] as f64) / h.depth_elevation_deg[1] as f64).round();
            let d = depth[e as usize * h.depth_dims[0] as usize + a as usize];
            assert!(
                (d as f64 - range).abs() <= 0.2,
                "scene {}: depth {d} m along the target's ray, the target at {range:.3} m",
                h.stamp.sequence
            );
        }
        let count = occupied.iter().filter(|&&o| o == 1.0).count();
        assert_eq!(count, h.occupied_voxels as usize);
        let near_a_target = (0..occupied.len())
            .filter(|&v| occupied[v] == 1.0)
            .filter(|&v| TARGETS.iter().any(|(w, _)| (centre(v) - reference.inverse() * Point3::from(*w)).norm() < 0.6))
            .count();
        // The image is as sharp as the array: the 8 x 4 effective antennas' main lobe spans tens
        // of degrees (elevation most), so a point fills a patch of its range shell. Nothing is
        // occupied off the targets' shells: their range main lobe (Hann, +-2 bins) and the
        // splat's radius R (0.24 m) are 0.5 m.
        let ranges: Vec<f64> =
            TARGETS.iter().map(|(w, _)| (reference.inverse() * Point3::from(*w)).coords.norm()).collect();
        let off_shell = (0..occupied.len())
            .filter(|&v| occupied[v] == 1.0 && ranges.iter().all(|r| (centre(v).coords.norm() - r).abs() > 0.6))
            .count();
        assert_eq!(off_shell, 0, "scene {}: voxels occupied away from every target's range", h.stamp.sequence);
        eprintln!(
            "scene {}: {count} voxels occupied, {near_a_target} within 0.6 m of a target, fused in {} us",
            h.stamp.sequence, h.fusion_us
        );
        checked += 1;
    }
    assert!(checked >= 3);
}

#[test]
fn keyframes_without_a_pose_are_left_out_of_the_fusion_and_the_header_says_so() {
    let mut config = test_config("scene-nopose");
    config.outputs.window.period_s = 0.3;
    config.outputs.window.frames = FRAMES;
    config.pose.source = PoseSourceKind::None;
    let sim = start_sim_daemon(config.clone(), point_scene(&TARGETS), RunLimits::default());
    let received = receive_scenes(&config.publish.service_prefix, 1);
    drop(sim);
    for (h, payload, _) in &received {
        // Without poses no keyframe can be carried into the reference's frame: the reference
        // alone, a single-frame scene, and the header says so.
        assert_eq!(h.frames, 1, "scene {}", h.stamp.sequence);
        assert_eq!(h.fused_slots, 1 << (h.window_frames - 1));
        let observing = h.voxel_section(payload, section::OBSERVING);
        assert!(observing.iter().all(|&o| o <= 1.0));
        assert!(h.occupied_voxels > 0, "the targets are still seen by the reference");
    }
}
