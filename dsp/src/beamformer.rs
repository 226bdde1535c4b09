//! Beamforming, the seed paper's Eq. (3):
//!
//! s(n, theta, phi) = | sum_i sum_j w_ij(theta, phi) h_ij(n) |,
//! w_ij = exp(-j k u . (p_ti + p_rj)),  u = [cos(phi) sin(theta), cos(phi) cos(theta), sin(phi)],
//!
//! with k = 2 pi / lambda at the carrier. (The paper's Eq. (1) writes u without the unit norm;
//! this is the direction its text describes.) The far-field two-way phase of pair (i, j)
//! depends only on the sum p_ti + p_rj, its virtual element: pairs that share one are added
//! first (256 pairs of the default array fall on 45 virtual elements).
//!
//! When the virtual elements lie in one plane y = const (every panel array does), the steering
//! vector factors, w = exp(-jk u_y y) exp(-jk sin(phi) z) exp(-jk cos(phi) sin(theta) x), and the
//! first factor is common to all elements (it leaves |s| unchanged). Per elevation, the rows
//! of equal x are combined first (z factor); then, with the x positions mirrored about their
//! centre x_c (missing mirror positions count as elements of zero signal), each mirror pair
//! (x_c + d, x_c - d) of combined CIRs c+, c- enters as E = c+ + c- and O = c+ - c-:
//!
//! s(+-v) = A -+ jB,  A = sum E cos(k v d),  B = sum O sin(k v d),  v = cos(phi) |sin(theta)|,
//!
//! real weights (half the multiplies of complex ones), and one A, B per mirrored pair of
//! azimuths. For the default 3 x 15 virtual array on 61 x 121 angles and 82 range bins that is
//! 9.2 M real multiply-adds per frame, against 109 M of the unfactored product (the general
//! path, kept for non-planar geometries).

use std::mem::MaybeUninit;

use nalgebra::DMatrix;
use rascene_proto::geometry::{direction, ArrayGeometry};
use rascene_proto::Complex32;

use super::grid::Grid;
/// Virtual elements p_t + p_r of the Tx/Rx pairs, and which pair falls on which.
#[derive(Debug, Clone)]
pub struct VirtualArray {
    positions_m: Vec<[f64; 3]>,
    /// `pair_element[tx * n_rx + rx]`.
    pair_element: Vec<usize>,
    n_rx: usize,
}

/// Positions closer than this are one virtual element.
const VIRTUAL_ELEMENT_TOLERANCE_M: f64 = 1e-7;

impl VirtualArray {
    pub fn new(geometry: &ArrayGeometry) -> Self {
        let mut positions_m: Vec<[f64; 3]> = Vec::new();
        let mut pair_element = Vec::with_capacity(geometry.tx_elements_m.len() * geometry.rx_elements_m.len());
        for t in &geometry.tx_elements_m {
            for r in &geometry.rx_elements_m {
                let p = [t[0] + r[0], t[1] + r[1], t[2] + r[2]];
                let found =
                    positions_m.iter().position(|q| (0..3).all(|c| (q[c] - p[c]).abs() < VIRTUAL_ELEMENT_TOLERANCE_M));
                let index = found.unwrap_or_else(|| {
                    positions_m.push(p);
                    positions_m.len() - 1
                });
                pair_element.push(index);
            }
        }
        VirtualArray { positions_m, pair_element, n_rx: geometry.rx_elements_m.len() }
    }

    pub fn len(&self) -> usize {
        self.positions_m.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions_m.is_empty()
    }

    pub fn element_of_pair(&self, tx: usize, rx: usize) -> usize {
        self.pair_element[tx * self.n_rx + rx]
    }

    pub fn positions_m(&self) -> &[[f64; 3]] {
        &self.positions_m
    }

    /// How many Tx/Rx pairs fall on each virtual element (the beamformer adds them all).
    pub fn pairs_per_element(&self) -> Vec<usize> {
        let mut counts = vec![0; self.len()];
        for &element in &self.pair_element {
            counts[element] += 1;
        }
        counts
    }
}

