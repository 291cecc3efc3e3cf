//! Learner checkpoints on disk: the whole [`LearnerState`] (nets, targets, Adam, step
//! counter, generator) as `learner-<steps>.ckpt`, written to a temporary file, fsynced and
//! renamed, the newest `keep` kept. Layout: magic `HECLRN01`, payload length (u64 LE),
//! CRC-32 of the payload (u32 LE), payload (the state as JSON, whose floats round-trip
//! exactly). A file that fails any check is reported, renamed `*.corrupt`, and the next
//! older one is used.

use hec_core::agent::LearnerState;
use hec_memory::persist::file::{self, io, FileError};
use std::fs;
use std::path::{Path, PathBuf};
use std::time::Duration;

const MAGIC: &[u8; 8] = b"HECLRN01";

/// Where and how often the learner saves itself.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckpointConfig {
    /// Directory of the checkpoint files (created if missing).
    pub dir: PathBuf,
    /// Time between checkpoints while training.
    pub every: Duration,
    /// Checkpoints kept (at least 1).
    pub keep: usize,
}

/// A checkpoint that cannot be written or read.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// A file operation failed.
    #[error("{op} {path}: {source}")]
    Io {
        /// What was being done.
        op: &'static str,
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The bytes are not a whole checkpoint (bad magic, length or checksum).
    #[error("corrupt checkpoint: {0}")]
    Corrupt(String),
    /// The checksum held but the payload is not a learner state.
    #[error("corrupt checkpoint: {0}")]
    Decode(#[source] serde_json::Error),
}

impl From<FileError> for CheckpointError {
    fn from(e: FileError) -> Self {
        CheckpointError::Io {
            op: e.op,
            path: e.path,
            source: e.source,
        }
    }
}

/// The bytes of a checkpoint file of `state`.
pub fn encode(state: &LearnerState) -> Vec<u8> {
    let mut out = file::unsealed();
    serde_json::to_writer(&mut out, state).expect("a learner state serialises");
    file::seal(MAGIC, &mut out);
    out
}

/// Reads the bytes of a checkpoint file.
pub fn decode(bytes: &[u8]) -> Result<LearnerState, CheckpointError> {
    let payload =
        file::unseal(MAGIC, bytes, "learner checkpoint").map_err(CheckpointError::Corrupt)?;
    serde_json::from_slice(payload).map_err(CheckpointError::Decode)
}

fn list(dir: &Path) -> Result<Vec<(u64, PathBuf)>, CheckpointError> {
    Ok(file::list_numbered(dir, "learner-", ".ckpt")?)
}

/// Writes `state` durably into `dir` and drops all but the newest `keep` checkpoints.
pub fn write(dir: &Path, state: &LearnerState, keep: usize) -> Result<PathBuf, CheckpointError> {
    fs::create_dir_all(dir).map_err(io("creating", dir))?;
    let path = dir.join(format!("learner-{:020}.ckpt", state.steps));
    file::write_durably(&path, &encode(state))?;
    for (_, old) in list(dir)?.iter().skip(keep.max(1)) {
        fs::remove_file(old).map_err(io("removing", old))?;
    }
    Ok(path)
}

/// What [`load_newest`] found.
#[derive(Debug)]
pub struct Loaded {
    /// The checkpoint used, and its state (None: the directory holds none that reads back).
    pub newest: Option<(PathBuf, LearnerState)>,
    /// Damaged files skipped (renamed `*.corrupt`), each with what was wrong.
    pub corrupt: Vec<String>,
}

/// The newest checkpoint in `dir` that reads back whole.
pub fn load_newest(dir: &Path) -> Result<Loaded, CheckpointError> {
    let mut out = Loaded {
        newest: None,
        corrupt: Vec::new(),
    };
    if !dir.exists() {
        return Ok(out);
    }
    for (_, path) in list(dir)? {
        let bytes = fs::read(&path).map_err(io("reading", &path))?;
        match decode(&bytes) {
            Ok(state) => {
                out.newest = Some((path, state));
                break;
            }
            Err(e) => {
                tracing::error!(path = %path.display(), error = %e, "learner checkpoint unreadable; trying the previous one");
                out.corrupt.push(format!("{}: {e}", path.display()));
                let mut to = path.as_os_str().to_owned();
                to.push(".corrupt");
                let _ = fs::rename(&path, to);
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hec_core::agent::NetState;
    use proptest::prelude::*;

    fn state(steps: u64) -> LearnerState {
        LearnerState {
            algo: hec_core::config::AlgoName::Optionem,
            steps,
            nets: vec![NetState {
                name: "theta1".into(),
                online: vec![0.1, -2.5e-8, f32::MIN_POSITIVE, 3.0],
                target: vec![1.0 / 3.0, 0.0, -0.0, 7.5],
                adam: None,
            }],
            rng: None,
        }
    }

    fn tempdir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("hec-ckpt-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn round_trips_exactly_and_keeps_the_newest() {
        let dir = tempdir("keep");
        for s in [10, 20, 30] {
            write(&dir, &state(s), 2).unwrap();
        }
        assert_eq!(list(&dir).unwrap().len(), 2);
        let l = load_newest(&dir).unwrap();
        let (_, got) = l.newest.unwrap();
        assert_eq!(got.steps, 30);
        assert_eq!(got.nets, state(30).nets, "floats round-trip bit for bit");
    }

    #[test]
    fn a_damaged_newest_checkpoint_falls_back_to_the_previous_one() {
        let dir = tempdir("fallback");
        write(&dir, &state(10), 2).unwrap();
        let p = write(&dir, &state(20), 2).unwrap();
        let mut b = fs::read(&p).unwrap();
        let n = b.len();
        b[n - 5] ^= 0x20;
        fs::write(&p, &b).unwrap();
        let l = load_newest(&dir).unwrap();
        assert_eq!(l.newest.unwrap().1.steps, 10);
        assert_eq!(l.corrupt.len(), 1);
    }

    proptest! {
        #[test]
        fn damaged_bytes_are_refused(cut in 0usize..10_000, at in 0usize..10_000, x in 1u8..=255) {
            let b = encode(&state(5));
            prop_assert!(decode(&b[..cut % b.len()]).is_err());
            let mut f = b.clone();
            f[at % b.len()] ^= x;
            prop_assert!(decode(&f).is_err());
        }
    }
}
