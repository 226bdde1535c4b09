//! The daemon's real-time core: an acquisition thread that owns the board, a processing thread
//! that owns the pipeline and the publisher, and crossbeam channels between them that carry
//! the Rx DMA buffers themselves (no sample is copied between the threads).
//!
//! Rx buffers circulate: free -> armed in the DMA -> filled, to processing -> free. When
//! processing still holds every buffer at a frame's completion, the acquisition drops that
//! frame (counted) and re-arms its buffer: it never waits for processing. Nor does
//! publishing wait for subscribers (safe overflow).
//!
//! RF safety: the acquisition kicks the FPGA watchdog only after a good frame while
//! processing keeps up, so a hung processing thread, a hung acquisition or a killed process
//! all end with RF off within the watchdog timeout; a clean stop turns RF off at once (the
//! board's drop).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread;
use std::time::Instant;

use crossbeam_channel::{bounded, Receiver, Sender, TryRecvError};
use rascene_driver::{Board, BoardConfig, CommTx, DmaBuffer, FrameInfo};
use rascene_proto::radio_frame::{
    FrameStamp, RadioFrameHeader, FLAG_ADC_CLIPPED, FLAG_CALIBRATED, FLAG_CLOCK_UNSETTLED, FLAG_CLOCK_UNSYNCHRONISED,
    FLAG_INCOMPLETE, FLAG_PAYLOAD, FLAG_POSE_VALID, FLAG_RF_OFF, FLAG_SIMULATED,
};
use tracing::{error, info, warn};

use crate::board::BoardSetup;
use crate::config::DaemonConfig;
use crate::control::ControlHandle;
use crate::error::DaemonError;
use crate::outputs::{OutputTables, Outputs};
use crate::payload::tx::{SensingBurst, SensingLane};
use crate::payload::{Ingest, IngestSnapshot, PayloadReceiver, TxCounters, TxScheduler, TxSnapshot};
use crate::pose::{PoseConfig, PoseSource, PoseSourceKind, ServicePoseSource};
use crate::publisher::Publishing;
use crate::stats::Stats;
use crate::system_clock::SystemClockState;
use rascene_dsp::pipeline::Pipeline;
use rascene_dsp::tx::SensingWaveform;
use rascene_proto::calibration::CalibrationTable;
use rascene_proto::ipc::{PublishError, RadioFramePublisher};
use rascene_proto::Complex32;

/// The pose source `[pose] source` chose; a service source is opened on the processing thread
/// (iceoryx2 ports stay on the thread that made them).
enum PosePlan {
    None,
    Ready(Box<dyn PoseSource + Send>),
    Service(PoseConfig),
}

impl PosePlan {
    fn choose(config: &PoseConfig, board_source: Option<Box<dyn PoseSource + Send>>) -> Result<PosePlan, DaemonError> {
        Ok(match config.source {
            PoseSourceKind::Auto => board_source.map_or(PosePlan::None, PosePlan::Ready),
            PoseSourceKind::None => PosePlan::None,
            PoseSourceKind::SimGroundTruth => PosePlan::Ready(board_source.ok_or_else(|| {
                rascene_proto::ConfigError::invalid(
                    "pose.source",
                    "\"sim_ground_truth\" needs the simulated board (--sim); accepted here: \"auto\", \"none\", \"service\"",
                )
            })?),
            PoseSourceKind::Service => PosePlan::Service(config.clone()),
        })
    }

    fn open(self, prefix: &str, stats: &Stats) -> Result<Option<Box<dyn PoseSource>>, PublishError> {
        Ok(match self {
            PosePlan::None => None,
            PosePlan::Ready(source) => Some(source),
            PosePlan::Service(config) => {
                let source = ServicePoseSource::open(prefix, &config)?;
                info!(service = source.service(), max_gap_s = config.max_gap_s, "interpolating poses");
                stats.pose_service.store(true, Ordering::Relaxed);
                Some(Box::new(source))
            }
        })
    }
}

/// How a run ends.
#[derive(Debug, Clone, Default)]
pub struct RunLimits {
    /// Stop with success after this many published frames.
    pub max_frames: Option<u64>,
}

/// A frame in flight from acquisition to processing.
struct Job {
    buffer: Box<dyn DmaBuffer>,
    info: FrameInfo,
    /// Frames the acquisition dropped (processing behind) since the previous job: they are in
    /// the counter gap before this frame, and counted as dropped, not as lost.
    dropped_before: u64,
    /// The payload burst the frame sent, if not the fill pattern.
    burst: Option<SensingBurst>,
}

