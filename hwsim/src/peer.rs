//! The remote peer: a receiver elsewhere in the room that demodulates the payload the board
//! airs (`proto/PAYLOAD.md`) with proto's reference payload receiver ([`PayloadReceiver`]).
//!
//! # Lanes
//!
//! Payload rides two kinds of symbols, each its own byte stream of whole packets (a *lane*),
//! parsed by its own [`PayloadReceiver`]:
//! - the **communication lane**: the communication stream aired between sensing bursts
//!   (register map 1.1, `proto/REGISTER_MAP.md`), every symbol through COMM_BEAM;
//! - the **sensing lane**: the symbols of every sensing frame burst that radiated (MM2S held a
//!   complete frame and RF was on), in order, each through **its own** sequencer entry's Tx beam
//!   and element mask (one-hot: one element per symbol, 16 distinct links).
//!
//! Both lanes feed one reorder stage (below). The two lanes use independent noise streams, so
//! each lane's reception depends only on its own symbols, whatever their interleaving.
//!
//! # Link model
//!
//! Free-space line of sight, exact in the frequency domain (no sample-rate rounding of any
//! delay). Tx element e sits at p_e (the board's [`ArrayGeometry`], sensor frame: the array at
//! the origin facing +y), the peer's antenna at P, d_e = |P - p_e|. On valid subcarrier i, at
//! f_k = carrier + k * spacing (k = `subcarrier_offset(i)`):
//!
//! ```text
//! H(k) = sum_e w_e sqrt(P_elem G_elem(P - p_e)) sqrt(G_peer) c / (4 pi f_k d_e)
//!              exp(-j 2 pi f_k (d_e / c - D / fs)) oxygen(d_e)
//! ```
//!
//! with w_e the Tx weights the symbol was aired with: the Sivers chip's vector for COMM_BEAM
//! (communication lane) or for the symbol's sequencer entry (sensing lane), decoded as the chip
//! decodes them, zero on elements the mask disables (exactly what the sensing synthesis
//! radiates), P_elem the element's rated power ([`RfParams::element_tx_power_w`]), G_elem its
//! pattern ([`RfParams::element_gain_toward`]), oxygen the absorption of the path
//! ([`RfParams::path_amplitude_factor`]) and D = round(|P| fs / c) the bulk delay in samples,
//! which the peer's timing removes. H is in sqrt(W) per unit of RMS-normalised drive: a symbol
//! whose samples have the RMS `TX_RATED_RMS_CODE` drives each element at its rated power (as in
//! the sensing synthesis). H is computed once per (beam index, element mask, Tx table
//! generation) and cached.
//!
//! The peer's FFT window starts `timing_offset_samples` = o (<= 0) samples before the body of
//! each aired symbol, inside its cyclic prefix. Since the prefix is a copy of the body's end,
//! that window is exactly the body cyclically shifted: the received spectrum carries
//! exp(+j 2 pi k o / N), which the receiver's pilot-slope estimate removes (within +-32
//! samples). The received valid subcarriers are
//!
//! ```text
//! Y(k) = H(k) / TX_RATED_RMS_CODE * FFT_N(aired samples from body start + o)[bin of k] + n_k
//! ```
//!
//! (unnormalised FFT), n_k complex Gaussian of variance N k T F fs (T = 290 K, F the peer's
//! noise figure): white noise of k T F fs per sample. The modelled transmitter is the ideal one:
//! the sensing chain's element errors, IQ imbalance, DC offsets and phase noise are not applied
//! to the peer's link (on either lane).
//!
//! The link budget of a beam is mean_k |H(k)|^2 N / (V k T F fs): the SNR per subcarrier of a
//! symbol of unit average subcarrier power (every payload symbol on average) at the rated drive,
//! `proto::modulation::tx_codes_per_unit`; [`PeerStats::link_snr_db`] is COMM_BEAM's.
//!
//! # Reorder and delivery
//!
//! Packets of one stream share one sequence space across both lanes and may arrive out of
//! order between them, or twice (the transmitter resends a sensing frame's packets when it
//! cannot know they were aired). Per stream id the reorder stage delivers packets in sequence
//! order from sequence 0: a packet at the next sequence is delivered at once (with any held
//! packets it makes contiguous); one ahead of a missing sequence is held; one whose sequence
//! was delivered or is held already is dropped ([`PeerStats::duplicates`]), as is one whose
//! sequence was given up ([`PeerStats::late`]). A gap is given up (skipped to the lowest held
//! sequence, the missing numbers counted in [`PeerStats::sequence_gaps`], a warning logged)
//! once the oldest packet held behind it has waited [`PeerConfig::reorder_timeout_ms`], or
//! when more than [`MAX_HELD_PACKETS`] packets of the stream are held. So no packet is held
//! longer than the timeout (plus the owning thread's wake-up), and a lane that loses every
//! packet it carries costs latency, not throughput.
//!
//! With [`PeerConfig::output`] each delivered packet is appended to the file as `u64 LE
//! sequence | u16 LE stream_id | u32 LE payload_len | payload`, in delivery order (strictly
//! increasing sequence per stream), through a buffer flushed at the end of every communication
//! transfer (before the board shows the transfer complete), of every sensing frame, whenever held
//! packets were delivered, and when the board is dropped (which first delivers the packets
//! still held, giving their gaps up).

use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rascene_proto::error::check_range;
use rascene_proto::geometry::{ArrayGeometry, ELEMENTS_PER_ARRAY};
use rascene_proto::modulation::TX_RATED_RMS_CODE;
use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::payload::{Modulation, PacketError, PayloadReceiver, RxPacket, SymbolLayout};
use rascene_proto::regmap::dma::BYTES_PER_SAMPLE;
use rascene_proto::schedule::BeamWeights;
use rascene_proto::{
    Complex32, Complex64, ConfigError, BOLTZMANN_J_PER_K, NOISE_REFERENCE_TEMPERATURE_K, SPEED_OF_LIGHT_M_S,
};
use rustfft::{Fft, FftPlanner};
use serde::Deserialize;

use crate::rf::{db_to_power_ratio, RfParams};

