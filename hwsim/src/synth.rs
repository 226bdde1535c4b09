//! Frame synthesis: the Rx burst the ADC digitises for one Tx burst.
//!
//! Per OFDM symbol: drop the cyclic prefix of the Tx samples, apply the transmitter's IQ
//! imbalance and DC offset and the LO's phase noise exp(j phi(t)), FFT to X(k), multiply by the
//! symbol's effective channel `sum_i sum_j w_tx[i] e_i w_rx[j] e_j H_ij(k)` over the enabled
//! elements (e the element errors at the die's temperature; H holds the RF propagation only),
//! IFFT, remove the phase noise exp(-j phi(t)) of the down-conversion, delay the down-converted
//! stream by the converters' latency (below), re-insert the cyclic prefix (every modelled delay
//! is far shorter than the CP, so the circular convolution is what the linear channel produces
//! after CP removal), add thermal noise (one independent k T F fs per enabled Rx element chain,
//! which the combiner sums), apply the receiver's IQ imbalance and DC offset and quantise to the
//! ADC's resolution with clipping at the int16 limits.
//!
//! The Tx->Rx timing offset (`tx_rx_delay_ns`, converter and FPGA latency) is a delay of the
//! digital sample stream, not of the RF path: the sample the ADC delivers at t was
//! down-converted at t - tau_d, with the LO's phase of that instant, so
//! `r(t) = exp(-j phi(t - tau_d)) sum_p h_p s(t - tau_d - tau_p)`, s = x exp(j phi) the
//! radiated signal. The phase noise a path carries, phi(t - tau_d - tau_p) - phi(t - tau_d), is
//! a function of its RF delay tau_p alone: the latency shifts the whole received stream, phase
//! noise included, and does not decorrelate the shared LO. It is applied as what it is, an
//! all-pass `exp(-j 2 pi f tau_d)` per FFT bin on the down-converted symbol (one more FFT and
//! IFFT per radiating symbol, only when the latency is not zero), never rounded to samples.
//! Folding it into H instead (a delay between the up- and the down-conversion) would make the
//! leakage carry phi(t - tau_d - tau_p) - phi(t): with 3.3 ns its phase-noise error rose from
//! -59.4 to -35.7 dB of the leakage, 6.4 dB on the calibrated noise floor, which no calibration
//! removes (it differs every frame).
//!
//! The channel acts on every FFT bin, the whole band the converters pass; proto's valid
//! subcarriers are a subset. All scaling (DAC codes -> sqrt(W) at the element's rated power,
//! channel, sqrt(W) -> ADC codes, the IFFT's 1/N) is folded into the effective channel, so the
//! per-sample work is FFT, one complex multiply per bin, IFFT, noise and rounding.
//!
//! Phase noise within a symbol: the Tx and Rx phases are those of the body's samples, and the
//! received cyclic prefix is a copy of the body's end. The circular convolution therefore wraps
//! the body's end (phase phi(t + N)) where the air carried the cyclic prefix (phi(t)); the
//! difference touches the first tau / Ts samples of a path of delay tau and is the phase change
//! over one symbol (well under 0.1 rad for the default mask).

use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rascene_proto::geometry::{ArrayGeometry, ELEMENTS_PER_ARRAY};
use rascene_proto::modulation::TX_RATED_RMS_CODE;
use rascene_proto::regmap::core::SequencerEntry;
use rascene_proto::regmap::dma::BYTES_PER_SAMPLE;
use rascene_proto::schedule::BeamWeights;
use rascene_proto::Complex32;
use rustfft::{Fft, FftPlanner};

use crate::channel::PairChannels;
use crate::dma_memory::DmaMemory;
use crate::impairments::{ElementErrors, IqImpairment};
use crate::phase_noise::{unit_phasor, PhaseNoiseSynthesizer};
use crate::rf::RfParams;
use crate::scene::Scene;

/// ChaCha stream of the receiver noise (the leakage phases use another stream of the same seed).
const NOISE_STREAM: u64 = 0x4E4F_4953; // "NOIS"

/// The frame shape the core's registers held at the frame start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct FrameShape {
    pub symbols: usize,
    pub fft_size: usize,
    pub cp_len: usize,
}

impl FrameShape {
    pub fn symbol_samples(&self) -> usize {
        self.fft_size + self.cp_len
    }

    pub fn burst_bytes(&self) -> usize {
        self.symbols * self.symbol_samples() * BYTES_PER_SAMPLE
    }
}

/// The beams of one symbol: the sequencer entry and its decoded weights, zero on elements whose
/// enable bit is clear.
#[derive(Debug, Clone)]
pub(crate) struct SymbolBeams {
    pub entry: SequencerEntry,
    pub tx_weights: BeamWeights,
    pub rx_weights: BeamWeights,
}

