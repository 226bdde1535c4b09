//! Hardware impairments of the simulated front end: every reason the real device needs
//! calibration, each configurable and switchable off (`[sim.rf.impairments]` of the daemon).
//!
//! - Per-element gain and phase errors of the 16 Tx and 16 Rx elements, drawn once per board
//!   from the seed (ChaCha8 stream "ELEM"), or uniformly random phases (an uncalibrated array).
//!   They multiply the element's weight, so they act on every path through the element,
//!   the Tx->Rx leakage included.
//! - A fixed Tx->Rx timing offset: the received stream is delayed by `tx_rx_delay_ns` relative
//!   to the transmitted one (converter and FPGA latency), applied per FFT bin as the linear phase
//!   `exp(-j 2 pi f tau)` of the baseband frequency f, never rounded to samples. A monostatic
//!   target appears `c tau / 2` farther (0.49 m for 3.3 ns). It delays the digital stream after
//!   the down-conversion, phase noise included, so it does not decorrelate the shared LO: only
//!   the RF propagation delay of a path does ([`crate::synth`]).
//! - 6-bit I/Q beam weights: with `awv_quantisation` the chip's codes decode as
//!   REGISTER_MAP.md states, x = code / 31.5 - 1, so the one-hot weight 1 + 0j (codes 63, 32)
//!   is 1 + 0.016j. Without it, codes 0 / 32 / 63 decode exactly to -1 / 0 / +1, linearly in
//!   between: the offset of the codes that stand for 0 and +-1 goes away, but a general weight
//!   keeps its rounding to 64 levels (the chip holds codes only, so the weight the host meant
//!   is not knowable).
//! - IQ imbalance and DC offset of the receiver (after the down-conversion, on signal and noise)
//!   and of the transmitter (on the DAC samples): y = mu x + nu conj(x) + dc with
//!   mu = (g_I e^{j theta/2} + g_Q e^{-j theta/2}) / 2, nu = (g_I e^{-j theta/2} - g_Q e^{j theta/2}) / 2,
//!   g_I / g_Q the amplitude imbalance and theta the phase imbalance; the image rejection ratio
//!   is |mu|^2 / |nu|^2 = (1 + g^2 + 2 g cos theta) / (1 + g^2 - 2 g cos theta) (30.1 dB for
//!   0.3 dB and 3 degrees). The DC offsets have a seeded phase (stream "DCOF").
//! - Phase noise of the one LO shared by up- and down-conversion ([`crate::phase_noise`]),
//!   applied in the time domain: the Tx samples times exp(j phi(t)) before the channel, the
//!   received samples times exp(-j phi(t)) after it, which is exact for a shared LO: a path of
//!   RF delay tau carries phi(t - tau) - phi(t) (the timing offset above delays both terms alike).
//! - ADC resolution: `adc_bits` of the int16 word, MSB-aligned (a 14-bit converter moves in steps
//!   of 4 codes); saturation at the int16 limits of the PL word, where ADC_CLIP_COUNT counts.
//!   The decimation filter's processing gain is not modelled (conservative).
//! - Oxygen absorption, dB/km, on every propagation path by its length
//!   ([`crate::rf::RfParams::path_amplitude_factor`]).
//! - Board temperature: the die warms from its power-up temperature (`SimConfig::temperature_c`)
//!   by `temperature_rise_k` with time constant `temperature_time_constant_s` (first order,
//!   on the board clock); the Sivers temperature register reports it, and every element's
//!   gain drifts by `element_gain_drift_db_per_k` and its phase by its own coefficient (drawn
//!   once per board, standard deviation `element_phase_drift_sigma_deg_per_k`) per kelvin away
//!   from the power-up temperature, at which the drawn element errors hold.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rascene_proto::error::check_range;
use rascene_proto::geometry::ELEMENTS_PER_ARRAY;
use rascene_proto::{Complex32, Complex64, ConfigError};
use serde::Deserialize;

pub use crate::phase_noise::PhaseNoiseParams;

