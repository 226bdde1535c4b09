//! The ingest sockets: a Unix stream listener (one task per connection) and a loopback UDP
//! socket, on the daemon's tokio runtime, feeding the queue of [`super::queue`]. The wire
//! protocol is in the [module documentation](super).
//!
//! Each task takes a packet off its socket only once it holds a queue slot (the stream task
//! reads ahead by at most one read buffer), so a full queue stops the reading and nothing
//! read is ever given up. Packets are split out of a per-task `BytesMut` read buffer: a
//! packet costs no allocation of its own; a fresh buffer is allocated when the old one is
//! used up (once per 64 KiB or four maximal packets).

use std::io;
use std::net::SocketAddr;
use std::os::fd::AsRawFd;

use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering::Relaxed;
use std::sync::Arc;
use std::time::Duration;

use bytes::{Buf, BytesMut};
use nix::sys::socket::{recvmsg, setsockopt, sockopt, ControlMessageOwned, MsgFlags, SockaddrStorage};
use rascene_proto::ConfigError;
use thiserror::Error;
use tokio::io::Interest;
use tokio::net::{UdpSocket, UnixListener, UnixStream};
use tokio::runtime::Handle;
use tokio::task::{JoinHandle, JoinSet};
use tracing::{debug, info, warn};

use super::counters::{IngestCounters, IngestSnapshot};
use super::queue::{Closed, PacketQueue, PayloadReceiver};
use super::{PayloadConfig, RefusalCode, StreamRefusal, UdpRefusal, MAX_SKIP_BYTES, SOURCE_UDP};
use crate::local_socket::{self, SocketFile};

/// Read buffers are at least this large, so that small packets share one allocation.
const MIN_READ_BUFFER: usize = 64 * 1024;
/// A read is not started with less free room than this (a syscall per few bytes otherwise).
const MIN_READ_ROOM: usize = 4096;
/// Refusal replies a stream client has not read yet, bytes; more are counted as lost.
const MAX_PENDING_REPLIES: usize = 64 * 1024;
/// How long a connection being closed for lost framing waits for its reply to go out.
const CLOSE_REPLY_TIMEOUT: Duration = Duration::from_secs(1);

