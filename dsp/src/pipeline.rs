//! One frame from Rx burst to radio-frame cells: CIR extraction then beamforming.

use std::mem::MaybeUninit;

use nalgebra::DMatrix;
use rascene_proto::calibration::CalibrationTable;
use rascene_proto::geometry::ArrayGeometry;
use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::schedule::FrameSchedule;

use crate::beamformer::{Beamformer, FrameStatistics, VirtualArray};
use crate::cir::CirExtractor;
use crate::grid::Grid;
use crate::tx::SensingWaveform;
use crate::window::RangeWindow;

/// Operations per frame ([`Pipeline::arithmetic_per_frame`]); FFTs counted as 5 N log2 N.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arithmetic {
    pub forward_ffts: usize,
    pub inverse_ffts: usize,
    pub inverse_fft_size: usize,
    pub fft_flops: f64,
    pub equalisation_flops: f64,
    pub beamforming_flops: f64,
    /// Square roots (one per cell).
    pub magnitudes: usize,
}

pub struct Pipeline {
    grid: Grid,
    cir: CirExtractor,
    /// What the CIR extraction is built from, to rebuild it with a new calibration.
    cir_setup: CirSetup,
    beamformer: Beamformer,
    virtual_cir: DMatrix<f32>,
}

/// The inputs of [`CirExtractor::new`] besides the grid and the calibration.
struct CirSetup {
    numerology: OfdmNumerology,
    schedule: FrameSchedule,
    waveform: SensingWaveform,
    window: RangeWindow,
    virtual_array: VirtualArray,
    keep_pair_cirs: bool,
}

impl Pipeline {
    pub fn new(
        numerology: &OfdmNumerology,
        schedule: FrameSchedule,
        geometry: &ArrayGeometry,
        waveform: &SensingWaveform,
        window: RangeWindow,
        grid: Grid,
        calibration: Option<&CalibrationTable>,
    ) -> Self {
        let virtual_array = VirtualArray::new(geometry);
        let cir = CirExtractor::new(numerology, schedule, waveform, window, &virtual_array, &grid, calibration);
        let beamformer = Beamformer::new(&grid, &virtual_array, numerology.wavelength_m());
        let virtual_cir = beamformer.input_matrix();
        let cir_setup = CirSetup {
            numerology: numerology.clone(),
            schedule,
            waveform: waveform.clone(),
            window,
            virtual_array,
            keep_pair_cirs: false,
        };
        Pipeline { grid, cir, cir_setup, beamformer, virtual_cir }
    }

    /// Rebuilds the CIR extraction with `calibration` (a reload: allocates, takes a few ms, and
    /// applies from the next frame).
    pub fn recalibrate(&mut self, calibration: Option<&CalibrationTable>) {
        let s = &self.cir_setup;
        self.cir = CirExtractor::new(
            &s.numerology,
            s.schedule,
            &s.waveform,
            s.window,
            &s.virtual_array,
            &self.grid,
            calibration,
        );
        if s.keep_pair_cirs {
            self.cir.keep_pair_cirs();
        }
    }

    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    /// The X the fill pattern sends (symbols x valid subcarriers), what a frame without payload
    /// is divided by: [`SensingWaveform::sent`] of the pipeline's waveform.
    pub fn fill_pattern_x(&self) -> &[rascene_proto::Complex32] {
        self.cir_setup.waveform.sent()
    }

    pub fn cells(&self) -> usize {
        self.beamformer.cells()
    }

    /// The arithmetic of one frame, for comparison with a machine's floor.
    pub fn arithmetic_per_frame(&self) -> Arithmetic {
        let count = self.cir.transforms_per_frame();
        let fft_flops =
            |(transforms, size): (usize, usize)| transforms as f64 * 5.0 * size as f64 * (size as f64).log2();
        Arithmetic {
            forward_ffts: count.forward.0,
            inverse_ffts: count.inverse.0,
            inverse_fft_size: count.inverse.1,
            fft_flops: fft_flops(count.forward) + fft_flops(count.inverse),
            // A complex multiply (6) and an addition into the virtual element (2).
            equalisation_flops: 8.0 * count.equalised as f64,
            beamforming_flops: self.beamformer.flops_per_frame(),
            magnitudes: self.cells(),
        }
    }

