//! The simulated board against REGISTER_MAP.md: registers, DMA, interrupt, timing, watchdog and
//! the physics of the synthesised frames.

mod common;

use std::time::{Duration, Instant};

use common::{burst_bytes, fill_pattern_burst, samples, Rig};
use rascene_hwsim::{Device, Impairments, Pacing, PairChannels, PointTarget, RfParams, Scene, SimBoard, SimConfig};
use rascene_proto::modulation::TX_RATED_RMS_CODE;
use rascene_proto::regmap::{core, dma, sivers};
use rascene_proto::{Complex32, Complex64};
use rustfft::FftPlanner;

#[test]
fn identification_registers() {
    let rig = Rig::fast(Scene::empty());
    assert_eq!(rig.core(core::ID), 0x5253_4E53);
    assert_eq!(rig.core(core::VERSION) >> 16, core::VERSION_MAJOR as u32);
    rig.set_core(core::ID, 0);
    assert_eq!(rig.core(core::ID), core::ID_VALUE, "ID is read-only");
    let mut rx = [0u8; 6];
    rig.board.spi_transfer(
        &[
            sivers::header(sivers::CHIP_ID, sivers::CMD_READ)[0],
            sivers::header(sivers::CHIP_ID, sivers::CMD_READ)[1],
            0,
            0,
            0,
            0,
        ],
        &mut rx,
    );
    assert_eq!(u32::from_be_bytes([rx[2], rx[3], rx[4], rx[5]]), sivers::CHIP_ID_EDER_B);
    // Reset values come from proto's numerology.
    assert_eq!(rig.core(core::FRAME_PERIOD), 122_880_000);
    assert_eq!(rig.core(core::SYMBOLS_PER_FRAME), 256);
    assert_eq!(rig.core(core::FFT_SIZE), 1024);
    assert_eq!(rig.core(core::CP_LEN), 276);
    assert_eq!(rig.core(core::WATCHDOG_TIMEOUT_US), 200_000);
    assert_eq!(rig.dma(dma::MM2S_DMASR), dma::DMASR_HALTED);
}

#[test]
fn error_and_irq_status_are_write_one_to_clear_and_bad_config_refuses_enable() {
    let rig = Rig::fast(Scene::empty());
    rig.set_core(core::FFT_SIZE, 1000);
    rig.set_core(core::CONTROL, core::CONTROL_ENABLE);
    assert_eq!(rig.core(core::STATUS) & core::STATUS_RUNNING, 0, "ENABLE refused");
    assert_eq!(rig.core(core::CONTROL) & core::CONTROL_ENABLE, 0);
    assert_eq!(rig.core(core::ERROR), core::ERROR_CONFIG);
    assert_eq!(rig.core(core::IRQ_STATUS), core::IRQ_ERROR);
    rig.set_core(core::ERROR, 0);
    rig.set_core(core::ERROR, core::ERROR_WATCHDOG);
    assert_eq!(rig.core(core::ERROR), core::ERROR_CONFIG, "writing 0 or other bits clears nothing");
    rig.set_core(core::ERROR, core::ERROR_CONFIG);
    assert_eq!(rig.core(core::ERROR), 0);
    rig.set_core(core::IRQ_STATUS, core::IRQ_ERROR);
    assert_eq!(rig.core(core::IRQ_STATUS), 0);
    // A frame period shorter than the burst is refused too.
    rig.set_core(core::FFT_SIZE, 1024);
    rig.set_core(core::FRAME_PERIOD, 1000);
    rig.set_core(core::CONTROL, core::CONTROL_ENABLE);
    assert_eq!(rig.core(core::ERROR), core::ERROR_CONFIG);
    assert_eq!(rig.core(core::STATUS) & core::STATUS_RUNNING, 0);
    // The watchdog timeout is clamped.
    rig.set_core(core::WATCHDOG_TIMEOUT_US, 5);
    assert_eq!(rig.core(core::WATCHDOG_TIMEOUT_US), 1_000);
    rig.set_core(core::WATCHDOG_TIMEOUT_US, u32::MAX);
    assert_eq!(rig.core(core::WATCHDOG_TIMEOUT_US), 10_000_000);
}

