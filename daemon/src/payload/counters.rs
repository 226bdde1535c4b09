//! Ingest counters: relaxed atomics written by the ingest tasks, read without a lock by the
//! status line.

use std::fmt;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

#[derive(Debug, Default)]
pub struct IngestCounters {
    accepted_packets: AtomicU64,
    accepted_bytes: AtomicU64,
    pub(crate) refused_oversized: AtomicU64,
    /// Empty packets, and stream frames whose length cannot be a length (framing lost).
    pub(crate) refused_malformed: AtomicU64,
    /// Datagrams the kernel dropped because the UDP receive buffer was full (SO_RXQ_OVFL).
    pub(crate) refused_rx_overflow: AtomicU64,
    /// Read errors, connections closed inside a frame, failed accepts.
    pub(crate) connection_errors: AtomicU64,
    /// Connections refused because `max_connections` were open.
    pub(crate) connections_refused: AtomicU64,
    /// Connections closed because they sent nothing for `idle_timeout_s`.
    pub(crate) connections_timed_out: AtomicU64,
    pub(crate) connections_open: AtomicU64,
    pub(crate) connections_total: AtomicU64,
    /// Refusal replies not delivered (the client did not read them, or the send failed).
    pub(crate) replies_lost: AtomicU64,
}

/// A copy of the counters (each read atomically; not one instant across all of them).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct IngestSnapshot {
    pub accepted_packets: u64,
    pub accepted_bytes: u64,
    pub refused_oversized: u64,
    pub refused_malformed: u64,
    pub refused_rx_overflow: u64,
    pub connection_errors: u64,
    pub connections_refused: u64,
    pub connections_timed_out: u64,
    pub connections_open: u64,
    pub connections_total: u64,
    pub replies_lost: u64,
}

impl IngestCounters {
    pub(crate) fn record_accepted(&self, bytes: u64) {
        self.accepted_packets.fetch_add(1, Relaxed);
        self.accepted_bytes.fetch_add(bytes, Relaxed);
    }

    pub(crate) fn add(counter: &AtomicU64, n: u64) {
        counter.fetch_add(n, Relaxed);
    }

    pub fn snapshot(&self) -> IngestSnapshot {
        IngestSnapshot {
            accepted_packets: self.accepted_packets.load(Relaxed),
            accepted_bytes: self.accepted_bytes.load(Relaxed),
            refused_oversized: self.refused_oversized.load(Relaxed),
            refused_malformed: self.refused_malformed.load(Relaxed),
            refused_rx_overflow: self.refused_rx_overflow.load(Relaxed),
            connection_errors: self.connection_errors.load(Relaxed),
            connections_refused: self.connections_refused.load(Relaxed),
            connections_timed_out: self.connections_timed_out.load(Relaxed),
            connections_open: self.connections_open.load(Relaxed),
            connections_total: self.connections_total.load(Relaxed),
            replies_lost: self.replies_lost.load(Relaxed),
        }
    }
}

impl IngestSnapshot {
    /// Packets refused, every reason (connection errors and refused connections are not
    /// packets and are reported apart).
    pub fn refused_packets(&self) -> u64 {
        self.refused_oversized + self.refused_malformed + self.refused_rx_overflow
    }
}

/// The status-line fragment, e.g. `payload in 1204 (9.8 MB), refused 3`: what went wrong only
/// once it did (`rascene status` has every counter).
impl fmt::Display for IngestSnapshot {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "payload in {} ({:.1} MB)", self.accepted_packets, self.accepted_bytes as f64 / 1e6)?;
        for (what, count) in [
            ("refused", self.refused_packets()),
            ("connection errors", self.connection_errors),
            ("connections refused", self.connections_refused),
            ("connections timed out", self.connections_timed_out),
            ("replies lost", self.replies_lost),
        ] {
            if count > 0 {
                write!(f, ", {what} {count}")?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_fragment() {
        let c = IngestCounters::default();
        c.record_accepted(9_800_000);
        IngestCounters::add(&c.refused_oversized, 1);
        IngestCounters::add(&c.refused_rx_overflow, 2);
        let text = c.snapshot().to_string();
        assert_eq!(text, "payload in 1 (9.8 MB), refused 3");
        assert_eq!(IngestCounters::default().snapshot().to_string(), "payload in 0 (0.0 MB)");
    }
}
