//! Training really learns: with a fixed seed, each algorithm's final episodes on Four Rooms
//! are far shorter than a uniformly random policy's. Deterministic (one-threaded runtime,
//! seeded generators), so it cannot pass or fail by chance; it fails when learning breaks.

use hec::embedded::{self, RunOptions};
use hec_core::config::{AlgoName, Config};
use hec_core::env::{Env, FourRooms, FourRoomsConfig};
use rand::{Rng, SeedableRng};

/// Mean steps per episode of the uniformly random policy.
fn random_policy_steps(episodes: usize, seed: u64) -> f64 {
    let mut env = FourRooms::new(FourRoomsConfig::default(), seed);
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut obs = vec![0.0; 104];
    let mut total = 0usize;
    for _ in 0..episodes {
        env.reset(None, &mut obs);
        loop {
            total += 1;
            let o = env.step(&[rng.gen_range(0..4) as f32], &mut obs);
            if o.terminal || o.truncated {
                break;
            }
        }
    }
    total as f64 / episodes as f64
}

fn final_steps(algo: AlgoName, episodes: usize, last: usize) -> f64 {
    let mut cfg = Config::load(Some(algo), None).expect("defaults");
    cfg.seed = 1;
    cfg.train.episodes = episodes;
    let res = embedded::run(&cfg, &RunOptions::default()).expect("run");
    assert_eq!(res.episodes.len(), episodes);
    let tail = &res.episodes[episodes - last..];
    tail.iter().map(|e| e.steps as f64).sum::<f64>() / last as f64
}

#[test]
fn every_algorithm_beats_the_random_policy_by_far() {
    let random = random_policy_steps(300, 9);
    assert!(
        random > 150.0,
        "random policy takes {random} steps on average"
    );
    for (algo, episodes) in [
        (AlgoName::Optionem, 100),
        (AlgoName::Ac, 150),
        (AlgoName::Oc, 150),
        (AlgoName::Moc, 150),
    ] {
        let trained = final_steps(algo, episodes, 30);
        assert!(
            trained < 0.25 * random,
            "{algo}: {trained:.1} steps per episode over the last 30 of {episodes}, random {random:.1}"
        );
    }
}

/// Mean return over the last `last` episodes of `algo` on the point U-maze (dense reward,
/// 200-step episodes, small nets), or of the uniformly random policy when `random` (every
/// step a warm-up step).
fn maze_return(algo: AlgoName, episodes: usize, last: usize, random: bool) -> f64 {
    let mut cfg = Config::load_for(Some(algo), Some("point-umaze"), None).expect("defaults");
    cfg.seed = 3;
    cfg.env.point_maze.max_steps = 200;
    cfg.algo.hidden = vec![64, 64];
    cfg.algo.batch_size = 64;
    cfg.train.episodes = episodes;
    cfg.train.memory_capacity = 20_000;
    cfg.train.learning_starts = if random { usize::MAX } else { 1000 };
    let res = embedded::run(&cfg, &RunOptions::default()).expect("run");
    assert_eq!(res.episodes.len(), episodes);
    let tail = &res.episodes[episodes - last..];
    tail.iter().map(|e| e.ret as f64).sum::<f64>() / last as f64
}

#[test]
fn continuous_algorithms_beat_the_random_policy_on_the_point_maze() {
    let random = maze_return(AlgoName::Td3, 30, 10, true);
    assert!(random < -300.0, "random return {random}");
    for algo in [AlgoName::Optionem, AlgoName::Gem, AlgoName::Td3] {
        let started = std::time::Instant::now();
        let trained = maze_return(algo, 30, 10, false);
        eprintln!(
            "{algo}: mean return over the last 10 of 30 episodes {trained:.1}, random {random:.1} ({:.1} s)",
            started.elapsed().as_secs_f64()
        );
        assert!(
            trained > random + 60.0,
            "{algo}: {trained:.1} over the last 10 episodes, random {random:.1}"
        );
    }
}
