//! Calibration on the simulated board with the "uncalibrated" preset (uniformly random element
//! phases, 0.5 dB element gains, a 3.3 ns Tx->Rx delay, IQ imbalance, DC offsets): the
//! background of an anechoic scene and a corner reflector at 2.5 m measured as
//! `rascened calibrate` does, then a point target compared with the ideal board's result.

use std::path::Path;
use std::time::Duration;

use rascene_driver::BoardConfig;
use rascene_dsp::grid::Grid;
use rascene_dsp::pipeline::Pipeline;
use rascene_dsp::tx::SensingWaveform;
use rascene_hwsim::{ImpairmentPreset, Scene};
use rascene_proto::calibration::CalibrationTable;
use rascene_proto::schedule::FrameSchedule;
use rascene_tests::processes::{binary, ScratchDir};
use rascene_tests::{at, point_scene, test_config, FrameSubscriber};
use rascened::board::sim::open_sim_board;
use rascened::calibration::{self, CalibrationStep};
use rascened::config::DaemonConfig;
use rascened::daemon::RunLimits;

fn scene_file(name: &str) -> Scene {
    Scene::from_path(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../hwsim/scenes").join(name)).expect("scene")
}

fn config(preset: ImpairmentPreset) -> DaemonConfig {
    let mut config = test_config("calibration");
    config.sim.impairments_preset = Some(preset);
    config
}

/// One Rx burst of `scene` on the board of `config` (the same seed: the same board).
fn burst(config: &DaemonConfig, scene: Scene) -> Vec<u8> {
    let (setup, _sim) = open_sim_board(config, scene).expect("board");
    let mut board = setup.board;
    let n = &config.numerology;
    board
        .configure(&BoardConfig {
            numerology: n.clone(),
            schedule: FrameSchedule::OneHot,
            watchdog_timeout: Duration::from_millis(500),
            comm_beam: None,
        })
        .unwrap();
    SensingWaveform::fill_pattern(n).write_burst(n, board.tx_samples_mut());
    let mut buffers = setup.rx_buffers;
    board.arm(buffers.pop().unwrap()).unwrap();
    board.start(true).unwrap();
    let frame = board.wait_frame(Duration::from_secs(10)).expect("frame");
    assert_eq!(frame.info.clipped_samples, 0, "the ADC clipped");
    frame.buffer.as_slice()[..n.frame_samples() * 4].to_vec()
}

fn radio_frame(config: &DaemonConfig, rx: &[u8], calibration: Option<&CalibrationTable>) -> (Grid, Vec<f32>) {
    let n = &config.numerology;
    let grid = config.grid.resolve(n).unwrap();
    let waveform = SensingWaveform::fill_pattern(n);
    let mut pipeline = Pipeline::new(
        n,
        FrameSchedule::OneHot,
        &config.geometry(),
        &waveform,
        config.sensing.window,
        grid.clone(),
        calibration,
    );
    let mut out = vec![std::mem::MaybeUninit::new(0.0f32); pipeline.cells()];
    pipeline.process(rx, &mut out);
    // SAFETY: initialised above and written by `process`; MaybeUninit<f32> has f32's layout.
    (grid, out.into_iter().map(|c| unsafe { c.assume_init() }).collect())
}

/// The strongest cell beyond `min_range_m`: its magnitude and its range, azimuth and elevation,
/// each refined by a parabola through the cell and its neighbours.
struct Peak {
    magnitude: f64,
    range_m: f64,
    azimuth_deg: f64,
    elevation_deg: f64,
}

fn peak(grid: &Grid, cells: &[f32], min_range_m: f64) -> Peak {
    let index = |r: usize, e: usize, a: usize| (r * grid.n_elevation + e) * grid.n_azimuth + a;
    let first = ((min_range_m - grid.range_start_m()) / grid.range_step_m).ceil() as usize;
    let (mut best, mut at) = (0.0f32, (0, 0, 0));
    for r in first..grid.n_range {
        for e in 1..grid.n_elevation - 1 {
            for a in 1..grid.n_azimuth - 1 {
                if cells[index(r, e, a)] > best {
                    best = cells[index(r, e, a)];
                    at = (r, e, a);
                }
            }
        }
    }
    let (r, e, a) = at;
    let parabola = |before: f32, after: f32| {
        let (b, c, d) = (before as f64, best as f64, after as f64);
        0.5 * (b - d) / (b - 2.0 * c + d)
    };
    Peak {
        magnitude: best as f64,
        range_m: grid.range_start_m()
            + (r as f64 + parabola(cells[index(r - 1, e, a)], cells[index(r + 1, e, a)])) * grid.range_step_m,
        azimuth_deg: grid.azimuth_deg(a)
            + parabola(cells[index(r, e, a - 1)], cells[index(r, e, a + 1)]) * grid.azimuth_step_deg,
        elevation_deg: grid.elevation_deg(e)
            + parabola(cells[index(r, e - 1, a)], cells[index(r, e + 1, a)]) * grid.elevation_step_deg,
    }
}

fn db(ratio: f64) -> f64 {
    20.0 * ratio.log10()
}

/// Mean power of the cells in range bins [from, to).
fn mean_power(grid: &Grid, cells: &[f32], bins: std::ops::Range<usize>) -> f64 {
    let per_bin = grid.angles();
    let slice = &cells[bins.start * per_bin..bins.end * per_bin];
    slice.iter().map(|&c| (c as f64).powi(2)).sum::<f64>() / slice.len() as f64
}

#[test]
fn calibration_restores_the_ideal_boards_target() {
    let scratch = ScratchDir::new("calibration-physics");
    let file = scratch.path().join("calibration.bin");
    let uncalibrated = config(ImpairmentPreset::Uncalibrated);
    let (setup, _) = open_sim_board(&uncalibrated, scene_file("anechoic.toml")).unwrap();
    let background = calibration::run(&uncalibrated, setup, &CalibrationStep::Background, 40, None, &file).unwrap();
    assert!(background.has_background() && !background.has_pair_gains());
    let (setup, _) = open_sim_board(&uncalibrated, scene_file("calibration.toml")).unwrap();
    let reflector = CalibrationStep::Reflector { position_m: [0.0, 2.5, 0.0] };
    let table = calibration::run(&uncalibrated, setup, &reflector, 40, Some(&file), &file).unwrap();
    let table_from_file = CalibrationTable::load(&file, &uncalibrated.numerology).unwrap();
    assert_eq!(table_from_file, table);
    // The preset's Tx->Rx delay is 3.3 ns.
    assert!((table.tx_rx_delay_s - 3.3e-9).abs() < 0.02e-9, "delay {} ns", table.tx_rx_delay_s * 1e9);
    assert!(table.fit_residual_db < -20.0, "fit residual {} dB", table.fit_residual_db);

    let target = point_scene(&[(at(4.0, 20.0, 10.0), 10.0)]);
    let ideal_config = config(ImpairmentPreset::None);
    let (grid, ideal_cells) = radio_frame(&ideal_config, &burst(&ideal_config, target.clone()), None);
    let ideal = peak(&grid, &ideal_cells, 1.0);
    let rx = burst(&uncalibrated, target);
    let (_, raw_cells) = radio_frame(&uncalibrated, &rx, None);
    let raw = peak(&grid, &raw_cells, 1.0);
    let (_, calibrated_cells) = radio_frame(&uncalibrated, &rx, Some(&table));
    let calibrated = peak(&grid, &calibrated_cells, 1.0);
    let report = |name: &str, p: &Peak| {
        eprintln!(
            "{name:>12}: peak {:+6.2} dB vs ideal, range {:.3} m, azimuth {:+.2} deg, elevation {:+.2} deg \
             (errors {:+.3} m, {:+.2} deg, {:+.2} deg)",
            db(p.magnitude / ideal.magnitude),
            p.range_m,
            p.azimuth_deg,
            p.elevation_deg,
            p.range_m - ideal.range_m,
            p.azimuth_deg - ideal.azimuth_deg,
            p.elevation_deg - ideal.elevation_deg
        )
    };
    report("ideal", &ideal);
    report("uncalibrated", &raw);
    report("calibrated", &calibrated);
    // The test means something only if the impairments hurt.
    assert!(db(raw.magnitude / ideal.magnitude) < -3.0, "uncalibrated loss too small to test");
    assert!(db(calibrated.magnitude / ideal.magnitude).abs() <= 0.5, "calibrated peak vs ideal");
    assert!((calibrated.azimuth_deg - ideal.azimuth_deg).abs() <= 1.0, "azimuth");
    assert!((calibrated.elevation_deg - ideal.elevation_deg).abs() <= 1.0, "elevation");
    assert!((calibrated.range_m - ideal.range_m).abs() <= 0.05, "range (the 3.3 ns delay moves it 0.49 m)");

    // The leakage in a new empty frame: near range bins against the noise of the far ones.
    let near_over_noise = |config: &DaemonConfig, table: &CalibrationTable| {
        let empty = burst(config, scene_file("anechoic.toml"));
        let (_, before) = radio_frame(config, &empty, None);
        let (_, after) = radio_frame(config, &empty, Some(table));
        let noise = mean_power(&grid, &after, 40..grid.n_range);
        let ratio = |cells: &[f32]| 10.0 * (mean_power(&grid, cells, 0..8) / noise).log10();
        (ratio(&before), ratio(&after))
    };
    // The preset's die warms 10 K with a 300 s time constant and the leakage drifts with it
    // (element gains -0.03 dB/K, phases 0.3 deg/K): the new frame (t = 0) differs from the
    // background's mean (t = 2 s) by 0.07 K already.
    let (before, drifting) = near_over_noise(&uncalibrated, &table);
    eprintln!(
        "near range bins 0-7 over the noise: {before:.1} dB uncalibrated, {drifting:.2} dB calibrated (warming die)"
    );
    assert!(before > 30.0, "the leakage dominates the near bins without calibration");
    // At a settled temperature the background subtracts to the noise floor.
    let mut settled = uncalibrated.clone();
    settled.sim.impairments_preset = None;
    settled.sim.rf.impairments =
        rascene_hwsim::Impairments { temperature_rise_k: 0.0, ..ImpairmentPreset::Uncalibrated.impairments() };
    let (setup, _) = open_sim_board(&settled, scene_file("anechoic.toml")).unwrap();
    let background = calibration::run(&settled, setup, &CalibrationStep::Background, 40, None, &file).unwrap();
    let (_, residual) = near_over_noise(&settled, &background);
    eprintln!("near range bins 0-7 over the noise, settled die: {residual:.2} dB calibrated");
    // 40 frames of background add 1/40 of the noise power (+0.1 dB); the 8 bins' mean power
    // of one frame scatters by about +-0.3 dB (45 virtual elements: few independent cells).
    assert!(residual.abs() < 1.0, "leakage residual {residual:.2} dB over the noise");
}

#[test]
fn calibrate_command_writes_a_file_the_daemon_applies() {
    let scratch = ScratchDir::new("calibration-cli");
    let config_path = scratch.path().join("uncalibrated.toml");
    std::fs::write(
        &config_path,
        "[payload]\nenabled = false\n[sim]\nimpairments_preset = \"uncalibrated\"\npacing = \"fast\"\n",
    )
    .unwrap();
    let file = scratch.path().join("cal.bin");
    let scenes = Path::new(env!("CARGO_MANIFEST_DIR")).join("../hwsim/scenes");
    let run = |args: &[&str]| {
        let output = std::process::Command::new(binary("rascened")).args(args).output().expect("rascened runs");
        assert!(output.status.success(), "rascened {args:?}: {}", String::from_utf8_lossy(&output.stderr));
        String::from_utf8_lossy(&output.stderr).into_owned()
    };
    let (config_arg, file_arg) = (config_path.to_str().unwrap(), file.to_str().unwrap());
    let anechoic = scenes.join("anechoic.toml");
    let reflector_scene = scenes.join("calibration.toml");
    let common = ["--sim", "--config", config_arg];
    let frames = ["--calibration-frames", "10"];
    run(&[
        &common[..],
        &["--scene", anechoic.to_str().unwrap(), "calibrate"],
        &frames[..],
        &["background", "--output", file_arg],
    ]
    .concat());
    let log = run(&[
        &common[..],
        &["--scene", reflector_scene.to_str().unwrap(), "calibrate"],
        &frames[..],
        &["reflector", "--position", "0,2.5,0", "--background", file_arg, "--output", file_arg],
    ]
    .concat());
    assert!(log.contains("Tx->Rx delay 3.3"), "{log}");
    // A bad position is refused, naming the accepted form, and writes nothing.
    let refused = std::process::Command::new(binary("rascened"))
        .args(["--sim", "calibrate", "reflector", "--position", "0,2.5", "--output"])
        .arg(scratch.path().join("never.bin"))
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(
        String::from_utf8_lossy(&refused.stderr).contains("expected 3"),
        "{}",
        String::from_utf8_lossy(&refused.stderr)
    );
    assert!(!scratch.path().join("never.bin").exists());

    // The daemon loads it, sets header bit 1 and finds the target where the ideal board does.
    let mut config = DaemonConfig::from_path(&config_path).unwrap();
    config.publish.service_prefix = rascene_tests::unique_prefix("calibration-cli");
    config.sensing.calibration_file = Some(file.clone());
    let sim = rascene_tests::start_sim_daemon(
        config.clone(),
        point_scene(&[(at(4.0, 20.0, 10.0), 10.0)]),
        RunLimits::default(),
    );
    let frames = FrameSubscriber::open(&config.publish.service_prefix).receive(2, Duration::from_secs(60));
    sim.daemon.request_stop();
    sim.daemon.join().unwrap();
    let frame = frames.last().expect("frames");
    assert_ne!(frame.header.stamp.flags & rascene_proto::radio_frame::FLAG_CALIBRATED, 0, "calibrated bit");
    let cell = frame.strongest_beyond(1.0);
    assert!((cell.range_m - 4.0).abs() <= 0.1, "range {}", cell.range_m);
    assert!((cell.azimuth_deg - 20.0).abs() <= 1.0, "azimuth {}", cell.azimuth_deg);
    assert!((cell.elevation_deg - 10.0).abs() <= 1.0, "elevation {}", cell.elevation_deg);

    // A file of another numerology is refused at start, naming the field.
    let mut other = config;
    other.numerology.carrier_hz += 100e6;
    other.sim.impairments_preset = None;
    let (setup, _) = open_sim_board(&other, Scene::empty()).unwrap();
    let error =
        rascened::daemon::Daemon::start(&other, setup, RunLimits { max_frames: Some(1) }).err().expect("refused");
    assert!(error.to_string().contains("carrier_hz"), "{error}");
}

/// `calibration::run` must refuse, write nothing and say why.
fn assert_refused(result: Result<CalibrationTable, rascened::error::DaemonError>, file: &Path, reason: &str) {
    let error = result.expect_err("the calibration is refused").to_string();
    assert!(error.contains(reason), "the refusal names the reason ({reason}): {error}");
    assert!(!file.exists(), "no file written: {error}");
}

#[test]
fn calibration_refuses_rf_off_lost_frames_and_implausible_levels() {
    let scratch = ScratchDir::new("calibration-refusals");
    let file = scratch.path().join("calibration.bin");

    // The FPGA watchdog fires during the capture (a 1 ms watchdog, frames 100 ms apart): the
    // frames after it are noise only.
    let mut watchdog = config(ImpairmentPreset::None);
    watchdog.sim.pacing = rascened::board::sim::SimPacing::RealTime;
    watchdog.board.watchdog_timeout_ms = 1;
    let (setup, _sim) = open_sim_board(&watchdog, scene_file("anechoic.toml")).unwrap();
    assert_refused(calibration::run(&watchdog, setup, &CalibrationStep::Background, 5, None, &file), &file, "watchdog");

    // More frames lost to board faults than a capture of 10 may lose (1).
    let board = config(ImpairmentPreset::None);
    let (setup, sim) = open_sim_board(&board, scene_file("anechoic.toml")).unwrap();
    for _ in 0..3 {
        sim.inject(rascene_hwsim::Fault::RxDmaError { error: rascene_hwsim::DmaError::Slave });
    }
    assert_refused(calibration::run(&board, setup, &CalibrationStep::Background, 10, None, &file), &file, "lost");

    // The noise estimate the refusals rest on: with RF off the mean of 5 frames is noise with a
    // fifth of one frame's power.
    let (setup, _) = open_sim_board(&board, scene_file("anechoic.toml")).unwrap();
    let mut setup = setup;
    calibration::configure_one_hot(&board, &mut setup.board).unwrap();
    let noise = calibration::capture_on(&mut setup.board, &mut setup.rx_buffers, &board.numerology, 5, false).unwrap();
    let noise_power = noise.noise_power().unwrap();
    let mean = noise.mean();
    let valid = board.numerology.valid_subcarriers;
    let coherent = mean[..valid].iter().map(|h| h.norm_sqr()).sum::<f64>() / valid as f64;
    let ratio = coherent / noise_power[0];
    eprintln!("RF off, 5 frames: pair 0's mean has {ratio:.3} of one frame's noise power (expected 0.2)");
    assert!((ratio * 5.0 - 1.0).abs() < 0.2, "{ratio}");

    // A reflector step with no reflector in front of the array.
    let (setup, _) = open_sim_board(&board, scene_file("anechoic.toml")).unwrap();
    calibration::run(&board, setup, &CalibrationStep::Background, 10, None, &file).expect("a background");
    let base = scratch.path().join("background.bin");
    std::fs::rename(&file, &base).unwrap();
    let (setup, _) = open_sim_board(&board, scene_file("anechoic.toml")).unwrap();
    let reflector = CalibrationStep::Reflector { position_m: [0.0, 2.5, 0.0] };
    assert_refused(calibration::run(&board, setup, &reflector, 10, Some(&base), &file), &file, "over the noise");
}

/// `rascened calibrate` (background, then reflector) on the board of `config`, as the first
/// test does; the table it writes.
fn calibrate(config: &DaemonConfig, file: &Path) -> CalibrationTable {
    let (setup, _) = open_sim_board(config, scene_file("anechoic.toml")).unwrap();
    calibration::run(config, setup, &CalibrationStep::Background, 40, None, file).unwrap();
    let (setup, _) = open_sim_board(config, scene_file("calibration.toml")).unwrap();
    let reflector = CalibrationStep::Reflector { position_m: [0.0, 2.5, 0.0] };
    calibration::run(config, setup, &reflector, 40, Some(file), file).unwrap()
}

#[test]
fn calibration_brings_the_noise_floor_to_the_ideal_boards() {
    // The floor of a calibrated empty frame: thermal noise plus what the shared LO's phase noise
    // leaves of the 40 dB leakage, which no background removes (it differs every frame). The
    // realistic preset's 3.3 ns converter latency delays the received stream, phase noise
    // included, so it must not raise that residual (modelled between up- and down-conversion,
    // it did: +6.39 dB, against +0.29 dB now and +0.21 dB for the default preset, which has no
    // latency). The same seed gives every board the same thermal noise samples.
    let scratch = ScratchDir::new("calibration-floor");
    let floor_db = |preset: ImpairmentPreset| {
        let config = config(preset);
        let table = calibrate(&config, &scratch.path().join("calibration.bin"));
        let (grid, cells) = radio_frame(&config, &burst(&config, scene_file("anechoic.toml")), Some(&table));
        10.0 * mean_power(&grid, &cells, 40..grid.n_range).log10()
    };
    let ideal = floor_db(ImpairmentPreset::None);
    let calibrated = floor_db(ImpairmentPreset::Calibrated);
    let realistic = floor_db(ImpairmentPreset::Realistic);
    eprintln!(
        "noise floor after calibration vs the ideal board: default preset (no latency) {:+.2} dB, realistic \
         preset (3.3 ns latency) {:+.2} dB",
        calibrated - ideal,
        realistic - ideal
    );
    assert!((calibrated - ideal).abs() <= 0.5, "default preset's floor {:+.2} dB", calibrated - ideal);
    assert!((realistic - ideal).abs() <= 0.5, "realistic preset's floor {:+.2} dB", realistic - ideal);
}
