//! Multi-option updates (Klissarov and Precup 2021, "Flexible Option Learning"), the
//! termination advantage and the termination gradient (on a batch, and at one next state for
//! the online option-critic), shared by OptionEM, the continuous learners and option-critic /
//! MOC.
//!
//! A transition (s, ω, a, r, s′) was produced by the sampled option ω, but every option o that
//! could have been executing at s and could have chosen a is consistent with it. MOC updates
//! each such option with the weight
//!
//! `w(o) = η·P(o executing at s) + (1−η)·1[o = ω]`,
//!
//! where `P(o) = β(s, ω₋)·π_Ω(o|s) + (1−β(s, ω₋))·1[o = ω₋]` for the previous option ω₋, and
//! `P(o) = π_Ω(o|s)` where an option is picked afresh at s (an episode start). Updates whose
//! estimate depends on which policy chose a (the option value, the policy gradient on the
//! sampled action, the termination) also carry the likelihood ratio `ρ(o) = π(a|s,o) /
//! π(a|s,ω)`; the intra-option action value Q_U(s, o, a) does not (its target r + γU(o, s′)
//! holds for the taken action whatever chose it).

use super::net::masked_argmax;

/// What is known of the option executing before the transition's step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Previous {
    /// An option is picked afresh at s (episode start, or a recorded termination whose
    /// previous option the record does not carry): P(o) = π_Ω(o|s).
    Picked,
    /// Option `option` ran into s and terminates there with probability `beta`.
    Ran {
        /// ω₋.
        option: usize,
        /// β(s, ω₋).
        beta: f32,
    },
}

impl Previous {
    /// What a sampled record says of transition (s, ω, …) with `flags`: ω was picked at s (an
    /// option start; the option before it is not recorded), or ω ran into s, ending there
    /// with probability `beta()` = β(s, ω).
    pub(crate) fn from_record(flags: u8, option: usize, beta: impl FnOnce() -> f32) -> Self {
        if flags & crate::trajectory::OPTION_START != 0 {
            Previous::Picked
        } else {
            Previous::Ran {
                option,
                beta: beta(),
            }
        }
    }
}

/// π_Ω(·|s) of the acting ε-greedy option policy over `values` among the options in `mask`
/// (the same argmax, ties to the lowest index, as the actors use), written into `out`.
pub(crate) fn egreedy_probs(values: &[f32], mask: u64, epsilon: f32, out: &mut [f32]) {
    let k = values.len();
    let avail = (0..k).filter(|&o| o < 64 && mask & (1 << o) != 0).count();
    let best = masked_argmax(values, mask);
    for (o, p) in out.iter_mut().enumerate().take(k) {
        let on = o < 64 && mask & (1 << o) != 0;
        *p = if on && avail > 0 {
            epsilon / avail as f32
        } else {
            0.0
        };
        if o == best {
            *p += 1.0 - epsilon;
        }
    }
}

/// MOC's weight of every option for one transition whose sampled option is `sampled`:
/// `η·P(o) + (1−η)·1[o = sampled]`, with P from `prev` and `pi_omega` = π_Ω(·|s).
pub(crate) fn option_weights(
    eta: f32,
    sampled: usize,
    prev: Previous,
    pi_omega: &[f32],
    out: &mut [f32],
) {
    for (o, (w, &p)) in out.iter_mut().zip(pi_omega).enumerate() {
        let executing = match prev {
            Previous::Picked => p,
            Previous::Ran { option, beta } => beta * p + if o == option { 1.0 - beta } else { 0.0 },
        };
        *w = eta * executing + if o == sampled { 1.0 - eta } else { 0.0 };
    }
}