/// ChaCha stream of the element errors.
const ELEMENT_ERROR_STREAM: u64 = 0x454C_454D; // "ELEM"
/// ChaCha stream of the DC-offset phases.
const DC_OFFSET_STREAM: u64 = 0x4443_4F46; // "DCOF"
/// Bits of the int16 word the ADC's codes are expressed in.
pub const ADC_WORD_BITS: u32 = 16;
/// Amplitude of a full-scale ADC or DAC sample, |IQ| codes.
pub const FULL_SCALE_CODES: f64 = 32767.0;

#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Impairments {
    /// Standard deviation of the per-element gain error, dB (0 to 6).
    pub element_gain_sigma_db: f64,
    /// Standard deviation of the per-element phase error, degrees (0 to 180).
    pub element_phase_sigma_deg: f64,
    /// Uniformly random element phases (an uncalibrated array) instead of the sigma above.
    pub element_phases_uniform: bool,
    /// Delay of the received stream relative to the transmitted one, ns (-100 to 100).
    pub tx_rx_delay_ns: f64,
    /// Beam weights as the chip's 6-bit codes decode (true), or codes 0/32/63 exactly -1/0/+1.
    pub awv_quantisation: bool,
    /// Receiver I/Q amplitude imbalance 20 log10(g_I / g_Q), dB (-3 to 3).
    pub rx_iq_gain_imbalance_db: f64,
    /// Receiver I/Q phase imbalance, degrees (-30 to 30).
    pub rx_iq_phase_imbalance_deg: f64,
    /// Receiver DC offset relative to the ADC full scale (|IQ| = 32767), dBFS (-300 to 0;
    /// -300 is off in practice).
    pub rx_dc_offset_dbfs: f64,
    /// Transmitter I/Q amplitude imbalance, dB (-3 to 3).
    pub tx_iq_gain_imbalance_db: f64,
    /// Transmitter I/Q phase imbalance, degrees (-30 to 30).
    pub tx_iq_phase_imbalance_deg: f64,
    /// Transmitter DC offset (LO feedthrough) relative to the DAC full scale, dBFS (-300 to 0).
    pub tx_dc_offset_dbfs: f64,
    /// Phase noise of the LO (`[sim.rf.impairments.phase_noise]`).
    pub phase_noise: PhaseNoiseParams,
    /// ADC resolution within the int16 word, bits (4 to 16; 16 = the word's resolution).
    pub adc_bits: u32,
    /// Oxygen absorption, dB/km (0 to 100; about 15 at 60 GHz).
    pub oxygen_absorption_db_per_km: f64,
    /// Warm-up of the die above its power-up temperature, K (-50 to 100).
    pub temperature_rise_k: f64,
    /// Time constant of the warm-up, s (0.1 to 100000).
    pub temperature_time_constant_s: f64,
    /// Gain drift of every element, dB/K (-1 to 1).
    pub element_gain_drift_db_per_k: f64,
    /// Standard deviation over the elements of their phase drift coefficients, deg/K (0 to 10).
    pub element_phase_drift_sigma_deg_per_k: f64,
}

/// A named set of impairments, for configuration files (`impairments_preset = "uncalibrated"`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImpairmentPreset {
    /// An ideal board: every impairment off.
    None,
    /// A calibrated device: [`Impairments::default`].
    Calibrated,
    /// The device before calibration removes its fixed errors: [`Impairments::realistic`].
    Realistic,
    /// [`Impairments::uncalibrated`]: realistic, with uniformly random element phases.
    Uncalibrated,
}

impl ImpairmentPreset {
    pub fn impairments(self) -> Impairments {
        match self {
            ImpairmentPreset::None => Impairments::none(),
            ImpairmentPreset::Calibrated => Impairments::default(),
            ImpairmentPreset::Realistic => Impairments::realistic(),
            ImpairmentPreset::Uncalibrated => Impairments::uncalibrated(),
        }
    }
}

