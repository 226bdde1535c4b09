//! The radio frame's point spread function: how a point target's response spreads over the
//! other cells of the grid, for telling a detection from another detection's sidelobe.
//!
//! A point target's cells are the product of two factors (far field, the band 1.8 % of the
//! carrier):
//!
//! - along range, the range window's response, |H(t)| / |H(0)| with
//!   H(t) = sum_i w_i exp(j 2 pi k_i t / N) over the valid subcarriers k_i (window w_i, IFFT
//!   length N, t in range cells from the target's delay);
//! - across angle, the array's two-way pattern, |sum_v c_v exp(j k (du_x x_v + du_z z_v))| /
//!   sum_v c_v over the virtual elements v (c_v pairs each, as the beamformer adds them), a
//!   function of the difference du of the direction cosines u_x = cos(el) sin(az),
//!   u_z = sin(el) of the steered and the true direction. (The y coordinates of the elements
//!   are ignored: they are equal for every panel array, and then leave |s| unchanged.)
//!
//! Neither the target nor its sidelobe lies on a cell centre: each lies within half a cell of
//! its detected cell on every axis. [`PointSpread::sidelobe_ratio`] therefore gives the largest
//! ratio the response can have between a cell `d` cells away and the target's own peak cell
//! over those offsets (an envelope). A local maximum cannot lie on the monotonic slope of
//! another target's main lobe, so the main lobe counts only where the other factor is a
//! sidelobe: the ratio is max(range main lobe x angular sidelobe, range sidelobe x angular
//! pattern). The main lobe is bounded by the first null along range, and by the ellipse through
//! the first nulls along du_x and du_z across angle.

use rascene_proto::geometry::ArrayGeometry;
use rascene_proto::numerology::OfdmNumerology;

use super::beamformer::VirtualArray;
use super::grid::Grid;
use super::window::RangeWindow;

/// Range response samples per range cell (for the first null and the half-cell envelope).
const RANGE_SAMPLES_PER_CELL: usize = 16;

/// Finest step of the angular table in direction cosine: the pattern's lobes are some 0.1 wide
/// for the default 15-column virtual array, and a finer table only costs memory.
const MIN_ANGLE_STEP: f64 = 0.004;

/// Where the first null is sought along each axis of the pattern, direction cosine.
const MAX_FIRST_NULL: f64 = 2.0;

/// The envelopes of the radio frame's point spread function (module docs), built once.
#[derive(Debug, Clone)]
pub struct PointSpread {
    /// Per whole range-cell offset d: the largest |H(d - x)| / |H(x)|, |x| <= 1/2, over all of
    /// the response (`range_full`) and beyond the main lobe only (`range_side`).
    range_full: Vec<f32>,
    range_side: Vec<f32>,
    /// Direction-cosine step of the angular tables, and their extent: du_x in 0..=nx steps
    /// (the pattern is symmetric, P(du) = P(-du)), du_z in -nz..=nz steps.
    angle_step: f64,
    nx: usize,
    nz: usize,
    /// The two-way pattern's envelope, `[ix * (2 nz + 1) + (iz + nz)]`: all of it, and beyond the
    /// main lobe only (there floored at `floor`).
    angle_full: Vec<f32>,
    angle_side: Vec<f32>,
}

