//! MCAP recordings of a running daemon's services (`rascene record`), and their replay on the
//! same services (`rascene replay`), optionally reprocessing the raw frames through the current
//! pipeline. The format is documented in `proto/RECORDING.md`.
//!
//! Every service is recorded natively: a message is the iceoryx2 sample's user header followed
//! by its payload, byte for byte, and the channel's schema is the JSON layout of both
//! ([`rascene_proto::layout`]), so a reader needs no Rascene code. Two more channels are for
//! Foxglove as it is: the strongest cells of each radio frame as `foxglove.PointCloud` in the
//! sensor frame, and the sensor pose as `foxglove.FrameTransform`.

use rascened::publisher::Publishing;
use std::collections::{BTreeMap, HashMap};
use std::fmt::Debug;
use std::fs::File;
use std::io::BufWriter;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use bytemuck::Pod;
use foxglove::messages::{
    packed_element_field::NumericType, FrameTransform, PackedElementField, PointCloud, Pose, Quaternion, Timestamp,
    Vector3,
};
use foxglove::Encode;
use iceoryx2::prelude::*;
use rascene_proto::cir::{CirHeader, CIR_SERVICE};
use rascene_proto::geometry::direction;
use rascene_proto::ipc::SampleSubscriber;
use rascene_proto::layout::{Described, StructLayout};
use rascene_proto::points::{Point, PointsHeader, POINTS_SERVICE};
use rascene_proto::radio_frame::{
    service_name, OutputQos, RadioFrameHeader, FLAG_NAMES, FLAG_POSE_VALID, RADIO_FRAME_SERVICE,
};
use rascene_proto::raw::{
    CalibrationHeader, ConfigHeader, RawFrameHeader, CALIBRATION_QOS, CALIBRATION_SERVICE, CONFIG_SERVICE, RAW_QOS,
    RAW_SERVICE,
};
use rascene_proto::scene::{SceneHeader, SCENE_SERVICE};
use rascene_proto::status::{DaemonStatus, STATUS_SERVICE};
use rascene_proto::voxel_grid::{VoxelGridHeader, VOXEL_GRID_SERVICE};
use rascene_proto::window::{WindowHeader, WINDOW_SERVICE};

pub mod inspect;
pub mod read;
pub use inspect::{info, recover, RecordingInfo, RecoverSummary};
pub use read::{Damage, ReadMode, ReadReport, RecordingReader};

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
    Window,
    Scene,
    Status,
    Raw,
    Calibration,
    Config,
}

