//! Durability of the memory: periodic snapshots of the whole table plus an append-only log of
//! every chunk acknowledged since, so that a restart (after `kill -9` as much as after a clean
//! stop) has every acknowledged transition exactly once.
//!
//! ## Files (in the data directory)
//!
//! - `snapshot-G.snap`: the table as it was when log generation `G` began, written to
//!   `snapshot-G.tmp`, fsynced, renamed, and the directory fsynced. Layout: magic
//!   `HECSNAP1`, payload length, CRC-32 of the payload, payload (generation, the memory's
//!   configuration, the target nets the memory plans with, the table).
//! - `wal-G.log`: the chunks stored since snapshot `G` began, one checksummed record each, in
//!   the order they were stored (see `wal`).
//!
//! - `LOCK`: held with an exclusive lock for the life of the server that owns the directory,
//!   holding its process id. A second server on the same directory refuses to start, naming
//!   that pid: two writers would each snapshot, log and retire the other's files.
//!
//! A chunk is acknowledged only after its record is written and, in the default
//! [`Durability::Sync`] mode, fsynced (records of chunks that arrive together share one
//! fsync). The newest `keep` snapshots are kept, and every log from the oldest of them on.
//!
//! ## Recovery
//!
//! The newest snapshot that reads back whole (magic, length, checksum, configuration, and the
//! table's own invariants) is loaded; every one newer that does not is reported and renamed
//! `*.corrupt`. Then every log from its generation on is replayed in order through the
//! ordinary insert. The last record of the newest log may be torn by the crash (it was never
//! acknowledged): it is dropped, reported, and cut off the file. A damaged record anywhere
//! else held an acknowledged chunk: by default the server refuses to start, naming the file
//! and the damaged stretches (as it does with a log generation missing). With
//! `allow_data_loss` it replays every good record around the damage (the log reader
//! resynchronises at the next whole record), and counts what it lost: the damaged bytes,
//! and the later chunks of the same trajectories that no longer apply. After recovery a
//! fresh snapshot is written and a new log begun.

pub(crate) mod codec;
pub mod file;
pub(crate) mod wal;

use crate::{EpisodicMemory, MemoryConfig};
use codec::{DecodeError, Reader, Writer};
use hec_core::agent::ParamSet;
use hec_core::trajectory::{Bootstrap, Chunk};
use prost::Message;
use serde::{Deserialize, Serialize};
use std::fs::{self, File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

pub use codec::DecodeError as PersistDecodeError;

/// First eight bytes of every snapshot file.
const SNAP_MAGIC: &[u8; 8] = b"HECSNAP1";

/// When an acknowledgement is sent.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Durability {
    /// After the chunk's log record is fsynced: survives a crash of the process and of the
    /// machine.
    #[default]
    Sync,
    /// After the record is handed to the operating system (fsync at most once a second):
    /// survives a crash of the process (`kill -9`), not of the machine.
    Buffered,
}

/// Where and how often the memory persists itself.
#[derive(Clone, Debug, PartialEq)]
pub struct PersistConfig {
    /// The data directory (created if missing).
    pub dir: PathBuf,
    /// When acknowledgements are sent.
    pub durability: Durability,
    /// Snapshot after this many transitions inserted since the last snapshot.
    pub snapshot_every: u64,
    /// Snapshot after this many seconds if anything was inserted since the last one.
    pub snapshot_seconds: f64,
    /// Snapshots kept (at least 1; 2 or more lets a corrupt newest one fall back).
    pub keep: usize,
    /// Start even when recovery would lose acknowledged chunks (damaged log records), with
    /// everything else recovered and the loss counted; off: refuse to start instead.
    pub allow_data_loss: bool,
}

impl PersistConfig {
    /// Defaults for `dir`: sync acknowledgements, a snapshot every 1 000 000 transitions or 60 s,
    /// the newest 2 kept.
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self {
            dir: dir.into(),
            durability: Durability::Sync,
            snapshot_every: 1_000_000,
            snapshot_seconds: 60.0,
            keep: 2,
            allow_data_loss: false,
        }
    }
}

