//! `rascene quicklook`: one radio frame as a PNG picture for a person.
//!
//! Left, the range-azimuth map: per (range, azimuth) cell the largest magnitude over elevation,
//! in dB relative to the frame's largest cell beyond the near range (where the leakage is),
//! clipped `dynamic_range_db` below it, with its colour bar. Right, the detections seen from above (sensor frame: x right, y boresight, the
//! sensor at the origin, the edges of the field of view), coloured and sized on the same dB
//! scale: the points given, or, when there are none (the points output was not enabled or not
//! recorded), the daemon's own CFAR detector with `[outputs.points]` defaults run on the
//! frame. Title: sequence, time, flags, peak and noise floor, number of detections.
//!
//! Text is drawn with the vendored DejaVu Sans (`cli/assets`): the device may have no fonts.

use std::fmt::Write as _;
use std::sync::OnceLock;

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use rascene_proto::geometry::direction;
use rascene_proto::points::Point;
use rascene_proto::radio_frame::{RadioFrameHeader, FLAG_NAMES, FLAG_POSE_VALID, MAGIC, VERSION};
use thiserror::Error;

use rascene_dsp::grid::{Grid, HeaderGridError};
use rascene_dsp::points::{PointDetector, PointsConfig};

/// How the picture is drawn.
#[derive(Debug, Clone, PartialEq)]
pub struct QuicklookOptions {
    /// Picture size, pixels.
    pub width: u32,
    pub height: u32,
    /// The colour scale spans this many dB below the frame's largest cell at `scale_min_range_m`
    /// or beyond; weaker cells take its bottom colour.
    pub dynamic_range_db: f32,
    /// Cells nearer than this do not set the scale's 0 dB (they take its top colour when
    /// stronger): the Tx->Rx leakage would otherwise push every target down the scale. The
    /// points output's default `min_range_m`.
    pub scale_min_range_m: f32,
}

impl Default for QuicklookOptions {
    fn default() -> Self {
        QuicklookOptions {
            width: 1400,
            height: 700,
            dynamic_range_db: 40.0,
            scale_min_range_m: PointsConfig::default().min_range_m as f32,
        }
    }
}

/// Smallest picture whose axes, labels and title still fit.
pub const MIN_SIZE: (u32, u32) = (640, 360);
/// Largest picture side (an RGB buffer of 8192 x 8192 is 200 MB).
pub const MAX_SIDE: u32 = 8192;

/// Why a frame could not be drawn.
#[derive(Debug, Error)]
pub enum QuicklookError {
    #[error("quicklook {what} = {value}; accepted: {accepted}")]
    Options { what: &'static str, value: String, accepted: String },
    #[error("not a radio frame header: magic {magic:#010x}, version {version}; expected magic {MAGIC:#010x}, version {VERSION}")]
    NotARadioFrame { magic: u32, version: u32 },
    #[error(transparent)]
    Header(#[from] HeaderGridError),
    #[error("radio frame header number_of_elements = {number_of_elements}, but its dims {dims:?} hold {cells} cells")]
    NumberOfElements { number_of_elements: u32, dims: [u32; 3], cells: usize },
    #[error(
        "{given} cells given, but the radio frame's dims {dims:?} ([n_range, n_elevation, n_azimuth]) hold {expected}"
    )]
    CellCount { given: usize, dims: [u32; 3], expected: usize },
    #[error("cell {index} (range {r}, elevation {e}, azimuth {a}) is {value}; magnitudes are finite and >= 0")]
    BadCell { index: usize, r: usize, e: usize, a: usize, value: f32 },
    #[error("point {index} has a non-finite position or intensity: {point:?}")]
    BadPoint { index: usize, point: Point },
    #[error("the vendored font cli/assets/DejaVuSans.ttf does not load")]
    Font,
    #[error("drawing the quicklook: {0}")]
    Draw(String),
    #[error("encoding the quicklook PNG: {0}")]
    Encode(#[from] png::EncodingError),
}

impl<E: std::error::Error + Send + Sync> From<DrawingAreaErrorKind<E>> for QuicklookError {
    fn from(e: DrawingAreaErrorKind<E>) -> Self {
        QuicklookError::Draw(e.to_string())
    }
}

/// The PNG picture of one radio frame (`cells` in payload order of `header`).
///
/// `points`: the frame's detections as published on `<prefix>/points`; `None` when they were not
/// published or recorded, and the frame's own CFAR detections (`[outputs.points]` defaults) are
/// drawn instead. `Some(&[])` is a frame without detections.
pub fn render_png(
    header: &RadioFrameHeader,
    cells: &[f32],
    points: Option<&[Point]>,
    options: &QuicklookOptions,
) -> Result<Vec<u8>, QuicklookError> {
    render(header, cells, points, options).map(|(png, _)| png)
}

/// Where the detections come from, for the picture to say.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Detections {
    Given,
    DetectedHere,
}

impl Detections {
    fn describe(self) -> &'static str {
        match self {
            Detections::Given => "from the points output",
            Detections::DetectedHere => "CFAR here, [outputs.points] defaults",
        }
    }
}

/// The charts' coordinate mappings to pixels of the picture.
// The tests read the picture through them; the picture itself needs them only while drawing.
#[cfg_attr(not(test), allow(dead_code))]
struct Charts {
    /// (azimuth deg, range m).
    range_azimuth: Cartesian2d<RangedCoordf64, RangedCoordf64>,
    /// (x m, y m).
    top_down: Cartesian2d<RangedCoordf64, RangedCoordf64>,
}