/// Per-frame summary of the beamformed cells.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameStatistics {
    pub peak: f32,
    pub noise_floor: f32,
}

/// At most this many cells enter the median of the noise floor (a regular subsample).
const NOISE_FLOOR_SAMPLES: usize = 1 << 16;

/// The first range cell whose cells enter the noise floor: the far half of the range axis. The
/// Tx->Rx leakage lies at zero range, far above the noise (70 dB and more without a background
/// calibration), and its range sidelobes fall with distance (18 dB per octave for Hann): in the
/// near half of the default 0-10 m axis they fill the first 1.5-2 m and held the median of all
/// cells 0.7-1.4 dB above the noise. Halfway out (5 m by default, 41 resolution cells) the
/// Hann skirt of a 100 dB leakage is below the noise.
pub fn noise_floor_first_range_cell(grid: &Grid) -> usize {
    grid.n_range / 2
}

/// Coordinates closer than this are one row, one column, or mirror images.
const GRID_TOLERANCE_M: f64 = 1e-7;

/// The factored path is taken when the planar virtual array fills at least this share of its
/// mirrored rows x columns grid (zero elements cost work).
const MIN_GRID_FILL: f64 = 0.25;

pub struct Beamformer {
    angles: usize,
    n_range: usize,
    n_virtual: usize,
    steering: Steering,
    /// The noise floor's subsample: every `noise_stride`-th cell from `noise_first_cell` on.
    noise_first_cell: usize,
    noise_stride: usize,
    noise_scratch: Vec<f32>,
}

enum Steering {
    Factored(Box<FactoredSteering>),
    /// Any geometry: one real product with the 2A x 2V table [[Re w, -Im w], [Im w, Re w]].
    Full {
        table: DMatrix<f32>,
        /// 2A x n_range; column n holds Re s then Im s of every angle at range bin n.
        product: DMatrix<f32>,
    },
}

/// Azimuth classes are processed in blocks of this many (the weight tables are padded with
/// zero classes to a multiple): the block's accumulators stay in vector registers.
const CLASS_BLOCK: usize = 16;

/// The planar factorisation (module docs).
struct FactoredSteering {
    n_range: usize,
    n_elevation: usize,
    n_azimuth: usize,
    /// Virtual element at (column, row) of the x/z grid, `column * rows + row`.
    element_at: Vec<Option<usize>>,
    rows: usize,
    /// `z_weights[e * rows + row]` = exp(-jk sin(phi_e) z_row).
    z_weights: Vec<Complex32>,
    /// Columns entering E, each (plus column, minus column); the centre column (d = 0) has no
    /// minus column.
    even_columns: Vec<(usize, Option<usize>)>,
    /// Mirror pairs (plus, minus) entering O.
    odd_columns: Vec<(usize, usize)>,
    /// Azimuth classes of equal |sin(theta)|, padded to a multiple of [`CLASS_BLOCK`].
    classes: usize,
    /// Per elevation, per E (O) entry m, per class: cos(k v d_m) (sin(k v d_m)), class fastest.
    cos_weights: Vec<f32>,
    sin_weights: Vec<f32>,
    /// Where each azimuth's magnitude is in `magnitudes`: its class (theta >= 0, s = A - jB) or
    /// `classes` + its class (theta < 0, s = A + jB).
    azimuth_source: Vec<usize>,
    /// 1 where a class has a member azimuth of that sign, else 0: `magnitudes` layout. Keeps
    /// the magnitudes of absent azimuths (and of the padding) out of the frame's peak.
    member_mask: Vec<f32>,
    /// Scratch per range bin: the mirror sums (differences) of every row, all real parts
    /// then all imaginary parts, `[row * M + m]`.
    row_even: Vec<f32>,
    row_odd: Vec<f32>,
    /// Scratch per (range bin, elevation): E and O (M real parts, then M imaginary parts) and
    /// |s| of every class for both signs of theta.
    even: Vec<f32>,
    odd: Vec<f32>,
    magnitudes: Vec<f32>,
}

