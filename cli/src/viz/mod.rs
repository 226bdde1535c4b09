//! `rascene viz`: the live view. A Foxglove WebSocket server (the `foxglove` SDK's) that
//! publishes a running daemon's outputs on `<prefix>` as Foxglove's own message types, for the
//! Foxglove app (desktop or browser) or any client of the Foxglove WebSocket protocol:
//!
//! | topic | schema | from |
//! |---|---|---|
//! | `<prefix>/foxglove/detections` | `foxglove.PointCloud` | `<prefix>/points` |
//! | `<prefix>/foxglove/cells` | `foxglove.PointCloud` | the strongest cells of `<prefix>/radio_frame` (as in recordings) |
//! | `<prefix>/foxglove/range_azimuth` | `foxglove.RawImage` (rgb8) | `<prefix>/radio_frame`, largest over elevation |
//! | `<prefix>/foxglove/voxel_grid` | `foxglove.VoxelGrid` | `<prefix>/voxel_grid` |
//! | `<prefix>/foxglove/pose` | `foxglove.FrameTransform` | the pose of `<prefix>/radio_frame` (when valid) |
//! | `<prefix>/foxglove/status` | JSON (`rascene.DaemonStatus`) | `<prefix>/status` |
//!
//! and a page for a browser (`page`): the range-azimuth heatmap, the detections from above with
//! the field of view, the status. The layouts are documented in the README ("Live view").
//! Nothing is converted for a channel no client subscribes to. A client that falls behind loses its oldest messages
//! ([`MESSAGE_BACKLOG`]); the daemon never waits for the view. Services that appear later (the
//! daemon started after the view, or restarted) are attached when they appear.

use std::fmt::Debug;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use foxglove::messages::{
    packed_element_field::NumericType, FrameTransform, PackedElementField, PointCloud, Pose, Quaternion, RawImage,
    Vector3, VoxelGrid,
};
use foxglove::{Channel, ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer};
use iceoryx2::prelude::*;
use rascene_proto::ipc::{consumer_node, subscribe, SampleSubscriber, SubscribeError};
use rascene_proto::layout::{Described, FieldValues, Scalar};
use rascene_proto::points::{Point, PointsHeader, POINTS_SERVICE};
use rascene_proto::radio_frame::{service_name, RadioFrameHeader, RADIO_FRAME_SERVICE};
use rascene_proto::status::{DaemonStatus, STATUS_SERVICE};
use rascene_proto::voxel_grid::{VoxelGridHeader, VOXEL_GRID_SERVICE};
use thiserror::Error;
use tracing::warn;

use crate::quicklook::{checked_grid, max_over_elevation, DbScale};
use page::{PageFeed, PendingDetections};

mod page;
use crate::recording::{sensor_transform, timestamp, CellCloud, CELLS_TOPIC, POSE_TOPIC, SENSOR_FRAME_ID};

/// Topic suffixes of the live view's channels (`<prefix>/<suffix>`); cells and pose are the
/// recordings' ([`CELLS_TOPIC`], [`POSE_TOPIC`]), so one Foxglove layout serves both.
pub const DETECTIONS_TOPIC: &str = "foxglove/detections";
pub const RANGE_AZIMUTH_TOPIC: &str = "foxglove/range_azimuth";
pub const VOXEL_GRID_TOPIC: &str = "foxglove/voxel_grid";
pub const STATUS_TOPIC: &str = "foxglove/status";
/// The frame id of the range-azimuth picture (an image, not a camera of the sensor frame).
pub const RANGE_AZIMUTH_FRAME_ID: &str = "rascene_range_azimuth";

/// Messages queued per client before its oldest are dropped: about two seconds of every
/// channel at 10 frames/s (the SDK's default, 1024, would hold a gigabyte of voxel grids).
pub const MESSAGE_BACKLOG: usize = 128;
/// Missing services are looked for this often.
const ATTACH_PERIOD: Duration = Duration::from_secs(1);

