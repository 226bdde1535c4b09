//! MCAP recordings of a running daemon's services (`rascene record`), and their replay on the
//! same services (`rascene replay`), optionally reprocessing the raw frames through the current
//! pipeline. The format is documented in `proto/RECORDING.md`.
//!
//! Every service is recorded natively: a message is the iceoryx2 sample's user header followed
//! by its payload, byte for byte, and the channel's schema is the JSON layout of both
//! ([`rascene_proto::layout`]), so a reader needs no Rascene code. Two more channels are for
//! Foxglove as it is: the strongest cells of each radio frame as `foxglove.PointCloud` in the
//! sensor frame, and the sensor pose as `foxglove.FrameTransform`.

use std::collections::{BTreeMap, HashMap};
use std::fmt::Debug;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use bytemuck::Pod;
use foxglove::messages::{
    packed_element_field::NumericType, FrameTransform, PackedElementField, PointCloud, Pose, Quaternion, Timestamp,
    Vector3,
};
use foxglove::Encode;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use rascene_proto::cir::{CirHeader, CIR_SERVICE};
use rascene_proto::geometry::direction;
use rascene_proto::layout::{Described, StructLayout};
use rascene_proto::points::{Point, PointsHeader, POINTS_SERVICE};
use rascene_proto::radio_frame::{
    service_name, OutputQos, RadioFrameHeader, FLAG_NAMES, FLAG_POSE_VALID, RADIO_FRAME_SERVICE,
};
use rascene_proto::raw::{
    CalibrationHeader, ConfigHeader, RawFrameHeader, CALIBRATION_QOS, CALIBRATION_SERVICE, CONFIG_SERVICE, RAW_QOS,
    RAW_SERVICE,
};
use rascene_proto::status::{DaemonStatus, STATUS_SERVICE};
use rascene_proto::voxel_grid::{VoxelGridHeader, VOXEL_GRID_SERVICE};

/// The message encoding of the native channels: header then payload, `#[repr(C)]`, little-endian.
pub const NATIVE_MESSAGE_ENCODING: &str = "rascene.repr-c";
/// The schema encoding of the native channels: JSON, `{"header": layout, "payload": element}`.
pub const LAYOUT_SCHEMA_ENCODING: &str = "rascene.layout+json";
/// The MCAP profile.
pub const PROFILE: &str = "rascene";
/// Frame ids of the Foxglove channels.
pub const SENSOR_FRAME_ID: &str = "rascene_sensor";
pub const WORLD_FRAME_ID: &str = "world";
/// Topic suffixes of the Foxglove channels (`<prefix>/<suffix>`).
pub const CELLS_TOPIC: &str = "foxglove/cells";
pub const POSE_TOPIC: &str = "foxglove/pose";

/// A service recorded natively.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum NativeKind {
    RadioFrame,
    VoxelGrid,
    Points,
    Cir,
    Status,
    Raw,
    Calibration,
    Config,
}

impl NativeKind {
    pub const ALL: [NativeKind; 8] = [
        NativeKind::RadioFrame,
        NativeKind::VoxelGrid,
        NativeKind::Points,
        NativeKind::Cir,
        NativeKind::Status,
        NativeKind::Raw,
        NativeKind::Calibration,
        NativeKind::Config,
    ];

    /// The service name suffix, which is also the topic's.
    pub fn suffix(self) -> &'static str {
        match self {
            NativeKind::RadioFrame => RADIO_FRAME_SERVICE,
            NativeKind::VoxelGrid => VOXEL_GRID_SERVICE,
            NativeKind::Points => POINTS_SERVICE,
            NativeKind::Cir => CIR_SERVICE,
            NativeKind::Status => STATUS_SERVICE,
            NativeKind::Raw => RAW_SERVICE,
            NativeKind::Calibration => CALIBRATION_SERVICE,
            NativeKind::Config => CONFIG_SERVICE,
        }
    }

    pub fn schema_name(self) -> &'static str {
        match self {
            NativeKind::RadioFrame => "rascene.RadioFrame",
            NativeKind::VoxelGrid => "rascene.VoxelGrid",
            NativeKind::Points => "rascene.Points",
            NativeKind::Cir => "rascene.Cir",
            NativeKind::Status => "rascene.DaemonStatus",
            NativeKind::Raw => "rascene.RawFrame",
            NativeKind::Calibration => "rascene.Calibration",
            NativeKind::Config => "rascene.ProcessingConfig",
        }
    }

    pub fn from_schema_name(name: &str) -> Option<NativeKind> {
        NativeKind::ALL.into_iter().find(|k| k.schema_name() == name)
    }

    pub fn header_layout(self) -> StructLayout {
        match self {
            NativeKind::RadioFrame => RadioFrameHeader::layout(),
            NativeKind::VoxelGrid => VoxelGridHeader::layout(),
            NativeKind::Points => PointsHeader::layout(),
            NativeKind::Cir => CirHeader::layout(),
            NativeKind::Status => DaemonStatus::layout(),
            NativeKind::Raw => RawFrameHeader::layout(),
            NativeKind::Calibration => CalibrationHeader::layout(),
            NativeKind::Config => ConfigHeader::layout(),
        }
    }

    /// The schema: the header's layout and the payload's element (a scalar name or a layout).
    pub fn schema(self) -> String {
        let element = match self {
            NativeKind::RadioFrame | NativeKind::VoxelGrid => serde_json::json!("f32"),
            // Published as interleaved f32; described as what they are, so that the header's
            // `number_of_elements` counts the payload's elements, as for every other kind.
            NativeKind::Cir => serde_json::to_value(complex32_layout()).expect("a layout serialises"),
            NativeKind::Points => serde_json::to_value(Point::layout()).expect("a layout serialises"),
            NativeKind::Status | NativeKind::Raw | NativeKind::Calibration | NativeKind::Config => {
                serde_json::json!("u8")
            }
        };
        let mut schema = serde_json::json!({ "header": self.header_layout(), "payload": { "element": element } });
        if self.has_radio_frame_flags() {
            // The header's `flags` are the radio frame's: their bits, by name.
            let bits: serde_json::Map<String, serde_json::Value> =
                FLAG_NAMES.iter().map(|&(bit, name)| (name.to_string(), bit.into())).collect();
            schema["flags"] = bits.into();
        }
        schema.to_string()
    }

    /// The header's `flags` field holds the radio frame's `FLAG_*` bits.
    fn has_radio_frame_flags(self) -> bool {
        matches!(
            self,
            NativeKind::RadioFrame | NativeKind::VoxelGrid | NativeKind::Points | NativeKind::Cir | NativeKind::Raw
        )
    }

    /// Whether `schema` (a recording's) is this build's schema of the kind: the same JSON value,
    /// whatever its formatting or key order.
    fn has_schema(self, schema: &[u8]) -> bool {
        let ours: serde_json::Value = serde_json::from_str(&self.schema()).expect("our schema is JSON");
        serde_json::from_slice::<serde_json::Value>(schema).is_ok_and(|theirs| theirs == ours)
    }

    fn qos(self) -> OutputQos {
        match self {
            NativeKind::Status => rascene_proto::status::QOS,
            NativeKind::Raw => RAW_QOS,
            NativeKind::Calibration | NativeKind::Config => CALIBRATION_QOS,
            _ => OutputQos::RADIO_FRAME,
        }
    }

    /// The raw frames, the calibration and the configuration are recorded with `--raw` only.
    fn is_raw(self) -> bool {
        matches!(self, NativeKind::Raw | NativeKind::Calibration | NativeKind::Config)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("{service} does not exist: {hint}")]
    NoService { service: String, hint: &'static str },
    #[error("{service}: {detail}")]
    Iceoryx { service: String, detail: String },
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: {source}", path.display())]
    Mcap { path: PathBuf, source: mcap::McapError },
    #[error("{}: {detail}", path.display())]
    Format { path: PathBuf, detail: String },
    #[error(transparent)]
    Publish(#[from] crate::publisher::PublishError),
    #[error("{0}")]
    Setup(String),
}

fn iceoryx_error(service: &str, what: &str, error: &dyn Debug) -> RecordingError {
    RecordingError::Iceoryx { service: service.to_string(), detail: format!("{what}: {error:?}") }
}

/// What `rascene record` records.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    pub prefix: String,
    pub output: PathBuf,
    /// Also `<prefix>/raw` and `<prefix>/calibration` (the daemon's `[outputs.raw]`).
    pub raw: bool,
    /// Stop after this many radio frames.
    pub frames: Option<u64>,
    /// Stop after this long.
    pub duration: Option<Duration>,
    /// Wait this long for the daemon's radio-frame service to appear.
    pub wait: Duration,
    /// At most this many cells per frame on the Foxglove cloud, the strongest ones...
    pub cloud_cells: usize,
    /// ...of those at least this far above the frame's noise floor, dB.
    pub cloud_threshold_db: f32,
}