impl FactoredSteering {
    /// `None` when the virtual array is not planar (y = const) or too sparse on its grid.
    fn new(grid: &Grid, virtual_array: &VirtualArray, k: f64) -> Option<Self> {
        let positions = virtual_array.positions_m();
        let y0 = positions.first()?[1];
        if positions.iter().any(|p| (p[1] - y0).abs() > GRID_TOLERANCE_M) {
            return None;
        }
        let zs = distinct(positions.iter().map(|p| p[2]));
        let x_min = positions.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min);
        let x_max = positions.iter().map(|p| p[0]).fold(f64::NEG_INFINITY, f64::max);
        let x_centre = 0.5 * (x_min + x_max);
        let xs = distinct(positions.iter().flat_map(|p| [p[0], 2.0 * x_centre - p[0]]));
        let (columns, rows) = (xs.len(), zs.len());
        if (positions.len() as f64) < MIN_GRID_FILL * (columns * rows) as f64 {
            return None;
        }
        let index_of = |values: &[f64], v: f64| values.iter().position(|&w| (w - v).abs() < GRID_TOLERANCE_M);
        let mut element_at = vec![None; columns * rows];
        for (element, p) in positions.iter().enumerate() {
            let (column, row) = (index_of(&xs, p[0])?, index_of(&zs, p[2])?);
            element_at[column * rows + row] = Some(element);
        }
        // xs ascends and is symmetric about x_centre: column c mirrors columns - 1 - c.
        let mut even_columns = Vec::new();
        let mut odd_columns = Vec::new();
        let mut offsets_even = Vec::new();
        let mut offsets_odd = Vec::new();
        for (plus, &x) in xs.iter().enumerate().skip(columns / 2) {
            let minus = columns - 1 - plus;
            let d = x - x_centre;
            if plus == minus {
                even_columns.push((plus, None));
                offsets_even.push(0.0);
            } else {
                even_columns.push((plus, Some(minus)));
                offsets_even.push(d);
                odd_columns.push((plus, minus));
                offsets_odd.push(d);
            }
        }
        // Classes of |sin(theta)|, each holding at most one azimuth of either sign.
        let mut class_sines: Vec<f64> = Vec::new();
        let mut class_members: Vec<[bool; 2]> = Vec::new();
        let mut azimuth_class = Vec::with_capacity(grid.n_azimuth);
        for a in 0..grid.n_azimuth {
            let sine = grid.azimuth_deg(a).to_radians().sin();
            let side = usize::from(sine < 0.0);
            let class = (0..class_sines.len())
                .find(|&c| (class_sines[c] - sine.abs()).abs() < 1e-12 && !class_members[c][side])
                .unwrap_or_else(|| {
                    class_sines.push(sine.abs());
                    class_members.push([false; 2]);
                    class_sines.len() - 1
                });
            class_members[class][side] = true;
            azimuth_class.push((class, side));
        }
        let classes = class_sines.len().next_multiple_of(CLASS_BLOCK);
        let azimuth_source = azimuth_class.iter().map(|&(class, side)| side * classes + class).collect();
        let mut member_mask = vec![0.0; 2 * classes];
        for (class, members) in class_members.iter().enumerate() {
            for (side, &present) in members.iter().enumerate() {
                member_mask[side * classes + class] = f32::from(u8::from(present));
            }
        }
        let n_el = grid.n_elevation;
        let mut z_weights = Vec::with_capacity(n_el * rows);
        let mut cos_weights = Vec::with_capacity(n_el * classes * offsets_even.len());
        let mut sin_weights = Vec::with_capacity(n_el * classes * offsets_odd.len());
        let padded = |weights: &mut Vec<f32>, f: &dyn Fn(f64) -> f64| {
            weights.extend(class_sines.iter().map(|&s| f(s) as f32));
            weights.resize(weights.len() + classes - class_sines.len(), 0.0);
        };
        for e in 0..n_el {
            let (sin_el, cos_el) = grid.elevation_deg(e).to_radians().sin_cos();
            z_weights.extend(zs.iter().map(|z| {
                let (im, re) = (-k * sin_el * z).sin_cos();
                Complex32::new(re as f32, im as f32)
            }));
            for &d in &offsets_even {
                padded(&mut cos_weights, &|s| (k * cos_el * s * d).cos());
            }
            for &d in &offsets_odd {
                padded(&mut sin_weights, &|s| (k * cos_el * s * d).sin());
            }
        }
        Some(FactoredSteering {
            n_range: grid.n_range,
            n_elevation: n_el,
            n_azimuth: grid.n_azimuth,
            element_at,
            rows,
            z_weights,
            row_even: vec![0.0; 2 * rows * even_columns.len()],
            row_odd: vec![0.0; 2 * rows * odd_columns.len()],
            even: vec![0.0; 2 * even_columns.len()],
            odd: vec![0.0; 2 * odd_columns.len()],
            magnitudes: vec![0.0; 2 * classes],
            even_columns,
            odd_columns,
            classes,
            cos_weights,
            sin_weights,
            azimuth_source,
            member_mask,
        })
    }

    /// Writes |s| of every cell and returns the peak.
    fn form(&mut self, g: &DMatrix<f32>, out: &mut [MaybeUninit<f32>]) -> f32 {
        let (rows, classes) = (self.rows, self.classes);
        let v = g.nrows() / 2;
        let (m_even, m_odd) = (self.even_columns.len(), self.odd_columns.len());
        let mut peak_lanes = [0.0f32; CLASS_BLOCK];
        // Range bins outermost: the cells are then written in payload order, one stream (the
        // elevation tables, 61 x 4 KiB by default, stay in cache).
        for (n, g_n) in g.as_slice().chunks_exact(2 * v).enumerate() {
            // Mirror sums and differences per row, shared by every elevation.
            let element = |column: usize, row: usize| {
                self.element_at[column * rows + row].map_or((0.0, 0.0), |e| (g_n[e], g_n[v + e]))
            };
            let (row_even_re, row_even_im) = self.row_even.split_at_mut(rows * m_even);
            for (m, &(plus, minus)) in self.even_columns.iter().enumerate() {
                for row in 0..rows {
                    let (p, q) = (element(plus, row), minus.map_or((0.0, 0.0), |minus| element(minus, row)));
                    row_even_re[row * m_even + m] = p.0 + q.0;
                    row_even_im[row * m_even + m] = p.1 + q.1;
                }
            }
            let (row_odd_re, row_odd_im) = self.row_odd.split_at_mut(rows * m_odd);
            for (m, &(plus, minus)) in self.odd_columns.iter().enumerate() {
                for row in 0..rows {
                    let (p, q) = (element(plus, row), element(minus, row));
                    row_odd_re[row * m_odd + m] = p.0 - q.0;
                    row_odd_im[row * m_odd + m] = p.1 - q.1;
                }
            }
            for e in 0..self.n_elevation {
                let z_weights = &self.z_weights[e * rows..(e + 1) * rows];
                class_magnitudes(
                    (&self.row_even, &self.row_odd),
                    z_weights,
                    (&mut self.even, &mut self.odd),
                    (
                        &self.cos_weights[e * classes * m_even..(e + 1) * classes * m_even],
                        &self.sin_weights[e * classes * m_odd..(e + 1) * classes * m_odd],
                    ),
                    &self.member_mask,
                    &mut self.magnitudes,
                    &mut peak_lanes,
                );
                let cells = &mut out[(n * self.n_elevation + e) * self.n_azimuth..][..self.n_azimuth];
                for (cell, &source) in cells.iter_mut().zip(&self.azimuth_source) {
                    cell.write(self.magnitudes[source]);
                }
            }
        }
        peak_lanes.into_iter().fold(0.0, f32::max)
    }
}

