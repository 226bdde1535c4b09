//! `<prefix>/voxel_grid`: each radio frame resampled onto a Cartesian grid in the sensor frame.
//!
//! The table is built once at start: for every voxel centre its range, azimuth and elevation,
//! the radio-frame cell below it on each axis and the trilinear weights toward the next cell.
//! Per frame each voxel is the trilinear interpolation of the 8 surrounding cells' magnitudes
//! (a point sample at the voxel centre, not an average over the voxel); a voxel whose centre
//! lies outside the radio frame's range, azimuth or elevation span is 0.

use std::mem::MaybeUninit;

use rascene_proto::error::check_range;
use rascene_proto::geometry::spherical;
use rascene_proto::voxel_grid::VoxelGridHeader;
use rascene_proto::ConfigError;
use serde::{Deserialize, Serialize};

use crate::grid::{Grid, MAX_CELLS};

/// `[outputs.voxel_grid]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VoxelGridConfig {
    /// Publish `<prefix>/voxel_grid`.
    pub enabled: bool,
    /// Voxels along x, y, z.
    pub dims: [u32; 3],
    /// Edge of the cubic voxels, m.
    pub voxel_m: f64,
    /// Sensor-frame corner of voxel (0, 0, 0) (its smallest x, y, z), m.
    pub origin_m: [f64; 3],
}

impl Default for VoxelGridConfig {
    fn default() -> Self {
        // The seed paper's network input: 64 x 64 x 32 voxels of 12 cm, x -3.84..3.84 m,
        // y 0..7.68 m, z -1.92..1.92 m.
        VoxelGridConfig { enabled: true, dims: [64, 64, 32], voxel_m: 0.12, origin_m: [-3.84, 0.0, -1.92] }
    }
}

impl VoxelGridConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (axis, n) in ["x", "y", "z"].iter().zip(self.dims) {
            check_range(&format!("outputs.voxel_grid.dims ({axis})"), n, 1, 1024, "voxels")?;
        }
        let voxels = self.voxels();
        if voxels > MAX_CELLS {
            return Err(ConfigError::out_of_range(
                "outputs.voxel_grid.dims",
                format!("{:?} ({voxels} voxels)", self.dims),
                format!("at most {MAX_CELLS} voxels"),
            ));
        }
        check_range("outputs.voxel_grid.voxel_m", self.voxel_m, 0.001, 10.0, "m")?;
        for (axis, o) in ["x", "y", "z"].iter().zip(self.origin_m) {
            check_range(&format!("outputs.voxel_grid.origin_m ({axis})"), o, -100.0, 100.0, "m")?;
        }
        Ok(())
    }

    pub fn voxels(&self) -> usize {
        self.dims.iter().map(|&n| n as usize).product()
    }

    /// The header fields that do not change from frame to frame.
    pub fn header_template(&self) -> VoxelGridHeader {
        VoxelGridHeader {
            dims: self.dims,
            number_of_elements: self.voxels() as u32,
            origin_m: self.origin_m.map(|o| o as f32),
            voxel_m: self.voxel_m as f32,
            ..VoxelGridHeader::default()
        }
    }
}

/// Marks a voxel outside the radio frame's coverage.
const OUTSIDE: u32 = u32::MAX;

/// One voxel's interpolation: the cell (r0, e0, a0) below its centre and the fractional
/// distances toward (r0 + 1, e0 + 1, a0 + 1).
#[derive(Debug, Clone, Copy)]
struct Tap {
    base: u32,
    range_frac: f32,
    elevation_frac: f32,
    azimuth_frac: f32,
}

/// Lower cell and fraction of a fractional index `f` on an axis of `n` cells, or `None`
/// outside it. The last cell interpolates from its lower neighbour with fraction 1.
fn axis_tap(f: f64, n: usize) -> Option<(usize, f32)> {
    // Half a millionth of a cell of slack: a voxel centre exactly on the span's edge is inside.
    const SLACK: f64 = 5e-7;
    if !(f >= -SLACK && f <= (n - 1) as f64 + SLACK) {
        return None;
    }
    if n == 1 {
        return Some((0, 0.0));
    }
    let f = f.clamp(0.0, (n - 1) as f64);
    let lower = (f.floor() as usize).min(n - 2);
    Some((lower, (f - lower as f64) as f32))
}

/// The resampling table of a radio-frame grid onto a voxel grid.
pub struct VoxelResampler {
    taps: Vec<Tap>,
    /// Payload offsets of the next cell along range, elevation, azimuth (0 on a one-cell axis).
    range_stride: usize,
    elevation_stride: usize,
    azimuth_stride: usize,
    covered: usize,
}