/// A persistence failure.
#[derive(Debug, thiserror::Error)]
pub enum PersistError {
    /// A file operation failed.
    #[error("{op} {path}: {source}")]
    Io {
        /// What was being done.
        op: &'static str,
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The data directory holds a memory of another shape than the configured one.
    #[error("{path} was written by a memory with {what}; start with the same settings, or archive the data directory (`hec memory-reset --data-dir DIR`) to start empty")]
    Mismatch {
        /// The snapshot.
        path: PathBuf,
        /// What differs.
        what: String,
    },
    /// Another server holds the data directory.
    #[error(
        "{dir} is in use by another memory server ({holder}); stop that server or choose another --data-dir (the lock is held on the directory itself, so deleting its LOCK file does not release it)"
    )]
    Locked {
        /// The data directory.
        dir: PathBuf,
        /// Who holds it, as its lock file says.
        holder: String,
    },
    /// The data cannot be recovered without losing acknowledged chunks.
    #[error("cannot recover {dir}: {reason}")]
    Unrecoverable {
        /// The data directory.
        dir: PathBuf,
        /// Why.
        reason: String,
    },
}

impl From<file::FileError> for PersistError {
    fn from(e: file::FileError) -> Self {
        PersistError::Io {
            op: e.op,
            path: e.path,
            source: e.source,
        }
    }
}

fn io<'a>(op: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> PersistError + 'a {
    let f = file::io(op, path);
    move |e| f(e).into()
}

/// What recovery found and did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RecoveryReport {
    /// The snapshot loaded (None: started empty).
    pub snapshot: Option<PathBuf>,
    /// Transitions the snapshot held.
    pub from_snapshot: usize,
    /// Log records replayed.
    pub replayed_chunks: u64,
    /// Transitions they held.
    pub replayed_transitions: u64,
    /// Bytes of an incomplete last record dropped (never acknowledged).
    pub torn_tail_bytes: u64,
    /// Files found damaged, each with what was wrong (a snapshot that does not read is
    /// renamed `*.corrupt`; a damaged log is replayed around its damage and left in place).
    pub corrupt: Vec<String>,
    /// Bytes of damaged log records skipped (acknowledged chunks lost; only with
    /// `allow_data_loss`).
    pub lost_bytes: u64,
    /// Logged chunks that could not be applied (after a lost chunk of the same trajectory;
    /// only with `allow_data_loss`).
    pub unapplied_chunks: u64,
}

/// A snapshot read back.
#[derive(Debug)]
pub struct LoadedSnapshot {
    /// Its log generation.
    pub generation: u64,
    /// The target nets the memory planned with (None: none yet).
    pub targets: Option<ParamSet>,
    /// The table.
    pub memory: EpisodicMemory,
}

fn config_fields(w: &mut Writer, cfg: &MemoryConfig) {
    w.u64(cfg.capacity as u64);
    w.u64(cfg.obs_dim as u64);
    w.u64(cfg.action_dim as u64);
    w.u64(cfg.num_options as u64);
    w.f32(cfg.gamma);
    w.u8(cfg.floor as u8);
}

/// The bytes of a snapshot file of `memory` at `generation`.
pub fn encode_snapshot(
    memory: &EpisodicMemory,
    targets: Option<&ParamSet>,
    generation: u64,
) -> Vec<u8> {
    let mut buf = Vec::new();
    encode_snapshot_into(memory, targets, generation, &mut buf);
    buf
}

/// [`encode_snapshot`] into `buf` (cleared first), so that a server reuses one buffer for
/// every snapshot instead of allocating (and fragmenting its heap with) a table-sized one
/// each time.
pub fn encode_snapshot_into(
    memory: &EpisodicMemory,
    targets: Option<&ParamSet>,
    generation: u64,
    buf: &mut Vec<u8>,
) {
    let mut w = Writer {
        buf: std::mem::take(buf),
    };
    file::unsealed_into(&mut w.buf);
    w.u64(generation);
    config_fields(&mut w, memory.config());
    match targets {
        None => w.u8(0),
        Some(t) => {
            w.u8(1);
            w.bytes(&hec_proto::v1::ParamSet::from(t.clone()).encode_to_vec());
        }
    }
    memory.encode_state(&mut w);
    file::seal(SNAP_MAGIC, &mut w.buf);
    *buf = w.buf;
}

/// Why a snapshot could not be loaded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SnapshotError {
    /// The bytes are damaged or not a snapshot.
    #[error("corrupt snapshot: {0}")]
    Corrupt(String),
    /// A whole snapshot of a memory of another shape.
    #[error("{0}")]
    Mismatch(String),
}

