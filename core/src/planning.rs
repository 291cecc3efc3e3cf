//! Hierarchical implicit memory planning (Algorithm 1, equations 6 and 7): the twin
//! cross-estimated return R^i_t of every step of a stored trajectory.
//!
//! ## The definition
//!
//! For a trajectory of steps t = 0 … T−1 and each twin i ∈ {1, 2}, with B^i_{t+1} the bootstrap
//! value at s_{t+1} ([`PlanStep::bootstrap`]):
//!
//! - horizon values `V^i_{t,0} = r_t + γ B^i_{t+1}` and `V^i_{t,h} = r_t + γ V^i_{t+1,h−1}`
//!   for 1 ≤ h ≤ T−1−t (follow the trajectory for h steps, then bootstrap);
//! - `h*_i = argmax_h V^i_{t,h}`, the smallest h on a tie;
//! - the cross estimate `R^1_t = V^2_{t,h*_1}`, `R^2_t = V^1_{t,h*_2}`: one twin picks the
//!   horizon, the other values it, so the noise that made the pick look good does not inflate
//!   the value (Theorem 1, the double-Q argument);
//! - with `floor` (GEM's choice, the default): `R^i_t = max(R^i_t, V^i_{t,0})`.
//!
//! A step flagged terminal ends the horizons that reach it: no horizon from t passes beyond the
//! first terminal step at or after t. A terminal step is normally the last one of a trajectory,
//! and then this is exactly the definition above; the planners only read the flags, so a
//! terminal in the middle cuts the trajectory there instead of bootstrapping through it.
//! Truncated steps are ordinary non-terminal steps: they bootstrap.
//!
//! [`plan_quadratic`] computes the definition as GEM does, one row of the T×T matrix of V per
//! step (O(T²)). [`plan_linear`] is the O(T) backward recursion the memory uses.
//!
//! ## The O(T) recursion, and why it is the definition
//!
//! Write `f_t(x) = r_t + γ·x`. Then `V^i_{t,0} = f_t(B^i_{t+1})` and `V^i_{t,h} =
//! f_t(V^i_{t+1,h−1})`, so row t of the matrix is `f_t` applied to `B^i_{t+1}` followed by row
//! t+1. Walking backwards, keep for each twin
//!
//! - `best^i_t = max_h V^i_{t,h}` and
//! - `cross^i_t = V^j_{t,h*_i}` (j ≠ i), the other twin's value at twin i's chosen horizon.
//!
//! For γ ≥ 0, `f_t` is monotone non-decreasing, so it commutes with max:
//! `max_{h≥1} V^i_{t,h} = f_t(best^i_{t+1})`. This also holds in floating point: the rounded
//! product `γ·x` and the rounded sum `r_t + y` are monotone in x and y, so `f_t` as computed
//! is monotone and `f_t(max x) = max f_t(x)` exactly. Hence, with `cand = f_t(best^i_{t+1})`:
//!
//! - if `V^i_{t,0} ≥ cand`, the smallest maximising horizon is h = 0: `best^i_t = V^i_{t,0}`
//!   and `cross^i_t = V^j_{t,0}`;
//! - otherwise the maximum is reached only at h ≥ 1, at the horizon one longer than the one
//!   chosen at t+1: `best^i_t = cand` and `cross^i_t = f_t(cross^i_{t+1})`;
//! - at the last step (or at a terminal step) only h = 0 exists: `best^i_t = V^i_{t,0}`,
//!   `cross^i_t = V^j_{t,0}`.
//!
//! In exact arithmetic `V^i_{t,0} ≥ cand` is the recursion's `B^i_{t+1} ≥ best^i_{t+1}`;
//! comparing the images instead of the arguments also breaks a tie that rounding creates
//! between h = 0 and a longer horizon the way the definition does (toward h = 0).
//! Ties resolve to the smallest h: the comparison prefers h = 0, and among h ≥ 1 the choice
//! made at t+1 was already the smallest there. `best` is bit-exact, and so is `cross`, computed
//! by the same operations as the matrix entry it stands for. The one place where the two
//! planners may differ in floating point: two horizons whose values at t+1 differ by less than
//! a rounding step can round to the same value at t; the definition then takes the shorter
//! one and the recursion keeps the one it had. Both are exact maximisers of the computed
//! V^i_{t,·}, equal up to rounding ([`check_plan`] accepts exactly those). With exactly
//! representable inputs (dyadic rewards and γ, short enough horizons) no rounding happens and
//! the two are bit-identical.