impl RecordOptions {
    pub fn new(prefix: &str, output: &Path) -> Self {
        RecordOptions {
            prefix: prefix.to_string(),
            output: output.to_path_buf(),
            raw: false,
            frames: None,
            duration: None,
            wait: Duration::from_secs(5),
            cloud_cells: 512,
            cloud_threshold_db: 15.0,
        }
    }
}

/// What a recording holds.
#[derive(Debug, Clone, Default)]
pub struct RecordSummary {
    /// Messages per topic.
    pub messages: BTreeMap<String, u64>,
    pub frames: u64,
    /// Radio frames missing from the sequence between the first and the last recorded.
    pub frames_lost: u64,
    pub bytes: u64,
    pub seconds: f64,
}

/// One subscribed service, its samples copied out as bytes.
trait NativeSource {
    fn kind(&self) -> NativeKind;
    /// Copies the next sample, if any, into `message` (header then payload); returns its
    /// CLOCK_REALTIME stamp when it has one.
    fn receive_into(&mut self, message: &mut Vec<u8>) -> Result<Option<u64>, RecordingError>;
}

struct Subscription<T: Pod + ZeroCopySend + Debug + 'static, H: Pod + ZeroCopySend + Debug + 'static> {
    kind: NativeKind,
    service: String,
    subscriber: Subscriber<ipc::Service, [T], H>,
    stamp: fn(&H) -> u64,
}

impl<T: Pod + ZeroCopySend + Debug, H: Pod + ZeroCopySend + Debug> NativeSource for Subscription<T, H> {
    fn kind(&self) -> NativeKind {
        self.kind
    }

    fn receive_into(&mut self, message: &mut Vec<u8>) -> Result<Option<u64>, RecordingError> {
        let sample = self.subscriber.receive().map_err(|e| iceoryx_error(&self.service, "cannot receive", &e))?;
        let Some(sample) = sample else { return Ok(None) };
        message.clear();
        message.extend_from_slice(bytemuck::bytes_of(sample.user_header()));
        message.extend_from_slice(bytemuck::cast_slice(sample.payload()));
        Ok(Some((self.stamp)(sample.user_header())))
    }
}

/// Opens `<prefix>/<suffix>` if it exists.
fn subscribe<T: Pod + ZeroCopySend + Debug, H: Pod + ZeroCopySend + Debug>(
    node: &Node<ipc::Service>,
    prefix: &str,
    kind: NativeKind,
    stamp: fn(&H) -> u64,
) -> Result<Option<Box<dyn NativeSource>>, RecordingError> {
    let service = service_name(prefix, kind.suffix());
    let name: ServiceName =
        service.as_str().try_into().map_err(|e| iceoryx_error(&service, "invalid service name", &e))?;
    let exists = ipc::Service::does_exist(&name, node.config(), MessagingPattern::PublishSubscribe)
        .map_err(|e| iceoryx_error(&service, "cannot look the service up", &e))?;
    if !exists {
        return Ok(None);
    }
    let opened = node
        .service_builder(&name)
        .publish_subscribe::<[T]>()
        .user_header::<H>()
        .open()
        .map_err(|e| iceoryx_error(&service, "cannot open the service", &e))?;
    let subscriber = opened
        .subscriber_builder()
        .buffer_size(kind.qos().subscriber_max_buffer_size)
        .create()
        .map_err(|e| iceoryx_error(&service, "cannot create a subscriber", &e))?;
    Ok(Some(Box::new(Subscription { kind, service, subscriber, stamp })))
}

