//! The communication stream of register map 1.1 (`rascene-comm-dma`, COMM_* registers) and the
//! remote peer that demodulates it.

mod common;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::{
    arm_comm, comm, fill_pattern_burst, program_tx_vector, read_records, set_comm, wait_comm, write_region, Rig, Sent,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rascene_hwsim::Device;
use rascene_hwsim::{DmaError, DmaRegion, Fault, Pacing, PeerConfig, Scene, SimBoard, SimConfig};
use rascene_proto::geometry::{direction, ArrayGeometry, ELEMENTS_PER_ARRAY};
use rascene_proto::modulation::OfdmModulator;
use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::payload::{Modulation, PacketTx, SymbolLayout};
use rascene_proto::regmap::{core, dma};
use rascene_proto::{Complex32, BOLTZMANN_J_PER_K, NOISE_REFERENCE_TEMPERATURE_K};

/// The small symbol shape of the register tests: FFT 64, CP 16.
const SMALL_SYMBOL_BYTES: usize = (64 + 16) * 4;

fn comm_symbols(board: &SimBoard) -> u64 {
    let lo = board.read32(Device::Core, core::COMM_SYMBOLS_LO) as u64;
    lo | (board.read32(Device::Core, core::COMM_SYMBOLS_HI) as u64) << 32
}

/// A board without a peer, RF on (watchdog at its 10 s maximum), small symbols, the stream
/// enabled on a programmed all-ones vector 3; and a buffer of `symbols` small symbols.
fn small_comm_board(symbols: usize) -> (SimBoard, DmaRegion) {
    let board = SimBoard::new(SimConfig { pacing: Pacing::Fast, ..SimConfig::new(Scene::empty()) }).unwrap();
    board.write32(Device::Core, core::FFT_SIZE, 64);
    board.write32(Device::Core, core::CP_LEN, 16);
    board.write32(Device::Core, core::WATCHDOG_TIMEOUT_US, core::WATCHDOG_TIMEOUT_MAX_US);
    board.write32(Device::Core, core::CONTROL, core::CONTROL_RF_ENABLE);
    program_tx_vector(&board, 3, &[Complex32::new(1.0, 0.0); ELEMENTS_PER_ARRAY]);
    board.write32(Device::Core, core::COMM_BEAM, core::comm_beam_word(3, 0xFFFF));
    board.write32(Device::Core, core::COMM_CONTROL, core::COMM_CONTROL_ENABLE);
    let region = board.alloc_dma(symbols * SMALL_SYMBOL_BYTES);
    (board, region)
}

#[test]
fn comm_registers_reset_values_and_mm2s_only_map() {
    let board = SimBoard::new(SimConfig::new(Scene::empty())).unwrap();
    assert_eq!(board.read32(Device::Core, core::VERSION), core::VERSION_VALUE);
    let minor = board.read32(Device::Core, core::VERSION) & 0xFFFF;
    assert!(minor >= core::VERSION_MINOR_COMM as u32, "register map 1.{minor} has the communication stream");
    assert_eq!(board.read32(Device::Core, core::COMM_CONTROL), 0);
    assert_eq!(comm_symbols(&board), 0);
    assert_eq!(comm(&board, dma::MM2S_DMACR), 0x0001_0002, "PG021 reset value");
    assert_eq!(comm(&board, dma::MM2S_DMASR), dma::DMASR_HALTED);
    board.write32(Device::Core, core::COMM_CONTROL, 0xFFFF_FFFF);
    assert_eq!(board.read32(Device::Core, core::COMM_CONTROL), core::COMM_CONTROL_ENABLE);
    board.write32(Device::Core, core::COMM_BEAM, 0xFFFF_FFFF);
    assert_eq!(board.read32(Device::Core, core::COMM_BEAM), core::comm_beam_word(63, 0xFFFF), "defined bits only");
    // S2MM offsets of the comm DMA read 0 and ignore writes.
    set_comm(&board, dma::S2MM_DMACR, dma::DMACR_RUN);
    set_comm(&board, dma::S2MM_DA, 0x1234);
    assert_eq!((comm(&board, dma::S2MM_DMACR), comm(&board, dma::S2MM_DMASR), comm(&board, dma::S2MM_DA)), (0, 0, 0));
    // The two DMAs are independent: running one leaves the other halted, and each one's reset
    // resets only itself.
    set_comm(&board, dma::MM2S_DMACR, dma::DMACR_RUN);
    assert_eq!(board.read32(Device::Dma, dma::MM2S_DMASR), dma::DMASR_HALTED);
    board.write32(Device::Dma, dma::MM2S_DMACR, dma::DMACR_RUN);
    set_comm(&board, dma::MM2S_DMACR, dma::DMACR_RESET);
    assert_eq!(comm(&board, dma::MM2S_DMASR), dma::DMASR_HALTED);
    assert_eq!(board.read32(Device::Dma, dma::MM2S_DMASR), 0, "the sensing DMA still runs");
    set_comm(&board, dma::MM2S_DMACR, dma::DMACR_RUN);
    board.write32(Device::Dma, dma::MM2S_DMACR, dma::DMACR_RESET);
    assert_eq!(comm(&board, dma::MM2S_DMASR), 0, "the comm DMA still runs");
}

#[test]
fn comm_symbols_count_every_aired_symbol_and_completion_means_on_air() {
    let (board, region) = small_comm_board(10);
    arm_comm(&board, region.phys_addr(), 10 * SMALL_SYMBOL_BYTES);
    assert_eq!(wait_comm(&board, Duration::from_secs(5)), dma::DMASR_IOC_IRQ | dma::DMASR_IDLE);
    assert_eq!(comm(&board, dma::MM2S_LENGTH), 10 * SMALL_SYMBOL_BYTES as u32, "LENGTH reads the bytes sent");
    assert_eq!(comm_symbols(&board), 10);
    assert_eq!(board.read32(Device::Core, core::STATUS) & core::STATUS_COMM_ACTIVE, 0, "nothing left to air");
    assert_eq!(board.read32(Device::Core, core::ERROR), 0);
    assert_eq!(board.read32(Device::Core, core::IRQ_STATUS), 0, "the stream raises no interrupt");
    // The next transfer continues the count; a 7-symbol transfer from the middle of the buffer.
    arm_comm(&board, region.phys_addr() + 3 * SMALL_SYMBOL_BYTES as u64, 7 * SMALL_SYMBOL_BYTES);
    assert_eq!(wait_comm(&board, Duration::from_secs(5)), dma::DMASR_IOC_IRQ | dma::DMASR_IDLE);
    assert_eq!(comm_symbols(&board), 17);
    assert_eq!(board.comm_symbols_aired(), 17);
    assert_eq!(board.peer_stats(), None, "nobody listens");
    // SOFT_RESET clears COMM_CONTROL and COMM_SYMBOLS (the board's own total stays).
    board.write32(Device::Core, core::CONTROL, core::CONTROL_SOFT_RESET);
    assert_eq!(board.read32(Device::Core, core::COMM_CONTROL), 0);
    assert_eq!(comm_symbols(&board), 0);
    assert_eq!(board.comm_symbols_aired(), 17);
    assert_eq!(board.read32(Device::Core, core::COMM_BEAM), core::comm_beam_word(3, 0xFFFF), "COMM_BEAM stays");
}

#[test]
fn the_stream_pauses_without_rf_enable_or_a_programmed_beam_and_resumes() {
    let (board, region) = small_comm_board(6);
    let pending = |what: &str| {
        std::thread::sleep(Duration::from_millis(60));
        assert_eq!(comm(&board, dma::MM2S_DMASR), 0, "{what}: running, busy");
        assert_eq!(board.read32(Device::Core, core::STATUS) & core::STATUS_COMM_ACTIVE, 0, "{what}");
    };
    // RF off: nothing is aired, nothing lost.
    board.write32(Device::Core, core::CONTROL, 0);
    arm_comm(&board, region.phys_addr(), 6 * SMALL_SYMBOL_BYTES);
    pending("RF off");
    assert_eq!(comm_symbols(&board), 0);
    board.write32(Device::Core, core::CONTROL, core::CONTROL_RF_ENABLE);
    assert_eq!(wait_comm(&board, Duration::from_secs(5)), dma::DMASR_IOC_IRQ | dma::DMASR_IDLE);
    assert_eq!(comm_symbols(&board), 6);

    // COMM_ENABLE clear.
    board.write32(Device::Core, core::COMM_CONTROL, 0);
    arm_comm(&board, region.phys_addr(), 6 * SMALL_SYMBOL_BYTES);
    pending("COMM_ENABLE clear");
    assert_eq!(comm_symbols(&board), 6);
    board.write32(Device::Core, core::COMM_CONTROL, core::COMM_CONTROL_ENABLE);
    assert_eq!(wait_comm(&board, Duration::from_secs(5)), dma::DMASR_IOC_IRQ | dma::DMASR_IDLE);
    assert_eq!(comm_symbols(&board), 12);

    // COMM_BEAM names an unprogrammed vector: ERROR.COMM_BEAM (once), no error interrupt.
    board.write32(Device::Core, core::IRQ_ENABLE, core::IRQ_ERROR | core::IRQ_FRAME_DONE);
    board.write32(Device::Core, core::COMM_BEAM, core::comm_beam_word(9, 0xFFFF));
    arm_comm(&board, region.phys_addr(), 6 * SMALL_SYMBOL_BYTES);
    pending("unprogrammed beam");
    assert_eq!(board.read32(Device::Core, core::ERROR), core::ERROR_COMM_BEAM);
    assert_eq!(board.read32(Device::Core, core::IRQ_STATUS), 0);
    assert_eq!(board.irq_wait(Duration::ZERO), None);
    board.write32(Device::Core, core::ERROR, core::ERROR_COMM_BEAM);
    pending("unprogrammed beam, error cleared");
    assert_eq!(board.read32(Device::Core, core::ERROR), 0, "raised once per transfer and beam");
    assert_eq!(comm_symbols(&board), 12);
    program_tx_vector(&board, 9, &[Complex32::new(0.0, 1.0); ELEMENTS_PER_ARRAY]);
    assert_eq!(wait_comm(&board, Duration::from_secs(5)), dma::DMASR_IOC_IRQ | dma::DMASR_IDLE);
    assert_eq!(comm_symbols(&board), 18);
    assert_eq!(board.read32(Device::Core, core::ERROR), 0);

    // The watchdog's expiry mutes RF: the stream pauses again.
    board.write32(Device::Core, core::WATCHDOG_TIMEOUT_US, 1_000);
    board.write32(Device::Core, core::CONTROL, 0);
    board.write32(Device::Core, core::CONTROL, core::CONTROL_RF_ENABLE);
    std::thread::sleep(Duration::from_millis(20));
    assert_eq!(board.read32(Device::Core, core::ERROR), core::ERROR_WATCHDOG);
    arm_comm(&board, region.phys_addr(), 6 * SMALL_SYMBOL_BYTES);
    pending("watchdog expired");
    assert_eq!(comm_symbols(&board), 18);
}

#[test]
fn a_length_of_two_and_a_half_symbols_airs_two_then_dma_int_err() {
    let (board, region) = small_comm_board(3);
    arm_comm(&board, region.phys_addr(), 2 * SMALL_SYMBOL_BYTES + SMALL_SYMBOL_BYTES / 2);
    assert_eq!(
        wait_comm(&board, Duration::from_secs(5)),
        dma::DMASR_DMA_INT_ERR | dma::DMASR_ERR_IRQ | dma::DMASR_HALTED
    );
    assert_eq!(comm_symbols(&board), 2);
    assert_eq!(comm(&board, dma::MM2S_DMACR) & dma::DMACR_RS, 0);
    // Halted until reset: a new LENGTH is ignored.
    set_comm(&board, dma::MM2S_LENGTH, SMALL_SYMBOL_BYTES as u32);
    std::thread::sleep(Duration::from_millis(20));
    assert_eq!(comm_symbols(&board), 2);
    set_comm(&board, dma::MM2S_DMACR, dma::DMACR_RESET);
    arm_comm(&board, region.phys_addr(), 3 * SMALL_SYMBOL_BYTES);
    assert_eq!(wait_comm(&board, Duration::from_secs(5)), dma::DMASR_IOC_IRQ | dma::DMASR_IDLE);
    assert_eq!(comm_symbols(&board), 5);
}

#[test]
fn an_injected_comm_dma_error_halts_after_the_given_symbols_and_a_reset_restarts() {
    let (board, region) = small_comm_board(10);
    board.inject(Fault::CommDmaError { error: DmaError::Slave, after_symbols: 3 });
    let before = comm_symbols(&board);
    arm_comm(&board, region.phys_addr(), 10 * SMALL_SYMBOL_BYTES);
    assert_eq!(
        wait_comm(&board, Duration::from_secs(5)),
        dma::DMASR_DMA_SLV_ERR | dma::DMASR_ERR_IRQ | dma::DMASR_HALTED
    );
    assert_eq!(comm_symbols(&board) - before, 3, "the symbols aired before the error");
    // The frame faults' queue is separate: the sensing DMA is untouched.
    assert_eq!(board.read32(Device::Dma, dma::MM2S_DMASR), dma::DMASR_HALTED);
    std::thread::sleep(Duration::from_millis(20));
    assert_eq!(comm_symbols(&board) - before, 3, "the rest of the transfer was dropped");
    // Reset and restart: the whole transfer goes out; the fault hit only one transfer.
    set_comm(&board, dma::MM2S_DMACR, dma::DMACR_RESET);
    assert_eq!(comm(&board, dma::MM2S_DMASR), dma::DMASR_HALTED);
    arm_comm(&board, region.phys_addr(), 10 * SMALL_SYMBOL_BYTES);
    assert_eq!(wait_comm(&board, Duration::from_secs(5)), dma::DMASR_IOC_IRQ | dma::DMASR_IDLE);
    assert_eq!(comm_symbols(&board) - before, 13);
    // A fault beyond the transfer's symbols: all of them aired, then the error.
    board.inject(Fault::CommDmaError { error: DmaError::Decode, after_symbols: 50 });
    arm_comm(&board, region.phys_addr(), 4 * SMALL_SYMBOL_BYTES);
    assert_eq!(
        wait_comm(&board, Duration::from_secs(5)),
        dma::DMASR_DMA_DEC_ERR | dma::DMASR_ERR_IRQ | dma::DMASR_HALTED
    );
    assert_eq!(comm_symbols(&board) - before, 17);
}

// ---------------------------------------------------------------------------------------------
// The peer, end to end

/// `count` random packets of 1 to 9000 bytes on streams 1 and 2, modulated into symbols of
/// `numerology` (cyclic prefix first, int16 I/Q): the packets and the symbols' bytes.
fn modulated_stream(
    numerology: &OfdmNumerology,
    modulation: Modulation,
    count: usize,
    seed: u64,
) -> (Vec<Sent>, Vec<u8>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut tx = PacketTx::new(SymbolLayout::new(numerology).unwrap(), modulation);
    let mut next_sequence = [0u64; 2];
    let packets: Vec<Sent> = (0..count)
        .map(|_| {
            let stream = rng.gen_range(0..2);
            let len = rng.gen_range(1..=9000);
            let sequence = next_sequence[stream];
            next_sequence[stream] += 1;
            Sent { stream_id: stream as u16 + 1, sequence, payload: (0..len).map(|_| rng.gen()).collect() }
        })
        .collect();
    for p in &packets {
        tx.push_packet(p.stream_id, p.sequence, &p.payload).unwrap();
    }
    let mut modulator = OfdmModulator::new(numerology);
    let symbol_bytes = modulator.symbol_bytes();
    let mut x = vec![Complex32::new(0.0, 0.0); numerology.valid_subcarriers];
    let mut bytes = Vec::new();
    let mut s = 0;
    while tx.pending_bytes() > 0 {
        tx.next_symbol(s % numerology.symbols_per_frame, &mut x);
        bytes.resize(bytes.len() + symbol_bytes, 0);
        let at = bytes.len() - symbol_bytes;
        modulator.modulate(&x, &mut bytes[at..]);
        s += 1;
    }
    (packets, bytes)
}

/// The steering vector toward unit direction `u`: w_e = exp(-j 2 pi (p_e . u) / lambda), which
/// cancels the element's path phase exp(+j 2 pi (p_e . u) / lambda) in H.
fn steering(geometry: &ArrayGeometry, u: [f64; 3], wavelength_m: f64) -> [Complex32; ELEMENTS_PER_ARRAY] {
    let mut w = [Complex32::new(0.0, 0.0); ELEMENTS_PER_ARRAY];
    for (w, p) in w.iter_mut().zip(&geometry.tx_elements_m) {
        let phase = -std::f64::consts::TAU * (p[0] * u[0] + p[1] * u[1] + p[2] * u[2]) / wavelength_m;
        *w = Complex32::new(phase.cos() as f32, phase.sin() as f32);
    }
    w
}

fn db(x: f64) -> f64 {
    10.0 * x.log10()
}

/// Steered beam toward a peer 20 m away at azimuth 20 deg, elevation 5 deg: every packet
/// delivered byte-identical and in order, the receiver's SNR on the link budget, the link budget
/// on Friis by hand, the array gain against one element.
fn peer_end_to_end(modulation: Modulation, packet_count: usize) {
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("packets.bin");
    let (distance_m, azimuth, elevation) = (20.0, 20f64.to_radians(), 5f64.to_radians());
    let u = direction(azimuth, elevation);
    let peer = PeerConfig {
        position_m: [distance_m * u[0], distance_m * u[1], distance_m * u[2]],
        modulation,
        output: Some(output.clone()),
        ..Default::default()
    };
    let config = SimConfig { pacing: Pacing::Fast, peer: Some(peer.clone()), ..SimConfig::new(Scene::empty()) };
    let (numerology, rf, geometry) = (config.numerology.clone(), config.rf.clone(), config.geometry.clone());
    let board = SimBoard::new(config).unwrap();
    let wavelength = numerology.wavelength_m();
    program_tx_vector(&board, 0, &steering(&geometry, u, wavelength));
    let mut single = [Complex32::new(0.0, 0.0); ELEMENTS_PER_ARRAY];
    single[0] = Complex32::new(1.0, 0.0);
    program_tx_vector(&board, 1, &single);

    let (packets, stream) = modulated_stream(&numerology, modulation, packet_count, 11);
    let symbol_bytes = numerology.symbol_len() * 4;
    let symbols = stream.len() / symbol_bytes;
    let region = board.alloc_dma(stream.len());
    write_region(&region, &stream);

    board.write32(Device::Core, core::WATCHDOG_TIMEOUT_US, core::WATCHDOG_TIMEOUT_MAX_US);
    board.write32(Device::Core, core::CONTROL, core::CONTROL_RF_ENABLE);
    board.write32(Device::Core, core::COMM_BEAM, core::comm_beam_word(0, 0xFFFF));
    board.write32(Device::Core, core::COMM_CONTROL, core::COMM_CONTROL_ENABLE);
    let started = Instant::now();
    arm_comm(&board, region.phys_addr(), stream.len());
    assert_eq!(wait_comm(&board, Duration::from_secs(60)), dma::DMASR_IOC_IRQ | dma::DMASR_IDLE);
    let elapsed = started.elapsed();
    assert_eq!(comm_symbols(&board), symbols as u64);
    let stats = board.peer_stats().expect("a peer listens");
    println!(
        "{modulation:?}: {} packets, {symbols} symbols in {elapsed:?} ({:.0} symbols/s); {stats:?}",
        packets.len(),
        symbols as f64 / elapsed.as_secs_f64()
    );

    assert_eq!(stats.symbols, symbols as u64);
    assert_eq!(stats.packets, packets.len() as u64);
    assert_eq!(stats.payload_bytes, packets.iter().map(|p| p.payload.len() as u64).sum::<u64>());
    assert_eq!((stats.header_errors, stats.payload_crc_errors), (0, 0));
    assert_eq!((stats.sequence_gaps, stats.out_of_order), (0, 0));
    assert_eq!(stats.last_sequence, Some(packets.last().unwrap().sequence));
    let records = read_records(&output);
    assert_eq!(records.len(), packets.len());
    for (i, (got, sent)) in records.iter().zip(&packets).enumerate() {
        assert!(
            got == sent,
            "packet {i}: got stream {} seq {}, {} bytes",
            got.stream_id,
            got.sequence,
            got.payload.len()
        );
    }

    // Friis by hand: EIRP of 16 coherent elements at rated power, the peer's gain, free space,
    // oxygen, against k T F over the occupied band.
    let eirp_w = (ELEMENTS_PER_ARRAY * ELEMENTS_PER_ARRAY) as f64 * rf.element_tx_power_w() * rf.element_gain_toward(u);
    let fspl = (4.0 * std::f64::consts::PI * distance_m / wavelength).powi(2);
    let oxygen = rf.path_amplitude_factor(distance_m).powi(2);
    let peer_gain = 10f64.powf(peer.antenna_gain_dbi / 10.0);
    let noise_w = BOLTZMANN_J_PER_K
        * NOISE_REFERENCE_TEMPERATURE_K
        * 10f64.powf(peer.noise_figure_db / 10.0)
        * numerology.occupied_bandwidth_hz();
    let friis_db = db(eirp_w * peer_gain * oxygen / fspl / noise_w);
    println!(
        "link budget {:.2} dB, Friis {friis_db:.2} dB, receiver estimate {:.2} dB",
        stats.link_snr_db, stats.snr_db
    );
    assert!((stats.link_snr_db - friis_db).abs() < 0.5, "link {} dB vs Friis {friis_db} dB", stats.link_snr_db);
    assert!(
        (stats.snr_db - stats.link_snr_db).abs() < 1.5,
        "receiver {} dB vs link {} dB",
        stats.snr_db,
        stats.link_snr_db
    );

    // One element (vector 1, element 0 only), a few symbols: 16 times less power radiated and
    // no array gain (10 log10 16 = 12.04 dB each).
    board.write32(Device::Core, core::COMM_BEAM, core::comm_beam_word(1, 1));
    arm_comm(&board, region.phys_addr(), 3 * symbol_bytes);
    assert_eq!(wait_comm(&board, Duration::from_secs(10)), dma::DMASR_IOC_IRQ | dma::DMASR_IDLE);
    let single_db = board.peer_stats().unwrap().link_snr_db;
    let array_gain_db = stats.link_snr_db - single_db - db(ELEMENTS_PER_ARRAY as f64);
    println!("single element {single_db:.2} dB: array gain {array_gain_db:.2} dB");
    assert!((array_gain_db - db(16.0)).abs() < 0.5, "array gain {array_gain_db} dB");
}

#[test]
fn peer_receives_every_qpsk_packet_at_the_link_budget_snr() {
    peer_end_to_end(Modulation::Qpsk, 250);
}

#[test]
fn peer_receives_every_qam16_packet_at_the_link_budget_snr() {
    peer_end_to_end(Modulation::Qam16, 250);
}

/// Real-time sensing frames of 16 symbols every 50 ms while the stream airs continuously into
/// the peer: every frame starts and completes on time, and COMM_ACTIVE never shows with
/// FRAME_ACTIVE.
#[test]
fn sensing_keeps_its_frame_rate_while_the_stream_airs_and_they_never_overlap() {
    let config = SimConfig { peer: Some(PeerConfig::default()), ..SimConfig::new(Scene::empty()) };
    let numerology = config.numerology.clone();
    let rig = Rig::new(config);
    rig.program_one_hot();
    let frame_symbols = 16;
    let symbol_bytes = numerology.symbol_len() * 4;
    let burst = frame_symbols * symbol_bytes;
    // 50 ms: room to re-arm between frames on a loaded 2-core machine, where the stream and the
    // sampler below each keep a core busy.
    let period_ticks = 61_440_000u32;
    rig.set_core(core::SYMBOLS_PER_FRAME, frame_symbols as u32);
    rig.set_core(core::FRAME_PERIOD, period_ticks);
    rig.set_core(core::WATCHDOG_TIMEOUT_US, core::WATCHDOG_TIMEOUT_MAX_US);
    rig.write_tx(&fill_pattern_burst(&numerology)[..burst]);
    let arm_sensing = || rig.arm_both(burst, burst);

    // The stream: 400 payload symbols, re-armed whenever done, through an all-ones vector 40.
    let (_, stream) = modulated_stream(&numerology, Modulation::Qpsk, 60, 3);
    let region = rig.board.alloc_dma(stream.len());
    write_region(&region, &stream);
    program_tx_vector(&rig.board, 40, &[Complex32::new(1.0, 0.0); ELEMENTS_PER_ARRAY]);
    rig.set_core(core::COMM_BEAM, core::comm_beam_word(40, 0xFFFF));
    rig.set_core(core::COMM_CONTROL, core::COMM_CONTROL_ENABLE);

    let stop = Arc::new(AtomicBool::new(false));
    let sampler = {
        let (board, stop) = (rig.board.clone(), Arc::clone(&stop));
        std::thread::spawn(move || {
            let (mut samples, mut comm, mut frame, mut both) = (0u64, 0u64, 0u64, 0u64);
            while !stop.load(Ordering::Relaxed) {
                // Bursts of back-to-back reads, then a pause: dense sampling without a whole core.
                for _ in 0..64 {
                    let status = board.read32(Device::Core, core::STATUS);
                    let c = status & core::STATUS_COMM_ACTIVE != 0;
                    let f = status & core::STATUS_FRAME_ACTIVE != 0;
                    samples += 1;
                    comm += c as u64;
                    frame += f as u64;
                    both += (c && f) as u64;
                }
                std::thread::sleep(Duration::from_micros(10));
            }
            (samples, comm, frame, both)
        })
    };

    arm_sensing();
    rig.start(true);
    arm_comm(&rig.board, region.phys_addr(), stream.len());
    rig.wait_frame();
    arm_sensing();
    let first_frame = rig.core(core::FRAME_COUNT_LO);
    let symbols_before = comm_symbols(&rig.board);
    let window = Duration::from_secs(1);
    let started = Instant::now();
    let (mut frames, mut transfers) = (0u32, 0u32);
    while started.elapsed() < window {
        if rig.board.irq_wait(Duration::from_millis(2)).is_some() {
            let status = rig.core(core::IRQ_STATUS);
            rig.set_core(core::IRQ_STATUS, status);
            rig.board.irq_enable(true);
            assert_eq!(status, core::IRQ_FRAME_DONE, "only FRAME_DONE; ERROR {:#x}", rig.core(core::ERROR));
            frames += 1;
            arm_sensing();
        }
        let sr = comm(&rig.board, dma::MM2S_DMASR);
        assert_eq!(sr & dma::DMASR_ERRORS, 0);
        if sr & dma::DMASR_IDLE != 0 {
            transfers += 1;
            arm_comm(&rig.board, region.phys_addr(), stream.len());
        }
        rig.set_core(core::WATCHDOG_KICK, core::WATCHDOG_KICK_MAGIC);
    }
    let aired = comm_symbols(&rig.board) - symbols_before;
    stop.store(true, Ordering::Relaxed);
    let (samples, comm_samples, frame_samples, both) = sampler.join().unwrap();
    let frames_started = rig.core(core::FRAME_COUNT_LO) - first_frame;
    println!(
        "{frames} frames done ({frames_started} started) in {window:?}; {aired} comm symbols, {transfers} transfers; \
         STATUS samples {samples}: COMM_ACTIVE {comm_samples}, FRAME_ACTIVE {frame_samples}, both {both}; {:?}",
        rig.board.peer_stats()
    );
    assert_eq!(rig.core(core::ERROR), 0, "no frame skipped");
    // 20 frame periods in the window, give or take the one at each edge.
    assert!((19..=21).contains(&frames), "{frames} frames in 1 s at 20 Hz");
    assert!(frames_started.abs_diff(frames) <= 1, "{frames_started} started, {frames} done");
    assert!(aired > 1000, "the stream aired {aired} symbols");
    assert!(comm_samples > 0 && frame_samples > 0, "both states observed: {comm_samples}, {frame_samples}");
    assert_eq!(both, 0, "COMM_ACTIVE together with FRAME_ACTIVE");
    let peer = rig.board.peer_stats().unwrap();
    assert_eq!((peer.header_errors, peer.payload_crc_errors), (0, 0));
    assert!(peer.packets >= 60, "{peer:?}");
}
