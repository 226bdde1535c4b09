//! End-to-end sensing on the simulated board: scene -> hwsim -> driver -> daemon -> iceoryx2
//! -> a subscriber, asserting where targets appear and how strong they are.

use std::time::{Duration, Instant};

use rascene_dsp::link_budget::{noise_power_from_median, predicted_peak_snr_db};
use rascene_dsp::window::RangeWindow;
use rascene_hwsim::{RfParams, Scene};
use rascene_proto::radio_frame::{FLAG_ADC_CLIPPED, FLAG_POSE_VALID, FLAG_SIMULATED, MAGIC, VERSION};
use rascene_tests::{at, point_scene, radio_link, start_sim_daemon, test_config, FrameSubscriber};
use rascened::board::sim::SimPacing;
use rascened::daemon::RunLimits;

const RECEIVE_TIMEOUT: Duration = Duration::from_secs(60);

#[test]
fn point_at_3m_appears_in_its_cell_with_correct_headers() {
    let config = test_config("point3m");
    let sim = start_sim_daemon(config.clone(), point_scene(&[(at(3.0, 20.0, 10.0), 0.0)]), RunLimits::default());
    let frames = FrameSubscriber::open(&config.publish.service_prefix).receive(6, RECEIVE_TIMEOUT);
    let period_ns = (1e9 / config.numerology.frame_rate_hz).round() as u64;
    for (i, f) in frames.iter().enumerate() {
        let h = &f.header;
        assert_eq!((h.magic, h.version), (MAGIC, VERSION));
        assert_eq!(h.stamp.flags & (FLAG_SIMULATED | FLAG_POSE_VALID), FLAG_SIMULATED | FLAG_POSE_VALID);
        assert_eq!(h.stamp.flags & FLAG_ADC_CLIPPED, 0, "the default scene does not clip");
        assert_eq!(h.dims, [82, 61, 121]);
        assert_eq!(h.number_of_elements as usize, f.cells.len());
        assert_eq!(f.cells.len(), 82 * 61 * 121);
        assert!((h.range_step_m - 0.121_98).abs() < 1e-4);
        assert_eq!((h.azimuth_start_deg, h.azimuth_step_deg), (-60.0, 1.0));
        assert_eq!((h.elevation_start_deg, h.elevation_step_deg), (-30.0, 1.0));
        assert!(h.peak >= *f.cells.iter().max_by(|a, b| a.total_cmp(b)).unwrap());
        if i > 0 {
            let prev = &frames[i - 1].header;
            assert!(h.stamp.sequence > prev.stamp.sequence);
            let frames_apart = h.stamp.sequence - prev.stamp.sequence;
            assert_eq!(
                h.stamp.hw_timestamp_ns - prev.stamp.hw_timestamp_ns,
                frames_apart * period_ns,
                "board clock spacing"
            );
        }
        let c = f.strongest_beyond(1.0);
        assert!(
            (c.range_m - 3.0).abs() <= h.range_step_m as f64,
            "frame {}: range {:.3} m",
            h.stamp.sequence,
            c.range_m
        );
        assert!((c.azimuth_deg - 20.0).abs() <= 2.0, "frame {}: azimuth {}", h.stamp.sequence, c.azimuth_deg);
        assert!((c.elevation_deg - 10.0).abs() <= 3.0, "frame {}: elevation {}", h.stamp.sequence, c.elevation_deg);
    }
    drop(sim.daemon);
    assert!(!sim.board.rf_on(), "RF is off once the daemon stops");
}

