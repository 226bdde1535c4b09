//! `<prefix>/points`: a sparse point cloud per radio frame, by an ordered-statistic CFAR over
//! each range ring and a sidelobe test against the frame's point spread function.
//!
//! A cell of the range cell that holds `min_range_m` or beyond is a detection when
//!
//! 1. it is a local maximum of its 26-neighbourhood in (range, elevation, azimuth) (ties go to
//!    the cell of lower payload index, so a plateau yields one detection at most);
//! 2. its power (magnitude squared) exceeds by `threshold_db` the lower of two backgrounds,
//!    each an ordered statistic robust to what fails the other:
//!    - the ring background: the median magnitude of the cells of its range ring and of the
//!      two rings beside it (a regular subsample of at most [`RING_SAMPLES`] cells of each),
//!      as a mean power by the Rayleigh relation (mean = median^2 / ln 2). The receiver noise
//!      and the Tx->Rx leakage's range skirt (random-phase pairs: it fills a ring evenly) are
//!      alike in every direction of a ring but fall steeply with range (Hann, 18 dB per
//!      octave), and a target takes a few of a ring's thousands of cells: this reference holds
//!      a target at 1.15 m inside the skirt, and each of two targets 0.3-0.9 m apart in one
//!      direction, where training cells along range (the cell-averaging CFAR before) held
//!      the skirt nearer in or the other target;
//!    - the range reference: the ordered statistic of rank 3/4 ([`RANGE_RANK`]) of the powers
//!      of `training_cells` cells on each side beyond `guard_cells` along the cell's own
//!      direction (one-sided where the range axis ends), over its expectation for exponential
//!      noise. A strong target's angular sidelobes fill its ring (and lift its median) but
//!      not the range profile of another direction: this reference holds a weak target 45 deg
//!      from a strong one at the same range. On the leakage skirt its rank lies among the
//!      nearer, higher cells, above the ring's background, which then rules.
//!
//!    Noise alone: 0 points in 20 frames of independent Rayleigh cells (12 M cells) and in 20
//!    simulated frames of an empty scene. The default 18 dB sets the range reference's false
//!    alarm probability (rank 12 of 16 exponential cells) to 5e-10 per cell; at 15 dB it is
//!    3e-7, and the 12 M noise cells gave 4 points.
//! 3. it is not the sidelobe of stronger detections q: its magnitude exceeds
//!    `sidelobe_margin_db` times the sum of what their point spreads put at its cell at most
//!    ([`PointSpread::sidelobe_ratio`]: the range window's response at their range offset times
//!    the array's two-way pattern at their direction offset, main lobes excepted, the angular
//!    sidelobes floored at `sidelobe_floor_db`). A weak target 45 deg from a strong one at
//!    the same range, where the pattern is -46 dB, stays; the strong one's range and angular
//!    sidelobes go.
//!
//! Each detection's range, azimuth and elevation are refined by a parabola through the cell and
//! its two neighbours on that axis. On an axis where the cell is the grid's outermost there is
//! no neighbour beyond: the coordinate is the cell's centre, the grid's limit, and the point
//! carries that axis's `POINT_FLAG_*_EDGE` bit (the response peaks at the edge or beyond it: the
//! target may lie outside the grid).
//!
//! When a frame has more than `max_points` detections the strongest are kept.
//!
//! Measured on the simulated board (`tests/tests/outputs.rs`, default configuration): see
//! `proto/MESSAGES.md`, `<prefix>/points`.

use rascene_proto::error::check_range;
use rascene_proto::geometry::direction;
use rascene_proto::points::{Point, POINT_FLAG_AZIMUTH_EDGE, POINT_FLAG_ELEVATION_EDGE, POINT_FLAG_RANGE_EDGE};
use rascene_proto::ConfigError;
use serde::{Deserialize, Serialize};

use crate::grid::Grid;
use crate::point_spread::PointSpread;

/// `[outputs.points]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PointsConfig {
    /// Publish `<prefix>/points`.
    pub enabled: bool,
    /// Range cells on each side of the cell under test left out of its range reference.
    pub guard_cells: u32,
    /// Range cells on each side, beyond the guard cells, whose ordered statistic is the range
    /// reference.
    pub training_cells: u32,
    /// Detection threshold above the background power (the lower of the ring's and the range
    /// reference's), dB.
    pub threshold_db: f64,
    /// Largest number of points per frame (the strongest are kept).
    pub max_points: u32,
    /// Range cells nearer than the one that holds this range are not searched: the Tx->Rx
    /// leakage and its main lobe, m.
    pub min_range_m: f64,
    /// A detection at most this much stronger than a stronger detection's point spread puts at
    /// its cell is that detection's sidelobe, dB.
    pub sidelobe_margin_db: f64,
    /// The array pattern's sidelobes are taken as no lower than this (the measured array's
    /// element errors fill the nulls), dB relative to the peak.
    pub sidelobe_floor_db: f64,
}

