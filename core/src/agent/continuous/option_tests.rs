//! The continuous learner's option updates: the termination gradient in every (Q_Ω, V_Ω)
//! variant and the weighted (multi-option) policy gradient against central finite differences
//! of the losses they descend, written out here from the nets' forward passes; MOC's weights
//! and Gaussian likelihood ratios by hand; η = 0 and the plain rule unchanged bit for bit; the
//! termination update on the newest transitions.

use super::*;
use crate::agent::multi::termination_advantages;
use crate::agent::net::{masked_argmax, masked_max};
use crate::config::{Optimizer, TerminationData, TerminationQ, TerminationV};
use crate::nn::{Mlp, Workspace};
use crate::trajectory::{OPTION_START, TERMINAL};
use rand::{Rng, SeedableRng};

const OBS: usize = 5;
const K: usize = 3;

fn space() -> ActionSpace {
    ActionSpace::Continuous {
        low: vec![-1.0, -0.25],
        high: vec![1.0, 0.25],
    }
}

fn config(algo: AlgoName, eta: f32) -> Config {
    let mut c = Config::defaults_for_env(algo, "point-umaze");
    let a = &mut c.algo;
    a.options = K;
    a.hidden = vec![8];
    a.batch_size = 12;
    a.optimizer = Optimizer::Sgd;
    (a.lr_value, a.lr_policy, a.lr_termination) = (1.0, 1.0, 1.0);
    a.deliberation_cost = 0.02;
    // A wide exploration density, so that the likelihood ratios are not all but zero.
    a.exploration_noise = 0.6;
    a.option_epsilon = 0.2;
    a.eta = eta;
    c
}

/// A batch whose recorded actions sit near the policy's (so that ratios are of order one),
/// with option starts, continuations and a terminal.
fn batch(n: usize, seed: u64) -> Batch {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut b = Batch {
        obs_dim: OBS,
        action_dim: 2,
        ..Batch::default()
    };
    for j in 0..n {
        for _ in 0..OBS {
            b.obs.push(rng.gen_range(-1.0..1.0));
            b.next_obs.push(rng.gen_range(-1.0..1.0));
        }
        b.actions.push(rng.gen_range(-0.5..0.5));
        b.actions.push(rng.gen_range(-0.1..0.1));
        b.rewards.push(rng.gen_range(-1.0..0.0));
        b.options.push((j % K) as u32);
        b.next_options.push((j % K) as u32);
        b.next_masks.push(all_options(K));
        b.flags.push(match j % 4 {
            0 => OPTION_START,
            3 if j == 3 => TERMINAL,
            _ => 0,
        });
        b.r1.push(rng.gen_range(-5.0..0.0));
        b.r2.push(rng.gen_range(-5.0..0.0));
        b.planned_with.push(1);
    }
    b
}

fn learner(cfg: &Config) -> ContinuousLearner {
    ContinuousLearner::new(cfg, OBS, &space(), 3).unwrap()
}

/// Central differences of `loss` in the parameters of `net(l)` against `grad`: its 10 largest
/// entries.
fn check_fd(
    l: &mut ContinuousLearner,
    net: fn(&mut ContinuousLearner) -> &mut Mlp,
    loss: &dyn Fn(&mut ContinuousLearner) -> f64,
    grad: &[f32],
    what: &str,
) {
    let mut idx: Vec<usize> = (0..grad.len()).collect();
    idx.sort_by(|&a, &b| grad[b].abs().total_cmp(&grad[a].abs()));
    assert!(
        grad[idx[0]].abs() > 1e-4,
        "{what}: the gradient is all but zero"
    );
    let h = 1e-3f32;
    for &p in &idx[..10] {
        let orig = net(l).params()[p];
        net(l).params_mut()[p] = orig + h;
        let up = loss(l);
        net(l).params_mut()[p] = orig - h;
        let down = loss(l);
        net(l).params_mut()[p] = orig;
        let fd = (up - down) / (2.0 * h as f64);
        let g = grad[p] as f64;
        assert!(
            (fd - g).abs() <= 2e-3 + 2e-2 * g.abs(),
            "{what}: parameter {p}: finite difference {fd:.6}, analytic {g:.6}"
        );
    }
}

