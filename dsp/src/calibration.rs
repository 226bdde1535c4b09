//! The calibration's mathematics: the per-pair channel averaged over one-hot frames
//! ([`PairSpectra`]), the background of an empty scene and the pair gains and common Tx->Rx
//! timing offset from a corner reflector at a known position ([`measure_background`],
//! [`measure_reflector`]), each refused with the reason ([`CalibrationRefusal`]) when the
//! measurement cannot be what it should. Capturing the frames and writing the file is the
//! daemon's (`rascened calibrate`); the file and how it is applied: `rascene_proto::calibration`
//! and `proto/CALIBRATION.md`.
//!
//!
//! The reflector fit. With the background removed, pair p measures
//! H_p(i) = c_p exp(-j 2 pi f_i tau) exp(-j 2 pi (fc + f_i) d_p / c) + noise, d_p the exact
//! two-way path |r - p_t| + |r - p_r| to the reflector's phase centre r (near-field exact).
//! Q_p(i) = H_p(i) exp(+j 2 pi (fc + f_i) d_p / c) leaves c_p exp(-j 2 pi f_i tau): tau from the
//! phase of sum_p sum_i Q_p(i + 1) conj(Q_p(i)) over adjacent subcarriers (the maximum-likelihood
//! lag-one estimator; unambiguous for |tau| < 1 / (2 spacing), +-290 ns by default), then
//! c_p = mean_i Q_p(i) exp(+j 2 pi f_i tau). The correction w_p = rms(c) / c_p equalises every
//! pair to the array's RMS gain, so the radio frame keeps its scale (absolute gain, the RCS
//! scale, is not calibrated).

use rascene_proto::geometry::{ArrayGeometry, ELEMENTS_PER_ARRAY, PAIRS};
use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::schedule::FrameSchedule;
use rascene_proto::{Complex32, Complex64, SPEED_OF_LIGHT_M_S};
use rustfft::{Fft, FftPlanner};
use thiserror::Error;

use crate::tx::SensingWaveform;

/// The per-pair channel H_p(i) = Y(i) / X(i) of one-hot frames, summed over frames.
pub struct PairSpectra {
    fft_size: usize,
    cyclic_prefix: usize,
    valid_bins: Vec<usize>,
    /// 1 / X per symbol and valid subcarrier.
    inverse_x: Vec<Complex32>,
    symbol_pair: Vec<usize>,
    fft: std::sync::Arc<dyn Fft<f32>>,
    spectrum: Vec<Complex32>,
    scratch: Vec<Complex32>,
    sums: Vec<Complex64>,
    /// Per pair: the sum over frames and valid subcarriers of |H_p(i)|^2, for the frames' scatter.
    power_sums: Vec<f64>,
    frames: u32,
}

impl PairSpectra {
    pub fn new(numerology: &OfdmNumerology, waveform: &SensingWaveform) -> Self {
        let fft = FftPlanner::new().plan_fft_forward(numerology.fft_size);
        let symbol_pair = (0..numerology.symbols_per_frame)
            .map(|s| {
                let (tx, rx) = FrameSchedule::OneHot.pair_of_symbol(s).expect("one-hot measures one pair per symbol");
                tx * ELEMENTS_PER_ARRAY + rx
            })
            .collect();
        let inverse_x =
            (0..numerology.symbols_per_frame).flat_map(|s| waveform.symbol(s).iter().map(|x| x.inv())).collect();
        PairSpectra {
            fft_size: numerology.fft_size,
            cyclic_prefix: numerology.cyclic_prefix,
            valid_bins: numerology.valid_bins(),
            inverse_x,
            symbol_pair,
            spectrum: vec![Complex32::new(0.0, 0.0); numerology.fft_size],
            scratch: vec![Complex32::new(0.0, 0.0); fft.get_inplace_scratch_len()],
            fft,
            sums: vec![Complex64::new(0.0, 0.0); PAIRS * numerology.valid_subcarriers],
            power_sums: vec![0.0; PAIRS],
            frames: 0,
        }
    }

