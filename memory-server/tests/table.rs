//! The memory table through its public API: stitching, eviction, planning at insert and on
//! re-plan, sampling, the insertion-order cursor, and a model-based property test of random
//! interleaved actors on small rings.

mod common;

use std::collections::{HashMap, VecDeque};

use common::*;
use hec_core::planning::{check_plan, plan_linear, plan_quadratic, PlanStep};
use hec_core::trajectory::{Batch, Bootstrap, Chunk, TERMINAL, TRUNCATED};
use hec_memory::{EpisodicMemory, MemoryConfig, MemoryError};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn memory(capacity: usize) -> EpisodicMemory {
    EpisodicMemory::new(config(capacity)).unwrap()
}

fn returns(mem: &EpisodicMemory, id: u64) -> Vec<[f32; 2]> {
    mem.planned(id).unwrap().iter().map(|p| p.returns).collect()
}

fn linear(steps: &[PlanStep], cfg: &MemoryConfig) -> Vec<[f32; 2]> {
    let mut out = vec![[0.0; 2]; steps.len()];
    plan_linear(steps, cfg.gamma, cfg.floor, &mut out);
    out
}

fn stepwise(first: u32, flags: &[u8], eval: Option<(u64, bool)>) -> Vec<StepRec> {
    flags
        .iter()
        .enumerate()
        .map(|(k, &f)| (first + k as u32, f, eval))
        .collect()
}

#[test]
fn new_rejects_each_bad_field() {
    let ok = config(8);
    let cases: Vec<(&str, MemoryConfig)> = vec![
        (
            "capacity",
            MemoryConfig {
                capacity: 0,
                ..ok.clone()
            },
        ),
        (
            "obs_dim",
            MemoryConfig {
                obs_dim: 0,
                ..ok.clone()
            },
        ),
        (
            "action_dim",
            MemoryConfig {
                action_dim: 0,
                ..ok.clone()
            },
        ),
        (
            "num_options",
            MemoryConfig {
                num_options: 0,
                ..ok.clone()
            },
        ),
        (
            "num_options",
            MemoryConfig {
                num_options: 65,
                ..ok.clone()
            },
        ),
        (
            "gamma",
            MemoryConfig {
                gamma: 1.5,
                ..ok.clone()
            },
        ),
        (
            "gamma",
            MemoryConfig {
                gamma: f32::NAN,
                ..ok.clone()
            },
        ),
        (
            "max_chunk",
            MemoryConfig {
                max_chunk: 0,
                ..ok.clone()
            },
        ),
        (
            "replan_batch",
            MemoryConfig {
                replan_batch: 0,
                ..ok.clone()
            },
        ),
    ];
    for (field, cfg) in cases {
        match EpisodicMemory::new(cfg) {
            Err(MemoryError::Config { field: f, reason }) => {
                assert_eq!(f, field);
                assert!(!reason.is_empty());
            }
            other => panic!("{field}: expected a config error, got {other:?}"),
        }
    }
    let mem = EpisodicMemory::new(ok.clone()).unwrap();
    assert_eq!((mem.len(), mem.capacity(), mem.is_empty()), (0, 8, true));
    assert_eq!(mem.config(), &ok);
}

#[test]
fn chunks_stitch_into_the_trajectory_pushed() {
    let mut mem = memory(100);
    // Two actors interleaved.
    mem.insert(&chunk(1, 0, 3, 0), None).unwrap();
    mem.insert(&chunk(2, 0, 2, 0), None).unwrap();
    mem.insert(&chunk(1, 3, 4, 0), None).unwrap();
    mem.insert(&chunk(2, 2, 1, TERMINAL), None).unwrap();
    mem.insert(&chunk(1, 7, 2, TRUNCATED), None).unwrap();
    mem.check_invariants().unwrap();
    assert_eq!(mem.trajectory(1), Some(chunk(1, 0, 9, TRUNCATED)));
    assert_eq!(mem.trajectory(2), Some(chunk(2, 0, 3, TERMINAL)));
    assert_eq!(mem.trajectory(3), None);
    assert_eq!(
        (mem.len(), mem.num_trajectories(), mem.inserted_total()),
        (12, 2, 12)
    );
}

