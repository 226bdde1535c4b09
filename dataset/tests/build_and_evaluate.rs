//! A dataset environment recorded from the daemon on its simulated board, its ground truth, and
//! the evaluation: once against the scene's true geometry, and once against a truth that is the
//! 5-frame fusion itself, which the evaluation must score as exact (and nothing else as exact);
//! then from a LiDAR recorded beside the sensor, real data's path.

use std::collections::BTreeMap;

use foxglove::messages::packed_element_field::NumericType;
use foxglove::messages::{PackedElementField, PointCloud, Timestamp};
use foxglove::Encode;
use nalgebra::{Isometry3, Translation3, Vector3};
use rascene_dataset::build::{add_ground_truth, record_environment, BuildOptions};
use rascene_dataset::evaluate::{evaluate_recording, read, DatasetRecording, EvaluateOptions, TruthKind};
use rascene_dataset::lidar::{
    add_lidar_truth, read_scans, Extrinsic, LidarTruthOptions, PointCloud2, RosHeader, RosPointField, RosTime,
    POINT_CLOUD2_SCHEMA,
};
use rascene_dataset::truth::{self, TruthLayout};
use rascene_dsp::fusion::{FusionConfig, SceneFusion};
use rascene_hwsim::dataset::DatasetSpec;
use rascene_hwsim::ground_truth::{lidar_scan, FieldOfView, LidarModel};
use rascene_hwsim::motion::Pose;
use rascene_hwsim::scene::Scene;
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
    assert_eq!(summary.frames, 102, "the trajectory's 10 s at 10 frames/s, both ends, and one more");

    // Against the simulated scene's geometry.
    let fusion = FusionConfig::default();
    let with_truth = scratch.path().join("env-00.mcap");
    let (windows, truths) =
        add_ground_truth(&recorded, &with_truth, false, &fusion, BTreeMap::new(), |stamp, layout| {
            truth::from_scene(&environment.scene, stamp, layout).map(Some)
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

    // The scenes the daemon fused live score as this evaluation's own 5-frame fusion: the same
    // library, the same windows. (Over the windows whose scene was recorded: the last one may
    // be published after the recording's last frame.)
    let recorded_dataset = read(&recorded).unwrap();
    let with_scenes = scratch.path().join("with-scenes.mcap");
    add_ground_truth(&recorded, &with_scenes, false, &fusion, BTreeMap::new(), |stamp, layout| match recorded_dataset
        .scenes
        .contains_key(&stamp.sequence)
    {
        true => truth::from_scene(&environment.scene, stamp, layout).map(Some),
        false => Ok(None),
    })
    .unwrap();
    let fused_again = evaluate_recording(&with_scenes, &EvaluateOptions::default()).unwrap();
    let live = evaluate_recording(&with_scenes, &EvaluateOptions::recorded_scenes(TruthKind::Recorded, 5)).unwrap();
    assert!(live.windows >= 1 && live.windows == fused_again.windows, "{:?}", live.skipped);
    let (ours, theirs) = (fused_again.summary(3), live.summary(0));
    assert_eq!(ours.depth, theirs.depth, "the depth maps agree ray for ray");
    assert_eq!(ours.occupied_voxels_per_scene, theirs.occupied_voxels_per_scene);
    assert!((ours.chamfer_m - theirs.chamfer_m).abs() < 1e-5, "{ours:?}\n{theirs:?}");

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
        layout.truth(*stamp, source::SCENE_GEOMETRY, scene.depth_m, &occupancy, &[]).map(Some)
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

    // Real data's path, on a LiDAR synthesised beside the sensor: 5 cm right, 8 cm behind and
    // 12 cm above it, turned 90 deg (its +y along the sensor's -x), each scan stamped 7 ms after
    // the keyframe on the shared clock, recorded on its own as foxglove.PointCloud.
    let extrinsic = Extrinsic::parse("0.05,-0.08,0.12,0,0,0.7071068,0.7071068").unwrap();
    let lidar_path = scratch.path().join("lidar.mcap");
    write_lidar_recording(&lidar_path, &environment.scene, &dataset, &extrinsic, 7_000_000, Format::Foxglove);
    let scans = read_scans(&lidar_path, None).unwrap();
    assert_eq!(scans.len() as u64, truths);
    // The same scans as ROS 2 records them (sensor_msgs/msg/PointCloud2 in CDR) read alike.
    let ros_path = scratch.path().join("lidar-ros.mcap");
    write_lidar_recording(&ros_path, &environment.scene, &dataset, &extrinsic, 7_000_000, Format::Ros2);
    assert_eq!(read_scans(&ros_path, Some("/ouster/points")).unwrap(), scans);
    let from_lidar = scratch.path().join("from-lidar.mcap");
    let options = LidarTruthOptions { scans: &scans, extrinsic, max_offset_ns: 50_000_000, fusion: &fusion };
    let summary = add_lidar_truth(&recorded, &from_lidar, false, &options, BTreeMap::new()).unwrap();
    assert_eq!((summary.truths, summary.unmatched, summary.largest_offset_ns), (truths, 0, 7_000_000));
    let lidar_dataset = read(&from_lidar).unwrap();
    for (window, _) in &dataset.windows {
        let exact = &dataset.truths[&window.stamp.sequence];
        let lidar = &lidar_dataset.truths[&window.stamp.sequence];
        assert_eq!(lidar.header.source, source::LIDAR);
        assert_eq!(lidar.header.stamp, window.stamp, "a real truth carries the keyframe's own stamp and pose");
        // Carried through the extrinsic, the LiDAR's ranges are the scene's, seen from the
        // sensor: they differ only where the two viewpoints, 15 cm apart, see different
        // surfaces, and on glass, which the LiDAR sees through.
        let mut errors: Vec<f32> = exact
            .header
            .depth_map(&exact.payload)
            .iter()
            .zip(lidar.header.depth_map(&lidar.payload))
            .filter(|(e, l)| e.is_finite() && l.is_finite())
            .map(|(e, l)| (e - l).abs())
            .collect();
        assert!(errors.len() > 3000, "keyframe {}: {} rays in both", window.stamp.sequence, errors.len());
        errors.sort_by(f32::total_cmp);
        let median = errors[errors.len() / 2];
        assert!(median < 0.03, "keyframe {}: median depth difference {median} m", window.stamp.sequence);
    }
    let on_lidar = evaluate_recording(&from_lidar, &EvaluateOptions::default()).unwrap();
    assert_eq!(on_lidar.windows, evaluated.windows);

    // A recording without windows (the LiDAR's own) has nothing to give a truth: refused, and
    // nothing is left behind.
    let nothing = scratch.path().join("nothing.mcap");
    let e = add_lidar_truth(&lidar_path, &nothing, false, &options, BTreeMap::new()).unwrap_err().to_string();
    assert!(e.contains("no keyframe windows") && e.contains("--topics window"), "{e}");
    assert!(!nothing.exists());
}

#[derive(Clone, Copy, PartialEq)]
enum Format {
    Foxglove,
    Ros2,
}

/// A LiDAR's recording of `scene` at each window's reference keyframe: an OS0-128 at the
/// sensor's pose carried by `extrinsic`, its returns in its own frame, stamped `delay_ns` after
/// the keyframe, as foxglove.PointCloud or as ROS 2 records sensor_msgs/msg/PointCloud2.
fn write_lidar_recording(
    path: &std::path::Path,
    scene: &Scene,
    dataset: &DatasetRecording,
    extrinsic: &Extrinsic,
    delay_ns: u64,
    format: Format,
) {
    let mut writer =
        mcap::WriteOptions::new().create(std::io::BufWriter::new(std::fs::File::create(path).unwrap())).unwrap();
    let channel = match format {
        Format::Foxglove => {
            let schema = PointCloud::get_schema().unwrap();
            let schema_id = writer.add_schema(&schema.name, &schema.encoding, &schema.data).unwrap();
            writer.add_channel(schema_id, "/ouster/points", &PointCloud::get_message_encoding(), &BTreeMap::new())
        }
        Format::Ros2 => {
            let definition = "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\n\
                              bool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n";
            let schema_id = writer.add_schema(POINT_CLOUD2_SCHEMA, "ros2msg", definition.as_bytes()).unwrap();
            writer.add_channel(schema_id, "/ouster/points", "cdr", &BTreeMap::new())
        }
    }
    .unwrap();
    let everywhere = FieldOfView { azimuth_deg: [-180.0, 180.0], elevation_deg: [-45.0, 45.0], resolution_deg: 1.0 };
    for (n, (window, _)) in dataset.windows.iter().enumerate() {
        let sensor = scene.sensor_pose_at(window.stamp.hw_timestamp_ns as f64 * 1e-9);
        let world_from_sensor = Isometry3::from_parts(Translation3::from(sensor.position_m), sensor.orientation);
        let world_from_lidar = world_from_sensor * extrinsic.sensor_from_lidar;
        let lidar = Pose { position_m: world_from_lidar.translation.vector, orientation: world_from_lidar.rotation };
        let points = lidar_scan(scene, &lidar, &LidarModel::os0_128(), &everywhere);
        let data: Vec<u8> = points.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
        let time = window.stamp.sys_timestamp_ns + delay_ns;
        let (sec, nsec) = ((time / 1_000_000_000) as u32, (time % 1_000_000_000) as u32);
        let bytes = match format {
            Format::Foxglove => {
                let field = |name: &str, offset| PackedElementField {
                    name: name.into(),
                    offset,
                    r#type: NumericType::Float32 as i32,
                };
                let cloud = PointCloud {
                    timestamp: Some(Timestamp::new(sec, nsec)),
                    frame_id: "os_lidar".into(),
                    pose: None,
                    point_stride: 12,
                    fields: vec![field("x", 0), field("y", 4), field("z", 8)],
                    data: data.into(),
                };
                let mut bytes = Vec::new();
                cloud.encode(&mut bytes).unwrap();
                bytes
            }
            Format::Ros2 => {
                let field = |name: &str, offset| RosPointField {
                    name: name.into(),
                    offset,
                    datatype: RosPointField::FLOAT32,
                    count: 1,
                };
                let cloud = PointCloud2 {
                    header: RosHeader {
                        stamp: RosTime { sec: sec as i32, nanosec: nsec },
                        frame_id: "os_lidar".into(),
                    },
                    height: 1,
                    width: points.len() as u32,
                    fields: vec![field("x", 0), field("y", 4), field("z", 8)],
                    is_bigendian: false,
                    point_step: 12,
                    row_step: 12 * points.len() as u32,
                    data,
                    is_dense: true,
                };
                cdr::serialize::<_, _, cdr::CdrLe>(&cloud, cdr::Infinite).unwrap()
            }
        };
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: n as u32,
            log_time: time,
            publish_time: time,
        };
        writer.write_to_known_channel(&header, &bytes).unwrap();
    }
    writer.finish().unwrap();
}
