//! The planning benchmark: the O(T) planner against GEM's O(T²) definition on the same random
//! trajectories. The `hec bench planning` command writes its result as JSON.

use std::time::Instant;

use hec_core::planning::{check_plan, plan_linear, plan_quadratic, PlanStep};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// γ of the benchmark trajectories.
const GAMMA: f32 = 0.99;
/// Least time spent timing each planner, in seconds.
const MIN_SECONDS: f64 = 0.5;
/// Least share of the transitions the quadratic planner is timed on.
const MIN_QUADRATIC_SHARE: f64 = 0.05;

/// Throughput of both planners, in transitions planned per second.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PlanningBench {
    /// Transitions in the benchmark.
    pub transitions: usize,
    /// Steps per trajectory (the last one may be shorter).
    pub traj_len: usize,
    /// `plan_linear`, over every trajectory.
    pub linear_per_s: f64,
    /// `plan_quadratic`, over the first `quadratic_transitions` (whole trajectories).
    pub quadratic_per_s: f64,
    /// linear_per_s / quadratic_per_s.
    pub ratio: f64,
    /// Transitions the quadratic planner was timed on, and both results compared on.
    pub quadratic_transitions: usize,
}

/// Times [`plan_linear`] and [`plan_quadratic`] on random trajectories of `traj_len` steps
/// (rewards in [−1, 1], bootstraps in [−10, 10], a random mix of β, half of the trajectories
/// terminal, γ = 0.99, floor on) totalling `transitions`.
///
/// The linear planner runs over all of them, repeated until half a second has passed. The
/// quadratic one costs T²/2 per trajectory, so it runs over whole trajectories from the first
/// on until at least half a second has passed AND at least 5% of the transitions are covered
/// (or all of them are); its rate is those transitions over that time. Both results are then
/// compared on every transition the quadratic planner produced, with
/// [`check_plan`] where they are not bit-identical (a tie that rounding created).
///
/// # Panics
///
/// If `transitions` or `traj_len` is 0, or if the planners disagree.
pub fn bench_planning(transitions: usize, traj_len: usize, seed: u64) -> PlanningBench {
    assert!(
        transitions > 0 && traj_len > 0,
        "bench_planning needs transitions and traj_len > 0"
    );
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let steps: Vec<PlanStep> = (0..transitions)
        .map(|_| PlanStep {
            reward: rng.gen_range(-1.0..=1.0),
            terminal: false,
            beta: if rng.gen_bool(0.5) { 1.0 } else { 0.0 },
            cont: [rng.gen_range(-10.0..=10.0), rng.gen_range(-10.0..=10.0)],
            switch: [rng.gen_range(-10.0..=10.0), rng.gen_range(-10.0..=10.0)],
        })
        .collect();
    let mut steps = steps;
    let ranges: Vec<std::ops::Range<usize>> = (0..transitions)
        .step_by(traj_len)
        .map(|start| start..(start + traj_len).min(transitions))
        .collect();
    for range in &ranges {
        steps[range.end - 1].terminal = rng.gen_bool(0.5);
    }

    let mut linear = vec![[0.0f32; 2]; transitions];
    let started = Instant::now();
    let mut passes = 0usize;
    while passes == 0 || started.elapsed().as_secs_f64() < MIN_SECONDS {
        for range in &ranges {
            plan_linear(
                &steps[range.clone()],
                GAMMA,
                true,
                &mut linear[range.clone()],
            );
        }
        passes += 1;
    }
    let linear_per_s = (passes * transitions) as f64 / started.elapsed().as_secs_f64();

    let mut quadratic: Vec<Vec<[f32; 2]>> = Vec::new();
    let mut covered = 0usize;
    let started = Instant::now();
    for range in &ranges {
        let enough = covered as f64 >= MIN_QUADRATIC_SHARE * transitions as f64
            && started.elapsed().as_secs_f64() >= MIN_SECONDS;
        if enough {
            break;
        }
        quadratic.push(plan_quadratic(&steps[range.clone()], GAMMA, true));
        covered += range.len();
    }
    let quadratic_per_s = covered as f64 / started.elapsed().as_secs_f64();

    for (range, quad) in ranges.iter().zip(&quadratic) {
        let lin = &linear[range.clone()];
        let same = lin
            .iter()
            .zip(quad)
            .all(|(a, b)| a[0].to_bits() == b[0].to_bits() && a[1].to_bits() == b[1].to_bits());
        if !same {
            if let Err(e) = check_plan(&steps[range.clone()], GAMMA, true, lin) {
                panic!(
                    "planners disagree on the trajectory at {}..{}: {e}",
                    range.start, range.end
                );
            }
        }
    }
    PlanningBench {
        transitions,
        traj_len,
        linear_per_s,
        quadratic_per_s,
        ratio: linear_per_s / quadratic_per_s,
        quadratic_transitions: covered,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_bench_runs_and_agrees() {
        let b = bench_planning(2_000, 300, 1);
        assert_eq!((b.transitions, b.traj_len), (2_000, 300));
        assert!(b.quadratic_transitions >= 100 && b.quadratic_transitions <= 2_000);
        assert!(b.linear_per_s > 0.0 && b.quadratic_per_s > 0.0 && b.ratio > 0.0);
    }
}