/// Without targets every bootstrap is 0: R is the best partial discounted return.
#[test]
fn returns_without_targets_are_monte_carlo_like() {
    let mut mem = memory(16);
    let c = chunk(4, 0, 3, TERMINAL);
    let out = mem.insert(&c, None).unwrap();
    assert_eq!(
        (out.stored, out.evicted, out.replanned, out.finished),
        (3, 0, 3, true)
    );
    let r: Vec<f32> = (0..3).map(|t| reward_of(4, t)).collect();
    // Horizon values of step t: partial sums with γ = 1/2, floored at r_t.
    let best = |t: usize| {
        let mut acc = 0.0f32;
        let mut best = f32::MIN;
        for h in 0..3 - t {
            acc += r[t + h] * 0.5f32.powi(h as i32);
            best = best.max(acc);
        }
        best
    };
    let expected: Vec<[f32; 2]> = (0..3).map(|t| [best(t), best(t)]).collect();
    assert_eq!(returns(&mem, 4), expected);
    assert!(mem
        .planned(4)
        .unwrap()
        .iter()
        .all(|p| p.planned_with == 0 && p.bootstrap == [0.0; 2]));
}

#[test]
fn insert_plans_the_stored_trajectory_with_the_targets() {
    let mut mem = memory(64);
    let mut nets = FakeTargets::new(3);
    mem.insert(&chunk(9, 0, 5, 0), Some(&mut nets)).unwrap();
    let mut later = FakeTargets::new(5);
    mem.insert(&chunk(9, 5, 4, TRUNCATED), Some(&mut later))
        .unwrap();
    let c = mem.trajectory(9).unwrap();
    let mut steps = stepwise(0, &c.flags[..5], Some((3, false)));
    steps.extend(stepwise(5, &c.flags[5..], Some((5, false))));
    let plan = plan_steps(9, &steps);
    assert_eq!(returns(&mem, 9), linear(&plan, mem.config()));
    assert_eq!(returns(&mem, 9), plan_quadratic(&plan, 0.5, true));
    // R of the first chunk's steps depends on version-3 bootstraps: the oldest counts.
    let versions: Vec<u64> = mem
        .planned(9)
        .unwrap()
        .iter()
        .map(|p| p.planned_with)
        .collect();
    assert_eq!(versions, [3, 3, 3, 3, 3, 5, 5, 5, 5]);
    assert_eq!((nets.calls, later.calls), (1, 1));
}

#[test]
fn expected_arrival_uses_the_nets_beta() {
    let mut mem = memory(64);
    let mut nets = FakeTargets {
        beta: true,
        ..FakeTargets::new(2)
    };
    mem.insert(&chunk(5, 0, 7, 0), Some(&mut nets)).unwrap();
    let c = mem.trajectory(5).unwrap();
    let plan = plan_steps(5, &stepwise(0, &c.flags, Some((2, true))));
    assert!(plan.iter().any(|s| s.beta == 0.5));
    assert_eq!(returns(&mem, 5), plan_quadratic(&plan, 0.5, true));
    let boots: Vec<[f32; 2]> = mem
        .planned(5)
        .unwrap()
        .iter()
        .map(|p| p.bootstrap)
        .collect();
    let expected: Vec<[f32; 2]> = plan
        .iter()
        .map(|s| [s.bootstrap(0), s.bootstrap(1)])
        .collect();
    assert_eq!(boots, expected);
}

#[test]
fn replan_evaluates_in_batches_and_matches_the_definition() {
    let mut mem = memory(40);
    for traj in 0..6u64 {
        let end = [0, TERMINAL, TRUNCATED][traj as usize % 3];
        mem.insert(&chunk(traj, 0, 4 + traj as u32, end), None)
            .unwrap();
    }
    assert_eq!(mem.len(), 39);
    let mut nets = FakeTargets::new(11);
    let stats = mem.replan(&mut nets);
    assert_eq!(
        (stats.transitions, stats.trajectories, stats.version),
        (39, 6, 11)
    );
    assert!(stats.seconds_bootstrap >= 0.0 && stats.seconds_walk >= 0.0);
    assert_eq!((nets.calls, nets.max_batch), (6, 7)); // ⌈39 / 7⌉ calls of at most replan_batch
    for traj in 0..6u64 {
        let c = mem.trajectory(traj).unwrap();
        let plan = plan_steps(traj, &stepwise(0, &c.flags, Some((11, false))));
        assert_eq!(
            returns(&mem, traj),
            plan_quadratic(&plan, 0.5, true),
            "trajectory {traj}"
        );
        assert!(mem
            .planned(traj)
            .unwrap()
            .iter()
            .all(|p| p.planned_with == 11));
        if c.flags.last().unwrap() & TERMINAL != 0 {
            assert_eq!(
                mem.planned(traj).unwrap().last().unwrap().bootstrap,
                [0.0; 2]
            );
        }
    }
    mem.check_invariants().unwrap();
}