    /// Keeps every pair's CIR of each frame ([`Self::pair_cirs`], for `<prefix>/cir`).
    pub fn keep_pair_cirs(&mut self) {
        self.cir_setup.keep_pair_cirs = true;
        self.cir.keep_pair_cirs();
    }

    /// The last frame's per-pair CIRs (`[pair * n_range + bin]`, pair = tx * 16 + rx), when kept.
    pub fn pair_cirs(&self) -> Option<&[rascene_proto::Complex32]> {
        self.cir.pair_cirs()
    }

    /// Processes one frame burst that sent the fill pattern into `out` (every cell written).
    pub fn process(&mut self, rx: &[u8], out: &mut [MaybeUninit<f32>]) -> FrameStatistics {
        self.process_sent(rx, None, out)
    }

    /// [`Pipeline::process`] for a frame that sent `sent` (symbols x valid subcarriers, the X
    /// its int16 samples carried: payload), or the fill pattern with `None`.
    pub fn process_sent(
        &mut self,
        rx: &[u8],
        sent: Option<&[rascene_proto::Complex32]>,
        out: &mut [MaybeUninit<f32>],
    ) -> FrameStatistics {
        self.cir.set_sent(sent);
        self.cir.process(rx, &mut self.virtual_cir);
        self.beamformer.form(&self.virtual_cir, out)
    }
}

#[cfg(test)]
mod tests {
    //! The pipeline against an independent, direct evaluation of Eq. (3) on a small grid, on a
    //! burst synthesised here from exact per-pair delays (not by the simulator).
    use super::*;
    use crate::grid::GridConfig;
    use rascene_proto::geometry::{direction, spherical};
    use rascene_proto::schedule::Decoding;
    use rascene_proto::{Complex64, SPEED_OF_LIGHT_M_S};
    use rustfft::FftPlanner;

    struct Setup {
        numerology: OfdmNumerology,
        geometry: ArrayGeometry,
        waveform: SensingWaveform,
    }

    fn setup() -> Setup {
        let numerology = OfdmNumerology::default();
        let geometry = ArrayGeometry::default_for_wavelength(numerology.wavelength_m());
        let waveform = SensingWaveform::fill_pattern(&numerology);
        Setup { numerology, geometry, waveform }
    }

    /// The Rx burst of point targets (position, amplitude) with exact two-way delays per pair.
    fn synthesise(s: &Setup, targets: &[([f64; 3], f64)]) -> Vec<u8> {
        quantise(&burst_samples(s, FrameSchedule::OneHot, &pair_spectra(s, targets)), 30.0)
    }

    /// Per pair (tx * 16 + rx) and valid subcarrier: the channel of the targets.
    fn pair_spectra(s: &Setup, targets: &[([f64; 3], f64)]) -> Vec<Vec<Complex64>> {
        let n = &s.numerology;
        let mut spectra = Vec::with_capacity(256);
        for tx in 0..16 {
            for rx in 0..16 {
                let (pt, pr) = (s.geometry.tx_elements_m[tx], s.geometry.rx_elements_m[rx]);
                spectra.push(
                    (0..n.valid_subcarriers)
                        .map(|i| {
                            let f = n.carrier_hz + n.subcarrier_baseband_hz(i);
                            let mut h = Complex64::new(0.0, 0.0);
                            for (p, amp) in targets {
                                let d = |e: [f64; 3]| {
                                    ((p[0] - e[0]).powi(2) + (p[1] - e[1]).powi(2) + (p[2] - e[2]).powi(2)).sqrt()
                                };
                                let tau = (d(pt) + d(pr)) / SPEED_OF_LIGHT_M_S;
                                h += Complex64::from_polar(*amp, -2.0 * std::f64::consts::PI * f * tau);
                            }
                            h
                        })
                        .collect(),
                );
            }
        }
        spectra
    }

