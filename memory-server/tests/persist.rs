//! Persistence: snapshots read back as the table they were taken of; a service restarted on
//! its data directory (after a crash as after a clean stop) holds every acknowledged chunk
//! exactly once; damaged files are detected, reported and never loaded.

mod common;

use common::{chunk, config, FakeTargets};
use hec_core::agent::ParamSet;
use hec_core::trajectory::{Chunk, TERMINAL};
use hec_memory::persist::{decode_snapshot, encode_snapshot, encode_snapshot_into, SnapshotError};
use hec_memory::{
    spawn_persistent, EpisodicMemory, MemoryConfig, MemoryHandle, PersistConfig, PersistError,
    PlannedStep, RecoveryReport, RequestError, ServiceConfig,
};
use proptest::prelude::*;
use std::path::Path;

type Dump = (u64, usize, usize, Vec<(Chunk, Vec<PlannedStep>)>);

/// Everything observable of a table.
fn dump(m: &EpisodicMemory) -> Dump {
    let mut ids: Vec<u64> = m.summaries().iter().map(|s| s.id).collect();
    ids.sort_unstable();
    (
        m.inserted_total(),
        m.len(),
        m.tracked_trajectories(),
        ids.iter()
            .map(|&id| (m.trajectory(id).unwrap(), m.planned(id).unwrap()))
            .collect(),
    )
}

/// A table with interleaved, partly evicted, partly finished trajectories planned by fake
/// targets of version 3.
fn filled(capacity: usize, rounds: u32) -> EpisodicMemory {
    let mut m = EpisodicMemory::new(config(capacity)).unwrap();
    let mut t = FakeTargets::new(3);
    for r in 0..rounds {
        for traj in 0..6u64 {
            let end = if r + 1 == rounds && traj % 2 == 0 {
                TERMINAL
            } else {
                0
            };
            m.insert(&chunk(traj, r * 5, 5, end), Some(&mut t)).unwrap();
        }
    }
    m
}

fn targets(version: u64) -> ParamSet {
    ParamSet {
        version,
        nets: vec![hec_core::agent::NamedParams {
            name: "theta".into(),
            params: vec![0.25, -1.0],
        }],
    }
}

#[test]
fn a_snapshot_reads_back_as_the_same_table() {
    for (capacity, rounds) in [(1000, 3), (47, 9), (30, 1)] {
        let m = filled(capacity, rounds);
        let bytes = encode_snapshot(&m, Some(&targets(3)), 9);
        let s = decode_snapshot(&bytes, &config(capacity)).unwrap();
        assert_eq!(s.generation, 9);
        assert_eq!(s.targets, Some(targets(3)));
        assert_eq!(dump(&s.memory), dump(&m));
        s.memory.check_invariants().unwrap();
        // The loaded table goes on exactly as the original would.
        let (mut a, mut b) = (m, s.memory);
        let mut t = FakeTargets::new(4);
        for traj in [1u64, 3, 5, 77] {
            let first = a
                .trajectory(traj)
                .map_or(0, |c| c.first_step + c.len() as u32);
            let c = chunk(traj, first, 4, 0);
            assert_eq!(
                a.insert(&c, Some(&mut t)).map(|o| o.stored),
                b.insert(&c, Some(&mut t)).map(|o| o.stored)
            );
        }
        assert_eq!(a.replan(&mut t).transitions, b.replan(&mut t).transitions);
        assert_eq!(dump(&a), dump(&b));
    }
}

#[test]
fn a_reused_snapshot_buffer_holds_exactly_the_new_snapshot() {
    // The server encodes every snapshot into the buffer of the previous one: what was there
    // (a larger table, other targets) must leave no trace.
    let mut buf = encode_snapshot(&filled(1000, 3), Some(&targets(3)), 4);
    buf.extend_from_slice(&[0xAB; 64]);
    let before = buf.capacity();
    for (m, t, gen) in [
        (filled(47, 9), None, 5),
        (filled(30, 1), Some(targets(7)), 6),
    ] {
        encode_snapshot_into(&m, t.as_ref(), gen, &mut buf);
        assert_eq!(buf, encode_snapshot(&m, t.as_ref(), gen));
        let s = decode_snapshot(&buf, m.config()).unwrap();
        assert_eq!((s.generation, s.targets), (gen, t));
        assert_eq!(dump(&s.memory), dump(&m));
        assert_eq!(buf.capacity(), before, "the allocation is kept");
    }
}

