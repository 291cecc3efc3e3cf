//! `hec experiment atari-timing`: the paper's closing summary, the training time of an
//! episodic-memory model (GEM) against hierarchical episodic control (OptionEM) over the 57
//! Atari games, measured here through the distributed service.
//!
//! Per game and variant, one run: a `hec memory-server` (with its metrics page), a
//! `hec learner` and one vectorised Python actor (`hec_gym`, `--num-envs` copies of
//! `ALE/<Game>-v5` with RAM observations, episodic life and clipped rewards) for `--steps`
//! environment steps. GEM is OptionEM with one option (the discrete framework's
//! bootstrapped episodic memory: the same nets, memory and planner, no option choice), OptionEM
//! runs K options; everything else is the same configuration. Per run the wall-clock seconds per
//! 1000 environment steps with learning, split by the processes' own counters into acting (the
//! actor's environment steps and net evaluations), transport (handing chunks to gRPC and
//! waiting for their acknowledgements), storing (the memory's inserts), re-planning (the
//! memory's re-plans) and updating (the learner's gradient steps). The processes run in
//! parallel on the machine's cores, so the parts overlap and need not add up to the wall clock.
//! Per game also the game score of the final games of each run beside a random policy's with
//! the same step cap.

use crate::experiments::ant::{free_port, hec_gym_with, Servers};
use crate::experiments::four_rooms::mean_sd;
use anyhow::{bail, Context, Result};
use hec_core::config::{AlgoName, Config};
use serde_json::{json, Map, Value};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

/// The 57 games of the Atari-57 benchmark (the list DQN, Rainbow and Agent57 report), as the
/// Arcade Learning Environment names them (`ALE/<Game>-v5`).
pub const GAMES_57: [&str; 57] = [
    "Alien",
    "Amidar",
    "Assault",
    "Asterix",
    "Asteroids",
    "Atlantis",
    "BankHeist",
    "BattleZone",
    "BeamRider",
    "Berzerk",
    "Bowling",
    "Boxing",
    "Breakout",
    "Centipede",
    "ChopperCommand",
    "CrazyClimber",
    "Defender",
    "DemonAttack",
    "DoubleDunk",
    "Enduro",
    "FishingDerby",
    "Freeway",
    "Frostbite",
    "Gopher",
    "Gravitar",
    "Hero",
    "IceHockey",
    "Jamesbond",
    "Kangaroo",
    "Krull",
    "KungFuMaster",
    "MontezumaRevenge",
    "MsPacman",
    "NameThisGame",
    "Phoenix",
    "Pitfall",
    "Pong",
    "PrivateEye",
    "Qbert",
    "Riverraid",
    "RoadRunner",
    "Robotank",
    "Seaquest",
    "Skiing",
    "Solaris",
    "SpaceInvaders",
    "StarGunner",
    "Surround",
    "Tennis",
    "TimePilot",
    "Tutankham",
    "UpNDown",
    "Venture",
    "VideoPinball",
    "WizardOfWor",
    "YarsRevenge",
    "Zaxxon",
];

/// What to run.
#[derive(Clone, Debug)]
pub struct AtariSpec {
    /// Games (names of [`GAMES_57`]).
    pub games: Vec<String>,
    /// OptionEM's number of options (GEM has one).
    pub options: usize,
    /// Environment steps per run, all copies together.
    pub steps: usize,
    /// Copies of the game one actor process steps at once.
    pub num_envs: usize,
    /// A game is cut after this many agent steps.
    pub max_game_steps: usize,
    /// Random steps before learning (capped below `steps`).
    pub learning_starts: usize,
    /// Games of the random policy per game.
    pub random_games: usize,
    /// The run's seed.
    pub seed: u64,
    /// Extra TOML applied to both variants' defaults (no `[env]` section).
    pub config_toml: Option<String>,
    /// Where per-run files go.
    pub out_dir: PathBuf,
    /// The results JSON (games already in it and not run now are kept); the Markdown table is
    /// written beside it with the extension `.md`.
    pub json_path: PathBuf,
    /// The Python interpreter with `hec_gym[atari]`.
    pub python: PathBuf,
    /// The `hec` binary the servers run.
    pub hec: PathBuf,
}

/// The names in `games` that are not Atari-57 games.
pub fn unknown_games(games: &[String]) -> Vec<String> {
    games
        .iter()
        .filter(|g| !GAMES_57.contains(&g.as_str()))
        .cloned()
        .collect()
}

