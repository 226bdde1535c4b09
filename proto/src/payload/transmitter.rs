//! The transmitter: packets into the symbols' X(k).

use super::*;

/// The transmitter's byte stream: packets in, payload symbols out. Allocation-free in steady
/// state (its buffer keeps its capacity).
#[derive(Debug, Clone)]
pub struct PacketTx {
    pub(super) layout: SymbolLayout,
    pub(super) modulation: Modulation,
    pub(super) pending: Vec<u8>,
    pub(super) read: usize,
    pub(super) symbol: Vec<u8>,
}

impl PacketTx {
    pub fn new(layout: SymbolLayout, modulation: Modulation) -> Self {
        let symbol = vec![0u8; layout.bytes_per_symbol(modulation)];
        PacketTx { layout, modulation, pending: Vec::with_capacity(2 * MAX_PACKET_BYTES), read: 0, symbol }
    }

    pub fn layout(&self) -> &SymbolLayout {
        &self.layout
    }

    pub fn modulation(&self) -> Modulation {
        self.modulation
    }

    /// Stream bytes queued and not yet mapped.
    pub fn pending_bytes(&self) -> usize {
        self.pending.len() - self.read
    }

    /// Queues one packet. Errors (queueing nothing) if the payload exceeds [`MAX_PAYLOAD_BYTES`].
    pub fn push_packet(&mut self, stream_id: u16, sequence: u64, payload: &[u8]) -> Result<(), PacketError> {
        if self.read == self.pending.len() {
            self.pending.clear();
            self.read = 0;
        } else if self.read > self.pending.len() / 2 {
            // Amortised: the bytes moved are fewer than the bytes mapped since the last move.
            self.pending.drain(..self.read);
            self.read = 0;
        }
        encode_packet(stream_id, sequence, payload, &mut self.pending)
    }

    /// Writes the next payload symbol `symbol_in_frame` of a frame into `x` (valid
    /// subcarriers): the next [`SymbolLayout::bytes_per_symbol`] stream bytes, the rest (if
    /// the queue runs dry) the fill pattern of `symbol_in_frame`. Returns the stream bytes it
    /// carries. With nothing pending the daemon may send the plain fill symbol of
    /// [`crate::modulation`] instead; for a receiver both are no packets.
    pub fn next_symbol(&mut self, symbol_in_frame: usize, x: &mut [Complex32]) -> usize {
        let per_symbol = self.symbol.len();
        let take = self.pending_bytes().min(per_symbol);
        let from = self.read;
        self.read += take;
        if take == per_symbol {
            self.layout.map_symbol(&self.pending[from..from + take], self.modulation, x);
        } else {
            self.symbol[..take].copy_from_slice(&self.pending[from..from + take]);
            fill_pattern_bytes(symbol_in_frame, &mut self.symbol[take..]);
            self.layout.map_symbol(&self.symbol, self.modulation, x);
        }
        take
    }
}
