//! `rascene-dataset`: record a collection of simulated environments with their ground truth,
//! and evaluate the fused scene on it with the seed's metrics.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use rascene_dataset::build::{build_environment, BuildOptions, Split};
use rascene_dataset::evaluate::{evaluate_recording, EvaluateOptions, Predictions, Report, TruthKind};
use rascene_dataset::lidar::{add_lidar_truth, read_scans, Extrinsic, LidarTruthOptions};
use rascene_dataset::DatasetError;
use rascened::config::DaemonConfig;
use tracing::info;

/// Rascene datasets: record a collection of environments (`hwsim dataset`) from the daemon on its
/// simulated board with every keyframe's ground truth, and evaluate the fused 3D scene on it
/// (depth AbsRel, MAE, RMSE; Chamfer distance) with 1 to 5 frames and perturbed poses.
#[derive(Parser, Debug)]
#[command(name = "rascene-dataset", version = rascened::version::long())]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Record each environment DIR/env-NN.toml (written by `hwsim dataset`) into DIR/env-NN.mcap:
    /// its keyframe windows and scenes, and the ground truth of every window's reference keyframe
    /// (depth map, visible occupancy, an OS0-128's points).
    Build(BuildArgs),
    /// The seed's metrics of the scene fused from each recorded window against its ground truth:
    /// per environment and averaged, with N = 1, 2, 3, 5 frames and with perturbed poses.
    Evaluate(EvaluateArgs),
    /// Real data: write RECORDING (a `rascene record` with `window`) again as a dataset recording
    /// whose ground truth comes from a LiDAR recorded beside the sensor (an MCAP of
    /// foxglove.PointCloud or ROS 2 sensor_msgs/msg/PointCloud2, on the same clock), the scan
    /// nearest each window's reference keyframe carried into the sensor frame by the extrinsic.
    LidarTruth(LidarTruthArgs),
}

#[derive(Args, Debug)]
struct LidarTruthArgs {
    /// The rascene recording (its keyframe windows).
    recording: PathBuf,
    /// The LiDAR's MCAP (foxglove.PointCloud or sensor_msgs/msg/PointCloud2 messages).
    #[arg(long, value_name = "FILE")]
    lidar: PathBuf,
    /// The point cloud topic, if the LiDAR's file has several.
    #[arg(long)]
    topic: Option<String>,
    /// The LiDAR's pose in the sensor frame (x right, y boresight, z up): x,y,z,qx,qy,qz,qw in
    /// m and a unit quaternion (LiDAR axes to sensor axes).
    #[arg(long, allow_hyphen_values = true)]
    extrinsic: String,
    /// The largest |scan time - keyframe time| accepted, ms; keyframes farther from every scan
    /// get no truth.
    #[arg(long, default_value_t = 50.0)]
    max_offset_ms: f64,
    /// The dataset recording to write.
    #[arg(short, long, value_name = "FILE")]
    output: PathBuf,
    /// Overwrite --output if it exists.
    #[arg(long)]
    force: bool,
    /// The daemon's configuration whose `[outputs.scene]` rays the depth map follows; default:
    /// the built-in one.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
}

#[derive(Args, Debug)]
struct BuildArgs {
    /// The collection's directory (env-NN.toml and split.toml, from `hwsim dataset`).
    dir: PathBuf,
    /// Only these environments (comma-separated names, e.g. env-03,env-07); default: every one
    /// in split.toml.
    #[arg(long, value_delimiter = ',')]
    only: Vec<String>,
    /// The daemon's configuration (TOML, as rascened's); default: the built-in one.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Radio frames per environment; default: its trajectory's length at the frame rate, and two.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    frames: Option<u64>,
    /// Write env-NN.mcap again where it exists.
    #[arg(long)]
    force: bool,
}

#[derive(Args, Debug)]
struct EvaluateArgs {
    /// A collection's directory (its split.toml chooses the recordings) or dataset recordings.
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// With a directory: the environments of this split.
    #[arg(long, value_enum, default_value_t = SplitChoice::Test)]
    split: SplitChoice,
    /// What the metrics compare with.
    #[arg(long, value_enum, default_value_t = TruthKind::Recorded)]
    truth: TruthKind,
    /// What is scored: every window fused again here (1, 2, 3, 5 frames and the perturbations),
    /// or the recording's own scenes (the daemon's live fusion, or a network's output written
    /// in the scene's layout) of the full windows.
    #[arg(long, value_enum, default_value_t = Predictions::Fused)]
    predictions: Predictions,
    /// The daemon's configuration whose `[outputs.scene]` fuses the windows; default: the
    /// built-in one.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Also write the full report (every environment, condition and breakdown) as JSON.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum SplitChoice {
    Train,
    Test,
    All,
}