fn termination(l: &mut ContinuousLearner) -> &mut Mlp {
    &mut l.termination.as_mut().unwrap().net
}

fn policy(l: &mut ContinuousLearner) -> &mut Mlp {
    &mut l.policy.net
}

/// M_θ¹(s, o, tanh μ_o(s)) of every row and option, from plain forward passes.
fn own_action_values(l: &ContinuousLearner, obs: &[f32]) -> Vec<f32> {
    let s = &l.shapes;
    let n = obs.len() / s.obs;
    let pre = l
        .policy
        .net
        .forward(obs, n, &mut Workspace::new(&s.pi))
        .to_vec();
    let mut out = vec![0.0; n * s.k];
    for j in 0..n {
        for o in 0..s.k {
            let mut x = obs[j * s.obs..(j + 1) * s.obs].to_vec();
            let off = j * s.k * s.act + o * s.act;
            x.extend(pre[off..off + s.act].iter().map(|z| z.tanh()));
            let mut ws = Workspace::new(&s.q);
            out[j * s.k + o] = l.theta[0].net.forward(&x, 1, &mut ws)[o];
        }
    }
    out
}

#[test]
fn termination_gradients_match_finite_differences() {
    for (q_mode, v_mode, eta) in [
        (TerminationQ::Expected, TerminationV::Policy, 0.5),
        (TerminationQ::Head, TerminationV::Policy, 0.0),
        (TerminationQ::Expected, TerminationV::Max, 1.0),
        (TerminationQ::Head, TerminationV::Max, 0.3),
    ] {
        let mut cfg = config(AlgoName::Moc, eta);
        cfg.algo.termination_q = q_mode;
        cfg.algo.termination_v = v_mode;
        cfg.algo.eta_termination = true;
        let b = batch(12, 5);
        let mut l = learner(&cfg);
        let w = (eta > 0.0).then(|| l.moc_weights(&b));
        let before = termination(&mut l).params().to_vec();
        l.termination_step(&b, w.as_ref());
        let g: Vec<f32> = before
            .iter()
            .zip(termination(&mut l).params())
            .map(|(b, a)| b - a)
            .collect();
        termination(&mut l).params_mut().copy_from_slice(&before);
        let a = cfg.algo.clone();
        let loss = move |l: &mut ContinuousLearner| {
            let n = b.len();
            let head = l.alpha.as_ref().unwrap()[0]
                .net
                .forward(&b.next_obs, n, &mut Workspace::new(&l.shapes.v))
                .to_vec();
            let own = own_action_values(l, &b.next_obs);
            let mut ws = Workspace::new(&l.shapes.v);
            let z = termination(l).forward(&b.next_obs, n, &mut ws).to_vec();
            let (mut total, mut used) = (0.0f64, 0usize);
            for j in 0..n {
                if b.flags[j] & TERMINAL != 0 {
                    continue;
                }
                used += 1;
                let row = &head[j * K..(j + 1) * K];
                let q = match q_mode {
                    TerminationQ::Head => row,
                    TerminationQ::Expected => &own[j * K..(j + 1) * K],
                };
                let mut pi = [0.0f32; K];
                egreedy_probs(row, all_options(K), a.option_epsilon, &mut pi);
                let pv = (v_mode == TerminationV::Policy).then_some(&pi[..]);
                let mut adv = [0.0f32; K];
                termination_advantages(q, row, all_options(K), pv, a.deliberation_cost, &mut adv);
                for o in 0..K {
                    let m = match &w {
                        Some(w) => w.weighted_ratios[j * K + o] as f64,
                        None if o == b.options[j] as usize => 1.0,
                        None => 0.0,
                    };
                    total += m * adv[o] as f64 * sigmoid(z[j * K + o]) as f64;
                }
            }
            total / used as f64
        };
        let what = format!("termination {q_mode:?}/{v_mode:?} η={eta}");
        check_fd(&mut l, termination, &loss, &g, &what);
    }
}

