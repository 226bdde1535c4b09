//! `rascene`: talks to a running `rascened` over its control socket (`[control]`,
//! `daemon/src/control.rs`): its status, and a few safe commands; records its services to MCAP,
//! replays, inspects and recovers recordings (`cli/src/recording/`, `proto/RECORDING.md`); serves
//! the live view for Foxglove (`cli/src/viz.rs`).

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand};
use rascene_cli::quicklook::{render_png, QuicklookOptions};
use rascene_cli::recording::{
    self, CalibrationChoice, FramePick, NativeKind, Observer, Progress, ReadMode, RecordOptions, ReplayOptions,
    ReplayRate, Reprocess,
};
use rascene_cli::viz::{self, VizOptions};
use rascene_proto::status::DaemonStatus;
use rascened::args::integer;
use rascened::config::DaemonConfig;
use rascened::control::{ControlConfig, Reply, StatusReport};
use rascened::local_socket::{check_server, user_runtime_dir};

/// The Rascene user tool: the status and control of a running `rascened`, recordings of its
/// services (record, replay, reprocess, info, recover) and quick pictures of its radio frames.
#[derive(Parser, Debug)]
#[command(name = "rascene", version = rascened::version::long())]
struct Cli {
    /// The service prefix (the daemon's publish.service_prefix, or `rascened --sim
    /// --service-prefix`): its services and, for the control commands, its socket.
    #[arg(long, value_name = "PREFIX", default_value = "rascene", global = true)]
    prefix: String,
    #[command(subcommand)]
    command: Command,
}