#[test]
fn pg021_start_completes_a_frame_with_uio_interrupt_semantics() {
    let rig = Rig::fast(Scene::empty());
    rig.program_one_hot();
    rig.write_tx(&fill_pattern_burst(&rig.numerology));
    // A 3.4 s period, near the longest: no unarmed frame start (with its error interrupt)
    // happens during the test, even when a loaded machine holds this thread back a second.
    rig.set_core(core::FRAME_PERIOD, 4_177_920_000);
    // Nor a watchdog expiry (the reset value is 200 ms, which a loaded machine may pass between
    // two steps; this test never kicks it).
    rig.set_core(core::WATCHDOG_TIMEOUT_US, 10_000_000);
    rig.arm();
    assert_eq!(rig.dma(dma::S2MM_DMASR) & (dma::DMASR_HALTED | dma::DMASR_IDLE), 0, "running and busy");
    rig.start(true);
    assert_eq!(rig.board.irq_wait(Duration::from_secs(10)), Some(1));
    let burst = burst_bytes(&rig.numerology) as u32;
    for dmasr in [dma::MM2S_DMASR, dma::S2MM_DMASR] {
        assert_eq!(rig.dma(dmasr), dma::DMASR_IOC_IRQ | dma::DMASR_IDLE, "{dmasr:#x}");
    }
    assert_eq!(rig.dma(dma::S2MM_LENGTH), burst, "S2MM LENGTH = bytes received");
    assert_eq!(rig.core(core::IRQ_STATUS), core::IRQ_FRAME_DONE);
    assert_eq!(rig.core(core::ERROR), 0);
    assert_eq!(rig.core(core::FRAME_COUNT_LO), 1);
    // Masked after firing: nothing more arrives until re-enabled, even though the line is high.
    assert_eq!(rig.board.irq_wait(Duration::from_millis(50)), None);
    // Re-enabling while IRQ_STATUS is still set fires again at once (level interrupt).
    rig.board.irq_enable(true);
    assert_eq!(rig.board.irq_wait(Duration::from_millis(50)), Some(2));
    // The driver's order: clear IRQ_STATUS, then re-enable; the next frame gives count 3.
    rig.set_core(core::IRQ_STATUS, core::IRQ_FRAME_DONE);
    rig.board.irq_enable(true);
    let unarmed = rig.board.irq_wait(Duration::from_millis(50));
    assert_eq!(
        unarmed,
        None,
        "no frame without DMA armed: IRQ_STATUS {:#x}, ERROR {:#x}, FRAME_COUNT {}",
        rig.core(core::IRQ_STATUS),
        rig.core(core::ERROR),
        rig.core(core::FRAME_COUNT_LO)
    );
    rig.arm();
    assert_eq!(rig.board.irq_wait(Duration::from_secs(10)), Some(3));
    assert_eq!(rig.core(core::FRAME_COUNT_LO), 2);
    // The bitstream left the beam pointers on the last symbol's beams (Tx 15, Rx 15).
    let mut rx = [0u8; 3];
    rig.board.spi_transfer(
        &[
            sivers::header(sivers::TX_BEAM_POINTER, sivers::CMD_READ)[0],
            sivers::header(sivers::TX_BEAM_POINTER, sivers::CMD_READ)[1],
            0,
        ],
        &mut rx,
    );
    assert_eq!(rx[2], 0x80 | 15);
    assert!(rig.board.frames_started() >= 2);
}

/// A quick one-symbol frame with a 1 s period (so that no unarmed frame start interleaves).
fn small_frame_rig() -> (Rig, usize) {
    let rig = Rig::fast(Scene::empty());
    rig.program_one_hot();
    rig.set_core(core::FRAME_PERIOD, 1_228_800_000);
    rig.set_core(core::SYMBOLS_PER_FRAME, 1);
    rig.set_core(core::FFT_SIZE, 64);
    rig.set_core(core::CP_LEN, 16);
    (rig, (64 + 16) * 4)
}

fn run_small_frame(rig: &Rig, burst: usize) {
    rig.arm_both(burst, burst);
    rig.wait_frame();
}

fn read64(rig: &Rig, lo: usize, hi: usize) -> u64 {
    let low = rig.core(lo) as u64;
    low | (rig.core(hi) as u64) << 32
}

