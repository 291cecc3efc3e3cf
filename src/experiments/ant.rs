//! `hec experiment ant-maze`: the paper's MuJoCo comparison (Table 3) on gymnasium-robotics'
//! Ant, trained the distributed way: per run a `hec memory-server`, a `hec learner` and one
//! Python actor (`hec_gym`, acting with the learner's nets in numpy and pushing over gRPC).
//! OptionEM and option-critic with each number of options, GEM and TD3 on the same seeds;
//! per environment and variant the mean (sd) over runs of the final return and success rate,
//! learning curves, and OptionEM's option map from run 0's final episodes.

use crate::experiments::four_rooms::{mean_sd, merge_json};
use crate::experiments::maze::{
    check_options, option_map, settings_json, summarise_env, MazeSummary, Variant, VariantRuns,
};
use anyhow::{bail, Context, Result};
use hec_actor::EpisodeReport;
use hec_core::config::{AlgoName, Config};
use hec_core::env::point_maze::MazeMap;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The Ant tasks: experiment name → Gymnasium id of `hec_gym.envs`.
pub const ANT_ENVS: &[(&str, &str)] = &[
    ("ant-umaze", "hec/AntUMaze-v0"),
    ("ant-smaze", "hec/AntSMaze-v0"),
    ("ant-wall", "hec/AntWall-v0"),
];

/// Walls Ant-Wall takes at most (one per column between start and goal, never next to
/// either: `hec_gym.envs.wall_maze`).
pub const MAX_WALLS: usize = 3;

/// What to run.
#[derive(Clone, Debug)]
pub struct AntSpec {
    /// Environments (names of [`ANT_ENVS`]).
    pub envs: Vec<String>,
    /// Variants, in table order.
    pub variants: Vec<Variant>,
    /// Runs (seeds) per variant.
    pub runs: usize,
    /// Episodes per run.
    pub episodes: usize,
    /// Step cap of an episode.
    pub max_steps: usize,
    /// Walls of Ant-Wall (placed by the run's seed).
    pub walls: usize,
    /// Base seed: run r uses seed + r for every variant.
    pub seed: u64,
    /// Extra TOML applied to every variant's defaults (no `[env]` section).
    pub config_toml: Option<String>,
    /// Where per-run files and plots go.
    pub out_dir: PathBuf,
    /// The results JSON (other environments already in it are kept).
    pub json_path: PathBuf,
    /// The Python interpreter with `hec_gym[mujoco]`.
    pub python: PathBuf,
    /// The `hec` binary the servers run.
    pub hec: PathBuf,
}

/// A child process stopped with SIGTERM (then SIGKILL after 20 s) when dropped.
pub(crate) struct Guard(pub(crate) Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .args(["-TERM", &self.0.id().to_string()])
            .status();
        let deadline = Instant::now() + Duration::from_secs(20);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn gym_id(env: &str) -> Result<&'static str> {
    ANT_ENVS
        .iter()
        .find(|(n, _)| *n == env)
        .map(|(_, id)| *id)
        .with_context(|| {
            let names: Vec<&str> = ANT_ENVS.iter().map(|(n, _)| *n).collect();
            format!("unknown Ant task `{env}` (expected {})", names.join(", "))
        })
}

/// The keyword arguments of the environment of run `run`.
fn env_kwargs(spec: &AntSpec, env: &str, run: usize) -> String {
    let mut kw = json!({"max_episode_steps": spec.max_steps});
    if env == "ant-wall" {
        kw["walls"] = json!(spec.walls);
        kw["wall_seed"] = json!(spec.seed + run as u64);
    }
    kw.to_string()
}

/// Runs `python -m hec_gym.cli ARGS`, returning its stdout.
fn hec_gym(spec: &AntSpec, args: &[&str]) -> Result<String> {
    hec_gym_with(&spec.python, "hec_gym[mujoco]", "--mujoco", args)
}