impl Default for Impairments {
    /// What `--sim` uses: a calibrated device. Small element errors, the chip's weight codes,
    /// shared-LO phase noise, a 14-bit ADC, oxygen absorption, a slow warm-up and a receiver DC
    /// offset (outside the valid subcarriers) are on; the timing offset and the IQ imbalances
    /// are off, since they move targets (0.49 m) or raise the noise floor (the image of the
    /// leakage, ~11 dB above thermal noise at 0.3 dB / 3 degrees) until calibration removes them.
    fn default() -> Self {
        Impairments {
            element_gain_sigma_db: 0.5,
            element_phase_sigma_deg: 3.0,
            element_phases_uniform: false,
            tx_rx_delay_ns: 0.0,
            awv_quantisation: true,
            rx_iq_gain_imbalance_db: 0.0,
            rx_iq_phase_imbalance_deg: 0.0,
            rx_dc_offset_dbfs: -45.0,
            tx_iq_gain_imbalance_db: 0.0,
            tx_iq_phase_imbalance_deg: 0.0,
            tx_dc_offset_dbfs: -300.0,
            phase_noise: PhaseNoiseParams::default(),
            adc_bits: 14,
            oxygen_absorption_db_per_km: 15.0,
            temperature_rise_k: 10.0,
            temperature_time_constant_s: 300.0,
            element_gain_drift_db_per_k: -0.03,
            element_phase_drift_sigma_deg_per_k: 0.3,
        }
    }
}

impl Impairments {
    /// The ideal board: every impairment off.
    pub fn none() -> Self {
        Impairments {
            element_gain_sigma_db: 0.0,
            element_phase_sigma_deg: 0.0,
            element_phases_uniform: false,
            tx_rx_delay_ns: 0.0,
            awv_quantisation: false,
            rx_iq_gain_imbalance_db: 0.0,
            rx_iq_phase_imbalance_deg: 0.0,
            rx_dc_offset_dbfs: -300.0,
            tx_iq_gain_imbalance_db: 0.0,
            tx_iq_phase_imbalance_deg: 0.0,
            tx_dc_offset_dbfs: -300.0,
            phase_noise: PhaseNoiseParams { enabled: false, ..Default::default() },
            adc_bits: ADC_WORD_BITS,
            oxygen_absorption_db_per_km: 0.0,
            temperature_rise_k: 0.0,
            temperature_time_constant_s: 300.0,
            element_gain_drift_db_per_k: 0.0,
            element_phase_drift_sigma_deg_per_k: 0.0,
        }
    }

    /// A device before the calibrations that remove the timing offset and the IQ imbalances:
    /// the default plus a 3.3 ns Tx->Rx delay, 0.3 dB / 3 degrees IQ imbalance on both sides and
    /// a -40 dBFS Tx DC offset.
    pub fn realistic() -> Self {
        Impairments {
            tx_rx_delay_ns: 3.3,
            rx_iq_gain_imbalance_db: 0.3,
            rx_iq_phase_imbalance_deg: 3.0,
            tx_iq_gain_imbalance_db: 0.3,
            tx_iq_phase_imbalance_deg: 3.0,
            tx_dc_offset_dbfs: -40.0,
            ..Impairments::default()
        }
    }

    /// [`Impairments::realistic`] with uniformly random element phases: an array that was never
    /// calibrated.
    pub fn uncalibrated() -> Self {
        Impairments { element_phases_uniform: true, ..Impairments::realistic() }
    }

