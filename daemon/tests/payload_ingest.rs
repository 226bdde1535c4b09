//! The payload ingest end to end over real sockets: every accepted byte arrives once and in
//! order, refusals are replied and counted, a full queue pushes back on the senders.

use std::io::{Read, Write};
use std::net::UdpSocket;
use std::os::unix::fs::PermissionsExt;
use std::os::unix::net::UnixStream;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use nix::sys::socket::{getsockopt, sockopt};
use rascened::config::DaemonConfig;
use rascened::payload::{
    frame_header, AcceptedPacket, Ingest, PayloadConfig, PayloadReceiver, RefusalCode, StreamRefusal, UdpRefusal,
    SOURCE_UDP,
};

const TIMEOUT: Duration = Duration::from_secs(20);
const TEN_MB: usize = 10_000_000;

/// A temporary directory, removed on drop.
struct Scratch(PathBuf);

impl Scratch {
    fn new(test: &str) -> Scratch {
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let name = format!("rascene-payload-{test}-{}-{}", std::process::id(), NEXT.fetch_add(1, Ordering::Relaxed));
        let path = std::env::temp_dir().join(name);
        std::fs::create_dir_all(&path).unwrap();
        Scratch(path)
    }

    /// A configuration with the socket in this directory and any free UDP port.
    fn config(&self) -> PayloadConfig {
        PayloadConfig {
            unix_socket_path: self.0.join("payload.sock"),
            udp_enabled: true,
            udp_bind: "127.0.0.1:0".into(),
            ..PayloadConfig::default()
        }
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// splitmix64: the sender and the checker draw the same packets from the same seed.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// A packet of 1 to `max` random bytes into `out`.
    fn packet(&mut self, max: usize, out: &mut Vec<u8>) {
        let len = 1 + (self.next() % max as u64) as usize;
        out.clear();
        while out.len() < len {
            out.extend_from_slice(&self.next().to_le_bytes());
        }
        out.truncate(len);
    }
}

/// The ingest on a current-thread runtime driven by a thread of its own, as the daemon's
/// I/O runtime will be; the test's thread plays the Tx thread.
struct Running {
    ingest: Option<Ingest>,
    rx: PayloadReceiver,
    handle: tokio::runtime::Handle,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Running {
    fn start(config: PayloadConfig) -> Running {
        let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        let handle = runtime.handle().clone();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let thread = std::thread::spawn(move || {
            runtime.block_on(async {
                let _ = stopped.await;
            })
        });
        let (ingest, rx) = Ingest::start(&config, &handle).unwrap();
        Running { ingest: Some(ingest), rx, handle, stop: Some(stop), thread: Some(thread) }
    }

    fn ingest(&self) -> &Ingest {
        self.ingest.as_ref().expect("running")
    }

    fn shutdown(&mut self) {
        let ingest = self.ingest.take().expect("running");
        self.handle.block_on(ingest.shutdown());
    }

    fn connect(&self) -> UnixStream {
        let s = UnixStream::connect(self.ingest().unix_socket_path()).unwrap();
        s.set_read_timeout(Some(TIMEOUT)).unwrap();
        s
    }

    fn udp(&self) -> UdpSocket {
        let s = UdpSocket::bind("127.0.0.1:0").unwrap();
        s.connect(self.ingest().udp_local_addr().expect("UDP enabled")).unwrap();
        s.set_read_timeout(Some(TIMEOUT)).unwrap();
        s
    }

    fn take(&self) -> AcceptedPacket {
        self.rx.recv_timeout(TIMEOUT).expect("a packet within the timeout")
    }

    fn wait_for(&self, what: &str, condition: impl Fn(&rascened::payload::IngestSnapshot) -> bool) {
        let deadline = Instant::now() + TIMEOUT;
        while !condition(&self.ingest().snapshot()) {
            assert!(Instant::now() < deadline, "timed out waiting for {what}: {}", self.ingest().snapshot());
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        drop(self.ingest.take());
        drop(self.stop.take());
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn write_frame(stream: &mut UnixStream, payload: &[u8], frame: &mut Vec<u8>) {
    frame.clear();
    frame.extend_from_slice(&frame_header(payload.len() as u32));
    frame.extend_from_slice(payload);
    stream.write_all(frame).unwrap();
}

fn read_refusal(stream: &mut UnixStream) -> StreamRefusal {
    let mut bytes = Vec::new();
    let mut chunk = [0u8; 512];
    loop {
        if let Some((refusal, used)) = StreamRefusal::decode(&bytes).unwrap() {
            assert_eq!(used, bytes.len(), "one reply at a time in these tests");
            return refusal;
        }
        let n = stream.read(&mut chunk).expect("a refusal reply");
        assert!(n > 0, "connection closed before a whole reply");
        bytes.extend_from_slice(&chunk[..n]);
    }
}

fn recv_refusal(socket: &UdpSocket) -> UdpRefusal {
    let mut reply = [0u8; 512];
    let n = socket.recv(&mut reply).expect("a refusal datagram");
    UdpRefusal::decode(&reply[..n]).unwrap()
}

fn index_of(p: &AcceptedPacket) -> u32 {
    u32::from_le_bytes(p.payload[..4].try_into().unwrap())
}

#[test]
fn ten_megabytes_over_the_unix_socket_arrive_byte_for_byte_in_order() {
    let dir = Scratch::new("stream10mb");
    let config = PayloadConfig { queue_packets: 64, ..dir.config() };
    let max = config.max_packet_bytes;
    let running = Running::start(config);
    let mut stream = running.connect();
    let seed = 7;
    let started = Instant::now();
    let sender = std::thread::spawn(move || {
        let (mut rng, mut packet, mut frame, mut sent, mut count) = (Rng(seed), Vec::new(), Vec::new(), 0, 0u64);
        while sent < TEN_MB {
            rng.packet(max, &mut packet);
            write_frame(&mut stream, &packet, &mut frame);
            sent += packet.len();
            count += 1;
        }
        (count, sent)
    });
    let (mut rng, mut expected, mut received, mut n) = (Rng(seed), Vec::new(), 0, 0u64);
    while received < TEN_MB {
        rng.packet(max, &mut expected);
        let p = running.take();
        assert_eq!((p.seq, p.source), (n, 1), "sequence and source of packet {n}");
        assert!(p.payload[..] == expected[..], "packet {n}: {} bytes, expected {}", p.payload.len(), expected.len());
        received += p.payload.len();
        n += 1;
    }
    let (count, sent) = sender.join().unwrap();
    println!("unix: {count} packets, {sent} bytes in {:.2} s", started.elapsed().as_secs_f64());
    assert_eq!((n, received), (count, sent));
    assert!(running.rx.try_recv().is_none());
    let s = running.ingest().snapshot();
    assert_eq!((s.accepted_packets, s.accepted_bytes as usize, s.refused_packets()), (count, sent, 0), "{s}");
    assert!(count > 2000, "{count} packets of 1 to {max} bytes");
}

#[test]
fn ten_megabytes_over_udp_at_a_paced_rate_arrive_byte_for_byte_in_order() {
    let dir = Scratch::new("udp10mb");
    let config = PayloadConfig { queue_packets: 64, ..dir.config() };
    let max = config.max_packet_bytes;
    let running = Running::start(config);
    let socket = running.udp();
    let taken = Arc::new(AtomicU64::new(0));
    let seed = 11;
    // The pacing: at most 8 datagrams (64 KiB) beyond what the consumer has taken, well
    // inside the kernel's default receive buffer, so that none may be dropped.
    let window = 8;
    let started = Instant::now();
    let sender = {
        let taken = taken.clone();
        std::thread::spawn(move || {
            let (mut rng, mut packet, mut sent, mut count) = (Rng(seed), Vec::new(), 0, 0u64);
            while sent < TEN_MB {
                let deadline = Instant::now() + TIMEOUT;
                while count >= taken.load(Ordering::Acquire) + window {
                    assert!(Instant::now() < deadline, "consumer stalled");
                    std::thread::sleep(Duration::from_micros(50));
                }
                rng.packet(max, &mut packet);
                socket.send(&packet).unwrap();
                sent += packet.len();
                count += 1;
            }
            (count, sent)
        })
    };
    let (mut rng, mut expected, mut received, mut n) = (Rng(seed), Vec::new(), 0, 0u64);
    while received < TEN_MB {
        rng.packet(max, &mut expected);
        let p = running.take();
        assert_eq!((p.seq, p.source), (n, SOURCE_UDP), "sequence and source of datagram {n}");
        assert!(p.payload[..] == expected[..], "datagram {n}: {} bytes, expected {}", p.payload.len(), expected.len());
        received += p.payload.len();
        n += 1;
        taken.store(n, Ordering::Release);
    }
    let (count, sent) = sender.join().unwrap();
    println!("udp: {count} datagrams, {sent} bytes in {:.2} s", started.elapsed().as_secs_f64());
    assert_eq!((n, received), (count, sent));
    let s = running.ingest().snapshot();
    assert_eq!((s.accepted_packets, s.accepted_bytes as usize), (count, sent), "{s}");
    assert_eq!(s.refused_packets(), 0, "{s}");
}

#[test]
fn oversized_and_empty_frames_are_refused_and_the_connection_goes_on() {
    let dir = Scratch::new("refuse");
    let running = Running::start(PayloadConfig { max_packet_bytes: 1000, ..dir.config() });
    let mut stream = running.connect();
    let mut frame = Vec::new();
    write_frame(&mut stream, &[1; 10], &mut frame);
    write_frame(&mut stream, &[2; 1001], &mut frame);
    let r = read_refusal(&mut stream);
    assert_eq!((r.code, r.frame_index), (RefusalCode::Oversized, 1), "{r:?}");
    assert!(r.reason.contains("1001") && r.reason.contains("payload.max_packet_bytes = 1000"), "{}", r.reason);
    write_frame(&mut stream, &[3; 1000], &mut frame);
    write_frame(&mut stream, &[], &mut frame);
    let r = read_refusal(&mut stream);
    assert_eq!((r.code, r.frame_index), (RefusalCode::Empty, 3), "{r:?}");
    write_frame(&mut stream, &[4; 30], &mut frame);
    for (seq, (byte, len)) in [(1u8, 10usize), (3, 1000), (4, 30)].into_iter().enumerate() {
        let p = running.take();
        assert_eq!((p.seq, &p.payload[..]), (seq as u64, &vec![byte; len][..]));
    }
    // A length no client means: the stream cannot be resynchronised, so it is closed.
    stream.write_all(&frame_header(u32::MAX)).unwrap();
    let r = read_refusal(&mut stream);
    assert_eq!((r.code, r.frame_index), (RefusalCode::FramingLost, 5), "{r:?}");
    assert_eq!(stream.read(&mut [0u8; 16]).unwrap(), 0, "closed after lost framing");
    // The listener is unaffected.
    let mut again = running.connect();
    write_frame(&mut again, b"after", &mut frame);
    let p = running.take();
    assert_eq!((&p.payload[..], p.source), (&b"after"[..], 2));
    let s = running.ingest().snapshot();
    assert_eq!((s.refused_oversized, s.refused_malformed, s.accepted_packets), (1, 2, 4), "{s}");
    assert_eq!((s.connections_total, s.replies_lost), (2, 0), "{s}");
}

#[test]
fn oversized_and_empty_datagrams_are_refused_with_a_reply_and_counted() {
    let dir = Scratch::new("udprefuse");
    let running = Running::start(PayloadConfig { max_packet_bytes: 1000, ..dir.config() });
    let socket = running.udp();
    socket.send(&[9; 1001]).unwrap();
    let r = recv_refusal(&socket);
    assert_eq!(r.code, RefusalCode::Oversized);
    assert!(r.reason.contains("1001 bytes"), "{}", r.reason);
    // Far beyond the receive buffer of max + 1 bytes: the reply still gives the real size.
    socket.send(&[9; 60_000]).unwrap();
    let r = recv_refusal(&socket);
    assert!(r.code == RefusalCode::Oversized && r.reason.contains("60000 bytes"), "{r:?}");
    socket.send(&[]).unwrap();
    let r = recv_refusal(&socket);
    assert_eq!(r.code, RefusalCode::Empty);
    socket.send(&[5; 1000]).unwrap();
    let p = running.take();
    assert_eq!((p.seq, p.source, &p.payload[..]), (0, SOURCE_UDP, &[5u8; 1000][..]));
    let s = running.ingest().snapshot();
    assert_eq!((s.refused_oversized, s.refused_malformed, s.accepted_packets, s.replies_lost), (2, 1, 1, 0), "{s}");
}

#[test]
fn a_full_queue_blocks_the_stream_sender_until_the_consumer_drains() {
    let dir = Scratch::new("backpressure");
    let (queue, payload) = (8usize, 4096usize);
    let running = Running::start(PayloadConfig { queue_packets: queue, max_packet_bytes: payload, ..dir.config() });
    let mut stream = running.connect();
    let client_sndbuf = getsockopt(&stream, sockopt::SndBuf).unwrap();
    let client_rcvbuf = getsockopt(&stream, sockopt::RcvBuf).unwrap();
    let frames = 1000u32; // 4.1 MB
    let written = Arc::new(AtomicU64::new(0));
    let sender = {
        let written = written.clone();
        std::thread::spawn(move || {
            let mut frame = Vec::new();
            for i in 0..frames {
                let mut packet = vec![(i % 251) as u8; payload];
                packet[..4].copy_from_slice(&i.to_le_bytes());
                write_frame(&mut stream, &packet, &mut frame);
                written.fetch_add(frame.len() as u64, Ordering::Release);
            }
        })
    };
    // The consumer takes nothing: wait until the sender stops making progress.
    let deadline = Instant::now() + TIMEOUT;
    let mut last = (written.load(Ordering::Acquire), Instant::now());
    loop {
        std::thread::sleep(Duration::from_millis(20));
        let now = written.load(Ordering::Acquire);
        if now != last.0 {
            last = (now, Instant::now());
        } else if last.1.elapsed() > Duration::from_millis(500) {
            break;
        }
        assert!(Instant::now() < deadline, "the sender never blocked: {now} bytes written");
    }
    let ahead = last.0 as usize;
    let frame = 4 + payload;
    // What may be ahead of the consumer: the queue, one read buffer of the ingest (64 KiB,
    // plus a frame when a packet straddles it), and what the kernel holds on the socket pair
    // (counted generously: both buffer sizes of the client's socket).
    let bound = queue * frame + 64 * 1024 + frame + client_sndbuf + client_rcvbuf;
    println!(
        "backpressure: the sender blocked {ahead} bytes ahead = queue {} + {} in read and socket buffers \
         (SO_SNDBUF {client_sndbuf}, SO_RCVBUF {client_rcvbuf}); bound {bound}",
        queue * frame,
        ahead - queue * frame,
    );
    assert!(ahead <= bound, "the sender got {ahead} bytes ahead; bound {bound}");
    assert!(ahead >= queue * frame, "the queue was not even filled: {ahead} bytes");
    assert_eq!(running.rx.len(), queue, "the queue holds exactly its depth");
    assert!(!sender.is_finished());
    // Draining resumes the sender; every frame arrives once, in order.
    for i in 0..frames {
        let p = running.take();
        assert_eq!((p.seq, index_of(&p)), (i as u64, i), "frame {i}");
        assert!(p.payload[4..].iter().all(|&b| b == (i % 251) as u8), "frame {i} content");
    }
    sender.join().unwrap();
    assert!(running.rx.try_recv().is_none());
    let s = running.ingest().snapshot();
    assert_eq!((s.accepted_packets, s.refused_packets(), s.connection_errors), (frames as u64, 0, 0), "{s}");
}

#[test]
fn udp_datagrams_the_kernel_drops_on_a_full_buffer_are_counted() {
    let dir = Scratch::new("overflow");
    let running = Running::start(PayloadConfig {
        queue_packets: 4,
        max_packet_bytes: 1000,
        udp_receive_buffer_bytes: 4096,
        ..dir.config()
    });
    let socket = running.udp();
    let burst = 500u32;
    let mut datagram = [0u8; 1000];
    for i in 0..burst {
        datagram[..4].copy_from_slice(&i.to_le_bytes());
        socket.send(&datagram).unwrap();
    }
    // Nobody drains: the queue (4) and the kernel buffer (8 KiB, 3 or 4 datagrams) fill, the
    // kernel drops the rest. Wait until the ingest has read what it may.
    let mut last = (running.ingest().snapshot().accepted_packets, Instant::now());
    while last.1.elapsed() < Duration::from_millis(300) {
        std::thread::sleep(Duration::from_millis(10));
        let now = running.ingest().snapshot().accepted_packets;
        if now != last.0 {
            last = (now, Instant::now());
        }
    }
    assert!(running.rx.len() <= 4, "no more than the queue's depth: {}", running.rx.len());
    let mut indices = Vec::new();
    while let Some(p) = running.rx.recv_timeout(Duration::from_millis(500)) {
        indices.push(index_of(&p));
    }
    // The kernel reports its drop count with the next datagram the ingest reads.
    datagram[..4].copy_from_slice(&u32::MAX.to_le_bytes());
    socket.send(&datagram).unwrap();
    assert_eq!(index_of(&running.take()), u32::MAX);
    assert!(indices.windows(2).all(|w| w[0] < w[1]), "in order: {indices:?}");
    let s = running.ingest().snapshot();
    println!(
        "overflow: {} sent, {} accepted, {} counted as dropped by the kernel",
        burst + 1,
        s.accepted_packets,
        s.refused_rx_overflow
    );
    assert!(s.refused_rx_overflow > 0, "{s}");
    assert_eq!(s.accepted_packets, indices.len() as u64 + 1, "{s}");
    assert_eq!(s.accepted_packets + s.refused_rx_overflow, burst as u64 + 1, "accepted + dropped = sent: {s}");
}

#[test]
fn connections_beyond_max_connections_are_refused_with_a_reason() {
    let dir = Scratch::new("maxconn");
    let running = Running::start(PayloadConfig { max_connections: 1, ..dir.config() });
    let mut first = running.connect();
    let mut frame = Vec::new();
    write_frame(&mut first, b"one", &mut frame);
    assert_eq!(&running.take().payload[..], b"one");
    let mut second = running.connect();
    let r = read_refusal(&mut second);
    assert_eq!(r.code, RefusalCode::TooManyConnections);
    assert!(r.reason.contains("payload.max_connections"), "{}", r.reason);
    assert_eq!(second.read(&mut [0u8; 8]).unwrap(), 0);
    drop(first);
    running.wait_for("the first connection to close", |s| s.connections_open == 0);
    let mut third = running.connect();
    write_frame(&mut third, b"three", &mut frame);
    let p = running.take();
    assert_eq!((&p.payload[..], p.source), (&b"three"[..], 2));
    let s = running.ingest().snapshot();
    assert_eq!((s.connections_refused, s.connections_total, s.connection_errors), (1, 2, 0), "{s}");
}

#[test]
fn idle_connections_are_closed_so_they_cannot_lock_out_other_senders() {
    let dir = Scratch::new("idle");
    let running = Running::start(PayloadConfig { max_connections: 2, idle_timeout_s: 0.5, ..dir.config() });
    // Two clients take both slots and send nothing, one of them half a length prefix.
    let idle = running.connect();
    let mut partial = running.connect();
    partial.write_all(&[3, 0]).unwrap();
    running.wait_for("both slots taken", |s| s.connections_open == 2);
    let mut refused = running.connect();
    assert_eq!(read_refusal(&mut refused).code, RefusalCode::TooManyConnections);
    // Half a second later both are closed and counted (the partial one inside a frame counts as
    // timed out, not as a truncation the client chose); a sender gets through.
    running.wait_for("the idle connections closed", |s| s.connections_open == 0);
    for mut stream in [idle, partial] {
        assert_eq!(stream.read(&mut [0u8; 8]).unwrap(), 0, "closed by the daemon");
    }
    let mut sender = running.connect();
    let mut frame = Vec::new();
    write_frame(&mut sender, b"through", &mut frame);
    assert_eq!(&running.take().payload[..], b"through");
    let s = running.ingest().snapshot();
    assert_eq!((s.connections_timed_out, s.connections_refused, s.connection_errors), (2, 1, 0), "{s}");
    assert!(s.to_string().contains("connections timed out 2"), "{s}");
}

#[test]
fn a_connection_closed_inside_a_frame_is_a_counted_connection_error() {
    let dir = Scratch::new("truncated");
    let running = Running::start(dir.config());
    let mut stream = running.connect();
    stream.write_all(&frame_header(100)).unwrap();
    stream.write_all(&[1; 40]).unwrap();
    drop(stream);
    running.wait_for("the connection error", |s| s.connection_errors == 1);
    assert!(running.rx.try_recv().is_none(), "a partial packet is never accepted");
}

#[test]
fn socket_file_lifecycle() {
    let dir = Scratch::new("lifecycle");
    let path = dir.0.join("sub/dir/payload.sock");
    let config = PayloadConfig { unix_socket_path: path.clone(), unix_socket_mode: 0o600, ..dir.config() };
    // A stale socket file (nobody listening) is replaced.
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    drop(std::os::unix::net::UnixListener::bind(&path).unwrap());
    let mut running = Running::start(config.clone());
    assert_eq!(std::fs::metadata(&path).unwrap().permissions().mode() & 0o777, 0o600);
    assert_ne!(running.ingest().udp_local_addr().expect("UDP enabled").port(), 0);
    // A live one is not taken over.
    let e = Ingest::start(&config, &running.handle).err().expect("a second ingest on a live socket").to_string();
    assert!(e.contains("payload.unix_socket_path") && e.contains("another process is listening"), "{e}");
    running.shutdown();
    assert!(!path.exists(), "the socket file is removed at shutdown");

    // The directory is created when missing; drop removes the socket file too.
    let fresh = dir.0.join("new/payload.sock");
    let running = Running::start(PayloadConfig { unix_socket_path: fresh.clone(), ..dir.config() });
    assert!(fresh.exists());
    drop(running);
    assert!(!fresh.exists(), "the socket file is removed on drop");

    // A file that is not a socket is left alone.
    std::fs::write(&path, b"not a socket").unwrap();
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    let e = Ingest::start(&config, runtime.handle()).err().unwrap().to_string();
    assert!(e.contains("payload.unix_socket_path") && e.contains("not a socket"), "{e}");
    assert_eq!(std::fs::read(&path).unwrap(), b"not a socket");
    // A directory that cannot be made is named.
    let nowhere = PayloadConfig { unix_socket_path: "/proc/rascene-payload-test/p.sock".into(), ..dir.config() };
    let e = Ingest::start(&nowhere, runtime.handle()).err().unwrap().to_string();
    assert!(e.contains("payload.unix_socket_path") && e.contains("cannot create the directory"), "{e}");
}

#[test]
fn a_udp_port_in_use_is_refused_naming_the_key_and_the_step_and_leaves_no_socket_file() {
    let dir = Scratch::new("udp-taken");
    let taken = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let config = PayloadConfig { udp_bind: addr.clone(), ..dir.config() };
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    let refused = Ingest::start(&config, runtime.handle()).err().expect("a port another socket holds");
    let said = refused.to_string();
    assert!(
        matches!(&refused, rascened::payload::IngestError::Udp { step: "bind", source, .. }
            if source.kind() == std::io::ErrorKind::AddrInUse),
        "{refused:?}"
    );
    assert!(said.starts_with(&format!("payload.udp_bind = {addr}: cannot bind: ")), "{said}");
    assert!(!config.unix_socket_path.exists(), "the socket file made before the refusal is removed");
}

#[test]
fn config_errors_name_the_key_and_the_range() {
    let e = DaemonConfig::from_toml_str("[payload]\nudp_bind = \"0.0.0.0:47800\"\n").unwrap_err().to_string();
    assert!(e.contains("payload.udp_bind") && e.contains("loopback"), "{e}");
    let e = DaemonConfig::from_toml_str("[payload]\nmax_packet_bytes = 70000\n").unwrap_err().to_string();
    assert!(e.contains("payload.max_packet_bytes") && e.contains("1 to 9000 bytes"), "{e}");
    let e = DaemonConfig::from_toml_str("[payload]\nqueue_packets = 0\n").unwrap_err().to_string();
    assert!(e.contains("payload.queue_packets") && e.contains("1 to 65536"), "{e}");
    let e = DaemonConfig::from_toml_str("[payload]\nunix_socket_mode = 0o2000\n").unwrap_err().to_string();
    assert!(e.contains("payload.unix_socket_mode") && e.contains("0o000 to 0o777"), "{e}");
    let e = DaemonConfig::from_toml_str("[payload]\nqueue = 3\n").unwrap_err().to_string();
    assert!(e.contains("queue") && e.contains("line 2"), "{e}");
    let c = DaemonConfig::from_toml_str("[payload]\nudp_bind = \"127.0.0.1:0\"\n").unwrap();
    assert_eq!(c.payload.udp_addr().unwrap().port(), 0);
}