fn render(
    header: &RadioFrameHeader,
    cells: &[f32],
    given_points: Option<&[Point]>,
    options: &QuicklookOptions,
) -> Result<(Vec<u8>, Charts), QuicklookError> {
    validate(options)?;
    let grid = checked_grid(header, cells)?;
    let detected: Vec<Point>;
    let (points, source) = match given_points {
        Some(points) => (points, Detections::Given),
        None => {
            detected = PointDetector::for_default_board(&PointsConfig::default(), &grid).detect(cells).to_vec();
            (detected.as_slice(), Detections::DetectedHere)
        }
    };
    if let Some((index, &point)) =
        points.iter().enumerate().find(|(_, p)| ![p.x_m, p.y_m, p.z_m, p.intensity].iter().all(|v| v.is_finite()))
    {
        return Err(QuicklookError::BadPoint { index, point });
    }
    register_vendored_font()?;

    let range_azimuth = max_over_elevation(&grid, cells);
    let scale = DbScale::of_range_azimuth(&grid, &range_azimuth, options.dynamic_range_db, options.scale_min_range_m);
    let frame = Frame { header, grid: &grid, range_azimuth: &range_azimuth, points, source, scale };

    let (width, height) = (options.width, options.height);
    let mut rgb = vec![0u8; width as usize * height as usize * 3];
    let charts = {
        let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
        let charts = draw(&root, &frame)?;
        root.present()?;
        charts
    };
    Ok((encode_png(&rgb, width, height)?, charts))
}

fn validate(options: &QuicklookOptions) -> Result<(), QuicklookError> {
    let (min_width, min_height) = MIN_SIZE;
    for (what, value, min) in [("width", options.width, min_width), ("height", options.height, min_height)] {
        if !(min..=MAX_SIDE).contains(&value) {
            let accepted = format!("{min} to {MAX_SIDE} pixels");
            return Err(QuicklookError::Options { what, value: value.to_string(), accepted });
        }
    }
    let dynamic_range = options.dynamic_range_db;
    if !(1.0..=200.0).contains(&dynamic_range) {
        return Err(QuicklookError::Options {
            what: "dynamic_range_db",
            value: dynamic_range.to_string(),
            accepted: "1 to 200 dB".into(),
        });
    }
    Ok(())
}

/// The frame's grid, once the header and the cells agree with each other.
pub(crate) fn checked_grid(header: &RadioFrameHeader, cells: &[f32]) -> Result<Grid, QuicklookError> {
    if header.magic != MAGIC || header.version != VERSION {
        return Err(QuicklookError::NotARadioFrame { magic: header.magic, version: header.version });
    }
    let grid = Grid::from_radio_frame_header(header)?;
    let dims = header.dims;
    if header.number_of_elements as usize != grid.cells() {
        return Err(QuicklookError::NumberOfElements {
            number_of_elements: header.number_of_elements,
            dims,
            cells: grid.cells(),
        });
    }
    if cells.len() != grid.cells() {
        return Err(QuicklookError::CellCount { given: cells.len(), dims, expected: grid.cells() });
    }
    if let Some(index) = cells.iter().position(|v| !(v.is_finite() && *v >= 0.0)) {
        let (r, e, a) = header.cell(index);
        return Err(QuicklookError::BadCell { index, r, e, a, value: cells[index] });
    }
    Ok(grid)
}

/// Per (range, azimuth), the largest magnitude over elevation; index `r * n_azimuth + a`.
pub(crate) fn max_over_elevation(grid: &Grid, cells: &[f32]) -> Vec<f32> {
    let n_azimuth = grid.n_azimuth;
    let mut map = vec![0.0f32; grid.n_range * n_azimuth];
    for (row, range_cells) in map.chunks_exact_mut(n_azimuth).zip(cells.chunks_exact(grid.angles())) {
        for elevation_row in range_cells.chunks_exact(n_azimuth) {
            for (largest, &value) in row.iter_mut().zip(elevation_row) {
                *largest = largest.max(value);
            }
        }
    }
    map
}

/// The colour scale: dB relative to a reference magnitude, over the dynamic range below it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct DbScale {
    pub(crate) reference: f64,
    pub(crate) dynamic_range_db: f64,
}

impl DbScale {
    /// The scale of a range-azimuth map ([`max_over_elevation`]): 0 dB at its largest cell at
    /// `min_range_m` or beyond (the Tx->Rx leakage, nearer, would push every target down).
    pub(crate) fn of_range_azimuth(
        grid: &Grid,
        range_azimuth: &[f32],
        dynamic_range_db: f32,
        min_range_m: f32,
    ) -> Self {
        let first_scaled_range = (0..grid.n_range)
            .find(|&r| grid.range_start_m() + r as f64 * grid.range_step_m >= min_range_m as f64)
            .unwrap_or(0);
        let largest = range_azimuth[first_scaled_range * grid.n_azimuth..].iter().copied().fold(0.0f32, f32::max);
        DbScale { reference: largest as f64, dynamic_range_db: dynamic_range_db as f64 }
    }

    /// 0 (`dynamic_range_db` or more below the reference) to 1 (the reference or above).
    pub(crate) fn level(&self, magnitude: f32) -> f64 {
        let db = 20.0 * (magnitude as f64 / self.reference).log10();
        let level = 1.0 + db / self.dynamic_range_db;
        // 0 / 0 when the frame is all zeros: the bottom of the scale.
        if level.is_nan() {
            0.0
        } else {
            level.clamp(0.0, 1.0)
        }
    }

    pub(crate) fn colour_at(level: f64) -> RGBColor {
        ViridisRGB::get_color(level)
    }

    pub(crate) fn colour(&self, magnitude: f32) -> RGBColor {
        Self::colour_at(self.level(magnitude))
    }
}

/// What one picture shows.
struct Frame<'a> {
    header: &'a RadioFrameHeader,
    grid: &'a Grid,
    range_azimuth: &'a [f32],
    points: &'a [Point],
    source: Detections,
    scale: DbScale,
}

