//! What the driver needs of any board, checked the same way on every back-end it runs on: the
//! simulator in process (`--sim`) and `hwsim serve` in a process of its own through the Linux
//! back-ends (UIO, u-dma-buf, spidev and interrupt sockets), as a real board will be (the same
//! checks, a third `BackEnd`). Asserted on board time and frame counters, not on the wall
//! clock, except where the watchdog itself measures wall-clock time.
//!
//! Needs the `hwsim` binary built (see `rascene_tests::processes`).

use std::ffi::OsStr;
use std::time::Duration;

use rascene_driver::{Board, BoardConfig, DmaBuffer, DriverError, Frame, FrameFault};
use rascene_dsp::tx::SensingWaveform;
use rascene_hwsim::serve::BoardStatus;
use rascene_hwsim::{Scene, SimBoard};
use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::regmap::{core, sivers};
use rascene_proto::schedule::FrameSchedule;
use rascene_tests::processes::{HwsimServe, ScratchDir};
use rascene_tests::test_config;
use rascened::board::linux::open_linux_board;
use rascened::board::sim::open_sim_board;
use rascened::board::BoardSetup;
use rascened::config::DaemonConfig;

const STARTUP_TIMEOUT: Duration = Duration::from_secs(60);
/// Generous for a frame of a loaded 2-core host (frames are 100 ms apart on the board clock).
const FRAME_TIMEOUT: Duration = Duration::from_secs(10);

#[derive(Debug, Clone, Copy)]
enum BackEnd {
    InProcess,
    Serve,
}

const BACK_ENDS: [BackEnd; 2] = [BackEnd::InProcess, BackEnd::Serve];

/// A board opened on one back-end, and what observes it from outside the driver.
struct BoardUnderTest {
    setup: BoardSetup,
    numerology: OfdmNumerology,
    observer: Observer,
    _scratch: ScratchDir,
}

enum Observer {
    InProcess(SimBoard),
    Serve(HwsimServe),
}

impl Observer {
    /// The board's STATUS as the board itself has it, once `accept` holds (the served board
    /// writes its status file a few times a second).
    fn status_when(&self, accept: impl Fn(&BoardStatus) -> bool) -> BoardStatus {
        match self {
            Observer::InProcess(sim) => {
                let deadline = std::time::Instant::now() + STARTUP_TIMEOUT;
                loop {
                    let status = BoardStatus::of(sim);
                    if accept(&status) || std::time::Instant::now() > deadline {
                        return status;
                    }
                    std::thread::sleep(Duration::from_millis(5));
                }
            }
            Observer::Serve(serve) => serve.wait_for_status("the condition", STARTUP_TIMEOUT, accept).0,
        }
    }
}

/// An empty scene: the Tx->Rx leakage is the whole echo.
fn open(back_end: BackEnd) -> BoardUnderTest {
    let scratch = ScratchDir::new(&format!("conformance-{back_end:?}").to_lowercase());
    match back_end {
        BackEnd::InProcess => {
            let config = test_config("conformance");
            let (setup, sim) = open_sim_board(&config, Scene::empty()).expect("simulated board opens");
            BoardUnderTest {
                setup,
                numerology: config.numerology,
                observer: Observer::InProcess(sim),
                _scratch: scratch,
            }
        }
        BackEnd::Serve => {
            let scene = scratch.path().join("empty.toml");
            std::fs::write(&scene, "").unwrap();
            let args = [OsStr::new("--scene"), scene.as_os_str(), OsStr::new("--pacing"), OsStr::new("fast")];
            let serve = HwsimServe::start(scratch.path(), &args, STARTUP_TIMEOUT);
            let text = std::fs::read_to_string(serve.layout.daemon_config()).expect("hwsim serve writes a config");
            let config = DaemonConfig::from_toml_str(&text).expect("its config parses");
            let setup = open_linux_board(&config).expect("the Linux back-ends open the served board");
            BoardUnderTest { setup, numerology: config.numerology, observer: Observer::Serve(serve), _scratch: scratch }
        }
    }
}

fn configure(board: &mut Board, numerology: &OfdmNumerology, watchdog_timeout: Duration) {
    board
        .configure(&BoardConfig {
            numerology: numerology.clone(),
            schedule: FrameSchedule::OneHot,
            watchdog_timeout,
            comm_beam: None,
        })
        .expect("the board takes the default configuration");
    SensingWaveform::fill_pattern(numerology).write_burst(numerology, board.tx_samples_mut());
}

/// Frame starts the core may skip in a row, in [`next_frame`], before the test gives up.
const MAX_SKIPPED_FRAMES: usize = 8;

/// The next frame, its buffer re-armed at once (the acquisition's cycle). A frame start the core
/// skipped because no buffer was armed in time (RX_OVERFLOW with TX_UNDERRUN: a loaded host, or
/// the watchdog test's pause), and a completion our transfer did not see through (armed in the
/// middle of a frame, after such a pause: the transfer stays armed for the next frame start), are
/// passed over as the daemon passes them over, the buffer (when the driver hands it back) armed
/// again; a few in a row, never a wrong frame.
fn next_frame(board: &mut Board) -> (rascene_driver::FrameInfo, f64) {
    for _ in 0..MAX_SKIPPED_FRAMES {
        match board.wait_frame(FRAME_TIMEOUT) {
            Ok(Frame { info, buffer }) => {
                let power = mean_power(buffer.as_slice());
                board.arm(buffer).map_err(|f| f.error).expect("re-arm");
                return (info, power);
            }
            Err(FrameFault { error: DriverError::CoreError { .. } | DriverError::StaleCompletion { .. }, buffer }) => {
                if let Some(buffer) = buffer {
                    board.arm(buffer).map_err(|f| f.error).expect("re-arm after a skipped frame");
                }
            }
            Err(fault) => panic!("a frame: {}", fault.error),
        }
    }
    panic!("{MAX_SKIPPED_FRAMES} frame starts skipped in a row")
}