/// The acquisition's ends of the sensing lane: the next frames' payload bursts, and where a
/// burst goes back when its frame is not processed.
struct BurstPorts {
    next: Receiver<SensingBurst>,
    back: Sender<SensingBurst>,
}

/// The payload stream of a running daemon: its ingest and its Tx thread.
struct PayloadStream {
    ingest: Ingest,
    tx_counters: Arc<TxCounters>,
    tx: Option<thread::JoinHandle<()>>,
}

/// The sensing lane (payload in the sensing symbols) and its ends, when the payload rides in
/// them; all `None` when it does not.
#[derive(Default)]
struct SensingLaneParts {
    /// The Tx scheduler's end.
    lane: Option<SensingLane>,
    /// The acquisition's ends.
    ports: Option<BurstPorts>,
    /// Where the processing returns a frame's burst.
    returns: Option<Sender<SensingBurst>>,
}

impl SensingLaneParts {
    /// The lane over `tx_bursts` when `[payload] sensing_symbols` can be honoured: a one-hot
    /// schedule (a coded one's beams cancel toward a peer) and spare frame-burst buffers.
    fn open(config: &DaemonConfig, tx_bursts: Vec<Box<dyn DmaBuffer>>) -> Result<Self, DaemonError> {
        if !matches!(config.sensing.schedule, rascene_proto::schedule::FrameSchedule::OneHot) {
            info!("payload stays out of the sensing symbols: a coded schedule's beams cancel toward a peer");
            return Ok(SensingLaneParts::default());
        }
        if tx_bursts.is_empty() {
            info!("payload stays out of the sensing symbols: this board backend has no spare frame-burst buffers");
            return Ok(SensingLaneParts::default());
        }
        let (lane, next, back) = SensingLane::new(tx_bursts, &config.numerology, config.payload.modulation)
            .map_err(|e| DaemonError::Payload(e.to_string()))?;
        Ok(SensingLaneParts {
            lane: Some(lane),
            ports: Some(BurstPorts { next, back: back.clone() }),
            returns: Some(back),
        })
    }
}

/// `[sensing] calibration_file`, loaded and checked against the numerology, if there is one.
fn load_calibration(config: &DaemonConfig) -> Result<Option<CalibrationTable>, DaemonError> {
    let Some(path) = &config.sensing.calibration_file else { return Ok(None) };
    let table = CalibrationTable::load(path, &config.numerology)?;
    info!(
        "calibration {}: background {}, pair gains {} (Tx->Rx delay {:.3} ns)",
        path.display(),
        if table.has_background() { "yes" } else { "no" },
        if table.has_pair_gains() { "yes" } else { "no" },
        table.tx_rx_delay_s * 1e9
    );
    Ok(Some(table))
}

/// A running daemon. Dropping it stops it.
pub struct Daemon {
    stop: Arc<AtomicBool>,
    stats: Arc<Stats>,
    acquisition: Option<thread::JoinHandle<Result<(), DaemonError>>>,
    processing: Option<thread::JoinHandle<Result<(), DaemonError>>>,
    payload: Option<PayloadStream>,
    service: String,
    /// For the control socket's `reload_calibration`.
    reload: Sender<CalibrationTable>,
    calibration_file: Option<std::path::PathBuf>,
    numerology: rascene_proto::numerology::OfdmNumerology,
    simulated: bool,
}

impl Daemon {
    /// [`Daemon::start_with_payload`] without the payload stream: sensing only.
    pub fn start(config: &DaemonConfig, setup: BoardSetup, limits: RunLimits) -> Result<Daemon, DaemonError> {
        Self::start_with_payload(config, setup, limits, None)
    }