/// The termination advantage A_Ω(s′, o) + ξ of every option o at one next state, written
/// into `out`: `q[o]` is Q_Ω(s′, o) (the head, or equation 1), and V_Ω(s′) is the max over the
/// available options of `head` or, with `pi_omega`, Σ π_Ω(o′|s′)·q[o′] (equation 3).
pub(crate) fn termination_advantages(
    q: &[f32],
    head: &[f32],
    mask: u64,
    pi_omega: Option<&[f32]>,
    xi: f32,
    out: &mut [f32],
) {
    let v = match pi_omega {
        Some(p) => p.iter().zip(q).map(|(p, q)| p * q).sum::<f32>(),
        None => head[masked_argmax(head, mask)],
    };
    for (a, &qo) in out.iter_mut().zip(q) {
        *a = qo - v + xi;
    }
}

/// What the termination gradient of one batch needs besides the termination logits.
pub(crate) struct TerminationInputs<'a> {
    /// The batch (its next states' masks, flags and sampled options).
    pub(crate) batch: &'a crate::trajectory::Batch,
    /// The option-value head at each next state, n × K (π_Ω, and Q_Ω with `"head"`).
    pub(crate) head: &'a [f32],
    /// Q_Ω(s′, o) from equation 1, n × K (`termination_q = "expected"`), else None.
    pub(crate) expected: Option<&'a [f32]>,
    /// Per-row weights of every option, n × K (the multi-option w(o)·ρ(o)); None: the
    /// sampled option alone, with weight 1.
    pub(crate) weights: Option<&'a [f32]>,
    /// V_Ω from equation 3 (the ε-greedy π_Ω) rather than the head's max.
    pub(crate) policy_v: bool,
    /// ε of π_Ω.
    pub(crate) epsilon: f32,
    /// ξ.
    pub(crate) xi: f32,
}

/// The gradient of the termination loss Σ m(o)·β(s′, o)·(A_Ω(s′, o) + ξ) in the logits
/// `logits` (n × K) into `gout`, averaged over the non-terminal rows; returns that loss's mean
/// over those rows, or None when every row was terminal (no gradient). Shared by OptionEM and
/// the continuous learner.
pub(crate) fn termination_gout(
    t: &TerminationInputs<'_>,
    k: usize,
    logits: &[f32],
    gout: &mut [f32],
) -> Option<f32> {
    let b = t.batch;
    let (mut adv, mut pi) = (vec![0.0; k], vec![0.0; k]);
    let mut used = 0usize;
    let mut loss = 0.0f64;
    for j in 0..b.len() {
        if b.flags[j] & crate::trajectory::TERMINAL != 0 {
            continue;
        }
        let row = &t.head[j * k..(j + 1) * k];
        let q = t.expected.map_or(row, |q| &q[j * k..(j + 1) * k]);
        if t.policy_v {
            egreedy_probs(row, b.next_masks[j], t.epsilon, &mut pi);
        }
        termination_advantages(
            q,
            row,
            b.next_masks[j],
            t.policy_v.then_some(&pi[..]),
            t.xi,
            &mut adv,
        );
        let sampled = b.options[j] as usize;
        for o in 0..k {
            let m = match t.weights {
                Some(w) => w[j * k + o],
                None if o == sampled => 1.0,
                None => 0.0,
            };
            if m > 0.0 {
                let beta = crate::nn::sigmoid(logits[j * k + o]);
                gout[j * k + o] = m * beta * (1.0 - beta) * adv[o];
                loss += f64::from(m * beta * adv[o]);
            }
        }
        used += 1;
    }
    if used == 0 {
        return None;
    }
    let scale = 1.0 / used as f32;
    gout.iter_mut().for_each(|g| *g *= scale);
    Some((loss / used as f64) as f32)
}

/// One termination step on a batch: the gradient of [`termination_gout`] through `tn`'s
/// logits at the batch's next states, then one optimizer step; returns the loss (None, and no
/// step, when every row was terminal).
pub(crate) fn termination_batch_step(
    tn: &mut super::net::TrainNet,
    t: &TerminationInputs<'_>,
    k: usize,
) -> Option<f32> {
    let n = t.batch.len();
    tn.reset_gout(n);
    let logits = tn.net.forward(&t.batch.next_obs, n, &mut tn.ws);
    let loss = termination_gout(t, k, logits, &mut tn.gout);
    if loss.is_some() {
        tn.backward_and_step();
    }
    loss
}