#[test]
fn eviction_cuts_trajectories_at_the_head() {
    let mut mem = memory(5);
    mem.insert(&chunk(1, 0, 3, TERMINAL), None).unwrap();
    mem.insert(&chunk(2, 0, 4, 0), None).unwrap(); // evicts steps 0, 1 of trajectory 1
    mem.check_invariants().unwrap();
    assert_eq!(mem.trajectory(1), Some(chunk(1, 2, 1, TERMINAL)));
    // The suffix keeps the returns it had: R_2 depends only on step 2.
    assert_eq!(returns(&mem, 1), vec![[reward_of(1, 2); 2]]);
    let out = mem.insert(&chunk(2, 4, 2, 0), None).unwrap(); // evicts 1's last step and 2's head
    assert_eq!(out.evicted, 2);
    mem.check_invariants().unwrap();
    assert_eq!(
        mem.trajectory(1),
        None,
        "a finished trajectory with nothing stored is forgotten"
    );
    assert_eq!(mem.trajectory(2), Some(chunk(2, 1, 5, 0)));
    let plan = plan_steps(2, &stepwise(1, &mem.trajectory(2).unwrap().flags, None));
    assert_eq!(returns(&mem, 2), linear(&plan, mem.config()));
    // A new trajectory pushes all of trajectory 2 out; 2 is unfinished, so it stays known.
    mem.insert(&chunk(3, 0, 5, 0), None).unwrap();
    mem.check_invariants().unwrap();
    assert_eq!(mem.trajectory(2), Some(Chunk::new(2, 6, 2, 1)));
    assert_eq!((mem.num_trajectories(), mem.tracked_trajectories()), (1, 2));
    assert!(matches!(
        mem.insert(&chunk(2, 5, 1, 0), None),
        Err(MemoryError::OutOfOrder { expected: 6, .. })
    ));
    mem.insert(&chunk(2, 6, 2, TERMINAL), None).unwrap();
    mem.check_invariants().unwrap();
    assert_eq!(mem.trajectory(2), Some(chunk(2, 6, 2, TERMINAL)));
    assert_eq!(mem.trajectory(3), Some(chunk(3, 2, 3, 0)));
}

/// A chunk as long as the ring, for a trajectory whose own head is the oldest slot.
#[test]
fn a_trajectory_can_evict_its_own_head() {
    let mut mem = memory(3);
    mem.insert(&chunk(7, 0, 3, 0), None).unwrap();
    mem.insert(&chunk(7, 3, 2, 0), None).unwrap();
    mem.check_invariants().unwrap();
    assert_eq!(mem.trajectory(7), Some(chunk(7, 2, 3, 0)));
    mem.insert(&chunk(7, 5, 3, TERMINAL), None).unwrap();
    mem.check_invariants().unwrap();
    assert_eq!(mem.trajectory(7), Some(chunk(7, 5, 3, TERMINAL)));
    assert_eq!(
        (mem.len(), mem.num_trajectories(), mem.inserted_total()),
        (3, 1, 8)
    );
}