#[test]
fn two_points_at_4m_are_two_separate_maxima_of_similar_strength() {
    let config = test_config("two4m");
    let scene = point_scene(&[(at(4.0, -20.0, 0.0), 0.0), (at(4.0, 20.0, 0.0), 0.0)]);
    let sim = start_sim_daemon(config.clone(), scene, RunLimits::default());
    let frames = FrameSubscriber::open(&config.publish.service_prefix).receive(3, RECEIVE_TIMEOUT);
    for f in &frames {
        let noise = f.header.noise_floor;
        let peaks: Vec<_> = [-20.0, 20.0]
            .iter()
            .map(|&az| {
                let c = f.strongest_near(4.0, az, 0.0, (0.5, 6.0, 6.0));
                assert!(f.is_local_maximum(&c), "a local maximum near azimuth {az}: {c:?}");
                assert!((c.range_m - 4.0).abs() <= f.header.range_step_m as f64, "{c:?}");
                assert!((c.azimuth_deg - az).abs() <= 2.0, "{c:?}");
                assert!(c.elevation_deg.abs() <= 3.0, "{c:?}");
                assert!(c.value > 30.0 * noise, "{:.1} dB above the noise floor", 20.0 * (c.value / noise).log10());
                c
            })
            .collect();
        let ratio_db = 20.0 * (peaks[0].value / peaks[1].value).log10();
        assert!(ratio_db.abs() < 2.0, "the two peaks differ by {ratio_db:.2} dB");
        // Between the two, at the same range and elevation, the frame dips well below both.
        let middle = f.cell(peaks[0].r, peaks[0].e, (peaks[0].a + peaks[1].a) / 2);
        let dip_db = 20.0 * (peaks[0].value.min(peaks[1].value) / middle.value).log10();
        assert!(dip_db > 10.0, "dip between the peaks only {dip_db:.1} dB");
    }
    drop(sim);
}

#[test]
fn peak_to_noise_at_5m_matches_the_radar_equation() {
    let config = test_config("snr5m");
    let sim = start_sim_daemon(config.clone(), point_scene(&[([0.0, 5.0, 0.0], 0.0)]), RunLimits::default());
    let frames = FrameSubscriber::open(&config.publish.service_prefix).receive(16, RECEIVE_TIMEOUT);
    let mut peak_power = 0.0f64;
    let mut noise_power = 0.0f64;
    for f in &frames {
        let c = f.strongest_near(5.0, 0.0, 0.0, (0.2, 1.0, 1.0));
        peak_power += (c.value as f64).powi(2);
        noise_power += noise_power_from_median(f.header.noise_floor as f64);
    }
    let measured_db = 10.0 * ((peak_power - noise_power) / noise_power).log10();
    let predicted_db = predicted_peak_snr_db(
        &config.numerology,
        &radio_link(&RfParams::default(), 0.0),
        RangeWindow::Hann,
        256,
        0.0,
        5.0,
    );
    eprintln!("peak-to-noise at 5 m: measured {measured_db:.2} dB, radar equation {predicted_db:.2} dB");
    assert!((measured_db - predicted_db).abs() <= 3.0, "measured {measured_db:.2} dB, predicted {predicted_db:.2} dB");
    drop(sim);
}

#[test]
fn a_stalled_subscriber_does_not_hold_the_daemon_back() {
    let config = test_config("stall");
    let sim = start_sim_daemon(config.clone(), point_scene(&[(at(3.0, 0.0, 0.0), 0.0)]), RunLimits::default());
    let stalled = FrameSubscriber::open(&config.publish.service_prefix);
    let start = Instant::now();
    while sim.daemon.stats().snapshot().frames_published < 30 {
        assert!(start.elapsed() < RECEIVE_TIMEOUT, "the daemon stopped publishing");
        std::thread::sleep(Duration::from_millis(10));
    }
    // 30 frames published past a subscriber buffer of 4 that is never read: publishing did not wait.
    assert_eq!(sim.daemon.stats().snapshot().publish_errors, 0);
    // The stalled subscriber holds only its newest frames (safe overflow), not 30.
    let held = stalled.receive(1, Duration::from_secs(1));
    assert!(
        held[0].header.stamp.sequence >= 20,
        "oldest frames were overwritten, got sequence {}",
        held[0].header.stamp.sequence
    );
    drop(sim);
}

#[test]
fn real_time_pacing_follows_the_board_frame_trigger() {
    let mut config = test_config("pacing");
    config.sim.pacing = SimPacing::RealTime;
    let sim = start_sim_daemon(config.clone(), Scene::empty(), RunLimits::default());
    let subscriber = FrameSubscriber::open(&config.publish.service_prefix);
    let first = subscriber.receive(1, RECEIVE_TIMEOUT);
    let started = Instant::now();
    let rest = subscriber.receive(10, RECEIVE_TIMEOUT);
    let elapsed = started.elapsed().as_secs_f64();
    let frames = (rest[9].header.stamp.sequence - first[0].header.stamp.sequence) as f64;
    // Wall-clock pacing is only loosely checked (this is a shared CI machine); the board clock exactly.
    assert!((elapsed / frames - 0.1).abs() < 0.03, "{elapsed:.3} s for {frames} frames");
    let spacing = rest[9].header.stamp.hw_timestamp_ns - first[0].header.stamp.hw_timestamp_ns;
    assert_eq!(spacing, frames as u64 * 100_000_000);
    drop(sim);
}