/// What the view serves, and how it draws.
#[derive(Debug, Clone, PartialEq)]
pub struct VizOptions {
    pub prefix: String,
    /// Where the WebSocket server listens; port 0: one the system picks.
    pub listen: SocketAddr,
    /// Where the page is served (`None`: no page).
    pub page: Option<SocketAddr>,
    /// At most this many cells per frame on the cells cloud, the strongest ones...
    pub cloud_cells: usize,
    /// ...of those at least this far above the frame's noise floor, dB; also the voxels shown
    /// (this far above the grid's median).
    pub threshold_db: f32,
    /// The colour scales span this many dB.
    pub dynamic_range_db: f32,
    /// Stop after this long (`None`: until SIGINT or SIGTERM).
    pub duration: Option<Duration>,
}

impl VizOptions {
    pub fn new(prefix: &str, listen: SocketAddr) -> Self {
        VizOptions {
            prefix: prefix.to_string(),
            listen,
            page: None,
            cloud_cells: 512,
            threshold_db: 15.0,
            dynamic_range_db: 40.0,
            duration: None,
        }
    }

    fn validate(&self) -> Result<(), VizError> {
        let checks = [
            ("threshold_db", self.threshold_db, 0.0..=100.0, "0 to 100 dB"),
            ("dynamic_range_db", self.dynamic_range_db, 1.0..=200.0, "1 to 200 dB"),
        ];
        for (what, value, range, accepted) in checks {
            if !range.contains(&value) {
                return Err(VizError::Options { what, value: value.to_string(), accepted });
            }
        }
        Ok(())
    }
}

#[derive(Debug, Error)]
pub enum VizError {
    #[error("viz {what} = {value}; accepted: {accepted}")]
    Options { what: &'static str, value: String, accepted: &'static str },
    #[error("cannot start the Foxglove WebSocket server on {listen}: {detail}")]
    Server { listen: SocketAddr, detail: String },
    #[error("cannot serve the page on {listen}: {detail}")]
    Page { listen: SocketAddr, detail: String },
    #[error(transparent)]
    Subscribe(#[from] SubscribeError),
}

/// What a view served.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct VizSummary {
    /// Radio frames received from the daemon.
    pub frames: u64,
    /// Samples passed over because their header and payload disagree.
    pub refused: u64,
    pub seconds: f64,
}

/// A service subscribed once it exists, dropped (and looked for again) when it fails.
struct Input<T: Debug + ZeroCopySend + 'static, H: Debug + ZeroCopySend + 'static> {
    suffix: &'static str,
    subscriber: Option<SampleSubscriber<T, H>>,
}

impl<T: Debug + ZeroCopySend + 'static, H: Debug + ZeroCopySend + 'static> Input<T, H> {
    fn new(suffix: &'static str) -> Self {
        Input { suffix, subscriber: None }
    }

    fn attach(&mut self, node: &Node<ipc::Service>, prefix: &str) -> Result<(), VizError> {
        if self.subscriber.is_none() {
            self.subscriber = subscribe::<T, H>(node, prefix, self.suffix)?;
        }
        Ok(())
    }

    /// Hands each waiting sample to `take`; true if there was one.
    fn drain(&mut self, prefix: &str, mut take: impl FnMut(&H, &[T])) -> bool {
        let mut received = false;
        while let Some(subscriber) = &self.subscriber {
            match subscriber.receive() {
                Ok(Some(sample)) => {
                    received = true;
                    take(sample.user_header(), sample.payload());
                }
                Ok(None) => break,
                Err(e) => {
                    warn!("{}: cannot receive ({e:?}): subscribing again", service_name(prefix, self.suffix));
                    self.subscriber = None;
                }
            }
        }
        received
    }
}

/// The view's channels on the server's context.
struct Channels {
    detections: Channel<PointCloud>,
    cells: Channel<PointCloud>,
    range_azimuth: Channel<RawImage>,
    voxel_grid: Channel<VoxelGrid>,
    pose: Channel<FrameTransform>,
    status: Arc<RawChannel>,
}