/// Which daemon the control commands talk to.
#[derive(clap::Args, Debug, Clone)]
struct ControlTarget {
    /// The daemon's control socket; default: the service's (/run/rascene/control.sock) for the
    /// default prefix, else a `rascened --sim` of this user ($XDG_RUNTIME_DIR/<prefix>/control.sock).
    #[arg(long, value_name = "PATH")]
    socket: Option<PathBuf>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Frames/s, latency, drops by cause, board faults, RF state, temperature, payload counters.
    /// Without a control socket (a replay, a daemon whose socket is elsewhere), the latest
    /// `<prefix>/status` instead.
    Status {
        /// The reply as JSON, one line (for scripts).
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        target: ControlTarget,
    },
    /// Turn RF off; frames keep running on receiver noise, the payload stream pauses.
    RfOff(ControlTarget),
    /// Turn RF back on.
    RfOn(ControlTarget),
    /// Read `[sensing] calibration_file` again and apply it from the next frame.
    ReloadCalibration(ControlTarget),
    /// Stop sensing after the current frame: no radio frames; RF and the payload stream go on.
    StopSensing(ControlTarget),
    /// Start sensing again.
    StartSensing(ControlTarget),
    /// Record the daemon's services (radio frames, voxel grids, points, CIRs, keyframe windows,
    /// status; with --raw the raw frames and calibration) to an MCAP file with zstd chunks, plus
    /// Foxglove channels. Stops after --frames or --seconds, or on Ctrl-C; a crash loses at most
    /// the last second.
    Record {
        /// The MCAP file to write (refused if it exists, unless --force).
        #[arg(long, short, value_name = "FILE")]
        output: PathBuf,
        /// Overwrite --output if it exists.
        #[arg(long)]
        force: bool,
        /// Also the raw Rx bursts with their exact X and the calibration in effect, for bit-exact
        /// reprocessing (needs the daemon's `[outputs.raw] enabled = true`; 3.17 MB per frame,
        /// about 32 MB/s).
        #[arg(long)]
        raw: bool,
        /// Only these services, comma-separated: radio_frame, voxel_grid, points, cir, window,
        /// status, raw, calibration, config (default: all but the raw ones, which --raw adds).
        #[arg(long, value_name = "LIST", value_delimiter = ',', conflicts_with = "raw")]
        topics: Option<Vec<String>>,
        /// Stop after this many radio frames.
        #[arg(long, value_name = "N", allow_negative_numbers = true, value_parser = |s: &str| integer::<u64>(s, 1..=u64::MAX as i128))]
        frames: Option<u64>,
        /// Stop after this many seconds.
        #[arg(long, value_name = "S", allow_negative_numbers = true)]
        seconds: Option<f64>,
        /// Strongest cells per frame on the Foxglove point cloud (those 15 dB over the noise floor).
        #[arg(long, value_name = "N", default_value_t = 512, allow_negative_numbers = true,
              value_parser = |s: &str| integer::<usize>(s, 0..=1_000_000))]
        cloud_cells: usize,
        /// No progress line.
        #[arg(long, short)]
        quiet: bool,
    },
    /// Publish a recording on the services it was recorded from (under --prefix), at the recorded
    /// pace or as fast as possible; with --reprocess, make the radio frames and outputs anew from
    /// its raw frames through the pipeline of --config.
    Replay {
        /// The MCAP file `rascene record` wrote.
        input: PathBuf,
        /// Publish as fast as possible instead of at the recorded pace.
        #[arg(long, conflicts_with = "rate")]
        max_rate: bool,
        /// The recorded pace times this factor (2: twice as fast), 0.01 to 100.
        #[arg(long, value_name = "FACTOR", allow_negative_numbers = true)]
        rate: Option<f64>,
        /// Start again at the end, until Ctrl-C (sequence numbers repeat with each pass).
        #[arg(long = "loop")]
        repeat: bool,
        /// Reprocess the raw frames (a recording made with --raw).
        #[arg(long)]
        reprocess: bool,
        /// A daemon configuration: its `[publish.qos]` sizes the services the replay creates
        /// (default: each service's own) and, with --reprocess, its pipeline reprocesses
        /// (default: the one recorded with the raw frames, `<prefix>/config`).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// The calibration reprocessed frames get: each frame's recorded one, the
        /// configuration's `[sensing] calibration_file`, or none.
        #[arg(long, value_enum, default_value = "recorded", requires = "reprocess")]
        calibration: CalibrationArg,
        /// Skip damaged chunks (their CRC fails) instead of refusing the file.
        #[arg(long)]
        salvage: bool,
        /// No progress line.
        #[arg(long, short)]
        quiet: bool,
    },
    /// What a recording holds: its channels and their counts, duration, radio frame sequence
    /// range and losses, who recorded it, and whether it is complete or damaged.
    Info {
        input: PathBuf,
        /// As JSON (for scripts).
        #[arg(long, conflicts_with = "config")]
        json: bool,
        /// Print the recorded daemon configuration (TOML) instead.
        #[arg(long)]
        config: bool,
    },
    /// Write a well-formed copy of a recording that was cut short (the recorder killed, the power
    /// lost, the disk full) or damaged: every intact chunk, the same channels and times.
    Recover {
        input: PathBuf,
        /// The MCAP file to write (refused if it exists, unless --force).
        #[arg(long, short, value_name = "FILE")]
        output: PathBuf,
        #[arg(long)]
        force: bool,
        /// No progress line.
        #[arg(long, short)]
        quiet: bool,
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
        #[arg(long, value_name = "K", requires = "input", conflicts_with = "sequence", allow_negative_numbers = true,
              value_parser = |s: &str| integer::<u64>(s, 0..=u64::MAX as i128))]
        frame: Option<u64>,
        /// With --input: the radio frame of this sequence number.
        #[arg(long, value_name = "N", requires = "input", allow_negative_numbers = true,
              value_parser = |s: &str| integer::<u64>(s, 0..=u64::MAX as i128))]
        sequence: Option<u64>,
        /// With --input: skip damaged chunks instead of refusing the file.
        #[arg(long, requires = "input")]
        salvage: bool,
        /// Picture size in pixels (at least 640 x 360).
        #[arg(long, value_name = "W", default_value_t = 1400, allow_negative_numbers = true,
              value_parser = |s: &str| integer::<u32>(s, 640..=16_384))]
        width: u32,
        #[arg(long, value_name = "H", default_value_t = 700, allow_negative_numbers = true,
              value_parser = |s: &str| integer::<u32>(s, 360..=16_384))]
        height: u32,
        /// Colour scale depth below the frame's peak, dB.
        #[arg(long, value_name = "DB", default_value_t = 40.0, allow_negative_numbers = true)]
        dynamic_range_db: f32,
    },
    /// The live view: a Foxglove WebSocket server with the detections, the strongest cells, the
    /// range-azimuth map, the voxel grid, the pose and the status as Foxglove messages (open it
    /// in the Foxglove app: Open connection, Foxglove WebSocket). Until Ctrl-C.
    Viz {
        /// Where the server listens. Anyone who can reach it sees the sensor's data: keep it on
        /// loopback (the default) and forward it (ssh -L 8765:127.0.0.1:8765), or name an
        /// address of a network you trust.
        #[arg(long, value_name = "ADDRESS:PORT", default_value = "127.0.0.1:8765")]
        listen: std::net::SocketAddr,
        /// Where the page for a browser is served (http://ADDRESS:PORT/): the range-azimuth
        /// heatmap, the detections from above, the status. Same caution as --listen.
        #[arg(long, value_name = "ADDRESS:PORT", default_value = "127.0.0.1:8766", conflicts_with = "no_page")]
        page: std::net::SocketAddr,
        /// No page, the Foxglove server only.
        #[arg(long)]
        no_page: bool,
        /// Strongest cells per frame on the cells cloud.
        #[arg(long, value_name = "N", default_value_t = 512, allow_negative_numbers = true,
              value_parser = |s: &str| integer::<usize>(s, 0..=1_000_000))]
        cloud_cells: usize,
        /// Cells and voxels are shown this far above the noise floor (the voxel grid's median), dB.
        #[arg(long, value_name = "DB", default_value_t = 15.0, allow_negative_numbers = true)]
        threshold_db: f32,
        /// Depth of the colour scales, dB.
        #[arg(long, value_name = "DB", default_value_t = 40.0, allow_negative_numbers = true)]
        dynamic_range_db: f32,
        /// Stop after this many seconds.
        #[arg(long, value_name = "S", allow_negative_numbers = true)]
        seconds: Option<f64>,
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
    Ok(user_runtime_dir().map_err(|e| e.to_string())?.join(prefix).join("control.sock"))
}

