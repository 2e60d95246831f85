//! Reading MCAP logs, damaged ones included: one pass over the file in write order, a record at a
//! time, chunks unpacked and their CRCs checked, every message handed to a visitor with its
//! channel.
//!
//! Damage does not end the pass: after a record that cannot be read (a chunk whose CRC fails, a
//! length that runs past the file, an unknown opcode where a chunk should be) the pass resumes at
//! the next record the summary indexes (its chunk and metadata indexes) when the footer and
//! summary are intact, else at the next intact chunk a scan finds, and reports each gap
//! ([`LogGap`]). The summary's channels stand in for those a damaged chunk declared. Every
//! length field is checked against the record holding it before anything is allocated, so a bad
//! length is damage like any other. The file's bookkeeping (footer, summary, chunk and message
//! indexes, statistics) is checked against what the pass read ([`LogScan::bookkeeping`]). The
//! file is never held whole: memory is one chunk and what the visitor keeps. A file that is not
//! MCAP at all is an error naming the file. Nothing here panics on any input (a property test
//! feeds it corrupted files).

mod frame;
mod summary;
#[cfg(test)]
mod tests;

use frame::{Frame, Limits, RECORD_HEADER, Source, op};
use mcap::records::Record;
use std::collections::BTreeMap;
use std::path::Path;
use summary::{Problems, Seen, SeenChunk};
use thiserror::Error;

/// A log could not be read at all.
#[derive(Debug, Error)]
pub enum LogError {
    /// The file could not be opened or read.
    #[error("cannot read {path}: {source}")]
    Open {
        /// The path.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not an MCAP file (empty, or no MCAP magic at its start).
    #[error("{path} is not an MCAP file: {reason}")]
    NotMcap {
        /// The path.
        path: String,
        /// Why.
        reason: String,
    },
}

/// A channel of the log, with its schema.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogChannel {
    /// The channel id.
    pub id: u16,
    /// Its topic.
    pub topic: String,
    /// The message encoding (`cdr`, `json`, ...).
    pub message_encoding: String,
    /// The schema's name (empty when it has none).
    pub schema_name: String,
    /// The schema's encoding (`ros2msg`, `jsonschema`, ...).
    pub schema_encoding: String,
    /// The schema itself (its text, for `ros2msg` and `jsonschema`).
    pub schema_data: Vec<u8>,
}

/// One message as the visitor sees it.
#[derive(Debug, Clone, Copy)]
pub struct LogMessage<'a> {
    /// Its channel.
    pub channel: &'a LogChannel,
    /// The channel's sequence number.
    pub sequence: u32,
    /// Log time (ns).
    pub log_time_ns: u64,
    /// Publish time (ns).
    pub publish_time_ns: u64,
    /// The payload as recorded (for `cdr`, the encapsulation header comes first).
    pub data: &'a [u8],
    /// Gaps the pass went past before this message (0 before any damage): a reader that follows
    /// a node's state from message to message cannot follow it across one.
    pub gaps_before: usize,
    /// The metadata records read so far, by name (a recorder writes its own before its first
    /// message): what a reader that works while it reads needs to know of the run.
    pub metadata: &'a BTreeMap<String, BTreeMap<String, String>>,
}

/// What a pass over a log found.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LogScan {
    /// Messages delivered to the visitor.
    pub messages: u64,
    /// Messages whose channel was never declared (skipped).
    pub orphan_messages: u64,
    /// The channels, by id.
    pub channels: BTreeMap<u16, LogChannel>,
    /// Metadata records by name (a later record of the same name wins).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Bytes of the file.
    pub bytes: u64,
    /// What was wrong with the file, in one sentence: the damage and what the pass did about it
    /// (every gap), or its inconsistent bookkeeping. `None` means the file was whole and
    /// consistent, summary and end magic included.
    pub damage: Option<String>,
    /// Each stretch of the data section that could not be read, in file order.
    pub gaps: Vec<LogGap>,
    /// The file's bookkeeping that disagrees with what it holds (footer, summary offsets, chunk,
    /// message and metadata indexes, statistics), each naming the record and the field.
    pub bookkeeping: Vec<String>,
    /// How many bookkeeping problems there were (`bookkeeping` describes the first 20).
    pub bookkeeping_problems: usize,
    /// Messages per topic as the file's statistics record them (empty without statistics): what
    /// a reader of a damaged file compares what it read against.
    pub recorded_counts: BTreeMap<String, u64>,
}