impl From<DecodeError> for SnapshotError {
    fn from(e: DecodeError) -> Self {
        Self::Corrupt(e.0)
    }
}

/// Reads a snapshot file's bytes for a memory of `cfg` (its `max_chunk` and `replan_batch`
/// are the caller's; the rest must match the snapshot's).
pub fn decode_snapshot(bytes: &[u8], cfg: &MemoryConfig) -> Result<LoadedSnapshot, SnapshotError> {
    let payload = file::unseal(SNAP_MAGIC, bytes, "snapshot").map_err(SnapshotError::Corrupt)?;
    let mut r = Reader::new(payload);
    let generation = r.u64("generation")?;
    let mut saved = Writer::default();
    let stored = MemoryConfig {
        capacity: r.u64("capacity")? as usize,
        obs_dim: r.u64("obs_dim")? as usize,
        action_dim: r.u64("action_dim")? as usize,
        num_options: r.u64("num_options")? as usize,
        gamma: r.f32("gamma")?,
        floor: r.u8("floor")? != 0,
        ..cfg.clone()
    };
    config_fields(&mut saved, &stored);
    let mut want = Writer::default();
    config_fields(&mut want, cfg);
    if saved.buf != want.buf {
        return Err(SnapshotError::Mismatch(format!(
            "capacity {}, obs_dim {}, action_dim {}, {} options, gamma {}, floor {} (configured: capacity {}, obs_dim {}, action_dim {}, {} options, gamma {}, floor {})",
            stored.capacity, stored.obs_dim, stored.action_dim, stored.num_options, stored.gamma, stored.floor,
            cfg.capacity, cfg.obs_dim, cfg.action_dim, cfg.num_options, cfg.gamma, cfg.floor
        )));
    }
    let targets = match r.u8("targets flag")? {
        0 => None,
        1 => {
            let bytes = r.bytes("targets")?;
            let pb = hec_proto::v1::ParamSet::decode(bytes)
                .map_err(|e| SnapshotError::Corrupt(format!("targets: {e}")))?;
            Some(
                ParamSet::try_from(pb)
                    .map_err(|e| SnapshotError::Corrupt(format!("targets: {e}")))?,
            )
        }
        v => return Err(SnapshotError::Corrupt(format!("targets flag {v}"))),
    };
    let memory = EpisodicMemory::decode_state(cfg.clone(), &mut r)?;
    r.finish("snapshot")?;
    Ok(LoadedSnapshot {
        generation,
        targets,
        memory,
    })
}

/// Files of one kind in the directory, by generation, newest first.
fn list(dir: &Path, prefix: &str, suffix: &str) -> Result<Vec<(u64, PathBuf)>, PersistError> {
    Ok(file::list_numbered(dir, prefix, suffix)?)
}

fn snapshot_path(dir: &Path, gen: u64) -> PathBuf {
    dir.join(format!("snapshot-{gen:020}.snap"))
}

fn wal_path(dir: &Path, gen: u64) -> PathBuf {
    dir.join(format!("wal-{gen:020}.log"))
}

fn mark_corrupt(path: &Path) {
    let mut to = path.as_os_str().to_owned();
    to.push(".corrupt");
    if let Err(e) = fs::rename(path, &to) {
        tracing::error!(path = %path.display(), error = %e, "could not rename a corrupt file");
    }
}

/// Writes a snapshot file durably, then drops what it makes obsolete.
fn write_snapshot(dir: &Path, gen: u64, bytes: &[u8], keep: usize) -> Result<(), PersistError> {
    file::write_durably(&snapshot_path(dir, gen), bytes)?;
    let snaps = list(dir, "snapshot-", ".snap")?;
    for (_, old) in snaps.iter().skip(keep.max(1)) {
        fs::remove_file(old).map_err(io("removing", old))?;
    }
    let oldest_kept = snaps
        .iter()
        .take(keep.max(1))
        .map(|s| s.0)
        .min()
        .unwrap_or(gen);
    for (g, old) in list(dir, "wal-", ".log")? {
        if g < oldest_kept {
            fs::remove_file(&old).map_err(io("removing", &old))?;
        }
    }
    Ok(())
}