/// Everything the synthesis of one frame needs, captured under the board lock at the frame start.
pub(crate) struct FrameJob {
    pub shape: FrameShape,
    pub beams: Vec<SymbolBeams>,
    /// The Tx burst, when MM2S held a complete frame and RF is on; otherwise the receiver sees
    /// noise only.
    pub radiating_from: Option<(Arc<DmaMemory>, usize)>,
    /// Where the Rx burst goes (S2MM armed with a complete frame), if anywhere.
    pub receive_into: Option<(Arc<DmaMemory>, usize)>,
    pub scene: Arc<Scene>,
    pub scene_generation: u64,
    /// Kelvin the die has warmed since power-up at the frame start (the element drift).
    pub warmed_k: f64,
}

/// rustfft plans of one FFT size, made once per size.
struct FftPlans {
    size: usize,
    forward: Arc<dyn Fft<f32>>,
    inverse: Arc<dyn Fft<f32>>,
}

/// The board's channel over all FFT bins, in FFT bin order.
struct BinChannels {
    scene_generation: u64,
    fft_size: usize,
    /// `h[pair * fft_size + bin]`.
    h: Vec<Complex32>,
}

pub(crate) struct FrameSynthesizer {
    rf: RfParams,
    geometry: ArrayGeometry,
    carrier_hz: f64,
    sample_rate_hz: f64,
    planner: FftPlanner<f32>,
    plans: Option<FftPlans>,
    channels: Option<BinChannels>,
    noise_rng: ChaCha8Rng,
    element_errors: ElementErrors,
    /// Element factors of the current frame (errors at its temperature).
    tx_element_factors: [Complex32; ELEMENTS_PER_ARRAY],
    rx_element_factors: [Complex32; ELEMENTS_PER_ARRAY],
    tx_iq: IqImpairment,
    rx_iq: IqImpairment,
    adc_step_codes: f32,
    phase_noise: Option<PhaseNoiseSynthesizer>,
    /// Frames synthesised so far: the index of each frame's phase-noise realisation.
    frames_synthesised: u64,
    /// The converters' latency per FFT bin, exp(-j 2 pi f tau_d) / N in FFT bin order (the
    /// 1/N of its IFFT folded in); empty when the latency is zero.
    latency: Vec<Complex32>,
    /// exp(j phi) of the up-conversion at every sample of the frame (empty without phase noise).
    tx_lo: Vec<Complex32>,
    /// exp(j phi_rx) of an independent receiver LO (empty when the LO is shared: then the
    /// down-conversion is conj(tx_lo)).
    rx_lo: Vec<Complex32>,
    tx_bytes: Vec<u8>,
    rx_bytes: Vec<u8>,
    spectrum: Vec<Complex32>,
    fft_scratch: Vec<Complex32>,
    effective_channel: Vec<Complex32>,
}

impl FrameSynthesizer {
    pub fn new(rf: RfParams, geometry: ArrayGeometry, carrier_hz: f64, sample_rate_hz: f64) -> FrameSynthesizer {
        let mut noise_rng = ChaCha8Rng::seed_from_u64(rf.seed);
        noise_rng.set_stream(NOISE_STREAM);
        let element_errors = rf.impairments.element_errors(rf.seed);
        let (tx_element_factors, rx_element_factors) = element_errors.factors(0.0);
        FrameSynthesizer {
            tx_iq: rf.impairments.tx_iq(rf.seed),
            rx_iq: rf.impairments.rx_iq(rf.seed),
            adc_step_codes: rf.impairments.adc_step_codes(),
            element_errors,
            tx_element_factors,
            rx_element_factors,
            phase_noise: None,
            frames_synthesised: 0,
            latency: Vec::new(),
            tx_lo: Vec::new(),
            rx_lo: Vec::new(),
            rf,
            geometry,
            carrier_hz,
            sample_rate_hz,
            planner: FftPlanner::new(),
            plans: None,
            channels: None,
            noise_rng,
            tx_bytes: Vec::new(),
            rx_bytes: Vec::new(),
            spectrum: Vec::new(),
            fft_scratch: Vec::new(),
            effective_channel: Vec::new(),
        }
    }