impl Channels {
    fn new(context: &Arc<Context>, prefix: &str) -> Result<Self, foxglove::FoxgloveError> {
        let topic = |suffix| service_name(prefix, suffix);
        Ok(Channels {
            detections: ChannelBuilder::new(topic(DETECTIONS_TOPIC)).context(context).build(),
            cells: ChannelBuilder::new(topic(CELLS_TOPIC)).context(context).build(),
            range_azimuth: ChannelBuilder::new(topic(RANGE_AZIMUTH_TOPIC)).context(context).build(),
            voxel_grid: ChannelBuilder::new(topic(VOXEL_GRID_TOPIC)).context(context).build(),
            pose: ChannelBuilder::new(topic(POSE_TOPIC)).context(context).build(),
            status: ChannelBuilder::new(topic(STATUS_TOPIC))
                .context(context)
                .message_encoding("json")
                .schema(Schema::new(STATUS_SCHEMA_NAME, "jsonschema", status_json_schema().into_bytes()))
                .build_raw()?,
        })
    }
}

/// The schema name of the status channel: `DaemonStatus`'s fields by their names.
pub const STATUS_SCHEMA_NAME: &str = "rascene.DaemonStatus";

/// A JSON Schema of [`FieldValues`] of a [`DaemonStatus`]: each field, number or integer (an
/// array of them for an array field); a float not measured yet is null.
fn status_json_schema() -> String {
    let layout = DaemonStatus::layout();
    let properties: serde_json::Map<String, serde_json::Value> = layout
        .fields
        .iter()
        .map(|field| {
            let scalar = match field.scalar {
                Scalar::F32 | Scalar::F64 => serde_json::json!({ "type": ["number", "null"] }),
                _ => serde_json::json!({ "type": "integer" }),
            };
            let schema =
                if field.count == 1 { scalar } else { serde_json::json!({ "type": "array", "items": scalar }) };
            (field.name.to_string(), schema)
        })
        .collect();
    serde_json::json!({ "title": STATUS_SCHEMA_NAME, "type": "object", "properties": properties }).to_string()
}

/// Where a view serves, once clients can connect.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Serving {
    pub foxglove: SocketAddr,
    pub page: Option<SocketAddr>,
}

/// Serves the view of `options.prefix` on `options.listen` (and the page on `options.page`)
/// until SIGINT or SIGTERM (or `options.duration`); `listening` is told the addresses once
/// clients can connect.
pub fn serve(options: &VizOptions, listening: impl FnOnce(Serving)) -> Result<VizSummary, VizError> {
    options.validate()?;
    let node = consumer_node(SignalHandlingMode::HandleTerminationRequests)?;
    let server_error = |detail: String| VizError::Server { listen: options.listen, detail };
    // The server's own small runtime: this thread stays with iceoryx2.
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("rascene-viz-ws")
        .enable_all()
        .build()
        .map_err(|e| server_error(e.to_string()))?;
    let context = Context::new();
    let server = runtime
        .block_on(
            WebSocketServer::new()
                .name(format!("rascene viz {}", options.prefix))
                .bind(options.listen.ip().to_string(), options.listen.port())
                .message_backlog_size(MESSAGE_BACKLOG)
                .context(&context)
                .start(),
        )
        .map_err(|e| server_error(e.to_string()))?;
    let channels = Channels::new(&context, &options.prefix).map_err(|e| server_error(e.to_string()))?;
    let feed = PageFeed::new(&options.prefix);
    let page = match options.page {
        Some(listen) => Some(
            runtime
                .block_on(page::serve(listen, feed.clone()))
                .map_err(|e| VizError::Page { listen, detail: e.to_string() })?,
        ),
        None => None,
    };
    listening(Serving { foxglove: SocketAddr::new(options.listen.ip(), server.port()), page });

    let prefix = options.prefix.as_str();
    let mut radio = Input::<f32, RadioFrameHeader>::new(RADIO_FRAME_SERVICE);
    let mut points = Input::<Point, PointsHeader>::new(POINTS_SERVICE);
    let mut voxels = Input::<f32, VoxelGridHeader>::new(VOXEL_GRID_SERVICE);
    let mut status = Input::<u8, DaemonStatus>::new(STATUS_SERVICE);
    let mut views = Views::new(options, page.map(|_| feed));
    let mut summary = VizSummary::default();
    let started = Instant::now();
    let mut last_attach: Option<Instant> = None;
    loop {
        if last_attach.is_none_or(|t| t.elapsed() >= ATTACH_PERIOD) {
            last_attach = Some(Instant::now());
            radio.attach(&node, prefix)?;
            points.attach(&node, prefix)?;
            voxels.attach(&node, prefix)?;
            status.attach(&node, prefix)?;
        }
        // A frame's outputs are published before it: drained first, they are shown with it.
        let mut received = points.drain(prefix, |h, p| views.detections(&channels, h, p, &mut summary));
        received |= voxels.drain(prefix, |h, v| views.voxel_grid(&channels, h, v, &mut summary));
        received |= status.drain(prefix, |h, _| views.status(&channels, h));
        received |= radio.drain(prefix, |h, c| views.radio_frame(&channels, h, c, &mut summary));
        if options.duration.is_some_and(|d| started.elapsed() >= d) {
            break;
        }
        if !received && node.wait(Duration::from_millis(2)).is_err() {
            break;
        }
    }
    summary.seconds = started.elapsed().as_secs_f64();
    runtime.block_on(server.stop().wait());
    Ok(summary)
}

