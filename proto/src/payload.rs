//! The communication payload's PHY: packets, scrambling, pilots and mapping onto X(k), and the
//! reference receiver. `PAYLOAD.md` is the specification; this module is its implementation,
//! used by the daemon (transmitter) and hwsim's peer (receiver) alike.
//!
//! Layers, top to bottom:
//! - **Packets**: a 28-byte header (magic, version, stream id, sequence number, payload length,
//!   payload CRC-32, header CRC-32) and the payload (0 to [`MAX_PAYLOAD_BYTES`] bytes).
//! - **Scrambling**: the header is XORed with the PRBS23 sequence from [`HEADER_SEED`], the
//!   payload with the PRBS23 sequence from [`payload_seed`]`(stream_id, sequence)`. PRBS23 is
//!   the fill pattern's generator (x^23 + x^18 + 1, ITU-T O.150), so X(k) looks the same to the
//!   sensing whether it carries payload or fill.
//! - **Byte stream**: scrambled packets back to back, cut into OFDM symbols of
//!   [`SymbolLayout::bytes_per_symbol`] bytes; a packet may span symbols. When the packets run
//!   out inside a symbol, its remainder is the fill pattern ([`fill_pattern_bytes`] of the
//!   symbol's index in its frame). The receiver finds packets by their scrambled magic
//!   ([`SYNC`]) and the header CRC, so it needs no symbol index and resynchronises by itself
//!   after a lost or corrupt symbol.
//! - **Symbols**: every [`PILOT_SPACING`]th subcarrier in frequency carries a known BPSK pilot
//!   ([`SymbolLayout`]); the others carry the bytes, QPSK (the Gray mapping of [`qpsk_map`]) or
//!   Gray 16-QAM ([`qam16_map`]), most significant bits first, ascending frequency.
//! - **Receiver**: [`Demodulator`] estimates the channel per symbol from the pilots (a delay
//!   slope, then a smoothed, interpolated complex gain), equalises and hard-decides;
//!   [`PacketRx`] parses the byte stream and checks both CRCs; [`PayloadReceiver`] is the two.
//!
//! The OFDM stage (IFFT, cyclic prefix, int16) is the daemon's (`dsp/src/tx.rs`): the
//! symbols here are the X(k) of the valid subcarriers in ascending frequency, exactly what it
//! places into FFT bins [`OfdmNumerology::fft_bin`].

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::error::ConfigError;
use crate::modulation::{fill_pattern_bytes, qpsk_demap, qpsk_map};
use crate::numerology::OfdmNumerology;
use crate::Complex32;

/// The packet magic, `b"RPKT"` read as a little-endian u32.
pub const MAGIC: u32 = u32::from_le_bytes(*b"RPKT");

/// The header version this module writes and accepts.
pub const VERSION: u8 = 1;

/// Bytes of the packet header.
pub const HEADER_LEN: usize = 28;

/// Largest payload of one packet, bytes (a jumbo Ethernet frame's payload).
pub const MAX_PAYLOAD_BYTES: usize = 9000;

/// Largest packet on the stream (header + payload), bytes.
pub const MAX_PACKET_BYTES: usize = HEADER_LEN + MAX_PAYLOAD_BYTES;

/// PRBS23 start state of every header's scrambling sequence.
pub const HEADER_SEED: u32 = 0x1F_C3A5;

/// PRBS23 start state of the pilot sequence.
pub const PILOT_SEED: u32 = 0x2B_17E9;

/// Subcarrier spacing of the pilots (in subcarrier spacings of the numerology).
pub const PILOT_SPACING: usize = 16;

/// Half-width, in pilots, of the sliding straight-line fit the default [`Demodulator`] applies
/// to the pilot estimates: 17 pilots, 272 subcarriers, about 326 MHz at the default numerology.
/// The channel estimate then has 1/17 of a pilot's noise (0.25 dB equalisation loss).
pub const DEFAULT_PILOT_SMOOTHING: usize = 8;

const PRBS23_MASK: u32 = (1 << 23) - 1;

/// The 28 bytes every header is XORed with.
pub const HEADER_MASK: [u8; HEADER_LEN] = prbs23_bytes(HEADER_SEED);

/// The scrambled magic: the four bytes a receiver hunts for.
pub const SYNC: [u8; 4] = {
    let m = MAGIC.to_le_bytes();
    [m[0] ^ HEADER_MASK[0], m[1] ^ HEADER_MASK[1], m[2] ^ HEADER_MASK[2], m[3] ^ HEADER_MASK[3]]
};

const fn prbs23_bytes<const N: usize>(seed: u32) -> [u8; N] {
    let mut out = [0u8; N];
    let mut state = seed & PRBS23_MASK;
    let mut i = 0;
    while i < N {
        let b = ((state >> 15) ^ (state >> 10)) & 0xFF;
        state = ((state << 8) | b) & PRBS23_MASK;
        out[i] = b as u8;
        i += 1;
    }
    out
}

// ---------------------------------------------------------------------------------------------
// Scrambler

/// The additive PRBS23 scrambler (x^23 + x^18 + 1), eight bits per step.
///
/// Bit n of the sequence is bit (n-23) xor bit (n-18), the first 23 bits are the seed (oldest
/// first, i.e. the seed's bit 22 first), bits are taken MSB-first into bytes. This is exactly
/// the generator of [`fill_pattern_bytes`]. Because the feedback taps reach back at least 18
/// bits, the next 8 bits are all in the state already: one shift-xor per byte, no table.
/// Scrambling and descrambling are the same XOR.
#[derive(Debug, Clone, Copy)]
pub struct Prbs23 {
    state: u32,
}

impl Prbs23 {
    /// The generator at `seed` (23 bits; an all-zero state would stay zero, so 0 means 1).
    pub fn new(seed: u32) -> Self {
        let state = seed & PRBS23_MASK;
        Prbs23 { state: if state == 0 { 1 } else { state } }
    }

    /// The next 8 bits, MSB first.
    #[inline]
    pub fn next_byte(&mut self) -> u8 {
        // State bit p holds sequence bit n-1-p: taps n-23 and n-18 of the 8 new bits are bits
        // 22..15 and 17..10.
        let b = ((self.state >> 15) ^ (self.state >> 10)) & 0xFF;
        self.state = ((self.state << 8) | b) & PRBS23_MASK;
        b as u8
    }

    /// XORs `bytes` with the next `bytes.len()` bytes of the sequence.
    #[inline]
    pub fn apply(&mut self, bytes: &mut [u8]) {
        for b in bytes {
            *b ^= self.next_byte();
        }
    }
}

/// The payload scrambler's seed of packet (`stream_id`, `sequence`): the splitmix64 finaliser
/// of `sequence ^ (stream_id << 48)`, bits 63..41, 0 replaced by 1. Consecutive packets thus
/// get unrelated sequences, so no payload can stay aligned with its scrambling sequence.
pub fn payload_seed(stream_id: u16, sequence: u64) -> u32 {
    let mut z = (sequence ^ ((stream_id as u64) << 48)).wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    let seed = (z >> 41) as u32 & PRBS23_MASK;
    if seed == 0 {
        1
    } else {
        seed
    }
}

// ---------------------------------------------------------------------------------------------
// Packets

/// Why a packet was rejected. Every variant names the field that failed and what is accepted.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum PacketError {
    #[error("packet magic: found bytes {found:02x?}, accepted: the scrambled magic {SYNC:02x?} (magic {MAGIC:#010x})")]
    BadMagic { found: [u8; 4] },
    #[error("packet header CRC-32: computed {computed:#010x}, header_crc says {received:#010x}")]
    HeaderCrc { computed: u32, received: u32 },
    #[error("packet header: version = {found} is not supported; accepted: {VERSION}")]
    UnsupportedVersion { found: u8 },
    #[error(
        "packet header of stream {stream_id} sequence {sequence}: payload_len = {len} is out of range; \
         accepted: 0 to {MAX_PAYLOAD_BYTES} bytes"
    )]
    LengthOutOfRange { stream_id: u16, sequence: u64, len: u64 },
    #[error(
        "payload CRC-32 of stream {stream_id} sequence {sequence} ({len} bytes): computed {computed:#010x}, \
         payload_crc says {received:#010x}"
    )]
    PayloadCrc { stream_id: u16, sequence: u64, len: usize, computed: u32, received: u32 },
    #[error("packet truncated: {needed} bytes needed (header + payload_len), {available} available")]
    Truncated { needed: usize, available: usize },
}