#[test]
fn recent_follows_insertion_order_and_skips_evicted() {
    let mut mem = memory(6);
    let mut batch = Batch::default();
    assert_eq!(mem.recent(0, 10, &mut batch), 0);
    assert!(batch.is_empty());
    mem.insert(&chunk(1, 0, 2, 0), None).unwrap(); // seq 0, 1
    mem.insert(&chunk(2, 0, 3, 0), None).unwrap(); // seq 2, 3, 4
    let next = mem.recent(1, 2, &mut batch);
    assert_eq!(next, 3);
    let got: Vec<[f32; 2]> = (0..batch.len())
        .map(|i| [batch.obs_of(i)[0], batch.obs_of(i)[1]])
        .collect();
    assert_eq!(got, vec![[1.0, 1.0], [2.0, 0.0]]);
    mem.insert(&chunk(1, 2, 4, 0), None).unwrap(); // seq 5 ..= 8; 0, 1, 2 evicted
    let next = mem.recent(next, 100, &mut batch);
    assert_eq!(next, 9);
    let got: Vec<[f32; 2]> = (0..batch.len())
        .map(|i| [batch.obs_of(i)[0], batch.obs_of(i)[1]])
        .collect();
    assert_eq!(
        got,
        vec![
            [2.0, 1.0],
            [2.0, 2.0],
            [1.0, 2.0],
            [1.0, 3.0],
            [1.0, 4.0],
            [1.0, 5.0]
        ]
    );
    // Evicted ones are skipped: from cursor 0 the oldest stored is seq 3.
    assert_eq!(mem.recent(0, 1, &mut batch), 4);
    assert_eq!(batch.obs_of(0), &[2.0, 1.0]);
    // Nothing new: the cursor stays, the batch is emptied.
    assert_eq!(mem.recent(9, 5, &mut batch), 9);
    assert!(batch.is_empty());
    assert_eq!(mem.recent(50, 5, &mut batch), 50);
    assert_eq!(batch.r1.len(), 0);
}

#[test]
fn sample_is_consistent_and_refuses_an_empty_memory() {
    let mut mem = memory(50);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut batch = Batch::default();
    assert_eq!(
        mem.sample(4, &mut rng, &mut batch),
        Err(MemoryError::EmptyMemory { requested: 4 })
    );
    assert_eq!(mem.sample(0, &mut rng, &mut batch), Ok(()));
    let mut nets = FakeTargets::new(1);
    mem.insert(&chunk(1, 0, 10, TERMINAL), Some(&mut nets))
        .unwrap();
    mem.insert(&chunk(2, 0, 6, 0), None).unwrap();
    mem.sample(500, &mut rng, &mut batch).unwrap();
    assert_eq!(
        (
            batch.len(),
            batch.obs.len(),
            batch.actions.len(),
            batch.r2.len()
        ),
        (500, 1000, 500, 500)
    );
    let mut seen = std::collections::HashSet::new();
    for i in 0..batch.len() {
        let (traj, step) = (batch.obs_of(i)[0] as u64, batch.obs_of(i)[1] as u32);
        seen.insert((traj, step));
        assert_sampled_consistent(&mem, &batch, i, traj, step);
    }
    assert_eq!(
        seen.len(),
        16,
        "500 uniform draws over 16 transitions reach them all"
    );
}

fn assert_sampled_consistent(mem: &EpisodicMemory, batch: &Batch, i: usize, traj: u64, step: u32) {
    let stored = mem.trajectory(traj).expect("sampled trajectory is stored");
    let k = (step - stored.first_step) as usize;
    assert!(k < stored.len(), "sampled step {step} of {traj} is stored");
    assert_eq!(batch.next_obs_of(i), &[traj as f32, (step + 1) as f32]);
    assert_eq!(batch.action_of(i), &[(traj % 5) as f32]);
    assert_eq!(batch.rewards[i], reward_of(traj, step));
    assert_eq!(batch.options[i], option_of(traj, step));
    assert_eq!(batch.next_options[i], option_of(traj, step + 1));
    assert_eq!(batch.flags[i], stored.flags[k]);
    assert_eq!(batch.next_masks[i], stored.next_masks[k]);
    let p = mem.planned(traj).unwrap()[k];
    assert_eq!(
        [batch.r1[i], batch.r2[i], batch.planned_with[i] as f32],
        [p.returns[0], p.returns[1], p.planned_with as f32]
    );
}

// ---------------------------------------------------------------------------------------------
// Model-based property test.

#[derive(Clone, Debug)]
enum Op {
    Push {
        actor: usize,
        len: u32,
        end: u8,
        targets: Option<(u64, bool)>,
    },
    Replay {
        actor: usize,
    },
    Replan {
        version: u64,
        beta: bool,
    },
    Sample(usize),
    Recent(usize),
}

