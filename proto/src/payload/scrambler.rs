//! The PRBS23 scrambler and the payload seeds.

use super::*;

/// The additive PRBS23 scrambler (x^23 + x^18 + 1), eight bits per step.
///
/// Bit n of the sequence is bit (n-23) xor bit (n-18), the first 23 bits are the seed (oldest
/// first, i.e. the seed's bit 22 first), bits are taken MSB-first into bytes. This is exactly
/// the generator of [`fill_pattern_bytes`]. Because the feedback taps reach back at least 18
/// bits, the next 8 bits are all in the state already: one shift-xor per byte, no table.
/// Scrambling and descrambling are the same XOR.
#[derive(Debug, Clone, Copy)]
pub struct Prbs23 {
    pub(super) state: u32,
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