/// A stretch of the data section that could not be read.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct LogGap {
    /// File offset of the record that could not be read.
    pub at_byte: u64,
    /// Why.
    pub reason: String,
    /// File offset of the intact chunk the pass resumed at (`None`: nothing intact after it).
    pub resumed_at_byte: Option<u64>,
    /// How the resumption point was found: `the summary's index` (its chunk and metadata
    /// indexes) or `scan` (the next record that is an intact chunk).
    pub resumed_by: Option<&'static str>,
    /// Log time of the last message read before the gap.
    pub from_log_time_ns: Option<u64>,
    /// Log time of the first message read after it.
    pub to_log_time_ns: Option<u64>,
    /// Messages lost in it, where the file's message indexes say.
    pub messages_lost: Option<u64>,
}

/// Reads `path` and calls `visit` for each message in the order they were written.
pub fn read_log(path: &Path, visit: impl FnMut(&LogMessage<'_>)) -> Result<LogScan, LogError> {
    read_log_with_progress(path, visit, |_, _| {})
}

/// [`read_log`], calling `progress(bytes_read, bytes_total)` every few megabytes.
pub fn read_log_with_progress(
    path: &Path,
    visit: impl FnMut(&LogMessage<'_>),
    progress: impl FnMut(u64, u64),
) -> Result<LogScan, LogError> {
    read_log_while(path, visit, progress, || true)
}

/// [`read_log_with_progress`], stopping before the next record once `keep_going` says no (a
/// reader that has what it wants, or was interrupted); the scan covers what was read.
pub fn read_log_while(
    path: &Path,
    visit: impl FnMut(&LogMessage<'_>),
    progress: impl FnMut(u64, u64),
    keep_going: impl FnMut() -> bool,
) -> Result<LogScan, LogError> {
    let shown = path.display().to_string();
    let file = std::fs::File::open(path).map_err(|source| LogError::Open {
        path: shown.clone(),
        source,
    })?;
    read_source(&file, &shown, visit, progress, keep_going)
}

/// [`read_log`] over bytes already in memory; `name` names them in errors.
pub fn read_log_bytes(
    bytes: &[u8],
    name: &str,
    visit: impl FnMut(&LogMessage<'_>),
) -> Result<LogScan, LogError> {
    read_source(bytes, name, visit, |_, _| {}, || true)
}

/// How often progress is reported (bytes).
const PROGRESS_STEP: u64 = 4 << 20;

fn read_source<S: Source + ?Sized>(
    src: &S,
    name: &str,
    mut visit: impl FnMut(&LogMessage<'_>),
    mut progress: impl FnMut(u64, u64),
    mut keep_going: impl FnMut() -> bool,
) -> Result<LogScan, LogError> {
    let not_mcap = |reason: &str| LogError::NotMcap {
        path: name.to_owned(),
        reason: reason.to_owned(),
    };
    let len = src.len();
    if len == 0 {
        return Err(not_mcap("the file is empty"));
    }
    let mut magic = [0u8; 8];
    if len < 8 || src.read_at(0, &mut magic).is_err() || magic != MAGIC {
        return Err(not_mcap("it does not start with the MCAP magic bytes"));
    }
    let limits = Limits::for_file(len);
    let summary = summary::read(src, len, limits);
    // The summary's channels stand in for those of a damaged chunk (the data section's own
    // records, read in order, win).
    let channels = summary
        .channels
        .iter()
        .map(|c| (c.id, log_channel(c.clone(), &summary.schemas)))
        .collect();
    let matched = vec![false; summary.chunk_indexes.len()];
    let mut pass = Pass {
        src,
        len,
        limits,
        summary,
        scan: LogScan {
            bytes: len,
            channels,
            ..LogScan::default()
        },
        schemas: BTreeMap::new(),
        seen: Seen::default(),
        open_chunk: None,
        matched,
        problems: Problems::default(),
        body: Vec::new(),
        unpacked: Vec::new(),
        last_chunk: Vec::new(),
        after_chunk: false,
        open_gap: None,
        last_log_time: None,
        data_end_at: None,
        seen_channels: Default::default(),
        data_crc: crc32fast::Hasher::new_with_initial(crc32fast::hash(&MAGIC)),
        data_end_crc: None,
    };
    let mut pos = MAGIC.len() as u64;
    let mut reported = 0;
    while keep_going() {
        if pos / PROGRESS_STEP != reported {
            reported = pos / PROGRESS_STEP;
            progress(pos.min(len), len);
        }
        let step = frame::frame_at(src, pos, len, limits)
            .and_then(|frame| pass.record(frame, &mut visit).map(|end| (frame, end)));
        match step {
            Ok((frame, false)) => pos = frame.end(),
            Ok((frame, true)) => {
                pass.data_end_at = Some(frame.end());
                break;
            }
            Err(reason) => match pass.damaged(pos, reason) {
                Some(next) => pos = next,
                None => break,
            },
        }
    }
    progress(len, len);
    Ok(pass.finish())
}

/// One pass over the data section.
struct Pass<'s, S: Source + ?Sized> {
    src: &'s S,
    len: u64,
    limits: Limits,
    summary: summary::Summary,
    scan: LogScan,
    /// Schema id -> (name, encoding, data).
    schemas: BTreeMap<u16, (String, String, Vec<u8>)>,
    seen: Seen,
    /// The chunk just read, until the records after it (its message indexes) have been: then
    /// it is compared with its chunk index and forgotten.
    open_chunk: Option<SeenChunk>,
    /// Per chunk index (in the summary's order by offset): its chunk was read.
    matched: Vec<bool>,
    problems: Problems,
    /// The record being read, and a chunk's records unpacked: reused.
    body: Vec<u8>,
    unpacked: Vec<u8>,
    /// The last chunk's messages: (offset in the chunk, channel, log time), for its message
    /// indexes, which follow it.
    last_chunk: Vec<(u64, u16, u64)>,
    /// Whether only message indexes came since the last chunk.
    after_chunk: bool,
    /// A gap waiting for the log time of the first message after it.
    open_gap: Option<usize>,
    last_log_time: Option<u64>,
    /// Offset just past the data end record.
    data_end_at: Option<u64>,
    /// CRC32 of the data section so far, and what its data end record says.
    data_crc: crc32fast::Hasher,
    data_end_crc: Option<(u32, u32)>,
    /// Channel ids declared in the data section.
    seen_channels: std::collections::BTreeSet<u16>,
}

/// A channel with its schema.
fn log_channel(
    c: mcap::records::Channel,
    schemas: &BTreeMap<u16, (String, String, Vec<u8>)>,
) -> LogChannel {
    let (schema_name, schema_encoding, schema_data) =
        schemas.get(&c.schema_id).cloned().unwrap_or_default();
    LogChannel {
        id: c.id,
        topic: c.topic,
        message_encoding: c.message_encoding,
        schema_name,
        schema_encoding,
        schema_data,
    }
}

impl<S: Source + ?Sized> Pass<'_, S> {
    /// Takes one record of the data section; `Ok(true)` at the data end record, `Err` when it
    /// cannot be read.
    fn record(
        &mut self,
        frame: Frame,
        visit: &mut impl FnMut(&LogMessage<'_>),
    ) -> Result<bool, String> {
        let at = frame.offset;
        if !(op::HEADER..=op::DATA_END).contains(&frame.opcode) {
            // The spec lets readers skip unknown records; in the data section that would hide a
            // chunk whose opcode byte was damaged (the property test found one).
            return Err(format!(
                "a record of unknown opcode 0x{:02x} at byte {at} (the file is damaged or from a \
                 newer MCAP writer)",
                frame.opcode
            ));
        }
        if frame.opcode != op::MESSAGE_INDEX {
            self.close_chunk();
        }
        self.body.resize(frame.len as usize, 0);
        self.src
            .read_at(at + RECORD_HEADER, &mut self.body)
            .map_err(|e| format!("cannot read the record at byte {at}: {e}"))?;
        let body = std::mem::take(&mut self.body);
        // The data section's CRC covers every byte before the data end record (the mcap crate's
        // writer), or up to its CRC field (the spec read literally): either is accepted.
        let mut head = [0u8; 9];
        head[0] = frame.opcode;
        head[1..].copy_from_slice(&frame.len.to_le_bytes());
        if frame.opcode == op::DATA_END {
            let mut crc = [0u8; 4];
            crc.copy_from_slice(body.get(..4).unwrap_or(&[0; 4]));
            let before = self.data_crc.clone().finalize();
            self.data_crc.update(&head);
            self.data_end_crc = Some((u32::from_le_bytes(crc), before));
        } else {
            self.data_crc.update(&head);
            self.data_crc.update(&body);
        }
        let result = match frame.opcode {
            op::CHUNK => self.chunk(frame, &body, visit),
            op::MESSAGE_INDEX => self.message_index(frame, &body),
            op::DATA_END => Ok(()),
            op::FOOTER => Err(format!(
                "a footer at byte {at} before any data end record (the data section is not closed)"
            )),
            _ => summary::parse(&frame, &body).map(|r| self.take(frame, r, visit)),
        };
        self.body = body;
        if frame.opcode != op::MESSAGE_INDEX {
            self.after_chunk = frame.opcode == op::CHUNK && result.is_ok();
        }
        result.map(|()| frame.opcode == op::DATA_END)
    }

    /// A chunk: unpacked and CRC-checked whole before any of its messages is delivered.
    fn chunk(
        &mut self,
        frame: Frame,
        body: &[u8],
        visit: &mut impl FnMut(&LogMessage<'_>),
    ) -> Result<(), String> {
        let at = frame.offset;
        let (header, stored) =
            frame::chunk_header(body).map_err(|e| format!("{e} at byte {at}"))?;
        let mut unpacked = std::mem::take(&mut self.unpacked);
        let checked = frame::unpack(&header, stored, self.limits, &mut unpacked)
            .and_then(|()| frame::inner_records(&unpacked).try_for_each(|r| r.map(|_| ())));
        if let Err(e) = checked {
            self.unpacked = unpacked;
            return Err(format!("{e} (the chunk at byte {at})"));
        }
        self.last_chunk.clear();
        let mut result = Ok(());
        for (offset, opcode, record) in frame::inner_records(&unpacked).flatten() {
            let inner = Frame {
                opcode,
                offset: at,
                len: record.len() as u64,
            };
            let step = match opcode {
                op::MESSAGE => frame::message(record).map(|m| {
                    self.last_chunk.push((offset, m.channel_id, m.log_time));
                    self.deliver(&m, visit);
                }),
                op::SCHEMA | op::CHANNEL | op::METADATA => {
                    summary::parse(&inner, record).map(|r| self.take(inner, r, visit))
                }
                // Nothing else belongs in a chunk; a CRC-checked one is skipped as the spec says.
                _ => Ok(()),
            };
            if let Err(e) = step {
                result = Err(format!("{e} (inside the chunk at byte {at})"));
                break;
            }
        }
        self.unpacked = unpacked;
        self.seen.chunks += 1;
        self.open_chunk = Some(SeenChunk {
            frame,
            header,
            message_indexes: Vec::new(),
        });
        result
    }

    /// The chunk read last, with the message indexes after it, against its chunk index.
    fn close_chunk(&mut self) {
        let Some(chunk) = self.open_chunk.take() else {
            return;
        };
        let at = chunk.frame.offset;
        let first = self
            .summary
            .chunk_indexes
            .partition_point(|c| c.offset < at);
        let end = self.summary.footer_offset.unwrap_or(self.len);
        for k in first..self.summary.chunk_indexes.len() {
            let c = self.summary.chunk_indexes[k];
            if c.offset != at {
                break;
            }
            self.matched[k] = true;
            match summary::chunk_index_at(self.src, c.record_at, end, self.limits) {
                Ok(ci) => summary::compare_chunk(c.number, &ci, &chunk, &mut self.problems),
                Err(e) => self.problems.push(format!("ChunkIndex {}: {e}", c.number)),
            }
        }
    }

    /// A message index: checked against the chunk before it.
    fn message_index(&mut self, frame: Frame, body: &[u8]) -> Result<(), String> {
        let at = frame.offset;
        let Record::MessageIndex(index) = summary::parse(&frame, body)? else {
            return Ok(());
        };
        let chunk = match self.open_chunk.as_mut() {
            Some(c) if self.after_chunk => c,
            _ => {
                self.problems.push(format!(
                    "MessageIndex at byte {at} (channel {}): no chunk before it",
                    index.channel_id
                ));
                return Ok(());
            }
        };
        chunk
            .message_indexes
            .push((at, index.channel_id, frame.len + RECORD_HEADER));
        let chunk_at = chunk.frame.offset;
        let channel = index.channel_id;
        let of_channel = self.last_chunk.iter().filter(|m| m.1 == channel).count();
        if index.records.len() != of_channel {
            self.problems.push(format!(
                "MessageIndex at byte {at} (channel {channel}): {} entries, the chunk at byte \
                 {chunk_at} holds {of_channel} messages of channel {channel}",
                index.records.len()
            ));
        }
        for (i, e) in index.records.iter().enumerate() {
            let points = self
                .last_chunk
                .binary_search_by_key(&e.offset, |m| m.0)
                .ok()
                .map(|k| self.last_chunk[k]);
            if points.is_none_or(|(_, c, t)| c != channel || t != e.log_time) {
                self.problems.push(format!(
                    "MessageIndex at byte {at} (channel {channel}): entry {i} (log_time {}, offset \
                     {}) is not a message of channel {channel} at that log time in the chunk at \
                     byte {chunk_at}",
                    e.log_time, e.offset
                ));
                break;
            }
        }
        Ok(())
    }

    /// Hands one message to the visitor.
    fn deliver(&mut self, m: &frame::MessageFields<'_>, visit: &mut impl FnMut(&LogMessage<'_>)) {
        let Some(channel) = self.scan.channels.get(&m.channel_id) else {
            self.scan.orphan_messages += 1;
            return;
        };
        visit(&LogMessage {
            channel,
            sequence: m.sequence,
            log_time_ns: m.log_time,
            publish_time_ns: m.publish_time,
            data: m.data,
            gaps_before: self.scan.gaps.len(),
            metadata: &self.scan.metadata,
        });
        self.scan.messages += 1;
        *self.seen.per_channel.entry(m.channel_id).or_default() += 1;
        let t = m.log_time;
        self.seen.log_time = Some(
            self.seen
                .log_time
                .map_or((t, t), |(a, b)| (a.min(t), b.max(t))),
        );
        self.last_log_time = Some(t);
        if let Some(g) = self.open_gap.take() {
            self.scan.gaps[g].to_log_time_ns = Some(t);
        }
    }

    /// Takes one parsed record outside a chunk's messages.
    fn take(&mut self, frame: Frame, record: Record<'_>, visit: &mut impl FnMut(&LogMessage<'_>)) {
        match record {
            Record::Schema { header, data } => {
                self.schemas
                    .insert(header.id, (header.name, header.encoding, data.into_owned()));
            }
            Record::Channel(c) => {
                self.seen_channels.insert(c.id);
                let channel = log_channel(c, &self.schemas);
                self.scan.channels.insert(channel.id, channel);
            }
            Record::Message { header, data } => self.deliver(
                &frame::MessageFields {
                    channel_id: header.channel_id,
                    sequence: header.sequence,
                    log_time: header.log_time,
                    publish_time: header.publish_time,
                    data: &data,
                },
                visit,
            ),
            Record::Metadata(m) => {
                self.seen
                    .metadata
                    .insert(frame.offset, (m.name.clone(), frame.len + RECORD_HEADER));
                self.scan.metadata.insert(m.name, m.metadata);
            }
            Record::Attachment { .. } => self.seen.attachments += 1,
            _ => {}
        }
    }

    /// Records the gap that starts with the record at `at` and returns where the pass resumes:
    /// the next chunk the summary's index knows, else the next intact chunk a scan finds.
    fn damaged(&mut self, at: u64, reason: String) -> Option<u64> {
        self.close_chunk();
        let reason = if at >= self.len {
            format!(
                "the file ends at byte {} without a data end record (it is cut short)",
                self.len
            )
        } else {
            reason
        };
        // Every record the summary indexes (chunks, metadata) starts where a pass can resume.
        let indexed = self
            .summary
            .chunk_indexes
            .iter()
            .map(|c| c.offset)
            .chain(self.summary.metadata_indexes.iter().map(|m| m.offset))
            .filter(|o| *o > at && *o < self.len)
            .min();
        let (next, by) = match indexed {
            Some(o) => (Some(o), Some("the summary's index")),
            None => {
                let mut scratch = std::mem::take(&mut self.unpacked);
                let found =
                    frame::next_chunk(self.src, at + 1, self.len, self.limits, &mut scratch);
                self.unpacked = scratch;
                (found, found.map(|_| "scan"))
            }
        };
        let lost = self.messages_indexed(at, next.unwrap_or(u64::MAX));
        self.scan.gaps.push(LogGap {
            at_byte: at,
            reason,
            resumed_at_byte: next,
            resumed_by: by,
            from_log_time_ns: self.last_log_time,
            to_log_time_ns: None,
            messages_lost: lost,
        });
        self.open_gap = next.map(|_| self.scan.gaps.len() - 1);
        self.after_chunk = false;
        next
    }

    /// Messages of the chunks starting in `[from, to)`, from their message indexes; `None`
    /// when the summary has no chunk index or a message index cannot be read.
    fn messages_indexed(&self, from: u64, to: u64) -> Option<u64> {
        if self.summary.chunk_indexes.is_empty() {
            return None;
        }
        let mut total = 0;
        for c in &self.summary.chunk_indexes {
            if !(from..to).contains(&c.offset) {
                continue;
            }
            let start = c.offset.checked_add(c.chunk_length)?;
            let end = start.checked_add(c.message_index_length)?.min(self.len);
            let mut at = start;
            while at < end {
                let f = frame::frame_at(self.src, at, end, self.limits).ok()?;
                if f.opcode != op::MESSAGE_INDEX || f.len < 6 {
                    return None;
                }
                let mut n = [0u8; 4];
                self.src.read_at(at + RECORD_HEADER + 2, &mut n).ok()?;
                total += u64::from(u32::from_le_bytes(n)) / 16;
                at = f.end();
            }
        }
        Some(total)
    }

    /// The scan, with the bookkeeping compared and the damage described.
    fn finish(mut self) -> LogScan {
        self.close_chunk();
        self.seen.schemas = self.schemas.len() as u64;
        self.seen.channels = self.seen_channels.len() as u64;
        let mut problems = std::mem::take(&mut self.summary.problems);
        let pass = std::mem::take(&mut self.problems);
        problems.count += pass.count - pass.described.len();
        for p in pass.described {
            problems.push(p);
        }
        let crc = self.data_crc.clone().finalize();
        match self.data_end_crc {
            Some((stated, before))
                if stated != 0
                    && stated != crc
                    && stated != before
                    && self.scan.gaps.is_empty() =>
            {
                problems.push(format!(
                    "DataEnd: data_section_crc 0x{stated:08x}, the data section's CRC is \
                     0x{before:08x}"
                ));
            }
            _ => {}
        }
        if let Some(end) = self.data_end_at {
            let s = &self.summary;
            match s.footer_offset {
                None => problems.push(format!(
                    "Footer: none (the file ends at byte {} without a footer and end magic)",
                    self.len
                )),
                Some(_) if s.summary_start != 0 && s.summary_start != end => {
                    problems.push(format!(
                        "Footer: summary_start {}, the data section ends at byte {end}",
                        s.summary_start
                    ));
                }
                Some(_) => {}
            }
        }
        let damaged: Vec<u64> = self.scan.gaps.iter().map(|g| g.at_byte).collect();
        summary::compare(
            &self.summary,
            &self.seen,
            &self.matched,
            &damaged,
            &mut problems,
        );
        if let Some(st) = &self.summary.statistics {
            for (id, n) in &st.channel_message_counts {
                let topic = self
                    .summary
                    .topics
                    .get(id)
                    .or_else(|| self.scan.channels.get(id).map(|c| &c.topic));
                if let Some(topic) = topic {
                    *self.scan.recorded_counts.entry(topic.clone()).or_default() += n;
                }
            }
        }
        let mut scan = self.scan;
        scan.bookkeeping_problems = problems.count;
        scan.bookkeeping = problems.described;
        scan.damage = describe(&scan);
        scan
    }
}

impl LogGap {
    /// Where, why, where the pass resumed, and what was lost, in one line.
    pub fn describe(&self) -> String {
        let time = |t: Option<u64>| t.map_or("-".to_owned(), |t| t.to_string());
        let after = match (self.resumed_at_byte, self.resumed_by) {
            (Some(b), Some(by)) => format!("read resumed at byte {b} (found by {by})"),
            _ => "nothing intact after it".to_owned(),
        };
        let lost = self
            .messages_lost
            .map_or("messages lost: unknown".to_owned(), |n| {
                format!("{n} messages lost")
            });
        format!(
            "at byte {}: {}; {after}, {lost}, log time {} to {} ns",
            self.at_byte,
            self.reason,
            time(self.from_log_time_ns),
            time(self.to_log_time_ns)
        )
    }
}

/// One sentence for [`LogScan::damage`].
fn describe(scan: &LogScan) -> Option<String> {
    let gap = LogGap::describe;
    match scan.gaps.as_slice() {
        [] if scan.bookkeeping_problems == 0 => None,
        [] => Some(format!(
            "the file's bookkeeping is inconsistent ({} problems; the first: {}); every message \
             was read",
            scan.bookkeeping_problems,
            scan.bookkeeping.first().map_or("", String::as_str)
        )),
        [only] => Some(format!(
            "the file is damaged {}; {} messages read",
            gap(only),
            scan.messages
        )),
        gaps => Some(format!(
            "the file is damaged in {} places, the first {}; {} messages read",
            gaps.len(),
            gap(&gaps[0]),
            scan.messages
        )),
    }
}

/// The MCAP magic bytes.
const MAGIC: [u8; 8] = [0x89, b'M', b'C', b'A', b'P', 0x30, b'\r', b'\n'];