#[test]
fn moc_weights_carry_the_gaussian_likelihood_ratio_of_the_recorded_action() {
    let cfg = config(AlgoName::Moc, 0.4);
    let mut l = learner(&cfg);
    let b = batch(8, 7);
    let m = l.moc_weights(&b);
    let s = l.shapes.clone();
    let sigma = cfg.algo.exploration_noise;
    let pre = l
        .policy
        .net
        .forward(&b.obs, b.len(), &mut Workspace::new(&s.pi))
        .to_vec();
    let values = l.alpha.as_ref().unwrap()[0]
        .net
        .forward(&b.obs, b.len(), &mut Workspace::new(&s.v))
        .to_vec();
    let z = termination(&mut l)
        .forward(&b.obs, b.len(), &mut Workspace::new(&s.v))
        .to_vec();
    let mut some_ratio = false;
    for j in 0..b.len() {
        let o = b.options[j] as usize;
        let mut u = [0.0; 2];
        l.bounds.to_unit(b.action_of(j), &mut u);
        let density = |c: usize| {
            let d2: f32 = (0..2)
                .map(|d| (u[d] - pre[j * K * 2 + c * 2 + d].tanh()).powi(2))
                .sum();
            (-d2 / (2.0 * sigma * sigma)).exp()
        };
        // π_Ω is ε-greedy over M_α¹(s); P(o executing) from the record.
        let best = masked_argmax(&values[j * K..(j + 1) * K], all_options(K));
        let pi = |c: usize| cfg.algo.option_epsilon / K as f32 + if c == best { 0.8 } else { 0.0 };
        let beta = sigmoid(z[j * K + o]);
        for c in 0..K {
            let executing = if b.flags[j] & OPTION_START != 0 {
                pi(c)
            } else {
                beta * pi(c) + if c == o { 1.0 - beta } else { 0.0 }
            };
            let w = 0.4 * executing + if c == o { 0.6 } else { 0.0 };
            let rho = density(c) / density(o);
            assert!((m.weights[j * K + c] - w).abs() < 1e-5, "w {j},{c}");
            let want = w * rho;
            assert!(
                (m.weighted_ratios[j * K + c] - want).abs() < 1e-4 * want.max(1.0),
                "w·ρ {j},{c}: {} vs {want}",
                m.weighted_ratios[j * K + c]
            );
            some_ratio |= c != o && (rho - 1.0).abs() > 0.05;
        }
    }
    assert!(some_ratio, "the ratios differ from one somewhere");
}

#[test]
fn weighted_policy_gradient_matches_finite_differences() {
    let cfg = config(AlgoName::Moc, 0.7);
    let mut l = learner(&cfg);
    // 40 rows: on two cores the expanded rows split over two threads.
    let b = batch(40, 9);
    let w = l.moc_weights(&b).weights;
    let before = l.policy.net.params().to_vec();
    l.policy_step(&b);
    let g: Vec<f32> = before
        .iter()
        .zip(l.policy.net.params())
        .map(|(b, a)| b - a)
        .collect();
    l.policy.net.params_mut().copy_from_slice(&before);
    let loss = move |l: &mut ContinuousLearner| {
        let own = own_action_values(l, &b.obs);
        -(0..b.len() * K)
            .map(|r| w[r] as f64 * own[r] as f64)
            .sum::<f64>()
            / b.len() as f64
    };
    check_fd(&mut l, policy, &loss, &g, "weighted policy gradient");
}

/// Every net's parameters after `steps` updates of `cfg` on fixed batches.
fn run_updates(cfg: &Config, steps: usize) -> Vec<Vec<f32>> {
    let mut c = cfg.clone();
    c.algo.termination_every = 1;
    let mut l = learner(&c);
    let data = [batch(12, 11), batch(12, 12)];
    for _ in 0..steps {
        l.update(&data);
    }
    l.nets().iter().map(|t| t.net.params().to_vec()).collect()
}

