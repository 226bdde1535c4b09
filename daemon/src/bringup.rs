//! Bench bring-up checks (`rascened bringup board|soak`, `deploy/bringup.sh`): the same board
//! interfaces as the daemon, each check a PASS or FAIL line with its figures.

use std::time::{Duration, Instant};

use rascene_proto::geometry::ELEMENTS_PER_ARRAY;
use rascene_proto::regmap::core;
use rascene_proto::schedule::FrameSchedule;

use crate::board::BoardSetup;
use crate::calibration::{capture_on, configure_one_hot};
use crate::config::DaemonConfig;
use crate::daemon::{Daemon, RunLimits};
use crate::error::DaemonError;
use rascene_dsp::calibration::MIN_PAIR_POWER_OVER_NOISE_DB;

/// Largest deviation of the board clock from the system clock accepted, ppm.
pub const MAX_CLOCK_PPM: f64 = 100.0;
/// The Sivers die's operating range, °C.
pub const TEMPERATURE_RANGE_C: (f64, f64) = (-20.0, 105.0);

/// One check's outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct Check {
    pub name: &'static str,
    pub passed: bool,
    pub detail: String,
}

/// The outcome of a bring-up step.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Report {
    pub checks: Vec<Check>,
}

impl Report {
    fn check(&mut self, name: &'static str, passed: bool, detail: impl Into<String>) {
        self.checks.push(Check { name, passed, detail: detail.into() });
    }

    pub fn passed(&self) -> bool {
        self.checks.iter().all(|c| c.passed)
    }

    /// The PASS / FAIL lines and the verdict of `step`.
    pub fn text(&self, step: &str) -> String {
        let mut text: String = self
            .checks
            .iter()
            .map(|c| format!("{} {}: {}\n", if c.passed { "PASS" } else { "FAIL" }, c.name, c.detail))
            .collect();
        let failed = self.checks.iter().filter(|c| !c.passed).count();
        text += &match failed {
            0 => format!("bring-up {step}: PASS ({} checks)\n", self.checks.len()),
            n => format!("bring-up {step}: FAIL ({n} of {} checks failed)\n", self.checks.len()),
        };
        text
    }
}