    /// Configures the board, starts processing (which creates the publisher) and then
    /// acquisition. With `runtime` and `[payload] enabled`, also the payload stream: the ingest
    /// sockets on `runtime` and the Tx thread on the communication stream. Errors here leave
    /// RF off.
    pub fn start_with_payload(
        config: &DaemonConfig,
        setup: BoardSetup,
        limits: RunLimits,
        runtime: Option<&tokio::runtime::Handle>,
    ) -> Result<Daemon, DaemonError> {
        config.validate()?;
        let BoardSetup { mut board, rx_buffers, simulated, pose_source, comm, tx_bursts } = setup;
        let pose_plan = PosePlan::choose(&config.pose, pose_source)?;
        let numerology = config.numerology.clone();
        let payload_runtime = match (runtime, config.payload.enabled, comm.is_some()) {
            (Some(runtime), true, true) => Some(runtime),
            (Some(_), true, false) => {
                warn!("payload stream off: this board backend has no communication stream (rascene-comm-dma)");
                None
            }
            _ => None,
        };
        let comm_beam =
            payload_runtime.map(|_| config.payload.beam_weights(&config.geometry(), numerology.wavelength_m()));
        board.configure(&BoardConfig {
            numerology: numerology.clone(),
            schedule: config.sensing.schedule,
            watchdog_timeout: config.watchdog_timeout(),
            comm_beam,
        })?;
        let comm_tx = match (payload_runtime, comm) {
            (Some(_), Some(parts)) => Some(CommTx::open(parts, &numerology)?),
            _ => None,
        };
        let lane = match comm_tx.is_some() && config.payload.sensing_symbols {
            true => SensingLaneParts::open(config, tx_bursts)?,
            false => SensingLaneParts::default(),
        };
        SensingWaveform::fill_pattern(&numerology).write_burst(&numerology, board.tx_samples_mut());
        let calibration = load_calibration(config)?;
        let grid = config.grid.resolve(&numerology)?;
        let frame_period_ns = (1e9 / numerology.frame_rate_hz).round() as u64;
        let mut output_tables = OutputTables::new(&config.outputs, &grid, frame_period_ns, config.point_spread(&grid));
        let pipeline = config.pipeline(grid, calibration.as_ref());
        output_tables.describe_measurement(
            &numerology,
            config.sensing.schedule,
            pipeline.fill_pattern_x(),
            calibration.as_ref(),
            config.processing_toml(),
        );

        if let Some(warning) = config.realtime.lock_memory_if_configured() {
            warn!("{warning}");
        }
        let stop = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(Stats::default());
        // A simulated board paced as fast as processed keeps no real time: its clock cannot map
        // onto the system's, and the restarts of the mapping are not steps of either clock.
        #[cfg(feature = "sim")]
        let fast_paced = simulated && config.sim.pacing == crate::board::sim::SimPacing::Fast;
        #[cfg(not(feature = "sim"))]
        let fast_paced = false;
        stats.board_clock_fast_paced.store(fast_paced, Ordering::Relaxed);
        // Before the first frame is stamped; the supervisor reads it again every second.
        stats.set_system_clock(SystemClockState::read());
        stats.calibrated.store(calibration.is_some(), Ordering::Relaxed);
        let (reload, reloads) = bounded::<CalibrationTable>(1);
        let (free_tx, free_rx) = bounded::<Box<dyn DmaBuffer>>(rx_buffers.len());
        let (job_tx, job_rx) = bounded::<Job>(rx_buffers.len());
        for b in rx_buffers {
            free_tx.send(b).expect("capacity equals the buffer count");
        }
        let grid_summary = pipeline.grid().summary();
        let (processing, service) = Processing {
            frames: FrameInputs {
                template: header_template(&pipeline, simulated, calibration.is_some()),
                pipeline,
                jobs: job_rx,
                free: free_tx,
                bursts_back: lane.returns,
                reloads,
                stats: stats.clone(),
                max_frames: limits.max_frames,
            },
            output_tables,
            pose_plan,
            publishing: Publishing::new(&config.publish.service_prefix, &config.publish.qos, stats.clone()),
            stop: stop.clone(),
        }
        .spawn()?;

        // Every socket is bound before RF can go on: one that cannot be bound (a port or path in
        // use) stops the start with nothing aired.
        let ingest = match (payload_runtime, comm_tx.is_some()) {
            (Some(runtime), true) => Some(Ingest::start(&config.payload, runtime)?),
            _ => None,
        };
        let acquisition = Acquisition {
            board,
            rf: config.sensing.rf,
            timing: AcquisitionTiming {
                frame_timeout: config.frame_timeout(),
                paused_poll: (config.watchdog_timeout() / 4).min(PAUSED_POLL_MAX),
            },
            max_faults: config.board.max_consecutive_faults,
            realtime: config.realtime.clone(),
            free: free_rx,
            jobs: job_tx,
            bursts: lane.ports,
            stats: stats.clone(),
            stop: stop.clone(),
        }
        .spawn()?;
        info!(service = service.as_str(), grid = grid_summary.as_str(), "publishing radio frames");
        let mut daemon = Daemon {
            stop,
            stats,
            acquisition: Some(acquisition),
            processing: Some(processing),
            payload: None,
            service,
            reload,
            calibration_file: config.sensing.calibration_file.clone(),
            numerology: numerology.clone(),
            simulated,
        };
        if let (Some(comm), Some(ingest)) = (comm_tx, ingest) {
            // On error the daemon drops here: both threads stop and RF goes off.
            daemon.payload = Some(daemon.start_payload(config, comm, lane.lane, ingest)?);
        }
        Ok(daemon)
    }

