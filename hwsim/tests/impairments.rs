//! The hardware impairments, measured through the board's register interface and Rx bursts
//! (and the public phase-noise synthesis), each against the number its physics predicts.

mod common;

use common::{fill_pattern_burst, samples, Rig};
use rascene_hwsim::impairments::{Impairments, PhaseNoiseParams};
use rascene_hwsim::phase_noise::PhaseNoiseSynthesizer;
use rascene_hwsim::{Pacing, PairChannels, PointTarget, RfParams, Scene, SimConfig};
use rascene_proto::geometry::{direction, ArrayGeometry};
use rascene_proto::modulation::TX_RATED_RMS_CODE;
use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::regmap::{core, sivers};
use rascene_proto::{Complex32, Complex64, SPEED_OF_LIGHT_M_S};
use rustfft::FftPlanner;

fn config(impairments: Impairments, scene: Scene) -> SimConfig {
    SimConfig { pacing: Pacing::Fast, rf: RfParams { impairments, ..Default::default() }, ..SimConfig::new(scene) }
}

/// One frame of `tx_burst` (RF on or off) through a board built from `config`: the Rx burst.
fn run_frame(config: SimConfig, tx_burst: &[u8], rf_on: bool) -> Vec<Complex32> {
    let rig = Rig::new(config);
    rig.program_one_hot();
    // One frame is measured: the next frame start, which finds no DMA armed and raises
    // TX_UNDERRUN and RX_OVERFLOW, is put 3.5 s later instead of 100 ms (a loaded machine may
    // take longer than the period to synthesise a frame).
    rig.set_core(core::FRAME_PERIOD, u32::MAX);
    rig.write_tx(tx_burst);
    rig.arm();
    rig.start(rf_on);
    rig.wait_frame();
    assert_eq!(rig.core(core::ERROR), 0);
    samples(&rig.read_rx())
}

fn power_db(x: f64) -> f64 {
    10.0 * x.log10()
}

fn mean_power(s: &[Complex32]) -> f64 {
    s.iter().map(|x| x.norm_sqr() as f64).sum::<f64>() / s.len() as f64
}

fn to64(x: Complex32) -> Complex64 {
    Complex64::new(x.re as f64, x.im as f64)
}

/// The point target of the angle and range tests: 20 dBsm at 3 m, azimuth 20, elevation 10 deg.
fn target() -> PointTarget {
    let u = direction(20f64.to_radians(), 10f64.to_radians());
    PointTarget { position_m: [3.0 * u[0], 3.0 * u[1], 3.0 * u[2]], rcs_dbsm: 20.0 }
}

/// Y(k) / X(k) of every one-hot pair on the valid subcarriers, in channel units (sqrt(W) out per
/// sqrt(W) in), `[pair][subcarrier]`.
fn pair_responses(rx: &[Complex32], tx_burst: &[u8], n: &OfdmNumerology, rf: &RfParams) -> Vec<Vec<Complex64>> {
    let forward = FftPlanner::<f64>::new().plan_fft_forward(n.fft_size);
    let tx = samples(tx_burst);
    let scale = rf.adc_codes_per_sqrt_w() * rf.element_tx_power_w().sqrt() / TX_RATED_RMS_CODE as f64;
    let spectrum = |s: &[Complex32]| {
        let mut x: Vec<Complex64> = s.iter().map(|&v| to64(v)).collect();
        forward.process(&mut x);
        x
    };
    (0..n.symbols_per_frame)
        .map(|s| {
            let body = s * n.symbol_len() + n.cyclic_prefix..(s + 1) * n.symbol_len();
            let (x, y) = (spectrum(&tx[body.clone()]), spectrum(&rx[body]));
            (0..n.valid_subcarriers).map(|i| y[n.fft_bin(i)] / x[n.fft_bin(i)] / scale).collect()
        })
        .collect()
}

/// Zero-padding of the range profiles (range samples per range bin of the N-point IFFT).
const OVERSAMPLING: usize = 8;

