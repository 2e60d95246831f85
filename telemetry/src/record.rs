//! MCAP recording: chunked and zstd-compressed, with a summary section and indexes at the end,
//! schemas in `ros2msg` and messages in `cdr`, so that the file opens in Foxglove and in the
//! official `mcap` readers.
//!
//! The recorder writes what it is given; it knows nothing of the wire types (the runtime passes
//! each channel's schema text and each message's bytes).

pub use mcap::Compression;
use mcap::records::{MessageHeader, Metadata};
use mcap::{WriteOptions, Writer};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use thiserror::Error;

/// The CDR encapsulation header for little-endian plain CDR, put before every message.
const CDR_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Recording failed.
#[derive(Debug, Error)]
pub enum RecordError {
    /// The file could not be created.
    #[error("cannot create {path}: {source}")]
    Create {
        /// The path.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The MCAP writer failed.
    #[error("writing {path}: {message}")]
    Write {
        /// The path.
        path: String,
        /// The writer's error.
        message: String,
    },
}

/// How a file is written.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    /// Chunk compression (`None`: uncompressed chunks).
    pub compression: Option<Compression>,
    /// zstd level.
    pub zstd_level: u32,
    /// Uncompressed chunk size (bytes).
    pub chunk_bytes: u64,
    /// Write message indexes.
    pub message_indexes: bool,
}

impl Default for RecordOptions {
    fn default() -> Self {
        Self {
            compression: Some(Compression::Zstd),
            zstd_level: 1,
            chunk_bytes: 768 * 1024,
            message_indexes: true,
        }
    }
}

/// An error's message with the innermost cause it carries: the OS's own words (`No space left on
/// device (os error 28)`) rather than only the library's ("I/O error from writing").
fn with_cause(e: &dyn std::error::Error) -> String {
    let mut cause = e.source();
    let mut innermost = None;
    while let Some(c) = cause {
        innermost = Some(c);
        cause = c.source();
    }
    match innermost {
        Some(c) => format!("{e}: {c}"),
        None => e.to_string(),
    }
}

/// An MCAP file being written.
pub struct Recorder {
    writer: Writer<BufWriter<File>>,
    path: String,
    buf: Vec<u8>,
    sequence: Vec<u32>,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("path", &self.path)
            .finish()
    }
}

impl Recorder {
    /// Creates `path` with the default options (zstd chunks).
    pub fn create(path: &Path) -> Result<Self, RecordError> {
        Self::create_with(path, &RecordOptions::default())
    }

    /// Creates `path` with `options`.
    pub fn create_with(path: &Path, options: &RecordOptions) -> Result<Self, RecordError> {
        let shown = path.display().to_string();
        let file = File::create(path).map_err(|source| RecordError::Create {
            path: shown.clone(),
            source,
        })?;
        let writer = WriteOptions::new()
            .compression(options.compression)
            .compression_level(options.zstd_level)
            // The caller's writer thread compresses: no extra threads on 2 cores.
            .compression_threads(0)
            .chunk_size(Some(options.chunk_bytes))
            .emit_message_indexes(options.message_indexes)
            .profile("cfmmr")
            .create(BufWriter::new(file))
            .map_err(|e| RecordError::Write {
                path: shown.clone(),
                message: with_cause(&e),
            })?;
        Ok(Self {
            writer,
            path: shown,
            buf: Vec::with_capacity(4096),
            sequence: Vec::new(),
        })
    }

    fn fail(&self, e: impl std::error::Error) -> RecordError {
        RecordError::Write {
            path: self.path.clone(),
            message: with_cause(&e),
        }
    }

