//! A dataset environment recorded from the daemon on its simulated board, its ground truth, and
//! the evaluation: once against the scene's true geometry, and once against a truth that is the
//! 5-frame fusion itself, which the evaluation must score as exact (and nothing else as exact).

use std::collections::BTreeMap;

use nalgebra::Vector3;
use rascene_dataset::build::{add_ground_truth, record_environment, BuildOptions};
use rascene_dataset::evaluate::{evaluate_recording, read, EvaluateOptions};
use rascene_dataset::truth::{self, TruthLayout};
use rascene_dsp::fusion::{FusionConfig, SceneFusion};
use rascene_hwsim::dataset::DatasetSpec;
use rascene_proto::ground_truth::source;
use rascened::config::DaemonConfig;

#[test]
fn an_environment_is_recorded_with_its_truth_and_the_fusion_is_scored_against_it() {
    let scratch = tempfile::tempdir().unwrap();
    // The first environment of the default collection, 10 s of its hand-cart path: keyframes at
    // 0, 2, ... 10 s, so two windows of 5.
    let spec = DatasetSpec { duration_s: 10.0, ..DatasetSpec::default() };
    let environment = spec.environment(0);
    let options = BuildOptions { config: DaemonConfig::default(), frames: None, force: false };
    let recorded = scratch.path().join("recorded.mcap");
    let summary = record_environment(&environment.scene, "env-00", &recorded, &options).unwrap();
    assert_eq!(summary.frames, 101, "the trajectory's 10 s at 10 frames/s, both ends");

    // Against the simulated scene's geometry.
    let fusion = FusionConfig::default();
    let with_truth = scratch.path().join("env-00.mcap");
    let (windows, truths) =
        add_ground_truth(&recorded, &with_truth, false, &fusion, BTreeMap::new(), |stamp, layout| {
            truth::from_scene(&environment.scene, stamp, layout)
        })
        .unwrap();
    assert!(windows >= 5, "{windows} windows");
    assert_eq!(truths, windows, "one truth per window's reference keyframe");
    let dataset = read(&with_truth).unwrap();
    assert_eq!(dataset.truths.len() as u64, truths);
    for (window, _) in &dataset.windows {
        let truth = &dataset.truths[&window.stamp.sequence];
        assert_eq!(truth.header.source, source::SCENE_GEOMETRY);
        assert_eq!(truth.header.stamp.hw_timestamp_ns, window.stamp.hw_timestamp_ns);
        // The simulator's pose source reports the true pose: the window's and the truth's agree.
        let offset = Vector3::from(window.stamp.position_m) - Vector3::from(truth.header.stamp.position_m);
        assert!(offset.norm() < 1e-6, "keyframe {}: poses {offset} m apart", window.stamp.sequence);
        assert!(truth.header.points > 1000, "the LiDAR ranged the room: {} points", truth.header.points);
        assert!(truth.header.depth_valid > 7000, "the room closes every ray: {}", truth.header.depth_valid);
    }
    let evaluated = evaluate_recording(&with_truth, &EvaluateOptions::default()).unwrap();
    assert!((2..=3).contains(&evaluated.windows), "the full windows; skipped: {:?}", evaluated.skipped);
    assert!((evaluated.diagonal_m - 11.52).abs() < 1e-5, "7.68 x 7.68 x 3.84 m: {}", evaluated.diagonal_m);
    let five = evaluated.summary(3);
    eprintln!("5 frames against the scene: {five:?}");
    // The array's blur and the clutter bound how close the classical scene comes; a truth in
    // another frame than the scene's (the world's, say) would be metres off.
    assert!(five.depth.coverage > 0.8, "{five:?}");
    assert!(five.depth.mae_m < 1.2 && five.depth.abs_rel < 0.4, "{five:?}");
    assert!(five.chamfer_m < 0.8, "{five:?}");

    // Against the 5-frame fusion itself: exact at 5 frames on true poses, and only there.
    let self_truth = scratch.path().join("self.mcap");
    let by_sequence: BTreeMap<u64, (rascene_proto::window::WindowHeader, Vec<f32>)> =
        read(&recorded).unwrap().windows.into_iter().map(|(h, p)| (h.stamp.sequence, (h, p))).collect();
    add_ground_truth(&recorded, &self_truth, false, &fusion, BTreeMap::new(), |stamp, layout: &TruthLayout| {
        let (window, payload) = &by_sequence[&stamp.sequence];
        let grid = truth::window_grid(window)?;
        let mut fused = SceneFusion::new(&fusion, &grid)?;
        fused.fuse_window(window, payload);
        let scene = fused.scene();
        let occupancy: Vec<f32> = scene.occupied.iter().map(|&o| f32::from(o)).collect();
        layout.truth(*stamp, source::SCENE_GEOMETRY, scene.depth_m, &occupancy, &[])
    })
    .unwrap();
    let scored = evaluate_recording(&self_truth, &EvaluateOptions::default()).unwrap();
    let options = EvaluateOptions::default();
    for (c, condition) in options.conditions.iter().enumerate() {
        let s = scored.summary(c);
        eprintln!("{}: {s:?}", condition.name);
        let exact = condition.frames == 5 && condition.perturbation.is_none();
        if exact {
            assert_eq!((s.depth.abs_rel, s.depth.mae_m, s.depth.coverage), (0.0, 0.0, 1.0));
            // The truth's voxel centres are f32, the fusion's f64.
            assert!(s.chamfer_m < 1e-5, "{s:?}");
        } else if condition.perturbation.is_some_and(|p| p.rotation_deg[0] >= 10.0) || condition.frames == 1 {
            assert!(s.chamfer_m > 0.0 && s.depth.mae_m > 0.0, "{}: {s:?}", condition.name);
        }
    }
}
