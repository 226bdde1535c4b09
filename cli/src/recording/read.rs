//! Reading a recording that may be damaged: cut short by a crash or a full disk, truncated while
//! it is read, or with flipped bytes.
//!
//! The file is read through ordinary reads, record by record, never mapped: a file truncated
//! under the reader is a short read here, not a SIGBUS. Each chunk is decompressed and its CRC
//! checked before any of its messages is handed out, so a damaged chunk delivers nothing.
//!
//! - A file that ends without its footer (the recorder was killed, the power went) yields every
//!   complete chunk, and [`ReadReport::cut_at`] says where it ends.
//! - A damaged chunk is an error naming the chunk and its byte offset ([`ReadMode::Strict`]), or
//!   is skipped and listed in [`ReadReport::damaged`] ([`ReadMode::Salvage`]), which also finds
//!   the next intact chunk after a record whose framing is damaged.

use std::fs::File;
use std::ops::ControlFlow;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

use mcap::read::{parse_record, ChannelAccumulator};
use mcap::records::{op, Header, Metadata, Record};
use mcap::{Message, MAGIC};

use super::RecordingError;

/// How damage is handled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ReadMode {
    /// A damaged chunk is an error: nothing from it, nothing after it.
    #[default]
    Strict,
    /// Damaged chunks are skipped (and reported); everything intact is read.
    Salvage,
}

/// A chunk (or a stretch of the file) that could not be read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Damage {
    /// The byte offset of the damaged record...
    pub offset: u64,
    /// ...and where reading resumed (the next intact chunk), `None` when nothing intact follows.
    pub resumed_at: Option<u64>,
    /// The chunk's index among the file's chunks (counting damaged ones), when it is a chunk.
    pub chunk: Option<u64>,
    pub detail: String,
}

/// What a pass over a recording found.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ReadReport {
    pub file_bytes: u64,
    /// Intact chunks read.
    pub chunks: u64,
    /// Messages handed out.
    pub messages: u64,
    /// The footer was reached: the recorder finished the file.
    pub complete: bool,
    /// Where the file ends before its footer: the offset of its last complete record's end.
    pub cut_at: Option<u64>,
    /// What the bytes after `cut_at` are (an incomplete record, a chunk the recorder never
    /// finished); `None` when the file ends right there.
    pub cut_detail: Option<String>,
    /// Skipped with [`ReadMode::Salvage`].
    pub damaged: Vec<Damage>,
    /// The pass was stopped by its visitor before the end.
    pub stopped: bool,
}

impl ReadReport {
    /// One line for a person: what is missing and how to get a well-formed file. `None` for a
    /// complete, intact file (or a pass stopped early, which saw only part of it).
    pub fn problems(&self, path: &Path) -> Option<String> {
        if self.stopped || (self.complete && self.damaged.is_empty()) {
            return None;
        }
        let mut parts = Vec::new();
        if let Some(at) = self.cut_at {
            let tail = match &self.cut_detail {
                Some(detail) => format!(", the {} bytes after it are {detail}", self.file_bytes - at),
                None => String::new(),
            };
            parts.push(format!(
                "it ends without its footer after byte {at} of {}{tail}: the recorder did not finish it; \
                 every complete chunk was read",
                self.file_bytes
            ));
        }
        for damage in &self.damaged {
            let chunk = damage.chunk.map_or(String::new(), |c| format!("chunk {c} "));
            let resumed =
                damage.resumed_at.map_or("nothing intact follows".to_string(), |r| format!("resumed at byte {r}"));
            parts.push(format!("{chunk}at byte {} skipped ({}; {resumed})", damage.offset, damage.detail));
        }
        Some(format!(
            "{}: {}; `rascene recover {} -o FIXED.mcap` writes a well-formed copy",
            path.display(),
            parts.join("; "),
            path.display()
        ))
    }
}