#[test]
fn fast_pacing_timestamps_are_exact_period_multiples_and_lo_latches_hi() {
    let (rig, burst) = small_frame_rig();
    let period_ns = 1_000_000_000u64;
    rig.start(true);
    // The first frame starts at the first period boundary after ENABLE, so frame k at k x 1 s
    // when ENABLE is written within the board's first second.
    for frame in 1..=4u64 {
        run_small_frame(&rig, burst);
        assert_eq!(read64(&rig, core::FRAME_COUNT_LO, core::FRAME_COUNT_HI), frame);
        let timestamp = read64(&rig, core::FRAME_TIMESTAMP_LO, core::FRAME_TIMESTAMP_HI);
        assert_eq!(timestamp, frame * period_ns, "frame {frame}");
        let board_time = read64(&rig, core::BOARD_TIME_LO, core::BOARD_TIME_HI);
        assert!((timestamp..timestamp + period_ns).contains(&board_time), "{board_time} vs {timestamp}");
    }
    // Frame 4 started at 4e9 ns < 2^32; frame 5 starts at 5e9 ns > 2^32.
    assert_eq!(rig.core(core::FRAME_TIMESTAMP_LO), 4_000_000_000);
    run_small_frame(&rig, burst);
    assert_eq!(rig.core(core::FRAME_TIMESTAMP_HI), 0, "HI as latched by the LO read of frame 4");
    let lo = rig.core(core::FRAME_TIMESTAMP_LO) as u64;
    assert_eq!(rig.core(core::FRAME_TIMESTAMP_HI), 1, "re-latched by the new LO read");
    assert_eq!(lo | 1 << 32, 5_000_000_000);
    // The board clock free-runs once the trigger stops, past 2^32 ns now.
    rig.set_core(core::CONTROL, 0);
    let before = read64(&rig, core::BOARD_TIME_LO, core::BOARD_TIME_HI);
    std::thread::sleep(Duration::from_millis(5));
    let after = read64(&rig, core::BOARD_TIME_LO, core::BOARD_TIME_HI);
    assert!(before >= 5_000_000_000 && after >= before + 4_000_000, "{before} -> {after}");
}

/// Y(k) / X(k) of every symbol of a one-hot frame against the channel model: the error must be
/// exactly the predicted thermal noise, and a wrong channel would show far above it.
#[test]
fn one_hot_frame_measures_each_pair_channel_within_the_noise() {
    let scene = Scene { points: vec![PointTarget { position_m: [0.3, 2.0, 0.1], rcs_dbsm: 30.0 }], ..Scene::default() };
    // The ideal channel model: no impairments but the chip's weight codes (hwsim/tests/impairments.rs
    // measures the impairments).
    let rf =
        RfParams { impairments: Impairments { awv_quantisation: true, ..Impairments::none() }, ..Default::default() };
    let config = SimConfig { pacing: Pacing::Fast, rf, ..SimConfig::new(scene.clone()) };
    let (rf, geometry, n) = (config.rf.clone(), config.geometry.clone(), config.numerology.clone());
    let rig = Rig::new(config);
    rig.program_one_hot();
    let tx_burst = fill_pattern_burst(&n);
    rig.write_tx(&tx_burst);
    rig.arm();
    rig.start(true);
    rig.wait_frame();
    assert_eq!(rig.core(core::ERROR), 0);
    assert_eq!(rig.core(core::ADC_CLIP_COUNT), 0);
    let rx_burst = rig.read_rx();

    let channels = PairChannels::compute(&scene, &geometry, &n, &rf);
    let leakage_only = PairChannels::compute(&Scene::empty(), &geometry, &n, &rf);
    // The one-hot weight 1 + 0j is coded (63, 32), which decodes to 1 + 0.0159j, on both sides.
    let w = sivers::decode_weight(sivers::encode_weight(Complex32::new(1.0, 0.0)));
    let codes_per_sqrt_w = rf.adc_codes_per_sqrt_w();
    let sqrt_w_per_tx_code = rf.element_tx_power_w().sqrt() / TX_RATED_RMS_CODE as f64;
    let noise_w = rf.noise_power_per_sample_w(n.sample_rate_hz);

    let forward = FftPlanner::<f64>::new().plan_fft_forward(n.fft_size);
    let spectrum = |bytes: &[u8]| {
        let mut x: Vec<Complex64> = samples(bytes).iter().map(|s| Complex64::new(s.re as f64, s.im as f64)).collect();
        forward.process(&mut x);
        x
    };
    let symbol_bytes = n.symbol_len() * 4;
    let body = n.cyclic_prefix * 4..symbol_bytes;
    let (mut normalised_error, mut normalised_wrong_model) = (0.0, 0.0);
    for s in 0..n.symbols_per_frame {
        let (tx, rx) = (s / 16, s % 16);
        let x = spectrum(&tx_burst[s * symbol_bytes..][body.clone()]);
        let y = spectrum(&rx_burst[s * symbol_bytes..][body.clone()]);
        for i in 0..n.valid_subcarriers {
            let bin = n.fft_bin(i);
            let estimate = (y[bin] / codes_per_sqrt_w) / (x[bin] * sqrt_w_per_tx_code);
            let model = |h: Complex32| {
                let h = h * w * w;
                Complex64::new(h.re as f64, h.im as f64)
            };
            // E|error|^2 = N sigma^2 / |X|^2 with X in sqrt(W) (unnormalised FFT).
            let predicted = n.fft_size as f64 * noise_w / (x[bin] * sqrt_w_per_tx_code).norm_sqr();
            normalised_error += (estimate - model(channels.pair(tx, rx)[i])).norm_sqr() / predicted;
            normalised_wrong_model += (estimate - model(leakage_only.pair(tx, rx)[i])).norm_sqr() / predicted;
        }
    }
    let count = (n.symbols_per_frame * n.valid_subcarriers) as f64;
    let ratio = normalised_error / count;
    assert!((ratio - 1.0).abs() < 0.05, "error power / predicted noise = {ratio}");
    let wrong = normalised_wrong_model / count;
    assert!(wrong > 100.0, "without the target the model misses by {wrong} x the noise");
}

