//! The radar-equation prediction of a point target's peak-to-noise ratio in a radio frame.
//!
//! For one Tx element i and one Rx element j (one-hot schedule), a target of RCS sigma at range
//! R returns the power (bistatic radar equation, both elements at the origin's distance)
//!
//!   P_r = P_el G_t(theta) G_r(theta) lambda^2 sigma / ((4 pi)^3 R^4),
//!
//! spread evenly over the V valid subcarriers. Thermal noise k T F per hertz puts
//! k T F Delta_f into every FFT bin, so the per-subcarrier SNR is P_r / (k T F B), B = V Delta_f
//! the occupied band. The CIR sums the V subcarriers coherently (gain V) with the range
//! window's SNR loss L_w = (sum w)^2 / (V sum w^2) (2/3 for Hann), and the beamformer sums
//! the P pairs coherently against independent noise (gain P):
//!
//!   SNR_peak = P_r / (k T F B) * V * L_w * P.
//!
//! With the defaults (8 dBm per element, 5 dBi elements, NF 10 dB, 60 GHz, Hann, 256 pairs) a
//! 0 dBsm target at 5 m on boresight gives 36.6 dB; every doubling of range costs 12 dB.
//! A target between two range bins loses the straddle loss of the window,
//! |h(nearest bin)|^2 / |h(true delay)|^2 with h the windowed IFFT of its flat spectrum
//! ([`range_straddle_loss`]); [`predicted_peak_snr_db`] includes it.
//! "Noise" here is the mean noise power of a cell, E|n|^2; for the Rayleigh-distributed
//! magnitude of a noise-only cell that is median^2 / ln 2, which is how a frame's
//! `noise_floor` (a median) converts.
//!
//! Hadamard-coded acquisition ([`coded_snr_gain_db`]). Symbol pq radiates code row p on all
//! N_t Tx elements (each at its rated power, as one-hot's single element) and combines all
//! N_r Rx elements with code row q. Each Rx element chain adds its own noise m_j of power s^2
//! (the noise of one-hot's single chain), so with codes of +-1
//!
//!   y_pq = sum_i sum_j Htx[p][i] Hrx[q][j] h_ij + sum_j Hrx[q][j] m_pqj,   noise power N_r s^2,
//!
//! and the decoding h'_ij = 1/(N_t N_r) sum_p sum_q Htx[p][i] Hrx[q][j] y_pq (H H^T = N I) returns
//! h_ij exactly, with noise power N_t N_r * N_r s^2 / (N_t N_r)^2 = s^2 / N_t, independent between
//! pairs (its covariance is proportional to (Htx^T Htx)_ii' (Hrx^T Hrx)_jj' = N_t N_r delta delta).
//! One-hot measures h_ij with noise s^2, so every pair CIR, and the beamformer's coherent sum
//! over the pairs, gains N_t: 16, +12.04 dB. The Rx combining gains nothing: it sums the signal
//! and N_r independent element noises alike. Assumptions: element (thermal) noise dominates
//! the ADC's quantisation noise; the channel is static over the frame's 256 symbols (the
//! decoding mixes all of them); the leakage, the element errors and the weights' common factor
//! 1 + j/63 are linear in the weights and decode like a signal. At the ADC the coded symbols
//! carry up to N_t N_r times the one-hot power of every path, the leakage included: with the
//! default 40 dB isolation and 8 dBm per element the leakage is -32 dBm per pair, -8 dBm summed
//! over 256 random-phase pairs, above the default -15 dBm full scale, so the coded schedule
//! needs about 25 dB less receive gain (a higher `adc_full_scale_dbm`) and an ADC whose noise
//! stays below the thermal noise then. Measured in hwsim (tests/tests/hadamard.rs): 12.2 dB at
//! 60 dB isolation; 10.7 dB at the default 40 dB (11.2 dB without phase noise: the shared LO's
//! residue on the 10-80 ps leakage paths). The receiver must divide by the X(k) the int16
//! burst really sends: the DAC rounding, 86 dB down, is one copy of every pair's channel that
//! decoding does not average (with the ideal QPSK symbols the gain was 3.7 dB at 40 dB).

use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::schedule::CodeMatrix;
use rascene_proto::{BOLTZMANN_J_PER_K, SPEED_OF_LIGHT_M_S};

use super::window::RangeWindow;

/// What the radar equation needs of the radio, per element, toward one target: the radio's
/// description (a board's datasheet, the simulator's `RfParams`) is the caller's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RadioLink {
    /// Transmit power of one element, W.
    pub element_tx_power_w: f64,
    /// One element's gain toward the target (linear, Tx and Rx alike).
    pub element_gain: f64,
    /// Noise temperature T of the thermal noise k T F per hertz, K.
    pub noise_temperature_k: f64,
    pub noise_figure_db: f64,
}