fn gym_id(game: &str) -> String {
    format!("ALE/{game}-v5")
}

fn env_kwargs(spec: &AtariSpec) -> String {
    json!({"max_game_steps": spec.max_game_steps}).to_string()
}

fn hec_gym(spec: &AtariSpec, args: &[&str]) -> Result<String> {
    hec_gym_with(&spec.python, "hec_gym[atari]", "--atari", args)
}

/// The variants: (label, options).
fn variants(spec: &AtariSpec) -> [(&'static str, usize); 2] {
    [("gem", 1), ("optionem", spec.options)]
}

fn config(spec: &AtariSpec, options: usize, env_toml: &str) -> Result<Config> {
    let text = format!("{}\n{env_toml}", spec.config_toml.as_deref().unwrap_or(""));
    let mut cfg = Config::load_for(Some(AlgoName::Optionem), None, Some(&text))?;
    cfg.algo.options = options;
    cfg.seed = spec.seed;
    cfg.train.learning_starts = spec.learning_starts.min(spec.steps / 2);
    cfg.train.memory_capacity = cfg
        .train
        .memory_capacity
        .max(spec.steps + spec.max_game_steps);
    cfg.validate()?;
    Ok(cfg)
}

/// `GET /metrics` from `addr`.
fn scrape(addr: &str) -> Result<String> {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).with_context(|| format!("metrics on {addr}"))?;
    s.set_read_timeout(Some(std::time::Duration::from_secs(10)))?;
    s.write_all(b"GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n")?;
    let mut out = String::new();
    s.read_to_string(&mut out)?;
    Ok(out)
}

/// One run's numbers, per 1000 environment steps where so named.
#[derive(Clone, Debug, PartialEq)]
pub struct TimingRun {
    /// Environment steps taken.
    pub steps: u64,
    /// Wall-clock seconds of the actor's run (its start-up excluded).
    pub seconds: f64,
    /// Seconds the actor spent in the environments' steps and its nets.
    pub acting: f64,
    /// Seconds the actor spent handing chunks to gRPC and waiting for their acknowledgements.
    pub transport: f64,
    /// Seconds the memory spent storing chunks.
    pub storing: f64,
    /// Seconds the memory spent re-planning.
    pub replanning: f64,
    /// Seconds the learner spent in its updates.
    pub updating: f64,
    /// Learner updates.
    pub updates: u64,
    /// Re-plans of the memory.
    pub replans: u64,
    /// Game scores of the games that ended, in order.
    pub scores: Vec<f64>,
}

impl TimingRun {
    fn per_1k(&self, seconds: f64) -> f64 {
        seconds / self.steps.max(1) as f64 * 1000.0
    }

    /// Mean score of the final quarter of the games (at least one).
    pub fn final_score(&self) -> Option<f64> {
        if self.scores.is_empty() {
            return None;
        }
        let n = self.scores.len().div_ceil(4);
        Some(mean_sd(&self.scores[self.scores.len() - n..]).0)
    }

    /// The JSON of one variant's run.
    pub fn json(&self) -> Value {
        json!({
            "steps": self.steps,
            "seconds": self.seconds,
            "seconds_per_1k_steps": self.per_1k(self.seconds),
            "split_per_1k_steps": {
                "acting": self.per_1k(self.acting),
                "transport": self.per_1k(self.transport),
                "storing": self.per_1k(self.storing),
                "replanning": self.per_1k(self.replanning),
                "updating": self.per_1k(self.updating),
            },
            "learner_updates": self.updates,
            "replans": self.replans,
            "games": self.scores.len(),
            "final_score": self.final_score(),
        })
    }
}