/// Largest early start of the peer's FFT window, samples: the reference receiver's pilot slope
/// is unambiguous within +-fft_size / 32 (+-32 at the default 1024).
pub const MAX_TIMING_ADVANCE_SAMPLES: i32 = 32;

/// Pilot coherence from which a received symbol counts as a payload symbol for
/// [`PeerStats::snr_db`] and [`PeerStats::sensing_snr_db`] (a plain fill symbol, which has no
/// pilots, stays near 1/sqrt(pilots)).
pub const PAYLOAD_SYMBOL_COHERENCE: f32 = 0.5;

/// Packets of one stream the reorder stage holds at most: one more gives the oldest gap up.
pub const MAX_HELD_PACKETS: usize = 16384;

/// ChaCha streams of the peer's receiver noise, per lane.
const PEER_NOISE_STREAM: u64 = 0x5045_4552; // "PEER": the communication lane
const SENSING_NOISE_STREAM: u64 = 0x5053_4E53; // "PSNS": the sensing lane

/// Cached links at most (one-hot's sensing lane uses 16, the stream one per COMM_BEAM); the
/// cache is emptied when full (tables rewritten many times).
const LINK_CACHE_ENTRIES: usize = 256;

/// Given-up sequence ranges remembered per stream, to tell a late packet from a duplicate.
const SKIPPED_RANGES: usize = 1024;

/// The remote receiver of the payload (`[sim.peer]`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PeerConfig {
    /// Position of the peer's antenna in the sensor frame (the array at the origin, facing +y), m.
    pub position_m: [f64; 3],
    /// The peer's antenna gain toward the board, dBi.
    pub antenna_gain_dbi: f64,
    /// The peer receiver's noise figure, dB.
    pub noise_figure_db: f64,
    /// Modulation of the payload symbols the peer expects (both lanes).
    pub modulation: Modulation,
    /// Where the peer's FFT window starts relative to the body of each symbol, samples:
    /// negative is early, inside the cyclic prefix. max(-32, -cyclic_prefix) to 0. (With a
    /// CP_LEN register shorter than this advance the window starts at the symbol's first sample.)
    pub timing_offset_samples: i32,
    /// How long the reorder stage waits for a missing sequence, ms (1 to 60 000): a gap is given
    /// up once the oldest packet held behind it has waited this long.
    pub reorder_timeout_ms: u64,
    /// File the delivered packets are appended to (created, or truncated, with the board).
    pub output: Option<PathBuf>,
    /// Seed of the peer's receiver noise.
    pub seed: u64,
}

impl Default for PeerConfig {
    fn default() -> Self {
        PeerConfig {
            position_m: [0.0, 10.0, 0.0],
            antenna_gain_dbi: 10.0,
            noise_figure_db: 7.0,
            modulation: Modulation::Qpsk,
            timing_offset_samples: -8,
            reorder_timeout_ms: 2000,
            output: None,
            seed: 7,
        }
    }
}

impl PeerConfig {
    /// Checks every field against its range, naming it `peer.<field>`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let p = self.position_m;
        let distance = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        if !(p.iter().all(|c| c.is_finite()) && (0.1..=10_000.0).contains(&distance)) {
            return Err(ConfigError::out_of_range(
                "peer.position_m",
                format!("{p:?}"),
                "finite coordinates 0.1 m to 10 km from the array",
            ));
        }
        check_range("peer.antenna_gain_dbi", self.antenna_gain_dbi, -10.0, 50.0, "dBi")?;
        check_range("peer.noise_figure_db", self.noise_figure_db, 0.0, 30.0, "dB")?;
        check_range(
            "peer.timing_offset_samples",
            self.timing_offset_samples,
            -MAX_TIMING_ADVANCE_SAMPLES,
            0,
            "samples",
        )?;
        check_range("peer.reorder_timeout_ms", self.reorder_timeout_ms, 1, 60_000, "ms")?;
        Ok(())
    }

    /// [`Self::validate`], and the timing offset within the numerology's cyclic prefix.
    pub fn validate_for(&self, numerology: &OfdmNumerology) -> Result<(), ConfigError> {
        self.validate()?;
        let earliest = -(numerology.cyclic_prefix.min(MAX_TIMING_ADVANCE_SAMPLES as usize) as i32);
        check_range("peer.timing_offset_samples", self.timing_offset_samples, earliest, 0, "samples")
    }

    /// The peer's noise power per complex sample, k T F fs (W).
    pub fn noise_power_per_sample_w(&self, sample_rate_hz: f64) -> f64 {
        BOLTZMANN_J_PER_K * NOISE_REFERENCE_TEMPERATURE_K * db_to_power_ratio(self.noise_figure_db) * sample_rate_hz
    }
}

/// What the peer received, since the board was created.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PeerStats {
    /// Communication-lane symbols demodulated (aired symbols of another FFT size than the
    /// numerology's are not).
    pub symbols: u64,
    /// Sensing-lane symbols demodulated: every symbol of every radiated sensing burst (bursts of
    /// another FFT size than the numerology's are not).
    pub sensing_symbols: u64,
    /// Packets delivered: both CRCs passed, each sequence of a stream once, in sequence order.
    pub packets: u64,
    /// Payload bytes of the delivered packets.
    pub payload_bytes: u64,
    /// Of `packets`, those first received on the sensing lane.
    pub sensing_packets: u64,
    /// Sync words whose header failed (CRC, version or length), both lanes.
    pub header_errors: u64,
    /// Packets whose payload CRC failed, both lanes.
    pub payload_crc_errors: u64,
    /// Missing sequence numbers the reorder stage gave up (skipped), per stream from sequence 0.
    pub sequence_gaps: u64,
    /// Packets that arrived ahead of a missing earlier sequence of their stream (held, then
    /// delivered in order).
    pub reordered: u64,
    /// Packets dropped because their sequence had been delivered or was held already.
    pub duplicates: u64,
    /// Packets dropped because their sequence had been given up (counted in `sequence_gaps`)
    /// before they arrived.
    pub late: u64,
    /// Packets held in the reorder stage now (all streams).
    pub held: u64,
    /// Packets delivered at or below the last delivered sequence of their stream: 0 by
    /// construction since the reorder stage (kept for its earlier users).
    pub out_of_order: u64,
    /// Sequence of the last delivered packet (any stream).
    pub last_sequence: Option<u64>,
    /// Mean, in dB, of the receiver's per-symbol SNR estimates ([`rascene_proto::payload::ChannelEstimate`])
    /// over the communication lane's payload symbols (pilot coherence >=
    /// [`PAYLOAD_SYMBOL_COHERENCE`]); NaN before one.
    pub snr_db: f64,
    /// The same over the sensing lane's payload symbols; NaN before one.
    pub sensing_snr_db: f64,
    /// The link budget of COMM_BEAM: mean_k |H(k)|^2 * symbol power / noise per bin at rated
    /// power (module documentation); NaN before the first communication symbol is aired.
    pub link_snr_db: f64,
}