/// One step of a trajectory as the planner sees it: the reward, whether the episode ended, and
/// what the twin target nets say about s_{t+1}.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanStep {
    /// r_t.
    pub reward: f32,
    /// The episode truly ended at this step: B^i_{t+1} = 0 and no horizon goes beyond it.
    pub terminal: bool,
    /// β_{t+1}: exactly 0.0 (ω_t goes on) or 1.0 (it ended) when recorded; the termination
    /// probability in the expected-arrival ablation.
    pub beta: f32,
    /// Value of s_{t+1} if ω_t goes on, per twin: M_θ′^i(s_{t+1}, ω_t, ã).
    pub cont: [f32; 2],
    /// Value of s_{t+1} if ω_t ends, per twin: max_ω′ M_α′^i(s_{t+1}, ω′).
    pub switch: [f32; 2],
}

impl PlanStep {
    /// B^i_{t+1} for twin `twin` (0 or 1): 0 if terminal, else (1−β)·cont + β·switch, taken
    /// exactly (without the other term) when β is 0 or 1.
    pub fn bootstrap(&self, twin: usize) -> f32 {
        if self.terminal {
            0.0
        } else if self.beta == 0.0 {
            self.cont[twin]
        } else if self.beta == 1.0 {
            self.switch[twin]
        } else {
            (1.0 - self.beta) * self.cont[twin] + self.beta * self.switch[twin]
        }
    }

    /// V^i_{t,0} = r_t + γ B^i_{t+1}, both twins.
    fn one_step(&self, gamma: f32) -> [f32; 2] {
        [
            self.reward + gamma * self.bootstrap(0),
            self.reward + gamma * self.bootstrap(1),
        ]
    }
}

/// The O(T) planner: `out[t] = [R^1_t, R^2_t]` for the steps in time order (t = 0 … T−1).
///
/// # Panics
///
/// If `out.len() != steps.len()`.
pub fn plan_linear(steps: &[PlanStep], gamma: f32, floor: bool, out: &mut [[f32; 2]]) {
    assert_eq!(
        out.len(),
        steps.len(),
        "plan_linear: out has {} entries for {} steps",
        out.len(),
        steps.len()
    );
    debug_assert!(gamma >= 0.0, "plan_linear: γ = {gamma} must be ≥ 0");
    // (best, cross) of step t+1; None when t+1 is not reachable (t is last or terminal).
    let mut later: Option<([f32; 2], [f32; 2])> = None;
    for (step, slot) in steps.iter().zip(out.iter_mut()).rev() {
        let v0 = step.one_step(gamma);
        let mut best = v0;
        let mut cross = [v0[1], v0[0]];
        if let (Some((next_best, next_cross)), false) = (later, step.terminal) {
            for i in 0..2 {
                let cand = step.reward + gamma * next_best[i];
                if v0[i] < cand {
                    best[i] = cand;
                    cross[i] = step.reward + gamma * next_cross[i];
                }
            }
        }
        *slot = if floor {
            [cross[0].max(v0[0]), cross[1].max(v0[1])]
        } else {
            cross
        };
        later = Some((best, cross));
    }
}

/// Which return the memory plans from a trajectory's horizon values (`algo.planner`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Planner {
    /// Equations 6 and 7: the best horizon, cross-estimated ([`plan_linear`]).
    #[default]
    Max,
    /// No planning: the other twin's one-step value `R^i_t = V^j_{t,0}` (the max planner with
    /// every horizon cut to h = 0; the floor then takes the larger of the two twins').
    OneStep,
    /// GEM's soft horizon average (its `beta > 0` branch): the other twin's horizon values
    /// weighted by λ^h, `R^i_t = Σ_h λ^h V^j_{t,h} / Σ_h λ^h` over the horizons that exist
    /// ([`plan_soft`]). No argmax, so no selection bias; λ → 0 is the one-step target, λ = 1
    /// the plain mean over horizons.
    Soft,
}

/// Plans `steps` with `planner` (λ read by [`Planner::Soft`] only) into `out`.
///
/// # Panics
///
/// If `out.len() != steps.len()`.
pub fn plan(
    steps: &[PlanStep],
    gamma: f32,
    floor: bool,
    planner: Planner,
    lambda: f32,
    out: &mut [[f32; 2]],
) {
    match planner {
        Planner::Max => plan_linear(steps, gamma, floor, out),
        Planner::OneStep => plan_one_step(steps, gamma, floor, out),
        Planner::Soft => plan_soft(steps, gamma, floor, lambda, out),
    }
}

/// [`Planner::OneStep`]: `out[t] = [V^2_{t,0}, V^1_{t,0}]`, floored at the own one-step value.
pub fn plan_one_step(steps: &[PlanStep], gamma: f32, floor: bool, out: &mut [[f32; 2]]) {
    assert_eq!(
        out.len(),
        steps.len(),
        "plan_one_step: out has {} entries for {} steps",
        out.len(),
        steps.len()
    );
    for (step, slot) in steps.iter().zip(out.iter_mut()) {
        let v0 = step.one_step(gamma);
        *slot = if floor {
            [v0[1].max(v0[0]), v0[0].max(v0[1])]
        } else {
            [v0[1], v0[0]]
        };
    }
}