    /// Checks every field; `prefix` names the section (e.g. `rf.impairments`).
    pub fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        let key = |name: &str| format!("{prefix}.{name}");
        check_range(&key("element_gain_sigma_db"), self.element_gain_sigma_db, 0.0, 6.0, "dB")?;
        check_range(&key("element_phase_sigma_deg"), self.element_phase_sigma_deg, 0.0, 180.0, "degrees")?;
        check_range(&key("tx_rx_delay_ns"), self.tx_rx_delay_ns, -100.0, 100.0, "ns")?;
        for side in ["rx", "tx"] {
            let (gain, phase, dc) = match side {
                "rx" => (self.rx_iq_gain_imbalance_db, self.rx_iq_phase_imbalance_deg, self.rx_dc_offset_dbfs),
                _ => (self.tx_iq_gain_imbalance_db, self.tx_iq_phase_imbalance_deg, self.tx_dc_offset_dbfs),
            };
            check_range(&key(&format!("{side}_iq_gain_imbalance_db")), gain, -3.0, 3.0, "dB")?;
            check_range(&key(&format!("{side}_iq_phase_imbalance_deg")), phase, -30.0, 30.0, "degrees")?;
            check_range(&key(&format!("{side}_dc_offset_dbfs")), dc, -300.0, 0.0, "dBFS")?;
        }
        self.phase_noise.validate(&key("phase_noise"))?;
        check_range(&key("adc_bits"), self.adc_bits, 4, ADC_WORD_BITS, "bits")?;
        check_range(&key("oxygen_absorption_db_per_km"), self.oxygen_absorption_db_per_km, 0.0, 100.0, "dB/km")?;
        check_range(&key("temperature_rise_k"), self.temperature_rise_k, -50.0, 100.0, "K")?;
        check_range(&key("temperature_time_constant_s"), self.temperature_time_constant_s, 0.1, 1.0e5, "s")?;
        check_range(&key("element_gain_drift_db_per_k"), self.element_gain_drift_db_per_k, -1.0, 1.0, "dB/K")?;
        check_range(
            &key("element_phase_drift_sigma_deg_per_k"),
            self.element_phase_drift_sigma_deg_per_k,
            0.0,
            10.0,
            "deg/K",
        )?;
        Ok(())
    }

    /// The element errors of the board of `seed`: Tx elements 0 to 15 then Rx elements 0 to 15,
    /// each drawing its gain, phase and phase-drift coefficient in that order.
    pub fn element_errors(&self, seed: u64) -> ElementErrors {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(ELEMENT_ERROR_STREAM);
        let draw = |rng: &mut ChaCha8Rng| {
            let gain: f64 = rng.sample(StandardNormal);
            let phase_deg = if self.element_phases_uniform {
                rng.gen_range(-180.0..180.0)
            } else {
                self.element_phase_sigma_deg * rng.sample::<f64, _>(StandardNormal)
            };
            let drift: f64 = rng.sample(StandardNormal);
            ElementError {
                gain_db: self.element_gain_sigma_db * gain,
                phase_deg,
                phase_drift_deg_per_k: self.element_phase_drift_sigma_deg_per_k * drift,
            }
        };
        let tx = std::array::from_fn(|_| draw(&mut rng));
        let rx = std::array::from_fn(|_| draw(&mut rng));
        ElementErrors { tx, rx, gain_drift_db_per_k: self.element_gain_drift_db_per_k }
    }

    /// The die temperature model for a board that powers up at `power_up_c`.
    pub fn thermal_drift(&self, power_up_c: f64) -> ThermalDrift {
        ThermalDrift { power_up_c, rise_k: self.temperature_rise_k, time_constant_s: self.temperature_time_constant_s }
    }

    /// Receiver IQ imbalance and DC offset, the DC in ADC codes.
    pub fn rx_iq(&self, seed: u64) -> IqImpairment {
        IqImpairment::new(
            self.rx_iq_gain_imbalance_db,
            self.rx_iq_phase_imbalance_deg,
            self.rx_dc_offset_dbfs,
            dc_offset_phase(seed, 0),
        )
    }

    /// Transmitter IQ imbalance and DC offset, the DC in DAC codes.
    pub fn tx_iq(&self, seed: u64) -> IqImpairment {
        IqImpairment::new(
            self.tx_iq_gain_imbalance_db,
            self.tx_iq_phase_imbalance_deg,
            self.tx_dc_offset_dbfs,
            dc_offset_phase(seed, 1),
        )
    }

    /// The ADC's step in int16 codes: 2^(16 - bits).
    pub fn adc_step_codes(&self) -> f32 {
        (1u32 << (ADC_WORD_BITS - self.adc_bits)) as f32
    }
}

/// Phase of the DC offset of side `which` (0 Rx, 1 Tx), uniform, radians.
fn dc_offset_phase(seed: u64, which: usize) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(DC_OFFSET_STREAM);
    let phases: [f64; 2] = std::array::from_fn(|_| rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI));
    phases[which]
}

/// The gain and phase error of one element at its power-up temperature, and its phase drift.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ElementError {
    pub gain_db: f64,
    pub phase_deg: f64,
    pub phase_drift_deg_per_k: f64,
}