/// What a computed link belongs to: the Tx beam index and element mask as a COMM_BEAM word
/// (`regmap::core::comm_beam_word`, for the stream and for sequencer entries alike), and the Tx
/// table's generation.
pub(crate) type LinkKey = (u32, u64);

/// A radiated sensing burst, copied out of the MM2S buffer for the peer (board thread to the
/// communication thread).
#[derive(Debug, Default)]
pub(crate) struct SensingBurst {
    pub fft_size: usize,
    pub cp_len: usize,
    /// Per symbol, in order: its link key and Tx weights (the sequencer entry's vector, zero on
    /// the elements its mask disables).
    pub symbols: Vec<(LinkKey, BeamWeights)>,
    /// The burst's int16 I/Q bytes, symbol after symbol, each cyclic prefix first.
    pub bytes: Vec<u8>,
}

/// Which symbols a packet rode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Lane {
    Comm = 0,
    Sensing = 1,
}

/// H(k) / TX_RATED_RMS_CODE on the valid subcarriers (ascending) of one beam, and its budget.
struct Link {
    h: Vec<Complex32>,
    snr_db: f64,
}

/// The free-space links from the board's Tx elements to the peer, per beam (cached).
struct LinkModel {
    rf: RfParams,
    tx_elements_m: Vec<[f64; 3]>,
    position_m: [f64; 3],
    peer_gain: f64,
    carrier_hz: f64,
    sample_rate_hz: f64,
    spacing_hz: f64,
    fft_size: usize,
    offsets: Vec<i64>,
    noise_w: f64,
    cache: HashMap<LinkKey, Link>,
}

impl LinkModel {
    /// The link of `key`, computed from `weights` (zero on disabled elements) on first use.
    fn get(&mut self, key: LinkKey, weights: &BeamWeights) -> &Link {
        if !self.cache.contains_key(&key) {
            if self.cache.len() >= LINK_CACHE_ENTRIES {
                self.cache.clear();
            }
            let link = self.compute(weights);
            self.cache.insert(key, link);
        }
        &self.cache[&key]
    }

    /// H(k) of the module documentation for `weights`, and its link budget.
    fn compute(&self, weights: &BeamWeights) -> Link {
        let c = SPEED_OF_LIGHT_M_S;
        let p = self.position_m;
        let centre = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        let bulk_delay_s = (centre * self.sample_rate_hz / c).round() / self.sample_rate_hz;
        let element_power_w = self.rf.element_tx_power_w();
        // Per element: distance, and the frequency-independent amplitude sqrt(P G_e G_peer) c / (4 pi d) oxygen.
        let legs: Vec<(Complex64, f64, f64)> = (0..ELEMENTS_PER_ARRAY)
            .filter(|&e| weights[e] != Complex32::new(0.0, 0.0))
            .map(|e| {
                let pe = self.tx_elements_m[e];
                let direction = [p[0] - pe[0], p[1] - pe[1], p[2] - pe[2]];
                let d = (direction[0].powi(2) + direction[1].powi(2) + direction[2].powi(2)).sqrt();
                let amplitude = (element_power_w * self.rf.element_gain_toward(direction) * self.peer_gain).sqrt() * c
                    / (4.0 * std::f64::consts::PI * d)
                    * self.rf.path_amplitude_factor(d);
                let w = Complex64::new(weights[e].re as f64, weights[e].im as f64);
                (w, d, amplitude)
            })
            .collect();
        let mut power_sum = 0.0;
        let h = self
            .offsets
            .iter()
            .map(|&k| {
                let f = self.carrier_hz + k as f64 * self.spacing_hz;
                let mut sum = Complex64::new(0.0, 0.0);
                for &(w, d, amplitude) in &legs {
                    let cycles = f * (d / c - bulk_delay_s);
                    let phase = -std::f64::consts::TAU * (cycles - cycles.round());
                    sum += w * Complex64::from_polar(amplitude / f, phase);
                }
                power_sum += sum.norm_sqr();
                let scaled = sum / TX_RATED_RMS_CODE as f64;
                Complex32::new(scaled.re as f32, scaled.im as f32)
            })
            .collect();
        let v = self.offsets.len() as f64;
        let snr_db = 10.0 * (power_sum / v * self.fft_size as f64 / (v * self.noise_w)).log10();
        Link { h, snr_db }
    }
}

/// The peer's antenna, FFT window and receiver noise: aired symbol in, Y(k) out.
struct FrontEnd {
    fft_size: usize,
    timing_offset_samples: i32,
    bins: Vec<usize>,
    fft: Arc<dyn Fft<f32>>,
    scratch: Vec<Complex32>,
    window: Vec<Complex32>,
    y: Vec<Complex32>,
    /// Per I or Q component: half the complex noise power N k T F fs of a bin.
    noise_sigma: f32,
}

