//! Reading MCAP logs, damaged ones included: one pass over the file in write order, chunks
//! unpacked and their CRCs checked, every message handed to a visitor with its channel.
//!
//! A file cut short (a writer killed before it wrote its summary, a disk that filled) or with a
//! chunk whose CRC fails is read up to the damage: everything before it is delivered, and the scan
//! says what stopped it. A file that is not MCAP at all is an error naming the file. Nothing here
//! panics on any input (a property test feeds it corrupted files).

use mcap::records::Record;
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use std::collections::BTreeMap;
use std::path::Path;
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
    /// What stopped the pass before the end of the file, if anything: everything before it was
    /// delivered. `None` means the file was whole, summary and end magic included.
    pub damage: Option<String>,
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
    let shown = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| LogError::Open {
        path: shown.clone(),
        source,
    })?;
    read_bytes(&bytes, &shown, visit, progress)
}

/// [`read_log`] over bytes already in memory; `name` names them in errors.
pub fn read_log_bytes(
    bytes: &[u8],
    name: &str,
    visit: impl FnMut(&LogMessage<'_>),
) -> Result<LogScan, LogError> {
    read_bytes(bytes, name, visit, |_, _| {})
}

/// How often progress is reported (bytes).
const PROGRESS_STEP: u64 = 4 << 20;

fn read_bytes(
    bytes: &[u8],
    name: &str,
    mut visit: impl FnMut(&LogMessage<'_>),
    mut progress: impl FnMut(u64, u64),
) -> Result<LogScan, LogError> {
    let not_mcap = |reason: &str| LogError::NotMcap {
        path: name.to_owned(),
        reason: reason.to_owned(),
    };
    if bytes.is_empty() {
        return Err(not_mcap("the file is empty"));
    }
    if bytes.len() < MAGIC.len() || bytes[..MAGIC.len()] != MAGIC {
        return Err(not_mcap("it does not start with the MCAP magic bytes"));
    }
    let mut scan = LogScan {
        bytes: bytes.len() as u64,
        ..LogScan::default()
    };
    // A corrupted length field must not make the reader allocate without bound: no record or
    // decompressed chunk may exceed 32 times the file (16 MiB at least, 256 MiB at most).
    let limit = bytes.len().saturating_mul(32).clamp(16 << 20, 256 << 20);
    let mut reader = LinearReader::new_with_options(
        // Check a chunk's CRC before yielding any of its records: a corrupted chunk that still
        // decompresses must not hand out altered messages.
        LinearReaderOptions::default()
            .with_validate_chunk_crcs(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(limit),
    );
    let mut rest = bytes;
    // Schema id -> (name, encoding).
    let mut schemas: BTreeMap<u16, (String, String, Vec<u8>)> = BTreeMap::new();
    let mut past_data_end = false;
    let mut failure = None;
    let mut unknown = None;
    loop {
        let need = match reader.next_event() {
            None => break,
            Some(Err(e)) => {
                failure = Some(e);
                break;
            }
            Some(Ok(LinearReadEvent::ReadRequest(need))) => need,
            Some(Ok(LinearReadEvent::Record { opcode, data })) => {
                match mcap::parse_record(opcode, data) {
                    // The spec lets readers skip unknown records; in the data section that would
                    // hide a chunk whose opcode byte was damaged (the property test found one),
                    // so the pass stops there and says why.
                    Ok(Record::Unknown { opcode, .. }) if !past_data_end => {
                        unknown = Some(opcode);
                        break;
                    }
                    Ok(record) => {
                        take(
                            record,
                            &mut scan,
                            &mut schemas,
                            &mut past_data_end,
                            &mut visit,
                        );
                    }
                    Err(e) => {
                        failure = Some(e);
                        break;
                    }
                }
                continue;
            }
        };
        let n = need.min(rest.len());
        reader.insert(n).copy_from_slice(&rest[..n]);
        reader.notify_read(n);
        rest = &rest[n..];
        let done = (bytes.len() - rest.len()) as u64;
        if done / PROGRESS_STEP != (done - n as u64) / PROGRESS_STEP || rest.is_empty() {
            progress(done, bytes.len() as u64);
        }
    }
    if let Some(e) = failure {
        scan.damage = Some(if past_data_end {
            format!("the summary section is damaged ({e}); every message was read")
        } else {
            format!(
                "the file is damaged or cut short after {} messages ({e}); \
                 the messages before the damage were read",
                scan.messages
            )
        });
    }
    if let Some(opcode) = unknown {
        scan.damage = Some(format!(
            "a record of unknown opcode 0x{opcode:02x} after {} messages: the file is damaged \
             or from a newer MCAP writer; the messages before it were read",
            scan.messages
        ));
    }
    if scan.damage.is_none() && !past_data_end {
        scan.damage = Some("the file has no data end record".into());
    }
    Ok(scan)
}

/// Takes one record of the pass into the scan.
fn take(
    record: Record<'_>,
    scan: &mut LogScan,
    schemas: &mut BTreeMap<u16, (String, String, Vec<u8>)>,
    past_data_end: &mut bool,
    visit: &mut impl FnMut(&LogMessage<'_>),
) {
    if *past_data_end {
        // The summary repeats schemas, channels and metadata indexes: nothing new.
        return;
    }
    match record {
        Record::Schema { header, data } => {
            schemas.insert(header.id, (header.name, header.encoding, data.into_owned()));
        }
        Record::Channel(c) => {
            let (schema_name, schema_encoding, schema_data) =
                schemas.get(&c.schema_id).cloned().unwrap_or_default();
            scan.channels.insert(
                c.id,
                LogChannel {
                    id: c.id,
                    topic: c.topic,
                    message_encoding: c.message_encoding,
                    schema_name,
                    schema_encoding,
                    schema_data,
                },
            );
        }
        Record::Message { header, data } => match scan.channels.get(&header.channel_id) {
            Some(channel) => {
                visit(&LogMessage {
                    channel,
                    sequence: header.sequence,
                    log_time_ns: header.log_time,
                    publish_time_ns: header.publish_time,
                    data: &data,
                });
                scan.messages += 1;
            }
            None => scan.orphan_messages += 1,
        },
        Record::Metadata(m) => {
            scan.metadata.insert(m.name, m.metadata);
        }
        Record::DataEnd(_) => *past_data_end = true,
        _ => {}
    }
}

/// The MCAP magic bytes.
const MAGIC: [u8; 8] = [0x89, b'M', b'C', b'A', b'P', 0x30, b'\r', b'\n'];

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::Recorder;
    use proptest::prelude::*;

    /// `words` incompressible words (xorshift from `state`), so a file of them has several chunks.
    fn xorshift_payload(state: &mut u64, words: usize) -> Vec<u8> {
        (0..words)
            .flat_map(|_| {
                *state ^= *state << 13;
                *state ^= *state >> 7;
                *state ^= *state << 17;
                state.to_le_bytes()
            })
            .collect()
    }

    /// A small real recording: 3000 messages on two channels, in several chunks.
    fn sample_file() -> Vec<u8> {
        let dir = std::env::temp_dir().join(format!("cfmmr-read-{}", std::process::id()));
        let _ = std::fs::create_dir_all(&dir);
        let path = dir.join(format!("{:?}.mcap", std::thread::current().id()));
        let mut r = Recorder::create(&path).unwrap();
        let a = r.add_channel("/a", "t/msg/A", "uint64 a\n").unwrap();
        let b = r.add_channel("/b", "t/msg/B", "uint64 b\n").unwrap();
        r.metadata("run", BTreeMap::from([("k".to_owned(), "v".to_owned())]))
            .unwrap();
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        for i in 0..3000u64 {
            let payload = xorshift_payload(&mut x, 128);
            r.write(if i % 2 == 0 { a } else { b }, i, i, &payload)
                .unwrap();
        }
        r.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let _ = std::fs::remove_file(&path);
        bytes
    }

    fn count(bytes: &[u8]) -> Result<LogScan, LogError> {
        read_log_bytes(bytes, "test.mcap", |_| {})
    }

    #[test]
    fn a_whole_file_reads_completely() {
        let bytes = sample_file();
        let mut topics = Vec::new();
        let scan = read_log_bytes(&bytes, "t", |m| {
            if m.sequence < 2 {
                topics.push((m.channel.topic.clone(), m.log_time_ns));
            }
        })
        .unwrap();
        assert_eq!(scan.messages, 3000);
        assert_eq!(scan.damage, None);
        assert_eq!(scan.metadata["run"]["k"], "v");
        assert_eq!(scan.channels.len(), 2);
        assert_eq!(scan.channels[&1].schema_encoding, "ros2msg");
        assert_eq!(topics[..2], [("/a".into(), 0), ("/b".into(), 1)]);
    }

    #[test]
    fn a_truncated_file_yields_what_its_whole_chunks_hold() {
        let bytes = sample_file();
        let scan = count(&bytes[..bytes.len() / 2]).unwrap();
        assert!(scan.messages > 0 && scan.messages < 3000, "{scan:?}");
        let damage = scan.damage.unwrap();
        assert!(damage.contains("cut short"), "{damage}");
    }

    #[test]
    fn a_chunk_with_a_bad_crc_stops_the_pass_there() {
        let mut bytes = sample_file();
        let mid = bytes.len() / 2;
        bytes[mid] ^= 0xFF;
        let scan = count(&bytes).unwrap();
        assert!(scan.messages < 3000, "{scan:?}");
        assert!(scan.damage.is_some());
    }

    #[test]
    fn empty_and_foreign_files_are_errors_naming_the_file() {
        for (bytes, why) in [
            (&b""[..], "empty"),
            (&b"PK\x03\x04 not an mcap"[..], "magic"),
            (&b"\x89MC"[..], "magic"),
        ] {
            let e = count(bytes).unwrap_err().to_string();
            assert!(e.contains("test.mcap") && e.contains(why), "{e}");
        }
    }

    /// Cases of the corruption property test: 200, or `CFMMR_FUZZ_CASES` for a long run.
    fn fuzz_cases() -> u32 {
        std::env::var("CFMMR_FUZZ_CASES")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(200)
    }

    /// The committed corpus (`telemetry/tests/corpus`): small files that each stop the reader
    /// in another way. Their names say what the reader must make of them: `whole-*` reads
    /// completely, `damaged-*` reads up to its damage, `bad-*` is refused naming the file.
    #[test]
    fn the_corpus_reads_as_its_names_say_and_recovers() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/corpus");
        let mut seen = 0;
        let scratch = std::env::temp_dir().join(format!("cfmmr-corpus-{}", std::process::id()));
        std::fs::create_dir_all(&scratch).unwrap();
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let name = path.file_name().unwrap().to_string_lossy().into_owned();
            if !name.ends_with(".mcap") {
                continue;
            }
            seen += 1;
            let result = read_log(&path, |_| {});
            match name.split('-').next() {
                Some("whole") => assert_eq!(result.unwrap().damage, None, "{name}"),
                Some("damaged") => assert!(result.unwrap().damage.is_some(), "{name}"),
                Some("bad") => {
                    let e = result.unwrap_err().to_string();
                    assert!(e.contains(&name), "{name}: {e}");
                }
                _ => panic!("{name}: the name must start with whole-, damaged- or bad-"),
            }
            // Recovery of any of them never panics, and what it leaves reads whole.
            let copy = scratch.join(&name);
            std::fs::copy(&path, &copy).unwrap();
            if crate::recover::recover(&copy).is_ok() {
                assert_eq!(read_log(&copy, |_| {}).unwrap().damage, None, "{name}");
            }
        }
        assert!(seen >= 12, "only {seen} corpus files in {}", dir.display());
        let _ = std::fs::remove_dir_all(&scratch);
    }

    /// Writes the corpus again (`cargo test -p cfmmr-telemetry write_the_corpus -- --ignored`).
    #[test]
    #[ignore = "writes files into the source tree"]
    fn write_the_corpus() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/corpus");
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("whole-small.mcap");
        let options = crate::record::RecordOptions {
            chunk_bytes: 2048,
            ..Default::default()
        };
        let mut r = Recorder::create_with(&path, &options).unwrap();
        let a = r.add_channel("/a", "t/msg/A", "uint64 a\n").unwrap();
        let j = r.add_json_channel("/events", "t.Event", "{}").unwrap();
        r.metadata("run", BTreeMap::from([("k".to_owned(), "v".to_owned())]))
            .unwrap();
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        for i in 0..200u64 {
            let payload = xorshift_payload(&mut x, 4);
            r.write(a, i, i, &payload).unwrap();
            if i % 50 == 0 {
                r.write_json(j, i, r#"{"kind":"x"}"#).unwrap();
            }
        }
        r.finish().unwrap();
        let whole = std::fs::read(&path).unwrap();
        let mut foreign = Recorder::create(&dir.join("whole-foreign-schema.mcap")).unwrap();
        let f = foreign
            .add_channel_as(
                "/tf",
                "tf2_msgs/TFMessage",
                "protobuf",
                b"\x0a\x01",
                "protobuf",
            )
            .unwrap();
        foreign.write_raw(f, 0, 1, 1, b"\x08\x01").unwrap();
        foreign.finish().unwrap();
        let flipped = |at: usize| {
            let mut b = whole.clone();
            b[at] ^= 0x5A;
            b
        };
        let files: Vec<(&str, Vec<u8>)> = vec![
            (
                "damaged-cut-in-half.mcap",
                whole[..whole.len() / 2].to_vec(),
            ),
            ("damaged-cut-after-header.mcap", whole[..40].to_vec()),
            ("damaged-no-footer.mcap", whole[..whole.len() - 30].to_vec()),
            ("damaged-chunk-crc.mcap", flipped(whole.len() / 3)),
            ("damaged-chunk-length.mcap", {
                // The first chunk's record length (opcode 0x06 after the header records).
                let at = whole.iter().position(|b| *b == 0x06).unwrap();
                let mut b = whole.clone();
                b[at + 6] ^= 0x40;
                b
            }),
            ("damaged-chunk-opcode.mcap", {
                // The first chunk's opcode turned into an unknown one: a reader that skips
                // unknown records, as the spec allows, would silently lose the chunk.
                let at = whole.iter().position(|b| *b == 0x06).unwrap();
                let mut b = whole.clone();
                b[at] ^= 0x10;
                b
            }),
            ("bad-empty.mcap", Vec::new()),
            (
                "bad-random.mcap",
                (0..512u32)
                    .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
                    .collect(),
            ),
            ("bad-magic-only-prefix.mcap", b"\x89MC".to_vec()),
            ("bad-zip.mcap", b"PK\x03\x04 not an mcap".to_vec()),
        ];
        for (name, bytes) in files {
            std::fs::write(dir.join(name), bytes).unwrap();
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(fuzz_cases()))]
        /// Any corruption of a real file (bytes flipped, cut short, spliced) never panics, and
        /// never delivers more messages than were written.
        #[test]
        fn corrupted_files_never_panic(
            flips in proptest::collection::vec((any::<prop::sample::Index>(), 1u8..=255), 0..8),
            cut in any::<prop::sample::Index>(),
            do_cut in any::<bool>(),
        ) {
            static FILE: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
            let mut bytes = FILE.get_or_init(sample_file).clone();
            for (at, x) in flips {
                let i = at.index(bytes.len());
                bytes[i] ^= x;
            }
            if do_cut {
                bytes.truncate(cut.index(bytes.len()));
            }
            // Whatever is delivered is the file's messages as written, in order, unaltered.
            static ORIGINAL: std::sync::OnceLock<Vec<(u64, Vec<u8>)>> = std::sync::OnceLock::new();
            let original = ORIGINAL.get_or_init(|| {
                let mut v = Vec::new();
                read_log_bytes(FILE.get_or_init(sample_file), "t", |m| {
                    v.push((m.log_time_ns, m.data.to_vec()));
                })
                .unwrap();
                v
            });
            let mut i = 0;
            let mut altered = None;
            let result = read_log_bytes(&bytes, "t", |m| {
                if original.get(i).is_none_or(|(t, d)| *t != m.log_time_ns || d[..] != m.data[..]) {
                    altered.get_or_insert(i);
                }
                i += 1;
            });
            prop_assert_eq!(altered, None);
            if let Ok(scan) = result {
                prop_assert!(scan.messages <= 3000);
            }
        }
    }
}