    /// Adds one one-hot Rx burst (int16 I/Q little-endian).
    pub fn add_frame(&mut self, rx: &[u8]) {
        let valid = self.valid_bins.len();
        let symbol_bytes = (self.fft_size + self.cyclic_prefix) * 4;
        for (s, &pair) in self.symbol_pair.iter().enumerate() {
            let body = &rx[s * symbol_bytes + self.cyclic_prefix * 4..(s + 1) * symbol_bytes];
            for (x, b) in self.spectrum.iter_mut().zip(body.chunks_exact(4)) {
                *x = Complex32::new(i16::from_le_bytes([b[0], b[1]]) as f32, i16::from_le_bytes([b[2], b[3]]) as f32);
            }
            self.fft.process_with_scratch(&mut self.spectrum, &mut self.scratch);
            let sums = &mut self.sums[pair * valid..(pair + 1) * valid];
            let inverse_x = &self.inverse_x[s * valid..(s + 1) * valid];
            let mut power = 0.0;
            for ((sum, &bin), inv) in sums.iter_mut().zip(&self.valid_bins).zip(inverse_x) {
                let h = self.spectrum[bin] * inv;
                let h = Complex64::new(h.re as f64, h.im as f64);
                *sum += h;
                power += h.norm_sqr();
            }
            self.power_sums[pair] += power;
        }
        self.frames += 1;
    }

    pub fn frames(&self) -> u32 {
        self.frames
    }

    /// The mean over the frames added: `[pair * valid + i]`.
    pub fn mean(&self) -> Vec<Complex64> {
        let n = self.frames.max(1) as f64;
        self.sums.iter().map(|s| s / n).collect()
    }

    /// Per pair, the power of one frame's noise: the frames' scatter about their mean, E|H - mean|^2
    /// over frames and subcarriers (with Bessel's correction). `None` with fewer than two frames.
    pub fn noise_power(&self) -> Option<Vec<f64>> {
        if self.frames < 2 {
            return None;
        }
        let (n, valid) = (self.frames as f64, self.valid_bins.len());
        let noise = self
            .sums
            .chunks_exact(valid)
            .zip(&self.power_sums)
            .map(|(sums, &power)| {
                let coherent: f64 = sums.iter().map(|s| (s / n).norm_sqr()).sum();
                ((power / n - coherent) / valid as f64 * n / (n - 1.0)).max(0.0)
            })
            .collect();
        Some(noise)
    }
}

/// The median of `values` (the lower middle one for an even count); `values` is reordered.
fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    values[(values.len() - 1) / 2]
}

/// A working board's Tx->Rx path (leakage and echoes) stands at least this far above the
/// receiver noise, each averaged over the capture. The bring-up check asks it of every pair (a
/// dead element or a broken chain falls below); a calibration background asks it of the median
/// pair (one frame's noise over the frames averaged): below it, it was measured with RF off or
/// a broken chain.
pub const MIN_PAIR_POWER_OVER_NOISE_DB: f64 = 10.0;
/// The reflector, background removed, must stand this far above the noise of its fitted pair
/// gains (one frame's noise over the frames and subcarriers averaged into each): 20 dB keeps
/// each gain's phase error under 0.1 rad. A "reflector" of noise sits near 0 dB.
pub const MIN_REFLECTOR_OVER_NOISE_DB: f64 = 20.0;
/// The reflector model must explain the measurement to this residual at least, dB.
pub const MAX_FIT_RESIDUAL_DB: f64 = -10.0;
/// The Tx->Rx delay a board can have: the converter and FPGA latency is causal (a small negative
/// tolerance for the estimate's scatter) and far below 100 ns. A fit outside fitted something
/// else than the reflector (e.g. the leakage: -2 d / c).
pub const TX_RX_DELAY_RANGE_S: (f64, f64) = (-1e-9, 100e-9);
/// The result of a reflector measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct ReflectorFit {
    pub tx_rx_delay_s: f64,
    /// w_p.
    pub pair_gain: Vec<Complex32>,
    /// rms_p |c_p|.
    pub rms_pair_gain: f64,
    /// Energy the model leaves unexplained relative to the fitted energy, dB.
    pub residual_db: f64,
    /// Spread of the pairs' gains: largest over smallest |c_p|, dB.
    pub gain_spread_db: f64,
}

