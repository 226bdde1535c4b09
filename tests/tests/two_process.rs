//! The daemon and the simulated board as two processes: `hwsim serve` emulates the device's
//! UIO, u-dma-buf and spidev interfaces under a directory, and `rascened` runs on them exactly
//! as on the device (no `--sim`: only the `[linux]` paths differ), so every register access,
//! interrupt, DMA buffer and SPI transfer crosses the process boundary.
//!
//! Needs the `hwsim` and `rascened` binaries built (see `rascene_tests::processes`).

use std::ffi::OsStr;
use std::time::Duration;

use rascene_proto::radio_frame::FLAG_SIMULATED;
use rascene_tests::processes::{wait_for_radio_frame_service, DaemonProcess, HwsimServe, ScratchDir};
use rascene_tests::{at, receive_status, unique_prefix, FrameSubscriber};

/// Process start-up on a loaded machine (the board precomputes its phase noise; the daemon its
/// steering tables): generous, it only bounds a failure.
const STARTUP_TIMEOUT: Duration = Duration::from_secs(60);
const RECEIVE_TIMEOUT: Duration = Duration::from_secs(60);
/// The daemon's default `board.watchdog_timeout_ms`.
const WATCHDOG: Duration = Duration::from_millis(500);
/// Allowed beyond the watchdog for RF off to show after a kill -9: the board thread's wake-up,
/// the status file's refresh (5 ms) and this test's polling (1 ms), on a loaded 2-core machine.
const RF_OFF_MARGIN: Duration = Duration::from_millis(250);
/// The frame period of the default numerology (10 frames/s), board clock.
const FRAME_PERIOD_NS: u64 = 100_000_000;

/// A scene file with one 0 dBsm point at 3 m, azimuth 20 deg, elevation 10 deg.
fn write_point_scene(scratch: &ScratchDir) -> std::path::PathBuf {
    let [x, y, z] = at(3.0, 20.0, 10.0);
    let path = scratch.path().join("point.toml");
    std::fs::write(&path, format!("[[point]]\nposition_m = [{x:?}, {y:?}, {z:?}]\nrcs_dbsm = 0.0\n")).unwrap();
    path
}

fn start_board(scratch: &ScratchDir, pacing: &str) -> HwsimServe {
    let scene = write_point_scene(scratch);
    let args = [OsStr::new("--scene"), scene.as_os_str(), OsStr::new("--pacing"), OsStr::new(pacing)];
    HwsimServe::start(scratch.path(), &args, STARTUP_TIMEOUT)
}

#[test]
fn the_daemon_on_a_separate_board_process_sees_the_point_where_the_scene_put_it() {
    let scratch = ScratchDir::new("two-process-frames");
    let board = start_board(&scratch, "fast");
    assert!(!board.status().rf_on, "RF is off before any daemon");
    let prefix = unique_prefix("two-process-frames");
    let mut daemon = DaemonProcess::start(
        scratch.path(),
        "rascened.log",
        &board.layout.daemon_config(),
        &prefix,
        &["--frames", "20"],
    );
    wait_for_radio_frame_service(&prefix, STARTUP_TIMEOUT, &mut daemon);
    let frames = FrameSubscriber::open(&prefix).receive(5, RECEIVE_TIMEOUT);

    for (i, f) in frames.iter().enumerate() {
        let h = &f.header;
        assert_eq!(h.stamp.flags & FLAG_SIMULATED, 0, "the daemon runs on \"hardware\": frame {}", h.stamp.sequence);
        let c = f.strongest_beyond(1.0);
        assert!(
            (c.range_m - 3.0).abs() <= h.range_step_m as f64,
            "frame {}: range {:.3} m",
            h.stamp.sequence,
            c.range_m
        );
        assert!((c.azimuth_deg - 20.0).abs() <= 2.0, "frame {}: azimuth {}", h.stamp.sequence, c.azimuth_deg);
        assert!((c.elevation_deg - 10.0).abs() <= 3.0, "frame {}: elevation {}", h.stamp.sequence, c.elevation_deg);
        if i > 0 {
            // The board's counter and clock, read through the register socket (LO latches HI).
            let prev = &frames[i - 1].header;
            assert!(h.stamp.sequence > prev.stamp.sequence);
            let frames_apart = h.stamp.sequence - prev.stamp.sequence;
            assert_eq!(
                h.stamp.hw_timestamp_ns - prev.stamp.hw_timestamp_ns,
                frames_apart * FRAME_PERIOD_NS,
                "board clock spacing"
            );
        }
    }

    let exit = daemon.wait_exit(RECEIVE_TIMEOUT);
    assert!(exit.success(), "rascened --frames 20 exits with 0, got {exit}; its log:\n{}", daemon.log());
    let (status, _) = board.wait_for_status("RF off and stopped", Duration::from_secs(2), |s| !s.rf_on && !s.running);
    assert!(!status.watchdog_expired, "the daemon turned RF off itself: {status:?}");
    assert!(status.frames_started >= 20, "20 frames published need 20 frame starts: {status:?}");

    let dir = board.layout.dir.clone();
    let exit = board.terminate(Duration::from_secs(10));
    assert!(exit.success(), "hwsim exits with 0 on SIGTERM, got {exit}");
    let left: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert!(left.is_empty(), "hwsim removes its tree on exit, left {left:?}");
}