impl Default for PointsConfig {
    fn default() -> Self {
        PointsConfig {
            enabled: true,
            guard_cells: 2,
            training_cells: 8,
            threshold_db: 18.0,
            max_points: 256,
            min_range_m: 1.0,
            sidelobe_margin_db: 6.0,
            sidelobe_floor_db: -40.0,
        }
    }
}

impl PointsConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("outputs.points.guard_cells", self.guard_cells, 0, 16, "cells")?;
        check_range("outputs.points.training_cells", self.training_cells, 1, 64, "cells")?;
        check_range("outputs.points.threshold_db", self.threshold_db, 0.0, 60.0, "dB")?;
        check_range("outputs.points.max_points", self.max_points, 1, 65_536, "points")?;
        check_range("outputs.points.min_range_m", self.min_range_m, 0.0, 100.0, "m")?;
        check_range("outputs.points.sidelobe_margin_db", self.sidelobe_margin_db, 0.0, 30.0, "dB")?;
        check_range("outputs.points.sidelobe_floor_db", self.sidelobe_floor_db, -120.0, 0.0, "dB")?;
        Ok(())
    }

    /// The angular sidelobe floor as an amplitude ratio, for [`PointSpread::new`].
    pub fn sidelobe_floor(&self) -> f32 {
        10f64.powf(self.sidelobe_floor_db / 20.0) as f32
    }
}

/// Cells of a ring that enter its background median at most (a regular subsample).
pub const RING_SAMPLES: usize = 1024;

/// The range reference is the training cell of this rank (as a fraction of their number,
/// rounded up) in ascending order: the classic ordered-statistic CFAR's three quarters, which
/// stays on the noise with a quarter of the cells taken by another target, and on the
/// leakage skirt's nearer (higher) side where the skirt slopes.
const RANGE_RANK: f64 = 0.75;

/// The candidates' necessary test: above the threshold over the quietest ring's background
/// less this factor (6 dB), since the range reference of a cell is rarely that far below the
/// noise (the ordered statistic of 16 exponential cells, below a quarter of the mean with a
/// probability under 1e-6).
const CANDIDATE_BACKGROUND_FACTOR: f32 = 0.25;

/// The detector of one radio-frame grid, with its tables and result buffers (allocated once).
pub struct PointDetector {
    n_range: usize,
    n_elevation: usize,
    n_azimuth: usize,
    first_range: usize,
    threshold_ratio: f32,
    range_start_m: f64,
    range_step_m: f64,
    azimuth_start_deg: f64,
    azimuth_step_deg: f64,
    elevation_start_deg: f64,
    elevation_step_deg: f64,
    spread: PointSpread,
    /// Amplitude ratio of `sidelobe_margin_db`.
    sidelobe_margin: f32,
    /// Every `ring_stride`-th cell of a ring enters its background.
    ring_stride: usize,
    /// The pooled subsample of three rings.
    ring_scratch: Vec<f32>,
    /// Per range cell: the magnitude a detection must exceed (threshold times background).
    ring_threshold: Vec<f32>,
    guard: usize,
    training: usize,
    /// Per count n of training cells (0 to 2 T): the rank (0-based) of the range reference and
    /// the factor from its value to the mean power of exponential noise,
    /// 1 / sum_{i < rank + 1} 1 / (n - i).
    range_rank: Vec<(usize, f32)>,
    training_scratch: Vec<f32>,
    /// Direction cosines of each azimuth (sin az) and elevation (cos el, sin el) cell centre.
    sin_azimuth: Vec<f32>,
    elevation_cos_sin: Vec<(f32, f32)>,
    max_points: usize,
    points: Vec<Point>,
    /// Per point of `points`: its range cell and the direction cosines u_x, u_z of its cell.
    cells_of_points: Vec<(usize, f32, f32)>,
    /// Per point of `points`: dropped as a sidelobe.
    sidelobe: Vec<bool>,
    /// Per azimuth cell of the row being searched: passes the necessary tests.
    candidates: Vec<bool>,
    detections: usize,
}

