//! `rascened`: the Rascene sensing daemon.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use rascene_proto::status::{DaemonStatus, STATUS_SERVICE};
use rascened::args::integer;
use rascened::board::linux::open_linux_board;
use rascened::board::BoardSetup;
use rascened::calibration::{self, CalibrationStep};
use rascened::config::DaemonConfig;
use rascened::daemon::{Daemon, RunLimits};
use tracing::{error, info};

/// Rascene real-time sensing daemon: CIR extraction and beamforming at the frame rate,
/// radio frames published zero-copy over iceoryx2 (`<prefix>/radio_frame`).
#[derive(Parser, Debug)]
#[command(name = "rascened", version = rascened::version::long())]
struct Cli {
    /// Run on the built-in simulated board instead of the hardware (`[linux]` in the config).
    #[arg(long, global = true)]
    sim: bool,
    /// Scene file for --sim (TOML); default: a room with a few objects.
    #[arg(long, value_name = "FILE", requires = "sim", global = true)]
    scene: Option<PathBuf>,
    /// Stop with exit status 0 after N published frames.
    #[arg(long, value_name = "N", allow_negative_numbers = true, value_parser = |s: &str| integer::<u64>(s, 1..=u64::MAX as i128))]
    frames: Option<u64>,
    /// Configuration file (TOML); see deploy/rascened.toml for every key.
    #[arg(long, value_name = "FILE", global = true)]
    config: Option<PathBuf>,
    /// Validate FILE (every key and range, the regulatory guard, the calibration file it
    /// names; with --sim also the simulated radio and scene), print a summary, and exit: 0 if
    /// valid, 1 with the error otherwise. Touches no hardware.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["config", "frames"])]
    check_config: Option<PathBuf>,
    /// Prefix of the iceoryx2 service names (overrides publish.service_prefix); `--prefix`, as
    /// `rascene` spells it, works too.
    #[arg(long, value_name = "PREFIX", visible_alias = "prefix")]
    service_prefix: Option<String>,
    /// With --sim: a peer receives the payload stream and writes each packet it decodes to FILE
    /// (records: u64 LE sequence, u16 LE stream id, u32 LE length, payload; `[sim.peer]` for
    /// the rest of the link).
    #[arg(long, value_name = "FILE", requires = "sim")]
    peer_output: Option<PathBuf>,
    /// Log format: `text` on stderr (human-readable; without timestamps under systemd, whose
    /// journal stamps every line), `json` on stderr (one object per line), or `journald`
    /// (structured records straight to the journal, each event's fields as journal fields, as
    /// the systemd unit runs it).
    #[arg(long, value_name = "FORMAT", default_value = "text", global = true)]
    log_format: LogFormat,
    /// Simulated frame pacing (overrides sim.pacing): real-time, or fast (as fast as processed).
    #[arg(long, value_name = "MODE", requires = "sim", global = true)]
    pacing: Option<PacingArg>,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(clap::Subcommand, Debug)]
enum Command {
    /// Bench bring-up checks, each line PASS or FAIL with its figures; exit status 1 if any
    /// failed (deploy/bringup.sh runs them all).
    Bringup {
        #[command(subcommand)]
        check: BringupCheck,
    },
    /// Measure a calibration file (proto/CALIBRATION.md) instead of sensing: first
    /// `background` with nothing in front of the array, then `reflector` with a corner
    /// reflector at a known position. Point `[sensing] calibration_file` at the result.
    Calibrate {
        #[command(subcommand)]
        step: CalibrateStep,
        /// Frames to average.
        #[arg(long, default_value_t = 50, allow_negative_numbers = true, value_parser = |s: &str| integer::<u32>(s, 1..=100_000), global = true)]
        calibration_frames: u32,
    },
}