/// `combined` = sum over rows of w_row * `per_row`[row], complex, for M entries (`per_row`:
/// all real parts `[row * M + m]`, then all imaginary parts; `combined`: M real, M imaginary).
#[inline(always)]
fn z_combine(per_row: &[f32], weights: &[Complex32], combined: &mut [f32]) {
    let m = combined.len() / 2;
    let (re_rows, im_rows) = per_row.split_at(per_row.len() / 2);
    let (out_re, out_im) = combined.split_at_mut(m);
    out_re.fill(0.0);
    out_im.fill(0.0);
    for ((w, re_row), im_row) in weights.iter().zip(re_rows.chunks_exact(m)).zip(im_rows.chunks_exact(m)) {
        for i in 0..m {
            out_re[i] += w.re * re_row[i] - w.im * im_row[i];
            out_im[i] += w.re * im_row[i] + w.im * re_row[i];
        }
    }
}

/// E and O of one elevation from the rows' mirror sums and differences (the z factor, which is
/// linear, applied after the mirroring), then |A -+ jB| of every class (plus signs first, then
/// minus, as `magnitudes`), and the running
/// per-lane peak of the member azimuths. Compiled for the machine's vector units at run time:
/// with AVX2 and FMA this is 8-wide fused multiply-adds against 4-wide separate ones in the
/// x86-64 baseline (measured: 1.5 x faster beamforming).
#[multiversion::multiversion(targets("x86_64+avx2+fma", "aarch64+neon"))]
fn class_magnitudes(
    (row_even, row_odd): (&[f32], &[f32]),
    z_weights: &[Complex32],
    (even, odd): (&mut [f32], &mut [f32]),
    (cos_weights, sin_weights): (&[f32], &[f32]),
    member_mask: &[f32],
    magnitudes: &mut [f32],
    peak_lanes: &mut [f32; CLASS_BLOCK],
) {
    // A constant per compiled version: without hardware FMA, mul_add would be a library call.
    let fused = multiversion::target::target_cfg_f!(any(target_feature = "fma", target_arch = "aarch64"));
    let multiply_add = |a: f32, b: f32, c: f32| if fused { a.mul_add(b, c) } else { a * b + c };
    z_combine(row_even, z_weights, even);
    z_combine(row_odd, z_weights, odd);
    let (even, odd) = (&*even, &*odd);
    let classes = magnitudes.len() / 2;
    let (plus_magnitudes, minus_magnitudes) = magnitudes.split_at_mut(classes);
    for block in (0..classes).step_by(CLASS_BLOCK) {
        let [mut a_re, mut a_im, mut b_re, mut b_im] = [[0.0f32; CLASS_BLOCK]; 4];
        let (even_re, even_im) = even.split_at(even.len() / 2);
        for (m, (&re, &im)) in even_re.iter().zip(even_im).enumerate() {
            let w = &cos_weights[m * classes + block..][..CLASS_BLOCK];
            for i in 0..CLASS_BLOCK {
                a_re[i] = multiply_add(w[i], re, a_re[i]);
                a_im[i] = multiply_add(w[i], im, a_im[i]);
            }
        }
        let (odd_re, odd_im) = odd.split_at(odd.len() / 2);
        for (m, (&re, &im)) in odd_re.iter().zip(odd_im).enumerate() {
            let w = &sin_weights[m * classes + block..][..CLASS_BLOCK];
            for i in 0..CLASS_BLOCK {
                b_re[i] = multiply_add(w[i], re, b_re[i]);
                b_im[i] = multiply_add(w[i], im, b_im[i]);
            }
        }
        let plus = &mut plus_magnitudes[block..][..CLASS_BLOCK];
        let minus = &mut minus_magnitudes[block..][..CLASS_BLOCK];
        let plus_mask = &member_mask[block..][..CLASS_BLOCK];
        let minus_mask = &member_mask[classes + block..][..CLASS_BLOCK];
        for i in 0..CLASS_BLOCK {
            let (re, im) = (a_re[i] + b_im[i], a_im[i] - b_re[i]);
            plus[i] = (re * re + im * im).sqrt();
            let (re, im) = (a_re[i] - b_im[i], a_im[i] + b_re[i]);
            minus[i] = (re * re + im * im).sqrt();
            // A plain compare-select, which vectorises (f32::max's NaN rule does not).
            let candidate = (plus[i] * plus_mask[i]).max_by_select(minus[i] * minus_mask[i]);
            peak_lanes[i] = peak_lanes[i].max_by_select(candidate);
        }
    }
}