/// Predicted peak-to-noise power ratio, dB, of a point target seen through `link`.
pub fn predicted_peak_snr_db(
    numerology: &OfdmNumerology,
    link: &RadioLink,
    window: RangeWindow,
    pairs: usize,
    rcs_dbsm: f64,
    range_m: f64,
) -> f64 {
    let lambda = SPEED_OF_LIGHT_M_S / numerology.carrier_hz;
    let gain = link.element_gain;
    let sigma = 10f64.powf(rcs_dbsm / 10.0);
    let received_w = link.element_tx_power_w * gain * gain * lambda * lambda * sigma
        / ((4.0 * std::f64::consts::PI).powi(3) * range_m.powi(4));
    let noise_w = BOLTZMANN_J_PER_K
        * link.noise_temperature_k
        * 10f64.powf(link.noise_figure_db / 10.0)
        * numerology.occupied_bandwidth_hz();
    let v = numerology.valid_subcarriers as f64;
    let snr = received_w / noise_w
        * v
        * window.snr_loss(numerology.valid_subcarriers)
        * pairs as f64
        * range_straddle_loss(numerology, window, range_m);
    10.0 * snr.log10()
}

/// Power of the range bin nearest to a target at `range_m` relative to the window's peak
/// response (1 when the target sits on a bin).
pub fn range_straddle_loss(numerology: &OfdmNumerology, window: RangeWindow, range_m: f64) -> f64 {
    let bins = range_m / numerology.range_bin_m();
    let offset = bins - bins.round();
    let w = window.coefficients(numerology.valid_subcarriers);
    let response = |delay_bins: f64| {
        let (mut re, mut im) = (0.0f64, 0.0f64);
        for (i, wk) in w.iter().enumerate() {
            let phase = 2.0 * std::f64::consts::PI * numerology.subcarrier_offset(i) as f64 * delay_bins
                / numerology.fft_size as f64;
            re += *wk as f64 * phase.cos();
            im += *wk as f64 * phase.sin();
        }
        re * re + im * im
    };
    response(offset) / response(0.0)
}

/// Peak-to-noise gain, dB, of a schedule coded with `tx_codes` and `rx_codes` (+-1, orthogonal
/// rows) over one-hot at the same per-element Tx power: one-hot's per-pair noise over the
/// decoded per-pair noise (module documentation), with N_r element noises in every symbol.
pub fn coded_snr_gain_db(tx_codes: &CodeMatrix, rx_codes: &CodeMatrix) -> f64 {
    let (n_tx, n_rx) = (tx_codes.len() as f64, rx_codes.len() as f64);
    // Decoded noise of pair (0, 0) in units of one element chain's noise power.
    let mut noise = 0.0;
    for tx_row in tx_codes {
        for rx_row in rx_codes {
            let combined_noise: f64 = rx_row.iter().map(|&c| (c as f64).powi(2)).sum();
            noise += (tx_row[0] as f64 * rx_row[0] as f64).powi(2) * combined_noise;
        }
    }
    noise /= (n_tx * n_rx).powi(2);
    -10.0 * noise.log10()
}

/// Mean noise power of a cell from the median magnitude of noise-only cells (Rayleigh).
pub fn noise_power_from_median(median_magnitude: f64) -> f64 {
    median_magnitude * median_magnitude / std::f64::consts::LN_2
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straddle_loss_of_hann_between_bins() {
        let n = OfdmNumerology::default();
        let bin = n.range_bin_m();
        assert!((range_straddle_loss(&n, RangeWindow::Hann, 20.0 * bin) - 1.0).abs() < 1e-12);
        let half = 10.0 * range_straddle_loss(&n, RangeWindow::Hann, 20.5 * bin).log10();
        // Half a bin of a 1024-point IFFT is 0.44 of the 900-subcarrier resolution: about -1.1 dB.
        assert!((-1.4..-0.8).contains(&half), "{half}");
        let rect = 10.0 * range_straddle_loss(&n, RangeWindow::None, 20.5 * bin).log10();
        assert!(rect < half, "the rectangular window straddles worse: {rect}");
    }

    #[test]
    fn default_budget_at_5_m() {
        // The simulator's default radio at boresight: 20 dBm over 16 elements, 5 dBi, NF 10 dB
        // at the reference temperature.
        let link = RadioLink {
            element_tx_power_w: 0.1 / 16.0,
            element_gain: 10f64.powf(0.5),
            noise_temperature_k: rascene_proto::NOISE_REFERENCE_TEMPERATURE_K,
            noise_figure_db: 10.0,
        };
        let n = OfdmNumerology::default();
        let snr = predicted_peak_snr_db(&n, &link, RangeWindow::Hann, 256, 0.0, 5.0);
        assert!((snr - 36.6).abs() < 0.2, "{snr}");
        let at_10 = predicted_peak_snr_db(&n, &link, RangeWindow::Hann, 256, 0.0, 10.0);
        assert!((snr - at_10 - 12.04).abs() < 0.01);
    }

    #[test]
    fn hadamard_gains_the_tx_element_count() {
        let h = rascene_proto::schedule::sylvester_hadamard();
        let gain = coded_snr_gain_db(&h, &h);
        assert!((gain - 12.04).abs() < 0.01, "{gain}");
        // The decoded pair noises are independent: the code matrices' columns are orthogonal.
        for a in 0..16 {
            for b in 0..16 {
                let column_dot: i32 = (0..16).map(|p| h[p][a] as i32 * h[p][b] as i32).sum();
                assert_eq!(column_dot, if a == b { 16 } else { 0 });
            }
        }
    }
}
