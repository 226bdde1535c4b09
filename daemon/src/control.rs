//! The control socket (`[control]`): a local Unix stream socket of JSON lines, for
//! `rascene status` and scripts.
//!
//! ```text
//! client -> daemon:  {"command": "status"}            one request per line (at most 4096 bytes)
//! daemon -> client:  {"ok": true, "status": {...}}    one reply per line
//! ```
//!
//! | command | does |
//! |---|---|
//! | `status` | the figures of the status line, as [`StatusReport`] |
//! | `rf_off` | turns RF off; frames keep running on receiver noise, the payload stream pauses |
//! | `rf_on` | turns RF back on (if `[sensing] rf` allows it) |
//! | `reload_calibration` | reads `[sensing] calibration_file` again and applies it from the next frame; a file that does not load changes nothing |
//! | `stop_sensing` | stops the frame trigger after the current frame: no radio frames; RF, the watchdog and the payload stream go on (systemd's watchdog too) |
//! | `start_sensing` | starts the frame trigger again |
//!
//! A line that is not one of these gets `{"ok": false, "error": "..."}` and changes nothing;
//! the connection goes on. A line longer than 4096 bytes closes the connection.
//!
//! At most `max_connections` (16) connections are open at once: one more closes the oldest, so
//! a newcomer is always served, however many connections another client holds. A connection
//! that sends no complete line, or does not take its reply, within `idle_timeout_s` (10 s) gets
//! an error reply naming the key and is closed: idle clients and partial lines cannot hold the
//! daemon's descriptors.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::sync::Arc;
use std::time::Duration;

use crossbeam_channel::Sender;
use rascene_proto::calibration::CalibrationTable;
use rascene_proto::error::check_range;
use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::status::{self, DaemonStatus};
use rascene_proto::ConfigError;
use serde::{Deserialize, Serialize};
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::{UnixListener, UnixStream};
use tracing::{info, warn};

use crate::local_socket::{self, SocketFile};
use crate::payload::{IngestCounters, IngestSnapshot, TxCounters, TxSnapshot};
use crate::stats::{ServiceMemory, Stats, StatsSnapshot};
use crate::system_clock::SystemClockState;

/// The longest request line accepted.
pub const MAX_REQUEST_BYTES: usize = 4096;

/// `[control]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    /// Open the control socket.
    pub enabled: bool,
    /// Its path; the directory is created when missing. 1 to 107 bytes.
    pub socket_path: PathBuf,
    /// Its permission bits (connecting needs write permission), 0 to 0o777.
    pub socket_mode: u32,
    /// Connections open at once; one more closes the oldest. 1 to 1024.
    pub max_connections: usize,
    /// A connection that sends no complete request line, or does not take a reply, for this
    /// long is closed (idle clients and partial lines hold no descriptor for ever), s; 0.1 to
    /// 3600.
    pub idle_timeout_s: f64,
}

impl Default for ControlConfig {
    fn default() -> Self {
        ControlConfig {
            enabled: true,
            socket_path: PathBuf::from("/run/rascene/control.sock"),
            socket_mode: 0o660,
            max_connections: 16,
            idle_timeout_s: 10.0,
        }
    }
}

impl ControlConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        let len = self.socket_path.as_os_str().len();
        if len == 0 || len > 107 || self.socket_path.file_name().is_none() {
            return Err(ConfigError::out_of_range(
                "control.socket_path",
                format!("{:?}", self.socket_path),
                "a file path of 1 to 107 bytes (the Unix socket address limit)",
            ));
        }
        if self.socket_mode > 0o777 {
            return Err(ConfigError::out_of_range(
                "control.socket_mode",
                format!("{:#o}", self.socket_mode),
                "permission bits 0o000 to 0o777",
            ));
        }
        check_range("control.max_connections", self.max_connections, 1, 1024, "connections")?;
        check_range("control.idle_timeout_s", self.idle_timeout_s, 0.1, 3600.0, "s")?;
        Ok(())
    }

    fn idle_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.idle_timeout_s)
    }
}

