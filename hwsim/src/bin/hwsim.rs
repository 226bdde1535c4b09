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
    let Command::Serve(args) = Cli::parse().command;
    match serve(args) {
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