impl NativeKind {
    pub const ALL: [NativeKind; 10] = [
        NativeKind::RadioFrame,
        NativeKind::VoxelGrid,
        NativeKind::Points,
        NativeKind::Cir,
        NativeKind::Window,
        NativeKind::Scene,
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
            NativeKind::Window => WINDOW_SERVICE,
            NativeKind::Scene => SCENE_SERVICE,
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
            NativeKind::Window => "rascene.Window",
            NativeKind::Scene => "rascene.Scene",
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
            NativeKind::Window => WindowHeader::layout(),
            NativeKind::Scene => SceneHeader::layout(),
            NativeKind::Status => DaemonStatus::layout(),
            NativeKind::Raw => RawFrameHeader::layout(),
            NativeKind::Calibration => CalibrationHeader::layout(),
            NativeKind::Config => ConfigHeader::layout(),
        }
    }

    /// The schema: the header's layout and the payload's element (a scalar name or a layout).
    pub fn schema(self) -> String {
        let element = match self {
            NativeKind::RadioFrame | NativeKind::VoxelGrid | NativeKind::Window | NativeKind::Scene => {
                serde_json::json!("f32")
            }
            // Published as interleaved f32; described as what they are, so that the header's
            // `number_of_elements` counts the payload's elements, as for every other kind.
            NativeKind::Cir => serde_json::to_value(complex32_layout()).expect("a layout serialises"),
            NativeKind::Points => serde_json::to_value(Point::layout()).expect("a layout serialises"),
            NativeKind::Status | NativeKind::Raw | NativeKind::Calibration | NativeKind::Config => {
                serde_json::json!("u8")
            }
        };
        native_schema(self.header_layout(), element, self.has_radio_frame_flags())
    }

    /// The header's `flags` field holds the radio frame's `FLAG_*` bits.
    fn has_radio_frame_flags(self) -> bool {
        matches!(
            self,
            NativeKind::RadioFrame
                | NativeKind::VoxelGrid
                | NativeKind::Points
                | NativeKind::Cir
                | NativeKind::Window
                | NativeKind::Scene
                | NativeKind::Raw
        )
    }

    /// Whether `schema` (a recording's) reads as this build's schema of the kind: the same header
    /// and payload layouts (as JSON values, whatever their formatting or key order), and flags
    /// that this build names alike. A recording made before a flag bit was added names fewer
    /// (the bit is clear in all its messages): it reads as it is.
    fn has_schema(self, schema: &[u8]) -> bool {
        let ours: serde_json::Value = serde_json::from_str(&self.schema()).expect("our schema is JSON");
        let Ok(theirs) = serde_json::from_slice::<serde_json::Value>(schema) else { return false };
        let flags_known = match (theirs.get("flags"), ours.get("flags")) {
            (None, None) => true,
            (Some(serde_json::Value::Object(theirs)), Some(serde_json::Value::Object(ours))) => {
                theirs.iter().all(|(name, bit)| ours.get(name) == Some(bit))
            }
            _ => false,
        };
        flags_known && theirs.get("header") == ours.get("header") && theirs.get("payload") == ours.get("payload")
    }

    fn qos(self) -> OutputQos {
        match self {
            NativeKind::Status => rascene_proto::status::QOS,
            NativeKind::Window => rascene_proto::window::QOS,
            NativeKind::Scene => rascene_proto::scene::QOS,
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

/// The schema of a native channel (`RECORDING.md`): the header's layout, the payload's element
/// (a scalar name or a layout) and, where the header's `flags` hold the radio frame's bits, their
/// names.
pub fn native_schema(header: StructLayout, element: serde_json::Value, radio_frame_flags: bool) -> String {
    let mut schema = serde_json::json!({ "header": header, "payload": { "element": element } });
    if radio_frame_flags {
        let bits: serde_json::Map<String, serde_json::Value> =
            FLAG_NAMES.iter().map(|&(bit, name)| (name.to_string(), bit.into())).collect();
        schema["flags"] = bits.into();
    }
    schema.to_string()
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
    #[error(
        "{}: {}at byte {offset} is damaged ({detail}); --salvage skips damaged chunks, \
         `rascene recover` writes a copy without them",
        path.display(),
        chunk.map_or(String::new(), |c| format!("chunk {c} "))
    )]
    Damaged { path: PathBuf, offset: u64, chunk: Option<u64>, detail: String },
    #[error(transparent)]
    Subscribe(#[from] rascene_proto::ipc::SubscribeError),
    #[error(transparent)]
    Publish(#[from] rascene_proto::ipc::PublishError),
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
    /// Only these services (`None`: every one, the raw ones with `raw`).
    pub topics: Option<Vec<NativeKind>>,
    /// Overwrite an existing output file.
    pub force: bool,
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
            topics: None,
            force: false,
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
    /// The file's size.
    pub bytes: u64,
    /// The messages' bytes (before compression).
    pub bytes_in: u64,
    pub seconds: f64,
    /// SIGINT or SIGTERM ended it before `frames` or `duration`.
    pub interrupted: bool,
    /// Services that appeared after the recording started, attached then.
    pub attached_late: Vec<String>,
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
    subscriber: SampleSubscriber<T, H>,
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

/// Subscribes `<prefix>/<suffix>` if it exists.
fn subscribe<T: Pod + ZeroCopySend + Debug, H: Pod + ZeroCopySend + Debug>(
    node: &Node<ipc::Service>,
    prefix: &str,
    kind: NativeKind,
    stamp: fn(&H) -> u64,
) -> Result<Option<Box<dyn NativeSource>>, RecordingError> {
    let subscriber = rascene_proto::ipc::subscribe::<T, H>(node, prefix, kind.suffix())?;
    let service = service_name(prefix, kind.suffix());
    Ok(subscriber
        .map(|subscriber| Box::new(Subscription { kind, service, subscriber, stamp }) as Box<dyn NativeSource>))
}

/// [`open_source`] of a service that must exist, waiting up to `wait` for the daemon (or a
/// replay) to create it: `NoService` with `hint` if it does not, or if SIGINT or SIGTERM come.
fn open_source_when_created(
    node: &Node<ipc::Service>,
    prefix: &str,
    kind: NativeKind,
    wait: Duration,
    hint: &'static str,
) -> Result<Box<dyn NativeSource>, RecordingError> {
    rascene_proto::ipc::when_created(node, wait, || open_source(node, prefix, kind))?
        .ok_or_else(|| RecordingError::NoService { service: service_name(prefix, kind.suffix()), hint })
}

/// The hint when `<prefix>/radio_frame` does not exist.
const NO_DAEMON: &str = "is rascened running with this --prefix (its publish.service_prefix)?";

/// The node of a recording or replay: SIGINT and SIGTERM end its waits.
fn node() -> Result<Node<ipc::Service>, RecordingError> {
    Ok(rascene_proto::ipc::consumer_node(SignalHandlingMode::HandleTerminationRequests)?)
}

fn open_source(
    node: &Node<ipc::Service>,
    prefix: &str,
    kind: NativeKind,
) -> Result<Option<Box<dyn NativeSource>>, RecordingError> {
    match kind {
        NativeKind::RadioFrame => subscribe::<f32, RadioFrameHeader>(node, prefix, kind, |h| h.stamp.sys_timestamp_ns),
        NativeKind::VoxelGrid => subscribe::<f32, VoxelGridHeader>(node, prefix, kind, |h| h.stamp.sys_timestamp_ns),
        NativeKind::Points => subscribe::<Point, PointsHeader>(node, prefix, kind, |h| h.stamp.sys_timestamp_ns),
        NativeKind::Cir => subscribe::<f32, CirHeader>(node, prefix, kind, |h| h.stamp.sys_timestamp_ns),
        NativeKind::Window => subscribe::<f32, WindowHeader>(node, prefix, kind, |h| h.stamp.sys_timestamp_ns),
        NativeKind::Scene => subscribe::<f32, SceneHeader>(node, prefix, kind, |h| h.stamp.sys_timestamp_ns),
        NativeKind::Status => subscribe::<u8, DaemonStatus>(node, prefix, kind, |h| h.sys_timestamp_ns),
        NativeKind::Raw => subscribe::<u8, RawFrameHeader>(node, prefix, kind, |h| h.stamp.sys_timestamp_ns),
        NativeKind::Calibration => subscribe::<u8, CalibrationHeader>(node, prefix, kind, |h| h.sys_timestamp_ns),
        NativeKind::Config => subscribe::<u8, ConfigHeader>(node, prefix, kind, |h| h.sys_timestamp_ns),
    }
}

/// How much a crash (kill -9, power loss) of `rascene record` can cost at most: the open chunk is
/// closed and handed to the kernel this often, and a thread makes the kernel write it out.
pub const DURABLE_PERIOD: Duration = Duration::from_secs(1);

/// Creates `path` for writing, refusing an existing file unless `force`.
pub fn create_output(path: &Path, force: bool) -> Result<File, RecordingError> {
    let mut options = std::fs::OpenOptions::new();
    options.write(true);
    if force {
        options.create(true).truncate(true);
    } else {
        options.create_new(true);
    }
    options.open(path).map_err(|source| match source.kind() {
        std::io::ErrorKind::AlreadyExists => {
            RecordingError::Format { path: path.to_path_buf(), detail: "exists: pass --force to overwrite it".into() }
        }
        _ => RecordingError::Io { path: path.to_path_buf(), source },
    })
}

/// Makes the kernel write a file out every [`DURABLE_PERIOD`] (fdatasync on a clone of its
/// descriptor), so that the writer never waits on the disk.
struct DurableSync {
    stop: Option<std::sync::mpsc::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl DurableSync {
    fn start(file: &File, path: &Path) -> Result<DurableSync, RecordingError> {
        let clone = file.try_clone().map_err(|source| RecordingError::Io { path: path.to_path_buf(), source })?;
        let (stop, stopped) = std::sync::mpsc::channel::<()>();
        let thread = std::thread::Builder::new()
            .name("rascene-sync".into())
            .spawn(move || {
                while let Err(std::sync::mpsc::RecvTimeoutError::Timeout) = stopped.recv_timeout(DURABLE_PERIOD) {
                    // A failure shows at the writer's next write or at finish: nothing to add.
                    let _ = clone.sync_data();
                }
                let _ = clone.sync_data();
            })
            .map_err(|source| RecordingError::Io { path: path.to_path_buf(), source })?;
        Ok(DurableSync { stop: Some(stop), thread: Some(thread) })
    }
}

impl Drop for DurableSync {
    fn drop(&mut self) {
        drop(self.stop.take());
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// The MCAP file being written.
struct McapSink {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    /// Channel id and the next message's sequence, per topic.
    channels: HashMap<String, (u16, u32)>,
    summary: RecordSummary,
    flushed: Instant,
    _sync: DurableSync,
}

impl McapSink {
    fn create(path: &Path, force: bool) -> Result<McapSink, RecordingError> {
        let file = create_output(path, force)?;
        let sync = DurableSync::start(&file, path)?;
        // Chunks are built in memory and written whole (`disable_seeking`): a crash leaves
        // complete chunks and at most a torn tail, never a chunk whose length the writer meant
        // to patch in later.
        let writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .disable_seeking(true)
            .profile(PROFILE)
            .library(recorder_name())
            .create(BufWriter::new(file))
            .map_err(|source| RecordingError::Mcap { path: path.to_path_buf(), source })?;
        Ok(McapSink {
            path: path.to_path_buf(),
            writer,
            channels: HashMap::new(),
            summary: RecordSummary::default(),
            flushed: Instant::now(),
            _sync: sync,
        })
    }

    /// Closes the open chunk and hands it to the kernel every [`DURABLE_PERIOD`].
    fn flush_if_due(&mut self) -> Result<(), RecordingError> {
        if self.flushed.elapsed() >= DURABLE_PERIOD {
            self.flushed = Instant::now();
            self.writer.flush().map_err(|e| self.mcap_error(e))?;
        }
        Ok(())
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
            log_time: rascened::stats::unix_time_ns(),
            publish_time,
        };
        self.summary.bytes_in += data.len() as u64;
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
        let min_range_m = rascene_dsp::points::PointsConfig::default().min_range_m as f32;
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
            timestamp: Some(timestamp(header.stamp.sys_timestamp_ns)),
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

/// A CLOCK_REALTIME instant as a Foxglove timestamp.
pub(crate) fn timestamp(unix_ns: u64) -> Timestamp {
    Timestamp::new((unix_ns / 1_000_000_000) as u32, (unix_ns % 1_000_000_000) as u32)
}

/// The sensor's pose in the world of a frame whose pose is valid.
pub fn sensor_transform(header: &RadioFrameHeader) -> Option<FrameTransform> {
    if header.stamp.flags & FLAG_POSE_VALID == 0 {
        return None;
    }
    let [x, y, z] = header.stamp.position_m;
    let [qx, qy, qz, qw] = header.stamp.orientation_xyzw;
    Some(FrameTransform {
        timestamp: Some(timestamp(header.stamp.sys_timestamp_ns)),
        parent_frame_id: WORLD_FRAME_ID.to_string(),
        child_frame_id: SENSOR_FRAME_ID.to_string(),
        translation: Some(Vector3 { x, y, z }),
        rotation: Some(Quaternion { x: qx, y: qy, z: qz, w: qw }),
    })
}

/// Reports a long-running command's progress and notices (to a terminal, say).
pub trait Observer {
    /// Called at most every [`PROGRESS_PERIOD`].
    fn progress(&mut self, progress: &Progress);
    /// Something a person should know now (a service attached late, say).
    fn notice(&mut self, text: &str);
}

/// Reports nothing.
impl Observer for () {
    fn progress(&mut self, _: &Progress) {}
    fn notice(&mut self, _: &str) {}
}

/// Looks for late services this often while recording.
const ATTACH_PERIOD: Duration = Duration::from_secs(1);

/// Records the daemon's services on `options.prefix` into `options.output` until the frame
/// count or the duration is reached, or SIGINT or SIGTERM arrives. Services that appear later
/// (the outputs of a `replay --reprocess` started after the recording, say) are attached when
/// they appear, with a notice.
pub fn record(options: &RecordOptions, observer: &mut dyn Observer) -> Result<RecordSummary, RecordingError> {
    let node = node()?;
    let wanted = |kind: NativeKind| match &options.topics {
        Some(topics) => topics.contains(&kind),
        None => !kind.is_raw() || options.raw,
    };
    // The radio frames are always subscribed: they count the frames and feed the Foxglove
    // channels; they are written only when wanted.
    let radio = open_source_when_created(&node, &options.prefix, NativeKind::RadioFrame, options.wait, NO_DAEMON)?;
    let write_radio = wanted(NativeKind::RadioFrame);
    // The radio frame is drained last in each round: a frame's outputs, published just before
    // it, are then mostly written before it too.
    let mut sources = Vec::new();
    let mut missing = Vec::new();
    for kind in NativeKind::ALL.into_iter().skip(1).filter(|&kind| wanted(kind)) {
        match open_source(&node, &options.prefix, kind)? {
            Some(source) => sources.push(source),
            None if kind.is_raw() && options.raw => {
                return Err(RecordingError::NoService {
                    service: service_name(&options.prefix, kind.suffix()),
                    hint: "--raw needs the daemon's [outputs.raw] enabled = true",
                })
            }
            None => missing.push(kind),
        }
    }

    sources.push(radio);
    let mut sink = McapSink::create(&options.output, options.force)?;
    for source in &sources {
        if source.kind() != NativeKind::RadioFrame || write_radio {
            sink.add_native(&options.prefix, source.kind())?;
        }
    }
    let cells_topic = service_name(&options.prefix, CELLS_TOPIC);
    let pose_topic = service_name(&options.prefix, POSE_TOPIC);
    if write_radio {
        sink.add_foxglove::<PointCloud>(&cells_topic)?;
        sink.add_foxglove::<FrameTransform>(&pose_topic)?;
    }
    let started_unix_ns = rascened::stats::unix_time_ns();

    let mut ticker = ProgressTicker::new(observer);
    let mut last_attach_look = Instant::now();
    let mut topics: Vec<String> = sources.iter().map(|s| service_name(&options.prefix, s.kind().suffix())).collect();
    let mut message = Vec::new();
    let mut encoded = Vec::new();
    let mut cells = Vec::new();
    let mut cloud = CellCloud::new(options.cloud_cells, options.cloud_threshold_db);
    let mut first_and_last: Option<(u64, u64)> = None;
    let mut shown = Progress::default();
    let header_bytes = std::mem::size_of::<RadioFrameHeader>();
    'recording: loop {
        let mut received = false;
        for (source, topic) in sources.iter_mut().zip(&topics) {
            let kind = source.kind();
            while let Some(stamp) = source.receive_into(&mut message)? {
                received = true;
                if kind != NativeKind::RadioFrame {
                    sink.write(topic, stamp, &message)?;
                    continue;
                }
                let header: RadioFrameHeader = bytemuck::pod_read_unaligned(&message[..header_bytes]);
                if write_radio {
                    sink.write(topic, stamp, &message)?;
                    cells.clear();
                    cells.extend(
                        message[header_bytes..].chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
                    );
                    sink.write_foxglove(&cells_topic, stamp, &cloud.cloud(&header, &cells), &mut encoded);
                    if let Some(transform) = sensor_transform(&header) {
                        sink.write_foxglove(&pose_topic, stamp, &transform, &mut encoded);
                    }
                }
                sink.summary.frames += 1;
                first_and_last = Some(match first_and_last {
                    None => (header.stamp.sequence, header.stamp.sequence),
                    Some((first, _)) => (first, header.stamp.sequence),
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
        sink.flush_if_due()?;
        shown.frames = sink.summary.frames;
        shown.messages = sink.summary.messages.values().sum();
        shown.bytes = sink.summary.bytes_in;
        shown.lost = first_and_last.map_or(0, |(first, last)| (last - first + 1).saturating_sub(shown.frames));
        ticker.tick(&mut shown);
        if options.duration.is_some_and(|d| ticker.elapsed() >= d) {
            break;
        }
        if !missing.is_empty() && last_attach_look.elapsed() >= ATTACH_PERIOD {
            last_attach_look = Instant::now();
            let mut still_missing = Vec::new();
            for kind in missing {
                match open_source(&node, &options.prefix, kind)? {
                    Some(source) => {
                        let service = service_name(&options.prefix, kind.suffix());
                        sink.add_native(&options.prefix, kind)?;
                        let after_s = ticker.elapsed().as_secs_f64();
                        ticker.observer().notice(&format!(
                            "{service} appeared {after_s:.1} s after the recording started: recorded from now on"
                        ));
                        // Before the radio frame, which stays last.
                        let at = sources.len() - 1;
                        sources.insert(at, source);
                        topics.insert(at, service.clone());
                        sink.summary.attached_late.push(service);
                    }
                    None => still_missing.push(kind),
                }
            }
            missing = still_missing;
        }
        if !received && node.wait(Duration::from_millis(1)).is_err() {
            sink.summary.interrupted = true;
            break;
        }
    }
    sink.summary.seconds = ticker.elapsed().as_secs_f64();
    if let Some((first, last)) = first_and_last {
        sink.summary.frames_lost = (last - first + 1).saturating_sub(sink.summary.frames);
    }
    let metadata = BTreeMap::from([
        ("prefix".to_string(), options.prefix.clone()),
        ("started_unix_ns".to_string(), started_unix_ns.to_string()),
        ("frames".to_string(), sink.summary.frames.to_string()),
        ("frames_lost".to_string(), sink.summary.frames_lost.to_string()),
        ("raw".to_string(), options.raw.to_string()),
        ("recorder".to_string(), recorder_name()),
    ]);
    sink.writer
        .write_metadata(&mcap::records::Metadata { name: METADATA_NAME.to_string(), metadata })
        .map_err(|e| sink.mcap_error(e))?;
    sink.finish()
}

/// The metadata record of a recording.
pub const METADATA_NAME: &str = "rascene.recording";

/// This build, as it names itself in the files it writes.
pub fn recorder_name() -> String {
    format!("rascene {}", rascened::version::long())
}

/// How fast `rascene replay` publishes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReplayRate {
    /// At the pace the messages were recorded (their log times), `speed` times faster (0.5: half
    /// as fast).
    Paced { speed: f64 },
    /// As fast as possible. Subscribers that do not keep up lose samples, as with the daemon.
    Max,
}

impl ReplayRate {
    pub const RECORDED: ReplayRate = ReplayRate::Paced { speed: 1.0 };
    /// The accepted `--rate` factors.
    pub const SPEEDS: std::ops::RangeInclusive<f64> = 0.01..=100.0;
}

/// How far a record, replay or recovery has come, for a progress line.
#[derive(Debug, Clone, Copy, Default)]
pub struct Progress {
    /// Radio frames (recorded, replayed or reprocessed).
    pub frames: u64,
    /// Messages written or published...
    pub messages: u64,
    /// ...of these many (one pass of a replay).
    pub of_messages: Option<u64>,
    /// Message bytes.
    pub bytes: u64,
    /// Radio frames missing from the sequence.
    pub lost: u64,
    pub elapsed: Duration,
}

/// How often [`Progress`] is reported.
pub const PROGRESS_PERIOD: Duration = Duration::from_millis(500);

/// Calls `report` at most every [`PROGRESS_PERIOD`].
struct ProgressTicker<'a> {
    observer: &'a mut dyn Observer,
    started: Instant,
    last: Instant,
}

impl<'a> ProgressTicker<'a> {
    fn new(observer: &'a mut dyn Observer) -> Self {
        let now = Instant::now();
        ProgressTicker { observer, started: now, last: now }
    }

    fn tick(&mut self, progress: &mut Progress) {
        if self.last.elapsed() >= PROGRESS_PERIOD {
            self.last = Instant::now();
            progress.elapsed = self.started.elapsed();
            self.observer.progress(progress);
        }
    }

    fn observer(&mut self) -> &mut dyn Observer {
        &mut *self.observer
    }

    fn elapsed(&self) -> Duration {
        self.started.elapsed()
    }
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
    pub config: Option<rascened::config::DaemonConfig>,
    pub calibration: CalibrationChoice,
}

#[derive(Debug, Clone)]
pub struct ReplayOptions {
    pub input: PathBuf,
    pub prefix: String,
    pub rate: ReplayRate,
    /// Start again at the end, until interrupted.
    pub repeat: bool,
    pub reprocess: Option<Reprocess>,
    /// Skip damaged chunks instead of stopping at the first.
    pub salvage: bool,
    /// `[publish.qos]` for every service the replay creates: sized for this host's
    /// subscribers, like the daemon's (absent: each service's default).
    pub qos: BTreeMap<String, rascened::publisher::QosConfig>,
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
    /// The native messages of one pass over the recording...
    pub messages_per_pass: u64,
    /// ...and those this replay went through (published, or reprocessed), over every pass.
    pub messages: u64,
    /// Passes begun (more than one with `repeat`).
    pub passes: u64,
    /// SIGINT or SIGTERM ended it before the end of the recording.
    pub interrupted: bool,
    /// What the first pass found missing or damaged.
    pub read: ReadReport,
}

/// Publishes recorded messages (header then payload bytes) as samples of one service.
trait NativeSink {
    fn publish_bytes(&self, message: &[u8]) -> Result<(), RecordingError>;
    /// Hands a subscriber that arrived since the last message its history now, not at the
    /// service's next message (a second or more away for the status).
    fn connect_new_subscribers(&self);
}

impl<T, H> NativeSink for rascene_proto::ipc::SamplePublisher<T, H>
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

    fn connect_new_subscribers(&self) {
        rascene_proto::ipc::SamplePublisher::connect_new_subscribers(self)
    }
}

fn create_sink(
    publishing: &Publishing,
    kind: NativeKind,
    max_message: usize,
) -> Result<Box<dyn NativeSink>, RecordingError> {
    fn sink<T, H>(
        publishing: &Publishing,
        kind: NativeKind,
        max_message: usize,
    ) -> Result<Box<dyn NativeSink>, RecordingError>
    where
        T: Pod + ZeroCopySend + Debug + 'static,
        H: Pod + Default + ZeroCopySend + Debug + 'static,
    {
        let max_len = (max_message.saturating_sub(std::mem::size_of::<H>()) / std::mem::size_of::<T>()).max(1);
        Ok(Box::new(publishing.create::<T, H>(kind.suffix(), max_len, &kind.qos())?))
    }
    match kind {
        NativeKind::RadioFrame => sink::<f32, RadioFrameHeader>(publishing, kind, max_message),
        NativeKind::VoxelGrid => sink::<f32, VoxelGridHeader>(publishing, kind, max_message),
        NativeKind::Points => sink::<Point, PointsHeader>(publishing, kind, max_message),
        NativeKind::Cir => sink::<f32, CirHeader>(publishing, kind, max_message),
        NativeKind::Window => sink::<f32, WindowHeader>(publishing, kind, max_message),
        NativeKind::Scene => sink::<f32, SceneHeader>(publishing, kind, max_message),
        NativeKind::Status => sink::<u8, DaemonStatus>(publishing, kind, max_message),
        NativeKind::Raw => sink::<u8, RawFrameHeader>(publishing, kind, max_message),
        NativeKind::Calibration => sink::<u8, CalibrationHeader>(publishing, kind, max_message),
        NativeKind::Config => sink::<u8, ConfigHeader>(publishing, kind, max_message),
    }
}

/// A recording, read pass by pass ([`RecordingReader`]).
pub struct Recording {
    path: PathBuf,
    mode: ReadMode,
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
    /// Opens `path` for strict reading: a damaged chunk is an error.
    pub fn open(path: &Path) -> Result<Recording, RecordingError> {
        Recording::open_with(path, ReadMode::Strict)
    }

    pub fn open_with(path: &Path, mode: ReadMode) -> Result<Recording, RecordingError> {
        RecordingReader::open(path, mode)?;
        Ok(Recording { path: path.to_path_buf(), mode, kinds: Default::default() })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Hands every message, in file order (the order they were recorded in), to `visit`, until
    /// the end or until it breaks; the report says what was missing or damaged.
    pub fn for_each_message(
        &self,
        visit: impl FnMut(&mcap::Message<'_>) -> Result<ControlFlow<()>, RecordingError>,
    ) -> Result<ReadReport, RecordingError> {
        RecordingReader::open(&self.path, self.mode)?.for_each_message(visit)
    }

    fn format_error(&self, detail: String) -> RecordingError {
        RecordingError::Format { path: self.path.clone(), detail }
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
        if schema.name == rascene_proto::ground_truth::SCHEMA_NAME {
            // A dataset's truth (RECORDING.md "Datasets"), not a service: read by the dataset
            // tools, passed over by replay and the rest.
            return Ok(None);
        }
        let kind = NativeKind::from_schema_name(&schema.name)
            .ok_or_else(|| self.format_error(format!("{}: unknown schema {}", channel.topic, schema.name)))?;
        if !kind.has_schema(&schema.data) {
            if kind == NativeKind::Status {
                // The daemon's figures, not data: an older layout is passed over, not refused.
                tracing::warn!(
                    "{}: recorded with an older layout of {} (another rascene version); its status messages are skipped",
                    channel.topic,
                    schema.name
                );
                return Ok(None);
            }
            return Err(self.format_error(format!(
                "{} was recorded with another layout of {} than this build's: replay it with the rascene that recorded it",
                channel.topic, schema.name
            )));
        }
        Ok(Some(kind))
    }

    /// The daemon configuration the recording's raw frames were processed with: its first
    /// `<prefix>/config` message (the processing sections; the rest takes its defaults).
    pub fn processing_config(&self) -> Result<rascened::config::DaemonConfig, RecordingError> {
        let text = self.recorded_config_text()?.ok_or_else(|| {
            self.format_error(
                "holds no configuration (<prefix>/config; recorded by an older rascene?): pass --config".into(),
            )
        })?;
        rascened::config::DaemonConfig::from_toml_str(&text)
            .map_err(|e| self.format_error(format!("the recorded configuration: {e}")))
    }

    /// The TOML text of the first `<prefix>/config` message, if any.
    pub fn recorded_config_text(&self) -> Result<Option<String>, RecordingError> {
        let mut text = None;
        self.for_each_message(|message| {
            if self.native_kind(&message.channel)? != Some(NativeKind::Config) {
                return Ok(ControlFlow::Continue(()));
            }
            let header_size = std::mem::size_of::<ConfigHeader>();
            let toml =
                message.data.get(header_size..).and_then(|bytes| std::str::from_utf8(bytes).ok()).ok_or_else(|| {
                    self.format_error(format!("{}: not a configuration message", message.channel.topic))
                })?;
            text = Some(toml.to_string());
            Ok(ControlFlow::Break(()))
        })?;
        Ok(text)
    }

    /// The native channels, with their message counts and largest message (one pass).
    pub fn native_channels(&self) -> Result<(Vec<NativeChannel>, ReadReport), RecordingError> {
        let mut channels: BTreeMap<u16, NativeChannel> = BTreeMap::new();
        let report = self.for_each_message(|message| {
            let channel = match channels.get_mut(&message.channel.id) {
                Some(channel) => channel,
                None => match self.native_kind(&message.channel)? {
                    Some(kind) => channels.entry(message.channel.id).or_insert(NativeChannel {
                        topic: message.channel.topic.clone(),
                        kind,
                        messages: 0,
                        max_message_bytes: 0,
                    }),
                    None => return Ok(ControlFlow::Continue(())),
                },
            };
            channel.messages += 1;
            channel.max_message_bytes = channel.max_message_bytes.max(message.data.len());
            Ok(ControlFlow::Continue(()))
        })?;
        Ok((channels.into_values().collect(), report))
    }
}

/// The pipeline and outputs of `rascene replay --reprocess`.
struct Reprocessor {
    pipeline: rascene_dsp::pipeline::Pipeline,
    publisher: rascene_proto::ipc::RadioFramePublisher,
    outputs: rascened::outputs::Outputs,
    template: RadioFrameHeader,
    numerology: rascene_proto::numerology::OfdmNumerology,
    choice: CalibrationChoice,
    /// The recorded calibrations by CRC, and the CRC the pipeline holds (`None`: not yet set).
    recorded: HashMap<u32, rascene_proto::calibration::CalibrationTable>,
    in_effect: Option<u32>,
    sent: Vec<rascene_proto::Complex32>,
}

impl Reprocessor {
    fn new(
        publishing: &Publishing,
        reprocess: &Reprocess,
        recording: &Recording,
    ) -> Result<Reprocessor, RecordingError> {
        let mut config = match &reprocess.config {
            Some(config) => config.clone(),
            None => recording.processing_config()?,
        };
        // The raw frames are the input here, not an output.
        config.outputs.raw.enabled = false;
        config.validate().map_err(|e| RecordingError::Setup(e.to_string()))?;
        let numerology = config.numerology.clone();
        let calibration = match (reprocess.calibration, &config.sensing.calibration_file) {
            (CalibrationChoice::Configured, Some(path)) => Some(
                rascene_proto::calibration::CalibrationTable::load(path, &numerology)
                    .map_err(|e| RecordingError::Setup(e.to_string()))?,
            ),
            (CalibrationChoice::Configured, None) => {
                return Err(RecordingError::Setup(
                    "--calibration configured: the configuration has no [sensing] calibration_file".into(),
                ))
            }
            _ => None,
        };
        let grid = config.grid.resolve(&numerology).map_err(|e| RecordingError::Setup(e.to_string()))?;
        let frame_period_ns = (1e9 / numerology.frame_rate_hz).round() as u64;
        let point_spread = config.point_spread(&grid);
        let mut tables = rascened::outputs::OutputTables::new(&config.outputs, &grid, frame_period_ns, point_spread);
        let pipeline = config.pipeline(grid, calibration.as_ref());
        tables.describe_measurement(
            &numerology,
            config.sensing.schedule,
            pipeline.fill_pattern_x(),
            calibration.as_ref(),
            String::new(),
        );
        let template = rascened::daemon::header_template(&pipeline, false, calibration.is_some());
        let publisher = publishing.radio_frame(pipeline.cells())?;
        let outputs = tables.into_outputs(publishing)?;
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
                raw.stamp.sequence, found.0, found.1, found.2, expected.0, expected.1, expected.2
            )));
        }
        if self.choice == CalibrationChoice::Recorded && self.in_effect != Some(raw.calibration_crc32) {
            let table = match raw.calibration_crc32 {
                0 => None,
                crc => Some(self.recorded.get(&crc).ok_or_else(|| {
                    RecordingError::Setup(format!(
                        "raw frame {} was processed with calibration {crc:#010x}, which the recording does not hold: use --calibration configured or none",
                        raw.stamp.sequence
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
                raw.stamp.sequence,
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
        header.stamp = raw.stamp;
        let calibrated = match self.choice {
            CalibrationChoice::Recorded => raw.calibration_crc32 != 0,
            _ => self.template.stamp.flags & rascene_proto::radio_frame::FLAG_CALIBRATED != 0,
        };
        header.stamp.flags = (raw.stamp.flags & !rascene_proto::radio_frame::FLAG_CALIBRATED)
            | if calibrated { rascene_proto::radio_frame::FLAG_CALIBRATED } else { 0 };
        let measured = rascened::daemon::Measured {
            rx: &message[header_size..rx_end],
            sent: (raw.sent_symbols > 0).then_some(self.sent.as_slice()),
            clipped_samples: raw.clipped_samples,
        };
        rascened::daemon::process_and_publish(
            &mut self.pipeline,
            &self.publisher,
            &mut self.outputs,
            header,
            measured,
            |_| {},
        )
        .map_err(rascene_proto::ipc::PublishError::from)?;
        Ok(())
    }
}

/// Replays `options.input` on `options.prefix`'s services until its end (with `repeat`, until
/// interrupted), or SIGINT or SIGTERM. The whole file is read, and its damage found, before the
/// first message is published.
pub fn replay(options: &ReplayOptions, observer: &mut dyn Observer) -> Result<ReplaySummary, RecordingError> {
    let mode = if options.salvage { ReadMode::Salvage } else { ReadMode::Strict };
    let recording = Recording::open_with(&options.input, mode)?;
    let (channels, read) = recording.native_channels()?;
    // Standing in for the daemon: refused while one (or another replay) publishes on the prefix.
    let _claim = rascene_proto::ipc::claim_prefix(&options.prefix)?;
    let publishing = Publishing::new(&options.prefix, &options.qos, Default::default());
    let has = |kind| channels.iter().any(|c| c.kind == kind);
    let mut reprocessor = match &options.reprocess {
        Some(_) if !has(NativeKind::Raw) => {
            return Err(RecordingError::Format {
                path: options.input.clone(),
                detail: "holds no raw frames to reprocess: record with rascene record --raw".into(),
            });
        }
        Some(reprocess) => Some(Reprocessor::new(&publishing, reprocess, &recording)?),
        None => None,
    };
    // Reprocessing makes the radio frames and their outputs (every per-frame kind: those that
    // carry the radio frame's flags) anew from the raw frames, which it consumes with the
    // calibration and configuration.
    let replaced = |kind: NativeKind| reprocessor.is_some() && (kind.has_radio_frame_flags() || kind.is_raw());
    // Per recorded topic: the publisher, and the service it publishes on.
    let mut sinks: HashMap<String, (Box<dyn NativeSink>, String)> = HashMap::new();
    let mut summary =
        ReplaySummary { messages_per_pass: channels.iter().map(|c| c.messages).sum(), read, ..Default::default() };
    for channel in &channels {
        if replaced(channel.kind) {
            continue;
        }
        let service = service_name(&options.prefix, channel.kind.suffix());
        let sink = create_sink(&publishing, channel.kind, channel.max_message_bytes)?;
        summary.published.insert(service.clone(), 0);
        sinks.insert(channel.topic.clone(), (sink, service));
    }
    if let Some(r) = &reprocessor {
        summary.reprocessed_into = r.services();
    }
    let node = node()?;

    let mut ticker = ProgressTicker::new(observer);
    let mut shown = Progress { of_messages: Some(summary.messages_per_pass), ..Default::default() };
    // The pace's origin: the instant the first message of the recording is due, and its log time.
    let mut pace: Option<(Instant, u64)> = None;
    // Added to a pass's log times (repeat): the next pass starts after the last message, one gap
    // later (the largest between two messages, at most 1 s: the frame period of a steady run).
    let mut pass_offset_ns = 0u64;
    'passes: loop {
        summary.passes += 1;
        shown.messages = 0;
        let (mut last_log_time, mut previous_log_time) = (0u64, None::<u64>);
        let mut gap_ns = 0u64;
        recording.for_each_message(|message| {
            let Some(kind) = recording.native_kind(&message.channel)? else { return Ok(ControlFlow::Continue(())) };
            if let Some(previous) = previous_log_time {
                gap_ns = gap_ns.max(message.log_time.saturating_sub(previous).min(1_000_000_000));
            }
            previous_log_time = Some(message.log_time);
            last_log_time = message.log_time;
            if let ReplayRate::Paced { speed } = options.rate {
                let log_time = message.log_time + pass_offset_ns;
                let (origin, first) = *pace.get_or_insert((Instant::now(), log_time));
                let due = origin + Duration::from_nanos(log_time.saturating_sub(first)).div_f64(speed);
                while let Some(left) = due.checked_duration_since(Instant::now()) {
                    sinks.values().for_each(|(sink, _)| sink.connect_new_subscribers());
                    if node.wait(left.min(Duration::from_millis(100))).is_err() {
                        summary.interrupted = true;
                        return Ok(ControlFlow::Break(()));
                    }
                }
            } else if node.wait(Duration::ZERO).is_err() {
                summary.interrupted = true;
                return Ok(ControlFlow::Break(()));
            }
            if let Some(r) = reprocessor.as_mut() {
                match kind {
                    NativeKind::Calibration => r.remember_calibration(&message.data)?,
                    NativeKind::Raw => {
                        r.reprocess(&message.data)?;
                        summary.reprocessed += 1;
                        shown.frames += 1;
                    }
                    _ => {}
                }
            }
            if let Some((sink, service)) = sinks.get(&message.channel.topic) {
                sink.publish_bytes(&message.data)?;
                *summary.published.get_mut(service).expect("counted with its sink") += 1;
                shown.frames += u64::from(kind == NativeKind::RadioFrame);
            }
            summary.messages += 1;
            shown.messages += 1;
            shown.bytes += message.data.len() as u64;
            ticker.tick(&mut shown);
            Ok(ControlFlow::Continue(()))
        })?;
        if summary.interrupted || !options.repeat || summary.messages_per_pass == 0 {
            break 'passes;
        }
        if let Some((_, first)) = pace {
            pass_offset_ns = (last_log_time + pass_offset_ns + gap_ns).saturating_sub(first);
        }
    }
    summary.seconds = ticker.elapsed().as_secs_f64();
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
pub fn frame_from_recording(
    path: &Path,
    pick: FramePick,
    mode: ReadMode,
) -> Result<(FrameWithPoints, ReadReport), RecordingError> {
    let recording = Recording::open_with(path, mode)?;
    let mut points: HashMap<u64, Vec<Point>> = HashMap::new();
    let mut radio_frames = 0u64;
    let mut picked: Option<FrameWithPoints> = None;
    let report = recording.for_each_message(|message| {
        let bad =
            || recording.format_error(format!("{}: a message of {} bytes", message.channel.topic, message.data.len()));
        match recording.native_kind(&message.channel)? {
            Some(NativeKind::Points) => {
                let (header, p) = split_message::<PointsHeader, Point>(&message.data).ok_or_else(bad)?;
                match &mut picked {
                    Some(frame) if frame.header.stamp.sequence == header.stamp.sequence => {
                        frame.points = Some(p);
                        return Ok(ControlFlow::Break(()));
                    }
                    _ => {
                        points.insert(header.stamp.sequence, p);
                    }
                }
            }
            // A frame's points are recorded near it, before or after: after the picked frame,
            // up to the next radio frame.
            Some(NativeKind::RadioFrame) if picked.is_some() => return Ok(ControlFlow::Break(())),
            Some(NativeKind::RadioFrame) => {
                let (header, cells) = split_message::<RadioFrameHeader, f32>(&message.data).ok_or_else(bad)?;
                let chosen = match pick {
                    FramePick::Index(k) => radio_frames == k,
                    FramePick::Sequence(s) => header.stamp.sequence == s,
                };
                radio_frames += 1;
                if chosen {
                    picked = Some(FrameWithPoints { points: points.remove(&header.stamp.sequence), header, cells });
                } else {
                    points.retain(|&sequence, _| sequence > header.stamp.sequence);
                }
            }
            _ => {}
        }
        Ok(ControlFlow::Continue(()))
    })?;
    if let Some(frame) = picked {
        return Ok((frame, report));
    }
    Err(recording.format_error(
        match pick {
            FramePick::Index(k) => format!(
                "--frame {k}: the recording holds {radio_frames} radio frames (0 to {})",
                radio_frames.saturating_sub(1)
            ),
            FramePick::Sequence(s) => {
                format!("--sequence {s}: no radio frame of that sequence among its {radio_frames}")
            }
        } + &report.problems(path).map_or(String::new(), |p| format!(" ({p})")),
    ))
}

/// The latest `<prefix>/status` (history 1: the last one published, by the daemon or by a
/// replay), waiting up to `timeout` for the service and a sample.
pub fn latest_status(prefix: &str, timeout: Duration) -> Result<DaemonStatus, RecordingError> {
    let node = node()?;
    let deadline = Instant::now() + timeout;
    let mut source = open_source_when_created(
        &node,
        prefix,
        NativeKind::Status,
        timeout,
        "is rascened (or a replay) running with this --prefix?",
    )?;
    let mut message = Vec::new();
    let mut latest = None;
    loop {
        while source.receive_into(&mut message)?.is_some() {
            latest = split_message::<DaemonStatus, u8>(&message).map(|(status, _)| status);
        }
        if let Some(status) = latest {
            return Ok(status);
        }
        if Instant::now() >= deadline || node.wait(Duration::from_millis(20)).is_err() {
            return Err(RecordingError::Setup(format!(
                "no status on {} within {timeout:?}",
                service_name(prefix, STATUS_SERVICE)
            )));
        }
    }
}

/// The next radio frame the daemon publishes on `prefix` (or its latest, history 1), with its
/// points when `<prefix>/points` exists.
pub fn frame_from_service(prefix: &str, timeout: Duration) -> Result<FrameWithPoints, RecordingError> {
    let node = node()?;
    let deadline = Instant::now() + timeout;
    // A daemon just started creates its services within a second or two.
    let mut radio = open_source_when_created(&node, prefix, NativeKind::RadioFrame, timeout, NO_DAEMON)?;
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
            if h.stamp.sequence == header.stamp.sequence {
                points = Some(p);
            }
        }
    }
    Ok(FrameWithPoints { header, cells, points })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn schema_with(kind: NativeKind, edit: impl FnOnce(&mut serde_json::Value)) -> Vec<u8> {
        let mut schema: serde_json::Value = serde_json::from_str(&kind.schema()).unwrap();
        edit(&mut schema);
        schema.to_string().into_bytes()
    }

    #[test]
    fn a_recording_from_before_a_flag_was_added_reads_but_not_one_whose_bits_differ() {
        let kind = NativeKind::RadioFrame;
        assert!(kind.has_schema(kind.schema().as_bytes()));
        let older = schema_with(kind, |s| {
            s["flags"].as_object_mut().unwrap().remove("clock_unsettled");
        });
        assert!(kind.has_schema(&older), "fewer flags: bits this build names alike");
        let moved = schema_with(kind, |s| s["flags"]["rf_off"] = 1024.into());
        assert!(!kind.has_schema(&moved), "a bit under another value");
        let unknown = schema_with(kind, |s| s["flags"]["from_the_future"] = 4096.into());
        assert!(!kind.has_schema(&unknown), "a bit this build does not know");
        let resized = schema_with(kind, |s| s["header"]["size"] = 136.into());
        assert!(!kind.has_schema(&resized), "another header layout");
        assert!(!kind.has_schema(b"not json"));
    }

    #[test]
    fn an_older_status_layout_is_passed_over_while_other_kinds_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("old.mcap");
        std::fs::write(&path, b"").unwrap();
        let recording = Recording { path: path.clone(), mode: ReadMode::Strict, kinds: Default::default() };
        let channel = |kind: NativeKind, data: Vec<u8>| mcap::Channel {
            id: 1,
            topic: format!("rascene/{}", kind.suffix()),
            schema: Some(std::sync::Arc::new(mcap::Schema {
                id: 1,
                name: kind.schema_name().to_string(),
                encoding: LAYOUT_SCHEMA_ENCODING.into(),
                data: data.into(),
            })),
            message_encoding: NATIVE_MESSAGE_ENCODING.into(),
            metadata: Default::default(),
        };
        // Version 2 ended at byte 256, before the clocks.
        let status_v2 = schema_with(NativeKind::Status, |s| {
            s["header"]["size"] = 256.into();
            let fields = s["header"]["fields"].as_array_mut().unwrap();
            fields.retain(|f| f["offset"].as_u64().unwrap() < 256);
        });
        assert_eq!(recording.check_native_kind(&channel(NativeKind::Status, status_v2)).unwrap(), None);
        let status = channel(NativeKind::Status, NativeKind::Status.schema().into_bytes());
        assert_eq!(recording.check_native_kind(&status).unwrap(), Some(NativeKind::Status));
        let points_resized = schema_with(NativeKind::Points, |s| s["header"]["size"] = 8.into());
        let error = recording.check_native_kind(&channel(NativeKind::Points, points_resized)).unwrap_err();
        assert!(error.to_string().contains("another layout"), "{error}");
    }
}
