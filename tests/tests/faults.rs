//! Hardware faults injected in the simulated board: each is detected, counted in the daemon's
//! health figures, and recovered from; no damaged frame is published as if whole.

use std::time::{Duration, Instant};

use rascene_hwsim::{DmaError, Fault};
use rascene_proto::radio_frame::FLAG_INCOMPLETE;
use rascene_tests::{at, point_scene, start_sim_daemon, test_config, FrameSubscriber, ReceivedFrame};
use rascened::board::sim::open_sim_board;
use rascened::board::sim::SimPacing;
use rascened::daemon::{Daemon, RunLimits};
use rascened::stats::StatsSnapshot;

const TIMEOUT: Duration = Duration::from_secs(60);

/// Runs the daemon on a one-point scene, injects `fault` after a few frames and returns the
/// frames published around it with the health figures before and after.
///
/// The board is fast: it starts each frame when the daemon has armed it, so a loaded machine
/// delays frames but loses none to the load; its period (2 frames/s) only bounds how long the
/// daemon may take to re-arm before the board skips a frame start, and times the faults that
/// wait for it (a stuck transfer's timeout).
fn around_fault(fault: Fault, frames_after: usize) -> (Vec<ReceivedFrame>, StatsSnapshot, StatsSnapshot) {
    let mut config = test_config("fault");
    config.sim.pacing = SimPacing::Fast;
    config.numerology.frame_rate_hz = 2.0;
    config.board.watchdog_timeout_ms = 2000;
    let sim = start_sim_daemon(config.clone(), point_scene(&[(at(3.0, 10.0, 0.0), 0.0)]), RunLimits::default());
    let subscriber = FrameSubscriber::open(&config.publish.service_prefix);
    let mut frames = subscriber.receive(3, TIMEOUT);
    let before = sim.daemon.stats().snapshot();
    sim.board.inject(fault);
    // Until the daemon has counted the fault (the acquisition does at once) and published
    // `frames_after` frames since: more than the Rx buffers in flight, so the frame after the
    // fault has been processed and the gap it leaves counted. Frames already queued for the
    // subscriber may predate the fault.
    let detected = |s: &StatsSnapshot| s.faults() + s.driver.missed_interrupts;
    let deadline = Instant::now() + TIMEOUT;
    let mut published_at_detection = None;
    let after = loop {
        let s = sim.daemon.stats().snapshot();
        if published_at_detection.is_none() && detected(&s) > detected(&before) {
            published_at_detection = Some(s.frames_published);
        }
        if published_at_detection.is_some_and(|at| s.frames_published >= at + frames_after as u64) {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "{fault:?} counted and {frames_after} frames since within {TIMEOUT:?}: {s:?}"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    frames.extend(subscriber.receive(frames_after, TIMEOUT));
    (frames, before, after)
}

/// Frames of the board's sequence that never reached the daemon between two snapshots (its own
/// drops, processing behind, are counted apart): the frames the board path lost. The daemon
/// counts them on the board's frame counter, whatever a subscriber keeps up with.
fn lost_to_faults(before: &StatsSnapshot, after: &StatsSnapshot) -> u64 {
    after.lost_in_sequence - before.lost_in_sequence
}

fn assert_every_frame_whole(frames: &[ReceivedFrame]) {
    for f in frames {
        assert_eq!(f.header.stamp.flags & FLAG_INCOMPLETE, 0);
        let c = f.strongest_beyond(1.0);
        assert!(
            (c.range_m - 3.0).abs() <= f.header.range_step_m as f64 && (c.azimuth_deg - 10.0).abs() <= 2.0,
            "frame {} is damaged: strongest cell {c:?}",
            f.header.stamp.sequence
        );
    }
}

#[test]
fn rx_dma_errors_drop_one_frame_and_recover_at_once() {
    for error in [DmaError::Slave, DmaError::Decode, DmaError::Internal] {
        let (frames, before, after) = around_fault(Fault::RxDmaError { error }, 4);
        assert_eq!(after.driver.dma_errors - before.driver.dma_errors, 1, "{error:?} counted");
        assert!(after.driver.dma_resets > before.driver.dma_resets, "{error:?}: the DMA was reset");
        assert_eq!(lost_to_faults(&before, &after), 1, "{error:?}: exactly the faulty frame is missing");
        assert_every_frame_whole(&frames);
    }
}

#[test]
fn a_tx_dma_error_drops_one_frame_and_recovers() {
    let (frames, before, after) = around_fault(Fault::TxDmaError { error: DmaError::Slave }, 4);
    assert_eq!(after.driver.dma_errors - before.driver.dma_errors, 1);
    assert_eq!(lost_to_faults(&before, &after), 1);
    assert_every_frame_whole(&frames);
}

#[test]
fn a_transfer_without_tlast_times_out_resets_and_resumes() {
    let (frames, before, after) = around_fault(Fault::MissingTlast, 4);
    assert_eq!(after.driver.timeouts - before.driver.timeouts, 1, "the stuck transfer timed out once");
    // The frame timeout is 2 frame periods + 100 ms: the stuck frame and the ones that started
    // while the transfer was stuck are lost, then acquisition resumes.
    let lost = lost_to_faults(&before, &after);
    assert!((1..=4).contains(&lost), "frames lost: {lost}");
    assert_every_frame_whole(&frames);
}

#[test]
fn a_short_transfer_is_never_published() {
    let (frames, before, after) = around_fault(Fault::ShortTransfer { bytes: 4096 }, 4);
    assert_eq!(after.driver.short_transfers - before.driver.short_transfers, 1);
    assert_eq!(lost_to_faults(&before, &after), 1, "the short frame is dropped, not published");
    assert_every_frame_whole(&frames);
}

#[test]
fn missed_interrupts_are_counted() {
    let (frames, before, after) = around_fault(Fault::MissedInterrupts { count: 2 }, 3);
    assert_eq!(after.driver.missed_interrupts - before.driver.missed_interrupts, 2);
    assert_eq!(lost_to_faults(&before, &after), 0, "the frame itself was whole and is published");
    assert_every_frame_whole(&frames);
}

#[test]
fn wrong_beam_weight_read_back_refuses_to_start() {
    let config = test_config("awv");
    let (setup, board) = open_sim_board(&config, point_scene(&[])).unwrap();
    board.inject(Fault::CorruptBeamReadback);
    let error = Daemon::start(&config, setup, RunLimits::default()).err().expect("refused").to_string();
    assert!(error.contains("Tx beam table read-back differs at vector 0 element 0"), "{error}");
    assert!(error.contains("wrote 0x0fe0") && error.contains("read 0x0ee1"), "bit 0 of each byte flipped: {error}");
    assert!(!board.rf_on());
}
