//! The transmitted sensing waveform: X(k) of every symbol of a frame and its int16 IQ burst.
//!
//! The receiver divides by exactly the X(k) that went out: the spectrum of the int16 samples
//! the Tx DMA sends, not the QPSK symbols they were computed from. Rounding to int16 at the
//! rated RMS (-12 dBFS) leaves an error 86 dB below the signal in every subcarrier; it is the
//! same in every frame, so dividing by the ideal symbols would put it into every pair's CIR as
//! a copy of that pair's channel 86 dB down. In a one-hot frame that is far below the thermal
//! noise; a Hadamard-decoded pair has 1/16 of the noise but still all of this error, and the
//! Tx->Rx leakage's copy (measured 81 dB below the leakage's peak cell) capped the coded gain
//! at 3.7 dB instead of 12 at the default 40 dB isolation.

use rascene_proto::modulation::{fill_pattern_bytes, qpsk_map, OfdmModulator};
use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::Complex32;

/// X(k) on the valid subcarriers of every symbol of a sensing frame, and the burst.
#[derive(Clone)]
pub struct SensingWaveform {
    valid: usize,
    /// The sent X: symbols_per_frame x valid_subcarriers, ascending frequency, in the scale of
    /// the mapped symbols (the spectrum of the int16 body over N times the Tx scale).
    sent: Vec<Complex32>,
    /// The int16 I/Q little-endian frame burst.
    burst: Vec<u8>,
}

impl SensingWaveform {
    /// The documented fill pattern in every symbol (no payload waiting).
    pub fn fill_pattern(numerology: &OfdmNumerology) -> Self {
        let valid = numerology.valid_subcarriers;
        let mut bytes = vec![0u8; numerology.qpsk_bytes_per_symbol()];
        let mut mapped = vec![Complex32::new(0.0, 0.0); numerology.symbols_per_frame * valid];
        for (s, x) in mapped.chunks_exact_mut(valid).enumerate() {
            fill_pattern_bytes(s, &mut bytes);
            qpsk_map(&bytes, x);
        }
        Self::from_mapped(numerology, &mapped)
    }

    /// The burst of `mapped` (symbols_per_frame x valid_subcarriers) and what it sends.
    pub fn from_mapped(numerology: &OfdmNumerology, mapped: &[Complex32]) -> Self {
        let valid = numerology.valid_subcarriers;
        let mut modulator = OfdmModulator::new(numerology);
        let symbol_bytes = modulator.symbol_bytes();
        let mut burst = vec![0u8; numerology.frame_samples() * rascene_proto::regmap::dma::BYTES_PER_SAMPLE];
        let mut sent = vec![Complex32::new(0.0, 0.0); mapped.len()];
        for ((x, out), sent) in
            mapped.chunks_exact(valid).zip(burst.chunks_exact_mut(symbol_bytes)).zip(sent.chunks_exact_mut(valid))
        {
            modulator.modulate_exact(x, out, sent);
        }
        SensingWaveform { valid, sent, burst }
    }

    /// The X(k) symbol `s` sends, valid subcarriers in ascending frequency.
    pub fn symbol(&self, s: usize) -> &[Complex32] {
        &self.sent[s * self.valid..(s + 1) * self.valid]
    }

    /// Every symbol's sent X, symbol after symbol (what [`crate::pipeline::Pipeline::process_sent`] takes).
    pub fn sent(&self) -> &[Complex32] {
        &self.sent
    }

    pub fn symbols(&self) -> usize {
        self.sent.len() / self.valid
    }

    /// Writes the frame burst as int16 I/Q little-endian samples ([`OfdmModulator`] per symbol).
    pub fn write_burst(&self, numerology: &OfdmNumerology, out: &mut [u8]) {
        assert_eq!(
            out.len(),
            numerology.frame_samples() * rascene_proto::regmap::dma::BYTES_PER_SAMPLE,
            "burst buffer size"
        );
        assert_eq!(out.len(), self.burst.len(), "burst of this numerology");
        out.copy_from_slice(&self.burst);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rascene_proto::modulation::TX_RATED_RMS_CODE;
    use rustfft::FftPlanner;

    #[test]
    fn burst_has_rated_rms_cp_and_recovers_x() {
        let num = OfdmNumerology::default();
        let wave = SensingWaveform::fill_pattern(&num);
        let mut burst = vec![0u8; num.frame_samples() * 4];
        wave.write_burst(&num, &mut burst);
        let sym_len = num.symbol_len();
        let s = 37;
        let iq: Vec<Complex32> = burst[s * sym_len * 4..(s + 1) * sym_len * 4]
            .chunks_exact(4)
            .map(|b| Complex32::new(i16::from_le_bytes([b[0], b[1]]) as f32, i16::from_le_bytes([b[2], b[3]]) as f32))
            .collect();
        // CP repeats the symbol's tail.
        assert_eq!(&iq[..num.cyclic_prefix], &iq[num.fft_size..]);
        let rms = (iq[num.cyclic_prefix..].iter().map(|v| v.norm_sqr()).sum::<f32>() / num.fft_size as f32).sqrt();
        assert!((rms / TX_RATED_RMS_CODE - 1.0).abs() < 1e-3, "rms {rms}");
        let mut spec = iq[num.cyclic_prefix..].to_vec();
        FftPlanner::<f32>::new().plan_fft_forward(num.fft_size).process(&mut spec);
        // The sent X is the spectrum of exactly these samples (to f32 rounding), and within
        // the int16 rounding of the unit-magnitude QPSK symbols.
        let scale = spec[num.fft_bin(0)] / wave.symbol(s)[0];
        for (i, x) in wave.symbol(s).iter().enumerate() {
            let err = (spec[num.fft_bin(i)] / scale - x).norm();
            assert!(err < 1e-5, "subcarrier {i}: error {err}");
            assert!((x.norm() - 1.0).abs() < 1e-3, "subcarrier {i}: |X| {}", x.norm());
        }
        // Nothing outside the valid subcarriers beyond int16 rounding.
        let out_of_band = spec[0].norm() / scale.norm();
        assert!(out_of_band < 1e-2, "{out_of_band}");
    }
}
