//! The communication payload stream: what local applications hand the daemon to transmit
//! between its sensing bursts (a video stream, for instance).
//!
//! This module is the **ingest**: two local sockets on the tokio runtime whose packets go,
//! in order and exactly once, into a bounded queue that the real-time Tx thread drains
//! ([`ingest::Ingest::start`], [`queue::PayloadReceiver`]). A packet is *accepted* when it
//! enters that queue; from then on it is never dropped, duplicated or reordered. Every packet
//! that is not accepted is counted with its reason ([`counters::IngestSnapshot`]).
//!
//! # Wire protocol
//!
//! Packets are opaque byte strings of 1 to `[payload] max_packet_bytes` bytes. Two ways in:
//!
//! ## Unix stream socket (`[payload] unix_socket_path`, permissions `unix_socket_mode`)
//!
//! A stream has no message boundaries, so each packet is framed:
//!
//! ```text
//! client -> daemon, repeated:   u32 little-endian length L | L bytes of payload
//! ```
//!
//! ([`frame_header`] builds the 4 bytes.) No acknowledgement is sent for an accepted packet:
//! acceptance is the normal case and an ack per packet would cost a reply write and a client
//! read each. The daemon writes to the client only to refuse a frame:
//!
//! ```text
//! daemon -> client:   u32 LE length M | u8 code | u64 LE frame index | M - 9 bytes UTF-8 reason
//! ```
//!
//! The frame index counts the frames the connection has sent, from 0, refused ones included,
//! so a client that writes ahead can tell which one was refused ([`StreamRefusal::decode`]).
//! Codes ([`RefusalCode`]):
//!
//! | code | meaning | after it |
//! |---|---|---|
//! | 1 `oversized` | `L > max_packet_bytes` | the L payload bytes are skipped; the connection goes on |
//! | 2 `empty` | `L = 0` (malformed) | the connection goes on |
//! | 3 `framing_lost` | `L > 16 MiB` ([`MAX_SKIP_BYTES`]): almost certainly not a length (a client out of step, or not speaking this protocol), so skipping L bytes would swallow the stream | the daemon closes the connection |
//! | 4 `too_many_connections` | `max_connections` connections already open | sent as the connection opens (index 0), then closed |
//!
//! A connection that sends nothing for `idle_timeout_s` (30 s) while the daemon waits for its
//! bytes is closed without a reply and counted (`timed out` in the status line); one held by
//! backpressure is not idle.
//!
//! Backpressure: when the queue is full the connection stops being read, so the socket
//! buffers fill and the client's `write()` blocks (or returns `EAGAIN` on a non-blocking
//! socket) until the Tx side takes packets. Refusal replies are written without blocking: a
//! client that never reads them loses replies once 64 KiB of them are pending (counted as
//! `replies lost`), never packets and never the ingest of others. A connection closing inside
//! a frame (a partial packet) is counted as a connection error; that partial packet was never
//! accepted.
//!
//! ## UDP socket on loopback (`[payload] udp_enabled`, `udp_bind`)
//!
//! Off unless `udp_enabled = true`. Loopback UDP has no permissions: every local user can send
//! to it and so put bytes on the air, whatever the Unix socket's mode keeps out. Enable it only
//! on a device whose local users are all trusted with the radio; the Unix socket (0660, the
//! service's group) is the interface for everyone else. Under `--sim` the default port gives way
//! to a free one (logged at start), so that two simulations do not collide.
//!
//! One datagram is one packet, no framing. A datagram larger than `max_packet_bytes` (or
//! empty) is refused with a reply datagram to its sender:
//!
//! ```text
//! daemon -> sender:   u8 code | UTF-8 reason            (codes as above: 1 or 2)
//! ```
//!
//! ([`UdpRefusal::decode`].) Backpressure: a UDP sender cannot be made to wait. When the queue
//! is full the daemon stops reading the socket; the kernel's receive buffer
//! (`udp_receive_buffer_bytes`) fills and the kernel then drops arriving datagrams. The socket
//! has `SO_RXQ_OVFL` set, so the kernel reports its cumulative drop count with every datagram
//! received (ancillary data of `recvmsg`); those drops are counted as refused with reason
//! "receive buffer overflow". The count arrives with the next datagram the daemon reads after
//! the drops: drops followed by silence are reported when the sender sends again. Over
//! loopback a sender does not see `EAGAIN` for a full receiver; pace the sender, or watch the
//! overflow counter.
//!
//! ## Order and identity
//!
//! Each accepted packet carries a sequence number assigned at acceptance (0, 1, 2, ... over
//! all sources, no gaps; the queue's order is the sequence order) and its source: 0 for UDP
//! ([`SOURCE_UDP`]), 1, 2, ... for Unix connections in the order they were accepted. Packets
//! of one connection (or one UDP sender) keep their order; packets of different sources are
//! interleaved in arrival order.

