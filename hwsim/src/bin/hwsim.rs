//! `hwsim`: the simulated Rascene board as a separate process.
//!
//! `hwsim serve --dir DIR` emulates the board's Linux interfaces under DIR (see
//! `rascene_hwsim::serve`), prints `ready` on stdout once everything listens, serves until
//! SIGTERM or SIGINT, then removes DIR's contents.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use nix::sys::signal::{SigSet, Signal};
use rascene_hwsim::dataset::{DatasetSpec, Split};
use rascene_hwsim::serve::{EmulatedBoard, ServeFileConfig};
use rascene_hwsim::Pacing;
use tracing::{error, info};

#[derive(Parser, Debug)]
#[command(name = "hwsim", version, about = "The simulated Rascene board (RFSoC + Sivers 60 GHz array)")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Serve the board under DIR as UIO, u-dma-buf and spidev stand-ins; run
    /// `rascened --config DIR/rascened.toml` against it.
    Serve(ServeArgs),
    /// Write a synthetic collection's environments (rooms, furniture, hand-cart trajectories)
    /// as scene files under DIR, `env-NN.toml`, and their split as `split.toml`; run each with
    /// `rascened --sim --scene DIR/env-NN.toml`.
    Dataset(DatasetArgs),
}

#[derive(Args, Debug)]
struct DatasetArgs {
    /// Directory to write to; created if absent.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// The collection's seed: the same seed writes the same environments.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Environments in all.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..=1000))]
    environments: u64,
    /// Of them, the unseen ones to test on.
    #[arg(long, default_value_t = 8)]
    test_environments: u64,
    /// Length of each trajectory, s.
    #[arg(long, default_value_t = 40.0)]
    duration_s: f64,
}

#[derive(Args, Debug)]
struct ServeArgs {
    /// Directory of the emulated tree; created if absent, must be empty; emptied on exit.
    #[arg(long, value_name = "DIR")]
    dir: PathBuf,
    /// Scene file (TOML); overrides `scene` of --config; default: the furnished room.
    #[arg(long, value_name = "FILE")]
    scene: Option<PathBuf>,
    /// Frame pacing (overrides `pacing` of --config): real-time, or fast (as soon as both DMA
    /// channels are armed).
    #[arg(long, value_name = "MODE")]
    pacing: Option<PacingArg>,
    /// Configuration file (TOML): `scene`, `pacing` ("real_time" or "fast"), `[rf]` as the
    /// daemon's `[sim.rf]` and `[peer]` as its `[sim.peer]` (a payload receiver).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum PacingArg {
    RealTime,
    Fast,
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    let result = match Cli::parse().command {
        Command::Serve(args) => serve(args),
        Command::Dataset(args) => dataset(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            error!("{message}");
            ExitCode::FAILURE
        }
    }
}

fn serve(args: ServeArgs) -> Result<(), String> {
    // Blocked before any thread starts, so every thread inherits the mask and the signals wait
    // for `wait` below instead of killing the process before it cleans up.
    let mut signals = SigSet::empty();
    signals.add(Signal::SIGTERM);
    signals.add(Signal::SIGINT);
    signals.thread_block().map_err(|e| format!("cannot block SIGTERM and SIGINT: {e}"))?;

    let mut file = match &args.config {
        Some(path) => ServeFileConfig::from_path(path).map_err(|e| e.to_string())?,
        None => ServeFileConfig::default(),
    };
    if let Some(scene) = args.scene {
        file.scene = Some(scene);
    }
    let mut sim = file.sim_config().map_err(|e| e.to_string())?;
    if let Some(pacing) = args.pacing {
        sim.pacing = match pacing {
            PacingArg::RealTime => Pacing::RealTime,
            PacingArg::Fast => Pacing::Fast,
        };
    }
    info!(points = sim.scene.points.len(), planes = sim.scene.planes.len(), pacing = ?sim.pacing, "simulated board");
    let served = EmulatedBoard::create(&args.dir, sim).map_err(|e| e.to_string())?;

    let announced = {
        let mut stdout = std::io::stdout().lock();
        writeln!(stdout, "ready").and_then(|()| stdout.flush())
    };
    let result = match announced {
        Ok(()) => {
            info!(config = %served.layout().daemon_config().display(), "ready; SIGTERM or SIGINT stops");
            match signals.wait() {
                Ok(signal) => {
                    info!("{signal:?}: stopping");
                    Ok(())
                }
                Err(e) => Err(format!("waiting for SIGTERM or SIGINT failed: {e}")),
            }
        }
        Err(e) => Err(format!("cannot announce readiness on stdout: {e}")),
    };
    served.remove_files().map_err(|e| format!("cannot remove the contents of {}: {e}", args.dir.display()))?;
    result
}

fn dataset(args: DatasetArgs) -> Result<(), String> {
    if args.test_environments > args.environments {
        return Err(format!(
            "--test-environments {}: at most --environments ({})",
            args.test_environments, args.environments
        ));
    }
    if !(1.0..=3600.0).contains(&args.duration_s) {
        return Err(format!("--duration-s {}: accepted 1 to 3600 s", args.duration_s));
    }
    let spec = DatasetSpec {
        seed: args.seed,
        environments: args.environments as usize,
        test_environments: args.test_environments as usize,
        duration_s: args.duration_s,
        ..DatasetSpec::default()
    };
    std::fs::create_dir_all(&args.out).map_err(|e| format!("{}: {e}", args.out.display()))?;
    let (mut train, mut test) = (Vec::new(), Vec::new());
    for index in 0..spec.environments {
        let environment = spec.environment(index);
        let name = format!("env-{index:02}");
        let text = toml::to_string(&environment.scene).map_err(|e| format!("{name}: {e}"))?;
        let path = args.out.join(format!("{name}.toml"));
        let header = format!(
            "# {name} of the collection of seed {} ({} split): room {:.2} x {:.2} x {:.2} m, {} boxes, {} spheres, \
             {} corner reflectors, a {:.0} s hand-cart trajectory. Written by `hwsim dataset`.\n",
            spec.seed,
            environment.split.name(),
            environment.room_max_m[0] - environment.room_min_m[0],
            environment.room_max_m[1] - environment.room_min_m[1],
            environment.room_max_m[2] - environment.room_min_m[2],
            environment.scene.boxes.len(),
            environment.scene.spheres.len(),
            environment.scene.corner_reflectors.len(),
            spec.duration_s,
        );
        std::fs::write(&path, header + &text).map_err(|e| format!("{}: {e}", path.display()))?;
        match environment.split {
            Split::Train => train.push(name),
            Split::Test => test.push(name),
        }
    }
    let split = format!("seed = {}\ntrain = {train:?}\ntest = {test:?}\n", spec.seed);
    let path = args.out.join("split.toml");
    std::fs::write(&path, split).map_err(|e| format!("{}: {e}", path.display()))?;
    info!(environments = spec.environments, train = train.len(), test = test.len(), out = %args.out.display(), "written");
    Ok(())
}
