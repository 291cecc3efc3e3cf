//! OptionEM's multi-option and termination updates: every gradient against central finite
//! differences of the loss it descends (written out here from the nets' forward passes), and
//! η = 0 leaving every update exactly as the sampled-option rule makes it.

use super::*;
use crate::agent::multi::{egreedy_probs, termination_advantages};
use crate::agent::Learner;
use crate::config::{AlgoName, Optimizer, TerminationQ, TerminationV};
use crate::nn::Mlp;
use crate::trajectory::{all_options, Batch, OPTION_START, SWITCHED, TERMINAL};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const OBS: usize = 5;
const K: usize = 3;
const A: usize = 4;

fn config(eta: f32) -> Config {
    let mut c = Config::defaults_for(AlgoName::Optionem);
    let a = &mut c.algo;
    a.hidden = vec![8];
    a.options = K;
    a.optimizer = Optimizer::Sgd;
    (a.lr_value, a.lr_policy, a.lr_termination) = (1.0, 1.0, 1.0);
    a.grad_clip = 0.0;
    a.entropy = 0.05;
    a.eta = eta;
    (a.eta_policy, a.eta_values, a.eta_termination) = (true, true, true);
    a.alpha_on = TrainOn::All;
    // The gradients under test on the batches given (not a window of arrivals).
    a.termination_data = crate::config::TerminationData::Sampled;
    c
}

fn batch(n: usize, seed: u64) -> Batch {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut b = Batch {
        obs_dim: OBS,
        action_dim: 1,
        ..Batch::default()
    };
    for j in 0..n {
        for _ in 0..OBS {
            b.obs.push(rng.gen_range(-1.0..1.0));
            b.next_obs.push(rng.gen_range(-1.0..1.0));
        }
        b.actions.push(rng.gen_range(0..A) as f32);
        b.rewards.push(rng.gen_range(-1.0..1.0));
        b.options.push(rng.gen_range(0..K) as u32);
        b.next_options.push(rng.gen_range(0..K) as u32);
        b.next_masks.push(all_options(K));
        b.flags.push(match j % 4 {
            0 => OPTION_START,
            1 => SWITCHED,
            2 if j > 4 => TERMINAL,
            _ => 0,
        });
        b.r1.push(rng.gen_range(-2.0..2.0));
        b.r2.push(rng.gen_range(-2.0..2.0));
        b.planned_with.push(1);
    }
    b
}

/// A learner with its multi-option scratch prepared as [`OptionEm::update`] prepares it.
fn prepared(cfg: &Config, b: &[Batch; 2]) -> OptionEm {
    let mut l = OptionEm::new(cfg, OBS, A, None, 3);
    // Move the targets off the online nets so that the one-step targets are not trivial.
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for tn in l.theta.iter_mut().chain(l.alpha.iter_mut()) {
        for p in tn.target.params_mut() {
            *p += rng.gen_range(-0.05..0.05);
        }
    }
    let n = b[0].len();
    l.q_sa.resize(n, 0.0);
    l.q_row.resize(n * A, 0.0);
    l.v_s.resize(n, 0.0);
    for (i, bi) in b.iter().enumerate() {
        l.moc_weights(i, bi);
        l.one_step_targets(i, bi);
    }
    l
}

