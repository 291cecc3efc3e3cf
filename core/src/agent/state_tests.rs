//! A learner restored from another's [`LearnerState`] continues the same run: the same
//! updates give bit-identical nets, targets, optimiser moments and step counts, for every
//! algorithm, through a JSON round trip of the state.

use super::{build_learner, DataNeed, Learner};
use crate::config::{AlgoName, Config};
use crate::env::{self, ActionSpace, EnvSpec};
use crate::trajectory::{all_options, Batch, OPTION_START, SWITCHED, TERMINAL};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn setup(algo: AlgoName, env_name: &str) -> (Config, EnvSpec) {
    let mut cfg = Config::defaults_for_env(algo, env_name);
    // The window of newest transitions that `termination_data = "recent"` trains the
    // terminations on is not part of the state (it refills from the next arrivals after a
    // restore), so bit-identical continuation holds for terminations on sampled batches.
    cfg.algo.termination_data = crate::config::TerminationData::Sampled;
    cfg.algo.hidden = vec![16, 16];
    cfg.algo.batch_size = 8;
    let spec = env::make(&cfg.env, 0).unwrap().spec();
    (cfg, spec)
}

fn data(need: DataNeed, spec: &EnvSpec, k: usize, seed: u64) -> Vec<Batch> {
    let (n, count) = match need {
        DataNeed::Sampled { batch, batches, .. } => (batch, batches),
        DataNeed::Recent => (16, 1),
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..count)
        .map(|_| {
            let mut b = Batch {
                obs_dim: spec.obs_dim,
                action_dim: spec.actions.dim(),
                ..Batch::default()
            };
            for j in 0..n {
                for _ in 0..spec.obs_dim {
                    b.obs.push(rng.gen_range(-1.0..1.0));
                    b.next_obs.push(rng.gen_range(-1.0..1.0));
                }
                match &spec.actions {
                    ActionSpace::Discrete(a) => b.actions.push(rng.gen_range(0..*a) as f32),
                    ActionSpace::Continuous { low, high } => {
                        for (l, h) in low.iter().zip(high) {
                            b.actions.push(rng.gen_range(*l..*h));
                        }
                    }
                }
                b.rewards.push(rng.gen_range(-1.0..1.0));
                b.options.push((j % k) as u32);
                b.next_options.push(((j + 1) % k) as u32);
                b.next_masks.push(all_options(k));
                b.flags.push(match j % 5 {
                    0 => OPTION_START,
                    1 => SWITCHED,
                    4 if j + 1 == n => TERMINAL,
                    _ => 0,
                });
                b.r1.push(rng.gen_range(-2.0..2.0));
                b.r2.push(rng.gen_range(-2.0..2.0));
                b.planned_with.push(1);
            }
            b
        })
        .collect()
}

fn steps(l: &mut dyn Learner, spec: &EnvSpec, k: usize, from: u64, n: u64) {
    for i in from..from + n {
        let d = data(l.need(), spec, k, i);
        l.update(&d);
    }
}

#[test]
fn a_restored_learner_continues_the_same_run() {
    for (algo, env_name) in [
        (AlgoName::Optionem, "four-rooms"),
        (AlgoName::Oc, "four-rooms"),
        (AlgoName::Moc, "four-rooms"),
        (AlgoName::Ac, "four-rooms"),
        (AlgoName::Optionem, "point-umaze"),
        (AlgoName::Oc, "point-umaze"),
        (AlgoName::Gem, "point-umaze"),
        (AlgoName::Td3, "point-umaze"),
    ] {
        let (cfg, spec) = setup(algo, env_name);
        let k = cfg.num_options();
        let mut a = build_learner(&cfg, &spec, 1).unwrap();
        // Past every timescale's period, so that optimiser moments and targets have moved.
        steps(a.as_mut(), &spec, k, 0, 45);
        let saved = serde_json::to_string(&a.state()).unwrap();
        let mut b = build_learner(&cfg, &spec, 99).unwrap();
        assert_ne!(a.acting_params().nets, b.acting_params().nets);
        b.restore(&serde_json::from_str(&saved).unwrap()).unwrap();
        assert_eq!(b.steps(), a.steps());
        assert_eq!(
            b.acting_params(),
            a.acting_params(),
            "{algo:?} on {env_name}"
        );
        steps(a.as_mut(), &spec, k, 45, 23);
        steps(b.as_mut(), &spec, k, 45, 23);
        let (sa, sb) = (a.state(), b.state());
        assert_eq!(sa.steps, sb.steps);
        assert_eq!(
            sa.nets, sb.nets,
            "{algo:?} on {env_name}: nets and Adam after restore"
        );
        assert_eq!(a.target_params(), b.target_params());
        assert_eq!(
            serde_json::to_string(&sa.rng).unwrap(),
            serde_json::to_string(&sb.rng).unwrap()
        );
    }
}

#[test]
fn a_state_of_another_learner_is_refused_and_changes_nothing() {
    let (cfg, spec) = setup(AlgoName::Optionem, "four-rooms");
    let (oc_cfg, _) = setup(AlgoName::Oc, "four-rooms");
    let mut a = build_learner(&cfg, &spec, 1).unwrap();
    let before = a.state();
    let oc = build_learner(&oc_cfg, &spec, 1).unwrap();
    assert!(a.restore(&oc.state()).is_err());
    // Same algorithm, other widths.
    let mut wide = cfg.clone();
    wide.algo.hidden = vec![32, 16];
    let w = build_learner(&wide, &spec, 1).unwrap();
    assert!(a.restore(&w.state()).is_err());
    // A truncated net.
    let mut cut = before.clone();
    cut.nets[3].target.pop();
    assert!(a.restore(&cut).is_err());
    assert_eq!(a.state().nets, before.nets);
    assert_eq!(a.steps(), before.steps);
}