fn run_one(spec: &AtariSpec, game: &str, options: usize, dir: &Path) -> Result<TimingRun> {
    std::fs::create_dir_all(dir)?;
    let id = gym_id(game);
    let kw = env_kwargs(spec);
    let env_toml = hec_gym(spec, &["spec", &id, "--env-kwargs", &kw])?;
    let cfg = config(spec, options, &env_toml)?;
    let config_path = dir.join("config.toml");
    std::fs::write(&config_path, toml::to_string(&cfg)?)?;
    let config_path = config_path.to_str().context("a UTF-8 path")?;
    let mem_metrics = format!("127.0.0.1:{}", free_port()?);
    let learner_out = dir.join("learner");
    let _ = std::fs::remove_file(learner_out.join(crate::distributed::LEARNER_SUMMARY));
    let servers = Servers::start(
        &spec.hec,
        "optionem",
        config_path,
        dir,
        &["--metrics", &mem_metrics],
        &["--out", learner_out.to_str().context("a UTF-8 path")?],
    )?;
    let (mem, par) = (&servers.memory_addr, &servers.params_addr);
    let episodes_path = dir.join("episodes.jsonl");
    let _ = std::fs::remove_file(&episodes_path);
    let started = Instant::now();
    let out = Command::new(&spec.python)
        .args([
            "-m",
            "hec_gym.cli",
            "actor",
            "--env",
            &id,
            "--env-kwargs",
            &kw,
        ])
        .args(["--config", config_path, "--memory", mem, "--params", par])
        .args(["--id", "1", "--seed", &spec.seed.to_string()])
        .args(["--steps", &spec.steps.to_string()])
        .args(["--num-envs", &spec.num_envs.to_string()])
        .args(["--wait-params-s", "30"])
        .args([
            "--episodes-jsonl",
            episodes_path.to_str().unwrap_or_default(),
        ])
        .stderr(std::fs::File::create(dir.join("actor.log"))?)
        .output()
        .context("running the Python actor")?;
    let wall = started.elapsed().as_secs_f64();
    if !out.status.success() {
        bail!(
            "the actor of {game} (K = {options}) failed: see {}",
            dir.join("actor.log").display()
        );
    }
    let page = scrape(&mem_metrics)?;
    // SIGTERM: the learner stops its loop and writes its summary.
    drop(servers);
    let actor: Value =
        serde_json::from_slice(out.stdout.trim_ascii()).context("the actor's summary line")?;
    let summary_path = learner_out.join(crate::distributed::LEARNER_SUMMARY);
    let learner: Value = serde_json::from_str(
        &std::fs::read_to_string(&summary_path)
            .with_context(|| format!("the learner's summary {}", summary_path.display()))?,
    )?;
    let num = |v: &Value, k: &str| v[k].as_f64().unwrap_or(0.0);
    let scores = std::fs::read_to_string(&episodes_path)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter_map(|e| e["score"].as_f64())
        .collect();
    Ok(TimingRun {
        steps: actor["steps"].as_u64().unwrap_or(0),
        // The actor's own clock (from its first reset), not its interpreter's start-up.
        seconds: num(&actor, "seconds").min(wall),
        acting: num(&actor, "env_seconds") + num(&actor, "policy_seconds"),
        transport: num(&actor, "push_seconds"),
        storing: crate::metrics::value_of(&page, "hec_memory_insert_seconds_total").unwrap_or(0.0),
        replanning: crate::metrics::value_of(&page, "hec_memory_replan_seconds_total")
            .unwrap_or(0.0),
        updating: num(&learner, "update_seconds"),
        updates: learner["steps"].as_u64().unwrap_or(0),
        replans: crate::metrics::value_of(&page, "hec_memory_replans_total").unwrap_or(0.0) as u64,
        scores,
    })
}

