//! Every published frame is what its header says, on a loaded machine and through board faults:
//! the sensor moves 5 cm per frame, so a header of the neighbouring frame (counter, timestamp
//! and the pose looked up with them) puts the target 5 cm from where its samples show it.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use rascene_hwsim::{DmaError, Fault, Scene};
use rascene_proto::radio_frame::{FLAGS_NOT_A_MEASUREMENT, FLAG_POSE_VALID, FLAG_RF_OFF};
use rascene_tests::{start_sim_daemon, test_config, FrameSubscriber, ReceivedFrame};
use rascened::daemon::RunLimits;

/// Frame rate and sensor speed: 5 cm of motion per frame.
const FRAME_RATE_HZ: f64 = 20.0;
const SPEED_M_S: f64 = 1.0;
/// The sensor runs back and forth along boresight between these y, m; the target sits beyond.
const LEG_M: (f64, f64) = (0.0, 1.5);
const TARGET_Y_M: f64 = 4.5;
const FRAMES: usize = 500;
const FAULT_EVERY_FRAMES: usize = 8;

/// Busy loops in other processes, one per core, for the lifetime of the value.
struct CpuHog(Vec<Child>);

impl CpuHog {
    fn on_every_core() -> CpuHog {
        let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
        let hogs = (0..cores)
            .map(|_| {
                // Niced, as on the device (where the daemon runs SCHED_FIFO): the hogs take
                // every idle cycle and the caches, not the daemon's share. Bounded: each ends with
                // this process, even one killed before its drop.
                Command::new("nice")
                    .args(["-n", "19", "sh", "-c", "while kill -0 $PPID 2>/dev/null; do :; done"])
                    .stdout(Stdio::null())
                    .spawn()
                    .expect("a CPU hog process")
            })
            .collect();
        CpuHog(hogs)
    }
}