/// [`Planner::Soft`] in O(T). With `H_t` the longest horizon from t (0 at the last step and
/// at a terminal one, else `H_{t+1} + 1`), `W_t = Σ_{h ≤ H_t} λ^h = 1 + λ·W_{t+1}` and
/// `A^j_t = Σ_{h ≤ H_t} λ^h V^j_{t,h}`. Since `V^j_{t,h} = r_t + γ V^j_{t+1,h−1}` for h ≥ 1,
/// `A^j_t = V^j_{t,0} + r_t·(W_t − 1) + γλ·A^j_{t+1}`, and `R^i_t = A^j_t / W_t` (j ≠ i),
/// floored at `V^i_{t,0}`. [`plan_soft_quadratic`] is the definition it is tested against.
///
/// # Panics
///
/// If `out.len() != steps.len()`.
pub fn plan_soft(steps: &[PlanStep], gamma: f32, floor: bool, lambda: f32, out: &mut [[f32; 2]]) {
    assert_eq!(
        out.len(),
        steps.len(),
        "plan_soft: out has {} entries for {} steps",
        out.len(),
        steps.len()
    );
    // (A, W) of step t+1 in f64 (long trajectories sum many terms); None past the end.
    let mut later: Option<([f64; 2], f64)> = None;
    let (g, l) = (gamma as f64, lambda as f64);
    for (step, slot) in steps.iter().zip(out.iter_mut()).rev() {
        let v0 = step.one_step(gamma);
        let (mut a, mut w) = ([v0[0] as f64, v0[1] as f64], 1.0f64);
        if let (Some((next_a, next_w)), false) = (later, step.terminal) {
            w = 1.0 + l * next_w;
            let r = step.reward as f64;
            for j in 0..2 {
                a[j] = v0[j] as f64 + r * (w - 1.0) + g * l * next_a[j];
            }
        }
        let cross = [(a[1] / w) as f32, (a[0] / w) as f32];
        *slot = if floor {
            [cross[0].max(v0[0]), cross[1].max(v0[1])]
        } else {
            cross
        };
        later = Some((a, w));
    }
}

/// The soft average by its definition, every horizon value of every step (O(T²), f64 sums).
pub fn plan_soft_quadratic(
    steps: &[PlanStep],
    gamma: f32,
    floor: bool,
    lambda: f32,
) -> Vec<[f32; 2]> {
    by_rows(steps, gamma, floor, |row, i| {
        let (mut num, mut den) = (0.0f64, 0.0f64);
        for (h, v) in row.iter().enumerate() {
            let w = (lambda as f64).powi(h as i32);
            num += w * v[1 - i] as f64;
            den += w;
        }
        (num / den) as f32
    })
}

/// Every horizon row of every step (O(T²)), newest first: `R^i_t = pick(row_t, i)`, floored at
/// `V^i_{t,0}` with `floor`.
fn by_rows(
    steps: &[PlanStep],
    gamma: f32,
    floor: bool,
    pick: impl Fn(&[[f32; 2]], usize) -> f32,
) -> Vec<[f32; 2]> {
    let mut out = vec![[0.0; 2]; steps.len()];
    let mut later_row: Vec<[f32; 2]> = Vec::with_capacity(steps.len());
    let mut row: Vec<[f32; 2]> = Vec::with_capacity(steps.len());
    for (t, step) in steps.iter().enumerate().rev() {
        let v0 = horizon_row(step, gamma, t + 1 == steps.len(), &later_row, &mut row);
        let mut r = [0.0; 2];
        for (i, ri) in r.iter_mut().enumerate() {
            *ri = pick(&row, i);
            if floor {
                *ri = ri.max(v0[i]);
            }
        }
        out[t] = r;
        std::mem::swap(&mut row, &mut later_row);
    }
    out
}

/// The O(T²) definition, as GEM computes it: every horizon value of every step, then the
/// argmax (smallest h on a tie) and the cross estimate. The reference [`plan_linear`] is
/// tested against.
pub fn plan_quadratic(steps: &[PlanStep], gamma: f32, floor: bool) -> Vec<[f32; 2]> {
    by_rows(steps, gamma, floor, |row, i| {
        row[argmax_first(row.iter().map(|v| v[i]))][1 - i]
    })
}

