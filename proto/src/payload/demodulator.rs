//! Receiver: channel estimation from the pilots, equalisation and demapping.

use super::*;

/// What the demodulator learnt of the channel in one symbol.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChannelEstimate {
    /// Residual delay of the FFT window, samples (positive: the symbol arrived late), from the
    /// pilots' phase slope; unambiguous within +-fft_size / (2 PILOT_SPACING) (+-32 at N = 1024).
    pub delay_samples: f32,
    /// The complex gain at DC (mean of the pilots after removing the delay slope).
    pub gain: Complex32,
    /// SNR per subcarrier estimated from the pilots' scatter about the smoothed channel, dB.
    /// Optimistic on a frequency-selective channel whose variation the smoothing follows.
    pub snr_db: f32,
    /// |sum h(m+1) h(m)*| / sum |h(m+1)| |h(m)| over adjacent pilots: near 1 for a payload
    /// symbol at a usable SNR, about 1/sqrt(pilots) for a symbol without pilots (plain fill).
    pub pilot_coherence: f32,
}

/// Per-symbol pilot-aided equaliser and hard-decision demapper (the reference receiver).
///
/// Channel estimate of one symbol, on the frequency offsets k of the subcarriers:
/// 1. least squares at the pilots, h(m) = Y(k_m) / P(m);
/// 2. the delay slope theta = arg(sum h(m+1) conj h(m)) / PILOT_SPACING (a delay of d samples
///    is exp(-j 2 pi k d / N)), removed from the pilots;
/// 3. per pilot, a least-squares straight line (complex gain and tilt) through the 2 W + 1
///    pilots centred on it (W = `smoothing`; near the edges the window is shifted inwards, not
///    shortened), evaluated at that pilot: a gain that follows a slowly varying channel, and
///    any residual slope, without bias, at about 1/(2W+1) of a pilot's noise;
/// 4. linear interpolation between the smoothed pilots (constant beyond the outer ones), times
///    the slope exp(j theta k) again.
///
/// Then Y/H and hard decisions. No allocation per symbol.
#[derive(Debug, Clone)]
pub struct Demodulator {
    pub(super) layout: SymbolLayout,
    pub(super) smoothing: usize,
    pub(super) pilots: Vec<Complex32>,
    pub(super) smoothed: Vec<Complex32>,
    /// Prefix sums of the derotated pilots h(j) and of j h(j), for the sliding line fits.
    pub(super) prefix: Vec<num_complex::Complex<f64>>,
    pub(super) prefix_j: Vec<num_complex::Complex<f64>>,
    /// exp(j theta k) at each pilot; per pilot segment l the channel H = (a_l + b_l w) r(rel)
    /// with r(rel) = exp(j theta rel) tabulated: independent per subcarrier, no serial
    /// phasor recurrence over the symbol.
    pub(super) pilot_rot: Vec<Complex32>,
    pub(super) segments: Vec<(Complex32, Complex32)>,
    pub(super) rel_rot: Vec<Complex32>,
    /// Per pilot j: the window start and the weights of the line fit's value at j,
    /// a = alpha sum h(i) + beta sum i h(i) over the window (they depend on geometry only).
    pub(super) fit: Vec<(usize, f64, f64)>,
    pub(super) fit_len: usize,
    /// Y conj(H) and |H|^2 of the data subcarriers: Y/H without a division, as the decisions
    /// only compare against thresholds scaled by |H|^2.
    pub(super) matched: Vec<Complex32>,
    pub(super) channel_power: Vec<f32>,
}

impl Demodulator {
    /// The demodulator with the default smoothing [`DEFAULT_PILOT_SMOOTHING`].
    pub fn new(layout: SymbolLayout) -> Self {
        Self::with_smoothing(layout, DEFAULT_PILOT_SMOOTHING)
    }

    /// `smoothing`: half-width of the pilot line fit in pilots; 0 interpolates the raw pilots,
    /// a value >= the pilot count fits one gain and tilt to the whole symbol.
    pub fn with_smoothing(layout: SymbolLayout, smoothing: usize) -> Self {
        let pilots = layout.pilot_index.len();
        let data = layout.data_subcarriers();
        let rels = (layout.rel_max - layout.rel_min + 1) as usize;
        // The sliding least-squares line through n pilots, in u = i - j, evaluated at u = 0:
        // a = (Suu Sg - Su Sug) / (n Suu - Su^2), and with Sug = Sig - j Sg,
        // a = Sg (Suu + j Su) / det - Sig Su / det.
        let n = (2 * smoothing + 1).min(pilots);
        let square_sum = |x: usize| ((x as f64 - 1.0) * x as f64 * (2.0 * x as f64 - 1.0)) / 6.0;
        let fit = (0..pilots)
            .map(|j| {
                let lo = j.saturating_sub(smoothing).min(pilots - n);
                let hi = lo + n;
                let (nf, jf) = (n as f64, j as f64);
                let sj = (lo + hi - 1) as f64 * nf / 2.0;
                let su = sj - nf * jf;
                let suu = square_sum(hi) - square_sum(lo) - 2.0 * jf * sj + nf * jf * jf;
                let det = nf * suu - su * su;
                if det > 1e-9 {
                    (lo, (suu + jf * su) / det, -su / det)
                } else {
                    (lo, 1.0 / nf, 0.0)
                }
            })
            .collect();
        let zero = Complex32::new(0.0, 0.0);
        Demodulator {
            layout,
            smoothing,
            pilots: vec![zero; pilots],
            smoothed: vec![zero; pilots],
            prefix: vec![num_complex::Complex::new(0.0, 0.0); pilots + 1],
            prefix_j: vec![num_complex::Complex::new(0.0, 0.0); pilots + 1],
            pilot_rot: vec![zero; pilots],
            segments: vec![(zero, zero); pilots - 1],
            rel_rot: vec![zero; rels],
            fit,
            fit_len: n,
            matched: vec![zero; data],
            channel_power: vec![0.0; data],
        }
    }