#[derive(Debug, Error)]
pub enum IngestError {
    #[error("configuration: {0}")]
    Config(#[from] ConfigError),
    #[error("payload.unix_socket_path = {path:?}: {reason}")]
    UnixSocket { path: PathBuf, reason: crate::local_socket::LocalSocketError },
    #[error("payload.udp_bind = {addr}: cannot {step}: {source}")]
    Udp { addr: String, step: &'static str, source: std::io::Error },
}

/// The running ingest. Dropping it (or [`Ingest::shutdown`]) closes the sockets and removes
/// the socket file; packets already accepted stay in the queue for the receiver.
pub struct Ingest {
    counters: Arc<IngestCounters>,
    unix_path: PathBuf,
    /// Removed with the ingest (if still ours).
    socket_file: Option<SocketFile>,
    udp_addr: Option<SocketAddr>,
    tasks: Vec<JoinHandle<()>>,
}

struct Shared {
    queue: PacketQueue,
    counters: Arc<IngestCounters>,
    max_packet: usize,
    max_connections: usize,
    idle_timeout: std::time::Duration,
}

impl Ingest {
    /// Binds both sockets and starts their tasks on `runtime`. Does not look at
    /// `config.enabled`: the caller decides whether to start. A stale socket file (nobody
    /// listening) is replaced; a live one, or a file that is not a socket, is an error.
    pub fn start(config: &PayloadConfig, runtime: &Handle) -> Result<(Ingest, PayloadReceiver), IngestError> {
        config.validate()?;
        let udp_addr = config.udp_addr()?;
        let (listener, socket_file) =
            local_socket::bind(&config.unix_socket_path, config.unix_socket_mode, "payload.unix_socket_path")
                .map_err(|reason| IngestError::UnixSocket { path: config.unix_socket_path.clone(), reason })?;
        let mut ingest = Ingest {
            counters: Arc::new(IngestCounters::default()),
            unix_path: config.unix_socket_path.clone(),
            socket_file: Some(socket_file),
            udp_addr: None,
            tasks: Vec::new(),
        };
        // From here on a failure drops `ingest`, which removes the socket file again.
        let udp = match config.udp_enabled {
            true => {
                let udp = bind_udp(udp_addr, config.udp_receive_buffer_bytes)
                    .map_err(|(step, source)| IngestError::Udp { addr: config.udp_bind.clone(), step, source })?;
                ingest.udp_addr = Some(udp.local_addr().map_err(|source| IngestError::Udp {
                    addr: config.udp_bind.clone(),
                    step: "read the bound address",
                    source,
                })?);
                Some(udp)
            }
            false => None,
        };
        let (queue, receiver) = PacketQueue::new(config.queue_packets, ingest.counters.clone());
        let shared = Arc::new(Shared {
            queue,
            counters: ingest.counters.clone(),
            max_packet: config.max_packet_bytes,
            max_connections: config.max_connections,
            idle_timeout: std::time::Duration::from_secs_f64(config.idle_timeout_s),
        });
        let _entered = runtime.enter();
        let listener = UnixListener::from_std(listener).map_err(|e| IngestError::UnixSocket {
            path: config.unix_socket_path.clone(),
            reason: crate::local_socket::LocalSocketError::Socket {
                what: "cannot register with the I/O runtime",
                source: e,
            },
        })?;
        ingest.tasks.push(runtime.spawn(accept_loop(listener, shared.clone())));
        if let Some(udp) = udp {
            let udp = UdpSocket::from_std(udp).map_err(|source| IngestError::Udp {
                addr: config.udp_bind.clone(),
                step: "register with the I/O runtime",
                source,
            })?;
            ingest.tasks.push(runtime.spawn(udp_loop(udp, shared)));
        }
        info!(
            unix = %config.unix_socket_path.display(),
            udp = %ingest.udp_label(),
            max_packet_bytes = config.max_packet_bytes,
            queue_packets = config.queue_packets,
            "payload ingest listening"
        );
        Ok((ingest, receiver))
    }

    /// The UDP address actually bound (the port chosen for `udp_bind` port 0); `None` while
    /// `udp_enabled` is off.
    pub fn udp_local_addr(&self) -> Option<SocketAddr> {
        self.udp_addr
    }

    /// The UDP address, or "off", for logs.
    pub fn udp_label(&self) -> String {
        self.udp_addr.map_or("off".to_string(), |a| a.to_string())
    }

    pub fn unix_socket_path(&self) -> &Path {
        &self.unix_path
    }

    /// The live counters (for a status line that outlives this handle).
    pub fn counters(&self) -> Arc<IngestCounters> {
        self.counters.clone()
    }

    pub fn snapshot(&self) -> IngestSnapshot {
        self.counters.snapshot()
    }

    /// Stops the tasks, waits until they have let go of the sockets, and removes the socket file.
    pub async fn shutdown(mut self) {
        for task in &self.tasks {
            task.abort();
        }
        for task in self.tasks.drain(..) {
            let _ = task.await;
        }
        self.socket_file.take();
    }
}

impl Drop for Ingest {
    fn drop(&mut self) {
        for task in &self.tasks {
            task.abort();
        }
    }
}

/// The bound, non-blocking socket, or the step that failed and why.
fn bind_udp(addr: SocketAddr, receive_buffer: u32) -> Result<std::net::UdpSocket, (&'static str, std::io::Error)> {
    let socket = std::net::UdpSocket::bind(addr).map_err(|e| ("bind", e))?;
    socket.set_nonblocking(true).map_err(|e| ("make it non-blocking", e))?;
    if receive_buffer != 0 {
        setsockopt(&socket, sockopt::RcvBuf, &(receive_buffer as usize))
            .map_err(|e| ("set SO_RCVBUF (payload.udp_receive_buffer_bytes)", e.into()))?;
    }
    // Without it, datagrams the kernel drops on a full receive buffer would go uncounted.
    setsockopt(&socket, sockopt::RxqOvfl, &1).map_err(|e| ("enable SO_RXQ_OVFL", e.into()))?;
    Ok(socket)
}

/// Decrements the open-connection count however the connection task ends (aborts included).
struct OpenConnection(Arc<IngestCounters>);

impl Drop for OpenConnection {
    fn drop(&mut self) {
        self.0.connections_open.fetch_sub(1, Relaxed);
    }
}

async fn accept_loop(listener: UnixListener, shared: Arc<Shared>) {
    // Dropping the set (when this task is aborted) aborts every connection task.
    let mut connections = JoinSet::new();
    let mut next_source = SOURCE_UDP + 1;
    loop {
        tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok((stream, _)) => {
                    let counters = &shared.counters;
                    if counters.connections_open.load(Relaxed) >= shared.max_connections as u64 {
                        IngestCounters::add(&counters.connections_refused, 1);
                        let mut reply = Vec::new();
                        let reason = format!(
                            "{} connections already open (payload.max_connections); closing",
                            shared.max_connections
                        );
                        StreamRefusal::encode_into(RefusalCode::TooManyConnections, 0, &reason, &mut reply);
                        // A fresh socket's buffer is empty: this write does not block.
                        if !matches!(stream.try_write(&reply), Ok(n) if n == reply.len()) {
                            IngestCounters::add(&counters.replies_lost, 1);
                        }
                        continue;
                    }
                    counters.connections_open.fetch_add(1, Relaxed);
                    IngestCounters::add(&counters.connections_total, 1);
                    let source = next_source;
                    next_source += 1;
                    connections.spawn(connection(stream, source, shared.clone()));
                }
                Err(e) => {
                    // EMFILE and the like: count, and do not spin on a listener that stays readable.
                    IngestCounters::add(&shared.counters.connection_errors, 1);
                    warn!("payload socket: accept failed: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            },
            Some(_) = connections.join_next(), if !connections.is_empty() => {}
        }
    }
}

/// Why a connection ended other than by a clean close at a frame boundary.
enum ConnectionEnd {
    Io(io::Error),
    /// Closed inside a frame.
    Truncated {
        missing: usize,
    },
    /// The receiver is gone (the daemon is stopping).
    QueueClosed,
    /// Nothing arrived for `idle_timeout_s` while the daemon waited for the client's bytes.
    Idle,
}

impl From<io::Error> for ConnectionEnd {
    fn from(e: io::Error) -> Self {
        ConnectionEnd::Io(e)
    }
}

impl From<Closed> for ConnectionEnd {
    fn from(_: Closed) -> Self {
        ConnectionEnd::QueueClosed
    }
}

async fn connection(stream: UnixStream, source: u64, shared: Arc<Shared>) {
    let _open = OpenConnection(shared.counters.clone());
    debug!(source, "payload connection opened");
    let mut conn = Connection {
        stream,
        source,
        buf: BytesMut::new(),
        read_buffer: (shared.max_packet + 4).max(MIN_READ_BUFFER),
        replies: Vec::new(),
        replies_dead: false,
        frame_index: 0,
        shared: &shared,
    };
    match conn.serve().await {
        Ok(()) => debug!(source, "payload connection closed"),
        Err(ConnectionEnd::QueueClosed) => {}
        Err(ConnectionEnd::Idle) => {
            IngestCounters::add(&shared.counters.connections_timed_out, 1);
            debug!(source, "payload connection closed: nothing sent for payload.idle_timeout_s");
        }
        Err(ConnectionEnd::Io(e)) => {
            IngestCounters::add(&shared.counters.connection_errors, 1);
            debug!(source, "payload connection failed: {e}");
        }
        Err(ConnectionEnd::Truncated { missing }) => {
            IngestCounters::add(&shared.counters.connection_errors, 1);
            debug!(source, missing, "payload connection closed inside a frame");
        }
    }
}

struct Connection<'a> {
    stream: UnixStream,
    source: u64,
    buf: BytesMut,
    read_buffer: usize,
    /// Refusal replies not yet written (the client is not reading them right now).
    replies: Vec<u8>,
    /// Writing replies failed for good (the client shut down its read side).
    replies_dead: bool,
    frame_index: u64,
    shared: &'a Shared,
}

impl Connection<'_> {
    async fn serve(&mut self) -> Result<(), ConnectionEnd> {
        let max = self.shared.max_packet;
        loop {
            if !self.fill(4).await? {
                return Ok(());
            }
            let len = u32::from_le_bytes(self.buf[..4].try_into().expect("4 bytes"));
            if len == 0 {
                self.buf.advance(4);
                IngestCounters::add(&self.shared.counters.refused_malformed, 1);
                self.refuse(RefusalCode::Empty, &format!("empty packet (length 0); packets are 1 to {max} bytes"));
                continue;
            }
            if len > MAX_SKIP_BYTES {
                IngestCounters::add(&self.shared.counters.refused_malformed, 1);
                self.refuse(
                    RefusalCode::FramingLost,
                    &format!("length {len} is above {MAX_SKIP_BYTES}: framing lost; closing the connection"),
                );
                self.close_after_replies().await;
                return Ok(());
            }
            let len = len as usize;
            if len > max {
                self.buf.advance(4);
                IngestCounters::add(&self.shared.counters.refused_oversized, 1);
                self.refuse(
                    RefusalCode::Oversized,
                    &format!("packet of {len} bytes is larger than payload.max_packet_bytes = {max}; skipped"),
                );
                self.skip(len).await?;
                continue;
            }
            if !self.fill(4 + len).await? {
                unreachable!("fill returns false only with an empty buffer");
            }
            // Waiting here, with the packet read but nothing more, is the backpressure.
            let slot = self.shared.queue.gate.reserve().await.ok_or(ConnectionEnd::QueueClosed)?;
            self.buf.advance(4);
            let payload = self.buf.split_to(len).freeze();
            self.shared.queue.push(slot, self.source, payload)?;
            self.frame_index += 1;
        }
    }

    /// Reads until the buffer holds `need` bytes. `false`: the client closed cleanly at a
    /// frame boundary (an empty buffer); closing with a partial frame is `Truncated`.
    async fn fill(&mut self, need: usize) -> Result<bool, ConnectionEnd> {
        while self.buf.len() < need {
            let room = self.buf.capacity() - self.buf.len();
            if room < need - self.buf.len() || room < MIN_READ_ROOM {
                // Reuses the buffer when every packet split from it is gone, else allocates.
                self.buf.reserve(self.read_buffer.max(need));
            }
            if self.read_some().await? == 0 {
                return if self.buf.is_empty() {
                    Ok(false)
                } else {
                    Err(ConnectionEnd::Truncated { missing: need - self.buf.len() })
                };
            }
        }
        Ok(true)
    }

    /// Reads and discards the `len` payload bytes of a refused frame.
    async fn skip(&mut self, mut len: usize) -> Result<(), ConnectionEnd> {
        loop {
            let take = len.min(self.buf.len());
            self.buf.advance(take);
            len -= take;
            if len == 0 {
                return Ok(());
            }
            if self.buf.capacity() < MIN_READ_ROOM {
                self.buf.reserve(self.read_buffer);
            }
            if self.read_some().await? == 0 {
                return Err(ConnectionEnd::Truncated { missing: len });
            }
        }
    }

    /// One read into the buffer's free room; 0 at end of stream. Pending replies are written
    /// whenever the socket takes them meanwhile.
    async fn read_some(&mut self) -> Result<usize, ConnectionEnd> {
        let deadline = tokio::time::Instant::now() + self.shared.idle_timeout;
        loop {
            if self.replies.is_empty() || self.replies_dead {
                match tokio::time::timeout_at(deadline, self.stream.readable()).await {
                    Ok(r) => r?,
                    Err(_) => return Err(ConnectionEnd::Idle),
                }
            } else {
                tokio::select! {
                    r = self.stream.readable() => r?,
                    _ = tokio::time::sleep_until(deadline) => return Err(ConnectionEnd::Idle),
                    w = self.stream.writable() => {
                        w?;
                        self.flush_replies();
                        continue;
                    }
                }
            }
            match self.stream.try_read_buf(&mut self.buf) {
                Ok(n) => return Ok(n),
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => continue,
                Err(e) => return Err(e.into()),
            }
        }
    }

    fn refuse(&mut self, code: RefusalCode, reason: &str) {
        debug!(source = self.source, frame = self.frame_index, ?code, "payload refused: {reason}");
        if self.replies_dead || self.replies.len() >= MAX_PENDING_REPLIES {
            IngestCounters::add(&self.shared.counters.replies_lost, 1);
        } else {
            StreamRefusal::encode_into(code, self.frame_index, reason, &mut self.replies);
            self.flush_replies();
        }
        self.frame_index += 1;
    }

    /// Writes what the socket takes now, without waiting.
    fn flush_replies(&mut self) {
        while !self.replies.is_empty() && !self.replies_dead {
            match self.stream.try_write(&self.replies) {
                Ok(n) => {
                    self.replies.drain(..n);
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return,
                Err(_) => {
                    self.replies_dead = true;
                    self.replies.clear();
                    IngestCounters::add(&self.shared.counters.replies_lost, 1);
                }
            }
        }
    }

    async fn close_after_replies(&mut self) {
        let deadline = tokio::time::Instant::now() + CLOSE_REPLY_TIMEOUT;
        while !self.replies.is_empty() && !self.replies_dead {
            match tokio::time::timeout_at(deadline, self.stream.writable()).await {
                Ok(Ok(())) => self.flush_replies(),
                _ => {
                    IngestCounters::add(&self.shared.counters.replies_lost, 1);
                    return;
                }
            }
        }
    }
}

fn std_addr(addr: &SockaddrStorage) -> Option<SocketAddr> {
    if let Some(v4) = addr.as_sockaddr_in() {
        return Some(SocketAddr::V4((*v4).into()));
    }
    addr.as_sockaddr_in6().map(|v6| SocketAddr::V6((*v6).into()))
}

struct Datagram {
    /// The datagram's full length (MSG_TRUNC), even when it did not fit the buffer.
    len: usize,
    from: Option<SockaddrStorage>,
    /// The kernel's cumulative drop count of the socket, when it has dropped any.
    drops: Option<u32>,
}

async fn udp_loop(socket: UdpSocket, shared: Arc<Shared>) {
    let max = shared.max_packet;
    // One byte more than the largest packet, so that a larger datagram shows as such.
    let receive_len = max + 1;
    let read_buffer = (4 * receive_len).max(MIN_READ_BUFFER);
    let mut buf = BytesMut::with_capacity(read_buffer);
    let mut cmsg = nix::cmsg_space!(u32);
    let mut drops_seen: u32 = 0;
    let mut reply = Vec::with_capacity(128);
    // Held only between readiness and the datagram's acceptance: an idle socket holds none,
    // so the whole queue stays open to the stream connections.
    let mut slot = None;
    loop {
        if let Err(e) = socket.readable().await {
            IngestCounters::add(&shared.counters.connection_errors, 1);
            warn!("payload UDP socket: {e}");
            tokio::time::sleep(Duration::from_millis(10)).await;
            continue;
        }
        if slot.is_none() {
            // Not reading while the queue is full lets the kernel buffer, then drop (counted).
            let Some(reserved) = shared.queue.gate.reserve().await else { return };
            slot = Some(reserved);
        }
        if buf.capacity() < receive_len {
            buf.reserve(read_buffer);
        }
        buf.resize(receive_len, 0);
        let received = socket.try_io(Interest::READABLE, || {
            let mut iov = [io::IoSliceMut::new(&mut buf[..])];
            let msg = recvmsg::<SockaddrStorage>(socket.as_raw_fd(), &mut iov, Some(&mut cmsg), MsgFlags::MSG_TRUNC)
                .map_err(io::Error::from)?;
            let drops = msg.cmsgs().ok().and_then(|mut cmsgs| {
                cmsgs.find_map(|c| match c {
                    ControlMessageOwned::RxqOvfl(n) => Some(n),
                    _ => None,
                })
            });
            Ok(Datagram { len: msg.bytes, from: msg.address, drops })
        });
        let datagram = match received {
            Ok(d) => d,
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                // A spurious readiness: give the slot back while waiting again.
                buf.clear();
                slot = None;
                continue;
            }
            Err(e) => {
                buf.clear();
                IngestCounters::add(&shared.counters.connection_errors, 1);
                warn!("payload UDP socket: receive failed: {e}");
                tokio::time::sleep(Duration::from_millis(10)).await;
                continue;
            }
        };
        if let Some(total) = datagram.drops {
            // The kernel's count is cumulative (and wraps at 2^32).
            IngestCounters::add(&shared.counters.refused_rx_overflow, total.wrapping_sub(drops_seen) as u64);
            drops_seen = total;
        }
        if datagram.len == 0 || datagram.len > max {
            buf.clear();
            let (counter, code, reason) = if datagram.len == 0 {
                (
                    &shared.counters.refused_malformed,
                    RefusalCode::Empty,
                    format!("empty datagram; packets are 1 to {max} bytes"),
                )
            } else {
                (
                    &shared.counters.refused_oversized,
                    RefusalCode::Oversized,
                    format!("datagram of {} bytes is larger than payload.max_packet_bytes = {max}", datagram.len),
                )
            };
            IngestCounters::add(counter, 1);
            reply.clear();
            UdpRefusal::encode_into(code, &reason, &mut reply);
            let sent = match datagram.from.as_ref().and_then(std_addr) {
                Some(to) => socket.try_send_to(&reply, to).is_ok(),
                None => false,
            };
            if !sent {
                IngestCounters::add(&shared.counters.replies_lost, 1);
            }
            continue;
        }
        buf.truncate(datagram.len);
        let payload = buf.split().freeze();
        let slot = slot.take().expect("reserved above");
        if shared.queue.push(slot, SOURCE_UDP, payload).is_err() {
            return;
        }
    }
}
