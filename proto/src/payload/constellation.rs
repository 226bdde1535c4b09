//! Constellations: the payload modulations and Gray 16-QAM.

use super::*;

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
pub(super) const QAM16_A: f32 = 0.316_227_77;

/// The 16-QAM decision threshold between the inner and outer levels, 2/sqrt(10).
pub(super) const QAM16_THRESHOLD: f32 = 2.0 * QAM16_A;

/// The 16-QAM level of a (sign, magnitude) bit pair: sign 0 -> +, 1 -> -; magnitude 0 -> 1,
/// 1 -> 3 (times 1/sqrt(10)). Gray along the axis: -3 -1 +1 +3 = 11 10 00 01.
pub(super) const fn qam16_level(sign: u8, magnitude: u8) -> f32 {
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
pub(super) const QAM16_TABLE: [[Complex32; 2]; 256] = {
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
pub(super) fn qam16_demap_scaled(symbols: &[Complex32], scale: &[f32], out: &mut [u8]) {
    let nibble = |x: &Complex32, s: f32| {
        let t = QAM16_THRESHOLD * s;
        ((x.re < 0.0) as u8) << 3 | ((x.re.abs() > t) as u8) << 2 | ((x.im < 0.0) as u8) << 1 | (x.im.abs() > t) as u8
    };
    for ((pair, s), byte) in symbols.chunks_exact(2).zip(scale.chunks_exact(2)).zip(out.iter_mut()) {
        *byte = nibble(&pair[0], s[0]) << 4 | nibble(&pair[1], s[1]);
    }
}
