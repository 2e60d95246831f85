//! Ownership of what two runs must never share: a run id (its service prefix) and a recording's
//! file. A claim is an exclusive `flock` held for as long as its owner lives; the kernel drops it
//! when the owner dies, however it dies, so a stale owner's claim is simply free to take.
//!
//! A run id's claim is the lock file `<tmp>/cfmmr-<run_id>.lock`, holding the owner's pid; the
//! run directory `<tmp>/cfmmr-<run_id>/` belongs to it. Taking a claim whose owner died also
//! removes what it left there, and [`sweep`] does so for every dead run at once.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, Write};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// A claim could not be taken.
#[derive(Debug, Error)]
pub enum ClaimError {
    /// A live run owns it.
    #[error("{what} is in use by a live run (pid {pid})")]
    Taken {
        /// What was claimed, in words (`run id r1`, `recording /tmp/a.mcap`).
        what: String,
        /// The owner's process id, as its lock file says (0 when it does not say).
        pid: u32,
    },
    /// The lock file could not be made.
    #[error("cannot claim {what}: {path}: {source}")]
    Io {
        /// What was claimed.
        what: String,
        /// The lock file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// An exclusive claim, held until dropped (or until its process dies).
#[derive(Debug)]
pub struct Claim {
    /// The locked file: the claim lasts as long as it is open.
    _file: File,
    /// The lock file to remove when the claim is given up (run ids; a recording is kept).
    remove: Option<PathBuf>,
}

/// The lock file of run id `run_id`.
pub fn run_lock_path(run_id: &str) -> PathBuf {
    std::env::temp_dir().join(format!("cfmmr-{run_id}.lock"))
}

/// The run directory of run id `run_id`: the resolved config, the roster.
pub fn run_dir(run_id: &str) -> PathBuf {
    std::env::temp_dir().join(format!("cfmmr-{run_id}"))
}

/// Takes the exclusive lock of `file` (`flock`) without waiting; false when another holds it.
fn try_lock(file: &File) -> std::io::Result<bool> {
    match file.try_lock() {
        Ok(()) => Ok(true),
        Err(TryLockError::WouldBlock) => Ok(false),
        Err(TryLockError::Error(e)) => Err(e),
    }
}

/// The pid a lock file names.
fn owner_pid(file: &mut File) -> u32 {
    let mut text = String::new();
    let _ = file.rewind();
    let _ = file.take(32).read_to_string(&mut text);
    text.trim().parse().unwrap_or(0)
}

impl Claim {
    /// Claims run id `run_id` for this process. When its last owner died, what that owner left
    /// in the run directory is removed first.
    pub fn run_id(run_id: &str) -> Result<Self, ClaimError> {
        let what = format!("run id {run_id}");
        let path = run_lock_path(run_id);
        let io = |source| ClaimError::Io {
            what: what.clone(),
            path: path.display().to_string(),
            source,
        };
        // The lock file may be removed by its owner between our open and our lock: then the
        // lock we got is on a file nobody else will see, and we try again on the new one.
        loop {
            let mut file = OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(&path)
                .map_err(io)?;
            if !try_lock(&file).map_err(io)? {
                let pid = owner_pid(&mut file);
                return Err(ClaimError::Taken { what, pid });
            }
            let same = std::fs::metadata(&path)
                .ok()
                .zip(file.metadata().ok())
                .is_some_and(|(a, b)| a.ino() == b.ino() && a.dev() == b.dev());
            if !same {
                continue;
            }
            let _ = std::fs::remove_dir_all(run_dir(run_id));
            file.set_len(0).map_err(io)?;
            file.rewind().map_err(io)?;
            writeln!(file, "{}", std::process::id()).map_err(io)?;
            return Ok(Self {
                _file: file,
                remove: Some(path),
            });
        }
    }

    /// Claims the recording at `path` for this process: refused while another live run writes
    /// it. The file is made if it does not exist, and never truncated here. A path that is not
    /// a regular file (a device such as `/dev/full`, a pipe) cannot be shared meaningfully and is
    /// not claimed.
    pub fn recording(path: &Path) -> Result<Option<Self>, ClaimError> {
        let what = format!("recording {}", path.display());
        if std::fs::metadata(path).is_ok_and(|m| !m.is_file()) {
            return Ok(None);
        }
        let io = |source| ClaimError::Io {
            what: what.clone(),
            path: path.display().to_string(),
            source,
        };
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)
            .map_err(io)?;
        if !try_lock(&file).map_err(io)? {
            return Err(ClaimError::Taken { what, pid: 0 });
        }
        Ok(Some(Self {
            _file: file,
            remove: None,
        }))
    }
}

impl Drop for Claim {
    fn drop(&mut self) {
        // Removed while still locked: a waiter that opened it before sees another inode and
        // tries again (see `run_id`).
        if let Some(path) = self.remove.take() {
            let _ = std::fs::remove_file(path);
        }
        // The file closes after this, and the lock with it.
    }
}

/// Removes what every dead run left behind (its run directory and lock file): each lock file of
/// this machine's temporary directory whose claim is free. Live runs are left alone.
pub fn sweep() -> usize {
    let Ok(entries) = std::fs::read_dir(std::env::temp_dir()) else {
        return 0;
    };
    let mut swept = 0;
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(run_id) = name
            .to_str()
            .and_then(|n| n.strip_prefix("cfmmr-"))
            .and_then(|n| n.strip_suffix(".lock"))
        else {
            continue;
        };
        // Taking the claim removes the dead run's directory; dropping it, the lock file.
        if Claim::run_id(run_id).is_ok() {
            swept += 1;
        }
    }
    swept
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_id_has_one_owner_and_a_freed_claim_is_taken_again() {
        let id = format!("claimtest-{}", std::process::id());
        let first = match Claim::run_id(&id) {
            Ok(c) => c,
            Err(e) => panic!("{e}"),
        };
        // flock is per open file: a second open in this process is refused as another owner.
        match Claim::run_id(&id) {
            Err(ClaimError::Taken { pid, .. }) => assert_eq!(pid, std::process::id()),
            other => panic!("{other:?}"),
        }
        std::fs::create_dir_all(run_dir(&id)).unwrap_or_else(|e| panic!("{e}"));
        drop(first);
        assert!(!run_lock_path(&id).exists(), "the lock file is removed");
        let again = Claim::run_id(&id).unwrap_or_else(|e| panic!("{e}"));
        assert!(!run_dir(&id).exists(), "the stale run directory is removed");
        drop(again);
    }

    #[test]
    fn a_recording_has_one_writer() {
        let path = std::env::temp_dir().join(format!("claimtest-{}.mcap", std::process::id()));
        let first = Claim::recording(&path).unwrap_or_else(|e| panic!("{e}"));
        assert!(first.is_some());
        assert!(matches!(
            Claim::recording(&path),
            Err(ClaimError::Taken { .. })
        ));
        drop(first);
        assert!(Claim::recording(&path).is_ok_and(|c| c.is_some()));
        assert!(Claim::recording(Path::new("/dev/null")).is_ok_and(|c| c.is_none()));
        let _ = std::fs::remove_file(&path);
    }
}
