//! Counters shared between the real-time threads and the status reporting.
//! The real-time threads only do relaxed atomic stores and one uncontended lock per frame.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::Relaxed};
use std::sync::Mutex;

use hdrhistogram::Histogram;
use rascene_driver::{ClockMapSummary, DriverCounters};

use crate::system_clock::SystemClockState;

/// Latencies kept for the percentiles of the status line.
const LATENCY_WINDOW: usize = 128;

pub struct Stats {
    pub frames_published: AtomicU64,
    /// Frames the acquisition dropped because processing still held every Rx buffer.
    pub dropped_processing_behind: AtomicU64,
    /// Frames missing from the board's sequence (counter gaps) that the acquisition did not drop
    /// itself: lost to board faults, or frame starts the board skipped. Disjoint from
    /// `dropped_processing_behind`: the two sum to the frames not published.
    pub lost_in_sequence: AtomicU64,
    pub publish_errors: AtomicU64,
    pub rf_on: AtomicBool,
    pub rf_reenabled: AtomicU64,
    /// Set when poses come from `<prefix>/pose` (the status line then reports them).
    pub pose_service: AtomicBool,
    /// The simulated board runs as fast as processed (`--pacing fast`): its clock keeps no time.
    pub board_clock_fast_paced: AtomicBool,
    /// Poses received on `<prefix>/pose` and kept.
    pub poses_accepted: AtomicU64,
    /// Poses received and refused (bad header, non-finite, not a unit quaternion, out of order).
    pub poses_rejected: AtomicU64,
    /// Published frames whose pose source had no pose for them.
    pub frames_without_pose: AtomicU64,
    /// RF as the control socket asks (`rf_off` / `rf_on`); the acquisition follows it.
    pub rf_requested: AtomicBool,
    /// A calibration is applied (at start, or by a reload).
    pub calibrated: AtomicBool,
    /// Sensing as the control socket asks (`stop_sensing` / `start_sensing`).
    pub sensing_requested: AtomicBool,
    /// The frame trigger is paused on request; the acquisition thread counts its watchdog kicks
    /// meanwhile (`paused_heartbeats`), the proof that it is alive without frames.
    pub sensing_paused: AtomicBool,
    pub paused_heartbeats: AtomicU64,
    /// Published frames per second over the last second (f64 bits; the supervisor sets it).
    frames_per_s_bits: AtomicU64,
    /// Sivers die temperature, °C (f64 bits; NaN: not read yet).
    temperature_c_bits: AtomicU64,
    driver: Mutex<DriverCounters>,
    board_clock: Mutex<ClockMapSummary>,
    /// The system clock's discipline, read once a second; `clock_synchronised` is its bit for
    /// the processing thread's frame flags.
    system_clock: Mutex<SystemClockState>,
    pub clock_synchronised: AtomicBool,
    latencies: Mutex<LatencyRing>,
    /// What each published service reserves in shared memory (set as publishers are created).
    shared_memory: Mutex<Vec<ServiceMemory>>,
}

/// What one published service reserves in shared memory, and the QoS that sized it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ServiceMemory {
    pub service: String,
    /// Bytes of samples reserved up front: [`rascene_proto::radio_frame::OutputQos::reserved_samples`]
    /// times the largest sample.
    pub bytes: u64,
    pub max_subscribers: usize,
    pub subscriber_max_buffer_size: usize,
}

struct LatencyRing {
    frame_to_publish_us: [u32; LATENCY_WINDOW],
    processing_us: [u32; LATENCY_WINDOW],
    next: usize,
    filled: usize,
    first_published: Option<PublishMark>,
    last_published: Option<PublishMark>,
    /// Every frame since the start, at constant memory: its tail percentiles and maximum.
    run_frame_to_publish_us: Histogram<u64>,
    run_processing_us: Histogram<u64>,
}

/// The largest latency a run's histograms resolve, µs (a value above counts as this).
const RUN_HISTOGRAM_MAX_US: u64 = 60_000_000;

/// 1 µs to a minute at 3 significant digits (0.1 %), allocated once: recording never allocates.
fn run_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, RUN_HISTOGRAM_MAX_US, 3).expect("valid histogram bounds")
}