    fn start_payload(
        &self,
        config: &DaemonConfig,
        comm: CommTx,
        sensing_lane: Option<SensingLane>,
        (ingest, packets): (Ingest, PayloadReceiver),
    ) -> Result<PayloadStream, DaemonError> {
        let in_sensing_symbols = sensing_lane.is_some();
        let p = &config.payload;
        let tx_counters = Arc::new(TxCounters::default());
        let scheduler = TxScheduler::new(comm, packets, &config.numerology, p, sensing_lane, tx_counters.clone())
            .map_err(|e| DaemonError::Payload(e.to_string()))?;
        let stop = self.stop.clone();
        let tx = thread::Builder::new()
            .name("rascene-tx".into())
            .spawn(move || scheduler.run(&stop))
            .map_err(|_| DaemonError::ThreadDied("payload Tx"))?;
        info!(
            unix = %ingest.unix_socket_path().display(),
            udp = %ingest.udp_label(),
            modulation = ?p.modulation,
            beam_azimuth_deg = p.beam_azimuth_deg,
            beam_elevation_deg = p.beam_elevation_deg,
            in_sensing_symbols,
            "payload stream: ingest open"
        );
        Ok(PayloadStream { ingest, tx_counters, tx: Some(tx) })
    }

    /// What the control socket acts on ([`crate::control`]).
    pub fn control(&self) -> ControlHandle {
        ControlHandle {
            stats: self.stats.clone(),
            payload: self.payload.as_ref().map(|p| (p.ingest.counters(), p.tx_counters.clone())),
            calibration_file: self.calibration_file.clone(),
            numerology: self.numerology.clone(),
            reload: self.reload.clone(),
            requests: Default::default(),
            simulated: self.simulated,
        }
    }

    /// The payload stream's counters: ingest and Tx; `None` without the stream.
    pub fn payload_status(&self) -> Option<(IngestSnapshot, TxSnapshot)> {
        self.payload.as_ref().map(|p| (p.ingest.snapshot(), p.tx_counters.snapshot()))
    }

    /// Where the ingest listens: the Unix socket path and the UDP address (when enabled).
    pub fn payload_endpoints(&self) -> Option<(std::path::PathBuf, Option<std::net::SocketAddr>)> {
        self.payload.as_ref().map(|p| (p.ingest.unix_socket_path().to_path_buf(), p.ingest.udp_local_addr()))
    }

    pub fn stats(&self) -> &Arc<Stats> {
        &self.stats
    }

    pub fn service(&self) -> &str {
        &self.service
    }

    /// True once the daemon stops by itself (frame limit reached, or a fatal fault).
    pub fn finished(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }

    /// Asks both threads to stop; [`Daemon::join`] waits for them.
    pub fn request_stop(&self) {
        self.stop.store(true, Ordering::SeqCst);
    }

    /// Waits for both threads; the first error wins.
    pub fn join(mut self) -> Result<(), DaemonError> {
        self.join_threads()
    }

    fn join_threads(&mut self) -> Result<(), DaemonError> {
        if let Some(tx) = self.payload.as_mut().and_then(|p| p.tx.take()) {
            if tx.join().is_err() {
                error!("the payload Tx thread panicked");
            }
        }
        let acquisition =
            self.acquisition.take().map(|h| h.join().unwrap_or(Err(DaemonError::ThreadDied("acquisition"))));
        let processing = self.processing.take().map(|h| h.join().unwrap_or(Err(DaemonError::ThreadDied("processing"))));
        acquisition.unwrap_or(Ok(())).and(processing.unwrap_or(Ok(())))
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        self.request_stop();
        let _ = self.join_threads();
    }
}

/// The header fields every radio frame of `pipeline` shares.
pub fn header_template(pipeline: &Pipeline, simulated: bool, calibrated: bool) -> RadioFrameHeader {
    let flags = if simulated { FLAG_SIMULATED } else { 0 } | if calibrated { FLAG_CALIBRATED } else { 0 };
    RadioFrameHeader { stamp: FrameStamp { flags, ..FrameStamp::default() }, ..pipeline.grid().radio_frame_header() }
}

