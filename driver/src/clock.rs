//! The board clock mapped onto the system clock (CLOCK_REALTIME), filtered over many frames.
//!
//! A frame's start is latched in board time (DONE_TIMESTAMP). Its system time comes from pairs
//! of readings taken once per frame: the system clock read just before and just after the board
//! clock (BOARD_TIME). Such a pair brackets the moment the board clock was latched; the
//! bracket is narrow (a register read) unless the thread was preempted or the bus was busy
//! between the two readings, and then the pair's midpoint can be off by the whole delay.
//! Mapping each frame through its own pair, as before, passed that scheduling jitter on to
//! `sys_timestamp_ns`.
//!
//! [`BoardClockMap`] instead keeps the last [`WINDOW`] pairs, selects the narrow ones (a
//! wide bracket is an interrupted reading) and fits the system-minus-board offset as a line in
//! board time: the offset and the rate of the board's oscillator against the system clock.
//! A reading that disagrees with the line by more than [`STEP_NS`] beyond its own bracket is
//! set aside; after [`STEP_CONFIRMATIONS`] such readings in a row the line is given up and the
//! map restarts from the newest and those that agree with it: a step of the system clock
//! (chrony's `makestep`, an operator's `date -s`) when they agree with each other, or a board
//! clock that does not keep time with the system clock (the simulator's fast pacing) when not. Until it has [`SETTLED_SAMPLES`] readings since its start or its last
//! restart, or while a step is suspected, it says it is not settled.
//!
//! Fixed memory, no allocation: the readings live in an array.

/// CLOCK_REALTIME now, ns since the Unix epoch (0 before it).
pub fn unix_time_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// Readings the line is fitted over (6.4 s at 10 frames/s).
pub const WINDOW: usize = 64;
/// Readings since the start or a step before the mapping counts as settled.
pub const SETTLED_SAMPLES: usize = 8;
/// A reading further than this (beyond its own half bracket) from the fitted line is not
/// taken: a step of the system clock, or a reading that cannot be right.
pub const STEP_NS: f64 = 1_000_000.0;
/// Disagreeing readings in a row after which the line is given up (a step of the system
/// clock when they agree with each other).
pub const STEP_CONFIRMATIONS: usize = 3;
/// A reading counts as narrow when its half bracket is at most twice the narrowest in the
/// window plus this (a floor for a bracket of a few hundred ns on real hardware).
const NARROW_FLOOR_NS: f64 = 2_000.0;
/// The line's slope is fitted only over at least this span of board time; over less, the
/// offset is taken as constant (a slope fitted over a short span amplifies the jitter).
const MIN_SLOPE_SPAN_NS: f64 = 1e9;

/// One reading: the system clock just before and just after the board clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClockReading {
    pub sys_before_ns: u64,
    pub board_ns: u64,
    pub sys_after_ns: u64,
}

/// How well the mapping holds, for the status.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ClockMapSummary {
    /// Enough readings since the start or the last step, and no step suspected.
    pub settled: bool,
    /// RMS of the narrow readings' midpoints about the fitted line, ns.
    pub jitter_ns: f64,
    /// The board clock's rate against the system clock, parts per million (positive: the
    /// system clock runs faster).
    pub drift_ppm: f64,
    /// Restarts of the mapping since open: steps of the system clock, or a board clock that did
    /// not keep time with it.
    pub steps: u64,
    /// Readings not taken: further than [`STEP_NS`] from the line and not confirmed as a step.
    pub rejected: u64,
}

#[derive(Debug, Clone, Copy, Default)]
struct Point {
    board_ns: u64,
    /// Midpoint minus board time, less the map's base offset, ns.
    offset_ns: f64,
    half_bracket_ns: f64,
}

#[derive(Debug, Clone, Copy, Default)]
struct Line {
    /// Board time the line is anchored at (the latest reading's).
    anchor_ns: u64,
    /// Offset at the anchor (less the base), ns, and its slope, ns per ns.
    offset_ns: f64,
    slope: f64,
}

impl Line {
    fn at(&self, board_ns: u64) -> f64 {
        self.offset_ns + self.slope * (board_ns as f64 - self.anchor_ns as f64)
    }
}