fn open_source(
    node: &Node<ipc::Service>,
    prefix: &str,
    kind: NativeKind,
) -> Result<Option<Box<dyn NativeSource>>, RecordingError> {
    match kind {
        NativeKind::RadioFrame => subscribe::<f32, RadioFrameHeader>(node, prefix, kind, |h| h.sys_timestamp_ns),
        NativeKind::VoxelGrid => subscribe::<f32, VoxelGridHeader>(node, prefix, kind, |h| h.sys_timestamp_ns),
        NativeKind::Points => subscribe::<Point, PointsHeader>(node, prefix, kind, |h| h.sys_timestamp_ns),
        NativeKind::Cir => subscribe::<f32, CirHeader>(node, prefix, kind, |h| h.sys_timestamp_ns),
        NativeKind::Status => subscribe::<u8, DaemonStatus>(node, prefix, kind, |h| h.sys_timestamp_ns),
        NativeKind::Raw => subscribe::<u8, RawFrameHeader>(node, prefix, kind, |h| h.sys_timestamp_ns),
        NativeKind::Calibration => subscribe::<u8, CalibrationHeader>(node, prefix, kind, |h| h.sys_timestamp_ns),
        NativeKind::Config => subscribe::<u8, ConfigHeader>(node, prefix, kind, |h| h.sys_timestamp_ns),
    }
}

/// The MCAP file being written.
struct McapSink {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    /// Channel id and the next message's sequence, per topic.
    channels: HashMap<String, (u16, u32)>,
    summary: RecordSummary,
}

impl McapSink {
    fn create(path: &Path) -> Result<McapSink, RecordingError> {
        let file = File::create(path).map_err(|source| RecordingError::Io { path: path.to_path_buf(), source })?;
        let writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile(PROFILE)
            .library(concat!("rascene ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .map_err(|source| RecordingError::Mcap { path: path.to_path_buf(), source })?;
        Ok(McapSink { path: path.to_path_buf(), writer, channels: HashMap::new(), summary: RecordSummary::default() })
    }

    fn mcap_error(&self, source: mcap::McapError) -> RecordingError {
        RecordingError::Mcap { path: self.path.clone(), source }
    }

    fn add_channel(
        &mut self,
        topic: &str,
        schema: (&str, &str, &[u8]),
        message_encoding: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), RecordingError> {
        let (name, encoding, data) = schema;
        let schema_id = self.writer.add_schema(name, encoding, data).map_err(|e| self.mcap_error(e))?;
        let id =
            self.writer.add_channel(schema_id, topic, message_encoding, &metadata).map_err(|e| self.mcap_error(e))?;
        self.channels.insert(topic.to_string(), (id, 0));
        self.summary.messages.insert(topic.to_string(), 0);
        Ok(())
    }

    fn add_native(&mut self, prefix: &str, kind: NativeKind) -> Result<(), RecordingError> {
        let topic = service_name(prefix, kind.suffix());
        let schema = kind.schema();
        let metadata = BTreeMap::from([
            ("service".to_string(), topic.clone()),
            ("header_type".to_string(), kind.header_layout().type_name.to_string()),
        ]);
        self.add_channel(
            &topic,
            (kind.schema_name(), LAYOUT_SCHEMA_ENCODING, schema.as_bytes()),
            NATIVE_MESSAGE_ENCODING,
            metadata,
        )
    }

    fn add_foxglove<M: Encode>(&mut self, topic: &str) -> Result<(), RecordingError> {
        let schema = M::get_schema().expect("the Foxglove schemas are known");
        self.add_channel(
            topic,
            (&schema.name, &schema.encoding, &schema.data),
            &M::get_message_encoding(),
            BTreeMap::new(),
        )
    }

    fn write(&mut self, topic: &str, publish_time: u64, data: &[u8]) -> Result<(), RecordingError> {
        let (channel_id, sequence) = self.channels.get_mut(topic).expect("channels are added before their messages");
        let header = mcap::records::MessageHeader {
            channel_id: *channel_id,
            sequence: *sequence,
            log_time: crate::stats::unix_time_ns(),
            publish_time,
        };
        *sequence = sequence.wrapping_add(1);
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| RecordingError::Mcap { path: self.path.clone(), source: e })?;
        *self.summary.messages.get_mut(topic).expect("counted with its channel") += 1;
        Ok(())
    }

    fn write_foxglove<M: Encode>(&mut self, topic: &str, publish_time: u64, message: &M, buffer: &mut Vec<u8>) {
        buffer.clear();
        if message.encode(buffer).is_ok() {
            // A Foxglove view is a convenience; an error here must not stop the recording.
            if let Err(e) = self.write(topic, publish_time, buffer) {
                tracing::warn!("{e}");
            }
        }
    }

    fn finish(mut self) -> Result<RecordSummary, RecordingError> {
        self.writer.finish().map_err(|e| RecordingError::Mcap { path: self.path.clone(), source: e })?;
        let mut summary = self.summary;
        summary.bytes = std::fs::metadata(&self.path).map(|m| m.len()).unwrap_or(0);
        Ok(summary)
    }
}

/// A complex payload element: f32 real part, then imaginary part.
fn complex32_layout() -> StructLayout {
    use rascene_proto::layout::{Field, Scalar};
    let part = |name, offset| Field { name, offset, scalar: Scalar::F32, count: 1 };
    StructLayout { type_name: "rascene::Complex32", size: 8, align: 4, fields: vec![part("re", 0), part("im", 4)] }
}

/// The strongest cells of a radio frame, as a `foxglove.PointCloud` in the sensor frame: x, y,
/// z (m) and intensity (dB over the frame's noise floor), f32 each.
pub struct CellCloud {
    max_cells: usize,
    threshold_db: f32,
    /// Nearer cells are left out: the Tx->Rx leakage, far stronger than any target, would fill
    /// the cloud at the sensor's origin. The points output's default `min_range_m`.
    min_range_m: f32,
    candidates: Vec<(f32, u32)>,
}

impl CellCloud {
    pub fn new(max_cells: usize, threshold_db: f32) -> Self {
        let min_range_m = crate::outputs::points::PointsConfig::default().min_range_m as f32;
        CellCloud { max_cells, threshold_db, min_range_m, candidates: Vec::new() }
    }