/// A request line: exactly `{"command": ...}`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RequestLine {
    pub command: Request,
}

/// The commands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Request {
    Status,
    RfOff,
    RfOn,
    ReloadCalibration,
    StopSensing,
    StartSensing,
}

/// A reply line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reply {
    pub ok: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub message: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub status: Option<StatusReport>,
}

impl Reply {
    fn error(error: impl Into<String>) -> Reply {
        Reply { ok: false, error: Some(error.into()), message: None, status: None }
    }

    fn done(message: impl Into<String>) -> Reply {
        Reply { ok: true, error: None, message: Some(message.into()), status: None }
    }
}

/// The daemon's figures, as `status` reports them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusReport {
    /// Published radio frames per second over the last second.
    pub frames_per_s: f64,
    pub frames_published: u64,
    /// Frame start to publish, and processing per frame, over the recent frames, ms.
    pub latency_p50_ms: f64,
    pub latency_max_ms: f64,
    pub processing_p50_ms: f64,
    pub processing_max_ms: f64,
    pub dropped_processing_behind: u64,
    pub lost_in_sequence: u64,
    pub publish_errors: u64,
    /// Board faults: timeouts, DMA errors, core errors, short transfers, missed interrupts.
    pub timeouts: u64,
    pub dma_errors: u64,
    pub core_errors: u64,
    pub short_transfers: u64,
    pub missed_interrupts: u64,
    pub dma_resets: u64,
    pub rf_on: bool,
    /// RF as the control socket last asked (`rf_off` / `rf_on`).
    pub rf_requested: bool,
    /// Sensing runs; false after `stop_sensing` (then no frames are published, by request).
    pub sensing: bool,
    /// Sivers die temperature, °C (read about once a second); null before the first reading.
    pub temperature_c: Option<f64>,
    pub calibrated: bool,
    /// The board is the simulator.
    pub simulated: bool,
    pub payload: Option<PayloadReport>,
    /// What the published services reserve in shared memory, bytes, and each service's share.
    #[serde(default)]
    pub shared_memory_bytes: u64,
    #[serde(default)]
    pub shared_memory: Vec<ServiceMemory>,
    /// Over every frame since the daemon started (a histogram at constant memory), ms: frame
    /// start to publish at p99 and p99.9 and its maximum, processing at p99 and its maximum.
    #[serde(default)]
    pub run_latency_p99_ms: f64,
    #[serde(default)]
    pub run_latency_p999_ms: f64,
    #[serde(default)]
    pub run_latency_max_ms: f64,
    #[serde(default)]
    pub run_processing_p99_ms: f64,
    #[serde(default)]
    pub run_processing_max_ms: f64,
    /// The system clock's discipline (the kernel's view, and the time daemons seen running).
    #[serde(default)]
    pub system_clock: SystemClockState,
    /// The board-to-system clock mapping.
    #[serde(default)]
    pub board_clock: BoardClockReport,
}

/// The board-to-system clock mapping, for reports.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct BoardClockReport {
    pub settled: bool,
    pub jitter_us: f64,
    pub drift_ppm: f64,
    pub steps: u64,
    pub rejected: u64,
}

/// The payload stream's counters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PayloadReport {
    pub accepted_packets: u64,
    pub accepted_bytes: u64,
    pub refused_packets: u64,
    pub refused_oversized: u64,
    pub refused_malformed: u64,
    pub refused_rx_overflow: u64,
    pub sent_packets: u64,
    pub sent_bytes: u64,
    pub sensing_packets: u64,
    pub comm_dma_faults: u64,
    pub sensing_frames_not_aired: u64,
    pub resent_packets: u64,
}

