//! Receiver: the byte stream, packets found by their sync and CRCs.

use super::*;

/// A packet that passed both CRCs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RxPacket<'a> {
    pub stream_id: u16,
    pub sequence: u64,
    pub payload: &'a [u8],
}

/// Counters of a [`PacketRx`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RxStats {
    pub packets: u64,
    pub payload_bytes: u64,
    /// Chance magics whose header failed: header CRC, version or length.
    pub header_errors: u64,
    pub payload_crc_errors: u64,
    /// Bytes passed over while hunting for a magic: fill, and what remains of broken packets.
    pub bytes_skipped: u64,
}

/// The receiver's byte-stream parser: hunts the scrambled magic, validates the header, waits
/// for the payload, checks its CRC. After any failure it hunts again from the byte after the
/// failed magic, so the next intact packet is found wherever it starts (a header with a
/// valid CRC but a lost tail makes it wait for at most [`MAX_PAYLOAD_BYTES`] more bytes).
#[derive(Debug, Clone)]
pub struct PacketRx {
    pub(super) buf: Vec<u8>,
    pub(super) start: usize,
    pub(super) stats: RxStats,
}

impl Default for PacketRx {
    fn default() -> Self {
        Self::new()
    }
}

impl PacketRx {
    pub fn new() -> Self {
        PacketRx { buf: Vec::with_capacity(2 * MAX_PACKET_BYTES + 4096), start: 0, stats: RxStats::default() }
    }

    pub fn stats(&self) -> RxStats {
        self.stats
    }

    /// Bytes held back: an incomplete packet, or up to 3 bytes that may begin a magic.
    pub fn buffered_bytes(&self) -> usize {
        self.buf.len() - self.start
    }

    /// Forgets any partial packet (e.g. when the caller knows the stream broke).
    pub fn reset(&mut self) {
        self.buf.clear();
        self.start = 0;
    }

    /// Appends stream bytes and reports every packet they complete, and every failure, to
    /// `on`, in stream order. A payload is only ever reported after both CRCs matched.
    pub fn push_bytes(&mut self, bytes: &[u8], mut on: impl FnMut(Result<RxPacket<'_>, PacketError>)) {
        if self.start == self.buf.len() {
            self.buf.clear();
            self.start = 0;
        } else if self.start > 0 && self.buf.len() + bytes.len() > self.buf.capacity() {
            self.buf.drain(..self.start);
            self.start = 0;
        }
        self.buf.extend_from_slice(bytes);
        loop {
            let rest = &self.buf[self.start..];
            match find_sync(rest) {
                Some(offset) => {
                    self.stats.bytes_skipped += offset as u64;
                    self.start += offset;
                }
                None => {
                    // Keep a tail that may be the beginning of a magic.
                    let keep = rest.len().min(SYNC.len() - 1);
                    self.stats.bytes_skipped += (rest.len() - keep) as u64;
                    self.start = self.buf.len() - keep;
                    return;
                }
            }
            let available = self.buf.len() - self.start;
            if available < HEADER_LEN {
                return;
            }
            let header = match descramble_header(&self.buf[self.start..self.start + HEADER_LEN]) {
                Ok(h) => h,
                Err(e) => {
                    self.stats.header_errors += 1;
                    self.stats.bytes_skipped += 1;
                    self.start += 1;
                    on(Err(e));
                    continue;
                }
            };
            let total = HEADER_LEN + header.payload_len as usize;
            if available < total {
                return;
            }
            let payload = &mut self.buf[self.start + HEADER_LEN..self.start + total];
            match check_payload(&header, payload) {
                Ok(()) => {
                    self.stats.packets += 1;
                    self.stats.payload_bytes += payload.len() as u64;
                    self.start += total;
                    on(Ok(RxPacket {
                        stream_id: header.stream_id,
                        sequence: header.sequence,
                        payload: &self.buf[self.start - total + HEADER_LEN..self.start],
                    }));
                }
                Err(e) => {
                    self.stats.payload_crc_errors += 1;
                    self.stats.bytes_skipped += 1;
                    self.start += 1;
                    on(Err(e));
                }
            }
        }
    }
}

/// Offset of the first [`SYNC`] in `bytes`.
pub(super) fn find_sync(bytes: &[u8]) -> Option<usize> {
    let mut from = 0;
    while from + SYNC.len() <= bytes.len() {
        let hit = bytes[from..bytes.len() - (SYNC.len() - 1)].iter().position(|&b| b == SYNC[0])?;
        let at = from + hit;
        if bytes[at..at + SYNC.len()] == SYNC {
            return Some(at);
        }
        from = at + 1;
    }
    None
}

/// The reference receiver: [`Demodulator`] then [`PacketRx`], one symbol at a time.
#[derive(Debug, Clone)]
pub struct PayloadReceiver {
    pub(super) demodulator: Demodulator,
    pub(super) modulation: Modulation,
    pub(super) bytes: Vec<u8>,
    pub(super) stream: PacketRx,
}

impl PayloadReceiver {
    pub fn new(layout: SymbolLayout, modulation: Modulation) -> Self {
        Self::with_demodulator(Demodulator::new(layout), modulation)
    }

    pub fn with_demodulator(demodulator: Demodulator, modulation: Modulation) -> Self {
        let bytes = vec![0u8; demodulator.layout().bytes_per_symbol(modulation)];
        PayloadReceiver { demodulator, modulation, bytes, stream: PacketRx::new() }
    }

    pub fn stats(&self) -> RxStats {
        self.stream.stats()
    }

    pub fn demodulator(&self) -> &Demodulator {
        &self.demodulator
    }

    pub fn stream_mut(&mut self) -> &mut PacketRx {
        &mut self.stream
    }

    /// Demodulates one received symbol (valid subcarriers, ascending frequency) and reports
    /// the packets and failures it completes to `on`.
    pub fn push_symbol(
        &mut self,
        y: &[Complex32],
        on: impl FnMut(Result<RxPacket<'_>, PacketError>),
    ) -> ChannelEstimate {
        let estimate = self.demodulator.demodulate(y, self.modulation, &mut self.bytes);
        self.stream.push_bytes(&self.bytes, on);
        estimate
    }
}