#[test]
fn thermal_noise_rms_with_rf_off_and_determinism() {
    let run = |seed: u64| {
        let config = SimConfig {
            pacing: Pacing::Fast,
            // Thermal noise alone: without the receiver's DC offset and IQ imbalance.
            rf: RfParams { seed, impairments: Impairments::none(), ..Default::default() },
            ..SimConfig::new(Scene::default_room())
        };
        let rig = Rig::new(config);
        rig.program_one_hot();
        rig.write_tx(&fill_pattern_burst(&rig.numerology));
        rig.arm();
        rig.start(false);
        rig.wait_frame();
        assert!(!rig.board.rf_on());
        assert_eq!(rig.core(core::STATUS) & core::STATUS_RF_ON, 0);
        rig.read_rx()
    };
    let rx = run(7);
    let rf = RfParams::default();
    let expected_rms = (rf.noise_power_per_sample_w(1.2288e9)).sqrt() * rf.adc_codes_per_sqrt_w();
    let s = samples(&rx);
    let rms = (s.iter().map(|x| x.norm_sqr() as f64).sum::<f64>() / s.len() as f64).sqrt();
    assert!((rms / expected_rms - 1.0).abs() < 0.05, "noise RMS {rms} codes, expected {expected_rms}");
    // I and Q each carry half the power; no DC.
    let i_power = s.iter().map(|x| (x.re as f64).powi(2)).sum::<f64>() / s.len() as f64;
    assert!((i_power / (expected_rms * expected_rms / 2.0) - 1.0).abs() < 0.05);
    let mean = s.iter().map(|x| x.re as f64).sum::<f64>() / s.len() as f64;
    assert!(mean.abs() < 0.5, "{mean}");
    assert_eq!(run(7), rx, "same seed, same samples");
    assert_ne!(run(8), rx);
}