/// The beamformed range profile toward `target_m` (Eq. (3) with exact near-field steering): the
/// Hann-windowed CIR of every pair, zero-padded, times exp(+j 2 pi fc tau_ij), summed. Returns
/// |B|^2 per range sample and the range of one sample, m.
fn beamformed_profile(
    responses: &[Vec<Complex64>],
    n: &OfdmNumerology,
    geometry: &ArrayGeometry,
    target_m: [f64; 3],
) -> (Vec<f64>, f64) {
    let padded = n.fft_size * OVERSAMPLING;
    let inverse = FftPlanner::<f64>::new().plan_fft_inverse(padded);
    let v = n.valid_subcarriers;
    let hann: Vec<f64> =
        (0..v).map(|i| 0.5 - 0.5 * (std::f64::consts::TAU * (i as f64 + 0.5) / v as f64).cos()).collect();
    let distance =
        |a: [f64; 3], b: [f64; 3]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    let mut sum = vec![Complex64::new(0.0, 0.0); padded];
    for (pair, h) in responses.iter().enumerate() {
        let (tx, rx) = (pair / 16, pair % 16);
        let delay = (distance(target_m, geometry.tx_elements_m[tx]) + distance(target_m, geometry.rx_elements_m[rx]))
            / SPEED_OF_LIGHT_M_S;
        let steering = Complex64::from_polar(1.0, std::f64::consts::TAU * (n.carrier_hz * delay).fract());
        let mut cir = vec![Complex64::new(0.0, 0.0); padded];
        for (i, &value) in h.iter().enumerate() {
            let bin = n.subcarrier_offset(i).rem_euclid(padded as i64) as usize;
            cir[bin] = value * hann[i];
        }
        inverse.process(&mut cir);
        for (acc, c) in sum.iter_mut().zip(&cir) {
            *acc += c * steering;
        }
    }
    let range_per_sample = SPEED_OF_LIGHT_M_S / (2.0 * padded as f64 * n.subcarrier_spacing_hz());
    (sum.iter().map(|b| b.norm_sqr()).collect(), range_per_sample)
}

/// The peak of a profile between `from_m` and `to_m`: (power, range in m, parabolic interpolation).
fn peak(profile: &[f64], range_per_sample: f64, from_m: f64, to_m: f64) -> (f64, f64) {
    let (lo, hi) = ((from_m / range_per_sample) as usize, (to_m / range_per_sample) as usize);
    let m = (lo..hi).max_by(|&a, &b| profile[a].total_cmp(&profile[b])).expect("a non-empty window");
    let (a, b, c) = (profile[m - 1].sqrt(), profile[m].sqrt(), profile[m + 1].sqrt());
    let offset = 0.5 * (a - c) / (a - 2.0 * b + c);
    (profile[m], (m as f64 + offset) * range_per_sample)
}

/// Beamformed peak (power) and its range toward the target, for a board with `impairments` and
/// no leakage (the target alone).
fn target_peak(impairments: Impairments) -> (f64, f64) {
    let scene = Scene { points: vec![target()], ..Scene::empty() };
    let mut config = config(impairments, scene);
    config.rf.leakage_isolation_db = 300.0;
    let (n, rf, geometry) = (config.numerology.clone(), config.rf.clone(), config.geometry.clone());
    let tx = fill_pattern_burst(&n);
    let responses = pair_responses(&run_frame(config, &tx, true), &tx, &n, &rf);
    let (profile, dr) = beamformed_profile(&responses, &n, &geometry, target().position_m);
    peak(&profile, dr, 1.0, 6.0)
}

#[test]
fn thermal_noise_matches_ktfb_and_scales_with_the_noise_figure() {
    let n = OfdmNumerology::default();
    let tx = fill_pattern_burst(&n);
    let noise_power = |nf_db: f64| {
        let mut config = config(Impairments::none(), Scene::empty());
        config.rf.noise_figure_db = nf_db;
        let expected = config.rf.noise_power_per_sample_w(n.sample_rate_hz) * config.rf.adc_codes_per_sqrt_w().powi(2);
        (mean_power(&run_frame(config, &tx, false)), expected)
    };
    let (p10, expected10) = noise_power(10.0);
    let (p16, expected16) = noise_power(16.0);
    let rms_error = |p: f64, e: f64| (p / e).sqrt() - 1.0;
    assert!(rms_error(p10, expected10).abs() < 0.05, "NF 10 dB: RMS off by {:.3}", rms_error(p10, expected10));
    assert!(rms_error(p16, expected16).abs() < 0.05, "NF 16 dB: RMS off by {:.3}", rms_error(p16, expected16));
    // 6 dB more noise figure: 10^0.6 = 3.98 x the power.
    let ratio = p16 / p10;
    assert!((ratio / 10f64.powf(0.6) - 1.0).abs() < 0.1, "NF 10 -> 16 dB: power x {ratio:.3}");
}