    pub fn layout(&self) -> &SymbolLayout {
        &self.layout
    }

    /// Half-width of the pilot line fit, in pilots.
    pub fn smoothing(&self) -> usize {
        self.smoothing
    }

    /// The equalised data subcarrier `d` (ascending frequency) of the last symbol, Y/H.
    pub fn equalised(&self, d: usize) -> Complex32 {
        let h2 = self.channel_power[d];
        if h2 > 0.0 {
            self.matched[d] / h2
        } else {
            Complex32::new(0.0, 0.0)
        }
    }

    /// Demodulates the received valid subcarriers `y` (ascending frequency) into `out`
    /// ([`SymbolLayout::bytes_per_symbol`] bytes).
    pub fn demodulate(&mut self, y: &[Complex32], modulation: Modulation, out: &mut [u8]) -> ChannelEstimate {
        let l = &self.layout;
        assert_eq!(y.len(), l.valid, "valid subcarriers");
        assert_eq!(out.len(), l.bytes_per_symbol(modulation), "bytes of one payload symbol");
        let zero = Complex32::new(0.0, 0.0);
        for ((h, &i), &p) in self.pilots.iter_mut().zip(&l.pilot_index).zip(&l.pilot_value) {
            *h = y[i] * p;
        }
        let (mut corr, mut norm) = (zero, 0.0f32);
        for w in self.pilots.windows(2) {
            corr += w[1] * w[0].conj();
            norm += w[1].norm() * w[0].norm();
        }
        let spacing = PILOT_SPACING as f32;
        let theta = corr.im.atan2(corr.re) / spacing;
        // Derotate the pilots: exp(-j theta k), stepping by exp(-j theta P) between pilots.
        let mut rot = Complex32::from_polar(1.0, -theta * l.pilot_offset[0] as f32);
        let step = Complex32::from_polar(1.0, -theta * spacing);
        for (h, r) in self.pilots.iter_mut().zip(self.pilot_rot.iter_mut()) {
            *h *= rot;
            *r = rot.conj();
            rot *= step;
        }
        let m = self.pilots.len();
        for j in 0..m {
            let h = num_complex::Complex::new(self.pilots[j].re as f64, self.pilots[j].im as f64);
            self.prefix[j + 1] = self.prefix[j] + h;
            self.prefix_j[j + 1] = self.prefix_j[j] + h * j as f64;
        }
        // Sliding least-squares line in the pilot number u = i - j over [lo, lo + n), at u = 0:
        // a = (Suu Sg - Su Sug) / (n Suu - Su^2).
        let n = self.fit_len;
        let mut scatter = 0.0f32;
        let mut power = 0.0f32;
        for j in 0..m {
            let (lo, alpha, beta) = self.fit[j];
            let hi = lo + n;
            let a = (self.prefix[hi] - self.prefix[lo]) * alpha + (self.prefix_j[hi] - self.prefix_j[lo]) * beta;
            let s = Complex32::new(a.re as f32, a.im as f32);
            self.smoothed[j] = s;
            scatter += (self.pilots[j] - s).norm_sqr();
            power += s.norm_sqr();
        }
        let total = self.prefix[m] / m as f64;
        let gain = Complex32::new(total.re as f32, total.im as f32);
        // E|h - s|^2 = sigma^2 (1 - 1/n) at the centre of a fit over n pilots (more at the
        // shifted edge windows: the estimate is approximate).
        let noise = if n > 2 { scatter / (1.0 - 1.0 / n as f32) } else { 0.0 };
        let snr_db = 10.0 * (power / noise.max(f32::MIN_POSITIVE)).log10();

        // Channel at the data subcarriers and Y/H.
        for (l, seg) in self.segments.iter_mut().enumerate() {
            let r = self.pilot_rot[l];
            *seg = (self.smoothed[l] * r, (self.smoothed[l + 1] - self.smoothed[l]) * r);
        }
        let mut r = Complex32::from_polar(1.0, theta * l.rel_min as f32);
        let step1 = Complex32::from_polar(1.0, theta);
        for v in self.rel_rot.iter_mut() {
            *v = r;
            r *= step1;
        }
        let per_carrier = l.data_index.iter().zip(&l.data_left_pilot).zip(&l.data_weight).zip(&l.data_rel);
        for ((((&i, &left), &w), &rel), (z, p)) in
            per_carrier.zip(self.matched.iter_mut().zip(self.channel_power.iter_mut()))
        {
            let (a, b) = self.segments[left];
            let h = (a + b * w) * self.rel_rot[(rel - l.rel_min) as usize];
            *z = y[i] * h.conj();
            *p = h.norm_sqr();
        }
        let bytes = out.len();
        match modulation {
            // Signs do not change with the positive scale |H|^2.
            Modulation::Qpsk => qpsk_demap(&self.matched[..bytes * 4], out),
            Modulation::Qam16 => qam16_demap_scaled(&self.matched[..bytes * 2], &self.channel_power, out),
        }
        ChannelEstimate {
            delay_samples: -theta * l.fft_size as f32 / std::f32::consts::TAU,
            gain,
            snr_db,
            pilot_coherence: if norm > 0.0 { corr.norm() / norm } else { 0.0 },
        }
    }
}