fn request(socket: &PathBuf, command: &str) -> Result<Reply, String> {
    let mut stream = UnixStream::connect(socket)
        .map_err(|e| format!("cannot connect to {} ({e}): is rascened running? (--socket PATH)", socket.display()))?;
    check_server(&stream, socket).map_err(|e| e.to_string())?;
    stream.set_read_timeout(Some(Duration::from_secs(5))).map_err(|e| e.to_string())?;
    writeln!(stream, "{{\"command\": \"{command}\"}}").map_err(|e| format!("{}: {e}", socket.display()))?;
    let mut line = String::new();
    BufReader::new(&stream).read_line(&mut line).map_err(|e| format!("{}: no reply: {e}", socket.display()))?;
    serde_json::from_str(&line).map_err(|e| format!("{}: unreadable reply ({e}): {line}", socket.display()))
}

fn print_status(s: &StatusReport) {
    print_figures(&s.to_message(0, 0));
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
    if !s.shared_memory.is_empty() {
        let mb = |bytes: u64| bytes as f64 / 1e6;
        let services: Vec<String> = s
            .shared_memory
            .iter()
            .map(|m| {
                let suffix = m.service.rsplit('/').next().unwrap_or(&m.service);
                format!("{suffix} {:.1} MB ({} x {})", mb(m.bytes), m.max_subscribers, m.subscriber_max_buffer_size)
            })
            .collect();
        println!(
            "shared memory: {:.1} MB reserved (subscribers x buffer): {}",
            mb(s.shared_memory_bytes),
            services.join(", ")
        );
    }
}

/// Progress on stderr when it is a terminal (one line, redrawn), notices always.
struct Terminal {
    /// What runs: "recording", "replaying", "recovering".
    doing: &'static str,
    show_progress: bool,
    line_shown: bool,
}

impl Terminal {
    fn new(doing: &'static str, quiet: bool) -> Terminal {
        use std::io::IsTerminal;
        Terminal { doing, show_progress: !quiet && std::io::stderr().is_terminal(), line_shown: false }
    }

    fn clear(&mut self) {
        if self.line_shown {
            eprint!("\r\x1b[2K");
            self.line_shown = false;
        }
    }
}

