//! The file's own bookkeeping, in the spirit of `mcap doctor`: the footer's offsets and CRC, the
//! summary section's records, each chunk index against its chunk as the pass reads it, and after
//! the pass the message indexes, metadata indexes and the statistics against what the data
//! section holds. Every inconsistency names the record and the field.
//!
//! What is kept of the summary per chunk is a few words ([`IndexedChunk`]); the chunk index
//! record itself is read again when its chunk has been read, so a reader's memory does not grow
//! with the file by more than that.

use super::frame::{Frame, Limits, RECORD_HEADER, Source, check_lengths, frame_at, op};
use mcap::records::{ChunkIndex, MetadataIndex, Record, Statistics};
use std::collections::BTreeMap;

/// At most this many inconsistencies are described; the rest are counted.
const MAX_PROBLEMS: usize = 20;

/// What the summary section says, and what was wrong with it.
#[derive(Debug, Default)]
pub struct Summary {
    /// Chunk indexes, by chunk offset.
    pub chunk_indexes: Vec<IndexedChunk>,
    /// The statistics record.
    pub statistics: Option<Statistics>,
    /// Metadata indexes.
    pub metadata_indexes: Vec<MetadataIndex>,
    /// The summary's channels: id -> topic.
    pub topics: BTreeMap<u16, String>,
    /// The summary's channels as records, and its schemas (id -> name, encoding, data): what a
    /// pass falls back on when the chunk that declared them is damaged.
    pub channels: Vec<mcap::records::Channel>,
    /// See `channels`.
    pub schemas: BTreeMap<u16, (String, String, Vec<u8>)>,
    /// Where the summary section starts (0: the file has none, or no footer was read).
    pub summary_start: u64,
    /// Where the footer record starts (`None`: no footer, the file is cut or its end damaged).
    pub footer_offset: Option<u64>,
    /// Inconsistencies found.
    pub problems: Problems,
}

/// What a pass keeps of a chunk index record: where its chunk and the record are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IndexedChunk {
    /// Its chunk's offset (`chunk_start_offset`).
    pub offset: u64,
    /// `chunk_length`.
    pub chunk_length: u64,
    /// `message_index_length`.
    pub message_index_length: u64,
    /// Where the record is in the summary section.
    pub record_at: u64,
    /// Its place among the summary's chunk indexes (the `i` of `ChunkIndex i`).
    pub number: u32,
}

/// A bounded list of inconsistencies.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct Problems {
    /// The first [`MAX_PROBLEMS`].
    pub described: Vec<String>,
    /// All of them.
    pub count: usize,
}

impl Problems {
    /// Adds one.
    pub fn push(&mut self, problem: String) {
        self.count += 1;
        if self.described.len() < MAX_PROBLEMS {
            self.described.push(problem);
        }
    }
}

/// Footer record: opcode, length, summary_start, summary_offset_start, summary_crc; then magic.
const FOOTER_RECORD: u64 = RECORD_HEADER + 20;