    /// Synthesises the Rx burst of `job` into its S2MM region; returns the number of I or Q values
    /// at the int16 limits (ADC_CLIP_COUNT).
    pub fn run(&mut self, job: &FrameJob) -> u32 {
        let Some((rx_memory, rx_offset)) = &job.receive_into else { return 0 };
        let shape = job.shape;
        self.prepare(shape, job);
        let frame_index = self.frames_synthesised;
        self.frames_synthesised += 1;
        (self.tx_element_factors, self.rx_element_factors) = self.element_errors.factors(job.warmed_k);
        self.prepare_lo(shape, job.radiating_from.is_some(), frame_index);
        let n = shape.fft_size;
        let cp = shape.cp_len;
        let symbol_bytes = shape.symbol_samples() * BYTES_PER_SAMPLE;
        self.rx_bytes.resize(shape.burst_bytes(), 0);
        if let Some((tx_memory, tx_offset)) = &job.radiating_from {
            self.tx_bytes.resize(shape.burst_bytes(), 0);
            tx_memory.read_into(*tx_offset, &mut self.tx_bytes);
        }
        let codes_per_sqrt_w = self.rf.adc_codes_per_sqrt_w();
        // Per I or Q component: half the complex noise power.
        let noise_sigma =
            ((self.rf.noise_power_per_sample_w(self.sample_rate_hz) / 2.0).sqrt() * codes_per_sqrt_w) as f32;
        // DAC codes -> sqrt(W) at the element's rated power -> ADC codes, and the IFFT's 1/N.
        let gain =
            (self.rf.element_tx_power_w().sqrt() / TX_RATED_RMS_CODE as f64 * codes_per_sqrt_w / n as f64) as f32;
        let mut clipped = 0u32;
        let mut current_entry: Option<SequencerEntry> = None;
        let mut rx_bursts = std::mem::take(&mut self.rx_bytes);
        for (s, rx_symbol) in rx_bursts.chunks_exact_mut(symbol_bytes).enumerate() {
            let beams = &job.beams[s];
            let radiating =
                job.radiating_from.is_some() && self.build_effective_channel(beams, gain, &mut current_entry);
            if radiating {
                // The Tx symbol without its cyclic prefix.
                let body_start = s * shape.symbol_samples() + cp;
                self.apply_channel(body_start * BYTES_PER_SAMPLE..(body_start + n) * BYTES_PER_SAMPLE);
                self.apply_latency();
            } else {
                self.spectrum.fill(Complex32::new(0.0, 0.0));
            }
            // The received symbol with its cyclic prefix: the last `cp` samples, then all `n`.
            let (cp_bytes, body_bytes) = rx_symbol.split_at_mut(cp * BYTES_PER_SAMPLE);
            // Each enabled Rx element's chain adds its own independent noise before the combiner
            // (a symbol with none enabled still digitises one chain's). Not scaled by the weights'
            // magnitudes: the daemon's schedules use |w| = 1.0001 on every enabled element.
            let rx_chains = beams.entry.rx_element_mask.count_ones().max(1);
            let symbol_noise_sigma = noise_sigma * (rx_chains as f32).sqrt();
            let signal = std::mem::take(&mut self.spectrum);
            clipped += self.digitise(&signal[n - cp..], symbol_noise_sigma, cp_bytes);
            clipped += self.digitise(&signal, symbol_noise_sigma, body_bytes);
            self.spectrum = signal;
        }
        rx_memory.write_from(*rx_offset, &rx_bursts);
        self.rx_bytes = rx_bursts;
        clipped
    }

    /// FFT plans, buffers and the bin channels for this frame's shape and scene.
    fn prepare(&mut self, shape: FrameShape, job: &FrameJob) {
        let n = shape.fft_size;
        if self.plans.as_ref().is_none_or(|p| p.size != n) {
            let forward = self.planner.plan_fft_forward(n);
            let inverse = self.planner.plan_fft_inverse(n);
            let scratch = forward.get_inplace_scratch_len().max(inverse.get_inplace_scratch_len());
            self.fft_scratch.resize(scratch, Complex32::new(0.0, 0.0));
            self.plans = Some(FftPlans { size: n, forward, inverse });
            let delay_s = self.rf.impairments.tx_rx_delay_ns * 1e-9;
            self.latency.clear();
            if delay_s != 0.0 {
                let scale = 1.0 / n as f32;
                self.latency
                    .extend(delay_per_bin(n, self.sample_rate_hz / n as f64, delay_s).into_iter().map(|d| d * scale));
            }
        }
        self.spectrum.resize(n, Complex32::new(0.0, 0.0));
        self.effective_channel.resize(n, Complex32::new(0.0, 0.0));
        let stale =
            self.channels.as_ref().is_none_or(|c| c.fft_size != n || c.scene_generation != job.scene_generation);
        if stale {
            self.channels = Some(self.compute_bin_channels(&job.scene, job.scene_generation, n));
        }
    }