pub mod counters;
pub mod ingest;
pub mod queue;
pub mod tx;

use rascene_proto::payload::MAX_PAYLOAD_BYTES;
use std::net::SocketAddr;
use std::path::PathBuf;

use rascene_proto::error::check_range;
use rascene_proto::ConfigError;
use serde::{Deserialize, Serialize};

pub use counters::{IngestCounters, IngestSnapshot};
pub use ingest::{Ingest, IngestError};
pub use queue::{AcceptedPacket, PayloadReceiver};
pub use tx::{TxCounters, TxScheduler, TxSnapshot};

/// The source id of packets that came in over UDP.
pub const SOURCE_UDP: u64 = 0;

/// A stream frame longer than this is taken as lost framing, not skipped (code 3).
pub const MAX_SKIP_BYTES: u32 = 16 << 20;

/// The largest UDP payload over IPv4 (65535 - 20 - 8).
pub const UDP_MAX_PAYLOAD: usize = 65_507;

/// `sun_path` holds 108 bytes including the terminating NUL.
const UNIX_PATH_MAX: usize = 107;

/// `[payload]`: the payload ingest sockets and queue.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PayloadConfig {
    /// Open the ingest sockets (once the daemon runs the payload stream).
    pub enabled: bool,
    /// Unix stream socket of length-prefixed packets; its directory is created when missing.
    pub unix_socket_path: PathBuf,
    /// Permission bits of the socket file (connecting needs write permission), 0 to 0o777.
    pub unix_socket_mode: u32,
    /// Open the UDP socket too (module documentation: who can reach it).
    pub udp_enabled: bool,
    /// UDP address to bind, loopback only (127.0.0.0/8 or ::1); port 0 picks a free port.
    pub udp_bind: String,
    /// SO_RCVBUF of the UDP socket, bytes; 0 keeps the system default (net.core.rmem_default).
    /// The kernel doubles it and caps it at net.core.rmem_max.
    pub udp_receive_buffer_bytes: u32,
    /// Largest packet accepted, bytes; 1 to 9000 (one PHY packet, `rascene_proto::payload`).
    pub max_packet_bytes: usize,
    /// Accepted packets the queue to the Tx thread holds before ingest stops reading.
    pub queue_packets: usize,
    /// Unix connections open at once; one more is refused (code 4) and closed.
    pub max_connections: usize,
    /// A Unix connection that sends nothing for this long while the daemon waits for its bytes
    /// is closed (not while backpressure holds it): idle clients cannot hold every connection
    /// slot, s; 0.1 to 3600.
    pub idle_timeout_s: f64,
    /// Subcarrier modulation of the payload symbols: "qpsk" or "qam16" (proto/PAYLOAD.md).
    pub modulation: rascene_proto::payload::Modulation,
    /// The stream id every packet carries (its header's `stream_id`).
    pub stream_id: u16,
    /// Direction of the communication beam toward the peer, degrees (sensor frame: azimuth
    /// toward +x, elevation toward +z), each -60 to 60.
    pub beam_azimuth_deg: f64,
    pub beam_elevation_deg: f64,
    /// Symbols per communication DMA transfer; one is modulated while the other is on air.
    /// 43 to 4096, and at most what a communication buffer holds.
    pub symbols_per_transfer: usize,
    /// Payload rides the sensing symbols too (one-hot schedule only). Each one-hot symbol is
    /// radiated by one element at 1/16 of the power: 24 dB below the steered communication beam
    /// at the peer (12 dB of array gain, 12 of power), so only a peer within reach of a single
    /// element (about 20 dB per subcarrier for QPSK) decodes them; the daemon cannot know, and a
    /// packet the peer cannot decode is lost. Off by default. A coded schedule's beams cancel
    /// toward a peer, so it always keeps the fill pattern.
    pub sensing_symbols: bool,
}