impl Default for LatencyRing {
    fn default() -> Self {
        LatencyRing {
            frame_to_publish_us: [0; LATENCY_WINDOW],
            processing_us: [0; LATENCY_WINDOW],
            next: 0,
            filled: 0,
            first_published: None,
            last_published: None,
            run_frame_to_publish_us: run_histogram(),
            run_processing_us: run_histogram(),
        }
    }
}

/// The tail of a run's histogram, µs: p99, p99.9 and the maximum (0 before the first frame).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RunTail {
    pub p99_us: u64,
    pub p999_us: u64,
    pub max_us: u64,
}

impl RunTail {
    fn of(histogram: &Histogram<u64>) -> RunTail {
        match histogram.is_empty() {
            true => RunTail::default(),
            false => RunTail {
                p99_us: histogram.value_at_quantile(0.99),
                p999_us: histogram.value_at_quantile(0.999),
                max_us: histogram.max(),
            },
        }
    }
}

/// A published frame: how many had been published with it, and its frame start in board time. Two marks give a publish rate in board time, which a loaded host cannot skew: the
/// publisher may run late, the board's timestamps do not.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PublishMark {
    pub frames_published: u64,
    pub hw_timestamp_ns: u64,
}

impl PublishMark {
    /// Frames published per board second from `earlier` to `self`; `None` without a board-time
    /// span between them.
    pub fn frames_per_board_s_since(&self, earlier: &PublishMark) -> Option<f64> {
        let span_ns = self.hw_timestamp_ns.checked_sub(earlier.hw_timestamp_ns).filter(|&ns| ns > 0)?;
        let frames = self.frames_published.checked_sub(earlier.frames_published)?;
        Some(frames as f64 / (span_ns as f64 * 1e-9))
    }
}

/// A consistent copy of the counters.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StatsSnapshot {
    pub frames_published: u64,
    pub dropped_processing_behind: u64,
    pub lost_in_sequence: u64,
    pub publish_errors: u64,
    pub rf_on: bool,
    pub rf_reenabled: u64,
    pub pose_service: bool,
    pub board_clock_fast_paced: bool,
    pub poses_accepted: u64,
    pub poses_rejected: u64,
    pub frames_without_pose: u64,
    pub rf_requested: bool,
    pub calibrated: bool,
    pub sensing_requested: bool,
    pub sensing_paused: bool,
    pub paused_heartbeats: u64,
    pub frames_per_s: f64,
    pub temperature_c: Option<f64>,
    pub driver: DriverCounters,
    pub board_clock: ClockMapSummary,
    pub system_clock: SystemClockState,
    /// Frame start to publish, µs: median and maximum over the recent window.
    pub latency_p50_us: u32,
    pub latency_max_us: u32,
    /// Processing time per frame, µs: median and maximum over the recent window.
    pub processing_p50_us: u32,
    pub processing_max_us: u32,
    /// Frame start to publish and processing time over every frame since the start.
    pub run_latency: RunTail,
    pub run_processing: RunTail,
    /// The first and the latest published frame (none yet: `None`).
    pub first_published: Option<PublishMark>,
    pub last_published: Option<PublishMark>,
}

impl Default for Stats {
    fn default() -> Self {
        Stats {
            frames_published: AtomicU64::new(0),
            dropped_processing_behind: AtomicU64::new(0),
            lost_in_sequence: AtomicU64::new(0),
            publish_errors: AtomicU64::new(0),
            rf_on: AtomicBool::new(false),
            rf_reenabled: AtomicU64::new(0),
            pose_service: AtomicBool::new(false),
            board_clock_fast_paced: AtomicBool::new(false),
            poses_accepted: AtomicU64::new(0),
            poses_rejected: AtomicU64::new(0),
            frames_without_pose: AtomicU64::new(0),
            rf_requested: AtomicBool::new(true),
            calibrated: AtomicBool::new(false),
            sensing_requested: AtomicBool::new(true),
            sensing_paused: AtomicBool::new(false),
            paused_heartbeats: AtomicU64::new(0),
            frames_per_s_bits: AtomicU64::new(0f64.to_bits()),
            temperature_c_bits: AtomicU64::new(f64::NAN.to_bits()),
            driver: Mutex::default(),
            board_clock: Mutex::default(),
            system_clock: Mutex::default(),
            clock_synchronised: AtomicBool::new(false),
            latencies: Mutex::default(),
            shared_memory: Mutex::default(),
        }
    }
}