/// The filtered board-to-system clock mapping. See the module's documentation.
#[derive(Debug, Clone)]
pub struct BoardClockMap {
    points: [Point; WINDOW],
    len: usize,
    next: usize,
    /// An integer offset (system minus board, ns) taken from the first reading after a
    /// (re)start: the points keep their offsets relative to it, small enough for f64 to hold
    /// every nanosecond (the absolute offset, about 1.7e18 ns, is not).
    base_offset_ns: i128,
    line: Line,
    /// The widest half bracket among the readings the line was fitted over, ns.
    line_half_bracket_ns: f64,
    since_restart: usize,
    /// Readings that disagree with the line, in a row.
    suspects: [Point; STEP_CONFIRMATIONS],
    suspect_count: usize,
    jitter_ns: f64,
    steps: u64,
    rejected: u64,
}

impl Default for BoardClockMap {
    fn default() -> Self {
        BoardClockMap {
            points: [Point::default(); WINDOW],
            len: 0,
            next: 0,
            base_offset_ns: 0,
            line: Line::default(),
            line_half_bracket_ns: 0.0,
            since_restart: 0,
            suspects: [Point::default(); STEP_CONFIRMATIONS],
            suspect_count: 0,
            jitter_ns: 0.0,
            steps: 0,
            rejected: 0,
        }
    }
}

impl BoardClockMap {
    /// Takes one reading into the mapping.
    pub fn observe(&mut self, reading: ClockReading) {
        let ClockReading { sys_before_ns, board_ns, sys_after_ns } = reading;
        let sys_after_ns = sys_after_ns.max(sys_before_ns);
        let half_bracket = (sys_after_ns - sys_before_ns) as f64 / 2.0;
        let midpoint = sys_before_ns as i128 + ((sys_after_ns - sys_before_ns) / 2) as i128;
        let absolute_offset = midpoint - board_ns as i128;
        let newest = self.len.checked_sub(1).map(|_| self.points[(self.next + WINDOW - 1) % WINDOW]);
        if newest.is_some_and(|p| board_ns < p.board_ns) {
            // The board clock went back (the core was reset): nothing before holds.
            self.restart_at(absolute_offset);
        }
        if self.len == 0 {
            self.restart_at(absolute_offset);
        }
        let point = Point {
            board_ns,
            offset_ns: (absolute_offset - self.base_offset_ns) as f64,
            half_bracket_ns: half_bracket,
        };
        // The truth lies within each bracket: a reading and the line can be apart by their
        // half brackets without anything having changed.
        let tolerance = STEP_NS + half_bracket + self.line_half_bracket_ns;
        if self.len > 0 && (point.offset_ns - self.line.at(board_ns)).abs() > tolerance {
            self.suspect(point, absolute_offset);
            return;
        }
        self.rejected += self.suspect_count as u64;
        self.suspect_count = 0;
        self.push(point);
    }

    /// The system time of a board time, ns (0 before the first reading).
    pub fn system_ns(&self, board_ns: u64) -> u64 {
        if self.len == 0 {
            return 0;
        }
        let system = self.base_offset_ns + board_ns as i128 + self.line.at(board_ns).round() as i128;
        system.clamp(0, u64::MAX as i128) as u64
    }

    pub fn settled(&self) -> bool {
        self.since_restart >= SETTLED_SAMPLES && self.suspect_count == 0
    }

    pub fn summary(&self) -> ClockMapSummary {
        ClockMapSummary {
            settled: self.settled(),
            jitter_ns: self.jitter_ns,
            drift_ppm: self.line.slope * 1e6,
            steps: self.steps,
            rejected: self.rejected,
        }
    }

    fn restart_at(&mut self, absolute_offset: i128) {
        self.len = 0;
        self.next = 0;
        self.since_restart = 0;
        self.suspect_count = 0;
        self.base_offset_ns = absolute_offset;
        self.line = Line::default();
        self.line_half_bracket_ns = 0.0;
        self.jitter_ns = 0.0;
    }

    fn suspect(&mut self, point: Point, absolute_offset: i128) {
        self.suspects[self.suspect_count] = point;
        self.suspect_count += 1;
        if self.suspect_count < STEP_CONFIRMATIONS {
            return;
        }
        // The line no longer holds: a step of the system clock (the suspects agree with each
        // other) or a board clock that does not keep time with it (they do not). Either way the
        // mapping restarts from the newest reading and those of the suspects that agree with it.
        self.steps += 1;
        let suspects = self.suspects;
        let base = self.base_offset_ns;
        let agrees =
            |s: &Point| (s.offset_ns - point.offset_ns).abs() <= STEP_NS + s.half_bracket_ns + point.half_bracket_ns;
        let kept = suspects.iter().filter(|s| agrees(s)).count();
        self.rejected += (self.suspect_count - kept) as u64;
        self.restart_at(absolute_offset);
        let mut in_time_order = suspects;
        in_time_order.sort_by_key(|s| s.board_ns);
        for s in in_time_order.iter().filter(|s| agrees(s)) {
            let rebased = (s.offset_ns as i128 + base - self.base_offset_ns) as f64;
            self.push(Point { offset_ns: rebased, ..*s });
        }
    }

