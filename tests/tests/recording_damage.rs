//! Recordings that survive: `rascene record` killed with -9 leaves every complete chunk readable
//! and loses about a second at most; `rascene recover` makes a file the official MCAP reader
//! accepts; flipped bytes are refused with their chunk and offset, and skipped with --salvage;
//! a file truncated while replayed ends the replay with an error, not a signal; an existing
//! output is not overwritten without --force; --topics records only those services.
//!
//! Needs the `rascened` and `rascene` binaries built (see `rascene_tests::processes`), and a
//! Python with the `mcap` package (the repository's .venv, which ./test.sh sets up).

use std::collections::BTreeMap;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use rascene_cli::recording::{info, ReadMode};
use rascene_tests::processes::{binary, wait_for_radio_frame_service, DaemonProcess, ScratchDir};
use rascene_tests::{unique_prefix, FrameSubscriber};

fn rascene(args: &[&str]) -> Output {
    Command::new(binary("rascene")).args(args).output().expect("rascene runs")
}

fn text(output: &Output) -> String {
    String::from_utf8_lossy(&output.stdout).into_owned() + &String::from_utf8_lossy(&output.stderr)
}

fn succeeds(args: &[&str]) -> String {
    let output = rascene(args);
    assert!(output.status.success(), "rascene {args:?}: {}", text(&output));
    text(&output)
}

/// The Python of the repository's virtual environment (with the official `mcap` reader), else
/// the one on the PATH.
fn python() -> PathBuf {
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python");
    if venv.exists() {
        venv
    } else {
        PathBuf::from("python3")
    }
}

/// Messages per topic as the official Python `mcap` reader counts them, validating every CRC
/// (it raises on the first problem).
fn official_counts(path: &Path) -> BTreeMap<String, u64> {
    let script = r#"
import json, sys
from mcap.reader import make_reader
counts = {}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f, validate_crcs=True)
    assert reader.get_summary() is not None, "no summary section"
    for _, channel, _ in reader.iter_messages():
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
print(json.dumps(counts))
"#;
    let output = Command::new(python()).args(["-c", script, path.to_str().unwrap()]).output().expect("python runs");
    assert!(output.status.success(), "the official mcap reader on {}: {}", path.display(), text(&output));
    serde_json::from_slice(&output.stdout).unwrap()
}

fn start_daemon(scratch: &Path, test: &str) -> (DaemonProcess, String) {
    let config = scratch.join("rascened.toml");
    std::fs::write(&config, "[payload]\nenabled = false\n").unwrap();
    let prefix = unique_prefix(test);
    let mut daemon = DaemonProcess::start(scratch, "rascened.log", &config, &prefix, &["--sim"]);
    wait_for_radio_frame_service(&prefix, Duration::from_secs(60), &mut daemon);
    (daemon, prefix)
}