impl PayloadReport {
    fn of(ingest: &IngestSnapshot, tx: &TxSnapshot) -> PayloadReport {
        PayloadReport {
            accepted_packets: ingest.accepted_packets,
            accepted_bytes: ingest.accepted_bytes,
            refused_packets: ingest.refused_packets(),
            refused_oversized: ingest.refused_oversized,
            refused_malformed: ingest.refused_malformed,
            refused_rx_overflow: ingest.refused_rx_overflow,
            sent_packets: tx.packets_sent,
            sent_bytes: tx.bytes_sent,
            sensing_packets: tx.sensing_packets,
            comm_dma_faults: tx.dma_faults,
            sensing_frames_not_aired: tx.sensing_frames_not_aired,
            resent_packets: tx.packets_resent,
        }
    }
}

impl StatusReport {
    /// The `<prefix>/status` message of these figures, the `sequence`-th.
    pub fn to_message(&self, sequence: u64, sys_timestamp_ns: u64) -> DaemonStatus {
        let flag = |set: bool, bit: u64| if set { bit } else { 0 };
        let p = self.payload.as_ref();
        let count = |f: fn(&PayloadReport) -> u64| p.map_or(0, f);
        DaemonStatus {
            sequence,
            sys_timestamp_ns,
            frames_published: self.frames_published,
            frames_per_s: self.frames_per_s,
            latency_p50_ms: self.latency_p50_ms,
            latency_max_ms: self.latency_max_ms,
            processing_p50_ms: self.processing_p50_ms,
            processing_max_ms: self.processing_max_ms,
            dropped_processing_behind: self.dropped_processing_behind,
            lost_in_sequence: self.lost_in_sequence,
            publish_errors: self.publish_errors,
            timeouts: self.timeouts,
            dma_errors: self.dma_errors,
            core_errors: self.core_errors,
            short_transfers: self.short_transfers,
            missed_interrupts: self.missed_interrupts,
            dma_resets: self.dma_resets,
            temperature_c: self.temperature_c.unwrap_or(f64::NAN),
            flags: flag(self.rf_on, status::FLAG_RF_ON)
                | flag(self.rf_requested, status::FLAG_RF_REQUESTED)
                | flag(self.calibrated, status::FLAG_CALIBRATED)
                | flag(p.is_some(), status::FLAG_PAYLOAD)
                | flag(self.simulated, status::FLAG_SIMULATED)
                | flag(!self.sensing, status::FLAG_SENSING_STOPPED)
                | flag(self.system_clock.synchronised, status::FLAG_CLOCK_SYNCHRONISED)
                | flag(self.board_clock.settled, status::FLAG_BOARD_CLOCK_SETTLED),
            payload_accepted_packets: count(|p| p.accepted_packets),
            payload_accepted_bytes: count(|p| p.accepted_bytes),
            payload_refused_packets: count(|p| p.refused_packets),
            payload_sent_packets: count(|p| p.sent_packets),
            payload_sent_bytes: count(|p| p.sent_bytes),
            payload_resent_packets: count(|p| p.resent_packets),
            payload_comm_dma_faults: count(|p| p.comm_dma_faults),
            run_latency_p99_ms: self.run_latency_p99_ms,
            run_latency_p999_ms: self.run_latency_p999_ms,
            run_latency_max_ms: self.run_latency_max_ms,
            run_processing_p99_ms: self.run_processing_p99_ms,
            run_processing_max_ms: self.run_processing_max_ms,
            clock_est_error_us: self.system_clock.est_error_us.unwrap_or(f64::NAN),
            clock_max_error_us: self.system_clock.max_error_us.unwrap_or(f64::NAN),
            clock_offset_us: self.system_clock.offset_us.unwrap_or(f64::NAN),
            clock_sources: self.system_clock.sources,
            board_clock_jitter_us: self.board_clock.jitter_us,
            board_clock_drift_ppm: self.board_clock.drift_ppm,
            board_clock_steps: self.board_clock.steps,
            ..DaemonStatus::default()
        }
    }