/// Reads the footer and the summary section it points at.
pub fn read<S: Source + ?Sized>(src: &S, len: u64, limits: Limits) -> Summary {
    let mut s = Summary::default();
    if len < 8 + FOOTER_RECORD + 8 {
        return s;
    }
    let footer_offset = len - 8 - FOOTER_RECORD;
    let mut tail = [0u8; (FOOTER_RECORD + 8) as usize];
    if src.read_at(footer_offset, &mut tail).is_err()
        || tail[29..] != super::MAGIC
        || tail[0] != op::FOOTER
        || tail[1..9] != 20u64.to_le_bytes()
    {
        // No footer: the pass says the file is cut or damaged at its end.
        return s;
    }
    s.footer_offset = Some(footer_offset);
    let word = |at: usize| {
        let mut b = [0u8; 8];
        b.copy_from_slice(&tail[at..at + 8]);
        u64::from_le_bytes(b)
    };
    let summary_start = word(9);
    let summary_offset_start = word(17);
    let summary_crc = u32::from_le_bytes([tail[25], tail[26], tail[27], tail[28]]);
    if summary_start == 0 {
        if summary_offset_start != 0 {
            s.problems.push(format!(
                "Footer: summary_offset_start {summary_offset_start} with summary_start 0"
            ));
        }
        return s;
    }
    if !(8..=footer_offset).contains(&summary_start) {
        s.problems.push(format!(
            "Footer: summary_start {summary_start} is outside the file's summary region [8, \
             {footer_offset}] (the footer is at byte {footer_offset} of {len})"
        ));
        return s;
    }
    let group_end = if summary_offset_start == 0 {
        footer_offset
    } else if (summary_start..=footer_offset).contains(&summary_offset_start) {
        summary_offset_start
    } else {
        s.problems.push(format!(
            "Footer: summary_offset_start {summary_offset_start} is outside [{summary_start}, \
             {footer_offset}]"
        ));
        footer_offset
    };
    if summary_crc != 0 {
        // The CRC covers the summary section and the footer up to its CRC field.
        match crc_of(src, summary_start, footer_offset + RECORD_HEADER + 16) {
            Some(crc) if crc != summary_crc => s.problems.push(format!(
                "Footer: summary_crc 0x{summary_crc:08x}, the summary section's CRC is 0x{crc:08x}"
            )),
            _ => {}
        }
    }
    s.summary_start = summary_start;
    read_records(src, &mut s, summary_start, group_end, footer_offset, limits);
    s
}

/// CRC32 of `[from, to)`, read in windows.
fn crc_of<S: Source + ?Sized>(src: &S, from: u64, to: u64) -> Option<u32> {
    let mut h = crc32fast::Hasher::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut at = from;
    while at < to {
        let n = (to - at).min(buf.len() as u64) as usize;
        src.read_at(at, &mut buf[..n]).ok()?;
        h.update(&buf[..n]);
        at += n as u64;
    }
    Some(h.finalize())
}

/// The summary's records in `[from, groups_end)`, then the summary offsets up to the footer.
fn read_records<S: Source + ?Sized>(
    src: &S,
    s: &mut Summary,
    from: u64,
    groups_end: u64,
    footer: u64,
    limits: Limits,
) {
    let mut at = from;
    let mut body = Vec::new();
    // Where each group of records of one opcode starts: what a SummaryOffset may point at.
    let mut groups: BTreeMap<u64, u8> = BTreeMap::new();
    let mut last_opcode = None;
    let mut offsets = Vec::new();
    while at < footer {
        let frame = match frame_at(src, at, footer, limits) {
            Ok(f) => f,
            Err(e) => {
                s.problems.push(format!("summary section: {e}"));
                return;
            }
        };
        body.resize(frame.len as usize, 0);
        if src.read_at(at + RECORD_HEADER, &mut body).is_err() {
            s.problems
                .push(format!("summary section: cannot read byte {at}"));
            return;
        }
        if last_opcode != Some(frame.opcode) {
            groups.insert(frame.offset, frame.opcode);
            last_opcode = Some(frame.opcode);
        }
        match parse(&frame, &body) {
            Ok(Record::ChunkIndex(c)) => s.chunk_indexes.push(IndexedChunk {
                offset: c.chunk_start_offset,
                chunk_length: c.chunk_length,
                message_index_length: c.message_index_length,
                record_at: frame.offset,
                number: s.chunk_indexes.len() as u32,
            }),
            Ok(Record::Statistics(st)) => s.statistics = Some(st),
            Ok(Record::MetadataIndex(m)) => s.metadata_indexes.push(m),
            Ok(Record::Channel(c)) => {
                s.topics.insert(c.id, c.topic.clone());
                s.channels.push(c);
            }
            Ok(Record::Schema { header, data }) => {
                s.schemas
                    .insert(header.id, (header.name, header.encoding, data.into_owned()));
            }
            Ok(Record::SummaryOffset(o)) => {
                if frame.offset < groups_end {
                    s.problems.push(format!(
                        "summary section: a SummaryOffset at byte {at}, before summary_offset_start \
                         {groups_end}"
                    ));
                }
                offsets.push((at, o));
            }
            Ok(_) => {}
            Err(e) => s.problems.push(format!("summary section, byte {at}: {e}")),
        }
        at = frame.end();
    }
    s.chunk_indexes.sort_by_key(|c| (c.offset, c.number));
    for (at, o) in offsets {
        // An empty group (some writers index one) points at nothing.
        let first = groups.get(&o.group_start);
        if o.group_length == 0 {
            continue;
        }
        if first.is_none_or(|opcode| *opcode != o.group_opcode)
            || o.group_start.saturating_add(o.group_length) > groups_end
        {
            s.problems.push(format!(
                "SummaryOffset at byte {at}: group of opcode 0x{:02x} at {} ({} bytes) is not a \
                 group of such records in the summary section",
                o.group_opcode, o.group_start, o.group_length
            ));
        }
    }
}

