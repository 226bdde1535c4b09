//! `rascene record` and `rascene replay` against a running `rascened --sim`: a recording with
//! raw frames reprocessed offline gives the recorded radio frames bit for bit; a plain replay
//! republishes them as recorded, at the recorded pace.
//!
//! Needs the `rascened` and `rascene` binaries built (see `rascene_tests::processes`).

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use rascene_cli::recording::{NativeKind, Recording};
use rascene_proto::geometry::ArrayGeometry;
use rascene_proto::radio_frame::{service_name, RadioFrameHeader, FLAG_SIMULATED, RADIO_FRAME_SERVICE};
use rascene_proto::raw::{ConfigHeader, RawFrameHeader};
use rascene_tests::processes::{binary, wait_for_radio_frame_service, DaemonProcess, ScratchDir};
use rascene_tests::{unique_prefix, FrameSubscriber, ReceivedFrame};
use rascened::config::DaemonConfig;

const FRAMES: u64 = 15;

fn rascene(args: &[&str]) -> String {
    let output = Command::new(binary("rascene")).args(args).output().expect("rascene runs");
    let text = String::from_utf8_lossy(&output.stdout).into_owned() + &String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "rascene {args:?}: {text}");
    text
}

/// The recorded radio frames by sequence, and the recording's log-time span.
fn recorded_frames(path: &Path) -> (BTreeMap<u64, ReceivedFrame>, Duration) {
    let recording = Recording::open(path).unwrap();
    let mut frames = BTreeMap::new();
    let (mut first, mut last) = (u64::MAX, 0);
    let report = recording
        .for_each_message(|message| {
            first = first.min(message.log_time);
            last = last.max(message.log_time);
            if recording.native_kind(&message.channel)? == Some(NativeKind::RadioFrame) {
                let size = std::mem::size_of::<RadioFrameHeader>();
                let header: RadioFrameHeader = bytemuck::pod_read_unaligned(&message.data[..size]);
                let cells = message.data[size..].chunks_exact(4).map(bytemuck::pod_read_unaligned).collect();
                frames.insert(header.stamp.sequence, ReceivedFrame { header, cells });
            }
            Ok(ControlFlow::Continue(()))
        })
        .unwrap();
    assert!(report.complete && report.damaged.is_empty(), "{report:?}");
    (frames, Duration::from_nanos(last - first))
}

/// Width and height from a PNG's IHDR chunk, checking the signature.
fn png_size(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{} is not a PNG", path.display());
    assert_eq!(&bytes[12..16], b"IHDR");
    let be = |at: usize| u32::from_be_bytes(bytes[at..at + 4].try_into().unwrap());
    (be(16), be(20))
}