/// How many snapshots' worth of log (each at least 1 MiB) is written before the next snapshot
/// is due. A snapshot costs as many bytes as the log it retires: at 1 the disk writes twice
/// what is logged, at 2 one and a half times, while the directory grows from about five to
/// about seven snapshots' size at its peak (two kept, one being written, two logs), plus
/// what is logged while that snapshot is written.
pub const LOG_CAP_SNAPSHOTS: u64 = 2;

/// What the snapshot writer thread hands back: its buffer, and whether the write succeeded.
type SnapshotWritten = (Vec<u8>, Result<(), PersistError>);

/// The memory's files: the open log and the snapshot schedule.
pub struct Store {
    cfg: PersistConfig,
    gen: u64,
    wal_path: PathBuf,
    wal: BufWriter<File>,
    record: Writer,
    /// Records appended but not yet handed to the OS.
    dirty: bool,
    /// Records handed to the OS but not yet fsynced.
    unsynced: bool,
    last_sync: Instant,
    since_snapshot: u64,
    /// Bytes of log records written since the last snapshot.
    log_bytes: u64,
    last_snapshot: Instant,
    /// The snapshot being written, and the buffer it is written from (handed back so that
    /// the next snapshot reuses it: one table-sized buffer for the life of the store).
    writer: Option<std::thread::JoinHandle<SnapshotWritten>>,
    snapshot_buf: Vec<u8>,
    /// The size of the newest snapshot, which caps the log ([`snapshot_due`](Self::snapshot_due)).
    /// Its own field: the buffer it was encoded into is away on the writer thread between
    /// snapshots, so its length reads 0 then.
    snapshot_bytes: u64,
    snapshots: u64,
    /// The data directory's lock, held as long as the store lives.
    _lock: File,
}

impl Drop for Store {
    /// A store dropped without [`close`](Store::close) (its task aborted, or a panic) still
    /// waits for the snapshot being written before its lock is released, so that no other
    /// store can open the directory while that thread writes and retires files in it. The
    /// wait is one snapshot write at most.
    fn drop(&mut self) {
        self.join_writer();
    }
}

/// Archives the data directory `dir` for a fresh start (a new table shape): renames it to
/// `<dir>.archived-<unix seconds>` (with `-2`, `-3`, … if taken) under its lock, so that no
/// server holds it meanwhile, and returns the new path. Nothing is deleted.
pub fn archive(dir: &Path) -> Result<PathBuf, PersistError> {
    if !dir.is_dir() {
        return Err(PersistError::Io {
            op: "archiving",
            path: dir.to_path_buf(),
            source: std::io::Error::new(
                std::io::ErrorKind::NotFound,
                "no such data directory (nothing to reset)",
            ),
        });
    }
    let _lock = lock_dir(dir)?;
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "data".into());
    let mut to = dir.with_file_name(format!("{name}.archived-{secs}"));
    let mut n = 2;
    while to.exists() {
        to = dir.with_file_name(format!("{name}.archived-{secs}-{n}"));
        n += 1;
    }
    fs::rename(dir, &to).map_err(io("archiving", dir))?;
    if let Some(parent) = to.parent().filter(|p| !p.as_os_str().is_empty()) {
        File::open(parent)
            .and_then(|f| f.sync_all())
            .map_err(io("syncing", parent))?;
    }
    Ok(to)
}

/// Takes the exclusive lock on `dir/LOCK` and writes this process's id into it.
fn lock_dir(dir: &Path) -> Result<File, PersistError> {
    use std::io::{Read, Seek};
    // The lock is on the directory itself, which a deleted or replaced `LOCK` file cannot
    // undo (a lock on that file was: delete it while a server runs, and a second server
    // started on the same directory). `LOCK` only says who holds it.
    let handle = File::open(dir).map_err(io("opening", dir))?;
    let path = dir.join("LOCK");
    match handle.try_lock() {
        Ok(()) => {}
        Err(fs::TryLockError::WouldBlock) => {
            let mut text = String::new();
            let _ = File::open(&path).and_then(|mut f| f.read_to_string(&mut text));
            let pid = text.trim();
            let holder = if pid.is_empty() {
                "a process that has not written its pid".to_string()
            } else {
                format!("pid {}", pid.chars().take(20).collect::<String>())
            };
            return Err(PersistError::Locked {
                dir: dir.to_path_buf(),
                holder,
            });
        }
        Err(fs::TryLockError::Error(e)) => return Err(io("locking", dir)(e)),
    }
    let mut f = fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(io("opening", &path))?;
    f.set_len(0).map_err(io("writing", &path))?;
    f.rewind().map_err(io("writing", &path))?;
    writeln!(f, "{}", std::process::id()).map_err(io("writing", &path))?;
    f.sync_all().map_err(io("syncing", &path))?;
    Ok(handle)
}