impl Observer for Terminal {
    fn progress(&mut self, p: &Progress) {
        if !self.show_progress {
            return;
        }
        let seconds = p.elapsed.as_secs_f64();
        let of = p.of_messages.map_or(String::new(), |m| format!(" of {m}"));
        eprint!(
            "\r\x1b[2K{}: {} frames, {}{of} messages, {:.1} MB, {:.1} MB/s, {} lost, {seconds:.1} s",
            self.doing,
            p.frames,
            p.messages,
            p.bytes as f64 / 1e6,
            p.bytes as f64 / 1e6 / seconds.max(1e-3),
            p.lost
        );
        let _ = std::io::stderr().flush();
        self.line_shown = true;
    }

    fn notice(&mut self, text: &str) {
        self.clear();
        eprintln!("rascene: {text}");
    }
}

impl Drop for Terminal {
    fn drop(&mut self) {
        self.clear();
    }
}

/// `--topics` names as kinds, or an error naming the accepted ones.
fn topic_kinds(names: &[String]) -> Result<Vec<NativeKind>, String> {
    names
        .iter()
        .map(|name| {
            NativeKind::ALL.into_iter().find(|k| k.suffix() == name.trim()).ok_or_else(|| {
                let accepted: Vec<_> = NativeKind::ALL.iter().map(|k| k.suffix()).collect();
                format!("--topics: unknown service {name:?}; accepted: {}", accepted.join(", "))
            })
        })
        .collect()
}

/// `--seconds` as a duration, or an error naming the accepted range.
fn seconds_arg(s: f64) -> Result<Duration, String> {
    Duration::try_from_secs_f64(s)
        .ok()
        .filter(|d| !d.is_zero())
        .ok_or_else(|| format!("--seconds {s}: accepted: more than 0 s"))
}

fn viz(prefix: &str, command: &Command) -> Result<(), String> {
    let Command::Viz { listen, page, no_page, cloud_cells, threshold_db, dynamic_range_db, seconds } = command else {
        unreachable!()
    };
    let mut options = VizOptions::new(prefix, *listen);
    options.page = (!no_page).then_some(*page);
    options.cloud_cells = *cloud_cells;
    options.threshold_db = *threshold_db;
    options.dynamic_range_db = *dynamic_range_db;
    options.duration = seconds.map(seconds_arg).transpose()?;
    let summary = viz::serve(&options, |serving| {
        for address in std::iter::once(serving.foxglove).chain(serving.page) {
            if !address.ip().is_loopback() {
                eprintln!("rascene: viz listens on {address}: whoever can reach it sees the sensor's data");
            }
        }
        // Lines a script can wait for, then the user's instructions.
        if let Some(page) = serving.page {
            println!("rascene viz: page on http://{page}/");
        }
        let address = serving.foxglove;
        println!("rascene viz: serving {prefix} on ws://{address}");
        eprintln!("  Foxglove: Open connection > Foxglove WebSocket > ws://{address}; Ctrl-C stops");
        let _ = std::io::stdout().flush();
    })
    .map_err(|e| e.to_string())?;
    let refused = if summary.refused > 0 {
        format!(", {} samples refused (header and payload disagree)", summary.refused)
    } else {
        String::new()
    };
    println!("rascene viz: {} radio frames in {:.1} s{refused}", summary.frames, summary.seconds);
    Ok(())
}

fn record(prefix: &str, command: &Command) -> Result<(), String> {
    let Command::Record { output, force, raw, topics, frames, seconds, cloud_cells, quiet } = command else {
        unreachable!()
    };
    let mut options = RecordOptions::new(prefix, output);
    options.raw = *raw;
    options.force = *force;
    options.frames = *frames;
    options.cloud_cells = *cloud_cells;
    options.topics = topics.as_deref().map(topic_kinds).transpose()?;
    options.duration = seconds.map(seconds_arg).transpose()?;
    let summary = recording::record(&options, &mut Terminal::new("recording", *quiet)).map_err(|e| e.to_string())?;
    if summary.interrupted {
        let of = match (frames, seconds) {
            (Some(n), _) => format!("{} of {n} frames", summary.frames),
            (None, Some(s)) => format!("{:.1} of {s} s", summary.seconds),
            (None, None) => format!("{} frames", summary.frames),
        };
        println!("{}: interrupted after {of}; the file is complete up to there", output.display());
    }
    println!(
        "{}: {} radio frames in {:.1} s ({} lost), {:.1} MB",
        output.display(),
        summary.frames,
        summary.seconds,
        summary.frames_lost,
        summary.bytes as f64 / 1e6
    );
    for (topic, count) in &summary.messages {
        let late = if summary.attached_late.contains(topic) { " (appeared after the start)" } else { "" };
        println!("  {topic}: {count} messages{late}");
    }
    Ok(())
}