/// Bitstream, Sivers chip, temperature, board clock, beam tables, and every pair's Tx->Rx
/// path against the noise (RF on for `frames` frames, then off).
pub fn board(config: &DaemonConfig, setup: BoardSetup, frames: u32) -> Result<Report, DaemonError> {
    let BoardSetup { mut board, mut rx_buffers, .. } = setup;
    let mut r = Report::default();
    let id = board.identity();
    let (major, minor) = (id.core_version >> 16, id.core_version & 0xFFFF);
    r.check("bitstream", true, format!("sensing core \"RSNS\", register map {major}.{minor}"));
    let comm = minor >= core::VERSION_MINOR_COMM as u32;
    r.check(
        "communication stream",
        comm || !config.payload.enabled,
        if comm {
            format!("register map {major}.{minor} has it")
        } else {
            format!("register map {major}.{minor} has none ([payload] needs 1.{})", core::VERSION_MINOR_COMM)
        },
    );
    r.check("Sivers chip", true, format!("id {:#010x}", id.chip_id));
    match board.temperature_c() {
        Ok(t) => r.check(
            "temperature",
            (TEMPERATURE_RANGE_C.0..=TEMPERATURE_RANGE_C.1).contains(&t),
            format!("{t:.1} °C (operating {:.0} to {:.0} °C)", TEMPERATURE_RANGE_C.0, TEMPERATURE_RANGE_C.1),
        ),
        Err(e) => r.check("temperature", false, e.to_string()),
    }
    let clock = clock_rate(&board, Duration::from_secs(1), Duration::from_secs(10), MAX_CLOCK_PPM / 4.0);
    let ClockRate { ppm, uncertainty_ppm, window } = clock;
    // Passes only when measured well enough to tell; fails when out of the limit by more than
    // the measurement's own error.
    let measured = uncertainty_ppm <= MAX_CLOCK_PPM / 2.0;
    r.check(
        "board clock",
        measured && ppm.abs() - uncertainty_ppm <= MAX_CLOCK_PPM,
        format!(
            "{ppm:+.1} ± {uncertainty_ppm:.1} ppm against the system clock over {:.1} s (limit {MAX_CLOCK_PPM} ppm){}",
            window.as_secs_f64(),
            if measured { "" } else { "; the register reads were too slow to measure it" }
        ),
    );
    match board.check_beam_tables() {
        Ok(words) => r.check(
            "beam tables",
            true,
            format!("{words} element words of all 64 Tx and Rx vectors written and read back"),
        ),
        Err(e) => {
            r.check("beam tables", false, e.to_string());
            r.check("Tx->Rx paths", false, "not measured: the beam tables do not read back, so RF stays off");
            return Ok(r);
        }
    }
    if config.sensing.schedule != FrameSchedule::OneHot {
        tracing::info!("the leakage check runs one-hot frames whatever [sensing] schedule says");
    }
    configure_one_hot(config, &mut board)?;
    let before = board.counters();
    let noise = capture_on(&mut board, &mut rx_buffers, &config.numerology, frames, false)?.mean();
    let paths = capture_on(&mut board, &mut rx_buffers, &config.numerology, frames, true)?.mean();
    let valid = config.numerology.valid_subcarriers;
    let power = |h: &[rascene_proto::Complex64]| h.iter().map(|v| v.norm_sqr()).sum::<f64>() / h.len() as f64;
    let mut over_noise: Vec<(f64, usize)> = paths
        .chunks_exact(valid)
        .zip(noise.chunks_exact(valid))
        .enumerate()
        .map(|(pair, (on, off))| (10.0 * (power(on) / power(off)).log10(), pair))
        .collect();
    over_noise.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (weakest, weakest_pair) = over_noise[0];
    let median = over_noise[over_noise.len() / 2].0;
    let strongest = over_noise[over_noise.len() - 1].0;
    r.check(
        "Tx->Rx paths",
        weakest >= MIN_PAIR_POWER_OVER_NOISE_DB,
        format!(
            "leakage and echoes over the noise, {frames} frames: weakest {weakest:.1} dB (Tx {} -> Rx {}), median \
             {median:.1} dB, strongest {strongest:.1} dB over {} pairs (limit {MIN_PAIR_POWER_OVER_NOISE_DB} dB)",
            weakest_pair / ELEMENTS_PER_ARRAY,
            weakest_pair % ELEMENTS_PER_ARRAY,
            over_noise.len()
        ),
    );
    let after = board.counters();
    let faults = (after.timeouts + after.dma_errors + after.core_errors + after.short_transfers)
        - (before.timeouts + before.dma_errors + before.core_errors + before.short_transfers);
    r.check("frames", faults == 0, format!("{} frames, {faults} faults", after.frames - before.frames));
    Ok(r)
}

/// The board clock's rate error against the system clock, ppm, and the bound of that figure's
/// error from the reads' own time.
struct ClockRate {
    ppm: f64,
    uncertainty_ppm: f64,
    window: Duration,
}

/// One read of the board time, bracketed by the system clock: the board sampled its clock at
/// some instant within `[before, before + took]`.
struct BoardTimeRead {
    before: Instant,
    took: Duration,
    board_ns: u64,
}

impl BoardTimeRead {
    /// The quickest of a few reads: the one least delayed by a preemption (on a loaded host, or
    /// with registers behind a socket, as with `hwsim serve`).
    fn quickest(board: &rascene_driver::Board) -> BoardTimeRead {
        (0..20)
            .map(|_| {
                let before = Instant::now();
                let board_ns = board.board_time_ns();
                BoardTimeRead { before, took: before.elapsed(), board_ns }
            })
            .min_by_key(|read| read.took)
            .expect("twenty reads")
    }

    fn midpoint(&self) -> Instant {
        self.before + self.took / 2
    }
}

