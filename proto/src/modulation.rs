//! Payload bytes to subcarrier symbols, and the fill pattern.
//!
//! Sensing symbols carry payload: X(k) is whatever was sent, so the receiver divides by the
//! exact X(k) of each symbol. When no payload is waiting a symbol carries the fill pattern.
//!
//! QPSK (Gray): each byte gives four subcarriers, most significant bit pair first, in ascending
//! subcarrier frequency (valid subcarrier 0 is the lowest). Of a bit pair, the first bit sets
//! the sign of I and the second the sign of Q, 0 -> +1, 1 -> -1, scaled by 1/sqrt(2) so that
//! |X(k)| = 1.
//!
//! Fill pattern: the PRBS23 sequence of ITU-T O.150 (x^23 + x^18 + 1), bits taken MSB-first into
//! bytes, restarted for every symbol from the state [`fill_seed`]`(symbol_in_frame)`, then
//! QPSK-mapped as above.
//!
//! Tx level: the transmitter scales every OFDM symbol by [`tx_codes_per_unit`], so that a
//! symbol of unit average subcarrier power has the RMS [`TX_RATED_RMS_CODE`] (in int16 DAC
//! codes, I and Q together); at that RMS each enabled Tx element radiates its rated power. This
//! leaves 12 dB of headroom for the OFDM peaks. [`OfdmModulator`] is that stage.

use crate::Complex32;

/// RMS of |IQ| (DAC codes) at which a Tx element radiates its rated power: full scale - 12 dB.
pub const TX_RATED_RMS_CODE: f32 = 32767.0 * 0.251_188_64;

/// Bits per subcarrier of QPSK.
pub const QPSK_BITS: usize = 2;

const PRBS23_MASK: u32 = (1 << 23) - 1;

/// The PRBS23 start state of sensing symbol `symbol_in_frame` (never zero).
pub fn fill_seed(symbol_in_frame: usize) -> u32 {
    let seed = (0x5A5A5A ^ (symbol_in_frame as u32).wrapping_mul(0x2545F)) & PRBS23_MASK;
    if seed == 0 {
        1
    } else {
        seed
    }
}

/// Fills `out` with the fill-pattern bytes of sensing symbol `symbol_in_frame`.
pub fn fill_pattern_bytes(symbol_in_frame: usize, out: &mut [u8]) {
    let mut state = fill_seed(symbol_in_frame);
    for byte in out.iter_mut() {
        let mut b = 0u8;
        for _ in 0..8 {
            let bit = ((state >> 22) ^ (state >> 17)) & 1;
            state = ((state << 1) | bit) & PRBS23_MASK;
            b = (b << 1) | bit as u8;
        }
        *byte = b;
    }
}

/// Maps `bytes` to QPSK symbols: `out.len()` must be `4 * bytes.len()`.
pub fn qpsk_map(bytes: &[u8], out: &mut [Complex32]) {
    assert_eq!(out.len(), bytes.len() * 4, "QPSK gives 4 subcarriers per byte");
    let a = std::f32::consts::FRAC_1_SQRT_2;
    let level = |bit: u8| if bit == 0 { a } else { -a };
    for (byte, chunk) in bytes.iter().zip(out.chunks_exact_mut(4)) {
        for (pair, x) in chunk.iter_mut().enumerate() {
            let shift = 6 - 2 * pair;
            let bits = (byte >> shift) & 0b11;
            *x = Complex32::new(level(bits >> 1), level(bits & 1));
        }
    }
}

/// Inverse of [`qpsk_map`] by hard decision (the sign of I and Q).
pub fn qpsk_demap(symbols: &[Complex32], out: &mut [u8]) {
    assert_eq!(symbols.len(), out.len() * 4, "QPSK gives 4 subcarriers per byte");
    for (chunk, byte) in symbols.chunks_exact(4).zip(out.iter_mut()) {
        let mut b = 0u8;
        for x in chunk {
            b = (b << 2) | (((x.re < 0.0) as u8) << 1) | (x.im < 0.0) as u8;
        }
        *byte = b;
    }
}

/// DAC codes per unit of X(k): every OFDM symbol, sensing or payload, is scaled by
/// `TX_RATED_RMS_CODE / sqrt(V)`, so a symbol of unit average subcarrier power (QPSK, the fill
/// pattern, payload on average) has the rated RMS. A fixed scale, not a per-symbol one: 16-QAM
/// symbols vary in energy as their data does, as on any radio.
pub fn tx_codes_per_unit(valid_subcarriers: usize) -> f32 {
    TX_RATED_RMS_CODE / (valid_subcarriers as f32).sqrt()
}

