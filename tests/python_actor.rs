//! The Python actor package (actor/python, `hec_gym`) against the Rust code: the same actions
//! for the same parameters and inputs, its generated gRPC code matching proto/hec.proto, and a
//! Gymnasium environment trained by the Rust memory server and learner through it.
//!
//! The Python interpreter is `$HEC_PYTHON`, else `.venv/bin/python` in the repository
//! (`scripts/python-env.sh` makes it: numpy, grpcio, gymnasium, hec_gym).

mod common;

use common::{free_port, spawn_logged};
use hec_core::agent::continuous::ContinuousPolicy;
use hec_core::agent::{self, DiscretePolicy, Policy};
use hec_core::config::{AlgoName, Config};
use hec_core::env::ActionSpace;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The interpreter with hec_gym installed; a clear failure when there is none.
fn python() -> PathBuf {
    let p = std::env::var_os("HEC_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo().join(".venv/bin/python"));
    let ok = Command::new(&p)
        .args(["-c", "import hec_gym.actor, gymnasium, grpc, numpy"])
        .stderr(Stdio::inherit())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "no Python with hec_gym at {} (run scripts/python-env.sh, or set HEC_PYTHON)",
        p.display()
    );
    p
}

/// `python -m module args...`: its standard output, once it has succeeded (its standard error
/// is the failure's message).
fn run_module(py: &Path, module: &str, args: &[&str]) -> Vec<u8> {
    let out = Command::new(py)
        .args(["-m", module])
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "python -m {module} {} failed: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

fn tempdir(name: &str) -> PathBuf {
    common::tempdir("py", name)
}

/// The `[env]` TOML of an external environment with this action space.
fn gym_toml(obs_dim: usize, actions: &ActionSpace, extra: &str) -> String {
    let space = match actions {
        ActionSpace::Discrete(n) => format!("actions = {n}"),
        ActionSpace::Continuous { low, high } => format!("low = {low:?}\nhigh = {high:?}"),
    };
    format!("{extra}\n[env]\nname = \"gym:Parity-v0\"\n[env.gym]\nobs_dim = {obs_dim}\n{space}\nmax_steps = 100\n")
}

struct Case {
    name: &'static str,
    algo: AlgoName,
    obs_dim: usize,
    actions: ActionSpace,
    extra: &'static str,
}

/// What the Rust policy computes, in the shape hec_gym.parity prints.
fn rust_side(case: &Case, cfg: &Config, params: &agent::ParamSet, obs: &[Vec<f32>]) -> Value {
    let k = cfg.num_options();
    let mut option_values = vec![];
    let mut greedy = vec![];
    let mut per_option = vec![];
    let mut termination = vec![];
    match &case.actions {
        ActionSpace::Discrete(n) => {
            let mut p = DiscretePolicy::new(cfg, case.obs_dim, *n, None);
            p.load(params).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            for o in obs {
                option_values.push(json!(p.option_values(o)));
                greedy.push(json!(p.choose_option(o, &mut rng)));
                per_option.push(json!((0..k as u32)
                    .map(|w| p.action_probs(o, w))
                    .collect::<Vec<_>>()));
                termination.push(json!(p.termination_prob(o, 0).map(|_| (0..k as u32)
                    .map(|w| p.termination_prob(o, w).unwrap())
                    .collect::<Vec<_>>())));
            }
        }
        space @ ActionSpace::Continuous { .. } => {
            let mut p = ContinuousPolicy::new(cfg, case.obs_dim, space).unwrap();
            p.load(params).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            for o in obs {
                option_values.push(json!(p.option_values(o)));
                greedy.push(json!(p.choose_option(o, &mut rng)));
                per_option.push(json!((0..k as u32)
                    .map(|w| {
                        let mut a = vec![0.0; space.dim()];
                        p.greedy(o, w, &mut a);
                        a
                    })
                    .collect::<Vec<_>>()));
                termination.push(json!(p.termination_prob(o, 0).map(|_| (0..k as u32)
                    .map(|w| p.termination_prob(o, w).unwrap())
                    .collect::<Vec<_>>())));
            }
        }
    }
    json!({"option_values": option_values, "greedy_option": greedy, "per_option": per_option, "termination": termination})
}

fn close(a: &Value, b: &Value, tol: f64, path: &str, greedy_gap_ok: &mut dyn FnMut(&str) -> bool) {
    match (a, b) {
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{path}: lengths differ");
            for (i, (p, q)) in x.iter().zip(y).enumerate() {
                close(p, q, tol, &format!("{path}[{i}]"), greedy_gap_ok);
            }
        }
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            let ok = (x - y).abs() <= tol * (1.0 + x.abs().max(y.abs()));
            assert!(ok || greedy_gap_ok(path), "{path}: Rust {x} vs Python {y}");
        }
        (Value::Null, Value::Null) => {}
        _ => panic!("{path}: Rust {a} vs Python {b}"),
    }
}

