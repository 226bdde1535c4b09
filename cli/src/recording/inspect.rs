//! `rascene info` (what a recording holds) and `rascene recover` (a well-formed copy of a
//! recording that was cut short or damaged).

use std::collections::{BTreeMap, HashMap};
use std::io::BufWriter;
use std::ops::ControlFlow;
use std::path::Path;

use rascene_proto::radio_frame::RadioFrameHeader;
use serde::Serialize;

use super::read::{ReadMode, ReadReport, RecordingReader};
use super::{
    create_output, recorder_name, NativeKind, Observer, Progress, ProgressTicker, RecordingError, METADATA_NAME,
};

/// One channel of a recording.
#[derive(Debug, Clone, Serialize)]
pub struct ChannelInfo {
    pub topic: String,
    pub schema: Option<String>,
    pub message_encoding: String,
    pub messages: u64,
    /// The messages' bytes, uncompressed.
    pub bytes: u64,
    pub first_log_time_ns: u64,
    pub last_log_time_ns: u64,
}

/// The radio frames' sequence numbers.
#[derive(Debug, Clone, Copy, Serialize, PartialEq, Eq)]
pub struct SequenceSpan {
    pub first: u64,
    pub last: u64,
    pub frames: u64,
    /// Missing between the first and the last.
    pub lost: u64,
}

/// What `rascene info` says about a recording.
#[derive(Debug, Clone, Serialize)]
pub struct RecordingInfo {
    pub path: String,
    pub profile: Option<String>,
    pub library: Option<String>,
    pub channels: Vec<ChannelInfo>,
    /// From the first to the last message's log time.
    pub duration_s: f64,
    pub radio_frames: Option<SequenceSpan>,
    /// Every metadata record, by name (`rascene.recording`: prefix, started_unix_ns, ...).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// The recorded daemon configuration (`<prefix>/config`, with `record --raw`).
    pub configuration: Option<String>,
    #[serde(serialize_with = "serialize_report")]
    pub read: ReadReport,
}

fn serialize_report<S: serde::Serializer>(report: &ReadReport, serializer: S) -> Result<S::Ok, S::Error> {
    use serde::ser::SerializeStruct;
    let mut s = serializer.serialize_struct("ReadReport", 6)?;
    s.serialize_field("file_bytes", &report.file_bytes)?;
    s.serialize_field("chunks", &report.chunks)?;
    s.serialize_field("complete", &report.complete)?;
    s.serialize_field("cut_at", &report.cut_at)?;
    s.serialize_field("cut_detail", &report.cut_detail)?;
    let damaged: Vec<_> = report
        .damaged
        .iter()
        .map(|d| serde_json::json!({"offset": d.offset, "chunk": d.chunk, "resumed_at": d.resumed_at, "detail": d.detail}))
        .collect();
    s.serialize_field("damaged", &damaged)?;
    s.end()
}

impl RecordingInfo {
    /// For a person: what the file holds, then what is wrong with it.
    pub fn describe(&self) -> String {
        use std::fmt::Write;
        let mut text = String::new();
        let state = if self.read.complete { "complete" } else { "not finished" };
        let _ = writeln!(
            text,
            "{}: {:.1} MB, {state}, {} chunks",
            self.path,
            self.read.file_bytes as f64 / 1e6,
            self.read.chunks
        );
        let recording = self.metadata.get(METADATA_NAME);
        if let Some(library) = &self.library {
            let _ = write!(text, "recorded by {library}");
            if let Some(prefix) = recording.and_then(|m| m.get("prefix")) {
                let _ = write!(text, " from prefix {prefix}");
            }
            if let Some(started) = recording.and_then(|m| m.get("started_unix_ns")).and_then(|t| t.parse::<u64>().ok())
            {
                let at = std::time::UNIX_EPOCH + std::time::Duration::from_nanos(started);
                let _ = write!(text, ", started {}", humantime::format_rfc3339_seconds(at));
            }
            let _ = writeln!(text);
        }
        let _ = writeln!(text, "duration {:.1} s", self.duration_s);
        match &self.radio_frames {
            Some(span) => {
                let _ = writeln!(
                    text,
                    "radio frames: {}, sequence {} to {}, {} lost",
                    span.frames, span.first, span.last, span.lost
                );
            }
            None => {
                let _ = writeln!(text, "radio frames: none");
            }
        }
        let width = self.channels.iter().map(|c| c.topic.len()).max().unwrap_or(0);
        let _ = writeln!(text, "channels:");
        for channel in &self.channels {
            let _ = writeln!(
                text,
                "  {:width$}  {:26}  {:>7} messages  {:>9.1} MB",
                channel.topic,
                channel.schema.as_deref().unwrap_or("(no schema)"),
                channel.messages,
                channel.bytes as f64 / 1e6,
            );
        }
        let _ = writeln!(
            text,
            "configuration: {}",
            if self.configuration.is_some() {
                "recorded (`rascene info --config FILE` prints it)"
            } else {
                "not recorded (record with --raw)"
            }
        );
        if let Some(problems) = self.read.problems(Path::new(&self.path)) {
            let _ = writeln!(text, "{problems}");
        }
        text
    }
}