#[derive(clap::Subcommand, Debug)]
enum BringupCheck {
    /// Bitstream and register-map version, Sivers chip id and temperature, the board clock
    /// against the system clock, every beam-table word written and read back, and every
    /// Tx/Rx pair's leakage path against the noise (RF on for the capture only).
    Board {
        /// Frames to average for the leakage check, each with RF off and on.
        #[arg(long, default_value_t = 10, allow_negative_numbers = true, value_parser = |s: &str| integer::<u32>(s, 1..=10_000))]
        frames: u32,
    },
    /// Runs the daemon for a while and checks frame rate, drops, faults, RF, latency and
    /// temperature.
    Soak {
        /// How long, seconds.
        #[arg(long, default_value_t = 60, allow_negative_numbers = true, value_parser = |s: &str| integer::<u64>(s, 1..=86_400))]
        seconds: u64,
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
        #[arg(long, value_name = "X,Y,Z", allow_negative_numbers = true, value_parser = parse_position)]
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
enum LogFormat {
    Text,
    Json,
    /// Structured records to the systemd journal (the event's fields as journal fields); text
    /// on stderr when the journal's socket cannot be reached.
    Journald,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum PacingArg {
    RealTime,
    Fast,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let structured = init_logging(cli.log_format);
    // iceoryx2 logs through its own logger; keep it to errors unless IOX2_LOG_LEVEL says otherwise.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    match run(cli, structured) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            error!("{message}");
            ExitCode::FAILURE
        }
    }
}

/// Sets the log up; `true` when its records carry fields (JSON, the journal), not only text.
fn init_logging(format: LogFormat) -> bool {
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    let filter = || tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into());
    let format = match format {
        LogFormat::Journald => match tracing_journald::layer() {
            Ok(journal) => {
                tracing_subscriber::registry()
                    .with(filter())
                    .with(journal.with_syslog_identifier("rascened".into()))
                    .init();
                return true;
            }
            Err(e) => {
                eprintln!(
                    "rascened: --log-format journald: the journal is not reachable ({e}); logging text to stderr"
                );
                LogFormat::Text
            }
        },
        other => other,
    };
    let builder = tracing_subscriber::fmt().with_env_filter(filter()).with_writer(std::io::stderr);
    match format {
        LogFormat::Journald => unreachable!("replaced above"),
        LogFormat::Json => {
            builder.json().init();
            return true;
        }
        // systemd sets JOURNAL_STREAM when stderr is the journal, which stamps every line itself.
        LogFormat::Text if std::env::var_os("JOURNAL_STREAM").is_some() => {
            builder.with_ansi(false).without_time().init()
        }
        LogFormat::Text => builder.with_ansi(std::io::stderr().is_terminal()).init(),
    }
    false
}