    pub fn of(
        s: &StatsSnapshot,
        payload: Option<(IngestSnapshot, TxSnapshot)>,
        simulated: bool,
        shared_memory: Vec<ServiceMemory>,
    ) -> StatusReport {
        let d = &s.driver;
        StatusReport {
            frames_per_s: s.frames_per_s,
            frames_published: s.frames_published,
            latency_p50_ms: s.latency_p50_us as f64 / 1e3,
            latency_max_ms: s.latency_max_us as f64 / 1e3,
            processing_p50_ms: s.processing_p50_us as f64 / 1e3,
            processing_max_ms: s.processing_max_us as f64 / 1e3,
            dropped_processing_behind: s.dropped_processing_behind,
            lost_in_sequence: s.lost_in_sequence,
            publish_errors: s.publish_errors,
            timeouts: d.timeouts,
            dma_errors: d.dma_errors,
            core_errors: d.core_errors,
            short_transfers: d.short_transfers,
            missed_interrupts: d.missed_interrupts,
            dma_resets: d.dma_resets,
            rf_on: s.rf_on,
            rf_requested: s.rf_requested,
            sensing: !s.sensing_paused && s.sensing_requested,
            temperature_c: s.temperature_c,
            calibrated: s.calibrated,
            simulated,
            payload: payload.map(|(i, t)| PayloadReport::of(&i, &t)),
            shared_memory_bytes: shared_memory.iter().map(|s| s.bytes).sum(),
            shared_memory,
            run_latency_p99_ms: s.run_latency.p99_us as f64 / 1e3,
            run_latency_p999_ms: s.run_latency.p999_us as f64 / 1e3,
            run_latency_max_ms: s.run_latency.max_us as f64 / 1e3,
            run_processing_p99_ms: s.run_processing.p99_us as f64 / 1e3,
            run_processing_max_ms: s.run_processing.max_us as f64 / 1e3,
            system_clock: s.system_clock,
            board_clock: BoardClockReport {
                settled: s.board_clock.settled,
                jitter_us: s.board_clock.jitter_ns / 1e3,
                drift_ppm: s.board_clock.drift_ppm,
                steps: s.board_clock.steps,
                rejected: s.board_clock.rejected,
            },
        }
    }
}

/// What the control socket acts on: shared with the daemon's threads.
#[derive(Clone)]
pub struct ControlHandle {
    pub(crate) stats: Arc<Stats>,
    pub(crate) payload: Option<(Arc<IngestCounters>, Arc<TxCounters>)>,
    pub(crate) calibration_file: Option<PathBuf>,
    pub(crate) numerology: OfdmNumerology,
    pub(crate) reload: Sender<CalibrationTable>,
    pub(crate) requests: Arc<AtomicU64>,
    pub(crate) simulated: bool,
}

impl ControlHandle {
    pub fn status(&self) -> StatusReport {
        let payload = self.payload.as_ref().map(|(i, t)| (i.snapshot(), t.snapshot()));
        StatusReport::of(&self.stats.snapshot(), payload, self.simulated, self.stats.shared_memory())
    }