/// Reads the whole recording once.
pub fn info(path: &Path, mode: ReadMode) -> Result<RecordingInfo, RecordingError> {
    let mut reader = RecordingReader::open(path, mode)?;
    let mut channels: BTreeMap<u16, ChannelInfo> = BTreeMap::new();
    let mut radio: Option<SequenceSpan> = None;
    let mut configuration = None;
    let header_bytes = std::mem::size_of::<RadioFrameHeader>();
    let read = reader.for_each_message(|message| {
        let channel = channels.entry(message.channel.id).or_insert_with(|| ChannelInfo {
            topic: message.channel.topic.clone(),
            schema: message.channel.schema.as_ref().map(|s| s.name.clone()),
            message_encoding: message.channel.message_encoding.clone(),
            messages: 0,
            bytes: 0,
            first_log_time_ns: message.log_time,
            last_log_time_ns: message.log_time,
        });
        channel.messages += 1;
        channel.bytes += message.data.len() as u64;
        channel.first_log_time_ns = channel.first_log_time_ns.min(message.log_time);
        channel.last_log_time_ns = channel.last_log_time_ns.max(message.log_time);
        let schema = channel.schema.as_deref().and_then(NativeKind::from_schema_name);
        if schema == Some(NativeKind::RadioFrame) && message.data.len() >= header_bytes {
            let header: RadioFrameHeader = bytemuck::pod_read_unaligned(&message.data[..header_bytes]);
            let span = radio.get_or_insert(SequenceSpan {
                first: header.stamp.sequence,
                last: header.stamp.sequence,
                frames: 0,
                lost: 0,
            });
            span.first = span.first.min(header.stamp.sequence);
            span.last = span.last.max(header.stamp.sequence);
            span.frames += 1;
        }
        if schema == Some(NativeKind::Config) && configuration.is_none() {
            let header_size = std::mem::size_of::<rascene_proto::raw::ConfigHeader>();
            configuration =
                message.data.get(header_size..).and_then(|b| std::str::from_utf8(b).ok()).map(str::to_string);
        }
        Ok(ControlFlow::Continue(()))
    })?;
    if let Some(span) = radio.as_mut() {
        span.lost = (span.last - span.first + 1).saturating_sub(span.frames);
    }
    let first = channels.values().map(|c| c.first_log_time_ns).min().unwrap_or(0);
    let last = channels.values().map(|c| c.last_log_time_ns).max().unwrap_or(0);
    let header = reader.header();
    Ok(RecordingInfo {
        path: path.display().to_string(),
        profile: header.map(|h| h.profile.clone()),
        library: header.map(|h| h.library.clone()),
        channels: channels.into_values().collect(),
        duration_s: last.saturating_sub(first) as f64 / 1e9,
        radio_frames: radio,
        metadata: reader.metadata().iter().map(|m| (m.name.clone(), m.metadata.clone())).collect(),
        configuration,
        read,
    })
}

/// What `rascene recover` wrote.
#[derive(Debug, Clone)]
pub struct RecoverSummary {
    pub messages: u64,
    pub bytes: u64,
    /// What was missing or damaged in the input.
    pub read: ReadReport,
}