fn run(cli: Cli, structured_log: bool) -> Result<(), String> {
    #[cfg(not(feature = "sim"))]
    if cli.sim {
        return Err(WITHOUT_SIMULATOR.to_string());
    }
    if let Some(path) = &cli.check_config {
        return check_config(path, cli.sim, cli.scene.as_deref());
    }
    let mut config = match &cli.config {
        Some(path) => DaemonConfig::from_path(path).map_err(|e| e.to_string())?,
        None => DaemonConfig::default(),
    };
    if let Some(prefix) = &cli.service_prefix {
        config.publish.service_prefix = prefix.clone();
    }
    #[cfg(feature = "sim")]
    sim::apply_arguments(&mut config, &cli);
    if cli.sim {
        // /run/rascene is the service's; a user's simulation gets its own runtime directory,
        // one per service prefix (two simulations need two prefixes anyway).
        let dir =
            rascened::local_socket::user_runtime_dir().map_err(|e| e.to_string())?.join(&config.publish.service_prefix);
        if config.payload.unix_socket_path == rascened::payload::PayloadConfig::default().unix_socket_path {
            config.payload.unix_socket_path = dir.join("payload.sock");
        }
        if config.control.socket_path == rascened::control::ControlConfig::default().socket_path {
            config.control.socket_path = dir.join("control.sock");
        }
        // The fixed default port would make a second simulation fail: any free port instead.
        if config.payload.udp_bind == rascened::payload::PayloadConfig::default().udp_bind {
            config.payload.udp_bind = "127.0.0.1:0".to_string();
        }
    }
    config.validate().map_err(|e| e.to_string())?;
    // Before the board is touched: a root another user controls would fail the first
    // publisher, after the board was set up.
    use rascene_proto::ipc::root::{check_root, configured_root};
    check_root(&configured_root()).map_err(|e| e.to_string())?;
    // Sensing publishes: one program per prefix, refused before the board is touched.
    let _claim = match cli.command {
        None => Some(rascene_proto::ipc::claim_prefix(&config.publish.service_prefix).map_err(|e| e.to_string())?),
        Some(_) => None,
    };
    let setup = if cli.sim {
        open_sim_board(&config, &cli)?
    } else {
        open_linux_board(&config).map_err(|e| format!("{e} (without hardware, run with --sim)"))?
    };
    if let Some(Command::Bringup { check }) = &cli.command {
        let (step, report) = match check {
            BringupCheck::Board { frames } => ("board", rascened::bringup::board(&config, setup, *frames)),
            BringupCheck::Soak { seconds } => ("soak", rascened::bringup::soak(&config, setup, *seconds)),
        };
        let report = report.map_err(|e| e.to_string())?;
        print!("{}", report.text(step));
        return if report.passed() { Ok(()) } else { Err(format!("bring-up {step} failed")) };
    }
    if let Some(Command::Calibrate { step, calibration_frames }) = &cli.command {
        let (step, base, output) = match step {
            CalibrateStep::Background { output } => (CalibrationStep::Background, None, output),
            CalibrateStep::Reflector { position, background, output } => {
                (CalibrationStep::Reflector { position_m: *position }, background.as_deref(), output)
            }
        };
        calibration::run(&config, setup, &step, *calibration_frames, base, output).map_err(|e| e.to_string())?;
        return Ok(());
    }
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the I/O runtime: {e}"))?;
    // Bound before the daemon starts (and RF goes on), as the payload sockets are.
    let control = match config.control.enabled {
        true => Some(rascened::control::BoundControl::bind(&config.control).map_err(|e| e.to_string())?),
        false => None,
    };
    let daemon =
        Daemon::start_with_payload(&config, setup, RunLimits { max_frames: cli.frames }, Some(runtime.handle()))
            .map_err(|e| e.to_string())?;
    let control = match control {
        Some(bound) => Some(bound.serve(daemon.control(), runtime.handle()).map_err(|e| e.to_string())?),
        None => None,
    };
    notify_systemd(&[sd_notify::NotifyState::Ready]);
    runtime.block_on(supervise(&daemon, &config.publish, &config.metrics, structured_log));
    drop(control);
    notify_systemd(&[sd_notify::NotifyState::Stopping]);
    daemon.join().map_err(|e| e.to_string())?;
    info!("stopped, RF off");
    Ok(())
}