#[test]
fn frame_limit_stops_the_daemon_cleanly() {
    let config = test_config("limit");
    let sim = start_sim_daemon(config, point_scene(&[(at(2.0, 0.0, 0.0), 0.0)]), RunLimits { max_frames: Some(5) });
    let start = Instant::now();
    while !sim.daemon.finished() {
        assert!(start.elapsed() < RECEIVE_TIMEOUT);
        std::thread::sleep(Duration::from_millis(10));
    }
    let published = sim.daemon.stats().snapshot().frames_published;
    assert_eq!(published, 5);
    let board = sim.board.clone();
    sim.daemon.join().expect("clean stop");
    assert!(!board.rf_on());
}

#[test]
fn adc_clipping_sets_header_bit_2() {
    let mut config = test_config("clip");
    // A full scale just above the thermal noise: the leakage (-32 dBm) drives the ADC into its limits.
    config.sim.rf.adc_full_scale_dbm = -50.0;
    let sim = start_sim_daemon(config.clone(), point_scene(&[(at(3.0, 0.0, 0.0), 0.0)]), RunLimits::default());
    let frames = FrameSubscriber::open(&config.publish.service_prefix).receive(3, RECEIVE_TIMEOUT);
    for f in &frames {
        assert_ne!(
            f.header.stamp.flags & FLAG_ADC_CLIPPED,
            0,
            "frame {} clipped but is not flagged",
            f.header.stamp.sequence
        );
    }
    assert!(sim.daemon.stats().snapshot().driver.clipped_frames >= 3);
}

/// Frames over which the noise floor's bias is measured.
const NOISE_FLOOR_FRAMES: usize = 16;

#[test]
fn the_noise_floor_is_the_noise_and_not_the_leakage() {
    // Only noise and the Tx->Rx leakage (no background calibration): the true noise is the mean
    // cell power beyond 3 m, where the leakage's range skirt is 90 dB and more down. (Over all
    // cells, as before, the median read 0.7-1.4 dB high.)
    let config = test_config("noisefloor");
    let sim = start_sim_daemon(config.clone(), Scene::empty(), RunLimits::default());
    let frames = FrameSubscriber::open(&config.publish.service_prefix).receive(NOISE_FLOOR_FRAMES, RECEIVE_TIMEOUT);
    drop(sim);
    let (mut estimated, mut true_noise, mut over_all_cells) = (0.0, 0.0, 0.0);
    for f in &frames {
        let (n_r, angles) = (f.header.dims[0] as usize, (f.header.dims[1] * f.header.dims[2]) as usize);
        let first = (0..n_r).find(|&r| f.header.range_m(r) >= 3.0).unwrap();
        let far = &f.cells[first * angles..n_r * angles];
        let noise_power = far.iter().map(|&c| (c as f64).powi(2)).sum::<f64>() / far.len() as f64;
        let estimate = noise_power_from_median(f.header.noise_floor as f64);
        let error_db = 10.0 * (estimate / noise_power).log10();
        // One frame's field has some 45 degrees of freedom per range ring (the virtual
        // elements): its estimates scatter by about 0.15 dB.
        assert!(
            error_db.abs() <= 0.6,
            "frame {}: noise floor {error_db:+.2} dB from the noise",
            f.header.stamp.sequence
        );
        (estimated, true_noise) = (estimated + estimate, true_noise + noise_power);
        let mut all = f.cells.clone();
        let mid = all.len() / 2;
        over_all_cells += noise_power_from_median(*all.select_nth_unstable_by(mid, f32::total_cmp).1 as f64);
    }
    let bias_db = 10.0 * (estimated / true_noise).log10();
    let all_cells_db = 10.0 * (over_all_cells / true_noise).log10();
    eprintln!(
        "noise floor {bias_db:+.3} dB from the noise over {NOISE_FLOOR_FRAMES} frames (the median of all cells: \
         {all_cells_db:+.2} dB)"
    );
    assert!(bias_db.abs() <= 0.3, "noise floor {bias_db:+.2} dB from the noise over {NOISE_FLOOR_FRAMES} frames");
}