/// Mean power of an int16 I/Q burst, LSB^2.
fn mean_power(burst: &[u8]) -> f64 {
    let samples = burst.chunks_exact(2).map(|b| i16::from_le_bytes([b[0], b[1]]) as f64);
    let (sum, n) = samples.fold((0.0, 0usize), |(s, n), v| (s + v * v, n + 1));
    sum / n.max(1) as f64
}

fn start(board: &mut Board, rx_buffers: &mut Vec<Box<dyn DmaBuffer>>, rf: bool) {
    board.arm(rx_buffers.pop().expect("an Rx buffer")).map_err(|f| f.error).expect("arm");
    board.start(rf).expect("start");
}

#[test]
fn every_back_end_identifies_as_the_documented_board() {
    for back_end in BACK_ENDS {
        let under_test = open(back_end);
        let id = under_test.setup.board.identity();
        assert_eq!(id.core_version, core::VERSION_VALUE, "{back_end:?}");
        assert_eq!(id.chip_id, sivers::CHIP_ID_EDER_B, "{back_end:?}");
        assert!(!under_test.setup.rx_buffers.is_empty(), "{back_end:?}: Rx buffers");
        let status = under_test.observer.status_when(|_| true);
        assert!(!status.rf_on && !status.running, "{back_end:?}: opened, nothing runs and RF is off: {status:?}");
    }
}

#[test]
fn every_back_end_delivers_counted_frames_one_period_apart_on_the_board_clock_with_rf_as_asked() {
    for back_end in BACK_ENDS {
        let mut under_test = open(back_end);
        let numerology = under_test.numerology.clone();
        let period_ns = (1e9 / numerology.frame_rate_hz).round() as u64;
        let BoardSetup { board, rx_buffers, .. } = &mut under_test.setup;
        configure(board, &numerology, Duration::from_secs(5));

        // RF off: noise only, every symbol of every frame latched as RF off.
        start(board, rx_buffers, false);
        let mut previous: Option<rascene_driver::FrameInfo> = None;
        let mut off_power = 0.0;
        for _ in 0..5 {
            let (info, power) = next_frame(board);
            board.kick_watchdog();
            assert_eq!(info.symbols as usize, numerology.symbols_per_frame, "{back_end:?}");
            assert!(info.rf_off_throughout(), "{back_end:?}: RF off for the whole burst: {info:?}");
            if let Some(previous) = previous {
                // Re-armed at once, on a host that keeps up: no frame in between, unless the
                // host was too slow, which the counter then shows as a gap of whole periods.
                let frames = info.frame_counter - previous.frame_counter;
                assert!(frames >= 1, "{back_end:?}: counters increase");
                assert_eq!(
                    info.hw_timestamp_ns - previous.hw_timestamp_ns,
                    frames * period_ns,
                    "{back_end:?}: frame starts are whole periods apart on the board clock"
                );
            }
            previous = Some(info);
            off_power = power;
        }

        // RF on: the Tx->Rx leakage stands far above the noise of the RF-off frames.
        board.reenable_rf();
        let (mut info, mut on_power) = next_frame(board);
        // The frame under way when RF went on is partly on.
        if !info.rf_on_throughout() {
            (info, on_power) = next_frame(board);
        }
        board.kick_watchdog();
        assert!(info.rf_on_throughout(), "{back_end:?}: RF on for the whole burst: {info:?}");
        let leakage_db = 10.0 * (on_power / off_power).log10();
        eprintln!("{back_end:?}: RF on is {leakage_db:.1} dB over RF off");
        assert!(leakage_db > 20.0, "{back_end:?}: RF on is {leakage_db:.1} dB over RF off");
        let status = under_test.observer.status_when(|s| s.rf_on && s.running);
        assert!(status.rf_on && status.running, "{back_end:?}: the board says RF on: {status:?}");

        // Dropping the driver's board turns RF off at once, whatever the watchdog would do.
        drop(under_test.setup);
        let status = under_test.observer.status_when(|s| !s.rf_on);
        assert!(!status.rf_on, "{back_end:?}: RF off once the driver is dropped: {status:?}");
    }
}

#[test]
fn on_every_back_end_the_watchdog_turns_rf_off_when_nobody_kicks_it() {
    for back_end in BACK_ENDS {
        let mut under_test = open(back_end);
        let numerology = under_test.numerology.clone();
        let BoardSetup { board, rx_buffers, .. } = &mut under_test.setup;
        configure(board, &numerology, Duration::from_millis(100));
        start(board, rx_buffers, true);
        // The watchdog measures wall-clock time: three timeouts without a kick.
        std::thread::sleep(Duration::from_millis(300));
        let status = under_test.observer.status_when(|s| s.watchdog_expired);
        assert!(status.watchdog_expired && !status.rf_on, "{back_end:?}: {status:?}");
        assert!(!board.rf_on(), "{back_end:?}: the driver reads RF off");
        // Frames keep coming, now noise only.
        let (info, _) = next_frame(board);
        let (info, _) = if info.rf_off_throughout() { (info, 0.0) } else { next_frame(board) };
        assert!(info.rf_off_throughout(), "{back_end:?}: frames after the watchdog fired are RF off: {info:?}");
    }
}
