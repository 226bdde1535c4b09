//! `<prefix>/window` through `rascened --sim`: keyframes one period apart on the board clock,
//! the last N of them with their voxel grids, their poses (the simulator's ground truth of a
//! sensor moving at a known velocity) and the transforms T_r<-i to the newest keyframe.
//!
//! Needs the `rascened` binary built (see `rascene_tests::processes`).

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use rascene_proto::ipc::{consumer_node, subscribe_when_created, SampleSubscriber};
use rascene_proto::radio_frame::FLAG_POSE_VALID;
use rascene_proto::voxel_grid::{VoxelGridHeader, VOXEL_GRID_SERVICE};
use rascene_proto::window::{WindowHeader, CONTENT_VOXEL_GRID, MAGIC, VERSION, WINDOW_SERVICE};
use rascene_tests::processes::{wait_for_radio_frame_service, DaemonProcess, ScratchDir};
use rascene_tests::unique_prefix;

const STARTUP_TIMEOUT: Duration = Duration::from_secs(60);
const RECEIVE_TIMEOUT: Duration = Duration::from_secs(90);
const MS: u64 = 1_000_000;
const PERIOD_MS: u64 = 500;
const FRAMES: usize = 3;
/// The frame period of the default numerology, board clock.
const FRAME_PERIOD_MS: u64 = 100;
/// The sensor: constant velocity from the origin, yawed 30 deg to the left.
const VELOCITY_M_S: [f64; 3] = [0.2, 0.4, 0.0];
const YAW_DEG: f64 = 30.0;
const VOXELS: usize = 64 * 64 * 32;

/// The daemon creates the derived outputs' services just after `<prefix>/radio_frame`.
fn subscriber<H: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    node: &Node<ipc::Service>,
    prefix: &str,
    suffix: &str,
) -> SampleSubscriber<f32, H> {
    subscribe_when_created(node, prefix, suffix, STARTUP_TIMEOUT).expect("the daemon creates the service")
}

/// `v` (world frame) in the frame of a sensor yawed by YAW_DEG.
fn in_sensor_frame(v: [f64; 3]) -> [f64; 3] {
    let (s, c) = YAW_DEG.to_radians().sin_cos();
    [c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]]
}