#[test]
fn a_recorder_killed_with_sigkill_loses_at_most_about_a_second_and_recover_makes_a_well_formed_file() {
    let scratch = ScratchDir::new("recording-kill");
    let (mut daemon, prefix) = start_daemon(scratch.path(), "record-kill");
    let path = scratch.path().join("killed.mcap");
    let mut recorder = Command::new(binary("rascene"))
        .args(["--prefix", &prefix, "record", "--seconds", "600", "-o", path.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("rascene record runs");
    // Counted in frames, not in time: 40 frames published (4 s of board time) after the
    // recorder's first frame, then the kill.
    let frames = FrameSubscriber::open(&prefix);
    let mut last_published = None;
    let mut seen = 0;
    let deadline = Instant::now() + Duration::from_secs(120);
    while seen < 40 {
        assert!(Instant::now() < deadline, "only {seen} frames in 120 s");
        for frame in frames.receive_available() {
            seen += 1;
            last_published = Some(frame.header.stamp.sequence);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    recorder.kill().unwrap();
    let status = recorder.wait().unwrap();
    assert_eq!(status.signal(), Some(9));
    let last_published = last_published.unwrap();
    daemon.signal("INT");
    daemon.wait_exit(Duration::from_secs(10));

    // Every complete chunk is read; the file says where it ends.
    let cut = info(&path, ReadMode::Strict).unwrap();
    assert!(!cut.read.complete && cut.read.cut_at.is_some() && cut.read.damaged.is_empty(), "{:?}", cut.read);
    let span = cut.radio_frames.expect("radio frames were recorded");
    assert_eq!(span.lost, 0, "{span:?}");
    // The flush period is 1 s (10 frames); the rest of the margin is for a recorder that a
    // loaded host holds back behind the publisher.
    assert!(
        span.last + 25 >= last_published,
        "recorded up to frame {}, {last_published} published at the kill: more than about a second lost",
        span.last
    );
    let described = succeeds(&["info", path.to_str().unwrap()]);
    assert!(described.contains("not finished") && described.contains("rascene recover"), "{described}");

    // Replayable as it is, with a warning naming the cut.
    let replay = succeeds(&["--prefix", &unique_prefix("replay-cut"), "replay", "--max-rate", path.to_str().unwrap()]);
    assert!(replay.contains("without its footer"), "{replay}");
    assert!(replay.contains(&format!("/radio_frame: {} published", span.frames)), "{replay}");

    // Recovered: well-formed, every message kept, accepted by the official reader.
    let fixed = scratch.path().join("fixed.mcap");
    let recovered = succeeds(&["recover", path.to_str().unwrap(), "-o", fixed.to_str().unwrap()]);
    assert!(recovered.contains("well-formed"), "{recovered}");
    let fixed_info = info(&fixed, ReadMode::Strict).unwrap();
    assert!(fixed_info.read.complete && fixed_info.read.damaged.is_empty(), "{:?}", fixed_info.read);
    assert_eq!(fixed_info.radio_frames, Some(span));
    let ours: BTreeMap<String, u64> = cut.channels.iter().map(|c| (c.topic.clone(), c.messages)).collect();
    assert_eq!(official_counts(&fixed), ours);
    assert!(fixed_info.metadata.contains_key("rascene.recovered"), "{:?}", fixed_info.metadata);

    // Truncated while it is replayed: the replay ends with an error or a warning, never a signal.
    let big = scratch.path().join("truncated.mcap");
    std::fs::copy(&fixed, &big).unwrap();
    let replaying = Command::new(binary("rascene"))
        .args(["--prefix", &unique_prefix("replay-truncated"), "replay", "--rate", "0.5", big.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(2));
    let file = std::fs::OpenOptions::new().write(true).open(&big).unwrap();
    file.set_len(std::fs::metadata(&big).unwrap().len() / 3).unwrap();
    let output = replaying.wait_with_output().unwrap();
    assert_eq!(output.status.signal(), None, "replay of a file truncated under it: {}", text(&output));
    assert!(text(&output).contains(big.to_str().unwrap()), "names the file: {}", text(&output));
}

/// Byte offsets and lengths of a finished recording's chunks, from its summary section.
fn chunks(path: &Path) -> Vec<(u64, u64)> {
    let bytes = std::fs::read(path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary section");
    summary.chunk_indexes.iter().map(|c| (c.chunk_start_offset, c.chunk_length)).collect()
}

#[test]
fn flipped_bytes_are_refused_with_their_chunk_and_offset_and_salvage_skips_just_those_chunks() {
    let scratch = ScratchDir::new("recording-damage");
    let (mut daemon, prefix) = start_daemon(scratch.path(), "record-damage");
    let path = scratch.path().join("intact.mcap");
    // 3 s: the status, published once a second, is in it at least twice.
    let recorded = succeeds(&["--prefix", &prefix, "record", "--frames", "30", "-o", path.to_str().unwrap()]);
    assert!(recorded.contains("30 radio frames"), "{recorded}");

    // An existing output is kept without --force, replaced with it.
    let refused = rascene(&["--prefix", &prefix, "record", "--frames", "2", "-o", path.to_str().unwrap()]);
    assert!(!refused.status.success() && text(&refused).contains("--force"), "{}", text(&refused));
    assert_eq!(info(&path, ReadMode::Strict).unwrap().radio_frames.unwrap().frames, 30);
    // --topics: only the services asked for.
    let subset = scratch.path().join("subset.mcap");
    succeeds(&[
        "--prefix",
        &prefix,
        "record",
        "--frames",
        "3",
        "--topics",
        "points,status",
        "-o",
        subset.to_str().unwrap(),
    ]);
    let topics: Vec<String> = info(&subset, ReadMode::Strict).unwrap().channels.into_iter().map(|c| c.topic).collect();
    assert!(
        topics.iter().all(|t| t.ends_with("/points") || t.ends_with("/status"))
            && topics.iter().any(|t| t.ends_with("/points")),
        "{topics:?}"
    );
    let unknown = rascene(&["--prefix", &prefix, "record", "--topics", "pionts", "-o", "x.mcap"]);
    assert!(text(&unknown).contains("accepted: radio_frame, voxel_grid"), "{}", text(&unknown));
    daemon.signal("INT");
    daemon.wait_exit(Duration::from_secs(10));

    let intact = info(&path, ReadMode::Strict).unwrap();
    let statuses = intact.channels.iter().find(|c| c.topic.ends_with("/status")).map_or(0, |c| c.messages);
    assert!(statuses >= 2, "{statuses} status messages in 3 s of recording");

    // A replay has no control socket: `rascene status` reads its published status instead, and
    // an interrupted replay says how far it came. Its services are sized by the `[publish.qos]`
    // of --config, as the daemon's are.
    let replay_prefix = unique_prefix("replay-status");
    let qos = scratch.path().join("qos.toml");
    std::fs::write(&qos, "[publish.qos.radio_frame]\nmax_subscribers = 1\n").unwrap();
    let looping = Command::new(binary("rascene"))
        .args([
            "--prefix",
            &replay_prefix,
            "replay",
            "--loop",
            "--config",
            qos.to_str().unwrap(),
            path.to_str().unwrap(),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    let status = loop {
        let output = rascene(&["--prefix", &replay_prefix, "status"]);
        if output.status.success() {
            break text(&output);
        }
        assert!(Instant::now() < deadline, "no status from the replay: {}", text(&output));
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(status.contains(&format!("(from {replay_prefix}/status")) && status.contains("frames/s"), "{status}");
    let json = rascene(&["--prefix", &replay_prefix, "status", "--json"]);
    let value: serde_json::Value = serde_json::from_slice(&json.stdout).unwrap();
    assert!(value["frames_published"].as_u64().is_some() && value["source"].is_string(), "{value}");
    {
        use iceoryx2::prelude::SignalHandlingMode;
        use rascene_proto::ipc::{consumer_node, subscribe, SubscribeError};
        use rascene_proto::radio_frame::{RadioFrameHeader, RADIO_FRAME_SERVICE};
        let node = consumer_node(SignalHandlingMode::Disabled).unwrap();
        let admitted = subscribe::<f32, RadioFrameHeader>(&node, &replay_prefix, RADIO_FRAME_SERVICE).unwrap();
        assert!(admitted.is_some(), "the replay's radio frame service exists");
        let second = subscribe::<f32, RadioFrameHeader>(&node, &replay_prefix, RADIO_FRAME_SERVICE);
        assert!(
            matches!(&second, Err(SubscribeError::Iceoryx { what: "cannot create a subscriber", .. })),
            "a second subscriber of a replayed service configured for one: {:?}",
            second.map(|s| s.is_some())
        );
    }
    Command::new("kill").args(["-INT", &looping.id().to_string()]).status().unwrap();
    let stopped = looping.wait_with_output().unwrap();
    assert!(stopped.status.success() && text(&stopped).contains("interrupted after"), "{}", text(&stopped));

    let chunks = chunks(&path);
    assert!(chunks.len() >= 6, "{} chunks", chunks.len());
    // One byte flipped in the compressed data of every second chunk, at various depths.
    let mut bytes = std::fs::read(&path).unwrap();
    let damaged: Vec<(u64, u64)> = chunks.iter().copied().step_by(2).collect();
    for (i, &(start, length)) in damaged.iter().enumerate() {
        // Past the chunk's header (record prefix, times, sizes, CRC, compression name).
        let at = start + 60 + (length - 61) * (i as u64 + 1) / (damaged.len() as u64 + 1);
        bytes[at as usize] ^= 0x10;
    }
    let flipped = scratch.path().join("flipped.mcap");
    std::fs::write(&flipped, &bytes).unwrap();

    // Refused by default, naming the first damaged chunk and its offset; nothing published.
    for args in [
        vec!["--prefix", &prefix, "replay", "--max-rate", flipped.to_str().unwrap()],
        vec!["quicklook", "--input", flipped.to_str().unwrap(), "--frame", "11", "-o", "x.png"],
    ] {
        let output = rascene(&args);
        let said = text(&output);
        assert!(!output.status.success(), "{args:?}: {said}");
        assert!(said.contains(&format!("chunk 0 at byte {} is damaged", damaged[0].0)), "{args:?}: {said}");
    }
    // Listed by info; skipped by --salvage, which keeps every intact chunk's messages.
    let listed = info(&flipped, ReadMode::Salvage).unwrap();
    let offsets: Vec<u64> = listed.read.damaged.iter().map(|d| d.offset).collect();
    assert_eq!(offsets, damaged.iter().map(|d| d.0).collect::<Vec<_>>(), "{:?}", listed.read.damaged);
    let kept = listed.read.messages;
    assert!(kept < intact.read.messages && kept > intact.read.messages / 3, "{kept} of {}", intact.read.messages);
    let replay = succeeds(&[
        "--prefix",
        &unique_prefix("replay-salvage"),
        "replay",
        "--max-rate",
        "--salvage",
        flipped.to_str().unwrap(),
    ]);
    assert!(replay.contains("skipped"), "{replay}");
    let fixed = scratch.path().join("salvaged.mcap");
    succeeds(&["recover", flipped.to_str().unwrap(), "-o", fixed.to_str().unwrap()]);
    assert_eq!(official_counts(&fixed).values().sum::<u64>(), kept);

    // A damaged chunk length (the framing itself): salvage finds the next intact chunk.
    let mut bytes = std::fs::read(&path).unwrap();
    let (start, _) = chunks[1];
    bytes[start as usize + 8] ^= 0x40;
    let framing = scratch.path().join("framing.mcap");
    std::fs::write(&framing, &bytes).unwrap();
    assert!(!rascene(&["info", "--json", framing.to_str().unwrap()]).stdout.is_empty());
    let listed = info(&framing, ReadMode::Salvage).unwrap();
    assert_eq!(listed.read.damaged.len(), 1, "{:?}", listed.read.damaged);
    assert_eq!(listed.read.damaged[0].resumed_at, Some(chunks[2].0), "{:?}", listed.read.damaged);
    assert!(info(&framing, ReadMode::Strict).is_err());
}
