//! `rascene`: talks to a running `rascened` over its control socket (`[control]`,
//! `daemon/src/control.rs`): its status, and a few safe commands; records its services to MCAP
//! and replays recordings (`daemon/src/recording.rs`, `proto/RECORDING.md`).

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand};
use rascened::config::DaemonConfig;
use rascened::control::{ControlConfig, Reply, StatusReport};
use rascened::local_socket::{check_server, user_runtime_dir};
use rascened::quicklook::{render_png, QuicklookOptions};
use rascened::recording::{self, CalibrationChoice, FramePick, RecordOptions, ReplayOptions, ReplayRate, Reprocess};

/// Status and control of a running rascened.
#[derive(Parser, Debug)]
#[command(name = "rascene", version, about)]
struct Cli {
    /// The daemon's control socket; default: the service's (/run/rascene/control.sock), else a
    /// `rascened --sim` of this user ($XDG_RUNTIME_DIR/<prefix>/control.sock).
    #[arg(long, value_name = "PATH", global = true)]
    socket: Option<PathBuf>,
    /// The service prefix of a `rascened --sim` to reach (its --service-prefix).
    #[arg(long, value_name = "PREFIX", default_value = "rascene", global = true)]
    prefix: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Frames/s, latency, drops by cause, board faults, RF state, temperature, payload counters.
    Status {
        /// The reply as JSON, one line (for scripts).
        #[arg(long)]
        json: bool,
    },
    /// Turn RF off; frames keep running on receiver noise, the payload stream pauses.
    RfOff,
    /// Turn RF back on.
    RfOn,
    /// Read `[sensing] calibration_file` again and apply it from the next frame.
    ReloadCalibration,
    /// Stop sensing after the current frame: no radio frames; RF and the payload stream go on.
    StopSensing,
    /// Start sensing again.
    StartSensing,
    /// Record the daemon's services (radio frames, voxel grids, points, CIRs, status; with --raw
    /// the raw frames and calibration) to an MCAP file with zstd chunks, plus Foxglove channels.
    /// Stops after --frames or --seconds, or on Ctrl-C.
    Record {
        /// The MCAP file to write.
        #[arg(long, short, value_name = "FILE")]
        output: PathBuf,
        /// Also the raw Rx bursts with their exact X and the calibration in effect, for bit-exact
        /// reprocessing (needs the daemon's `[outputs.raw] enabled = true`; 3.17 MB per frame,
        /// about 32 MB/s).
        #[arg(long)]
        raw: bool,
        /// Stop after this many radio frames.
        #[arg(long, value_name = "N")]
        frames: Option<u64>,
        /// Stop after this many seconds.
        #[arg(long, value_name = "S")]
        seconds: Option<f64>,
        /// Strongest cells per frame on the Foxglove point cloud (those 15 dB over the noise floor).
        #[arg(long, value_name = "N", default_value_t = 512)]
        cloud_cells: usize,
    },
    /// Publish a recording on the services it was recorded from (under --prefix), at the recorded
    /// pace or as fast as possible; with --reprocess, make the radio frames and outputs anew from
    /// its raw frames through the pipeline of --config.
    Replay {
        /// The MCAP file `rascene record` wrote.
        input: PathBuf,
        /// Publish as fast as possible instead of at the recorded pace.
        #[arg(long)]
        max_rate: bool,
        /// Reprocess the raw frames (a recording made with --raw).
        #[arg(long)]
        reprocess: bool,
        /// The daemon configuration whose pipeline reprocesses (default: the one recorded with
        /// the raw frames, `<prefix>/config`).
        #[arg(long, value_name = "FILE", requires = "reprocess")]
        config: Option<PathBuf>,
        /// The calibration reprocessed frames get: each frame's recorded one, the
        /// configuration's `[sensing] calibration_file`, or none.
        #[arg(long, value_enum, default_value = "recorded", requires = "reprocess")]
        calibration: CalibrationArg,
    },
    /// Render a radio frame to PNG: range-azimuth heatmap (largest over elevation, dB), a top-down
    /// view of the detections, the frame's metadata in the title. From the live daemon (its next
    /// frame), or from a recording with --input.
    Quicklook {
        /// The PNG file to write.
        #[arg(long, short, value_name = "FILE")]
        output: PathBuf,
        /// A recording (`rascene record`) instead of the live service.
        #[arg(long, value_name = "FILE")]
        input: Option<PathBuf>,
        /// With --input: the recording's k-th radio frame, from 0.
        #[arg(long, value_name = "K", requires = "input", conflicts_with = "sequence")]
        frame: Option<u64>,
        /// With --input: the radio frame of this sequence number.
        #[arg(long, value_name = "N", requires = "input")]
        sequence: Option<u64>,
        /// Picture size in pixels (at least 640 x 360).
        #[arg(long, value_name = "W", default_value_t = 1400)]
        width: u32,
        #[arg(long, value_name = "H", default_value_t = 700)]
        height: u32,
        /// Colour scale depth below the frame's peak, dB.
        #[arg(long, value_name = "DB", default_value_t = 40.0)]
        dynamic_range_db: f32,
    },
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum CalibrationArg {
    Recorded,
    Configured,
    None,
}

fn default_socket(prefix: &str) -> Result<PathBuf, String> {
    let service = ControlConfig::default().socket_path;
    if service.exists() && prefix == "rascene" {
        return Ok(service);
    }
    Ok(user_runtime_dir()?.join(prefix).join("control.sock"))
}

fn request(socket: &PathBuf, command: &str) -> Result<Reply, String> {
    let mut stream = UnixStream::connect(socket)
        .map_err(|e| format!("cannot connect to {} ({e}): is rascened running? (--socket PATH)", socket.display()))?;
    check_server(&stream, socket)?;
    stream.set_read_timeout(Some(Duration::from_secs(5))).map_err(|e| e.to_string())?;
    writeln!(stream, "{{\"command\": \"{command}\"}}").map_err(|e| format!("{}: {e}", socket.display()))?;
    let mut line = String::new();
    BufReader::new(&stream).read_line(&mut line).map_err(|e| format!("{}: no reply: {e}", socket.display()))?;
    serde_json::from_str(&line).map_err(|e| format!("{}: unreadable reply ({e}): {line}", socket.display()))
}

fn print_status(s: &StatusReport) {
    println!(
        "{:.1} frames/s ({} published) | latency p50 {:.1} ms max {:.1} ms | processing p50 {:.1} ms max {:.1} ms",
        s.frames_per_s,
        s.frames_published,
        s.latency_p50_ms,
        s.latency_max_ms,
        s.processing_p50_ms,
        s.processing_max_ms
    );
    println!(
        "dropped: processing behind {}, lost in sequence {}, publish errors {}",
        s.dropped_processing_behind, s.lost_in_sequence, s.publish_errors
    );
    println!(
        "board faults: timeouts {}, DMA {}, core {}, short transfers {}, missed interrupts {} (DMA resets {})",
        s.timeouts, s.dma_errors, s.core_errors, s.short_transfers, s.missed_interrupts, s.dma_resets
    );
    let temperature = s.temperature_c.map_or("not read yet".to_string(), |t| format!("{t:.1} °C"));
    println!(
        "RF {}{} | sensing {} | temperature {temperature} | {}",
        if s.rf_on { "on" } else { "off" },
        if s.rf_requested { "" } else { " (off by request)" },
        if s.sensing { "on" } else { "stopped by request" },
        if s.calibrated { "calibrated" } else { "uncalibrated" }
    );
    match &s.payload {
        Some(p) => println!(
            "payload: accepted {} ({:.1} MB), refused {} (oversized {}, malformed {}, rx overflow {}), sent {} ({:.1} MB; \
             {} in sensing frames), comm DMA faults {}, sensing frames not aired {}, resent {}",
            p.accepted_packets,
            p.accepted_bytes as f64 / 1e6,
            p.refused_packets,
            p.refused_oversized,
            p.refused_malformed,
            p.refused_rx_overflow,
            p.sent_packets,
            p.sent_bytes as f64 / 1e6,
            p.sensing_packets,
            p.comm_dma_faults,
            p.sensing_frames_not_aired,
            p.resent_packets
        ),
        None => println!("payload: off"),
    }
}

fn record(prefix: &str, command: &Command) -> Result<(), String> {
    let Command::Record { output, raw, frames, seconds, cloud_cells } = command else { unreachable!() };
    let mut options = RecordOptions::new(prefix, output);
    options.raw = *raw;
    options.frames = *frames;
    options.cloud_cells = *cloud_cells;
    if let Some(s) = seconds {
        options.duration = Some(Duration::try_from_secs_f64(*s).map_err(|_| format!("--seconds {s}: must be >= 0"))?);
    }
    let summary = recording::record(&options).map_err(|e| e.to_string())?;
    println!(
        "{}: {} radio frames in {:.1} s ({} lost), {:.1} MB",
        output.display(),
        summary.frames,
        summary.seconds,
        summary.frames_lost,
        summary.bytes as f64 / 1e6
    );
    for (topic, count) in &summary.messages {
        println!("  {topic}: {count} messages");
    }
    Ok(())
}

fn replay(prefix: &str, command: &Command) -> Result<(), String> {
    let Command::Replay { input, max_rate, reprocess, config, calibration } = command else { unreachable!() };
    let reprocess = match (reprocess, config) {
        (false, _) => None,
        (true, config) => Some(Reprocess {
            config: match config {
                Some(path) => Some(DaemonConfig::from_path(path).map_err(|e| e.to_string())?),
                None => None,
            },
            calibration: match calibration {
                CalibrationArg::Recorded => CalibrationChoice::Recorded,
                CalibrationArg::Configured => CalibrationChoice::Configured,
                CalibrationArg::None => CalibrationChoice::Uncalibrated,
            },
        }),
    };
    let options = ReplayOptions {
        input: input.clone(),
        prefix: prefix.to_string(),
        rate: if *max_rate { ReplayRate::Max } else { ReplayRate::Recorded },
        reprocess,
    };
    let summary = recording::replay(&options).map_err(|e| e.to_string())?;
    println!("{}: replayed in {:.1} s", input.display(), summary.seconds);
    if options.reprocess.is_some() {
        println!("  {} frames reprocessed into {}", summary.reprocessed, summary.reprocessed_into.join(", "));
    }
    for (service, count) in &summary.published {
        println!("  {service}: {count} published");
    }
    Ok(())
}

fn quicklook(prefix: &str, command: &Command) -> Result<(), String> {
    let Command::Quicklook { output, input, frame, sequence, width, height, dynamic_range_db } = command else {
        unreachable!()
    };
    let picked = match input {
        Some(path) => {
            let pick = match (frame, sequence) {
                (_, Some(s)) => FramePick::Sequence(*s),
                (k, None) => FramePick::Index(k.unwrap_or(0)),
            };
            recording::frame_from_recording(path, pick)
        }
        None => recording::frame_from_service(prefix, Duration::from_secs(5)),
    }
    .map_err(|e| e.to_string())?;
    let options =
        QuicklookOptions { width: *width, height: *height, dynamic_range_db: *dynamic_range_db, ..Default::default() };
    let png =
        render_png(&picked.header, &picked.cells, picked.points.as_deref(), &options).map_err(|e| e.to_string())?;
    std::fs::write(output, png).map_err(|e| format!("{}: {e}", output.display()))?;
    println!("{}: radio frame {}", output.display(), picked.header.sequence);
    Ok(())
}

fn main() -> ExitCode {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let cli = Cli::parse();
    let local = match &cli.command {
        Command::Record { .. } => Some(record(&cli.prefix, &cli.command)),
        Command::Replay { .. } => Some(replay(&cli.prefix, &cli.command)),
        Command::Quicklook { .. } => Some(quicklook(&cli.prefix, &cli.command)),
        _ => None,
    };
    if let Some(result) = local {
        return match result {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("rascene: {e}");
                ExitCode::FAILURE
            }
        };
    }
    let socket = match cli.socket.clone().map_or_else(|| default_socket(&cli.prefix), Ok) {
        Ok(socket) => socket,
        Err(e) => {
            eprintln!("rascene: {e}");
            return ExitCode::FAILURE;
        }
    };
    let command = match &cli.command {
        Command::Status { .. } => "status",
        Command::RfOff => "rf_off",
        Command::RfOn => "rf_on",
        Command::ReloadCalibration => "reload_calibration",
        Command::StopSensing => "stop_sensing",
        Command::StartSensing => "start_sensing",
        Command::Record { .. } | Command::Replay { .. } | Command::Quicklook { .. } => unreachable!("handled above"),
    };
    let reply = match request(&socket, command) {
        Ok(reply) => reply,
        Err(e) => {
            eprintln!("rascene: {e}");
            return ExitCode::FAILURE;
        }
    };
    if !reply.ok {
        eprintln!("rascene: {}", reply.error.as_deref().unwrap_or("the daemon refused"));
        return ExitCode::FAILURE;
    }
    match (&cli.command, &reply.status) {
        (Command::Status { json: true }, Some(status)) => {
            println!("{}", serde_json::to_string(status).expect("serialises"))
        }
        (Command::Status { json: false }, Some(status)) => print_status(status),
        _ => println!("{}", reply.message.as_deref().unwrap_or("done")),
    }
    ExitCode::SUCCESS
}