/// Checks an O(T) result against the definition, allowing for rounding: each R^i_t must be
/// twin j's horizon value at a horizon where twin i's value equals its maximum exactly (the
/// definition takes the smallest such horizon; see the module doc for why another one can
/// come out of [`plan_linear`] in floating point). O(T²); `Err` names the first bad entry.
pub fn check_plan(
    steps: &[PlanStep],
    gamma: f32,
    floor: bool,
    out: &[[f32; 2]],
) -> Result<(), String> {
    if out.len() != steps.len() {
        return Err(format!("{} results for {} steps", out.len(), steps.len()));
    }
    let mut later_row: Vec<[f32; 2]> = Vec::with_capacity(steps.len());
    let mut row: Vec<[f32; 2]> = Vec::with_capacity(steps.len());
    for (t, step) in steps.iter().enumerate().rev() {
        let v0 = horizon_row(step, gamma, t + 1 == steps.len(), &later_row, &mut row);
        for i in 0..2 {
            let max = row[argmax_first(row.iter().map(|v| v[i]))][i];
            let ok = row.iter().any(|v| {
                let r = if floor { v[1 - i].max(v0[i]) } else { v[1 - i] };
                v[i] == max && r.to_bits() == out[t][i].to_bits()
            });
            if !ok {
                let expected = plan_quadratic(steps, gamma, floor)[t][i];
                return Err(format!(
                    "R^{}_{t} = {} but the definition gives {expected} (T = {}, γ = {gamma}, floor = {floor})",
                    i + 1,
                    out[t][i],
                    steps.len()
                ));
            }
        }
        std::mem::swap(&mut row, &mut later_row);
    }
    Ok(())
}

/// Row t of the matrix, `row[h] = [V^1_{t,h}, V^2_{t,h}]`, from row t+1 (`later`); only h = 0
/// at the last step or at a terminal one. Returns V_{t,0}.
fn horizon_row(
    step: &PlanStep,
    gamma: f32,
    last: bool,
    later: &[[f32; 2]],
    row: &mut Vec<[f32; 2]>,
) -> [f32; 2] {
    let v0 = step.one_step(gamma);
    row.clear();
    row.push(v0);
    if !last && !step.terminal {
        row.extend(
            later
                .iter()
                .map(|v| [step.reward + gamma * v[0], step.reward + gamma * v[1]]),
        );
    }
    v0
}

