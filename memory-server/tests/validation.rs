//! Every way a chunk can be invalid: each returns its own error, names the field and values,
//! and leaves the memory exactly as it was (nothing stored, nothing evicted, no net called).

mod common;

use common::*;
use hec_core::trajectory::{Batch, Chunk, TERMINAL, TRUNCATED};
use hec_memory::{EpisodicMemory, MemoryConfig, MemoryError};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// A full ring (capacity 10): trajectory 1 open at step 6, trajectory 2 finished at step 3,
/// so a valid insert would evict.
fn full_memory() -> EpisodicMemory {
    let mut mem = EpisodicMemory::new(MemoryConfig {
        capacity: 10,
        max_chunk: 8,
        ..config(10)
    })
    .unwrap();
    let mut nets = FakeTargets::new(4);
    mem.insert(&chunk(1, 0, 6, 0), Some(&mut nets)).unwrap();
    mem.insert(&chunk(2, 0, 4, TERMINAL), Some(&mut nets))
        .unwrap();
    assert_eq!(mem.len(), mem.capacity());
    mem
}

/// Everything observable about the memory's contents.
#[derive(Debug, PartialEq)]
struct Snapshot {
    counts: (usize, usize, usize, u64),
    trajectories: Vec<Option<Chunk>>,
    planned: Vec<Option<Vec<hec_memory::PlannedStep>>>,
    recent: Batch,
    sample: Batch,
}

fn snapshot(mem: &EpisodicMemory) -> Snapshot {
    let ids = [1, 2, 3, 99];
    let mut recent = Batch::default();
    mem.recent(0, usize::MAX, &mut recent);
    let mut sample = Batch::default();
    mem.sample(64, &mut ChaCha8Rng::seed_from_u64(1), &mut sample)
        .unwrap();
    Snapshot {
        counts: (
            mem.len(),
            mem.num_trajectories(),
            mem.tracked_trajectories(),
            mem.inserted_total(),
        ),
        trajectories: ids.iter().map(|&id| mem.trajectory(id)).collect(),
        planned: ids.iter().map(|&id| mem.planned(id)).collect(),
        recent,
        sample,
    }
}

/// An edit that breaks a chunk.
type Edit = Box<dyn Fn(&mut Chunk)>;

/// An edit that puts a value somewhere in a chunk.
type SetValue = Box<dyn Fn(&mut Chunk, f32)>;

/// The valid continuation of trajectory 1, edited by `edit`.
fn next_of_1(edit: impl FnOnce(&mut Chunk)) -> Chunk {
    let mut c = chunk(1, 6, 3, 0);
    edit(&mut c);
    c
}

fn assert_rejected(
    mem: &mut EpisodicMemory,
    bad: &Chunk,
    is: impl Fn(&MemoryError) -> bool,
    says: &[&str],
) {
    let before = snapshot(mem);
    let mut nets = FakeTargets::new(9);
    let err = mem
        .insert(bad, Some(&mut nets))
        .expect_err("invalid chunk accepted");
    assert!(is(&err), "wrong error {err:?}");
    let message = err.to_string();
    for s in says {
        assert!(
            message.contains(s),
            "message {message:?} should mention {s:?}"
        );
    }
    assert_eq!(nets.calls, 0, "the nets were called for an invalid chunk");
    assert_eq!(snapshot(mem), before, "{err:?} changed the memory");
    mem.check_invariants().unwrap();
}

#[test]
fn the_baseline_chunk_is_valid() {
    let mut mem = full_memory();
    let out = mem.insert(&next_of_1(|_| {}), None).unwrap();
    assert_eq!((out.stored, out.evicted), (3, 3));
}

#[test]
fn wrong_dimensions() {
    let mut mem = full_memory();
    let bad = next_of_1(|c| c.obs_dim = 3);
    assert_rejected(
        &mut mem,
        &bad,
        |e| {
            *e == MemoryError::ObsDim {
                got: 3,
                expected: 2,
            }
        },
        &["obs_dim", "3", "2"],
    );
    let bad = next_of_1(|c| c.action_dim = 2);
    assert_rejected(
        &mut mem,
        &bad,
        |e| {
            *e == MemoryError::ActionDim {
                got: 2,
                expected: 1,
            }
        },
        &["action_dim"],
    );
}

#[test]
fn columns_of_the_wrong_length() {
    let mut mem = full_memory();
    let edits: Vec<(&str, Edit)> = vec![
        (
            "obs",
            Box::new(|c| {
                c.obs.pop();
            }),
        ),
        ("actions", Box::new(|c| c.actions.push(0.0))),
        ("next_obs", Box::new(|c| c.next_obs.extend([0.0, 0.0]))),
        (
            "options",
            Box::new(|c| {
                c.options.pop();
            }),
        ),
        ("next_options", Box::new(|c| c.next_options.push(0))),
        (
            "next_masks",
            Box::new(|c| {
                c.next_masks.pop();
            }),
        ),
        ("flags", Box::new(|c| c.flags.push(0))),
        ("versions", Box::new(|c| c.versions.clear())),
    ];
    for (field, edit) in edits {
        let bad = next_of_1(|c| edit(c));
        assert_rejected(
            &mut mem,
            &bad,
            |e| matches!(e, MemoryError::FieldLength { field: f, steps: 3, .. } if *f == field),
            &[&format!("`{field}`")],
        );
    }
    // Every column empty but one: still a length error, not an empty chunk.
    let mut bad = Chunk::new(1, 6, 2, 1);
    bad.obs = vec![0.0; 2];
    assert_rejected(
        &mut mem,
        &bad,
        |e| matches!(e, MemoryError::FieldLength { field: "obs", .. }),
        &["obs"],
    );
}