impl Default for PayloadConfig {
    fn default() -> Self {
        PayloadConfig {
            enabled: true,
            unix_socket_path: PathBuf::from("/run/rascene/payload.sock"),
            unix_socket_mode: 0o660,
            udp_enabled: false,
            udp_bind: "127.0.0.1:47800".to_string(),
            udp_receive_buffer_bytes: 0,
            max_packet_bytes: 8192,
            queue_packets: 256,
            max_connections: 16,
            idle_timeout_s: 30.0,
            modulation: rascene_proto::payload::Modulation::Qpsk,
            stream_id: 1,
            beam_azimuth_deg: 0.0,
            beam_elevation_deg: 0.0,
            symbols_per_transfer: 256,
            sensing_symbols: false,
        }
    }
}

impl PayloadConfig {
    /// The UDP address, checked to be loopback.
    pub fn udp_addr(&self) -> Result<SocketAddr, ConfigError> {
        let accepted =
            "a loopback address and port, e.g. \"127.0.0.1:47800\" or \"[::1]:47800\" (port 0: any free port)";
        let addr: SocketAddr = self
            .udp_bind
            .parse()
            .map_err(|_| ConfigError::out_of_range("payload.udp_bind", format!("{:?}", self.udp_bind), accepted))?;
        if !addr.ip().is_loopback() {
            return Err(ConfigError::out_of_range(
                "payload.udp_bind",
                format!("{:?}", self.udp_bind),
                format!("{accepted}; the payload ingest is for local senders only"),
            ));
        }
        Ok(addr)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let path_len = self.unix_socket_path.as_os_str().len();
        if path_len == 0 || path_len > UNIX_PATH_MAX || self.unix_socket_path.file_name().is_none() {
            return Err(ConfigError::out_of_range(
                "payload.unix_socket_path",
                format!("{:?} ({path_len} bytes)", self.unix_socket_path),
                format!("a file path of 1 to {UNIX_PATH_MAX} bytes (the Unix socket address limit)"),
            ));
        }
        if self.unix_socket_mode > 0o777 {
            return Err(ConfigError::out_of_range(
                "payload.unix_socket_mode",
                format!("{:#o}", self.unix_socket_mode),
                "permission bits 0o000 to 0o777",
            ));
        }
        self.udp_addr()?;
        if self.udp_receive_buffer_bytes != 0 {
            check_range(
                "payload.udp_receive_buffer_bytes",
                self.udp_receive_buffer_bytes,
                1024,
                64 << 20,
                "bytes (or 0)",
            )?;
        }
        // One ingest packet is one PHY packet on the air (proto/PAYLOAD.md).
        check_range("payload.max_packet_bytes", self.max_packet_bytes, 1, MAX_PAYLOAD_BYTES, "bytes")?;
        check_range("payload.queue_packets", self.queue_packets, 1, 65_536, "packets")?;
        check_range("payload.max_connections", self.max_connections, 1, 1024, "")?;
        check_range("payload.idle_timeout_s", self.idle_timeout_s, 0.1, 3600.0, "s")?;
        check_range("payload.beam_azimuth_deg", self.beam_azimuth_deg, -60.0, 60.0, "degrees")?;
        check_range("payload.beam_elevation_deg", self.beam_elevation_deg, -60.0, 60.0, "degrees")?;
        // 43 symbols hold the largest packet at QPSK (9028 bytes at 211 bytes per symbol).
        check_range("payload.symbols_per_transfer", self.symbols_per_transfer, 43, 4096, "symbols")?;
        Ok(())
    }

