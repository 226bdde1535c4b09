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

mod constellation;
mod demodulator;
mod packet;
mod receiver;
mod scrambler;
mod symbol_layout;
mod transmitter;

pub use constellation::*;
pub use demodulator::*;
pub use packet::*;
pub use receiver::*;
pub use scrambler::*;
pub use symbol_layout::*;
pub use transmitter::*;

#[cfg(test)]
mod tests;
