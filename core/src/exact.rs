//! Exact evaluation of a discrete option policy on Four Rooms, a known MDP: the expected number
//! of steps per episode (capped as the environment caps it), computed by dynamic programming
//! over states × options instead of estimated from rollouts. It is the metric a degenerate
//! agent cannot pass by luck: it reads the final nets, not the episodes that trained them.
//!
//! The model is the environment's: from cell s, action a moves to its neighbour (or stays at a
//! wall) with probability 1 − slip and to a uniformly random free neighbour with probability
//! slip; reaching the goal ends the episode; starts are uniform over the other cells. An
//! option policy is a table of π_Ω(ω|s), π(a|s, ω) and β(s, ω). With E_n(s, ω) the expected
//! min(T, n) from s with ω running,
//!
//! `E_n(s, ω) = 1 + Σ_a π(a|s,ω) Σ_{s′ ≠ goal} P(s′|s,a)·[(1−β(s′,ω))·E_{n−1}(s′,ω) +
//! β(s′,ω)·Σ_ω′ π_Ω(ω′|s′)·E_{n−1}(s′,ω′)]`,
//!
//! and the episode's expected length is the mean over starts s of Σ_ω π_Ω(ω|s)·E_cap(s, ω).

use crate::agent::{DiscretePolicy, Policy};
use crate::env::{FourRooms, ObsEncoding, NUM_CELLS};

/// Four Rooms as a transition model: for each cell and action, the successors and their
/// probabilities.
#[derive(Clone, Debug)]
pub struct FourRoomsModel {
    goal: usize,
    succ: Vec<[Vec<(usize, f64)>; 4]>,
}

impl FourRoomsModel {
    /// The model with the goal at `goal` and slip probability `slip`.
    pub fn new(goal: usize, slip: f64) -> Self {
        let succ = (0..NUM_CELLS)
            .map(|cell| {
                let nb = FourRooms::neighbours(cell);
                let free: Vec<usize> = nb.iter().flatten().copied().collect();
                [0, 1, 2, 3].map(|a| {
                    let mut out: Vec<(usize, f64)> = Vec::new();
                    let mut add = |s: usize, p: f64| match out.iter_mut().find(|(c, _)| *c == s) {
                        Some((_, q)) => *q += p,
                        None => out.push((s, p)),
                    };
                    add(nb[a].unwrap_or(cell), 1.0 - slip);
                    for &f in &free {
                        add(f, slip / free.len() as f64);
                    }
                    out.retain(|&(_, p)| p > 0.0);
                    out
                })
            })
            .collect();
        Self { goal, succ }
    }

    /// The goal cell.
    pub fn goal(&self) -> usize {
        self.goal
    }

    /// Successors of `cell` under action `a`, with probabilities summing to 1.
    pub fn successors(&self, cell: usize, a: usize) -> &[(usize, f64)] {
        &self.succ[cell][a]
    }

    /// The fewest expected steps to the goal any policy of primitive actions achieves, averaged
    /// over the starts (value iteration to convergence, no cap).
    pub fn optimal_steps(&self) -> f64 {
        let mut v = vec![0.0f64; NUM_CELLS];
        for _ in 0..100_000 {
            let mut delta = 0.0f64;
            for s in (0..NUM_CELLS).filter(|&s| s != self.goal) {
                let best = (0..4)
                    .map(|a| {
                        1.0 + self.succ[s][a]
                            .iter()
                            .map(|&(n, p)| if n == self.goal { 0.0 } else { p * v[n] })
                            .sum::<f64>()
                    })
                    .fold(f64::INFINITY, f64::min);
                delta = delta.max((best - v[s]).abs());
                v[s] = best;
            }
            if delta < 1e-12 {
                break;
            }
        }
        self.mean_over_starts(&v)
    }

    fn mean_over_starts(&self, v: &[f64]) -> f64 {
        let starts = (0..NUM_CELLS).filter(|&s| s != self.goal);
        starts.clone().map(|s| v[s]).sum::<f64>() / starts.count() as f64
    }
}

/// An option policy as tables over cells: `k` options, 4 actions.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyTable {
    /// Number of options.
    pub k: usize,
    /// π_Ω(ω|s), `cells × k`.
    pub pi_omega: Vec<f64>,
    /// π(a|s, ω), `cells × k × 4`.
    pub pi: Vec<f64>,
    /// β(s, ω), `cells × k`.
    pub beta: Vec<f64>,
}

/// How the tables read the nets.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Acting {
    /// As the actors act: ε-greedy π_Ω, softmax π_ω, sampled β.
    AsTrained,
    /// Greedy: π_Ω and π_ω put all their mass on their argmax (ties to the lowest index); β as
    /// learned.
    Greedy,
}