impl FrontEnd {
    /// Y(k) on the valid subcarriers of one aired symbol (`symbol`: its int16 I/Q bytes, cyclic
    /// prefix of `cp_len` samples first) through the link `h`, with noise from `rng`.
    fn observe(&mut self, symbol: &[u8], cp_len: usize, h: &[Complex32], rng: &mut ChaCha8Rng) -> &[Complex32] {
        let n = self.fft_size;
        debug_assert_eq!(symbol.len(), (n + cp_len) * BYTES_PER_SAMPLE);
        let advance = (-self.timing_offset_samples).clamp(0, cp_len as i32) as usize;
        let start = (cp_len - advance) * BYTES_PER_SAMPLE;
        let body = &symbol[start..start + n * BYTES_PER_SAMPLE];
        for (x, b) in self.window.iter_mut().zip(body.chunks_exact(BYTES_PER_SAMPLE)) {
            *x = Complex32::new(i16::from_le_bytes([b[0], b[1]]) as f32, i16::from_le_bytes([b[2], b[3]]) as f32);
        }
        self.fft.process_with_scratch(&mut self.window, &mut self.scratch);
        let sigma = self.noise_sigma;
        for ((y, &bin), h) in self.y.iter_mut().zip(&self.bins).zip(h) {
            let noise_i: f32 = rng.sample(StandardNormal);
            let noise_q: f32 = rng.sample(StandardNormal);
            *y = h * self.window[bin] + Complex32::new(sigma * noise_i, sigma * noise_q);
        }
        &self.y
    }
}

/// One lane's receiver: its parser, its noise, its counters.
struct LaneRx {
    receiver: PayloadReceiver,
    rng: ChaCha8Rng,
    symbols: u64,
    snr_sum_db: f64,
    snr_symbols: u64,
}

impl LaneRx {
    fn new(layout: SymbolLayout, modulation: Modulation, seed: u64, stream: u64) -> LaneRx {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(stream);
        LaneRx { receiver: PayloadReceiver::new(layout, modulation), rng, symbols: 0, snr_sum_db: 0.0, snr_symbols: 0 }
    }

    fn snr_db(&self) -> f64 {
        if self.snr_symbols == 0 {
            f64::NAN
        } else {
            self.snr_sum_db / self.snr_symbols as f64
        }
    }
}

/// A packet waiting in the reorder stage for an earlier sequence.
struct HeldPacket {
    lane: Lane,
    arrived: Instant,
    payload: Vec<u8>,
}

/// One stream's reorder state.
#[derive(Default)]
struct StreamOrder {
    /// The next sequence to deliver.
    next: u64,
    held: BTreeMap<u64, HeldPacket>,
    /// (arrival, sequence) of every held packet: the first is the oldest.
    arrivals: BTreeSet<(Instant, u64)>,
    /// Given-up ranges [from, to), ascending and disjoint (the last [`SKIPPED_RANGES`]).
    skipped: VecDeque<(u64, u64)>,
}

impl StreamOrder {
    fn was_skipped(&self, sequence: u64) -> bool {
        let after = self.skipped.partition_point(|&(from, _)| from <= sequence);
        after > 0 && sequence < self.skipped[after - 1].1
    }
}

/// Counters of the reorder stage.
#[derive(Debug, Default, Clone, Copy)]
struct OrderCounts {
    packets: u64,
    payload_bytes: u64,
    sensing_packets: u64,
    sequence_gaps: u64,
    reordered: u64,
    duplicates: u64,
    late: u64,
    held: u64,
    last_sequence: Option<u64>,
}

/// The packet records file.
struct Output {
    path: PathBuf,
    writer: BufWriter<File>,
}

/// The merge of both lanes: per stream, delivery in sequence order (module documentation).
struct Reorder {
    timeout: Duration,
    streams: HashMap<u16, StreamOrder>,
    output: Option<Output>,
    counts: OrderCounts,
    /// Held packets were delivered since the owner last flushed.
    released: bool,
}

impl Reorder {
    fn new(timeout: Duration, output: Option<Output>) -> Reorder {
        Reorder { timeout, streams: HashMap::new(), output, counts: OrderCounts::default(), released: false }
    }

    /// A packet that passed both CRCs on `lane` at `now`.
    fn accept(&mut self, lane: Lane, packet: RxPacket<'_>, now: Instant) {
        let Reorder { streams, output, counts, released, .. } = self;
        let (id, sequence) = (packet.stream_id, packet.sequence);
        let stream = streams.entry(id).or_default();
        if sequence < stream.next {
            if stream.was_skipped(sequence) {
                counts.late += 1;
            } else {
                counts.duplicates += 1;
            }
            return;
        }
        if sequence > stream.next {
            if stream.held.contains_key(&sequence) {
                counts.duplicates += 1;
                return;
            }
            stream.held.insert(sequence, HeldPacket { lane, arrived: now, payload: packet.payload.to_vec() });
            stream.arrivals.insert((now, sequence));
            counts.reordered += 1;
            counts.held += 1;
            if stream.held.len() > MAX_HELD_PACKETS {
                give_up(id, stream, output, counts, "more than 16384 packets held");
                *released = true;
            }
            return;
        }
        deliver(output, counts, lane, id, sequence, packet.payload);
        stream.next = sequence.saturating_add(1);
        *released |= release_contiguous(id, stream, output, counts);
    }

    /// When the oldest held packet's wait ends, if any is held.
    fn deadline(&self) -> Option<Instant> {
        self.streams.values().filter_map(|s| s.arrivals.first()).map(|&(t, _)| t + self.timeout).min()
    }

    /// Gives up every gap whose oldest held packet has waited the timeout at `now`.
    fn expire(&mut self, now: Instant) {
        let Reorder { timeout, streams, output, counts, released } = self;
        for (&id, stream) in streams.iter_mut() {
            while stream.arrivals.first().is_some_and(|&(t, _)| now.saturating_duration_since(t) >= *timeout) {
                give_up(id, stream, output, counts, "reorder timeout");
                *released = true;
            }
        }
    }

    /// Delivers everything held, giving every gap up (the peer is going away).
    fn release_all(&mut self) {
        let Reorder { streams, output, counts, released, .. } = self;
        for (&id, stream) in streams.iter_mut() {
            while !stream.held.is_empty() {
                give_up(id, stream, output, counts, "the board is dropped");
                *released = true;
            }
        }
    }