#[test]
fn a_snapshot_of_another_shape_is_a_mismatch_not_corruption() {
    let m = filled(100, 2);
    let bytes = encode_snapshot(&m, None, 1);
    for cfg in [
        config(101),
        MemoryConfig {
            obs_dim: 3,
            ..config(100)
        },
        MemoryConfig {
            gamma: 0.9,
            ..config(100)
        },
    ] {
        assert!(matches!(
            decode_snapshot(&bytes, &cfg),
            Err(SnapshotError::Mismatch(_))
        ));
    }
}

proptest! {
    // 200 cases in CI; PROPTEST_CASES sets more for a fuzzing campaign (docs/reliability.md).
    #![proptest_config(ProptestConfig {
        cases: std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(200),
        ..ProptestConfig::default()
    })]

    /// A truncated snapshot, or one with any byte changed, is refused.
    #[test]
    fn a_damaged_snapshot_is_never_loaded(cut in 0usize..1_000_000, at in 0usize..1_000_000, x in 1u8..=255) {
        let m = filled(40, 3);
        let bytes = encode_snapshot(&m, Some(&targets(2)), 5);
        let cut = cut % bytes.len();
        prop_assert!(decode_snapshot(&bytes[..cut], &config(40)).is_err());
        let mut b = bytes.clone();
        b[at % bytes.len()] ^= x;
        prop_assert!(decode_snapshot(&b, &config(40)).is_err());
    }

    /// A payload changed behind a recomputed checksum (what a bug, not a disk, would write):
    /// loading it gives an error or a table that passes every invariant, never a panic.
    #[test]
    fn a_forged_snapshot_never_panics(edits in proptest::collection::vec((0usize..1_000_000, any::<u8>()), 1..8)) {
        let m = filled(40, 3);
        let mut b = encode_snapshot(&m, None, 5);
        for (at, v) in edits {
            let i = 20 + at % (b.len() - 20);
            b[i] = v;
        }
        let crc = crc32fast::hash(&b[20..]);
        b[16..20].copy_from_slice(&crc.to_le_bytes());
        if let Ok(s) = decode_snapshot(&b, &config(40)) {
            prop_assert!(s.memory.check_invariants().is_ok());
        }
    }

    #[test]
    fn arbitrary_bytes_are_no_snapshot(mut bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        if bytes.len() >= 8 {
            bytes[..8].copy_from_slice(b"HECSNAP1");
        }
        prop_assert!(decode_snapshot(&bytes, &config(40)).is_err());
    }
}

fn service_config() -> ServiceConfig {
    ServiceConfig {
        memory: config(10_000),
        ratio: 1.0,
        min_size: 1,
        slack: 1_000_000,
        seed: 1,
        queue: 64,
        replan: Default::default(),
    }
}

fn factory() -> hec_memory::BootstrapFactory {
    Box::new(|p: &ParamSet| Ok(Box::new(FakeTargets::new(p.version))))
}

fn start(dir: &Path) -> (MemoryHandle, tokio::task::JoinHandle<()>, RecoveryReport) {
    let mut p = PersistConfig::new(dir);
    p.snapshot_every = 40;
    spawn_persistent(service_config(), factory(), p).expect("memory")
}

async fn contents(h: &MemoryHandle) -> Dump {
    h.query(dump).await.unwrap()
}