/// The acquisition thread: it owns the board, arms the Rx buffers, hands completed frames to
/// the processing and keeps RF and the watchdog as the daemon's health allows.
struct Acquisition {
    board: Board,
    /// `[sensing] rf`: RF on at start.
    rf: bool,
    timing: AcquisitionTiming,
    /// `[board] max_consecutive_faults`.
    max_faults: u32,
    realtime: crate::realtime::RealtimeConfig,
    free: Receiver<Box<dyn DmaBuffer>>,
    jobs: Sender<Job>,
    bursts: Option<BurstPorts>,
    stats: Arc<Stats>,
    stop: Arc<AtomicBool>,
}

impl Acquisition {
    fn spawn(self) -> Result<thread::JoinHandle<Result<(), DaemonError>>, DaemonError> {
        thread::Builder::new()
            .name("rascene-acq".into())
            .spawn(move || {
                for warning in self.realtime.apply_to_current_thread() {
                    warn!("{warning}");
                }
                let stop = self.stop.clone();
                let result = self.run();
                if let Err(e) = &result {
                    error!("acquisition stopped: {e}");
                }
                stop.store(true, Ordering::SeqCst);
                result
            })
            .map_err(|_| DaemonError::ThreadDied("acquisition"))
    }

    fn run(self) -> Result<(), DaemonError> {
        let Acquisition { mut board, rf, timing, max_faults, free, jobs, bursts, stats, stop, .. } = self;
        let (stats, stop) = (&*stats, &*stop);
        // The payload burst of the frame armed now; `None`: the board's fill burst.
        let next_burst = || bursts.as_ref().and_then(|b| b.next.try_recv().ok());
        let give_back = |burst: Option<SensingBurst>| {
            if let (Some(burst), Some(ports)) = (burst, bursts.as_ref()) {
                let _ = ports.back.send(burst);
            }
        };
        let first = free.recv().map_err(|_| DaemonError::ThreadDied("processing"))?;
        let mut armed_burst = next_burst();
        arm(&mut board, first, &armed_burst)?;
        board.start(rf)?;
        let mut consecutive_faults = 0u32;
        let mut dropped_before = 0u64;
        let mut rf_was_wanted = rf;
        let mut frames_since_temperature = TEMPERATURE_EVERY_FRAMES;
        while !stop.load(Ordering::SeqCst) {
            if !stats.sensing_requested.load(Ordering::Relaxed) {
                // Between frames: the next one is armed and stays armed for the resume.
                board.pause_trigger();
                stats.sensing_paused.store(true, Ordering::Relaxed);
                info!("sensing stopped (control socket): no frames; RF and the payload stream go on");
                while !stop.load(Ordering::SeqCst) && !stats.sensing_requested.load(Ordering::Relaxed) {
                    // The daemon is healthy: the FPGA watchdog keeps RF on while the payload streams.
                    board.kick_watchdog();
                    stats.paused_heartbeats.fetch_add(1, Ordering::Relaxed);
                    follow_rf_request(&mut board, rf, true, &mut rf_was_wanted, stats);
                    stats.rf_on.store(board.rf_on(), Ordering::Relaxed);
                    thread::sleep(timing.paused_poll);
                }
                if stop.load(Ordering::SeqCst) {
                    break;
                }
                board.resume_trigger();
                stats.sensing_paused.store(false, Ordering::Relaxed);
                info!("sensing started (control socket)");
            }
            match board.wait_frame(timing.frame_timeout) {
                Ok(frame) => {
                    consecutive_faults = 0;
                    // The core latched whether RF was on for every symbol of the burst.
                    let mut sent_burst = armed_burst.take();
                    if let Some(burst) = sent_burst.as_mut() {
                        burst.aired = frame.info.rf_on_throughout();
                    }
                    let next = match free.try_recv() {
                        Ok(next) => Some(next),
                        Err(TryRecvError::Empty) => None,
                        Err(TryRecvError::Disconnected) => break,
                    };
                    let keeping_up = next.is_some();
                    armed_burst = next_burst();
                    match next {
                        Some(next) => {
                            arm(&mut board, next, &armed_burst)?;
                            board.kick_watchdog();
                            let job = Job { buffer: frame.buffer, info: frame.info, burst: sent_burst, dropped_before };
                            if jobs.send(job).is_err() {
                                break;
                            }
                            dropped_before = 0;
                        }
                        None => {
                            // Processing holds every buffer: drop this frame rather than wait, and
                            // do not kick the watchdog (a hung processing thread must end RF).
                            stats.dropped_processing_behind.fetch_add(1, Ordering::Relaxed);
                            dropped_before += 1;
                            give_back(sent_burst);
                            arm(&mut board, frame.buffer, &armed_burst)?;
                        }
                    }
                    follow_rf_request(&mut board, rf, keeping_up, &mut rf_was_wanted, stats);
                    frames_since_temperature += 1;
                    if frames_since_temperature >= TEMPERATURE_EVERY_FRAMES {
                        frames_since_temperature = 0;
                        match board.temperature_c() {
                            Ok(t) => stats.set_temperature_c(t),
                            Err(e) => warn!("cannot read the Sivers temperature: {e}"),
                        }
                    }
                    stats.rf_on.store(board.rf_on(), Ordering::Relaxed);
                }
                Err(fault) => {
                    consecutive_faults += 1;
                    warn!("frame lost: {}", fault.error);
                    if consecutive_faults >= max_faults {
                        stats.set_driver(board.counters());
                        give_back(armed_burst.take());
                        return Err(DaemonError::TooManyFaults {
                            consecutive: consecutive_faults,
                            last: fault.error.to_string(),
                        });
                    }
                    if let Some(buffer) = fault.buffer {
                        // The DMA was reset: the armed burst may not have gone out whole.
                        give_back(armed_burst.take());
                        armed_burst = next_burst();
                        arm(&mut board, buffer, &armed_burst)?;
                    }
                    // Otherwise the transfers stay armed, the burst with them, for the next frame start.
                }
            }
            stats.set_driver(board.counters());
            stats.set_board_clock(board.clock_map());
        }
        board.stop();
        give_back(armed_burst.take());
        stats.rf_on.store(false, Ordering::Relaxed);
        Ok(())
    }
}

