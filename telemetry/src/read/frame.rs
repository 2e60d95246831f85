//! The MCAP file at the level of its records: where each starts and how long it is, each length
//! field checked against what holds it before anything is allocated, chunks unpacked and their
//! CRCs checked, and the next intact chunk found after damage.
//!
//! The file is read through [`Source`] a record at a time, never as a whole: what is held is one
//! record (a chunk is at most [`Limits::record`] compressed and as much unpacked).

use std::io::Read;

/// Record opcodes of the MCAP spec.
pub mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const MESSAGE_INDEX: u8 = 0x07;
    pub const CHUNK_INDEX: u8 = 0x08;
    pub const ATTACHMENT: u8 = 0x09;
    pub const ATTACHMENT_INDEX: u8 = 0x0A;
    pub const STATISTICS: u8 = 0x0B;
    pub const METADATA: u8 = 0x0C;
    pub const METADATA_INDEX: u8 = 0x0D;
    pub const DATA_END: u8 = 0x0F;
}

/// Opcode and length prefix of every record.
pub const RECORD_HEADER: u64 = 9;

/// Where the bytes come from: a file read at offsets, or bytes already in memory.
pub trait Source {
    /// Length in bytes.
    fn len(&self) -> u64;
    /// Fills `buf` from `offset`; an error past the end or on I/O.
    fn read_at(&self, offset: u64, buf: &mut [u8]) -> std::io::Result<()>;
}

impl Source for std::fs::File {
    fn len(&self) -> u64 {
        self.metadata().map_or(0, |m| m.len())
    }
    fn read_at(&self, offset: u64, buf: &mut [u8]) -> std::io::Result<()> {
        std::os::unix::fs::FileExt::read_exact_at(self, buf, offset)
    }
}

impl Source for [u8] {
    fn len(&self) -> u64 {
        <[u8]>::len(self) as u64
    }
    fn read_at(&self, offset: u64, buf: &mut [u8]) -> std::io::Result<()> {
        let start = usize::try_from(offset).unwrap_or(usize::MAX);
        match self.get(start..).and_then(|s| s.get(..buf.len())) {
            Some(s) => {
                buf.copy_from_slice(s);
                Ok(())
            }
            None => Err(std::io::ErrorKind::UnexpectedEof.into()),
        }
    }
}

/// How large a record may be: no record, and no unpacked chunk, exceeds `record` bytes.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Bytes.
    pub record: u64,
}

impl Limits {
    /// 32 times the file, 16 MiB at least, 256 MiB at most: a chunk of our recorder is 768 KiB.
    pub fn for_file(bytes: u64) -> Self {
        Self {
            record: bytes.saturating_mul(32).clamp(16 << 20, 256 << 20),
        }
    }
}

/// One record's place in the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    /// Its opcode.
    pub opcode: u8,
    /// File offset of its opcode byte.
    pub offset: u64,
    /// Length of its body.
    pub len: u64,
}

impl Frame {
    /// File offset just past it.
    pub fn end(&self) -> u64 {
        self.offset + RECORD_HEADER + self.len
    }
}

/// Reads the frame at `offset`: `Err` says why there is none (the file ends, or its length runs
/// past the end of the file or over the limit).
pub fn frame_at<S: Source + ?Sized>(
    src: &S,
    offset: u64,
    end: u64,
    limits: Limits,
) -> Result<Frame, String> {
    if offset >= end {
        return Err(format!("the file ends at byte {offset}"));
    }
    if end - offset < RECORD_HEADER {
        return Err(format!(
            "the file is cut short at byte {offset}, inside a record's header"
        ));
    }
    let mut head = [0u8; 9];
    src.read_at(offset, &mut head)
        .map_err(|e| format!("cannot read byte {offset}: {e}"))?;
    let len = u64::from_le_bytes([
        head[1], head[2], head[3], head[4], head[5], head[6], head[7], head[8],
    ]);
    let opcode = head[0];
    let room = end - offset - RECORD_HEADER;
    if len > room {
        return Err(format!(
            "the record of opcode 0x{opcode:02x} at byte {offset} claims {len} bytes, {room} remain \
             (the file is cut short or its length field is damaged)"
        ));
    }
    if len > limits.record {
        return Err(format!(
            "the record of opcode 0x{opcode:02x} at byte {offset} claims {len} bytes, over the \
             reader's limit of {} for this file",
            limits.record
        ));
    }
    Ok(Frame {
        opcode,
        offset,
        len,
    })
}