fn op() -> impl Strategy<Value = Op> {
    let targets = prop_oneof![Just(None), (1u64..20, any::<bool>()).prop_map(Some)];
    prop_oneof![
        6 => (0usize..4, 1u32..=12, prop_oneof![3 => Just(0u8), 1 => Just(TERMINAL), 1 => Just(TRUNCATED)], targets)
            .prop_map(|(actor, len, end, targets)| Op::Push { actor, len, end, targets }),
        1 => (0usize..4).prop_map(|actor| Op::Replay { actor }),
        1 => (1u64..20, any::<bool>()).prop_map(|(version, beta)| Op::Replan { version, beta }),
        1 => (0usize..40).prop_map(Op::Sample),
        1 => (0usize..15).prop_map(Op::Recent),
    ]
}

#[derive(Default)]
struct TrajModel {
    /// (step, flags, evaluation) of every step ever pushed.
    steps: Vec<(u32, u8, Eval)>,
    stored: usize,
    finished: bool,
}

struct Model {
    cap: usize,
    /// Chunks go in through `insert_deferred`; returns are planned only before reads.
    deferred: bool,
    ring: VecDeque<(u64, u64, u32)>,
    next_seq: u64,
    trajs: HashMap<u64, TrajModel>,
    actors: Vec<(u64, u32)>,
    episodes: u64,
    cursor: u64,
    /// Trajectory id an actor last finished, for replaying to it.
    finished_by: Vec<Option<u64>>,
}

impl Model {
    fn new(cap: usize, deferred: bool) -> Self {
        let actors = (0..4).map(|a| (a as u64 * 1000, 0)).collect();
        Self {
            cap,
            deferred,
            ring: VecDeque::new(),
            next_seq: 0,
            trajs: HashMap::new(),
            actors,
            episodes: 0,
            cursor: 0,
            finished_by: vec![None; 4],
        }
    }