/// Frames between readings of the Sivers die temperature (about once a second at 10 frames/s).
const TEMPERATURE_EVERY_FRAMES: u32 = 10;

/// How long the acquisition thread waits for a frame, and how often it kicks the watchdog and
/// reads the control socket's requests while sensing is stopped (a quarter of the watchdog
/// timeout, at most [`PAUSED_POLL_MAX`]).
struct AcquisitionTiming {
    frame_timeout: std::time::Duration,
    paused_poll: std::time::Duration,
}

const PAUSED_POLL_MAX: std::time::Duration = std::time::Duration::from_millis(20);

/// Turns RF off or on as the control socket asks (`rf` false: the configuration keeps RF off),
/// and back on after a watchdog expiry once processing keeps up again.
fn follow_rf_request(board: &mut Board, rf: bool, keeping_up: bool, rf_was_wanted: &mut bool, stats: &Stats) {
    let rf_on = board.rf_on();
    let wanted = rf && stats.rf_requested.load(Ordering::Relaxed);
    if !wanted && rf_on {
        info!("RF off (control socket)");
        board.rf_off();
    } else if wanted && !rf_on && keeping_up {
        if *rf_was_wanted {
            warn!("RF was off (watchdog); processing keeps up again, re-enabling RF");
            stats.rf_reenabled.fetch_add(1, Ordering::Relaxed);
        } else {
            info!("RF on (control socket)");
        }
        board.reenable_rf();
    }
    *rf_was_wanted = wanted;
}

/// Arms the next frame with its payload burst, or the board's fill burst.
fn arm(board: &mut Board, rx: Box<dyn DmaBuffer>, burst: &Option<SensingBurst>) -> Result<(), DaemonError> {
    board.arm_with_burst(rx, burst.as_ref().map(|b| &*b.buffer)).map_err(|f| f.error.into())
}

/// The header bits that say a frame is not a measurement of the scene: RF off for its whole burst
/// ([`FLAG_RF_OFF`]), or for part of it ([`FLAG_INCOMPLETE`]).
pub(crate) fn measurement_flags(info: &FrameInfo) -> u64 {
    if info.rf_off_throughout() {
        FLAG_RF_OFF
    } else if !info.rf_on_throughout() {
        FLAG_INCOMPLETE
    } else {
        0
    }
}

/// What the pipeline reads of one frame.
pub struct Measured<'a> {
    /// The Rx burst.
    pub rx: &'a [u8],
    /// The exact X the sensing symbols carried; `None`: the fill pattern.
    pub sent: Option<&'a [Complex32]>,
    pub clipped_samples: u32,
}

/// Why a frame was not published whole.
#[derive(Debug, thiserror::Error)]
pub enum FramePublishError {
    /// The radio frame did not go out (nor its outputs).
    #[error("{0}")]
    RadioFrame(PublishError),
    /// The radio frame went out; a raw or derived output did not.
    #[error("{0}")]
    Output(PublishError),
}

impl From<FramePublishError> for PublishError {
    fn from(error: FramePublishError) -> PublishError {
        match error {
            FramePublishError::RadioFrame(e) | FramePublishError::Output(e) => e,
        }
    }
}