trait MaxBySelect {
    fn max_by_select(self, other: Self) -> Self;
}

impl MaxBySelect for f32 {
    #[inline(always)]
    fn max_by_select(self, other: f32) -> f32 {
        if other > self {
            other
        } else {
            self
        }
    }
}

/// Distinct values (within [`GRID_TOLERANCE_M`]), ascending.
fn distinct(values: impl Iterator<Item = f64>) -> Vec<f64> {
    let mut sorted: Vec<f64> = values.collect();
    sorted.sort_by(f64::total_cmp);
    sorted.dedup_by(|b, a| (*b - *a).abs() < GRID_TOLERANCE_M);
    sorted
}

/// `dst = lhs * rhs`, all column-major (m x k times k x n). faer's kernels keep their packing
/// memory between calls, so this allocates nothing per frame (nalgebra's matrixmultiply path
/// allocates its packing buffer on every call).
fn matmul(dst: &mut [f32], lhs: &[f32], rhs: &[f32], m: usize, k: usize, n: usize) {
    let lhs = faer::MatRef::from_column_major_slice(lhs, m, k);
    let rhs = faer::MatRef::from_column_major_slice(rhs, k, n);
    let dst = faer::MatMut::from_column_major_slice_mut(dst, m, n);
    faer::linalg::matmul::matmul(dst, faer::Accum::Replace, lhs, rhs, 1.0f32, faer::Par::Seq);
}