#[tokio::test]
async fn a_crashed_service_restarts_with_every_acknowledged_chunk_once() {
    let dir = tempdir("crash");
    let (h, task, report) = start(&dir);
    assert_eq!(report, RecoveryReport::default());
    for r in 0..12u32 {
        for traj in 0..5u64 {
            let end = if r == 11 && traj < 2 { TERMINAL } else { 0 };
            h.insert(chunk(traj, r * 3, 3, end)).await.unwrap();
        }
        if r == 6 {
            h.set_targets(targets(7)).await.unwrap();
        }
    }
    let before = contents(&h).await;
    let st = h.stats().await.unwrap();
    assert!(
        st.snapshots >= 3 && st.log_generation == 1 + st.snapshots,
        "{st:?}"
    );
    assert!(!st.write_failed);
    // A crash: the task dies with no final snapshot.
    task.abort();
    let _ = task.await;
    drop(h);
    let (h, _task, report) = start(&dir);
    assert!(report.snapshot.is_some(), "{report:?}");
    assert!(
        report.replayed_chunks > 0,
        "snapshots every 40 leave a log tail: {report:?}"
    );
    assert!(report.corrupt.is_empty(), "{report:?}");
    assert_eq!(contents(&h).await, before);
    // An acknowledged chunk sent again (its ack lost in the crash) is acknowledged as a
    // duplicate, not doubled; one that differs from what is stored is refused.
    let again = h.insert(chunk(4, 33, 3, 0)).await.unwrap();
    assert_eq!(again.stored, 0);
    assert_eq!(contents(&h).await, before);
    let mut other = chunk(4, 33, 3, 0);
    other.rewards[0] += 1.0;
    let conflict = h.insert(other).await.unwrap_err();
    assert!(
        matches!(
            conflict,
            RequestError::Invalid(hec_memory::MemoryError::OutOfOrder { expected: 36, .. })
        ),
        "{conflict:?}"
    );
    // The unfinished trajectories go on where they were.
    h.insert(chunk(4, 36, 3, TERMINAL)).await.unwrap();
    h.shutdown().await.unwrap();
    let after_stop = {
        let (h2, _t, report) = start(&dir);
        assert_eq!(
            report.replayed_chunks, 0,
            "a clean stop leaves nothing to replay"
        );
        contents(&h2).await
    };
    assert_eq!(after_stop.0, before.0 + 3);
}

#[tokio::test]
async fn a_corrupt_newest_snapshot_falls_back_to_the_previous_one() {
    let dir = tempdir("fallback");
    let (h, task, _) = start(&dir);
    for r in 0..30u32 {
        h.insert(chunk(r as u64 % 4, (r / 4) * 5, 5, 0))
            .await
            .unwrap();
    }
    let before = contents(&h).await;
    task.abort();
    let _ = task.await;
    let mut snaps = files(&dir, ".snap");
    assert!(snaps.len() >= 2, "{snaps:?}");
    let newest = snaps.pop().unwrap();
    let bytes = std::fs::read(&newest).unwrap();
    std::fs::write(&newest, &bytes[..bytes.len() / 2]).unwrap();
    let (h, _task, report) = start(&dir);
    assert_eq!(report.corrupt.len(), 1, "{report:?}");
    assert!(report.corrupt[0].contains("truncated"), "{report:?}");
    assert_ne!(report.snapshot.as_deref(), Some(newest.as_path()));
    assert_eq!(contents(&h).await, before);
    assert!(
        files(&dir, ".corrupt").len() == 1,
        "the damaged file is set aside"
    );
}

#[tokio::test]
async fn a_damaged_log_refuses_to_start_unless_data_loss_is_allowed_and_then_loses_only_the_damaged_records(
) {
    let dir = tempdir("damaged-log");
    let mut p = PersistConfig::new(&dir);
    p.snapshot_every = u64::MAX;
    let (h, task, _) = spawn_persistent(service_config(), factory(), p.clone()).unwrap();
    for traj in 0..6u64 {
        h.insert(chunk(traj, 0, 4, 0)).await.unwrap();
    }
    // A second chunk of trajectory 2 follows its first: it cannot apply once that is lost.
    let log = files(&dir, ".log").pop().unwrap();
    let before_second = std::fs::metadata(&log).unwrap().len() as usize;
    h.insert(chunk(2, 4, 4, 0)).await.unwrap();
    task.abort();
    let _ = task.await;
    let mut bytes = std::fs::read(&log).unwrap();
    // Four bytes in the record of trajectory 2's first chunk (the third record of seven).
    let record = (before_second - 16) / 6;
    let at = 16 + 2 * record + record / 2;
    for b in &mut bytes[at..at + 4] {
        *b ^= 0xff;
    }
    std::fs::write(&log, &bytes).unwrap();

    // By default: refused, naming the damage and the way out, and nothing is changed.
    let err = spawn_persistent(service_config(), factory(), p.clone()).unwrap_err();
    let text = err.to_string();
    assert!(
        matches!(
            err,
            hec_memory::SpawnError::Persist(PersistError::Unrecoverable { .. })
        ) && text.contains("log damaged")
            && text.contains("--allow-data-loss"),
        "{text}"
    );
    assert_eq!(
        std::fs::read(&log).unwrap(),
        bytes,
        "the refused start changed the log"
    );

    // Allowed: every other record comes back; the loss is counted.
    p.allow_data_loss = true;
    let (h, task, report) = spawn_persistent(service_config(), factory(), p.clone()).unwrap();
    assert_eq!(report.replayed_chunks, 5, "{report:?}");
    assert_eq!(
        report.unapplied_chunks, 1,
        "trajectory 2's second chunk: {report:?}"
    );
    assert!(report.lost_bytes >= record as u64 && report.lost_bytes < 2 * record as u64);
    let st = h.stats().await.unwrap();
    assert_eq!(st.size, 20);
    assert_eq!(
        (st.recovery_lost_bytes, st.recovery_unapplied_chunks),
        (report.lost_bytes, 1)
    );
    h.shutdown().await.unwrap();
    let _ = task.await;
    // The recovered table is snapshotted: the next start needs no permission.
    p.allow_data_loss = false;
    let (h, _t, report) = spawn_persistent(service_config(), factory(), p).unwrap();
    assert_eq!(h.stats().await.unwrap().size, 20, "{report:?}");
}

