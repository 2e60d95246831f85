//! The readers on damaged files, through the real binary: `check` judges the file's own
//! bookkeeping, `replay --verify` and `--resimulate` refuse to overclaim (`partial`,
//! `--allow-partial`), every reader reads past a damaged chunk and reports the gap, and no length
//! field read from a file drives an allocation, under a 1 GiB address-space limit.

use crate::record::record_lockstep_for;
use crate::{cfmmr, cfmmr_json, scratch, shared_machine, stdout};
use serde_json::Value;
use std::path::{Path, PathBuf};

/// The records of `bytes` from `from` as (opcode, offset, body length), up to the footer.
fn frames(bytes: &[u8], from: usize) -> Vec<(u8, usize, usize)> {
    let mut at = from;
    let mut out = Vec::new();
    while at + 9 <= bytes.len() {
        let op = bytes[at];
        let mut len = [0u8; 8];
        len.copy_from_slice(&bytes[at + 1..at + 9]);
        let len = u64::from_le_bytes(len) as usize;
        out.push((op, at, len));
        if op == 0x02 || at + 9 + len > bytes.len() {
            break;
        }
        at += 9 + len;
    }
    out
}

/// Where the footer's summary_start field is.
fn footer_field(bytes: &[u8]) -> usize {
    bytes.len() - 8 - 29 + 9
}

fn summary_start(bytes: &[u8]) -> usize {
    let at = footer_field(bytes);
    let mut b = [0u8; 8];
    b.copy_from_slice(&bytes[at..at + 8]);
    u64::from_le_bytes(b) as usize
}

/// `cfmmr check FILE` with a data-age contract no run misses: the file is what is judged here,
/// not this shared machine's timing.
fn check(file: &str) -> std::process::Output {
    cfmmr(["check", file, "--max-data-age-us", "1e9"])
}