/// `--check-config`: everything the daemon would check before touching the board.
fn check_config(path: &std::path::Path, sim: bool, scene: Option<&std::path::Path>) -> Result<(), String> {
    // DaemonConfig::from_path names the file in its errors.
    let config = DaemonConfig::from_path(path).map_err(|e| e.to_string())?;
    // Written at once at the end: a reader that goes away early (`| head`) is not an error.
    let mut report = String::new();
    macro_rules! say {
        ($($line:tt)*) => {{
            report.push_str(&format!($($line)*));
            report.push('\n');
        }};
    }
    let n = &config.numerology;
    let calibration = match &config.sensing.calibration_file {
        Some(file) => {
            let table = rascene_proto::calibration::CalibrationTable::load(file, n)
                .map_err(|e| format!("{}: {e}", path.display()))?;
            format!("{} (Tx->Rx delay {:.3} ns)", file.display(), table.tx_rx_delay_s * 1e9)
        }
        None => "none".to_string(),
    };
    let r = &config.regulatory;
    let (power, gain, radio) = if sim {
        check_simulated_config(&config, scene).map_err(|e| format!("{}: {e}", path.display()))?
    } else {
        (r.tx_power_dbm, r.element_gain_dbi, "[regulatory]")
    };
    let half = n.occupied_bandwidth_hz() / 2.0;
    say!("{}: valid", path.display());
    say!(
        "  carrier {:.3} GHz, occupying {:.3} to {:.3} GHz inside {:.1} to {:.1} GHz",
        n.carrier_hz / 1e9,
        (n.carrier_hz - half) / 1e9,
        (n.carrier_hz + half) / 1e9,
        r.band_hz[0] / 1e9,
        r.band_hz[1] / 1e9
    );
    say!(
        "  worst-case EIRP {:.1} dBm of {radio} (limit {:.1} dBm)",
        rascened::regulatory::worst_case_eirp_dbm(power, gain),
        r.max_eirp_dbm
    );
    say!(
        "  {:?} schedule, {} symbols per frame at {} frames/s, calibration {calibration}",
        config.sensing.schedule,
        n.symbols_per_frame,
        n.frame_rate_hz
    );
    let p = &config.payload;
    if p.enabled {
        say!(
            "  payload: {:?}, socket {}, UDP {}, beam {:.1} deg / {:.1} deg{}",
            p.modulation,
            p.unix_socket_path.display(),
            if p.udp_enabled { p.udp_bind.as_str() } else { "off" },
            p.beam_azimuth_deg,
            p.beam_elevation_deg,
            if p.sensing_symbols { ", in the sensing symbols too" } else { "" }
        );
    } else {
        say!("  payload: off");
    }
    say!("  services under {}/", config.publish.service_prefix);
    #[cfg(not(feature = "sim"))]
    if config.sim.is_some() {
        say!("  [sim]: not checked, this build has no simulator");
    }
    match std::io::Write::write_all(&mut std::io::stdout().lock(), report.as_bytes()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(format!("cannot write the report: {e}")),
        _ => Ok(()),
    }
}

/// `--sim` on a build without the simulator.
#[cfg(not(feature = "sim"))]
const WITHOUT_SIMULATOR: &str = "--sim: this rascened was built without the simulator (the device build); \
     build one with it: cargo build --release -p rascened (the `sim` feature is on by default)";

/// The simulated radio's power and gain for the regulatory summary, once the radio and the
/// scene passed their checks.
#[cfg(feature = "sim")]
fn check_simulated_config(
    config: &DaemonConfig,
    scene: Option<&std::path::Path>,
) -> Result<(f64, f64, &'static str), String> {
    use rascened::board::sim;
    sim::check_simulated_radio(config).map_err(|e| e.to_string())?;
    sim::load_scene(config, scene).map_err(|e| e.to_string())?;
    let rf = config.sim.radio();
    Ok((rf.tx_power_dbm, rf.element_gain_dbi, "the simulated radio ([sim.rf])"))
}

#[cfg(not(feature = "sim"))]
fn check_simulated_config(
    _config: &DaemonConfig,
    _scene: Option<&std::path::Path>,
) -> Result<(f64, f64, &'static str), String> {
    Err(WITHOUT_SIMULATOR.to_string())
}

#[cfg(feature = "sim")]
fn open_sim_board(config: &DaemonConfig, cli: &Cli) -> Result<BoardSetup, String> {
    use rascened::board::sim;
    let scene = sim::load_scene(config, cli.scene.as_deref()).map_err(|e| e.to_string())?;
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
    Ok(sim::open_sim_board(config, scene).map_err(|e| e.to_string())?.0)
}

#[cfg(not(feature = "sim"))]
fn open_sim_board(_config: &DaemonConfig, _cli: &Cli) -> Result<BoardSetup, String> {
    Err(WITHOUT_SIMULATOR.to_string())
}

