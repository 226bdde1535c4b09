//! `rascened`: the Rascene sensing daemon.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::Parser;
use rascened::calibration::{self, CalibrationStep};
use rascened::config::{DaemonConfig, SimPacing};
use rascened::daemon::{Daemon, RunLimits};
use rascened::hardware::open_hardware_board;
use rascened::sim::{load_scene, open_sim_board};
use tracing::{error, info};

/// Rascene real-time sensing daemon: CIR extraction and beamforming at the frame rate,
/// radio frames published zero-copy over iceoryx2 (`<prefix>/radio_frame`).
#[derive(Parser, Debug)]
#[command(name = "rascened", version, about)]
struct Cli {
    /// Run on the built-in simulated board instead of the hardware (`[linux]` in the config).
    #[arg(long, global = true)]
    sim: bool,
    /// Scene file for --sim (TOML); default: a room with a few objects.
    #[arg(long, value_name = "FILE", requires = "sim", global = true)]
    scene: Option<PathBuf>,
    /// Stop with exit status 0 after N published frames.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    frames: Option<u64>,
    /// Configuration file (TOML); see deploy/rascened.toml for every key.
    #[arg(long, value_name = "FILE", global = true)]
    config: Option<PathBuf>,
    /// Prefix of the iceoryx2 service names (overrides publish.service_prefix).
    #[arg(long, value_name = "PREFIX")]
    service_prefix: Option<String>,
    /// With --sim: a peer receives the payload stream and writes each packet it decodes to FILE
    /// (records: u64 LE sequence, u16 LE stream id, u32 LE length, payload; `[sim.peer]` for
    /// the rest of the link).
    #[arg(long, value_name = "FILE", requires = "sim")]
    peer_output: Option<PathBuf>,
    /// Simulated frame pacing (overrides sim.pacing): real-time, or fast (as fast as processed).
    #[arg(long, value_name = "MODE", requires = "sim", global = true)]
    pacing: Option<PacingArg>,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(clap::Subcommand, Debug)]
enum Command {
    /// Measure a calibration file (proto/CALIBRATION.md) instead of sensing: first
    /// `background` with nothing in front of the array, then `reflector` with a corner
    /// reflector at a known position. Point `[sensing] calibration_file` at the result.
    Calibrate {
        #[command(subcommand)]
        step: CalibrateStep,
        /// Frames to average.
        #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u32).range(1..=100_000), global = true)]
        calibration_frames: u32,
    },
}

#[derive(clap::Subcommand, Debug)]
enum CalibrateStep {
    /// The background (Tx->Rx leakage, static echoes) of an empty scene: absorber in front of
    /// the array, or an anechoic room.
    Background {
        /// Where to write the calibration.
        #[arg(long, value_name = "FILE")]
        output: PathBuf,
    },
    /// Pair gains and the Tx->Rx timing offset from a corner reflector, the background of an
    /// earlier `background` step removed.
    Reflector {
        /// The reflector's phase centre (a trihedral's apex), sensor frame, m: x,y,z.
        #[arg(long, value_name = "X,Y,Z", value_parser = parse_position)]
        position: [f64; 3],
        /// The calibration file of the background step (its background is kept).
        #[arg(long, value_name = "FILE")]
        background: Option<PathBuf>,
        /// Where to write the calibration (may be the --background file).
        #[arg(long, value_name = "FILE")]
        output: PathBuf,
    },
}

