//! Actor ids handed out by the memory server, so that no two environment loops share one.
//!
//! A trajectory id is `actor_id << 40 | episode`: the actor id takes the top 24 bits. Ids drawn
//! at random by each actor collide by the birthday bound (a 16-bit draw: ~7 % at 100 replicas);
//! ids from one counter at the memory cannot. Each registration takes a contiguous block (one
//! id per environment loop of the registering process).
//!
//! With a data directory the counter is durable: a reservation mark in `actor-ids` is written
//! (temporary file, fsync, rename, directory fsync) before any id below it is handed out, so a
//! restarted memory (crash included) never hands out an id again. It also starts above every
//! actor id of the trajectories it recovered, which covers data directories written before
//! this file existed. Without a data directory the table starts empty after a restart, but the
//! actors that registered before it may still be running: the counter then starts at a random
//! point of the lower half of the id space, so a restarted memory is unlikely to hand out an id
//! a running actor holds (the chance is the running actors' share of 2²³ ids).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Actor ids lie in `1..MAX_ACTOR_ID` (the top 24 bits of a trajectory id; 0 is never used).
pub const MAX_ACTOR_ID: u32 = 1 << 24;
/// Ids reserved per durable write of the mark.
const RESERVE: u32 = 4096;
/// The most ids one registration takes (an actor process runs at most 256 environments).
pub const MAX_BLOCK: u32 = 256;
/// The file, in the data directory, holding the reservation mark.
pub const FILE: &str = "actor-ids";

/// Why no id could be handed out.
#[derive(Debug, thiserror::Error)]
pub enum ActorIdError {
    /// A block of 0 or more than [`MAX_BLOCK`] ids.
    #[error("count: must lie in 1..={MAX_BLOCK} (one id per environment loop), got {0}")]
    BadCount(u32),
    /// Every id is taken.
    #[error("every actor id below {MAX_ACTOR_ID} has been handed out; start the memory on a new data directory")]
    Exhausted,
    /// The reservation mark could not be written.
    #[error("cannot record the actor ids handed out in {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file holds something other than a mark.
    #[error("{path} is damaged ({what}); it holds the actor ids handed out so far, so it is not overwritten: move it away only when no actor of this memory runs")]
    Damaged {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
}

struct Inner {
    next: u32,
    /// Ids below this are covered by the durable mark (always `MAX_ACTOR_ID`-bounded).
    reserved: u32,
}

/// The counter of actor ids.
pub struct ActorIds {
    inner: Mutex<Inner>,
    file: Option<PathBuf>,
}

impl std::fmt::Debug for ActorIds {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let next = self.inner.lock().map(|i| i.next).unwrap_or(0);
        f.debug_struct("ActorIds")
            .field("next", &next)
            .field("file", &self.file)
            .finish()
    }
}

impl ActorIds {
    /// A counter kept in memory only, starting at a random point of `1..2²³` (see the module
    /// documentation) and above `min_next`.
    pub fn ephemeral(min_next: u32) -> Self {
        use std::hash::{BuildHasher, Hasher};
        let mut h = std::collections::hash_map::RandomState::new().build_hasher();
        h.write_u32(std::process::id());
        if let Ok(t) = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH) {
            h.write_u128(t.as_nanos());
        }
        let start = 1 + (h.finish() % u64::from(MAX_ACTOR_ID / 2 - 1)) as u32;
        Self {
            inner: Mutex::new(Inner {
                next: start.max(min_next),
                reserved: MAX_ACTOR_ID,
            }),
            file: None,
        }
    }

    /// The durable counter of the data directory `dir`, starting above its mark and above
    /// `min_next` (one past the largest actor id in the recovered table).
    pub fn open(dir: &Path, min_next: u32) -> Result<Self, ActorIdError> {
        let path = dir.join(FILE);
        let mark = match std::fs::read_to_string(&path) {
            Ok(text) => parse_mark(&text).ok_or_else(|| ActorIdError::Damaged {
                path: path.clone(),
                what: format!("expected `next <id>`, found {:?}", text.trim()),
            })?,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => 1,
            Err(source) => return Err(ActorIdError::Io { path, source }),
        };
        let next = mark.max(min_next).max(1);
        Ok(Self {
            inner: Mutex::new(Inner {
                next,
                reserved: next,
            }),
            file: Some(path),
        })
    }

    /// Hands out `count` consecutive ids and returns the first.
    pub fn allocate(&self, count: u32) -> Result<u32, ActorIdError> {
        if count == 0 || count > MAX_BLOCK {
            return Err(ActorIdError::BadCount(count));
        }
        let mut inner = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        let first = inner.next;
        let end = first
            .checked_add(count)
            .filter(|&e| e <= MAX_ACTOR_ID)
            .ok_or(ActorIdError::Exhausted)?;
        if end > inner.reserved {
            let mark = end.saturating_add(RESERVE).min(MAX_ACTOR_ID);
            if let Some(path) = &self.file {
                write_mark(path, mark).map_err(|source| ActorIdError::Io {
                    path: path.clone(),
                    source,
                })?;
            }
            inner.reserved = mark;
        }
        inner.next = end;
        Ok(first)
    }
}