/// Measures the board clock against the system clock over at least `window`, longer (up to
/// `longest`) until the reads' timing bounds the figure to `wanted_uncertainty_ppm`.
fn clock_rate(
    board: &rascene_driver::Board,
    window: Duration,
    longest: Duration,
    wanted_uncertainty_ppm: f64,
) -> ClockRate {
    let start = BoardTimeRead::quickest(board);
    std::thread::sleep(window);
    loop {
        let end = BoardTimeRead::quickest(board);
        let span = end.midpoint().duration_since(start.midpoint());
        let system_ns = span.as_nanos() as f64;
        let ppm = (end.board_ns.saturating_sub(start.board_ns) as f64 / system_ns - 1.0) * 1e6;
        // Each sample instant lies within half its read's time of the midpoint.
        let uncertainty_ppm = (start.took + end.took).as_nanos() as f64 / 2.0 / system_ns * 1e6;
        if uncertainty_ppm <= wanted_uncertainty_ppm || span >= longest {
            return ClockRate { ppm, uncertainty_ppm, window: span };
        }
        std::thread::sleep(Duration::from_millis(250));
    }
}

/// Runs the daemon for `seconds` and checks what a lab needs of it: the frame rate, no drop, no
/// fault, RF on throughout, the latency within a frame period.
pub fn soak(config: &DaemonConfig, setup: BoardSetup, seconds: u64) -> Result<Report, DaemonError> {
    let daemon = Daemon::start(config, setup, RunLimits::default())?;
    let started = Instant::now();
    let first = loop {
        let s = daemon.stats().snapshot();
        if s.last_published.is_some() || started.elapsed() > Duration::from_secs(10) {
            break (Instant::now(), s);
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let (mut rf_always_on, mut temperatures) = (true, Vec::new());
    while first.0.elapsed() < Duration::from_secs(seconds) && !daemon.finished() {
        std::thread::sleep(Duration::from_millis(250));
        let s = daemon.stats().snapshot();
        rf_always_on &= s.rf_on || !config.sensing.rf;
        temperatures.extend(s.temperature_c);
    }
    let last = daemon.stats().snapshot();
    daemon.request_stop();
    daemon.join()?;
    let mut r = Report::default();
    let wanted = config.numerology.frame_rate_hz;
    // Counted between two published frames and timed by their board timestamps: a publisher
    // running late on a loaded host shifts neither end, while a frame that was not published
    // lowers the rate.
    let (rate_ok, rate_detail) = match (first.1.last_published, last.last_published) {
        (Some(from), Some(to)) => match to.frames_per_board_s_since(&from) {
            Some(rate) => (
                (rate / wanted - 1.0).abs() <= 0.02,
                format!(
                    "{rate:.2} frames/s over {:.1} s of board time ({} frames; configured {wanted} frames/s, within 2 %)",
                    (to.hw_timestamp_ns - from.hw_timestamp_ns) as f64 * 1e-9,
                    to.frames_published - from.frames_published
                ),
            ),
            None => (false, "no frame published after the first one".to_string()),
        },
        _ => (false, "no frame published within 10 s".to_string()),
    };
    r.check("frame rate", rate_ok, rate_detail);
    let dropped = (last.dropped_processing_behind + last.lost_in_sequence)
        - (first.1.dropped_processing_behind + first.1.lost_in_sequence);
    r.check("drops", dropped == 0, format!("{dropped} frames dropped or lost"));
    let faults = last.faults() - first.1.faults();
    r.check(
        "faults",
        faults == 0 && last.publish_errors == 0,
        format!("{faults} board faults, {} publish errors", last.publish_errors),
    );
    r.check("RF", rf_always_on, if rf_always_on { "on throughout".to_string() } else { "went off".to_string() });
    let period_ms = 1e3 / wanted;
    r.check(
        "latency",
        (last.latency_max_us as f64 / 1e3) < period_ms,
        format!(
            "frame start to publish p50 {:.1} ms, max {:.1} ms (within the {period_ms:.0} ms frame period); processing p50 {:.1} ms",
            last.latency_p50_us as f64 / 1e3,
            last.latency_max_us as f64 / 1e3,
            last.processing_p50_us as f64 / 1e3
        ),
    );
    if let (Some(low), Some(high)) =
        (temperatures.iter().copied().reduce(f64::min), temperatures.iter().copied().reduce(f64::max))
    {
        r.check(
            "temperature",
            low >= TEMPERATURE_RANGE_C.0 && high <= TEMPERATURE_RANGE_C.1,
            format!("{low:.1} to {high:.1} °C"),
        );
    }
    Ok(r)
}
