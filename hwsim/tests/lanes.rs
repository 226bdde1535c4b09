//! The peer's two lanes (`proto/PAYLOAD.md`): payload in the sensing frame bursts (one-hot, each
//! symbol through its own Tx element) as well as in the communication stream, merged per stream
//! in sequence order (reorder, duplicates, gaps given up after the timeout).

mod common;

use std::time::{Duration, Instant};

use common::{arm_comm, fill_pattern_burst, program_tx_vector, read_records, wait_comm, write_region, Rig, Sent};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rascene_hwsim::{DmaError, Fault, Pacing, PeerConfig, PeerStats, Scene, SimConfig};
use rascene_proto::geometry::ELEMENTS_PER_ARRAY;
use rascene_proto::modulation::{fill_pattern_bytes, qpsk_map, OfdmModulator};
use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::payload::{Modulation, PacketTx, SymbolLayout, HEADER_LEN};
use rascene_proto::regmap::{core, dma, sivers};
use rascene_proto::schedule::FrameSchedule;
use rascene_proto::{Complex32, BOLTZMANN_J_PER_K, NOISE_REFERENCE_TEMPERATURE_K, SPEED_OF_LIGHT_M_S};

/// The all-ones (boresight) Tx vector of the communication stream.
const COMM_VECTOR: usize = 40;

/// A board in Fast pacing with a peer, the one-hot schedule programmed (Tx vectors 0..16, the
/// sequencer), RF on (watchdog at its 10 s maximum), the stream enabled on an all-ones vector;
/// the frame trigger off until [`Lanes::frame`].
struct Lanes {
    rig: Rig,
    output: std::path::PathBuf,
    _dir: tempfile::TempDir,
}

impl Lanes {
    fn new(peer: PeerConfig) -> Lanes {
        let dir = tempfile::tempdir().unwrap();
        let output = dir.path().join("packets.bin");
        let peer = PeerConfig { output: Some(output.clone()), ..peer };
        let rig = Rig::new(SimConfig { pacing: Pacing::Fast, peer: Some(peer), ..SimConfig::new(Scene::empty()) });
        rig.program_one_hot();
        program_tx_vector(&rig.board, COMM_VECTOR, &[Complex32::new(1.0, 0.0); ELEMENTS_PER_ARRAY]);
        rig.set_core(core::WATCHDOG_TIMEOUT_US, core::WATCHDOG_TIMEOUT_MAX_US);
        rig.set_core(core::IRQ_ENABLE, core::IRQ_FRAME_DONE | core::IRQ_ERROR);
        rig.set_core(core::CONTROL, core::CONTROL_RF_ENABLE);
        rig.set_core(core::COMM_BEAM, core::comm_beam_word(COMM_VECTOR as u8, 0xFFFF));
        rig.set_core(core::COMM_CONTROL, core::COMM_CONTROL_ENABLE);
        Lanes { rig, output, _dir: dir }
    }

    fn numerology(&self) -> &OfdmNumerology {
        &self.rig.numerology
    }

    fn stats(&self) -> PeerStats {
        self.rig.board.peer_stats().expect("a peer listens")
    }

    /// One sensing frame radiating `burst`: arms both channels, runs the trigger for one frame
    /// (then stops it, so that no unarmed frame start follows), waits until the peer has it.
    fn frame(&self, burst: &[u8]) {
        self.rig.write_tx(burst);
        self.rig.arm();
        self.rig.set_core(core::CONTROL, core::CONTROL_ENABLE | core::CONTROL_RF_ENABLE);
        self.rig.wait_frame();
        self.rig.set_core(core::CONTROL, core::CONTROL_RF_ENABLE);
        self.rig.set_core(core::WATCHDOG_KICK, core::WATCHDOG_KICK_MAGIC);
        assert_eq!(self.rig.core(core::ERROR), 0, "the frame ran");
        assert!(self.rig.board.peer_sync(Duration::from_secs(30)), "the peer took the burst");
    }

    /// One communication transfer of `symbols`, aired to its end.
    fn transfer(&self, symbols: &[u8]) {
        let region = self.rig.board.alloc_dma(symbols.len());
        write_region(&region, symbols);
        arm_comm(&self.rig.board, region.phys_addr(), symbols.len());
        assert_eq!(wait_comm(&self.rig.board, Duration::from_secs(30)), dma::DMASR_IOC_IRQ | dma::DMASR_IDLE);
    }

    fn records(&self) -> Vec<Sent> {
        read_records(&self.output)
    }
}

fn packet(stream_id: u16, sequence: u64, len: usize, rng: &mut ChaCha8Rng) -> Sent {
    Sent { stream_id, sequence, payload: (0..len).map(|_| rng.gen()).collect() }
}