#[test]
fn phase_noise_psd_follows_its_mask() {
    let params = PhaseNoiseParams::default();
    let (fc, fs, samples) = (60.0e9, 1.2288e9, 332_800);
    let mut synthesis = PhaseNoiseSynthesizer::new(&params, fc, fs, samples);
    // Welch: 65536-sample Hann segments (18.75 kHz resolution), half overlap, over 16 series.
    let segment = 65_536;
    let window: Vec<f64> =
        (0..segment).map(|i| 0.5 - 0.5 * (std::f64::consts::TAU * i as f64 / segment as f64).cos()).collect();
    let window_power: f64 = window.iter().map(|w| w * w).sum();
    let forward = FftPlanner::<f64>::new().plan_fft_forward(segment);
    let mut psd = vec![0.0; segment / 2];
    let mut segments = 0;
    let mut variance = 0.0;
    for block in 0..8 {
        let realisation: Vec<Complex32> = synthesis.realise(5, block).to_vec();
        for part in [|z: &Complex32| z.re as f64, |z: &Complex32| z.im as f64] {
            let phi: Vec<f64> = realisation.iter().map(part).collect();
            variance += phi.iter().map(|p| p * p).sum::<f64>() / phi.len() as f64 / 16.0;
            for start in (0..=samples - segment).step_by(segment / 2) {
                let mut x: Vec<Complex64> =
                    phi[start..start + segment].iter().zip(&window).map(|(p, w)| Complex64::new(p * w, 0.0)).collect();
                forward.process(&mut x);
                for (acc, v) in psd.iter_mut().zip(&x) {
                    *acc += v.norm_sqr() / (fs * window_power);
                }
                segments += 1;
            }
        }
    }
    psd.iter_mut().for_each(|p| *p /= segments as f64);
    let bin_hz = fs / segment as f64;
    // Five bands per decade from 4 bins (75 kHz) to Nyquist: mean estimate against mean mask.
    let mut worst_db = 0.0f64;
    let mut band_start = 4usize;
    while band_start < segment / 2 - 1 {
        let band_end = ((band_start as f64 * 10f64.powf(0.2)) as usize).clamp(band_start + 1, segment / 2);
        let estimate: f64 = psd[band_start..band_end].iter().sum();
        let mask: f64 = (band_start..band_end).map(|k| params.psd_rad2_per_hz(k as f64 * bin_hz, fc)).sum();
        let error_db = power_db(estimate / mask);
        assert!(error_db.abs() < 2.0, "{:.0} Hz: {error_db:.2} dB off the mask", band_start as f64 * bin_hz);
        worst_db = worst_db.max(error_db.abs());
        band_start = band_end;
    }
    // The variance is the mask's integral over the band, less what one frame cannot hold
    // (|f| < half a frame bin, 1.85 kHz).
    let frame_bin = fs / samples as f64;
    let integral: f64 =
        (1..samples / 2).map(|k| 2.0 * params.psd_rad2_per_hz(k as f64 * frame_bin, fc) * frame_bin).sum();
    assert!((variance / integral - 1.0).abs() < 0.15, "phi variance {variance:.2e} rad^2, mask {integral:.2e}");
    println!("phase noise: worst band {worst_db:.2} dB off the mask, RMS {:.2} deg", variance.sqrt().to_degrees());
}