    /// Builds the phase-noise synthesis for frames of `frame_samples` samples ahead of the first
    /// frame (its FFT plan and mask take a few ms).
    pub fn precompute_phase_noise(&mut self, frame_samples: usize) {
        let params = &self.rf.impairments.phase_noise;
        if params.enabled && frame_samples >= 2 {
            self.phase_noise =
                Some(PhaseNoiseSynthesizer::new(params, self.carrier_hz, self.sample_rate_hz, frame_samples));
        }
    }

    /// The LO phasors of this frame when it radiates with phase noise on.
    fn prepare_lo(&mut self, shape: FrameShape, radiating: bool, frame_index: u64) {
        let params = &self.rf.impairments.phase_noise;
        if !(radiating && params.enabled) {
            self.tx_lo.clear();
            self.rx_lo.clear();
            return;
        }
        let samples = shape.symbols * shape.symbol_samples();
        if self.phase_noise.as_ref().is_none_or(|p| p.len() != samples) {
            self.phase_noise = Some(PhaseNoiseSynthesizer::new(params, self.carrier_hz, self.sample_rate_hz, samples));
        }
        // A block holds two independent series: a shared LO uses one per frame (two frames per
        // block), independent LOs take both for one frame.
        let shared = params.shared_lo;
        let (block_index, imaginary_part) =
            if shared { (frame_index / 2, frame_index % 2 == 1) } else { (frame_index, false) };
        let block = self.phase_noise.as_mut().expect("made above").realise(self.rf.seed, block_index);
        self.tx_lo.clear();
        self.rx_lo.clear();
        if imaginary_part {
            self.tx_lo.extend(block.iter().map(|phi| unit_phasor(phi.im)));
        } else {
            self.tx_lo.extend(block.iter().map(|phi| unit_phasor(phi.re)));
        }
        if !shared {
            self.rx_lo.extend(block.iter().map(|phi| unit_phasor(phi.im)));
        }
    }

    fn compute_bin_channels(&self, scene: &Scene, scene_generation: u64, n: usize) -> BinChannels {
        let half = (n / 2) as i64;
        let offsets: Vec<i64> = (-half..half).collect();
        let spacing = self.sample_rate_hz / n as f64;
        let ascending =
            PairChannels::compute_at_offsets(scene, &self.geometry, self.carrier_hz, spacing, &offsets, &self.rf);
        let mut h = vec![Complex32::new(0.0, 0.0); ELEMENTS_PER_ARRAY * ELEMENTS_PER_ARRAY * n];
        for tx in 0..ELEMENTS_PER_ARRAY {
            for rx in 0..ELEMENTS_PER_ARRAY {
                let pair = tx * ELEMENTS_PER_ARRAY + rx;
                let bins = &mut h[pair * n..(pair + 1) * n];
                // Ascending offsets -N/2 .. N/2-1 are FFT bins N/2 .. N-1 then 0 .. N/2-1.
                bins.copy_from_slice(ascending.pair(tx, rx));
                bins.rotate_left(n / 2);
            }
        }
        BinChannels { scene_generation, fft_size: n, h }
    }

    /// Sets `effective_channel` to the scaled beamformed channel of `beams` unless the previous
    /// symbol used the same entry; returns false when no element pair is enabled.
    fn build_effective_channel(
        &mut self,
        beams: &SymbolBeams,
        gain: f32,
        current: &mut Option<SequencerEntry>,
    ) -> bool {
        let enabled = beams.entry.tx_element_mask != 0 && beams.entry.rx_element_mask != 0;
        if !enabled || *current == Some(beams.entry) {
            return enabled;
        }
        let channels = self.channels.as_ref().expect("prepared before use");
        let n = channels.fft_size;
        self.effective_channel.fill(Complex32::new(0.0, 0.0));
        for (tx, w_tx) in beams.tx_weights.iter().enumerate() {
            if beams.entry.tx_element_mask & (1 << tx) == 0 {
                continue;
            }
            for (rx, w_rx) in beams.rx_weights.iter().enumerate() {
                if beams.entry.rx_element_mask & (1 << rx) == 0 {
                    continue;
                }
                let weight = w_tx * self.tx_element_factors[tx] * w_rx * self.rx_element_factors[rx] * gain;
                let pair = tx * ELEMENTS_PER_ARRAY + rx;
                for (acc, h) in self.effective_channel.iter_mut().zip(&channels.h[pair * n..(pair + 1) * n]) {
                    *acc += weight * h;
                }
            }
        }
        *current = Some(beams.entry);
        true
    }