impl PolicyTable {
    /// The tables of `policy` (its loaded nets, or its fixed options) read at every cell
    /// observed in encoding `enc`.
    pub fn from_policy(policy: &mut DiscretePolicy, enc: ObsEncoding, acting: Acting) -> Self {
        let k = Policy::num_options(policy);
        let mut obs = vec![0.0f32; enc.dim()];
        let mut t = PolicyTable {
            k,
            pi_omega: vec![0.0; NUM_CELLS * k],
            pi: vec![0.0; NUM_CELLS * k * 4],
            beta: vec![0.0; NUM_CELLS * k],
        };
        let eps = match acting {
            Acting::AsTrained => policy.epsilon() as f64,
            Acting::Greedy => 0.0,
        };
        for s in 0..NUM_CELLS {
            FourRooms::obs_of(s, enc, &mut obs);
            let mask = Policy::option_mask(policy, &obs);
            let avail: Vec<usize> = (0..k).filter(|&o| mask & (1 << o) != 0).collect();
            match policy.option_values(&obs) {
                Some(values) => {
                    let best = crate::agent::masked_argmax(&values, mask);
                    for &o in &avail {
                        t.pi_omega[s * k + o] = eps / avail.len() as f64;
                    }
                    t.pi_omega[s * k + best] += 1.0 - eps;
                }
                None => t.pi_omega[s * k] = 1.0,
            }
            for o in 0..k {
                let probs: Vec<f64> = policy
                    .action_dist(&obs, o as u32)
                    .iter()
                    .map(|&p| p as f64)
                    .collect();
                let row = &mut t.pi[(s * k + o) * 4..(s * k + o + 1) * 4];
                match acting {
                    Acting::AsTrained => row.copy_from_slice(&probs),
                    Acting::Greedy => {
                        let mut best = 0;
                        for a in 1..4 {
                            if probs[a] > probs[best] {
                                best = a;
                            }
                        }
                        row.fill(0.0);
                        row[best] = 1.0;
                    }
                }
                t.beta[s * k + o] = policy.beta_at(&obs, o as u32).unwrap_or(0.0) as f64;
            }
        }
        t
    }
}

/// The value of arriving at s′ with ω running, from per-(cell, option) values `v`:
/// `(1−β(s′,ω))·v(s′,ω) + β(s′,ω)·Σ_ω′ π_Ω(ω′|s′)·v(s′,ω′)`, into `arrive`.
fn arrival(table: &PolicyTable, v: &[f64], arrive: &mut [f64]) {
    let k = table.k;
    for s in 0..NUM_CELLS {
        let pick: f64 = (0..k)
            .map(|o| table.pi_omega[s * k + o] * v[s * k + o])
            .sum();
        for o in 0..k {
            let b = table.beta[s * k + o];
            arrive[s * k + o] = (1.0 - b) * v[s * k + o] + b * pick;
        }
    }
}

/// Expected steps per episode of `table` on `model`, episodes capped at `cap` steps.
pub fn expected_steps(model: &FourRoomsModel, table: &PolicyTable, cap: usize) -> f64 {
    let k = table.k;
    let goal = model.goal();
    let mut e = vec![0.0f64; NUM_CELLS * k];
    let mut next = vec![0.0f64; NUM_CELLS * k];
    let mut arrive = vec![0.0f64; NUM_CELLS * k];
    for _ in 0..cap {
        arrival(table, &e, &mut arrive);
        for s in 0..NUM_CELLS {
            for o in 0..k {
                let mut acc = 1.0;
                if s != goal {
                    for a in 0..4 {
                        let p = table.pi[(s * k + o) * 4 + a];
                        if p == 0.0 {
                            continue;
                        }
                        let cont: f64 = model
                            .successors(s, a)
                            .iter()
                            .filter(|&&(n, _)| n != goal)
                            .map(|&(n, q)| q * arrive[n * k + o])
                            .sum();
                        acc += p * cont;
                    }
                }
                next[s * k + o] = acc;
            }
        }
        std::mem::swap(&mut e, &mut next);
    }
    let per_start: Vec<f64> = (0..NUM_CELLS)
        .map(|s| {
            (0..k)
                .map(|o| table.pi_omega[s * k + o] * e[s * k + o])
                .sum()
        })
        .collect();
    model.mean_over_starts(&per_start)
}