/// The phase noise's error on the leakage of an empty scene: the power of the difference between
/// the Rx bursts with and without phase noise (same seed, same thermal noise: the difference is
/// the phase noise's effect alone), relative to the burst without, for a board with a Tx->Rx
/// timing offset of `tx_rx_delay_ns`.
fn leakage_phase_noise_error(shared_lo: bool, tx_rx_delay_ns: f64) -> f64 {
    let n = OfdmNumerology::default();
    let tx = fill_pattern_burst(&n);
    let without = Impairments { tx_rx_delay_ns, ..Impairments::none() };
    let with = Impairments {
        phase_noise: PhaseNoiseParams { enabled: true, shared_lo, ..Default::default() },
        ..without.clone()
    };
    let clean = run_frame(config(without, Scene::empty()), &tx, true);
    let noisy = run_frame(config(with, Scene::empty()), &tx, true);
    noisy.iter().zip(&clean).map(|(a, b)| (a - b).norm_sqr() as f64).sum::<f64>()
        / clean.iter().map(|b| b.norm_sqr() as f64).sum::<f64>()
}

#[test]
fn a_shared_lo_cancels_phase_noise_on_the_leakage() {
    let n = OfdmNumerology::default();
    let (shared_error, independent_error) =
        (leakage_phase_noise_error(true, 0.0), leakage_phase_noise_error(false, 0.0));

    // Predictions from the mask. Continuous time: a path of delay tau carries phi(t - tau) - phi(t),
    // PSD L(f) 4 sin^2(pi f tau) ~ L(f) (2 pi f tau)^2; the leakage delays are the Tx-Rx element
    // distances / c. The sampled model multiplies the Tx samples by exp(j phi): a phase-noise
    // component at f_l moves subcarrier f_j to f_j + f_l, which wraps into [-fs/2, fs/2) and then
    // takes the channel's phase there, so the error frequency is wrap(f_j + f_l) - f_j instead of
    // f_l (conservative: the converters' filters would remove what wraps). Independent LOs carry
    // phi_a - phi_b, variance 2 integral(L).
    let params = PhaseNoiseParams::default();
    let geometry = ArrayGeometry::default_for_wavelength(n.wavelength_m());
    let mut mean_tau_squared = 0.0;
    for p_t in &geometry.tx_elements_m {
        for p_r in &geometry.rx_elements_m {
            let d2 = (p_t[0] - p_r[0]).powi(2) + (p_t[1] - p_r[1]).powi(2) + (p_t[2] - p_r[2]).powi(2);
            mean_tau_squared += d2 / SPEED_OF_LIGHT_M_S.powi(2) / 256.0;
        }
    }
    let (fs, symbol_bin) = (n.sample_rate_hz, n.subcarrier_spacing_hz());
    let wrap = |f: f64| (f + fs / 2.0).rem_euclid(fs) - fs / 2.0;
    let subcarriers: Vec<f64> = (0..n.valid_subcarriers).map(|i| n.subcarrier_offset(i) as f64 * symbol_bin).collect();
    let (mut continuous, mut sampled) = (0.0, 0.0);
    for l in 1..n.fft_size as i64 {
        let f_l = (if l < n.fft_size as i64 / 2 { l } else { l - n.fft_size as i64 }) as f64 * symbol_bin;
        let power = params.psd_rad2_per_hz(f_l, n.carrier_hz) * symbol_bin;
        let wrapped: f64 =
            subcarriers.iter().map(|&f_j| (wrap(f_j + f_l) - f_j).powi(2)).sum::<f64>() / subcarriers.len() as f64;
        continuous += power * f_l * f_l;
        sampled += power * wrapped;
    }
    let scale = (std::f64::consts::TAU).powi(2) * mean_tau_squared;
    let (continuous, sampled) = (continuous * scale, sampled * scale);
    let frame_bin = fs / n.frame_samples() as f64;
    let phi_variance: f64 = (1..n.frame_samples() / 2)
        .map(|k| 2.0 * params.psd_rad2_per_hz(k as f64 * frame_bin, n.carrier_hz) * frame_bin)
        .sum();
    let independent_prediction = 2.0 * (1.0 - (-phi_variance).exp());
    println!(
        "leakage phase-noise error: shared LO {:.1} dB (sampled model {:.1}, continuous time {:.1}), independent LOs \
         {:.1} dB (predicted {:.1}), phi itself {:.1} dB rad^2",
        power_db(shared_error),
        power_db(sampled),
        power_db(continuous),
        power_db(independent_error),
        power_db(independent_prediction),
        power_db(phi_variance)
    );
    assert!((shared_error / sampled - 1.0).abs() < 0.25, "shared {shared_error:.3e} vs predicted {sampled:.3e}");
    assert!((independent_error / independent_prediction - 1.0).abs() < 0.2, "{independent_error:.3e}");
    // The shared LO leaves the leakage over 30 dB cleaner than phi itself (and than independent LOs).
    assert!(power_db(phi_variance / shared_error) > 30.0);
    assert!(power_db(independent_error / shared_error) > 30.0);
}