/// A cursor over one record's body that never reads past it.
pub struct Fields<'a> {
    data: &'a [u8],
    at: usize,
    record: &'static str,
}

impl<'a> Fields<'a> {
    /// Reads fields of `record` (named in errors) from `data`.
    pub fn new(data: &'a [u8], record: &'static str) -> Self {
        Self {
            data,
            at: 0,
            record,
        }
    }

    fn take(&mut self, n: u64, field: &str) -> Result<&'a [u8], String> {
        let left = (self.data.len() - self.at) as u64;
        if n > left {
            return Err(format!(
                "{} record: field {field} needs {n} bytes, {left} remain in the record",
                self.record
            ));
        }
        let s = &self.data[self.at..self.at + n as usize];
        self.at += n as usize;
        Ok(s)
    }

    /// A little-endian u64.
    pub fn u64(&mut self, field: &str) -> Result<u64, String> {
        let b = self.take(8, field)?;
        Ok(u64::from_le_bytes([
            b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7],
        ]))
    }

    /// A little-endian u32.
    pub fn u32(&mut self, field: &str) -> Result<u32, String> {
        let b = self.take(4, field)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    /// A little-endian u16.
    pub fn u16(&mut self, field: &str) -> Result<u16, String> {
        let b = self.take(2, field)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }

    /// A length-prefixed (u32) byte string, its length checked against the record first.
    pub fn bytes32(&mut self, field: &str) -> Result<&'a [u8], String> {
        let n = self.u32(field)?;
        self.take(u64::from(n), field)
    }

    /// A length-prefixed (u64) byte string.
    pub fn bytes64(&mut self, field: &str) -> Result<&'a [u8], String> {
        let n = self.u64(field)?;
        self.take(n, field)
    }

    /// A string-to-string map (u32 byte length, then key and value strings), walked.
    pub fn string_map(&mut self, field: &str) -> Result<(), String> {
        let body = self.bytes32(field)?;
        let mut inner = Fields::new(body, self.record);
        while inner.at < body.len() {
            inner.bytes32(field)?;
            inner.bytes32(field)?;
        }
        Ok(())
    }

    /// A map of fixed-size entries (u32 byte length, a multiple of `entry`).
    pub fn fixed_map(&mut self, field: &str, entry: u64) -> Result<&'a [u8], String> {
        let body = self.bytes32(field)?;
        if !(body.len() as u64).is_multiple_of(entry) {
            return Err(format!(
                "{} record: field {field} is {} bytes, not a multiple of {entry}",
                self.record,
                body.len()
            ));
        }
        Ok(body)
    }

    /// The rest of the record.
    pub fn rest(&mut self) -> &'a [u8] {
        let s = &self.data[self.at..];
        self.at = self.data.len();
        s
    }
}

/// Checks every length field of a record against the record that holds it, so that parsing it
/// (which allocates what a length says) allocates at most the record's own size. `Err` names the
/// record and the field.
pub fn check_lengths(opcode: u8, data: &[u8]) -> Result<(), String> {
    match opcode {
        op::HEADER => {
            let mut f = Fields::new(data, "Header");
            f.bytes32("profile")?;
            f.bytes32("library")?;
        }
        op::SCHEMA => {
            let mut f = Fields::new(data, "Schema");
            f.u16("id")?;
            f.bytes32("name")?;
            f.bytes32("encoding")?;
            f.bytes32("data")?;
        }
        op::CHANNEL => {
            let mut f = Fields::new(data, "Channel");
            f.u16("id")?;
            f.u16("schema_id")?;
            f.bytes32("topic")?;
            f.bytes32("message_encoding")?;
            f.string_map("metadata")?;
        }
        op::MESSAGE_INDEX => {
            let mut f = Fields::new(data, "MessageIndex");
            f.u16("channel_id")?;
            f.fixed_map("records", 16)?;
        }
        op::CHUNK_INDEX => {
            let mut f = Fields::new(data, "ChunkIndex");
            for field in [
                "message_start_time",
                "message_end_time",
                "chunk_start_offset",
            ] {
                f.u64(field)?;
            }
            f.u64("chunk_length")?;
            f.fixed_map("message_index_offsets", 10)?;
            f.u64("message_index_length")?;
            f.bytes32("compression")?;
            f.u64("compressed_size")?;
            f.u64("uncompressed_size")?;
        }
        op::ATTACHMENT => {
            let mut f = Fields::new(data, "Attachment");
            f.u64("log_time")?;
            f.u64("create_time")?;
            f.bytes32("name")?;
            f.bytes32("media_type")?;
            f.bytes64("data")?;
            f.u32("crc")?;
        }
        op::ATTACHMENT_INDEX => {
            let mut f = Fields::new(data, "AttachmentIndex");
            for field in ["offset", "length", "log_time", "create_time", "data_size"] {
                f.u64(field)?;
            }
            f.bytes32("name")?;
            f.bytes32("media_type")?;
        }
        op::STATISTICS => {
            let mut f = Fields::new(data, "Statistics");
            f.u64("message_count")?;
            f.u16("schema_count")?;
            for field in [
                "channel_count",
                "attachment_count",
                "metadata_count",
                "chunk_count",
            ] {
                f.u32(field)?;
            }
            f.u64("message_start_time")?;
            f.u64("message_end_time")?;
            f.fixed_map("channel_message_counts", 10)?;
        }
        op::METADATA => {
            let mut f = Fields::new(data, "Metadata");
            f.bytes32("name")?;
            f.string_map("metadata")?;
        }
        op::METADATA_INDEX => {
            let mut f = Fields::new(data, "MetadataIndex");
            f.u64("offset")?;
            f.u64("length")?;
            f.bytes32("name")?;
        }
        _ => {}
    }
    Ok(())
}