impl PointSpread {
    /// The point spread of the frames of `grid` measured with `geometry`, `numerology` and
    /// `window`. `floor` (amplitude ratio) bounds the angular sidelobes from below: the
    /// measured array's element errors fill the pattern's nulls. Takes some milliseconds.
    pub fn new(
        geometry: &ArrayGeometry,
        numerology: &OfdmNumerology,
        window: RangeWindow,
        grid: &Grid,
        floor: f32,
    ) -> Self {
        let (range_full, range_side) = range_envelopes(numerology, window, grid);
        let array = VirtualArray::new(geometry);
        let k = 2.0 * std::f64::consts::PI / numerology.wavelength_m();
        let step_rad = grid.azimuth_step_deg.min(grid.elevation_step_deg).to_radians();
        // A target and its sidelobe each lie within half a cell of their cells: one cell in all,
        // at most one angular step in direction cosine (d u / d angle <= 1).
        let angle_step = (0.5 * step_rad).max(MIN_ANGLE_STEP);
        let reach = (step_rad / angle_step).ceil() as usize;
        let extent = |angles: &mut dyn Iterator<Item = f64>| angles.fold(0.0f64, |m, s| m.max(s.abs()));
        let max_ux = extent(&mut (0..grid.n_azimuth).flat_map(|a| {
            let az = grid.azimuth_deg(a).to_radians().sin();
            [grid.elevation_deg(0), grid.elevation_deg(grid.n_elevation - 1), 0.0].map(|el| el.to_radians().cos() * az)
        }));
        let max_uz = extent(&mut (0..grid.n_elevation).map(|e| grid.elevation_deg(e).to_radians().sin()));
        let nx = (2.0 * max_ux / angle_step).ceil() as usize + reach + 1;
        let nz = (2.0 * max_uz / angle_step).ceil() as usize + reach + 1;
        let pattern = TwoWayPattern::new(&array, k);
        let (null_x, null_z) = (pattern.first_null(1.0, 0.0, angle_step), pattern.first_null(0.0, 1.0, angle_step));
        let rows = 2 * nz + 1;
        let mut raw_full = vec![0.0f32; (nx + 1) * rows];
        let mut raw_side = vec![0.0f32; (nx + 1) * rows];
        for ix in 0..=nx {
            let dx = ix as f64 * angle_step;
            let row_sums = pattern.row_sums(dx);
            for iz in 0..rows {
                let dz = (iz as f64 - nz as f64) * angle_step;
                let value = pattern.value(&row_sums, dz) as f32;
                raw_full[ix * rows + iz] = value;
                let in_main_lobe = (dx / null_x).powi(2) + (dz / null_z).powi(2) < 1.0;
                raw_side[ix * rows + iz] = if in_main_lobe { 0.0 } else { value.max(floor) };
            }
        }
        // The straddle of the target's own cell: its peak cell is at most half a cell off.
        let half = 0.5 * step_rad;
        let straddle = pattern.value(&pattern.row_sums(half), half).max(1e-3) as f32;
        let envelope = |raw: &[f32]| {
            let mut out = vec![0.0f32; raw.len()];
            for ix in 0..=nx {
                for iz in 0..rows {
                    let mut largest = 0.0f32;
                    for jx in ix as isize - reach as isize..=(ix + reach) as isize {
                        for jz in iz.saturating_sub(reach)..=(iz + reach).min(rows - 1) {
                            // Negative du_x mirrors through the origin.
                            let (jx, jz) = if jx < 0 { ((-jx) as usize, rows - 1 - jz) } else { (jx as usize, jz) };
                            if jx <= nx {
                                largest = largest.max(raw[jx * rows + jz]);
                            }
                        }
                    }
                    out[ix * rows + iz] = (largest / straddle).min(1.0);
                }
            }
            out
        };
        PointSpread {
            range_full,
            range_side,
            angle_step,
            nx,
            nz,
            angle_full: envelope(&raw_full),
            angle_side: envelope(&raw_side),
        }
    }

    /// The default board's (default geometry and numerology, Hann window) on `grid`: for frames
    /// known only by their header (`rascene quicklook`).
    pub fn default_board(grid: &Grid, floor: f32) -> Self {
        let numerology = OfdmNumerology::default();
        let geometry = ArrayGeometry::default_for_wavelength(numerology.wavelength_m());
        PointSpread::new(&geometry, &numerology, RangeWindow::Hann, grid, floor)
    }