/// Fits pair gains and the timing offset to `spectra` (background removed) of a reflector
/// whose phase centre is at `position_m` (module docs).
pub fn fit_reflector(
    spectra: &[Complex64],
    numerology: &OfdmNumerology,
    geometry: &ArrayGeometry,
    position_m: [f64; 3],
) -> ReflectorFit {
    let valid = numerology.valid_subcarriers;
    let frequencies: Vec<f64> = (0..valid).map(|i| numerology.subcarrier_baseband_hz(i)).collect();
    let distance = |a: [f64; 3]| {
        ((a[0] - position_m[0]).powi(2) + (a[1] - position_m[1]).powi(2) + (a[2] - position_m[2]).powi(2)).sqrt()
    };
    let mut q = vec![Complex64::new(0.0, 0.0); PAIRS * valid];
    for tx in 0..ELEMENTS_PER_ARRAY {
        for rx in 0..ELEMENTS_PER_ARRAY {
            let pair = tx * ELEMENTS_PER_ARRAY + rx;
            let delay =
                (distance(geometry.tx_elements_m[tx]) + distance(geometry.rx_elements_m[rx])) / SPEED_OF_LIGHT_M_S;
            for (i, f) in frequencies.iter().enumerate() {
                let phase = 2.0 * std::f64::consts::PI * (numerology.carrier_hz + f) * delay;
                q[pair * valid + i] = spectra[pair * valid + i] * Complex64::from_polar(1.0, phase);
            }
        }
    }
    let spacing = numerology.subcarrier_spacing_hz();
    let mut lag = Complex64::new(0.0, 0.0);
    for pair_q in q.chunks_exact(valid) {
        for i in 0..valid - 1 {
            // Adjacent subcarriers only (not across the empty DC bin).
            if (frequencies[i + 1] - frequencies[i] - spacing).abs() < 1e-3 * spacing {
                lag += pair_q[i + 1] * pair_q[i].conj();
            }
        }
    }
    let tx_rx_delay_s = -lag.arg() / (2.0 * std::f64::consts::PI * spacing);
    let ramp: Vec<Complex64> = frequencies
        .iter()
        .map(|f| Complex64::from_polar(1.0, 2.0 * std::f64::consts::PI * f * tx_rx_delay_s))
        .collect();
    let gains: Vec<Complex64> = q
        .chunks_exact(valid)
        .map(|pair_q| pair_q.iter().zip(&ramp).map(|(q, r)| q * r).sum::<Complex64>() / valid as f64)
        .collect();
    let (mut residual, mut fitted) = (0.0, 0.0);
    for (pair_q, c) in q.chunks_exact(valid).zip(&gains) {
        for (q, r) in pair_q.iter().zip(&ramp) {
            residual += (q * r - c).norm_sqr();
            fitted += c.norm_sqr();
        }
    }
    let rms_pair_gain = (gains.iter().map(|c| c.norm_sqr()).sum::<f64>() / PAIRS as f64).sqrt();
    let largest = gains.iter().map(|c| c.norm()).fold(0.0, f64::max);
    let smallest = gains.iter().map(|c| c.norm()).fold(f64::INFINITY, f64::min);
    ReflectorFit {
        tx_rx_delay_s,
        pair_gain: gains
            .iter()
            .map(|c| {
                let w = rms_pair_gain / c;
                Complex32::new(w.re as f32, w.im as f32)
            })
            .collect(),
        rms_pair_gain,
        residual_db: 10.0 * (residual / fitted.max(f64::MIN_POSITIVE)).log10(),
        gain_spread_db: 20.0 * (largest / smallest).log10(),
    }
}