/// The command line's overrides of `[sim]`.
#[cfg(feature = "sim")]
mod sim {
    use super::{Cli, PacingArg};
    use rascened::board::sim::SimPacing;
    use rascened::config::DaemonConfig;

    pub fn apply_arguments(config: &mut DaemonConfig, cli: &Cli) {
        if let Some(pacing) = cli.pacing {
            config.sim.pacing = match pacing {
                PacingArg::RealTime => SimPacing::RealTime,
                PacingArg::Fast => SimPacing::Fast,
            };
        }
        if let Some(output) = &cli.peer_output {
            config.sim.peer.get_or_insert_with(Default::default).output = Some(output.clone());
        }
    }
}

/// Tells systemd (Type=notify) about the daemon's state; nothing without NOTIFY_SOCKET.
fn notify_systemd(states: &[sd_notify::NotifyState]) {
    if let Err(e) = sd_notify::notify(false, states) {
        tracing::warn!("cannot notify systemd: {e}");
    }
}

/// The status record with its figures as fields (named as in `DaemonStatus`, MESSAGES.md), for
/// logs that keep fields (JSON, the journal): a temperature not read yet is null (JSON) or absent.
fn log_status_fields(s: &DaemonStatus, line: &str) {
    use rascene_proto::status::{
        FLAG_BOARD_CLOCK_SETTLED, FLAG_CALIBRATED, FLAG_CLOCK_SYNCHRONISED, FLAG_RF_ON, FLAG_SENSING_STOPPED,
    };
    let temperature_c = (!s.temperature_c.is_nan()).then_some(s.temperature_c);
    let clock_est_error_us = (!s.clock_est_error_us.is_nan()).then_some(s.clock_est_error_us);
    info!(
        target: "rascened::status",
        frames_per_s = s.frames_per_s,
        frames_published = s.frames_published,
        latency_p50_ms = s.latency_p50_ms,
        latency_max_ms = s.latency_max_ms,
        processing_p50_ms = s.processing_p50_ms,
        processing_max_ms = s.processing_max_ms,
        run_latency_p99_ms = s.run_latency_p99_ms,
        run_latency_max_ms = s.run_latency_max_ms,
        run_processing_max_ms = s.run_processing_max_ms,
        dropped_processing_behind = s.dropped_processing_behind,
        lost_in_sequence = s.lost_in_sequence,
        publish_errors = s.publish_errors,
        timeouts = s.timeouts,
        dma_errors = s.dma_errors,
        core_errors = s.core_errors,
        short_transfers = s.short_transfers,
        missed_interrupts = s.missed_interrupts,
        dma_resets = s.dma_resets,
        rf_on = s.flags & FLAG_RF_ON != 0,
        sensing_stopped = s.flags & FLAG_SENSING_STOPPED != 0,
        calibrated = s.flags & FLAG_CALIBRATED != 0,
        temperature_c,
        clock_synchronised = s.flags & FLAG_CLOCK_SYNCHRONISED != 0,
        clock_est_error_us,
        board_clock_settled = s.flags & FLAG_BOARD_CLOCK_SETTLED != 0,
        board_clock_jitter_us = s.board_clock_jitter_us,
        payload_accepted_bytes = s.payload_accepted_bytes,
        payload_sent_bytes = s.payload_sent_bytes,
        "{line}"
    );
}

