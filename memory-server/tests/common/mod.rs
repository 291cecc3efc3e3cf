//! Helpers shared by the memory's integration tests: chunks whose observations encode
//! (trajectory, step), and fake target nets computing a known function of s′.

#![allow(dead_code, unreachable_pub)]

use hec_core::planning::PlanStep;
use hec_core::trajectory::{Bootstrap, BootstrapOut, Chunk, OPTION_START, SWITCHED, TERMINAL};
use hec_memory::{MemoryConfig, MemoryHandle, ServiceConfig};

/// Options in the test memories.
pub const K: usize = 3;

/// A small memory: obs (trajectory, step), one action, 3 options, γ = 1/2.
pub fn config(capacity: usize) -> MemoryConfig {
    MemoryConfig {
        capacity,
        obs_dim: 2,
        action_dim: 1,
        num_options: K,
        gamma: 0.5,
        floor: true,
        max_chunk: 64,
        replan_batch: 7,
        ..Default::default()
    }
}

/// A running memory service for the front-end tests (gRPC, shared memory): obs f32[`obs_dim`],
/// one action, 4 options, γ = 0.9, the rate limiter wide open, no target nets.
pub fn service(obs_dim: usize) -> (MemoryHandle, tokio::task::JoinHandle<()>) {
    hec_memory::spawn(
        ServiceConfig {
            memory: MemoryConfig {
                capacity: 20_000,
                obs_dim,
                action_dim: 1,
                num_options: 4,
                gamma: 0.9,
                floor: true,
                max_chunk: 2000,
                replan_batch: 1024,
                ..Default::default()
            },
            ratio: 1.0,
            min_size: 1,
            slack: 1_000_000,
            seed: 1,
            queue: 64,
            replan: Default::default(),
        },
        Box::new(|_| Err("this test serves no target nets".into())),
    )
    .expect("memory")
}

/// r_t of step `step` of trajectory `traj`: a multiple of 1/8 in [−1, 1].
pub fn reward_of(traj: u64, step: u32) -> f32 {
    ((traj * 7 + step as u64 * 3) % 17) as f32 / 8.0 - 1.0
}

/// ω_t.
pub fn option_of(traj: u64, step: u32) -> u32 {
    ((traj + step as u64 / 4) % K as u64) as u32
}

/// Whether ω_t ends at s_{t+1}.
pub fn switched(step: u32) -> bool {
    step % 4 == 3
}

/// Step `step` of trajectory `traj`, with its flags plus `end` (TERMINAL, TRUNCATED or 0).
pub fn push_step(chunk: &mut Chunk, traj: u64, step: u32, end: u8) {
    let mut flags = end;
    if step & 3 == 0 {
        flags |= OPTION_START;
    }
    if switched(step) {
        flags |= SWITCHED;
    }
    chunk.push(
        &[traj as f32, step as f32],
        option_of(traj, step),
        &[(traj % 5) as f32],
        reward_of(traj, step),
        &[traj as f32, (step + 1) as f32],
        option_of(traj, step + 1),
        0b011 | (1 << (step % 3)),
        flags,
        traj * 1000 + step as u64,
    );
}

/// Steps `first .. first + len` of `traj`; `end` flags the last one.
pub fn chunk(traj: u64, first: u32, len: u32, end: u8) -> Chunk {
    let mut c = Chunk::new(traj, first, 2, 1);
    for step in first..first + len {
        push_step(
            &mut c,
            traj,
            step,
            if step + 1 == first + len { end } else { 0 },
        );
    }
    c
}

/// Fake target nets: continue/switch values (multiples of 1/16) computed from s′ = (trajectory,
/// step + 1) and the version, optionally with a β for the expected-arrival ablation.
#[derive(Debug, Clone)]
pub struct FakeTargets {
    /// Version reported, and mixed into the values.
    pub version: u64,
    /// Fill β (expected arrival).
    pub beta: bool,
    /// Bootstrap calls so far.
    pub calls: usize,
    /// Largest batch seen.
    pub max_batch: usize,
}

impl FakeTargets {
    pub fn new(version: u64) -> Self {
        Self {
            version,
            beta: false,
            calls: 0,
            max_batch: 0,
        }
    }

    /// (cont, switch, β) at s′ = (traj, next_step) with the running option.
    pub fn values(
        version: u64,
        traj: u64,
        next_step: u32,
        option: u32,
    ) -> ([f32; 2], [f32; 2], f32) {
        let (t, s, v, o) = (traj, next_step as u64, version, option as u64);
        let q = |m: u64, x: u64| (x % m) as f32 / 16.0 - ((m - 1) as f32) / 32.0;
        (
            [q(33, t + 2 * s + 5 * v + o), q(29, 3 * t + s + v)],
            [q(31, t + s + 3 * v), q(27, 5 * t + s + 7 * v + o)],
            (s % 3) as f32 / 2.0,
        )
    }
}

impl Bootstrap for FakeTargets {
    fn bootstrap(
        &mut self,
        next_obs: &[f32],
        options: &[u32],
        _masks: &[u64],
        out: &mut BootstrapOut,
    ) {
        self.calls += 1;
        self.max_batch = self.max_batch.max(options.len());
        for (k, &o) in options.iter().enumerate() {
            let (c, sw, b) = Self::values(
                self.version,
                next_obs[2 * k] as u64,
                next_obs[2 * k + 1] as u32,
                o,
            );
            for i in 0..2 {
                out.cont[i][k] = c[i];
                out.switch[i][k] = sw[i];
            }
            if self.beta {
                out.beta[k] = b;
            }
        }
    }

    fn wants_beta(&self) -> bool {
        self.beta
    }

    fn version(&self) -> u64 {
        self.version
    }
}

/// How a step's bootstraps were last evaluated: by fake nets (version, expected arrival), or
/// not at all (zero bootstraps).
pub type Eval = Option<(u64, bool)>;

/// A pushed step as the tests remember it: step index, flags, last evaluation.
pub type StepRec = (u32, u8, Eval);

/// The planner's view of stored steps of `traj` (`first .. first + len`), each evaluated by the
/// given targets (None: zero bootstraps).
pub fn plan_steps(traj: u64, steps: &[StepRec]) -> Vec<PlanStep> {
    steps
        .iter()
        .map(|&(step, flags, eval)| {
            let (cont, switch, beta) = match eval {
                None => ([0.0; 2], [0.0; 2], 0.0),
                Some((v, expected_arrival)) => {
                    let (c, s, b) = FakeTargets::values(v, traj, step + 1, option_of(traj, step));
                    let beta = if expected_arrival {
                        b
                    } else if flags & SWITCHED != 0 {
                        1.0
                    } else {
                        0.0
                    };
                    (c, s, beta)
                }
            };
            PlanStep {
                reward: reward_of(traj, step),
                terminal: flags & TERMINAL != 0,
                beta,
                cont,
                switch,
            }
        })
        .collect()
}

/// The fake target nets, taking the given time per evaluation.
pub struct SlowFake(pub FakeTargets, pub std::time::Duration);

impl Bootstrap for SlowFake {
    fn bootstrap(
        &mut self,
        next_obs: &[f32],
        options: &[u32],
        masks: &[u64],
        out: &mut BootstrapOut,
    ) {
        std::thread::sleep(self.1);
        self.0.bootstrap(next_obs, options, masks, out);
    }

    fn version(&self) -> u64 {
        self.0.version
    }
}
