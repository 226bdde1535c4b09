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

use rascene_proto::modulation::{fill_pattern_bytes, qpsk_map, TX_RATED_RMS_CODE};
use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::Complex32;
use rustfft::FftPlanner;

/// X(k) on the valid subcarriers of every symbol of a sensing frame, and the burst.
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
    fn from_mapped(numerology: &OfdmNumerology, mapped: &[Complex32]) -> Self {
        let n = numerology.fft_size;
        let cp = numerology.cyclic_prefix;
        let valid = numerology.valid_subcarriers;
        let sample_bytes = rascene_proto::regmap::dma::BYTES_PER_SAMPLE;
        let mut planner = FftPlanner::<f32>::new();
        let (ifft, fft) = (planner.plan_fft_inverse(n), planner.plan_fft_forward(n));
        let bins = numerology.valid_bins();
        let mut burst = vec![0u8; numerology.frame_samples() * sample_bytes];
        let mut sent = Vec::with_capacity(mapped.len());
        let mut time = vec![Complex32::new(0.0, 0.0); n];
        for (x, symbol_burst) in mapped.chunks_exact(valid).zip(burst.chunks_exact_mut((n + cp) * sample_bytes)) {
            time.fill(Complex32::new(0.0, 0.0));
            for (&bin, &value) in bins.iter().zip(x) {
                time[bin] = value;
            }
            ifft.process(&mut time);
            // Parseval for the unnormalised inverse: mean |x[n]|^2 = sum |X(k)|^2.
            let energy: f32 = x.iter().map(|v| v.norm_sqr()).sum();
            let scale = TX_RATED_RMS_CODE / energy.sqrt();
            for sample in time.iter_mut() {
                *sample = Complex32::new(
                    (sample.re * scale).round().clamp(i16::MIN as f32, i16::MAX as f32),
                    (sample.im * scale).round().clamp(i16::MIN as f32, i16::MAX as f32),
                );
            }
            let samples = time[n - cp..].iter().chain(time.iter());
            for (sample, bytes) in samples.zip(symbol_burst.chunks_exact_mut(sample_bytes)) {
                bytes[..2].copy_from_slice(&(sample.re as i16).to_le_bytes());
                bytes[2..].copy_from_slice(&(sample.im as i16).to_le_bytes());
            }
            fft.process(&mut time);
            let to_mapped_scale = 1.0 / (n as f32 * scale);
            sent.extend(bins.iter().map(|&bin| time[bin] * to_mapped_scale));
        }
        SensingWaveform { valid, sent, burst }
    }

    /// The X(k) symbol `s` sends, valid subcarriers in ascending frequency.
    pub fn symbol(&self, s: usize) -> &[Complex32] {
        &self.sent[s * self.valid..(s + 1) * self.valid]
    }

    pub fn symbols(&self) -> usize {
        self.sent.len() / self.valid
    }

    /// Writes the frame burst as int16 I/Q little-endian samples: per symbol the IFFT of the
    /// mapped symbols, scaled to the rated RMS and rounded, with its cyclic prefix.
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
