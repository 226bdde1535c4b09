//! The radio frame's cell grid: range bins of the CIR and a regular azimuth/elevation grid.

use rascene_proto::error::check_range;
use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::radio_frame::RadioFrameHeader;
use rascene_proto::ConfigError;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Grid configuration (`[grid]` in the config file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GridConfig {
    /// Cells cover CIR bins whose range lies in [range_min_m, range_max_m].
    pub range_min_m: f64,
    pub range_max_m: f64,
    pub azimuth_min_deg: f64,
    pub azimuth_max_deg: f64,
    pub azimuth_step_deg: f64,
    pub elevation_min_deg: f64,
    pub elevation_max_deg: f64,
    pub elevation_step_deg: f64,
    /// The IFFT is this many times the FFT: range cells this many times finer than c / (2 fs),
    /// interpolated (the resolution stays c / (2 B)); 1, 2, 4 or 8.
    pub range_zero_padding: u32,
}

impl Default for GridConfig {
    fn default() -> Self {
        GridConfig {
            range_min_m: 0.0,
            range_max_m: 10.0,
            azimuth_min_deg: -60.0,
            azimuth_max_deg: 60.0,
            azimuth_step_deg: 1.0,
            elevation_min_deg: -30.0,
            elevation_max_deg: 30.0,
            elevation_step_deg: 1.0,
            range_zero_padding: 1,
        }
    }
}

/// The resolved grid: cell centres of every axis.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    /// Length of the zero-padded IFFT the CIR comes from.
    pub ifft_size: usize,
    /// First CIR bin of the range axis.
    pub first_bin: usize,
    pub n_range: usize,
    pub range_step_m: f64,
    pub azimuth_start_deg: f64,
    pub azimuth_step_deg: f64,
    pub n_azimuth: usize,
    pub elevation_start_deg: f64,
    pub elevation_step_deg: f64,
    pub n_elevation: usize,
}

/// Largest number of cells of one frame (keeps a frame's shared memory bounded: 64 MiB).
pub const MAX_CELLS: usize = 16 << 20;

fn axis_len(key: &str, min: f64, max: f64, step: f64) -> Result<usize, ConfigError> {
    check_range(&format!("{key}_step_deg"), step, 0.01, 90.0, "deg")?;
    let n = ((max - min) / step + 1e-9).floor() as usize + 1;
    Ok(n)
}

impl GridConfig {
    pub fn resolve(&self, numerology: &OfdmNumerology) -> Result<Grid, ConfigError> {
        if ![1, 2, 4, 8].contains(&self.range_zero_padding) {
            return Err(ConfigError::out_of_range("grid.range_zero_padding", self.range_zero_padding, "1, 2, 4 or 8"));
        }
        let bin = numerology.range_bin_m() / self.range_zero_padding as f64;
        let max_range = numerology.max_unambiguous_range_m();
        let unambiguous =
            format!("the unambiguous range of numerology.cyclic_prefix = {} samples", numerology.cyclic_prefix);
        check_range("grid.range_min_m", self.range_min_m, 0.0, max_range, &format!("m ({unambiguous})"))?;
        check_range(
            "grid.range_max_m",
            self.range_max_m,
            self.range_min_m,
            max_range,
            &format!("m (from grid.range_min_m to {unambiguous})"),
        )?;
        check_range("grid.azimuth_min_deg", self.azimuth_min_deg, -90.0, 90.0, "deg")?;
        check_range(
            "grid.azimuth_max_deg",
            self.azimuth_max_deg,
            self.azimuth_min_deg,
            90.0,
            "deg (and >= azimuth_min_deg)",
        )?;
        check_range("grid.elevation_min_deg", self.elevation_min_deg, -90.0, 90.0, "deg")?;
        check_range(
            "grid.elevation_max_deg",
            self.elevation_max_deg,
            self.elevation_min_deg,
            90.0,
            "deg (and >= elevation_min_deg)",
        )?;
        let first_bin = (self.range_min_m / bin - 1e-9).ceil().max(0.0) as usize;
        let last_bin = (self.range_max_m / bin + 1e-9).floor() as usize;
        if last_bin < first_bin {
            return Err(ConfigError::invalid(
                "grid.range_max_m",
                format!("no range bin of {bin:.4} m lies between range_min_m and range_max_m"),
            ));
        }
        let n_azimuth = axis_len("grid.azimuth", self.azimuth_min_deg, self.azimuth_max_deg, self.azimuth_step_deg)?;
        let n_elevation =
            axis_len("grid.elevation", self.elevation_min_deg, self.elevation_max_deg, self.elevation_step_deg)?;
        let grid = Grid {
            ifft_size: numerology.fft_size * self.range_zero_padding as usize,
            first_bin,
            n_range: last_bin - first_bin + 1,
            range_step_m: bin,
            azimuth_start_deg: self.azimuth_min_deg,
            azimuth_step_deg: self.azimuth_step_deg,
            n_azimuth,
            elevation_start_deg: self.elevation_min_deg,
            elevation_step_deg: self.elevation_step_deg,
            n_elevation,
        };
        if grid.cells() > MAX_CELLS {
            return Err(ConfigError::invalid(
                "grid",
                format!("{} cells per frame; accepted: at most {MAX_CELLS}", grid.cells()),
            ));
        }
        Ok(grid)
    }
}

