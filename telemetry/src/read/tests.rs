//! The reader on whole, cut and damaged files, the corpus, and corrupted files at random.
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

/// A small real recording: 3000 messages of 1 KiB, alternating over `channels` channels (1 or
/// 2), in chunks of `chunk_bytes`.
fn recording(channels: usize, chunk_bytes: u64) -> Vec<u8> {
    let dir = std::env::temp_dir().join(format!("cfmmr-read-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let path = dir.join(format!(
        "{:?}-{chunk_bytes}.mcap",
        std::thread::current().id()
    ));
    let options = crate::record::RecordOptions {
        chunk_bytes,
        ..Default::default()
    };
    let mut r = Recorder::create_with(&path, &options).unwrap();
    let mut ids = vec![r.add_channel("/a", "t/msg/A", "uint64 a\n").unwrap()];
    if channels > 1 {
        ids.push(r.add_channel("/b", "t/msg/B", "uint64 b\n").unwrap());
    }
    r.metadata("run", BTreeMap::from([("k".to_owned(), "v".to_owned())]))
        .unwrap();
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    for i in 0..3000u64 {
        let payload = xorshift_payload(&mut x, 128);
        r.write(ids[i as usize % ids.len()], i, i, &payload)
            .unwrap();
    }
    r.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let _ = std::fs::remove_file(&path);
    bytes
}