impl std::fmt::Debug for Store {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Store")
            .field("dir", &self.cfg.dir)
            .field("generation", &self.gen)
            .finish()
    }
}

/// What [`Store::open`] hands the service.
pub struct Recovered {
    /// The files, with a fresh log open.
    pub store: Store,
    /// The table as it was.
    pub memory: EpisodicMemory,
    /// The target nets it planned with, and their bootstrap.
    pub targets: Option<(ParamSet, Box<dyn Bootstrap>)>,
    /// What was found.
    pub report: RecoveryReport,
}

/// Builds the bootstrap of a target parameter set.
pub type MakeBootstrap<'a> = &'a dyn Fn(&ParamSet) -> Result<Box<dyn Bootstrap>, String>;

impl Store {
    /// Opens (creating if needed) the data directory, recovers the memory it holds, writes a
    /// fresh snapshot of it and begins a new log.
    pub fn open(
        cfg: PersistConfig,
        memory_cfg: &MemoryConfig,
        make: MakeBootstrap<'_>,
    ) -> Result<Recovered, PersistError> {
        let dir = cfg.dir.clone();
        fs::create_dir_all(&dir).map_err(io("creating", &dir))?;
        // Before anything in the directory is touched.
        let lock = lock_dir(&dir)?;
        for entry in fs::read_dir(&dir).map_err(io("reading", &dir))?.flatten() {
            if entry.path().extension().is_some_and(|e| e == "tmp") {
                let _ = fs::remove_file(entry.path());
            }
        }
        let mut report = RecoveryReport::default();
        let snaps = list(&dir, "snapshot-", ".snap")?;
        let wals = list(&dir, "wal-", ".log")?;
        let newest_gen = snaps.iter().chain(&wals).map(|f| f.0).max();
        let mut base: Option<LoadedSnapshot> = None;
        for (gen, path) in &snaps {
            let bytes = fs::read(path).map_err(io("reading", path))?;
            match decode_snapshot(&bytes, memory_cfg) {
                Ok(s) if s.generation == *gen => {
                    report.snapshot = Some(path.clone());
                    base = Some(s);
                    break;
                }
                Ok(s) => {
                    report.corrupt.push(format!(
                        "{}: holds generation {}, its name says {gen}",
                        path.display(),
                        s.generation
                    ));
                }
                Err(SnapshotError::Mismatch(what)) => {
                    return Err(PersistError::Mismatch {
                        path: path.clone(),
                        what,
                    })
                }
                Err(SnapshotError::Corrupt(e)) => {
                    report.corrupt.push(format!("{}: {e}", path.display()));
                }
            }
            tracing::error!(path = %path.display(), "snapshot unreadable; falling back to the previous one");
            mark_corrupt(path);
        }
        let (base_gen, mut memory, mut targets) = match base {
            Some(s) => {
                let t = match s.targets {
                    Some(p) => Some((
                        p.clone(),
                        make(&p).map_err(|e| PersistError::Unrecoverable {
                            dir: dir.clone(),
                            reason: format!("the snapshot's target nets do not load: {e}"),
                        })?,
                    )),
                    None => None,
                };
                (s.generation, s.memory, t)
            }
            None => {
                // Generation 1 is only ever begun on an empty directory, so its log replays
                // from an empty memory; without it (or a snapshot) acknowledged data is gone.
                let fresh = snaps.is_empty() && wals.is_empty();
                if !fresh && !wals.iter().any(|w| w.0 == 1) {
                    return Err(PersistError::Unrecoverable {
                        dir,
                        reason: format!(
                            "no snapshot reads back ({}) and the log from generation 1 is gone",
                            report.corrupt.join("; ")
                        ),
                    });
                }
                (
                    0,
                    EpisodicMemory::new(memory_cfg.clone()).map_err(|e| {
                        PersistError::Unrecoverable {
                            dir: dir.clone(),
                            reason: e.to_string(),
                        }
                    })?,
                    None,
                )
            }
        };
        report.from_snapshot = memory.len();
        let newest_wal = wals.first().map(|w| w.0);
        let mut to_replay: Vec<&(u64, PathBuf)> = wals.iter().filter(|w| w.0 >= base_gen).collect();
        to_replay.reverse();
        // Every generation from the snapshot's on has a log (each one is created before
        // anything is acknowledged into it): a gap means acknowledged chunks are gone.
        let unbroken = to_replay
            .iter()
            .enumerate()
            .all(|(i, w)| w.0 == base_gen.max(1) + i as u64);
        if !to_replay.is_empty() && !unbroken {
            let gens: Vec<u64> = to_replay.iter().map(|w| w.0).collect();
            return Err(PersistError::Unrecoverable {
                dir,
                reason: format!(
                    "the logs after snapshot generation {base_gen} are not consecutive ({gens:?}): acknowledged chunks would be missing; restore the missing log or move the directory away"
                ),
            });
        }
        let allow = cfg.allow_data_loss;
        let lossy = |path: &Path, what: String| {
            PersistError::Unrecoverable {
            dir: dir.clone(),
            reason: format!(
                "{}: {what}; acknowledged chunks would be lost. Restore the file, or start with --allow-data-loss to recover everything else and count the loss",
                path.display()
            ),
        }
        };
        for (gen, path) in to_replay {
            let bytes = fs::read(path).map_err(io("reading", path))?;
            let newest = Some(*gen) == newest_wal;
            if bytes.len() < wal::WAL_HEADER && newest {
                // Created by the crash's last moment, before its header was written.
                report.torn_tail_bytes += bytes.len() as u64;
                fs::remove_file(path).map_err(io("removing", path))?;
                continue;
            }
            let contents = match wal::read(&bytes, *gen) {
                Ok(c) => c,
                Err(e) if allow => {
                    report.corrupt.push(format!("{}: {e}", path.display()));
                    report.lost_bytes += bytes.len() as u64;
                    tracing::error!(path = %path.display(), error = %e, "log unreadable; its chunks are lost (--allow-data-loss)");
                    mark_corrupt(path);
                    continue;
                }
                Err(e) => return Err(lossy(path, e.0)),
            };
            if contents.header_damaged {
                report.corrupt.push(format!(
                    "{}: damaged magic number (every record read)",
                    path.display()
                ));
            }
            // What the damage costs: skipped stretches, a damaged end, a torn end of a log
            // that newer ones follow (its chunks were acknowledged before the next began).
            let mut lost = contents.damaged.iter().map(|d| d.bytes as u64).sum::<u64>();
            let mut what: Vec<String> = contents
                .damaged
                .iter()
                .map(|d| format!("{} bytes at offset {} ({})", d.bytes, d.offset, d.reason))
                .collect();
            match &contents.stop {
                Some(wal::Stop::Corrupt { offset, reason }) => {
                    lost += (bytes.len() - offset) as u64;
                    what.push(format!(
                        "the last {} bytes from offset {offset} ({reason})",
                        bytes.len() - offset
                    ));
                }
                Some(wal::Stop::TornTail { offset }) if !newest => {
                    lost += (bytes.len() - offset) as u64;
                    what.push(format!(
                        "a cut end at offset {offset} in a log that newer ones follow"
                    ));
                }
                _ => {}
            }
            if lost > 0 {
                let what = format!("log damaged: {}", what.join("; "));
                if !allow {
                    return Err(lossy(path, what));
                }
                tracing::error!(path = %path.display(), bytes = lost, %what, "replaying around the damage; the damaged records are lost (--allow-data-loss)");
                report.corrupt.push(format!("{}: {what}", path.display()));
                report.lost_bytes += lost;
            }
            for chunk in &contents.chunks {
                let t = targets
                    .as_mut()
                    .map(|(_, b)| b.as_mut() as &mut dyn Bootstrap);
                match memory.insert_replayed(chunk, t) {
                    Ok(o) => {
                        report.replayed_chunks += 1;
                        report.replayed_transitions += o.stored as u64;
                    }
                    Err(e) => {
                        report.unapplied_chunks += 1;
                        report.corrupt.push(format!(
                            "{}: a logged chunk does not apply: {e}",
                            path.display()
                        ));
                    }
                }
            }
            if let Some(wal::Stop::TornTail { offset }) = contents.stop {
                if newest {
                    report.torn_tail_bytes += (bytes.len() - offset) as u64;
                    tracing::warn!(path = %path.display(), bytes = bytes.len() - offset, "dropped the log's torn last record (never acknowledged)");
                    // Cut it off, so that the log reads whole once a newer one follows it.
                    let f = OpenOptions::new()
                        .write(true)
                        .open(path)
                        .map_err(io("opening", path))?;
                    f.set_len(offset as u64).map_err(io("truncating", path))?;
                    f.sync_all().map_err(io("fsyncing", path))?;
                }
            }
        }
        let gen = newest_gen.map_or(1, |g| g + 1);
        let bytes = encode_snapshot(&memory, targets.as_ref().map(|t| &t.0), gen);
        let (wal_path, wal) = open_wal(&dir, gen)?;
        write_snapshot(&dir, gen, &bytes, cfg.keep)?;
        let store = Store {
            gen,
            wal_path,
            wal,
            record: Writer::default(),
            dirty: false,
            unsynced: false,
            last_sync: Instant::now(),
            since_snapshot: 0,
            log_bytes: 0,
            last_snapshot: Instant::now(),
            writer: None,
            snapshot_bytes: bytes.len() as u64,
            snapshot_buf: bytes,
            snapshots: 0,
            cfg,
            _lock: lock,
        };
        Ok(Recovered {
            store,
            memory,
            targets,
            report,
        })
    }