    fn apply(
        &mut self,
        mem: &mut EpisodicMemory,
        op: &Op,
        rng: &mut ChaCha8Rng,
    ) -> Result<(), TestCaseError> {
        match *op {
            Op::Push {
                actor,
                len,
                end,
                targets,
            } => {
                let (traj, first) = self.actors[actor];
                let c = chunk(traj, first, len, end);
                let mut nets = targets.map(|(v, beta)| FakeTargets {
                    beta,
                    ..FakeTargets::new(v)
                });
                let nets = nets.as_mut().map(|n| n as &mut dyn Bootstrap);
                let result = if self.deferred {
                    mem.insert_deferred(&c, nets)
                } else {
                    mem.insert(&c, nets)
                };
                if len as usize > self.cap {
                    prop_assert!(
                        matches!(result, Err(MemoryError::ChunkOverCapacity { .. })),
                        "{:?}",
                        result
                    );
                    return Ok(());
                }
                let out = result.map_err(|e| TestCaseError::fail(e.to_string()))?;
                let mut evicted = 0;
                for (k, &flags) in c.flags.iter().enumerate() {
                    if self.ring.len() == self.cap {
                        let (_, old, _) = self.ring.pop_front().unwrap();
                        self.trajs.get_mut(&old).unwrap().stored -= 1;
                        evicted += 1;
                    }
                    self.ring.push_back((self.next_seq, traj, first + k as u32));
                    self.next_seq += 1;
                    let t = self.trajs.entry(traj).or_default();
                    t.steps.push((first + k as u32, flags, targets));
                    t.stored += 1;
                }
                let t = &mut self.trajs.get_mut(&traj).unwrap();
                t.finished = end != 0;
                // Deferred, only a finished trajectory is planned at once.
                let replanned = if self.deferred && end == 0 {
                    0
                } else {
                    t.stored
                };
                prop_assert_eq!(
                    (out.stored, out.evicted, out.replanned, out.finished),
                    (len as usize, evicted, replanned, end != 0)
                );
                if end != 0 {
                    self.episodes += 1;
                    self.finished_by[actor] = Some(traj);
                    self.actors[actor] = (actor as u64 * 1000 + self.episodes, 0);
                } else {
                    self.actors[actor].1 += len;
                }
            }
            Op::Replay { actor } => {
                let (traj, next) = self.actors[actor];
                let (target, first, len) = match (next, self.finished_by[actor]) {
                    (n, _) if n > 0 => (traj, n - 1, 1),
                    (_, Some(done)) => (done, self.trajs[&done].steps.len() as u32, 1),
                    _ => (traj, 5, 1),
                };
                let result = mem.insert(&chunk(target, first, len, 0), None);
                let known = self
                    .trajs
                    .get(&target)
                    .is_some_and(|t| !t.finished || t.stored > 0);
                let ok = match &result {
                    Err(MemoryError::OutOfOrder { .. }) => next > 0,
                    Err(MemoryError::TrajectoryFinished { .. }) => known,
                    Err(MemoryError::UnknownTrajectory { .. }) => !known,
                    _ => false,
                };
                prop_assert!(ok, "replay to {} at {}: {:?}", target, first, result);
            }
            Op::Replan { version, beta } => {
                let mut nets = FakeTargets {
                    beta,
                    ..FakeTargets::new(version)
                };
                let stats = mem.replan(&mut nets);
                prop_assert_eq!(stats.transitions, self.ring.len());
                prop_assert_eq!(
                    stats.trajectories,
                    self.trajs.values().filter(|t| t.stored > 0).count()
                );
                prop_assert!(nets.max_batch <= 7);
                for t in self.trajs.values_mut() {
                    let n = t.steps.len();
                    for s in &mut t.steps[n - t.stored..] {
                        s.2 = Some((version, beta));
                    }
                }
            }
            Op::Sample(n) => {
                mem.plan_stale();
                let mut batch = Batch::default();
                let result = mem.sample(n, rng, &mut batch);
                if self.ring.is_empty() && n > 0 {
                    prop_assert_eq!(result, Err(MemoryError::EmptyMemory { requested: n }));
                    return Ok(());
                }
                prop_assert_eq!(result, Ok(()));
                prop_assert_eq!(batch.len(), n);
                for i in 0..n {
                    let (traj, step) = (batch.obs_of(i)[0] as u64, batch.obs_of(i)[1] as u32);
                    prop_assert!(self.ring.iter().any(|&(_, t, s)| (t, s) == (traj, step)));
                    assert_sampled_consistent(mem, &batch, i, traj, step);
                }
            }
            Op::Recent(max) => {
                mem.plan_stale();
                let mut batch = Batch::default();
                let next = mem.recent(self.cursor, max, &mut batch);
                let expected: Vec<_> = self
                    .ring
                    .iter()
                    .filter(|e| e.0 >= self.cursor)
                    .take(max)
                    .collect();
                let got: Vec<(u64, u32)> = (0..batch.len())
                    .map(|i| (batch.obs_of(i)[0] as u64, batch.obs_of(i)[1] as u32))
                    .collect();
                prop_assert_eq!(got, expected.iter().map(|e| (e.1, e.2)).collect::<Vec<_>>());
                let oldest = self.next_seq - self.ring.len() as u64;
                let expected_next = expected.last().map_or(self.cursor.max(oldest), |e| e.0 + 1);
                prop_assert_eq!(next, expected_next);
                self.cursor = next;
            }
        }
        Ok(())
    }

    /// Checks the table against the model; the returns too when `plan` (deferred, after
    /// planning what is stale; eager, they must be right after every operation).
    fn verify(&self, mem: &mut EpisodicMemory, plan: bool) -> Result<(), TestCaseError> {
        mem.check_invariants().map_err(TestCaseError::fail)?;
        if self.deferred {
            if !plan {
                return Ok(());
            }
            mem.plan_stale();
        }
        prop_assert!(mem.is_planned());
        prop_assert_eq!(mem.len(), self.ring.len());
        prop_assert_eq!(mem.inserted_total(), self.next_seq);
        prop_assert_eq!(
            mem.num_trajectories(),
            self.trajs.values().filter(|t| t.stored > 0).count()
        );
        let cfg = mem.config();
        for (&id, t) in &self.trajs {
            let n = t.steps.len();
            let got = mem.trajectory(id);
            if t.stored == 0 && t.finished {
                prop_assert_eq!(got, None);
                continue;
            }
            let suffix = &t.steps[n - t.stored..];
            let first = if t.stored == 0 { n as u32 } else { suffix[0].0 };
            let mut expected = Chunk::new(id, first, 2, 1);
            for &(step, flags, _) in suffix {
                push_step(&mut expected, id, step, flags & (TERMINAL | TRUNCATED));
            }
            prop_assert_eq!(got, Some(expected));
            let plan = plan_steps(id, suffix);
            let planned = mem.planned(id).unwrap();
            let r: Vec<[f32; 2]> = planned.iter().map(|p| p.returns).collect();
            prop_assert_eq!(&r, &linear(&plan, cfg));
            prop_assert_eq!(check_plan(&plan, cfg.gamma, cfg.floor, &r), Ok(()));
            if t.stored <= 16 {
                // Every value exactly representable: bit-identical to the definition.
                prop_assert_eq!(&r, &plan_quadratic(&plan, cfg.gamma, cfg.floor));
            }
            let mut oldest = u64::MAX;
            for (p, s) in planned.iter().zip(suffix).rev() {
                oldest = oldest.min(s.2.map_or(0, |e| e.0));
                prop_assert_eq!(p.planned_with, oldest);
            }
        }
        Ok(())
    }
}