/// One termination step at a single next state s′ (the online option-critic's): descends
/// Σ m(o)·β(s′, o)·adv(o) over the `(o, m(o), adv(o))` given, adv(o) = A_Ω(s′, o) + ξ, options
/// with m(o) = 0 untouched; returns that loss.
pub(crate) fn termination_step_at(
    tn: &mut super::net::TrainNet,
    s2: &[f32],
    terms: impl IntoIterator<Item = (usize, f32, f32)>,
) -> f32 {
    tn.reset_gout(1);
    let logits = tn.net.forward(s2, 1, &mut tn.ws);
    let mut loss = 0.0;
    for (o, m, adv) in terms {
        if m > 0.0 {
            let beta = crate::nn::sigmoid(logits[o]);
            tn.gout[o] = m * beta * (1.0 - beta) * adv;
            loss += m * beta * adv;
        }
    }
    tn.backward_and_step();
    loss
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn egreedy_matches_the_acting_rule() {
        let close = |p: [f32; 4], q: [f32; 4]| p.iter().zip(q).all(|(a, b)| (a - b).abs() < 1e-6);
        let mut p = [0.0; 4];
        egreedy_probs(&[0.1, 0.9, 0.3, 0.9], 0b1111, 0.2, &mut p);
        // Ties go to the lowest index, as masked_argmax does for the actors.
        assert!(close(p, [0.05, 0.85, 0.05, 0.05]), "{p:?}");
        egreedy_probs(&[0.1, 0.9, 0.3, 0.9], 0b0101, 0.2, &mut p);
        assert!(close(p, [0.1, 0.0, 0.9, 0.0]), "{p:?}");
    }

    /// The weights of a hand-worked case: K = 3, ω₋ = 0 with β(s, 0) = 0.25, π_Ω(·|s) =
    /// (0.5, 0.3, 0.2), η = 0.4, sampled ω = 0. P = 0.25·π_Ω + 0.75·e₀ = (0.875, 0.075, 0.05);
    /// w = 0.4·P + 0.6·e₀ = (0.95, 0.03, 0.02).
    #[test]
    fn moc_weights_by_hand() {
        let mut w = [0.0; 3];
        let prev = Previous::Ran {
            option: 0,
            beta: 0.25,
        };
        option_weights(0.4, 0, prev, &[0.5, 0.3, 0.2], &mut w);
        for (got, want) in w.iter().zip([0.95, 0.03, 0.02]) {
            assert!((got - want).abs() < 1e-6, "{w:?}");
        }
        // A switch to option 2 at s after option 0 ran: the sampled one-hot moves, P does not.
        option_weights(0.4, 2, prev, &[0.5, 0.3, 0.2], &mut w);
        for (got, want) in w.iter().zip([0.35, 0.03, 0.62]) {
            assert!((got - want).abs() < 1e-6, "{w:?}");
        }
        // A fresh pick: P = π_Ω; the weights sum to 1 whatever η.
        option_weights(0.3, 1, Previous::Picked, &[0.5, 0.3, 0.2], &mut w);
        for (got, want) in w.iter().zip([0.15, 0.79, 0.06]) {
            assert!((got - want).abs() < 1e-6, "{w:?}");
        }
        // η = 0: only the sampled option.
        option_weights(0.0, 1, prev, &[0.5, 0.3, 0.2], &mut w);
        assert_eq!(w, [0.0, 1.0, 0.0]);
    }

    #[test]
    fn advantages_max_and_policy_mean() {
        let mut a = [0.0; 3];
        termination_advantages(&[1.0, 2.0, 4.0], &[1.0, 2.0, 4.0], 0b011, None, 0.5, &mut a);
        assert_eq!(a, [-0.5, 0.5, 2.5]);
        let pi = [0.5, 0.25, 0.25];
        termination_advantages(&[1.0, 2.0, 4.0], &[9.0; 3], 0b111, Some(&pi), 0.0, &mut a);
        assert_eq!(a, [-1.0, 0.0, 2.0]);
    }
}