/// The transmitter's byte stream of `packets` (QPSK); how many symbols their bytes span.
fn packet_tx(numerology: &OfdmNumerology, packets: &[Sent]) -> (PacketTx, usize) {
    let mut tx = PacketTx::new(SymbolLayout::new(numerology).unwrap(), Modulation::Qpsk);
    for p in packets {
        tx.push_packet(p.stream_id, p.sequence, &p.payload).unwrap();
    }
    let per_symbol = tx.layout().bytes_per_symbol(Modulation::Qpsk);
    let symbols = tx.pending_bytes().div_ceil(per_symbol);
    (tx, symbols)
}

/// A sensing frame burst carrying `packets` from its first symbol on, as the daemon sends one:
/// payload symbols while packet bytes are pending (the last padded with fill), then plain fill
/// symbols; int16 I/Q through proto's OFDM stage.
fn sensing_burst(numerology: &OfdmNumerology, packets: &[Sent]) -> Vec<u8> {
    let (mut tx, symbols) = packet_tx(numerology, packets);
    assert!(symbols <= numerology.symbols_per_frame, "{symbols} symbols do not fit a frame");
    let mut modulator = OfdmModulator::new(numerology);
    let symbol_bytes = modulator.symbol_bytes();
    let mut x = vec![Complex32::new(0.0, 0.0); numerology.valid_subcarriers];
    let mut fill = vec![0u8; numerology.valid_subcarriers / 4];
    let mut burst = vec![0u8; numerology.symbols_per_frame * symbol_bytes];
    for (s, out) in burst.chunks_exact_mut(symbol_bytes).enumerate() {
        if tx.pending_bytes() > 0 {
            tx.next_symbol(s, &mut x);
        } else {
            fill_pattern_bytes(s, &mut fill);
            qpsk_map(&fill, &mut x);
        }
        modulator.modulate(&x, out);
    }
    burst
}

/// Communication symbols carrying `packets` (the last padded with fill).
fn comm_symbols(numerology: &OfdmNumerology, packets: &[Sent]) -> Vec<u8> {
    let (mut tx, symbols) = packet_tx(numerology, packets);
    let mut modulator = OfdmModulator::new(numerology);
    let symbol_bytes = modulator.symbol_bytes();
    let mut x = vec![Complex32::new(0.0, 0.0); numerology.valid_subcarriers];
    let mut bytes = vec![0u8; symbols * symbol_bytes];
    for (s, out) in bytes.chunks_exact_mut(symbol_bytes).enumerate() {
        tx.next_symbol(s, &mut x);
        modulator.modulate(&x, out);
    }
    bytes
}

fn db(x: f64) -> f64 {
    10.0 * x.log10()
}