    /// The Tx weights of the communication beam: unit-magnitude phases that add the elements'
    /// far fields in phase toward the beam direction, w_e = exp(-j 2 pi p_e . u / lambda)
    /// (a path shorter by p_e . u arrives advanced by that phase).
    pub fn beam_weights(
        &self,
        geometry: &rascene_proto::geometry::ArrayGeometry,
        wavelength_m: f64,
    ) -> rascene_proto::schedule::BeamWeights {
        let u = rascene_proto::geometry::direction(
            self.beam_azimuth_deg.to_radians(),
            self.beam_elevation_deg.to_radians(),
        );
        let mut weights = [rascene_proto::Complex32::new(0.0, 0.0); rascene_proto::geometry::ELEMENTS_PER_ARRAY];
        for (w, p) in weights.iter_mut().zip(&geometry.tx_elements_m) {
            let phase = -2.0 * std::f64::consts::PI * (p[0] * u[0] + p[1] * u[1] + p[2] * u[2]) / wavelength_m;
            *w = rascene_proto::Complex32::new(phase.cos() as f32, phase.sin() as f32);
        }
        weights
    }
}

/// Why a packet was refused; the code byte of the refusal replies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum RefusalCode {
    Oversized = 1,
    Empty = 2,
    FramingLost = 3,
    TooManyConnections = 4,
}

impl RefusalCode {
    pub fn from_u8(code: u8) -> Option<RefusalCode> {
        Some(match code {
            1 => RefusalCode::Oversized,
            2 => RefusalCode::Empty,
            3 => RefusalCode::FramingLost,
            4 => RefusalCode::TooManyConnections,
            _ => return None,
        })
    }
}

/// The 4-byte header of a stream frame carrying `payload_len` bytes.
pub fn frame_header(payload_len: u32) -> [u8; 4] {
    payload_len.to_le_bytes()
}

/// A refusal reply read from the Unix stream socket.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StreamRefusal {
    pub code: RefusalCode,
    /// Which frame of the connection, from 0, refused ones included.
    pub frame_index: u64,
    pub reason: String,
}

/// Bytes of a stream refusal after its length prefix, before the reason.
const STREAM_REPLY_FIXED: usize = 1 + 8;

impl StreamRefusal {
    /// Appends the reply's wire form to `out` (no allocation when `out` has room).
    pub fn encode_into(code: RefusalCode, frame_index: u64, reason: &str, out: &mut Vec<u8>) {
        out.extend_from_slice(&((STREAM_REPLY_FIXED + reason.len()) as u32).to_le_bytes());
        out.push(code as u8);
        out.extend_from_slice(&frame_index.to_le_bytes());
        out.extend_from_slice(reason.as_bytes());
    }

    /// Decodes one reply from the front of `bytes`: the reply and the bytes it used, or `None`
    /// when `bytes` does not hold a whole reply yet. A malformed reply is an error.
    pub fn decode(bytes: &[u8]) -> Result<Option<(StreamRefusal, usize)>, String> {
        let Some(len) = bytes.get(..4) else { return Ok(None) };
        let len = u32::from_le_bytes(len.try_into().expect("4 bytes")) as usize;
        if len < STREAM_REPLY_FIXED {
            return Err(format!("reply of {len} bytes; at least {STREAM_REPLY_FIXED}"));
        }
        let Some(body) = bytes.get(4..4 + len) else { return Ok(None) };
        let code = RefusalCode::from_u8(body[0]).ok_or_else(|| format!("unknown refusal code {}", body[0]))?;
        let frame_index = u64::from_le_bytes(body[1..9].try_into().expect("8 bytes"));
        let reason = String::from_utf8_lossy(&body[9..]).into_owned();
        Ok(Some((StreamRefusal { code, frame_index, reason }, 4 + len)))
    }
}

/// A refusal reply datagram of the UDP socket.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UdpRefusal {
    pub code: RefusalCode,
    pub reason: String,
}