    pub fn cloud(&mut self, header: &RadioFrameHeader, cells: &[f32]) -> PointCloud {
        let floor = header.noise_floor.max(f32::MIN_POSITIVE);
        let threshold = floor * 10f32.powf(self.threshold_db / 20.0);
        let cells_per_range = (header.dims[1] * header.dims[2]) as usize;
        let first_range = (0..header.dims[0] as usize)
            .find(|&r| header.range_m(r) >= self.min_range_m)
            .unwrap_or(header.dims[0] as usize);
        let start = (first_range * cells_per_range).min(cells.len());
        self.candidates.clear();
        self.candidates.extend(
            cells[start..].iter().enumerate().filter(|(_, &v)| v > threshold).map(|(i, &v)| (v, (start + i) as u32)),
        );
        if self.candidates.len() > self.max_cells {
            self.candidates.select_nth_unstable_by(self.max_cells, |a, b| b.0.total_cmp(&a.0));
            self.candidates.truncate(self.max_cells);
        }
        let mut data = Vec::with_capacity(self.candidates.len() * 16);
        for &(value, index) in &self.candidates {
            let (r, e, a) = header.cell(index as usize);
            let u =
                direction((header.azimuth_deg(a) as f64).to_radians(), (header.elevation_deg(e) as f64).to_radians());
            let range = header.range_m(r) as f64;
            let intensity_db = 20.0 * (value / floor).log10();
            for v in [u[0] * range, u[1] * range, u[2] * range] {
                data.extend_from_slice(&(v as f32).to_le_bytes());
            }
            data.extend_from_slice(&intensity_db.to_le_bytes());
        }
        let field = |name: &str, offset| PackedElementField {
            name: name.to_string(),
            offset,
            r#type: NumericType::Float32 as i32,
        };
        PointCloud {
            timestamp: Some(timestamp(header.sys_timestamp_ns)),
            frame_id: SENSOR_FRAME_ID.to_string(),
            pose: Some(Pose {
                position: Some(Vector3 { x: 0.0, y: 0.0, z: 0.0 }),
                orientation: Some(Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }),
            }),
            point_stride: 16,
            fields: vec![field("x", 0), field("y", 4), field("z", 8), field("intensity", 12)],
            data: data.into(),
        }
    }
}

fn timestamp(unix_ns: u64) -> Timestamp {
    Timestamp::new((unix_ns / 1_000_000_000) as u32, (unix_ns % 1_000_000_000) as u32)
}

/// The sensor's pose in the world of a frame whose pose is valid.
pub fn sensor_transform(header: &RadioFrameHeader) -> Option<FrameTransform> {
    if header.flags & FLAG_POSE_VALID == 0 {
        return None;
    }
    let [x, y, z] = header.position_m;
    let [qx, qy, qz, qw] = header.orientation_xyzw;
    Some(FrameTransform {
        timestamp: Some(timestamp(header.sys_timestamp_ns)),
        parent_frame_id: WORLD_FRAME_ID.to_string(),
        child_frame_id: SENSOR_FRAME_ID.to_string(),
        translation: Some(Vector3 { x, y, z }),
        rotation: Some(Quaternion { x: qx, y: qy, z: qz, w: qw }),
    })
}

/// Records the daemon's services on `options.prefix` into `options.output` until the frame
/// count or the duration is reached, or SIGINT or SIGTERM arrives.
pub fn record(options: &RecordOptions) -> Result<RecordSummary, RecordingError> {
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<ipc::Service>()
        .map_err(|e| iceoryx_error(&options.prefix, "cannot create the iceoryx2 node", &e))?;
    let waiting_since = Instant::now();
    let radio = loop {
        if let Some(source) = open_source(&node, &options.prefix, NativeKind::RadioFrame)? {
            break source;
        }
        if waiting_since.elapsed() >= options.wait || node.wait(Duration::from_millis(50)).is_err() {
            return Err(RecordingError::NoService {
                service: service_name(&options.prefix, RADIO_FRAME_SERVICE),
                hint: "is rascened running with this --prefix (its publish.service_prefix)?",
            });
        }
    };
    // The radio frame is drained last in each round: a frame's outputs, published just before
    // it, are then mostly written before it too.
    let mut sources = Vec::new();
    for kind in NativeKind::ALL.into_iter().skip(1) {
        if kind.is_raw() && !options.raw {
            continue;
        }
        match open_source(&node, &options.prefix, kind)? {
            Some(source) => sources.push(source),
            None if kind.is_raw() => {
                return Err(RecordingError::NoService {
                    service: service_name(&options.prefix, kind.suffix()),
                    hint: "--raw needs the daemon's [outputs.raw] enabled = true",
                })
            }
            None => {}
        }
    }

    sources.push(radio);
    let mut sink = McapSink::create(&options.output)?;
    for source in &sources {
        sink.add_native(&options.prefix, source.kind())?;
    }
    let cells_topic = service_name(&options.prefix, CELLS_TOPIC);
    let pose_topic = service_name(&options.prefix, POSE_TOPIC);
    sink.add_foxglove::<PointCloud>(&cells_topic)?;
    sink.add_foxglove::<FrameTransform>(&pose_topic)?;
    let started_unix_ns = crate::stats::unix_time_ns();

    let started = Instant::now();
    let topics: Vec<String> = sources.iter().map(|s| service_name(&options.prefix, s.kind().suffix())).collect();
    let mut message = Vec::new();
    let mut encoded = Vec::new();
    let mut cells = Vec::new();
    let mut cloud = CellCloud::new(options.cloud_cells, options.cloud_threshold_db);
    let mut first_and_last: Option<(u64, u64)> = None;
    let header_bytes = std::mem::size_of::<RadioFrameHeader>();
    'recording: loop {
        let mut received = false;
        for (source, topic) in sources.iter_mut().zip(&topics) {
            let kind = source.kind();
            while let Some(stamp) = source.receive_into(&mut message)? {
                received = true;
                sink.write(topic, stamp, &message)?;
                if kind != NativeKind::RadioFrame {
                    continue;
                }
                let header: RadioFrameHeader = bytemuck::pod_read_unaligned(&message[..header_bytes]);
                cells.clear();
                cells.extend(
                    message[header_bytes..].chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
                );
                sink.write_foxglove(&cells_topic, stamp, &cloud.cloud(&header, &cells), &mut encoded);
                if let Some(transform) = sensor_transform(&header) {
                    sink.write_foxglove(&pose_topic, stamp, &transform, &mut encoded);
                }
                sink.summary.frames += 1;
                first_and_last = Some(match first_and_last {
                    None => (header.sequence, header.sequence),
                    Some((first, _)) => (first, header.sequence),
                });
                if options.frames.is_some_and(|n| sink.summary.frames >= n) {
                    // The last frame's outputs were published before it: record those waiting.
                    for (other, topic) in sources.iter_mut().zip(&topics) {
                        if other.kind() == NativeKind::RadioFrame {
                            continue;
                        }
                        while let Some(stamp) = other.receive_into(&mut message)? {
                            sink.write(topic, stamp, &message)?;
                        }
                    }
                    break 'recording;
                }
            }
        }
        if options.duration.is_some_and(|d| started.elapsed() >= d) {
            break;
        }
        if !received && node.wait(Duration::from_millis(1)).is_err() {
            break;
        }
    }
    sink.summary.seconds = started.elapsed().as_secs_f64();
    if let Some((first, last)) = first_and_last {
        sink.summary.frames_lost = (last - first + 1).saturating_sub(sink.summary.frames);
    }
    let metadata = BTreeMap::from([
        ("prefix".to_string(), options.prefix.clone()),
        ("started_unix_ns".to_string(), started_unix_ns.to_string()),
        ("frames".to_string(), sink.summary.frames.to_string()),
        ("frames_lost".to_string(), sink.summary.frames_lost.to_string()),
        ("raw".to_string(), options.raw.to_string()),
        ("recorder".to_string(), concat!("rascene ", env!("CARGO_PKG_VERSION")).to_string()),
    ]);
    sink.writer
        .write_metadata(&mcap::records::Metadata { name: "rascene.recording".to_string(), metadata })
        .map_err(|e| sink.mcap_error(e))?;
    sink.finish()
}