    fn flush(&mut self) {
        self.released = false;
        if let Some(out) = self.output.as_mut() {
            if let Err(e) = out.writer.flush() {
                tracing::error!(
                    "simulated peer: cannot write {}: {e}; no more packets are recorded",
                    out.path.display()
                );
                self.output = None;
            }
        }
    }
}

/// Skips `stream`'s first gap: to its lowest held sequence, counting the missing numbers, and
/// delivers what that makes contiguous.
fn give_up(id: u16, stream: &mut StreamOrder, output: &mut Option<Output>, counts: &mut OrderCounts, why: &str) {
    let Some((&lowest, _)) = stream.held.first_key_value() else { return };
    let missing = lowest - stream.next;
    tracing::warn!(
        stream_id = id,
        "simulated peer: {why}: sequences {} to {} given up ({missing} missing)",
        stream.next,
        lowest - 1
    );
    counts.sequence_gaps += missing;
    if stream.skipped.len() == SKIPPED_RANGES {
        stream.skipped.pop_front();
    }
    stream.skipped.push_back((stream.next, lowest));
    stream.next = lowest;
    release_contiguous(id, stream, output, counts);
}

/// Delivers the held packets from `stream.next` on while they are contiguous; whether any was.
fn release_contiguous(
    id: u16,
    stream: &mut StreamOrder,
    output: &mut Option<Output>,
    counts: &mut OrderCounts,
) -> bool {
    let mut any = false;
    while let Some(entry) = stream.held.first_entry() {
        if *entry.key() != stream.next {
            break;
        }
        let (sequence, packet) = entry.remove_entry();
        stream.arrivals.remove(&(packet.arrived, sequence));
        counts.held -= 1;
        deliver(output, counts, packet.lane, id, sequence, &packet.payload);
        stream.next = sequence.saturating_add(1);
        any = true;
    }
    any
}

/// Counts and records one delivered packet.
fn deliver(output: &mut Option<Output>, counts: &mut OrderCounts, lane: Lane, id: u16, sequence: u64, payload: &[u8]) {
    counts.packets += 1;
    counts.payload_bytes += payload.len() as u64;
    counts.sensing_packets += (lane == Lane::Sensing) as u64;
    counts.last_sequence = Some(sequence);
    if let Some(out) = output.as_mut() {
        let w = &mut out.writer;
        let written = w
            .write_all(&sequence.to_le_bytes())
            .and_then(|()| w.write_all(&id.to_le_bytes()))
            .and_then(|()| w.write_all(&(payload.len() as u32).to_le_bytes()))
            .and_then(|()| w.write_all(payload));
        if let Err(e) = written {
            tracing::error!("simulated peer: cannot write {}: {e}; no more packets are recorded", out.path.display());
            *output = None;
        }
    }
}

/// The peer's receiver, owned by the board's communication thread.
pub(crate) struct Peer {
    links: LinkModel,
    front_end: FrontEnd,
    lanes: [LaneRx; 2],
    merge: Reorder,
    /// The COMM_BEAM link of [`PeerStats::link_snr_db`].
    comm_key: Option<LinkKey>,
    stats: PeerStats,
    warned_fft_size: bool,
}

impl Peer {
    /// The peer of `config` listening to a board of `numerology`, `rf` and `geometry`; creates
    /// (truncates) the output file.
    pub(crate) fn new(
        config: PeerConfig,
        numerology: &OfdmNumerology,
        rf: &RfParams,
        geometry: &ArrayGeometry,
    ) -> Result<Peer, ConfigError> {
        config.validate_for(numerology)?;
        let layout = SymbolLayout::new(numerology)?;
        let output = match &config.output {
            Some(path) => {
                let file = File::create(path).map_err(|e| {
                    ConfigError::invalid("peer.output", format!("cannot create {}: {e}", path.display()))
                })?;
                Some(Output { path: path.clone(), writer: BufWriter::with_capacity(1 << 20, file) })
            }
            None => None,
        };
        let n = numerology.fft_size;
        let fft = FftPlanner::<f32>::new().plan_fft_forward(n);
        let scratch = vec![Complex32::new(0.0, 0.0); fft.get_inplace_scratch_len()];
        let v = numerology.valid_subcarriers;
        let noise_w = config.noise_power_per_sample_w(numerology.sample_rate_hz);
        Ok(Peer {
            links: LinkModel {
                rf: rf.clone(),
                tx_elements_m: geometry.tx_elements_m.clone(),
                position_m: config.position_m,
                peer_gain: db_to_power_ratio(config.antenna_gain_dbi),
                carrier_hz: numerology.carrier_hz,
                sample_rate_hz: numerology.sample_rate_hz,
                spacing_hz: numerology.subcarrier_spacing_hz(),
                fft_size: n,
                offsets: (0..v).map(|i| numerology.subcarrier_offset(i)).collect(),
                noise_w,
                cache: HashMap::new(),
            },
            front_end: FrontEnd {
                fft_size: n,
                timing_offset_samples: config.timing_offset_samples,
                bins: numerology.valid_bins(),
                fft,
                scratch,
                window: vec![Complex32::new(0.0, 0.0); n],
                y: vec![Complex32::new(0.0, 0.0); v],
                noise_sigma: ((n as f64 * noise_w) / 2.0).sqrt() as f32,
            },
            lanes: [
                LaneRx::new(layout.clone(), config.modulation, config.seed, PEER_NOISE_STREAM),
                LaneRx::new(layout, config.modulation, config.seed, SENSING_NOISE_STREAM),
            ],
            merge: Reorder::new(Duration::from_millis(config.reorder_timeout_ms), output),
            comm_key: None,
            stats: PeerStats {
                snr_db: f64::NAN,
                sensing_snr_db: f64::NAN,
                link_snr_db: f64::NAN,
                ..PeerStats::default()
            },
            warned_fft_size: false,
        })
    }

    pub(crate) fn stats(&self) -> PeerStats {
        self.stats
    }

    /// Whether symbols of `fft_size` can be received (warns once when not).
    fn accepts_fft_size(&mut self, fft_size: usize, what: &str) -> bool {
        if fft_size == self.front_end.fft_size {
            return true;
        }
        if !self.warned_fft_size {
            tracing::warn!(
                fft_size,
                peer_fft_size = self.front_end.fft_size,
                "simulated peer: {what} of another FFT size than the numerology's are not received"
            );
            self.warned_fft_size = true;
        }
        false
    }