    /// The largest amplitude ratio a point target's response can have between a local maximum
    /// `range_cells` away and `du_x`, `du_z` (direction cosine differences of the two cells)
    /// off, and the target's own peak cell; 0 where only the target's main lobe lies there.
    pub fn sidelobe_ratio(&self, range_cells: usize, du_x: f32, du_z: f32) -> f32 {
        let range = range_cells.min(self.range_full.len() - 1);
        let (range_full, range_side) = (self.range_full[range], self.range_side[range]);
        let (du_x, du_z) = if du_x < 0.0 { (-du_x, -du_z) } else { (du_x, du_z) };
        let ix = (du_x as f64 / self.angle_step).round() as usize;
        let iz = (du_z as f64 / self.angle_step).round() as isize + self.nz as isize;
        let rows = 2 * self.nz + 1;
        if ix > self.nx || iz < 0 || iz as usize >= rows {
            return range_side;
        }
        let i = ix * rows + iz as usize;
        (range_full * self.angle_side[i]).max(range_side * self.angle_full[i])
    }
}

/// The range envelopes (full, beyond the main lobe) per whole range-cell offset, for every
/// offset the grid holds.
fn range_envelopes(numerology: &OfdmNumerology, window: RangeWindow, grid: &Grid) -> (Vec<f32>, Vec<f32>) {
    let valid = numerology.valid_subcarriers;
    let mut weights: Vec<f64> = window.coefficients(valid).iter().map(|&w| w as f64).collect();
    let mut offsets: Vec<f64> = (0..valid).map(|i| numerology.subcarrier_offset(i) as f64).collect();
    // The CIR extraction fills the empty DC subcarrier with the mean of its windowed neighbours
    // (`dsp::cir`): for the ranges of the grid, the value a contiguous band would have there.
    if let Some(above) = offsets.iter().position(|&k| k > 0.0).filter(|&i| i > 0 && !offsets.contains(&0.0)) {
        weights.push(0.5 * (weights[above - 1] + weights[above]));
        offsets.push(0.0);
    }
    let n = grid.ifft_size as f64;
    let response = |t: f64| {
        let (mut re, mut im) = (0.0f64, 0.0f64);
        for (&w, &k) in weights.iter().zip(&offsets) {
            let (s, c) = (2.0 * std::f64::consts::PI * k * t / n).sin_cos();
            re += w * c;
            im += w * s;
        }
        re.hypot(im)
    };
    let peak = response(0.0);
    let cells = grid.n_range + 1;
    let samples: Vec<f64> = (0..=cells * RANGE_SAMPLES_PER_CELL)
        .map(|i| response(i as f64 / RANGE_SAMPLES_PER_CELL as f64) / peak)
        .collect();
    let first_null =
        (1..samples.len() - 1).find(|&i| samples[i] <= samples[i - 1] && samples[i] <= samples[i + 1]).unwrap_or(0);
    let at = |i: isize, side: bool| {
        let i = i.unsigned_abs().min(samples.len() - 1);
        if side && i < first_null {
            0.0
        } else {
            samples[i]
        }
    };
    let half = RANGE_SAMPLES_PER_CELL as isize / 2;
    let envelope = |side: bool| -> Vec<f32> {
        (0..grid.n_range)
            .map(|d| {
                let d = (d * RANGE_SAMPLES_PER_CELL) as isize;
                (-half..=half).map(|x| at(d - x, side) / at(x, false)).fold(0.0, f64::max).min(1.0) as f32
            })
            .collect()
    };
    (envelope(false), envelope(true))
}

/// The two-way pattern of a virtual array, evaluated row by row (elements of equal z).
struct TwoWayPattern {
    /// Per row: its z and its elements' (x, pairs).
    rows: Vec<(f64, Vec<(f64, f64)>)>,
    k: f64,
    pairs: f64,
}

