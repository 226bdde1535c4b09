//! `rascene-dataset build`: each environment of a collection (`hwsim dataset`) recorded from the
//! daemon on its simulated board, with the ground truth of every keyframe.
//!
//! Per environment, in this process: `rascened --sim --scene env-NN.toml` (fast pacing) and
//! `rascene record --topics window,scene` for the length of its trajectory, then the recording is
//! copied into `env-NN.mcap` with a `ground_truth` message for each window's reference keyframe
//! (`truth::from_scene`) and a `rascene.dataset` metadata record (the environment, its split and
//! its scene file).

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use rascene_cli::recording::{
    create_output, native_schema, record, recorder_name, NativeKind, ReadMode, RecordOptions, RecordSummary,
    RecordingReader, LAYOUT_SCHEMA_ENCODING, NATIVE_MESSAGE_ENCODING, PROFILE,
};
use rascene_dsp::fusion::FusionConfig;
use rascene_hwsim::scene::Scene;
use rascene_proto::ground_truth::{GroundTruthHeader, GROUND_TRUTH_TOPIC, SCHEMA_NAME};
use rascene_proto::layout::Described;
use rascene_proto::radio_frame::service_name;
use rascene_proto::window::WindowHeader;
use rascened::board::sim::{open_sim_board, SimPacing};
use rascened::config::DaemonConfig;
use rascened::daemon::{Daemon, RunLimits};
use serde::Deserialize;
use tracing::info;

use crate::truth::{self, TruthLayout};
use crate::{native_header, DatasetError};

/// The metadata record of a dataset recording.
pub const DATASET_METADATA_NAME: &str = "rascene.dataset";

/// `split.toml` of a collection (`hwsim dataset`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct Split {
    pub seed: u64,
    pub train: Vec<String>,
    pub test: Vec<String>,
}

impl Split {
    pub fn read(dir: &Path) -> Result<Split, DatasetError> {
        let path = dir.join("split.toml");
        let text = std::fs::read_to_string(&path).map_err(|source| DatasetError::Io { path: path.clone(), source })?;
        toml::from_str(&text).map_err(|e| DatasetError::Invalid(format!("{}: {e}", path.display())))
    }

    /// "train" or "test"; `None` for a name the split does not hold.
    pub fn of(&self, name: &str) -> Option<&'static str> {
        if self.train.iter().any(|n| n == name) {
            Some("train")
        } else if self.test.iter().any(|n| n == name) {
            Some("test")
        } else {
            None
        }
    }
}

#[derive(Debug, Clone)]
pub struct BuildOptions {
    /// The daemon's configuration (its `[sim] pacing` and `publish.service_prefix` are this
    /// tool's).
    pub config: DaemonConfig,
    /// Radio frames to record per environment; default: its trajectory's length and two.
    pub frames: Option<u64>,
    pub force: bool,
}

/// What one environment's recording holds.
#[derive(Debug, Clone, PartialEq)]
pub struct BuiltEnvironment {
    pub name: String,
    pub output: PathBuf,
    pub frames: u64,
    pub frames_lost: u64,
    pub windows: u64,
    pub truths: u64,
    pub seconds: f64,
}

/// Records environment `name` (its scene file `dir/name.toml`) into `dir/name.mcap`.
pub fn build_environment(dir: &Path, name: &str, options: &BuildOptions) -> Result<BuiltEnvironment, DatasetError> {
    let started = Instant::now();
    let scene_path = dir.join(format!("{name}.toml"));
    let scene_text =
        std::fs::read_to_string(&scene_path).map_err(|source| DatasetError::Io { path: scene_path.clone(), source })?;
    let scene = Scene::from_toml_str(&scene_text)
        .map_err(|e| DatasetError::Invalid(format!("{}: {e}", scene_path.display())))?;
    let output = dir.join(format!("{name}.mcap"));
    if output.exists() && !options.force {
        return Err(DatasetError::Invalid(format!("{} exists (--force to write it again)", output.display())));
    }
    let recorded = dir.join(format!(".{name}.recording.mcap"));
    let summary = record_environment(&scene, name, &recorded, options)?;
    let split = Split::read(dir).ok();
    let metadata = BTreeMap::from([
        ("environment".to_string(), name.to_string()),
        ("split".to_string(), split.as_ref().and_then(|s| s.of(name)).unwrap_or("").to_string()),
        ("seed".to_string(), split.as_ref().map_or(String::new(), |s| s.seed.to_string())),
        ("scene".to_string(), scene_text),
        ("truth_source".to_string(), "scene_geometry".to_string()),
        ("built_by".to_string(), recorder_name()),
    ]);
    let added = add_ground_truth(
        &recorded,
        &output,
        options.force,
        &options.config.outputs.scene,
        metadata,
        |stamp, layout| truth::from_scene(&scene, stamp, layout).map(Some),
    );
    // The intermediate recording goes whether or not the truth could be added.
    std::fs::remove_file(&recorded).map_err(|source| DatasetError::Io { path: recorded.clone(), source })?;
    let (windows, truths) = added?;
    let built = BuiltEnvironment {
        name: name.to_string(),
        output,
        frames: summary.frames,
        frames_lost: summary.frames_lost,
        windows,
        truths,
        seconds: started.elapsed().as_secs_f64(),
    };
    info!(
        environment = name,
        frames = built.frames,
        frames_lost = built.frames_lost,
        windows,
        truths,
        seconds = format!("{:.1}", built.seconds),
        "recorded"
    );
    Ok(built)
}