    /// Receives one aired communication symbol (`symbol`: its int16 I/Q bytes, cyclic prefix
    /// first) of the shape the core's registers gave it, through COMM_BEAM's link `key` of Tx
    /// weights `weights` (zero on disabled elements).
    pub(crate) fn receive_comm_symbol(
        &mut self,
        key: LinkKey,
        weights: &BeamWeights,
        symbol: &[u8],
        fft_size: usize,
        cp_len: usize,
    ) {
        if !self.accepts_fft_size(fft_size, "communication symbols") {
            return;
        }
        if self.comm_key != Some(key) {
            self.stats.link_snr_db = self.links.get(key, weights).snr_db;
            self.comm_key = Some(key);
        }
        self.receive(Lane::Comm, key, weights, symbol, cp_len, Instant::now());
        self.refresh_stats();
        if self.merge.released {
            self.merge.flush();
        }
    }

    /// Receives a radiated sensing burst on the sensing lane, symbol by symbol in order, each
    /// through its own link; flushes the output after it.
    pub(crate) fn receive_sensing_burst(&mut self, burst: &SensingBurst) {
        if !self.accepts_fft_size(burst.fft_size, "sensing bursts") {
            return;
        }
        let symbol_bytes = (burst.fft_size + burst.cp_len) * BYTES_PER_SAMPLE;
        debug_assert_eq!(burst.bytes.len(), burst.symbols.len() * symbol_bytes);
        // The whole burst is on air within a millisecond: one arrival time for its packets.
        let now = Instant::now();
        for (symbol, (key, weights)) in burst.bytes.chunks_exact(symbol_bytes).zip(&burst.symbols) {
            self.receive(Lane::Sensing, *key, weights, symbol, burst.cp_len, now);
        }
        self.refresh_stats();
        self.merge.flush();
    }