#[derive(Clone, Debug, PartialEq)]
pub struct ElementErrors {
    pub tx: [ElementError; ELEMENTS_PER_ARRAY],
    pub rx: [ElementError; ELEMENTS_PER_ARRAY],
    /// Gain drift shared by every element, dB/K.
    pub gain_drift_db_per_k: f64,
}

impl ElementErrors {
    /// The complex voltage factor of `element` when the die is `warmed_k` above its power-up
    /// temperature.
    pub fn factor(&self, element: &ElementError, warmed_k: f64) -> Complex64 {
        let gain_db = element.gain_db + self.gain_drift_db_per_k * warmed_k;
        let phase_deg = element.phase_deg + element.phase_drift_deg_per_k * warmed_k;
        Complex64::from_polar(10f64.powf(gain_db / 20.0), phase_deg.to_radians())
    }

    /// The factors of all Tx and all Rx elements at `warmed_k`.
    pub(crate) fn factors(&self, warmed_k: f64) -> ([Complex32; ELEMENTS_PER_ARRAY], [Complex32; ELEMENTS_PER_ARRAY]) {
        let single = |e: &ElementError| {
            let f = self.factor(e, warmed_k);
            Complex32::new(f.re as f32, f.im as f32)
        };
        (std::array::from_fn(|i| single(&self.tx[i])), std::array::from_fn(|i| single(&self.rx[i])))
    }
}

/// First-order warm-up of the die: T(t) = T0 + rise (1 - exp(-t / time constant)), t on the
/// board clock since power-up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ThermalDrift {
    pub power_up_c: f64,
    pub rise_k: f64,
    pub time_constant_s: f64,
}

impl ThermalDrift {
    /// Kelvin above the power-up temperature at board time `t_s`.
    pub fn warmed_k(&self, t_s: f64) -> f64 {
        self.rise_k * (1.0 - (-t_s.max(0.0) / self.time_constant_s).exp())
    }

    pub fn temperature_c(&self, t_s: f64) -> f64 {
        self.power_up_c + self.warmed_k(t_s)
    }
}

/// y = mu x + nu conj(x) + dc.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IqImpairment {
    pub mu: Complex32,
    pub nu: Complex32,
    /// DC offset in codes (ADC codes on the receiver, DAC codes on the transmitter).
    pub dc: Complex32,
}

impl IqImpairment {
    fn new(gain_imbalance_db: f64, phase_imbalance_deg: f64, dc_dbfs: f64, dc_phase_rad: f64) -> IqImpairment {
        let g_i = 10f64.powf(gain_imbalance_db / 40.0);
        let g_q = 1.0 / g_i;
        let half = Complex64::from_polar(1.0, phase_imbalance_deg.to_radians() / 2.0);
        let mu = (half * g_i + half.conj() * g_q) / 2.0;
        let nu = (half.conj() * g_i - half * g_q) / 2.0;
        let dc = Complex64::from_polar(FULL_SCALE_CODES * 10f64.powf(dc_dbfs / 20.0), dc_phase_rad);
        let single = |z: Complex64| Complex32::new(z.re as f32, z.im as f32);
        IqImpairment { mu: single(mu), nu: single(nu), dc: single(dc) }
    }

    #[inline]
    pub fn apply(&self, x: Complex32) -> Complex32 {
        self.mu * x + self.nu * x.conj() + self.dc
    }