impl Stats {
    pub fn set_frames_per_s(&self, rate: f64) {
        self.frames_per_s_bits.store(rate.to_bits(), Relaxed);
    }

    pub fn set_temperature_c(&self, celsius: f64) {
        self.temperature_c_bits.store(celsius.to_bits(), Relaxed);
    }

    /// A frame went out: its frame start in board time and its latencies.
    pub fn record_frame(&self, hw_timestamp_ns: u64, frame_to_publish_us: u32, processing_us: u32) {
        let mut ring = self.latencies.lock().unwrap_or_else(|p| p.into_inner());
        // Counted under the lock, so the count and the board time of a mark belong together.
        let frames_published = self.frames_published.fetch_add(1, Relaxed) + 1;
        let mark = PublishMark { frames_published, hw_timestamp_ns };
        ring.first_published.get_or_insert(mark);
        ring.last_published = Some(mark);
        let i = ring.next;
        ring.frame_to_publish_us[i] = frame_to_publish_us;
        ring.processing_us[i] = processing_us;
        // Clamped to the histograms' range (1 µs to a minute), so recording cannot fail.
        ring.run_frame_to_publish_us.saturating_record(u64::from(frame_to_publish_us).max(1));
        ring.run_processing_us.saturating_record(u64::from(processing_us).max(1));
        ring.next = (i + 1) % LATENCY_WINDOW;
        ring.filled = (ring.filled + 1).min(LATENCY_WINDOW);
    }

    /// A publisher was created (again, after a restart of its service: replaces the entry).
    pub fn record_shared_memory(&self, memory: ServiceMemory) {
        let mut services = self.shared_memory.lock().unwrap_or_else(|p| p.into_inner());
        services.retain(|s| s.service != memory.service);
        services.push(memory);
    }

    /// Every published service's shared memory, in the order they were created.
    pub fn shared_memory(&self) -> Vec<ServiceMemory> {
        self.shared_memory.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    pub fn set_driver(&self, counters: DriverCounters) {
        *self.driver.lock().unwrap_or_else(|p| p.into_inner()) = counters;
    }

    pub fn set_board_clock(&self, summary: ClockMapSummary) {
        *self.board_clock.lock().unwrap_or_else(|p| p.into_inner()) = summary;
    }

    pub fn set_system_clock(&self, state: SystemClockState) {
        *self.system_clock.lock().unwrap_or_else(|p| p.into_inner()) = state;
        self.clock_synchronised.store(state.synchronised, Relaxed);
    }

    pub fn snapshot(&self) -> StatsSnapshot {
        let (latency, processing, first_published, last_published, run_latency, run_processing) = {
            let ring = self.latencies.lock().unwrap_or_else(|p| p.into_inner());
            (
                ring.frame_to_publish_us[..ring.filled].to_vec(),
                ring.processing_us[..ring.filled].to_vec(),
                ring.first_published,
                ring.last_published,
                RunTail::of(&ring.run_frame_to_publish_us),
                RunTail::of(&ring.run_processing_us),
            )
        };
        let (latency_p50_us, latency_max_us) = median_and_max(latency);
        let (processing_p50_us, processing_max_us) = median_and_max(processing);
        StatsSnapshot {
            frames_published: self.frames_published.load(Relaxed),
            dropped_processing_behind: self.dropped_processing_behind.load(Relaxed),
            lost_in_sequence: self.lost_in_sequence.load(Relaxed),
            publish_errors: self.publish_errors.load(Relaxed),
            rf_on: self.rf_on.load(Relaxed),
            rf_reenabled: self.rf_reenabled.load(Relaxed),
            pose_service: self.pose_service.load(Relaxed),
            board_clock_fast_paced: self.board_clock_fast_paced.load(Relaxed),
            poses_accepted: self.poses_accepted.load(Relaxed),
            poses_rejected: self.poses_rejected.load(Relaxed),
            frames_without_pose: self.frames_without_pose.load(Relaxed),
            rf_requested: self.rf_requested.load(Relaxed),
            calibrated: self.calibrated.load(Relaxed),
            sensing_requested: self.sensing_requested.load(Relaxed),
            sensing_paused: self.sensing_paused.load(Relaxed),
            paused_heartbeats: self.paused_heartbeats.load(Relaxed),
            frames_per_s: f64::from_bits(self.frames_per_s_bits.load(Relaxed)),
            temperature_c: Some(f64::from_bits(self.temperature_c_bits.load(Relaxed))).filter(|t| t.is_finite()),
            driver: *self.driver.lock().unwrap_or_else(|p| p.into_inner()),
            board_clock: *self.board_clock.lock().unwrap_or_else(|p| p.into_inner()),
            system_clock: *self.system_clock.lock().unwrap_or_else(|p| p.into_inner()),
            latency_p50_us,
            latency_max_us,
            processing_p50_us,
            processing_max_us,
            run_latency,
            run_processing,
            first_published,
            last_published,
        }
    }
}

fn median_and_max(mut values: Vec<u32>) -> (u32, u32) {
    if values.is_empty() {
        return (0, 0);
    }
    values.sort_unstable();
    (values[values.len() / 2], values[values.len() - 1])
}

impl StatsSnapshot {
    /// Faults of the board path: each one cost a frame.
    pub fn faults(&self) -> u64 {
        let d = &self.driver;
        d.timeouts + d.dma_errors + d.core_errors + d.short_transfers
    }