/// A record parsed once its lengths are known to fit.
pub fn parse<'a>(frame: &Frame, body: &'a [u8]) -> Result<Record<'a>, String> {
    check_lengths(frame.opcode, body)?;
    mcap::parse_record(frame.opcode, body).map_err(|e| {
        format!(
            "the record of opcode 0x{:02x} at byte {} does not parse: {e}",
            frame.opcode, frame.offset
        )
    })
}

/// A chunk as the data section holds it.
#[derive(Debug, Clone)]
pub struct SeenChunk {
    /// Its frame.
    pub frame: Frame,
    /// Its header.
    pub header: super::frame::ChunkHeader,
    /// Message index records after it: (file offset, channel, total record length).
    pub message_indexes: Vec<(u64, u16, u64)>,
}

/// What the data section held, for the comparison with the summary.
#[derive(Debug, Default)]
pub struct Seen {
    /// Chunks read.
    pub chunks: u64,
    /// Messages read, per channel.
    pub per_channel: BTreeMap<u16, u64>,
    /// Earliest and latest log time.
    pub log_time: Option<(u64, u64)>,
    /// Schema, channel, metadata and attachment records.
    pub schemas: u64,
    /// Channel records.
    pub channels: u64,
    /// Metadata records: offset -> (name, total length).
    pub metadata: BTreeMap<u64, (String, u64)>,
    /// Attachment records.
    pub attachments: u64,
}

/// Compares the summary with the data section, once it has been read; `matched` says which
/// chunk index (in `s.chunk_indexes`' order) had its chunk read, `damaged` where the gaps are.
/// Counts are compared only when the data section was whole.
pub fn compare(
    s: &Summary,
    seen: &Seen,
    matched: &[bool],
    damaged: &[u64],
    problems: &mut Problems,
) {
    for (c, _) in s.chunk_indexes.iter().zip(matched).filter(|(_, m)| !**m) {
        // A damaged chunk is a gap, not a problem.
        if !damaged.contains(&c.offset) {
            problems.push(format!(
                "ChunkIndex {}: chunk_start_offset {} is not where a chunk of the data section starts",
                c.number, c.offset
            ));
        }
    }
    for (i, m) in s.metadata_indexes.iter().enumerate() {
        match seen.metadata.get(&m.offset) {
            Some((name, length)) if *name == m.name && *length == m.length => {}
            _ => problems.push(format!(
                "MetadataIndex {i} ({:?}): offset {} length {} is not that Metadata record",
                m.name, m.offset, m.length
            )),
        }
    }
    if let Some(st) = &s.statistics
        && damaged.is_empty()
    {
        compare_statistics(s, st, seen, problems);
    }
}

/// The chunk index record at `record_at`, read again.
pub fn chunk_index_at<S: Source + ?Sized>(
    src: &S,
    record_at: u64,
    end: u64,
    limits: Limits,
) -> Result<ChunkIndex, String> {
    let frame = frame_at(src, record_at, end, limits)?;
    let mut body = vec![0u8; frame.len as usize];
    src.read_at(record_at + RECORD_HEADER, &mut body)
        .map_err(|e| format!("cannot read byte {record_at}: {e}"))?;
    match parse(&frame, &body)? {
        Record::ChunkIndex(c) => Ok(c),
        _ => Err(format!(
            "the record at byte {record_at} is no longer a chunk index"
        )),
    }
}