/// The largest record read: far above any chunk the recorder writes (a raw frame is 3.2 MB), far
/// below what a damaged length could make the reader allocate.
const MAX_RECORD_BYTES: u64 = 1 << 30;
/// A record's opcode and length.
const RECORD_PREFIX_BYTES: u64 = 9;

/// A recording read record by record.
pub struct RecordingReader {
    path: PathBuf,
    file: File,
    len: u64,
    mode: ReadMode,
    /// The file ends with the MCAP magic: it was finished, so a record that runs past the end is
    /// damage, not a cut.
    finished: bool,
    channels: ChannelAccumulator<'static>,
    header: Option<Header>,
    metadata: Vec<Metadata>,
    body: Vec<u8>,
}

/// How one top-level record ended the loop's step.
enum Step {
    /// The next record starts at this offset.
    Next(u64),
    /// The footer: the file is complete.
    Footer,
    /// The visitor asked to stop.
    Stop,
}

impl RecordingReader {
    pub fn open(path: &Path, mode: ReadMode) -> Result<RecordingReader, RecordingError> {
        let io = |source| RecordingError::Io { path: path.to_path_buf(), source };
        let file = File::open(path).map_err(io)?;
        let len = file.metadata().map_err(io)?.len();
        let mut magic = [0u8; 8];
        let starts_with_magic = file.read_exact_at(&mut magic, 0).is_ok() && magic == MAGIC;
        if !starts_with_magic {
            return Err(RecordingError::Format {
                path: path.to_path_buf(),
                detail: format!("not an MCAP file ({len} bytes, no MCAP magic at its start)"),
            });
        }
        let finished = len >= 16 && file.read_exact_at(&mut magic, len - 8).is_ok() && magic == MAGIC;
        Ok(RecordingReader {
            path: path.to_path_buf(),
            file,
            len,
            mode,
            finished,
            channels: ChannelAccumulator::default(),
            header: None,
            metadata: Vec::new(),
            body: Vec::new(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The file's header record (profile, library), once read.
    pub fn header(&self) -> Option<&Header> {
        self.header.as_ref()
    }

    /// The metadata records read so far (all of them after a full pass).
    pub fn metadata(&self) -> &[Metadata] {
        &self.metadata
    }

    /// Hands every message, in file order, to `visit`, until the end of the file or until
    /// `visit` breaks. Each pass starts at the beginning.
    pub fn for_each_message(
        &mut self,
        mut visit: impl FnMut(&Message<'_>) -> Result<ControlFlow<()>, RecordingError>,
    ) -> Result<ReadReport, RecordingError> {
        self.channels = ChannelAccumulator::default();
        self.metadata.clear();
        // The summary repeats every schema and channel: with it, a damaged chunk that defined
        // some loses its own messages only, not those of every later chunk.
        self.preload_summary_channels();
        let mut report = ReadReport { file_bytes: self.len, ..Default::default() };
        let mut chunk_index = 0u64;
        let mut offset = MAGIC.len() as u64;
        loop {
            let Some((opcode, length)) = self.record_prefix(offset) else {
                self.cut(&mut report, offset, "an incomplete record".into());
                break;
            };
            // Checked before it is added: a damaged or unfinished length can be anything.
            let end = offset + RECORD_PREFIX_BYTES + length.min(MAX_RECORD_BYTES + 1);
            if length > MAX_RECORD_BYTES || end > self.len {
                let detail = if opcode == op::CHUNK && length == u64::MAX {
                    "a chunk the recorder never finished".to_string()
                } else {
                    format!("a record of {length} bytes, {} left", self.len - offset - RECORD_PREFIX_BYTES)
                };
                if self.finished {
                    // A finished file has its footer after every record: this length is damaged.
                    let chunk = (opcode == op::CHUNK).then_some(chunk_index);
                    chunk_index += u64::from(chunk.is_some());
                    match self.damaged(&mut report, offset, chunk, format!("its framing: {detail}"))? {
                        Some(resume) => {
                            offset = resume;
                            continue;
                        }
                        None => break,
                    }
                }
                self.cut(&mut report, offset, detail);
                break;
            }
            let step = match self.read_record(opcode, offset, end, &mut chunk_index, &mut report, &mut visit) {
                Ok(step) => step,
                Err(Failure::Visitor(e)) => return Err(e),
                Err(Failure::Damage { chunk, detail }) => match self.damaged(&mut report, offset, chunk, detail)? {
                    Some(resume) => Step::Next(resume),
                    None => break,
                },
            };
            match step {
                Step::Next(next) => offset = next,
                Step::Footer => {
                    report.complete = true;
                    break;
                }
                Step::Stop => {
                    report.stopped = true;
                    break;
                }
            }
        }
        Ok(report)
    }

    /// The schemas and channels of a finished file's summary section, if it has one that
    /// reads cleanly (otherwise the data section's own are all there is).
    fn preload_summary_channels(&mut self) {
        const FOOTER_BYTES: u64 = RECORD_PREFIX_BYTES + 20;
        if !self.finished || self.len < MAGIC.len() as u64 * 2 + FOOTER_BYTES {
            return;
        }
        let footer_at = self.len - MAGIC.len() as u64 - FOOTER_BYTES;
        let mut footer = [0u8; FOOTER_BYTES as usize];
        if self.file.read_exact_at(&mut footer, footer_at).is_err() || footer[0] != op::FOOTER {
            return;
        }
        let Ok(Record::Footer(footer)) = parse_record(op::FOOTER, &footer[RECORD_PREFIX_BYTES as usize..]) else {
            return;
        };
        let mut offset = footer.summary_start;
        let mut summary = ChannelAccumulator::default();
        while offset != 0 && offset < footer_at {
            let Some((opcode, length)) = self.record_prefix(offset) else { return };
            if length > MAX_RECORD_BYTES {
                return;
            }
            let end = offset + RECORD_PREFIX_BYTES + length;
            if end > footer_at {
                return;
            }
            if opcode == op::SCHEMA || opcode == op::CHANNEL {
                let mut body = vec![0u8; length as usize];
                if self.file.read_exact_at(&mut body, offset + RECORD_PREFIX_BYTES).is_err() {
                    return;
                }
                let added = match parse_record(opcode, &body) {
                    Ok(Record::Schema { header, data }) => summary.add_schema(header, data.into_owned().into()),
                    Ok(Record::Channel(channel)) => summary.add_channel(channel),
                    _ => return,
                };
                if added.is_err() {
                    return;
                }
            }
            offset = end;
        }
        self.channels = summary;
    }

    fn cut(&self, report: &mut ReadReport, offset: u64, detail: String) {
        report.cut_at = Some(offset);
        report.cut_detail = (offset < self.len).then_some(detail);
    }

    /// The opcode and length of the record at `offset`, `None` when the file ends first.
    fn record_prefix(&self, offset: u64) -> Option<(u8, u64)> {
        let mut prefix = [0u8; RECORD_PREFIX_BYTES as usize];
        self.file.read_exact_at(&mut prefix, offset).ok()?;
        Some((prefix[0], u64::from_le_bytes(prefix[1..].try_into().expect("8 bytes"))))
    }

    /// Reads, checks and hands out the record at `offset`; `end` is where the next one starts.
    fn read_record(
        &mut self,
        opcode: u8,
        offset: u64,
        end: u64,
        chunk_index: &mut u64,
        report: &mut ReadReport,
        visit: &mut impl FnMut(&Message<'_>) -> Result<ControlFlow<()>, RecordingError>,
    ) -> Result<Step, Failure> {
        let is_chunk = opcode == op::CHUNK;
        let chunk = is_chunk.then_some(*chunk_index);
        *chunk_index += u64::from(is_chunk);
        let damage = |detail: String| Failure::Damage { chunk, detail };
        let mut body = std::mem::take(&mut self.body);
        body.resize((end - offset - RECORD_PREFIX_BYTES) as usize, 0);
        let read = self.file.read_exact_at(&mut body, offset + RECORD_PREFIX_BYTES);
        let step = match read {
            // Truncated since the length was checked: the file is being cut under the reader.
            Err(e) => Err(damage(format!("unreadable ({e})"))),
            Ok(()) => match parse_record(opcode, &body) {
                Err(e) => Err(damage(format!("unparseable: {e}"))),
                Ok(Record::Chunk { header, .. }) => {
                    let records = read_chunk(&header, &body).map_err(damage)?;
                    report.chunks += 1;
                    self.hand_out(records, report, visit).map_err(|e| damage(e.to_string()))
                }
                Ok(Record::Footer(_)) => Ok(HandedOut::Footer),
                Ok(record) => {
                    self.hand_out(vec![record.into_owned()], report, visit).map_err(|e| damage(e.to_string()))
                }
            },
        };
        self.body = body;
        match step? {
            HandedOut::Stop => Ok(Step::Stop),
            // The visitor's own error (a publisher's, say), not damage: it ends the pass.
            HandedOut::Visited(Err(e)) => Err(Failure::Visitor(e)),
            HandedOut::Visited(Ok(())) => Ok(Step::Next(end)),
            HandedOut::Footer => Ok(Step::Footer),
        }
    }

    /// Links schemas and channels, keeps metadata and hands messages to the visitor.
    fn hand_out(
        &mut self,
        records: Vec<Record<'static>>,
        report: &mut ReadReport,
        visit: &mut impl FnMut(&Message<'_>) -> Result<ControlFlow<()>, RecordingError>,
    ) -> Result<HandedOut, mcap::McapError> {
        for record in records {
            match record {
                Record::Schema { header, data } => self.channels.add_schema(header, data)?,
                Record::Channel(channel) => self.channels.add_channel(channel)?,
                Record::Metadata(metadata) => self.metadata.push(metadata),
                Record::Header(header) => self.header = Some(header),
                Record::Footer(_) => return Ok(HandedOut::Footer),
                Record::Message { header, data } => {
                    let channel = self
                        .channels
                        .get(header.channel_id)
                        .ok_or(mcap::McapError::UnknownChannel(header.sequence, header.channel_id))?;
                    let message = Message {
                        channel,
                        sequence: header.sequence,
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        data,
                    };
                    report.messages += 1;
                    match visit(&message) {
                        Ok(ControlFlow::Continue(())) => {}
                        Ok(ControlFlow::Break(())) => return Ok(HandedOut::Stop),
                        Err(e) => return Ok(HandedOut::Visited(Err(e))),
                    }
                }
                _ => {}
            }
        }
        Ok(HandedOut::Visited(Ok(())))
    }

    /// Handles the damaged record at `offset`: an error in strict mode; in salvage mode, where
    /// reading resumes (`None`: nothing intact follows).
    fn damaged(
        &mut self,
        report: &mut ReadReport,
        offset: u64,
        chunk: Option<u64>,
        detail: String,
    ) -> Result<Option<u64>, RecordingError> {
        if self.mode == ReadMode::Strict {
            return Err(RecordingError::Damaged { path: self.path.clone(), offset, chunk, detail });
        }
        let resumed_at = self.next_intact_chunk(offset + 1);
        report.damaged.push(Damage { offset, resumed_at, chunk, detail });
        Ok(resumed_at)
    }

    /// The offset of the first intact chunk at or after `from`: a chunk opcode, a length that
    /// fits, a chunk that parses, decompresses and matches its CRC. Bytes flipped in a chunk
    /// length or an opcode lose that record only.
    fn next_intact_chunk(&mut self, from: u64) -> Option<u64> {
        const WINDOW: usize = 1 << 16;
        let mut window = vec![0u8; WINDOW];
        let mut start = from;
        while start + RECORD_PREFIX_BYTES <= self.len {
            let n = self.file.read_at(&mut window, start).ok()?;
            if n == 0 {
                return None;
            }
            for at in memchr::memchr_iter(op::CHUNK, &window[..n]) {
                let candidate = start + at as u64;
                if self.is_intact_chunk(candidate) {
                    return Some(candidate);
                }
            }
            start += n as u64;
        }
        None
    }

    fn is_intact_chunk(&mut self, offset: u64) -> bool {
        let Some((op::CHUNK, length)) = self.record_prefix(offset) else { return false };
        if length > MAX_RECORD_BYTES || offset + RECORD_PREFIX_BYTES + length > self.len {
            // (Short-circuits before the sum could overflow.)
            return false;
        }
        let mut body = vec![0u8; length as usize];
        if self.file.read_exact_at(&mut body, offset + RECORD_PREFIX_BYTES).is_err() {
            return false;
        }
        match parse_record(op::CHUNK, &body) {
            Ok(Record::Chunk { header, .. }) => read_chunk(&header, &body).is_ok(),
            _ => false,
        }
    }
}

/// Why a record's step failed.
enum Failure {
    /// The record is damaged.
    Damage { chunk: Option<u64>, detail: String },
    /// The visitor failed: it ends the pass as it is.
    Visitor(RecordingError),
}

enum HandedOut {
    Visited(Result<(), RecordingError>),
    Stop,
    Footer,
}

/// Every record of a chunk (`body`: the chunk record's, `header` parsed from it), decompressed
/// and checked against the chunk's CRC before any record in it is parsed: the lengths inside a
/// damaged chunk are garbage, and would be taken for allocation sizes. (A chunk written without
/// a CRC, 0, has its decompression and the bound on every length as its only checks.)
fn read_chunk(header: &mcap::records::ChunkHeader, body: &[u8]) -> Result<Vec<Record<'static>>, String> {
    if header.uncompressed_size > MAX_RECORD_BYTES {
        return Err(format!("it claims {} bytes uncompressed", header.uncompressed_size));
    }
    // Nothing in the chunk can be longer than the chunk itself, compressed or not.
    let limit = (body.len() as u64).max(header.uncompressed_size) as usize;
    let mut reader = mcap::sans_io::LinearReader::new_with_options(
        mcap::sans_io::LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(limit),
    );
    let mut prefix = [0u8; RECORD_PREFIX_BYTES as usize];
    prefix[0] = op::CHUNK;
    prefix[1..].copy_from_slice(&(body.len() as u64).to_le_bytes());
    let mut input = [&prefix[..], body];
    let mut records = Vec::new();
    let describe = |e: mcap::McapError| match e {
        mcap::McapError::BadChunkCrc { saved, calculated } => {
            format!("its CRC is {calculated:#010x}, the chunk says {saved:#010x}")
        }
        e => format!("it does not decompress: {e}"),
    };
    while let Some(event) = reader.next_event() {
        match event.map_err(describe)? {
            mcap::sans_io::LinearReadEvent::ReadRequest(need) => {
                let source = if input[0].is_empty() { 1 } else { 0 };
                let n = need.min(input[source].len());
                reader.insert(n).copy_from_slice(&input[source][..n]);
                reader.notify_read(n);
                input[source] = &input[source][n..];
            }
            mcap::sans_io::LinearReadEvent::Record { opcode, data } => {
                records.push(parse_record(opcode, data).map_err(describe)?.into_owned());
            }
        }
    }
    Ok(records)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;
    use std::io::Write;

    /// `messages` messages of `size` bytes on one channel, 1 MiB chunks (the writer's default).
    fn write(path: &Path, messages: u64, size: usize, seeking: bool, finish: bool) {
        let file = File::create(path).unwrap();
        let mut writer = mcap::WriteOptions::new().disable_seeking(!seeking).profile("test").create(file).unwrap();
        let schema = writer.add_schema("s", "jsonschema", b"{}").unwrap();
        let channel = writer.add_channel(schema, "t", "json", &BTreeMap::new()).unwrap();
        for i in 0..messages {
            let header =
                mcap::records::MessageHeader { channel_id: channel, sequence: i as u32, log_time: i, publish_time: i };
            writer.write_to_known_channel(&header, &vec![(i % 251) as u8; size]).unwrap();
        }
        if finish {
            writer.finish().unwrap();
        } else {
            // Killed: nothing more reaches the file, not even what a drop would write.
            std::mem::forget(writer);
        }
    }

    fn read(path: &Path, mode: ReadMode) -> Result<(Vec<u64>, ReadReport), RecordingError> {
        let mut times = Vec::new();
        let report = RecordingReader::open(path, mode)?.for_each_message(|m| {
            assert!(m.data.iter().all(|&b| b == (m.log_time % 251) as u8), "message {} intact", m.log_time);
            times.push(m.log_time);
            Ok(ControlFlow::Continue(()))
        })?;
        Ok((times, report))
    }

    #[test]
    fn a_seeking_writer_killed_mid_chunk_leaves_every_complete_chunk_readable() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("killed.mcap");
        // 300 kB messages: a chunk closes after every fourth; the last chunk is left open.
        write(&path, 10, 300_000, true, false);
        let (times, report) = read(&path, ReadMode::Strict).unwrap();
        assert_eq!(times, (0..8).collect::<Vec<_>>());
        assert!(!report.complete && report.damaged.is_empty(), "{report:?}");
        assert_eq!(report.cut_detail.as_deref(), Some("a chunk the recorder never finished"));
    }

    #[test]
    fn a_file_cut_anywhere_yields_the_chunks_before_the_cut_and_never_fails() {
        let dir = tempfile::tempdir().unwrap();
        let whole = dir.path().join("whole.mcap");
        write(&whole, 12, 100_000, false, true);
        let bytes = std::fs::read(&whole).unwrap();
        let (all, report) = read(&whole, ReadMode::Strict).unwrap();
        assert!(report.complete && all.len() == 12, "{report:?}");
        let cut = dir.path().join("cut.mcap");
        let mut previous = 0;
        for len in (8..bytes.len()).step_by(997) {
            std::fs::File::create(&cut).unwrap().write_all(&bytes[..len]).unwrap();
            let (times, report) = read(&cut, ReadMode::Strict).unwrap();
            assert!(!report.complete && report.cut_at.is_some_and(|at| at <= len as u64), "{len}: {report:?}");
            assert_eq!(times, all[..times.len()], "{len}: in order, none skipped");
            assert!(times.len() >= previous, "{len}: a longer file never yields fewer");
            previous = times.len();
        }
        assert_eq!(previous, 12, "the file cut in its summary holds every message");
    }

    #[test]
    fn a_byte_flipped_anywhere_is_refused_or_skipped_and_never_yields_damaged_messages() {
        let dir = tempfile::tempdir().unwrap();
        let whole = dir.path().join("whole.mcap");
        write(&whole, 12, 100_000, false, true);
        let bytes = std::fs::read(&whole).unwrap();
        let flipped = dir.path().join("flipped.mcap");
        let mut refused = 0;
        for at in (8..bytes.len() - 8).step_by(7) {
            let mut damaged = bytes.clone();
            damaged[at] ^= 0x5a;
            std::fs::write(&flipped, &damaged).unwrap();
            // `read` checks every message it is handed against what was written.
            match read(&flipped, ReadMode::Strict) {
                Ok(_) => {}
                // (Reported where the file stops making sense: a flipped length shows at the
                // record it points to.)
                Err(RecordingError::Damaged { .. }) => refused += 1,
                Err(e) => panic!("{at}: {e}"),
            }
            let (times, _) = read(&flipped, ReadMode::Salvage).unwrap();
            assert!(times.windows(2).all(|w| w[0] < w[1]), "{at}: {times:?}");
        }
        assert!(refused > 0);
    }

    #[test]
    fn a_file_that_is_not_mcap_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.mcap");
        std::fs::write(&path, b"not an mcap file at all").unwrap();
        let error = RecordingReader::open(&path, ReadMode::Strict).err().unwrap().to_string();
        assert!(error.contains("x.mcap") && error.contains("not an MCAP file"), "{error}");
    }
}