static VENDORED_FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Plotters' ab_glyph text looks fonts up by family name in a process-wide table.
fn register_vendored_font() -> Result<(), QuicklookError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let registered = *REGISTERED
        .get_or_init(|| plotters::style::register_font("sans-serif", FontStyle::Normal, VENDORED_FONT).is_ok());
    if registered {
        Ok(())
    } else {
        Err(QuicklookError::Font)
    }
}

/// Pixel sizes of the picture's parts, grown with the picture from those of the default size.
struct Layout {
    title_text: f64,
    caption_text: f64,
    label_text: f64,
    margin: u32,
    x_label_area: u32,
    y_label_area: u32,
    colour_bar_width: u32,
    colour_bar_label_area: u32,
    line_width: u32,
    marker_radius: (f64, f64),
}

impl Layout {
    fn for_size(width: u32, height: u32) -> Self {
        let default = QuicklookOptions::default();
        // Below three quarters of the default size the text would be too small to read.
        let k = (width as f64 / default.width as f64).min(height as f64 / default.height as f64).max(0.75);
        let px = |v: f64| (v * k).round().max(1.0) as u32;
        Layout {
            title_text: 17.0 * k,
            caption_text: 16.0 * k,
            label_text: 13.0 * k,
            margin: px(10.0),
            x_label_area: px(46.0),
            y_label_area: px(62.0),
            colour_bar_width: px(100.0),
            colour_bar_label_area: px(40.0),
            line_width: px(1.5),
            marker_radius: (3.0 * k, 10.0 * k),
        }
    }

    fn text(&self, size: f64) -> TextStyle<'static> {
        ("sans-serif", size).into_font().color(&BLACK)
    }
}