fn config_for_props() -> Config {
    Config {
        cases: 512,
        rng_seed: RngSeed::Fixed(0x3e3_0e7),
        failure_persistence: None,
        ..Config::default()
    }
}

proptest! {
    #![proptest_config(config_for_props())]

    /// Random interleaved actors on small rings: after every operation the links, the index and
    /// the counts agree, the stored data is the pushed suffix, and R is the planner's answer on it;
    /// the same with planning deferred to the reads (R checked after every third operation).
    #[test]
    fn interleaved_actors_keep_the_table_consistent(
        capacity in 1usize..=40,
        ops in prop::collection::vec(op(), 1..80),
        seed in any::<u64>(),
        deferred in any::<bool>(),
    ) {
        let mut mem = memory(capacity);
        let mut model = Model::new(capacity, deferred);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for (i, op) in ops.iter().enumerate() {
            model.apply(&mut mem, op, &mut rng)?;
            // Deferred, several chunks pile up between plans.
            model.verify(&mut mem, i % 3 == 2 || i + 1 == ops.len())?;
        }
    }
}

#[test]
fn slots_since_names_the_ring_slots_of_the_newest_transitions() {
    let mut m = EpisodicMemory::new(common::config(10)).unwrap();
    assert!(m.slots_since(0).is_empty());
    for traj in 0..5u64 {
        m.insert(&common::chunk(traj, 0, 5, 0), None).unwrap();
    }
    // 25 inserted into 10 slots: seq s lives in slot s % 10, the oldest stored is 15.
    assert_eq!(m.slots_since(20), vec![0..5]);
    assert_eq!(m.slots_since(12), vec![5..10, 0..5]);
    assert_eq!(m.slots_since(17), vec![7..10, 0..5]);
    assert!(m.slots_since(25).is_empty());
    m.insert(&common::chunk(9, 0, 5, 0), None).unwrap();
    assert_eq!(m.slots_since(25), vec![5..10]);
}

/// The dashboard's reads: the newest acting version among stored steps (evicted ones gone),
/// and stored steps counted per place and option, steps outside every place skipped.
#[test]
fn acting_version_and_option_counts_follow_what_is_stored() {
    let mut mem = memory(6);
    assert_eq!(mem.newest_acting_version(), 0);
    mem.insert(&chunk(3, 0, 4, TERMINAL), None).unwrap();
    mem.insert(&chunk(1, 0, 2, 0), None).unwrap();
    // Versions are traj·1000 + step: trajectory 3's last step is the newest.
    assert_eq!(mem.newest_acting_version(), 3003);
    // Place = the step number, for steps below 3.
    let counts = mem.option_counts_by(3, |s| (s[1] < 3.0).then_some(s[1] as usize));
    let mut want = vec![vec![0u64; K]; 3];
    for (traj, steps) in [(3u64, 4u32), (1, 2)] {
        for step in (0..steps).filter(|&s| s < 3) {
            want[step as usize][option_of(traj, step) as usize] += 1;
        }
    }
    assert_eq!(counts, want);
    // Two more steps evict trajectory 3's first two; its newest step is still stored.
    mem.insert(&chunk(1, 2, 2, TERMINAL), None).unwrap();
    assert_eq!(mem.newest_acting_version(), 3003);
    mem.insert(&chunk(2, 0, 4, 0), None).unwrap();
    assert_eq!(mem.newest_acting_version(), 2003);
    let total: u64 = mem.option_counts_by(1, |_| Some(0)).iter().flatten().sum();
    assert_eq!(total, mem.len() as u64);
}