    /// Appends `chunk` to the log (buffered: [`commit`](Self::commit) makes it durable).
    pub fn append(&mut self, chunk: &Chunk) -> Result<(), PersistError> {
        self.record.buf.clear();
        wal::encode_record(chunk, &mut self.record);
        self.wal
            .write_all(&self.record.buf)
            .map_err(io("writing", &self.wal_path))?;
        self.dirty = true;
        self.since_snapshot += chunk.len() as u64;
        self.log_bytes += self.record.buf.len() as u64;
        Ok(())
    }

    /// Makes every appended record durable as the [`Durability`] mode promises.
    /// (Called at least once a second, so that buffered records reach the disk within about
    /// a second even when no more arrive.)
    pub fn commit(&mut self) -> Result<(), PersistError> {
        if self.dirty {
            self.wal.flush().map_err(io("writing", &self.wal_path))?;
            self.dirty = false;
            self.unsynced = true;
        }
        let sync = match self.cfg.durability {
            Durability::Sync => true,
            Durability::Buffered => self.last_sync.elapsed() >= Duration::from_secs(1),
        };
        if self.unsynced && sync {
            self.wal
                .get_ref()
                .sync_data()
                .map_err(io("fsyncing", &self.wal_path))?;
            self.last_sync = Instant::now();
            self.unsynced = false;
        }
        Ok(())
    }