impl Beamformer {
    pub fn new(grid: &Grid, virtual_array: &VirtualArray, wavelength_m: f64) -> Self {
        let angles = grid.angles();
        let k = 2.0 * std::f64::consts::PI / wavelength_m;
        let steering = match FactoredSteering::new(grid, virtual_array, k) {
            Some(factored) => Steering::Factored(Box::new(factored)),
            None => Self::full_steering(grid, virtual_array, k),
        };
        let noise_first_cell = noise_floor_first_range_cell(grid) * angles;
        let noise_cells = angles * grid.n_range - noise_first_cell;
        let noise_stride = noise_cells.div_ceil(NOISE_FLOOR_SAMPLES).max(1);
        Beamformer {
            angles,
            n_range: grid.n_range,
            n_virtual: virtual_array.len(),
            steering,
            noise_first_cell,
            noise_stride,
            noise_scratch: Vec::with_capacity(noise_cells.div_ceil(noise_stride)),
        }
    }

    /// The general path, also the reference the factored one is tested against.
    fn full_steering(grid: &Grid, virtual_array: &VirtualArray, k: f64) -> Steering {
        let angles = grid.angles();
        let v = virtual_array.len();
        let mut table = DMatrix::<f32>::zeros(2 * angles, 2 * v);
        for e in 0..grid.n_elevation {
            for a in 0..grid.n_azimuth {
                let u = direction(grid.azimuth_deg(a).to_radians(), grid.elevation_deg(e).to_radians());
                let row = e * grid.n_azimuth + a;
                for (col, p) in virtual_array.positions_m().iter().enumerate() {
                    let phase = -k * (u[0] * p[0] + u[1] * p[1] + u[2] * p[2]);
                    let (im, re) = phase.sin_cos();
                    let (re, im) = (re as f32, im as f32);
                    table[(row, col)] = re;
                    table[(row, v + col)] = -im;
                    table[(angles + row, col)] = im;
                    table[(angles + row, v + col)] = re;
                }
            }
        }
        Steering::Full { table, product: DMatrix::zeros(2 * angles, grid.n_range) }
    }

    /// Floating-point operations per frame (a multiply-add counts 2), square roots excluded.
    pub fn flops_per_frame(&self) -> f64 {
        match &self.steering {
            Steering::Factored(f) => {
                let (m_even, m_odd) = (f.even_columns.len() as f64, f.odd_columns.len() as f64);
                let rows = f.rows as f64;
                // Per range bin, the mirror sums and differences of every row (2 each); per
                // range bin and elevation, their z factor (a complex multiply-add, 8), then A
                // and B (two real multiply-adds per class and entry) and the two signs'
                // |s|^2 (12 per class).
                let per_bin = 2.0 * 2.0 * rows * (m_even + m_odd);
                let per_cell_row = 8.0 * rows * (m_even + m_odd) + f.classes as f64 * (4.0 * (m_even + m_odd) + 12.0);
                (per_bin + per_cell_row * f.n_elevation as f64) * f.n_range as f64
            }
            Steering::Full { table, .. } => {
                2.0 * (table.nrows() * table.ncols() * self.n_range) as f64 + 3.0 * self.cells() as f64
            }
        }
    }