#[test]
fn empty_and_oversized_chunks() {
    let mut mem = full_memory();
    let empty = Chunk::new(1, 6, 2, 1);
    assert_rejected(
        &mut mem,
        &empty,
        |e| *e == MemoryError::EmptyChunk { trajectory: 1 },
        &["trajectory 1"],
    );
    let long = chunk(1, 6, 9, 0);
    assert_rejected(
        &mut mem,
        &long,
        |e| {
            *e == MemoryError::ChunkTooLong {
                len: 9,
                max_chunk: 8,
            }
        },
        &["max_chunk", "9", "8"],
    );
    let mut small = EpisodicMemory::new(MemoryConfig {
        capacity: 4,
        ..config(4)
    })
    .unwrap();
    small.insert(&chunk(1, 0, 4, 0), None).unwrap();
    let over = chunk(1, 4, 5, 0);
    assert_rejected(
        &mut small,
        &over,
        |e| {
            *e == MemoryError::ChunkOverCapacity {
                len: 5,
                capacity: 4,
            }
        },
        &["capacity"],
    );
}

#[test]
fn non_finite_values() {
    let mut mem = full_memory();
    let cases: Vec<(&str, f32, SetValue)> = vec![
        ("obs", f32::NAN, Box::new(|c, v| c.obs[3] = v)),
        ("actions", f32::INFINITY, Box::new(|c, v| c.actions[1] = v)),
        ("rewards", f32::NAN, Box::new(|c, v| c.rewards[1] = v)),
        (
            "next_obs",
            f32::NEG_INFINITY,
            Box::new(|c, v| c.next_obs[2] = v),
        ),
    ];
    for (field, value, edit) in cases {
        let bad = next_of_1(|c| edit(c, value));
        assert_rejected(
            &mut mem,
            &bad,
            |e| matches!(e, MemoryError::NonFinite { field: f, trajectory: 1, step: 7, .. } if *f == field),
            &[&format!("`{field}`"), "step 7", &value.to_string()],
        );
    }
}

#[test]
fn options_and_masks_out_of_range() {
    let mut mem = full_memory();
    let bad = next_of_1(|c| c.options[1] = 3);
    assert_rejected(
        &mut mem,
        &bad,
        |e| {
            matches!(
                e,
                MemoryError::OptionOutOfRange {
                    field: "options",
                    step: 7,
                    value: 3,
                    num_options: 3,
                    ..
                }
            )
        },
        &["`options`", "3 options"],
    );
    let bad = next_of_1(|c| c.next_options[2] = 70);
    assert_rejected(
        &mut mem,
        &bad,
        |e| {
            matches!(
                e,
                MemoryError::OptionOutOfRange {
                    field: "next_options",
                    step: 8,
                    value: 70,
                    ..
                }
            )
        },
        &["`next_options`", "70"],
    );
    let bad = next_of_1(|c| c.next_masks[0] = 0);
    assert_rejected(
        &mut mem,
        &bad,
        |e| {
            *e == MemoryError::EmptyMask {
                trajectory: 1,
                step: 6,
            }
        },
        &["next_masks"],
    );
    let bad = next_of_1(|c| c.next_masks[0] = 0b1001);
    assert_rejected(
        &mut mem,
        &bad,
        |e| {
            *e == MemoryError::MaskOutOfRange {
                trajectory: 1,
                step: 6,
                mask: 0b1001,
                num_options: 3,
            }
        },
        &["next_masks", "0x9"],
    );
}

#[test]
fn bad_flags() {
    let mut mem = full_memory();
    let bad = next_of_1(|c| c.flags[1] |= 0x40);
    assert_rejected(
        &mut mem,
        &bad,
        |e| {
            matches!(
                e,
                MemoryError::UnknownFlags {
                    step: 7,
                    unknown: 0x40,
                    ..
                }
            )
        },
        &["flags", "0x40"],
    );
    for end in [TERMINAL, TRUNCATED] {
        let bad = next_of_1(|c| c.flags[0] |= end);
        assert_rejected(
            &mut mem,
            &bad,
            |e| {
                matches!(
                    e,
                    MemoryError::EndBeforeLast {
                        trajectory: 1,
                        step: 6,
                        last: 8,
                        ..
                    }
                )
            },
            &["flags", "step 6", "step 8"],
        );
    }
}

#[test]
fn trajectory_order() {
    let mut mem = full_memory();
    for first in [0, 5, 7] {
        let bad = chunk(1, first, 2, 0);
        assert_rejected(
            &mut mem,
            &bad,
            |e| {
                *e == MemoryError::OutOfOrder {
                    trajectory: 1,
                    first_step: first,
                    expected: 6,
                }
            },
            &["first_step", "expects step 6"],
        );
    }
    let bad = chunk(99, 3, 2, 0);
    assert_rejected(
        &mut mem,
        &bad,
        |e| {
            *e == MemoryError::UnknownTrajectory {
                trajectory: 99,
                first_step: 3,
            }
        },
        &["99", "step 0"],
    );
    for first in [0, 4] {
        let bad = chunk(2, first, 1, 0);
        assert_rejected(
            &mut mem,
            &bad,
            |e| {
                *e == MemoryError::TrajectoryFinished {
                    trajectory: 2,
                    first_step: first,
                    ended_at: 3,
                }
            },
            &["trajectory 2", "ended at step 3"],
        );
    }
}
