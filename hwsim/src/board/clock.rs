//! The board clock: sample clocks in ns, following the wall clock and the frame trigger.

use super::*;

/// The board clock: sample clocks, following the wall clock from an anchor, capped at the next
/// frame start while the trigger runs.
pub(super) struct BoardClock {
    pub(super) ticks_per_s: u64,
    pub(super) anchor_ticks: u64,
    pub(super) anchor_wall: Instant,
    pub(super) cap_ticks: Option<u64>,
}

impl BoardClock {
    pub(super) fn uncapped_ticks(&self, now: Instant) -> u64 {
        let elapsed = now.saturating_duration_since(self.anchor_wall);
        self.anchor_ticks + (elapsed.as_nanos() * self.ticks_per_s as u128 / 1_000_000_000) as u64
    }

    pub(super) fn ticks(&self, now: Instant) -> u64 {
        let t = self.uncapped_ticks(now);
        self.cap_ticks.map_or(t, |cap| t.min(cap))
    }

    pub(super) fn ns(&self, ticks: u64) -> u64 {
        (ticks as u128 * 1_000_000_000 / self.ticks_per_s as u128) as u64
    }

    /// The wall-clock instant at which the board clock reaches `ticks` (uncapped).
    pub(super) fn wall_at(&self, ticks: u64) -> Instant {
        let ahead = ticks.saturating_sub(self.anchor_ticks);
        self.anchor_wall + Duration::from_nanos((ahead as u128 * 1_000_000_000 / self.ticks_per_s as u128) as u64)
    }

    pub(super) fn reanchor(&mut self, ticks: u64, now: Instant) {
        self.anchor_ticks = ticks;
        self.anchor_wall = now;
    }
}