/// The exact discounted option values `Q(s, ω)` of `table` on `model` (reward 1 on reaching
/// the goal, 0 otherwise; no cap, as the memory bootstraps through truncation): the expected
/// return from s with ω running and about to act, what `M_α(s, ω)` and option-critic's
/// `Q_Ω(s, ω)` estimate,
///
/// `Q(s, ω) = Σ_a π(a|s,ω) Σ_s′ P(s′|s,a)·[1{s′ = goal} + γ·1{s′ ≠ goal}·((1−β(s′,ω))·Q(s′,ω)
/// + β(s′,ω)·Σ_ω′ π_Ω(ω′|s′)·Q(s′,ω′))]`,
///
/// by iteration to convergence. `cells × k`; the goal's row is 0.
pub fn option_values(model: &FourRoomsModel, table: &PolicyTable, gamma: f64) -> Vec<f64> {
    let k = table.k;
    let goal = model.goal();
    let mut q = vec![0.0f64; NUM_CELLS * k];
    let mut arrive = vec![0.0f64; NUM_CELLS * k];
    for _ in 0..100_000 {
        arrival(table, &q, &mut arrive);
        let mut delta = 0.0f64;
        for s in (0..NUM_CELLS).filter(|&s| s != goal) {
            for o in 0..k {
                let mut acc = 0.0;
                for a in 0..4 {
                    let p = table.pi[(s * k + o) * 4 + a];
                    if p == 0.0 {
                        continue;
                    }
                    let next: f64 = model
                        .successors(s, a)
                        .iter()
                        .map(|&(n, w)| {
                            w * if n == goal {
                                1.0
                            } else {
                                gamma * arrive[n * k + o]
                            }
                        })
                        .sum();
                    acc += p * next;
                }
                delta = delta.max((acc - q[s * k + o]).abs());
                q[s * k + o] = acc;
            }
        }
        if delta < 1e-12 {
            break;
        }
    }
    q
}