/// Offset in (-0.5, 0.5) of the vertex of the parabola through (-1, before), (0, peak), (1, after).
fn parabolic_offset(before: f32, peak: f32, after: f32) -> f64 {
    let curvature = before - 2.0 * peak + after;
    if curvature >= 0.0 {
        return 0.0;
    }
    (0.5 * (before - after) / curvature).clamp(-0.5, 0.5) as f64
}

impl PointDetector {
    /// The detector of `grid`'s frames, whose point spread is `spread` (built with
    /// `config.sidelobe_floor()`).
    pub fn new(config: &PointsConfig, grid: &Grid, spread: PointSpread) -> Self {
        // The cell that holds `min_range_m` is searched: a target at exactly that range peaks
        // in it, whichever side of its centre the range falls.
        let first_range =
            ((config.min_range_m - grid.range_start_m()) / grid.range_step_m + 0.5).floor().max(0.0) as usize;
        let ring_stride = grid.angles().div_ceil(RING_SAMPLES).max(1);
        let ring_samples = grid.angles().div_ceil(ring_stride);
        PointDetector {
            n_range: grid.n_range,
            n_elevation: grid.n_elevation,
            n_azimuth: grid.n_azimuth,
            first_range,
            threshold_ratio: 10f64.powf(config.threshold_db / 10.0) as f32,
            range_start_m: grid.range_start_m(),
            range_step_m: grid.range_step_m,
            azimuth_start_deg: grid.azimuth_start_deg,
            azimuth_step_deg: grid.azimuth_step_deg,
            elevation_start_deg: grid.elevation_start_deg,
            elevation_step_deg: grid.elevation_step_deg,
            spread,
            sidelobe_margin: 10f64.powf(config.sidelobe_margin_db / 20.0) as f32,
            ring_stride,
            ring_scratch: Vec::with_capacity(3 * ring_samples),
            ring_threshold: vec![f32::INFINITY; grid.n_range],
            guard: config.guard_cells as usize,
            training: config.training_cells as usize,
            range_rank: (0..=2 * config.training_cells as usize)
                .map(|n| {
                    let rank = ((RANGE_RANK * n as f64).ceil() as usize).clamp(1, n.max(1)) - 1;
                    let expected: f64 = (0..=rank).map(|i| 1.0 / (n - i).max(1) as f64).sum();
                    (rank, (1.0 / expected) as f32)
                })
                .collect(),
            training_scratch: Vec::with_capacity(2 * config.training_cells as usize),
            sin_azimuth: (0..grid.n_azimuth).map(|a| grid.azimuth_deg(a).to_radians().sin() as f32).collect(),
            elevation_cos_sin: (0..grid.n_elevation)
                .map(|e| {
                    let (s, c) = grid.elevation_deg(e).to_radians().sin_cos();
                    (c as f32, s as f32)
                })
                .collect(),
            max_points: config.max_points as usize,
            points: Vec::with_capacity(config.max_points as usize),
            cells_of_points: Vec::with_capacity(config.max_points as usize),
            sidelobe: Vec::with_capacity(config.max_points as usize),
            candidates: vec![false; grid.n_azimuth],
            detections: 0,
        }
    }

    /// The detector with the default board's point spread ([`PointSpread::default_board`]):
    /// for frames known only by their header.
    pub fn for_default_board(config: &PointsConfig, grid: &Grid) -> Self {
        PointDetector::new(config, grid, PointSpread::default_board(grid, config.sidelobe_floor()))
    }

    /// The points of the last frame.
    pub fn points(&self) -> &[Point] {
        &self.points
    }

    /// Largest number of points [`PointDetector::detect`] returns.
    pub fn max_points(&self) -> usize {
        self.max_points
    }

    /// Detections of the last frame (sidelobes excluded) before `max_points` kept the strongest.
    pub fn detections(&self) -> usize {
        self.detections
    }

    /// The background power of range cell `r` in the last frame (mean noise-like power of its
    /// ring and the two beside it).
    pub fn ring_background(&self, r: usize) -> f32 {
        let t = self.ring_threshold[r];
        t * t / self.threshold_ratio
    }

    fn index(&self, r: usize, e: usize, a: usize) -> usize {
        (r * self.n_elevation + e) * self.n_azimuth + a
    }