#[test]
fn after_kill_9_of_the_daemon_the_board_watchdog_turns_rf_off() {
    let scratch = ScratchDir::new("two-process-kill");
    let board = start_board(&scratch, "real-time");
    let config = board.layout.daemon_config();
    let prefix = unique_prefix("two-process-kill");
    let mut daemon = DaemonProcess::start(scratch.path(), "rascened.log", &config, &prefix, &[]);
    wait_for_radio_frame_service(&prefix, STARTUP_TIMEOUT, &mut daemon);
    // Frames flow, so the acquisition thread is kicking the watchdog.
    FrameSubscriber::open(&prefix).receive(3, RECEIVE_TIMEOUT);
    let (before, _) = board.wait_for_status("RF on", Duration::from_secs(5), |s| s.rf_on);
    assert!(!before.watchdog_expired, "{before:?}");

    let killed_at = daemon.kill_9();
    let (after, rf_off_at) = board.wait_for_status("RF off", WATCHDOG * 4, |s| !s.rf_on);
    let latency = rf_off_at - killed_at;
    eprintln!("RF off {latency:?} after kill -9 (watchdog {WATCHDOG:?})");
    assert!(after.watchdog_expired, "the watchdog, nothing else, turned RF off: {after:?}");
    assert!(after.running, "the frame trigger keeps running on the board, only RF is cut: {after:?}");
    assert!(
        latency <= WATCHDOG + RF_OFF_MARGIN,
        "RF off {latency:?} after the kill, allowed {WATCHDOG:?} + {RF_OFF_MARGIN:?}"
    );

    // The board serves the next daemon: it resets the expired watchdog and publishes again.
    let prefix = unique_prefix("two-process-kill-next");
    let mut next = DaemonProcess::start(scratch.path(), "rascened-next.log", &config, &prefix, &["--frames", "3"]);
    let exit = next.wait_exit(RECEIVE_TIMEOUT);
    assert!(exit.success(), "a daemon after the killed one runs, got {exit}; its log:\n{}", next.log());
    let (status, _) = board.wait_for_status("RF off and stopped", Duration::from_secs(2), |s| !s.rf_on && !s.running);
    assert!(!status.watchdog_expired, "the next daemon cleared the expiry and stopped cleanly: {status:?}");
}

/// Sends one control line to the board and returns its answer.