#[test]
fn watchdog_turns_rf_off_and_needs_the_documented_re_enable() {
    let rig = Rig::new(SimConfig::new(Scene::empty()));
    let timeout = Duration::from_millis(100);
    rig.set_core(core::WATCHDOG_TIMEOUT_US, timeout.as_micros() as u32);
    rig.set_core(core::IRQ_ENABLE, core::IRQ_ERROR);
    rig.set_core(core::CONTROL, core::CONTROL_RF_ENABLE);
    assert!(rig.board.rf_on());
    for _ in 0..4 {
        std::thread::sleep(timeout / 2);
        rig.set_core(core::WATCHDOG_KICK, core::WATCHDOG_KICK_MAGIC);
    }
    assert!(rig.board.rf_on(), "kicked every half timeout");
    let last_kick = Instant::now();
    rig.set_core(core::WATCHDOG_KICK, 0x1234_5678);
    std::thread::sleep(timeout / 4);
    assert!(rig.board.rf_on(), "a wrong kick value is ignored, the timeout has not passed");
    assert!(rig.board.irq_wait(Duration::from_secs(2)).is_some(), "expiry raises IRQ_STATUS.ERROR");
    assert!(last_kick.elapsed() >= timeout, "not before the timeout");
    assert!(!rig.board.rf_on());
    let status = rig.core(core::STATUS);
    assert_eq!(status & (core::STATUS_RF_ON | core::STATUS_WATCHDOG_EXPIRED), core::STATUS_WATCHDOG_EXPIRED);
    assert_eq!(rig.core(core::ERROR), core::ERROR_WATCHDOG);
    assert_eq!(rig.core(core::IRQ_STATUS), core::IRQ_ERROR);
    // Neither kicking, nor RF_ENABLE 0 -> 1 while ERROR.WATCHDOG is set, brings RF back.
    rig.set_core(core::WATCHDOG_KICK, core::WATCHDOG_KICK_MAGIC);
    rig.set_core(core::CONTROL, 0);
    rig.set_core(core::CONTROL, core::CONTROL_RF_ENABLE);
    assert!(!rig.board.rf_on());
    // Clearing the error alone is not enough either: RF_ENABLE must be written 0 then 1.
    rig.set_core(core::ERROR, core::ERROR_WATCHDOG);
    rig.set_core(core::CONTROL, core::CONTROL_RF_ENABLE);
    assert!(!rig.board.rf_on());
    rig.set_core(core::CONTROL, 0);
    rig.set_core(core::CONTROL, core::CONTROL_RF_ENABLE);
    assert!(rig.board.rf_on());
    assert_eq!(rig.core(core::STATUS) & core::STATUS_WATCHDOG_EXPIRED, 0);
}

#[test]
fn bad_dma_addresses_give_dec_err_and_need_a_reset() {
    let rig = Rig::fast(Scene::empty());
    let rx = (rig.rx.phys_addr(), rig.rx.len());
    // Not inside any region.
    rig.arm_channel(dma::S2MM_DMACR, dma::S2MM_DMASR, dma::S2MM_DA, dma::S2MM_DA_MSB, dma::S2MM_LENGTH, 0x1000, rx.1);
    let expect_dec_err = |what: &str| {
        let sr = rig.dma(dma::S2MM_DMASR);
        assert_eq!(sr, dma::DMASR_DMA_DEC_ERR | dma::DMASR_ERR_IRQ | dma::DMASR_HALTED, "{what}: {sr:#x}");
        assert_eq!(rig.dma(dma::S2MM_DMACR) & dma::DMACR_RS, 0);
    };
    expect_dec_err("unmapped address");
    // Writing 0x7000 clears Err_Irq but not the error; RS does not restart a faulted channel.
    rig.set_dma(dma::S2MM_DMASR, dma::DMASR_IRQS);
    rig.set_dma(dma::S2MM_DMACR, dma::DMACR_RUN);
    assert_eq!(rig.dma(dma::S2MM_DMASR), dma::DMASR_DMA_DEC_ERR | dma::DMASR_HALTED);
    // Reset, then a transfer running 4 bytes past the end of the region.
    rig.set_dma(dma::S2MM_DMACR, dma::DMACR_RESET);
    assert_eq!(rig.dma(dma::S2MM_DMASR), dma::DMASR_HALTED);
    assert_eq!(rig.dma(dma::S2MM_DMACR) & dma::DMACR_RESET, 0, "self-clearing");
    rig.arm_channel(dma::S2MM_DMACR, dma::S2MM_DMASR, dma::S2MM_DA, dma::S2MM_DA_MSB, dma::S2MM_LENGTH, rx.0 + 4, rx.1);
    expect_dec_err("overrun past the region");
    // The MSB word is part of the address.
    rig.set_dma(dma::MM2S_DMACR, dma::DMACR_RESET);
    rig.arm_channel(
        dma::S2MM_DMACR,
        dma::S2MM_DMASR,
        dma::S2MM_DA,
        dma::S2MM_DA_MSB,
        dma::S2MM_LENGTH,
        rx.0 | 1 << 32,
        rx.1,
    );
    expect_dec_err("MSB set");
    rig.set_dma(dma::MM2S_DMACR, dma::DMACR_RESET);
    rig.arm_channel(dma::S2MM_DMACR, dma::S2MM_DMASR, dma::S2MM_DA, dma::S2MM_DA_MSB, dma::S2MM_LENGTH, rx.0, rx.1);
    assert_eq!(rig.dma(dma::S2MM_DMASR), 0, "running, busy, no error");
}