/// How fast `rascene replay` publishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReplayRate {
    /// At the pace the messages were recorded (their log times).
    Recorded,
    /// As fast as possible. Subscribers that do not keep up lose samples, as with the daemon.
    Max,
}

/// Which calibration reprocessed frames get.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CalibrationChoice {
    /// The one each frame was processed with, from the recorded `<prefix>/calibration`.
    Recorded,
    /// The configuration's `[sensing] calibration_file`.
    Configured,
    /// None.
    Uncalibrated,
}

/// `rascene replay --reprocess`: the raw frames through the pipeline `config` describes, or
/// with `None` the recorded one (`<prefix>/config`).
#[derive(Debug, Clone)]
pub struct Reprocess {
    pub config: Option<crate::config::DaemonConfig>,
    pub calibration: CalibrationChoice,
}

#[derive(Debug, Clone)]
pub struct ReplayOptions {
    pub input: PathBuf,
    pub prefix: String,
    pub rate: ReplayRate,
    pub reprocess: Option<Reprocess>,
}

#[derive(Debug, Clone, Default)]
pub struct ReplaySummary {
    /// Recorded messages published again, per service.
    pub published: BTreeMap<String, u64>,
    /// Raw frames reprocessed into radio frames and outputs...
    pub reprocessed: u64,
    /// ...on these services.
    pub reprocessed_into: Vec<String>,
    pub seconds: f64,
}

/// Publishes recorded messages (header then payload bytes) as samples of one service.
trait NativeSink {
    fn publish_bytes(&self, message: &[u8]) -> Result<(), RecordingError>;
}

impl<T, H> NativeSink for crate::publisher::SamplePublisher<T, H>
where
    T: Pod + ZeroCopySend + Debug + 'static,
    H: Pod + Default + ZeroCopySend + Debug + 'static,
{
    fn publish_bytes(&self, message: &[u8]) -> Result<(), RecordingError> {
        let (header_size, element_size) = (std::mem::size_of::<H>(), std::mem::size_of::<T>());
        if message.len() < header_size || !(message.len() - header_size).is_multiple_of(element_size) {
            return Err(RecordingError::Setup(format!(
                "{}: a recorded message of {} bytes is not a {header_size}-byte header and {element_size}-byte elements",
                self.service(),
                message.len()
            )));
        }
        let header: H = bytemuck::pod_read_unaligned(&message[..header_size]);
        let payload = &message[header_size..];
        self.publish_len(payload.len() / element_size, header, |out, _| {
            for (slot, element) in out.iter_mut().zip(payload.chunks_exact(element_size)) {
                slot.write(bytemuck::pod_read_unaligned(element));
            }
        })?;
        Ok(())
    }
}

fn create_sink(prefix: &str, kind: NativeKind, max_message: usize) -> Result<Box<dyn NativeSink>, RecordingError> {
    use crate::publisher::SamplePublisher;
    fn sink<T, H>(prefix: &str, kind: NativeKind, max_message: usize) -> Result<Box<dyn NativeSink>, RecordingError>
    where
        T: Pod + ZeroCopySend + Debug + 'static,
        H: Pod + Default + ZeroCopySend + Debug + 'static,
    {
        let max_len = (max_message.saturating_sub(std::mem::size_of::<H>()) / std::mem::size_of::<T>()).max(1);
        Ok(Box::new(SamplePublisher::<T, H>::create_with_qos(prefix, kind.suffix(), max_len, &kind.qos())?))
    }
    match kind {
        NativeKind::RadioFrame => sink::<f32, RadioFrameHeader>(prefix, kind, max_message),
        NativeKind::VoxelGrid => sink::<f32, VoxelGridHeader>(prefix, kind, max_message),
        NativeKind::Points => sink::<Point, PointsHeader>(prefix, kind, max_message),
        NativeKind::Cir => sink::<f32, CirHeader>(prefix, kind, max_message),
        NativeKind::Status => sink::<u8, DaemonStatus>(prefix, kind, max_message),
        NativeKind::Raw => sink::<u8, RawFrameHeader>(prefix, kind, max_message),
        NativeKind::Calibration => sink::<u8, CalibrationHeader>(prefix, kind, max_message),
        NativeKind::Config => sink::<u8, ConfigHeader>(prefix, kind, max_message),
    }
}

/// A recording, mapped.
pub struct Recording {
    path: PathBuf,
    map: memmap2::Mmap,
    /// [`Recording::native_kind`] per channel id, checked once.
    kinds: std::cell::RefCell<HashMap<u16, Option<NativeKind>>>,
}

/// A native channel of a recording.
#[derive(Debug, Clone)]
pub struct NativeChannel {
    pub topic: String,
    pub kind: NativeKind,
    pub messages: u64,
    pub max_message_bytes: usize,
}

impl Recording {
    pub fn open(path: &Path) -> Result<Recording, RecordingError> {
        let file = File::open(path).map_err(|source| RecordingError::Io { path: path.to_path_buf(), source })?;
        // SAFETY: the file is only read; a recording truncated by another process while it is
        // mapped would fault the reader, which is the documented behaviour of replaying a
        // file that is still being written (record finishes the file before it exits).
        let map = unsafe { memmap2::Mmap::map(&file) }
            .map_err(|source| RecordingError::Io { path: path.to_path_buf(), source })?;
        Ok(Recording { path: path.to_path_buf(), map, kinds: Default::default() })
    }