/// int16 I/Q little-endian bytes of `samples` (whole numbers within the int16 range).
fn pack_iq(samples: &[Complex32], out: &mut [u8]) {
    for (sample, bytes) in samples.iter().zip(out.chunks_exact_mut(crate::regmap::dma::BYTES_PER_SAMPLE)) {
        let ([i0, i1], [q0, q1]) = ((sample.re as i16).to_le_bytes(), (sample.im as i16).to_le_bytes());
        bytes.copy_from_slice(&[i0, i1, q0, q1]);
    }
}

/// The OFDM stage of the transmitter: X(k) on the valid subcarriers (ascending frequency) to one
/// symbol of int16 I/Q little-endian DAC samples: unnormalised IFFT, times
/// [`tx_codes_per_unit`], rounded and clamped to int16, cyclic prefix first (the body's last
/// `cyclic_prefix` samples). Allocates nothing per symbol.
pub struct OfdmModulator {
    bins: Vec<usize>,
    fft_size: usize,
    cyclic_prefix: usize,
    scale: f32,
    inverse: std::sync::Arc<dyn rustfft::Fft<f32>>,
    forward: std::sync::Arc<dyn rustfft::Fft<f32>>,
    time: Vec<Complex32>,
    scratch: Vec<Complex32>,
}

impl OfdmModulator {
    pub fn new(numerology: &crate::numerology::OfdmNumerology) -> Self {
        let n = numerology.fft_size;
        let mut planner = rustfft::FftPlanner::<f32>::new();
        let (inverse, forward) = (planner.plan_fft_inverse(n), planner.plan_fft_forward(n));
        let scratch_len = inverse.get_inplace_scratch_len().max(forward.get_inplace_scratch_len());
        OfdmModulator {
            bins: numerology.valid_bins(),
            fft_size: n,
            cyclic_prefix: numerology.cyclic_prefix,
            scale: tx_codes_per_unit(numerology.valid_subcarriers),
            inverse,
            forward,
            time: vec![Complex32::new(0.0, 0.0); n],
            scratch: vec![Complex32::new(0.0, 0.0); scratch_len],
        }
    }

    /// Bytes of one modulated symbol, cyclic prefix included.
    pub fn symbol_bytes(&self) -> usize {
        (self.fft_size + self.cyclic_prefix) * crate::regmap::dma::BYTES_PER_SAMPLE
    }

    /// Modulates `x` (one value per valid subcarrier) into `out` ([`Self::symbol_bytes`] bytes).
    pub fn modulate(&mut self, x: &[Complex32], out: &mut [u8]) {
        assert_eq!(x.len(), self.bins.len(), "one X per valid subcarrier");
        assert_eq!(out.len(), self.symbol_bytes(), "one symbol of samples");
        self.time.fill(Complex32::new(0.0, 0.0));
        for (&bin, &value) in self.bins.iter().zip(x) {
            self.time[bin] = value;
        }
        self.inverse.process_with_scratch(&mut self.time, &mut self.scratch);
        let scale = self.scale;
        // Round to nearest (ties to even) by adding and removing 1.5 * 2^23: exact for |v| < 2^22
        // (the clamp keeps it there), and unlike `f32::round` it vectorises on any x86-64.
        const ROUNDING: f32 = 12_582_912.0;
        let code = |v: f32| ((v * scale).clamp(i16::MIN as f32, i16::MAX as f32) + ROUNDING) - ROUNDING;
        for sample in self.time.iter_mut() {
            *sample = Complex32::new(code(sample.re), code(sample.im));
        }
        let n = self.fft_size;
        let (prefix, body) = out.split_at_mut(self.cyclic_prefix * crate::regmap::dma::BYTES_PER_SAMPLE);
        pack_iq(&self.time[n - self.cyclic_prefix..], prefix);
        pack_iq(&self.time, body);
    }