/// Until a signal or the end: once a second the status (log, systemd, `<prefix>/status`) and
/// the watchdog. With `structured_log` the status record carries its figures as fields too.
async fn supervise(
    daemon: &Daemon,
    publish: &rascened::config::PublishConfig,
    metrics: &rascened::metrics::MetricsConfig,
    structured_log: bool,
) {
    let prefix = publish.service_prefix.as_str();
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
    // The latest published frame at the previous status tick: the rate between two ticks is
    // counted between published frames and timed in board time, so a publisher or a tick
    // running late on a loaded host does not skew it, and frames not published lower it.
    let mut last_mark: Option<rascened::stats::PublishMark> = None;
    let control = daemon.control();
    let publishing = rascened::publisher::Publishing::new(prefix, &publish.qos, daemon.stats().clone());
    let status_publisher = match publishing.create::<u8, DaemonStatus>(STATUS_SERVICE, 0, &rascene_proto::status::QOS) {
        Ok(p) => Some(p),
        Err(e) => {
            error!("{e}; no {prefix}/{STATUS_SERVICE} service");
            None
        }
    };
    let mut metrics = metrics.textfile.as_deref().map(|path| rascened::metrics::MetricsTextfile::new(path, prefix));
    let mut status_sequence = 0u64;
    let mut last_heartbeats = 0u64;
    loop {
        tokio::select! {
            _ = terminate.recv() => { info!("SIGTERM: stopping"); break; }
            _ = interrupt.recv() => { info!("SIGINT: stopping"); break; }
            _ = status.tick() => {
                // A scan of /proc and a system call: off this thread, which serves the control socket.
                match tokio::task::spawn_blocking(rascened::system_clock::SystemClockState::read).await {
                    Ok(clock) => daemon.stats().set_system_clock(clock),
                    Err(e) => tracing::warn!("reading the system clock's discipline: {e}"),
                }
                let snapshot = daemon.stats().snapshot();
                // The first tick counts from the first frame published.
                let rate = match (last_mark.or(snapshot.first_published), snapshot.last_published) {
                    (Some(from), Some(to)) => to.frames_per_board_s_since(&from).unwrap_or(0.0),
                    _ => 0.0,
                };
                // Once set, the latest mark never goes back to none.
                let published_since_last_tick = snapshot.last_published.is_some_and(|m| Some(m) != last_mark);
                last_mark = snapshot.last_published;
                daemon.stats().set_frames_per_s(rate);
                let line = match daemon.payload_status() {
                    Some((ingest, tx)) => format!("{} | {ingest}, {tx}", snapshot.status_line(rate)),
                    None => snapshot.status_line(rate),
                };
                let message = control.status().to_message(status_sequence, rascened::stats::unix_time_ns());
                status_sequence += 1;
                if structured_log {
                    log_status_fields(&message, &line);
                } else {
                    info!(target: "rascened::status", "{line}");
                }
                if let Some(mut textfile) = metrics.take() {
                    // A file written and renamed: off this thread too.
                    match tokio::task::spawn_blocking(move || { textfile.write(&message); textfile }).await {
                        Ok(textfile) => metrics = Some(textfile),
                        Err(e) => tracing::warn!("the metrics textfile is not written any more: {e}"),
                    }
                }
                if let Some(publisher) = &status_publisher {
                    if let Err(e) = publisher.publish(message, |_, _| ()) {
                        tracing::warn!("{e}");
                    }
                }
                // The watchdog is fed only while frames keep being published: a daemon that
                // stalls is restarted by systemd (its FPGA watchdog has turned RF off already).
                // Stopped sensing publishes nothing by request; the acquisition thread's
                // watchdog kicks show it is alive.
                let paused_alive = snapshot.sensing_paused && snapshot.paused_heartbeats > last_heartbeats;
                last_heartbeats = snapshot.paused_heartbeats;
                let healthy = published_since_last_tick || paused_alive;
                let status = sd_notify::NotifyState::Status(&line);
                if healthy {
                    notify_systemd(&[status, sd_notify::NotifyState::Watchdog]);
                } else {
                    notify_systemd(&[status]);
                }
            }
            _ = poll.tick() => {
                if daemon.finished() { break; }
                // A status reader (another user's `rascene status`) gets the latest at once.
                if let Some(publisher) = &status_publisher { publisher.connect_new_subscribers(); }
            }
        }
    }
    daemon.request_stop();
}