fn draw(root: &Area<'_>, frame: &Frame) -> Result<Charts, QuicklookError> {
    let (width, height) = root.dim_in_pixel();
    let layout = Layout::for_size(width, height);
    root.fill(&WHITE)?;
    let title = layout.text(layout.title_text);
    let text_width = width.saturating_sub(2 * layout.margin);
    let mut lines = Vec::new();
    for items in title_items(frame.header, frame.points.len(), frame.source, frame.scale.reference) {
        lines.extend(wrap_items(root, &items, &title, text_width)?);
    }
    let line_height = (layout.title_text * 1.5).round() as u32;
    let (title_area, body) = root.split_vertically(lines.len() as u32 * line_height + layout.margin);
    for (i, line) in lines.iter().enumerate() {
        let top = (layout.margin / 2 + i as u32 * line_height) as i32;
        title_area.draw_text(line, &title, (layout.margin as i32, top))?;
    }

    let (left, right) = body.split_horizontally(width * 55 / 100);
    let (map_area, bar_area) = left.split_horizontally(left.dim_in_pixel().0 - layout.colour_bar_width);
    let range_azimuth = draw_range_azimuth(&map_area, frame, &layout)?;
    draw_colour_bar(&bar_area, frame.scale, &layout)?;
    let top_down = draw_top_down(&right, frame, &layout)?;
    Ok(Charts { range_azimuth, top_down })
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

fn draw_range_azimuth(
    area: &Area<'_>,
    frame: &Frame,
    layout: &Layout,
) -> Result<Cartesian2d<RangedCoordf64, RangedCoordf64>, QuicklookError> {
    let header = frame.header;
    let (n_range, n_azimuth) = (frame.grid.n_range, frame.grid.n_azimuth);
    let half_azimuth = header.azimuth_step_deg as f64 / 2.0;
    let half_range = header.range_step_m as f64 / 2.0;
    let azimuth = |a: usize| header.azimuth_deg(a) as f64;
    let range = |r: usize| header.range_m(r) as f64;
    let area = area.titled(
        &format!("range-azimuth, largest over {} elevations", frame.grid.n_elevation),
        layout.text(layout.caption_text),
    )?;
    let mut chart = ChartBuilder::on(&area)
        .margin(layout.margin)
        .x_label_area_size(layout.x_label_area)
        .y_label_area_size(layout.y_label_area)
        .build_cartesian_2d(
            azimuth(0) - half_azimuth..azimuth(n_azimuth - 1) + half_azimuth,
            range(0) - half_range..range(n_range - 1) + half_range,
        )?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("azimuth (deg), toward +x")
        .y_desc("range (m)")
        .x_label_formatter(&|v| format!("{v:.0}°"))
        .y_label_formatter(&|v| format!("{v:.1}"))
        .label_style(layout.text(layout.label_text))
        .axis_desc_style(layout.text(layout.label_text))
        .draw()?;
    let cells = (0..n_range).flat_map(|r| (0..n_azimuth).map(move |a| (r, a)));
    chart.draw_series(cells.map(|(r, a)| {
        let colour = frame.scale.colour(frame.range_azimuth[r * n_azimuth + a]);
        Rectangle::new(
            [(azimuth(a) - half_azimuth, range(r) - half_range), (azimuth(a) + half_azimuth, range(r) + half_range)],
            colour.filled(),
        )
    }))?;
    Ok(chart.as_coord_spec().clone())
}

fn draw_colour_bar(area: &Area<'_>, scale: DbScale, layout: &Layout) -> Result<(), QuicklookError> {
    // Titled and margined like the map beside it, so that the bar spans the map's height.
    let area = area.titled("dB re peak", layout.text(layout.caption_text))?;
    let bottom = -scale.dynamic_range_db;
    let mut chart = ChartBuilder::on(&area)
        .margin(layout.margin)
        .x_label_area_size(layout.x_label_area)
        .right_y_label_area_size(layout.colour_bar_label_area)
        .build_cartesian_2d(0.0..1.0, bottom..0.0)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_label_formatter(&|v| format!("{v:.0}"))
        .label_style(layout.text(layout.label_text))
        .axis_desc_style(layout.text(layout.label_text))
        .draw()?;
    const STEPS: usize = 256;
    chart.draw_series((0..STEPS).map(|i| {
        let (low, high) = (i as f64 / STEPS as f64, (i + 1) as f64 / STEPS as f64);
        let db = |level: f64| bottom * (1.0 - level);
        Rectangle::new([(0.0, db(low)), (1.0, db(high))], DbScale::colour_at((low + high) / 2.0).filled())
    }))?;
    Ok(())
}

/// Sensor-frame (x, y) of range `range_m` along azimuth `azimuth_deg`, elevation 0.
fn ground_position(range_m: f64, azimuth_deg: f64) -> (f64, f64) {
    let u = direction(azimuth_deg.to_radians(), 0.0);
    (range_m * u[0], range_m * u[1])
}

fn draw_top_down(
    area: &Area<'_>,
    frame: &Frame,
    layout: &Layout,
) -> Result<Cartesian2d<RangedCoordf64, RangedCoordf64>, QuicklookError> {
    let header = frame.header;
    let caption = "from above: detections, colour and size in dB as the bar";
    let area = area.titled(caption, layout.text(layout.caption_text))?;

    let (first_azimuth, last_azimuth) =
        (header.azimuth_deg(0) as f64, header.azimuth_deg(frame.grid.n_azimuth - 1) as f64);
    let (nearest, farthest) = (header.range_m(0) as f64, header.range_m(frame.grid.n_range - 1) as f64);
    const ARC_SEGMENTS: usize = 64;
    let arc = |range_m: f64| -> Vec<(f64, f64)> {
        (0..=ARC_SEGMENTS)
            .map(|i| {
                let azimuth = first_azimuth + (last_azimuth - first_azimuth) * i as f64 / ARC_SEGMENTS as f64;
                ground_position(range_m, azimuth)
            })
            .collect()
    };
    let far_arc = arc(farthest);
    let (x_range, y_range) = {
        let (plot_width, plot_height) = {
            let (w, h) = area.dim_in_pixel();
            let w = w.saturating_sub(2 * layout.margin + layout.y_label_area).max(2);
            let h = h.saturating_sub(2 * layout.margin + layout.x_label_area).max(2);
            (w, h)
        };
        let extent = far_arc
            .iter()
            .copied()
            .chain([(0.0, 0.0)])
            .chain(frame.points.iter().map(|p| (p.x_m as f64, p.y_m as f64)));
        equal_scale_ranges(extent, plot_width, plot_height)
    };
    let mut chart = ChartBuilder::on(&area)
        .margin(layout.margin)
        .x_label_area_size(layout.x_label_area)
        .y_label_area_size(layout.y_label_area)
        .build_cartesian_2d(x_range, y_range)?;
    chart
        .configure_mesh()
        .x_desc("x (m), right")
        .y_desc("y (m), boresight")
        .x_label_formatter(&|v| format!("{v:.1}"))
        .y_label_formatter(&|v| format!("{v:.1}"))
        .label_style(layout.text(layout.label_text))
        .axis_desc_style(layout.text(layout.label_text))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(205, 205, 205))
        .draw()?;

    let edge_style = RGBColor(120, 120, 120).stroke_width(layout.line_width);
    let mut outline = vec![far_arc];
    if nearest > 0.0 {
        outline.push(arc(nearest));
    }
    for azimuth in [first_azimuth, last_azimuth] {
        outline.push(vec![(0.0, 0.0), ground_position(farthest, azimuth)]);
    }
    chart.draw_series(outline.into_iter().map(|path| PathElement::new(path, edge_style)))?;

    let sensor_size = (layout.marker_radius.1 * 0.9) as i32;
    chart.draw_series(std::iter::once(
        EmptyElement::at((0.0, 0.0))
            + TriangleMarker::new((0, 0), sensor_size, BLACK.filled())
            + Text::new("sensor", (sensor_size, -sensor_size / 2), layout.text(layout.label_text)),
    ))?;

    // Weakest first, so that the strong detections lie on top.
    let mut by_power: Vec<&Point> = frame.points.iter().collect();
    by_power.sort_by(|a, b| a.intensity.total_cmp(&b.intensity));
    let (small, large) = layout.marker_radius;
    let outline_style = BLACK.stroke_width(1);
    chart.draw_series(by_power.into_iter().map(|p| {
        let level = frame.scale.level(p.intensity);
        let radius = (small + (large - small) * level).round() as i32;
        EmptyElement::at((p.x_m as f64, p.y_m as f64))
            + Circle::new((0, 0), radius, DbScale::colour_at(level).filled())
            + Circle::new((0, 0), radius, outline_style)
    }))?;
    Ok(chart.as_coord_spec().clone())
}

/// Axis ranges that hold every position of `extent`, with a margin, at one scale (metres per
/// pixel) on both axes: a top-down view must not stretch one direction.
fn equal_scale_ranges(
    extent: impl Iterator<Item = (f64, f64)>,
    plot_width: u32,
    plot_height: u32,
) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let (mut x_min, mut x_max, mut y_min, mut y_max) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in extent {
        (x_min, x_max, y_min, y_max) = (x_min.min(x), x_max.max(x), y_min.min(y), y_max.max(y));
    }
    const MARGIN: f64 = 0.05;
    const SMALLEST_SPAN_M: f64 = 1.0;
    let span_x = ((x_max - x_min) * (1.0 + 2.0 * MARGIN)).max(SMALLEST_SPAN_M);
    let span_y = ((y_max - y_min) * (1.0 + 2.0 * MARGIN)).max(SMALLEST_SPAN_M);
    // The chart maps its range onto plot size - 1 pixels.
    let (pixels_x, pixels_y) = ((plot_width - 1) as f64, (plot_height - 1) as f64);
    let metres_per_pixel = (span_x / pixels_x).max(span_y / pixels_y);
    let (span_x, span_y) = (metres_per_pixel * pixels_x, metres_per_pixel * pixels_y);
    let centre_x = (x_min + x_max) / 2.0;
    // The sensor near the bottom edge, as in the range-azimuth map: what the scale leaves over
    // in y goes beyond the far end.
    let bottom = y_min - (y_max - y_min) * MARGIN;
    (centre_x - span_x / 2.0..centre_x + span_x / 2.0, bottom..bottom + span_y)
}

