//! One publishing program per service prefix. The services admit a second publisher, a relay's
//! (the Zenoh tunnel bridges each through a port of its own), so the prefix's claim keeps a
//! second daemon, or a replay, off: refused before it touches the board, while the first one
//! goes on sensing; a claimant killed with SIGKILL leaves the prefix free for the next.

use std::process::Command;
use std::time::Duration;

use iceoryx2::prelude::*;
use rascene_proto::ipc::consumer_node;
use rascene_proto::radio_frame::{service_name, RadioFrameHeader, RADIO_FRAME_SERVICE};
use rascene_tests::processes::{binary, wait_for_radio_frame_service, DaemonProcess, ScratchDir};
use rascene_tests::{unique_prefix, FrameSubscriber};

const TIMEOUT: Duration = Duration::from_secs(60);

fn text(output: &std::process::Output) -> String {
    String::from_utf8_lossy(&output.stdout).into_owned() + &String::from_utf8_lossy(&output.stderr)
}

#[test]
fn a_second_daemon_or_a_replay_is_refused_a_relay_publisher_is_admitted_and_a_killed_claim_is_freed() {
    let scratch = ScratchDir::new("prefix-claim");
    let config = scratch.path().join("rascened.toml");
    std::fs::write(&config, "[payload]\nenabled = false\n[control]\nenabled = false\n").unwrap();
    let prefix = unique_prefix("prefix-claim");
    let mut first = DaemonProcess::start(scratch.path(), "first.log", &config, &prefix, &["--sim"]);
    wait_for_radio_frame_service(&prefix, TIMEOUT, &mut first);
    let frames = FrameSubscriber::open(&prefix);
    frames.receive(2, TIMEOUT);

    // A second daemon on the prefix (no control socket to collide on) is refused at once.
    let second = Command::new(binary("rascened"))
        .args(["--sim", "--frames", "3", "--config", config.to_str().unwrap(), "--service-prefix", &prefix])
        .output()
        .unwrap();
    let said = text(&second);
    assert!(!second.status.success(), "a second daemon on {prefix} ran: {said}");
    assert!(said.contains(&format!("prefix {prefix} is taken")) && said.contains("another prefix"), "{said}");

    // So is a replay standing in for a daemon on it.
    let recording = scratch.path().join("short.mcap");
    let recorded = Command::new(binary("rascene"))
        .args(["--prefix", &prefix, "record", "--frames", "3", "-o", recording.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(recorded.status.success(), "{}", text(&recorded));
    let replay = Command::new(binary("rascene"))
        .args(["--prefix", &prefix, "replay", recording.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!replay.status.success() && text(&replay).contains("is taken"), "{}", text(&replay));

    // A relay (as the Zenoh tunnel bridges a service) gets a publisher port of its own.
    let node = consumer_node(SignalHandlingMode::Disabled).unwrap();
    let name: ServiceName = service_name(&prefix, RADIO_FRAME_SERVICE).as_str().try_into().unwrap();
    let service =
        node.service_builder(&name).publish_subscribe::<[f32]>().user_header::<RadioFrameHeader>().open().unwrap();
    let relay = service.publisher_builder().initial_max_slice_len(1).create();
    assert!(relay.is_ok(), "a relay's publisher: {:?}", relay.err());
    // The first daemon has gone on sensing through all of it.
    let before = frames.receive_available().last().map_or(0, |f| f.header.stamp.sequence);
    let after = frames.receive(3, TIMEOUT).last().unwrap().header.stamp.sequence;
    assert!(after > before && first.is_running(), "sensing went on: {before} -> {after}");
    drop(relay);

    // Killed with SIGKILL, the first leaves its claim behind: the next daemon takes it over.
    first.kill_9();
    let mut next = DaemonProcess::start(scratch.path(), "next.log", &config, &prefix, &["--sim", "--frames", "5"]);
    assert!(next.wait_exit(TIMEOUT).success(), "the next daemon on a freed prefix: {}", next.log());
}