/// Processes one frame into a loaned radio-frame sample and publishes it with the raw and
/// derived outputs; `finish_header` completes the header (the pose) after the DSP. The daemon's
/// processing thread and `rascene replay --reprocess` both go through here.
pub fn process_and_publish(
    pipeline: &mut Pipeline,
    publisher: &RadioFramePublisher,
    outputs: &mut Outputs,
    header: RadioFrameHeader,
    measured: Measured,
    finish_header: impl FnOnce(&mut RadioFrameHeader),
) -> Result<(), FramePublishError> {
    let mut frame = publisher.loan(header).map_err(FramePublishError::RadioFrame)?;
    let s = pipeline.process_sent(measured.rx, measured.sent, frame.payload_mut());
    let h = frame.header_mut();
    h.peak = s.peak;
    h.noise_floor = s.noise_floor;
    if s.peak == 0.0 {
        // Not a sample of noise in the whole burst: a live receiver always digitises some, so
        // the buffer was never written.
        h.stamp.flags |= FLAG_INCOMPLETE;
    }
    finish_header(h);
    let header = *frame.header();
    // The outputs read the radio frame where it lies, in the loaned sample, before it is sent.
    // SAFETY: `Pipeline::process` writes every cell (its contract, checked by its tests).
    let cells = unsafe { frame.payload_assume_init() };
    let raw = outputs.publish_raw(&header, measured.rx, measured.sent, measured.clipped_samples);
    let derived = raw.and(outputs.publish(cells, &header, pipeline.pair_cirs()));
    // SAFETY: as above, every cell is written.
    unsafe { frame.send() }.map_err(FramePublishError::RadioFrame)?;
    derived.map_err(FramePublishError::Output)
}

/// The processing thread: it owns the pipeline and the publishers (created on it: iceoryx2
/// ports stay on the thread that made them), turns each frame the acquisition hands over into
/// a radio frame and its outputs, and gives the buffer back.
struct Processing {
    frames: FrameInputs,
    output_tables: OutputTables,
    pose_plan: PosePlan,
    publishing: Publishing,
    stop: Arc<AtomicBool>,
}

/// What the processing thread works on besides its ports: the pipeline and its channels.
struct FrameInputs {
    pipeline: Pipeline,
    /// The header fields every radio frame shares ([`header_template`]).
    template: RadioFrameHeader,
    jobs: Receiver<Job>,
    free: Sender<Box<dyn DmaBuffer>>,
    bursts_back: Option<Sender<SensingBurst>>,
    reloads: Receiver<CalibrationTable>,
    stats: Arc<Stats>,
    max_frames: Option<u64>,
}

impl Processing {
    /// Starts the thread and returns once its services exist, with the radio frame's name, or
    /// with what kept them from being created (the thread has ended then).
    fn spawn(self) -> Result<(thread::JoinHandle<Result<(), DaemonError>>, String), DaemonError> {
        let (ready_tx, ready_rx) = bounded::<Result<String, PublishError>>(1);
        let processing = thread::Builder::new()
            .name("rascene-proc".into())
            .spawn(move || {
                // The outputs first: a subscriber that sees `<prefix>/radio_frame` finds every
                // enabled output's service too.
                let publishing = &self.publishing;
                let ports = self.output_tables.into_outputs(publishing).and_then(|outputs| {
                    let publisher = publishing.radio_frame(self.frames.pipeline.cells())?;
                    Ok((publisher, outputs, self.pose_plan.open(publishing.prefix(), &self.frames.stats)?))
                });
                let (publisher, outputs, pose_source) = match ports {
                    Ok(ports) => ports,
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return Ok(());
                    }
                };
                info!(services = ?outputs.services(), "publishing derived outputs");
                let _ = ready_tx.send(Ok(publisher.service().to_string()));
                let stop = self.stop.clone();
                let result = FrameLoop { frames: self.frames, publisher, outputs, pose_source }.run(&stop);
                if result.is_err() {
                    stop.store(true, Ordering::SeqCst);
                }
                result
            })
            .map_err(|_| DaemonError::ThreadDied("processing"))?;
        match ready_rx.recv() {
            Ok(Ok(service)) => Ok((processing, service)),
            Ok(Err(e)) => {
                let _ = processing.join();
                Err(e.into())
            }
            Err(_) => Err(DaemonError::ThreadDied("processing")),
        }
    }
}

/// The processing thread once its publishers exist.
struct FrameLoop {
    frames: FrameInputs,
    publisher: RadioFramePublisher,
    outputs: Outputs,
    pose_source: Option<Box<dyn PoseSource>>,
}

