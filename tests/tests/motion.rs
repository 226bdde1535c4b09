//! A moving sensor: every frame is simulated at the true pose of its own timestamp, and the
//! published header carries that pose.

use std::time::Duration;

use rascene_hwsim::Scene;
use rascene_proto::radio_frame::FLAG_POSE_VALID;
use rascene_tests::{start_sim_daemon, test_config, FrameSubscriber};
use rascened::daemon::RunLimits;

const SPEED_M_S: f64 = 0.5;
const TARGET_Y_M: f64 = 4.0;

#[test]
fn headers_carry_the_true_pose_and_the_target_range_follows_it() {
    let scene = Scene::from_toml_str(&format!(
        "[[point]]\nposition_m = [0.0, {TARGET_Y_M}, 0.0]\nrcs_dbsm = 10.0\n\n\
         [trajectory]\nstart_m = [0.0, 0.0, 0.0]\nvelocity_m_s = [0.0, {SPEED_M_S}, 0.0]\n"
    ))
    .expect("scene");
    let config = test_config("motion");
    let sim = start_sim_daemon(config.clone(), scene, RunLimits::default());
    let frames = FrameSubscriber::open(&config.publish.service_prefix).receive(8, Duration::from_secs(60));
    drop(sim);
    for f in &frames {
        let h = &f.header;
        assert_ne!(h.stamp.flags & FLAG_POSE_VALID, 0, "the simulator knows the pose");
        let t = h.stamp.hw_timestamp_ns as f64 * 1e-9;
        let expected_y = SPEED_M_S * t;
        assert!(
            (h.stamp.position_m[1] - expected_y).abs() < 1e-6,
            "frame {}: y {} vs {expected_y}",
            h.stamp.sequence,
            h.stamp.position_m[1]
        );
        assert!(h.stamp.position_m[0].abs() < 1e-9 && h.stamp.position_m[2].abs() < 1e-9);
        assert!((h.stamp.orientation_xyzw[3] - 1.0).abs() < 1e-9, "no rotation: {:?}", h.stamp.orientation_xyzw);
        let c = f.strongest_beyond(1.0);
        let expected_range = TARGET_Y_M - expected_y;
        assert!(
            (c.range_m - expected_range).abs() <= h.range_step_m as f64,
            "frame {}: target at {:.3} m, expected {expected_range:.3} m",
            h.stamp.sequence,
            c.range_m
        );
    }
    let travelled = frames.last().unwrap().header.stamp.position_m[1] - frames[0].header.stamp.position_m[1];
    assert!(travelled > 0.3, "the sensor moved {travelled:.3} m over the frames");
}