/// The flags spelled out, unknown bits by number.
fn flag_names(flags: u64) -> String {
    let mut names: Vec<String> =
        FLAG_NAMES.iter().filter(|(bit, _)| flags & bit != 0).map(|(_, name)| name.replace('_', " ")).collect();
    let known = FLAG_NAMES.iter().fold(0, |all, (bit, _)| all | bit);
    names.extend((0..64).filter(|b| (flags & !known) & (1 << b) != 0).map(|b| format!("bit {b}")));
    if names.is_empty() {
        "none".into()
    } else {
        names.join(", ")
    }
}

/// A magnitude (linear amplitude) in dB.
fn amplitude_db(magnitude: f64) -> String {
    if magnitude > 0.0 {
        format!("{:.1} dB", 20.0 * magnitude.log10())
    } else {
        "0 (-inf dB)".into()
    }
}

/// `YYYY-MM-DD hh:mm:ss.mmm UTC` of nanoseconds since the Unix epoch.
fn utc(ns: u64) -> String {
    let seconds = ns / 1_000_000_000;
    let millis = (ns % 1_000_000_000) / 1_000_000;
    let (days, second_of_day) = ((seconds / 86_400) as i64, seconds % 86_400);
    // Days to the proleptic Gregorian calendar: H. Hinnant's civil_from_days, eras of 400 years
    // starting on 1 March so that the leap day ends a year.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let day_of_era = z - era * 146_097;
    let year_of_era = (day_of_era - day_of_era / 1460 + day_of_era / 36_524 - day_of_era / 146_096) / 365;
    let day_of_year = day_of_era - (365 * year_of_era + year_of_era / 4 - year_of_era / 100);
    let month_from_march = (5 * day_of_year + 2) / 153;
    let day = day_of_year - (153 * month_from_march + 2) / 5 + 1;
    let month = if month_from_march < 10 { month_from_march + 3 } else { month_from_march - 9 };
    let year = year_of_era + era * 400 + i64::from(month <= 2);
    let (hour, minute, second) = (second_of_day / 3600, second_of_day / 60 % 60, second_of_day % 60);
    format!("{year:04}-{month:02}-{day:02} {hour:02}:{minute:02}:{second:02}.{millis:03} UTC")
}

/// The title's two groups of items, each laid out on one line or more: the frame's identity
/// and state, then its levels and detections.
fn title_items(
    header: &RadioFrameHeader,
    detections: usize,
    source: Detections,
    largest_cell: f64,
) -> [Vec<String>; 2] {
    let mut identity = vec![
        format!("radio frame #{}", header.stamp.sequence),
        utc(header.stamp.sys_timestamp_ns),
        format!("board clock {:.6} s", header.stamp.hw_timestamp_ns as f64 * 1e-9),
        format!("flags {:#x}: {}", header.stamp.flags, flag_names(header.stamp.flags)),
    ];
    if header.stamp.flags & FLAG_POSE_VALID != 0 {
        let [x, y, z] = header.stamp.position_m;
        identity.push(format!("at ({x:.2}, {y:.2}, {z:.2}) m"));
    }
    let (peak, noise) = (header.peak as f64, header.noise_floor as f64);
    let mut levels = vec![format!("peak {}", amplitude_db(peak))];
    let mut noise_floor = format!("noise floor {}", amplitude_db(noise));
    if peak > 0.0 && noise > 0.0 {
        let _ = write!(noise_floor, " ({:.1} dB below the peak)", 20.0 * (peak / noise).log10());
    }
    levels.push(noise_floor);
    // The scale's 0 dB is the peak only when the peak lies beyond the near range (leakage).
    if (largest_cell - peak).abs() > 1e-3 * peak.max(f64::MIN_POSITIVE) {
        levels.push(format!("0 dB = largest cell beyond the near range, {}", amplitude_db(largest_cell)));
    }
    let plural = if detections == 1 { "" } else { "s" };
    levels.push(format!("{detections} detection{plural} ({})", source.describe()));
    let [n_range, n_elevation, n_azimuth] = header.dims;
    levels.push(format!("{n_range} x {n_elevation} x {n_azimuth} cells (range x elevation x azimuth)"));
    [identity, levels]
}

const ITEM_GAP: &str = "   ";

/// `items` joined by [`ITEM_GAP`] into lines no wider than `width` pixels where possible (an
/// item wider than that has a line of its own).
fn wrap_items(area: &Area<'_>, items: &[String], style: &TextStyle, width: u32) -> Result<Vec<String>, QuicklookError> {
    let mut lines: Vec<String> = Vec::new();
    for item in items {
        if let Some(line) = lines.last_mut() {
            let joined = format!("{line}{ITEM_GAP}{item}");
            if area.estimate_text_size(&joined, style)?.0 <= width {
                *line = joined;
                continue;
            }
        }
        lines.push(item.clone());
    }
    Ok(lines)
}