impl FrameLoop {
    fn run(self, stop: &AtomicBool) -> Result<(), DaemonError> {
        let FrameLoop { frames, publisher, mut outputs, mut pose_source } = self;
        let FrameInputs { mut pipeline, template, jobs, free, bursts_back, reloads, stats, max_frames } = frames;
        let stats = &*stats;
        let mut last_sequence: Option<u64> = None;
        let mut published = 0u64;
        let mut template = template;
        while let Ok(job) = jobs.recv() {
            if let Ok(table) = reloads.try_recv() {
                pipeline.recalibrate(Some(&table));
                template.stamp.flags |= FLAG_CALIBRATED;
                stats.calibrated.store(true, Ordering::Relaxed);
                info!("calibration reloaded (Tx->Rx delay {:.3} ns)", table.tx_rx_delay_s * 1e9);
                if let Err(e) = outputs.publish_calibration(&table, job.info.frame_counter) {
                    stats.publish_errors.fetch_add(1, Ordering::Relaxed);
                    warn!("{e}");
                }
            }
            let started = Instant::now();
            let Job { buffer, info, burst, dropped_before } = job;
            if let Some(last) = last_sequence {
                // The gap less what the acquisition dropped itself: frames that never reached it.
                let gap = info.frame_counter.saturating_sub(last + 1);
                stats.lost_in_sequence.fetch_add(gap.saturating_sub(dropped_before), Ordering::Relaxed);
            }
            last_sequence = Some(info.frame_counter);
            let mut header = template;
            header.stamp.sequence = info.frame_counter;
            header.stamp.hw_timestamp_ns = info.hw_timestamp_ns;
            header.stamp.sys_timestamp_ns = info.sys_timestamp_ns;
            if info.clipped_samples > 0 {
                header.stamp.flags |= FLAG_ADC_CLIPPED;
            }
            header.stamp.flags |= measurement_flags(&info);
            if !stats.clock_synchronised.load(Ordering::Relaxed) {
                header.stamp.flags |= FLAG_CLOCK_UNSYNCHRONISED;
            }
            if !info.clock_settled {
                header.stamp.flags |= FLAG_CLOCK_UNSETTLED;
            }
            if burst.is_some() {
                header.stamp.flags |= FLAG_PAYLOAD;
            }
            let sent = burst.as_ref().map(|b| b.sent.as_slice());
            let measured = Measured { rx: buffer.as_slice(), sent, clipped_samples: info.clipped_samples };
            let result = process_and_publish(&mut pipeline, &publisher, &mut outputs, header, measured, |h| {
                // Looked up after the DSP, the latest moment before the outputs need it: a tracker's
                // pose of this frame's time has had the acquisition and processing time to arrive.
                if let Some(source) = pose_source.as_mut() {
                    match source.pose(&info) {
                        Some(pose) => {
                            h.stamp.position_m = pose.position_m;
                            h.stamp.orientation_xyzw = pose.orientation_xyzw;
                            h.stamp.flags |= FLAG_POSE_VALID;
                        }
                        None => {
                            stats.frames_without_pose.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    if let Some(c) = source.counters() {
                        stats.poses_accepted.store(c.accepted, Ordering::Relaxed);
                        stats.poses_rejected.store(c.rejected(), Ordering::Relaxed);
                    }
                }
            });
            // The buffers go back before anything else can fail.
            if let (Some(burst), Some(back)) = (burst, bursts_back.as_ref()) {
                let _ = back.send(burst);
            }
            if free.send(buffer).is_err() {
                break;
            }
            match result {
                Ok(()) => {}
                Err(FramePublishError::Output(e)) => {
                    stats.publish_errors.fetch_add(1, Ordering::Relaxed);
                    warn!("{e}");
                }
                Err(FramePublishError::RadioFrame(e)) => {
                    stats.publish_errors.fetch_add(1, Ordering::Relaxed);
                    warn!("{e}");
                    continue;
                }
            }
            let processing_us = started.elapsed().as_micros().min(u32::MAX as u128) as u32;
            let now_ns = crate::stats::unix_time_ns();
            let latency_us = (now_ns.saturating_sub(info.sys_timestamp_ns) / 1000).min(u32::MAX as u64) as u32;
            stats.record_frame(info.hw_timestamp_ns, latency_us, processing_us);
            published += 1;
            if max_frames.is_some_and(|m| published >= m) {
                info!(published, "frame limit reached");
                stop.store(true, Ordering::SeqCst);
                break;
            }
        }
        Ok(())
    }
}