/// Why a capture does not make a calibration. The daemon writes no file then.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CalibrationRefusal {
    #[error("--calibration-frames {frames}: a calibration needs at least 2 frames to tell the signal from the noise")]
    TooFewFrames { frames: u32 },
    #[error(
        "the background's Tx->Rx leakage is {median_db:.1} dB over its noise in the median pair, below the \
         {MIN_PAIR_POWER_OVER_NOISE_DB} dB of any working board (RF off, or a broken chain?)"
    )]
    BackgroundBelowNoise { median_db: f64 },
    #[error(
        "{problem}. Is the reflector at {position_m:?} m, alone in front of the array, and the background of this \
         board passed with --background?"
    )]
    Reflector { problem: ReflectorProblem, position_m: [f64; 3] },
}

/// What is wrong with a reflector measurement.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ReflectorProblem {
    #[error("the reflector is {over_noise_db:.1} dB over the noise, below {MIN_REFLECTOR_OVER_NOISE_DB} dB")]
    BelowNoise { over_noise_db: f64 },
    #[error(
        "the reflector model explains the measurement poorly (residual {residual_db:.1} dB, limit \
         {MAX_FIT_RESIDUAL_DB} dB)"
    )]
    PoorFit { residual_db: f64 },
    #[error(
        "the fitted Tx->Rx delay {:.2} ns is outside the {:.0} to {:.0} ns a board can have (the fit locked on \
         something else than the reflector, e.g. the leakage)",
        delay_s * 1e9,
        TX_RX_DELAY_RANGE_S.0 * 1e9,
        TX_RX_DELAY_RANGE_S.1 * 1e9
    )]
    DelayOutOfRange { delay_s: f64 },
}

/// A background measurement: the mean channel of an empty scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Background {
    /// `[pair * valid + i]`, as `CalibrationTable::background`.
    pub spectrum: Vec<Complex32>,
    pub frames: u32,
    /// The median pair's Tx->Rx leakage over one frame's noise averaged over the frames, dB.
    pub leakage_over_noise_db: f64,
    /// The mean |B|^2 over pairs and subcarriers, dB.
    pub mean_power_db: f64,
}

/// The background of the empty scene `spectra` measured; refused below
/// [`MIN_PAIR_POWER_OVER_NOISE_DB`] in the median pair (measured with RF off or a broken chain).
pub fn measure_background(spectra: &PairSpectra) -> Result<Background, CalibrationRefusal> {
    let noise = spectra.noise_power().ok_or(CalibrationRefusal::TooFewFrames { frames: spectra.frames() })?;
    let mean = spectra.mean();
    let valid = spectra.valid_bins.len();
    let frames_averaged = spectra.frames() as f64;
    let mut leakage_over_noise: Vec<f64> = mean
        .chunks_exact(valid)
        .zip(&noise)
        .map(|(h, &noise)| {
            let power = h.iter().map(|v| v.norm_sqr()).sum::<f64>() / valid as f64;
            10.0 * (power / (noise / frames_averaged).max(f64::MIN_POSITIVE)).log10()
        })
        .collect();
    let median_db = median(&mut leakage_over_noise);
    if median_db < MIN_PAIR_POWER_OVER_NOISE_DB {
        return Err(CalibrationRefusal::BackgroundBelowNoise { median_db });
    }
    let power: f64 = mean.iter().map(|h| h.norm_sqr()).sum::<f64>() / mean.len() as f64;
    Ok(Background {
        spectrum: mean.iter().map(|h| Complex32::new(h.re as f32, h.im as f32)).collect(),
        frames: spectra.frames(),
        leakage_over_noise_db: median_db,
        mean_power_db: 10.0 * power.log10(),
    })
}

/// A reflector measurement that passed its checks.
#[derive(Debug, Clone, PartialEq)]
pub struct ReflectorMeasurement {
    pub fit: ReflectorFit,
    /// The reflector over the noise of its fitted pair gains, dB.
    pub over_noise_db: f64,
    pub frames: u32,
}