/// Why a radio frame header describes no grid the daemon could have published.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum HeaderGridError {
    #[error("radio frame dims {dims:?} ([n_range, n_elevation, n_azimuth]) hold no cell")]
    EmptyAxis { dims: [u32; 3] },
    #[error("radio frame dims {dims:?} hold {cells} cells; accepted: at most {MAX_CELLS}")]
    TooManyCells { dims: [u32; 3], cells: usize },
    #[error("radio frame {axis} axis: start {start}, step {step}; accepted: finite, step > 0")]
    BadAxis { axis: &'static str, start: f32, step: f32 },
    #[error(
        "radio frame range_start_m = {start_m} m is not a whole number (>= 0) of range_step_m = {step_m} m: \
         the daemon's range cells are CIR bins counted from 0 m"
    )]
    RangeStartOffBins { start_m: f32, step_m: f32 },
}

impl Grid {
    /// The grid a published radio frame lies on, from its header: lets a reader of frames (a
    /// recording, `rascene quicklook`) run the daemon's per-frame outputs on them.
    ///
    /// The header does not carry the IFFT length; `ifft_size` is the smallest power of two that
    /// holds the range bins, which serves the users of the cells (point detection, resampling)
    /// but is no stand-in for the configuration's in CIR extraction.
    pub fn from_radio_frame_header(header: &RadioFrameHeader) -> Result<Grid, HeaderGridError> {
        let dims = header.dims;
        if dims.contains(&0) {
            return Err(HeaderGridError::EmptyAxis { dims });
        }
        let cells = dims.iter().map(|&n| n as usize).product();
        if cells > MAX_CELLS {
            return Err(HeaderGridError::TooManyCells { dims, cells });
        }
        let axes = [
            ("range", header.range_start_m, header.range_step_m),
            ("azimuth", header.azimuth_start_deg, header.azimuth_step_deg),
            ("elevation", header.elevation_start_deg, header.elevation_step_deg),
        ];
        for (axis, start, step) in axes {
            if !(start.is_finite() && step.is_finite() && step > 0.0) {
                return Err(HeaderGridError::BadAxis { axis, start, step });
            }
        }
        let (start_m, step_m) = (header.range_start_m as f64, header.range_step_m as f64);
        let bins = start_m / step_m;
        // The f32 header fields round first_bin * step: a thousandth of a bin covers that.
        let first_bin = bins.round();
        if first_bin < 0.0 || (bins - first_bin).abs() > 1e-3 {
            return Err(HeaderGridError::RangeStartOffBins {
                start_m: header.range_start_m,
                step_m: header.range_step_m,
            });
        }
        let (first_bin, n_range) = (first_bin as usize, dims[0] as usize);
        Ok(Grid {
            ifft_size: (first_bin + n_range).next_power_of_two(),
            first_bin,
            n_range,
            range_step_m: step_m,
            azimuth_start_deg: header.azimuth_start_deg as f64,
            azimuth_step_deg: header.azimuth_step_deg as f64,
            n_azimuth: dims[2] as usize,
            elevation_start_deg: header.elevation_start_deg as f64,
            elevation_step_deg: header.elevation_step_deg as f64,
            n_elevation: dims[1] as usize,
        })
    }

    pub fn angles(&self) -> usize {
        self.n_azimuth * self.n_elevation
    }

    pub fn cells(&self) -> usize {
        self.n_range * self.angles()
    }

    /// The header fields of a radio frame on this grid (the rest default): the inverse of
    /// [`Grid::from_radio_frame_header`].
    pub fn radio_frame_header(&self) -> RadioFrameHeader {
        RadioFrameHeader {
            dims: [self.n_range as u32, self.n_elevation as u32, self.n_azimuth as u32],
            number_of_elements: self.cells() as u32,
            range_start_m: self.range_start_m() as f32,
            range_step_m: self.range_step_m as f32,
            azimuth_start_deg: self.azimuth_start_deg as f32,
            azimuth_step_deg: self.azimuth_step_deg as f32,
            elevation_start_deg: self.elevation_start_deg as f32,
            elevation_step_deg: self.elevation_step_deg as f32,
            ..RadioFrameHeader::default()
        }
    }

    /// One line for a log: "82 ranges 0.12-9.88 m x 61 elevations x 121 azimuths".
    pub fn summary(&self) -> String {
        format!(
            "{} ranges {:.2}-{:.2} m x {} elevations x {} azimuths",
            self.n_range,
            self.range_start_m(),
            self.range_start_m() + (self.n_range - 1) as f64 * self.range_step_m,
            self.n_elevation,
            self.n_azimuth
        )
    }