    /// The received samples (CP included) of every symbol of `schedule` through `spectra`.
    fn burst_samples(s: &Setup, schedule: FrameSchedule, spectra: &[Vec<Complex64>]) -> Vec<Complex64> {
        let n = &s.numerology;
        let ifft = FftPlanner::<f64>::new().plan_fft_inverse(n.fft_size);
        let mut out = Vec::with_capacity(n.frame_samples());
        let decoding = schedule.decoding();
        for sym in 0..n.symbols_per_frame {
            let mut spec = vec![Complex64::new(0.0, 0.0); n.fft_size];
            for (i, x) in s.waveform.symbol(sym).iter().enumerate() {
                let h = match &decoding {
                    Decoding::OnePairPerSymbol => {
                        let (tx, rx) = schedule.pair_of_symbol(sym).unwrap();
                        spectra[tx * 16 + rx][i]
                    }
                    Decoding::Coded { tx_codes, rx_codes } => (0..256)
                        .map(|pair| {
                            spectra[pair][i] * (tx_codes[sym / 16][pair / 16] * rx_codes[sym % 16][pair % 16]) as f64
                        })
                        .sum(),
                };
                spec[n.fft_bin(i)] = h * Complex64::new(x.re as f64, x.im as f64);
            }
            ifft.process(&mut spec);
            out.extend_from_slice(&spec[n.fft_size - n.cyclic_prefix..]);
            out.extend_from_slice(&spec);
        }
        out
    }

    /// int16 I/Q bytes of `samples` times `scale`.
    fn quantise(samples: &[Complex64], scale: f64) -> Vec<u8> {
        let mut out = Vec::with_capacity(samples.len() * 4);
        for v in samples.iter().map(|v| v * scale) {
            out.extend_from_slice(&(v.re.round() as i16).to_le_bytes());
            out.extend_from_slice(&(v.im.round() as i16).to_le_bytes());
        }
        out
    }

    fn run(s: &Setup, grid: GridConfig, burst: &[u8]) -> (Grid, Vec<f32>) {
        run_schedule(s, FrameSchedule::OneHot, grid, burst)
    }

    fn run_schedule(s: &Setup, schedule: FrameSchedule, grid: GridConfig, burst: &[u8]) -> (Grid, Vec<f32>) {
        run_calibrated(s, schedule, grid, burst, None)
    }

    fn run_calibrated(
        s: &Setup,
        schedule: FrameSchedule,
        grid: GridConfig,
        burst: &[u8],
        calibration: Option<&CalibrationTable>,
    ) -> (Grid, Vec<f32>) {
        let grid = grid.resolve(&s.numerology).unwrap();
        let mut p = Pipeline::new(
            &s.numerology,
            schedule,
            &s.geometry,
            &s.waveform,
            RangeWindow::Hann,
            grid.clone(),
            calibration,
        );
        let mut out = vec![std::mem::MaybeUninit::new(f32::NAN); p.cells()];
        p.process(burst, &mut out);
        // SAFETY: MaybeUninit<f32> and f32 share their layout, and every element was initialised above.
        let out: Vec<f32> = out.into_iter().map(|c| unsafe { c.assume_init() }).collect();
        (grid, out)
    }