    /// [`commit`](Self::commit), except that in `sync` mode the fsync is left to the caller:
    /// the records are written out to the OS, and the log file to fsync is returned (a
    /// duplicate handle; `None` when nothing awaits a sync). An acknowledgement may go out
    /// only after that fsync succeeded.
    pub fn write_out(&mut self) -> Result<Option<(File, PathBuf)>, PersistError> {
        if self.cfg.durability != Durability::Sync {
            return self.commit().map(|()| None);
        }
        if self.dirty {
            self.wal.flush().map_err(io("writing", &self.wal_path))?;
            self.dirty = false;
            self.unsynced = true;
        }
        if !self.unsynced {
            return Ok(None);
        }
        let f = self
            .wal
            .get_ref()
            .try_clone()
            .map_err(io("duplicating the handle of", &self.wal_path))?;
        self.unsynced = false;
        self.last_sync = Instant::now();
        Ok(Some((f, self.wal_path.clone())))
    }

    /// Is a snapshot due? After `snapshot_every` transitions, after `snapshot_seconds` with
    /// anything new, or once the log since the last snapshot is larger than
    /// [`LOG_CAP_SNAPSHOTS`] times that snapshot (at least 1 MiB): a snapshot retires the logs
    /// it covers, so the directory stays within about `keep` snapshots and as many logs of at
    /// most that many snapshots' size each, however large the observations.
    pub fn snapshot_due(&self) -> bool {
        let log_cap = self.snapshot_bytes.max(1 << 20) * LOG_CAP_SNAPSHOTS;
        self.since_snapshot >= self.cfg.snapshot_every
            || self.log_bytes > log_cap
            || (self.since_snapshot > 0
                && self.last_snapshot.elapsed().as_secs_f64() >= self.cfg.snapshot_seconds)
    }