#[test]
fn low_adc_full_scale_clips_and_is_counted() {
    let rf = RfParams { adc_full_scale_dbm: -50.0, ..Default::default() };
    let rig = Rig::new(SimConfig { pacing: Pacing::Fast, rf, ..SimConfig::new(Scene::empty()) });
    rig.program_one_hot();
    rig.write_tx(&fill_pattern_burst(&rig.numerology));
    rig.arm();
    rig.start(true);
    rig.wait_frame();
    let clipped = rig.core(core::ADC_CLIP_COUNT);
    let values = rig.rx.len() / 2;
    let counted =
        samples(&rig.read_rx()).iter().flat_map(|s| [s.re, s.im]).filter(|&v| v == 32767.0 || v == -32768.0).count();
    assert_eq!(clipped as usize, counted);
    // Leakage at -32 dBm into a -50 dBm full scale: most values sit at the rails.
    assert!(counted > values / 2, "{counted} of {values}");
    assert_ne!(rig.core(core::STATUS) & core::STATUS_ADC_CLIPPED, 0);
}

#[test]
fn unarmed_frame_starts_raise_underrun_and_overflow() {
    let rig = Rig::fast(Scene::empty());
    rig.program_one_hot();
    rig.set_core(core::FRAME_PERIOD, 12_288_000); // 10 ms
    rig.start(true);
    let count = rig.board.irq_wait(Duration::from_secs(5)).expect("an error interrupt after one real period");
    assert_eq!(count, 1);
    assert_eq!(rig.core(core::ERROR), core::ERROR_TX_UNDERRUN | core::ERROR_RX_OVERFLOW);
    assert_eq!(rig.core(core::IRQ_STATUS), core::IRQ_ERROR, "no FRAME_DONE");
    assert!(rig.core(core::FRAMES_DROPPED) >= 1);
    // An S2MM shorter than a burst is an overflow too, and the MM2S-only frame still completes.
    rig.set_core(core::CONTROL, 0);
    rig.set_core(core::ERROR, u32::MAX);
    rig.set_core(core::IRQ_STATUS, u32::MAX);
    rig.arm_channel(
        dma::MM2S_DMACR,
        dma::MM2S_DMASR,
        dma::MM2S_SA,
        dma::MM2S_SA_MSB,
        dma::MM2S_LENGTH,
        rig.tx.phys_addr(),
        rig.tx.len(),
    );
    rig.arm_channel(
        dma::S2MM_DMACR,
        dma::S2MM_DMASR,
        dma::S2MM_DA,
        dma::S2MM_DA_MSB,
        dma::S2MM_LENGTH,
        rig.rx.phys_addr(),
        4096,
    );
    let dropped_before = rig.core(core::FRAMES_DROPPED);
    rig.board.irq_enable(true);
    rig.set_core(core::CONTROL, core::CONTROL_ENABLE | core::CONTROL_RF_ENABLE);
    rig.board.irq_wait(Duration::from_secs(5)).expect("an error interrupt");
    assert_eq!(rig.core(core::ERROR), core::ERROR_RX_OVERFLOW);
    assert_eq!(rig.core(core::FRAMES_DROPPED), dropped_before + 1);
    // The error is raised at the frame start; the MM2S burst completes when it has been sent.
    let sent_by = Instant::now() + Duration::from_secs(2);
    while rig.dma(dma::MM2S_DMASR) & dma::DMASR_IDLE == 0 && Instant::now() < sent_by {
        std::thread::sleep(Duration::from_millis(1));
    }
    assert_eq!(rig.dma(dma::MM2S_DMASR), dma::DMASR_IOC_IRQ | dma::DMASR_IDLE);
    assert_eq!(rig.dma(dma::S2MM_DMASR), 0, "the short S2MM transfer is still pending");
}

#[test]
fn sequencer_naming_an_unprogrammed_beam_is_refused() {
    let rig = Rig::fast(Scene::empty());
    rig.program_one_hot();
    // Entry 5 names Tx vector 40, which was never written.
    rig.set_core(core::sequencer_word(5, 0), 40);
    rig.write_tx(&fill_pattern_burst(&rig.numerology));
    rig.arm();
    rig.start(true);
    rig.board.irq_wait(Duration::from_secs(5)).expect("an error interrupt");
    assert_eq!(rig.core(core::ERROR), core::ERROR_SEQUENCER);
    assert_eq!(rig.core(core::IRQ_STATUS), core::IRQ_ERROR);
    assert_eq!(rig.dma(dma::S2MM_DMASR), 0, "the frame was not sent: S2MM still pending");
    assert_eq!(rig.dma(dma::S2MM_LENGTH), rig.rx.len() as u32);
}