/// [`recording`] on two channels in the recorder's default chunks (768 KiB: a few).
fn sample_file() -> Vec<u8> {
    recording(2, crate::record::RecordOptions::default().chunk_bytes)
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

/// 3000 messages of 1 KiB on one channel in chunks of 64 KiB: about 47 chunks.
fn many_chunks() -> Vec<u8> {
    recording(1, 64 * 1024)
}

/// The records of `bytes` from `from` as (opcode, offset, length), up to the footer.
fn frames(bytes: &[u8], from: u64) -> Vec<(u8, u64, u64)> {
    let limits = Limits::for_file(bytes.len() as u64);
    let mut at = from;
    let mut out = Vec::new();
    while let Ok(f) = frame::frame_at(bytes, at, bytes.len() as u64, limits) {
        out.push((f.opcode, f.offset, f.len));
        if f.opcode == op::FOOTER {
            break;
        }
        at = f.end();
    }
    out
}

/// Where the summary section starts, from the footer.
fn summary_start(bytes: &[u8]) -> usize {
    let at = bytes.len() - 8 - 29 + 9;
    u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize
}

#[test]
fn a_damaged_chunk_in_the_middle_is_skipped_and_the_rest_read() {
    let whole = many_chunks();
    let chunks: Vec<_> = frames(&whole, 8)
        .into_iter()
        .filter(|f| f.0 == op::CHUNK)
        .collect();
    assert!(chunks.len() > 30, "{} chunks", chunks.len());
    let (_, at, len) = chunks[chunks.len() / 2];
    let mut bytes = whole.clone();
    bytes[(at + len / 2) as usize] ^= 0x40;
    let scan = count(&bytes).unwrap();
    assert!(scan.messages >= 2700, "{scan:?}");
    assert_eq!(scan.gaps.len(), 1, "{scan:?}");
    let g = &scan.gaps[0];
    assert_eq!(g.at_byte, at);
    assert_eq!(g.resumed_by, Some("the summary's index"));
    assert_eq!(g.resumed_at_byte, Some(chunks[chunks.len() / 2 + 1].1));
    assert_eq!(g.messages_lost, Some(3000 - scan.messages), "{g:?}");
    let (from, to) = (g.from_log_time_ns.unwrap(), g.to_log_time_ns.unwrap());
    assert_eq!(to - from - 1, 3000 - scan.messages, "{g:?}");
    let damage = scan.damage.unwrap();
    assert!(
        damage.contains("CRC") && damage.contains("resumed"),
        "{damage}"
    );

    // Without a footer the next chunk is found by a scan, and what was lost is not known.
    let n = bytes.len();
    bytes[n - 1] ^= 0xFF;
    let scan = count(&bytes).unwrap();
    assert!(scan.messages >= 2700, "{scan:?}");
    assert_eq!(scan.gaps[0].resumed_by, Some("scan"), "{scan:?}");
    assert_eq!(
        scan.gaps[0].resumed_at_byte,
        Some(chunks[chunks.len() / 2 + 1].1)
    );
    assert_eq!(scan.gaps[0].messages_lost, None);
    assert!(
        scan.bookkeeping
            .iter()
            .any(|p| p.starts_with("Footer: none")),
        "{scan:?}"
    );
}

#[test]
fn a_file_cut_in_the_middle_of_a_chunk_reports_where() {
    let whole = many_chunks();
    let scan = count(&whole[..whole.len() * 2 / 3]).unwrap();
    assert!(scan.messages > 1500 && scan.messages < 2100, "{scan:?}");
    let g = scan.gaps.last().unwrap();
    assert_eq!(g.resumed_at_byte, None);
    assert!(g.reason.contains("cut short"), "{g:?}");
}

#[test]
fn a_length_field_of_4_gib_is_damage_not_an_allocation() {
    let whole = many_chunks();
    // The Metadata record of the data section, and the MetadataIndex of the summary: their name
    // lengths (the first field after the record header, after two u64 for the index).
    let meta = frames(&whole, 8)
        .into_iter()
        .find(|f| f.0 == op::METADATA)
        .unwrap();
    let mut bytes = whole.clone();
    let at = meta.1 as usize + 9;
    bytes[at..at + 4].copy_from_slice(&[0xFF; 4]);
    let scan = count(&bytes).unwrap();
    assert_eq!(scan.gaps.len(), 1, "{scan:?}");
    assert!(
        scan.gaps[0].reason.contains("Metadata record: field name"),
        "{scan:?}"
    );
    assert!(
        scan.messages == 3000,
        "the chunks after it are read: {scan:?}"
    );

    let index = frames(&whole, summary_start(&whole) as u64)
        .into_iter()
        .find(|f| f.0 == op::METADATA_INDEX)
        .unwrap();
    let mut bytes = whole.clone();
    let at = index.1 as usize + 9 + 16;
    bytes[at..at + 4].copy_from_slice(&[0xFF; 4]);
    let scan = count(&bytes).unwrap();
    assert_eq!(scan.messages, 3000);
    assert!(
        scan.bookkeeping
            .iter()
            .any(|p| p.contains("MetadataIndex record: field name")),
        "{scan:?}"
    );
}

#[test]
fn the_files_bookkeeping_is_checked_naming_record_and_field() {
    let whole = many_chunks();
    assert_eq!(count(&whole).unwrap().bookkeeping, Vec::<String>::new());
    let start = summary_start(&whole);
    let summary = frames(&whole, start as u64);
    let first = |opcode| summary.iter().find(|f| f.0 == opcode).unwrap().1 as usize + 9;
    let footer = whole.len() - 8 - 29 + 9;
    let patch = |at: usize, value: u64| {
        let mut b = whole.clone();
        b[at..at + 8].copy_from_slice(&value.to_le_bytes());
        b
    };
    let cases = [
        // A chunk index's chunk_start_offset (its third u64).
        (
            patch(first(op::CHUNK_INDEX) + 16, 12345),
            "ChunkIndex 0: chunk_start_offset 12345",
        ),
        (
            patch(footer, (whole.len() / 2) as u64),
            "Footer: summary_start",
        ),
        (
            patch(footer, 1 << 62),
            "Footer: summary_start 4611686018427387904 is outside",
        ),
        (
            patch(first(op::STATISTICS), 3001),
            "Statistics: message_count 3001",
        ),
        // A chunk index's message_start_time.
        (
            patch(first(op::CHUNK_INDEX), 7),
            "): message_start_time 7, the chunk's is 0",
        ),
    ];
    for (bytes, expected) in cases {
        let scan = count(&bytes).unwrap();
        assert_eq!(scan.messages, 3000);
        assert!(
            scan.bookkeeping.iter().any(|p| p.contains(expected)),
            "{expected}: {:?}",
            scan.bookkeeping
        );
        let damage = scan.damage.unwrap_or_default();
        assert!(damage.contains("bookkeeping"), "{damage}");
    }
    // A message index entry pointing elsewhere in its chunk.
    let mi = frames(&whole, 8)
        .into_iter()
        .find(|f| f.0 == op::MESSAGE_INDEX)
        .unwrap();
    let bytes = patch(mi.1 as usize + 9 + 2 + 4 + 8, 3);
    let scan = count(&bytes).unwrap();
    assert!(
        scan.bookkeeping
            .iter()
            .any(|p| p.contains("MessageIndex at byte") && p.contains("entry 0")),
        "{:?}",
        scan.bookkeeping
    );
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
        // Whatever is delivered is the file's messages as written, in order, unaltered: all of
        // them up to a gap, then those of the intact chunks after it.
        static ORIGINAL: std::sync::OnceLock<Vec<(u64, Vec<u8>)>> = std::sync::OnceLock::new();
        let original = ORIGINAL.get_or_init(|| {
            let mut v = Vec::new();
            read_log_bytes(FILE.get_or_init(sample_file), "t", |m| {
                v.push((m.log_time_ns, m.data.to_vec()));
            })
            .unwrap();
            v
        });
        let mut next = 0usize;
        let mut altered = None;
        let mut delivered = 0u64;
        let result = read_log_bytes(&bytes, "t", |m| {
            // The sample's log times are its message indexes 0..3000.
            let i = m.log_time_ns as usize;
            if i < next || original.get(i).is_none_or(|(_, d)| d[..] != m.data[..]) {
                altered.get_or_insert(delivered);
            }
            next = i + 1;
            delivered += 1;
        });
        prop_assert_eq!(altered, None);
        if let Ok(scan) = result {
            prop_assert!(scan.messages <= 3000);
            // Anything short of every message is reported as damage.
            if scan.messages < 3000 {
                prop_assert!(scan.damage.is_some());
                prop_assert!(!scan.gaps.is_empty());
            }
        }
    }
}