#[test]
fn the_converters_latency_does_not_decorrelate_the_shared_lo() {
    // 3.3 ns of converter latency (the realistic preset's) delays the received stream, phase
    // noise included: the leakage still carries phi(t - tau_d - tau_p) - phi(t - tau_d), tau_p its
    // RF delay (about 30 ps), so its error is the one without latency. A model that puts the
    // latency between the up- and the down-conversion gives phi(t - tau_d - tau_p) - phi(t):
    // measured -35.7 dB instead of -59.4 dB, about 6 dB on the noise floor.
    let without = leakage_phase_noise_error(true, 0.0);
    let with = leakage_phase_noise_error(true, 3.3);
    let independent = leakage_phase_noise_error(false, 3.3);
    println!(
        "leakage phase-noise error, shared LO: {:.2} dB without latency, {:.2} dB with 3.3 ns; independent LOs with \
         3.3 ns {:.1} dB",
        power_db(without),
        power_db(with),
        power_db(independent)
    );
    assert!(power_db(with / without).abs() < 0.5, "3.3 ns changed the error by {:.2} dB", power_db(with / without));
    // Independent LOs do not cancel, latency or not.
    assert!(power_db(independent / with) > 30.0);
}

#[test]
fn uncalibrated_phases_break_the_angle_peak_and_no_impairments_match_the_model() {
    let (ideal_model, ideal_range) = {
        // The noiseless model of the same scene, as the board's one-hot frame would measure it.
        let scene = Scene { points: vec![target()], ..Scene::empty() };
        let mut c = config(Impairments::none(), scene.clone());
        c.rf.leakage_isolation_db = 300.0;
        let channels = PairChannels::compute(&scene, &c.geometry, &c.numerology, &c.rf);
        let responses: Vec<Vec<Complex64>> =
            (0..256).map(|p| channels.pair(p / 16, p % 16).iter().map(|&h| to64(h)).collect()).collect();
        let (profile, dr) = beamformed_profile(&responses, &c.numerology, &c.geometry, target().position_m);
        peak(&profile, dr, 1.0, 6.0)
    };
    let (none, none_range) = target_peak(Impairments::none());
    let (calibrated, _) = target_peak(Impairments::default());
    let (uncalibrated, _) =
        target_peak(Impairments { element_phases_uniform: true, element_gain_sigma_db: 0.5, ..Impairments::none() });
    let (preset, _) = target_peak(Impairments::uncalibrated());
    let db = |p: f64| power_db(p / ideal_model);
    println!(
        "beamformed peak vs model: none {:+.3} dB, default {:+.2} dB, random element phases {:+.1} dB, \
         uncalibrated preset {:+.1} dB",
        db(none),
        db(calibrated),
        db(uncalibrated),
        db(preset)
    );
    assert!(db(none).abs() < 0.1, "no impairments: {:.3} dB from the model", db(none));
    assert!((none_range - ideal_range).abs() < 0.005, "{none_range} vs {ideal_range}");
    // 0.5 dB / 3 degrees per element cost about 0.05 dB of coherent gain.
    assert!(db(calibrated).abs() < 0.5, "default impairments: {:.2} dB", db(calibrated));
    assert!(db(uncalibrated) < -6.0, "random element phases: {:.1} dB", db(uncalibrated));
    assert!(db(preset) < -6.0, "uncalibrated preset: {:.1} dB", db(preset));
}

