//! Recovery of a recording whose writer died before it finished the file (SIGKILL, power cut):
//! every message before the damage is rewritten into a whole MCAP file, channels, schemas and
//! metadata as they were, and the summary section and indexes that the writer never wrote are
//! added. The recorder closes a chunk every `record.flush_ms`, so a killed recorder loses at most
//! that much.

//!
//! Without the `mcap` feature only [`Recovered`], what a recovery reports, is here.

#[cfg(feature = "mcap")]
pub use with_mcap::{RecoverError, recover};

/// What a recovery did.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Recovered {
    /// Messages rewritten (all that could be read).
    pub messages: u64,
    /// Channels rewritten.
    pub channels: u64,
    /// What had stopped the read of the damaged file (`None`: it was whole, nothing was done).
    pub damage: Option<String>,
    /// Size of the damaged file (bytes).
    pub bytes_before: u64,
    /// Size of the recovered file (bytes).
    pub bytes_after: u64,
}

#[cfg(feature = "mcap")]
mod with_mcap {
    use super::Recovered;
    use crate::read::{LogChannel, LogError, read_log};
    use crate::record::{RecordError, RecordOptions, Recorder};
    use std::collections::BTreeMap;
    use std::path::{Path, PathBuf};
    use thiserror::Error;

    /// Recovery failed: the file could not be read at all, or the new one could not be written.
    #[derive(Debug, Error)]
    pub enum RecoverError {
        /// Reading the damaged file.
        #[error(transparent)]
        Read(#[from] LogError),
        /// Writing the recovered file.
        #[error(transparent)]
        Write(#[from] RecordError),
        /// Putting the recovered file in place of the damaged one.
        #[error("cannot replace {path}: {source}")]
        Replace {
            /// The path.
            path: String,
            /// The I/O error.
            source: std::io::Error,
        },
    }

    /// Declares `c` in the recovered file exactly as the damaged one had it.
    fn declare(out: &mut Recorder, c: &LogChannel) -> Result<u16, RecordError> {
        out.add_channel_as(
            &c.topic,
            &c.schema_name,
            &c.schema_encoding,
            &c.schema_data,
            &c.message_encoding,
        )
    }

    /// Recovers `path` in place when it is damaged or unfinished; a whole file is left as it is.
    pub fn recover(path: &Path) -> Result<Recovered, RecoverError> {
        let scan = read_log(path, |_| {})?;
        if scan.damage.is_none() {
            return Ok(Recovered {
                messages: scan.messages,
                channels: scan.channels.len() as u64,
                damage: None,
                bytes_before: scan.bytes,
                bytes_after: scan.bytes,
            });
        }
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".recovering");
        let tmp = PathBuf::from(tmp);
        let mut out = Recorder::create_with(&tmp, &RecordOptions::default())?;
        // Old channel id -> new; a channel is declared before its first message, as in the original.
        let mut ids: BTreeMap<u16, u16> = BTreeMap::new();
        let mut failure: Option<RecordError> = None;
        let mut messages = 0u64;
        let scan = read_log(path, |m| {
            if failure.is_some() {
                return;
            }
            let c = m.channel;
            let id = match ids.get(&c.id) {
                Some(id) => *id,
                None => match declare(&mut out, c) {
                    Ok(id) => {
                        ids.insert(c.id, id);
                        id
                    }
                    Err(e) => {
                        failure = Some(e);
                        return;
                    }
                },
            };
            match out.write_raw(id, m.sequence, m.log_time_ns, m.publish_time_ns, m.data) {
                Ok(()) => messages += 1,
                Err(e) => failure = Some(e),
            }
        })?;
        if let Some(e) = failure {
            let _ = std::fs::remove_file(&tmp);
            return Err(e.into());
        }
        // Channels that had no message yet, and the metadata.
        for c in scan.channels.values().filter(|c| !ids.contains_key(&c.id)) {
            declare(&mut out, c)?;
        }
        for (name, entries) in &scan.metadata {
            out.metadata(name, entries.clone())?;
        }
        out.finish()?;
        std::fs::rename(&tmp, path).map_err(|source| RecoverError::Replace {
            path: path.display().to_string(),
            source,
        })?;
        let bytes_after = std::fs::metadata(path).map_or(0, |m| m.len());
        Ok(Recovered {
            messages,
            channels: scan.channels.len() as u64,
            damage: scan.damage,
            bytes_before: scan.bytes,
            bytes_after,
        })
    }
}

#[cfg(all(test, feature = "mcap"))]
mod tests {
    use super::*;
    use crate::read::read_log;
    use crate::record::Recorder;
    use std::collections::BTreeMap;

    #[test]
    fn an_unfinished_file_is_recovered_up_to_its_last_flushed_chunk() {
        let dir = std::env::temp_dir().join(format!("cfmmr-recover-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("cut.mcap");
        let mut r = Recorder::create(&path).unwrap();
        let a = r.add_channel("/a", "t/msg/A", "uint64 a\n").unwrap();
        let json = r.add_json_channel("/events", "t.Event", "{}").unwrap();
        let _quiet = r.add_channel("/quiet", "t/msg/Q", "uint64 q\n").unwrap();
        r.metadata("run", BTreeMap::from([("k".to_owned(), "v".to_owned())]))
            .unwrap();
        for i in 0..1000u64 {
            r.write(a, i, i + 1, &i.to_le_bytes()).unwrap();
        }
        r.write_json(json, 5, r#"{"kind":"x"}"#).unwrap();
        r.flush().unwrap();
        // Written after the last flush: lost with the process.
        for i in 1000..1010u64 {
            r.write(a, i, i, &i.to_le_bytes()).unwrap();
        }
        // The process dies: the file stays as it was at the last flush (no summary, no end).
        std::mem::forget(r);
        assert!(read_log(&path, |_| {}).unwrap().damage.is_some());

        let rec = recover(&path).unwrap();
        assert_eq!(rec.messages, 1001, "{rec:?}");
        assert!(rec.damage.is_some());
        let mut steps = Vec::new();
        let scan = read_log(&path, |m| {
            if m.channel.topic == "/a" {
                assert_eq!(m.publish_time_ns, m.log_time_ns + 1);
                steps.push(u64::from_le_bytes(m.data[4..12].try_into().unwrap()));
            }
        })
        .unwrap();
        assert_eq!(scan.damage, None, "the recovered file is whole");
        assert_eq!(steps, (0..1000).collect::<Vec<_>>());
        let topics: Vec<_> = scan.channels.values().map(|c| c.topic.as_str()).collect();
        assert_eq!(topics.len(), 3, "{topics:?}");
        assert!(topics.contains(&"/quiet"));
        let a_schema = scan.channels.values().find(|c| c.topic == "/a").unwrap();
        assert_eq!(a_schema.schema_data, b"uint64 a\n");
        assert_eq!(scan.metadata["run"]["k"], "v");
        // A whole file is left alone.
        let again = recover(&path).unwrap();
        assert_eq!(again.damage, None);
        assert_eq!(again.bytes_before, again.bytes_after);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