fn replay(prefix: &str, command: &Command) -> Result<(), String> {
    let Command::Replay { input, max_rate, rate, repeat, reprocess, config, calibration, salvage, quiet } = command
    else {
        unreachable!()
    };
    let config = config.as_deref().map(DaemonConfig::from_path).transpose().map_err(|e| e.to_string())?;
    let qos = config.as_ref().map(|c| c.publish.qos.clone()).unwrap_or_default();
    let reprocess = match reprocess {
        false => None,
        true => Some(Reprocess {
            config,
            calibration: match calibration {
                CalibrationArg::Recorded => CalibrationChoice::Recorded,
                CalibrationArg::Configured => CalibrationChoice::Configured,
                CalibrationArg::None => CalibrationChoice::Uncalibrated,
            },
        }),
    };
    let rate = match (max_rate, rate) {
        (true, _) => ReplayRate::Max,
        (false, None) => ReplayRate::RECORDED,
        (false, Some(speed)) if ReplayRate::SPEEDS.contains(speed) => ReplayRate::Paced { speed: *speed },
        (false, Some(speed)) => {
            return Err(format!(
                "--rate {speed}: accepted: {} to {} (times the recorded pace)",
                ReplayRate::SPEEDS.start(),
                ReplayRate::SPEEDS.end()
            ))
        }
    };
    let options = ReplayOptions {
        input: input.clone(),
        prefix: prefix.to_string(),
        rate,
        repeat: *repeat,
        reprocess,
        salvage: *salvage,
        qos,
    };
    let mut terminal = Terminal::new("replaying", *quiet);
    let summary = recording::replay(&options, &mut terminal).map_err(|e| e.to_string())?;
    drop(terminal);
    if let Some(problems) = summary.read.problems(input) {
        eprintln!("rascene: warning: {problems}");
    }
    if summary.interrupted {
        println!(
            "{}: interrupted after {} of {} messages{}",
            input.display(),
            summary.messages - (summary.passes - 1) * summary.messages_per_pass,
            summary.messages_per_pass,
            if summary.passes > 1 { format!(" of pass {}", summary.passes) } else { String::new() }
        );
    }
    println!("{}: replayed in {:.1} s", input.display(), summary.seconds);
    if options.reprocess.is_some() {
        println!("  {} frames reprocessed into {}", summary.reprocessed, summary.reprocessed_into.join(", "));
    }
    for (service, count) in &summary.published {
        println!("  {service}: {count} published");
    }
    Ok(())
}

fn info(command: &Command) -> Result<(), String> {
    let Command::Info { input, json, config } = command else { unreachable!() };
    let info = recording::info(input, ReadMode::Salvage).map_err(|e| e.to_string())?;
    if *config {
        let text = info.configuration.as_deref().ok_or_else(|| {
            format!("{}: holds no configuration (<prefix>/config is recorded with --raw)", input.display())
        })?;
        print!("{text}");
    } else if *json {
        println!("{}", serde_json::to_string(&info).expect("serialises"));
    } else {
        print!("{}", info.describe());
    }
    Ok(())
}

fn recover(command: &Command) -> Result<(), String> {
    let Command::Recover { input, output, force, quiet } = command else { unreachable!() };
    let mut terminal = Terminal::new("recovering", *quiet);
    let summary = recording::recover(input, output, *force, &mut terminal).map_err(|e| e.to_string())?;
    drop(terminal);
    match summary.read.problems(input) {
        Some(problems) => println!("{problems}"),
        None => println!("{}: complete and intact", input.display()),
    }
    println!("{}: {} messages, {:.1} MB, well-formed", output.display(), summary.messages, summary.bytes as f64 / 1e6);
    Ok(())
}