/// A chunk record's header (the fields before its records).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChunkHeader {
    /// Earliest log time of its messages.
    pub message_start_time: u64,
    /// Latest log time.
    pub message_end_time: u64,
    /// Size of its records unpacked.
    pub uncompressed_size: u64,
    /// CRC32 of its records unpacked (0: not computed).
    pub uncompressed_crc: u32,
    /// `""`, `zstd` or `lz4`.
    pub compression: String,
    /// Size of its records as stored.
    pub compressed_size: u64,
}

/// Parses a chunk's header and returns it with the stored records.
pub fn chunk_header(data: &[u8]) -> Result<(ChunkHeader, &[u8]), String> {
    let mut f = Fields::new(data, "Chunk");
    let message_start_time = f.u64("message_start_time")?;
    let message_end_time = f.u64("message_end_time")?;
    let uncompressed_size = f.u64("uncompressed_size")?;
    let uncompressed_crc = f.u32("uncompressed_crc")?;
    let compression = f.bytes32("compression")?;
    let compression = match compression {
        b"" | b"zstd" | b"lz4" => String::from_utf8_lossy(compression).into_owned(),
        other => {
            return Err(format!(
                "Chunk record: unknown compression {:?}",
                String::from_utf8_lossy(&other[..other.len().min(16)])
            ));
        }
    };
    let records = f.bytes64("records")?;
    Ok((
        ChunkHeader {
            message_start_time,
            message_end_time,
            uncompressed_size,
            uncompressed_crc,
            compression,
            compressed_size: records.len() as u64,
        },
        records,
    ))
}

/// Unpacks a chunk's records into `out` (cleared first) and checks their size and CRC.
pub fn unpack(
    header: &ChunkHeader,
    stored: &[u8],
    limits: Limits,
    out: &mut Vec<u8>,
) -> Result<(), String> {
    out.clear();
    if header.uncompressed_size > limits.record {
        return Err(format!(
            "Chunk record: uncompressed_size {} is over the reader's limit of {}",
            header.uncompressed_size, limits.record
        ));
    }
    let size = header.uncompressed_size as usize;
    match header.compression.as_str() {
        "" => out.extend_from_slice(stored),
        "zstd" => {
            out.reserve(size);
            let mut d =
                zstd::bulk::Decompressor::new().map_err(|e| format!("Chunk record: zstd: {e}"))?;
            d.decompress_to_buffer(stored, out)
                .map_err(|e| format!("Chunk record: zstd: {e}"))?;
        }
        _ => {
            out.reserve(size);
            let decoder =
                lz4::Decoder::new(stored).map_err(|e| format!("Chunk record: lz4: {e}"))?;
            decoder
                .take(header.uncompressed_size + 1)
                .read_to_end(out)
                .map_err(|e| format!("Chunk record: lz4: {e}"))?;
        }
    }
    if out.len() != size {
        return Err(format!(
            "Chunk record: its records unpack to {} bytes, uncompressed_size says {size}",
            out.len()
        ));
    }
    if header.uncompressed_crc != 0 {
        let crc = crc32fast::hash(out);
        if crc != header.uncompressed_crc {
            return Err(format!(
                "Chunk record: CRC 0x{crc:08x} of its records, uncompressed_crc says 0x{:08x}",
                header.uncompressed_crc
            ));
        }
    }
    Ok(())
}