/// Chunk index `i` against the chunk it indexes, as the pass read it.
pub fn compare_chunk(i: u32, ci: &ChunkIndex, c: &SeenChunk, problems: &mut Problems) {
    let at = ci.chunk_start_offset;
    let h = &c.header;
    let fields = [
        ("chunk_length", ci.chunk_length, c.frame.len + RECORD_HEADER),
        (
            "message_start_time",
            ci.message_start_time,
            h.message_start_time,
        ),
        ("message_end_time", ci.message_end_time, h.message_end_time),
        ("compressed_size", ci.compressed_size, h.compressed_size),
        (
            "uncompressed_size",
            ci.uncompressed_size,
            h.uncompressed_size,
        ),
        (
            "message_index_length",
            ci.message_index_length,
            c.message_indexes.iter().map(|m| m.2).sum(),
        ),
    ];
    for (field, index, chunk) in fields {
        if index != chunk {
            problems.push(format!(
                "ChunkIndex {i} (chunk at byte {at}): {field} {index}, the chunk's is {chunk}"
            ));
        }
    }
    if ci.compression != h.compression {
        problems.push(format!(
            "ChunkIndex {i} (chunk at byte {at}): compression {:?}, the chunk's is {:?}",
            ci.compression, h.compression
        ));
    }
    for (channel, offset) in &ci.message_index_offsets {
        if !c
            .message_indexes
            .iter()
            .any(|(o, ch, _)| o == offset && ch == channel)
        {
            problems.push(format!(
                "ChunkIndex {i} (chunk at byte {at}): message_index_offsets[{channel}] = \
                 {offset} is not a MessageIndex record of channel {channel} after the chunk"
            ));
        }
    }
}

/// The statistics' counts and times against what a whole data section held.
fn compare_statistics(s: &Summary, st: &Statistics, seen: &Seen, problems: &mut Problems) {
    if !s.chunk_indexes.is_empty() && s.chunk_indexes.len() as u64 != seen.chunks {
        problems.push(format!(
            "summary section: {} ChunkIndex records for {} chunks",
            s.chunk_indexes.len(),
            seen.chunks
        ));
    }
    let messages: u64 = seen.per_channel.values().sum();
    let counts = [
        ("message_count", st.message_count, messages),
        ("schema_count", u64::from(st.schema_count), seen.schemas),
        ("channel_count", u64::from(st.channel_count), seen.channels),
        ("chunk_count", u64::from(st.chunk_count), seen.chunks),
        (
            "metadata_count",
            u64::from(st.metadata_count),
            seen.metadata.len() as u64,
        ),
        (
            "attachment_count",
            u64::from(st.attachment_count),
            seen.attachments,
        ),
    ];
    for (field, stated, read) in counts {
        if stated != read {
            problems.push(format!(
                "Statistics: {field} {stated}, the file holds {read}"
            ));
        }
    }
    if let Some((first, last)) = seen.log_time {
        for (field, stated, read) in [
            ("message_start_time", st.message_start_time, first),
            ("message_end_time", st.message_end_time, last),
        ] {
            if stated != read {
                problems.push(format!(
                    "Statistics: {field} {stated}, the messages' is {read}"
                ));
            }
        }
    }
    if !st.channel_message_counts.is_empty() {
        let channels: std::collections::BTreeSet<&u16> = st
            .channel_message_counts
            .keys()
            .chain(seen.per_channel.keys())
            .collect();
        for channel in channels {
            let stated = st.channel_message_counts.get(channel).copied().unwrap_or(0);
            let read = seen.per_channel.get(channel).copied().unwrap_or(0);
            if stated != read {
                problems.push(format!(
                    "Statistics: channel_message_counts[{channel}] {stated}, the file holds {read}"
                ));
            }
        }
    }
}