fn quicklook(prefix: &str, command: &Command) -> Result<(), String> {
    let Command::Quicklook { output, input, frame, sequence, salvage, width, height, dynamic_range_db } = command
    else {
        unreachable!()
    };
    let picked = match input {
        Some(path) => {
            let pick = match (frame, sequence) {
                (_, Some(s)) => FramePick::Sequence(*s),
                (k, None) => FramePick::Index(k.unwrap_or(0)),
            };
            let mode = if *salvage { ReadMode::Salvage } else { ReadMode::Strict };
            recording::frame_from_recording(path, pick, mode).map(|(frame, report)| {
                if let Some(problems) = report.problems(path) {
                    eprintln!("rascene: warning: {problems}");
                }
                frame
            })
        }
        None => recording::frame_from_service(prefix, Duration::from_secs(5)),
    }
    .map_err(|e| e.to_string())?;
    let options =
        QuicklookOptions { width: *width, height: *height, dynamic_range_db: *dynamic_range_db, ..Default::default() };
    let png =
        render_png(&picked.header, &picked.cells, picked.points.as_deref(), &options).map_err(|e| e.to_string())?;
    std::fs::write(output, png).map_err(|e| format!("{}: {e}", output.display()))?;
    println!("{}: radio frame {}", output.display(), picked.header.stamp.sequence);
    Ok(())
}

/// The figures every status has, the daemon's answer and the published one alike: rate and
/// latency, drops by cause, board faults, RF, sensing, temperature, calibration.
fn print_figures(status: &DaemonStatus) {
    use rascene_proto::status::*;
    println!(
        "{:.1} frames/s ({} published) | latency p50 {:.1} ms max {:.1} ms | processing p50 {:.1} ms max {:.1} ms",
        status.frames_per_s,
        status.frames_published,
        status.latency_p50_ms,
        status.latency_max_ms,
        status.processing_p50_ms,
        status.processing_max_ms
    );
    println!(
        "since start: latency p99 {:.1} ms p99.9 {:.1} ms max {:.1} ms | processing p99 {:.1} ms max {:.1} ms",
        status.run_latency_p99_ms,
        status.run_latency_p999_ms,
        status.run_latency_max_ms,
        status.run_processing_p99_ms,
        status.run_processing_max_ms
    );
    println!(
        "dropped: processing behind {}, lost in sequence {}, publish errors {}",
        status.dropped_processing_behind, status.lost_in_sequence, status.publish_errors
    );
    println!(
        "board faults: timeouts {}, DMA {}, core {}, short transfers {}, missed interrupts {} (DMA resets {})",
        status.timeouts,
        status.dma_errors,
        status.core_errors,
        status.short_transfers,
        status.missed_interrupts,
        status.dma_resets
    );
    let flag = |bit| status.flags & bit != 0;
    let temperature = if status.temperature_c.is_nan() {
        "not read yet".to_string()
    } else {
        format!("{:.1} °C", status.temperature_c)
    };
    println!(
        "RF {}{} | sensing {} | temperature {temperature} | {}{}",
        if flag(FLAG_RF_ON) { "on" } else { "off" },
        if flag(FLAG_RF_REQUESTED) { "" } else { " (off by request)" },
        if flag(FLAG_SENSING_STOPPED) { "stopped by request" } else { "on" },
        if flag(FLAG_CALIBRATED) { "calibrated" } else { "uncalibrated" },
        if flag(FLAG_SIMULATED) { " | simulated board" } else { "" }
    );
    let sources: Vec<&str> =
        CLOCK_SOURCES.iter().filter(|s| status.clock_sources & s.bit != 0).map(|s| s.name).collect();
    let sources = if sources.is_empty() { "no time daemon seen".to_string() } else { sources.join(", ") };
    println!(
        "clock: {} (estimated error {}, {sources}) | board clock {}, jitter {:.1} us, drift {:+.1} ppm, steps {}",
        if flag(FLAG_CLOCK_SYNCHRONISED) { "synchronised" } else { "NOT synchronised" },
        if status.clock_est_error_us.is_nan() {
            "unknown".to_string()
        } else {
            format!("{:.0} us", status.clock_est_error_us)
        },
        if flag(FLAG_BOARD_CLOCK_SETTLED) { "settled" } else { "settling" },
        status.board_clock_jitter_us,
        status.board_clock_drift_ppm,
        status.board_clock_steps
    );
}