/// A plain fill frame carries no packet; a frame filled with random packets (every one of its
/// 256 symbols carries packet bytes) reaches the peer byte-identical, and the sensing lane's SNR
/// estimate is the mean of the 16 single-element link budgets (one-hot: Tx element s / 16 alone
/// radiates symbol s), by Friis per element.
#[test]
fn a_sensing_frame_carrying_payload_reaches_the_peer_at_the_single_element_snr() {
    let position = [0.5, 2.0, 0.3];
    let lanes = Lanes::new(PeerConfig { position_m: position, ..Default::default() });
    let numerology = lanes.numerology().clone();

    lanes.frame(&fill_pattern_burst(&numerology));
    let stats = lanes.stats();
    assert_eq!((stats.sensing_symbols, stats.symbols), (256, 0));
    assert_eq!((stats.packets, stats.header_errors, stats.payload_crc_errors), (0, 0, 0), "{stats:?}");
    assert!(stats.sensing_snr_db.is_nan(), "no payload symbol in a fill frame: {stats:?}");

    // Random packets of 1 to 9000 bytes, the last sized to end exactly with the frame.
    let capacity =
        numerology.symbols_per_frame * SymbolLayout::new(&numerology).unwrap().bytes_per_symbol(Modulation::Qpsk);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut packets = Vec::new();
    let mut left = capacity;
    while left > 0 {
        let len = if left <= HEADER_LEN + 9000 {
            left - HEADER_LEN
        } else {
            // Leave room for at least a 1-byte packet after this one.
            let len: usize = rng.gen_range(1..=9000);
            if left - (HEADER_LEN + len) <= HEADER_LEN {
                len - (HEADER_LEN + 1)
            } else {
                len
            }
        };
        assert!((1..=9000).contains(&len));
        packets.push(packet(3, packets.len() as u64, len, &mut rng));
        left -= HEADER_LEN + len;
    }
    let started = Instant::now();
    lanes.frame(&sensing_burst(&numerology, &packets));
    let elapsed = started.elapsed();
    let stats = lanes.stats();
    println!("{} packets in one frame ({elapsed:?} from arming to the peer's records); {stats:?}", packets.len());
    assert_eq!(stats.sensing_symbols, 512);
    assert_eq!((stats.packets, stats.sensing_packets), (packets.len() as u64, packets.len() as u64));
    assert_eq!(stats.payload_bytes, packets.iter().map(|p| p.payload.len() as u64).sum::<u64>());
    assert_eq!((stats.header_errors, stats.payload_crc_errors), (0, 0));
    assert_eq!((stats.sequence_gaps, stats.duplicates, stats.reordered, stats.held), (0, 0, 0, 0));
    assert_eq!(stats.last_sequence, Some(packets.len() as u64 - 1));
    let records = lanes.records();
    assert_eq!(records.len(), packets.len());
    for (i, (got, sent)) in records.iter().zip(&packets).enumerate() {
        assert!(got == sent, "packet {i}: got seq {} of {} bytes", got.sequence, got.payload.len());
    }

    // Friis per element: its rated power and pattern toward the peer, the decoded one-hot weight,
    // free space and oxygen over its own distance, the peer's gain, against k T F over the
    // occupied band.
    let rf = rascene_hwsim::RfParams::default();
    let geometry = rascene_proto::geometry::ArrayGeometry::default_for_wavelength(numerology.wavelength_m());
    let peer = PeerConfig::default();
    let lambda = SPEED_OF_LIGHT_M_S / numerology.carrier_hz;
    let w = sivers::decode_weight(sivers::encode_weight(FrameSchedule::OneHot.tx_beams()[0][0]));
    let noise_w = BOLTZMANN_J_PER_K
        * NOISE_REFERENCE_TEMPERATURE_K
        * 10f64.powf(peer.noise_figure_db / 10.0)
        * numerology.occupied_bandwidth_hz();
    let per_element: Vec<f64> = geometry
        .tx_elements_m
        .iter()
        .map(|pe| {
            let dir = [position[0] - pe[0], position[1] - pe[1], position[2] - pe[2]];
            let d = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]).sqrt();
            let received_w = rf.element_tx_power_w()
                * rf.element_gain_toward(dir)
                * 10f64.powf(peer.antenna_gain_dbi / 10.0)
                * w.norm_sqr() as f64
                * (lambda / (4.0 * std::f64::consts::PI * d)).powi(2)
                * rf.path_amplitude_factor(d).powi(2);
            db(received_w / noise_w)
        })
        .collect();
    let budget_db = per_element.iter().sum::<f64>() / per_element.len() as f64;
    let (lo, hi) = per_element.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &x| (lo.min(x), hi.max(x)));
    println!(
        "sensing lane: receiver estimate {:.2} dB; single-element Friis {budget_db:.2} dB (elements {lo:.2} to {hi:.2} dB)",
        stats.sensing_snr_db
    );
    assert!(
        (stats.sensing_snr_db - budget_db).abs() < 1.5,
        "sensing lane {:.2} dB vs single-element budget {budget_db:.2} dB",
        stats.sensing_snr_db
    );
}

/// Sequences 3..=5 ride the stream and are aired before 0..=2 ride a sensing frame: delivered
/// 0, 1, 2, 3, 4, 5. Another stream's packet in the same transfer is delivered at once.
#[test]
fn packets_split_across_lanes_out_of_order_are_delivered_in_sequence() {
    let lanes = Lanes::new(PeerConfig { position_m: [0.0, 3.0, 0.0], ..Default::default() });
    let numerology = lanes.numerology().clone();
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let stream7: Vec<Sent> = (0..6).map(|s| packet(7, s, rng.gen_range(1..=9000), &mut rng)).collect();
    let other = packet(8, 0, 1234, &mut rng);

    let mut comm_packets = stream7[3..].to_vec();
    comm_packets.insert(1, other.clone());
    lanes.transfer(&comm_symbols(&numerology, &comm_packets));
    let stats = lanes.stats();
    println!("after the transfer: {stats:?}");
    assert_eq!((stats.packets, stats.held, stats.reordered), (1, 3, 3), "stream 8 out, stream 7 held");
    assert_eq!(lanes.records(), vec![other.clone()], "the output is flushed at the end of the transfer");

    lanes.frame(&sensing_burst(&numerology, &stream7[..3]));
    let stats = lanes.stats();
    println!("after the frame: {stats:?}");
    assert_eq!((stats.packets, stats.sensing_packets, stats.held, stats.reordered), (7, 3, 0, 3));
    assert_eq!((stats.duplicates, stats.sequence_gaps, stats.late, stats.out_of_order), (0, 0, 0, 0));
    assert_eq!((stats.header_errors, stats.payload_crc_errors), (0, 0));
    assert_eq!(stats.last_sequence, Some(5));
    let mut expected = vec![other];
    expected.extend(stream7);
    assert_eq!(lanes.records(), expected);
}