fn main() -> ExitCode {
    let filter = tracing_subscriber::EnvFilter::try_from_env("RASCENE_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("rascene_dataset=info,warn"));
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Build(args) => build(args),
        Command::Evaluate(args) => evaluate(args),
        Command::LidarTruth(args) => lidar_truth(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("rascene-dataset: {e}");
            ExitCode::FAILURE
        }
    }
}

fn daemon_config(path: Option<&Path>) -> Result<DaemonConfig, DatasetError> {
    Ok(match path {
        Some(p) => DaemonConfig::from_path(p)?,
        None => DaemonConfig::default(),
    })
}

fn build(args: BuildArgs) -> Result<(), DatasetError> {
    let split = Split::read(&args.dir)?;
    let names: Vec<String> = if args.only.is_empty() {
        let mut all: Vec<String> = split.train.iter().chain(&split.test).cloned().collect();
        all.sort();
        all
    } else {
        for name in &args.only {
            if split.of(name).is_none() {
                return Err(DatasetError::Invalid(format!(
                    "--only {name}: not an environment of {} ({} train, {} test)",
                    args.dir.join("split.toml").display(),
                    split.train.len(),
                    split.test.len()
                )));
            }
        }
        args.only.clone()
    };
    let options =
        BuildOptions { config: daemon_config(args.config.as_deref())?, frames: args.frames, force: args.force };
    for name in &names {
        let built = build_environment(&args.dir, name, &options)?;
        println!(
            "{}: {} frames ({} lost), {} windows, {} ground truths, {:.0} s",
            built.output.display(),
            built.frames,
            built.frames_lost,
            built.windows,
            built.truths,
            built.seconds
        );
    }
    Ok(())
}

fn evaluate(args: EvaluateArgs) -> Result<(), DatasetError> {
    let mut recordings = Vec::new();
    for input in &args.inputs {
        if input.is_dir() {
            let split = Split::read(input)?;
            let names: Vec<&String> = match args.split {
                SplitChoice::Train => split.train.iter().collect(),
                SplitChoice::Test => split.test.iter().collect(),
                SplitChoice::All => split.train.iter().chain(&split.test).collect(),
            };
            let mut paths: Vec<PathBuf> = names.iter().map(|n| input.join(format!("{n}.mcap"))).collect();
            paths.sort();
            if let Some(missing) = paths.iter().find(|p| !p.exists()) {
                return Err(DatasetError::Invalid(format!(
                    "{} is not recorded (`rascene-dataset build {}`)",
                    missing.display(),
                    input.display()
                )));
            }
            recordings.extend(paths);
        } else {
            recordings.push(input.clone());
        }
    }
    let config = daemon_config(args.config.as_deref())?;
    let options = match args.predictions {
        Predictions::Fused => EvaluateOptions::default(),
        Predictions::Recorded => EvaluateOptions::recorded_scenes(args.truth, config.outputs.window.frames),
    };
    let options = EvaluateOptions { fusion: config.outputs.scene.clone(), truth: args.truth, ..options };
    let mut environments = Vec::new();
    for path in &recordings {
        let result = evaluate_recording(path, &options)?;
        info!(environment = %result.name, windows = result.windows, skipped = ?result.skipped, "evaluated");
        environments.push(result);
    }
    let report = Report::new(&options, environments);
    print!("{}", report.table());
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&report).expect("the report serialises");
        std::fs::write(path, text).map_err(|source| DatasetError::Io { path: path.clone(), source })?;
    }
    Ok(())
}

fn lidar_truth(args: LidarTruthArgs) -> Result<(), DatasetError> {
    let extrinsic = Extrinsic::parse(&args.extrinsic)?;
    if !(0.0..=10_000.0).contains(&args.max_offset_ms) {
        return Err(DatasetError::Invalid(format!("--max-offset-ms {}: accepted 0 to 10000 ms", args.max_offset_ms)));
    }
    let config = daemon_config(args.config.as_deref())?;
    let scans = read_scans(&args.lidar, args.topic.as_deref())?;
    let metadata = std::collections::BTreeMap::from([
        ("truth_source".to_string(), "lidar".to_string()),
        ("lidar".to_string(), args.lidar.display().to_string()),
        ("extrinsic".to_string(), args.extrinsic.clone()),
        ("built_by".to_string(), rascene_cli::recording::recorder_name()),
    ]);
    let options = LidarTruthOptions {
        scans: &scans,
        extrinsic,
        max_offset_ns: (args.max_offset_ms * 1e6) as u64,
        fusion: &config.outputs.scene,
    };
    let summary = add_lidar_truth(&args.recording, &args.output, args.force, &options, metadata)?;
    println!(
        "{}: {} windows, {} ground truths from {} scans ({} keyframes without a scan within {} ms; largest offset {:.1} ms)",
        args.output.display(),
        summary.windows,
        summary.truths,
        scans.len(),
        summary.unmatched,
        args.max_offset_ms,
        summary.largest_offset_ns as f64 * 1e-6
    );
    Ok(())
}
