//! Sensor motion: trajectories from the scene file, per-frame channels at the true pose, and the
//! board's per-frame ground truth.

mod common;

use common::{fill_pattern_burst, samples, Rig};
use nalgebra::Vector3;
use rascene_hwsim::{Impairments, Pacing, PairChannels, RfParams, Scene, SimConfig};
use rascene_proto::regmap::core;
use rascene_proto::SPEED_OF_LIGHT_M_S;

const MOVING_SCENE: &str = r#"
[[point]]
position_m = [0.0, 4.0, 0.0]
rcs_dbsm = 30.0

[[room]]
min_m = [-3.0, -1.0, -1.5]
max_m = [3.0, 6.0, 1.5]
material = "plasterboard"

[clutter]
enabled = false

[trajectory]
[[trajectory.waypoint]]
time_s = 0.0
position_m = [0.0, 0.0, 0.0]
[[trajectory.waypoint]]
time_s = 2.0
position_m = [0.0, 2.0, 0.0]
orientation_xyzw = [0.0, 0.0, 0.3826834323650898, 0.9238795325112867]
"#;

#[test]
fn pose_at_a_timestamp_is_the_interpolation_of_the_waypoints() {
    let scene = Scene::from_toml_str(MOVING_SCENE).unwrap();
    for (t, y, yaw_deg) in [(0.0, 0.0, 0.0), (0.5, 0.5, 11.25), (1.3, 1.3, 29.25), (2.0, 2.0, 45.0), (9.0, 2.0, 45.0)] {
        let pose = scene.at_time(t).sensor_pose();
        assert!((pose.position_m - Vector3::new(0.0, y, 0.0)).norm() < 1e-12, "{t}: {:?}", pose.position_m);
        let (_, _, yaw) = pose.orientation.euler_angles();
        assert!((yaw.to_degrees() - yaw_deg).abs() < 1e-6, "{t}: {}", yaw.to_degrees());
    }
    let e = Scene::from_toml_str(&MOVING_SCENE.replace("time_s = 2.0", "time_s = -1.0")).unwrap_err().to_string();
    assert!(e.contains("trajectory.waypoint[1].time_s"), "{e}");
}

#[test]
fn channel_follows_the_pose_of_its_time() {
    let numerology = rascene_proto::numerology::OfdmNumerology::default();
    let geometry = rascene_proto::geometry::ArrayGeometry::default_for_wavelength(numerology.wavelength_m());
    let rf = RfParams { leakage_isolation_db: 300.0, impairments: Impairments::none(), ..Default::default() };
    let mut scene = Scene::from_toml_str(MOVING_SCENE).unwrap();
    // Only the point: the phase of the direct echo measures its distance from the pose.
    scene.rooms.clear();
    for t in [0.0, 0.8, 1.6] {
        let at = scene.at_time(t);
        let pose = at.sensor_pose();
        let target_in_sensor = pose.world_to_sensor(&Vector3::new(0.0, 4.0, 0.0));
        let channels = PairChannels::compute(&at, &geometry, &numerology, &rf);
        let h = channels.pair(5, 5);
        // Phase slope across neighbouring subcarriers: -2 pi spacing tau.
        let (i, j) = (100, 101);
        let slope = (h[j] * h[i].conj()).arg() as f64;
        let tau = -slope / (std::f64::consts::TAU * numerology.subcarrier_spacing_hz());
        let expected = ((target_in_sensor - Vector3::from(geometry.tx_elements_m[5])).norm()
            + (target_in_sensor - Vector3::from(geometry.rx_elements_m[5])).norm())
            / SPEED_OF_LIGHT_M_S;
        assert!((tau - expected).abs() < 1e-12, "t = {t}: {tau} vs {expected}");
    }
}

