//! The communication payload stream end to end: packets into the daemon's ingest, payload
//! symbols on the simulated board's communication stream, demodulated by hwsim's remote peer
//! through its own link (path loss, noise, the communication beam), written to a file and
//! compared byte for byte. Sensing runs alongside at its frame rate.
//!
//! The process test needs the `rascened` binary built (see `rascene_tests::processes`).

use std::io::Write;
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use rascene_hwsim::peer::PeerConfig;
use rascene_hwsim::{DmaError, Fault};
use rascene_tests::processes::{wait_for_radio_frame_service, DaemonProcess, ScratchDir};
use rascene_tests::{at, point_scene, test_config, unique_prefix, FrameSubscriber, IoRuntime};
use rascened::board::sim::open_sim_board;
use rascened::board::sim::SimPacing;
use rascened::daemon::{Daemon, RunLimits};
use rascened::payload::frame_header;

const STARTUP_TIMEOUT: Duration = Duration::from_secs(60);

/// xorshift64*: reproducible packets without a dependency.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
}

/// Random packets of 1 to `max_len` bytes, `total_bytes` in all.
fn random_packets(total_bytes: usize, max_len: usize, seed: u64) -> Vec<Vec<u8>> {
    let mut rng = Rng(seed);
    let mut packets = Vec::new();
    let mut total = 0;
    while total < total_bytes {
        let len = (1 + rng.next() as usize % max_len).min(total_bytes - total);
        let mut p = vec![0u8; len];
        for chunk in p.chunks_mut(8) {
            let word = rng.next().to_le_bytes();
            chunk.copy_from_slice(&word[..chunk.len()]);
        }
        total += len;
        packets.push(p);
    }
    packets
}

/// A peer record: sequence, stream id, payload.
type Record = (u64, u16, Vec<u8>);

/// The complete records of the peer's output file so far.
fn read_records(path: &Path) -> Vec<Record> {
    let bytes = std::fs::read(path).unwrap_or_default();
    let mut records = Vec::new();
    let mut at = 0;
    while at + 14 <= bytes.len() {
        let sequence = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap());
        let stream = u16::from_le_bytes(bytes[at + 8..at + 10].try_into().unwrap());
        let len = u32::from_le_bytes(bytes[at + 10..at + 14].try_into().unwrap()) as usize;
        if at + 14 + len > bytes.len() {
            break;
        }
        records.push((sequence, stream, bytes[at + 14..at + 14 + len].to_vec()));
        at += 14 + len;
    }
    records
}

/// Bytes of the peer file once every packet is in it.
fn expected_file_bytes(packets: &[Vec<u8>]) -> u64 {
    packets.iter().map(|p| 14 + p.len() as u64).sum()
}