/// The metadata record `rascene recover` adds.
pub const RECOVERED_METADATA_NAME: &str = "rascene.recovered";

/// Writes every intact message of `input` (salvaging: damaged chunks are skipped) into a new,
/// well-formed `output` with the same channels, schemas, times and metadata, plus a
/// `rascene.recovered` record saying what was lost.
pub fn recover(
    input: &Path,
    output: &Path,
    force: bool,
    observer: &mut dyn Observer,
) -> Result<RecoverSummary, RecordingError> {
    let same = |a: &Path, b: &Path| matches!((a.canonicalize(), b.canonicalize()), (Ok(a), Ok(b)) if a == b);
    if same(input, output) {
        return Err(RecordingError::Format {
            path: output.to_path_buf(),
            detail: "is the input: recover into another file".into(),
        });
    }
    let mut reader = RecordingReader::open(input, ReadMode::Salvage)?;
    let file = create_output(output, force)?;
    let mcap_error = |source| RecordingError::Mcap { path: output.to_path_buf(), source };
    let mut writer = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .disable_seeking(true)
        .profile(super::PROFILE)
        .library(recorder_name())
        .create(BufWriter::new(file))
        .map_err(mcap_error)?;
    // Input channel id -> output channel id; input schema id -> output schema id.
    let mut channel_ids: HashMap<u16, u16> = HashMap::new();
    let mut schema_ids: HashMap<u16, u16> = HashMap::new();
    let mut ticker = ProgressTicker::new(observer);
    let mut shown = Progress::default();
    let read = reader.for_each_message(|message| {
        let channel_id = match channel_ids.get(&message.channel.id) {
            Some(&id) => id,
            None => {
                let schema_id = match &message.channel.schema {
                    None => 0,
                    Some(schema) => match schema_ids.get(&schema.id) {
                        Some(&id) => id,
                        None => {
                            let id =
                                writer.add_schema(&schema.name, &schema.encoding, &schema.data).map_err(mcap_error)?;
                            schema_ids.insert(schema.id, id);
                            id
                        }
                    },
                };
                let id = writer
                    .add_channel(
                        schema_id,
                        &message.channel.topic,
                        &message.channel.message_encoding,
                        &message.channel.metadata,
                    )
                    .map_err(mcap_error)?;
                channel_ids.insert(message.channel.id, id);
                id
            }
        };
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: message.sequence,
            log_time: message.log_time,
            publish_time: message.publish_time,
        };
        writer.write_to_known_channel(&header, &message.data).map_err(mcap_error)?;
        shown.messages += 1;
        shown.bytes += message.data.len() as u64;
        ticker.tick(&mut shown);
        Ok(ControlFlow::Continue(()))
    })?;
    for metadata in reader.metadata() {
        writer.write_metadata(metadata).map_err(mcap_error)?;
    }
    let damaged: Vec<String> = read.damaged.iter().map(|d| format!("{}: {}", d.offset, d.detail)).collect();
    let recovered = BTreeMap::from([
        ("source".to_string(), input.display().to_string()),
        ("source_bytes".to_string(), read.file_bytes.to_string()),
        ("source_complete".to_string(), read.complete.to_string()),
        ("cut_at".to_string(), read.cut_at.map_or(String::new(), |c| c.to_string())),
        ("damaged".to_string(), damaged.join("; ")),
        ("messages".to_string(), shown.messages.to_string()),
        ("recovered_by".to_string(), recorder_name()),
    ]);
    writer
        .write_metadata(&mcap::records::Metadata { name: RECOVERED_METADATA_NAME.to_string(), metadata: recovered })
        .map_err(mcap_error)?;
    writer.finish().map_err(mcap_error)?;
    let file = writer
        .into_inner()
        .into_inner()
        .map_err(|e| RecordingError::Io { path: output.to_path_buf(), source: e.into_error() })?;
    file.sync_all().map_err(|source| RecordingError::Io { path: output.to_path_buf(), source })?;
    let bytes = file.metadata().map(|m| m.len()).unwrap_or(0);
    Ok(RecoverSummary { messages: shown.messages, bytes, read })
}