#[test]
fn the_timing_offset_moves_the_range_peak_by_c_tau_over_2() {
    let (_, without) = target_peak(Impairments::none());
    let (_, with) = target_peak(Impairments { tx_rx_delay_ns: 3.3, ..Impairments::none() });
    let expected = 3.3e-9 * SPEED_OF_LIGHT_M_S / 2.0; // 0.495 m
    let bin = OfdmNumerology::default().range_bin_m();
    let shift = with - without;
    println!("timing offset 3.3 ns: peak moved {shift:.4} m (expected {expected:.4} m, {:.2} bins)", shift / bin);
    assert!((shift - expected).abs() < 0.1 * bin, "moved {shift:.4} m, expected {expected:.4} m");
}

/// A burst whose every symbol is the single tone exp(j 2 pi k n / N) at the rated RMS.
fn tone_burst(n: &OfdmNumerology, k: usize) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(n.frame_samples() * 4);
    for _ in 0..n.symbols_per_frame {
        for t in (n.fft_size - n.cyclic_prefix..n.fft_size).chain(0..n.fft_size) {
            let z = Complex64::from_polar(
                TX_RATED_RMS_CODE as f64,
                std::f64::consts::TAU * (k * t) as f64 / n.fft_size as f64,
            );
            bytes.extend_from_slice(&(z.re.round() as i16).to_le_bytes());
            bytes.extend_from_slice(&(z.im.round() as i16).to_le_bytes());
        }
    }
    bytes
}

#[test]
fn iq_imbalance_creates_the_image_its_formula_predicts() {
    let n = OfdmNumerology::default();
    let k = 100;
    let tx = tone_burst(&n, k);
    let forward = FftPlanner::<f32>::new().plan_fft_forward(n.fft_size);
    let image_rejection_db = |impairments: Impairments| {
        let rx = run_frame(config(impairments, Scene::empty()), &tx, true);
        let (mut tone, mut image) = (0.0, 0.0);
        for s in 0..n.symbols_per_frame {
            let mut y = rx[s * n.symbol_len() + n.cyclic_prefix..(s + 1) * n.symbol_len()].to_vec();
            forward.process(&mut y);
            tone += y[k].norm_sqr() as f64;
            image += y[n.fft_size - k].norm_sqr() as f64;
        }
        power_db(tone / image)
    };
    let g = 10f64.powf(0.3 / 20.0);
    let c = 3f64.to_radians().cos();
    let expected = power_db((1.0 + g * g + 2.0 * g * c) / (1.0 + g * g - 2.0 * g * c)); // 30.1 dB
    let rx = image_rejection_db(Impairments {
        rx_iq_gain_imbalance_db: 0.3,
        rx_iq_phase_imbalance_deg: 3.0,
        ..Impairments::none()
    });
    let tx_side = image_rejection_db(Impairments {
        tx_iq_gain_imbalance_db: 0.3,
        tx_iq_phase_imbalance_deg: 3.0,
        ..Impairments::none()
    });
    let balanced = image_rejection_db(Impairments::none());
    println!(
        "image rejection: Rx {rx:.2} dB, Tx {tx_side:.2} dB, expected {expected:.2} dB, balanced {balanced:.1} dB"
    );
    assert!((rx - expected).abs() < 0.2, "Rx: {rx:.2} dB vs {expected:.2} dB");
    assert!((tx_side - expected).abs() < 0.2, "Tx: {tx_side:.2} dB vs {expected:.2} dB");
    assert!(balanced > expected + 30.0, "without imbalance the image is noise: {balanced:.1} dB");
}

#[test]
fn the_dc_offset_sits_at_dc_with_its_level() {
    let n = OfdmNumerology::default();
    let tx = fill_pattern_burst(&n);
    let rx =
        run_frame(config(Impairments { rx_dc_offset_dbfs: -40.0, ..Impairments::none() }, Scene::empty()), &tx, false);
    let mean = rx.iter().map(|&s| to64(s)).sum::<Complex64>() / rx.len() as f64;
    let level_dbfs = 20.0 * (mean.norm() / 32767.0).log10();
    // The rest of the spectrum holds only noise: the mean of the samples is the DC bin / N.
    let residual_mean = (rx.iter().map(|&s| to64(s) - mean).sum::<Complex64>() / rx.len() as f64).norm();
    println!("DC offset: {level_dbfs:.3} dBFS (configured -40)");
    assert!((level_dbfs - -40.0).abs() < 0.05, "{level_dbfs} dBFS");
    assert!(residual_mean < 1e-6);
    let none = run_frame(config(Impairments::none(), Scene::empty()), &tx, false);
    let none_mean = none.iter().map(|&s| to64(s)).sum::<Complex64>() / none.len() as f64;
    assert!(none_mean.norm() < 0.5, "no offset: mean {none_mean}");
}