    /// Image rejection ratio |mu|^2 / |nu|^2, dB (infinite without imbalance).
    pub fn image_rejection_db(&self) -> f64 {
        10.0 * (self.mu.norm_sqr() as f64 / self.nu.norm_sqr() as f64).log10()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate_and_none_is_identity() {
        for preset in
            [Impairments::default(), Impairments::none(), Impairments::realistic(), Impairments::uncalibrated()]
        {
            preset.validate("rf.impairments").unwrap();
        }
        let none = Impairments::none();
        let iq = none.rx_iq(1);
        assert_eq!((iq.mu, iq.nu), (Complex32::new(1.0, 0.0), Complex32::new(0.0, 0.0)));
        assert!(iq.dc.norm() < 1e-10);
        let x = Complex32::new(1234.5, -321.25);
        assert_eq!(iq.apply(x), x, "bit-exact without impairments");
        let errors = none.element_errors(1);
        let (tx, rx) = errors.factors(12.0);
        assert!(tx.iter().chain(&rx).all(|&f| f == Complex32::new(1.0, 0.0)));
        assert_eq!(none.adc_step_codes(), 1.0);
        assert_eq!(Impairments::default().adc_step_codes(), 4.0);
    }

    #[test]
    fn image_rejection_follows_the_formula() {
        let imp = Impairments { rx_iq_gain_imbalance_db: 0.3, rx_iq_phase_imbalance_deg: 3.0, ..Impairments::none() };
        let g = 10f64.powf(0.3 / 20.0);
        let c = 3f64.to_radians().cos();
        let expected = 10.0 * ((1.0 + g * g + 2.0 * g * c) / (1.0 + g * g - 2.0 * g * c)).log10();
        let measured = imp.rx_iq(1).image_rejection_db();
        assert!((measured - expected).abs() < 0.01 && (expected - 30.1).abs() < 0.1, "{measured} vs {expected}");
    }

    #[test]
    fn element_errors_have_the_configured_spread() {
        let imp = Impairments { element_gain_sigma_db: 0.5, element_phase_sigma_deg: 3.0, ..Impairments::none() };
        let mut gains = Vec::new();
        let mut phases = Vec::new();
        for seed in 0..200 {
            let e = imp.element_errors(seed);
            gains.extend(e.tx.iter().chain(&e.rx).map(|x| x.gain_db));
            phases.extend(e.tx.iter().chain(&e.rx).map(|x| x.phase_deg));
        }
        let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
        // 6400 draws: the RMS is within 3 % of sigma.
        assert!((rms(&gains) / 0.5 - 1.0).abs() < 0.03, "{}", rms(&gains));
        assert!((rms(&phases) / 3.0 - 1.0).abs() < 0.03, "{}", rms(&phases));
        assert_eq!(imp.element_errors(7), imp.element_errors(7));
        let uniform = Impairments::uncalibrated().element_errors(3);
        let spread = rms(&uniform.tx.iter().map(|x| x.phase_deg).collect::<Vec<_>>());
        // Uniform on +-180 degrees has an RMS of 104 degrees.
        assert!(spread > 50.0, "{spread}");
    }

    #[test]
    fn warm_up_is_first_order() {
        let drift = Impairments::default().thermal_drift(45.0);
        assert_eq!(drift.temperature_c(0.0), 45.0);
        assert!((drift.temperature_c(300.0) - (45.0 + 10.0 * (1.0 - (-1f64).exp()))).abs() < 1e-12);
        assert!((drift.temperature_c(1.0e6) - 55.0).abs() < 1e-9);
    }

    #[test]
    fn rejects_out_of_range_with_key_and_range() {
        let imp = Impairments { adc_bits: 20, ..Default::default() };
        let e = imp.validate("rf.impairments").unwrap_err().to_string();
        assert!(e.contains("rf.impairments.adc_bits") && e.contains("4 to 16 bits"), "{e}");
        let imp = Impairments { tx_iq_phase_imbalance_deg: f64::NAN, ..Default::default() };
        let e = imp.validate("rf.impairments").unwrap_err().to_string();
        assert!(e.contains("rf.impairments.tx_iq_phase_imbalance_deg") && e.contains("-30 to 30 degrees"), "{e}");
        let imp: Impairments = toml::from_str("tx_rx_delay_ns = 3.3\n[phase_noise]\nshared_lo = false").unwrap();
        assert_eq!(imp.tx_rx_delay_ns, 3.3);
        assert!(!imp.phase_noise.shared_lo && imp.phase_noise.enabled);
        assert_eq!(imp.adc_bits, 14, "defaults fill the rest");
        let e = toml::from_str::<Impairments>("adc_resolution = 12").unwrap_err().to_string();
        assert!(e.contains("adc_resolution"), "{e}");
    }
}