impl Drop for CpuHog {
    fn drop(&mut self) {
        for child in &mut self.0 {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

fn back_and_forth_scene() -> Scene {
    let leg_s = (LEG_M.1 - LEG_M.0) / SPEED_M_S;
    let mut text = format!("[[point]]\nposition_m = [0.0, {TARGET_Y_M:?}, 0.0]\nrcs_dbsm = 20.0\n\n[trajectory]\n");
    for k in 0..200 {
        let y = if k % 2 == 0 { LEG_M.0 } else { LEG_M.1 };
        text += &format!("[[trajectory.waypoint]]\ntime_s = {:?}\nposition_m = [0.0, {y:?}, 0.0]\n", k as f64 * leg_s);
    }
    Scene::from_toml_str(&text).expect("scene")
}

/// The target's range in `frame`: the strongest cell beyond 2 m on boresight, refined by a
/// parabola through it and its range neighbours.
fn measured_range_m(frame: &ReceivedFrame) -> f64 {
    let peak = frame.strongest_beyond(2.0);
    let h = &frame.header;
    let (r, e, a) = (peak.r, peak.e, peak.a);
    let value = |r: usize| frame.cells[h.index(r, e, a)] as f64;
    let (before, centre, after) = (value(r - 1), value(r), value(r + 1));
    let offset = 0.5 * (before - after) / (before - 2.0 * centre + after);
    h.range_start_m as f64 + (r as f64 + offset) * h.range_step_m as f64
}

#[test]
fn every_published_frame_is_labelled_with_its_own_counter_timestamp_and_pose_under_load_and_faults() {
    let mut config = test_config("integrity");
    config.numerology.frame_rate_hz = FRAME_RATE_HZ;
    config.payload.enabled = false;
    // Range cells of 3 cm (4x zero padding) and a grid around boresight only: the refined peak
    // is accurate to millimetres, far inside the 5 cm of a mislabelled frame.
    config.grid.range_zero_padding = 4;
    config.grid.range_min_m = 1.0;
    config.grid.range_max_m = 6.0;
    (config.grid.azimuth_min_deg, config.grid.azimuth_max_deg) = (-10.0, 10.0);
    (config.grid.elevation_min_deg, config.grid.elevation_max_deg) = (-10.0, 10.0);
    config.outputs.points.enabled = false;
    let hog = CpuHog::on_every_core();
    let sim = start_sim_daemon(config.clone(), back_and_forth_scene(), RunLimits::default());
    let subscriber = FrameSubscriber::open(&config.publish.service_prefix);
    let faults = [
        Fault::RxDmaError { error: DmaError::Internal },
        Fault::TxDmaError { error: DmaError::Slave },
        Fault::MissingTlast,
        Fault::ShortTransfer { bytes: 4096 },
        Fault::MissedInterrupts { count: 2 },
        Fault::RxDmaError { error: DmaError::Decode },
    ];
    let (mut frames, mut injected) = (Vec::new(), 0usize);
    let deadline = Instant::now() + Duration::from_secs(600);
    while frames.len() < FRAMES {
        assert!(Instant::now() < deadline, "{} frames within 600 s", frames.len());
        assert!(
            !sim.daemon.finished(),
            "the daemon stopped after {} frames: {:?}",
            frames.len(),
            sim.daemon.stats().snapshot()
        );
        let received = subscriber.receive_available();
        if received.is_empty() {
            std::thread::sleep(Duration::from_millis(1));
        }
        for frame in received {
            frames.push(frame);
            if frames.len() % 50 == 0 {
                eprintln!("{} frames, {injected} faults, {:?}", frames.len(), sim.daemon.stats().snapshot().driver);
            }
            if frames.len() % FAULT_EVERY_FRAMES == 0 {
                sim.board.inject(faults[injected % faults.len()]);
                injected += 1;
            }
        }
    }
    let stats = sim.daemon.stats().snapshot();
    sim.daemon.request_stop();
    drop(hog);

    let (mut worst_m, mut worst_sequence) = (0.0f64, 0);
    for pair in frames.windows(2) {
        assert!(
            pair[1].header.stamp.sequence > pair[0].header.stamp.sequence,
            "sequence {} after {}: not strictly increasing",
            pair[1].header.stamp.sequence,
            pair[0].header.stamp.sequence
        );
    }
    let mut rf_off = 0usize;
    for frame in &frames {
        let h = &frame.header;
        assert_ne!(h.stamp.flags & FLAG_POSE_VALID, 0, "frame {}: the simulator knows every pose", h.stamp.sequence);
        assert!(h.peak > 0.0, "frame {}: an empty frame", h.stamp.sequence);
        let target = frame.strongest_beyond(2.0).value;
        if h.stamp.flags & FLAGS_NOT_A_MEASUREMENT != 0 {
            // A stalled daemon let the FPGA watchdog turn RF off: flagged, and truly no echo.
            assert_eq!(
                h.stamp.flags & FLAGS_NOT_A_MEASUREMENT,
                FLAG_RF_OFF,
                "frame {}: flags {:#x}",
                h.stamp.sequence,
                h.stamp.flags
            );
            assert!(target < 10.0 * h.noise_floor, "frame {} is flagged RF off but shows an echo", h.stamp.sequence);
            rf_off += 1;
            continue;
        }
        assert!(target > 100.0 * h.noise_floor, "frame {}: a measurement without its target", h.stamp.sequence);
        let truth_m = TARGET_Y_M - h.stamp.position_m[1];
        let error_m = (measured_range_m(frame) - truth_m).abs();
        if error_m > worst_m {
            (worst_m, worst_sequence) = (error_m, h.stamp.sequence);
        }
    }
    let span = frames.last().unwrap().header.stamp.sequence - frames[0].header.stamp.sequence + 1;
    eprintln!(
        "{} frames ({span} frame starts, {injected} faults injected, {rf_off} flagged RF off; driver {:?}): worst \
         target error {:.2} mm (frame {worst_sequence})",
        frames.len(),
        stats.driver,
        worst_m * 1e3
    );
    assert!(injected >= 50, "{injected} faults");
    assert!(rf_off * 10 < frames.len(), "{rf_off} of {} frames with RF off", frames.len());
    assert!(worst_m < 0.01, "frame {worst_sequence}: the target is {:.1} mm from its header's pose", worst_m * 1e3);
}