    /// Whether the planar factorisation is in use.
    pub fn is_factored(&self) -> bool {
        matches!(self.steering, Steering::Factored(_))
    }

    /// The virtual-element CIR matrix the extractor fills: 2V x n_range.
    pub fn input_matrix(&self) -> DMatrix<f32> {
        DMatrix::zeros(2 * self.n_virtual, self.n_range)
    }

    pub fn cells(&self) -> usize {
        self.angles * self.n_range
    }

    /// Beamforms `g` into `out` (cell (r, e, a) at (r * n_el + e) * n_az + a); every element
    /// of `out` is written.
    pub fn form(&mut self, g: &DMatrix<f32>, out: &mut [MaybeUninit<f32>]) -> FrameStatistics {
        assert_eq!(out.len(), self.cells(), "output length");
        assert_eq!(g.shape(), (2 * self.n_virtual, self.n_range), "virtual-element matrix shape");
        let peak = match &mut self.steering {
            Steering::Factored(factored) => factored.form(g, out),
            Steering::Full { table, product } => {
                let (rows, inner, cols) = (table.nrows(), table.ncols(), g.ncols());
                matmul(product.as_mut_slice(), table.as_slice(), g.as_slice(), rows, inner, cols);
                let a = self.angles;
                let mut peak = 0.0f32;
                // Column-major: range bin n's column is one contiguous run of 2A values.
                for (cells, column) in out.chunks_exact_mut(a).zip(product.as_slice().chunks_exact(2 * a)) {
                    let (re, im) = column.split_at(a);
                    for ((cell, &re), &im) in cells.iter_mut().zip(re).zip(im) {
                        let magnitude = (re * re + im * im).sqrt();
                        peak = peak.max(magnitude);
                        cell.write(magnitude);
                    }
                }
                peak
            }
        };
        FrameStatistics { peak, noise_floor: self.noise_floor(out) }
    }

    /// Median of a regular subsample of the cells of the far half of the range axis
    /// ([`noise_floor_first_range_cell`]): robust to the few cells that hold targets. Of n
    /// values, the median is the one of 0-based rank n / 2 (rounded down) in ascending order:
    /// for an even n the upper of the two middle values.
    fn noise_floor(&mut self, out: &[MaybeUninit<f32>]) -> f32 {
        self.noise_scratch.clear();
        self.noise_scratch.extend(out[self.noise_first_cell..].iter().step_by(self.noise_stride).map(|c| {
            // SAFETY: `form` wrote every element of `out` before calling this.
            unsafe { c.assume_init() }
        }));
        if self.noise_scratch.is_empty() {
            return 0.0;
        }
        let mid = self.noise_scratch.len() / 2;
        *self.noise_scratch.select_nth_unstable_by(mid, f32::total_cmp).1
    }
}

#[cfg(test)]
mod tests {
    //! The factored path against a direct f64 evaluation of Eq. (3) on the virtual elements,
    //! for the default array and for arrays that stress the mirroring and the fallback.
    use super::*;
    use crate::grid::GridConfig;
    use rascene_proto::numerology::OfdmNumerology;

    fn grid(azimuth: (f64, f64, f64), elevation: (f64, f64, f64)) -> Grid {
        GridConfig {
            range_min_m: 1.0,
            range_max_m: 2.0,
            azimuth_min_deg: azimuth.0,
            azimuth_max_deg: azimuth.1,
            azimuth_step_deg: azimuth.2,
            elevation_min_deg: elevation.0,
            elevation_max_deg: elevation.1,
            elevation_step_deg: elevation.2,
            range_zero_padding: 1,
        }
        .resolve(&OfdmNumerology::default())
        .unwrap()
    }