/// Records `scene` from the daemon on its simulated board (fast pacing) into `output`: the
/// keyframe windows and scenes of `options.frames` radio frames, by default the trajectory's
/// length.
pub fn record_environment(
    scene: &Scene,
    name: &str,
    output: &Path,
    options: &BuildOptions,
) -> Result<RecordSummary, DatasetError> {
    let mut config = options.config.clone();
    config.sim.pacing = SimPacing::Fast;
    config.publish.service_prefix = format!("rascene-dataset-{}-{name}", std::process::id());
    let trajectory_s = scene.trajectory.as_ref().and_then(|t| t.waypoints.last()).map_or(0.0, |w| w.time_s);
    // Through the trajectory's end (its last instant is a keyframe when the length is a multiple
    // of the keyframe period) and a frame more, in which that keyframe's scene, fused on a
    // thread of its own, is published.
    let frames = options.frames.unwrap_or_else(|| (trajectory_s * config.numerology.frame_rate_hz).round() as u64 + 2);
    let (setup, _board) = open_sim_board(&config, scene.clone())?;
    let daemon = Daemon::start(&config, setup, RunLimits::default())?;
    let record_options = RecordOptions {
        frames: Some(frames),
        topics: Some(vec![NativeKind::Window, NativeKind::Scene]),
        wait: Duration::from_secs(60),
        force: true,
        ..RecordOptions::new(&config.publish.service_prefix, output)
    };
    let summary = record(&record_options, &mut ())?;
    drop(daemon);
    Ok(summary)
}

/// Copies recording `input` into `output` (every message, channel, schema and metadata record)
/// and adds the ground truth of each window's reference keyframe, from `truth_of` (`None`: that
/// keyframe has none), on
/// `<prefix>/ground_truth`, and a [`DATASET_METADATA_NAME`] record. Returns (windows, truths).
pub fn add_ground_truth(
    input: &Path,
    output: &Path,
    force: bool,
    fusion: &FusionConfig,
    metadata: BTreeMap<String, String>,
    mut truth_of: impl FnMut(
        &rascene_proto::radio_frame::FrameStamp,
        &TruthLayout,
    ) -> Result<Option<truth::Truth>, DatasetError>,
) -> Result<(u64, u64), DatasetError> {
    let mut reader = RecordingReader::open(input, ReadMode::Strict)?;
    let file = create_output(output, force)?;
    let mcap_error = |source| DatasetError::Mcap { path: output.to_path_buf(), source };
    let mut writer = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile(PROFILE)
        .library(recorder_name())
        .create(BufWriter::new(file))
        .map_err(mcap_error)?;
    // (reference stamp, its window's layout, log time, the window's topic) per window.
    let mut references = Vec::new();
    let mut failure = None;
    reader.for_each_message(|message| {
        if let Err(e) = writer.write(message) {
            failure = Some(mcap_error(e));
            return Ok(ControlFlow::Break(()));
        }
        if message.channel.schema.as_ref().is_some_and(|s| s.name == NativeKind::Window.schema_name()) {
            if let Some(window) = native_header::<WindowHeader>(&message.data) {
                match TruthLayout::of_window(&window, fusion) {
                    Ok(layout) => {
                        references.push((window.stamp, layout, message.log_time, message.channel.topic.clone()))
                    }
                    Err(e) => {
                        failure = Some(e);
                        return Ok(ControlFlow::Break(()));
                    }
                }
            }
        }
        Ok(ControlFlow::Continue(()))
    })?;
    if let Some(e) = failure {
        return Err(e);
    }
    if references.is_empty() {
        drop(writer);
        let _ = std::fs::remove_file(output);
        return Err(DatasetError::Invalid(format!(
            "{}: no keyframe windows to give a ground truth (record `window`: rascene record --topics window,scene)",
            input.display()
        )));
    }
    for record in reader.metadata() {
        writer.write_metadata(record).map_err(mcap_error)?;
    }
    let windows = references.len() as u64;
    let mut truths = 0;
    if let Some((_, _, _, window_topic)) = references.first() {
        let prefix = window_topic.rsplit_once('/').map_or("", |(p, _)| p);
        let topic = service_name(prefix, GROUND_TRUTH_TOPIC);
        let schema = native_schema(GroundTruthHeader::layout(), serde_json::json!("f32"), true);
        let schema_id =
            writer.add_schema(SCHEMA_NAME, LAYOUT_SCHEMA_ENCODING, schema.as_bytes()).map_err(mcap_error)?;
        let channel_metadata =
            BTreeMap::from([("header_type".to_string(), GroundTruthHeader::layout().type_name.to_string())]);
        let channel =
            writer.add_channel(schema_id, &topic, NATIVE_MESSAGE_ENCODING, &channel_metadata).map_err(mcap_error)?;
        let mut done = std::collections::BTreeSet::new();
        for (stamp, layout, log_time, _) in &references {
            if !done.insert(stamp.sequence) {
                continue;
            }
            let Some(truth) = truth_of(stamp, layout)? else { continue };
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: truths as u32,
                log_time: *log_time,
                publish_time: stamp.sys_timestamp_ns,
            };
            writer.write_to_known_channel(&header, &truth.to_bytes()).map_err(mcap_error)?;
            truths += 1;
        }
    }
    writer
        .write_metadata(&mcap::records::Metadata { name: DATASET_METADATA_NAME.to_string(), metadata })
        .map_err(mcap_error)?;
    writer.finish().map_err(mcap_error)?;
    Ok((windows, truths))
}