#[test]
fn a_data_directory_of_another_shape_is_refused() {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let dir = tempdir("shape");
    rt.block_on(async {
        let (h, _t, _) = start(&dir);
        h.insert(chunk(1, 0, 3, 0)).await.unwrap();
        h.shutdown().await.unwrap();
        let mut other = service_config();
        other.memory.obs_dim = 5;
        let err = spawn_persistent(other, factory(), PersistConfig::new(&dir)).unwrap_err();
        assert!(
            matches!(
                err,
                hec_memory::SpawnError::Persist(PersistError::Mismatch { .. })
            ),
            "{err}"
        );
    });
}

fn tempdir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("hec-persist-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn files(dir: &Path, suffix: &str) -> Vec<std::path::PathBuf> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.to_string_lossy().ends_with(suffix))
        .collect();
    v.sort();
    v
}

#[tokio::test]
async fn a_torn_tail_is_cut_off_so_that_later_restarts_read_the_log_whole() {
    let dir = tempdir("torn");
    let mut p = PersistConfig::new(&dir);
    p.snapshot_every = u64::MAX;
    let (h, task, _) = spawn_persistent(service_config(), factory(), p.clone()).unwrap();
    for traj in 0..5u64 {
        h.insert(chunk(traj, 0, 4, 0)).await.unwrap();
    }
    task.abort();
    let _ = task.await;
    // A crash in the middle of writing the last record: a prefix of it is on disk.
    let log = files(&dir, ".log").pop().unwrap();
    let bytes = std::fs::read(&log).unwrap();
    std::fs::write(&log, &bytes[..bytes.len() - 7]).unwrap();
    let (h, task, report) = spawn_persistent(service_config(), factory(), p.clone()).unwrap();
    assert!(report.torn_tail_bytes > 0, "{report:?}");
    assert!(report.corrupt.is_empty(), "{report:?}");
    assert_eq!(report.replayed_chunks, 4);
    let once = contents(&h).await;
    task.abort();
    let _ = task.await;
    // The next start finds the older log whole, not damaged.
    let (h, _task, report) = spawn_persistent(service_config(), factory(), p).unwrap();
    assert!(report.corrupt.is_empty(), "{report:?}");
    assert_eq!(report.torn_tail_bytes, 0);
    assert_eq!(contents(&h).await, once);
}

/// Bytes of a log file's header (magic, generation) before its first record.
const WAL_HEADER: usize = 16;

/// The generation in a `snapshot-G.snap` / `wal-G.log` file name.
fn generation(path: &Path) -> u64 {
    let name = path.file_stem().unwrap().to_string_lossy();
    name.rsplit('-').next().unwrap().parse().unwrap()
}

/// Files of one kind, each with its generation, oldest first.
type Numbered = Vec<(u64, std::path::PathBuf)>;