    /// A frame whose symbols carry 16-QAM payload, processed with its own sent X, gives the
    /// fill frame's radio frame; divided by the fill pattern's X instead it is noise.
    #[test]
    fn a_frame_carrying_payload_is_divided_by_its_own_x() {
        let fill = setup();
        let n = &fill.numerology;
        let mut state = 0x1234_5678_9ABC_DEF0u64;
        let layout = rascene_proto::payload::SymbolLayout::new(n).unwrap();
        let mut mapped = vec![rascene_proto::Complex32::new(0.0, 0.0); n.symbols_per_frame * n.valid_subcarriers];
        let mut bytes = vec![0u8; layout.bytes_per_symbol(rascene_proto::payload::Modulation::Qam16)];
        for x in mapped.chunks_exact_mut(n.valid_subcarriers) {
            for b in bytes.iter_mut() {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                *b = state as u8;
            }
            layout.map_symbol(&bytes, rascene_proto::payload::Modulation::Qam16, x);
        }
        let payload = Setup {
            numerology: n.clone(),
            geometry: fill.geometry.clone(),
            waveform: SensingWaveform::from_mapped(n, &mapped),
        };
        let targets = [(spherical_point(4.0, 15.0, -5.0), 1.0)];
        let spectra = pair_spectra(&fill, &targets);
        let fill_burst = quantise(&burst_samples(&fill, FrameSchedule::OneHot, &spectra), 30.0);
        let payload_burst = quantise(&burst_samples(&payload, FrameSchedule::OneHot, &spectra), 30.0);
        let grid = GridConfig::default().resolve(n).unwrap();
        let mut p =
            Pipeline::new(n, FrameSchedule::OneHot, &fill.geometry, &fill.waveform, RangeWindow::Hann, grid, None);
        let mut out = vec![std::mem::MaybeUninit::new(f32::NAN); p.cells()];
        let mut frame = |p: &mut Pipeline, burst: &[u8], sent: Option<&[rascene_proto::Complex32]>| -> Vec<f32> {
            p.process_sent(burst, sent, &mut out);
            // SAFETY: MaybeUninit<f32> and f32 share their layout, and process_sent writes every cell.
            out.iter().map(|c| unsafe { c.assume_init() }).collect()
        };
        let reference = frame(&mut p, &fill_burst, None);
        let with_payload = frame(&mut p, &payload_burst, Some(payload.waveform.sent()));
        let wrong_x = frame(&mut p, &payload_burst, None);
        let again = frame(&mut p, &fill_burst, None);
        let peak = reference[argmax(&reference)];
        let max_error = |a: &[f32]| a.iter().zip(&reference).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max) / peak;
        // The payload's int16 rounding differs from the fill's: a few 1e-4 of the peak.
        assert!(max_error(&with_payload) < 2e-3, "payload frame vs fill frame: {}", max_error(&with_payload));
        assert_eq!(argmax(&with_payload), argmax(&reference));
        assert!(max_error(&wrong_x) > 0.3, "dividing by the wrong X: {}", max_error(&wrong_x));
        assert_eq!(again, reference, "back to the fill pattern, bit for bit");
    }

    fn spherical_point(range_m: f64, azimuth_deg: f64, elevation_deg: f64) -> [f64; 3] {
        let u = direction(azimuth_deg.to_radians(), elevation_deg.to_radians());
        [range_m * u[0], range_m * u[1], range_m * u[2]]
    }

    fn argmax(v: &[f32]) -> usize {
        v.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).unwrap().0
    }

    #[test]
    fn point_target_lands_in_its_cell() {
        let s = setup();
        let u = direction(20f64.to_radians(), 10f64.to_radians());
        let target = [3.0 * u[0], 3.0 * u[1], 3.0 * u[2]];
        let burst = synthesise(&s, &[(target, 200.0)]);
        let (grid, out) = run(&s, GridConfig::default(), &burst);
        let i = argmax(&out);
        let (r, e, a) = (i / grid.angles(), (i / grid.n_azimuth) % grid.n_elevation, i % grid.n_azimuth);
        let range = grid.range_start_m() + r as f64 * grid.range_step_m;
        assert!((range - 3.0).abs() <= grid.range_step_m, "range {range}");
        assert!((grid.azimuth_deg(a) - 20.0).abs() <= 1.0, "azimuth {}", grid.azimuth_deg(a));
        assert!((grid.elevation_deg(e) - 10.0).abs() <= 1.0, "elevation {}", grid.elevation_deg(e));
        let (r_true, _, _) = spherical(target);
        assert!((r_true - 3.0).abs() < 1e-12);
    }

    #[test]
    fn matches_direct_evaluation_of_eq3() {
        for zero_padding in [1, 4] {
            check_against_direct_eq3(zero_padding);
        }
    }

    fn check_against_direct_eq3(zero_padding: u32) {
        let s = setup();
        let targets = [([0.8, 2.5, -0.4], 150.0), ([-1.2, 4.0, 0.9], 90.0)];
        let burst = synthesise(&s, &targets);
        let small = GridConfig {
            range_zero_padding: zero_padding,
            range_min_m: 2.0,
            range_max_m: 4.5,
            azimuth_min_deg: -30.0,
            azimuth_max_deg: 30.0,
            azimuth_step_deg: 7.5,
            elevation_min_deg: -20.0,
            elevation_max_deg: 20.0,
            elevation_step_deg: 10.0,
        };
        let (grid, out) = run(&s, small, &burst);

        // Direct: per-pair CIR by its own FFTs, then the double sum of Eq. (3) per cell, in f64.
        let n = &s.numerology;
        let mut planner = FftPlanner::<f64>::new();
        let m = grid.ifft_size;
        let (fft, ifft) = (planner.plan_fft_forward(n.fft_size), planner.plan_fft_inverse(m));
        let w = RangeWindow::Hann.coefficients(n.valid_subcarriers);
        let mut cirs = Vec::new();
        for sym in 0..n.symbols_per_frame {
            let start = (sym * n.symbol_len() + n.cyclic_prefix) * 4;
            let mut y: Vec<Complex64> = burst[start..start + n.fft_size * 4]
                .chunks_exact(4)
                .map(|b| {
                    Complex64::new(i16::from_le_bytes([b[0], b[1]]) as f64, i16::from_le_bytes([b[2], b[3]]) as f64)
                })
                .collect();
            fft.process(&mut y);
            let mut h = vec![Complex64::new(0.0, 0.0); m];
            for (i, x) in s.waveform.symbol(sym).iter().enumerate() {
                let x = Complex64::new(x.re as f64, x.im as f64);
                let bin = n.subcarrier_offset(i).rem_euclid(m as i64) as usize;
                h[bin] = y[n.fft_bin(i)] / x * w[i] as f64 / n.valid_subcarriers as f64;
            }
            h[0] = (h[1] + h[m - 1]) / 2.0;
            ifft.process(&mut h);
            cirs.push(h);
        }
        let k = 2.0 * std::f64::consts::PI / n.wavelength_m();
        let mut worst = 0.0f64;
        let peak = out.iter().cloned().fold(0.0f32, f32::max) as f64;
        for r in 0..grid.n_range {
            for e in 0..grid.n_elevation {
                for a in 0..grid.n_azimuth {
                    let u = direction(grid.azimuth_deg(a).to_radians(), grid.elevation_deg(e).to_radians());
                    let mut sum = Complex64::new(0.0, 0.0);
                    for (sym, h) in cirs.iter().enumerate() {
                        let (tx, rx) = FrameSchedule::OneHot.pair_of_symbol(sym).unwrap();
                        let (pt, pr) = (s.geometry.tx_elements_m[tx], s.geometry.rx_elements_m[rx]);
                        let phase = -k * (0..3).map(|c| u[c] * (pt[c] + pr[c])).sum::<f64>();
                        sum += Complex64::from_polar(1.0, phase) * h[grid.first_bin + r];
                    }
                    let got = out[(r * grid.n_elevation + e) * grid.n_azimuth + a] as f64;
                    worst = worst.max((got - sum.norm()).abs() / peak);
                }
            }
        }
        assert!(worst <= 1e-4, "largest error relative to the frame peak: {worst:e}");
    }

    #[test]
    fn hadamard_frame_decodes_to_the_one_hot_frame() {
        let s = setup();
        let spectra = pair_spectra(&s, &[([0.8, 2.5, -0.4], 1.0), ([-1.2, 4.0, 0.9], 0.6)]);
        let one_hot = burst_samples(&s, FrameSchedule::OneHot, &spectra);
        let hadamard = burst_samples(&s, FrameSchedule::Hadamard, &spectra);
        // One scale for both, keeping the coded burst (up to 256 pairs in a sum) inside int16.
        let largest = hadamard.iter().map(|v| v.re.abs().max(v.im.abs())).fold(0.0, f64::max);
        let scale = 20000.0 / largest;
        let (_, want) = run_schedule(&s, FrameSchedule::OneHot, GridConfig::default(), &quantise(&one_hot, scale));
        let (_, got) = run_schedule(&s, FrameSchedule::Hadamard, GridConfig::default(), &quantise(&hadamard, scale));
        let peak = want.iter().cloned().fold(0.0f32, f32::max);
        let worst = want.iter().zip(&got).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max) / peak;
        // Only the int16 rounding of the two bursts differs.
        assert!(worst <= 1e-3, "largest difference relative to the frame peak: {worst:e}");
    }

    #[test]
    fn calibration_undoes_background_pair_gains_and_delay_for_both_schedules() {
        use rascene_proto::calibration::{HAS_BACKGROUND, HAS_PAIR_GAINS};
        let s = setup();
        let n = &s.numerology;
        let truth = pair_spectra(&s, &[([0.8, 2.5, -0.4], 1.0), ([-1.2, 4.0, 0.9], 0.6)]);
        // A board with a leakage 30 dB over the echoes, random pair gains, and no delay (the
        // leakage's residual stays in the grid) or a 2.7 ns one.
        for delay_s in [0.0, 2.7e-9] {
            let mut table = CalibrationTable::empty(n, 256);
            table.flags = HAS_BACKGROUND | HAS_PAIR_GAINS;
            table.tx_rx_delay_s = delay_s;
            let mut measured = truth.clone();
            for (pair, spectrum) in measured.iter_mut().enumerate() {
                let gain = Complex64::from_polar(0.5 + (pair % 7) as f64 * 0.15, pair as f64 * 2.399);
                table.pair_gain[pair] = {
                    let w = 1.0 / gain;
                    rascene_proto::Complex32::new(w.re as f32, w.im as f32)
                };
                for (i, h) in spectrum.iter_mut().enumerate() {
                    let leakage = Complex64::from_polar(30.0, pair as f64 * 0.7 + i as f64 * 1e-3);
                    let ramp =
                        Complex64::from_polar(1.0, -2.0 * std::f64::consts::PI * n.subcarrier_baseband_hz(i) * delay_s);
                    *h = leakage + *h * gain * ramp;
                    table.background.push(rascene_proto::Complex32::new(leakage.re as f32, leakage.im as f32));
                }
            }
            table.validate().unwrap();
            let ideal = burst_samples(&s, FrameSchedule::OneHot, &truth);
            let one_hot = burst_samples(&s, FrameSchedule::OneHot, &measured);
            let hadamard = burst_samples(&s, FrameSchedule::Hadamard, &measured);
            let scale = |b: &[Complex64]| 20000.0 / b.iter().map(|v| v.re.abs().max(v.im.abs())).fold(0.0, f64::max);
            let grid = GridConfig::default();
            let (_, want) = run_schedule(&s, FrameSchedule::OneHot, grid.clone(), &quantise(&ideal, scale(&ideal)));
            let peak = want.iter().cloned().fold(0.0f32, f32::max);
            for (schedule, burst) in [(FrameSchedule::OneHot, &one_hot), (FrameSchedule::Hadamard, &hadamard)] {
                let k = scale(burst);
                let (_, raw) = run_calibrated(&s, schedule, grid.clone(), &quantise(burst, k), None);
                // A measured background is in the pipeline's units, Y / X: the burst's scale times
                // the FFT's gain N.
                let mut measured_table = table.clone();
                for b in &mut measured_table.background {
                    *b *= (k * n.fft_size as f64) as f32;
                }
                let (_, got) = run_calibrated(&s, schedule, grid.clone(), &quantise(burst, k), Some(&measured_table));
                // Same scale as `want`: the bursts were quantised with different factors.
                let ratio = (scale(&ideal) / k) as f32;
                let relative = |cells: &[f32]| {
                    want.iter().zip(cells).map(|(a, b)| (a - b * ratio).abs()).fold(0.0f32, f32::max) / peak
                };
                assert!(relative(&raw) > 0.5, "{schedule:?}: the impairments must matter");
                // int16 rounding of a burst dominated by the leakage (30 dB above the echoes).
                assert!(relative(&got) <= 1e-3, "{schedule:?}, {delay_s} s: {:e} of the peak", relative(&got));
            }
        }
    }

    #[test]
    fn kept_pair_cirs_beamform_to_the_radio_frame_for_both_schedules() {
        let s = setup();
        let n = &s.numerology;
        let spectra = pair_spectra(&s, &[([0.8, 2.5, -0.4], 1.0), ([-1.2, 4.0, 0.9], 0.6)]);
        let grid = GridConfig {
            range_min_m: 2.0,
            range_max_m: 4.5,
            azimuth_step_deg: 10.0,
            elevation_step_deg: 10.0,
            ..GridConfig::default()
        }
        .resolve(n)
        .unwrap();
        let k = 2.0 * std::f64::consts::PI / n.wavelength_m();
        for schedule in [FrameSchedule::OneHot, FrameSchedule::Hadamard] {
            let samples = burst_samples(&s, schedule, &spectra);
            let scale = 20000.0 / samples.iter().map(|v| v.re.abs().max(v.im.abs())).fold(0.0, f64::max);
            let burst = quantise(&samples, scale);
            let mut p = Pipeline::new(n, schedule, &s.geometry, &s.waveform, RangeWindow::Hann, grid.clone(), None);
            p.keep_pair_cirs();
            let mut out = vec![std::mem::MaybeUninit::new(f32::NAN); p.cells()];
            p.process(&burst, &mut out);
            // SAFETY: every cell is initialised above and written by `process`.
            let out: Vec<f32> = out.into_iter().map(|c| unsafe { c.assume_init() }).collect();
            let cirs = p.pair_cirs().expect("kept");
            assert_eq!(cirs.len(), 256 * grid.n_range);
            let peak = out.iter().cloned().fold(0.0f32, f32::max) as f64;
            let mut worst = 0.0f64;
            for r in 0..grid.n_range {
                for e in 0..grid.n_elevation {
                    for a in 0..grid.n_azimuth {
                        let u = direction(grid.azimuth_deg(a).to_radians(), grid.elevation_deg(e).to_radians());
                        let mut sum = Complex64::new(0.0, 0.0);
                        for pair in 0..256 {
                            let (pt, pr) = (s.geometry.tx_elements_m[pair / 16], s.geometry.rx_elements_m[pair % 16]);
                            let phase = -k * (0..3).map(|c| u[c] * (pt[c] + pr[c])).sum::<f64>();
                            let h = cirs[pair * grid.n_range + r];
                            sum += Complex64::from_polar(1.0, phase) * Complex64::new(h.re as f64, h.im as f64);
                        }
                        let got = out[(r * grid.n_elevation + e) * grid.n_azimuth + a] as f64;
                        worst = worst.max((got - sum.norm()).abs() / peak);
                    }
                }
            }
            assert!(worst <= 1e-4, "{schedule:?}: {worst:e} of the peak");
        }
    }

    #[test]
    fn results_are_bit_identical_on_any_thread() {
        // The frame path has no parallel reduction (faer runs sequentially): a pipeline per thread
        // gives every thread the single-thread result bit for bit.
        let s = std::sync::Arc::new(setup());
        let burst = std::sync::Arc::new(synthesise(&s, &[([0.8, 2.5, -0.4], 150.0)]));
        let (_, reference) = run(&s, GridConfig::default(), &burst);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
        let handles: Vec<_> = (0..3)
            .map(|_| {
                let (s, burst) = (s.clone(), burst.clone());
                std::thread::spawn(move || run(&s, GridConfig::default(), &burst).1)
            })
            .collect();
        for h in handles {
            assert_eq!(bits(&h.join().unwrap()), bits(&reference));
        }
    }
}
