//! Range windows applied across the valid subcarriers before the IFFT.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum RangeWindow {
    /// Hann: -31 dB first sidelobe falling 18 dB/octave, so the Tx->Rx leakage (some 50 dB and
    /// more above real echoes) does not bury them.
    #[default]
    Hann,
    /// Taylor, n-bar 4, -35 dB: sidelobes held near -35 dB (then falling), a main lobe under
    /// 0.9 of Hann's -3 dB width and less SNR loss (0.81 against 0.67), for scenes where
    /// resolution matters more than the leakage's far sidelobes.
    Taylor,
    /// Rectangular: best resolution, -13 dB sidelobes.
    None,
}

/// The Taylor window's design sidelobe level, dB, and n-bar.
const TAYLOR_SIDELOBE_DB: f64 = -35.0;
const TAYLOR_NBAR: usize = 4;

/// Taylor (1955) coefficients over `n` points, peak 1: w(x) = 1 + 2 sum_m F_m cos(2 pi m x)
/// with x the centred position, F_m from the design sidelobe level and n-bar.
fn taylor(n: usize) -> Vec<f32> {
    let a = (10f64.powf(-TAYLOR_SIDELOBE_DB / 20.0)).acosh() / std::f64::consts::PI;
    let nbar = TAYLOR_NBAR as f64;
    let sigma2 = nbar * nbar / (a * a + (nbar - 0.5).powi(2));
    let f: Vec<f64> = (1..TAYLOR_NBAR)
        .map(|m| {
            let m = m as f64;
            let numerator: f64 =
                (1..TAYLOR_NBAR).map(|k| 1.0 - m * m / (sigma2 * (a * a + (k as f64 - 0.5).powi(2)))).product();
            let denominator: f64 =
                (1..TAYLOR_NBAR).filter(|&k| k as f64 != m).map(|k| 1.0 - m * m / (k * k) as f64).product();
            let sign = if (m as usize) % 2 == 1 { 1.0 } else { -1.0 };
            sign * numerator / (2.0 * denominator)
        })
        .collect();
    let w: Vec<f64> = (0..n)
        .map(|i| {
            let x = (i as f64 + 0.5) / n as f64 - 0.5;
            1.0 + 2.0
                * f.iter()
                    .enumerate()
                    .map(|(m, fm)| fm * (2.0 * std::f64::consts::PI * (m + 1) as f64 * x).cos())
                    .sum::<f64>()
        })
        .collect();
    let peak = w.iter().cloned().fold(0.0, f64::max);
    w.iter().map(|v| (v / peak) as f32).collect()
}

impl RangeWindow {
    /// The window's coefficients over `n` subcarriers, ascending frequency.
    pub fn coefficients(self, n: usize) -> Vec<f32> {
        match self {
            RangeWindow::None => vec![1.0; n],
            RangeWindow::Taylor => taylor(n),
            RangeWindow::Hann => (0..n)
                .map(|i| {
                    let x = std::f64::consts::PI * (i as f64 + 0.5) / n as f64;
                    (x.sin() * x.sin()) as f32
                })
                .collect(),
        }
    }

    /// Signal-to-noise loss of the window, (sum w)^2 / (n sum w^2): 1 for none, 2/3 for Hann.
    pub fn snr_loss(self, n: usize) -> f64 {
        let w = self.coefficients(n);
        let sum: f64 = w.iter().map(|&x| x as f64).sum();
        let sum_sq: f64 = w.iter().map(|&x| (x as f64) * (x as f64)).sum();
        sum * sum / (n as f64 * sum_sq)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hann_loss_is_two_thirds() {
        assert!((RangeWindow::Hann.snr_loss(900) - 2.0 / 3.0).abs() < 1e-6);
        assert!((RangeWindow::None.snr_loss(900) - 1.0).abs() < 1e-12);
        let w = RangeWindow::Hann.coefficients(900);
        assert!((w[449] - w[450]).abs() < 1e-6, "symmetric");
        assert!(w[0] < 1e-4 && w[449] > 0.9999);
    }

    /// The values of `proto/MESSAGES.md`'s formulas ("From the Rx burst to the cells"), computed
    /// apart (Python, f64) for V = 900: Hann sin^2(pi (i + 1/2) / V), Taylor t_i / max_j t_j with
    /// t_i = 1 + 2 sum_m F_m cos(2 pi m ((i + 1/2) / V - 1/2)), F = [0.341897, -0.0149965,
    /// 0.00372906] for -35 dB and n-bar 4.
    #[test]
    fn windows_are_the_documented_midpoint_samples() {
        let hann = RangeWindow::Hann.coefficients(900);
        let taylor = RangeWindow::Taylor.coefficients(900);
        for (i, expected) in [(0, 3.046_171_1e-6), (100, 0.118_101_99), (449, 0.999_996_95)] {
            assert!((hann[i] as f64 - expected).abs() < 1e-7, "Hann w[{i}] = {} vs {expected}", hann[i]);
        }
        for (i, expected) in [(0, 0.167_800_59), (100, 0.286_840_27), (449, 1.0), (450, 1.0)] {
            assert!((taylor[i] as f64 - expected).abs() < 1e-6, "Taylor w[{i}] = {} vs {expected}", taylor[i]);
        }
        // Normalised to the largest of the sampled values, which is exactly 1.
        assert_eq!(taylor.iter().cloned().fold(0.0, f32::max), 1.0);
    }

    /// Highest sidelobe (dB below the main lobe) and the -3 dB main-lobe width (bins) of a
    /// window's spectrum, 16 x zero-padded.
    fn sidelobes(w: &[f32]) -> (f64, f64) {
        let pad = 16;
        let mut spectrum = vec![rascene_proto::Complex32::new(0.0, 0.0); w.len() * pad];
        for (s, &v) in spectrum.iter_mut().zip(w) {
            s.re = v;
        }
        rustfft::FftPlanner::new().plan_fft_forward(spectrum.len()).process(&mut spectrum);
        let power: Vec<f64> = spectrum.iter().map(|c| c.norm_sqr() as f64).collect();
        let main = power[0];
        let first_null = (1..power.len() / 2).find(|&k| power[k + 1] > power[k]).unwrap();
        let highest = power[first_null..power.len() / 2].iter().cloned().fold(0.0, f64::max);
        let half = (0..power.len() / 2).find(|&k| power[k] < main / 2.0).unwrap();
        (10.0 * (highest / main).log10(), 2.0 * half as f64 / pad as f64)
    }

    #[test]
    fn taylor_holds_its_design_sidelobes_with_a_narrower_main_lobe_than_hann() {
        let (taylor_sidelobe, taylor_width) = sidelobes(&RangeWindow::Taylor.coefficients(900));
        let (hann_sidelobe, hann_width) = sidelobes(&RangeWindow::Hann.coefficients(900));
        let (none_sidelobe, _) = sidelobes(&RangeWindow::None.coefficients(900));
        assert!((taylor_sidelobe + 35.0).abs() < 1.0, "Taylor {taylor_sidelobe:.2} dB");
        assert!((hann_sidelobe + 31.5).abs() < 0.5, "Hann {hann_sidelobe:.2} dB");
        assert!((none_sidelobe + 13.26).abs() < 0.1, "rectangular {none_sidelobe:.2} dB");
        assert!(taylor_width < 0.9 * hann_width, "Taylor {taylor_width} bins, Hann {hann_width} bins");
        let loss = RangeWindow::Taylor.snr_loss(900);
        assert!(loss > 0.78 && loss < 0.84, "Taylor SNR loss {loss}");
    }
}
