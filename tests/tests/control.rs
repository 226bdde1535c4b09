//! The control socket and `rascene`: status figures of a running daemon, RF off and on, a
//! calibration reload, and garbage refused without changing anything.
//!
//! Needs the `rascened` and `rascene` binaries built (see `rascene_tests::processes`).

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use rascene_proto::radio_frame::{FLAGS_NOT_A_MEASUREMENT, FLAG_RF_OFF};
use rascene_tests::processes::{binary, start_sim_with_control, ScratchDir};
use rascene_tests::FrameSubscriber;
use rascened::control::{Reply, StatusReport};

fn rascene(socket: &Path, args: &[&str]) -> (bool, String, String) {
    let output = Command::new(binary("rascene")).args(args).arg("--socket").arg(socket).output().expect("rascene runs");
    (
        output.status.success(),
        String::from_utf8_lossy(&output.stdout).into_owned(),
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

fn status(socket: &Path) -> StatusReport {
    let (ok, out, err) = rascene(socket, &["status", "--json"]);
    assert!(ok, "rascene status: {err}");
    serde_json::from_str(&out).unwrap_or_else(|e| panic!("{e}: {out}"))
}

fn wait_until(what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !f() {
        assert!(Instant::now() < deadline, "{what} within {timeout:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn status_rf_off_and_on_and_refusals_through_the_control_socket() {
    let scratch = ScratchDir::new("control");
    let (mut daemon, prefix, socket) = start_sim_with_control(scratch.path(), "control", "");
    wait_until("the control socket", Duration::from_secs(10), || socket.exists());
    // The first second of a cold start may drop a frame (counted); a steady second reads 10.
    wait_until("10 frames/s", Duration::from_secs(10), || (status(&socket).frames_per_s - 10.0).abs() < 1.0);
    wait_until("the temperature", Duration::from_secs(10), || status(&socket).temperature_c.is_some());

    let s = status(&socket);
    assert!(s.rf_on && s.rf_requested && !s.calibrated && s.payload.is_none(), "{s:?}");
    // The simulated die starts at 45 °C and warms slowly.
    assert!((40.0..60.0).contains(&s.temperature_c.unwrap()), "{s:?}");
    assert!(s.latency_p50_ms > 0.0 && s.processing_p50_ms > 0.0, "{s:?}");
    // The same figures on `<prefix>/status`, once a second, the latest kept for late subscribers.
    let message = rascene_tests::receive_status(&prefix, Duration::from_secs(5));
    assert_eq!((message.magic, message.version), (rascene_proto::status::MAGIC, rascene_proto::status::VERSION));
    let flags = rascene_proto::status::FLAG_RF_ON
        | rascene_proto::status::FLAG_RF_REQUESTED
        | rascene_proto::status::FLAG_SIMULATED;
    // The clock's discipline is the host's; the board clock mapping has settled within the
    // first second.
    let clock_synchronised = rascene_proto::status::FLAG_CLOCK_SYNCHRONISED;
    assert_eq!(
        message.flags & !clock_synchronised,
        flags | rascene_proto::status::FLAG_BOARD_CLOCK_SETTLED,
        "{message:?}"
    );
    assert!(message.board_clock_jitter_us < 1_000.0 && message.board_clock_steps == 0, "{message:?}");
    assert!((message.frames_per_s - 10.0).abs() < 1.0 && message.frames_published > 0, "{message:?}");
    assert!((40.0..60.0).contains(&message.temperature_c), "{message:?}");
    let (ok, text, _) = rascene(&socket, &["status"]);
    assert!(ok && text.contains("frames/s") && text.contains("RF on") && text.contains("payload: off"), "{text}");

    let (ok, text, err) = rascene(&socket, &["rf-off"]);
    assert!(ok && text.contains("RF off"), "{text}{err}");
    wait_until("RF off", Duration::from_secs(2), || !status(&socket).rf_on);
    // Frames go on with RF off, each flagged as no measurement of the scene once the frames
    // acquired before (at most the three Rx buffers) are out.
    let frames = FrameSubscriber::open(&prefix);
    let rf_off_bits = |f: &rascene_tests::ReceivedFrame| f.header.stamp.flags & FLAGS_NOT_A_MEASUREMENT;
    let received = frames.receive(6, Duration::from_secs(10));
    assert!(received[4..].iter().all(|f| rf_off_bits(f) == FLAG_RF_OFF), "RF-off frames flagged");
    let (ok, _, err) = rascene(&socket, &["rf-on"]);
    assert!(ok, "{err}");
    wait_until("RF on again", Duration::from_secs(2), || status(&socket).rf_on);
    let received = frames.receive(6, Duration::from_secs(10));
    assert!(received[4..].iter().all(|f| rf_off_bits(f) == 0), "measurements again once RF is on");
    assert_eq!(status(&socket).timeouts, 0);

    // Sensing stopped: no frames, RF and the watchdog stay on, no frame timeouts counted; then
    // started again.
    let (ok, text, err) = rascene(&socket, &["stop-sensing"]);
    assert!(ok && text.contains("sensing stops"), "{text}{err}");
    wait_until("sensing stopped", Duration::from_secs(2), || !status(&socket).sensing);
    // The frames already acquired are still processed and published.
    std::thread::sleep(Duration::from_millis(300));
    let stopped = status(&socket).frames_published;
    // Longer than the watchdog (500 ms): RF stays on, so the daemon kicks it while stopped.
    std::thread::sleep(Duration::from_millis(1200));
    let s = status(&socket);
    assert_eq!(s.frames_published, stopped, "{s:?}");
    assert!(s.rf_on && s.timeouts == 0, "{s:?}");
    let message = rascene_tests::receive_status(&prefix, Duration::from_secs(5));
    assert_ne!(message.flags & rascene_proto::status::FLAG_SENSING_STOPPED, 0, "{message:?}");
    let (ok, text, _) = rascene(&socket, &["status"]);
    assert!(ok && text.contains("sensing stopped by request"), "{text}");
    let (ok, _, err) = rascene(&socket, &["start-sensing"]);
    assert!(ok, "{err}");
    wait_until("frames again", Duration::from_secs(3), || status(&socket).frames_published >= stopped + 5);
    let s = status(&socket);
    assert!(s.sensing && s.rf_on && s.timeouts == 0 && s.lost_in_sequence == 0, "{s:?}");

    // No calibration file configured: refused, exit status 1, nothing changes.
    let (ok, _, err) = rascene(&socket, &["reload-calibration"]);
    assert!(!ok && err.contains("no [sensing] calibration_file"), "{err}");

    // Garbage on the socket: an error reply per line, the connection goes on, nothing changes.
    let mut stream = UnixStream::connect(&socket).unwrap();
    let mut reader = BufReader::new(stream.try_clone().unwrap());
    for garbage in ["hello", "{\"command\": \"self_destruct\"}", "{\"command\": \"rf_off\", \"now\": true}", "[1, 2]"] {
        writeln!(stream, "{garbage}").unwrap();
        let mut line = String::new();
        reader.read_line(&mut line).unwrap();
        let reply: Reply = serde_json::from_str(&line).unwrap();
        assert!(!reply.ok && reply.error.as_deref().is_some_and(|e| e.contains("not a request")), "{garbage}: {line}");
    }
    writeln!(stream, "{{\"command\": \"status\"}}").unwrap();
    let mut line = String::new();
    reader.read_line(&mut line).unwrap();
    let reply: Reply = serde_json::from_str(&line).unwrap();
    assert!(reply.ok && reply.status.as_ref().is_some_and(|s| s.rf_on), "{line}");

    // A line over the limit closes only that connection.
    let mut flood = UnixStream::connect(&socket).unwrap();
    let _ = flood.write_all(&vec![b'x'; 10_000]);
    let mut reply = String::new();
    let _ = BufReader::new(&flood).read_line(&mut reply);
    assert!(reply.contains("longer than 4096"), "{reply}");
    assert!(status(&socket).rf_on);

    daemon.signal("TERM");
    assert!(daemon.wait_exit(Duration::from_secs(30)).success(), "{}", daemon.log());
    assert!(!socket.exists(), "the socket file is removed at exit");
}

/// Each service reserves the shared memory its QoS asks for and `rascene status` reports it;
/// `[publish.qos.<service>]` sizes a service to its consumers, and the daemon refuses the
/// subscriber one past the configured number while the admitted ones keep their frames.
#[test]
fn shared_memory_follows_the_configured_qos_and_is_reported() {
    use iceoryx2::prelude::*;
    use rascene_proto::ipc::{consumer_node, subscribe, SubscribeError};
    use rascene_proto::radio_frame::{OutputQos, RadioFrameHeader, RADIO_FRAME_SERVICE};
    use rascene_proto::voxel_grid::VoxelGridHeader;

    let scratch = ScratchDir::new("control-qos");
    let (mut daemon, prefix, socket) = start_sim_with_control(
        scratch.path(),
        "control-qos",
        "[publish.qos.radio_frame]\nmax_subscribers = 2\nsubscriber_max_buffer_size = 1\n",
    );
    let first = FrameSubscriber::open(&prefix);
    let second = FrameSubscriber::open(&prefix);
    let cells = first.receive(1, Duration::from_secs(30))[0].header.number_of_elements as usize;
    // The status publisher is created once the daemon runs.
    wait_until("every service's shared memory", Duration::from_secs(10), || {
        status(&socket).shared_memory.iter().any(|m| m.service == format!("{prefix}/status"))
    });
    let s = status(&socket);
    let share = |suffix: &str| {
        s.shared_memory.iter().find(|m| m.service == format!("{prefix}/{suffix}")).unwrap_or_else(|| panic!("{s:?}"))
    };
    let radio = share("radio_frame");
    assert_eq!((radio.max_subscribers, radio.subscriber_max_buffer_size), (2, 1));
    // 2 x (1 queued + 2 borrowed) + 1 history + 2 loaned = 9 frames of the header and the cells.
    assert_eq!(radio.bytes, (9 * (std::mem::size_of::<RadioFrameHeader>() + 4 * cells)) as u64);
    // The voxel grid keeps the per-frame default: 8 x (4 + 2) + 3 = 51 grids of 64 x 64 x 32.
    let voxels = share("voxel_grid");
    assert_eq!((voxels.max_subscribers, voxels.subscriber_max_buffer_size), (8, 4));
    assert_eq!(OutputQos::RADIO_FRAME.reserved_samples(), 51);
    assert_eq!(voxels.bytes, (51 * (std::mem::size_of::<VoxelGridHeader>() + 4 * 64 * 64 * 32)) as u64);
    assert_eq!(s.shared_memory_bytes, s.shared_memory.iter().map(|m| m.bytes).sum::<u64>());
    let (ok, text, err) = rascene(&socket, &["status"]);
    let radio_line = format!("radio_frame {:.1} MB (2 x 1)", radio.bytes as f64 / 1e6);
    assert!(ok && text.contains("shared memory: ") && text.contains(&radio_line), "{text}{err}");

    // A third subscriber is refused; the two admitted keep receiving.
    let node = consumer_node(SignalHandlingMode::Disabled).unwrap();
    let third = subscribe::<f32, RadioFrameHeader>(&node, &prefix, RADIO_FRAME_SERVICE);
    assert!(
        matches!(&third, Err(SubscribeError::Iceoryx { what: "cannot create a subscriber", .. })),
        "a third subscriber of a service for two: {:?}",
        third.map(|s| s.is_some())
    );
    first.receive(2, Duration::from_secs(30));
    second.receive(2, Duration::from_secs(30));
    assert!(daemon.is_running());
}