/// The records inside an unpacked chunk, with their offsets in it; `Err` at the first that does
/// not fit.
pub fn inner_records(data: &[u8]) -> impl Iterator<Item = Result<(u64, u8, &[u8]), String>> {
    let mut at = 0usize;
    std::iter::from_fn(move || {
        if at >= data.len() {
            return None;
        }
        let left = data.len() - at;
        if left < RECORD_HEADER as usize {
            at = data.len();
            return Some(Err(format!(
                "a record inside a chunk is cut at {left} bytes of its header"
            )));
        }
        let opcode = data[at];
        let mut len = [0u8; 8];
        len.copy_from_slice(&data[at + 1..at + 9]);
        let len = u64::from_le_bytes(len);
        let room = (left - RECORD_HEADER as usize) as u64;
        if len > room {
            at = data.len();
            return Some(Err(format!(
                "a record of opcode 0x{opcode:02x} inside a chunk claims {len} bytes, {room} remain"
            )));
        }
        let offset = at as u64;
        let body = &data[at + 9..at + 9 + len as usize];
        at += 9 + len as usize;
        Some(Ok((offset, opcode, body)))
    })
}

/// A message record's header fields and payload.
pub struct MessageFields<'a> {
    pub channel_id: u16,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: &'a [u8],
}

/// Parses a message record.
pub fn message(data: &[u8]) -> Result<MessageFields<'_>, String> {
    let mut f = Fields::new(data, "Message");
    Ok(MessageFields {
        channel_id: f.u16("channel_id")?,
        sequence: f.u32("sequence")?,
        log_time: f.u64("log_time")?,
        publish_time: f.u64("publish_time")?,
        data: f.rest(),
    })
}

/// The first offset at or after `from` (and before `end`) where an intact chunk starts: its
/// header consistent with its length, and its records unpacking to their CRC. Scans the file in
/// windows, never holding more than one window and one chunk.
pub fn next_chunk<S: Source + ?Sized>(
    src: &S,
    from: u64,
    end: u64,
    limits: Limits,
    scratch: &mut Vec<u8>,
) -> Option<u64> {
    const WINDOW: usize = 1 << 20;
    let mut window = vec![0u8; WINDOW];
    let mut at = from;
    while at < end {
        let n = (end - at).min(WINDOW as u64) as usize;
        if src.read_at(at, &mut window[..n]).is_err() {
            return None;
        }
        for i in window[..n]
            .iter()
            .enumerate()
            .filter(|(_, b)| **b == op::CHUNK)
            .map(|(i, _)| i)
        {
            let candidate = at + i as u64;
            if chunk_is_intact(src, candidate, end, limits, scratch) {
                return Some(candidate);
            }
        }
        at += n as u64;
    }
    None
}

/// Whether an intact chunk record starts at `offset`.
fn chunk_is_intact<S: Source + ?Sized>(
    src: &S,
    offset: u64,
    end: u64,
    limits: Limits,
    scratch: &mut Vec<u8>,
) -> bool {
    let Ok(frame) = frame_at(src, offset, end, limits) else {
        return false;
    };
    // Before reading the body, its header must be a chunk's: a known compression, and the
    // stored records' length filling the record exactly (8 + 8 + 8 + 4 + 4 + name + 8).
    let mut head = [0u8; 44];
    if frame.len < 40
        || src
            .read_at(offset + RECORD_HEADER, &mut head[..40])
            .is_err()
    {
        return false;
    }
    let name = u32::from_le_bytes([head[28], head[29], head[30], head[31]]) as usize;
    if !matches!(name, 0 | 3 | 4) || frame.len < 40 + name as u64 {
        return false;
    }
    if src
        .read_at(offset + RECORD_HEADER + 32, &mut head[..name + 8])
        .is_err()
    {
        return false;
    }
    let mut stored = [0u8; 8];
    stored.copy_from_slice(&head[name..name + 8]);
    if 40 + name as u64 + u64::from_le_bytes(stored) != frame.len {
        return false;
    }
    let mut body = vec![0u8; frame.len as usize];
    if src.read_at(offset + RECORD_HEADER, &mut body).is_err() {
        return false;
    }
    let Ok((header, stored)) = chunk_header(&body) else {
        return false;
    };
    unpack(&header, stored, limits, scratch).is_ok() && inner_records(scratch).all(|r| r.is_ok())
}