#[test]
fn moc_at_eta_zero_is_option_critic_bit_for_bit() {
    let mut moc = config(AlgoName::Moc, 0.0);
    (moc.algo.eta_policy, moc.algo.eta_termination) = (true, true);
    let mut oc = moc.clone();
    oc.algo.name = AlgoName::Oc;
    assert_eq!(run_updates(&moc, 6), run_updates(&oc, 6));
    // And η > 0 does change the updates.
    let mut on = moc.clone();
    on.algo.eta = 0.5;
    assert_ne!(run_updates(&on, 6), run_updates(&oc, 6));
}

/// The plain termination rule written out on its own, as the reference: descend
/// β(s′, ω)·(A_Ω(s′, ω) + ξ) with A_Ω(s′, ω) = M_α¹(s′, ω) − max_ω′ M_α¹(s′, ω′) over the
/// available options, skipping terminal transitions; `k` options.
fn plain_termination_step(
    termination: &mut TrainNet,
    alpha1: &mut TrainNet,
    b: &Batch,
    k: usize,
    xi: f32,
) {
    let n = b.len();
    let values = alpha1.net.forward(&b.next_obs, n, &mut alpha1.ws2);
    let tn = termination;
    tn.reset_gout(n);
    let logits = tn.net.forward(&b.next_obs, n, &mut tn.ws);
    let mut used = 0usize;
    for j in 0..n {
        if b.flags[j] & TERMINAL != 0 {
            continue;
        }
        let o = b.options[j] as usize;
        let row = &values[j * k..(j + 1) * k];
        let adv = row[o] - masked_max(row, b.next_masks[j]);
        let beta = sigmoid(logits[j * k + o]);
        tn.gout[j * k + o] = beta * (1.0 - beta) * (adv + xi);
        used += 1;
    }
    if used > 0 {
        let scale = 1.0 / used as f32;
        tn.gout.iter_mut().for_each(|g| *g *= scale);
        tn.backward_and_step();
    }
}

#[test]
fn head_and_max_on_the_sampled_option_is_the_plain_termination_rule() {
    let mut cfg = config(AlgoName::Optionem, 0.0);
    (cfg.algo.termination_q, cfg.algo.termination_v) = (TerminationQ::Head, TerminationV::Max);
    let b = batch(12, 13);
    let mut general = learner(&cfg);
    general.termination_step(&b, None);
    let mut plain = learner(&cfg);
    let (term, alpha) = (
        plain.termination.as_mut().unwrap(),
        plain.alpha.as_mut().unwrap(),
    );
    plain_termination_step(term, &mut alpha[0], &b, K, cfg.algo.deliberation_cost);
    assert_eq!(
        termination(&mut general).params(),
        termination(&mut plain).params()
    );
}

#[test]
fn recent_terminations_learn_only_from_what_has_arrived() {
    let mut cfg = config(AlgoName::Optionem, 0.0);
    cfg.algo.termination_data = TerminationData::Recent;
    cfg.algo.termination_every = 1;
    let mut l = learner(&cfg);
    assert_eq!(
        l.need(),
        DataNeed::Sampled {
            batch: 12,
            batches: 2,
            recent: true
        }
    );
    let (b0, b1) = (batch(12, 14), batch(12, 15));
    let empty = Batch {
        obs_dim: OBS,
        action_dim: 2,
        ..Batch::default()
    };
    let before = termination(&mut l).params().to_vec();
    l.update(&[b0.clone(), b1.clone(), empty.clone()]);
    assert_eq!(
        termination(&mut l).params(),
        &before[..],
        "nothing arrived yet"
    );
    l.update(&[b0.clone(), b1.clone(), batch(5, 16)]);
    assert_ne!(termination(&mut l).params(), &before[..]);
    // The window keeps what arrived: a step with no arrivals still trains on it.
    let mid = termination(&mut l).params().to_vec();
    l.update(&[b0, b1, empty]);
    assert_ne!(termination(&mut l).params(), &mid[..]);
}