impl TwoWayPattern {
    fn new(array: &VirtualArray, k: f64) -> Self {
        let counts = array.pairs_per_element();
        let pairs = counts.iter().sum::<usize>() as f64;
        let mut rows: Vec<(f64, Vec<(f64, f64)>)> = Vec::new();
        for (p, &c) in array.positions_m().iter().zip(&counts) {
            let c = c as f64;
            match rows.iter_mut().find(|(z, _)| (z - p[2]).abs() < 1e-7) {
                Some((_, elements)) => elements.push((p[0], c)),
                None => rows.push((p[2], vec![(p[0], c)])),
            }
        }
        TwoWayPattern { rows, k, pairs }
    }

    /// Per row, sum_v c_v exp(j k du_x x_v).
    fn row_sums(&self, du_x: f64) -> Vec<(f64, f64)> {
        self.rows
            .iter()
            .map(|(_, elements)| {
                elements.iter().fold((0.0, 0.0), |(re, im), &(x, c)| {
                    let (s, co) = (self.k * du_x * x).sin_cos();
                    (re + c * co, im + c * s)
                })
            })
            .collect()
    }

    /// The normalised pattern at (du_x of `row_sums`, du_z).
    fn value(&self, row_sums: &[(f64, f64)], du_z: f64) -> f64 {
        let (mut re, mut im) = (0.0, 0.0);
        for ((z, _), &(sr, si)) in self.rows.iter().zip(row_sums) {
            let (s, c) = (self.k * du_z * z).sin_cos();
            re += c * sr - s * si;
            im += c * si + s * sr;
        }
        re.hypot(im) / self.pairs
    }

    /// The first local minimum of the pattern along (x, z) from the origin, direction cosine.
    fn first_null(&self, x: f64, z: f64, step: f64) -> f64 {
        let fine = step / 4.0;
        let at = |t: f64| self.value(&self.row_sums(t * x), t * z);
        let mut previous = at(0.0);
        let mut t = fine;
        while t < MAX_FIRST_NULL {
            let value = at(t);
            if value > previous {
                return t - fine;
            }
            previous = value;
            t += fine;
        }
        MAX_FIRST_NULL
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::GridConfig;

    fn spread() -> PointSpread {
        let grid = GridConfig::default().resolve(&OfdmNumerology::default()).unwrap();
        PointSpread::default_board(&grid, 0.0)
    }

    fn db(ratio: f32) -> f32 {
        20.0 * ratio.max(1e-12).log10()
    }

    #[test]
    fn range_sidelobes_of_hann_and_no_main_lobe_local_maxima() {
        let s = spread();
        // Within the main lobe (first null at 2 resolution cells, 2.3 range cells) no local
        // maximum can come from the target: 0 at the same direction.
        assert_eq!(s.sidelobe_ratio(1, 0.0, 0.0), 0.0);
        // Hann's first sidelobe, -31 dB, 3 cells on (with the half-cell envelope: a few dB more).
        let three = db(s.sidelobe_ratio(3, 0.0, 0.0));
        assert!((-31.0..-20.0).contains(&three), "{three} dB");
        // 18 dB per octave: far below at 20 cells.
        let twenty = db(s.sidelobe_ratio(20, 0.0, 0.0));
        assert!(twenty < -55.0, "{twenty} dB");
    }

    #[test]
    fn angular_sidelobes_follow_the_array_pattern() {
        let s = spread();
        let du = |az: f64| (az.to_radians().sin()) as f32;
        // 4 deg off: main lobe only.
        assert_eq!(s.sidelobe_ratio(0, du(4.0), 0.0), 0.0);
        // 45 deg off at the same range: far down (the issue's -46 dB, with the envelope).
        let at_45 = db(s.sidelobe_ratio(0, du(45.0), 0.0));
        assert!(at_45 < -30.0, "{at_45} dB");
        // Every ratio is at most 1 and symmetric.
        for az in [10.0, 16.0, 25.0, 60.0] {
            let (plus, minus) = (s.sidelobe_ratio(0, du(az), 0.05), s.sidelobe_ratio(0, -du(az), -0.05));
            assert_eq!(plus, minus);
            assert!(plus <= 1.0);
        }
    }
}