    /// `spectrum` <- LO_rx * IFFT(effective_channel * FFT(LO_tx * tx(samples))) for the Tx
    /// samples at byte range `tx_body` of `tx_bytes` (tx() the transmitter's IQ imbalance and DC
    /// offset), unnormalised (the 1/N is in the effective channel).
    fn apply_channel(&mut self, tx_body: std::ops::Range<usize>) {
        let tx_iq = self.tx_iq;
        let samples = tx_body.start / BYTES_PER_SAMPLE..tx_body.end / BYTES_PER_SAMPLE;
        for (x, sample) in self.spectrum.iter_mut().zip(self.tx_bytes[tx_body].chunks_exact(BYTES_PER_SAMPLE)) {
            let i = i16::from_le_bytes([sample[0], sample[1]]);
            let q = i16::from_le_bytes([sample[2], sample[3]]);
            *x = tx_iq.apply(Complex32::new(i as f32, q as f32));
        }
        if let Some(lo) = self.tx_lo.get(samples.clone()) {
            for (x, p) in self.spectrum.iter_mut().zip(lo) {
                *x *= p;
            }
        }
        let plans = self.plans.as_ref().expect("prepared before use");
        plans.forward.process_with_scratch(&mut self.spectrum, &mut self.fft_scratch);
        for (x, h) in self.spectrum.iter_mut().zip(&self.effective_channel) {
            *x *= h;
        }
        plans.inverse.process_with_scratch(&mut self.spectrum, &mut self.fft_scratch);
        // The down-conversion: exp(-j phi_rx(t)).
        let rx_lo = if self.rx_lo.is_empty() { &self.tx_lo } else { &self.rx_lo };
        if let Some(lo) = rx_lo.get(samples) {
            for (x, p) in self.spectrum.iter_mut().zip(lo) {
                *x *= p.conj();
            }
        }
    }

    /// The converters' latency on the down-converted symbol in `spectrum` (module docs): the
    /// received stream delayed by tau_d, after the down-conversion's phase noise, so that the
    /// phase noise's decorrelation depends on the RF path alone.
    fn apply_latency(&mut self) {
        if self.latency.is_empty() {
            return;
        }
        let plans = self.plans.as_ref().expect("prepared before use");
        plans.forward.process_with_scratch(&mut self.spectrum, &mut self.fft_scratch);
        for (x, d) in self.spectrum.iter_mut().zip(&self.latency) {
            *x *= d;
        }
        plans.inverse.process_with_scratch(&mut self.spectrum, &mut self.fft_scratch);
    }

    /// Adds noise to `signal` (ADC codes), applies the receiver's IQ imbalance and DC offset,
    /// quantises to the ADC's step and writes the int16 I/Q pairs to `out`; returns how many
    /// values hit the int16 limits.
    fn digitise(&mut self, signal: &[Complex32], noise_sigma: f32, out: &mut [u8]) -> u32 {
        let mut clipped = 0;
        let step = self.adc_step_codes;
        let per_step = 1.0 / step;
        let mut quantise = |v: f32| -> i16 {
            // MSB-aligned converter codes; the int16 word saturates at its limits.
            let code = ((v * per_step).round() * step).clamp(i16::MIN as f32, i16::MAX as f32) as i16;
            clipped += u32::from(code == i16::MIN || code == i16::MAX);
            code
        };
        let rx_iq = self.rx_iq;
        for (x, sample) in signal.iter().zip(out.chunks_exact_mut(BYTES_PER_SAMPLE)) {
            let noise_i: f32 = self.noise_rng.sample(StandardNormal);
            let noise_q: f32 = self.noise_rng.sample(StandardNormal);
            let received = rx_iq.apply(Complex32::new(x.re + noise_sigma * noise_i, x.im + noise_sigma * noise_q));
            let i = quantise(received.re);
            let q = quantise(received.im);
            sample[..2].copy_from_slice(&i.to_le_bytes());
            sample[2..].copy_from_slice(&q.to_le_bytes());
        }
        clipped
    }
}

/// exp(-j 2 pi f tau) at the baseband frequency f of every bin of an `n`-point FFT of bin
/// spacing `spacing_hz`, in FFT bin order (0 .. N/2-1, then -N/2 .. -1): a delay by `delay_s`,
/// never rounded to samples.
fn delay_per_bin(n: usize, spacing_hz: f64, delay_s: f64) -> Vec<Complex32> {
    let half = (n / 2) as i64;
    (0..n as i64)
        .map(|bin| {
            let f = (if bin < half { bin } else { bin - n as i64 }) as f64 * spacing_hz;
            let (sin, cos) = (-std::f64::consts::TAU * f * delay_s).sin_cos();
            Complex32::new(cos as f32, sin as f32)
        })
        .collect()
}
