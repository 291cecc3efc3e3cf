//! End-to-end tests of the `hec` binary: real processes, real files.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn hec(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_hec"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("hec runs")
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hec-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn is_png(path: &Path) -> bool {
    std::fs::read(path).is_ok_and(|b| b.starts_with(&[0x89, b'P', b'N', b'G']))
}

#[test]
fn train_writes_metrics_and_checkpoint_for_every_algorithm() {
    for algo in ["optionem", "oc", "moc", "ac"] {
        let dir = scratch(&format!("train-{algo}"));
        let out = dir.to_str().expect("utf-8 path");
        let o = hec(&[
            "train",
            "--env",
            "four-rooms",
            "--algo",
            algo,
            "--episodes",
            "4",
            "--seed",
            "3",
            "--no-progress",
            "--out",
            out,
        ]);
        assert!(o.status.success(), "{algo}: {}", stderr(&o));
        let csv = std::fs::read_to_string(dir.join("metrics.csv")).expect("metrics.csv");
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 5, "{algo}: header + 4 episodes\n{csv}");
        assert!(lines[0].starts_with("episode,steps,return,solved,version,switches,option0_steps"));
        for (i, line) in lines[1..].iter().enumerate() {
            let cols: Vec<&str> = line.split(',').collect();
            assert_eq!(cols[0], i.to_string());
            let steps: usize = cols[1].parse().expect("steps");
            assert!((1..=1000).contains(&steps));
            let counts: Vec<usize> = cols[6..]
                .iter()
                .map(|c| c.parse::<usize>().expect("count"))
                .collect();
            // K step counts, then K segment counts.
            let k = counts.len() / 2;
            let per_option: usize = counts[..k].iter().sum();
            assert_eq!(per_option, steps, "option steps add up to the episode");
            let switches: usize = cols[5].parse().expect("switches");
            let segments: usize = counts[k..].iter().sum();
            // One segment per option start; a termination on a truncated last step starts none.
            assert!(
                segments == switches + 1 || segments == switches,
                "{segments} segments, {switches} switches"
            );
            for o in 0..k {
                assert!(
                    counts[k + o] <= counts[o],
                    "a segment has at least one step"
                );
            }
        }
        let ckpt: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join("checkpoint.json")).expect("checkpoint"),
        )
        .expect("json");
        assert_eq!(ckpt["algo"], algo);
        assert!(!ckpt["online"]["nets"].as_array().expect("nets").is_empty());
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn the_same_seed_gives_the_same_run() {
    let a = scratch("seed-a");
    let b = scratch("seed-b");
    for d in [&a, &b] {
        let o = hec(&[
            "train",
            "--episodes",
            "3",
            "--seed",
            "11",
            "--no-progress",
            "--out",
            d.to_str().expect("utf-8"),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let ra = std::fs::read_to_string(a.join("metrics.csv")).expect("a");
    let rb = std::fs::read_to_string(b.join("metrics.csv")).expect("b");
    assert_eq!(ra, rb);
}

#[test]
fn a_run_again_into_the_same_out_replaces_the_earlier_one_in_csv_and_tensorboard() {
    let d = scratch("rerun");
    let out = d.to_str().expect("utf-8");
    let board = d.join("tensorboard");
    // Something of the user's beside the events stays.
    std::fs::create_dir_all(&board).unwrap();
    std::fs::write(board.join("notes.txt"), "mine").unwrap();
    let events = || -> Vec<PathBuf> {
        std::fs::read_dir(&board)
            .unwrap()
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.to_string_lossy().contains("tfevents"))
            .collect()
    };
    for (run, episodes) in [(0, "4"), (1, "2")] {
        let o = hec(&[
            "train",
            "--episodes",
            episodes,
            "--no-progress",
            "--out",
            out,
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let csv = std::fs::read_to_string(d.join("metrics.csv")).unwrap();
        assert_eq!(
            csv.lines().count(),
            1 + episodes.parse::<usize>().unwrap(),
            "run {run}"
        );
        assert_eq!(events().len(), 1, "run {run}: {:?}", events());
    }
    assert_eq!(
        std::fs::read_to_string(board.join("notes.txt")).unwrap(),
        "mine"
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn fixed_options_train() {
    let dir = scratch("fixed");
    let o = hec(&[
        "train",
        "--fixed-options",
        "--episodes",
        "3",
        "--no-progress",
        "--out",
        dir.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
}

/// Bad configuration stops at start, names the field, and never panics.
#[test]
fn bad_configuration_names_the_field() {
    let dir = scratch("bad");
    let cases: &[(&str, &str)] = &[
        ("[algo]\noptions = 0\n", "algo.options"),
        ("[algo]\nlr_value = -0.5\n", "algo.lr_value"),
        ("[algo]\nlearning_rate = 0.1\n", "learning_rate"),
        ("[train]\nepisodes = 0\n", "train.episodes"),
        ("[env]\nname = \"pong\"\n", "env.name"),
        ("[algo\n", "config"),
    ];
    for (i, (toml, field)) in cases.iter().enumerate() {
        let path = dir.join(format!("bad{i}.toml"));
        std::fs::write(&path, toml).expect("write config");
        let o = hec(&[
            "train",
            "--config",
            path.to_str().expect("utf-8"),
            "--episodes",
            "1",
            "--no-progress",
            "--out",
            dir.to_str().expect("utf-8"),
        ]);
        let err = stderr(&o);
        assert!(!o.status.success(), "{toml} should fail");
        assert!(
            err.contains(field),
            "{toml}: stderr does not name {field}: {err}"
        );
        assert!(!err.contains("panicked"), "{toml}: {err}");
    }
    for (args, field) in [
        (vec!["train", "--env", "pong"], "env.name"),
        (vec!["train", "--algo", "dqn"], "dqn"),
        // Continuous-only algorithms on a discrete environment, and the reverse.
        (vec!["train", "--algo", "td3"], "algo.name"),
        (
            vec!["train", "--env", "point-umaze", "--algo", "ac"],
            "algo.name",
        ),
        (
            vec!["train", "--env", "point-wall", "--fixed-options"],
            "env.fixed_options",
        ),
        (vec!["experiment", "point-maze"], "point-umaze"),
        (
            vec!["train", "--config", "/nonexistent/hec.toml"],
            "/nonexistent/hec.toml",
        ),
    ] {
        let o = hec(&args);
        let err = stderr(&o);
        assert!(!o.status.success());
        assert!(err.contains(field), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn experiment_writes_csvs_plots_and_results() {
    let dir = scratch("experiment");
    let json = dir.join("four-rooms.json");
    for fixed in [false, true] {
        let mut args = vec![
            "experiment",
            "four-rooms",
            "--algos",
            "optionem,moc,oc,ac",
            "--runs",
            "2",
            "--episodes",
            "3",
            "--jobs",
            "2",
            "--out",
            dir.to_str().expect("utf-8"),
            "--json",
            json.to_str().expect("utf-8"),
        ];
        if fixed {
            args.push("--fixed-options");
        }
        let o = hec(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let setting = if fixed { "fixed" } else { "learned" };
        assert!(is_png(&dir.join(format!("four-rooms-{setting}.png"))));
        for algo in ["optionem", "moc", "oc", "ac"] {
            for r in 0..2 {
                assert!(is_png(
                    &dir.join(format!("options-{setting}-{algo}-run{r}.png"))
                ));
                assert!(dir
                    .join(setting)
                    .join(algo)
                    .join(format!("run{r}"))
                    .join("metrics.csv")
                    .exists());
            }
        }
    }
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("json")).expect("parse");
    for setting in ["learned", "fixed"] {
        for algo in ["optionem", "moc", "oc", "ac"] {
            let a = &v[setting]["algos"][algo];
            assert!(
                a["final_mean"].as_f64().expect("final_mean") >= 1.0,
                "{setting}/{algo}: {a}"
            );
            assert!(a["final_sd"].as_f64().expect("final_sd") >= 0.0);
            assert!(a["option_entropy"].as_f64().expect("entropy") >= 0.0);
            assert!(a.get("episodes_to_threshold").is_some());
            for level in ["30", "24", "18"] {
                assert!(a["episodes_to_level"].get(level).is_some(), "{a}");
            }
            let rate = a["switch_rate"].as_f64().expect("switch_rate");
            assert!((0.0..=1.0).contains(&rate));
            assert!(a["mean_option_duration"].as_f64().expect("duration") >= 1.0);
            assert!(a["segment_entropy"].as_f64().expect("segments") >= 0.0);
            let optimum = a["exact_steps_optimal"].as_f64().expect("optimum");
            let acting = a["exact_steps_acting"].as_f64().expect("exact acting");
            let greedy = a["exact_steps_greedy"].as_f64().expect("exact greedy");
            // No policy beats the optimum; none needs more than the cap.
            assert!(optimum > 5.0 && acting >= optimum - 1e-6 && greedy >= optimum - 1e-6);
            assert!(acting <= 1000.0 && greedy <= 1000.0, "{a}");
        }
        assert_eq!(v[setting]["runs"], 2);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn tuning_gives_every_algorithm_the_same_budget_and_records_it() {
    let dir = scratch("tune");
    let json = dir.join("tuning.json");
    let o = hec(&[
        "experiment",
        "four-rooms",
        "--tune",
        "--tune-points",
        "3",
        "--algos",
        "moc,ac",
        "--episodes",
        "2",
        "--jobs",
        "2",
        "--out",
        dir.to_str().expect("utf-8"),
        "--json",
        json.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("json")).expect("parse");
    let mut runs = Vec::new();
    for algo in ["moc", "ac"] {
        let a = &v["learned"]["algos"][algo];
        let points = a["points"].as_array().expect("points");
        assert_eq!(points.len(), 3);
        assert!(points[0]["name"]
            .as_str()
            .expect("name")
            .starts_with("table1 sgd"));
        // Successive halving: 3 points on 2 seeds, 2 on 2 more, 1 on 4 more and 8 more.
        let n: usize = points
            .iter()
            .map(|p| p["scores"].as_array().expect("scores").len())
            .sum();
        runs.push(n);
        let seeds: Vec<u64> = a["rounds"]
            .as_array()
            .expect("rounds")
            .iter()
            .flat_map(|r| {
                r["seeds"]
                    .as_array()
                    .expect("seeds")
                    .iter()
                    .map(|s| s.as_u64().expect("seed"))
            })
            .collect();
        assert!(
            seeds.iter().all(|s| (100..120).contains(s)),
            "tuning seeds only: {seeds:?}"
        );
        assert!(a["winner"]["toml"].is_string());
    }
    assert_eq!(runs, vec![3 * 2 + 2 * 2 + 4 + 8; 2], "the same budget");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn maze_experiment_writes_the_table_plots_and_json() {
    let dir = scratch("maze-experiment");
    let json = dir.join("point-maze.json");
    let config = dir.join("tiny.toml");
    std::fs::write(
        &config,
        "[env.point_maze]\nmax_steps = 60\n[algo]\nhidden = [16]\nbatch_size = 16\n\
         [train]\nlearning_starts = 100\n",
    )
    .expect("config");
    let o = hec(&[
        "experiment",
        "point-wall",
        "--options",
        "2",
        "--runs",
        "2",
        "--episodes",
        "4",
        "--jobs",
        "2",
        "--config",
        config.to_str().expect("utf-8"),
        "--out",
        dir.to_str().expect("utf-8"),
        "--json",
        json.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let table = String::from_utf8_lossy(&o.stdout);
    for row in [
        "| optionem | 2 |",
        "| oc | 2 |",
        "| gem | 1 |",
        "| td3 | 1 |",
    ] {
        assert!(table.contains(row), "{row} missing from {table}");
    }
    for png in [
        "point-wall-returns.png",
        "point-wall-options-optionem-2.png",
    ] {
        let bytes = std::fs::read(dir.join(png)).expect(png);
        assert!(bytes.starts_with(b"\x89PNG"), "{png} is a PNG");
    }
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("json")).expect("parse");
    let wall = &v["point-wall"];
    assert_eq!(wall["runs"], 2);
    assert_eq!(wall["max_steps"], 60);
    for label in ["optionem-2", "oc-2", "gem", "td3"] {
        let r = &wall["variants"][label];
        let ret = r["return_mean"].as_f64().expect("return_mean");
        // 60 steps of at most 0 and at least −(the arena's diagonal / 4) each.
        assert!(ret <= 0.0 && ret > -60.0 * 8.0, "{label}: {r}");
        let success = r["success_mean"].as_f64().expect("success_mean");
        assert!((0.0..=1.0).contains(&success), "{label}: {r}");
        assert!(dir.join(label).join("run1").join("metrics.csv").exists());
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bench_planning_writes_json() {
    let dir = scratch("bench");
    let out = dir.join("planning.json");
    let o = hec(&[
        "bench",
        "planning",
        "--transitions",
        "20000",
        "--traj-len",
        "200",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).expect("json")).expect("parse");
    assert_eq!(v["transitions"], 20000);
    for k in ["linear_per_s", "quadratic_per_s", "ratio"] {
        assert!(v[k].as_f64().expect(k) > 0.0, "{k}");
    }
}

#[test]
fn bench_replan_writes_json() {
    let dir = scratch("bench-replan");
    let out = dir.join("replan.json");
    let o = hec(&[
        "bench",
        "replan",
        "--transitions",
        "5000",
        "--traj-len",
        "100",
        "--hidden",
        "32,32",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).expect("json")).expect("parse");
    assert_eq!(v["transitions"], 5000);
    assert_eq!(v["trajectories"], 50);
    assert!(v["seconds_network"].as_f64().expect("seconds") > 0.0);
    assert!(v["gflops"].as_f64().expect("gflops") > 0.0);
    assert!(v["torch_ratio"].is_null(), "no peer was asked for");
}

#[test]
fn bench_replan_runs_the_peer_it_is_given_and_reports_the_ratio() {
    let dir = scratch("bench-replan-peer");
    let out = dir.join("replan.json");
    // A stand-in for the PyTorch peer: checks the shape it is asked for, answers 2 seconds.
    let peer = dir.join("peer.py");
    std::fs::write(
        &peer,
        "import json, sys\n\
         a = sys.argv[1:]\n\
         assert a[a.index('--transitions') + 1] == '3000', a\n\
         assert a[a.index('--hidden') + 1] == '16,16', a\n\
         print('warming up')\n\
         print(json.dumps({'seconds': 2.0, 'mode': 'eager'}))\n",
    )
    .expect("peer");
    let o = hec(&[
        "bench",
        "replan",
        "--transitions",
        "3000",
        "--traj-len",
        "100",
        "--hidden",
        "16,16",
        "--torch-python",
        "python3",
        "--torch-script",
        peer.to_str().expect("utf-8"),
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).expect("json")).expect("parse");
    let net = v["seconds_network"].as_f64().expect("seconds");
    let ratio = v["torch_ratio"].as_f64().expect("ratio");
    assert!(
        (ratio - 2.0 / net).abs() < 1e-6 * ratio,
        "{ratio} against {net}"
    );
    assert_eq!(v["torch"]["mode"], "eager");
    // Where the machine has AVX2 and FMA, both sides' passes as shares of its FMA peak.
    if let Some(peak) = v["fma_peak_gflops"].as_f64() {
        let gflops = v["gflops"].as_f64().expect("gflops");
        let ours = v["share_of_peak"].as_f64().expect("share");
        let theirs = v["torch_share_of_peak"].as_f64().expect("torch share");
        assert!(
            peak > 0.0 && (ours * peak - gflops).abs() < 1e-6 * gflops,
            "{v}"
        );
        let torch_gflops = gflops * net / 2.0;
        assert!(
            (theirs * peak - torch_gflops).abs() < 1e-6 * torch_gflops,
            "{v}"
        );
    }
}

#[test]
fn bench_transport_reports_rates_actor_cpu_and_ack_latency() {
    let dir = scratch("bench-transport");
    let out = dir.join("transport.json");
    let o = hec(&[
        "bench",
        "transport",
        "--seconds",
        "0.5",
        "--repeats",
        "2",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).expect("json")).expect("parse");
    // Two measurements of each transport; the reported rate is their median (their mean).
    for t in ["grpc", "shm"] {
        let runs: Vec<f64> = v[format!("{t}_insert_runs")]
            .as_array()
            .expect("runs")
            .iter()
            .map(|x| x.as_f64().expect("rate"))
            .collect();
        assert_eq!(runs.len(), 2, "{t}");
        let mid = v[format!("{t}_insert_per_s")].as_f64().expect("rate");
        assert!(
            (mid - (runs[0] + runs[1]) / 2.0).abs() <= 1.0,
            "{t}: {mid} of {runs:?}"
        );
        // The memory's threads wait for work at least once per measurement.
        let switches = v[format!("{t}_server_switches_per_chunk_runs")]
            .as_array()
            .expect("switches");
        assert_eq!(switches.len(), 2, "{t}");
        assert!(
            switches.iter().all(|x| x.as_f64().is_some_and(|x| x > 0.0)),
            "{v}"
        );
    }
    for k in [
        "grpc_insert_per_s",
        "shm_insert_per_s",
        "grpc_actor_cpu_us_per_transition",
        "shm_actor_cpu_us_per_transition",
        "grpc_ack_p50_us",
        "shm_ack_p99_us",
    ] {
        assert!(v[k].as_f64().is_some_and(|x| x > 0.0), "{k}: {}", v[k]);
    }
    assert!(v["grpc_ack_p50_us"].as_f64() <= v["grpc_ack_p99_us"].as_f64());
}

#[test]
fn bench_scaling_writes_json_and_plot() {
    let dir = scratch("bench-scaling");
    let out = dir.join("scaling.json");
    let o = hec(&[
        "bench",
        "scaling",
        "--sizes",
        "3000,300",
        "--obs-dim",
        "4",
        "--hidden",
        "8",
        "--traj-len",
        "100",
        "--slice",
        "500",
        "--samples",
        "10",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).expect("json")).expect("parse");
    let sizes = v["sizes"].as_array().expect("sizes");
    assert_eq!(sizes.len(), 2);
    assert_eq!(sizes[0]["transitions"], 300, "smallest first");
    assert!(v["slopes"]["full_replan_seconds"].is_number());
    assert!(dir.join("scaling.png").exists());
    // A size below one trajectory is refused with the rule.
    let o = hec(&["bench", "scaling", "--sizes", "50", "--traj-len", "100"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--traj-len"), "{}", stderr(&o));
}

#[test]
fn bench_encoding_writes_json() {
    let dir = scratch("bench-encoding");
    let out = dir.join("encoding.json");
    let o = hec(&[
        "bench",
        "encoding",
        "--floats",
        "3000",
        "--rounds",
        "20",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).expect("json")).expect("parse");
    assert!(v["packed_floats_per_s"].as_f64().expect("packed") > 0.0);
    assert!(v["le_bytes_floats_per_s"].as_f64().expect("bytes") > 0.0);
    assert_eq!(
        v["wire_bytes_packed"], v["wire_bytes_le"],
        "both carry 4 bytes a float plus the same header"
    );
}

#[test]
fn actor_and_health_refuse_bad_arguments_clearly() {
    let o = hec(&[
        "actor",
        "--id",
        "16777215",
        "--envs",
        "2",
        "--episodes",
        "1",
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("must lie in 1..16777216"),
        "{}",
        stderr(&o)
    );
    let o = hec(&["actor", "--envs", "0", "--episodes", "1"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("--envs must be 1 to 256"),
        "{}",
        stderr(&o)
    );
    let o = hec(&["actor", "--transport", "udp", "--episodes", "1"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("unknown transport `udp`"),
        "{}",
        stderr(&o)
    );
    let o = hec(&[
        "actor",
        "--transport",
        "shm",
        "--shm-namespace",
        "a/b",
        "--episodes",
        "1",
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("namespace `a/b`"), "{}", stderr(&o));
    // Nothing listens on port 9 of loopback: the health check fails, and says so.
    let o = hec(&["health", "--addr", "http://127.0.0.1:9", "--timeout", "2"]);
    assert!(!o.status.success());
    assert!(!stderr(&o).is_empty());
}

#[test]
fn render_draws_the_tracking_world_and_an_episode() {
    let dir = scratch("render");
    let o = hec(&[
        "render",
        "--env",
        "tracking-s2mp2",
        "--seed",
        "3",
        "--steps",
        "8",
        "--testing",
        "--out",
        dir.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    for (file, magic) in [
        ("top-down.png", &b"\x89PNG"[..]),
        ("view.png", &b"\x89PNG"[..]),
        ("episode.gif", &b"GIF8"[..]),
    ] {
        let bytes = std::fs::read(dir.join(file)).expect(file);
        assert!(bytes.starts_with(magic), "{file}");
    }
    let o = hec(&[
        "render",
        "--env",
        "four-rooms",
        "--out",
        dir.to_str().expect("utf-8"),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("no tracking environment"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn bench_env_measures_every_built_in_environment() {
    let dir = scratch("bench-env");
    let out = dir.join("env.json");
    let o = hec(&[
        "bench",
        "env",
        "--seconds",
        "0.05",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).expect("json")).expect("parse");
    let cases = v["cases"].as_array().expect("cases");
    assert_eq!(cases.len(), 6);
    for c in cases {
        assert!(c["steps"].as_u64().expect("steps") > 0, "{c}");
        if c["env"].as_str().expect("env").starts_with("tracking-") {
            assert_eq!(c["obs_dim"], 384);
            assert!(c["meets_target"].is_boolean());
        }
    }
}

#[test]
fn tracking_experiment_trains_validates_and_tests_through_processes() {
    let dir = scratch("tracking-experiment");
    let json = dir.join("tracking.json");
    let config = dir.join("tiny.toml");
    std::fs::write(
        &config,
        "[algo]\nhidden = [16]\nbatch_size = 16\n[train]\nlearning_starts = 100\n",
    )
    .expect("config");
    let o = hec(&[
        "experiment",
        "tracking",
        "--algos",
        "ac,optionem-2",
        "--runs",
        "1",
        "--episodes",
        "50",
        "--actor-steps",
        "30",
        "--actors",
        "2",
        "--validation-episodes",
        "2",
        "--validate-every-steps",
        "20",
        "--test-episodes",
        "2",
        "--config",
        config.to_str().expect("utf-8"),
        "--out",
        dir.to_str().expect("utf-8"),
        "--json",
        json.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("json")).expect("parse");
    for algo in ["ac", "optionem-2"] {
        let a = &v["algos"][algo];
        for variant in [
            "tracking-s1sp1",
            "tracking-s1mp1",
            "tracking-s1sp2",
            "tracking-s2mp2",
        ] {
            let r = &a["variants"][variant];
            for field in ["reward_mean", "reward_sd", "success_rate", "episode_length"] {
                assert!(r[field].is_number(), "{algo} {variant} {field}: {r}");
            }
        }
        let run = &a["runs"][0];
        // Two actors, each stopping after the episode that reaches 30 steps (or at 50).
        let steps = run["training_steps"].as_u64().expect("steps");
        let episodes = run["training_episodes"].as_u64().expect("episodes");
        assert!(
            (60..60 + 2 * 500).contains(&steps) || episodes == 100,
            "{steps} steps in {episodes} episodes"
        );
        assert!(!run["validation"]
            .as_array()
            .expect("validations")
            .is_empty());
    }
    assert!(v["algos"]["optionem-2"]["options_by_situation"]["share"].is_array());
    assert!(v["algos"]["ac"]["options_by_situation"].is_null());
    assert_eq!(v["budget"]["steps_per_actor"], 30);
    // The untrained references, on the same test episodes.
    for reference in ["random", "scripted follower"] {
        let r = &v["references"][reference]["variants"]["tracking-s1mp1"];
        for field in ["reward_mean", "reward_sd", "success_rate", "episode_length"] {
            assert!(r[field].is_number(), "{reference} {field}: {r}");
        }
    }
    // TensorBoard logs of the learner and of each actor.
    for actor in ["actor-1", "actor-2"] {
        let logs = std::fs::read_dir(dir.join("ac-run0/tensorboard").join(actor))
            .expect("actor tensorboard dir")
            .count();
        assert_eq!(logs, 1, "{actor}");
    }
    assert!(std::fs::read(dir.join("tracking-options-optionem-2.png"))
        .expect("option plot")
        .starts_with(b"\x89PNG"));
    let md = std::fs::read_to_string(dir.join("tracking-tables.md")).expect("markdown");
    assert!(md.contains("| tracking-s2mp2 |"), "{md}");
    assert!(std::fs::read(dir.join("tracking-returns.png"))
        .expect("plot")
        .starts_with(b"\x89PNG"));
    // Bad arguments are refused before anything starts.
    let o = hec(&[
        "experiment",
        "tracking",
        "--algos",
        "td3",
        "--out",
        dir.to_str().expect("utf-8"),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("discrete actions"), "{}", stderr(&o));
    let o = hec(&[
        "experiment",
        "tracking",
        "--actor-steps",
        "0",
        "--out",
        dir.to_str().expect("utf-8"),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--actor-steps"), "{}", stderr(&o));
}

#[test]
fn eval_replays_the_trained_acting_parameters_and_refuses_what_does_not_fit() {
    let dir = scratch("eval");
    let out = dir.join("train");
    let o = hec(&[
        "train",
        "--env",
        "four-rooms",
        "--algo",
        "optionem",
        "--episodes",
        "30",
        "--no-progress",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let acting = out.join("acting.json");
    let acting = acting.to_str().expect("utf-8");
    let eval = |extra: &[&str]| hec(&[&["eval", "--env", "four-rooms"][..], extra].concat());
    let o = eval(&["--checkpoint", acting, "--episodes", "4"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(v["episodes"], 4);
    assert!(v["version"].as_u64().expect("version") > 0, "{v}");
    let steps = v["steps_mean"].as_f64().expect("steps");
    assert!((1.0..=1000.0).contains(&steps), "{v}");
    let shares: f64 = v["option_share"]
        .as_array()
        .expect("shares")
        .iter()
        .map(|s| s.as_f64().expect("share"))
        .sum();
    assert!((shares - 1.0).abs() < 1e-9, "{v}");
    // The same seed gives the same episodes.
    let again = eval(&["--checkpoint", acting, "--episodes", "4"]);
    assert_eq!(o.stdout, again.stdout);
    assert_eq!(v["greedy"], false);
    // The greedy policy: said so, and as repeatable.
    let greedy = eval(&["--checkpoint", acting, "--episodes", "4", "--greedy"]);
    assert!(greedy.status.success(), "{}", stderr(&greedy));
    let g: serde_json::Value = serde_json::from_slice(&greedy.stdout).expect("json");
    assert_eq!(g["greedy"], true);
    assert_eq!(
        greedy.stdout,
        eval(&["--checkpoint", acting, "--episodes", "4", "--greedy"]).stdout
    );
    // A replay: an animated GIF of the 13 × 13 grid (32 px a cell) above a 48 px legend, a
    // frame per step or more (and each episode's end held for 12 frames).
    let gif = dir.join("replay").join("episodes.gif");
    let o = eval(&[
        "--checkpoint",
        acting,
        "--episodes",
        "2",
        "--render",
        gif.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let bytes = std::fs::read(&gif).expect("the GIF");
    assert_eq!(&bytes[..6], b"GIF89a");
    let (w, h) = (
        u16::from_le_bytes([bytes[6], bytes[7]]),
        u16::from_le_bytes([bytes[8], bytes[9]]),
    );
    assert_eq!((w, h), (416, 416 + 48));
    let frames = bytes
        .windows(3)
        .filter(|w| w == &[0x21, 0xF9, 0x04])
        .count();
    assert!(frames >= 2 * 13, "{frames} frames");
    // What does not fit is refused with the reason.
    let checkpoint = out.join("checkpoint.json");
    for (args, why) in [
        (
            vec!["--checkpoint", checkpoint.to_str().expect("utf-8")],
            "not a set of acting parameters",
        ),
        (vec!["--checkpoint", acting, "--algo", "ac"], "expected"),
        (vec!["--checkpoint", "/nonexistent/acting.json"], "reading"),
        (
            vec!["--checkpoint", acting, "--episodes", "0"],
            "--episodes must be at least 1",
        ),
        (
            vec!["--checkpoint", acting, "--render", "replay.png"],
            "must end in .gif",
        ),
    ] {
        let o = eval(&args);
        assert!(!o.status.success(), "{args:?}");
        assert!(stderr(&o).contains(why), "{args:?}: {}", stderr(&o));
    }
    let o = hec(&[
        "eval",
        "--checkpoint",
        acting,
        "--env",
        "tracking-s1sp1",
        "--render",
        "r.gif",
    ]);
    assert!(!o.status.success());
    let why = "draws Four Rooms and the point mazes";
    assert!(stderr(&o).contains(why), "{}", stderr(&o));
}