    fn push(&mut self, point: Point) {
        self.points[self.next] = point;
        self.next = (self.next + 1) % WINDOW;
        self.len = (self.len + 1).min(WINDOW);
        self.since_restart += 1;
        self.fit(point.board_ns);
    }

    /// Least squares over the narrow readings of the window.
    fn fit(&mut self, anchor_ns: u64) {
        let points = &self.points[..self.len];
        let narrowest = points.iter().map(|p| p.half_bracket_ns).fold(f64::INFINITY, f64::min);
        let limit = 2.0 * narrowest + NARROW_FLOOR_NS;
        let narrow = || points.iter().filter(move |p| p.half_bracket_ns <= limit);
        let x = |p: &Point| p.board_ns as f64 - anchor_ns as f64;
        let n = narrow().count() as f64;
        let mean_x = narrow().map(x).sum::<f64>() / n;
        let mean_y = narrow().map(|p| p.offset_ns).sum::<f64>() / n;
        let (first, last) =
            narrow().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| (lo.min(x(p)), hi.max(x(p))));
        let slope = if last - first >= MIN_SLOPE_SPAN_NS {
            let sxy: f64 = narrow().map(|p| (x(p) - mean_x) * (p.offset_ns - mean_y)).sum();
            let sxx: f64 = narrow().map(|p| (x(p) - mean_x).powi(2)).sum();
            sxy / sxx
        } else {
            0.0
        };
        self.line = Line { anchor_ns, offset_ns: mean_y - slope * mean_x, slope };
        let line = self.line;
        self.line_half_bracket_ns = narrow().map(|p| p.half_bracket_ns).fold(0.0, f64::max);
        self.jitter_ns = (narrow().map(|p| (p.offset_ns - line.at(p.board_ns)).powi(2)).sum::<f64>() / n).sqrt();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const PERIOD_NS: u64 = 100_000_000;
    /// 2026-12-18 in Unix time.
    const EPOCH_NS: u64 = 1_797_552_000_000_000_000;

    /// A host whose system clock runs `drift_ppm` fast against the board's, read with a bracket
    /// of 1 to 4 µs, one reading in ten preempted for 0.2 to 5 ms on either side of the board
    /// read. Returns the true system time of a board time too.
    struct Host {
        rng: ChaCha8Rng,
        drift_ppm: f64,
        step_ns: i64,
    }

    impl Host {
        fn true_sys_ns(&self, board_ns: u64) -> u64 {
            (EPOCH_NS as i64 + self.step_ns + (board_ns as f64 * (1.0 + self.drift_ppm * 1e-6)) as i64) as u64
        }

        fn reading(&mut self, board_ns: u64) -> ClockReading {
            let mut before = self.rng.gen_range(500..2_000);
            let mut after = self.rng.gen_range(500..2_000);
            if self.rng.gen_bool(0.1) {
                let preempted = self.rng.gen_range(200_000..5_000_000);
                if self.rng.gen_bool(0.5) {
                    before += preempted
                } else {
                    after += preempted
                }
            }
            let sys = self.true_sys_ns(board_ns);
            ClockReading { sys_before_ns: sys - before, board_ns, sys_after_ns: sys + after }
        }
    }

    /// The old mapping: the frame's start through one pair (system clock read after the board's).
    fn one_pair(r: &ClockReading, frame_start_ns: u64) -> u64 {
        r.sys_after_ns - (r.board_ns - frame_start_ns)
    }