    /// Begins a new log generation and writes the snapshot of `memory` for it on a thread
    /// (the previous write, if still going, is waited for first).
    pub fn snapshot(
        &mut self,
        memory: &EpisodicMemory,
        targets: Option<&ParamSet>,
    ) -> Result<(), PersistError> {
        self.join_writer();
        self.commit()?;
        let gen = self.gen + 1;
        // Everything that can fail comes before the switch, so that a failure leaves this
        // store writing to its current log.
        self.wal.flush().map_err(io("writing", &self.wal_path))?;
        self.wal
            .get_ref()
            .sync_all()
            .map_err(io("fsyncing", &self.wal_path))?;
        let (path, wal) = open_wal(&self.cfg.dir, gen)?;
        let started = Instant::now();
        let mut bytes = std::mem::take(&mut self.snapshot_buf);
        encode_snapshot_into(memory, targets, gen, &mut bytes);
        self.snapshot_bytes = bytes.len() as u64;
        tracing::debug!(
            generation = gen,
            transitions = memory.len(),
            bytes = bytes.len(),
            encode_ms = started.elapsed().as_secs_f64() * 1e3,
            "snapshot encoded"
        );
        self.wal = wal;
        self.unsynced = false;
        self.wal_path = path;
        self.gen = gen;
        self.since_snapshot = 0;
        self.log_bytes = 0;
        self.last_snapshot = Instant::now();
        self.snapshots += 1;
        let (dir, keep) = (self.cfg.dir.clone(), self.cfg.keep);
        self.writer = Some(std::thread::spawn(move || {
            let written = write_snapshot(&dir, gen, &bytes, keep);
            (bytes, written)
        }));
        Ok(())
    }

    fn join_writer(&mut self) {
        if let Some(w) = self.writer.take() {
            match w.join() {
                Ok((buf, written)) => {
                    self.snapshot_buf = buf;
                    if let Err(e) = written {
                        tracing::error!(error = %e, "snapshot failed; the log still holds every chunk")
                    }
                }
                Err(_) => tracing::error!("the snapshot writer panicked"),
            }
        }
    }

    /// A final snapshot, written before returning (a clean stop).
    pub fn close(
        mut self,
        memory: &EpisodicMemory,
        targets: Option<&ParamSet>,
    ) -> Result<(), PersistError> {
        self.snapshot(memory, targets)?;
        if let Some(w) = self.writer.take() {
            w.join().map(|(_, written)| written).unwrap_or_else(|_| {
                Err(PersistError::Io {
                    op: "writing",
                    path: self.cfg.dir.clone(),
                    source: std::io::Error::other("snapshot writer panicked"),
                })
            })?;
        }
        Ok(())
    }

    /// Snapshots begun since this store was opened (the one of recovery not counted).
    pub fn snapshots(&self) -> u64 {
        self.snapshots
    }

    /// Bytes of the newest snapshot (the one of recovery until another is taken).
    pub fn snapshot_bytes(&self) -> u64 {
        self.snapshot_bytes
    }

    /// Bytes of log records appended since the newest snapshot.
    pub fn log_bytes(&self) -> u64 {
        self.log_bytes
    }

    /// The current log generation.
    pub fn generation(&self) -> u64 {
        self.gen
    }
}

fn open_wal(dir: &Path, gen: u64) -> Result<(PathBuf, BufWriter<File>), PersistError> {
    let path = wal_path(dir, gen);
    let mut f = OpenOptions::new()
        .create(true)
        .truncate(true)
        .write(true)
        .open(&path)
        .map_err(io("creating", &path))?;
    f.write_all(&wal::header(gen))
        .map_err(io("writing", &path))?;
    f.sync_all().map_err(io("fsyncing", &path))?;
    file::sync_dir(dir)?;
    Ok((path, BufWriter::with_capacity(1 << 20, f)))
}