/// The latest `<prefix>/status`, for a daemon whose control socket this user cannot reach (or
/// a replay, which has none). Its payload counters are the published subset.
fn print_published_status(prefix: &str, status: &DaemonStatus, json: bool) {
    use rascene_proto::status::FLAG_PAYLOAD;
    let age_s = rascened::stats::unix_time_ns().saturating_sub(status.sys_timestamp_ns) as f64 / 1e9;
    if json {
        // Every field under its `DaemonStatus` name (MESSAGES.md); a temperature not read yet is null.
        let mut value = serde_json::to_value(rascene_proto::layout::FieldValues::of(status)).expect("serialises");
        value["source"] = format!("{prefix}/status").into();
        value["age_s"] = age_s.into();
        println!("{value}");
        return;
    }
    println!(
        "(from {prefix}/status, published {age_s:.1} s ago: no control socket answered, control commands need one)"
    );
    print_figures(status);
    if status.flags & FLAG_PAYLOAD != 0 {
        println!(
            "payload: accepted {} ({:.1} MB), refused {}, sent {} ({:.1} MB), comm DMA faults {}, resent {}",
            status.payload_accepted_packets,
            status.payload_accepted_bytes as f64 / 1e6,
            status.payload_refused_packets,
            status.payload_sent_packets,
            status.payload_sent_bytes as f64 / 1e6,
            status.payload_comm_dma_faults,
            status.payload_resent_packets
        );
    } else {
        println!("payload: off");
    }
}

fn fail(e: impl std::fmt::Display) -> ExitCode {
    eprintln!("rascene: {e}");
    ExitCode::FAILURE
}

fn main() -> ExitCode {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let cli = Cli::parse();
    let local = match &cli.command {
        Command::Record { .. } => Some(record(&cli.prefix, &cli.command)),
        Command::Replay { .. } => Some(replay(&cli.prefix, &cli.command)),
        Command::Quicklook { .. } => Some(quicklook(&cli.prefix, &cli.command)),
        Command::Info { .. } => Some(info(&cli.command)),
        Command::Recover { .. } => Some(recover(&cli.command)),
        Command::Viz { .. } => Some(viz(&cli.prefix, &cli.command)),
        _ => None,
    };
    if let Some(result) = local {
        return match result {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => fail(e),
        };
    }
    let (command, target) = match &cli.command {
        Command::Status { target, .. } => ("status", target),
        Command::RfOff(target) => ("rf_off", target),
        Command::RfOn(target) => ("rf_on", target),
        Command::ReloadCalibration(target) => ("reload_calibration", target),
        Command::StopSensing(target) => ("stop_sensing", target),
        Command::StartSensing(target) => ("start_sensing", target),
        _ => unreachable!("handled above"),
    };
    let socket = match target.socket.clone().map_or_else(|| default_socket(&cli.prefix), Ok) {
        Ok(socket) => socket,
        Err(e) => return fail(e),
    };
    let reply = match request(&socket, command) {
        Ok(reply) => reply,
        Err(e) => {
            // A status is also published: read it there when the socket is not reachable (a
            // replay has none; another user's daemon has its own).
            if let Command::Status { json, target: ControlTarget { socket: None } } = &cli.command {
                if let Ok(status) = recording::latest_status(&cli.prefix, Duration::from_secs(2)) {
                    print_published_status(&cli.prefix, &status, *json);
                    return ExitCode::SUCCESS;
                }
            }
            return fail(e);
        }
    };
    if !reply.ok {
        return fail(reply.error.as_deref().unwrap_or("the daemon refused"));
    }
    match (&cli.command, &reply.status) {
        (Command::Status { json: true, .. }, Some(status)) => {
            println!("{}", serde_json::to_string(status).expect("serialises"))
        }
        (Command::Status { json: false, .. }, Some(status)) => print_status(status),
        _ => println!("{}", reply.message.as_deref().unwrap_or("done")),
    }
    ExitCode::SUCCESS
}