    #[test]
    fn preempted_readings_do_not_move_the_mapping() {
        let mut host = Host { rng: ChaCha8Rng::seed_from_u64(7), drift_ppm: 35.0, step_ns: 0 };
        let mut map = BoardClockMap::default();
        let (mut worst_filtered, mut worst_one_pair) = (0i64, 0i64);
        for frame in 0..600u64 {
            let start = 5_000_000_000 + frame * PERIOD_NS;
            // The reading is taken when the frame completes, 30 ms after its start.
            let reading = host.reading(start + 30_000_000);
            map.observe(reading);
            assert_eq!(map.settled(), frame + 1 >= SETTLED_SAMPLES as u64, "frame {frame}");
            if frame >= 100 {
                let truth = host.true_sys_ns(start) as i64;
                worst_filtered = worst_filtered.max((map.system_ns(start) as i64 - truth).abs());
                worst_one_pair = worst_one_pair.max((one_pair(&reading, start) as i64 - truth).abs());
            }
        }
        assert!(worst_filtered < 2_000, "filtered mapping off by up to {worst_filtered} ns");
        assert!(worst_one_pair > 200_000, "the per-pair mapping is off by ms when preempted: {worst_one_pair} ns");
        let summary = map.summary();
        assert!((summary.drift_ppm - 35.0).abs() < 0.5, "{summary:?}");
        assert!(summary.jitter_ns < 1_500.0, "{summary:?}");
        assert_eq!((summary.steps, summary.rejected), (0, 0), "preemptions are wide readings, not steps");
    }

    #[test]
    fn a_step_of_the_system_clock_restarts_the_mapping_after_three_readings() {
        let mut host = Host { rng: ChaCha8Rng::seed_from_u64(11), drift_ppm: -12.0, step_ns: 0 };
        let mut map = BoardClockMap::default();
        for frame in 0..200u64 {
            if frame == 100 {
                host.step_ns = 2_000_000_000;
            }
            let start = frame * PERIOD_NS;
            map.observe(host.reading(start + 30_000_000));
            let error = (map.system_ns(start) as i64 - host.true_sys_ns(start) as i64).abs();
            match frame {
                100..=101 => assert!(!map.settled() && error > 1_000_000_000, "frame {frame}: still the old clock"),
                102..=106 => assert!(!map.settled() && error < 10_000, "frame {frame}: restarted, off {error} ns"),
                20.. => assert!(map.settled() && error < 10_000, "frame {frame}: off {error} ns"),
                _ => {}
            }
        }
        let summary = map.summary();
        assert_eq!((summary.steps, summary.rejected), (1, 0), "{summary:?}");
    }

    #[test]
    fn a_single_wild_reading_is_set_aside_not_taken_for_a_step() {
        let mut host = Host { rng: ChaCha8Rng::seed_from_u64(3), drift_ppm: 0.0, step_ns: 0 };
        let mut map = BoardClockMap::default();
        for frame in 0..60u64 {
            let start = frame * PERIOD_NS;
            let mut reading = host.reading(start);
            if frame == 40 {
                // A narrow bracket 50 ms away from the truth (a torn 64-bit read, say).
                reading.board_ns -= 50_000_000;
            }
            map.observe(reading);
            assert_eq!(map.settled(), frame + 1 >= SETTLED_SAMPLES as u64 && frame != 40, "frame {frame}");
            let error = (map.system_ns(start) as i64 - host.true_sys_ns(start) as i64).abs();
            assert!(frame < 5 || error < 10_000, "frame {frame}: off {error} ns");
        }
        assert_eq!((map.summary().steps, map.summary().rejected), (0, 1));
    }

    #[test]
    fn a_board_clock_that_does_not_keep_time_is_never_settled_and_never_far_behind() {
        // The simulator's fast pacing: 100 ms of board time per frame, 60 ms of system time.
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut map = BoardClockMap::default();
        for frame in 0..300u64 {
            let board = frame * PERIOD_NS;
            let sys = EPOCH_NS + frame * 60_000_000;
            map.observe(ClockReading {
                sys_before_ns: sys - rng.gen_range(500..2_000),
                board_ns: board,
                sys_after_ns: sys + 1_000,
            });
            let error = (map.system_ns(board) as i64 - sys as i64).abs();
            assert!(error < 4 * 40_000_000, "frame {frame}: {error} ns behind");
            assert!(frame < 2 || !map.settled(), "frame {frame}");
        }
        assert!(map.summary().steps >= 90, "{:?}", map.summary());
    }

    #[test]
    fn the_board_clock_going_back_restarts_the_mapping() {
        let mut host = Host { rng: ChaCha8Rng::seed_from_u64(5), drift_ppm: 0.0, step_ns: 0 };
        let mut map = BoardClockMap::default();
        for frame in 0..30u64 {
            map.observe(host.reading(10_000_000_000 + frame * PERIOD_NS));
        }
        assert!(map.settled());
        // A core reset: board time starts again from 0; the system clock goes on.
        host.step_ns = 13_000_000_000;
        map.observe(host.reading(0));
        assert!(!map.settled());
        let error = (map.system_ns(0) as i64 - host.true_sys_ns(0) as i64).abs();
        assert!(error < 10_000, "off {error} ns");
    }
}