#[test]
fn soft_reset_stops_and_clears() {
    let rig = Rig::fast(Scene::empty());
    rig.program_one_hot();
    rig.write_tx(&fill_pattern_burst(&rig.numerology));
    rig.arm();
    rig.start(true);
    rig.wait_frame();
    rig.set_core(core::FFT_SIZE, 3); // leaves a CONFIG error at the next frame start at the latest
    rig.set_core(core::ERROR, 0);
    rig.set_core(core::CONTROL, core::CONTROL_SOFT_RESET);
    assert_eq!(rig.core(core::CONTROL), 0, "SOFT_RESET self-clears, ENABLE and RF_ENABLE cleared");
    assert_eq!(rig.core(core::STATUS) & (core::STATUS_RUNNING | core::STATUS_RF_ON), 0);
    assert_eq!(rig.core(core::FRAME_COUNT_LO), 0);
    assert_eq!(rig.core(core::ERROR), 0);
    assert_eq!(rig.core(core::IRQ_STATUS), 0);
    assert_eq!(rig.core(core::FRAMES_DROPPED), 0);
    // Configuration registers and the sequencer survive.
    assert_eq!(rig.core(core::FFT_SIZE), 3);
    assert_eq!(rig.core(core::sequencer_word(17, 1)), (1 << 1) | (1 << (16 + 1)));
}

#[test]
fn real_time_pacing_starts_frames_on_the_period() {
    let rig = Rig::new(SimConfig::new(Scene::empty()));
    rig.program_one_hot();
    rig.write_tx(&fill_pattern_burst(&rig.numerology));
    // 100 ms (the default): room to re-arm between frames even on a loaded CI machine, where a
    // frame's synthesis alone can take tens of milliseconds.
    rig.set_core(core::FRAME_PERIOD, 122_880_000);
    rig.arm();
    let started = Instant::now();
    rig.start(true);
    rig.wait_frame();
    rig.arm();
    rig.wait_frame();
    let elapsed = started.elapsed();
    // The first frame starts at the next period boundary (within 100 ms), the second 100 ms later.
    assert!(elapsed >= Duration::from_millis(100), "{elapsed:?}");
    // Read as a pair, count then time then count: a host held back past the next boundary (a
    // loaded CI machine) sees a third frame start, on the period too.
    let (count, started_ns) = loop {
        let count = rig.core(core::FRAME_COUNT_LO);
        let started_ns = rig.core(core::FRAME_TIMESTAMP_LO) as u64;
        if rig.core(core::FRAME_COUNT_LO) == count {
            break (count, started_ns);
        }
    };
    assert!(count >= 2, "{count} frames started");
    assert_eq!(started_ns % 100_000_000, 0, "frame {count} started at {started_ns} ns, off the 100 ms period");
}

#[test]
fn set_scene_takes_effect_at_the_next_frame() {
    let rig = Rig::fast(Scene::empty());
    rig.program_one_hot();
    rig.write_tx(&fill_pattern_burst(&rig.numerology));
    let frame = || {
        rig.arm();
        rig.wait_frame();
        samples(&rig.read_rx())
    };
    rig.start(true);
    let empty = frame();
    rig.board.set_scene(Scene {
        points: vec![PointTarget { position_m: [0.0, 1.0, 0.0], rcs_dbsm: 40.0 }],
        ..Scene::default()
    });
    let with_target = frame();
    let power = |s: &[Complex32]| s.iter().map(|x| x.norm_sqr() as f64).sum::<f64>();
    // A +40 dBsm target at 1 m returns about 10x the leakage power.
    assert!(power(&with_target) > 3.0 * power(&empty), "{} vs {}", power(&with_target), power(&empty));
}

#[test]
#[should_panic(expected = "bus error")]
fn access_outside_the_map_is_a_bus_error() {
    let board = SimBoard::new(SimConfig::new(Scene::empty())).unwrap();
    board.read32(Device::Dma, dma::MAP_SIZE);
}

