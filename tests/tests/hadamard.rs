//! Hadamard-coded acquisition against one-hot, measured through the whole daemon on the simulated
//! board: at the same per-element Tx power the decoded frame's peak-to-noise ratio gains the
//! derived 10 log10(16) = 12.04 dB (`dsp::link_budget`) once the Tx->Rx leakage is 60 dB down,
//! the target stays in its cell, and the coded symbols' 24 dB stronger leakage clips the default
//! ADC full scale.

use std::time::Duration;

use rascene_dsp::link_budget::coded_snr_gain_db;
use rascene_hwsim::RfParams;
use rascene_proto::radio_frame::FLAG_ADC_CLIPPED;
use rascene_proto::schedule::{Decoding, FrameSchedule};
use rascene_tests::{start_sim_daemon, test_config, FrameSubscriber, ReceivedFrame};
use rascened::config::DaemonConfig;
use rascened::daemon::RunLimits;

const TARGET_RANGE_M: f64 = 5.0;

/// Frames of a 0 dBsm point at 5 m on boresight with `schedule` on a board with `rf`.
fn frames_of(schedule: FrameSchedule, rf: &RfParams, count: usize, tag: &str) -> Vec<ReceivedFrame> {
    let mut config = test_config(tag);
    config.sensing.schedule = schedule;
    config.sim.rf = rf.clone();
    let scene = rascene_tests::point_scene(&[([0.0, TARGET_RANGE_M, 0.0], 0.0)]);
    let sim = start_sim_daemon(config.clone(), scene, RunLimits::default());
    let frames = FrameSubscriber::open(&config.publish.service_prefix).receive(count, Duration::from_secs(120));
    drop(sim);
    frames
}

/// Peak-to-noise ratio, dB, of the target over `frames`, measured as tests/tests/fidelity.rs does.
fn peak_to_noise_db(frames: &[ReceivedFrame]) -> f64 {
    let (mut peak, mut noise) = (0.0f64, 0.0f64);
    for f in frames {
        let c = f.strongest_near(TARGET_RANGE_M, 0.0, 0.0, (0.2, 1.0, 1.0));
        peak += (c.value as f64).powi(2);
        noise += f.noise_power(
            std::env::var("NOISE_MIN").map(|v| v.parse().unwrap()).unwrap_or(1.5),
            &c,
            (1.5, 180.0, 180.0),
        );
    }
    10.0 * ((peak - noise) / noise).log10()
}

#[test]
fn hadamard_gains_the_derived_12_db_over_one_hot_at_the_same_element_power() {
    // The coded symbols carry the leakage of all 256 pairs: 25 dB less receive gain (+10 dBm full
    // scale) keeps them inside the converter, and a 16-bit ADC keeps one-hot's thermal noise
    // (then -83 dBFS) above the quantisation noise (-98 dBFS), as the derivation assumes.
    // 60 dB isolation: the leakage's phase-noise residue (see the next test) far below the
    // decoded thermal noise, as the derivation assumes.
    let mut rf = RfParams { adc_full_scale_dbm: 10.0, leakage_isolation_db: 60.0, ..RfParams::default() };
    rf.impairments.adc_bits = 16;
    let one_hot = frames_of(FrameSchedule::OneHot, &rf, 8, "onehot");
    let hadamard = frames_of(FrameSchedule::Hadamard, &rf, 8, "hadamard");
    for f in one_hot.iter().chain(&hadamard) {
        assert_eq!(f.header.stamp.flags & FLAG_ADC_CLIPPED, 0, "frame {} clipped", f.header.stamp.sequence);
    }

    let Decoding::Coded { tx_codes, rx_codes } = FrameSchedule::Hadamard.decoding() else {
        panic!("the Hadamard schedule is coded")
    };
    let predicted = coded_snr_gain_db(&tx_codes, &rx_codes);
    let (snr_one_hot, snr_hadamard) = (peak_to_noise_db(&one_hot), peak_to_noise_db(&hadamard));
    let measured = snr_hadamard - snr_one_hot;
    eprintln!(
        "one-hot {snr_one_hot:.2} dB, Hadamard {snr_hadamard:.2} dB: gain {measured:.2} dB, derived {predicted:.2} dB"
    );
    assert!((measured - predicted).abs() <= 1.5, "gain {measured:.2} dB, derived {predicted:.2} dB");

    // The decoded frame puts the target in its cell.
    for f in &hadamard {
        let c = f.strongest_beyond(1.5);
        assert!((c.range_m - TARGET_RANGE_M).abs() <= 0.13, "range {:.3} m", c.range_m);
        assert!(c.azimuth_deg.abs() <= 1.0 && c.elevation_deg.abs() <= 1.0, "{c:?}");
        assert!(f.is_local_maximum(&c), "{c:?}");
    }
}

#[test]
fn hadamard_leakage_clips_the_default_adc_full_scale_where_one_hot_does_not() {
    let rf = RfParams::default();
    let one_hot = frames_of(FrameSchedule::OneHot, &rf, 2, "onehot-clip");
    let hadamard = frames_of(FrameSchedule::Hadamard, &rf, 2, "hadamard-clip");
    assert!(
        one_hot.iter().all(|f| f.header.stamp.flags & FLAG_ADC_CLIPPED == 0),
        "one-hot: -32 dBm of leakage per symbol"
    );
    assert!(
        hadamard.iter().all(|f| f.header.stamp.flags & FLAG_ADC_CLIPPED != 0),
        "Hadamard: about -8 dBm of leakage against the -15 dBm full scale"
    );
}

#[test]
fn the_schedule_key_accepts_hadamard() {
    let config = DaemonConfig::from_toml_str("[sensing]\nschedule = \"hadamard\"\n").unwrap();
    assert_eq!(config.sensing.schedule, FrameSchedule::Hadamard);
}

#[test]
fn at_the_default_isolation_the_gain_holds_with_the_exact_sent_x() {
    // 40 dB isolation: the coded symbols carry the leakage of all 256 pairs. Dividing by the
    // X(k) the int16 burst really sends (dsp/src/tx.rs) keeps the DAC's rounding, 86 dB down, out of
    // the decoded pairs (with the ideal symbols it capped the gain at 3.7 dB). What remains
    // is the shared LO's phase noise on the 10-80 ps leakage paths, phi(t - tau) - phi(t).
    let mut rf = RfParams { adc_full_scale_dbm: 10.0, ..RfParams::default() };
    rf.impairments.adc_bits = 16;
    let gain = |rf: &RfParams, tag: &str| {
        let one_hot = frames_of(FrameSchedule::OneHot, rf, 8, &format!("{tag}-onehot"));
        let hadamard = frames_of(FrameSchedule::Hadamard, rf, 8, &format!("{tag}-hadamard"));
        peak_to_noise_db(&hadamard) - peak_to_noise_db(&one_hot)
    };
    let with_phase_noise = gain(&rf, "pn");
    rf.impairments.phase_noise.enabled = false;
    let without = gain(&rf, "nopn");
    eprintln!("Hadamard gain at 40 dB isolation: {with_phase_noise:.2} dB with phase noise, {without:.2} dB without");
    let Decoding::Coded { tx_codes, rx_codes } = FrameSchedule::Hadamard.decoding() else { unreachable!() };
    let predicted = coded_snr_gain_db(&tx_codes, &rx_codes);
    assert!((without - predicted).abs() <= 1.5, "without phase noise: {without:.2} dB, derived {predicted:.2} dB");
    assert!(with_phase_noise >= predicted - 2.5, "with phase noise: {with_phase_noise:.2} dB");
}