/// The fields of a packet header (magic, version and header CRC are implied).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PacketHeader {
    pub stream_id: u16,
    pub sequence: u64,
    pub payload_len: u32,
    /// CRC-32 of the unscrambled payload.
    pub payload_crc: u32,
}

impl PacketHeader {
    /// The header of `payload`; errors if the payload is longer than [`MAX_PAYLOAD_BYTES`].
    pub fn for_payload(stream_id: u16, sequence: u64, payload: &[u8]) -> Result<Self, PacketError> {
        if payload.len() > MAX_PAYLOAD_BYTES {
            return Err(PacketError::LengthOutOfRange { stream_id, sequence, len: payload.len() as u64 });
        }
        Ok(PacketHeader { stream_id, sequence, payload_len: payload.len() as u32, payload_crc: crc32(payload) })
    }

    /// The unscrambled header bytes (little-endian fields, `PAYLOAD.md`).
    pub fn encode(&self) -> [u8; HEADER_LEN] {
        let mut h = [0u8; HEADER_LEN];
        h[0..4].copy_from_slice(&MAGIC.to_le_bytes());
        h[4] = VERSION;
        h[5] = 0; // reserved
        h[6..8].copy_from_slice(&self.stream_id.to_le_bytes());
        h[8..16].copy_from_slice(&self.sequence.to_le_bytes());
        h[16..20].copy_from_slice(&self.payload_len.to_le_bytes());
        h[20..24].copy_from_slice(&self.payload_crc.to_le_bytes());
        let crc = crc32(&h[..24]);
        h[24..28].copy_from_slice(&crc.to_le_bytes());
        h
    }

    /// Parses unscrambled header bytes. Checks, in this order: magic, header CRC (so that
    /// garbage after a chance magic is reported as a CRC error, not as a strange field),
    /// version, payload length.
    pub fn decode(h: &[u8; HEADER_LEN]) -> Result<Self, PacketError> {
        let le32 = |o: usize| u32::from_le_bytes([h[o], h[o + 1], h[o + 2], h[o + 3]]);
        if le32(0) != MAGIC {
            return Err(PacketError::BadMagic { found: [h[0], h[1], h[2], h[3]] });
        }
        let (computed, received) = (crc32(&h[..24]), le32(24));
        if computed != received {
            return Err(PacketError::HeaderCrc { computed, received });
        }
        if h[4] != VERSION {
            return Err(PacketError::UnsupportedVersion { found: h[4] });
        }
        let stream_id = u16::from_le_bytes([h[6], h[7]]);
        let mut seq = [0u8; 8];
        seq.copy_from_slice(&h[8..16]);
        let sequence = u64::from_le_bytes(seq);
        let payload_len = le32(16);
        if payload_len as usize > MAX_PAYLOAD_BYTES {
            return Err(PacketError::LengthOutOfRange { stream_id, sequence, len: payload_len as u64 });
        }
        Ok(PacketHeader { stream_id, sequence, payload_len, payload_crc: le32(20) })
    }
}

/// CRC-32 as in IEEE 802.3 / zlib (reflected polynomial 0x04C11DB7, init and final XOR
/// 0xFFFFFFFF; `crc32fast`).
pub fn crc32(bytes: &[u8]) -> u32 {
    crc32fast::hash(bytes)
}

/// Appends the scrambled packet of `payload` to `out`: what goes onto the byte stream.
pub fn encode_packet(stream_id: u16, sequence: u64, payload: &[u8], out: &mut Vec<u8>) -> Result<(), PacketError> {
    let header = PacketHeader::for_payload(stream_id, sequence, payload)?;
    let mut h = header.encode();
    for (b, m) in h.iter_mut().zip(HEADER_MASK) {
        *b ^= m;
    }
    let start = out.len();
    out.extend_from_slice(&h);
    out.extend_from_slice(payload);
    Prbs23::new(payload_seed(stream_id, sequence)).apply(&mut out[start + HEADER_LEN..]);
    Ok(())
}

/// Decodes the scrambled packet at the start of `bytes`, descrambling its payload in place.
/// Returns the header and the payload; the packet occupies `HEADER_LEN + payload.len()` bytes.
pub fn decode_packet(bytes: &mut [u8]) -> Result<(PacketHeader, &[u8]), PacketError> {
    if bytes.len() < HEADER_LEN {
        return Err(PacketError::Truncated { needed: HEADER_LEN, available: bytes.len() });
    }
    let header = descramble_header(&bytes[..HEADER_LEN])?;
    let needed = HEADER_LEN + header.payload_len as usize;
    if bytes.len() < needed {
        return Err(PacketError::Truncated { needed, available: bytes.len() });
    }
    let payload = &mut bytes[HEADER_LEN..needed];
    check_payload(&header, payload)?;
    Ok((header, &bytes[HEADER_LEN..needed]))
}

fn descramble_header(scrambled: &[u8]) -> Result<PacketHeader, PacketError> {
    let mut h = [0u8; HEADER_LEN];
    for ((d, s), m) in h.iter_mut().zip(scrambled).zip(HEADER_MASK) {
        *d = s ^ m;
    }
    PacketHeader::decode(&h)
}