/// Runs `PYTHON -m hec_gym.cli ARGS` (the package with `extra`, installed by
/// `scripts/python-env.sh FLAG`), returning its stdout.
pub(crate) fn hec_gym_with(
    python: &Path,
    extra: &str,
    flag: &str,
    args: &[&str],
) -> Result<String> {
    let out = Command::new(python)
        .args(["-m", "hec_gym.cli"])
        .args(args)
        .output()
        .with_context(|| format!("running {} -m hec_gym.cli", python.display()))?;
    if !out.status.success() {
        bail!(
            "hec_gym {} failed (is {extra} installed? scripts/python-env.sh {flag}): {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    Ok(String::from_utf8(out.stdout)?)
}

pub(crate) fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

pub(crate) fn spawn(hec: &Path, args: &[&str], log: &Path) -> Result<Guard> {
    let log = std::fs::File::create(log)?;
    Ok(Guard(
        Command::new(hec)
            .args(args)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .with_context(|| format!("starting {}", hec.display()))?,
    ))
}

pub(crate) fn wait_serving(addr: &str, proc: &mut Guard) -> Result<()> {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        if let Some(status) = proc.0.try_wait()? {
            bail!("the server for {addr} exited ({status})");
        }
        let ok = crate::query::health(&format!("http://{addr}"), 1.0, &Default::default()).is_ok();
        if ok {
            return Ok(());
        }
        if Instant::now() > deadline {
            bail!("nothing serving on {addr} after 60 s");
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// A run's memory server and learner, processes on loopback ports. Dropping it stops them,
/// the learner first (fields drop in order).
pub(crate) struct Servers {
    /// The memory server's gRPC address (host:port).
    pub(crate) memory_addr: String,
    /// The learner's parameter service address (host:port).
    pub(crate) params_addr: String,
    _learner: Guard,
    _memory: Guard,
}

impl Servers {
    /// Starts `hec memory-server` and then `hec learner` for `algo` with the configuration file
    /// `config` (each with its extra arguments), logging into `dir` (the learner's TensorBoard
    /// events into `dir/tensorboard`), and waits until both serve.
    pub(crate) fn start(
        hec: &Path,
        algo: &str,
        config: &str,
        dir: &Path,
        memory_extra: &[&str],
        learner_extra: &[&str],
    ) -> Result<Self> {
        let (mem, par) = (
            format!("127.0.0.1:{}", free_port()?),
            format!("127.0.0.1:{}", free_port()?),
        );
        let common = ["--algo", algo, "--config", config];
        let mut memory = spawn(
            hec,
            &[
                &["memory-server", "--listen", &mem][..],
                &common,
                memory_extra,
            ]
            .concat(),
            &dir.join("memory.log"),
        )?;
        wait_serving(&mem, &mut memory)?;
        let memory_url = format!("http://{mem}");
        let board = dir.join("tensorboard");
        let board = board.to_str().context("a UTF-8 path")?;
        let mut learner = spawn(
            hec,
            &[
                &["learner", "--memory", &memory_url, "--listen", &par][..],
                &common,
                &["--tensorboard", board],
                learner_extra,
            ]
            .concat(),
            &dir.join("learner.log"),
        )?;
        wait_serving(&par, &mut learner)?;
        Ok(Self {
            memory_addr: mem,
            params_addr: par,
            _learner: learner,
            _memory: memory,
        })
    }
}

/// One run's configuration, episodes, seconds, and trace `(x, y, option)` of its final episodes.
struct AntRun {
    config: Config,
    episodes: Vec<EpisodeReport>,
    seconds: f64,
    steps_per_s: f64,
    trace: Vec<(f32, f32, usize)>,
}

fn config(spec: &AntSpec, v: Variant, run: usize, env_toml: &str) -> Result<Config> {
    let text = format!("{}\n{env_toml}", spec.config_toml.as_deref().unwrap_or(""));
    let mut cfg = Config::load_for(Some(v.algo), None, Some(&text))?;
    cfg.algo.options = v.options;
    cfg.seed = spec.seed + run as u64;
    cfg.train.episodes = spec.episodes;
    cfg.validate()?;
    Ok(cfg)
}

fn run_one(spec: &AntSpec, env: &str, v: Variant, run: usize, dir: &Path) -> Result<AntRun> {
    std::fs::create_dir_all(dir)?;
    let id = gym_id(env)?;
    let kw = env_kwargs(spec, env, run);
    let env_toml = hec_gym(spec, &["spec", id, "--env-kwargs", &kw])?;
    let cfg = config(spec, v, run, &env_toml)?;
    let config_path = dir.join("config.toml");
    std::fs::write(&config_path, toml::to_string(&cfg)?)?;
    let config_path = config_path.to_str().context("a UTF-8 path")?;
    let servers = Servers::start(&spec.hec, v.algo.as_str(), config_path, dir, &[], &[])?;
    let (mem, par) = (&servers.memory_addr, &servers.params_addr);
    let episodes_path = dir.join("episodes.jsonl");
    let _ = std::fs::remove_file(&episodes_path);
    let trace_path = dir.join("trace.json");
    let started = Instant::now();
    let trace_last = (spec.episodes / 5).max(1).to_string();
    let seed = cfg.seed.to_string();
    let episodes = spec.episodes.to_string();
    let out = Command::new(&spec.python)
        .args([
            "-m",
            "hec_gym.cli",
            "actor",
            "--env",
            id,
            "--env-kwargs",
            &kw,
        ])
        .args(["--config", config_path, "--memory", mem, "--params", par])
        .args(["--id", "1", "--seed", &seed, "--episodes", &episodes])
        .args([
            "--episodes-jsonl",
            episodes_path.to_str().unwrap_or_default(),
        ])
        .args(["--trace-dims", "0,1", "--trace-last", &trace_last])
        .args(["--trace-out", trace_path.to_str().unwrap_or_default()])
        .stderr(std::fs::File::create(dir.join("actor.log"))?)
        .output()
        .context("running the Python actor")?;
    let seconds = started.elapsed().as_secs_f64();
    drop(servers);
    if !out.status.success() {
        bail!(
            "the actor of {env} {} run {run} failed: see {}",
            v.label(),
            dir.join("actor.log").display()
        );
    }
    let summary: Value =
        serde_json::from_slice(out.stdout.trim_ascii()).context("the actor's summary line")?;
    let text = std::fs::read_to_string(&episodes_path)?;
    let episodes = text
        .lines()
        .map(|l| {
            let e: Value = serde_json::from_str(l)?;
            Ok(EpisodeReport {
                episode: e["episode"].as_u64().context("episode")? as usize,
                steps: e["steps"].as_u64().context("steps")? as usize,
                ret: e["return"].as_f64().context("return")? as f32,
                option_steps: e["option_steps"]
                    .as_array()
                    .context("option_steps")?
                    .iter()
                    .map(|x| x.as_u64().unwrap_or(0))
                    .collect(),
                switches: e["switches"].as_u64().unwrap_or(0),
                // The Python actor reports no segments per option.
                option_segments: Vec::new(),
                version: e["version"].as_u64().unwrap_or(0),
                solved: e["terminal"].as_bool().unwrap_or(false),
            })
        })
        .collect::<Result<Vec<_>>>()?;
    if episodes.len() != spec.episodes {
        bail!(
            "{} episodes reported, {} run",
            episodes.len(),
            spec.episodes
        );
    }
    let trace: Vec<Vec<f64>> = match std::fs::read_to_string(&trace_path) {
        Ok(t) => serde_json::from_str(&t)?,
        Err(_) => vec![],
    };
    Ok(AntRun {
        config: cfg,
        episodes,
        seconds,
        steps_per_s: summary["steps_per_s"].as_f64().unwrap_or(0.0),
        trace: trace
            .iter()
            .filter(|p| p.len() == 3)
            .map(|p| (p[0] as f32, p[1] as f32, p[2] as usize))
            .collect(),
    })
}

/// The maze of `env` as a [`MazeMap`] (rows flipped so that rows grow with y) and a function
/// from the environment's (x, y) to the map's world coordinates.
fn maze_of(spec: &AntSpec, env: &str) -> Result<(MazeMap, impl Fn(f32, f32) -> [f32; 2])> {
    let kw = env_kwargs(spec, env, 0);
    let layout: Value = serde_json::from_str(&hec_gym(
        spec,
        &["layout", gym_id(env)?, "--env-kwargs", &kw],
    )?)?;
    let rows: Vec<String> = layout["rows"]
        .as_array()
        .context("layout rows")?
        .iter()
        .map(|r| r.as_str().unwrap_or_default().to_string())
        .collect();
    let flipped: Vec<&str> = rows.iter().rev().map(String::as_str).collect();
    let map = MazeMap::parse(&flipped);
    let (scale, xc, yc) = (
        layout["scale"].as_f64().unwrap_or(4.0) as f32,
        layout["x_center"].as_f64().unwrap_or(0.0) as f32,
        layout["y_center"].as_f64().unwrap_or(0.0) as f32,
    );
    let h = rows.len() as f32;
    let (i0, j0) = (map.start.0 as f32, map.start.1 as f32);
    let to_world = move |x: f32, y: f32| {
        let j = (x + xc) / scale - 0.5;
        let i = (h - 1.0) - ((yc - y) / scale - 0.5);
        [(j - j0) * 4.0, (i - i0) * 4.0]
    };
    Ok((map, to_world))
}

/// Runs the experiment on every environment of `spec`; writes plots and the JSON; returns
/// the summaries per environment.
pub fn run(spec: &AntSpec) -> Result<Vec<(String, Vec<MazeSummary>)>> {
    let mut all = vec![];
    for env in &spec.envs {
        gym_id(env)?;
        let mut per_variant: Vec<(Variant, Vec<AntRun>)> = vec![];
        for &v in &spec.variants {
            let mut runs = vec![];
            for r in 0..spec.runs {
                let dir = spec
                    .out_dir
                    .join(env)
                    .join(v.label())
                    .join(format!("run{r}"));
                let run = run_one(spec, env, v, r, &dir)?;
                let last: Vec<f64> = run
                    .episodes
                    .iter()
                    .rev()
                    .take(10)
                    .map(|e| e.ret as f64)
                    .collect();
                eprintln!(
                    "{env} {} run {r}: {} episodes, {:.0} s, {:.0} actor steps/s, mean return of the last 10 {:.1}",
                    v.label(),
                    run.episodes.len(),
                    run.seconds,
                    run.steps_per_s,
                    mean_sd(&last).0
                );
                runs.push(run);
            }
            per_variant.push((v, runs));
        }
        let reports: Vec<VariantRuns<'_>> = per_variant
            .iter()
            .map(|(v, runs)| {
                let r = runs.iter().map(|r| (&r.episodes[..], r.seconds)).collect();
                (*v, r)
            })
            .collect();
        let (summaries, mut variants) = summarise_env(&spec.out_dir, env, spec.runs, &reports)?;
        let (map, to_world) = maze_of(spec, env)?;
        for (v, runs) in &per_variant {
            if v.algo != AlgoName::Optionem {
                continue;
            }
            let Some(run0) = runs.first() else { continue };
            let (rows, cols) = map.bins();
            let mut counts = vec![vec![0u64; v.options]; rows * cols];
            for &(x, y, o) in &run0.trace {
                if o < v.options {
                    counts[map.bin_of(to_world(x, y))][o] += 1;
                }
            }
            let last = (spec.episodes / 5).max(1);
            option_map(&spec.out_dir, env, *v, last, &counts, &map)?;
        }
        // The Python actor's speed and each run's final return beside the summary.
        for (s, (_, runs)) in summaries.iter().zip(&per_variant) {
            let sps: Vec<f64> = runs.iter().map(|r| r.steps_per_s).collect();
            let n = s.final_episodes;
            let final_returns: Vec<f64> = runs
                .iter()
                .map(|r| {
                    let tail = &r.episodes[r.episodes.len() - n.min(r.episodes.len())..];
                    tail.iter().map(|e| e.ret as f64).sum::<f64>() / tail.len().max(1) as f64
                })
                .collect();
            let v = variants
                .get_mut(&s.variant.label())
                .expect("every variant has an entry");
            v["actor_steps_per_s"] = json!(mean_sd(&sps).0);
            v["final_returns"] = json!(final_returns);
        }
        // Every run of a task shares the settings reported here; the first run's config.
        let sample = &per_variant
            .first()
            .and_then(|(_, runs)| runs.first())
            .context("no runs")?
            .config;
        let grid = (spec.runs, spec.episodes, spec.seed);
        let mut results = settings_json(sample, grid, &summaries, variants);
        results["gym_id"] = json!(gym_id(env)?);
        results["max_steps"] = json!(spec.max_steps);
        results["walls"] = json!((env == "ant-wall").then_some(spec.walls));
        results["reward"] =
            json!("-distance to goal / 4 per step; the episode ends within 0.45 of the goal");
        merge_json(&spec.json_path, env, results)?;
        all.push((env.clone(), summaries));
    }
    Ok(all)
}

/// `hec experiment ant-maze`.
pub fn drive(args: super::ExperimentArgs) -> Result<()> {
    let grid = super::GridRuns::of(&args, super::GridDefaults::ANT)?;
    if args.max_steps == 0 {
        bail!("--max-steps must be at least 1");
    }
    check_options(&args.options)?;
    for env in &args.ant_envs {
        if !ANT_ENVS.iter().any(|(n, _)| n == env) {
            let names: Vec<&str> = ANT_ENVS.iter().map(|(n, _)| *n).collect();
            bail!("unknown Ant task `{env}` (expected {})", names.join(", "));
        }
    }
    if args.walls > MAX_WALLS {
        bail!(
            "--walls: Ant-Wall takes at most {} walls, got {}",
            MAX_WALLS,
            args.walls
        );
    }
    let python = super::python_of(args.python);
    let spec = AntSpec {
        envs: args.ant_envs.clone(),
        variants: super::maze::variants(&grid.algos, &args.options),
        runs: grid.runs,
        episodes: grid.episodes,
        max_steps: args.max_steps,
        walls: args.walls,
        seed: args.seed,
        config_toml: crate::read_config(&args.config)?,
        out_dir: args.out.unwrap_or_else(|| PathBuf::from("runs/ant-maze")),
        json_path: args
            .json
            .unwrap_or_else(|| PathBuf::from("docs/results/ant-maze.json")),
        python,
        hec: std::env::current_exe().context("locating the hec binary")?,
    };
    for (env, rows) in run(&spec)? {
        println!("## {env}\n\n{}", super::maze::table(&rows));
    }
    Ok(())
}