fn identity_pose(position: [f64; 3]) -> Pose {
    let [x, y, z] = position;
    Pose { position: Some(Vector3 { x, y, z }), orientation: Some(Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }) }
}

fn f32_field(name: &str, offset: u32) -> PackedElementField {
    PackedElementField { name: name.to_string(), offset, r#type: NumericType::Float32 as i32 }
}

fn u8_field(name: &str, offset: u32) -> PackedElementField {
    PackedElementField { name: name.to_string(), offset, r#type: NumericType::Uint8 as i32 }
}

/// The conversions, with what they keep between frames.
struct Views {
    page: Option<PageFeed>,
    pending_detections: PendingDetections,
    cloud: CellCloud,
    threshold_db: f32,
    dynamic_range_db: f32,
    /// A copy of the voxel grid, reordered to find its median.
    median_scratch: Vec<f32>,
    json: Vec<u8>,
}

impl Views {
    fn new(options: &VizOptions, page: Option<PageFeed>) -> Self {
        Views {
            page,
            pending_detections: PendingDetections::default(),
            cloud: CellCloud::new(options.cloud_cells, options.threshold_db),
            threshold_db: options.threshold_db,
            dynamic_range_db: options.dynamic_range_db,
            median_scratch: Vec::new(),
            json: Vec::new(),
        }
    }

    fn radio_frame(&mut self, channels: &Channels, header: &RadioFrameHeader, cells: &[f32], summary: &mut VizSummary) {
        summary.frames += 1;
        let log_time = header.stamp.sys_timestamp_ns;
        if channels.pose.has_sinks() {
            if let Some(transform) = sensor_transform(header) {
                channels.pose.log_with_time(&transform, log_time);
            }
        }
        let page = self.page.as_ref().filter(|page| page.has_clients());
        if !channels.cells.has_sinks() && !channels.range_azimuth.has_sinks() && page.is_none() {
            return;
        }
        let Ok(grid) = checked_grid(header, cells) else {
            summary.refused += 1;
            return;
        };
        if channels.cells.has_sinks() {
            channels.cells.log_with_time(&self.cloud.cloud(header, cells), log_time);
        }
        if channels.range_azimuth.has_sinks() || page.is_some() {
            let map = max_over_elevation(&grid, cells);
            let min_range_m = rascene_dsp::points::PointsConfig::default().min_range_m as f32;
            let scale = DbScale::of_range_azimuth(&grid, &map, self.dynamic_range_db, min_range_m);
            if channels.range_azimuth.has_sinks() {
                let image = range_azimuth_image(header, grid.n_azimuth, &map, scale);
                channels.range_azimuth.log_with_time(&image, log_time);
            }
            if let Some(page) = page {
                page::send_frame(page, header, &map, scale, &self.pending_detections);
            }
        }
    }

    fn detections(&mut self, channels: &Channels, header: &PointsHeader, points: &[Point], summary: &mut VizSummary) {
        let page = self.page.as_ref().is_some_and(|page| page.has_clients());
        if !channels.detections.has_sinks() && !page {
            return;
        }
        if header.number_of_elements as usize != points.len() {
            summary.refused += 1;
            return;
        }
        if page {
            self.pending_detections.keep(header, points);
        }
        if channels.detections.has_sinks() {
            channels.detections.log_with_time(&detections_cloud(header, points), header.stamp.sys_timestamp_ns);
        }
    }

    fn voxel_grid(&mut self, channels: &Channels, header: &VoxelGridHeader, cells: &[f32], summary: &mut VizSummary) {
        if !channels.voxel_grid.has_sinks() {
            return;
        }
        let [n_x, n_y, n_z] = header.dims.map(|n| n as usize);
        if n_x * n_y * n_z != cells.len() || header.number_of_elements as usize != cells.len() || cells.is_empty() {
            summary.refused += 1;
            return;
        }
        let median = median(cells, &mut self.median_scratch);
        let grid = voxel_grid_message(header, cells, median, self.threshold_db, self.dynamic_range_db);
        channels.voxel_grid.log_with_time(&grid, header.stamp.sys_timestamp_ns);
    }

    fn status(&mut self, channels: &Channels, status: &DaemonStatus) {
        let page = self.page.as_ref().filter(|page| page.has_clients());
        if !channels.status.has_sinks() && page.is_none() {
            return;
        }
        self.json.clear();
        serde_json::to_writer(&mut self.json, &FieldValues::of(status)).expect("a map of numbers serialises");
        if channels.status.has_sinks() {
            channels.status.log_with_meta(&self.json, PartialMetadata::with_log_time(status.sys_timestamp_ns));
        }
        if let Some(page) = page {
            page.status(&self.json);
        }
    }
}

/// The median of `values`, through `scratch` (no allocation once it has grown).
fn median(values: &[f32], scratch: &mut Vec<f32>) -> f32 {
    scratch.clear();
    scratch.extend_from_slice(values);
    let middle = scratch.len() / 2;
    *scratch.select_nth_unstable_by(middle, f32::total_cmp).1
}

/// A detection's magnitude in dB (20 log10 of the detected cell's magnitude), as both views show it.
pub(crate) fn intensity_db(point: &Point) -> f32 {
    20.0 * point.intensity.max(f32::MIN_POSITIVE).log10()
}

/// The detections as a `foxglove.PointCloud` in the sensor frame: x, y, z (m), intensity_db
/// (20 log10 of the detected cell's magnitude), range_m, azimuth_deg, elevation_deg; f32 each.
pub fn detections_cloud(header: &PointsHeader, points: &[Point]) -> PointCloud {
    const FIELDS: [&str; 7] = ["x", "y", "z", "intensity_db", "range_m", "azimuth_deg", "elevation_deg"];
    let mut data = Vec::with_capacity(points.len() * FIELDS.len() * 4);
    for p in points {
        let intensity_db = intensity_db(p);
        for v in [p.x_m, p.y_m, p.z_m, intensity_db, p.range_m, p.azimuth_deg, p.elevation_deg] {
            data.extend_from_slice(&v.to_le_bytes());
        }
    }
    PointCloud {
        timestamp: Some(timestamp(header.stamp.sys_timestamp_ns)),
        frame_id: SENSOR_FRAME_ID.to_string(),
        pose: Some(identity_pose([0.0; 3])),
        point_stride: (FIELDS.len() * 4) as u32,
        fields: FIELDS.iter().enumerate().map(|(i, name)| f32_field(name, (i * 4) as u32)).collect(),
        data: data.into(),
    }
}

/// The range-azimuth map as an rgb8 picture on the quicklook's colour scale: one pixel per cell,
/// the farthest range on the top row, azimuth increasing to the right (towards +x), as seen from
/// above.
pub(crate) fn range_azimuth_image(
    header: &RadioFrameHeader,
    n_azimuth: usize,
    range_azimuth: &[f32],
    scale: DbScale,
) -> RawImage {
    let mut data = Vec::with_capacity(range_azimuth.len() * 3);
    for row in range_azimuth.chunks_exact(n_azimuth).rev() {
        for &value in row {
            let colour = scale.colour(value);
            data.extend_from_slice(&[colour.0, colour.1, colour.2]);
        }
    }
    RawImage {
        timestamp: Some(timestamp(header.stamp.sys_timestamp_ns)),
        frame_id: RANGE_AZIMUTH_FRAME_ID.to_string(),
        width: n_azimuth as u32,
        height: (range_azimuth.len() / n_azimuth.max(1)) as u32,
        encoding: "rgb8".to_string(),
        step: (n_azimuth * 3) as u32,
        data: data.into(),
    }
}

/// The voxel grid as a `foxglove.VoxelGrid` in the sensor frame, reordered from the grid's
/// x-major order to Foxglove's z-y-x: per voxel `intensity_db` (f32, dB over the grid's median
/// `median`) and red, green, blue, alpha (u8, the colour scale from `threshold_db` up over
/// `dynamic_range_db`; transparent below `threshold_db`, so only what stands out is drawn).
pub(crate) fn voxel_grid_message(
    header: &VoxelGridHeader,
    cells: &[f32],
    median: f32,
    threshold_db: f32,
    dynamic_range_db: f32,
) -> VoxelGrid {
    const CELL_STRIDE: usize = 8;
    let [n_x, n_y, _] = header.dims.map(|n| n as usize);
    let floor = median.max(f32::MIN_POSITIVE);
    let reference = floor as f64 * 10f64.powf((threshold_db + dynamic_range_db) as f64 / 20.0);
    let scale = DbScale { reference, dynamic_range_db: dynamic_range_db as f64 };
    let mut data = vec![0u8; cells.len() * CELL_STRIDE];
    for (i, &value) in cells.iter().enumerate() {
        let (ix, iy, iz) = header.voxel(i);
        let at = ((iz * n_y + iy) * n_x + ix) * CELL_STRIDE;
        let db = 20.0 * (value.max(f32::MIN_POSITIVE) / floor).log10();
        let colour = scale.colour(value);
        let alpha = if db >= threshold_db { 255 } else { 0 };
        data[at..at + 4].copy_from_slice(&db.to_le_bytes());
        data[at + 4..at + CELL_STRIDE].copy_from_slice(&[colour.0, colour.1, colour.2, alpha]);
    }
    let origin = header.origin_m.map(f64::from);
    let voxel = header.voxel_m as f64;
    VoxelGrid {
        timestamp: Some(timestamp(header.stamp.sys_timestamp_ns)),
        frame_id: SENSOR_FRAME_ID.to_string(),
        pose: Some(identity_pose(origin)),
        row_count: n_y as u32,
        column_count: n_x as u32,
        cell_size: Some(Vector3 { x: voxel, y: voxel, z: voxel }),
        slice_stride: (n_x * n_y * CELL_STRIDE) as u32,
        row_stride: (n_x * CELL_STRIDE) as u32,
        cell_stride: CELL_STRIDE as u32,
        fields: vec![
            f32_field("intensity_db", 0),
            u8_field("red", 4),
            u8_field("green", 5),
            u8_field("blue", 6),
            u8_field("alpha", 7),
        ],
        data: data.into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_voxel_lands_at_its_place_in_foxglove_order_and_only_what_stands_out_is_opaque() {
        let header = VoxelGridHeader {
            dims: [2, 3, 4],
            number_of_elements: 24,
            origin_m: [-1.0, 0.5, -0.25],
            voxel_m: 0.125,
            ..Default::default()
        };
        let (ix, iy, iz) = (1, 2, 3);
        let mut cells = vec![1.0f32; 24];
        // 30 dB over the median (1.0); one at 10 dB, under the 15 dB threshold.
        cells[header.index(ix, iy, iz)] = 10f32.powf(30.0 / 20.0);
        cells[header.index(0, 1, 2)] = 10f32.powf(10.0 / 20.0);
        let grid = voxel_grid_message(&header, &cells, median(&cells, &mut Vec::new()), 15.0, 40.0);
        assert_eq!((grid.column_count, grid.row_count, grid.cell_stride), (2, 3, 8));
        assert_eq!((grid.row_stride, grid.slice_stride), (16, 48));
        assert_eq!(grid.data.len(), 24 * 8);
        let at = |x: usize, y: usize, z: usize| z * 48 + y * 16 + x * 8;
        let db = |offset: usize| f32::from_le_bytes(grid.data[offset..offset + 4].try_into().unwrap());
        assert!((db(at(ix, iy, iz)) - 30.0).abs() < 1e-3);
        assert!((db(at(0, 1, 2)) - 10.0).abs() < 1e-3);
        let opaque: Vec<usize> = (0..24).filter(|i| grid.data[i * 8 + 7] == 255).collect();
        assert_eq!(opaque, vec![at(ix, iy, iz) / 8]);
        let position = grid.pose.unwrap().position.unwrap();
        assert_eq!([position.x, position.y, position.z], [-1.0, 0.5, -0.25]);
        assert_eq!(grid.cell_size.unwrap().z, 0.125);
    }

    #[test]
    fn the_range_azimuth_picture_has_far_ranges_on_top_and_azimuth_rising_to_the_right() {
        let (n_range, n_azimuth) = (3, 4);
        let mut map = vec![0.01f32; n_range * n_azimuth];
        // Nearest range, largest azimuth: the bottom-right pixel.
        map[n_azimuth - 1] = 1.0;
        let scale = DbScale { reference: 1.0, dynamic_range_db: 40.0 };
        let image = range_azimuth_image(&RadioFrameHeader::default(), n_azimuth, &map, scale);
        assert_eq!((image.width, image.height, image.step), (4, 3, 12));
        let pixel = |row: usize, column: usize| &image.data[row * 12 + column * 3..row * 12 + column * 3 + 3];
        let top = DbScale::colour_at(1.0);
        let bottom = DbScale::colour_at(0.0);
        assert_eq!(pixel(2, 3), &[top.0, top.1, top.2]);
        assert_eq!(pixel(0, 0), &[bottom.0, bottom.1, bottom.2]);
        assert_eq!(image.data.chunks_exact(3).filter(|p| p == &[top.0, top.1, top.2]).count(), 1);
    }

    #[test]
    fn the_status_schema_names_every_field_the_status_messages_carry() {
        let schema: serde_json::Value = serde_json::from_str(&status_json_schema()).unwrap();
        let status = DaemonStatus { temperature_c: f64::NAN, ..Default::default() };
        let message = serde_json::to_value(FieldValues::of(&status)).unwrap();
        let properties = schema["properties"].as_object().unwrap();
        let fields = message.as_object().unwrap();
        assert_eq!(properties.keys().collect::<Vec<_>>(), fields.keys().collect::<Vec<_>>());
        assert_eq!(schema["properties"]["temperature_c"]["type"], serde_json::json!(["number", "null"]));
        assert!(fields["temperature_c"].is_null());
        assert_eq!(schema["properties"]["frames_published"]["type"], "integer");
    }

    #[test]
    fn bad_options_name_the_field_and_the_accepted_range() {
        let listen: SocketAddr = "127.0.0.1:0".parse().unwrap();
        let mut options = VizOptions::new("p", listen);
        options.dynamic_range_db = 0.0;
        let error = options.validate().unwrap_err().to_string();
        assert_eq!(error, "viz dynamic_range_db = 0; accepted: 1 to 200 dB");
    }
}