#[test]
fn adc_resolution_sets_the_quantisation_noise() {
    let n = OfdmNumerology::default();
    let tx = fill_pattern_burst(&n);
    let with_bits =
        |bits: u32| run_frame(config(Impairments { adc_bits: bits, ..Impairments::none() }, Scene::empty()), &tx, true);
    let full = with_bits(16);
    for bits in [12u32, 10] {
        let coarse = with_bits(bits);
        let step = (1u32 << (16 - bits)) as f64;
        assert!(coarse.iter().all(|s| s.re as f64 % step == 0.0 || s.re == 32767.0), "{bits}-bit codes on the grid");
        // Per I or Q value, the error against the 16-bit word: step^2 / 12 plus the word's 1/12.
        let error =
            coarse.iter().zip(&full).map(|(a, b)| (a - b).norm_sqr() as f64).sum::<f64>() / (2.0 * full.len() as f64);
        let expected = (step * step + 1.0) / 12.0;
        println!("{bits}-bit ADC: quantisation error {error:.2} codes^2 per value (expected {expected:.2})");
        assert!((error / expected - 1.0).abs() < 0.05, "{bits} bits: {error:.2} vs {expected:.2}");
    }
}

/// Reads the Sivers temperature register, degrees Celsius.
fn reported_temperature_c(rig: &Rig) -> f64 {
    let mut tx = sivers::header(sivers::TEMPERATURE, sivers::CMD_READ).to_vec();
    tx.extend_from_slice(&[0, 0]);
    let mut rx = vec![0; tx.len()];
    rig.board.spi_transfer(&tx, &mut rx);
    i16::from_be_bytes([rx[2], rx[3]]) as f64 / 16.0
}

#[test]
fn temperature_follows_the_warm_up_and_drifts_the_element_phases() {
    let impairments = Impairments {
        temperature_rise_k: 20.0,
        temperature_time_constant_s: 5.0,
        element_phase_drift_sigma_deg_per_k: 1.0,
        element_gain_drift_db_per_k: -0.05,
        ..Impairments::none()
    };
    let config = config(impairments.clone(), Scene::empty());
    let (n, rf, power_up_c) = (config.numerology.clone(), config.rf.clone(), config.temperature_c);
    let drift = impairments.thermal_drift(power_up_c);
    let errors = impairments.element_errors(rf.seed);
    let rig = Rig::new(config);
    rig.program_one_hot();
    let tx = fill_pattern_burst(&n);
    rig.write_tx(&tx);
    rig.set_core(core::FRAME_PERIOD, 4_177_920_000); // 3.4 s of board time per frame
    rig.start(true);
    let mut frames = Vec::new();
    for _ in 0..3 {
        rig.arm();
        rig.wait_frame();
        rig.set_core(core::WATCHDOG_KICK, core::WATCHDOG_KICK_MAGIC);
        let t_s = (rig.core(core::FRAME_TIMESTAMP_LO) as u64 | (rig.core(core::FRAME_TIMESTAMP_HI) as u64) << 32)
            as f64
            * 1e-9;
        // The register latches the die at the board time of the read, which the board clock
        // brackets (however long this thread waited since the frame start); the die only warms,
        // and the register rounds to 1/16 K.
        let board_s =
            || (rig.core(core::BOARD_TIME_LO) as u64 | (rig.core(core::BOARD_TIME_HI) as u64) << 32) as f64 * 1e-9;
        let before_read_s = board_s();
        let reported = reported_temperature_c(&rig);
        let after_read_s = board_s();
        let (low, high) = (drift.temperature_c(before_read_s), drift.temperature_c(after_read_s));
        assert!(
            reported >= low - 1.0 / 32.0 - 1e-9 && reported <= high + 1.0 / 32.0 + 1e-9,
            "read between board times {before_read_s:.4} and {after_read_s:.4} s: {reported} C, the die was \
             {low:.4} to {high:.4} C"
        );
        frames.push((t_s, reported, pair_responses(&samples(&rig.read_rx()), &tx, &n, &rf)));
    }
    let (t_first, t_last) = (frames[0].0, frames[2].0);
    let warmed = drift.warmed_k(t_last) - drift.warmed_k(t_first);
    println!(
        "die {:.2} -> {:.2} C over {:.1} s (model warmed {warmed:.3} K)",
        frames[0].1,
        frames[2].1,
        t_last - t_first
    );
    assert!(warmed > 5.0);
    let mut worst_phase_deg = 0.0f64;
    let mut worst_gain_db = 0.0f64;
    for pair in 0..256 {
        let (tx_e, rx_e) = (&errors.tx[pair / 16], &errors.rx[pair % 16]);
        let correlation: Complex64 = frames[2].2[pair].iter().zip(&frames[0].2[pair]).map(|(b, a)| b * a.conj()).sum();
        let power_ratio = frames[2].2[pair].iter().map(|h| h.norm_sqr()).sum::<f64>()
            / frames[0].2[pair].iter().map(|h| h.norm_sqr()).sum::<f64>();
        let expected_phase = (tx_e.phase_drift_deg_per_k + rx_e.phase_drift_deg_per_k) * warmed;
        let phase_error = (correlation.arg().to_degrees() - expected_phase + 540.0).rem_euclid(360.0) - 180.0;
        let gain_error = power_db(power_ratio) - 2.0 * errors.gain_drift_db_per_k * warmed;
        worst_phase_deg = worst_phase_deg.max(phase_error.abs());
        worst_gain_db = worst_gain_db.max(gain_error.abs());
    }
    println!("element drift: worst pair phase error {worst_phase_deg:.3} deg, gain error {worst_gain_db:.4} dB");
    assert!(worst_phase_deg < 0.1, "{worst_phase_deg} deg");
    assert!(worst_gain_db < 0.02, "{worst_gain_db} dB");
}