/// The range (m) of the strongest echo beyond 1 m in symbol 0 (pair 0, 0 of the one-hot
/// schedule) of a received burst, from Y/X.
fn strongest_range(rig: &Rig, tx: &[u8], rx: &[u8]) -> f64 {
    let n = &rig.numerology;
    let (fft, cp) = (n.fft_size, n.cyclic_prefix);
    let mut planner = rustfft::FftPlanner::<f32>::new();
    let forward = planner.plan_fft_forward(fft);
    let mut x = samples(tx)[cp..cp + fft].to_vec();
    let mut y = samples(rx)[cp..cp + fft].to_vec();
    forward.process(&mut x);
    forward.process(&mut y);
    let spacing = n.subcarrier_spacing_hz();
    let bins: Vec<(f64, rascene_proto::Complex64)> = (0..n.valid_subcarriers)
        .map(|i| {
            let bin = n.fft_bin(i);
            let h = y[bin] / x[bin];
            (n.subcarrier_offset(i) as f64 * spacing, rascene_proto::Complex64::new(h.re as f64, h.im as f64))
        })
        .collect();
    (1000..5000)
        .map(|mm| {
            let r = mm as f64 * 1e-3;
            let tau = 2.0 * r / SPEED_OF_LIGHT_M_S;
            let response: rascene_proto::Complex64 = bins
                .iter()
                .map(|(f, h)| h * rascene_proto::Complex64::from_polar(1.0, std::f64::consts::TAU * f * tau))
                .sum();
            (r, response.norm())
        })
        .fold((0.0, 0.0), |best, c| if c.1 > best.1 { c } else { best })
        .0
}

#[test]
fn board_simulates_every_frame_at_its_own_pose_and_keeps_its_ground_truth() {
    let mut scene = Scene::from_toml_str(MOVING_SCENE).unwrap();
    scene.rooms.clear();
    // Move fast enough that successive 100 ms frames differ by 5 cm.
    scene.trajectory.as_mut().unwrap().waypoints[1].orientation_xyzw = [0.0, 0.0, 0.0, 1.0];
    scene.trajectory.as_mut().unwrap().waypoints[1].time_s = 4.0;
    scene.trajectory.as_mut().unwrap().waypoints[1].position_m = [0.0, 2.0, 0.0];
    let config = SimConfig {
        pacing: Pacing::Fast,
        rf: RfParams { impairments: Impairments::none(), ..Default::default() },
        ..SimConfig::new(scene.clone())
    };
    let rig = Rig::new(config);
    rig.program_one_hot();
    let tx = fill_pattern_burst(&rig.numerology);
    rig.write_tx(&tx);
    rig.arm();
    rig.start(true);
    let mut seen = Vec::new();
    while seen.len() < 4 {
        rig.board.irq_wait(std::time::Duration::from_secs(10)).expect("a frame interrupt within 10 s");
        let status = rig.core(core::IRQ_STATUS);
        // The completed frame's latches: FRAME_COUNT and FRAME_TIMESTAMP follow the latest frame
        // start, which on a loaded machine may already be the next one.
        let frame = rig.core(core::DONE_FRAME_COUNT_LO) as u64;
        let timestamp_ns =
            rig.core(core::DONE_TIMESTAMP_LO) as u64 | ((rig.core(core::DONE_TIMESTAMP_HI) as u64) << 32);
        let rx = rig.read_rx();
        rig.set_core(core::IRQ_STATUS, status);
        rig.set_core(core::ERROR, rig.core(core::ERROR));
        rig.board.irq_enable(true);
        rig.set_core(core::WATCHDOG_KICK, core::WATCHDOG_KICK_MAGIC);
        rig.arm();
        // A loaded machine may let a frame start unarmed (an ERROR interrupt): skip it.
        if status & core::IRQ_FRAME_DONE != 0 {
            seen.push((frame, timestamp_ns, strongest_range(&rig, &tx, &rx)));
        }
    }
    for &(frame, timestamp_ns, range) in &seen {
        let truth = rig.board.ground_truth(frame).expect("recent frame has ground truth");
        let pose = scene.at_time(timestamp_ns as f64 * 1e-9).sensor_pose();
        assert_eq!(truth.hw_timestamp_ns, timestamp_ns);
        assert!((Vector3::from(truth.position_m) - pose.position_m).norm() < 1e-12);
        // The sensor moves 0.5 m/s toward the target at y = 4: the echo is at 4 - y(t).
        let expected = 4.0 - pose.position_m.y;
        println!(
            "frame {frame} at {timestamp_ns} ns: sensor y {:.3} m, echo at {range:.3} m (expected {expected:.3})",
            pose.position_m.y
        );
        assert!((range - expected).abs() < 0.02, "frame {frame}: {range} vs {expected}");
        // Depth straight ahead: the point has no extent, nothing else is there.
        assert!(truth.depth.at(60, 30).is_infinite());
    }
    assert!(seen.windows(2).all(|w| w[1].2 < w[0].2 - 0.02), "{seen:?}");
    assert!(rig.board.ground_truth(10_000).is_none());
}