    /// True when no neighbour of (r, e, a) is larger, and every neighbour of lower payload
    /// index is smaller (the tie rule).
    fn is_local_maximum(&self, cells: &[f32], r: usize, e: usize, a: usize, value: f32) -> bool {
        let around = |i: usize, n: usize| i.saturating_sub(1)..=(i + 1).min(n - 1);
        let centre = self.index(r, e, a);
        for nr in around(r, self.n_range) {
            for ne in around(e, self.n_elevation) {
                for na in around(a, self.n_azimuth) {
                    let i = self.index(nr, ne, na);
                    let neighbour = cells[i];
                    if neighbour > value || (i < centre && neighbour == value) {
                        return false;
                    }
                }
            }
        }
        true
    }

    /// The magnitude threshold of every searched range cell: `threshold_ratio` times the mean
    /// power that the median of the pooled subsample of rings r - 1, r, r + 1 stands for.
    fn ring_thresholds(&mut self, cells: &[f32]) {
        let angles = self.n_elevation * self.n_azimuth;
        for r in self.first_range..self.n_range {
            self.ring_scratch.clear();
            for ring in r.saturating_sub(1)..=(r + 1).min(self.n_range - 1) {
                let ring_cells = &cells[ring * angles..(ring + 1) * angles];
                self.ring_scratch.extend(ring_cells.iter().step_by(self.ring_stride));
            }
            let mid = self.ring_scratch.len() / 2;
            let median = *self.ring_scratch.select_nth_unstable_by(mid, f32::total_cmp).1;
            let background = median * median / std::f32::consts::LN_2;
            self.ring_threshold[r] = (self.threshold_ratio * background).sqrt();
        }
    }

    /// The range reference of (r, e, a): the mean noise power its training cells' ordered
    /// statistic stands for; infinite without training cells.
    fn range_reference(&mut self, cells: &[f32], r: usize, e: usize, a: usize) -> f32 {
        let reach = self.guard + self.training;
        let below = r.saturating_sub(reach)..r.saturating_sub(self.guard);
        let above = (r + self.guard + 1).min(self.n_range)..(r + reach + 1).min(self.n_range);
        self.training_scratch.clear();
        for tr in below.chain(above) {
            let v = cells[self.index(tr, e, a)];
            self.training_scratch.push(v * v);
        }
        let n = self.training_scratch.len();
        if n == 0 {
            return f32::INFINITY;
        }
        let (rank, scale) = self.range_rank[n];
        *self.training_scratch.select_nth_unstable_by(rank, f32::total_cmp).1 * scale
    }

    fn refined_point(&self, cells: &[f32], r: usize, e: usize, a: usize, value: f32) -> Point {
        let offset = |before: Option<usize>, after: Option<usize>| match (before, after) {
            (Some(b), Some(c)) => parabolic_offset(cells[b], value, cells[c]),
            _ => 0.0,
        };
        let dr = offset(
            r.checked_sub(1).map(|rr| self.index(rr, e, a)),
            (r + 1 < self.n_range).then(|| self.index(r + 1, e, a)),
        );
        let de = offset(
            e.checked_sub(1).map(|ee| self.index(r, ee, a)),
            (e + 1 < self.n_elevation).then(|| self.index(r, e + 1, a)),
        );
        let da = offset(
            a.checked_sub(1).map(|aa| self.index(r, e, aa)),
            (a + 1 < self.n_azimuth).then(|| self.index(r, e, a + 1)),
        );
        let range = self.range_start_m + (r as f64 + dr) * self.range_step_m;
        let azimuth = self.azimuth_start_deg + (a as f64 + da) * self.azimuth_step_deg;
        let elevation = self.elevation_start_deg + (e as f64 + de) * self.elevation_step_deg;
        let u = direction(azimuth.to_radians(), elevation.to_radians());
        let edge = |i: usize, n: usize, flag: u32| if i == 0 || i + 1 == n { flag } else { 0 };
        Point {
            x_m: (range * u[0]) as f32,
            y_m: (range * u[1]) as f32,
            z_m: (range * u[2]) as f32,
            intensity: value,
            range_m: range as f32,
            azimuth_deg: azimuth as f32,
            elevation_deg: elevation as f32,
            flags: edge(a, self.n_azimuth, POINT_FLAG_AZIMUTH_EDGE)
                | edge(e, self.n_elevation, POINT_FLAG_ELEVATION_EDGE)
                | edge(r, self.n_range, POINT_FLAG_RANGE_EDGE),
        }
    }