/// Descrambles `payload` in place and checks its CRC; on a mismatch scrambles it back (so that
/// a receiver hunting for the next packet sees the bytes as sent) and names the packet.
fn check_payload(header: &PacketHeader, payload: &mut [u8]) -> Result<(), PacketError> {
    let seed = payload_seed(header.stream_id, header.sequence);
    Prbs23::new(seed).apply(payload);
    let computed = crc32(payload);
    if computed != header.payload_crc {
        Prbs23::new(seed).apply(payload);
        return Err(PacketError::PayloadCrc {
            stream_id: header.stream_id,
            sequence: header.sequence,
            len: payload.len(),
            computed,
            received: header.payload_crc,
        });
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Constellations

/// The subcarrier modulation of the payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Modulation {
    /// Gray QPSK of [`qpsk_map`], 2 bits per subcarrier.
    Qpsk,
    /// Gray 16-QAM of [`qam16_map`], 4 bits per subcarrier.
    Qam16,
}

impl Modulation {
    pub fn bits_per_subcarrier(self) -> usize {
        match self {
            Modulation::Qpsk => 2,
            Modulation::Qam16 => 4,
        }
    }
}

/// 1/sqrt(10): the 16-QAM inner level at unit average power ((1 + 9) / 10 = 1 per dimension pair).
const QAM16_A: f32 = 0.316_227_77;

/// The 16-QAM decision threshold between the inner and outer levels, 2/sqrt(10).
const QAM16_THRESHOLD: f32 = 2.0 * QAM16_A;

/// The 16-QAM level of a (sign, magnitude) bit pair: sign 0 -> +, 1 -> -; magnitude 0 -> 1,
/// 1 -> 3 (times 1/sqrt(10)). Gray along the axis: -3 -1 +1 +3 = 11 10 00 01.
const fn qam16_level(sign: u8, magnitude: u8) -> f32 {
    let m = if magnitude == 0 { QAM16_A } else { 3.0 * QAM16_A };
    if sign == 0 {
        m
    } else {
        -m
    }
}

/// The 16-QAM point of a nibble b3 b2 b1 b0: (b3, b2) -> I, (b1, b0) -> Q.
pub const fn qam16_point(nibble: u8) -> Complex32 {
    Complex32::new(qam16_level((nibble >> 3) & 1, (nibble >> 2) & 1), qam16_level((nibble >> 1) & 1, nibble & 1))
}

/// Byte -> its two 16-QAM points (high nibble first), built at compile time.
const QAM16_TABLE: [[Complex32; 2]; 256] = {
    let mut t = [[Complex32::new(0.0, 0.0); 2]; 256];
    let mut b = 0;
    while b < 256 {
        t[b] = [qam16_point((b >> 4) as u8), qam16_point((b & 0xF) as u8)];
        b += 1;
    }
    t
};

/// Maps `bytes` to Gray 16-QAM: `out.len()` must be `2 * bytes.len()`; the high nibble of
/// each byte goes to the lower subcarrier. Unit average power over the 16 points.
pub fn qam16_map(bytes: &[u8], out: &mut [Complex32]) {
    assert_eq!(out.len(), bytes.len() * 2, "16-QAM gives 2 subcarriers per byte");
    for (byte, pair) in bytes.iter().zip(out.chunks_exact_mut(2)) {
        pair.copy_from_slice(&QAM16_TABLE[*byte as usize]);
    }
}

/// Inverse of [`qam16_map`] by hard decision (nearest point: sign, and |.| against 2/sqrt(10)).
pub fn qam16_demap(symbols: &[Complex32], out: &mut [u8]) {
    assert_eq!(symbols.len(), out.len() * 2, "16-QAM gives 2 subcarriers per byte");
    let nibble = |x: &Complex32| {
        ((x.re < 0.0) as u8) << 3
            | ((x.re.abs() > QAM16_THRESHOLD) as u8) << 2
            | ((x.im < 0.0) as u8) << 1
            | (x.im.abs() > QAM16_THRESHOLD) as u8
    };
    for (pair, byte) in symbols.chunks_exact(2).zip(out.iter_mut()) {
        *byte = nibble(&pair[0]) << 4 | nibble(&pair[1]);
    }
}

/// [`qam16_demap`] of `symbols[i] / scale[i]`, without dividing (scale > 0).
fn qam16_demap_scaled(symbols: &[Complex32], scale: &[f32], out: &mut [u8]) {
    let nibble = |x: &Complex32, s: f32| {
        let t = QAM16_THRESHOLD * s;
        ((x.re < 0.0) as u8) << 3 | ((x.re.abs() > t) as u8) << 2 | ((x.im < 0.0) as u8) << 1 | (x.im.abs() > t) as u8
    };
    for ((pair, s), byte) in symbols.chunks_exact(2).zip(scale.chunks_exact(2)).zip(out.iter_mut()) {
        *byte = nibble(&pair[0], s[0]) << 4 | nibble(&pair[1], s[1]);
    }
}

// ---------------------------------------------------------------------------------------------
// Symbol layout: pilots and data subcarriers

/// Where the pilots and data sit on the valid subcarriers of a numerology.
///
/// Pilots are the subcarriers at offsets k with |k| = 8, 24, 40, ... (PILOT_SPACING / 2 +
/// PILOT_SPACING m) up to V/2: symmetric about DC and exactly PILOT_SPACING apart in
/// frequency everywhere, across DC too (the delay slope estimate relies on it). Pilot j
/// (ascending frequency) is +1 if bit j of the PRBS23 sequence from [`PILOT_SEED`] is 0, else
/// -1; the pilots are the same in every symbol. The data subcarriers are the other valid
/// subcarriers, ascending frequency.
#[derive(Debug, Clone)]
pub struct SymbolLayout {
    valid: usize,
    fft_size: usize,
    pilot_index: Vec<usize>,
    pilot_offset: Vec<i32>,
    pilot_value: Vec<f32>,
    /// Valid-subcarrier index of each data subcarrier.
    data_index: Vec<usize>,
    /// The pilot at or below each data subcarrier (clamped to 0..pilots-2) and its linear
    /// interpolation weight towards the next pilot (clamped to 0..1: constant outside).
    data_left_pilot: Vec<usize>,
    data_weight: Vec<f32>,
    /// k minus the offset of that pilot, and its range over the data subcarriers.
    data_rel: Vec<i32>,
    rel_min: i32,
    rel_max: i32,
}

impl SymbolLayout {
    /// The layout of `numerology` (only its `valid_subcarriers` and `fft_size` matter).
    pub fn new(numerology: &OfdmNumerology) -> Result<Self, ConfigError> {
        let valid = numerology.valid_subcarriers;
        if !valid.is_multiple_of(4) || valid < 2 * PILOT_SPACING || valid > numerology.fft_size.saturating_sub(2) {
            return Err(ConfigError::out_of_range(
                "numerology.valid_subcarriers",
                valid,
                format!(
                    "a multiple of 4 from {} (two pilots) to {} (fft_size - 2) for the payload",
                    2 * PILOT_SPACING,
                    numerology.fft_size.saturating_sub(2)
                ),
            ));
        }
        let mut pilot_index = Vec::new();
        let mut pilot_offset = Vec::new();
        let mut data_index = Vec::new();
        let mut data_offset = Vec::new();
        for i in 0..valid {
            let k = numerology.subcarrier_offset(i) as i32;
            if k.unsigned_abs() as usize % PILOT_SPACING == PILOT_SPACING / 2 {
                pilot_index.push(i);
                pilot_offset.push(k);
            } else {
                data_index.push(i);
                data_offset.push(k);
            }
        }
        let mut prbs = Prbs23::new(PILOT_SEED);
        let mut byte = 0u8;
        let pilot_value = (0..pilot_index.len())
            .map(|j| {
                if j % 8 == 0 {
                    byte = prbs.next_byte();
                }
                if (byte >> (7 - j % 8)) & 1 == 0 {
                    1.0
                } else {
                    -1.0
                }
            })
            .collect();
        let pilots = pilot_offset.len();
        let (mut data_left_pilot, mut data_weight, mut data_rel) = (Vec::new(), Vec::new(), Vec::new());
        for &k in &data_offset {
            let left = pilot_offset.iter().rposition(|&p| p <= k).unwrap_or(0).min(pilots - 2);
            let rel = k - pilot_offset[left];
            data_left_pilot.push(left);
            data_weight.push((rel as f32 / PILOT_SPACING as f32).clamp(0.0, 1.0));
            data_rel.push(rel);
        }
        let rel_min = data_rel.iter().copied().min().unwrap_or(0);
        let rel_max = data_rel.iter().copied().max().unwrap_or(0);
        Ok(SymbolLayout {
            valid,
            fft_size: numerology.fft_size,
            pilot_index,
            pilot_offset,
            pilot_value,
            data_index,
            data_left_pilot,
            data_weight,
            data_rel,
            rel_min,
            rel_max,
        })
    }

    /// Valid subcarriers per symbol (pilots + data).
    pub fn valid_subcarriers(&self) -> usize {
        self.valid
    }

    /// Valid-subcarrier indices of the pilots, ascending.
    pub fn pilot_indices(&self) -> &[usize] {
        &self.pilot_index
    }

    /// The pilot values (+1 or -1), in the order of [`Self::pilot_indices`].
    pub fn pilot_values(&self) -> &[f32] {
        &self.pilot_value
    }

    /// Valid-subcarrier indices of the data subcarriers, ascending.
    pub fn data_indices(&self) -> &[usize] {
        &self.data_index
    }

    pub fn data_subcarriers(&self) -> usize {
        self.data_index.len()
    }

    /// Stream bytes one symbol carries: whole bytes of the data subcarriers' bits. Data
    /// subcarriers left over (only when QPSK's data count is not a multiple of 4) carry the
    /// point of bits 00, (1 + j)/sqrt(2).
    pub fn bytes_per_symbol(&self, modulation: Modulation) -> usize {
        self.data_subcarriers() * modulation.bits_per_subcarrier() / 8
    }

    /// Writes the X(k) of one symbol carrying `bytes` (exactly [`Self::bytes_per_symbol`] of
    /// them) into `out` (the valid subcarriers, ascending frequency). No allocation.
    pub fn map_symbol(&self, bytes: &[u8], modulation: Modulation, out: &mut [Complex32]) {
        assert_eq!(bytes.len(), self.bytes_per_symbol(modulation), "bytes of one payload symbol");
        assert_eq!(out.len(), self.valid, "valid subcarriers");
        let data = self.data_subcarriers();
        // Map contiguously into the front, then spread in place to the data positions from
        // the top down: data subcarrier d goes to index >= d, so nothing unread is overwritten.
        match modulation {
            Modulation::Qpsk => {
                let n = bytes.len() * 4;
                qpsk_map(bytes, &mut out[..n]);
                let a = std::f32::consts::FRAC_1_SQRT_2;
                out[n..data].fill(Complex32::new(a, a));
            }
            Modulation::Qam16 => {
                let n = bytes.len() * 2;
                qam16_map(bytes, &mut out[..n]);
                out[n..data].fill(qam16_point(0));
            }
        }
        for d in (0..data).rev() {
            out[self.data_index[d]] = out[d];
        }
        for (&i, &p) in self.pilot_index.iter().zip(&self.pilot_value) {
            out[i] = Complex32::new(p, 0.0);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Transmitter

/// The transmitter's byte stream: packets in, payload symbols out. Allocation-free in steady
/// state (its buffer keeps its capacity).
#[derive(Debug, Clone)]
pub struct PacketTx {
    layout: SymbolLayout,
    modulation: Modulation,
    pending: Vec<u8>,
    read: usize,
    symbol: Vec<u8>,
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

// ---------------------------------------------------------------------------------------------
// Receiver: channel estimation and demapping

/// What the demodulator learnt of the channel in one symbol.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChannelEstimate {
    /// Residual delay of the FFT window, samples (positive: the symbol arrived late), from the
    /// pilots' phase slope; unambiguous within +-fft_size / (2 PILOT_SPACING) (+-32 at N = 1024).
    pub delay_samples: f32,
    /// The complex gain at DC (mean of the pilots after removing the delay slope).
    pub gain: Complex32,
    /// SNR per subcarrier estimated from the pilots' scatter about the smoothed channel, dB.
    /// Optimistic on a frequency-selective channel whose variation the smoothing follows.
    pub snr_db: f32,
    /// |sum h(m+1) h(m)*| / sum |h(m+1)| |h(m)| over adjacent pilots: near 1 for a payload
    /// symbol at a usable SNR, about 1/sqrt(pilots) for a symbol without pilots (plain fill).
    pub pilot_coherence: f32,
}

/// Per-symbol pilot-aided equaliser and hard-decision demapper (the reference receiver).
///
/// Channel estimate of one symbol, on the frequency offsets k of the subcarriers:
/// 1. least squares at the pilots, h(m) = Y(k_m) / P(m);
/// 2. the delay slope theta = arg(sum h(m+1) conj h(m)) / PILOT_SPACING (a delay of d samples
///    is exp(-j 2 pi k d / N)), removed from the pilots;
/// 3. per pilot, a least-squares straight line (complex gain and tilt) through the 2 W + 1
///    pilots centred on it (W = `smoothing`; near the edges the window is shifted inwards, not
///    shortened), evaluated at that pilot: a gain that follows a slowly varying channel, and
///    any residual slope, without bias, at about 1/(2W+1) of a pilot's noise;
/// 4. linear interpolation between the smoothed pilots (constant beyond the outer ones), times
///    the slope exp(j theta k) again.
///
/// Then Y/H and hard decisions. No allocation per symbol.
#[derive(Debug, Clone)]
pub struct Demodulator {
    layout: SymbolLayout,
    smoothing: usize,
    pilots: Vec<Complex32>,
    smoothed: Vec<Complex32>,
    /// Prefix sums of the derotated pilots h(j) and of j h(j), for the sliding line fits.
    prefix: Vec<num_complex::Complex<f64>>,
    prefix_j: Vec<num_complex::Complex<f64>>,
    /// exp(j theta k) at each pilot; per pilot segment l the channel H = (a_l + b_l w) r(rel)
    /// with r(rel) = exp(j theta rel) tabulated: independent per subcarrier, no serial
    /// phasor recurrence over the symbol.
    pilot_rot: Vec<Complex32>,
    segments: Vec<(Complex32, Complex32)>,
    rel_rot: Vec<Complex32>,
    /// Per pilot j: the window start and the weights of the line fit's value at j,
    /// a = alpha sum h(i) + beta sum i h(i) over the window (they depend on geometry only).
    fit: Vec<(usize, f64, f64)>,
    fit_len: usize,
    /// Y conj(H) and |H|^2 of the data subcarriers: Y/H without a division, as the decisions
    /// only compare against thresholds scaled by |H|^2.
    matched: Vec<Complex32>,
    channel_power: Vec<f32>,
}

impl Demodulator {
    /// The demodulator with the default smoothing [`DEFAULT_PILOT_SMOOTHING`].
    pub fn new(layout: SymbolLayout) -> Self {
        Self::with_smoothing(layout, DEFAULT_PILOT_SMOOTHING)
    }

    /// `smoothing`: half-width of the pilot line fit in pilots; 0 interpolates the raw pilots,
    /// a value >= the pilot count fits one gain and tilt to the whole symbol.
    pub fn with_smoothing(layout: SymbolLayout, smoothing: usize) -> Self {
        let pilots = layout.pilot_index.len();
        let data = layout.data_subcarriers();
        let rels = (layout.rel_max - layout.rel_min + 1) as usize;
        // The sliding least-squares line through n pilots, in u = i - j, evaluated at u = 0:
        // a = (Suu Sg - Su Sug) / (n Suu - Su^2), and with Sug = Sig - j Sg,
        // a = Sg (Suu + j Su) / det - Sig Su / det.
        let n = (2 * smoothing + 1).min(pilots);
        let square_sum = |x: usize| ((x as f64 - 1.0) * x as f64 * (2.0 * x as f64 - 1.0)) / 6.0;
        let fit = (0..pilots)
            .map(|j| {
                let lo = j.saturating_sub(smoothing).min(pilots - n);
                let hi = lo + n;
                let (nf, jf) = (n as f64, j as f64);
                let sj = (lo + hi - 1) as f64 * nf / 2.0;
                let su = sj - nf * jf;
                let suu = square_sum(hi) - square_sum(lo) - 2.0 * jf * sj + nf * jf * jf;
                let det = nf * suu - su * su;
                if det > 1e-9 {
                    (lo, (suu + jf * su) / det, -su / det)
                } else {
                    (lo, 1.0 / nf, 0.0)
                }
            })
            .collect();
        let zero = Complex32::new(0.0, 0.0);
        Demodulator {
            layout,
            smoothing,
            pilots: vec![zero; pilots],
            smoothed: vec![zero; pilots],
            prefix: vec![num_complex::Complex::new(0.0, 0.0); pilots + 1],
            prefix_j: vec![num_complex::Complex::new(0.0, 0.0); pilots + 1],
            pilot_rot: vec![zero; pilots],
            segments: vec![(zero, zero); pilots - 1],
            rel_rot: vec![zero; rels],
            fit,
            fit_len: n,
            matched: vec![zero; data],
            channel_power: vec![0.0; data],
        }
    }

    pub fn layout(&self) -> &SymbolLayout {
        &self.layout
    }

    /// Half-width of the pilot line fit, in pilots.
    pub fn smoothing(&self) -> usize {
        self.smoothing
    }

    /// The equalised data subcarrier `d` (ascending frequency) of the last symbol, Y/H.
    pub fn equalised(&self, d: usize) -> Complex32 {
        let h2 = self.channel_power[d];
        if h2 > 0.0 {
            self.matched[d] / h2
        } else {
            Complex32::new(0.0, 0.0)
        }
    }

    /// Demodulates the received valid subcarriers `y` (ascending frequency) into `out`
    /// ([`SymbolLayout::bytes_per_symbol`] bytes).
    pub fn demodulate(&mut self, y: &[Complex32], modulation: Modulation, out: &mut [u8]) -> ChannelEstimate {
        let l = &self.layout;
        assert_eq!(y.len(), l.valid, "valid subcarriers");
        assert_eq!(out.len(), l.bytes_per_symbol(modulation), "bytes of one payload symbol");
        let zero = Complex32::new(0.0, 0.0);
        for ((h, &i), &p) in self.pilots.iter_mut().zip(&l.pilot_index).zip(&l.pilot_value) {
            *h = y[i] * p;
        }
        let (mut corr, mut norm) = (zero, 0.0f32);
        for w in self.pilots.windows(2) {
            corr += w[1] * w[0].conj();
            norm += w[1].norm() * w[0].norm();
        }
        let spacing = PILOT_SPACING as f32;
        let theta = corr.im.atan2(corr.re) / spacing;
        // Derotate the pilots: exp(-j theta k), stepping by exp(-j theta P) between pilots.
        let mut rot = Complex32::from_polar(1.0, -theta * l.pilot_offset[0] as f32);
        let step = Complex32::from_polar(1.0, -theta * spacing);
        for (h, r) in self.pilots.iter_mut().zip(self.pilot_rot.iter_mut()) {
            *h *= rot;
            *r = rot.conj();
            rot *= step;
        }
        let m = self.pilots.len();
        for j in 0..m {
            let h = num_complex::Complex::new(self.pilots[j].re as f64, self.pilots[j].im as f64);
            self.prefix[j + 1] = self.prefix[j] + h;
            self.prefix_j[j + 1] = self.prefix_j[j] + h * j as f64;
        }
        // Sliding least-squares line in the pilot number u = i - j over [lo, lo + n), at u = 0:
        // a = (Suu Sg - Su Sug) / (n Suu - Su^2).
        let n = self.fit_len;
        let mut scatter = 0.0f32;
        let mut power = 0.0f32;
        for j in 0..m {
            let (lo, alpha, beta) = self.fit[j];
            let hi = lo + n;
            let a = (self.prefix[hi] - self.prefix[lo]) * alpha + (self.prefix_j[hi] - self.prefix_j[lo]) * beta;
            let s = Complex32::new(a.re as f32, a.im as f32);
            self.smoothed[j] = s;
            scatter += (self.pilots[j] - s).norm_sqr();
            power += s.norm_sqr();
        }
        let total = self.prefix[m] / m as f64;
        let gain = Complex32::new(total.re as f32, total.im as f32);
        // E|h - s|^2 = sigma^2 (1 - 1/n) at the centre of a fit over n pilots (more at the
        // shifted edge windows: the estimate is approximate).
        let noise = if n > 2 { scatter / (1.0 - 1.0 / n as f32) } else { 0.0 };
        let snr_db = 10.0 * (power / noise.max(f32::MIN_POSITIVE)).log10();

        // Channel at the data subcarriers and Y/H.
        for (l, seg) in self.segments.iter_mut().enumerate() {
            let r = self.pilot_rot[l];
            *seg = (self.smoothed[l] * r, (self.smoothed[l + 1] - self.smoothed[l]) * r);
        }
        let mut r = Complex32::from_polar(1.0, theta * l.rel_min as f32);
        let step1 = Complex32::from_polar(1.0, theta);
        for v in self.rel_rot.iter_mut() {
            *v = r;
            r *= step1;
        }
        let per_carrier = l.data_index.iter().zip(&l.data_left_pilot).zip(&l.data_weight).zip(&l.data_rel);
        for ((((&i, &left), &w), &rel), (z, p)) in
            per_carrier.zip(self.matched.iter_mut().zip(self.channel_power.iter_mut()))
        {
            let (a, b) = self.segments[left];
            let h = (a + b * w) * self.rel_rot[(rel - l.rel_min) as usize];
            *z = y[i] * h.conj();
            *p = h.norm_sqr();
        }
        let bytes = out.len();
        match modulation {
            // Signs do not change with the positive scale |H|^2.
            Modulation::Qpsk => qpsk_demap(&self.matched[..bytes * 4], out),
            Modulation::Qam16 => qam16_demap_scaled(&self.matched[..bytes * 2], &self.channel_power, out),
        }
        ChannelEstimate {
            delay_samples: -theta * l.fft_size as f32 / std::f32::consts::TAU,
            gain,
            snr_db,
            pilot_coherence: if norm > 0.0 { corr.norm() / norm } else { 0.0 },
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Receiver: the byte stream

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
    buf: Vec<u8>,
    start: usize,
    stats: RxStats,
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
fn find_sync(bytes: &[u8]) -> Option<usize> {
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
    demodulator: Demodulator,
    modulation: Modulation,
    bytes: Vec<u8>,
    stream: PacketRx,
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::modulation::fill_seed;

    /// xorshift64*: deterministic test data and noise without a dependency.
    struct Rng(u64);

    impl Rng {
        fn next_u64(&mut self) -> u64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
        }
        /// Uniform in (0, 1].
        fn uniform(&mut self) -> f64 {
            ((self.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64
        }
        fn below(&mut self, n: usize) -> usize {
            (self.next_u64() % n as u64) as usize
        }
        /// Circular complex Gaussian of variance `var` (var/2 per dimension), Box-Muller.
        fn complex_gauss(&mut self, var: f64) -> Complex32 {
            let r = (-var * self.uniform().ln()).sqrt();
            let phi = std::f64::consts::TAU * self.uniform();
            Complex32::new((r * phi.cos()) as f32, (r * phi.sin()) as f32)
        }
        fn bytes(&mut self, n: usize) -> Vec<u8> {
            (0..n).map(|_| self.next_u64() as u8).collect()
        }
    }

    /// Y(k) = g exp(-j 2 pi k d / N) X(k) + n, SNR per subcarrier |g|^2 / E|n|^2 (data and
    /// pilots have unit average power).
    struct Channel {
        gain: Complex32,
        delay_samples: f64,
        snr_db: Option<f64>,
    }

    impl Channel {
        fn ideal() -> Self {
            Channel { gain: Complex32::new(1.0, 0.0), delay_samples: 0.0, snr_db: None }
        }

        fn apply(&self, num: &OfdmNumerology, x: &[Complex32], rng: &mut Rng) -> Vec<Complex32> {
            let var = self.snr_db.map(|s| self.gain.norm_sqr() as f64 / 10f64.powf(s / 10.0));
            x.iter()
                .enumerate()
                .map(|(i, &v)| {
                    let k = num.subcarrier_offset(i) as f64;
                    let phase = -std::f64::consts::TAU * k * self.delay_samples / num.fft_size as f64;
                    let y = v * self.gain * Complex32::new(phase.cos() as f32, phase.sin() as f32);
                    match var {
                        Some(var) => y + rng.complex_gauss(var),
                        None => y,
                    }
                })
                .collect()
        }
    }

    type Event = Result<(u16, u64, Vec<u8>), PacketError>;

    fn owned(e: Result<RxPacket<'_>, PacketError>) -> Event {
        e.map(|p| (p.stream_id, p.sequence, p.payload.to_vec()))
    }

    /// Queues all packets, emits symbols until the queue is empty (the last one padded).
    fn transmit(tx: &mut PacketTx, packets: &[(u16, u64, Vec<u8>)]) -> Vec<Vec<Complex32>> {
        for (stream, seq, payload) in packets {
            tx.push_packet(*stream, *seq, payload).unwrap();
        }
        let valid = tx.layout().valid_subcarriers();
        let mut symbols = Vec::new();
        while tx.pending_bytes() > 0 {
            let mut x = vec![Complex32::new(0.0, 0.0); valid];
            tx.next_symbol(symbols.len() % 256, &mut x);
            symbols.push(x);
        }
        symbols
    }

    fn receive(
        rx: &mut PayloadReceiver,
        num: &OfdmNumerology,
        symbols: &[Vec<Complex32>],
        channel: &Channel,
        rng: &mut Rng,
    ) -> Vec<Event> {
        let mut events = Vec::new();
        for x in symbols {
            let y = channel.apply(num, x, rng);
            rx.push_symbol(&y, |e| events.push(owned(e)));
        }
        events
    }

    fn random_packets(rng: &mut Rng, lengths: &[usize]) -> Vec<(u16, u64, Vec<u8>)> {
        lengths.iter().enumerate().map(|(j, &n)| (7, 1000 + j as u64, rng.bytes(n))).collect()
    }

    /// Q(x) = erfc(x / sqrt 2) / 2, erfc by Numerical Recipes' Chebyshev fit (1.2e-7 relative).
    fn q(x: f64) -> f64 {
        let z = x / std::f64::consts::SQRT_2;
        let t = 1.0 / (1.0 + 0.5 * z);
        let c = [
            -1.265_512_23,
            1.000_023_68,
            0.374_091_96,
            0.096_784_18,
            -0.186_288_06,
            0.278_868_07,
            -1.135_203_98,
            1.488_515_87,
            -0.822_152_23,
            0.170_872_77,
        ];
        let poly = c.iter().rev().fold(0.0, |acc, &ci| acc * t + ci);
        0.5 * t * (-z * z + poly).exp()
    }

    /// Bit error rate of Gray QPSK / 16-QAM at SNR `snr` (linear, Es/N0), perfect channel.
    fn ber_theory(modulation: Modulation, snr: f64) -> f64 {
        match modulation {
            Modulation::Qpsk => q(snr.sqrt()),
            Modulation::Qam16 => {
                let a = (snr / 5.0).sqrt();
                (3.0 * q(a) + 2.0 * q(3.0 * a) - q(5.0 * a)) / 4.0
            }
        }
    }

    #[test]
    fn qam16_has_unit_power_gray_labels_and_round_trips() {
        let points: Vec<Complex32> = (0..16u8).map(qam16_point).collect();
        let power: f64 = points.iter().map(|p| p.norm_sqr() as f64).sum::<f64>() / 16.0;
        assert!((power - 1.0).abs() < 1e-6, "average power {power}");
        // Gray: nearest neighbours (distance 2/sqrt 10) differ in exactly one bit.
        let dmin = 2.0 * QAM16_A;
        let mut neighbours = 0;
        for a in 0..16u8 {
            for b in 0..16u8 {
                if ((points[a as usize] - points[b as usize]).norm() - dmin).abs() < 1e-5 {
                    assert_eq!((a ^ b).count_ones(), 1, "{a:04b} vs {b:04b}");
                    neighbours += 1;
                }
            }
        }
        assert_eq!(neighbours, 2 * 24, "24 horizontal and vertical neighbour pairs");
        // The documented table.
        assert_eq!(qam16_point(0b0000), Complex32::new(QAM16_A, QAM16_A));
        assert_eq!(qam16_point(0b1111), Complex32::new(-3.0 * QAM16_A, -3.0 * QAM16_A));
        assert_eq!(qam16_point(0b0110), Complex32::new(3.0 * QAM16_A, -QAM16_A));
        let bytes: Vec<u8> = (0..=255).collect();
        let mut sym = vec![Complex32::new(0.0, 0.0); 512];
        qam16_map(&bytes, &mut sym);
        assert_eq!(sym[0..2], [qam16_point(0), qam16_point(0)]);
        assert_eq!(sym[2 * 0x4B..2 * 0x4B + 2], [qam16_point(4), qam16_point(0xB)], "high nibble first");
        let mut back = vec![0u8; 256];
        qam16_demap(&sym, &mut back);
        assert_eq!(back, bytes);
    }

    #[test]
    fn scrambler_is_the_fill_prbs23_and_self_inverse() {
        for s in [0usize, 1, 37, 255] {
            let mut fill = vec![0u8; 422];
            fill_pattern_bytes(s, &mut fill);
            let mut zeros = vec![0u8; 422];
            Prbs23::new(fill_seed(s)).apply(&mut zeros);
            assert_eq!(zeros, fill, "symbol {s}");
        }
        let mut mask = [0u8; HEADER_LEN];
        Prbs23::new(HEADER_SEED).apply(&mut mask);
        assert_eq!(mask, HEADER_MASK);
        let mut rng = Rng(3);
        let data = rng.bytes(1000);
        let mut x = data.clone();
        Prbs23::new(payload_seed(1, 2)).apply(&mut x);
        assert_ne!(x, data);
        Prbs23::new(payload_seed(1, 2)).apply(&mut x);
        assert_eq!(x, data);
        // An all-zero payload comes out balanced (white), and seeds differ per packet.
        let mut z = vec![0u8; 9000];
        Prbs23::new(payload_seed(0, 0)).apply(&mut z);
        let ones: u32 = z.iter().map(|b| b.count_ones()).sum();
        assert!((35_000..37_000).contains(&ones), "{ones} ones of 72000");
        let seeds: std::collections::HashSet<u32> = (0..1000).map(|q| payload_seed(3, q)).collect();
        assert!(seeds.len() >= 999, "{} distinct seeds of 1000", seeds.len());
        assert!((0..10_000).all(|q| payload_seed(0, q) != 0 && payload_seed(0, q) <= PRBS23_MASK));
    }

    #[test]
    fn default_layout_pilots_and_capacity() {
        let num = OfdmNumerology::default();
        let l = SymbolLayout::new(&num).unwrap();
        assert_eq!(l.pilot_indices().len(), 56);
        assert_eq!(l.data_subcarriers(), 844);
        assert_eq!(l.bytes_per_symbol(Modulation::Qpsk), 211);
        assert_eq!(l.bytes_per_symbol(Modulation::Qam16), 422);
        // Documented positions: k = +-8, +-24, ..., +-440; valid index k + 450 (k < 0), k + 449.
        let p = l.pilot_indices();
        assert_eq!((p[0], p[27], p[28], p[55]), (10, 442, 457, 889));
        for (j, &i) in p.iter().enumerate() {
            let k = num.subcarrier_offset(i);
            let expect = if j < 28 { -(440 - 16 * j as i64) } else { 8 + 16 * (j as i64 - 28) };
            assert_eq!(k, expect, "pilot {j}");
        }
        // Data = valid minus pilots.
        let mut all: Vec<usize> = p.iter().chain(l.data_indices()).copied().collect();
        all.sort_unstable();
        assert_eq!(all, (0..900).collect::<Vec<_>>());
        // The pilot values: PRBS23 bits of PILOT_SEED, 0 -> +1.
        let first = Prbs23::new(PILOT_SEED).next_byte();
        for j in 0..8 {
            assert_eq!(l.pilot_values()[j], if (first >> (7 - j)) & 1 == 0 { 1.0 } else { -1.0 });
        }
        let plus = l.pilot_values().iter().filter(|&&v| v > 0.0).count();
        assert!((18..=38).contains(&plus), "{plus} of 56 pilots +1");
        // A mapped symbol: pilots where documented, about unit power, data in order.
        let mut rng = Rng(5);
        for m in [Modulation::Qpsk, Modulation::Qam16] {
            let bytes = rng.bytes(l.bytes_per_symbol(m));
            let mut x = vec![Complex32::new(0.0, 0.0); 900];
            l.map_symbol(&bytes, m, &mut x);
            for (&i, &v) in p.iter().zip(l.pilot_values()) {
                assert_eq!(x[i], Complex32::new(v, 0.0));
            }
            let data: Vec<Complex32> = l.data_indices().iter().map(|&i| x[i]).collect();
            let mut back = vec![0u8; bytes.len()];
            match m {
                Modulation::Qpsk => qpsk_demap(&data, &mut back),
                Modulation::Qam16 => qam16_demap(&data, &mut back),
            }
            assert_eq!(back, bytes);
            let power = x.iter().map(|v| v.norm_sqr()).sum::<f32>() / 900.0;
            assert!((power - 1.0).abs() < 0.1, "{m:?} power {power}");
        }
        // Too few subcarriers for two pilots: named and ranged.
        let e = SymbolLayout::new(&OfdmNumerology { valid_subcarriers: 28, ..Default::default() }).unwrap_err();
        assert!(e.to_string().contains("numerology.valid_subcarriers") && e.to_string().contains("32"), "{e}");
    }

    #[test]
    fn header_fields_and_every_rejection_named() {
        let payload = b"hello, peer".to_vec();
        let h = PacketHeader::for_payload(0xBEEF, 0x0102_0304_0506_0708, &payload).unwrap();
        let bytes = h.encode();
        assert_eq!(&bytes[0..4], b"RPKT");
        assert_eq!(bytes[4], VERSION);
        assert_eq!(&bytes[6..8], &0xBEEFu16.to_le_bytes());
        assert_eq!(&bytes[8..16], &0x0102_0304_0506_0708u64.to_le_bytes());
        assert_eq!(&bytes[16..20], &11u32.to_le_bytes());
        assert_eq!(&bytes[20..24], &crc32(&payload).to_le_bytes());
        assert_eq!(&bytes[24..28], &crc32(&bytes[..24]).to_le_bytes());
        assert_eq!(PacketHeader::decode(&bytes), Ok(h));
        // crc32 is the zlib/802.3 CRC: its standard check value.
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        // The values PAYLOAD.md states.
        assert_eq!(MAGIC, 0x544B_5052);
        assert_eq!(SYNC, [0x9D, 0x3E, 0x73, 0x11]);
        assert_eq!(HEADER_MASK[..8], [0xCF, 0x6E, 0x38, 0x45, 0x52, 0x61, 0xDE, 0x3C]);

        let mut bad = bytes;
        bad[0] ^= 1;
        let e = PacketHeader::decode(&bad).unwrap_err();
        assert!(matches!(e, PacketError::BadMagic { .. }) && e.to_string().contains("magic"), "{e}");
        let mut bad = bytes;
        bad[9] ^= 0x10;
        let e = PacketHeader::decode(&bad).unwrap_err();
        assert!(matches!(e, PacketError::HeaderCrc { .. }) && e.to_string().contains("header CRC"), "{e}");
        let with_crc = |mut h: [u8; HEADER_LEN]| {
            let crc = crc32(&h[..24]);
            h[24..].copy_from_slice(&crc.to_le_bytes());
            h
        };
        let mut v2 = bytes;
        v2[4] = 2;
        let e = PacketHeader::decode(&with_crc(v2)).unwrap_err();
        assert_eq!(e, PacketError::UnsupportedVersion { found: 2 });
        assert!(e.to_string().contains("version = 2") && e.to_string().contains("accepted: 1"), "{e}");
        let mut long = bytes;
        long[16..20].copy_from_slice(&9001u32.to_le_bytes());
        let e = PacketHeader::decode(&with_crc(long)).unwrap_err();
        assert!(matches!(e, PacketError::LengthOutOfRange { len: 9001, .. }), "{e}");
        assert!(e.to_string().contains("payload_len = 9001") && e.to_string().contains("0 to 9000 bytes"), "{e}");
        assert!(matches!(
            PacketHeader::for_payload(0, 0, &[0u8; MAX_PAYLOAD_BYTES + 1]),
            Err(PacketError::LengthOutOfRange { len: 9001, .. })
        ));

        // The scrambled packet decodes, and one flipped payload bit fails the payload CRC.
        let mut wire = Vec::new();
        encode_packet(0xBEEF, 42, &payload, &mut wire).unwrap();
        assert_eq!(wire.len(), HEADER_LEN + payload.len());
        assert_eq!(wire[..4], SYNC);
        assert_ne!(wire[HEADER_LEN..], payload[..], "payload scrambled");
        let mut copy = wire.clone();
        let (hdr, got) = decode_packet(&mut copy).unwrap();
        assert_eq!((hdr.stream_id, hdr.sequence, got), (0xBEEF, 42, &payload[..]));
        for bit in [0, 7, 8 * payload.len() - 1] {
            let mut flipped = wire.clone();
            flipped[HEADER_LEN + bit / 8] ^= 1 << (bit % 8);
            let before = flipped.clone();
            let e = decode_packet(&mut flipped).unwrap_err();
            assert!(matches!(e, PacketError::PayloadCrc { stream_id: 0xBEEF, sequence: 42, len: 11, .. }), "{e}");
            assert!(e.to_string().contains("payload CRC-32 of stream 48879 sequence 42"), "{e}");
            assert_eq!(flipped, before, "a failed check leaves the bytes as received");
        }
        for bit in 0..HEADER_LEN * 8 {
            let mut flipped = wire.clone();
            flipped[bit / 8] ^= 1 << (bit % 8);
            assert!(decode_packet(&mut flipped).is_err(), "header bit {bit}");
        }
        let e = decode_packet(&mut wire.clone()[..HEADER_LEN + 5]).unwrap_err();
        assert_eq!(e, PacketError::Truncated { needed: HEADER_LEN + 11, available: HEADER_LEN + 5 });
        assert!(e.to_string().contains("39 bytes needed"), "{e}");
        let e = decode_packet(&mut wire.clone()[..10]).unwrap_err();
        assert_eq!(e, PacketError::Truncated { needed: HEADER_LEN, available: 10 });
    }

    #[test]
    fn noiseless_round_trip_of_every_length_both_modulations() {
        let mut rng = Rng(11);
        let mut lengths = vec![0, 1, 3, 4, 27, 28, 183, 211, 394, 422, 1500, 8999, MAX_PAYLOAD_BYTES, 0, 0];
        lengths.extend((0..40).map(|_| rng.below(MAX_PAYLOAD_BYTES + 1)));
        let packets = random_packets(&mut rng, &lengths);
        // The default numerology, and one whose QPSK data count (862) leaves 2 subcarriers over.
        for valid in [900, 920] {
            let num = OfdmNumerology { valid_subcarriers: valid, ..Default::default() };
            for m in [Modulation::Qpsk, Modulation::Qam16] {
                let layout = SymbolLayout::new(&num).unwrap();
                if valid == 920 {
                    assert_eq!(layout.data_subcarriers(), 862);
                }
                let mut tx = PacketTx::new(layout.clone(), m);
                let symbols = transmit(&mut tx, &packets);
                let total: usize = packets.iter().map(|p| p.2.len() + HEADER_LEN).sum();
                assert_eq!(symbols.len(), total.div_ceil(layout.bytes_per_symbol(m)));
                let mut rx = PayloadReceiver::new(layout, m);
                let events = receive(&mut rx, &num, &symbols, &Channel::ideal(), &mut rng);
                let got: Vec<_> = events.into_iter().map(|e| e.unwrap()).collect();
                assert_eq!(got, packets, "{valid} subcarriers, {m:?}");
                assert_eq!(rx.stats().header_errors + rx.stats().payload_crc_errors, 0);
            }
        }
    }

    #[test]
    fn delay_gain_and_noise_at_working_snr() {
        let num = OfdmNumerology::default();
        let layout = SymbolLayout::new(&num).unwrap();
        let mut rng = Rng(13);
        let lengths: Vec<usize> = (0..60).map(|_| rng.below(3000)).collect();
        let packets = random_packets(&mut rng, &lengths);
        // QPSK at 15 dB and 16-QAM at 24 dB: BER 1e-8 and 7e-13 with a perfect channel.
        for (m, snr_db, delay) in [(Modulation::Qpsk, 15.0, -11.6), (Modulation::Qam16, 24.0, 7.3)] {
            let channel =
                Channel { gain: Complex32::from_polar(0.02, 2.1), delay_samples: delay, snr_db: Some(snr_db) };
            let symbols = transmit(&mut PacketTx::new(layout.clone(), m), &packets);
            let mut rx = PayloadReceiver::new(layout.clone(), m);
            let mut events = Vec::new();
            let mut snr_sum = 0.0;
            for x in &symbols {
                let y = channel.apply(&num, x, &mut rng);
                let est = rx.push_symbol(&y, |e| events.push(owned(e)));
                snr_sum += est.snr_db as f64;
                assert!((est.delay_samples as f64 - delay).abs() < 0.2, "{m:?}: delay {}", est.delay_samples);
                assert!((est.gain - channel.gain).norm() < 0.1 * 0.02, "{m:?}: gain {}", est.gain);
                // One symbol's estimate rests on 56 pilots: +-0.6 dB (1 sigma).
                assert!((est.snr_db as f64 - snr_db).abs() < 3.0, "{m:?}: SNR estimate {} dB", est.snr_db);
                assert!(est.pilot_coherence > 0.9, "{}", est.pilot_coherence);
            }
            let snr_mean = snr_sum / symbols.len() as f64;
            println!("{m:?} at {snr_db} dB: mean SNR estimate {snr_mean:.2} dB over {} symbols", symbols.len());
            assert!((snr_mean - snr_db).abs() < 0.5, "{m:?}: mean SNR estimate {snr_mean} dB");
            let got: Vec<_> = events.into_iter().map(|e| e.unwrap()).collect();
            assert_eq!(got, packets, "{m:?} at {snr_db} dB");
        }
        // The documented delay range is +-32 samples (pilots 16 apart); +-31 still decodes.
        for delay in [31.0, -31.0] {
            let channel = Channel { gain: Complex32::new(1.0, 0.0), delay_samples: delay, snr_db: Some(40.0) };
            let symbols = transmit(&mut PacketTx::new(layout.clone(), Modulation::Qam16), &packets[..5]);
            let mut rx = PayloadReceiver::new(layout.clone(), Modulation::Qam16);
            let events = receive(&mut rx, &num, &symbols, &channel, &mut rng);
            assert_eq!(events.into_iter().map(|e| e.unwrap()).collect::<Vec<_>>(), packets[..5], "delay {delay}");
        }
    }

    /// Raw BER against theory: the channel estimate costs under 1 dB.
    #[test]
    fn bit_error_rate_against_theory() {
        let num = OfdmNumerology::default();
        let layout = SymbolLayout::new(&num).unwrap();
        let mut rng = Rng(17);
        for (m, snr_db, symbols) in
            [(Modulation::Qpsk, 8.0, 400), (Modulation::Qam16, 14.0, 400), (Modulation::Qam16, 18.0, 3000)]
        {
            let channel = Channel { gain: Complex32::from_polar(3.0, -0.7), delay_samples: 4.4, snr_db: Some(snr_db) };
            let per_symbol = layout.bytes_per_symbol(m);
            let mut demod = Demodulator::new(layout.clone());
            let mut x = vec![Complex32::new(0.0, 0.0); 900];
            let mut out = vec![0u8; per_symbol];
            let (mut errors, mut bits) = (0u64, 0u64);
            for _ in 0..symbols {
                let bytes = rng.bytes(per_symbol);
                layout.map_symbol(&bytes, m, &mut x);
                let y = channel.apply(&num, &x, &mut rng);
                demod.demodulate(&y, m, &mut out);
                errors += bytes.iter().zip(&out).map(|(a, b)| (a ^ b).count_ones() as u64).sum::<u64>();
                bits += 8 * per_symbol as u64;
            }
            let ber = errors as f64 / bits as f64;
            let snr = 10f64.powf(snr_db / 10.0);
            let (ideal, one_db_worse) = (ber_theory(m, snr), ber_theory(m, snr / 10f64.powf(0.1)));
            println!(
                "{m:?} at {snr_db} dB: BER {ber:.3e} ({errors} of {bits} bits); theory {ideal:.3e}, \
                 1 dB worse {one_db_worse:.3e}"
            );
            assert!(ber < one_db_worse, "{m:?} at {snr_db} dB: BER {ber:.3e}, 1 dB loss {one_db_worse:.3e}");
            assert!(ber > 0.8 * ideal, "{m:?} at {snr_db} dB: BER {ber:.3e} below theory {ideal:.3e}");
        }
    }

    #[test]
    fn qam16_at_20_db_mostly_intact_below_never_wrong() {
        let num = OfdmNumerology::default();
        let layout = SymbolLayout::new(&num).unwrap();
        let mut rng = Rng(19);
        // 20 dB: BER 2.9e-6 with a perfect channel, 3.5 % loss of 1500-byte packets (12 224 bits).
        // 16 dB: BER 1.9e-3: most headers (224 bits) survive, no payload does.
        // 6 dB: BER 0.14: even the 32-bit sync is lost (0.7 % survive), packets go unseen.
        for (snr_db, count, len) in [(20.0, 400, 1500), (16.0, 200, 1500), (6.0, 200, 1500)] {
            let packets = random_packets(&mut rng, &vec![len; count]);
            let channel = Channel { gain: Complex32::from_polar(0.5, 0.3), delay_samples: -2.5, snr_db: Some(snr_db) };
            let symbols = transmit(&mut PacketTx::new(layout.clone(), Modulation::Qam16), &packets);
            let mut rx = PayloadReceiver::new(layout.clone(), Modulation::Qam16);
            let events = receive(&mut rx, &num, &symbols, &channel, &mut rng);
            let (mut ok, mut errors) = (0, 0);
            for e in &events {
                match e {
                    Ok((stream, seq, payload)) => {
                        let sent = &packets[(seq - 1000) as usize];
                        assert_eq!((stream, payload), (&sent.0, &sent.2), "a wrong payload was accepted");
                        ok += 1;
                    }
                    Err(_) => errors += 1,
                }
            }
            let s = rx.stats();
            println!(
                "16-QAM at {snr_db} dB, {count} packets of {len} bytes: {ok} intact, {} header errors, \
                 {} payload CRC errors, {} lost without a header",
                s.header_errors,
                s.payload_crc_errors,
                count - ok - s.payload_crc_errors as usize
            );
            assert_eq!(errors as u64, s.header_errors + s.payload_crc_errors);
            if snr_db > 18.0 {
                assert!(ok >= count * 9 / 10, "{ok} of {count}");
            } else if snr_db > 10.0 {
                assert_eq!(ok, 0);
                assert!(s.payload_crc_errors as usize > count / 2, "payload CRC failures are reported");
            } else {
                assert_eq!(ok, 0);
                assert!(s.bytes_skipped as usize > count * len, "the stream is skipped, not accepted");
            }
        }
    }

    #[test]
    fn garbage_truncation_and_chance_magic_then_resync() {
        let mut rng = Rng(23);
        let mut stream = rng.bytes(100);
        let payloads: Vec<Vec<u8>> = [500, 2000, 300, 0, 77].iter().map(|&n| rng.bytes(n)).collect();
        encode_packet(1, 1, &payloads[0], &mut stream).unwrap();
        let mut cut = Vec::new();
        encode_packet(1, 2, &payloads[1], &mut cut).unwrap();
        stream.extend_from_slice(&cut[..900]); // packet 2 loses its tail
        encode_packet(1, 3, &payloads[2], &mut stream).unwrap();
        stream.extend_from_slice(&SYNC); // a chance magic followed by garbage
        stream.extend(rng.bytes(60));
        encode_packet(2, 4, &payloads[3], &mut stream).unwrap();
        // Packet 2 claims 2000 bytes, so its CRC is checked only once 2000 bytes followed its
        // header: the fill gives them. Then the hunt resumes inside it and finds 3, the chance
        // magic, 4 and 5, in stream order.
        stream.extend(rng.bytes(3000));
        encode_packet(2, 5, &payloads[4], &mut stream).unwrap();
        stream.extend(rng.bytes(5));

        for chunking in [1usize, 211, 422, 0] {
            let mut rx = PacketRx::new();
            let mut events: Vec<Event> = Vec::new();
            let mut at = 0;
            while at < stream.len() {
                let n = if chunking == 0 { 1 + rng.below(5000) } else { chunking }.min(stream.len() - at);
                rx.push_bytes(&stream[at..at + n], |e| events.push(owned(e)));
                at += n;
            }
            let kinds: Vec<String> = events
                .iter()
                .map(|e| match e {
                    Ok((_, seq, _)) => format!("ok {seq}"),
                    Err(PacketError::PayloadCrc { sequence, .. }) => format!("payload crc {sequence}"),
                    Err(PacketError::HeaderCrc { .. }) => "header crc".into(),
                    Err(e) => format!("{e}"),
                })
                .collect();
            assert_eq!(kinds, ["ok 1", "payload crc 2", "ok 3", "header crc", "ok 4", "ok 5"], "chunks of {chunking}");
            for e in events.iter().flatten() {
                assert_eq!(e.2, payloads[(e.1 - 1) as usize]);
            }
            assert!(rx.buffered_bytes() <= 3);
            let s = rx.stats();
            assert_eq!((s.packets, s.header_errors, s.payload_crc_errors), (4, 1, 1));
        }
    }

    #[test]
    fn fill_symbols_carry_no_packets_and_show_no_pilots() {
        let num = OfdmNumerology::default();
        let layout = SymbolLayout::new(&num).unwrap();
        let mut rx = PayloadReceiver::new(layout.clone(), Modulation::Qpsk);
        let mut fill = vec![0u8; num.qpsk_bytes_per_symbol()];
        let mut x = vec![Complex32::new(0.0, 0.0); 900];
        let mut events = 0;
        let mut worst: f32 = 0.0;
        for s in 0..256 {
            fill_pattern_bytes(s, &mut fill);
            qpsk_map(&fill, &mut x);
            let est = rx.push_symbol(&x, |_| events += 1);
            worst = worst.max(est.pilot_coherence);
        }
        assert!(worst < 0.6, "coherence of fill symbols up to {worst}");
        assert_eq!(events, 0);
        // A padded payload symbol after them still decodes.
        let mut tx = PacketTx::new(layout, Modulation::Qpsk);
        tx.push_packet(9, 9, b"after the fill").unwrap();
        assert_eq!(tx.next_symbol(3, &mut x), HEADER_LEN + 14);
        let mut got = Vec::new();
        let est = rx.push_symbol(&x, |e| got.push(e.unwrap().payload.to_vec()));
        assert!(est.pilot_coherence > 0.99);
        assert_eq!(got, [b"after the fill".to_vec()]);
    }

    #[test]
    fn tx_stream_is_packets_then_fill_of_the_symbol() {
        let num = OfdmNumerology::default();
        let layout = SymbolLayout::new(&num).unwrap();
        let mut tx = PacketTx::new(layout.clone(), Modulation::Qam16);
        let mut expect = Vec::new();
        encode_packet(4, 77, &[0xAA; 100], &mut expect).unwrap();
        tx.push_packet(4, 77, &[0xAA; 100]).unwrap();
        let mut fill = vec![0u8; 422 - expect.len()];
        fill_pattern_bytes(12, &mut fill);
        expect.extend(fill);
        let mut x = vec![Complex32::new(0.0, 0.0); 900];
        assert_eq!(tx.next_symbol(12, &mut x), 128);
        let mut reference = vec![Complex32::new(0.0, 0.0); 900];
        layout.map_symbol(&expect, Modulation::Qam16, &mut reference);
        assert_eq!(x, reference);
        assert_eq!(tx.pending_bytes(), 0);
    }
}