fn parse_mark(text: &str) -> Option<u32> {
    let n: u32 = text.trim().strip_prefix("next ")?.trim().parse().ok()?;
    (1..=MAX_ACTOR_ID).contains(&n).then_some(n)
}

/// Writes `next <mark>` durably: a temporary file, fsync, rename, directory fsync.
fn write_mark(path: &Path, mark: u32) -> std::io::Result<()> {
    let tmp = path.with_extension("tmp");
    {
        let mut f = std::fs::File::create(&tmp)?;
        writeln!(f, "next {mark}")?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path)?;
    if let Some(dir) = path.parent() {
        std::fs::File::open(dir)?.sync_all()?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("hec-actor-ids-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn blocks_never_overlap_and_counts_are_checked() {
        let ids = ActorIds::ephemeral(1);
        let a = ids.allocate(3).unwrap();
        let b = ids.allocate(1).unwrap();
        assert_eq!(b, a + 3);
        assert!(matches!(ids.allocate(0), Err(ActorIdError::BadCount(0))));
        assert!(matches!(
            ids.allocate(257),
            Err(ActorIdError::BadCount(257))
        ));
        assert!((1..MAX_ACTOR_ID / 2).contains(&a));
    }

    #[test]
    fn a_reopened_counter_never_repeats_an_id() {
        let d = dir("reopen");
        let ids = ActorIds::open(&d, 1).unwrap();
        let seen: Vec<u32> = (0..10).map(|_| ids.allocate(2).unwrap()).collect();
        assert_eq!(seen[0], 1);
        drop(ids);
        // A crash right after: the mark on disk is above every id handed out.
        let again = ActorIds::open(&d, 1).unwrap();
        let next = again.allocate(1).unwrap();
        assert!(next > *seen.last().unwrap() + 1, "{next} repeats an id");
        // The recovered table's ids count too.
        let above = ActorIds::open(&d, 1 << 20).unwrap();
        assert_eq!(above.allocate(1).unwrap(), 1 << 20);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn the_space_runs_out_with_an_error_not_a_wrap() {
        let ids = ActorIds::ephemeral(MAX_ACTOR_ID - 2);
        assert_eq!(ids.allocate(2).unwrap(), MAX_ACTOR_ID - 2);
        assert!(matches!(ids.allocate(1), Err(ActorIdError::Exhausted)));
    }

    #[test]
    fn a_damaged_mark_is_refused_not_overwritten() {
        let d = dir("damaged");
        std::fs::write(d.join(FILE), "garbage").unwrap();
        let e = ActorIds::open(&d, 1).unwrap_err();
        assert!(e.to_string().contains("damaged"), "{e}");
        assert_eq!(std::fs::read_to_string(d.join(FILE)).unwrap(), "garbage");
        std::fs::remove_dir_all(&d).unwrap();
    }
}