    fn keep(&mut self, point: Point, r: usize, e: usize, a: usize) {
        self.detections += 1;
        let (cos_el, sin_el) = self.elevation_cos_sin[e];
        let cell = (r, cos_el * self.sin_azimuth[a], sin_el);
        if self.points.len() < self.max_points {
            self.points.push(point);
            self.cells_of_points.push(cell);
            return;
        }
        let (weakest, w) =
            self.points.iter().enumerate().min_by(|a, b| a.1.intensity.total_cmp(&b.1.intensity)).unwrap();
        if point.intensity > w.intensity {
            self.points[weakest] = point;
            self.cells_of_points[weakest] = cell;
        }
    }

    /// The detections of one radio frame (`cells`, payload order of the grid).
    pub fn detect(&mut self, cells: &[f32]) -> &[Point] {
        assert_eq!(cells.len(), self.n_range * self.n_elevation * self.n_azimuth, "radio frame length");
        self.points.clear();
        self.cells_of_points.clear();
        self.detections = 0;
        self.ring_thresholds(cells);
        let n_az = self.n_azimuth;
        let mut mask = std::mem::take(&mut self.candidates);
        let quietest =
            self.ring_threshold[self.first_range.min(self.n_range)..].iter().fold(f32::INFINITY, |m, &t| m.min(t));
        let candidate_threshold = quietest * CANDIDATE_BACKGROUND_FACTOR.sqrt();
        for r in self.first_range..self.n_range {
            let ring_threshold = self.ring_threshold[r];
            for e in 0..self.n_elevation {
                let row_start = self.index(r, e, 0);
                let row = &cells[row_start..][..n_az];
                // Branch-free over the row (vectorised): above the candidates' threshold and a
                // maximum along azimuth (the tie rule: strictly above the lower-index neighbour);
                // then the few candidates one by one.
                let candidate = |value: f32, left: f32, right: f32| {
                    (value > candidate_threshold) & (value > left) & (value >= right)
                };
                let last = n_az - 1;
                let at = |a: usize| {
                    let left = if a > 0 { row[a - 1] } else { f32::NEG_INFINITY };
                    let right = if a < last { row[a + 1] } else { f32::NEG_INFINITY };
                    candidate(row[a], left, right)
                };
                mask[0] = at(0);
                mask[last] = at(last);
                if n_az > 2 {
                    let interior = row[1..last].iter().zip(&row[..last - 1]).zip(&row[2..]);
                    for (m, ((&v, &l), &rt)) in mask[1..last].iter_mut().zip(interior) {
                        *m = candidate(v, l, rt);
                    }
                }
                for a in (0..n_az).filter(|&a| mask[a]) {
                    let value = cells[row_start + a];
                    if !self.is_local_maximum(cells, r, e, a, value) {
                        continue;
                    }
                    // The lower of the two backgrounds: the ring's, then (only when needed) the
                    // range reference.
                    let above_background = value > ring_threshold
                        || value * value > self.threshold_ratio * self.range_reference(cells, r, e, a);
                    if above_background {
                        let point = self.refined_point(cells, r, e, a, value);
                        self.keep(point, r, e, a);
                    }
                }
            }
        }
        self.candidates = mask;
        self.reject_sidelobes();
        &self.points
    }