    /// Carries out one request line.
    pub fn execute(&self, line: &str) -> Reply {
        self.requests.fetch_add(1, Relaxed);
        let request = match serde_json::from_str::<RequestLine>(line) {
            Ok(r) => r.command,
            Err(e) => {
                return Reply::error(format!(
                    "not a request ({e}); send one JSON object per line: {{\"command\": \"status\" | \"rf_off\" | \
                     \"rf_on\" | \"reload_calibration\" | \"stop_sensing\" | \"start_sensing\"}}"
                ))
            }
        };
        match request {
            Request::Status => Reply { ok: true, error: None, message: None, status: Some(self.status()) },
            Request::RfOff => {
                self.stats.rf_requested.store(false, Relaxed);
                info!("control: RF off requested");
                Reply::done("RF off from the next frame; frames keep running, the payload stream pauses")
            }
            Request::RfOn => {
                self.stats.rf_requested.store(true, Relaxed);
                info!("control: RF on requested");
                Reply::done("RF on from the next frame (if [sensing] rf is true)")
            }
            Request::StopSensing => {
                self.stats.sensing_requested.store(false, Relaxed);
                info!("control: sensing stop requested");
                Reply::done("sensing stops after the current frame: no radio frames; RF and the payload stream go on")
            }
            Request::StartSensing => {
                self.stats.sensing_requested.store(true, Relaxed);
                info!("control: sensing start requested");
                Reply::done("sensing starts again with the next frame period")
            }
            Request::ReloadCalibration => {
                let Some(path) = &self.calibration_file else {
                    return Reply::error("no [sensing] calibration_file is configured: nothing to reload");
                };
                match CalibrationTable::load(path, &self.numerology) {
                    Ok(table) => match self.reload.try_send(table) {
                        Ok(()) => {
                            info!("control: calibration {} reloaded", path.display());
                            Reply::done(format!("{} loaded; applied from the next frame", path.display()))
                        }
                        Err(_) => Reply::error("a reload is already pending; try again after the next frame"),
                    },
                    Err(e) => Reply::error(format!("{e}; the calibration in use is kept")),
                }
            }
        }
    }
}

/// The running control socket: serves until dropped (then removes its file).
pub struct ControlServer {
    _socket_file: SocketFile,
    task: tokio::task::JoinHandle<()>,
}

impl Drop for ControlServer {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// The control socket could not be set up.
#[derive(Debug, thiserror::Error)]
#[error("control.socket_path = {path:?}: {reason}")]
pub struct ControlSocketError {
    pub path: PathBuf,
    pub reason: local_socket::LocalSocketError,
}

/// The control socket bound but not yet served: bound before the daemon starts, so that a
/// socket that cannot be bound (a live daemon on it, a bad directory) stops the start before RF
/// goes on.
pub struct BoundControl {
    listener: std::os::unix::net::UnixListener,
    socket_file: SocketFile,
    limits: ConnectionLimits,
    path: PathBuf,
}

impl BoundControl {
    pub fn bind(config: &ControlConfig) -> Result<BoundControl, ControlSocketError> {
        let socket_error = |reason| ControlSocketError { path: config.socket_path.clone(), reason };
        let (listener, socket_file) =
            local_socket::bind(&config.socket_path, config.socket_mode, "control.socket_path").map_err(socket_error)?;
        let limits = ConnectionLimits { max_connections: config.max_connections, idle_timeout: config.idle_timeout() };
        Ok(BoundControl { listener, socket_file, limits, path: config.socket_path.clone() })
    }