/// "x,y,z" in metres, each within 100 m.
fn parse_position(text: &str) -> Result<[f64; 3], String> {
    let values: Vec<f64> = text
        .split(',')
        .map(|v| v.trim().parse::<f64>().map_err(|e| format!("{v:?}: {e}")))
        .collect::<Result<_, _>>()?;
    let position: [f64; 3] =
        values.try_into().map_err(|v: Vec<f64>| format!("{} coordinates; expected 3 (x,y,z in m)", v.len()))?;
    if position.iter().any(|c| !c.is_finite() || c.abs() > 100.0) {
        return Err(format!("{position:?}: each coordinate must be finite and within 100 m"));
    }
    if position[1] <= 0.0 {
        return Err(format!("{position:?}: the reflector must be in front of the array (y > 0)"));
    }
    Ok(position)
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
    // iceoryx2 logs through its own logger; keep it to errors unless IOX2_LOG_LEVEL says otherwise.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            error!("{message}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<(), String> {
    let mut config = match &cli.config {
        Some(path) => DaemonConfig::from_path(path).map_err(|e| e.to_string())?,
        None => DaemonConfig::default(),
    };
    if let Some(prefix) = &cli.service_prefix {
        config.publish.service_prefix = prefix.clone();
    }
    if let Some(pacing) = cli.pacing {
        config.sim.pacing = match pacing {
            PacingArg::RealTime => SimPacing::RealTime,
            PacingArg::Fast => SimPacing::Fast,
        };
    }
    if let Some(output) = &cli.peer_output {
        config.sim.peer.get_or_insert_with(Default::default).output = Some(output.clone());
    }
    if cli.sim && config.payload.unix_socket_path == rascened::payload::PayloadConfig::default().unix_socket_path {
        // /run/rascene is the service's; a user's simulation gets its own runtime directory.
        config.payload.unix_socket_path = user_runtime_dir().join("rascene").join("payload.sock");
    }
    config.validate().map_err(|e| e.to_string())?;
    let setup = if cli.sim {
        let scene = load_scene(&config, cli.scene.as_deref()).map_err(|e| e.to_string())?;
        info!(
            points = scene.points.len(),
            spheres = scene.spheres.len(),
            corner_reflectors = scene.corner_reflectors.len(),
            planes = scene.planes.len(),
            boxes = scene.boxes.len(),
            rooms = scene.rooms.len(),
            layers = scene.layers.len(),
            moving = scene.is_moving(),
            pacing = ?config.sim.pacing,
            "simulated board"
        );
        open_sim_board(&config, scene).map_err(|e| e.to_string())?.0
    } else {
        open_hardware_board(&config).map_err(|e| format!("{e} (without hardware, run with --sim)"))?
    };
    if let Some(Command::Calibrate { step, calibration_frames }) = &cli.command {
        let (step, base, output) = match step {
            CalibrateStep::Background { output } => (CalibrationStep::Background, None, output),
            CalibrateStep::Reflector { position, background, output } => {
                (CalibrationStep::Reflector { position_m: *position }, background.as_deref(), output)
            }
        };
        calibration::run(&config, setup, &step, *calibration_frames, base, output)?;
        return Ok(());
    }
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the I/O runtime: {e}"))?;
    let daemon =
        Daemon::start_with_payload(&config, setup, RunLimits { max_frames: cli.frames }, Some(runtime.handle()))
            .map_err(|e| e.to_string())?;
    runtime.block_on(supervise(&daemon));
    daemon.join().map_err(|e| e.to_string())?;
    info!("stopped, RF off");
    Ok(())
}

/// `$XDG_RUNTIME_DIR`, else a per-user directory under /tmp.
fn user_runtime_dir() -> PathBuf {
    std::env::var_os("XDG_RUNTIME_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| std::env::temp_dir().join(format!("rascene-{}", nix::unistd::Uid::current())))
}

/// Prints the status line every second until a signal arrives or the daemon stops by itself.
async fn supervise(daemon: &Daemon) {
    use tokio::signal::unix::{signal, SignalKind};
    let (Ok(mut terminate), Ok(mut interrupt)) = (signal(SignalKind::terminate()), signal(SignalKind::interrupt()))
    else {
        error!("cannot install the signal handlers; stopping");
        daemon.request_stop();
        return;
    };
    let mut status = tokio::time::interval(Duration::from_secs(1));
    status.tick().await;
    let mut poll = tokio::time::interval(Duration::from_millis(20));
    let mut last = (Instant::now(), 0u64);
    loop {
        tokio::select! {
            _ = terminate.recv() => { info!("SIGTERM: stopping"); break; }
            _ = interrupt.recv() => { info!("SIGINT: stopping"); break; }
            _ = status.tick() => {
                let snapshot = daemon.stats().snapshot();
                let elapsed = last.0.elapsed().as_secs_f64();
                let rate = (snapshot.frames_published - last.1) as f64 / elapsed;
                last = (Instant::now(), snapshot.frames_published);
                match daemon.payload_status() {
                    Some((ingest, tx)) => {
                        info!(target: "rascened::status", "{} | {ingest} | {tx}", snapshot.status_line(rate))
                    }
                    None => info!(target: "rascened::status", "{}", snapshot.status_line(rate)),
                }
            }
            _ = poll.tick() => {
                if daemon.finished() { break; }
            }
        }
    }
    daemon.request_stop();
}