    /// Drops every point that the stronger points' point spreads explain (module docs, 3): the
    /// sidelobes of several points add at most in amplitude, so their sum is the bound.
    fn reject_sidelobes(&mut self) {
        self.sidelobe.clear();
        for (p, &(pr, pux, puz)) in self.points.iter().zip(&self.cells_of_points) {
            let spread: f32 = self
                .points
                .iter()
                .zip(&self.cells_of_points)
                .filter(|(q, _)| q.intensity > p.intensity)
                .map(|(q, &(qr, qux, quz))| {
                    q.intensity * self.spread.sidelobe_ratio(pr.abs_diff(qr), pux - qux, puz - quz)
                })
                .sum();
            self.sidelobe.push(p.intensity <= self.sidelobe_margin * spread);
        }
        let mut flags = self.sidelobe.iter();
        self.points.retain(|_| !flags.next().copied().unwrap_or(false));
        let mut flags = self.sidelobe.iter();
        self.cells_of_points.retain(|_| !flags.next().copied().unwrap_or(false));
        self.detections -= self.sidelobe.iter().filter(|&&s| s).count();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::GridConfig;
    use rascene_proto::numerology::OfdmNumerology;

    fn grid() -> Grid {
        GridConfig::default().resolve(&OfdmNumerology::default()).unwrap()
    }

    /// A frame of magnitude 1 everywhere plus Gaussian blobs (range bin, elevation cell,
    /// azimuth cell, fractional, and peak amplitude above the background).
    fn frame_with_blobs(grid: &Grid, blobs: &[(f64, f64, f64, f32)]) -> Vec<f32> {
        let mut cells = vec![1.0f32; grid.cells()];
        for r in 0..grid.n_range {
            for e in 0..grid.n_elevation {
                for a in 0..grid.n_azimuth {
                    for &(br, be, ba, amplitude) in blobs {
                        let d2 = (r as f64 - br).powi(2) + (e as f64 - be).powi(2) + (a as f64 - ba).powi(2);
                        if d2 < 16.0 {
                            cells[(r * grid.n_elevation + e) * grid.n_azimuth + a] +=
                                amplitude * (-d2 / 2.0).exp() as f32;
                        }
                    }
                }
            }
        }
        cells
    }

    #[test]
    fn each_blob_above_the_threshold_is_one_point_at_its_position() {
        let g = grid();
        let mut detector = PointDetector::for_default_board(&PointsConfig::default(), &g);
        // Peaks about 28 and 38 dB above the background's mean power, and one 4 dB (not detected).
        let blobs = [(30.3, 30.0, 40.0, 30.0), (50.0, 35.2, 80.7, 100.0), (60.0, 20.0, 20.0, 1.0)];
        let cells = frame_with_blobs(&g, &blobs);
        let points = detector.detect(&cells).to_vec();
        assert_eq!(points.len(), 2, "{points:?}");
        assert_eq!(detector.detections(), 2);
        for (p, &(br, be, ba, amplitude)) in points.iter().zip(&blobs) {
            let range = g.range_start_m() + br * g.range_step_m;
            let (azimuth, elevation) = (g.azimuth_deg(0) + ba, g.elevation_deg(0) + be);
            assert!((p.range_m as f64 - range).abs() < 0.15 * g.range_step_m, "{p:?} vs range {range}");
            assert!((p.azimuth_deg as f64 - azimuth).abs() < 0.15, "{p:?} vs azimuth {azimuth}");
            assert!((p.elevation_deg as f64 - elevation).abs() < 0.15, "{p:?} vs elevation {elevation}");
            let nearest = |x: f64| x.round() as usize;
            let cell = (nearest(br) * g.n_elevation + nearest(be)) * g.n_azimuth + nearest(ba);
            assert_eq!(p.intensity, cells[cell], "the intensity is the detected cell's magnitude");
            assert!(p.intensity > 0.9 * amplitude, "{p:?}");
            let u = direction(azimuth.to_radians(), elevation.to_radians());
            let want = u.map(|c| (c * range) as f32);
            let got = [p.x_m, p.y_m, p.z_m];
            let distance = got.iter().zip(want).map(|(a, b)| (a - b).powi(2)).sum::<f32>().sqrt();
            assert!(distance < 0.05, "{got:?} vs {want:?}");
        }
    }

    #[test]
    fn nothing_is_searched_before_min_range_and_the_strongest_are_kept() {
        let g = grid();
        // Bins 4 (0.49 m) and 20, 40, 60.
        let blobs =
            [(4.0, 30.0, 60.0, 100.0), (20.0, 30.0, 60.0, 20.0), (40.0, 30.0, 60.0, 50.0), (60.0, 30.0, 60.0, 30.0)];
        let cells = frame_with_blobs(&g, &blobs);
        let mut all = PointDetector::for_default_board(&PointsConfig { min_range_m: 0.0, ..Default::default() }, &g);
        assert_eq!(all.detect(&cells).len(), 4);
        let mut beyond = PointDetector::for_default_board(&PointsConfig::default(), &g);
        assert_eq!(beyond.detect(&cells).len(), 3, "the blob at 0.49 m lies before min_range_m = 1 m");
        let mut two = PointDetector::for_default_board(&PointsConfig { max_points: 2, ..Default::default() }, &g);
        let kept: Vec<f32> = two.detect(&cells).iter().map(|p| p.intensity).collect();
        assert_eq!((kept.len(), two.detections()), (2, 3));
        assert!(kept.iter().all(|&i| i > 25.0), "the two strongest (51, 31) are kept: {kept:?}");
        // Bin 8 (0.976 m) holds 1 m, the default min_range_m: a target at 1 m peaks there.
        let at_one_metre = frame_with_blobs(&g, &[(8.0, 30.0, 60.0, 20.0)]);
        assert_eq!(beyond.detect(&at_one_metre).len(), 1, "the cell holding min_range_m is searched");
        let nearer = frame_with_blobs(&g, &[(7.0, 30.0, 60.0, 20.0)]);
        assert_eq!(beyond.detect(&nearer).len(), 0, "bin 7 (0.85 m) ends before min_range_m");
    }

    #[test]
    fn sidelobes_of_a_strong_point_go_and_weak_points_the_pattern_separates_stay() {
        let g = grid();
        // Single cells over a background of 1: 60 dB above it at bin 40, boresight (azimuth cell
        // 60), elevation 0 (cell 30). Along range, 3 bins on: -30 dB (Hann's first sidelobe is
        // -31 dB there); 4 bins before: -14 dB. Across azimuth at the same range, 45 deg off:
        // -20 dB (the pattern is -46 dB there) and -35 dB (below the pattern's floor plus the
        // margin, -34 dB).
        let mut cells = vec![1.0f32; g.cells()];
        let at = |r: usize, a: usize| (r * g.n_elevation + 30) * g.n_azimuth + a;
        for (r, a, value) in [(40, 60, 1000.0), (43, 60, 31.6), (36, 60, 200.0), (40, 105, 100.0), (40, 15, 17.8)] {
            cells[at(r, a)] = value;
        }
        let mut detector = PointDetector::for_default_board(&PointsConfig::default(), &g);
        let mut found: Vec<(f32, f32)> = detector.detect(&cells).iter().map(|p| (p.range_m, p.azimuth_deg)).collect();
        found.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
        let bin = |b: f64| (b * g.range_step_m) as f32;
        let want = [(bin(36.0), 0.0), (bin(40.0), 0.0), (bin(40.0), 45.0)];
        assert_eq!(found.len(), 3, "{found:?}");
        for ((range, azimuth), (want_range, want_azimuth)) in found.iter().zip(want) {
            assert!((range - want_range).abs() < 0.01 && (azimuth - want_azimuth).abs() < 0.1, "{found:?}");
        }
        assert_eq!(detector.detections(), 3);
        // Without a margin or floor, the bare pattern and window: the -35 dB one 45 deg off
        // (pattern -46 dB, -40 dB with the half-cell envelope) and the -30 dB one 3 bins on
        // (window -31 dB) stay too.
        let config = PointsConfig { sidelobe_margin_db: 0.0, sidelobe_floor_db: -120.0, ..Default::default() };
        assert_eq!(PointDetector::for_default_board(&config, &g).detect(&cells).len(), 5);
    }

    #[test]
    fn two_equal_points_a_main_lobe_apart_are_both_kept() {
        let g = grid();
        // 3 range bins apart (0.37 m) in one direction, and 16 cells (deg) apart at one range.
        let blobs =
            [(30.0, 30.0, 60.0, 100.0), (33.0, 30.0, 60.0, 90.0), (50.0, 30.0, 52.0, 100.0), (50.0, 30.0, 68.0, 90.0)];
        let points =
            PointDetector::for_default_board(&PointsConfig::default(), &g).detect(&frame_with_blobs(&g, &blobs)).len();
        assert_eq!(points, 4);
    }

    #[test]
    fn points_at_the_grid_edges_are_flagged_and_not_moved_past_the_edge() {
        let g = grid();
        let last_range = (g.n_range - 1) as f64;
        let blobs = [
            (30.0, 30.0, 0.0, 100.0),
            (40.0, 30.0, 120.0, 100.0),
            (50.0, 60.0, 60.0, 100.0),
            (last_range, 30.0, 60.0, 100.0),
            (60.0, 30.0, 60.0, 100.0),
        ];
        let cells = frame_with_blobs(&g, &blobs);
        let mut detector = PointDetector::for_default_board(&PointsConfig::default(), &g);
        let mut points = detector.detect(&cells).to_vec();
        points.sort_by(|a, b| a.range_m.total_cmp(&b.range_m));
        assert_eq!(points.len(), 5, "{points:?}");
        let flags: Vec<u32> = points.iter().map(|p| p.flags).collect();
        assert_eq!(
            flags,
            [POINT_FLAG_AZIMUTH_EDGE, POINT_FLAG_AZIMUTH_EDGE, POINT_FLAG_ELEVATION_EDGE, 0, POINT_FLAG_RANGE_EDGE]
        );
        assert_eq!((points[0].azimuth_deg, points[1].azimuth_deg), (-60.0, 60.0));
        assert_eq!(points[2].elevation_deg, 30.0);
        assert_eq!(points[4].range_m, (last_range * g.range_step_m) as f32);
    }

    #[test]
    fn the_background_of_a_ring_is_its_median_power_over_ln_2() {
        let g = grid();
        let mut cells = vec![1.0f32; g.cells()];
        // Ring 50 at magnitude 2 (with its neighbours at 1, the pooled median stays 1) and rings
        // 59 to 61 at 3.
        let angles = g.angles();
        cells[50 * angles..51 * angles].fill(2.0);
        cells[59 * angles..62 * angles].fill(3.0);
        let mut detector = PointDetector::for_default_board(&PointsConfig::default(), &g);
        detector.detect(&cells);
        let ln2 = std::f32::consts::LN_2;
        for (r, want) in [(20, 1.0 / ln2), (50, 1.0 / ln2), (60, 9.0 / ln2)] {
            let got = detector.ring_background(r);
            assert!((got - want).abs() < 1e-4 * want, "ring {r}: {got} against {want}");
        }
    }

    #[test]
    fn a_one_azimuth_grid_is_searched_too() {
        let config = GridConfig { azimuth_min_deg: 0.0, azimuth_max_deg: 0.0, ..Default::default() };
        let g = config.resolve(&OfdmNumerology::default()).unwrap();
        assert_eq!(g.n_azimuth, 1);
        let cells = frame_with_blobs(&g, &[(40.0, 30.0, 0.0, 100.0)]);
        let points = PointDetector::for_default_board(&PointsConfig::default(), &g).detect(&cells).to_vec();
        assert_eq!(points.len(), 1, "{points:?}");
        assert!((points[0].range_m - (40.0 * g.range_step_m) as f32).abs() < 0.01, "{points:?}");
    }

    #[test]
    fn a_plateau_is_one_point() {
        let g = grid();
        let mut cells = vec![1.0f32; g.cells()];
        let at = |r: usize, a: usize| (r * g.n_elevation + 30) * g.n_azimuth + a;
        for (r, a) in [(40, 60), (40, 61), (41, 60), (41, 61)] {
            cells[at(r, a)] = 50.0;
        }
        let mut detector = PointDetector::for_default_board(&PointsConfig::default(), &g);
        let points = detector.detect(&cells);
        assert_eq!(points.len(), 1, "{points:?}");
        // The parabolic refinement puts it at the plateau's centre, half a cell on in range and azimuth.
        assert_eq!((points[0].range_m, points[0].azimuth_deg), ((40.5 * g.range_step_m) as f32, 0.5));
    }

    /// Frames of independent Rayleigh noise the false-alarm test runs (12 M cells).
    const NOISE_FRAMES: usize = 20;

    #[test]
    fn frames_of_rayleigh_noise_have_no_points() {
        // Independent cells: more independent chances than a beamformed frame, whose angular
        // field has some 45 degrees of freedom per ring.
        let g = grid();
        let mut detector = PointDetector::for_default_board(&PointsConfig::default(), &g);
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut cells = vec![0.0f32; g.cells()];
        let mut points = 0;
        for _ in 0..NOISE_FRAMES {
            for c in cells.iter_mut() {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                let u = ((state >> 11) as f64 + 1.0) / (1u64 << 53) as f64;
                *c = (-2.0 * u.ln()).sqrt() as f32;
            }
            points += detector.detect(&cells).len();
        }
        assert_eq!(points, 0, "{points} points in {NOISE_FRAMES} frames of noise");
    }

    #[test]
    fn bad_points_config_names_the_key_and_range() {
        let e = PointsConfig { threshold_db: 70.0, ..Default::default() }.validate().unwrap_err().to_string();
        assert!(e.contains("outputs.points.threshold_db") && e.contains("0 to 60 dB"), "{e}");
        let e = PointsConfig { max_points: 0, ..Default::default() }.validate().unwrap_err().to_string();
        assert!(e.contains("outputs.points.max_points"), "{e}");
        let e = PointsConfig { training_cells: 0, ..Default::default() }.validate().unwrap_err().to_string();
        assert!(e.contains("outputs.points.training_cells") && e.contains("1 to 64"), "{e}");
        let e = PointsConfig { sidelobe_margin_db: 31.0, ..Default::default() }.validate().unwrap_err().to_string();
        assert!(e.contains("outputs.points.sidelobe_margin_db") && e.contains("0 to 30 dB"), "{e}");
        let e = PointsConfig { sidelobe_floor_db: 1.0, ..Default::default() }.validate().unwrap_err().to_string();
        assert!(e.contains("outputs.points.sidelobe_floor_db") && e.contains("-120 to 0 dB"), "{e}");
    }
}