    /// Serves `handle`'s daemon on `runtime` until the server is dropped.
    pub fn serve(
        self,
        handle: ControlHandle,
        runtime: &tokio::runtime::Handle,
    ) -> Result<ControlServer, ControlSocketError> {
        let _entered = runtime.enter();
        let listener = UnixListener::from_std(self.listener).map_err(|e| ControlSocketError {
            path: self.path.clone(),
            reason: local_socket::LocalSocketError::Socket { what: "cannot register with the I/O runtime", source: e },
        })?;
        let task = runtime.spawn(accept_loop(listener, handle, self.limits));
        info!(socket = %self.path.display(), "control socket listening");
        Ok(ControlServer { _socket_file: self.socket_file, task })
    }
}

/// What the clients may hold of the daemon: `max_connections` connections, each for a bounded
/// idle time.
struct ConnectionLimits {
    max_connections: usize,
    idle_timeout: Duration,
}

async fn accept_loop(listener: UnixListener, handle: ControlHandle, limits: ConnectionLimits) {
    // Oldest first. When all slots are taken, the oldest connection is closed for the newcomer:
    // a client that opens many connections and sends nothing holds no slot for long, and a
    // newcomer (`rascene status`, whose request follows at once) is always served.
    let mut open: std::collections::VecDeque<tokio::task::JoinHandle<()>> = Default::default();
    let mut evicted = 0u64;
    loop {
        match listener.accept().await {
            Ok((stream, _)) => {
                open.retain(|task| !task.is_finished());
                if open.len() >= limits.max_connections {
                    if let Some(oldest) = open.pop_front() {
                        oldest.abort();
                    }
                    evicted += 1;
                    // Logged at the 1st, 2nd, 4th, 8th... eviction: a flood does not flood the log.
                    if evicted.is_power_of_two() {
                        warn!(
                            evicted,
                            "control socket: {} connections open (control.max_connections); closed the oldest",
                            limits.max_connections
                        );
                    }
                }
                open.push_back(tokio::spawn(serve_connection(stream, handle.clone(), limits.idle_timeout)));
            }
            Err(e) => {
                // EMFILE and the like: do not spin on a listener that stays readable.
                warn!("control socket: accept failed: {e}");
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    }
}

async fn serve_connection(stream: UnixStream, handle: ControlHandle, idle: Duration) {
    let (read, mut write) = stream.into_split();
    let mut lines = BufReader::new(read.take_limited()).lines();
    loop {
        let line = match tokio::time::timeout(idle, lines.next_line()).await {
            Ok(Ok(Some(line))) => line,
            Ok(Ok(None)) => return,
            Ok(Err(e)) => {
                let reply = Reply::error(format!("{e}; closing the connection"));
                let _ = tokio::time::timeout(idle, write_reply(&mut write, &reply)).await;
                return;
            }
            Err(_) => {
                let reply = Reply::error(format!(
                    "no complete request line within {} s (control.idle_timeout_s); closing the connection",
                    idle.as_secs_f64()
                ));
                let _ = tokio::time::timeout(idle, write_reply(&mut write, &reply)).await;
                return;
            }
        };
        if line.trim().is_empty() {
            continue;
        }
        // Off the I/O runtime: `reload_calibration` reads a file, and the runtime also serves the
        // payload ingest and the other control clients.
        let reply = {
            let handle = handle.clone();
            match tokio::task::spawn_blocking(move || handle.execute(&line)).await {
                Ok(reply) => reply,
                Err(e) => Reply::error(format!("the command failed: {e}")),
            }
        };
        // A client that does not read its replies is closed too.
        if !matches!(tokio::time::timeout(idle, write_reply(&mut write, &reply)).await, Ok(Ok(()))) {
            return;
        }
    }
}

async fn write_reply(write: &mut tokio::net::unix::OwnedWriteHalf, reply: &Reply) -> std::io::Result<()> {
    let mut text = serde_json::to_string(reply).expect("replies serialise");
    text.push('\n');
    write.write_all(text.as_bytes()).await
}

/// A reader that fails a line longer than [`MAX_REQUEST_BYTES`] instead of buffering it.
trait TakeLimited: Sized {
    fn take_limited(self) -> LineLimit<Self>;
}

impl<R: tokio::io::AsyncRead + Unpin> TakeLimited for R {
    fn take_limited(self) -> LineLimit<R> {
        LineLimit { inner: self, since_newline: 0 }
    }
}

struct LineLimit<R> {
    inner: R,
    since_newline: usize,
}

impl<R: tokio::io::AsyncRead + Unpin> tokio::io::AsyncRead for LineLimit<R> {
    fn poll_read(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &mut tokio::io::ReadBuf<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        let before = buf.filled().len();
        let poll = std::pin::Pin::new(&mut self.inner).poll_read(cx, buf);
        if poll.is_ready() {
            for &b in &buf.filled()[before..] {
                self.since_newline = if b == b'\n' { 0 } else { self.since_newline + 1 };
                if self.since_newline > MAX_REQUEST_BYTES {
                    return std::task::Poll::Ready(Err(std::io::Error::new(
                        std::io::ErrorKind::InvalidData,
                        format!("a request line longer than {MAX_REQUEST_BYTES} bytes"),
                    )));
                }
            }
        }
        poll
    }
}