fn wait_for_file_bytes(path: &Path, bytes: u64, timeout: Duration, what: impl Fn() -> String) {
    let deadline = Instant::now() + timeout;
    while std::fs::metadata(path).map_or(0, |m| m.len()) < bytes {
        assert!(Instant::now() < deadline, "the peer did not receive everything within {timeout:?}: {}", what());
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Connects to the ingest socket once it exists.
fn connect(path: &Path, timeout: Duration) -> UnixStream {
    let deadline = Instant::now() + timeout;
    loop {
        match UnixStream::connect(path) {
            Ok(s) => return s,
            Err(e) => {
                assert!(Instant::now() < deadline, "cannot connect to {}: {e}", path.display());
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    }
}

/// Writes every packet framed (u32 LE length, payload); the writes block under backpressure.
fn send_all(mut stream: UnixStream, packets: Arc<Vec<Vec<u8>>>) -> std::thread::JoinHandle<Duration> {
    std::thread::spawn(move || {
        let started = Instant::now();
        for p in packets.iter() {
            stream.write_all(&frame_header(p.len() as u32)).expect("write header");
            stream.write_all(p).expect("write payload");
        }
        stream.flush().unwrap();
        started.elapsed()
    })
}

fn assert_identical_and_in_order(records: &[Record], packets: &[Vec<u8>], stream_id: u16) {
    assert_eq!(records.len(), packets.len(), "packets at the peer");
    for (i, ((sequence, stream, payload), sent)) in records.iter().zip(packets).enumerate() {
        assert_eq!(*sequence, i as u64, "record {i}: sequence");
        assert_eq!(*stream, stream_id, "record {i}: stream id");
        assert!(payload == sent, "record {i}: payload of {} bytes differs from the {} sent", payload.len(), sent.len());
    }
}

#[test]
fn a_hundred_megabytes_reach_the_peer_identical_and_in_order_while_sensing_keeps_rate_and_target() {
    let scratch = ScratchDir::new("payload-100mb");
    let [x, y, z] = at(3.0, 20.0, 10.0);
    let scene = scratch.path().join("point.toml");
    std::fs::write(&scene, format!("[[point]]\nposition_m = [{x:?}, {y:?}, {z:?}]\nrcs_dbsm = 10.0\n")).unwrap();
    let socket = scratch.path().join("payload.sock");
    let config = scratch.path().join("rascened.toml");
    std::fs::write(
        &config,
        format!(
            "[payload]\nunix_socket_path = {:?}\nudp_bind = \"127.0.0.1:0\"\nmax_packet_bytes = 9000\n[sim]\npacing = \"real_time\"\n",
            socket.display().to_string()
        ),
    )
    .unwrap();
    let peer_output = scratch.path().join("peer.records");
    let prefix = unique_prefix("payload-100mb");
    let args = ["--sim", "--scene", scene.to_str().unwrap(), "--peer-output", peer_output.to_str().unwrap()];
    let mut daemon = DaemonProcess::start(scratch.path(), "rascened.log", &config, &prefix, &args);
    wait_for_radio_frame_service(&prefix, STARTUP_TIMEOUT, &mut daemon);

    // A subscriber that never takes a frame: the daemon must not wait for it.
    let _stalled = FrameSubscriber::open(&prefix);
    let watching = Arc::new(AtomicBool::new(true));
    let watcher = {
        let watching = watching.clone();
        let prefix = prefix.clone();
        std::thread::spawn(move || {
            let subscriber = FrameSubscriber::open(&prefix);
            let mut frames = Vec::new();
            while watching.load(Ordering::Relaxed) {
                for f in subscriber.receive_available() {
                    let c = f.strongest_beyond(1.0);
                    frames.push((
                        f.header.stamp.sequence,
                        Instant::now(),
                        c.range_m,
                        c.azimuth_deg,
                        f.header.range_step_m,
                    ));
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            frames
        })
    };

    let packets = Arc::new(random_packets(100_000_000, 9000, 0x5EED));
    let started = Instant::now();
    let sender = send_all(connect(&socket, STARTUP_TIMEOUT), packets.clone());
    let sending = sender.join().expect("sender");
    wait_for_file_bytes(&peer_output, expected_file_bytes(&packets), Duration::from_secs(600), || daemon.log());
    let elapsed = started.elapsed();
    watching.store(false, Ordering::Relaxed);
    let frames = watcher.join().unwrap();

    let records = read_records(&peer_output);
    assert_identical_and_in_order(&records, &packets, 1);
    let rate = 100e6 * 8.0 / elapsed.as_secs_f64() / 1e6;
    println!(
        "{} packets, 100 MB: accepted in {:.1} s, at the peer in {:.1} s: {rate:.0} Mbit/s end to end",
        packets.len(),
        sending.as_secs_f64(),
        elapsed.as_secs_f64()
    );

    // Sensing kept its frame rate and its target at 3 m, 20 degrees. By the daemon's own count:
    // its processing fell behind on no frame, and at most 1 in 100 frame starts went by without
    // the acquisition (the real-time simulated board, like the FPGA, starts a frame on its period
    // whether or not S2MM was re-armed; on a 2-core host with the test, the simulator and the
    // stream sharing the cores, a thread may now and then miss one: CI once saw 1 in a run). This
    // watcher, starved on a loaded host, may lose samples of its own from its 4-deep buffer; the
    // rate is over the sequence it saw, in wall time.
    assert!(frames.len() >= 10, "frames seen while the payload streamed: {}", frames.len());
    let status = rascene_tests::receive_status(&prefix, STARTUP_TIMEOUT);
    assert_eq!(status.dropped_processing_behind, 0, "the daemon's processing fell behind while the payload streamed");
    let frame_starts = frames.last().unwrap().0 - frames[0].0 + 1;
    assert!(
        status.lost_in_sequence * 100 <= frame_starts,
        "{} of {frame_starts} frame starts went by without the acquisition while the payload streamed",
        status.lost_in_sequence
    );
    let span = frames.last().unwrap().1.duration_since(frames[0].1).as_secs_f64();
    let rate_fps = (frames.last().unwrap().0 - frames[0].0) as f64 / span;
    assert!((rate_fps - 10.0).abs() < 0.5, "{rate_fps:.2} frames/s while the payload streams");
    for (sequence, _, range_m, azimuth_deg, step) in &frames {
        assert!((range_m - 3.0).abs() <= *step as f64, "frame {sequence}: target at {range_m:.3} m");
        assert!((azimuth_deg - 20.0).abs() <= 2.0, "frame {sequence}: target at {azimuth_deg:.1} deg");
    }
    println!("{} frames at {rate_fps:.2} frames/s, target in place in every one", frames.len());

    daemon.signal("TERM");
    let exit = daemon.wait_exit(Duration::from_secs(30));
    assert!(exit.success(), "rascened exits with 0 on SIGTERM, got {exit}; its log:\n{}", daemon.log());
}

#[test]
fn communication_dma_faults_lose_no_payload() {
    let scratch = ScratchDir::new("payload-fault");
    let mut config = test_config("payload-fault");
    config.sim.pacing = SimPacing::RealTime;
    config.payload.unix_socket_path = scratch.path().join("payload.sock");
    config.payload.udp_bind = "127.0.0.1:0".into();
    config.payload.max_packet_bytes = 9000;
    let peer_output = scratch.path().join("peer.records");
    config.sim.peer = Some(PeerConfig { output: Some(peer_output.clone()), ..Default::default() });
    let runtime = IoRuntime::start();
    let (setup, board) = open_sim_board(&config, point_scene(&[(at(3.0, 0.0, 0.0), 0.0)])).unwrap();
    let daemon = Daemon::start_with_payload(&config, setup, RunLimits::default(), Some(runtime.handle())).unwrap();

    let packets = Arc::new(random_packets(12_000_000, 9000, 0xFA17));
    let sender = send_all(connect(&config.payload.unix_socket_path, STARTUP_TIMEOUT), packets.clone());
    // Three faults, each cutting a transfer 37 symbols in, while the stream flows.
    const FAULTS: u64 = 3;
    for k in 1..=FAULTS {
        let deadline = Instant::now() + Duration::from_secs(120);
        while daemon.payload_status().unwrap().1.packets_sent < k * packets.len() as u64 / (FAULTS + 1) {
            assert!(Instant::now() < deadline, "the stream stalled before fault {k}");
            std::thread::sleep(Duration::from_millis(5));
        }
        board.inject(Fault::CommDmaError { error: DmaError::Slave, after_symbols: 37 });
    }
    sender.join().unwrap();
    wait_for_file_bytes(&peer_output, expected_file_bytes(&packets), Duration::from_secs(300), || {
        format!("{:?} {:?}", daemon.payload_status(), board.peer_stats())
    });
    let (ingest, tx) = daemon.payload_status().unwrap();
    let peer = board.peer_stats().unwrap();
    drop(daemon);
    drop(runtime);

    assert_identical_and_in_order(&read_records(&peer_output), &packets, 1);
    assert_eq!(ingest.accepted_packets, packets.len() as u64);
    assert_eq!(tx.dma_faults, FAULTS, "{tx:?}");
    assert_eq!(tx.packets_sent, packets.len() as u64, "{tx:?}");
    assert!(tx.packets_resent >= FAULTS, "each fault resends at least the packet it cut: {tx:?}");
    assert_eq!((peer.sequence_gaps, peer.out_of_order), (0, 0), "{peer:?}");
    // The peer saw at most the packets the faults cut, as CRC failures.
    assert!(peer.payload_crc_errors + peer.header_errors <= FAULTS, "{peer:?}");
    println!("{tx:?}\n{peer:?}");
}

/// Payload in the sensing symbols too, to a peer within a single element's reach: every packet
/// arrives once and in order across both lanes, through a Tx DMA fault on a sensing frame
/// (its packets sent again) and a communication DMA fault; the radio frames whose symbols
/// carried payload (flag bit 5) still show the target where it is.
#[test]
fn payload_in_the_sensing_symbols_reaches_a_near_peer_and_the_radar_still_sees_its_target() {
    use rascene_proto::radio_frame::FLAG_PAYLOAD;
    let scratch = ScratchDir::new("payload-lanes");
    let mut config = test_config("payload-lanes");
    config.sim.pacing = SimPacing::RealTime;
    config.payload.unix_socket_path = scratch.path().join("payload.sock");
    config.payload.udp_bind = "127.0.0.1:0".into();
    config.payload.sensing_symbols = true;
    let peer_output = scratch.path().join("peer.records");
    // 3 m in front: 22 dB per subcarrier from one element.
    config.sim.peer =
        Some(PeerConfig { position_m: [0.0, 3.0, 0.0], output: Some(peer_output.clone()), ..Default::default() });
    let runtime = IoRuntime::start();
    let (setup, board) = open_sim_board(&config, point_scene(&[(at(4.0, -15.0, 5.0), 10.0)])).unwrap();
    let daemon = Daemon::start_with_payload(&config, setup, RunLimits::default(), Some(runtime.handle())).unwrap();
    let watching = Arc::new(AtomicBool::new(true));
    let watcher = {
        let (watching, prefix) = (watching.clone(), config.publish.service_prefix.clone());
        std::thread::spawn(move || {
            let subscriber = FrameSubscriber::open(&prefix);
            let mut frames = Vec::new();
            while watching.load(Ordering::Relaxed) {
                frames.extend(subscriber.receive_available());
                std::thread::sleep(Duration::from_millis(5));
            }
            frames
        })
    };

    // Paced: about 150 kB per frame period, so both lanes carry packets.
    let packets = Arc::new(random_packets(3_000_000, 1500, 0x1A4E));
    let sender = {
        let packets = packets.clone();
        let mut stream = connect(&config.payload.unix_socket_path, STARTUP_TIMEOUT);
        std::thread::spawn(move || {
            for chunk in packets.chunks(200) {
                for p in chunk {
                    stream.write_all(&frame_header(p.len() as u32)).unwrap();
                    stream.write_all(p).unwrap();
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        })
    };
    // A Tx DMA fault costs a payload frame only when the armed burst carried payload, which the
    // sender's pacing does not guarantee at any one instant: fault again (a frame apart) until
    // one did, at most 10 times.
    std::thread::sleep(Duration::from_millis(500));
    for _ in 0..10 {
        board.inject(Fault::TxDmaError { error: DmaError::Slave });
        std::thread::sleep(Duration::from_millis(200));
        if daemon.payload_status().is_some_and(|(_, tx)| tx.sensing_frames_not_aired >= 1) {
            break;
        }
    }
    board.inject(Fault::CommDmaError { error: DmaError::Decode, after_symbols: 11 });
    sender.join().unwrap();
    wait_for_file_bytes(&peer_output, expected_file_bytes(&packets), Duration::from_secs(300), || {
        format!("{:?} {:?}", daemon.payload_status(), board.peer_stats())
    });
    watching.store(false, Ordering::Relaxed);
    let received = watcher.join().unwrap();
    let (_, tx) = daemon.payload_status().unwrap();
    let peer = board.peer_stats().unwrap();
    drop(daemon);
    drop(runtime);

    assert_identical_and_in_order(&read_records(&peer_output), &packets, 1);
    println!("{tx:?}\n{peer:?}");
    assert!(tx.sensing_frames >= 5 && tx.sensing_packets >= 50, "the sensing lane carried payload: {tx:?}");
    assert!(peer.sensing_packets >= 50, "and the peer received it there: {peer:?}");
    assert!(tx.sensing_frames_not_aired >= 1, "the Tx DMA fault's frame was sent again: {tx:?}");
    assert_eq!(tx.dma_faults, 1, "{tx:?}");
    assert_eq!((peer.sequence_gaps, peer.out_of_order), (0, 0), "{peer:?}");
    let with_payload: Vec<_> = received.iter().filter(|f| f.header.stamp.flags & FLAG_PAYLOAD != 0).collect();
    assert!(with_payload.len() >= 5, "{} of {} frames carried payload", with_payload.len(), received.len());
    for f in with_payload {
        let c = f.strongest_beyond(1.0);
        assert!(
            (c.range_m - 4.0).abs() <= f.header.range_step_m as f64,
            "frame {}: {:.3} m",
            f.header.stamp.sequence,
            c.range_m
        );
        assert!((c.azimuth_deg + 15.0).abs() <= 2.0, "frame {}: {:.1} deg", f.header.stamp.sequence, c.azimuth_deg);
        assert!((c.elevation_deg - 5.0).abs() <= 3.0, "frame {}: {:.1} deg", f.header.stamp.sequence, c.elevation_deg);
    }
}

/// The payload stream through the device's interfaces: `hwsim serve` emulates UIO (the
/// communication DMA is `uio2`), the u-dma-buf files and spidev; the daemon runs on them as on
/// the device, with the Linux backends opening `rascene-comm-dma` and `rascene-comm0/1`.
#[test]
fn the_payload_stream_crosses_the_emulated_device_interfaces() {
    use rascene_tests::processes::HwsimServe;
    use std::ffi::OsStr;
    let scratch = ScratchDir::new("payload-two-process");
    let peer_output = scratch.path().join("peer.records");
    let serve_config = scratch.path().join("hwsim.toml");
    std::fs::write(
        &serve_config,
        format!("pacing = \"real_time\"\n[peer]\noutput = {:?}\n", peer_output.to_str().unwrap()),
    )
    .unwrap();
    let board = HwsimServe::start(scratch.path(), &[OsStr::new("--config"), serve_config.as_os_str()], STARTUP_TIMEOUT);
    let prefix = unique_prefix("payload-two-process");
    let mut daemon = DaemonProcess::start(scratch.path(), "rascened.log", &board.layout.daemon_config(), &prefix, &[]);
    wait_for_radio_frame_service(&prefix, STARTUP_TIMEOUT, &mut daemon);

    let packets = Arc::new(random_packets(5_000_000, 8192, 0x2BAD));
    let started = Instant::now();
    send_all(connect(&board.layout.payload_socket(), STARTUP_TIMEOUT), packets.clone()).join().unwrap();
    wait_for_file_bytes(&peer_output, expected_file_bytes(&packets), Duration::from_secs(300), || daemon.log());
    println!("5 MB across the process boundary in {:.2} s", started.elapsed().as_secs_f64());
    assert_identical_and_in_order(&read_records(&peer_output), &packets, 1);

    daemon.signal("TERM");
    let exit = daemon.wait_exit(Duration::from_secs(30));
    assert!(exit.success(), "rascened exits with 0 on SIGTERM, got {exit}; its log:\n{}", daemon.log());
    let exit = board.terminate(Duration::from_secs(10));
    assert!(exit.success(), "hwsim serve exits with 0, got {exit}");
}