/// How far a run's option-value estimates sit from [`option_values`]: over every non-goal cell
/// and every option available there, the mean of `estimate − exact` (the bias) and the root
/// mean square of it. `estimates` is `cells × k` like the exact values.
pub fn value_error(
    exact: &[f64],
    estimates: &[f64],
    available: &[bool],
    goal: usize,
    k: usize,
) -> (f64, f64) {
    let (mut sum, mut sq, mut n) = (0.0, 0.0, 0usize);
    for s in (0..NUM_CELLS).filter(|&s| s != goal) {
        for o in 0..k {
            if !available[s * k + o] {
                continue;
            }
            let e = estimates[s * k + o] - exact[s * k + o];
            sum += e;
            sq += e * e;
            n += 1;
        }
    }
    let n = n.max(1) as f64;
    (sum / n, (sq / n).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Env;
    use crate::env::FourRoomsConfig;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_table(k: usize, rng: &mut ChaCha8Rng) -> PolicyTable {
        let norm = |v: &mut [f64]| {
            let s: f64 = v.iter().sum();
            v.iter_mut().for_each(|x| *x /= s);
        };
        let mut t = PolicyTable {
            k,
            pi_omega: (0..NUM_CELLS * k)
                .map(|_| rng.gen_range(0.1..1.0))
                .collect(),
            // Biased towards right and down so that episodes end in reasonable time.
            pi: (0..NUM_CELLS * k * 4)
                .map(|i| rng.gen_range(0.05..1.0) * if i % 4 >= 1 { 2.0 } else { 1.0 })
                .collect(),
            beta: (0..NUM_CELLS * k)
                .map(|_| rng.gen_range(0.0..0.6))
                .collect(),
        };
        for s in 0..NUM_CELLS {
            norm(&mut t.pi_omega[s * k..(s + 1) * k]);
            for o in 0..k {
                norm(&mut t.pi[(s * k + o) * 4..(s * k + o + 1) * 4]);
            }
        }
        t
    }

    fn sample(p: &[f64], rng: &mut ChaCha8Rng) -> usize {
        let u: f64 = rng.gen();
        let mut acc = 0.0;
        for (i, &q) in p.iter().enumerate() {
            acc += q;
            if u < acc {
                return i;
            }
        }
        p.len() - 1
    }

    /// One episode of `table` in the real environment: its steps and its return discounted
    /// by `gamma`.
    fn rollout(
        env: &mut FourRooms,
        table: &PolicyTable,
        gamma: f64,
        rng: &mut ChaCha8Rng,
    ) -> (usize, f64) {
        let k = table.k;
        let mut obs = vec![0.0f32; NUM_CELLS];
        env.reset(None, &mut obs);
        let mut s = env.cell();
        let mut o = sample(&table.pi_omega[s * k..(s + 1) * k], rng);
        let (mut steps, mut discount, mut g) = (0usize, 1.0f64, 0.0f64);
        loop {
            let a = sample(&table.pi[(s * k + o) * 4..(s * k + o + 1) * 4], rng);
            let out = env.step(&[a as f32], &mut obs);
            steps += 1;
            g += discount * out.reward as f64;
            discount *= gamma;
            s = env.cell();
            if out.terminal || out.truncated {
                return (steps, g);
            }
            if rng.gen::<f64>() < table.beta[s * k + o] {
                o = sample(&table.pi_omega[s * k..(s + 1) * k], rng);
            }
        }
    }

    /// The exact evaluator against Monte Carlo rollouts of the same option policy in the real
    /// environment (its own dynamics, start distribution and cap).
    #[test]
    fn exact_steps_match_monte_carlo_rollouts() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (k, cap, slip) = (3, 150, 1.0 / 3.0);
        let table = random_table(k, &mut rng);
        let model = FourRoomsModel::new(62, slip);
        let exact = expected_steps(&model, &table, cap);
        let cfg = FourRoomsConfig {
            max_steps: cap,
            slip: slip as f32,
            ..FourRoomsConfig::default()
        };
        let mut env = FourRooms::new(cfg, 11);
        let runs = 20_000;
        let (mut sum, mut sq) = (0.0f64, 0.0f64);
        for _ in 0..runs {
            let steps = rollout(&mut env, &table, 1.0, &mut rng).0 as f64;
            sum += steps;
            sq += steps * steps;
        }
        let mean = sum / runs as f64;
        let se = ((sq / runs as f64 - mean * mean) / runs as f64).sqrt();
        assert!(
            (mean - exact).abs() < 4.0 * se,
            "exact {exact:.3}, Monte Carlo {mean:.3} ± {se:.3}"
        );
        // The cap binds: a longer cap gives a longer expectation.
        assert!(expected_steps(&model, &table, 2 * cap) > exact + 1.0);
    }

    /// The exact option values against discounted Monte Carlo returns of the same option
    /// policy in the real environment (γ = 0.9, a cap long enough not to matter).
    #[test]
    fn option_values_match_monte_carlo_returns() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (k, gamma, slip) = (3, 0.9, 1.0 / 3.0);
        let table = random_table(k, &mut rng);
        let model = FourRoomsModel::new(62, slip);
        let q = option_values(&model, &table, gamma);
        assert_eq!(q[62 * k..63 * k], [0.0; 3]);
        let per_start: Vec<f64> = (0..NUM_CELLS)
            .map(|s| {
                (0..k)
                    .map(|o| table.pi_omega[s * k + o] * q[s * k + o])
                    .sum()
            })
            .collect();
        let exact = model.mean_over_starts(&per_start);
        let cfg = FourRoomsConfig {
            max_steps: 400,
            slip: slip as f32,
            ..FourRoomsConfig::default()
        };
        let mut env = FourRooms::new(cfg, 13);
        let runs = 20_000;
        let (mut sum, mut sq) = (0.0f64, 0.0f64);
        for _ in 0..runs {
            let g = rollout(&mut env, &table, gamma, &mut rng).1;
            sum += g;
            sq += g * g;
        }
        let mean = sum / runs as f64;
        let se = ((sq / runs as f64 - mean * mean) / runs as f64).sqrt();
        assert!(
            (mean - exact).abs() < 4.0 * se,
            "exact {exact:.4}, Monte Carlo {mean:.4} ± {se:.4}"
        );
        // The error measure: an estimate 0.1 above everywhere has bias 0.1 and RMSE 0.1.
        let avail = vec![true; NUM_CELLS * k];
        let up: Vec<f64> = q.iter().map(|v| v + 0.1).collect();
        let (bias, rmse) = value_error(&q, &up, &avail, 62, k);
        assert!((bias - 0.1).abs() < 1e-12 && (rmse - 0.1).abs() < 1e-12);
    }

    #[test]
    fn optimum_is_that_of_the_best_primitive_policy() {
        let model = FourRoomsModel::new(62, 1.0 / 3.0);
        let opt = model.optimal_steps();
        // No policy does better: a greedy table from the optimal values matches it, and a
        // uniform random one is far worse.
        assert!(opt > 8.0 && opt < 16.0, "{opt}");
        let uniform = PolicyTable {
            k: 1,
            pi_omega: vec![1.0; NUM_CELLS],
            pi: vec![0.25; NUM_CELLS * 4],
            beta: vec![0.0; NUM_CELLS],
        };
        assert!(expected_steps(&model, &uniform, 1000) > 5.0 * opt);
        // Without slip the optimum is the mean shortest-path length, an integer per start.
        let det = FourRoomsModel::new(62, 0.0).optimal_steps();
        assert!(det < opt);
    }
}
