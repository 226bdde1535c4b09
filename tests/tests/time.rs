//! Frame timestamps on the simulated board in real time: the board clock mapped onto the system
//! clock through the filtered mapping, and the clock flags.
//!
//! The simulated board clock keeps wall-clock time, so consecutive frames' `sys_timestamp_ns`
//! must be spaced as their `hw_timestamp_ns` are, within what the system clock's own slewing
//! allows, however the host schedules the daemon's threads (the suite runs with every core
//! busy too): a mapping through one clock pair per frame passed each preempted reading on.

use std::time::Duration;

use rascene_proto::radio_frame::{FLAG_CLOCK_UNSETTLED, FLAG_CLOCK_UNSYNCHRONISED};
use rascene_tests::{at, point_scene, start_sim_daemon, test_config, FrameSubscriber};
use rascened::board::sim::SimPacing;
use rascened::daemon::RunLimits;
use rascened::system_clock::SystemClockState;

/// A disciplined system clock slews by at most 500 ppm (ntpd's and the kernel's limit; chrony
/// keeps to it once synchronised): 50 µs over a frame period. An unsynchronised one (this
/// container) does not slew at all.
const SLEW_PPM: f64 = 500.0;

#[test]
fn sys_timestamps_keep_the_board_clock_spacing_and_say_how_they_were_made() {
    let mut config = test_config("time");
    config.sim.pacing = SimPacing::RealTime;
    let synchronised = SystemClockState::read().synchronised;
    let sim = start_sim_daemon(config.clone(), point_scene(&[(at(3.0, 0.0, 0.0), 0.0)]), RunLimits::default());
    let subscriber = FrameSubscriber::open(&config.publish.service_prefix);
    let frames = subscriber.receive(30, Duration::from_secs(60));
    let received_at = rascened::stats::unix_time_ns();
    if SystemClockState::read().synchronised != synchronised {
        eprintln!("the system clock's discipline changed during the test; its flag is not checked");
    } else {
        for f in &frames {
            let unsynchronised = f.header.stamp.flags & FLAG_CLOCK_UNSYNCHRONISED != 0;
            assert_eq!(
                unsynchronised, !synchronised,
                "frame {}: the kernel says synchronised {synchronised}",
                f.header.stamp.sequence
            );
        }
    }

    // Settled from the 8th reading on (the first frames a late subscriber may miss). Later a
    // frame is unsettled only while a reading that disagrees with the line is pending (counted
    // as rejected when the next one agrees): the system clock is not stepped during the test.
    let settled: Vec<bool> = frames.iter().map(|f| f.header.stamp.flags & FLAG_CLOCK_UNSETTLED == 0).collect();
    let first_settled = settled.iter().position(|&s| s).expect("a settled frame within 30");
    assert!(first_settled <= 8, "unsettled for {first_settled} frames: {settled:?}");
    let unsettled_later = settled[first_settled..].iter().filter(|&&s| !s).count() as u64;

    let mut worst_ns = 0i64;
    for pair in frames[first_settled..].windows(2) {
        let (a, b) = (&pair[0].header.stamp, &pair[1].header.stamp);
        if (a.flags | b.flags) & FLAG_CLOCK_UNSETTLED != 0 {
            continue;
        }
        let board = (b.hw_timestamp_ns - a.hw_timestamp_ns) as i64;
        let system = b.sys_timestamp_ns as i64 - a.sys_timestamp_ns as i64;
        let allowed = (board as f64 * SLEW_PPM * 1e-6) as i64 + 5_000;
        worst_ns = worst_ns.max((system - board).abs());
        assert!(
            (system - board).abs() <= allowed,
            "frames {} to {}: {board} ns of board time, {system} ns of system time",
            a.sequence,
            b.sequence
        );
    }
    eprintln!(
        "sys_timestamp spacing within {worst_ns} ns of the board clock's over {} frames",
        frames.len() - first_settled
    );
    // The frame start lies before its receipt, by the frame's latency and no more than a second.
    let last = frames.last().unwrap().header.stamp.sys_timestamp_ns;
    assert!(last < received_at && received_at - last < 1_000_000_000, "frame start {last}, received by {received_at}");

    let status = sim.daemon.control().status();
    assert_eq!(status.system_clock.synchronised, synchronised);
    assert!(status.board_clock.settled, "{:?}", status.board_clock);
    assert_eq!(status.board_clock.steps, 0, "{:?}", status.board_clock);
    assert!(
        unsettled_later <= status.board_clock.rejected,
        "{unsettled_later} unsettled frames: {:?}",
        status.board_clock
    );
    // The simulated board clock and CLOCK_REALTIME run at one rate (both the host's counter).
    assert!(status.board_clock.drift_ppm.abs() < SLEW_PPM, "{:?}", status.board_clock);
    assert!(status.board_clock.jitter_us < 1_000.0, "{:?}", status.board_clock);
    let message = status.to_message(0, 0);
    assert_eq!(message.board_clock_steps, 0);
    assert_eq!(
        message.flags & rascene_proto::status::FLAG_BOARD_CLOCK_SETTLED,
        rascene_proto::status::FLAG_BOARD_CLOCK_SETTLED
    );
}