impl VoxelResampler {
    pub fn new(config: &VoxelGridConfig, grid: &Grid) -> Self {
        let [nx, ny, nz] = config.dims.map(|n| n as usize);
        let voxel = config.voxel_m;
        let centre = |axis: usize, i: usize| config.origin_m[axis] + (i as f64 + 0.5) * voxel;
        let mut taps = Vec::with_capacity(nx * ny * nz);
        let mut covered = 0;
        for ix in 0..nx {
            for iy in 0..ny {
                for iz in 0..nz {
                    let (range, azimuth, elevation) = spherical([centre(0, ix), centre(1, iy), centre(2, iz)]);
                    let fr = (range - grid.range_start_m()) / grid.range_step_m;
                    let fa = (azimuth.to_degrees() - grid.azimuth_start_deg) / grid.azimuth_step_deg;
                    let fe = (elevation.to_degrees() - grid.elevation_start_deg) / grid.elevation_step_deg;
                    let tap = match (
                        axis_tap(fr, grid.n_range),
                        axis_tap(fe, grid.n_elevation),
                        axis_tap(fa, grid.n_azimuth),
                    ) {
                        (Some((r, range_frac)), Some((e, elevation_frac)), Some((a, azimuth_frac))) => {
                            covered += 1;
                            let base = (r * grid.n_elevation + e) * grid.n_azimuth + a;
                            Tap { base: base as u32, range_frac, elevation_frac, azimuth_frac }
                        }
                        _ => Tap { base: OUTSIDE, range_frac: 0.0, elevation_frac: 0.0, azimuth_frac: 0.0 },
                    };
                    taps.push(tap);
                }
            }
        }
        let stride = |n: usize, step: usize| if n > 1 { step } else { 0 };
        VoxelResampler {
            taps,
            range_stride: stride(grid.n_range, grid.angles()),
            elevation_stride: stride(grid.n_elevation, grid.n_azimuth),
            azimuth_stride: stride(grid.n_azimuth, 1),
            covered,
        }
    }

    pub fn voxels(&self) -> usize {
        self.taps.len()
    }

    /// Voxels whose centre lies inside the radio frame's coverage.
    pub fn covered_voxels(&self) -> usize {
        self.covered
    }

    /// Writes every voxel of `out` (`voxels()` long) from the radio frame `cells`.
    pub fn resample(&self, cells: &[f32], out: &mut [MaybeUninit<f32>]) {
        assert_eq!(out.len(), self.taps.len(), "voxel grid payload length");
        for (voxel, tap) in out.iter_mut().zip(&self.taps) {
            voxel.write(self.voxel_value(cells, tap));
        }
    }

    /// [`VoxelResampler::resample`] into memory of the caller's (a keyframe ring).
    pub fn resample_into(&self, cells: &[f32], out: &mut [f32]) {
        assert_eq!(out.len(), self.taps.len(), "voxel grid length");
        for (voxel, tap) in out.iter_mut().zip(&self.taps) {
            *voxel = self.voxel_value(cells, tap);
        }
    }