/// A lockstep recording of `duration_s` and its bytes.
fn recording(name: &str, duration_s: &str) -> (PathBuf, Vec<u8>) {
    let dir = scratch(name);
    let path = dir.join("run.mcap");
    record_lockstep_for(&path, name, duration_s);
    match std::fs::read(&path) {
        Ok(b) => (dir, b),
        Err(e) => panic!("{e}"),
    }
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> String {
    let p = dir.join(name);
    if let Err(e) = std::fs::write(&p, bytes) {
        panic!("{e}");
    }
    p.display().to_string()
}

#[test]
fn check_fails_a_file_whose_indexes_or_footer_disagree_naming_the_field() {
    let _machine = shared_machine();
    let (dir, whole) = recording("readers-bookkeeping", "3");
    let path = write(&dir, "whole.mcap", &whole);
    let out = check(&path);
    assert_eq!(out.status.code(), Some(0), "{}", stdout(&out));
    assert!(
        stdout(&out).contains("file         PASS"),
        "{}",
        stdout(&out)
    );
    let chunk_index = frames(&whole, summary_start(&whole))
        .into_iter()
        .find(|f| f.0 == 0x08)
        .map_or(0, |f| f.1 + 9);
    assert!(chunk_index > 0);
    let patch = |at: usize, value: u64| {
        let mut b = whole.clone();
        b[at..at + 8].copy_from_slice(&value.to_le_bytes());
        b
    };
    let footer = footer_field(&whole);
    for (name, bytes, expected) in [
        // A chunk index's chunk_start_offset (its third u64), as the issue measured.
        (
            "chunk-index.mcap",
            patch(chunk_index + 16, 12345),
            "chunk_start_offset 12345",
        ),
        (
            "summary-half.mcap",
            patch(footer, (whole.len() / 2) as u64),
            "Footer: summary_start",
        ),
        (
            "summary-2-62.mcap",
            patch(footer, 1 << 62),
            "summary_start 4611686018427387904",
        ),
    ] {
        let file = write(&dir, name, &bytes);
        let out = check(&file);
        let text = stdout(&out);
        assert_eq!(out.status.code(), Some(1), "{name}: {text}");
        assert!(
            text.contains("file         FAIL") && text.contains(expected),
            "{name}: {text}"
        );
        // Every message is still read: the data section is intact.
        let (code, j) = cfmmr_json(&["jitter", &file, "--json"]);
        assert_eq!(code, Some(0), "{name}: {j}");
        assert_eq!(j["gaps"], Value::Array(Vec::new()), "{name}: {j}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn one_damaged_chunk_in_the_middle_loses_that_chunk_only_and_verify_says_partial() {
    let _machine = shared_machine();
    let (dir, whole) = recording("readers-mid-chunk", "10");
    let chunks: Vec<_> = frames(&whole, 8)
        .into_iter()
        .filter(|f| f.0 == 0x06)
        .collect();
    assert!(chunks.len() >= 10, "{} chunks", chunks.len());
    let (_, at, len) = chunks[chunks.len() / 2];
    let mut bytes = whole.clone();
    bytes[at + 9 + len / 2] ^= 0x40;
    let path = write(&dir, "mid.mcap", &whole);
    let (_, all) = cfmmr_json(&["jitter", &path, "--json"]);
    let file = write(&dir, "mid.mcap", &bytes);
    let (code, j) = cfmmr_json(&["jitter", &file, "--json"]);
    assert_eq!(code, Some(0), "{j}");
    let (read, total) = (j["messages"].as_u64(), all["messages"].as_u64());
    let (Some(read), Some(total)) = (read, total) else {
        panic!("{j}")
    };
    assert!(read * 10 >= total * 9, "read {read} of {total}");
    let gaps = j["gaps"].as_array().cloned().unwrap_or_default();
    assert_eq!(gaps.len(), 1, "{j}");
    assert_eq!(gaps[0]["at_byte"], at as u64, "{j}");
    assert_eq!(gaps[0]["messages_lost"], total - read, "{j}");
    assert!(
        gaps[0]["from_log_time_ns"].is_u64() && gaps[0]["to_log_time_ns"].is_u64(),
        "{j}"
    );
    // The nodes' figures cover the rest of the run: the plant's loops after the gap count.
    let loops = j["nodes"][0]["execution"]["count"].as_u64().unwrap_or(0);
    assert!(loops >= 9000, "{j}");

    let out = check(&file);
    assert_eq!(out.status.code(), Some(1), "{}", stdout(&out));
    assert!(
        stdout(&out).contains("recording    FAIL"),
        "{}",
        stdout(&out)
    );

    let (code, v) = cfmmr_json(&["replay", "--verify", &file, "--json"]);
    assert_eq!(code, Some(1), "{v}");
    assert_eq!(v["verified"], false, "{v}");
    let partial = v["partial"].as_str().unwrap_or_default().to_owned();
    assert!(partial.ends_with("of 50000 outputs compared"), "{v}");
    let (code, w) = cfmmr_json(&["replay", "--verify", &file, "--json", "--allow-partial"]);
    assert_eq!(code, Some(0), "{w}");
    assert_eq!(w["partial"], v["partial"], "{w}");
    let (code, r) = cfmmr_json(&[
        "report",
        &file,
        "--json",
        "--out",
        &dir.join("rep").display().to_string(),
    ]);
    assert_eq!(code, Some(0), "{r}");
    assert!(r["damage"].is_string(), "{r}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn resimulate_of_a_cut_file_is_partial_with_its_damage_and_fails_unless_allowed() {
    let _machine = shared_machine();
    let (dir, whole) = recording("readers-cut", "3");
    let file = write(&dir, "cut.mcap", &whole[..whole.len() / 3]);
    let (code, r) = cfmmr_json(&["replay", "--resimulate", &file, "--json"]);
    assert_eq!(code, Some(1), "{r}");
    let partial = r["partial"].as_str().unwrap_or_default();
    assert!(partial.ends_with("of 3000 steps compared"), "{r}");
    assert!(
        r["damage"]
            .as_str()
            .is_some_and(|d| d.contains("cut short")),
        "{r}"
    );
    assert_eq!(r["gaps"].as_array().map(Vec::len), Some(1), "{r}");
    let out = cfmmr(["replay", "--resimulate", &file, "--allow-partial"]);
    let text = stdout(&out);
    assert_eq!(out.status.code(), Some(0), "{text}");
    assert!(
        text.contains("  partial: ") && text.contains("  damage: "),
        "{text}"
    );
    // The whole file: nothing partial, exit 0.
    let file = write(&dir, "whole.mcap", &whole);
    let (code, r) = cfmmr_json(&["replay", "--resimulate", &file, "--json"]);
    assert_eq!(code, Some(0), "{r}");
    assert_eq!(r["partial"], Value::Null, "{r}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_length_field_of_4_gib_never_aborts_a_reader_under_a_1_gib_limit() {
    let _machine = shared_machine();
    let (dir, whole) = recording("readers-lengths", "3");
    let start = summary_start(&whole);
    let data = frames(&whole, 8);
    let summary = frames(&whole, start);
    let first = |frames: &[(u8, usize, usize)], op: u8| {
        frames.iter().find(|f| f.0 == op).map_or(0, |f| f.1 + 9)
    };
    // The first string length of each: Metadata's name; MetadataIndex's name after two u64;
    // Schema's name after its u16 id; Channel's topic after two u16.
    let cases = [
        ("metadata-name", first(&data, 0x0C)),
        ("metadata-index-name", first(&summary, 0x0D) + 16),
        ("summary-schema-name", first(&summary, 0x03) + 2),
        ("summary-channel-topic", first(&summary, 0x04) + 4),
    ];
    let exe = env!("CARGO_BIN_EXE_cfmmr");
    for (name, at) in cases {
        assert!(at > 16, "{name}: no such record");
        let mut bytes = whole.clone();
        bytes[at..at + 4].copy_from_slice(&[0xFF; 4]);
        let file = write(&dir, &format!("{name}.mcap"), &bytes);
        for reader in [
            "check",
            "jitter",
            "replay --verify",
            "report --json --out rep",
        ] {
            let line = format!("ulimit -v 1048576; exec {exe} {reader} {file} > /dev/null 2>&1");
            let status = match std::process::Command::new("sh")
                .arg("-c")
                .arg(&line)
                .current_dir(&dir)
                .status()
            {
                Ok(s) => s,
                Err(e) => panic!("sh: {e}"),
            };
            // Refused or reported, never an abort: 0, 1 (damage found) or 2 (not usable).
            assert!(
                matches!(status.code(), Some(0..=2)),
                "{name}: {reader}: {status:?}"
            );
            if reader.starts_with("check") {
                assert_eq!(
                    status.code(),
                    Some(1),
                    "{name}: check passes a damaged file"
                );
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A clean real-time run is complete and whole: its summary observes a step or two fewer than
/// the plant ran (it starts at the first kinematic status), which must not read as a cut run.
#[test]
fn a_clean_real_time_recording_is_complete_whole_and_not_partial() {
    let _machine = shared_machine();
    let dir = scratch("readers-realtime");
    let path = dir.join("rt.mcap").display().to_string();
    let run_id = format!("readers-rt-{}", std::process::id());
    let scout = crate::scout().display().to_string();
    let out = cfmmr([
        "launch",
        &scout,
        "--duration-s",
        "2",
        "--run-id",
        &run_id,
        "--record",
        &path,
    ]);
    assert!(out.status.success(), "{}", crate::stderr(&out));
    // Generous contracts: this shared machine's timing is not what is tested here.
    let (_, v) = cfmmr_json(&[
        "check",
        &path,
        "--max-misses",
        "100000",
        "--max-data-age-us",
        "1e9",
        "--json",
    ]);
    let rows = v["nodes"].as_array().cloned().unwrap_or_default();
    for row in ["recording", "file", "run"] {
        let r = rows.iter().find(|n| n["node"] == row);
        assert!(r.is_some_and(|r| r["verdict"] == "pass"), "{row}: {v}");
    }
    let (code, r) = cfmmr_json(&["replay", "--resimulate", &path, "--json"]);
    assert_eq!(code, Some(0), "{r}");
    assert_eq!(r["partial"], Value::Null, "{r}");
    // Every log time is the sample's CLOCK_MONOTONIC stamp moved to CLOCK_REALTIME by one
    // offset, which the `run` metadata holds.
    let mut offsets = std::collections::BTreeSet::new();
    let mut metadata = None;
    let scan = cfmmr_telemetry::read::read_log(std::path::Path::new(&path), |m| {
        if m.channel.topic == "truth" && m.data.len() >= 4 + 24 {
            let mut stamp = [0u8; 8];
            stamp.copy_from_slice(&m.data[4 + 16..4 + 24]);
            offsets.insert(m.log_time_ns.wrapping_sub(u64::from_le_bytes(stamp)));
        }
    });
    if let Ok(scan) = scan {
        metadata = scan.metadata.get("run").cloned();
    }
    assert_eq!(offsets.len(), 1, "{offsets:?}");
    let run = metadata.unwrap_or_default();
    let offset = run
        .get("log_time_offset_ns")
        .and_then(|v| v.parse::<u64>().ok());
    assert_eq!(offset, offsets.first().copied(), "{run:?}");
    assert!(
        run.contains_key("epoch_wall_ns") && run.contains_key("epoch_ns"),
        "{run:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `replay` streams the file (a first pass finds the topics and the span, each pass reads it
/// again through a reorder buffer): every wire message is sent, in log-time order, and a window
/// cut with `--start-offset-s` and `--duration-s` holds its share of them.
#[test]
fn replay_streams_the_file_in_log_time_order_and_cuts_its_window() {
    let _machine = shared_machine();
    let (dir, _) = recording("replay-stream", "3");
    let file = dir.join("run.mcap").display().to_string();
    let run_id = format!("replay-stream-{}", std::process::id());
    let replay = |extra: &[&str]| {
        let mut args = vec![
            "replay", &file, "--rate", "0", "--json", "--run-id", &run_id,
        ];
        args.extend_from_slice(extra);
        let (code, v) = cfmmr_json(&args);
        assert_eq!(code, Some(0), "{v}");
        assert_eq!(v["out_of_order"], 0, "{v}");
        v
    };
    let whole = replay(&[]);
    // 3000 plant steps: sensors, truth and torques of both axles every step, at least.
    let all = whole["messages"].as_u64().unwrap_or(0);
    assert!(all >= 3000 * 5, "{whole}");
    assert_eq!(whole["topics"]["truth"], 3000, "{whole}");
    let span = whole["log_span_s"].as_f64().unwrap_or(0.0);
    assert!((2.99..=3.0).contains(&span), "{whole}");
    let cut = replay(&["--start-offset-s", "1", "--duration-s", "1"]);
    let part = cut["messages"].as_u64().unwrap_or(0) as f64 / all as f64;
    assert!((0.30..=0.37).contains(&part), "{part}: {cut}");
    assert_eq!(cut["log_span_s"], 1.0, "{cut}");
    let _ = std::fs::remove_dir_all(&dir);
}