#[test]
fn rust_and_python_act_alike_for_the_same_parameters_and_inputs() {
    let py = python();
    let box8 = ActionSpace::Continuous {
        low: vec![-1.0, -2.0, 0.0, -0.5, -1.0, -3.0, 1.0, -1.0],
        high: vec![1.0, 2.0, 5.0, 0.5, 1.0, -1.0, 2.0, 1.0],
    };
    let cases = [
        Case {
            name: "optionem-discrete",
            algo: AlgoName::Optionem,
            obs_dim: 4,
            actions: ActionSpace::Discrete(3),
            extra: "[algo]\nhidden = [16, 8]\ntemperature = 0.7\noption_epsilon = 0.0",
        },
        Case {
            name: "optionem-discrete-ln",
            algo: AlgoName::Optionem,
            obs_dim: 6,
            actions: ActionSpace::Discrete(2),
            extra: "[algo]\nhidden = [12]\nlayer_norm = true\noption_epsilon = 0.0\noptions = 8",
        },
        Case {
            name: "oc-discrete",
            algo: AlgoName::Oc,
            obs_dim: 5,
            actions: ActionSpace::Discrete(4),
            extra: "[algo]\nhidden = [10, 10]\noption_epsilon = 0.0\noptions = 2",
        },
        Case {
            name: "ac-discrete",
            algo: AlgoName::Ac,
            obs_dim: 4,
            actions: ActionSpace::Discrete(2),
            extra: "[algo]\nhidden = [8]",
        },
        Case {
            name: "optionem-ant",
            algo: AlgoName::Optionem,
            obs_dim: 31,
            actions: box8.clone(),
            extra: "[algo]\nhidden = [32, 16]\noption_epsilon = 0.0",
        },
        Case {
            name: "oc-continuous",
            algo: AlgoName::Oc,
            obs_dim: 7,
            actions: ActionSpace::Continuous {
                low: vec![-1.0, -0.25],
                high: vec![1.0, 0.25],
            },
            extra: "[algo]\nhidden = [16]\noption_epsilon = 0.0\noptions = 2",
        },
        Case {
            name: "td3",
            algo: AlgoName::Td3,
            obs_dim: 31,
            actions: box8.clone(),
            extra: "[algo]\nhidden = [24, 24]",
        },
        Case {
            name: "gem",
            algo: AlgoName::Gem,
            obs_dim: 31,
            actions: box8,
            extra: "[algo]\nhidden = [24, 24]",
        },
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut fixture = vec![];
    let mut expected = vec![];
    for case in &cases {
        let text = gym_toml(case.obs_dim, &case.actions, case.extra);
        let cfg = Config::load_for(Some(case.algo), None, Some(&text)).unwrap();
        let spec = hec_core::env::spec(&cfg.env).unwrap();
        let learner = agent::build_learner(&cfg, &spec, 3).unwrap();
        let mut params = learner.acting_params();
        params.version = 41;
        // Away from the initialisation, so LayerNorm's γ and β and every bias matter.
        for net in &mut params.nets {
            for p in &mut net.params {
                *p += 0.3 * (rng.gen::<f32>() - 0.5);
            }
        }
        let obs: Vec<Vec<f32>> = (0..25)
            .map(|_| {
                (0..case.obs_dim)
                    .map(|_| 4.0 * (rng.gen::<f32>() - 0.5))
                    .collect()
            })
            .collect();
        expected.push(rust_side(case, &cfg, &params, &obs));
        let nets: serde_json::Map<String, Value> = params
            .nets
            .iter()
            .map(|n| (n.name.clone(), json!(n.params)))
            .collect();
        let shape = match &case.actions {
            ActionSpace::Discrete(n) => json!({"obs_dim": case.obs_dim, "actions": n}),
            ActionSpace::Continuous { low, high } => {
                json!({"obs_dim": case.obs_dim, "low": low, "high": high})
            }
        };
        fixture.push(json!({
            "name": case.name,
            "config_toml": toml::to_string(&cfg).unwrap(),
            "shape": shape,
            "version": params.version,
            "params": nets,
            "obs": obs,
        }));
    }
    let dir = tempdir("parity");
    let path = dir.join("fixture.json");
    std::fs::write(
        &path,
        serde_json::to_vec(&json!({"cases": fixture})).unwrap(),
    )
    .unwrap();
    let out = run_module(&py, "hec_gym.parity", &[path.to_str().unwrap()]);
    let got: Value = serde_json::from_slice(&out).unwrap();
    let got = got["cases"].as_array().unwrap();
    assert_eq!(got.len(), cases.len());
    for ((case, want), have) in cases.iter().zip(&expected).zip(got) {
        assert_eq!(have["name"], case.name);
        for key in ["option_values", "per_option", "termination"] {
            close(
                &want[key],
                &have[key],
                1e-4,
                &format!("{}.{key}", case.name),
                &mut |_| false,
            );
        }
        // The greedy option may differ only where two option values tie to float tolerance.
        let values = &want["option_values"];
        for (i, (w, h)) in want["greedy_option"]
            .as_array()
            .unwrap()
            .iter()
            .zip(have["greedy_option"].as_array().unwrap())
            .enumerate()
        {
            if w != h {
                let v = &values[i];
                let a = v[w.as_u64().unwrap() as usize].as_f64().unwrap();
                let b = v[h.as_u64().unwrap() as usize].as_f64().unwrap();
                assert!(
                    (a - b).abs() < 1e-4,
                    "{}: observation {i}: Rust picks option {w}, Python {h}",
                    case.name
                );
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn checked_in_grpc_code_matches_the_proto() {
    let py = python();
    let has_tools = Command::new(&py)
        .args(["-c", "import grpc_tools"])
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        has_tools,
        "grpcio-tools is missing (pip install actor/python[dev])"
    );
    let out = Command::new(&py)
        .args(["-m", "hec_gym._generate", "--check", "--proto"])
        .arg(repo().join("proto/hec.proto"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The resolved configuration of OptionEM on CartPole-v1 (300 warm-up steps), in `dir`.
fn cartpole_config(py: &Path, dir: &Path) -> String {
    let spec = String::from_utf8(run_module(py, "hec_gym.cli", &["spec", "CartPole-v1"])).unwrap();
    assert!(
        spec.contains("obs_dim = 4") && spec.contains("actions = 2"),
        "{spec}"
    );
    let partial = dir.join("partial.toml");
    std::fs::write(
        &partial,
        format!("[train]\nlearning_starts = 300\n\n{spec}"),
    )
    .unwrap();
    let resolved = Command::new(env!("CARGO_BIN_EXE_hec"))
        .args([
            "config",
            "--algo",
            "optionem",
            "--config",
            partial.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        resolved.status.success(),
        "{}",
        String::from_utf8_lossy(&resolved.stderr)
    );
    let config = dir.join("resolved.toml");
    std::fs::write(&config, &resolved.stdout).unwrap();
    config.to_str().unwrap().to_string()
}

fn wait_serving(addr: &str, tls: &[&str]) {
    let deadline = Instant::now() + Duration::from_secs(60);
    while !Command::new(env!("CARGO_BIN_EXE_hec"))
        .args(["health", "--addr", addr, "--timeout", "1"])
        .args(tls)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .unwrap()
        .success()
    {
        assert!(Instant::now() < deadline, "nothing serving on {addr}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// Memory server and learner (Rust) and a Python actor on CartPole: trajectories arrive,
/// parameters reach the actor, the memory holds every step the actor took.
#[test]
fn a_python_actor_trains_cartpole_with_the_rust_memory_and_learner() {
    let py = python();
    let dir = tempdir("cartpole");
    let config = cartpole_config(&py, &dir);
    let config = config.as_str();

    let (mp, lp) = (free_port(), free_port());
    let mem = format!("127.0.0.1:{mp}");
    let par = format!("127.0.0.1:{lp}");
    let _memory = spawn_logged(
        &["memory-server", "--listen", &mem, "--config", config],
        Some(&dir.join("memory.log")),
    );
    let _learner = spawn_logged(
        &[
            "learner",
            "--memory",
            &format!("http://{mem}"),
            "--listen",
            &par,
            "--config",
            config,
        ],
        Some(&dir.join("learner.log")),
    );
    for addr in [&mem, &par] {
        wait_serving(&format!("http://{addr}"), &[]);
    }
    let episodes = dir.join("episodes.jsonl");
    let out = run_module(
        &py,
        "hec_gym.cli",
        &[
            "actor",
            "--env",
            "CartPole-v1",
            "--config",
            config,
            "--memory",
            &mem,
            "--params",
            &par,
            // No --id: the memory server hands one out.
            "--seed",
            "7",
            "--episodes",
            "60",
            "--episodes-jsonl",
            episodes.to_str().unwrap(),
        ],
    );
    let summary: Value = serde_json::from_slice(out.trim_ascii()).unwrap();
    let steps = summary["steps"].as_u64().unwrap();
    assert_eq!(summary["episodes"], 60);
    assert_eq!(summary["rejected_chunks"], 0);
    assert!(summary["acked_chunks"].as_u64().unwrap() > 0);
    assert!(
        summary["params_received"].as_u64().unwrap() > 0,
        "{summary}"
    );
    assert!(
        summary["final_version"].as_u64().unwrap() > 0,
        "parameters reached the actor: {summary}"
    );

    // Every step the actor took is in the memory, in trajectories of the id it was given.
    let actor = summary["actor"].as_u64().unwrap();
    assert!((1..1 << 24).contains(&actor), "{summary}");
    let stats = run_module(&py, "hec_gym.cli", &["query", "stats", "--memory", &mem]);
    let stats: Value = serde_json::from_slice(stats.trim_ascii()).unwrap();
    let size: u64 = stats["size"]
        .as_str()
        .map(|s| s.parse().unwrap())
        .or(stats["size"].as_u64())
        .unwrap();
    assert_eq!(size, steps, "memory holds every step: {stats}");
    let top = Command::new(&py)
        .args([
            "-m",
            "hec_gym.cli",
            "query",
            "topk",
            "--k",
            "3",
            "--memory",
            &mem,
        ])
        .output()
        .unwrap();
    let top = String::from_utf8(top.stdout).unwrap();
    let first: Value = serde_json::from_str(top.lines().next().expect("a top trajectory")).unwrap();
    let id = first["id"].as_u64().expect("the id as a JSON number");
    assert_eq!(id >> 40, actor, "trajectory ids carry the actor id");
    // Episodes acted on by later parameter versions, reported per episode.
    let lines = std::fs::read_to_string(&episodes).unwrap();
    let versions: Vec<u64> = lines
        .lines()
        .map(|l| {
            serde_json::from_str::<Value>(l).unwrap()["version"]
                .as_u64()
                .unwrap()
        })
        .collect();
    assert_eq!(versions.len(), 60);
    assert!(
        versions.windows(2).all(|w| w[0] <= w[1]),
        "versions never go back"
    );
    assert!(versions.last().unwrap() > &0);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The same stack with a write token and TLS on both servers: the Python actor trains through
/// them with --token-file and --tls-ca; a query without the token is refused by name.
#[test]
fn a_python_actor_speaks_tls_with_a_token() {
    let py = python();
    let dir = tempdir("tls");
    let config = cartpole_config(&py, &dir);
    let certs = repo().join("memory-server/tests/certs");
    let (cert, key, ca) = (
        certs.join("server.pem"),
        certs.join("server.key"),
        certs.join("ca.pem"),
    );
    let (cert, key, ca) = (
        cert.to_str().unwrap(),
        key.to_str().unwrap(),
        ca.to_str().unwrap(),
    );
    let token = dir.join("token");
    std::fs::write(&token, "python-actor-test-token\n").unwrap();
    let token = token.to_str().unwrap();
    let (mp, lp) = (free_port(), free_port());
    let (mem, par) = (format!("127.0.0.1:{mp}"), format!("127.0.0.1:{lp}"));
    let tls = ["--token-file", token, "--tls-cert", cert, "--tls-key", key];
    let health_tls = ["--tls-ca", ca, "--tls-domain", "localhost"];
    let _memory = spawn_logged(
        &[
            &["memory-server", "--listen", &mem, "--config", &config][..],
            &tls,
        ]
        .concat(),
        Some(&dir.join("memory.log")),
    );
    wait_serving(&format!("https://{mem}"), &health_tls);
    let memory_url = format!("https://{mem}");
    let _learner = spawn_logged(
        &[
            &[
                "learner",
                "--memory",
                &memory_url,
                "--listen",
                &par,
                "--config",
                &config,
                "--tls-ca",
                ca,
            ][..],
            &tls,
        ]
        .concat(),
        Some(&dir.join("learner.log")),
    );
    wait_serving(&format!("https://{par}"), &health_tls);
    let params_url = format!("https://{par}");
    let out = run_module(
        &py,
        "hec_gym.cli",
        &[
            "actor",
            "--env",
            "CartPole-v1",
            "--config",
            &config,
            "--memory",
            &memory_url,
            "--params",
            &params_url,
            "--token-file",
            token,
            "--tls-ca",
            ca,
            "--episodes",
            "30",
        ],
    );
    let summary: Value = serde_json::from_slice(out.trim_ascii()).unwrap();
    assert!(summary["acked_chunks"].as_u64().unwrap() > 0, "{summary}");
    assert!(summary["final_version"].as_u64().unwrap() > 0, "{summary}");
    let refused = Command::new(&py)
        .args([
            "-m",
            "hec_gym.cli",
            "query",
            "stats",
            "--memory",
            &mem,
            "--tls-ca",
            ca,
        ])
        .output()
        .unwrap();
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(err.contains("UNAUTHENTICATED"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// CI's Atari run: one short game of Pong per variant through a real memory server, learner
/// and vectorised Python actor (`hec experiment atari-timing`), and the results it writes.
#[test]
fn an_atari_game_trains_through_the_memory_server_and_learner() {
    let py = python();
    let ale = Command::new(&py)
        .args(["-c", "import ale_py"])
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ale,
        "no ale-py in {} (scripts/python-env.sh --atari)",
        py.display()
    );
    let dir = tempdir("atari");
    let json_path = dir.join("atari-timing.json");
    let out = Command::new(env!("CARGO_BIN_EXE_hec"))
        .args(["experiment", "atari-timing", "--games", "Pong"])
        .args([
            "--steps",
            "600",
            "--num-envs",
            "2",
            "--max-game-steps",
            "250",
        ])
        .args(["--random-games", "1"])
        .arg("--json")
        .arg(&json_path)
        .arg("--out")
        .arg(dir.join("runs"))
        .arg("--python")
        .arg(&py)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "hec experiment atari-timing failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(&json_path).unwrap()).unwrap();
    let pong = &doc["games"]["Pong"];
    assert_eq!(pong["gym_id"], "ALE/Pong-v5");
    for (label, k) in [("gem", 1), ("optionem", 4)] {
        let v = &pong[label];
        assert_eq!(v["options"], k, "{v}");
        assert!(v["steps"].as_u64().unwrap() >= 600, "{v}");
        // Learning from step 300: the learner updated and the memory re-planned.
        assert!(v["learner_updates"].as_u64().unwrap() > 0, "{v}");
        // Two copies of 300 steps with games cut at 250: each finished a game.
        assert!(v["games"].as_u64().unwrap() >= 2, "{v}");
        let score = v["final_score"].as_f64().unwrap();
        assert!((-21.0..=21.0).contains(&score), "{v}");
        let split = v["split_per_1k_steps"].as_object().unwrap();
        for part in ["acting", "transport", "storing", "replanning", "updating"] {
            let x = split[part].as_f64().unwrap();
            assert!(x >= 0.0 && x.is_finite(), "{part}: {v}");
        }
        assert!(split["acting"].as_f64().unwrap() > 0.0, "{v}");
        assert!(split["storing"].as_f64().unwrap() > 0.0, "{v}");
        assert!(split["updating"].as_f64().unwrap() > 0.0, "{v}");
    }
    let ratio = pong["time_ratio"].as_f64().unwrap();
    let expected = pong["optionem_seconds_per_1k_steps"].as_f64().unwrap()
        / pong["gem_seconds_per_1k_steps"].as_f64().unwrap();
    assert!((ratio - expected).abs() < 1e-9, "{pong}");
    assert_eq!(doc["median_time_ratio"], pong["time_ratio"]);
    assert!(doc["random_score"].is_null() && pong["random_score"].as_f64().is_some());
    let md = std::fs::read_to_string(json_path.with_extension("md")).unwrap();
    assert!(md.contains("| Pong |"), "{md}");
}

/// Reads a TensorBoard log directory with TensorBoard's own reader (its `EventAccumulator`):
/// `{tag: [[step, value], ...]}`.
const READ_TENSORBOARD: &str = r#"
import json, sys
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
acc = EventAccumulator(sys.argv[1], size_guidance={"scalars": 0})
acc.Reload()
print(json.dumps({t: [[e.step, e.value] for e in acc.Scalars(t)] for t in acc.Tags()["scalars"]}))
"#;

#[test]
fn tensorboard_reads_every_scalar_of_a_short_train_with_the_values_of_metrics_csv() {
    let py = python();
    let dir = std::env::temp_dir().join(format!("hec-tb-train-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = Command::new(env!("CARGO_BIN_EXE_hec"))
        .args(["train", "--env", "four-rooms", "--algo", "optionem"])
        .args(["--episodes", "25", "--no-progress", "--out"])
        .arg(&dir)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let read = Command::new(&py)
        .args(["-c", READ_TENSORBOARD])
        .arg(dir.join("tensorboard"))
        .output()
        .unwrap();
    assert!(
        read.status.success(),
        "reading with TensorBoard: {}",
        String::from_utf8_lossy(&read.stderr)
    );
    let board: Value = serde_json::from_slice(&read.stdout).unwrap();
    let series = |tag: &str| -> Vec<(u64, f64)> {
        board[tag]
            .as_array()
            .unwrap_or_else(|| panic!("no {tag} in {board}"))
            .iter()
            .map(|p| (p[0].as_u64().unwrap(), p[1].as_f64().unwrap()))
            .collect()
    };
    // metrics.csv: episode,steps,return,solved,version,switches,option<o>_steps...
    let csv = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let rows: Vec<Vec<f64>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|f| f.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 25);
    let mut at = 0u64;
    let steps: Vec<u64> = rows
        .iter()
        .map(|r| {
            at += r[1] as u64;
            at
        })
        .collect();
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-5 * b.abs().max(1.0);
    let check = |tag: &str, want: &dyn Fn(&[f64]) -> f64| {
        let got = series(tag);
        assert_eq!(got.len(), rows.len(), "{tag}: one value per episode");
        for ((g, r), s) in got.iter().zip(&rows).zip(&steps) {
            assert_eq!(g.0, *s, "{tag}: logged at the run's step count");
            assert!(close(g.1, want(r)), "{tag} at {s}: {} vs {}", g.1, want(r));
        }
    };
    check("episode/return", &|r| r[2]);
    check("episode/length", &|r| r[1]);
    check("episode/success", &|r| r[3]);
    check("params/version", &|r| r[4]);
    check("options/switch_rate", &|r| r[5] / r[1]);
    for o in 0..4 {
        check(&format!("options/share_{o}"), &|r| r[6 + o] / r[1]);
    }
    // Steps increase along every series; the run's summary closes them.
    for (tag, points) in board.as_object().unwrap() {
        let points = points.as_array().unwrap();
        assert!(
            points
                .windows(2)
                .all(|w| w[0][0].as_u64() <= w[1][0].as_u64()),
            "{tag}: steps out of order"
        );
    }
    // The value loss is the `loss/value` series; the run's summary adds no one-point copy of it.
    assert!(board.get("learner/recent_value_loss").is_none(), "{board}");
    for tag in [
        "memory/size",
        "memory/replans",
        "memory/replan_seconds",
        "learner/steps",
        "learner/version",
        "learner/updates_per_s",
        "loss/value",
        "loss/policy",
        "loss/termination",
        "actors/lag",
    ] {
        let s = series(tag);
        assert!(!s.is_empty(), "{tag}");
        assert!(s.iter().all(|p| p.1.is_finite()), "{tag}: {s:?}");
    }
    // The learner's figures come with every episode; the actor's lag is the learner's version
    // then minus the version the episode was acted with.
    let (lag, learner_version) = (series("actors/lag"), series("learner/version"));
    assert_eq!(lag.len(), rows.len());
    for ((l, v), r) in lag.iter().zip(&learner_version).zip(&rows) {
        assert_eq!(l.0, v.0);
        assert!(
            close(l.1, v.1 - r[4]),
            "lag {} at {}: version {} acted {}",
            l.1,
            l.0,
            v.1,
            r[4]
        );
    }
    assert!(
        learner_version.windows(2).all(|w| w[0].1 <= w[1].1),
        "the learner's version never goes back"
    );
    assert_eq!(
        series("learner/steps").last().unwrap().0,
        *steps.last().unwrap()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