/// Checks `grad` against central differences of `loss` in the parameters of `net(l)`: the
/// 10 largest entries of the gradient and 6 random ones.
fn check_fd(
    l: &mut OptionEm,
    net: fn(&mut OptionEm) -> &mut Mlp,
    loss: &dyn Fn(&mut OptionEm) -> f64,
    grad: &[f32],
    what: &str,
) {
    let mut idx: Vec<usize> = (0..grad.len()).collect();
    idx.sort_by(|&a, &b| grad[b].abs().total_cmp(&grad[a].abs()));
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut picks: Vec<usize> = idx[..10].to_vec();
    picks.extend((0..6).map(|_| rng.gen_range(0..grad.len())));
    assert!(
        grad[idx[0]].abs() > 1e-4,
        "{what}: the gradient is all but zero"
    );
    let h = 1e-3f32;
    for &p in &picks {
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

/// The gradient of the last SGD step with learning rate 1.
fn step_grad(before: &[f32], after: &[f32]) -> Vec<f32> {
    before.iter().zip(after).map(|(b, a)| b - a).collect()
}

fn theta0(l: &mut OptionEm) -> &mut Mlp {
    &mut l.theta[0].net
}
fn alpha0(l: &mut OptionEm) -> &mut Mlp {
    &mut l.alpha[0].net
}
fn policy(l: &mut OptionEm) -> &mut Mlp {
    &mut l.policy.net
}
fn termination(l: &mut OptionEm) -> &mut Mlp {
    &mut l.termination.net
}

/// The value losses of twin 0: Σ w(ω)(M − R)² + Σ_{o≠ω} w(o)[ρ(o)](M − y(o))², over the
/// transitions that train each net, divided by their number.
fn value_losses(l: &mut OptionEm, b: &Batch) -> (f64, f64) {
    let n = b.len();
    let q = l.theta[0]
        .net
        .forward(&b.obs, n, &mut l.theta[0].ws2)
        .to_vec();
    let v = l.alpha[0]
        .net
        .forward(&b.obs, n, &mut l.alpha[0].ws2)
        .to_vec();
    let m = &l.multi[0];
    let (mut lq, mut lv) = (0.0f64, 0.0f64);
    for j in 0..n {
        let o = b.options[j] as usize;
        let act = b.actions[j] as usize;
        for c in 0..K {
            let w = m.weights[j * K + c] as f64;
            let target = if c == o {
                b.r1[j]
            } else {
                m.targets[j * K + c]
            } as f64;
            let dq = q[j * K * A + c * A + act] as f64 - target;
            let dv = v[j * K + c] as f64 - target;
            let rho = if c == o {
                1.0
            } else {
                m.ratios[j * K + c] as f64
            };
            lq += w * dq * dq;
            lv += w * rho * dv * dv;
        }
    }
    (lq / n as f64, lv / n as f64)
}

#[test]
fn multi_option_value_gradients_match_finite_differences() {
    let cfg = config(0.4);
    let b = [batch(12, 1), batch(12, 2)];
    let mut l = prepared(&cfg, &b);
    // The weights are MOC's: non-negative, the sampled option's at least 1 − η, and
    // ρ = 1 on the sampled option.
    for j in 0..12 {
        let o = b[0].options[j] as usize;
        let w = &l.multi[0].weights[j * K..(j + 1) * K];
        assert!(w.iter().all(|&x| x >= 0.0));
        assert!(w[o] >= 0.6 - 1e-6);
        assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        assert_eq!(l.multi[0].ratios[j * K + o], 1.0);
    }
    let q_before = l.theta[0].net.params().to_vec();
    let v_before = l.alpha[0].net.params().to_vec();
    l.value_step(0, &b[0]);
    let gq = step_grad(&q_before, l.theta[0].net.params());
    let gv = step_grad(&v_before, l.alpha[0].net.params());
    l.theta[0].net.params_mut().copy_from_slice(&q_before);
    l.alpha[0].net.params_mut().copy_from_slice(&v_before);
    let b0 = b[0].clone();
    check_fd(&mut l, theta0, &|l| value_losses(l, &b0).0, &gq, "M_θ");
    check_fd(&mut l, alpha0, &|l| value_losses(l, &b0).1, &gv, "M_α");
}

#[test]
fn multi_option_policy_gradients_match_finite_differences() {
    for expected in [true, false] {
        let mut cfg = config(0.5);
        cfg.algo.policy_gradient = if expected {
            PolicyGradient::Expected
        } else {
            PolicyGradient::Sampled
        };
        let b = [batch(10, 3), batch(10, 4)];
        let mut l = prepared(&cfg, &b);
        l.value_step(0, &b[0]);
        let before = l.policy.net.params().to_vec();
        let reported = l.policy_step(&b[0]);
        let g = step_grad(&before, l.policy.net.params());
        l.policy.net.params_mut().copy_from_slice(&before);
        let (t, ent) = (cfg.algo.temperature, cfg.algo.entropy as f64);
        let b0 = b[0].clone();
        let loss = move |l: &mut OptionEm| {
            let n = b0.len();
            let logits = l.policy.net.forward(&b0.obs, n, &mut l.policy.ws2).to_vec();
            let mut total = 0.0f64;
            let mut p = [0.0f32; A];
            for j in 0..n {
                let act = b0.actions[j] as usize;
                for o in 0..K {
                    let off = j * K * A + o * A;
                    softmax_t(&logits[off..off + A], t, &mut p);
                    let h: f64 = -p.iter().map(|&x| x as f64 * (x as f64).ln()).sum::<f64>();
                    let w = l.multi[0].weights[j * K + o] as f64;
                    let term = if expected {
                        -p.iter()
                            .zip(&l.q_all[off..off + A])
                            .map(|(p, q)| *p as f64 * *q as f64)
                            .sum::<f64>()
                    } else {
                        let adv = (l.q_all[off + act] - l.v_all[j * K + o]) as f64;
                        -(p[act] as f64).ln() * adv
                    };
                    let rho = if expected {
                        1.0
                    } else {
                        l.multi[0].ratios[j * K + o] as f64
                    };
                    total += w * rho * (term - ent * h);
                }
            }
            total / n as f64
        };
        // The loss the learner reports is the one it descends, before the step.
        let exact = loss(&mut l);
        assert!(
            (f64::from(reported) - exact).abs() < 1e-4 * (1.0 + exact.abs()),
            "reported policy loss {reported} vs {exact}"
        );
        check_fd(&mut l, policy, &loss, &g, "π");
    }
}

#[test]
fn termination_gradients_match_finite_differences() {
    for (q_mode, v_mode, eta) in [
        (TerminationQ::Expected, TerminationV::Policy, 0.3),
        (TerminationQ::Head, TerminationV::Policy, 0.0),
        (TerminationQ::Expected, TerminationV::Max, 1.0),
        (TerminationQ::Head, TerminationV::Max, 0.0),
    ] {
        let mut cfg = config(eta);
        cfg.algo.termination_q = q_mode;
        cfg.algo.termination_v = v_mode;
        cfg.algo.deliberation_cost = 0.02;
        let b = [batch(12, 5), batch(12, 6)];
        let mut l = prepared(&cfg, &b);
        let before = l.termination.net.params().to_vec();
        let reported = l.termination_step(&b[0]).expect("non-terminal rows");
        let g = step_grad(&before, l.termination.net.params());
        l.termination.net.params_mut().copy_from_slice(&before);
        let a = cfg.algo.clone();
        let b0 = b[0].clone();
        let multi = eta > 0.0;
        let loss = move |l: &mut OptionEm| {
            let n = b0.len();
            let head = l.alpha[0]
                .net
                .forward(&b0.next_obs, n, &mut l.alpha[0].ws2)
                .to_vec();
            let q = l.theta[0]
                .net
                .forward(&b0.next_obs, n, &mut l.theta[0].ws2)
                .to_vec();
            let pl = l
                .policy
                .net
                .forward(&b0.next_obs, n, &mut l.policy.ws2)
                .to_vec();
            let z = l
                .termination
                .net
                .forward(&b0.next_obs, n, &mut l.termination.ws2)
                .to_vec();
            let (mut total, mut used) = (0.0f64, 0usize);
            let mut p = [0.0f32; A];
            for j in 0..n {
                if b0.flags[j] & TERMINAL != 0 {
                    continue;
                }
                used += 1;
                let row = &head[j * K..(j + 1) * K];
                let qo: Vec<f32> = match q_mode {
                    TerminationQ::Head => row.to_vec(),
                    TerminationQ::Expected => (0..K)
                        .map(|o| {
                            let off = j * K * A + o * A;
                            softmax_t(&pl[off..off + A], a.temperature, &mut p);
                            (0..A).map(|x| p[x] * q[off + x]).sum()
                        })
                        .collect(),
                };
                let mut pi = [0.0f32; K];
                egreedy_probs(row, all_options(K), a.option_epsilon, &mut pi);
                let mut adv = [0.0f32; K];
                let pv = (v_mode == TerminationV::Policy).then_some(&pi[..]);
                termination_advantages(&qo, row, all_options(K), pv, a.deliberation_cost, &mut adv);
                for o in 0..K {
                    let m = if multi {
                        (l.multi[0].weights[j * K + o] * l.multi[0].ratios[j * K + o]) as f64
                    } else if o == b0.options[j] as usize {
                        1.0
                    } else {
                        0.0
                    };
                    let beta = 1.0 / (1.0 + (-(z[j * K + o] as f64)).exp());
                    total += m * beta * adv[o] as f64;
                }
            }
            total / used as f64
        };
        let exact = loss(&mut l);
        assert!(
            (f64::from(reported) - exact).abs() < 1e-4 * (1.0 + exact.abs()),
            "reported termination loss {reported} vs {exact}"
        );
        check_fd(
            &mut l,
            termination,
            &loss,
            &g,
            &format!("β {q_mode:?} {v_mode:?} η={eta}"),
        );
    }
}

fn run_updates(cfg: &Config, steps: usize) -> Vec<Vec<f32>> {
    let mut l = OptionEm::new(cfg, OBS, A, None, 11);
    for s in 0..steps {
        let data = [batch(16, 100 + s as u64), batch(16, 200 + s as u64)];
        l.update(&data);
    }
    l.state()
        .nets
        .into_iter()
        .flat_map(|n| [n.online, n.target])
        .collect()
}

/// η = 0 is the sampled-option rule whatever the η flags say, bit for bit; η > 0 changes the
/// nets (so the comparison can fail).
#[test]
fn eta_zero_is_the_sampled_option_update_bit_for_bit() {
    let mut base = Config::defaults_for(AlgoName::Optionem);
    base.algo.eta = 0.0;
    // The terminations on the batches given (run_updates sends no arrivals).
    base.algo.termination_data = crate::config::TerminationData::Sampled;
    base.algo.hidden = vec![8];
    base.algo.options = K;
    base.algo.replan_every = 5;
    let reference = run_updates(&base, 24);
    let mut flags = base.clone();
    (
        flags.algo.eta_policy,
        flags.algo.eta_values,
        flags.algo.eta_termination,
    ) = (true, true, true);
    assert_eq!(run_updates(&flags, 24), reference);
    let mut on = flags.clone();
    on.algo.eta = 0.3;
    assert_ne!(run_updates(&on, 24), reference);
}

/// The one-step targets of the options that did not run: r + γ·U′(o, s′), with U′ from the
/// target nets by equations 2 and 3, and no bootstrap after a terminal step.
#[test]
fn one_step_targets_are_the_arrival_values_of_the_target_nets() {
    let cfg = config(0.3);
    let b = [batch(12, 7), batch(12, 8)];
    let mut l = prepared(&cfg, &b);
    let (g, t) = (cfg.algo.gamma, cfg.algo.temperature);
    let mut seen_terminal = false;
    for j in 0..12 {
        let s2 = &b[1].next_obs[j * OBS..(j + 1) * OBS];
        let q = l.theta[1]
            .target
            .forward(s2, 1, &mut l.theta[1].ws2)
            .to_vec();
        let v = l.alpha[1]
            .target
            .forward(s2, 1, &mut l.alpha[1].ws2)
            .to_vec();
        let z = l
            .termination
            .target
            .forward(s2, 1, &mut l.termination.ws2)
            .to_vec();
        let pl = l.policy.target.forward(s2, 1, &mut l.policy.ws2).to_vec();
        let best = v.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let terminal = b[1].flags[j] & TERMINAL != 0;
        seen_terminal |= terminal;
        for o in 0..K {
            let mut p = [0.0f32; A];
            softmax_t(&pl[o * A..(o + 1) * A], t, &mut p);
            let cont: f32 = (0..A).map(|a| p[a] * q[o * A + a]).sum();
            let beta = 1.0 / (1.0 + (-z[o]).exp());
            let u = (1.0 - beta) * cont + beta * best;
            let want = b[1].rewards[j] + if terminal { 0.0 } else { g * u };
            let got = l.multi[1].targets[j * K + o];
            assert!((got - want).abs() < 1e-5, "j={j} o={o}: {got} vs {want}");
        }
    }
    assert!(seen_terminal);
}

/// MOC's weights and ratios as the learner reads them from its nets: at an option start
/// P = π_Ω(·|s); where ω ran into s, P = β(s, ω)·π_Ω + (1 − β(s, ω))·e_ω; ρ(o) =
/// π(a|s, o)/π(a|s, ω).
#[test]
fn moc_weights_follow_the_record_and_the_nets() {
    let eta = 0.4f32;
    let cfg = config(eta);
    let b = [batch(12, 9), batch(12, 10)];
    let mut l = prepared(&cfg, &b);
    let (eps, t) = (cfg.algo.option_epsilon, cfg.algo.temperature);
    let (mut starts, mut runs) = (0, 0);
    for j in 0..12 {
        let s = &b[0].obs[j * OBS..(j + 1) * OBS];
        let v = l.alpha[0].net.forward(s, 1, &mut l.alpha[0].ws2).to_vec();
        let z = l
            .termination
            .net
            .forward(s, 1, &mut l.termination.ws2)
            .to_vec();
        let logits = l.policy.net.forward(s, 1, &mut l.policy.ws2).to_vec();
        let best = (0..K).fold(0, |m, o| if v[o] > v[m] { o } else { m });
        let o = b[0].options[j] as usize;
        let act = b[0].actions[j] as usize;
        let beta = 1.0 / (1.0 + (-z[o]).exp());
        let start = b[0].flags[j] & OPTION_START != 0;
        if start {
            starts += 1;
        } else {
            runs += 1;
        }
        let mut own = [0.0f32; A];
        softmax_t(&logits[o * A..(o + 1) * A], t, &mut own);
        for c in 0..K {
            let pi = eps / K as f32 + if c == best { 1.0 - eps } else { 0.0 };
            let one = if c == o { 1.0 } else { 0.0 };
            let p = if start {
                pi
            } else {
                beta * pi + (1.0 - beta) * one
            };
            let want = eta * p + (1.0 - eta) * one;
            let got = l.multi[0].weights[j * K + c];
            assert!((got - want).abs() < 1e-5, "j={j} c={c}: {got} vs {want}");
            let mut pc = [0.0f32; A];
            softmax_t(&logits[c * A..(c + 1) * A], t, &mut pc);
            let rho = pc[act] / own[act];
            assert!((l.multi[0].ratios[j * K + c] - rho).abs() < 1e-4 * rho.max(1.0));
        }
    }
    assert!(starts > 0 && runs > 0);
}

#[test]
fn recent_terminations_learn_only_from_what_has_arrived() {
    let mut cfg = config(0.0);
    cfg.algo.termination_data = crate::config::TerminationData::Recent;
    cfg.algo.termination_every = 1;
    cfg.algo.batch_size = 12;
    let mut l = OptionEm::new(&cfg, OBS, A, None, 3);
    assert_eq!(
        l.need(),
        DataNeed::Sampled {
            batch: 12,
            batches: 2,
            recent: true
        }
    );
    let (b0, b1) = (batch(12, 21), batch(12, 22));
    let empty = Batch {
        obs_dim: OBS,
        action_dim: 1,
        ..Batch::default()
    };
    let before = termination(&mut l).params().to_vec();
    l.update(&[b0.clone(), b1.clone(), empty.clone()]);
    assert_eq!(
        termination(&mut l).params(),
        &before[..],
        "nothing arrived yet"
    );
    l.update(&[b0.clone(), b1.clone(), batch(5, 23)]);
    assert_ne!(termination(&mut l).params(), &before[..]);
    let mid = termination(&mut l).params().to_vec();
    l.update(&[b0, b1, empty]);
    assert_ne!(
        termination(&mut l).params(),
        &mid[..],
        "the window keeps what arrived"
    );
}

/// Each timescale reports its loss on exactly the steps it updates: the value loss every step,
/// the policy loss every p-th, the termination loss every q-th.
#[test]
fn the_update_reports_each_timescale_on_its_own_steps() {
    let mut cfg = config(0.0);
    (cfg.algo.policy_every, cfg.algo.termination_every) = (2, 3);
    let b = [batch(12, 7), batch(12, 8)];
    let mut l = prepared(&cfg, &b);
    for step in 1..=6u64 {
        let r = l.update(&b);
        assert!(r.value_loss.is_finite() && r.value_loss > 0.0, "{r:?}");
        assert_eq!(r.policy_loss.is_some(), step % 2 == 0, "step {step}: {r:?}");
        assert_eq!(
            r.termination_loss.is_some(),
            step % 3 == 0,
            "step {step}: {r:?}"
        );
        assert!(r
            .policy_loss
            .into_iter()
            .chain(r.termination_loss)
            .all(f32::is_finite));
    }
}