/// The snapshot and log files of `dir`, by generation, oldest first, after its service has
/// stopped.
///
/// `task.abort()` drops the service task while the thread writing its last snapshot may still
/// be writing `snapshot-N` (N: the newest log, opened before that thread starts) and retiring
/// the snapshots and logs it makes obsolete. The dropped store waits for that thread before it
/// releases the directory, so by now the writer is done: `snapshot-N` is in place, only `keep`
/// snapshots are left and no log is older than the oldest of them.
fn settled(dir: &Path, keep: usize) -> (Numbered, Numbered) {
    let by_gen = |suffix: &str| -> Numbered {
        files(dir, suffix)
            .into_iter()
            .map(|p| (generation(&p), p))
            .collect()
    };
    let (snaps, logs) = (by_gen(".snap"), by_gen(".log"));
    let done = files(dir, ".tmp").is_empty()
        && snaps.len() == keep
        && snaps.last().map(|s| s.0) == logs.last().map(|l| l.0)
        && logs.first().map(|l| l.0) >= snaps.first().map(|s| s.0);
    assert!(
        done,
        "the stopped store's snapshot writer was still at work: {snaps:?} {logs:?}"
    );
    (snaps, logs)
}

#[tokio::test]
async fn a_missing_or_damaged_older_log_refuses_to_start() {
    let dir = tempdir("gap");
    let (h, task, _) = start(&dir);
    for r in 0..30u32 {
        h.insert(chunk(r as u64 % 4, (r / 4) * 5, 5, 0))
            .await
            .unwrap();
    }
    let before = contents(&h).await;
    task.abort();
    let _ = task.await;
    let (mut snaps, logs) = settled(&dir, PersistConfig::new(&dir).keep);
    // Fall back to the older snapshot, whose logs must all be there: the log of its own
    // generation (followed by a newer one, so not a log whose torn tail is tolerated) and
    // every one after it.
    let (_, newest) = snaps.pop().unwrap();
    std::fs::remove_file(&newest).unwrap();
    let (base, fallback) = snaps.pop().unwrap();
    let needed: Vec<u64> = logs.iter().map(|l| l.0).filter(|&g| g >= base).collect();
    assert!(
        needed.len() >= 2 && needed.iter().zip(base..).all(|(&g, want)| g == want),
        "snapshot {base} needs consecutive logs from {base} on, more than one: {logs:?}"
    );
    let log = logs.iter().find(|l| l.0 == base).unwrap().1.clone();
    let saved = std::fs::read(&log).unwrap();
    let n = saved.len();
    assert!(
        n >= WAL_HEADER + 10,
        "{}: the damage must land in a record, not in the header",
        log.display()
    );
    let mut damaged = saved.clone();
    damaged[n - 10] ^= 0x55;
    std::fs::write(&log, &damaged).unwrap();
    let err = spawn_persistent(service_config(), factory(), PersistConfig::new(&dir)).unwrap_err();
    assert!(
        matches!(
            err,
            hec_memory::SpawnError::Persist(PersistError::Unrecoverable { .. })
        ),
        "{err}"
    );
    assert!(err.to_string().contains(&*log.to_string_lossy()), "{err}");
    std::fs::remove_file(&log).unwrap();
    let err = spawn_persistent(service_config(), factory(), PersistConfig::new(&dir)).unwrap_err();
    assert!(err.to_string().contains("not consecutive"), "{err}");
    // Put back, it recovers, from the older snapshot, with every acknowledged chunk.
    std::fs::write(&log, &saved).unwrap();
    let (h, _t, report) =
        spawn_persistent(service_config(), factory(), PersistConfig::new(&dir)).unwrap();
    assert!(report.corrupt.is_empty(), "{report:?}");
    assert_eq!(report.snapshot, Some(fallback), "{report:?}");
    assert_eq!(contents(&h).await, before);
}

#[test]
fn a_held_data_directory_is_refused_naming_the_holder_and_free_once_it_stops() {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let dir = tempdir("lock");
    rt.block_on(async {
        let (h, _t, _) = start(&dir);
        h.insert(chunk(1, 0, 3, 0)).await.unwrap();
        let err = spawn_persistent(service_config(), factory(), PersistConfig::new(&dir))
            .unwrap_err();
        let pid = format!("pid {}", std::process::id());
        assert!(
            matches!(
                &err,
                hec_memory::SpawnError::Persist(PersistError::Locked { holder, .. }) if *holder == pid
            ),
            "{err}"
        );
        assert!(err.to_string().contains("in use by another memory server"));
        // Deleting the LOCK file (its pid invites an operator to) does not free the directory:
        // the lock is on the directory, and the refusal says so.
        std::fs::remove_file(dir.join("LOCK")).unwrap();
        let err = spawn_persistent(service_config(), factory(), PersistConfig::new(&dir))
            .unwrap_err();
        assert!(
            matches!(
                &err,
                hec_memory::SpawnError::Persist(PersistError::Locked { .. })
            ),
            "{err}"
        );
        assert!(err.to_string().contains("deleting its LOCK file does not release it"), "{err}");
        // The refused open touched nothing: the holder's chunk and files are intact.
        assert_eq!(h.stats().await.unwrap().size, 3);
        h.shutdown().await.unwrap();
        let (h, _t, report) = start(&dir);
        assert_eq!(h.stats().await.unwrap().size, 3, "{report:?}");
    });
}