    fn format_error(&self, detail: String) -> RecordingError {
        RecordingError::Format { path: self.path.clone(), detail }
    }

    /// Every message in file order (the order they were recorded in).
    pub fn messages(&self) -> Result<mcap::MessageStream<'_>, RecordingError> {
        mcap::MessageStream::new(&self.map).map_err(|source| RecordingError::Mcap { path: self.path.clone(), source })
    }

    /// The kind of a native channel, checking (once per channel) that its schema is this
    /// build's layout; `None` for the Foxglove channels.
    pub fn native_kind(&self, channel: &mcap::Channel) -> Result<Option<NativeKind>, RecordingError> {
        if let Some(kind) = self.kinds.borrow().get(&channel.id) {
            return Ok(*kind);
        }
        let kind = self.check_native_kind(channel)?;
        self.kinds.borrow_mut().insert(channel.id, kind);
        Ok(kind)
    }

    fn check_native_kind(&self, channel: &mcap::Channel) -> Result<Option<NativeKind>, RecordingError> {
        if channel.message_encoding != NATIVE_MESSAGE_ENCODING {
            return Ok(None);
        }
        let schema =
            channel.schema.as_ref().ok_or_else(|| self.format_error(format!("{} has no schema", channel.topic)))?;
        let kind = NativeKind::from_schema_name(&schema.name)
            .ok_or_else(|| self.format_error(format!("{}: unknown schema {}", channel.topic, schema.name)))?;
        if !kind.has_schema(&schema.data) {
            return Err(self.format_error(format!(
                "{} was recorded with another layout of {} than this build's: replay it with the rascene that recorded it",
                channel.topic, schema.name
            )));
        }
        Ok(Some(kind))
    }

    /// The daemon configuration the recording's raw frames were processed with: its first
    /// `<prefix>/config` message (the processing sections; the rest takes its defaults).
    pub fn processing_config(&self) -> Result<crate::config::DaemonConfig, RecordingError> {
        for message in self.messages()? {
            let message = message.map_err(|source| RecordingError::Mcap { path: self.path.clone(), source })?;
            if self.native_kind(&message.channel)? != Some(NativeKind::Config) {
                continue;
            }
            let header_size = std::mem::size_of::<ConfigHeader>();
            let text =
                message.data.get(header_size..).and_then(|bytes| std::str::from_utf8(bytes).ok()).ok_or_else(|| {
                    self.format_error(format!("{}: not a configuration message", message.channel.topic))
                })?;
            return crate::config::DaemonConfig::from_toml_str(text)
                .map_err(|e| self.format_error(format!("{}: the recorded configuration: {e}", message.channel.topic)));
        }
        Err(self.format_error(
            "holds no configuration (<prefix>/config; recorded by an older rascene?): pass --config".into(),
        ))
    }

    /// The native channels, with their message counts and largest message (one pass).
    pub fn native_channels(&self) -> Result<Vec<NativeChannel>, RecordingError> {
        let mut channels: BTreeMap<u16, NativeChannel> = BTreeMap::new();
        for message in self.messages()? {
            let message = message.map_err(|source| RecordingError::Mcap { path: self.path.clone(), source })?;
            let channel = match channels.get_mut(&message.channel.id) {
                Some(channel) => channel,
                None => match self.native_kind(&message.channel)? {
                    Some(kind) => channels.entry(message.channel.id).or_insert(NativeChannel {
                        topic: message.channel.topic.clone(),
                        kind,
                        messages: 0,
                        max_message_bytes: 0,
                    }),
                    None => continue,
                },
            };
            channel.messages += 1;
            channel.max_message_bytes = channel.max_message_bytes.max(message.data.len());
        }
        Ok(channels.into_values().collect())
    }
}

/// The pipeline and outputs of `rascene replay --reprocess`.
struct Reprocessor {
    pipeline: crate::pipeline::Pipeline,
    publisher: crate::publisher::RadioFramePublisher,
    outputs: crate::outputs::Outputs,
    template: RadioFrameHeader,
    numerology: rascene_proto::numerology::OfdmNumerology,
    choice: CalibrationChoice,
    /// The recorded calibrations by CRC, and the CRC the pipeline holds (`None`: not yet set).
    recorded: HashMap<u32, rascene_proto::calibration::CalibrationTable>,
    in_effect: Option<u32>,
    sent: Vec<rascene_proto::Complex32>,
}

impl Reprocessor {
    fn new(prefix: &str, reprocess: &Reprocess, recording: &Recording) -> Result<Reprocessor, RecordingError> {
        let mut config = match &reprocess.config {
            Some(config) => config.clone(),
            None => recording.processing_config()?,
        };
        // The raw frames are the input here, not an output.
        config.outputs.raw.enabled = false;
        config.validate().map_err(|e| RecordingError::Setup(e.to_string()))?;
        let numerology = config.numerology.clone();
        let calibration = match (reprocess.calibration, &config.sensing.calibration_file) {
            (CalibrationChoice::Configured, Some(path)) => {
                Some(crate::calibration::load(path, &numerology).map_err(RecordingError::Setup)?)
            }
            (CalibrationChoice::Configured, None) => {
                return Err(RecordingError::Setup(
                    "--calibration configured: the configuration has no [sensing] calibration_file".into(),
                ))
            }
            _ => None,
        };
        let grid = config.grid.resolve(&numerology).map_err(|e| RecordingError::Setup(e.to_string()))?;
        let frame_period_ns = (1e9 / numerology.frame_rate_hz).round() as u64;
        let point_spread = crate::dsp::point_spread::PointSpread::of_config(&config, &grid);
        let mut tables = crate::outputs::OutputTables::new(&config.outputs, &grid, frame_period_ns, point_spread);
        let pipeline = crate::pipeline::Pipeline::from_config(&config, grid, calibration.as_ref());
        tables.describe_measurement(
            &numerology,
            config.sensing.schedule,
            pipeline.fill_pattern_x(),
            calibration.as_ref(),
            String::new(),
        );
        let template = crate::daemon::header_template(&pipeline, false, calibration.is_some());
        let publisher = crate::publisher::RadioFramePublisher::new(prefix, pipeline.cells())?;
        let outputs = tables.into_outputs(prefix)?;
        let in_effect = (reprocess.calibration != CalibrationChoice::Recorded).then_some(0);
        Ok(Reprocessor {
            pipeline,
            publisher,
            outputs,
            template,
            numerology,
            choice: reprocess.calibration,
            recorded: HashMap::new(),
            in_effect,
            sent: Vec::new(),
        })
    }