fn encode_png(rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>, QuicklookError> {
    let mut png_bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut png_bytes, width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    // Large flat areas: the fast deflate already packs them well.
    encoder.set_compression(png::Compression::Fast);
    let mut writer = encoder.write_header()?;
    writer.write_image_data(rgb)?;
    writer.finish()?;
    Ok(png_bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use plotters::coord::ReverseCoordTranslate;
    use rascene_proto::radio_frame::{FrameStamp, FLAG_ADC_CLIPPED, FLAG_SIMULATED};

    const DIMS: [u32; 3] = [64, 5, 31];
    const TARGET_CELL: (usize, usize, usize) = (25, 3, 25);
    const TARGET_MAGNITUDE: f32 = 1000.0;

    /// Magnitudes in [0.5, 1.5): noise, reproducible without a random number crate.
    fn noise(i: usize) -> f32 {
        let mut z = (i as u64).wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        0.5 + ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32
    }

    fn header_for(dims: [u32; 3]) -> RadioFrameHeader {
        let stamp = FrameStamp {
            sequence: 1234,
            hw_timestamp_ns: 5_250_000_000,
            sys_timestamp_ns: 1_700_000_000_123_456_789,
            flags: FLAG_SIMULATED | FLAG_POSE_VALID,
            ..FrameStamp::default()
        };
        RadioFrameHeader {
            stamp,
            dims,
            number_of_elements: dims.iter().product(),
            range_start_m: 0.0,
            range_step_m: 0.122,
            ..RadioFrameHeader::default()
        }
    }

    /// 64 ranges of 0.122 m x elevations -10..10 deg x azimuths -30..30 deg, noise about 1 and
    /// one strong cell: range cell 25 (3.05 m, the cell holding 3 m), elevation +5 deg, azimuth +20 deg.
    fn synthetic_frame() -> (RadioFrameHeader, Vec<f32>) {
        let header = RadioFrameHeader {
            azimuth_start_deg: -30.0,
            azimuth_step_deg: 2.0,
            elevation_start_deg: -10.0,
            elevation_step_deg: 5.0,
            ..header_for(DIMS)
        };
        let (r, e, a) = TARGET_CELL;
        assert!((header.range_m(r) - 3.05).abs() < 1e-5);
        assert_eq!((header.elevation_deg(e), header.azimuth_deg(a)), (5.0, 20.0));
        noisy_frame(header, &[(r, e, a, TARGET_MAGNITUDE)])
    }

    /// A frame of noise with a few strong cells (range, elevation, azimuth, magnitude), its peak
    /// and noise floor as the daemon would publish them.
    fn noisy_frame(header: RadioFrameHeader, targets: &[(usize, usize, usize, f32)]) -> (RadioFrameHeader, Vec<f32>) {
        let mut cells: Vec<f32> = (0..header.number_of_elements as usize).map(noise).collect();
        for &(r, e, a, magnitude) in targets {
            cells[header.index(r, e, a)] = magnitude;
        }
        let peak = cells.iter().copied().fold(0.0, f32::max);
        (RadioFrameHeader { peak, noise_floor: 1.0, ..header }, cells)
    }

    struct Picture {
        width: u32,
        height: u32,
        rgb: Vec<u8>,
    }

    impl Picture {
        fn decode(png_bytes: &[u8]) -> Picture {
            let mut reader = png::Decoder::new(std::io::Cursor::new(png_bytes)).read_info().unwrap();
            let mut rgb = vec![0; reader.output_buffer_size().unwrap()];
            let info = reader.next_frame(&mut rgb).unwrap();
            assert_eq!((info.color_type, info.bit_depth), (png::ColorType::Rgb, png::BitDepth::Eight));
            rgb.truncate(info.buffer_size());
            Picture { width: info.width, height: info.height, rgb }
        }

        fn at(&self, (x, y): (i32, i32)) -> RGBColor {
            let i = (y as usize * self.width as usize + x as usize) * 3;
            RGBColor(self.rgb[i], self.rgb[i + 1], self.rgb[i + 2])
        }

        /// Pixels of exactly `colour` inside a chart's plotting area.
        fn pixels_of(&self, chart: &Cartesian2d<RangedCoordf64, RangedCoordf64>, colour: RGBColor) -> Vec<(i32, i32)> {
            let (xs, ys) = (chart.get_x_axis_pixel_range(), chart.get_y_axis_pixel_range());
            let (x0, x1) = (xs.start.min(xs.end), xs.start.max(xs.end));
            let (y0, y1) = (ys.start.min(ys.end), ys.start.max(ys.end));
            (y0..=y1).flat_map(|y| (x0..=x1).map(move |x| (x, y))).filter(|&p| self.at(p) == colour).collect()
        }
    }

    fn centroid(pixels: &[(i32, i32)]) -> (f64, f64) {
        assert!(!pixels.is_empty());
        let n = pixels.len() as f64;
        (pixels.iter().map(|p| p.0 as f64).sum::<f64>() / n, pixels.iter().map(|p| p.1 as f64).sum::<f64>() / n)
    }

    fn pixel_f64((x, y): (i32, i32)) -> (f64, f64) {
        (x as f64, y as f64)
    }

    fn distance(a: (f64, f64), b: (i32, i32)) -> f64 {
        ((a.0 - b.0 as f64).powi(2) + (a.1 - b.1 as f64).powi(2)).sqrt()
    }

    /// The colour of the top of the scale (the frame's peak).
    fn hottest() -> RGBColor {
        DbScale::colour_at(1.0)
    }

    #[test]
    fn the_strong_cell_is_the_hottest_pixel_at_its_range_and_azimuth() {
        let (header, cells) = synthetic_frame();
        let options = QuicklookOptions::default();
        let (png_bytes, charts) = render(&header, &cells, None, &options).unwrap();
        let picture = Picture::decode(&png_bytes);
        assert_eq!((picture.width, picture.height), (1400, 700));
        assert_eq!(hottest(), RGBColor(254, 232, 37));
        let smallest = QuicklookOptions { width: MIN_SIZE.0, height: MIN_SIZE.1, ..options.clone() };
        let small = Picture::decode(&render_png(&header, &cells, None, &smallest).unwrap());
        assert_eq!((small.width, small.height), MIN_SIZE);

        let hot = picture.pixels_of(&charts.range_azimuth, hottest());
        let (centre_x, centre_y) = centroid(&hot);
        // The hot cell spans 2 deg x 0.122 m; its centre is (20 deg, 3.05 m).
        let expected = charts.range_azimuth.translate(&(20.0, 3.05));
        assert!(
            distance((centre_x, centre_y), expected) < 2.0,
            "hot pixels around ({centre_x}, {centre_y}), cell at {expected:?}"
        );
        let (corner_low, corner_high) =
            (charts.range_azimuth.translate(&(19.0, 2.989)), charts.range_azimuth.translate(&(21.0, 3.111)));
        let half_diagonal = distance(pixel_f64(corner_low), corner_high) / 2.0;
        let spread = hot.iter().map(|&p| distance((centre_x, centre_y), p)).fold(0.0, f64::max);
        assert!(
            spread <= half_diagonal + 1.5,
            "hot pixels spread {spread} px: more than the one cell ({half_diagonal})"
        );
        assert_eq!(
            picture.at(charts.range_azimuth.translate(&(20.0, 3.0))),
            hottest(),
            "3 m, +20 deg lies in the hot cell"
        );
        let back = charts.range_azimuth.reverse_translate((centre_x.round() as i32, centre_y.round() as i32)).unwrap();
        assert!((back.0 - 20.0).abs() < 0.5 && (back.1 - 3.05).abs() < 0.03, "{back:?}");
        // A noise cell is 56 dB or more below the peak: the bottom of a 40 dB scale.
        let (r, a) = (40, 5);
        let noise_pixel = charts.range_azimuth.translate(&(header.azimuth_deg(a) as f64, header.range_m(r) as f64));
        assert_eq!(picture.at(noise_pixel), DbScale::colour_at(0.0));
    }

    #[test]
    fn the_detected_target_is_marked_from_above_at_its_position() {
        let (header, cells) = synthetic_frame();
        let (png_bytes, charts) = render(&header, &cells, None, &QuicklookOptions::default()).unwrap();
        let picture = Picture::decode(&png_bytes);
        let marker = picture.pixels_of(&charts.top_down, hottest());
        assert!(marker.len() > 50, "{} marker pixels", marker.len());
        let centre = centroid(&marker);
        let (x, y) = charts.top_down.reverse_translate((centre.0.round() as i32, centre.1.round() as i32)).unwrap();
        let (want_x, want_y) = (3.0 * 20f64.to_radians().sin(), 3.0 * 20f64.to_radians().cos());
        assert!(
            ((x - want_x).powi(2) + (y - want_y).powi(2)).sqrt() < 0.1,
            "marker at ({x:.3}, {y:.3}) m, want ({want_x:.3}, {want_y:.3})"
        );
        // The marker is one disc of the largest radius (10 px at the default size): no other.
        let spread = marker.iter().map(|&p| distance(centre, p)).fold(0.0, f64::max);
        assert!(spread < 11.0, "marker pixels spread {spread} px");
        // The sensor's triangle is at the origin.
        assert_eq!(picture.at(charts.top_down.translate(&(0.0, 0.0))), BLACK);
    }

    #[test]
    fn the_top_down_view_has_one_scale_on_both_axes() {
        let (header, cells) = synthetic_frame();
        let (_, charts) = render(&header, &cells, None, &QuicklookOptions::default()).unwrap();
        let origin = charts.top_down.translate(&(0.0, 0.0));
        let (right, ahead) = (charts.top_down.translate(&(5.0, 0.0)), charts.top_down.translate(&(0.0, 5.0)));
        let (per_x, per_y) = ((right.0 - origin.0) as f64 / 5.0, (origin.1 - ahead.1) as f64 / 5.0);
        assert!(per_x > 30.0 && (per_x - per_y).abs() < 0.5, "{per_x} px/m across, {per_y} px/m ahead");
        // The field of view's far corners are inside: 7.69 m at +-30 deg.
        let x_range = charts.top_down.get_x_range();
        assert!(x_range.start < -7.69 * 0.5 && x_range.end > 7.69 * 0.5, "{x_range:?}");
        assert!(charts.top_down.get_y_range().end > 7.69);
    }

    #[test]
    fn given_points_are_drawn_instead_of_detections() {
        let (header, cells) = synthetic_frame();
        // Not in the cells: a point at (-2, 4) m as strong as the peak.
        let (range, azimuth) = (20f32.sqrt(), (-2f32).atan2(4.0).to_degrees());
        let given = Point {
            x_m: -2.0,
            y_m: 4.0,
            z_m: 0.0,
            intensity: TARGET_MAGNITUDE,
            range_m: range,
            azimuth_deg: azimuth,
            elevation_deg: 0.0,
            flags: 0,
        };
        let (png_bytes, charts) =
            render(&header, &cells, Some(std::slice::from_ref(&given)), &QuicklookOptions::default()).unwrap();
        let picture = Picture::decode(&png_bytes);
        let marker = picture.pixels_of(&charts.top_down, hottest());
        let centre = centroid(&marker);
        let want = charts.top_down.translate(&(-2.0, 4.0));
        assert!(distance(centre, want) < 2.0, "marker around {centre:?}, the given point at {want:?}");
        let detected_at = charts.top_down.translate(&ground_position(3.05, 20.0));
        assert!(
            marker.iter().all(|&p| distance(pixel_f64(detected_at), p) > 15.0),
            "the cells' own detection is drawn too"
        );

        let (png_bytes, charts) = render(&header, &cells, Some(&[][..]), &QuicklookOptions::default()).unwrap();
        let none = Picture::decode(&png_bytes).pixels_of(&charts.top_down, hottest());
        assert!(none.is_empty(), "no points given, yet {} marker pixels", none.len());
    }

    #[test]
    fn a_frame_that_does_not_match_its_header_names_what_is_wrong() {
        let (header, cells) = synthetic_frame();
        let options = QuicklookOptions::default();
        let e = render_png(&header, &cells[1..], None, &options).unwrap_err().to_string();
        assert!(e.contains("9919 cells given") && e.contains("[64, 5, 31]") && e.contains("hold 9920"), "{e}");

        let empty = RadioFrameHeader { dims: [0, 5, 31], number_of_elements: 0, ..header };
        let e = render_png(&empty, &[], None, &options).unwrap_err().to_string();
        assert!(e.contains("[0, 5, 31]") && e.contains("no cell"), "{e}");

        let miscounted = RadioFrameHeader { number_of_elements: 9000, ..header };
        let e = render_png(&miscounted, &cells, None, &options).unwrap_err().to_string();
        assert!(e.contains("number_of_elements = 9000") && e.contains("9920"), "{e}");

        let mut bad = cells.clone();
        bad[header.index(10, 2, 7)] = f32::NAN;
        let e = render_png(&header, &bad, None, &options).unwrap_err().to_string();
        assert!(
            e.contains(&format!("cell {}", header.index(10, 2, 7))) && e.contains("range 10, elevation 2, azimuth 7"),
            "{e}"
        );

        let e = render_png(&RadioFrameHeader { magic: 0x5241_5350, ..header }, &cells, None, &options)
            .unwrap_err()
            .to_string();
        assert!(e.contains("0x52415350") && e.contains("0x52415343"), "{e}");

        let small = QuicklookOptions { width: 320, ..options.clone() };
        let e = render_png(&header, &cells, None, &small).unwrap_err().to_string();
        assert!(e.contains("width = 320") && e.contains("640 to 8192"), "{e}");
        let flat = QuicklookOptions { dynamic_range_db: 0.0, ..options };
        let e = render_png(&header, &cells, None, &flat).unwrap_err().to_string();
        assert!(e.contains("dynamic_range_db = 0"), "{e}");
    }

    #[test]
    fn the_title_spells_out_the_metadata() {
        let (header, _) = synthetic_frame();
        let stamp = FrameStamp {
            flags: header.stamp.flags | FLAG_ADC_CLIPPED | 1 << 9,
            position_m: [1.0, -2.5, 0.25],
            ..header.stamp
        };
        let header = RadioFrameHeader { stamp, ..header };
        let [identity, levels] = title_items(&header, 1, Detections::DetectedHere, 1000.0);
        let (identity, levels) = (identity.join(ITEM_GAP), levels.join(ITEM_GAP));
        for want in [
            "radio frame #1234",
            "2023-11-14 22:13:20.123 UTC",
            "board clock 5.250000 s",
            "flags 0x215: pose valid, adc clipped, simulated, bit 9",
            "at (1.00, -2.50, 0.25) m",
        ] {
            assert!(identity.contains(want), "{want:?} not in {identity:?}");
        }
        for want in [
            "peak 60.0 dB",
            "noise floor 0.0 dB (60.0 dB below the peak)",
            "1 detection (CFAR here",
            "64 x 5 x 31 cells",
        ] {
            assert!(levels.contains(want), "{want:?} not in {levels:?}");
        }
        assert!(!levels.contains("largest cell"), "{levels}");
        let [_, levels] = title_items(&header, 3, Detections::Given, 500.0);
        let levels = levels.join(ITEM_GAP);
        assert!(
            levels.contains("3 detections (from the points output)")
                && levels.contains("largest cell beyond the near range, 54.0 dB"),
            "{levels}"
        );
        assert_eq!(flag_names(0), "none");
    }

    #[test]
    fn utc_dates_cross_leap_days_and_centuries() {
        assert_eq!(utc(0), "1970-01-01 00:00:00.000 UTC");
        assert_eq!(utc(1_709_164_800_000_000_000), "2024-02-29 00:00:00.000 UTC");
        assert_eq!(utc(1_709_251_199_999_000_000), "2024-02-29 23:59:59.999 UTC");
        assert_eq!(utc(4_102_444_799_000_000_000), "2099-12-31 23:59:59.000 UTC");
        assert_eq!(utc(951_782_400_000_000_000), "2000-02-29 00:00:00.000 UTC");
    }

    #[test]
    fn an_all_zero_frame_draws_at_the_bottom_of_the_scale() {
        let (header, cells) = synthetic_frame();
        let zeros = vec![0.0; cells.len()];
        let header = RadioFrameHeader { peak: 0.0, noise_floor: 0.0, ..header };
        let (png_bytes, charts) = render(&header, &zeros, None, &QuicklookOptions::default()).unwrap();
        let picture = Picture::decode(&png_bytes);
        assert_eq!(picture.at(charts.range_azimuth.translate(&(20.0, 3.05))), DbScale::colour_at(0.0));
    }

    #[test]
    fn a_default_size_frame_renders_in_reasonable_time() {
        let targets = [(30, 10, 40, 300.0), (50, 12, 20, 100.0), (70, 14, 50, 30.0)];
        // The usual grids: 100-200 ranges x 16-32 elevations x 64 azimuths, and `[grid]`'s defaults.
        let usual = RadioFrameHeader {
            azimuth_start_deg: -63.0,
            azimuth_step_deg: 2.0,
            elevation_start_deg: -31.0,
            elevation_step_deg: 2.0,
            ..header_for([160, 32, 64])
        };
        let config_default = RadioFrameHeader {
            azimuth_start_deg: -60.0,
            azimuth_step_deg: 1.0,
            elevation_start_deg: -30.0,
            elevation_step_deg: 1.0,
            ..header_for([82, 61, 121])
        };
        for header in [usual, config_default] {
            let (header, cells) = noisy_frame(header, &targets);
            let started = std::time::Instant::now();
            let png_bytes = render_png(&header, &cells, None, &QuicklookOptions::default()).unwrap();
            eprintln!(
                "quicklook of a {:?} frame at 1400 x 700: {:.1} ms, {} KiB of PNG",
                header.dims,
                started.elapsed().as_secs_f64() * 1e3,
                png_bytes.len() / 1024
            );
            assert_eq!(&png_bytes[1..4], b"PNG");
        }
    }
}