#[tokio::test]
async fn the_log_is_snapshotted_away_once_it_outgrows_the_table_so_the_directory_stays_bounded() {
    let dir = tempdir("bounded");
    let mut p = PersistConfig::new(&dir);
    // Neither the transition count nor the clock would snapshot: only the log's size.
    p.snapshot_every = u64::MAX;
    p.snapshot_seconds = 1e9;
    p.durability = hec_memory::Durability::Buffered;
    let mut cfg = service_config();
    cfg.memory.capacity = 500;
    let (h, _task, _) = spawn_persistent(cfg, factory(), p).unwrap();
    // 160 000 transitions through a 500-transition table: several times the log's cap of
    // LOG_CAP_SNAPSHOTS MiB (the snapshot is under the 1 MiB floor).
    for traj in 0..4000u64 {
        h.insert(chunk(traj, 0, 40, TERMINAL)).await.unwrap();
    }
    let st = h.stats().await.unwrap();
    assert!(st.snapshots >= 2, "{st:?}");
    h.shutdown().await.unwrap();
    let total: u64 = std::fs::read_dir(&dir)
        .unwrap()
        .flatten()
        .map(|e| e.metadata().unwrap().len())
        .sum();
    let logged: u64 = 4000 * 40 * 40;
    assert!(
        total < 4 << 20 && total < logged,
        "the directory holds {total} bytes after about {logged} bytes of records"
    );
}

#[test]
fn between_snapshots_the_log_grows_to_a_multiple_of_the_last_snapshots_size_not_one_mib() {
    let dir = tempdir("cadence");
    let mut p = PersistConfig::new(&dir);
    // Only the log's size schedules snapshots here.
    p.snapshot_every = u64::MAX;
    p.snapshot_seconds = 1e9;
    p.durability = hec_memory::Durability::Buffered;
    let cfg = config(60_000);
    let make = |p: &ParamSet| -> Result<Box<dyn hec_core::trajectory::Bootstrap>, String> {
        Ok(Box::new(FakeTargets::new(p.version)))
    };
    let hec_memory::persist::Recovered {
        mut store,
        mut memory,
        ..
    } = hec_memory::persist::Store::open(p, &cfg, &make).unwrap();
    let mut t = FakeTargets::new(3);
    for traj in 0..1500u64 {
        memory
            .insert(&chunk(traj, 0, 40, TERMINAL), Some(&mut t))
            .unwrap();
    }
    store.snapshot(&memory, None).unwrap();
    let size = store.snapshot_bytes();
    assert!(
        size > 2 << 20,
        "the table's snapshot ({size} bytes) must be well over the 1 MiB floor for this test to tell"
    );
    let taken_before = store.snapshots();
    let per = hec_memory::persist::LOG_CAP_SNAPSHOTS;
    // Eight snapshots' worth of log, into a table whose snapshot size does not change.
    let c = chunk(1 << 30, 0, 60, 0);
    let mut logged = 0u64;
    while logged < 8 * size {
        let before = store.log_bytes();
        store.append(&c).unwrap();
        logged += store.log_bytes() - before;
        if store.snapshot_due() {
            store.snapshot(&memory, None).unwrap();
            assert_eq!(store.snapshot_bytes(), size);
        }
    }
    let taken = store.snapshots() - taken_before;
    // One snapshot per LOG_CAP_SNAPSHOTS snapshots' size of log (the first record past the
    // cap triggers each): 8 / per, or one fewer. A snapshot per MiB of log would be about
    // 8·size / 1 MiB ≥ 16.
    assert!(
        (8 / per - 1..=8 / per).contains(&taken),
        "{taken} snapshots for {logged} bytes of log with {size}-byte snapshots (expected {})",
        8 / per
    );
    store.close(&memory, None).unwrap();
}