    /// [`Self::modulate`], and the X(k) the int16 samples actually carry (their spectrum over
    /// N times the scale): what a receiver dividing by X must divide by, since rounding to
    /// int16 leaves an error 86 dB down that is the same in every frame.
    pub fn modulate_exact(&mut self, x: &[Complex32], out: &mut [u8], sent: &mut [Complex32]) {
        assert_eq!(sent.len(), self.bins.len(), "one sent X per valid subcarrier");
        self.modulate(x, out);
        // `time` holds the rounded body.
        self.forward.process_with_scratch(&mut self.time, &mut self.scratch);
        let to_unit = 1.0 / (self.fft_size as f32 * self.scale);
        for (s, &bin) in sent.iter_mut().zip(&self.bins) {
            *s = self.time[bin] * to_unit;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ofdm_symbols_have_the_rated_rms_a_cyclic_prefix_and_the_exact_sent_x() {
        let numerology = crate::numerology::OfdmNumerology::default();
        let mut modulator = OfdmModulator::new(&numerology);
        let (n, cp, v) = (numerology.fft_size, numerology.cyclic_prefix, numerology.valid_subcarriers);
        assert_eq!(modulator.symbol_bytes(), (n + cp) * 4);
        let mut bytes = vec![0u8; v / 4];
        fill_pattern_bytes(5, &mut bytes);
        let mut x = vec![Complex32::new(0.0, 0.0); v];
        qpsk_map(&bytes, &mut x);
        let mut out = vec![0u8; modulator.symbol_bytes()];
        let mut sent = vec![Complex32::new(0.0, 0.0); v];
        modulator.modulate_exact(&x, &mut out, &mut sent);
        let iq: Vec<(i16, i16)> =
            out.chunks_exact(4).map(|b| (i16::from_le_bytes([b[0], b[1]]), i16::from_le_bytes([b[2], b[3]]))).collect();
        assert_eq!(&iq[..cp], &iq[n..], "the prefix repeats the body's tail");
        let power: f64 = iq[cp..].iter().map(|&(i, q)| (i as f64).powi(2) + (q as f64).powi(2)).sum::<f64>() / n as f64;
        let rms = power.sqrt() as f32;
        assert!((rms / TX_RATED_RMS_CODE - 1.0).abs() < 1e-3, "RMS {rms} codes, rated {TX_RATED_RMS_CODE}");
        // The sent X is within int16 rounding (86 dB down) of the mapped X, and not equal to it.
        let error: f32 = x.iter().zip(&sent).map(|(a, b)| (a - b).norm_sqr()).sum::<f32>() / v as f32;
        let error_db = 10.0 * error.log10();
        assert!((-95.0..-75.0).contains(&error_db), "rounding error {error_db:.1} dB");
    }

    #[test]
    fn qpsk_round_trips_and_is_unit_modulus() {
        let bytes: Vec<u8> = (0..=255).collect();
        let mut sym = vec![Complex32::new(0.0, 0.0); bytes.len() * 4];
        qpsk_map(&bytes, &mut sym);
        assert!(sym.iter().all(|x| (x.norm() - 1.0).abs() < 1e-6));
        let mut back = vec![0u8; bytes.len()];
        qpsk_demap(&sym, &mut back);
        assert_eq!(back, bytes);
        // 0b00_01_10_11: (+,+) (+,-) (-,+) (-,-)
        let mut four = [Complex32::new(0.0, 0.0); 4];
        qpsk_map(&[0b0001_1011], &mut four);
        let signs: Vec<(bool, bool)> = four.iter().map(|x| (x.re > 0.0, x.im > 0.0)).collect();
        assert_eq!(signs, vec![(true, true), (true, false), (false, true), (false, false)]);
    }

    #[test]
    fn fill_pattern_is_prbs23_and_differs_per_symbol() {
        let mut a = vec![0u8; 225];
        let mut b = vec![0u8; 225];
        fill_pattern_bytes(0, &mut a);
        fill_pattern_bytes(1, &mut b);
        assert_ne!(a, b);
        // A maximal-length sequence is balanced: about half the bits are ones.
        let ones: u32 = a.iter().map(|x| x.count_ones()).sum();
        assert!((800..1000).contains(&ones), "{ones} ones of 1800 bits");
        // The recurrence: bit n = bit (n-23) xor bit (n-18).
        let mut long = vec![0u8; 64];
        fill_pattern_bytes(7, &mut long);
        let bits: Vec<u8> = long.iter().flat_map(|b| (0..8).rev().map(move |i| (b >> i) & 1)).collect();
        for n in 23..bits.len() {
            assert_eq!(bits[n], bits[n - 23] ^ bits[n - 18], "bit {n}");
        }
        assert!((0..4096).all(|s| fill_seed(s) != 0));
    }
}
