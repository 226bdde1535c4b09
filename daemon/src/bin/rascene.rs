//! `rascene`: talks to a running `rascened` over its control socket (`[control]`,
//! `daemon/src/control.rs`): its status, and a few safe commands.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand};
use rascened::control::{ControlConfig, Reply, StatusReport};
use rascened::local_socket::user_runtime_dir;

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
}

fn default_socket(prefix: &str) -> PathBuf {
    let service = ControlConfig::default().socket_path;
    if service.exists() && prefix == "rascene" {
        return service;
    }
    user_runtime_dir().join(prefix).join("control.sock")
}

fn request(socket: &PathBuf, command: &str) -> Result<Reply, String> {
    let mut stream = UnixStream::connect(socket)
        .map_err(|e| format!("cannot connect to {} ({e}): is rascened running? (--socket PATH)", socket.display()))?;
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
        "RF {}{} | temperature {temperature} | {}",
        if s.rf_on { "on" } else { "off" },
        if s.rf_requested { "" } else { " (off by request)" },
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

fn main() -> ExitCode {
    let cli = Cli::parse();
    let socket = cli.socket.clone().unwrap_or_else(|| default_socket(&cli.prefix));
    let command = match &cli.command {
        Command::Status { .. } => "status",
        Command::RfOff => "rf_off",
        Command::RfOn => "rf_on",
        Command::ReloadCalibration => "reload_calibration",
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