    /// Adds a CDR channel on `topic` with a ros2msg schema; returns its id.
    pub fn add_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: &str,
    ) -> Result<u16, RecordError> {
        self.add(topic, schema_name, "ros2msg", schema, "cdr")
    }

    /// Adds a JSON channel on `topic` with a jsonschema; returns its id (write with
    /// [`Self::write_json`]).
    pub fn add_json_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        jsonschema: &str,
    ) -> Result<u16, RecordError> {
        self.add(topic, schema_name, "jsonschema", jsonschema, "json")
    }

    /// Adds a channel exactly as another file declared it (the schema's bytes as they are);
    /// returns its id (write with [`Self::write_raw`]).
    pub fn add_channel_as(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema_encoding: &str,
        schema: &[u8],
        message_encoding: &str,
    ) -> Result<u16, RecordError> {
        let schema_id = self
            .writer
            .add_schema(schema_name, schema_encoding, schema)
            .map_err(|e| self.fail(e))?;
        self.add_with_schema(schema_id, topic, message_encoding)
    }

    fn add(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema_encoding: &str,
        schema: &str,
        message_encoding: &str,
    ) -> Result<u16, RecordError> {
        let schema_id = self
            .writer
            .add_schema(schema_name, schema_encoding, schema.as_bytes())
            .map_err(|e| self.fail(e))?;
        self.add_with_schema(schema_id, topic, message_encoding)
    }

    fn add_with_schema(
        &mut self,
        schema_id: u16,
        topic: &str,
        message_encoding: &str,
    ) -> Result<u16, RecordError> {
        let id = self
            .writer
            .add_channel(schema_id, topic, message_encoding, &BTreeMap::new())
            .map_err(|e| self.fail(e))?;
        let slot = usize::from(id);
        if self.sequence.len() <= slot {
            self.sequence.resize(slot + 1, 0);
        }
        Ok(id)
    }

    fn next_sequence(&mut self, channel: u16) -> u32 {
        let slot = usize::from(channel);
        let sequence = self.sequence.get(slot).copied().unwrap_or(0);
        if let Some(s) = self.sequence.get_mut(slot) {
            *s = s.wrapping_add(1);
        }
        sequence
    }

    /// Writes one JSON message (the text as is) on a channel of [`Self::add_json_channel`].
    pub fn write_json(
        &mut self,
        channel: u16,
        log_time_ns: u64,
        json: &str,
    ) -> Result<(), RecordError> {
        let header = MessageHeader {
            channel_id: channel,
            sequence: self.next_sequence(channel),
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        let result = self.writer.write_to_known_channel(&header, json.as_bytes());
        result.map_err(|e| self.fail(e))
    }

    /// Writes one message: the CDR header, then `payload`.
    pub fn write(
        &mut self,
        channel: u16,
        log_time_ns: u64,
        publish_time_ns: u64,
        payload: &[u8],
    ) -> Result<(), RecordError> {
        let sequence = self.next_sequence(channel);
        self.buf.clear();
        self.buf.extend_from_slice(&CDR_HEADER);
        self.buf.extend_from_slice(payload);
        let header = MessageHeader {
            channel_id: channel,
            sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        let result = self.writer.write_to_known_channel(&header, &self.buf);
        result.map_err(|e| self.fail(e))
    }

    /// Writes one message already in its channel's encoding (protobuf, say), as it is, numbered
    /// in its channel's sequence.
    pub fn write_encoded(
        &mut self,
        channel: u16,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(), RecordError> {
        let sequence = self.next_sequence(channel);
        self.write_raw(channel, sequence, log_time_ns, log_time_ns, data)
    }

    /// Writes one message as it is (no header added), with its own sequence number.
    pub fn write_raw(
        &mut self,
        channel: u16,
        sequence: u32,
        log_time_ns: u64,
        publish_time_ns: u64,
        data: &[u8],
    ) -> Result<(), RecordError> {
        let header = MessageHeader {
            channel_id: channel,
            sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        let result = self.writer.write_to_known_channel(&header, data);
        result.map_err(|e| self.fail(e))
    }

    /// Closes the current chunk and writes it out to the file, so that a process killed after
    /// this loses nothing written before it (the file can be recovered up to here).
    pub fn flush(&mut self) -> Result<(), RecordError> {
        let result = self.writer.flush();
        result.map_err(|e| self.fail(e))
    }

    /// Writes a metadata record.
    pub fn metadata(
        &mut self,
        name: &str,
        entries: BTreeMap<String, String>,
    ) -> Result<(), RecordError> {
        let result = self.writer.write_metadata(&Metadata {
            name: name.to_owned(),
            metadata: entries,
        });
        result.map_err(|e| self.fail(e))
    }

    /// Writes the summary section and indexes and closes the file.
    pub fn finish(mut self) -> Result<(), RecordError> {
        let result = self.writer.finish();
        result.map(|_| ()).map_err(|e| self.fail(e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_a_readable_file() {
        let dir = std::env::temp_dir().join(format!("cfmmr-record-{}", std::process::id()));
        let _ = std::fs::create_dir_all(&dir);
        let path = dir.join("t.mcap");
        let mut r = Recorder::create(&path).unwrap();
        let ch = r.add_channel("/x", "t/msg/X", "uint64 a\n").unwrap();
        for i in 0..100u64 {
            r.write(ch, i, i, &i.to_le_bytes()).unwrap();
        }
        r.metadata("config", BTreeMap::from([("k".to_owned(), "v".to_owned())]))
            .unwrap();
        r.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let messages: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(messages.len(), 100);
        assert_eq!(
            &messages[7].data[..],
            &[0, 1, 0, 0, 7, 0, 0, 0, 0, 0, 0, 0][..]
        );
        assert_eq!(messages[7].channel.topic, "/x");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