/// A Tx DMA fault on a frame that did radiate: the transmitter cannot know, resends the frame's
/// packets in the next one (with new ones after them); each is delivered once, the resent
/// copies counted as duplicates.
#[test]
fn a_sensing_frame_resent_after_a_tx_dma_fault_is_delivered_once() {
    let lanes = Lanes::new(PeerConfig { position_m: [0.0, 3.0, 0.0], ..Default::default() });
    let numerology = lanes.numerology().clone();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let packets: Vec<Sent> = (0..5).map(|s| packet(1, s, rng.gen_range(1000..=9000), &mut rng)).collect();

    lanes.rig.board.inject(Fault::TxDmaError { error: DmaError::Slave });
    lanes.frame(&sensing_burst(&numerology, &packets[..3]));
    let sr = lanes.rig.dma(dma::MM2S_DMASR);
    assert_eq!(sr & dma::DMASR_DMA_SLV_ERR, dma::DMASR_DMA_SLV_ERR, "MM2S_DMASR {sr:#x}");
    assert_eq!(lanes.stats().packets, 3, "the burst was on air before the fault");
    lanes.rig.set_dma(dma::MM2S_DMACR, dma::DMACR_RESET);

    lanes.frame(&sensing_burst(&numerology, &packets));
    let stats = lanes.stats();
    println!("{stats:?}");
    assert_eq!((stats.packets, stats.sensing_packets, stats.duplicates), (5, 5, 3));
    assert_eq!((stats.sequence_gaps, stats.reordered, stats.held, stats.late), (0, 0, 0, 0));
    assert_eq!(lanes.records(), packets);

    // The same frame a third time: all five dropped.
    lanes.frame(&sensing_burst(&numerology, &packets));
    assert_eq!((lanes.stats().packets, lanes.stats().duplicates), (5, 8));
    assert_eq!(lanes.records().len(), 5);
}

/// Sequence 2 is never sent: 3 and 4 wait the reorder timeout (200 ms, with no symbol arriving
/// meanwhile), then the gap is given up, counted, and 3, 4 delivered; a copy of 2 arriving
/// after that is counted late and dropped; 5 follows at once.
#[test]
fn a_gap_never_filled_is_given_up_after_the_reorder_timeout() {
    let timeout = Duration::from_millis(200);
    let lanes = Lanes::new(PeerConfig {
        position_m: [0.0, 3.0, 0.0],
        reorder_timeout_ms: timeout.as_millis() as u64,
        ..Default::default()
    });
    let numerology = lanes.numerology().clone();
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let packets: Vec<Sent> = (0..6).map(|s| packet(4, s, rng.gen_range(1..=3000), &mut rng)).collect();

    let armed = Instant::now();
    lanes.frame(&sensing_burst(&numerology, &[&packets[..2], &packets[3..5]].concat()));
    let synced = Instant::now();
    let stats = lanes.stats();
    assert_eq!((stats.packets, stats.held, stats.sequence_gaps), (2, 2, 0), "{stats:?}");
    assert_eq!(lanes.records(), packets[..2].to_vec());

    let given_up = loop {
        let stats = lanes.stats();
        if stats.held == 0 {
            break Instant::now();
        }
        assert!(synced.elapsed() < Duration::from_secs(5), "never given up: {stats:?}");
        std::thread::sleep(Duration::from_millis(1));
    };
    println!(
        "given up {:?} after the frame was armed, {:?} after the peer had it",
        given_up - armed,
        given_up - synced
    );
    assert!(given_up - armed >= timeout, "held {:?}, timeout {timeout:?}", given_up - armed);
    assert!(given_up - synced < timeout + Duration::from_millis(300), "{:?}", given_up - synced);
    let stats = lanes.stats();
    assert_eq!((stats.packets, stats.held, stats.sequence_gaps, stats.reordered), (4, 0, 1, 2));
    assert_eq!(stats.last_sequence, Some(4));
    assert_eq!(lanes.records(), [&packets[..2], &packets[3..5]].concat(), "flushed on delivery after the wait");

    lanes.transfer(&comm_symbols(&numerology, &[packets[2].clone(), packets[5].clone()]));
    let stats = lanes.stats();
    println!("{stats:?}");
    assert_eq!((stats.packets, stats.late, stats.duplicates, stats.sequence_gaps), (5, 1, 0, 1));
    assert_eq!(lanes.records(), [&packets[..2], &packets[3..]].concat());
}