    fn voxel_value(&self, cells: &[f32], tap: &Tap) -> f32 {
        if tap.base == OUTSIDE {
            return 0.0;
        }
        let (dr, de, da) = (self.range_stride, self.elevation_stride, self.azimuth_stride);
        let b = tap.base as usize;
        // Interpolate along azimuth (adjacent in memory) first, then elevation, then range.
        let along_azimuth = |i: usize| cells[i] + tap.azimuth_frac * (cells[i + da] - cells[i]);
        let along_elevation = |i: usize| {
            let low = along_azimuth(i);
            low + tap.elevation_frac * (along_azimuth(i + de) - low)
        };
        let near = along_elevation(b);
        near + tap.range_frac * (along_elevation(b + dr) - near)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::GridConfig;
    use rascene_proto::numerology::OfdmNumerology;

    fn default_grid() -> Grid {
        GridConfig::default().resolve(&OfdmNumerology::default()).unwrap()
    }

    fn resample(resampler: &VoxelResampler, cells: &[f32]) -> Vec<f32> {
        let mut out = vec![MaybeUninit::<f32>::uninit(); resampler.voxels()];
        resampler.resample(cells, &mut out);
        // SAFETY: `resample` writes every element of `out`.
        out.into_iter().map(|v| unsafe { v.assume_init() }).collect()
    }

    /// Trilinear interpolation reproduces any function linear in (range, azimuth, elevation)
    /// exactly: each covered voxel must hold that function at its centre.
    #[test]
    fn covered_voxels_interpolate_a_linear_frame_exactly() {
        let grid = default_grid();
        let config = VoxelGridConfig::default();
        let resampler = VoxelResampler::new(&config, &grid);
        let value = |range_m: f64, azimuth_deg: f64, elevation_deg: f64| {
            (2.0 * range_m + 0.05 * azimuth_deg - 0.03 * elevation_deg + 10.0) as f32
        };
        let mut cells = vec![0.0f32; grid.cells()];
        for r in 0..grid.n_range {
            for e in 0..grid.n_elevation {
                for a in 0..grid.n_azimuth {
                    let range = grid.range_start_m() + r as f64 * grid.range_step_m;
                    cells[(r * grid.n_elevation + e) * grid.n_azimuth + a] =
                        value(range, grid.azimuth_deg(a), grid.elevation_deg(e));
                }
            }
        }
        let voxels = resample(&resampler, &cells);
        let header = config.header_template();
        let mut checked = 0;
        for (i, &v) in voxels.iter().enumerate() {
            let (ix, iy, iz) = header.voxel(i);
            let c = header.centre_m(ix, iy, iz);
            let (range, azimuth, elevation) = spherical(c.map(|x| x as f64));
            let inside = range <= grid.range_start_m() + (grid.n_range - 1) as f64 * grid.range_step_m
                && azimuth.to_degrees().abs() <= 60.0
                && elevation.to_degrees().abs() <= 30.0;
            if inside {
                let want = value(range, azimuth.to_degrees(), elevation.to_degrees());
                assert!((v - want).abs() < 2e-3, "voxel {:?} at {c:?}: {v} != {want}", (ix, iy, iz));
                checked += 1;
            } else {
                assert_eq!(v, 0.0, "voxel {:?} at {c:?} lies outside the radio frame", (ix, iy, iz));
            }
        }
        assert_eq!(checked, resampler.covered_voxels());
        // The 120 x 60 degree field of view misses the box's near corners and floor/ceiling
        // edges: 103 564 of its 131 072 voxels are covered.
        assert_eq!((checked, voxels.len()), (103_564, 131_072));
    }

    #[test]
    fn a_single_bright_cell_lights_only_the_voxels_around_it() {
        let grid = default_grid();
        let config = VoxelGridConfig::default();
        let resampler = VoxelResampler::new(&config, &grid);
        // The cell of range bin 25 (3.05 m), azimuth 1 deg, elevation 1 deg.
        let mut cells = vec![0.0f32; grid.cells()];
        cells[(25 * grid.n_elevation + 31) * grid.n_azimuth + 61] = 1.0;
        let u = rascene_proto::geometry::direction(1f64.to_radians(), 1f64.to_radians());
        let at = [u[0], u[1], u[2]].map(|c| (c * 25.0 * grid.range_step_m) as f32);
        let voxels = resample(&resampler, &cells);
        let header = config.header_template();
        let (best, &peak) = voxels.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).unwrap();
        assert_eq!(header.voxel(best), header.voxel_containing(at).unwrap());
        assert!(peak > 0.5, "peak {peak}");
        for (i, &v) in voxels.iter().enumerate().filter(|(_, &v)| v > 0.0) {
            let c = header.centre_m(header.voxel(i).0, header.voxel(i).1, header.voxel(i).2);
            let distance = ((c[0] - at[0]).powi(2) + (c[1] - at[1]).powi(2) + (c[2] - at[2]).powi(2)).sqrt();
            assert!(distance < 0.2, "voxel at {c:?} ({distance:.3} m away) holds {v}");
        }
    }

    #[test]
    fn bad_voxel_grid_names_the_key_and_range() {
        let e = VoxelGridConfig { voxel_m: 0.0, ..Default::default() }.validate().unwrap_err().to_string();
        assert!(e.contains("outputs.voxel_grid.voxel_m") && e.contains("0.001 to 10 m"), "{e}");
        let e = VoxelGridConfig { dims: [64, 0, 32], ..Default::default() }.validate().unwrap_err().to_string();
        assert!(e.contains("outputs.voxel_grid.dims (y)") && e.contains("1 to 1024"), "{e}");
        let e = VoxelGridConfig { dims: [1024, 1024, 1024], ..Default::default() }.validate().unwrap_err().to_string();
        assert!(e.contains("outputs.voxel_grid.dims") && e.contains("16777216"), "{e}");
    }
}