#[test]
fn windows_hold_the_last_keyframes_with_their_relative_poses() {
    let scratch = ScratchDir::new("window");
    let prefix = unique_prefix("window");
    let config = scratch.path().join("rascened.toml");
    std::fs::write(
        &config,
        format!(
            "[payload]\nenabled = false\n\n[outputs.window]\nperiod_s = {}\nframes = {FRAMES}\n\n[outputs.points]\nenabled = false\n",
            PERIOD_MS as f64 / 1e3
        ),
    )
    .unwrap();
    let (s, c) = (YAW_DEG.to_radians() / 2.0).sin_cos();
    let scene = scratch.path().join("moving.toml");
    std::fs::write(
        &scene,
        format!(
            "[[point]]\nposition_m = [0.0, 3.0, 0.0]\nrcs_dbsm = 10.0\n\n[trajectory]\nstart_m = [0.0, 0.0, 0.0]\n\
             velocity_m_s = {VELOCITY_M_S:?}\norientation_xyzw = [0.0, 0.0, {s:?}, {c:?}]\n"
        ),
    )
    .unwrap();
    let scene = scene.to_str().unwrap();
    let args = ["--sim", "--scene", scene, "--pacing", "fast"];
    let mut daemon = DaemonProcess::start(scratch.path(), "rascened.log", &config, &prefix, &args);
    wait_for_radio_frame_service(&prefix, STARTUP_TIMEOUT, &mut daemon);
    let node = consumer_node(SignalHandlingMode::Disabled).expect("node");
    let windows = subscriber::<WindowHeader>(&node, &prefix, WINDOW_SERVICE);
    let grids = subscriber::<VoxelGridHeader>(&node, &prefix, VOXEL_GRID_SERVICE);

    // Windows until four full ones; the recent voxel grids, to compare the windows' frames with.
    let mut received: Vec<(WindowHeader, Vec<f32>)> = Vec::new();
    let mut recent_grids: VecDeque<(u64, Vec<f32>)> = VecDeque::new();
    let (mut slots_compared, mut full) = (0usize, 0usize);
    let deadline = Instant::now() + RECEIVE_TIMEOUT;
    while full < 4 {
        assert!(Instant::now() < deadline, "{full} full windows within {RECEIVE_TIMEOUT:?}; log:\n{}", daemon.log());
        let grid = grids.receive().expect("receive");
        let window = windows.receive().expect("receive");
        if grid.is_none() && window.is_none() {
            std::thread::sleep(Duration::from_millis(1));
        }
        if let Some(g) = grid {
            recent_grids.push_back((g.user_header().stamp.sequence, g.payload().to_vec()));
            if recent_grids.len() > 64 {
                recent_grids.pop_front();
            }
        }
        if let Some(w) = window {
            let h = *w.user_header();
            full += (h.frames as usize == FRAMES) as usize;
            received.push((h, w.payload().to_vec()));
        }
        // A window's frames are the voxel grids of its keyframes, byte for byte.
        for (h, data) in received.iter_mut().filter(|(_, data)| !data.is_empty()) {
            assert_eq!(data.len(), h.number_of_elements as usize, "window {}: payload length", h.stamp.sequence);
            for (s, slot) in h.used_slots().iter().enumerate() {
                let frame = &data[s * VOXELS..][..VOXELS];
                if let Some((_, grid)) = recent_grids.iter().find(|(seq, _)| *seq == slot.stamp.sequence) {
                    assert!(
                        grid.as_slice() == frame,
                        "window {}: slot {s} differs from voxel grid {}",
                        h.stamp.sequence,
                        slot.stamp.sequence
                    );
                    slots_compared += 1;
                }
            }
            // Compared (or not) once: keep only the header.
            data.clear();
        }
    }
    // Frames the daemon lost (dropped while processing was behind, or skipped by the board on a
    // loaded machine) move a keyframe to the next frame: the window takes the first frame due.
    let status = rascene_tests::receive_status(&prefix, Duration::from_secs(5));
    let lost = status.lost_in_sequence + status.dropped_processing_behind;
    daemon.signal("TERM");
    let exit = daemon.wait_exit(Duration::from_secs(20));
    assert!(exit.success(), "rascened exits with 0 on SIGTERM, got {exit}; its log:\n{}", daemon.log());

    let mut worst_relative_m = 0.0f64;
    for (h, _) in &received {
        assert_eq!((h.magic, h.version, h.content), (MAGIC, VERSION, CONTENT_VOXEL_GRID));
        assert_eq!((h.dims, h.elements_per_frame, h.capacity), ([64, 64, 32], VOXELS as u32, FRAMES as u32));
        assert_eq!(h.number_of_elements, h.frames * VOXELS as u32);
        assert_eq!(h.period_ns, PERIOD_MS * MS);
        // Voxel centres: the grid's corner plus half a voxel.
        let expected_start = [-3.84f32 + 0.06, 0.06, -1.92 + 0.06];
        assert!((0..3).all(|k| (h.axis_start[k] - expected_start[k]).abs() < 1e-6 && h.axis_step[k] == 0.12));
        assert!((1..=FRAMES as u32).contains(&h.frames));
        let slots = h.used_slots();
        let reference = slots.last().unwrap();
        assert_eq!(
            (h.stamp.sequence, h.stamp.hw_timestamp_ns, h.stamp.position_m),
            (reference.stamp.sequence, reference.stamp.hw_timestamp_ns, reference.stamp.position_m)
        );
        for (i, slot) in slots.iter().enumerate() {
            if i > 0 {
                // One keyframe per period on the board clock: every fifth frame, exactly, unless
                // the daemon lost frames (then a keyframe may move by the frames lost).
                let spacing_ns = slot.stamp.hw_timestamp_ns - slots[i - 1].stamp.hw_timestamp_ns;
                let frames_apart = slot.stamp.sequence - slots[i - 1].stamp.sequence;
                assert_eq!(
                    spacing_ns,
                    frames_apart * FRAME_PERIOD_MS * MS,
                    "window {}: counter and clock agree",
                    h.stamp.sequence
                );
                let allowed_ns = lost * FRAME_PERIOD_MS * MS;
                assert!(
                    spacing_ns.abs_diff(PERIOD_MS * MS) <= allowed_ns,
                    "window {}: keyframes {} ms apart, {lost} frames lost",
                    h.stamp.sequence,
                    spacing_ns / MS
                );
            }
            assert_ne!(slot.stamp.flags & FLAG_POSE_VALID, 0);
            assert_eq!(slot.relative_valid, 1);
            // G_i: the simulator's pose at the keyframe's time.
            let t = slot.stamp.hw_timestamp_ns as f64 * 1e-9;
            assert!(
                (0..3).all(|k| (slot.stamp.position_m[k] - VELOCITY_M_S[k] * t).abs() < 1e-9),
                "{:?}",
                slot.stamp.position_m
            );
            // T_r<-i: the displacement from the reference to keyframe i, in the reference's frame.
            let dt = (slot.stamp.hw_timestamp_ns as f64 - h.stamp.hw_timestamp_ns as f64) * 1e-9;
            let expected = in_sensor_frame(VELOCITY_M_S.map(|v| v * dt));
            for (k, (got, want)) in slot.relative_position_m.iter().zip(expected).enumerate() {
                worst_relative_m = worst_relative_m.max((got - want).abs());
                // The matrix's translation column is the same vector.
                assert!((slot.relative_matrix[k * 4 + 3] - got).abs() < 1e-12);
            }
            let q = slot.relative_orientation_xyzw;
            assert!(
                q[..3].iter().all(|c| c.abs() < 1e-12) && (q[3].abs() - 1.0).abs() < 1e-12,
                "no relative rotation: {q:?}"
            );
        }
    }
    // The oldest slot of a full window: 1 s back at 0.447 m/s (more when frames were lost).
    let (h, _) = received.iter().rfind(|(h, _)| h.frames as usize == FRAMES).unwrap();
    let oldest = h.slots[0].relative_position_m;
    let back_s = (h.stamp.hw_timestamp_ns - h.slots[0].stamp.hw_timestamp_ns) as f64 * 1e-9;
    assert!(lost > 0 || back_s == 1.0, "the oldest keyframe {back_s} s back");
    let expected = in_sensor_frame(VELOCITY_M_S.map(|v| -v * back_s));
    assert!((0..3).all(|k| (oldest[k] - expected[k]).abs() < 1e-9), "{oldest:?} vs {expected:?}");
    eprintln!(
        "{} windows (frames {:?}), worst relative translation error {worst_relative_m:e} m, {slots_compared} slots compared",
        received.len(),
        received.iter().map(|(h, _)| h.frames).collect::<Vec<_>>()
    );
    assert!(worst_relative_m < 1e-9, "relative translation off by {worst_relative_m:e} m");
    assert!(slots_compared >= 3, "window frames compared with the published voxel grids: {slots_compared}");
}