/// The median of `xs` (0 when empty).
pub fn median(xs: &[f64]) -> f64 {
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => 0.0,
        n if n % 2 == 1 => v[n / 2],
        n => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

/// Fills in the summary over the games of `doc["games"]`: the mean and median of OptionEM's time
/// over GEM's, and the Markdown table.
pub fn summarise(doc: &mut Value) -> String {
    let games = doc["games"].as_object().cloned().unwrap_or_default();
    let ratios: Vec<f64> = games
        .values()
        .filter_map(|g| g["time_ratio"].as_f64())
        .collect();
    doc["games_run"] = json!(games.len());
    doc["mean_time_ratio"] = json!(mean_sd(&ratios).0);
    doc["median_time_ratio"] = json!(median(&ratios));
    doc["games_optionem_faster"] = json!(ratios.iter().filter(|&&r| r < 1.0).count());
    let f = |v: &Value| v.as_f64().map_or("–".to_string(), |x| format!("{x:.1}"));
    let b = &doc["budget"];
    let mut md = format!(
        "# Atari: training time of GEM and OptionEM\n\n\
         Written by `{}` (`--replot` rewrites this file from the JSON beside it).\n\n\
         Per game, GEM (OptionEM with one option: the same nets, memory and planner with no option \
         choice) and OptionEM with K = {} train for {} environment steps each, through `hec \
         memory-server`, `hec learner` and one Python actor stepping {} copies of `ALE/<Game>-v5` \
         (sticky actions 0.25, frame skip 4, RAM observations, episodic life, clipped rewards; a \
         game is cut after {} steps) as processes on this machine's cores. Nets {:?}, batch {}, {} \
         update per step, a full re-plan every {} updates, learning from step {}, seed {}.\n\n\
         Seconds are wall-clock per 1000 environment steps with learning; the split comes from the \
         processes' own counters: acting (the actor's environment steps and nets), transport \
         (handing chunks to gRPC, including the waits while the memory's rate limiter holds \
         acknowledgements until the learner has caught up), storing and re-planning (the memory), \
         updating (the learner). The processes run in parallel, so the parts overlap and do not add \
         up to the total. The ratio is OptionEM's seconds over GEM's: below 1, OptionEM is faster.\n\n\
         Scores are the game's own (unclipped, over all lives) averaged over the final quarter of the \
         games of each run, beside a random policy's over {} games with the same cap. With a budget \
         of {} steps (the Atari literature trains for 50 million and more) they are a sanity check \
         that the path works, not a ranking.\n\n",
        doc["command"].as_str().unwrap_or("hec experiment atari-timing"),
        b["options"],
        b["steps_per_run"],
        b["num_envs"],
        b["max_game_steps"],
        b["hidden"].as_array().map(|h| h.iter().filter_map(Value::as_u64).collect::<Vec<_>>()).unwrap_or_default(),
        b["batch_size"],
        b["updates_per_step"],
        b["replan_every"],
        b["learning_starts"],
        b["seed"],
        b["random_games"],
        b["steps_per_run"],
    );
    md.push_str(&overview(doc, &games));
    md.push_str(
        "| game | GEM s/1k | OptionEM s/1k | ratio | GEM acting / transport / storing / re-planning / updating | OptionEM acting / transport / storing / re-planning / updating | random | GEM score | OptionEM score |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    let split = |v: &Value| {
        let s = &v["split_per_1k_steps"];
        format!(
            "{:.2} / {:.2} / {:.2} / {:.2} / {:.2}",
            s["acting"].as_f64().unwrap_or(0.0),
            s["transport"].as_f64().unwrap_or(0.0),
            s["storing"].as_f64().unwrap_or(0.0),
            s["replanning"].as_f64().unwrap_or(0.0),
            s["updating"].as_f64().unwrap_or(0.0)
        )
    };
    for (name, g) in &games {
        md.push_str(&format!(
            "| {name} | {:.2} | {:.2} | {:.2} | {} | {} | {} | {} | {} |\n",
            g["gem_seconds_per_1k_steps"].as_f64().unwrap_or(0.0),
            g["optionem_seconds_per_1k_steps"].as_f64().unwrap_or(0.0),
            g["time_ratio"].as_f64().unwrap_or(0.0),
            split(&g["gem"]),
            split(&g["optionem"]),
            f(&g["random_score"]),
            f(&g["gem"]["final_score"]),
            f(&g["optionem"]["final_score"]),
        ));
    }
    md
}

/// The summary paragraph and the mean over games of each variant's seconds and split.
fn overview(doc: &Value, games: &Map<String, Value>) -> String {
    let mean_of = |label: &str, key: &str| {
        let xs: Vec<f64> = games
            .values()
            .filter_map(|g| {
                let v = &g[label];
                if key == "total" {
                    v["seconds_per_1k_steps"].as_f64()
                } else {
                    v["split_per_1k_steps"][key].as_f64()
                }
            })
            .collect();
        mean_sd(&xs).0
    };
    let mut md = format!(
        "**{} games. OptionEM's time over GEM's: mean {:.3}, median {:.3}; OptionEM faster on {} of \
         them.**\n\n| mean over games, s per 1000 steps | total | acting | transport | storing | \
         re-planning | updating |\n|---|---|---|---|---|---|---|\n",
        games.len(),
        doc["mean_time_ratio"].as_f64().unwrap_or(0.0),
        doc["median_time_ratio"].as_f64().unwrap_or(0.0),
        doc["games_optionem_faster"]
    );
    for (name, label) in [("GEM", "gem"), ("OptionEM", "optionem")] {
        md.push_str(&format!("| {name} |"));
        for key in [
            "total",
            "acting",
            "transport",
            "storing",
            "replanning",
            "updating",
        ] {
            md.push_str(&format!(" {:.3} |", mean_of(label, key)));
        }
        md.push('\n');
    }
    md.push('\n');
    md
}

/// Rewrites the Markdown beside `json_path` from the JSON (no training).
pub fn rewrite_markdown(json_path: &Path) -> Result<()> {
    let text = std::fs::read_to_string(json_path)
        .with_context(|| format!("reading {}", json_path.display()))?;
    let mut doc: Value = serde_json::from_str(&text)?;
    let md = summarise(&mut doc);
    std::fs::write(json_path.with_extension("md"), md)?;
    Ok(())
}

/// Runs every game of `spec` (GEM, then OptionEM), writing the JSON and the Markdown table after
/// each game so that an interrupted run keeps what it did; returns the JSON.
pub fn run(spec: &AtariSpec) -> Result<Value> {
    let unknown = unknown_games(&spec.games);
    if !unknown.is_empty() {
        bail!(
            "not Atari-57 games: {} (expected names such as Pong, MsPacman, MontezumaRevenge)",
            unknown.join(", ")
        );
    }
    if spec.steps == 0 || spec.num_envs == 0 || spec.max_game_steps == 0 || spec.options == 0 {
        bail!("--steps, --num-envs, --max-game-steps and --options must be at least 1");
    }
    let mut doc: Value = std::fs::read_to_string(&spec.json_path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .filter(|d: &Value| d["games"].is_object())
        .unwrap_or_else(|| json!({"games": {}}));
    let sample = config(
        spec,
        spec.options,
        &format!(
            "[env]\nname = \"gym:{}\"\n\n[env.gym]\nobs_dim = 128\nactions = 18\nmax_steps = {}\n",
            gym_id("Pong"),
            spec.max_game_steps
        ),
    )?;
    doc["what"] = json!("wall-clock seconds per 1000 environment steps with learning of GEM (OptionEM with one option) and OptionEM on Atari games (ALE v5: sticky actions 0.25, frame skip 4; RAM observations, episodic life, clipped rewards), through hec memory-server, hec learner and one vectorised Python actor as processes; the split from the processes' own counters (they run in parallel, so the parts overlap; transport includes the waits for the memory's rate limiter, which holds acknowledgements until the learner has caught up); scores are the game's own, over the final quarter of each run's games, beside a random policy's with the same step cap");
    doc["command"] = json!(format!(
        "hec experiment atari-timing --steps {} --num-envs {} --max-game-steps {} --atari-options {} --seed {}",
        spec.steps, spec.num_envs, spec.max_game_steps, spec.options, spec.seed
    ));
    doc["budget"] = json!({
        "steps_per_run": spec.steps,
        "num_envs": spec.num_envs,
        "max_game_steps": spec.max_game_steps,
        "learning_starts": sample.train.learning_starts,
        "options": spec.options,
        "hidden": sample.algo.hidden,
        "batch_size": sample.algo.batch_size,
        "updates_per_step": sample.train.updates_per_step,
        "replan_every": sample.algo.replan_every,
        "replan": format!("{:?}", sample.memory.replan).to_lowercase(),
        "seed": spec.seed,
        "random_games": spec.random_games,
    });
    let md_path = spec.json_path.with_extension("md");
    for game in &spec.games {
        let id = gym_id(game);
        let random: Value = serde_json::from_str(&hec_gym(
            spec,
            &[
                "random",
                &id,
                "--env-kwargs",
                &env_kwargs(spec),
                "--games",
                &spec.random_games.to_string(),
                "--seed",
                &spec.seed.to_string(),
            ],
        )?)
        .context("the random policy's scores")?;
        let mut entry = Map::new();
        entry.insert("gym_id".into(), json!(id));
        entry.insert("random_score".into(), random["mean_score"].clone());
        let mut secs = [0.0; 2];
        for (i, (label, options)) in variants(spec).into_iter().enumerate() {
            let r = run_one(spec, game, options, &spec.out_dir.join(game).join(label))?;
            secs[i] = r.per_1k(r.seconds);
            eprintln!(
                "{game} {label} (K = {options}): {} steps, {:.2} s per 1000 steps, {} updates, {} re-plans, final score {:?} (random {})",
                r.steps, secs[i], r.updates, r.replans, r.final_score(), random["mean_score"]
            );
            let mut v = r.json();
            v["options"] = json!(options);
            entry.insert(label.into(), v);
        }
        entry.insert("gem_seconds_per_1k_steps".into(), json!(secs[0]));
        entry.insert("optionem_seconds_per_1k_steps".into(), json!(secs[1]));
        entry.insert("time_ratio".into(), json!(secs[1] / secs[0].max(1e-12)));
        doc["games"][game] = Value::Object(entry);
        let md = summarise(&mut doc);
        crate::bench::write_json(&spec.json_path, &doc)?;
        std::fs::write(&md_path, md)?;
    }
    Ok(doc)
}

/// `hec experiment atari-timing`.
pub fn drive(args: super::ExperimentArgs) -> Result<()> {
    let games: Vec<String> = if args.games.iter().any(|g| g == "all") {
        GAMES_57.iter().map(|g| g.to_string()).collect()
    } else {
        args.games.iter().map(|g| g.trim().to_string()).collect()
    };
    let unknown = unknown_games(&games);
    if !unknown.is_empty() {
        bail!(
            "--games: not Atari-57 games: {} (expected `all` or names such as Pong, MsPacman)",
            unknown.join(", ")
        );
    }
    let python = super::python_of(args.python);
    let spec = AtariSpec {
        games,
        options: args.atari_options,
        steps: args.steps,
        num_envs: args.num_envs,
        max_game_steps: args.max_game_steps,
        learning_starts: 1000,
        random_games: args.random_games.max(1),
        seed: args.seed,
        config_toml: crate::read_config(&args.config)?,
        out_dir: args
            .out
            .unwrap_or_else(|| PathBuf::from("runs/atari-timing")),
        json_path: args
            .json
            .unwrap_or_else(|| PathBuf::from("docs/results/atari-timing.json")),
        python,
        hec: std::env::current_exe().context("locating the hec binary")?,
    };
    if args.replot {
        return rewrite_markdown(&spec.json_path);
    }
    let doc = run(&spec)?;
    println!(
        "{} games: OptionEM's time over GEM's, mean {:.3}, median {:.3}",
        doc["games_run"], doc["mean_time_ratio"], doc["median_time_ratio"]
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_game_list_has_57_distinct_games() {
        let mut g = GAMES_57.to_vec();
        g.sort_unstable();
        g.dedup();
        assert_eq!(g.len(), 57);
        assert_eq!(
            unknown_games(&["Pong".into(), "Tetris".into()]),
            vec!["Tetris".to_string()]
        );
    }

    #[test]
    fn the_summary_takes_the_mean_and_median_of_the_ratios() {
        let mut doc = json!({"games": {
            "A": {"time_ratio": 0.5, "gem_seconds_per_1k_steps": 2.0, "optionem_seconds_per_1k_steps": 1.0},
            "B": {"time_ratio": 1.5},
            "C": {"time_ratio": 4.0},
        }});
        let md = summarise(&mut doc);
        assert_eq!(doc["games_run"], 3);
        assert!((doc["mean_time_ratio"].as_f64().unwrap() - 2.0).abs() < 1e-12);
        assert_eq!(doc["median_time_ratio"], 1.5);
        assert_eq!(doc["games_optionem_faster"], 1);
        assert!(md.contains("| A | 2.00 | 1.00 | 0.50 |"), "{md}");
        assert!(md.contains("mean 2.000, median 1.500"), "{md}");
        assert_eq!(median(&[3.0, 1.0, 2.0, 10.0]), 2.5);
        assert_eq!(median(&[]), 0.0);
    }

    #[test]
    fn the_final_score_is_the_mean_of_the_last_quarter_of_the_games() {
        let mut r = TimingRun {
            steps: 2000,
            seconds: 4.0,
            acting: 1.0,
            transport: 0.5,
            storing: 0.25,
            replanning: 0.125,
            updating: 2.0,
            updates: 10,
            replans: 1,
            scores: vec![1.0, 2.0, 3.0, 4.0, 5.0],
        };
        assert_eq!(r.final_score(), Some(4.5));
        let j = r.json();
        assert_eq!(j["seconds_per_1k_steps"], 2.0);
        assert_eq!(j["split_per_1k_steps"]["updating"], 1.0);
        r.scores.clear();
        assert_eq!(r.final_score(), None);
    }
}