fn wait_for_service(prefix: &str, timeout: Duration) {
    let name: ServiceName = service_name(prefix, RADIO_FRAME_SERVICE).as_str().try_into().unwrap();
    let deadline = Instant::now() + timeout;
    while !matches!(
        ipc::Service::does_exist(&name, Config::global_config(), MessagingPattern::PublishSubscribe),
        Ok(true)
    ) {
        assert!(Instant::now() < deadline, "no {prefix}/radio_frame within {timeout:?}");
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// Replays `recording` on a fresh prefix with `args`, receiving its radio frames meanwhile;
/// returns them with how long the replay took.
fn replay(recording: &Path, args: &[&str]) -> (Vec<ReceivedFrame>, Duration, String) {
    let prefix = unique_prefix("replay");
    let started = Instant::now();
    let mut child = Command::new(binary("rascene"))
        .args(["--prefix", &prefix, "replay", recording.to_str().unwrap()])
        .args(args)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("rascene replay runs");
    wait_for_service(&prefix, Duration::from_secs(20));
    let subscriber = FrameSubscriber::open(&prefix);
    let mut frames = Vec::new();
    while child.try_wait().unwrap().is_none() {
        frames.extend(subscriber.receive_available());
        std::thread::sleep(Duration::from_millis(5));
    }
    frames.extend(subscriber.receive_available());
    let took = started.elapsed();
    let output = child.wait_with_output().unwrap();
    let text = String::from_utf8_lossy(&output.stdout).into_owned();
    assert!(output.status.success(), "rascene replay {args:?}: {text}");
    (frames, took, text)
}

/// Checks what makes a raw recording self-contained and returns its raw frames' count: the
/// recorded configuration holds `[geometry]` (the default's positions too), and every raw frame
/// the exact X of every symbol, the very values the pipeline of that configuration divides by
/// (these runs send no payload: the fill pattern's).
fn assert_raw_frames_are_self_contained(path: &Path) -> usize {
    let recording = Recording::open(path).unwrap();
    let (mut config, mut raw_frames) = (None, Vec::new());
    recording
        .for_each_message(|message| {
            match recording.native_kind(&message.channel)? {
                Some(NativeKind::Config) => {
                    let toml = std::str::from_utf8(&message.data[std::mem::size_of::<ConfigHeader>()..]).unwrap();
                    assert!(toml.contains("[geometry]"), "the recorded configuration:\n{toml}");
                    config = Some(DaemonConfig::from_toml_str(toml).unwrap());
                }
                Some(NativeKind::Raw) => raw_frames.push(message.data.to_vec()),
                _ => {}
            }
            Ok(ControlFlow::Continue(()))
        })
        .unwrap();
    let config = config.expect("a recorded configuration");
    let default_geometry = ArrayGeometry::default_for_wavelength(config.numerology.wavelength_m());
    assert_eq!(config.geometry, Some(default_geometry), "the default geometry, written out");
    let pipeline = config.pipeline(config.grid.resolve(&config.numerology).unwrap(), None);
    let fill_x = pipeline.fill_pattern_x();
    let n = &config.numerology;
    assert_eq!(fill_x.len(), n.symbols_per_frame * n.valid_subcarriers);
    for data in &raw_frames {
        let header_size = std::mem::size_of::<RawFrameHeader>();
        let header: RawFrameHeader = bytemuck::pod_read_unaligned(&data[..header_size]);
        assert_eq!(header.sent_symbols, header.symbols, "frame {}: X of every symbol", header.stamp.sequence);
        assert_eq!(data.len() - header_size, header.number_of_elements as usize);
        let x_bytes = &data[header_size + header.rx_bytes as usize..];
        assert_eq!(x_bytes.len(), 8 * fill_x.len(), "frame {}", header.stamp.sequence);
        let differing = x_bytes
            .chunks_exact(8)
            .zip(fill_x)
            .filter(|(b, x)| {
                let re = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                let im = f32::from_le_bytes([b[4], b[5], b[6], b[7]]);
                (re.to_bits(), im.to_bits()) != (x.re.to_bits(), x.im.to_bits())
            })
            .count();
        assert_eq!(differing, 0, "frame {}: recorded X values other than the pipeline's", header.stamp.sequence);
    }
    raw_frames.len()
}

/// Every received frame equals the recorded frame of its sequence, bit for bit, and at least
/// `at_least` were received (a subscriber opened after the first publish misses a few; one that
/// does not keep up with `--max-rate` loses some, as iceoryx2's safe overflow says).
fn assert_bit_exact(what: &str, received: &[ReceivedFrame], recorded: &BTreeMap<u64, ReceivedFrame>, at_least: u64) {
    assert!(received.len() as u64 >= at_least, "{what}: {} of {FRAMES} frames received", received.len());
    for frame in received {
        let expected = &recorded[&frame.header.stamp.sequence];
        assert_eq!(frame.header, expected.header, "{what}: frame {} header", frame.header.stamp.sequence);
        let differing = frame.cells.iter().zip(&expected.cells).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
        assert_eq!(
            (frame.cells.len(), differing),
            (expected.cells.len(), 0),
            "{what}: frame {} cells",
            frame.header.stamp.sequence
        );
    }
}

#[test]
fn a_raw_recording_reprocesses_bit_exactly_and_replays_at_the_recorded_pace() {
    let scratch = ScratchDir::new("recording");
    let config = scratch.path().join("rascened.toml");
    // A grid other than the default: reprocessing must take the recorded configuration.
    std::fs::write(
        &config,
        "[payload]\nenabled = false\n[outputs.raw]\nenabled = true\n[outputs.window]\nperiod_s = 0.5\n\
         [grid]\nazimuth_step_deg = 2.0\nrange_max_m = 8.0\n",
    )
    .unwrap();
    let scene = scratch.path().join("scene.toml");
    std::fs::write(&scene, "[[point]]\nposition_m = [1.0261, 2.8191, 0.0]\nrcs_dbsm = 10.0\n").unwrap();
    let prefix = unique_prefix("record");
    let mut daemon = DaemonProcess::start(
        scratch.path(),
        "rascened.log",
        &config,
        &prefix,
        &["--sim", "--scene", scene.to_str().unwrap()],
    );
    wait_for_radio_frame_service(&prefix, Duration::from_secs(60), &mut daemon);

    let path = scratch.path().join("recording.mcap");
    let text = rascene(&[
        "--prefix",
        &prefix,
        "record",
        "--raw",
        "--frames",
        &FRAMES.to_string(),
        "-o",
        path.to_str().unwrap(),
    ]);
    assert!(text.contains(&format!("{FRAMES} radio frames")) && text.contains("(0 lost)"), "{text}");
    // A quicklook of the live service, meanwhile.
    let live = scratch.path().join("live.png");
    let text = rascene(&["--prefix", &prefix, "quicklook", "-o", live.to_str().unwrap()]);
    assert!(text.contains("radio frame"), "{text}");
    assert_eq!(png_size(&live), (1400, 700));
    daemon.signal("INT");
    daemon.wait_exit(Duration::from_secs(10));

    let recording = Recording::open(&path).unwrap();
    let (channels, _) = recording.native_channels().unwrap();
    let count = |kind| channels.iter().find(|c| c.kind == kind).map_or(0, |c| c.messages);
    assert_eq!(count(NativeKind::RadioFrame), FRAMES, "{channels:?}");
    assert!(count(NativeKind::Raw) >= FRAMES - 1, "{channels:?}");
    assert_eq!(count(NativeKind::Calibration), 1, "the calibration in effect (none), once: {channels:?}");
    assert_eq!(count(NativeKind::Config), 1, "the processing configuration, once: {channels:?}");
    assert!(count(NativeKind::VoxelGrid) >= FRAMES - 1 && count(NativeKind::Points) >= FRAMES - 1, "{channels:?}");
    // A keyframe window every 0.5 s of board time: 15 frames (1.5 s) hold two to four.
    assert!((2..=4).contains(&count(NativeKind::Window)), "{channels:?}");
    assert_eq!(assert_raw_frames_are_self_contained(&path) as u64, count(NativeKind::Raw));

    // The target at 3.0 m, +20 degrees azimuth is in its place in every recorded frame.
    let (recorded, span) = recorded_frames(&path);
    for frame in recorded.values() {
        assert_ne!(frame.header.stamp.flags & FLAG_SIMULATED, 0);
        let strongest = frame.strongest_beyond(1.0);
        assert!(
            (strongest.range_m - 3.0).abs() <= frame.header.range_step_m as f64
                && (strongest.azimuth_deg - 20.0).abs() <= frame.header.azimuth_step_deg as f64,
            "frame {}: strongest cell {strongest:?}",
            frame.header.stamp.sequence
        );
    }

    // A quicklook of a recorded frame, picked by its sequence, at another size.
    let sequence = *recorded.keys().nth(3).unwrap();
    let picture = scratch.path().join("recorded.png");
    let args = ["quicklook", "--input", path.to_str().unwrap(), "--sequence", &sequence.to_string()];
    let text = rascene(&[&args[..], &["--width", "800", "--height", "450", "-o", picture.to_str().unwrap()]].concat());
    assert!(text.contains(&format!("radio frame {sequence}")), "{text}");
    assert_eq!(png_size(&picture), (800, 450));

    // Reprocessed through the recorded configuration and calibration, at the recorded pace:
    // identical, and no faster than recorded.
    let (received, took, text) = replay(&path, &["--reprocess"]);
    assert!(text.contains(&format!("{} frames reprocessed", count(NativeKind::Raw))), "{text}");
    assert_bit_exact("reprocessed", &received, &recorded, FRAMES - 3);
    assert!(took >= span, "replayed in {took:?}, recorded over {span:?}");
    // Through another configuration (the defaults): another grid.
    let defaults = scratch.path().join("defaults.toml");
    std::fs::write(&defaults, "").unwrap();
    let (received, _, _) = replay(&path, &["--reprocess", "--max-rate", "--config", defaults.to_str().unwrap()]);
    let recorded_dims = recorded.values().next().unwrap().header.dims;
    assert!(!received.is_empty() && received.iter().all(|f| f.header.dims != recorded_dims), "{recorded_dims:?}");

    // Replayed as recorded, as fast as possible: identical.
    let (received, _, text) = replay(&path, &["--max-rate"]);
    assert!(text.contains(&format!("/radio_frame: {FRAMES} published")), "{text}");
    assert!(text.contains(&format!("/window: {} published", count(NativeKind::Window))), "{text}");
    assert_bit_exact("replayed", &received, &recorded, 1);
}

#[test]
fn a_hadamard_raw_recording_carries_its_x_and_reprocesses_bit_exactly() {
    let scratch = ScratchDir::new("recording-hadamard");
    let config = scratch.path().join("rascened.toml");
    std::fs::write(
        &config,
        "[payload]\nenabled = false\n[outputs.raw]\nenabled = true\n[sensing]\nschedule = \"hadamard\"\n",
    )
    .unwrap();
    let prefix = unique_prefix("record-hadamard");
    let mut daemon = DaemonProcess::start(scratch.path(), "rascened.log", &config, &prefix, &["--sim"]);
    wait_for_radio_frame_service(&prefix, Duration::from_secs(60), &mut daemon);
    let path = scratch.path().join("hadamard.mcap");
    let frames = 5;
    let text = rascene(&[
        "--prefix",
        &prefix,
        "record",
        "--raw",
        "--frames",
        &frames.to_string(),
        "-o",
        path.to_str().unwrap(),
    ]);
    assert!(text.contains(&format!("{frames} radio frames")), "{text}");
    daemon.signal("INT");
    daemon.wait_exit(Duration::from_secs(10));

    let raw_frames = assert_raw_frames_are_self_contained(&path);
    assert!(raw_frames as u64 >= frames - 1, "{raw_frames} raw frames");
    let (recorded, _) = recorded_frames(&path);
    let (received, _, text) = replay(&path, &["--reprocess", "--max-rate"]);
    assert!(text.contains(&format!("{raw_frames} frames reprocessed")), "{text}");
    assert_bit_exact("reprocessed Hadamard", &received, &recorded, 1);
}