    fn services(&self) -> Vec<String> {
        let mut services = vec![self.publisher.service().to_string()];
        services.extend(self.outputs.services());
        services
    }

    fn remember_calibration(&mut self, message: &[u8]) -> Result<(), RecordingError> {
        let header_size = std::mem::size_of::<CalibrationHeader>();
        let header: CalibrationHeader = bytemuck::pod_read_unaligned(&message[..header_size]);
        if header.number_of_elements == 0 {
            return Ok(());
        }
        let table = rascene_proto::calibration::CalibrationTable::from_bytes(&message[header_size..])
            .map_err(|e| RecordingError::Setup(format!("recorded calibration {:#010x}: {e}", header.crc32)))?;
        self.recorded.insert(header.crc32, table);
        Ok(())
    }

    fn reprocess(&mut self, message: &[u8]) -> Result<(), RecordingError> {
        let header_size = std::mem::size_of::<RawFrameHeader>();
        let raw: RawFrameHeader = bytemuck::pod_read_unaligned(&message[..header_size]);
        let n = &self.numerology;
        let expected = (n.frame_samples() * 4, n.symbols_per_frame, n.valid_subcarriers);
        let found = (raw.rx_bytes as usize, raw.symbols as usize, raw.valid_subcarriers as usize);
        if found != expected {
            return Err(RecordingError::Setup(format!(
                "raw frame {}: {} Rx bytes, {} symbols, {} valid subcarriers; the configuration's numerology has {}, {}, {}: pass the recording daemon's --config",
                raw.sequence, found.0, found.1, found.2, expected.0, expected.1, expected.2
            )));
        }
        if self.choice == CalibrationChoice::Recorded && self.in_effect != Some(raw.calibration_crc32) {
            let table = match raw.calibration_crc32 {
                0 => None,
                crc => Some(self.recorded.get(&crc).ok_or_else(|| {
                    RecordingError::Setup(format!(
                        "raw frame {} was processed with calibration {crc:#010x}, which the recording does not hold: use --calibration configured or none",
                        raw.sequence
                    ))
                })?),
            };
            self.pipeline.recalibrate(table);
            self.in_effect = Some(raw.calibration_crc32);
        }
        let rx_end = header_size + raw.rx_bytes as usize;
        let sent_bytes = 8 * raw.sent_symbols as usize * raw.valid_subcarriers as usize;
        if message.len() != rx_end + sent_bytes {
            return Err(RecordingError::Setup(format!(
                "raw frame {}: {} bytes, its header says {}",
                raw.sequence,
                message.len(),
                rx_end + sent_bytes
            )));
        }
        self.sent.clear();
        self.sent.extend(message[rx_end..].chunks_exact(8).map(|b| {
            rascene_proto::Complex32::new(
                f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
                f32::from_le_bytes([b[4], b[5], b[6], b[7]]),
            )
        }));
        let mut header = self.template;
        header.sequence = raw.sequence;
        header.hw_timestamp_ns = raw.hw_timestamp_ns;
        header.sys_timestamp_ns = raw.sys_timestamp_ns;
        header.position_m = raw.position_m;
        header.orientation_xyzw = raw.orientation_xyzw;
        let calibrated = match self.choice {
            CalibrationChoice::Recorded => raw.calibration_crc32 != 0,
            _ => self.template.flags & rascene_proto::radio_frame::FLAG_CALIBRATED != 0,
        };
        header.flags = (raw.flags & !rascene_proto::radio_frame::FLAG_CALIBRATED)
            | if calibrated { rascene_proto::radio_frame::FLAG_CALIBRATED } else { 0 };
        let measured = crate::daemon::Measured {
            rx: &message[header_size..rx_end],
            sent: (raw.sent_symbols > 0).then_some(self.sent.as_slice()),
            clipped_samples: raw.clipped_samples,
        };
        crate::daemon::process_and_publish(
            &mut self.pipeline,
            &self.publisher,
            &mut self.outputs,
            header,
            measured,
            |_| {},
        )??;
        Ok(())
    }
}

/// Replays `options.input` on `options.prefix`'s services until its end, or SIGINT or SIGTERM.
pub fn replay(options: &ReplayOptions) -> Result<ReplaySummary, RecordingError> {
    let recording = Recording::open(&options.input)?;
    let channels = recording.native_channels()?;
    let has = |kind| channels.iter().any(|c| c.kind == kind);
    let mut reprocessor = match &options.reprocess {
        Some(_) if !has(NativeKind::Raw) => {
            return Err(RecordingError::Format {
                path: options.input.clone(),
                detail: "holds no raw frames to reprocess: record with rascene record --raw".into(),
            });
        }
        Some(reprocess) => Some(Reprocessor::new(&options.prefix, reprocess, &recording)?),
        None => None,
    };
    // Reprocessing makes the radio frames and their outputs anew, from the raw frames.
    let replaced = |kind: NativeKind| {
        reprocessor.is_some()
            && matches!(
                kind,
                NativeKind::RadioFrame
                    | NativeKind::VoxelGrid
                    | NativeKind::Points
                    | NativeKind::Cir
                    | NativeKind::Raw
                    | NativeKind::Calibration
                    | NativeKind::Config
            )
    };
    // Per recorded topic: the publisher, and the service it publishes on.
    let mut sinks: HashMap<String, (Box<dyn NativeSink>, String)> = HashMap::new();
    let mut summary = ReplaySummary::default();
    for channel in &channels {
        if replaced(channel.kind) {
            continue;
        }
        let service = service_name(&options.prefix, channel.kind.suffix());
        let sink = create_sink(&options.prefix, channel.kind, channel.max_message_bytes)?;
        summary.published.insert(service.clone(), 0);
        sinks.insert(channel.topic.clone(), (sink, service));
    }
    if let Some(r) = &reprocessor {
        summary.reprocessed_into = r.services();
    }
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<ipc::Service>()
        .map_err(|e| iceoryx_error(&options.prefix, "cannot create the iceoryx2 node", &e))?;

    let started = Instant::now();
    let mut first_log_time = None;
    for message in recording.messages()? {
        let message = message.map_err(|source| RecordingError::Mcap { path: options.input.clone(), source })?;
        let Some(kind) = recording.native_kind(&message.channel)? else { continue };
        if options.rate == ReplayRate::Recorded {
            let first = *first_log_time.get_or_insert(message.log_time);
            let due = started + Duration::from_nanos(message.log_time.saturating_sub(first));
            while let Some(left) = due.checked_duration_since(Instant::now()) {
                if node.wait(left.min(Duration::from_millis(100))).is_err() {
                    summary.seconds = started.elapsed().as_secs_f64();
                    return Ok(summary);
                }
            }
        } else if node.wait(Duration::ZERO).is_err() {
            break;
        }
        if let Some(r) = reprocessor.as_mut() {
            match kind {
                NativeKind::Calibration => r.remember_calibration(&message.data)?,
                NativeKind::Raw => {
                    r.reprocess(&message.data)?;
                    summary.reprocessed += 1;
                }
                _ => {}
            }
        }
        if let Some((sink, service)) = sinks.get(&message.channel.topic) {
            sink.publish_bytes(&message.data)?;
            *summary.published.get_mut(service).expect("counted with its sink") += 1;
        }
    }
    summary.seconds = started.elapsed().as_secs_f64();
    Ok(summary)
}