/// The pair gains and Tx->Rx delay of a reflector whose phase centre is at `position_m`,
/// measured as `spectra` with `background` (an earlier background step) removed; refused when
/// the reflector is below [`MIN_REFLECTOR_OVER_NOISE_DB`], the model leaves more than
/// [`MAX_FIT_RESIDUAL_DB`] unexplained, or the delay is outside [`TX_RX_DELAY_RANGE_S`].
pub fn measure_reflector(
    spectra: &PairSpectra,
    background: Option<&[Complex32]>,
    numerology: &OfdmNumerology,
    geometry: &ArrayGeometry,
    position_m: [f64; 3],
) -> Result<ReflectorMeasurement, CalibrationRefusal> {
    let mut noise = spectra.noise_power().ok_or(CalibrationRefusal::TooFewFrames { frames: spectra.frames() })?;
    let mut mean = spectra.mean();
    if let Some(background) = background {
        for (h, b) in mean.iter_mut().zip(background) {
            *h -= Complex64::new(b.re as f64, b.im as f64);
        }
    }
    let fit = fit_reflector(&mean, numerology, geometry, position_m);
    let averaged = spectra.frames() as f64 * numerology.valid_subcarriers as f64;
    let gain_noise_db = 10.0 * (median(&mut noise) / averaged).max(f64::MIN_POSITIVE).log10();
    let over_noise_db = 20.0 * fit.rms_pair_gain.max(f64::MIN_POSITIVE).log10() - gain_noise_db;
    let problem = if over_noise_db < MIN_REFLECTOR_OVER_NOISE_DB {
        Some(ReflectorProblem::BelowNoise { over_noise_db })
    } else if fit.residual_db > MAX_FIT_RESIDUAL_DB {
        Some(ReflectorProblem::PoorFit { residual_db: fit.residual_db })
    } else if !(TX_RX_DELAY_RANGE_S.0..=TX_RX_DELAY_RANGE_S.1).contains(&fit.tx_rx_delay_s) {
        Some(ReflectorProblem::DelayOutOfRange { delay_s: fit.tx_rx_delay_s })
    } else {
        None
    };
    if let Some(problem) = problem {
        return Err(CalibrationRefusal::Reflector { problem, position_m });
    }
    Ok(ReflectorMeasurement { fit, over_noise_db, frames: spectra.frames() })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic standard normal sequence (xorshift, Box-Muller).
    struct Gaussian(u64);

    impl Gaussian {
        fn uniform(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            ((self.0 >> 11) as f64 + 1.0) / (1u64 << 53) as f64
        }

        fn sample(&mut self) -> f64 {
            (-2.0 * self.uniform().ln()).sqrt() * (2.0 * std::f64::consts::PI * self.uniform()).cos()
        }
    }

    fn geometry(numerology: &OfdmNumerology) -> ArrayGeometry {
        ArrayGeometry::default_for_wavelength(numerology.wavelength_m())
    }

    /// The module's model of a reflector at `position_m` seen with Tx->Rx delay `delay_s` and
    /// pair gains `gains`: `[pair * valid + i]`.
    fn reflector_spectra(
        numerology: &OfdmNumerology,
        position_m: [f64; 3],
        delay_s: f64,
        gains: &[Complex64],
    ) -> Vec<Complex64> {
        let geometry = geometry(numerology);
        let distance = |a: [f64; 3]| (0..3).map(|k| (a[k] - position_m[k]).powi(2)).sum::<f64>().sqrt();
        let mut h = Vec::with_capacity(PAIRS * numerology.valid_subcarriers);
        for tx in 0..ELEMENTS_PER_ARRAY {
            for rx in 0..ELEMENTS_PER_ARRAY {
                let path =
                    (distance(geometry.tx_elements_m[tx]) + distance(geometry.rx_elements_m[rx])) / SPEED_OF_LIGHT_M_S;
                for i in 0..numerology.valid_subcarriers {
                    let f = numerology.subcarrier_baseband_hz(i);
                    let phase = -2.0 * std::f64::consts::PI * (f * delay_s + (numerology.carrier_hz + f) * path);
                    h.push(gains[tx * ELEMENTS_PER_ARRAY + rx] * Complex64::from_polar(1.0, phase));
                }
            }
        }
        h
    }

    /// Pair gains with a 6 dB amplitude spread and random phases.
    fn pair_gains(noise: &mut Gaussian) -> Vec<Complex64> {
        (0..PAIRS)
            .map(|p| Complex64::from_polar(1.0 + (p % 7) as f64 / 6.0, 2.0 * std::f64::consts::PI * noise.uniform()))
            .collect()
    }

    /// One one-hot Rx burst (int16 I/Q, cyclic prefixes included) whose pair p sees
    /// `scale * h[p]` plus white noise of `noise_rms` per sample and rail.
    fn one_hot_burst(
        numerology: &OfdmNumerology,
        h: &[Complex64],
        scale: f64,
        noise_rms: f64,
        noise: &mut Gaussian,
    ) -> Vec<u8> {
        let n = numerology.fft_size;
        let valid = numerology.valid_subcarriers;
        let waveform = SensingWaveform::fill_pattern(numerology);
        let ifft = FftPlanner::<f64>::new().plan_fft_inverse(n);
        let mut burst = Vec::with_capacity(numerology.frame_samples() * 4);
        let mut symbol = vec![Complex64::new(0.0, 0.0); n];
        for s in 0..numerology.symbols_per_frame {
            let (tx, rx) = FrameSchedule::OneHot.pair_of_symbol(s).unwrap();
            let pair = tx * ELEMENTS_PER_ARRAY + rx;
            symbol.fill(Complex64::new(0.0, 0.0));
            for ((&bin, x), h) in numerology.valid_bins().iter().zip(waveform.symbol(s)).zip(&h[pair * valid..]) {
                symbol[bin] = Complex64::new(x.re as f64, x.im as f64) * h * scale / n as f64;
            }
            ifft.process(&mut symbol);
            let cyclic_prefix = &symbol[n - numerology.cyclic_prefix..];
            for v in cyclic_prefix.iter().chain(&symbol) {
                for rail in [v.re, v.im] {
                    let sample = (rail + noise_rms * noise.sample()).round();
                    assert!(sample.abs() < i16::MAX as f64, "the test burst clips");
                    burst.extend_from_slice(&(sample as i16).to_le_bytes());
                }
            }
        }
        burst
    }

    fn captured(numerology: &OfdmNumerology, h: &[Complex64], scale: f64, frames: u32) -> PairSpectra {
        let mut noise = Gaussian(0x2545_f491_4f6c_dd1d);
        let mut spectra = PairSpectra::new(numerology, &SensingWaveform::fill_pattern(numerology));
        for _ in 0..frames {
            spectra.add_frame(&one_hot_burst(numerology, h, scale, NOISE_RMS, &mut noise));
        }
        spectra
    }

    /// Receiver noise per sample and rail, LSB.
    const NOISE_RMS: f64 = 20.0;

    #[test]
    fn the_fit_recovers_the_delay_and_equalises_the_gains_of_a_modelled_reflector() {
        let numerology = OfdmNumerology::default();
        let position_m = [0.3, 2.5, -0.2];
        let gains = pair_gains(&mut Gaussian(7));
        let spectra = reflector_spectra(&numerology, position_m, 3.3e-9, &gains);
        let fit = fit_reflector(&spectra, &numerology, &geometry(&numerology), position_m);
        assert!((fit.tx_rx_delay_s - 3.3e-9).abs() < 1e-15, "{} s", fit.tx_rx_delay_s);
        assert!(fit.residual_db < -100.0, "{} dB", fit.residual_db);
        let rms = (gains.iter().map(|c| c.norm_sqr()).sum::<f64>() / PAIRS as f64).sqrt();
        assert!((fit.rms_pair_gain - rms).abs() < 1e-9 * rms);
        assert!((fit.gain_spread_db - 20.0 * 2f64.log10()).abs() < 1e-9, "{} dB", fit.gain_spread_db);
        for (w, c) in fit.pair_gain.iter().zip(&gains) {
            let equalised = Complex64::new(w.re as f64, w.im as f64) * c;
            assert!((equalised - rms).norm() < 1e-6 * rms, "w_p c_p = {equalised}, expected {rms}");
        }
    }

    #[test]
    fn pair_spectra_measure_y_over_x_per_pair_and_one_frames_noise() {
        let numerology = OfdmNumerology::default();
        let valid = numerology.valid_subcarriers;
        let gains = pair_gains(&mut Gaussian(11));
        let h = reflector_spectra(&numerology, [0.0, 1.5, 0.0], 2e-9, &gains);
        let scale = 40.0;
        let frames = 6;
        let spectra = captured(&numerology, &h, scale, frames);
        assert_eq!(spectra.frames(), frames);
        // Per bin, one frame's noise is fft_size x the per-sample power over |X|^2.
        let waveform = SensingWaveform::fill_pattern(&numerology);
        let noise = spectra.noise_power().unwrap();
        let mean = spectra.mean();
        for s in [0, 17, 255] {
            let (tx, rx) = FrameSchedule::OneHot.pair_of_symbol(s).unwrap();
            let pair = tx * ELEMENTS_PER_ARRAY + rx;
            let inverse_x_power =
                waveform.symbol(s).iter().map(|x| 1.0 / x.norm_sqr() as f64).sum::<f64>() / valid as f64;
            let expected_noise = numerology.fft_size as f64 * 2.0 * NOISE_RMS.powi(2) * inverse_x_power;
            assert!(
                (noise[pair] / expected_noise - 1.0).abs() < 0.1,
                "pair {pair}: {} vs {expected_noise}",
                noise[pair]
            );
            // The mean deviates from scale x H by the noise of `frames` frames.
            let error: f64 =
                (0..valid).map(|i| (mean[pair * valid + i] - h[pair * valid + i] * scale).norm_sqr()).sum();
            let expected_error = expected_noise * valid as f64 / frames as f64;
            assert!(error < 1.5 * expected_error, "pair {pair}: error {error} vs noise {expected_error}");
        }
    }

    #[test]
    fn a_background_below_the_noise_of_a_working_board_is_refused_and_one_above_is_kept() {
        let numerology = OfdmNumerology::default();
        let leakage = vec![Complex64::new(1.0, -0.5); PAIRS * numerology.valid_subcarriers];
        let rf_off = captured(&numerology, &leakage, 0.0, 4);
        match measure_background(&rf_off) {
            Err(CalibrationRefusal::BackgroundBelowNoise { median_db }) => {
                assert!(median_db < 3.0, "noise alone stands {median_db} dB over its noise")
            }
            other => panic!("noise alone is refused: {other:?}"),
        }
        // One frame's noise (fft_size x the per-sample power over |X|^2), averaged over 4 frames,
        // against the leakage's power 1.25 scale^2:
        let scale = 1e4;
        let waveform = SensingWaveform::fill_pattern(&numerology);
        let inverse_x_power = (0..numerology.symbols_per_frame)
            .flat_map(|s| waveform.symbol(s).iter().map(|x| 1.0 / x.norm_sqr() as f64))
            .sum::<f64>()
            / (numerology.symbols_per_frame * numerology.valid_subcarriers) as f64;
        let one_frame_noise = numerology.fft_size as f64 * 2.0 * NOISE_RMS.powi(2) * inverse_x_power;
        let expected_db = 10.0 * (1.25 * scale * scale / (one_frame_noise / 4.0)).log10();
        assert!(expected_db > MIN_PAIR_POWER_OVER_NOISE_DB + 5.0, "{expected_db} dB");
        let background = measure_background(&captured(&numerology, &leakage, scale, 4));
        let error = background.as_ref().err().map(|e| e.to_string());
        let background = background.unwrap_or_else(|_| panic!("{error:?} (expected {expected_db:.1} dB)"));
        assert!(
            (background.leakage_over_noise_db - expected_db).abs() < 1.0,
            "{} dB",
            background.leakage_over_noise_db
        );
        assert_eq!(background.frames, 4);
        assert_eq!(background.spectrum.len(), leakage.len());
    }

    /// The limit `proto/CALIBRATION.md` documents: a reflector elsewhere than declared passes
    /// every check, its two-way path error taken into the delay (and into the pair phases).
    #[test]
    fn a_reflector_declared_at_the_wrong_position_is_not_caught() {
        let numerology = OfdmNumerology::default();
        let geometry = geometry(&numerology);
        let (actual_m, declared_m) = ([1.0, 1.0, 0.5], [0.0, 2.0, 0.0]);
        let gains = pair_gains(&mut Gaussian(3));
        let reflector = reflector_spectra(&numerology, actual_m, 4e-9, &gains);
        let spectra = captured(&numerology, &reflector, 2000.0, 4);
        let measured = measure_reflector(&spectra, None, &numerology, &geometry, declared_m)
            .expect("no check sees the position error");
        let norm = |p: [f64; 3]| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        let absorbed_s = 4e-9 - 2.0 * (norm(declared_m) - norm(actual_m)) / SPEED_OF_LIGHT_M_S;
        assert!(
            (measured.fit.tx_rx_delay_s - absorbed_s).abs() < 0.1e-9,
            "delay {} s, expected {absorbed_s} s",
            measured.fit.tx_rx_delay_s
        );
        assert!(measured.fit.residual_db < MAX_FIT_RESIDUAL_DB, "{} dB", measured.fit.residual_db);
    }

    #[test]
    fn a_reflector_measurement_is_refused_naming_the_problem() {
        let numerology = OfdmNumerology::default();
        let position_m = [0.0, 2.0, 0.0];
        let gains = pair_gains(&mut Gaussian(3));
        let geometry = geometry(&numerology);
        let reflector = reflector_spectra(&numerology, position_m, 4e-9, &gains);
        let measured =
            measure_reflector(&captured(&numerology, &reflector, 2000.0, 4), None, &numerology, &geometry, position_m)
                .expect("a reflector well above the noise");
        assert!((measured.fit.tx_rx_delay_s - 4e-9).abs() < 0.05e-9, "{} s", measured.fit.tx_rx_delay_s);

        let refusal = |h: &[Complex64], scale: f64| {
            measure_reflector(&captured(&numerology, h, scale, 4), None, &numerology, &geometry, position_m)
                .unwrap_err()
        };
        let problem = |refusal: CalibrationRefusal| match refusal {
            CalibrationRefusal::Reflector { problem, position_m: at } => {
                assert_eq!(at, position_m);
                problem
            }
            other => panic!("{other:?}"),
        };
        assert!(matches!(problem(refusal(&reflector, 0.0)), ReflectorProblem::BelowNoise { .. }));
        // A second reflector as strong, 1.5 m farther and off to the side: no single reflector
        // explains both.
        let second = reflector_spectra(&numerology, [1.0, 3.3, 0.5], 4e-9, &gains);
        let two: Vec<Complex64> = reflector.iter().zip(&second).map(|(a, b)| a + b).collect();
        assert!(matches!(problem(refusal(&two, 2000.0)), ReflectorProblem::PoorFit { .. }));
        let early = reflector_spectra(&numerology, position_m, -20e-9, &gains);
        let refused = refusal(&early, 2000.0);
        assert!(refused.to_string().contains("ns is outside the -1 to 100 ns"), "{refused}");
        match problem(refused) {
            ReflectorProblem::DelayOutOfRange { delay_s } => assert!((delay_s + 20e-9).abs() < 0.05e-9, "{delay_s} s"),
            other => panic!("{other:?}"),
        }
    }
}
