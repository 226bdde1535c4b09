//! `<prefix>/cir` through the running daemon: every pair's CIR, matched by sequence to the radio
//! frame it was beamformed into.

use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use rascene_proto::cir::{CirHeader, CIR_SERVICE, MAGIC, VERSION};
use rascene_proto::geometry::direction;
use rascene_proto::ipc::{consumer_node, subscribe, SampleSubscriber};
use rascene_proto::radio_frame::FLAG_SIMULATED;
use rascene_proto::Complex64;
use rascene_tests::{at, point_scene, start_sim_daemon, test_config, FrameSubscriber, ReceivedFrame};
use rascened::daemon::RunLimits;

#[test]
fn published_pair_cirs_beamform_to_the_radio_frame() {
    let mut config = test_config("cir");
    config.outputs.cir.enabled = true;
    let target = at(3.0, 20.0, 10.0);
    let sim = start_sim_daemon(config.clone(), point_scene(&[(target, 10.0)]), RunLimits::default());
    let prefix = &config.publish.service_prefix;
    let frames = FrameSubscriber::open(prefix);
    let node = consumer_node(SignalHandlingMode::Disabled).unwrap();
    let cirs: SampleSubscriber<f32, CirHeader> = subscribe(&node, prefix, CIR_SERVICE).unwrap().expect("cir service");

    // Collect both streams until one sequence is in each.
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut radio: Vec<ReceivedFrame> = Vec::new();
    let mut received: Vec<(CirHeader, Vec<f32>)> = Vec::new();
    let matched = loop {
        assert!(Instant::now() < deadline, "no radio frame and CIR sample of the same sequence");
        radio.extend(frames.receive(1, Duration::from_secs(20)));
        while let Some(sample) = cirs.receive().unwrap() {
            received.push((*sample.user_header(), sample.payload().to_vec()));
        }
        if let Some(pair) = radio.iter().find_map(|f| {
            received
                .iter()
                .find(|(h, _)| h.stamp.sequence == f.header.stamp.sequence)
                .map(|c| (f.header.stamp.sequence, c.clone()))
        }) {
            break pair;
        }
    };
    sim.daemon.request_stop();
    sim.daemon.join().unwrap();
    let (sequence, (header, payload)) = matched;
    let frame = radio.iter().find(|f| f.header.stamp.sequence == sequence).unwrap();
    assert_eq!((header.magic, header.version), (MAGIC, VERSION));
    let grid = config.grid.resolve(&config.numerology).unwrap();
    assert_eq!(header.dims, [256, grid.n_range as u32]);
    assert_eq!(payload.len(), 2 * 256 * grid.n_range);
    assert_eq!((header.schedule, header.valid_subcarriers), (0, 900));
    assert_eq!(header.stamp.flags, frame.header.stamp.flags);
    assert_ne!(header.stamp.flags & FLAG_SIMULATED, 0);
    assert_eq!(header.range_step_m, frame.header.range_step_m);

    // Every pair sees the target in the 3 m range bin (beyond the leakage's near bins).
    let h = |pair: usize, r: usize| {
        let i = header.index(pair, r);
        Complex64::new(payload[i] as f64, payload[i + 1] as f64)
    };
    let target_bin = ((3.0 - header.range_start_m as f64) / header.range_step_m as f64).round() as usize;
    let first = (1.0 / header.range_step_m as f64).ceil() as usize;
    for pair in 0..256 {
        let strongest = (first..grid.n_range).max_by(|&a, &b| h(pair, a).norm().total_cmp(&h(pair, b).norm())).unwrap();
        assert!(strongest.abs_diff(target_bin) <= 1, "pair {pair}: strongest bin {strongest}, target bin {target_bin}");
    }

    // Eq. (3) on the published CIRs reproduces the radio frame's strongest cell.
    let cell = frame.strongest_beyond(1.0);
    assert!((cell.azimuth_deg - 20.0).abs() <= 1.0 && (cell.elevation_deg - 10.0).abs() <= 1.0, "{cell:?}");
    let geometry = config.geometry();
    let k = 2.0 * std::f64::consts::PI / config.numerology.wavelength_m();
    let u = direction(cell.azimuth_deg.to_radians(), cell.elevation_deg.to_radians());
    let mut sum = Complex64::new(0.0, 0.0);
    for pair in 0..256 {
        let (pt, pr) = (geometry.tx_elements_m[pair / 16], geometry.rx_elements_m[pair % 16]);
        let phase = -k * (0..3).map(|c| u[c] * (pt[c] + pr[c])).sum::<f64>();
        sum += Complex64::from_polar(1.0, phase) * h(pair, cell.r);
    }
    let relative = (sum.norm() - cell.value as f64).abs() / cell.value as f64;
    assert!(relative <= 1e-4, "beamformed CIRs {:.6e} vs radio frame {:.6e}", sum.norm(), cell.value);
}