    pub fn range_start_m(&self) -> f64 {
        self.first_bin as f64 * self.range_step_m
    }

    pub fn azimuth_deg(&self, a: usize) -> f64 {
        self.azimuth_start_deg + a as f64 * self.azimuth_step_deg
    }

    pub fn elevation_deg(&self, e: usize) -> f64 {
        self.elevation_start_deg + e as f64 * self.elevation_step_deg
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_grid_matches_the_issue() {
        let g = GridConfig::default().resolve(&OfdmNumerology::default()).unwrap();
        assert_eq!((g.first_bin, g.n_range), (0, 82));
        assert_eq!((g.n_azimuth, g.n_elevation), (121, 61));
        assert_eq!(g.azimuth_deg(120), 60.0);
        assert_eq!(g.elevation_deg(0), -30.0);
        assert_eq!(g.cells(), 82 * 121 * 61);
        assert_eq!(g.ifft_size, 1024);
    }

    #[test]
    fn zero_padding_refines_the_range_axis() {
        let n = OfdmNumerology::default();
        let g = GridConfig { range_zero_padding: 4, ..Default::default() }.resolve(&n).unwrap();
        assert_eq!(g.ifft_size, 4096);
        assert!((g.range_step_m - n.range_bin_m() / 4.0).abs() < 1e-15);
        let expected_bins = (10.0 / g.range_step_m + 1e-9).floor() as usize + 1;
        assert_eq!((g.first_bin, g.n_range), (0, expected_bins));
        assert_eq!(expected_bins, 328);
        let e = GridConfig { range_zero_padding: 3, ..Default::default() }.resolve(&n).unwrap_err();
        assert!(e.to_string().contains("grid.range_zero_padding") && e.to_string().contains("1, 2, 4 or 8"), "{e}");
    }

    #[test]
    fn a_published_header_gives_back_its_grid() {
        let n = OfdmNumerology::default();
        let config = GridConfig {
            range_min_m: 1.0,
            range_max_m: 6.0,
            azimuth_min_deg: -45.0,
            azimuth_max_deg: 45.0,
            azimuth_step_deg: 1.5,
            elevation_min_deg: -20.0,
            elevation_max_deg: 10.0,
            elevation_step_deg: 2.0,
            range_zero_padding: 2,
        };
        let g = config.resolve(&n).unwrap();
        // The header as the daemon fills it: f32 fields.
        let header = g.radio_frame_header();
        let back = Grid::from_radio_frame_header(&header).unwrap();
        assert_eq!((back.first_bin, back.n_range, back.n_elevation, back.n_azimuth), (17, 82, 16, 61));
        assert_eq!((back.first_bin, back.n_range), (g.first_bin, g.n_range));
        assert!((back.range_start_m() - g.range_start_m()).abs() < 1e-6, "{back:?}");
        assert!((back.range_step_m - g.range_step_m).abs() < 1e-8);
        assert_eq!((back.azimuth_deg(60), back.elevation_deg(15)), (45.0, 10.0));
        assert_eq!(back.ifft_size, 128, "the smallest power of two above the last range bin (98)");
    }

    #[test]
    fn a_header_off_the_daemon_grid_names_the_field() {
        let header = RadioFrameHeader {
            dims: [64, 5, 31],
            range_start_m: 0.0,
            range_step_m: 0.122,
            azimuth_step_deg: 2.0,
            elevation_step_deg: 5.0,
            ..RadioFrameHeader::default()
        };
        Grid::from_radio_frame_header(&header).unwrap();
        let e = Grid::from_radio_frame_header(&RadioFrameHeader { dims: [64, 0, 31], ..header }).unwrap_err();
        assert!(e.to_string().contains("[64, 0, 31]") && e.to_string().contains("no cell"), "{e}");
        let e = Grid::from_radio_frame_header(&RadioFrameHeader { range_start_m: 0.05, ..header }).unwrap_err();
        assert!(e.to_string().contains("range_start_m = 0.05") && e.to_string().contains("0.122"), "{e}");
        let e = Grid::from_radio_frame_header(&RadioFrameHeader { azimuth_step_deg: 0.0, ..header }).unwrap_err();
        assert!(e.to_string().contains("azimuth axis") && e.to_string().contains("step 0"), "{e}");
        let e = Grid::from_radio_frame_header(&RadioFrameHeader { dims: [4096, 4096, 4096], ..header }).unwrap_err();
        assert!(matches!(e, HeaderGridError::TooManyCells { .. }), "{e}");
    }

    #[test]
    fn bad_grid_names_the_key() {
        let n = OfdmNumerology::default();
        let e = GridConfig { range_max_m: 50.0, ..Default::default() }.resolve(&n).unwrap_err();
        assert!(e.to_string().contains("grid.range_max_m") && e.to_string().contains("33.6"), "{e}");
        let e = GridConfig { azimuth_step_deg: 0.0, ..Default::default() }.resolve(&n).unwrap_err();
        assert!(e.to_string().contains("grid.azimuth_step_deg"), "{e}");
    }
}