/// Polls `condition` every millisecond until it holds; panics with `what` after 10 s.
fn wait_until(what: &str, mut condition: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(10);
    while !condition() {
        assert!(Instant::now() < deadline, "{what} within 10 s");
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn done_registers_hold_the_completed_frame_while_later_frame_starts_move_frame_count_on() {
    let (rig, burst) = small_frame_rig();
    let period_ticks = 12_288_000u32; // 10 ms
    let period_ns = 10_000_000u64;
    rig.set_core(core::FRAME_PERIOD, period_ticks);
    rig.start(true);
    run_small_frame(&rig, burst);
    // Nothing is armed now: the next frame starts are skipped, and FRAME_COUNT follows them.
    wait_until("two skipped frame starts", || read64(&rig, core::FRAME_COUNT_LO, core::FRAME_COUNT_HI) >= 3);
    let latest = read64(&rig, core::FRAME_COUNT_LO, core::FRAME_COUNT_HI);
    let latest_start = read64(&rig, core::FRAME_TIMESTAMP_LO, core::FRAME_TIMESTAMP_HI);
    assert_eq!(read64(&rig, core::DONE_FRAME_COUNT_LO, core::DONE_FRAME_COUNT_HI), 1, "the completed frame");
    assert_eq!(
        read64(&rig, core::DONE_TIMESTAMP_LO, core::DONE_TIMESTAMP_HI),
        latest_start - (latest - 1) * period_ns,
        "its own frame start, {} periods before the latest",
        latest - 1
    );
    assert_eq!(rig.core(core::DONE_RF_SYMBOLS), 1, "RF on for the whole one-symbol burst");

    // With RF off the next completed frame says so.
    rig.set_core(core::CONTROL, core::CONTROL_ENABLE);
    rig.set_core(core::ERROR, u32::MAX);
    rig.set_core(core::IRQ_STATUS, u32::MAX);
    rig.board.irq_enable(true);
    rig.arm_both(burst, burst);
    wait_until("the next completed frame", || rig.core(core::IRQ_STATUS) & core::IRQ_FRAME_DONE != 0);
    let done = read64(&rig, core::DONE_FRAME_COUNT_LO, core::DONE_FRAME_COUNT_HI);
    assert!(done > latest, "DONE_FRAME_COUNT {done} after frame start {latest}");
    assert_eq!(rig.core(core::DONE_RF_SYMBOLS), 0, "RF off throughout");
}

#[test]
fn a_dma_reset_during_the_burst_ends_that_frame_without_frame_done() {
    let rig = Rig::fast(Scene::empty());
    rig.program_one_hot();
    rig.write_tx(&fill_pattern_burst(&rig.numerology));
    rig.set_core(core::IRQ_ENABLE, core::IRQ_FRAME_DONE | core::IRQ_ERROR);
    let mut cut = None;
    for _attempt in 0..5 {
        rig.set_core(core::CONTROL, 0);
        rig.set_dma(dma::MM2S_DMACR, dma::DMACR_RESET);
        rig.set_core(core::IRQ_STATUS, u32::MAX);
        rig.set_core(core::ERROR, u32::MAX);
        rig.arm();
        rig.set_core(core::CONTROL, core::CONTROL_ENABLE | core::CONTROL_RF_ENABLE);
        wait_until("the burst on air", || rig.core(core::STATUS) & core::STATUS_FRAME_ACTIVE != 0);
        let on_air = read64(&rig, core::FRAME_COUNT_LO, core::FRAME_COUNT_HI);
        rig.set_dma(dma::MM2S_DMACR, dma::DMACR_RESET);
        // Only a reset that landed inside the burst tests anything: FRAME_DONE not yet set.
        if rig.core(core::IRQ_STATUS) & core::IRQ_FRAME_DONE == 0 {
            cut = Some(on_air);
            break;
        }
    }
    let cut = cut.expect("a DMA reset inside one of five bursts");
    // A driver re-arms after the reset; the frame start after the cut burst fills the new transfer.
    rig.arm();
    wait_until("a completed frame", || rig.core(core::IRQ_STATUS) & core::IRQ_FRAME_DONE != 0);
    assert_eq!(
        read64(&rig, core::DONE_FRAME_COUNT_LO, core::DONE_FRAME_COUNT_HI),
        cut + 1,
        "the first completion after the reset is the next frame's, not the cut frame {cut}'s"
    );
    assert_ne!(rig.dma(dma::S2MM_DMASR) & dma::DMASR_IDLE, 0, "FRAME_DONE comes with the transfer complete");
}