    /// The one-line status (the log's once a second, systemd's STATUS=): about 100 characters
    /// while all is well; a count's causes only once it is not zero. `rascene status` has
    /// every figure.
    pub fn status_line(&self, frames_per_s: f64) -> String {
        let d = &self.driver;
        let ms = |us: u32| us as f64 / 1e3;
        let mut line = format!(
            "{frames_per_s:.1} frames/s | latency {:.1}/{:.1} ms | processing {:.1}/{:.1} ms | drops {}",
            ms(self.latency_p50_us),
            ms(self.latency_max_us),
            ms(self.processing_p50_us),
            ms(self.processing_max_us),
            self.dropped_processing_behind + self.lost_in_sequence,
        );
        line += &causes(&[("behind", self.dropped_processing_behind), ("lost", self.lost_in_sequence)]);
        line += &format!(" | faults {}", self.faults());
        line += &causes(&[
            ("timeouts", d.timeouts),
            ("DMA", d.dma_errors),
            ("core", d.core_errors),
            ("short", d.short_transfers),
        ]);
        if d.missed_interrupts > 0 {
            line += &format!(" | missed irq {}", d.missed_interrupts);
        }
        if self.publish_errors > 0 {
            line += &format!(" | publish errors {}", self.publish_errors);
        }
        line += if self.rf_on { " | RF on" } else { " | RF off" };
        if !self.system_clock.synchronised {
            line += " | clock unsynchronised";
        }
        if self.board_clock_fast_paced {
            line += " | board clock fast-paced";
        } else if self.board_clock.steps > 0 {
            line += &format!(" | clock steps {}", self.board_clock.steps);
        }
        if self.sensing_paused {
            line += " | sensing stopped (control socket)";
        }
        if self.pose_service {
            line += &format!(" | poses {}", self.poses_accepted);
            line += &causes(&[("rejected", self.poses_rejected)]);
            if self.frames_without_pose > 0 {
                line += &format!(", {} frames without", self.frames_without_pose);
            }
        }
        line
    }
}

/// ` (3 DMA, 1 core)`: the counts that are not zero, or nothing when all are.
pub(crate) fn causes(counts: &[(&str, u64)]) -> String {
    let named: Vec<String> = counts.iter().filter(|(_, n)| *n > 0).map(|(what, n)| format!("{n} {what}")).collect();
    match named.is_empty() {
        true => String::new(),
        false => format!(" ({})", named.join(", ")),
    }
}

pub use rascene_driver::clock::unix_time_ns;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_publish_rate_is_counted_between_frames_and_timed_in_board_time() {
        let stats = Stats::default();
        assert_eq!(stats.snapshot().last_published, None);
        // 31 frames 100 ms apart in board time, whatever the host's timing: 30 intervals, 3 s.
        let start_ns = 7_000_000_000;
        stats.record_frame(start_ns, 0, 0);
        let first = stats.snapshot().last_published.expect("a frame was published");
        for i in 1..=30u64 {
            // Frame 17 was not published: 29 frames over the 3 s, 9.67 frames/s.
            if i != 17 {
                stats.record_frame(start_ns + i * 100_000_000, 0, 0);
            }
        }
        let last = stats.snapshot().last_published.expect("frames were published");
        assert_eq!(last.frames_published - first.frames_published, 29);
        let rate = last.frames_per_board_s_since(&first).expect("a board-time span");
        assert!((rate - 29.0 / 3.0).abs() < 1e-9, "{rate}");
        assert_eq!(first.frames_per_board_s_since(&first), None, "no span, no rate");
    }