#[test]
fn a_fault_injected_into_the_board_process_costs_the_daemon_exactly_one_frame() {
    let scratch = ScratchDir::new("two-process-fault");
    // A fast board starts each frame when the daemon has armed it, so a loaded machine delays
    // frames but loses none; its period (2 frames/s here) only bounds how long the daemon may
    // take to re-arm before the board skips a frame start.
    let board = start_board(&scratch, "fast");
    let config = scratch.path().join("rascened.toml");
    let layout = std::fs::read_to_string(board.layout.daemon_config()).unwrap();
    std::fs::write(
        &config,
        format!("{layout}\n[numerology]\nframe_rate_hz = 2.0\n[board]\nwatchdog_timeout_ms = 2000\n"),
    )
    .unwrap();
    let prefix = unique_prefix("two-process-fault");
    let mut daemon = DaemonProcess::start(scratch.path(), "rascened.log", &config, &prefix, &[]);
    wait_for_radio_frame_service(&prefix, STARTUP_TIMEOUT, &mut daemon);
    let subscriber = FrameSubscriber::open(&prefix);
    let frames = subscriber.receive(3, RECEIVE_TIMEOUT);

    let refused = board.control("fault = { kind = \"no_such_fault\" }");
    assert!(refused.starts_with("error:") && refused.contains("no_such_fault"), "{refused}");
    let before = receive_status(&prefix, RECEIVE_TIMEOUT);
    assert_eq!(board.control("fault = { kind = \"rx_dma_error\", error = \"slave\" }"), "ok");
    // The daemon's own accounting, counted on the board's frame counter: every frame it did not
    // publish is a gap in the sequence, and those it dropped itself are counted apart.
    let deadline = std::time::Instant::now() + RECEIVE_TIMEOUT;
    let after = loop {
        let s = receive_status(&prefix, RECEIVE_TIMEOUT);
        if s.dma_errors > before.dma_errors && s.frames_published >= before.frames_published + 10 {
            break s;
        }
        assert!(std::time::Instant::now() < deadline, "10 frames after the fault; daemon log:\n{}", daemon.log());
        std::thread::sleep(Duration::from_millis(200));
    };
    // Lost in sequence: never reached the daemon (its own drops, processing behind, are apart).
    let lost_to_faults = |s: &rascene_proto::status::DaemonStatus| s.lost_in_sequence;
    assert_eq!(lost_to_faults(&before), 0, "no frame lost before the fault: {before:?}");
    assert_eq!(
        lost_to_faults(&after),
        1,
        "exactly the faulty frame is missing: {after:?}; daemon log:\n{}",
        daemon.log()
    );
    assert_eq!(
        (after.dma_errors, after.timeouts, after.core_errors, after.short_transfers),
        (1, 0, 0, 0),
        "one fault, the injected one: {after:?}"
    );
    assert!(daemon.log().contains("DMASlvErr"), "the daemon names the error:\n{}", daemon.log());
    for f in frames.iter().chain(&subscriber.receive(3, RECEIVE_TIMEOUT)) {
        let c = f.strongest_beyond(1.0);
        assert!((c.range_m - 3.0).abs() <= f.header.range_step_m as f64, "frame {}: {c:?}", f.header.stamp.sequence);
    }
    drop(daemon);
    let _ = board.terminate(Duration::from_secs(10));
}

#[test]
fn sigterm_and_sigint_stop_the_daemon_cleanly_with_rf_off_at_once() {
    let scratch = ScratchDir::new("two-process-signal");
    let board = start_board(&scratch, "real-time");
    let config = board.layout.daemon_config();
    for signal in ["TERM", "INT"] {
        let prefix = unique_prefix("two-process-signal");
        let mut daemon = DaemonProcess::start(scratch.path(), "rascened.log", &config, &prefix, &[]);
        wait_for_radio_frame_service(&prefix, STARTUP_TIMEOUT, &mut daemon);
        FrameSubscriber::open(&prefix).receive(2, RECEIVE_TIMEOUT);
        board.wait_for_status("RF on", Duration::from_secs(5), |s| s.rf_on);
        let sent_at = daemon.signal(signal);
        let exit = daemon.wait_exit(Duration::from_secs(10));
        assert!(exit.success(), "SIG{signal}: exit {exit}; log:\n{}", daemon.log());
        let (status, rf_off_at) = board.wait_for_status("RF off", WATCHDOG, |s| !s.rf_on);
        assert!(!status.watchdog_expired, "SIG{signal}: the daemon turned RF off itself, not the watchdog: {status:?}");
        eprintln!("SIG{signal}: RF off {:?} after the signal", rf_off_at - sent_at);
    }
}
