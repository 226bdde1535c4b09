//! The simulator against theory, measured through the whole daemon: the peak-to-noise ratio of
//! a point target follows the radar equation (with the range window's losses) at 2, 5 and 10 m.

use std::time::Duration;

use rascene_dsp::link_budget::predicted_peak_snr_db;
use rascene_dsp::window::RangeWindow;
use rascene_hwsim::RfParams;
use rascene_tests::{radio_link, start_sim_daemon, test_config, FrameSubscriber};
use rascened::daemon::RunLimits;

/// Measured minus predicted peak-to-noise ratio, dB, of a 0 dBsm point on boresight at `range_m`.
fn snr_error_db(range_m: f64) -> (f64, f64) {
    let mut config = test_config(&format!("snr{range_m}"));
    config.grid.range_max_m = 12.0;
    let scene = rascene_tests::point_scene(&[([0.0, range_m, 0.0], 0.0)]);
    let sim = start_sim_daemon(config.clone(), scene, RunLimits::default());
    let frames = FrameSubscriber::open(&config.publish.service_prefix).receive(12, Duration::from_secs(60));
    drop(sim);
    let (mut peak, mut noise) = (0.0f64, 0.0f64);
    for f in &frames {
        let c = f.strongest_near(range_m, 0.0, 0.0, (0.2, 1.0, 1.0));
        peak += (c.value as f64).powi(2);
        noise += f.noise_power(1.5, &c, (1.5, 180.0, 180.0));
    }
    let measured = 10.0 * ((peak - noise) / noise).log10();
    let predicted = predicted_peak_snr_db(
        &config.numerology,
        &radio_link(&RfParams::default(), 0.0),
        RangeWindow::Hann,
        256,
        0.0,
        range_m,
    );
    (measured, predicted)
}

#[test]
fn point_target_snr_follows_the_radar_equation_at_2_5_and_10_m() {
    for range_m in [2.0, 5.0, 10.0] {
        let (measured, predicted) = snr_error_db(range_m);
        eprintln!("{range_m} m: measured {measured:.2} dB, radar equation {predicted:.2} dB");
        assert!(
            (measured - predicted).abs() <= 1.5,
            "{range_m} m: measured {measured:.2} dB, predicted {predicted:.2} dB"
        );
    }
}

/// The strongest cell near a 10 dBsm point at 3 m, azimuth 20 deg, with an impairment preset.
fn peak_with(preset: rascene_hwsim::ImpairmentPreset) -> rascene_tests::Cell {
    let mut config = test_config("preset");
    config.sim.impairments_preset = Some(preset);
    let scene = rascene_tests::point_scene(&[(rascene_tests::at(3.0, 20.0, 0.0), 10.0)]);
    let sim = start_sim_daemon(config.clone(), scene, RunLimits::default());
    let frames = FrameSubscriber::open(&config.publish.service_prefix).receive(3, Duration::from_secs(60));
    drop(sim);
    // The uncalibrated board's 3.3 ns Tx->Rx offset moves the echo 0.49 m out: search beyond it.
    frames[2].strongest_near(3.3, 0.0, 0.0, (0.6, 60.0, 30.0))
}

#[test]
fn the_uncalibrated_board_degrades_the_angle_peak() {
    let ideal = peak_with(rascene_hwsim::ImpairmentPreset::None);
    let calibrated = peak_with(rascene_hwsim::ImpairmentPreset::Calibrated);
    let uncalibrated = peak_with(rascene_hwsim::ImpairmentPreset::Uncalibrated);
    let loss_db = |c: &rascene_tests::Cell| 20.0 * (ideal.value / c.value).log10();
    eprintln!(
        "peak loss: calibrated {:.2} dB at {:.1} deg, uncalibrated {:.2} dB at {:.1} deg, {:.2} m",
        loss_db(&calibrated),
        calibrated.azimuth_deg,
        loss_db(&uncalibrated),
        uncalibrated.azimuth_deg,
        uncalibrated.range_m
    );
    assert!((ideal.azimuth_deg - 20.0).abs() <= 1.0 && (ideal.range_m - 3.0).abs() <= 0.13, "{ideal:?}");
    assert!(loss_db(&calibrated).abs() < 1.0, "small element errors cost little: {:.2} dB", loss_db(&calibrated));
    assert!(loss_db(&uncalibrated) > 10.0, "random element phases defocus the array: {:.2} dB", loss_db(&uncalibrated));
}