    fn receive(&mut self, lane: Lane, key: LinkKey, weights: &BeamWeights, symbol: &[u8], cp_len: usize, now: Instant) {
        let link = self.links.get(key, weights);
        let rx = &mut self.lanes[lane as usize];
        let y = self.front_end.observe(symbol, cp_len, &link.h, &mut rx.rng);
        let merge = &mut self.merge;
        let estimate = rx.receiver.push_symbol(y, |result: Result<RxPacket<'_>, PacketError>| {
            if let Ok(packet) = result {
                merge.accept(lane, packet, now);
            }
        });
        rx.symbols += 1;
        if estimate.pilot_coherence >= PAYLOAD_SYMBOL_COHERENCE && estimate.snr_db.is_finite() {
            rx.snr_sum_db += estimate.snr_db as f64;
            rx.snr_symbols += 1;
        }
    }

    fn refresh_stats(&mut self) {
        let [comm, sensing] = &self.lanes;
        let (c, s) = (comm.receiver.stats(), sensing.receiver.stats());
        let m = self.merge.counts;
        self.stats = PeerStats {
            symbols: comm.symbols,
            sensing_symbols: sensing.symbols,
            packets: m.packets,
            payload_bytes: m.payload_bytes,
            sensing_packets: m.sensing_packets,
            header_errors: c.header_errors + s.header_errors,
            payload_crc_errors: c.payload_crc_errors + s.payload_crc_errors,
            sequence_gaps: m.sequence_gaps,
            reordered: m.reordered,
            duplicates: m.duplicates,
            late: m.late,
            held: m.held,
            out_of_order: 0,
            last_sequence: m.last_sequence,
            snr_db: comm.snr_db(),
            sensing_snr_db: sensing.snr_db(),
            link_snr_db: self.stats.link_snr_db,
        };
    }

    /// When the reorder stage must next give a gap up, if it holds anything.
    pub(crate) fn reorder_deadline(&self) -> Option<Instant> {
        self.merge.deadline()
    }

    /// Gives up the gaps whose wait has ended at `now`; flushes what that delivered.
    pub(crate) fn expire(&mut self, now: Instant) {
        self.merge.expire(now);
        self.refresh_stats();
        if self.merge.released {
            self.merge.flush();
        }
    }

    /// Flushes the output file's buffer.
    pub(crate) fn flush(&mut self) {
        self.merge.flush();
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        self.merge.release_all();
        self.merge.flush();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rascene_proto::modulation::OfdmModulator;
    use rascene_proto::payload::PacketTx;
    use rascene_proto::regmap::core::comm_beam_word;
    use rascene_proto::schedule::FrameSchedule;

    #[test]
    fn defaults_parse_and_ranges_name_the_field() {
        let config: PeerConfig = toml::from_str("").unwrap();
        assert_eq!(config, PeerConfig::default());
        assert_eq!(config.position_m, [0.0, 10.0, 0.0]);
        assert_eq!((config.timing_offset_samples, config.seed, config.modulation), (-8, 7, Modulation::Qpsk));
        assert_eq!(config.reorder_timeout_ms, 2000);
        config.validate_for(&OfdmNumerology::default()).unwrap();
        let config: PeerConfig = toml::from_str(
            "modulation = \"qam16\"\noutput = \"/tmp/x\"\nposition_m = [1.0, 2.0, 3.0]\nreorder_timeout_ms = 50",
        )
        .unwrap();
        assert_eq!(config.modulation, Modulation::Qam16);
        assert_eq!(config.output, Some(PathBuf::from("/tmp/x")));
        assert_eq!(config.reorder_timeout_ms, 50);
        let e = toml::from_str::<PeerConfig>("noise_figure = 3.0").unwrap_err().to_string();
        assert!(e.contains("noise_figure"), "{e}");

        let e = PeerConfig { noise_figure_db: 40.0, ..Default::default() }.validate().unwrap_err().to_string();
        assert!(e.contains("peer.noise_figure_db") && e.contains("0 to 30 dB"), "{e}");
        let e = PeerConfig { antenna_gain_dbi: f64::NAN, ..Default::default() }.validate().unwrap_err().to_string();
        assert!(e.contains("peer.antenna_gain_dbi"), "{e}");
        let e = PeerConfig { position_m: [0.0, 0.01, 0.0], ..Default::default() }.validate().unwrap_err().to_string();
        assert!(e.contains("peer.position_m") && e.contains("0.1 m to 10 km"), "{e}");
        let e = PeerConfig { timing_offset_samples: 1, ..Default::default() }.validate().unwrap_err().to_string();
        assert!(e.contains("peer.timing_offset_samples") && e.contains("-32 to 0"), "{e}");
        for bad in [0, 60_001] {
            let e = PeerConfig { reorder_timeout_ms: bad, ..Default::default() }.validate().unwrap_err().to_string();
            assert!(e.contains("peer.reorder_timeout_ms") && e.contains("1 to 60000 ms"), "{e}");
        }
        PeerConfig { reorder_timeout_ms: 60_000, ..Default::default() }.validate().unwrap();
        let short_cp = OfdmNumerology { cyclic_prefix: 4, ..Default::default() };
        let e = PeerConfig::default().validate_for(&short_cp).unwrap_err().to_string();
        assert!(e.contains("peer.timing_offset_samples") && e.contains("-4 to 0"), "{e}");
        PeerConfig { timing_offset_samples: -4, ..Default::default() }.validate_for(&short_cp).unwrap();
    }

    /// H of a single element at boresight against Friis by hand, and the delay removal.
    #[test]
    fn single_element_link_is_friis() {
        let numerology = OfdmNumerology::default();
        let rf = RfParams::default();
        let geometry = ArrayGeometry::default_for_wavelength(numerology.wavelength_m());
        let config = PeerConfig { position_m: [0.0, 25.0, 0.0], ..Default::default() };
        let mut peer = Peer::new(config.clone(), &numerology, &rf, &geometry).unwrap();
        let mut weights = [Complex32::new(0.0, 0.0); ELEMENTS_PER_ARRAY];
        weights[3] = Complex32::new(1.0, 0.0);
        let link = peer.links.get((3, 0), &weights);
        let pe = geometry.tx_elements_m[3];
        let d = ((pe[0]).powi(2) + (25.0 - pe[1]).powi(2) + pe[2].powi(2)).sqrt();
        let direction = [-pe[0], 25.0 - pe[1], -pe[2]];
        let lambda = SPEED_OF_LIGHT_M_S / numerology.carrier_hz;
        let received_w = rf.element_tx_power_w()
            * rf.element_gain_toward(direction)
            * db_to_power_ratio(config.antenna_gain_dbi)
            * (lambda / (4.0 * std::f64::consts::PI * d)).powi(2)
            * rf.path_amplitude_factor(d).powi(2);
        let noise_w = config.noise_power_per_sample_w(numerology.sample_rate_hz) * numerology.occupied_bandwidth_hz()
            / numerology.sample_rate_hz;
        let friis_db = 10.0 * (received_w / noise_w).log10();
        assert!((link.snr_db - friis_db).abs() < 0.01, "{} vs {friis_db}", link.snr_db);
        // The residual delay after the bulk delay is under half a sample: the phase slope across
        // adjacent subcarriers is under pi / N.
        let slope = (link.h[451] * link.h[450].conj()).arg().abs();
        assert!(slope < std::f32::consts::PI / 1024.0 + 1e-6, "{slope}");
    }

    fn packet(stream_id: u16, sequence: u64, payload: &[u8]) -> RxPacket<'_> {
        RxPacket { stream_id, sequence, payload }
    }

    /// (stream, sequence, first payload byte) of the records in `path`.
    fn records(path: &std::path::Path) -> Vec<(u16, u64, u8)> {
        let bytes = std::fs::read(path).unwrap();
        let mut out = Vec::new();
        let mut at = 0;
        while at < bytes.len() {
            let sequence = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap());
            let stream = u16::from_le_bytes(bytes[at + 8..at + 10].try_into().unwrap());
            let len = u32::from_le_bytes(bytes[at + 10..at + 14].try_into().unwrap()) as usize;
            out.push((stream, sequence, bytes[at + 14]));
            at += 14 + len;
        }
        out
    }

    fn reorder_into(path: &std::path::Path, timeout: Duration) -> Reorder {
        let writer = BufWriter::new(File::create(path).unwrap());
        Reorder::new(timeout, Some(Output { path: path.to_path_buf(), writer }))
    }

    /// In order, out of order across lanes, duplicates (delivered or held), two streams apart.
    #[test]
    fn reorder_delivers_each_sequence_once_in_order() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.bin");
        let mut r = reorder_into(&path, Duration::from_secs(2));
        let t = Instant::now();
        r.accept(Lane::Comm, packet(1, 0, &[10]), t);
        r.accept(Lane::Comm, packet(1, 3, &[13]), t);
        r.accept(Lane::Comm, packet(1, 4, &[14]), t);
        r.accept(Lane::Comm, packet(1, 4, &[14]), t); // held already
        r.accept(Lane::Comm, packet(2, 0, &[20]), t); // another stream: its own sequence space
        assert_eq!((r.counts.packets, r.counts.held, r.counts.reordered, r.counts.duplicates), (2, 2, 2, 1));
        assert!(!r.released);
        assert!(r.deadline().is_some());
        r.accept(Lane::Sensing, packet(1, 1, &[11]), t);
        r.accept(Lane::Sensing, packet(1, 2, &[12]), t);
        assert!(r.released, "held packets went out");
        assert_eq!(r.deadline(), None, "nothing held");
        r.accept(Lane::Sensing, packet(1, 2, &[12]), t); // delivered already
        r.accept(Lane::Sensing, packet(1, 0, &[10]), t);
        r.flush();
        let c = r.counts;
        assert_eq!((c.packets, c.held, c.duplicates, c.sequence_gaps, c.late), (6, 0, 3, 0, 0));
        assert_eq!((c.sensing_packets, c.payload_bytes, c.last_sequence), (2, 6, Some(4)));
        assert_eq!(
            records(&path),
            vec![(1, 0, 10), (2, 0, 20), (1, 1, 11), (1, 2, 12), (1, 3, 13), (1, 4, 14)],
            "per stream strictly increasing"
        );
    }

    /// A gap never filled: given up when the oldest packet behind it has waited the timeout;
    /// then every gap whose packets have waited as long; a late packet is counted, not delivered.
    #[test]
    fn reorder_gives_a_gap_up_after_the_timeout() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.bin");
        let timeout = Duration::from_millis(100);
        let mut r = reorder_into(&path, timeout);
        let t0 = Instant::now();
        r.accept(Lane::Comm, packet(5, 2, &[2]), t0);
        r.accept(Lane::Comm, packet(5, 6, &[6]), t0 + Duration::from_millis(10));
        r.accept(Lane::Comm, packet(5, 9, &[9]), t0 + Duration::from_millis(50));
        assert_eq!(r.deadline(), Some(t0 + timeout));
        r.expire(t0 + Duration::from_millis(99));
        assert_eq!((r.counts.packets, r.counts.sequence_gaps), (0, 0));
        // 0..=1 given up (2 waited 100 ms), 2 out; then 3..=5: 6 has waited only 90 ms.
        r.expire(t0 + timeout);
        assert_eq!((r.counts.packets, r.counts.sequence_gaps, r.counts.held), (1, 2, 2));
        assert_eq!(r.deadline(), Some(t0 + Duration::from_millis(110)));
        r.accept(Lane::Sensing, packet(5, 1, &[1]), t0 + timeout); // too late
        assert_eq!((r.counts.late, r.counts.duplicates), (1, 0));
        r.accept(Lane::Sensing, packet(5, 2, &[2]), t0 + timeout);
        assert_eq!((r.counts.late, r.counts.duplicates), (1, 1), "2 was delivered: a duplicate");
        r.expire(t0 + Duration::from_secs(1));
        let c = r.counts;
        assert_eq!((c.packets, c.sequence_gaps, c.held, c.reordered), (3, 2 + 3 + 2, 0, 3));
        r.flush();
        assert_eq!(records(&path), vec![(5, 2, 2), (5, 6, 6), (5, 9, 9)]);
        assert_eq!(r.deadline(), None);
    }

    #[test]
    fn reorder_gives_the_oldest_gap_up_beyond_the_held_limit() {
        let mut r = Reorder::new(Duration::from_secs(60), None);
        let t = Instant::now();
        for s in 1..=MAX_HELD_PACKETS as u64 {
            r.accept(Lane::Comm, packet(0, s, &[]), t);
        }
        assert_eq!((r.counts.held, r.counts.packets), (MAX_HELD_PACKETS as u64, 0));
        // The next one held is one too many: sequence 0 is given up and all come out.
        r.accept(Lane::Comm, packet(0, MAX_HELD_PACKETS as u64 + 2, &[]), t);
        let c = r.counts;
        assert_eq!((c.held, c.packets, c.sequence_gaps), (1, MAX_HELD_PACKETS as u64, 1));
        assert_eq!(c.last_sequence, Some(MAX_HELD_PACKETS as u64));
        assert!(r.released);
    }

    /// One-hot sensing burst of 256 payload symbols at the default numerology: every packet
    /// through the 16 single-element links; the peer's cost per burst.
    #[test]
    fn sensing_burst_through_per_symbol_links_and_its_cost() {
        let numerology = OfdmNumerology::default();
        let rf = RfParams::default();
        let geometry = ArrayGeometry::default_for_wavelength(numerology.wavelength_m());
        let config = PeerConfig { position_m: [0.5, 2.0, 0.3], ..Default::default() };
        let mut peer = Peer::new(config, &numerology, &rf, &geometry).unwrap();
        let layout = SymbolLayout::new(&numerology).unwrap();
        let mut tx = PacketTx::new(layout, Modulation::Qpsk);
        for s in 0..6 {
            tx.push_packet(9, s, &vec![s as u8; 8000]).unwrap();
        }
        let mut modulator = OfdmModulator::new(&numerology);
        let symbol_bytes = modulator.symbol_bytes();
        let mut x = vec![Complex32::new(0.0, 0.0); numerology.valid_subcarriers];
        let schedule = FrameSchedule::OneHot;
        let tables = schedule.tx_beams();
        let mut burst = SensingBurst {
            fft_size: numerology.fft_size,
            cp_len: numerology.cyclic_prefix,
            symbols: Vec::new(),
            bytes: vec![0; schedule.symbols() * symbol_bytes],
        };
        for (s, entry) in schedule.sequence().iter().enumerate() {
            tx.next_symbol(s, &mut x);
            modulator.modulate(&x, &mut burst.bytes[s * symbol_bytes..(s + 1) * symbol_bytes]);
            let mut w = tables[entry.tx_beam as usize];
            for (e, w) in w.iter_mut().enumerate() {
                if entry.tx_element_mask & (1 << e) == 0 {
                    *w = Complex32::new(0.0, 0.0);
                }
            }
            burst.symbols.push(((comm_beam_word(entry.tx_beam, entry.tx_element_mask), 0), w));
        }
        peer.receive_sensing_burst(&burst); // links computed, caches warm
        let runs = 5;
        let started = Instant::now();
        for _ in 0..runs {
            peer.receive_sensing_burst(&burst);
        }
        let per_burst = started.elapsed() / runs;
        let stats = peer.stats();
        println!(
            "sensing burst of 256 symbols: {per_burst:?} per burst ({:.1} us per symbol); {} links cached; {stats:?}",
            per_burst.as_secs_f64() * 1e6 / 256.0,
            peer.links.cache.len()
        );
        assert_eq!(peer.links.cache.len(), 16, "one link per Tx element");
        assert_eq!(stats.sensing_symbols, 256 * (runs as u64 + 1));
        assert_eq!((stats.packets, stats.sensing_packets, stats.duplicates), (6, 6, 6 * runs as u64));
        assert_eq!((stats.header_errors, stats.payload_crc_errors, stats.symbols), (0, 0, 0));
        assert!(stats.sensing_snr_db > 20.0 && stats.snr_db.is_nan(), "{stats:?}");
    }
}