    /// Pseudo-random virtual-element CIRs.
    fn random_input(beamformer: &Beamformer) -> DMatrix<f32> {
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut g = beamformer.input_matrix();
        for x in g.iter_mut() {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            *x = (state >> 40) as f32 / (1u64 << 24) as f32 - 0.5;
        }
        g
    }

    /// Largest |got - direct| relative to the largest direct magnitude.
    fn relative_error(geometry: &ArrayGeometry, grid: &Grid, expect_factored: bool) -> f64 {
        let lambda = OfdmNumerology::default().wavelength_m();
        let array = VirtualArray::new(geometry);
        let mut beamformer = Beamformer::new(grid, &array, lambda);
        assert_eq!(beamformer.is_factored(), expect_factored);
        let g = random_input(&beamformer);
        let mut out = vec![MaybeUninit::new(f32::NAN); beamformer.cells()];
        let statistics = beamformer.form(&g, &mut out);
        // SAFETY: `form` writes every cell.
        let cells: Vec<f32> = out.iter().map(|c| unsafe { c.assume_init() }).collect();
        assert_eq!(statistics.peak, cells.iter().cloned().fold(0.0, f32::max), "peak of the written cells");
        let k = 2.0 * std::f64::consts::PI / lambda;
        let v = array.len();
        let (mut worst, mut largest) = (0.0f64, 0.0f64);
        for n in 0..grid.n_range {
            for e in 0..grid.n_elevation {
                for a in 0..grid.n_azimuth {
                    let u = direction(grid.azimuth_deg(a).to_radians(), grid.elevation_deg(e).to_radians());
                    let (mut re, mut im) = (0.0f64, 0.0f64);
                    for (element, p) in array.positions_m().iter().enumerate() {
                        let (ws, wc) = (-k * (u[0] * p[0] + u[1] * p[1] + u[2] * p[2])).sin_cos();
                        let (hr, hi) = (g[(element, n)] as f64, g[(v + element, n)] as f64);
                        re += wc * hr - ws * hi;
                        im += wc * hi + ws * hr;
                    }
                    let direct = re.hypot(im);
                    let got = cells[(n * grid.n_elevation + e) * grid.n_azimuth + a] as f64;
                    worst = worst.max((got - direct).abs());
                    largest = largest.max(direct);
                }
            }
        }
        worst / largest
    }

    fn default_geometry() -> ArrayGeometry {
        ArrayGeometry::default_for_wavelength(OfdmNumerology::default().wavelength_m())
    }

    #[test]
    fn default_array_factors_and_matches_eq3() {
        let array = VirtualArray::new(&default_geometry());
        assert_eq!(array.len(), 45);
        let error = relative_error(&default_geometry(), &grid((-60.0, 60.0, 1.0), (-30.0, 30.0, 5.0)), true);
        assert!(error <= 1e-5, "{error:e}");
    }

    #[test]
    fn asymmetric_azimuth_grid_matches_eq3() {
        let error = relative_error(&default_geometry(), &grid((-17.0, 52.0, 3.0), (-10.0, 25.0, 7.0)), true);
        assert!(error <= 1e-5, "{error:e}");
    }

    #[test]
    fn irregular_planar_array_is_mirrored_with_empty_elements() {
        // One Tx element off the lambda/2 lattice and one missing column position: the mirrored
        // grid has empty cells, the result must not care.
        let mut geometry = default_geometry();
        geometry.tx_elements_m[3][0] += 0.37e-3;
        geometry.rx_elements_m[15][2] -= 0.21e-3;
        let error = relative_error(&geometry, &grid((-60.0, 60.0, 4.0), (-30.0, 30.0, 6.0)), true);
        assert!(error <= 1e-5, "{error:e}");
    }

    #[test]
    fn non_planar_array_takes_the_general_path() {
        let mut geometry = default_geometry();
        geometry.rx_elements_m[0][1] = 0.4e-3;
        let error = relative_error(&geometry, &grid((-60.0, 60.0, 4.0), (-30.0, 30.0, 6.0)), false);
        assert!(error <= 1e-5, "{error:e}");
    }
}