    #[test]
    fn the_run_s_tail_counts_every_frame_at_constant_memory_while_the_recent_window_moves_on() {
        let stats = Stats::default();
        assert_eq!(stats.snapshot().run_latency, RunTail::default(), "no frame, no tail");
        // 2000 frames, latency 0.05 ms to 100 ms in steps of 0.05 ms; processing a tenth of it.
        for i in 1..=2000u32 {
            stats.record_frame(u64::from(i) * 100_000_000, i * 50, i * 5);
        }
        let s = stats.snapshot();
        let within = |got: u64, want: f64| (got as f64 - want).abs() <= want * 1e-3 + 1.0;
        assert!(within(s.run_latency.p99_us, 99_000.0), "{:?}", s.run_latency);
        assert!(within(s.run_latency.p999_us, 99_900.0), "{:?}", s.run_latency);
        assert!(within(s.run_latency.max_us, 100_000.0), "{:?}", s.run_latency);
        assert!(within(s.run_processing.p99_us, 9_900.0), "{:?}", s.run_processing);
        // The recent window holds the last 128 frames only: its median is frame 1937's.
        assert_eq!((s.latency_p50_us, s.latency_max_us), (1937 * 50, 100_000));
        // A latency beyond the histogram's range counts as its top, not as an error.
        stats.record_frame(2001 * 100_000_000, u32::MAX, 1);
        assert!(within(stats.snapshot().run_latency.max_us, RUN_HISTOGRAM_MAX_US as f64));
    }

    fn healthy() -> StatsSnapshot {
        let mut s = Stats::default().snapshot();
        s.rf_on = true;
        s.system_clock.synchronised = true;
        (s.latency_p50_us, s.latency_max_us, s.processing_p50_us, s.processing_max_us) = (19_040, 38_300, 5_400, 9_650);
        s
    }

    #[test]
    fn a_healthy_status_line_is_short_and_names_only_what_is_not_zero() {
        let line = healthy().status_line(10.0);
        assert_eq!(line, "10.0 frames/s | latency 19.0/38.3 ms | processing 5.4/9.7 ms | drops 0 | faults 0 | RF on");
        assert!(line.len() <= 100, "{} characters", line.len());

        let mut troubled = healthy();
        (troubled.dropped_processing_behind, troubled.lost_in_sequence) = (2, 0);
        (troubled.driver.dma_errors, troubled.driver.core_errors, troubled.driver.missed_interrupts) = (3, 1, 4);
        troubled.rf_on = false;
        troubled.system_clock.synchronised = false;
        troubled.board_clock.steps = 1;
        let line = troubled.status_line(9.5);
        assert_eq!(
            line,
            "9.5 frames/s | latency 19.0/38.3 ms | processing 5.4/9.7 ms | drops 2 (2 behind) | faults 4 (3 DMA, 1 core) \
             | missed irq 4 | RF off | clock unsynchronised | clock steps 1"
        );
        // A fast-paced simulated board's clock restarts the mapping all the time: said once.
        troubled.board_clock_fast_paced = true;
        troubled.board_clock.steps = 59;
        assert!(troubled.status_line(9.5).ends_with("| clock unsynchronised | board clock fast-paced"));
    }
}