#[test]
fn default_impairments_keep_the_link_budget() {
    // A 0 dBsm target at 5 m with the leakage on, as the daemon sees it.
    let u = direction(10f64.to_radians(), 5f64.to_radians());
    let point = PointTarget { position_m: [5.0 * u[0], 5.0 * u[1], 5.0 * u[2]], rcs_dbsm: 0.0 };
    let measure = |impairments: Impairments| {
        let config = config(impairments, Scene { points: vec![point.clone()], ..Scene::empty() });
        let (n, rf, geometry) = (config.numerology.clone(), config.rf.clone(), config.geometry.clone());
        let tx = fill_pattern_burst(&n);
        let rig = Rig::new(config);
        rig.program_one_hot();
        rig.write_tx(&tx);
        rig.arm();
        rig.start(true);
        rig.wait_frame();
        assert_eq!(rig.core(core::ADC_CLIP_COUNT), 0, "no clipping");
        let responses = pair_responses(&samples(&rig.read_rx()), &tx, &n, &rf);
        let (profile, dr) = beamformed_profile(&responses, &n, &geometry, point.position_m);
        let (peak_power, range) = peak(&profile, dr, 3.0, 7.0);
        let floor =
            profile[(7.5 / dr) as usize..(10.0 / dr) as usize].iter().sum::<f64>() / ((10.0 - 7.5) / dr).floor();
        (peak_power, range, floor)
    };
    let (ideal_peak, ideal_range, ideal_floor) = measure(Impairments::none());
    let (peak_power, range, floor) = measure(Impairments::default());
    let (peak_db, floor_db) = (power_db(peak_power / ideal_peak), power_db(floor / ideal_floor));
    println!(
        "default vs no impairments at 5 m: peak {peak_db:+.2} dB, noise floor {floor_db:+.2} dB, range {:+.4} m, \
         peak-to-floor {:.1} dB",
        range - ideal_range,
        power_db(peak_power / floor)
    );
    assert!(peak_db.abs() < 0.5, "peak {peak_db:.2} dB");
    assert!(floor_db.abs() < 1.0, "floor {floor_db:.2} dB");
    assert!((range - ideal_range).abs() < 0.01, "range moved {:.4} m", range - ideal_range);
}