/// One radio frame with the detections published for it, for `rascene quicklook`.
pub struct FrameWithPoints {
    pub header: RadioFrameHeader,
    pub cells: Vec<f32>,
    /// `None` when `<prefix>/points` was not published (or recorded) for this frame.
    pub points: Option<Vec<Point>>,
}

/// A header and its payload elements out of a native message.
fn split_message<H: Pod, T: Pod>(message: &[u8]) -> Option<(H, Vec<T>)> {
    let (header_size, element_size) = (std::mem::size_of::<H>(), std::mem::size_of::<T>());
    if message.len() < header_size || !(message.len() - header_size).is_multiple_of(element_size) {
        return None;
    }
    let elements = message[header_size..].chunks_exact(element_size).map(bytemuck::pod_read_unaligned).collect();
    Some((bytemuck::pod_read_unaligned(&message[..header_size]), elements))
}

/// Which radio frame of a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FramePick {
    /// The k-th radio frame (0 the first).
    Index(u64),
    /// The one with this `sequence`.
    Sequence(u64),
}

/// The picked radio frame of a recording, with its recorded points.
pub fn frame_from_recording(path: &Path, pick: FramePick) -> Result<FrameWithPoints, RecordingError> {
    let recording = Recording::open(path)?;
    let mut points: HashMap<u64, Vec<Point>> = HashMap::new();
    let mut radio_frames = 0u64;
    let mut picked: Option<FrameWithPoints> = None;
    for message in recording.messages()? {
        let message = message.map_err(|source| RecordingError::Mcap { path: path.to_path_buf(), source })?;
        let bad =
            || recording.format_error(format!("{}: a message of {} bytes", message.channel.topic, message.data.len()));
        match recording.native_kind(&message.channel)? {
            Some(NativeKind::Points) => {
                let (header, p) = split_message::<PointsHeader, Point>(&message.data).ok_or_else(bad)?;
                match &mut picked {
                    Some(frame) if frame.header.sequence == header.sequence => {
                        frame.points = Some(p);
                        break;
                    }
                    _ => {
                        points.insert(header.sequence, p);
                    }
                }
            }
            // A frame's points are recorded near it, before or after: after the picked frame,
            // up to the next radio frame.
            Some(NativeKind::RadioFrame) if picked.is_some() => break,
            Some(NativeKind::RadioFrame) => {
                let (header, cells) = split_message::<RadioFrameHeader, f32>(&message.data).ok_or_else(bad)?;
                let chosen = match pick {
                    FramePick::Index(k) => radio_frames == k,
                    FramePick::Sequence(s) => header.sequence == s,
                };
                radio_frames += 1;
                if chosen {
                    picked = Some(FrameWithPoints { points: points.remove(&header.sequence), header, cells });
                }
            }
            _ => {}
        }
    }
    if let Some(frame) = picked {
        return Ok(frame);
    }
    Err(recording.format_error(match pick {
        FramePick::Index(k) => format!(
            "--frame {k}: the recording holds {radio_frames} radio frames (0 to {})",
            radio_frames.saturating_sub(1)
        ),
        FramePick::Sequence(s) => format!("--sequence {s}: no radio frame of that sequence among its {radio_frames}"),
    }))
}

/// The next radio frame the daemon publishes on `prefix` (or its latest, history 1), with its
/// points when `<prefix>/points` exists.
pub fn frame_from_service(prefix: &str, timeout: Duration) -> Result<FrameWithPoints, RecordingError> {
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<ipc::Service>()
        .map_err(|e| iceoryx_error(prefix, "cannot create the iceoryx2 node", &e))?;
    let no_daemon = || RecordingError::NoService {
        service: service_name(prefix, RADIO_FRAME_SERVICE),
        hint: "is rascened running with this --prefix (its publish.service_prefix)?",
    };
    let deadline = Instant::now() + timeout;
    // A daemon just started creates its services within a second or two.
    let mut radio = loop {
        if let Some(source) = open_source(&node, prefix, NativeKind::RadioFrame)? {
            break source;
        }
        if Instant::now() >= deadline || node.wait(Duration::from_millis(50)).is_err() {
            return Err(no_daemon());
        }
    };
    // Created before the radio frame's (when enabled), so it exists by now.
    let mut points_source = open_source(&node, prefix, NativeKind::Points)?;
    let mut message = Vec::new();
    let bad = |what: &str, len: usize| RecordingError::Setup(format!("{prefix}/{what}: a sample of {len} bytes"));
    while radio.receive_into(&mut message)?.is_none() {
        if Instant::now() >= deadline || node.wait(Duration::from_millis(5)).is_err() {
            return Err(RecordingError::Setup(format!(
                "no radio frame on {} within {timeout:?}",
                service_name(prefix, RADIO_FRAME_SERVICE)
            )));
        }
    }
    let (header, cells) =
        split_message::<RadioFrameHeader, f32>(&message).ok_or_else(|| bad(RADIO_FRAME_SERVICE, message.len()))?;
    let mut points = None;
    if let Some(source) = points_source.as_mut() {
        while source.receive_into(&mut message)?.is_some() {
            let (h, p) =
                split_message::<PointsHeader, Point>(&message).ok_or_else(|| bad(POINTS_SERVICE, message.len()))?;
            if h.sequence == header.sequence {
                points = Some(p);
            }
        }
    }
    Ok(FrameWithPoints { header, cells, points })
}