impl UdpRefusal {
    pub fn encode_into(code: RefusalCode, reason: &str, out: &mut Vec<u8>) {
        out.push(code as u8);
        out.extend_from_slice(reason.as_bytes());
    }

    pub fn decode(datagram: &[u8]) -> Result<UdpRefusal, String> {
        let (&code, reason) = datagram.split_first().ok_or("empty reply datagram")?;
        let code = RefusalCode::from_u8(code).ok_or_else(|| format!("unknown refusal code {code}"))?;
        Ok(UdpRefusal { code, reason: String::from_utf8_lossy(reason).into_owned() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config_error(toml_text: &str) -> String {
        let c: PayloadConfig = toml::from_str(toml_text).unwrap();
        c.validate().unwrap_err().to_string()
    }

    #[test]
    fn defaults_are_valid() {
        PayloadConfig::default().validate().unwrap();
        assert_eq!(PayloadConfig::default().udp_addr().unwrap(), "127.0.0.1:47800".parse().unwrap());
    }

    #[test]
    fn errors_name_the_key_and_the_range() {
        let e = config_error("udp_bind = \"0.0.0.0:47800\"");
        assert!(e.contains("payload.udp_bind") && e.contains("loopback"), "{e}");
        let e = config_error("udp_bind = \"localhost\"");
        assert!(e.contains("payload.udp_bind") && e.contains("127.0.0.1:47800"), "{e}");
        let e = config_error("unix_socket_mode = 0o1777");
        assert!(e.contains("payload.unix_socket_mode") && e.contains("0o1777") && e.contains("0o000 to 0o777"), "{e}");
        let e = config_error("max_packet_bytes = 0");
        assert!(e.contains("payload.max_packet_bytes") && e.contains("1 to 9000 bytes"), "{e}");
        let e = config_error("max_packet_bytes = 9001");
        assert!(e.contains("payload.max_packet_bytes"), "{e}");
        let e = config_error("queue_packets = 0");
        assert!(e.contains("payload.queue_packets") && e.contains("1 to 65536"), "{e}");
        let e = config_error("max_connections = 2000");
        assert!(e.contains("payload.max_connections") && e.contains("1 to 1024"), "{e}");
        let e = config_error("udp_receive_buffer_bytes = 10");
        assert!(e.contains("payload.udp_receive_buffer_bytes") && e.contains("1024 to"), "{e}");
        let e = config_error(&format!("unix_socket_path = \"/tmp/{}\"", "x".repeat(120)));
        assert!(e.contains("payload.unix_socket_path") && e.contains("1 to 107 bytes"), "{e}");
        let e = config_error("unix_socket_path = \"\"");
        assert!(e.contains("payload.unix_socket_path"), "{e}");
        let c: PayloadConfig = toml::from_str("udp_bind = \"[::1]:0\"\nunix_socket_mode = 0o600").unwrap();
        c.validate().unwrap();
    }

    #[test]
    fn stream_refusal_round_trip() {
        let mut wire = Vec::new();
        StreamRefusal::encode_into(RefusalCode::Oversized, 7, "too big", &mut wire);
        StreamRefusal::encode_into(RefusalCode::Empty, 8, "", &mut wire);
        let (first, used) = StreamRefusal::decode(&wire).unwrap().unwrap();
        assert_eq!(first, StreamRefusal { code: RefusalCode::Oversized, frame_index: 7, reason: "too big".into() });
        let (second, used2) = StreamRefusal::decode(&wire[used..]).unwrap().unwrap();
        assert_eq!((second.code, second.frame_index, used + used2), (RefusalCode::Empty, 8, wire.len()));
        assert_eq!(StreamRefusal::decode(&wire[..used - 1]).unwrap(), None);
        let mut udp = Vec::new();
        UdpRefusal::encode_into(RefusalCode::Oversized, "x", &mut udp);
        assert_eq!(UdpRefusal::decode(&udp).unwrap(), UdpRefusal { code: RefusalCode::Oversized, reason: "x".into() });
    }
}