/// Index of the first maximum (NaN never wins).
fn argmax_first(values: impl Iterator<Item = f32>) -> usize {
    let mut best = f32::NEG_INFINITY;
    let mut arg = 0;
    for (h, v) in values.enumerate() {
        if v > best {
            best = v;
            arg = h;
        }
    }
    arg
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::array::uniform2;
    use proptest::prelude::*;
    use proptest::test_runner::{Config, RngSeed};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn step(reward: f32, terminal: bool, beta: f32, cont: [f32; 2], switch: [f32; 2]) -> PlanStep {
        PlanStep {
            reward,
            terminal,
            beta,
            cont,
            switch,
        }
    }

    fn both(steps: &[PlanStep], gamma: f32, floor: bool) -> (Vec<[f32; 2]>, Vec<[f32; 2]>) {
        let mut lin = vec![[f32::NAN; 2]; steps.len()];
        plan_linear(steps, gamma, floor, &mut lin);
        (lin, plan_quadratic(steps, gamma, floor))
    }

    /// `steps` with a terminal flag added wherever `cuts` says.
    fn with_cuts(steps: &[PlanStep], cuts: &[bool]) -> Vec<PlanStep> {
        steps
            .iter()
            .zip(cuts)
            .map(|(s, &cut)| PlanStep {
                terminal: s.terminal || cut,
                ..*s
            })
            .collect()
    }

    fn bits(v: &[[f32; 2]]) -> Vec<[u32; 2]> {
        v.iter().map(|r| [r[0].to_bits(), r[1].to_bits()]).collect()
    }

    #[test]
    fn bootstrap_follows_beta_and_terminal() {
        let s = step(0.0, false, 0.0, [1.0, 2.0], [3.0, 4.0]);
        assert_eq!([s.bootstrap(0), s.bootstrap(1)], [1.0, 2.0]);
        let s = PlanStep { beta: 1.0, ..s };
        assert_eq!([s.bootstrap(0), s.bootstrap(1)], [3.0, 4.0]);
        let s = PlanStep { beta: 0.25, ..s };
        assert_eq!([s.bootstrap(0), s.bootstrap(1)], [1.5, 2.5]);
        let s = PlanStep {
            terminal: true,
            ..s
        };
        assert_eq!([s.bootstrap(0), s.bootstrap(1)], [0.0, 0.0]);
        // The unused side does not leak in, not even as NaN.
        let s = step(0.0, false, 0.0, [1.0, 2.0], [f32::NAN, f32::INFINITY]);
        assert_eq!([s.bootstrap(0), s.bootstrap(1)], [1.0, 2.0]);
    }

    #[test]
    fn empty_and_one_step() {
        let (lin, quad) = both(&[], 0.9, true);
        assert!(lin.is_empty() && quad.is_empty());
        // T = 1: only h = 0; R^1 = V^2_0, R^2 = V^1_0.
        let s = [step(1.0, false, 0.0, [2.0, 4.0], [0.0, 0.0])];
        let (lin, quad) = both(&s, 0.5, false);
        assert_eq!(lin, vec![[3.0, 2.0]]);
        assert_eq!(quad, lin);
        // The floor lifts R^2 to its own one-step value.
        let (lin, quad) = both(&s, 0.5, true);
        assert_eq!(lin, vec![[3.0, 3.0]]);
        assert_eq!(quad, lin);
        let s = [step(1.0, true, 0.0, [2.0, 4.0], [0.0, 0.0])];
        assert_eq!(both(&s, 0.5, true).0, vec![[1.0, 1.0]]);
    }

    /// T = 3 by hand, γ = 0.5, twin 1 and twin 2 disagree about the best horizon.
    #[test]
    fn three_steps_by_hand() {
        let s = [
            step(0.0, false, 0.0, [0.0, 4.0], [0.0, 0.0]),
            step(1.0, false, 1.0, [9.0, 9.0], [2.0, 0.0]),
            step(2.0, false, 0.0, [8.0, 0.0], [0.0, 0.0]),
        ];
        // B (twin 1, twin 2): t=0 (0, 4), t=1 (2, 0), t=2 (8, 0).
        // t=2: V0 = (2 + 4, 2 + 0) = (6, 2).
        // t=1: V0 = (1 + 1, 1 + 0) = (2, 1); V1 = 1 + V_2 / 2 = (4, 2).
        //      twin 1 picks h=1 (4 > 2): R^1 = V^2_1 = 2; twin 2 picks h=1 (2 > 1): R^2 = 4.
        // t=0: V0 = (0, 2); V1 = V_1,0 / 2 = (1, 0.5); V2 = V_1,1 / 2 = (2, 1).
        //      twin 1 picks h=2: R^1 = V^2_2 = 1; twin 2 picks h=0: R^2 = V^1_0 = 0.
        let (lin, quad) = both(&s, 0.5, false);
        assert_eq!(lin, vec![[1.0, 0.0], [2.0, 4.0], [2.0, 6.0]]);
        assert_eq!(quad, lin);
        // Floored at the own one-step values (0, 2), (2, 1), (6, 2).
        let (lin, quad) = both(&s, 0.5, true);
        assert_eq!(lin, vec![[1.0, 2.0], [2.0, 4.0], [6.0, 6.0]]);
        assert_eq!(quad, lin);
    }

    /// A tie between horizons goes to the smallest one.
    #[test]
    fn ties_pick_the_shortest_horizon() {
        // Twin 1 values 2 at every horizon of t=0; twin 2 differs per horizon.
        let s = [
            step(1.0, false, 0.0, [2.0, 10.0], [0.0, 0.0]),
            step(0.0, false, 0.0, [4.0, 0.0], [0.0, 0.0]),
            step(2.0, true, 0.0, [0.0, 0.0], [0.0, 0.0]),
        ];
        // t=0 twin 1: V0 = 1 + 1 = 2, V1 = 1 + 0.5·(0 + 2) = 2, V2 = 1 + 0.25·2 = 1.5.
        // h*_1 = 0, so R^1 = V^2_{0,0} = 1 + 5 = 6, not V^2_{0,1} = 1.
        let (lin, quad) = both(&s, 0.5, false);
        assert_eq!(lin[0][0], 6.0);
        assert_eq!(bits(&quad), bits(&lin));
    }

    #[test]
    fn terminal_in_the_middle_cuts_horizons() {
        let s = [
            step(1.0, false, 0.0, [0.0, 0.0], [0.0, 0.0]),
            step(1.0, true, 0.0, [5.0, 5.0], [5.0, 5.0]),
            step(100.0, false, 0.0, [0.0, 0.0], [0.0, 0.0]),
        ];
        let (lin, quad) = both(&s, 0.5, false);
        assert_eq!(lin, vec![[1.5, 1.5], [1.0, 1.0], [100.0, 100.0]]);
        assert_eq!(quad, lin);
    }

    #[test]
    fn check_plan_accepts_the_planners_and_rejects_others() {
        let s = [
            step(0.0, false, 0.0, [0.0, 4.0], [0.0, 0.0]),
            step(1.0, false, 1.0, [9.0, 9.0], [2.0, 0.0]),
            step(2.0, false, 0.0, [8.0, 0.0], [0.0, 0.0]),
        ];
        let (lin, _) = both(&s, 0.5, true);
        assert_eq!(check_plan(&s, 0.5, true, &lin), Ok(()));
        let mut bad = lin.clone();
        bad[1][0] += 0.5;
        assert!(check_plan(&s, 0.5, true, &bad)
            .unwrap_err()
            .contains("R^1_1"));
        assert!(check_plan(&s, 0.5, true, &lin[..2]).is_err());
    }

    /// The one-step and soft planners on the three-step example of `three_steps_by_hand`.
    #[test]
    fn one_step_and_soft_by_hand() {
        let s = [
            step(0.0, false, 0.0, [0.0, 4.0], [0.0, 0.0]),
            step(1.0, false, 1.0, [9.0, 9.0], [2.0, 0.0]),
            step(2.0, false, 0.0, [8.0, 0.0], [0.0, 0.0]),
        ];
        // V0 per step: (0, 2), (2, 1), (6, 2); the cross is (V^2_0, V^1_0).
        let mut out = [[0.0; 2]; 3];
        plan(&s, 0.5, false, Planner::OneStep, 0.0, &mut out);
        assert_eq!(out, [[2.0, 0.0], [1.0, 2.0], [2.0, 6.0]]);
        plan(&s, 0.5, true, Planner::OneStep, 0.0, &mut out);
        assert_eq!(out, [[2.0, 2.0], [2.0, 2.0], [6.0, 6.0]]);
        // Soft, λ = 1/2. Horizon values (twin 1, twin 2): t=2: (6, 2); t=1: (2, 1), (4, 2);
        // t=0: (0, 2), (1, 0.5), (2, 1). Weights 1, 1/2, 1/4.
        // t=1: R^1 = (1 + 2/2) / 1.5 = 4/3, R^2 = (2 + 4/2) / 1.5 = 8/3.
        // t=0: R^1 = (2 + 0.25 + 0.25) / 1.75 = 10/7, R^2 = (0 + 0.5 + 0.5) / 1.75 = 4/7.
        plan(&s, 0.5, false, Planner::Soft, 0.5, &mut out);
        let want = [[10.0 / 7.0, 4.0 / 7.0], [4.0 / 3.0, 8.0 / 3.0], [2.0, 6.0]];
        for (o, w) in out.iter().zip(&want) {
            assert!(
                (o[0] - w[0]).abs() < 1e-6 && (o[1] - w[1]).abs() < 1e-6,
                "{out:?}"
            );
        }
        assert_eq!(
            plan_soft_quadratic(&s, 0.5, false, 0.5)
                .iter()
                .zip(&want)
                .filter(|(o, w)| (o[0] - w[0]).abs() > 1e-6 || (o[1] - w[1]).abs() > 1e-6)
                .count(),
            0
        );
        // λ = 0 is the one-step planner exactly.
        let (mut soft0, mut one) = ([[0.0; 2]; 3], [[0.0; 2]; 3]);
        plan(&s, 0.5, true, Planner::Soft, 0.0, &mut soft0);
        plan(&s, 0.5, true, Planner::OneStep, 0.0, &mut one);
        assert_eq!(soft0, one);
    }

    #[test]
    #[should_panic(expected = "out has 1 entries for 2 steps")]
    fn linear_rejects_a_short_output() {
        let s = [step(0.0, false, 0.0, [0.0; 2], [0.0; 2]); 2];
        plan_linear(&s, 0.5, true, &mut [[0.0; 2]; 1]);
    }

    /// How β is drawn for a trajectory: 0 everywhere, 1 everywhere, or a random mix.
    fn beta_strategy(len: usize) -> impl Strategy<Value = Vec<f32>> {
        prop_oneof![
            Just(vec![0.0; len]),
            Just(vec![1.0; len]),
            prop::collection::vec(prop_oneof![Just(0.0f32), Just(1.0f32)], len),
        ]
    }

    /// Multiples of 1/8 in [−2, 2]: many exact ties.
    fn dyadic() -> impl Strategy<Value = f32> {
        (-16i32..=16).prop_map(|k| k as f32 / 8.0)
    }

    /// γ with the longest trajectory on which every horizon value of dyadic steps is exactly
    /// representable in f32: V_{t,h} is a multiple of 2^−(h+4) below 8 in magnitude for γ = 1/2
    /// (exact up to h = 17), of 2^−(2h+5) for γ = 3/4 (h ≤ 8), of 1/8 below 2^9 for γ = 1.
    fn exact_gamma() -> impl Strategy<Value = (f32, usize)> {
        prop_oneof![Just((0.5f32, 18usize)), Just((0.75, 9)), Just((1.0, 200))]
    }

    fn trajectory(
        value: BoxedStrategy<f32>,
        max_len: usize,
    ) -> impl Strategy<Value = Vec<PlanStep>> {
        (1..=max_len, any::<bool>())
            .prop_flat_map(move |(len, ends)| {
                (
                    prop::collection::vec(
                        (
                            value.clone(),
                            uniform2(value.clone()),
                            uniform2(value.clone()),
                        ),
                        len,
                    ),
                    beta_strategy(len),
                    Just(ends),
                )
            })
            .prop_map(|(raw, betas, ends)| {
                let len = raw.len();
                raw.into_iter()
                    .zip(betas)
                    .enumerate()
                    .map(|(t, ((reward, cont, switch), beta))| PlanStep {
                        reward,
                        terminal: ends && t + 1 == len,
                        beta,
                        cont,
                        switch,
                    })
                    .collect()
            })
    }

    fn config() -> Config {
        Config {
            cases: 512,
            rng_seed: RngSeed::Fixed(0x4ec_91a7),
            failure_persistence: None,
            ..Config::default()
        }
    }

    proptest! {
        #![proptest_config(config())]

        /// Exactly representable inputs: the O(T) planner is bit-identical to the definition,
        /// ties included.
        #[test]
        fn linear_equals_quadratic_on_dyadic_values(
            (gamma, steps) in exact_gamma()
                .prop_flat_map(|(gamma, len)| (Just(gamma), trajectory(dyadic().boxed(), len))),
            floor in any::<bool>(),
        ) {
            let (lin, quad) = both(&steps, gamma, floor);
            prop_assert_eq!(bits(&lin), bits(&quad));
        }

        /// Terminal flags anywhere (the planners read only the flags): each one cuts the
        /// horizons that would cross it, the same in both planners.
        #[test]
        fn terminal_flags_anywhere_cut_alike(
            (gamma, steps) in exact_gamma()
                .prop_flat_map(|(gamma, len)| (Just(gamma), trajectory(dyadic().boxed(), len))),
            cuts in prop::collection::vec(prop::bool::weighted(0.15), 200),
            floor in any::<bool>(),
        ) {
            let steps = with_cuts(&steps, &cuts);
            let (lin, quad) = both(&steps, gamma, floor);
            prop_assert_eq!(bits(&lin), bits(&quad));
        }

        /// Long dyadic trajectories with γ < 1, where deep horizons round: every R is the cross
        /// value of an exact maximiser, and the best horizon values are bit-exact.
        #[test]
        fn linear_is_exact_on_long_dyadic_trajectories(
            steps in trajectory(dyadic().boxed(), 200),
            gamma in prop_oneof![Just(0.5f32), Just(0.75f32)],
            floor in any::<bool>(),
        ) {
            let (lin, _) = both(&steps, gamma, floor);
            prop_assert_eq!(check_plan(&steps, gamma, floor, &lin), Ok(()));
        }

        /// Short trajectories (every step in a handful of values): bit-identical.
        #[test]
        fn linear_equals_quadratic_on_tiny_alphabets(
            steps in trajectory(prop_oneof![Just(-1.0f32), Just(0.0f32), Just(1.0f32)].boxed(), 12),
            floor in any::<bool>(),
        ) {
            let (lin, quad) = both(&steps, 0.5, floor);
            prop_assert_eq!(bits(&lin), bits(&quad));
        }

        /// Arbitrary floats with γ = 0.99. The values are compared exactly, not with a
        /// tolerance on R: `best` is bit-exact, and each R must be the other twin's value at a
        /// horizon that maximises the own twin's value exactly. Where rounding made two horizons
        /// equal, that horizon may be a longer one than the definition's smallest, and its cross
        /// value may differ from `plan_quadratic`'s by more than any tolerance; elsewhere the
        /// two are bit-identical.
        #[test]
        fn linear_matches_quadratic_on_floats(
            steps in trajectory((-100.0f32..100.0).boxed(), 200),
            floor in any::<bool>(),
        ) {
            let (lin, _) = both(&steps, 0.99, floor);
            prop_assert_eq!(check_plan(&steps, 0.99, floor, &lin), Ok(()));
        }

        /// The soft average in O(T) is its definition (f64 sums both; f32 horizon values in
        /// the definition, so equal up to rounding), terminal flags anywhere included.
        #[test]
        fn soft_linear_matches_its_definition(
            steps in trajectory((-10.0f32..10.0).boxed(), 120),
            cuts in prop::collection::vec(prop::bool::weighted(0.1), 120),
            gamma in prop_oneof![Just(0.5f32), Just(0.9f32), Just(0.99f32)],
            lambda in prop_oneof![Just(0.3f32), Just(0.9f32), Just(1.0f32)],
            floor in any::<bool>(),
        ) {
            let steps = with_cuts(&steps, &cuts);
            let mut lin = vec![[f32::NAN; 2]; steps.len()];
            plan_soft(&steps, gamma, floor, lambda, &mut lin);
            let quad = plan_soft_quadratic(&steps, gamma, floor, lambda);
            for (t, (a, b)) in lin.iter().zip(&quad).enumerate() {
                for i in 0..2 {
                    let tol = 1e-4 * (1.0 + b[i].abs());
                    prop_assert!((a[i] - b[i]).abs() <= tol, "t {} twin {}: {} vs {}", t, i, a[i], b[i]);
                }
            }
        }

        /// No planner exceeds the max planner's best horizon for its own twin: the max is an
        /// upper bound of every average of the same horizon values (before the cross estimate,
        /// so compared on identical twins).
        #[test]
        fn max_bounds_soft_and_one_step_with_identical_twins(
            steps in trajectory((-10.0f32..10.0).boxed(), 60),
            lambda in prop_oneof![Just(0.3f32), Just(0.9f32), Just(1.0f32)],
        ) {
            let steps: Vec<PlanStep> = steps
                .iter()
                .map(|s| PlanStep { cont: [s.cont[0]; 2], switch: [s.switch[0]; 2], ..*s })
                .collect();
            let n = steps.len();
            let (mut max, mut soft, mut one) = (vec![[0.0; 2]; n], vec![[0.0; 2]; n], vec![[0.0; 2]; n]);
            plan(&steps, 0.9, false, Planner::Max, lambda, &mut max);
            plan(&steps, 0.9, false, Planner::Soft, lambda, &mut soft);
            plan(&steps, 0.9, false, Planner::OneStep, lambda, &mut one);
            for t in 0..n {
                prop_assert!(soft[t][0] <= max[t][0] + 1e-4 * (1.0 + max[t][0].abs()));
                prop_assert!(one[t][0] <= max[t][0]);
            }
        }

        /// A terminal last step plans like a non-terminal one whose bootstrap is zero.
        #[test]
        fn terminal_last_step_is_a_zero_bootstrap(steps in trajectory(dyadic().boxed(), 50)) {
            let mut closed = steps;
            let last = closed.last_mut().unwrap();
            last.terminal = true;
            last.cont = [1.0, -1.0];
            let mut zeroed = closed.clone();
            let last = zeroed.last_mut().unwrap();
            last.terminal = false;
            last.cont = [0.0; 2];
            last.switch = [0.0; 2];
            prop_assert_eq!(both(&closed, 0.75, true).0, both(&zeroed, 0.75, true).0);
        }
    }

    /// Theorem 1: with independent unbiased twin estimates of the true bootstrap values, the
    /// expected cross estimate does not exceed the expected true maximum over horizons. The
    /// single-estimator max (argmax and value from the same twin) does overestimate, which
    /// shows the test can tell the two apart.
    #[test]
    fn cross_estimate_does_not_overestimate() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let gamma = 0.9;
        let len = 30;
        let draws = 4000;
        let rewards: Vec<f32> = (0..len).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let truth: Vec<f32> = (0..len).map(|_| rng.gen_range(-3.0..3.0)).collect();
        let exact = |b: &[f32]| -> Vec<PlanStep> {
            (0..len)
                .map(|t| step(rewards[t], false, 0.0, [b[t], b[t]], [0.0; 2]))
                .collect()
        };
        // True max over horizons at each t: best^1 of the noiseless trajectory = R of it.
        let true_max: Vec<f64> = plan_quadratic(&exact(&truth), gamma, false)
            .iter()
            .map(|r| r[0] as f64)
            .collect();
        let mut cross_sum = vec![0.0f64; len];
        let mut same_sum = vec![0.0f64; len];
        let mut out = vec![[0.0; 2]; len];
        for _ in 0..draws {
            let noisy: Vec<PlanStep> = (0..len)
                .map(|t| {
                    let e1: f32 = rng.gen_range(-2.0..2.0);
                    let e2: f32 = rng.gen_range(-2.0..2.0);
                    step(
                        rewards[t],
                        false,
                        0.0,
                        [truth[t] + e1, truth[t] + e2],
                        [0.0; 2],
                    )
                })
                .collect();
            plan_linear(&noisy, gamma, false, &mut out);
            // Twin 1 both picking and valuing: R of a trajectory whose twin 2 copies twin 1.
            let selfish: Vec<PlanStep> = noisy
                .iter()
                .map(|s| PlanStep {
                    cont: [s.cont[0]; 2],
                    ..*s
                })
                .collect();
            let same = plan_quadratic(&selfish, gamma, false);
            for t in 0..len {
                cross_sum[t] += (out[t][0] as f64 + out[t][1] as f64) / 2.0;
                same_sum[t] += same[t][0] as f64;
            }
        }
        let n = draws as f64;
        let cross_mean: f64 = cross_sum.iter().sum::<f64>() / (n * len as f64);
        let same_mean: f64 = same_sum.iter().sum::<f64>() / (n * len as f64);
        let true_mean: f64 = true_max.iter().sum::<f64>() / len as f64;
        // Noise sd of one estimate ≈ 0.9·2/√3 ≈ 1.04; the mean over 4000·30 draws (positively
        // correlated along t) has a standard error well under 0.02.
        assert!(
            cross_mean <= true_mean + 0.05,
            "cross estimate {cross_mean} overestimates the true max {true_mean}"
        );
        for t in 0..len {
            assert!(
                cross_sum[t] / n <= true_max[t] + 0.1,
                "t = {t}: cross estimate {} > true max {}",
                cross_sum[t] / n,
                true_max[t]
            );
        }
        assert!(
            same_mean > true_mean + 0.2,
            "single-estimator max {same_mean} should overestimate the true max {true_mean}"
        );
    }
}
