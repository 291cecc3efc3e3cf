//! `hec eval`: a trained agent's episodes without training. The nets come from the acting
//! parameters `hec train` and `hec learner --out` write (`acting.json`: the set actors act
//! with) or from a learner's whole-state checkpoint (`learner-*.ckpt` from `--checkpoint-dir`,
//! or that directory, whose newest readable checkpoint is taken); the episodes run in the
//! actor's own loop with nothing pushed, so they act exactly as an actor with those parameters
//! does (`--greedy`: with the greedy policy instead, [`Policy::set_greedy`]). `--render`
//! draws the episodes as an animated GIF (Four Rooms and the point mazes).
//!
//! [`Policy::set_greedy`]: hec_core::agent::Policy::set_greedy

use anyhow::{bail, Context, Result};
use hec_actor::{ActorConfig, ActorError, EpisodeReport, ParamSource, TrajectorySink};
use hec_core::agent::{self, ParamSet};
use hec_core::config::Config;
use hec_core::env::Env;
use hec_core::trajectory::Chunk;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The file of acting parameters next to `checkpoint.json`.
pub const ACTING_PARAMS: &str = "acting.json";

/// A sink that keeps nothing.
pub struct Discard;

impl TrajectorySink for Discard {
    async fn push(&mut self, _chunk: Chunk) -> Result<(), ActorError> {
        Ok(())
    }
}

/// A sink that keeps every chunk (for drawing the episodes afterwards).
#[derive(Default)]
pub struct Record(pub Vec<Chunk>);

impl TrajectorySink for Record {
    async fn push(&mut self, chunk: Chunk) -> Result<(), ActorError> {
        self.0.push(chunk);
        Ok(())
    }
}

impl Record {
    /// The recorded episodes in the order they ran: each step's state and option, then the
    /// state the episode ended in.
    pub fn episodes(mut self) -> Vec<crate::render::ReplaySteps> {
        self.0.sort_by_key(|c| (c.trajectory, c.first_step));
        let mut out: Vec<crate::render::ReplaySteps> = Vec::new();
        let mut current = None;
        for c in &self.0 {
            if current != Some(c.trajectory) {
                current = Some(c.trajectory);
                out.push(Vec::new());
            }
            let steps = out.last_mut().expect("an episode");
            // The previous chunk's final state is this chunk's first one.
            steps.pop();
            let d = c.obs_dim;
            for i in 0..c.len() {
                steps.push((c.obs[i * d..(i + 1) * d].to_vec(), c.options[i]));
            }
            if let Some(last) = c.len().checked_sub(1) {
                let end = c.next_obs[last * d..(last + 1) * d].to_vec();
                steps.push((end, c.options[last]));
            }
        }
        out
    }
}

/// One parameter set, handed over once.
pub struct Once(pub Option<Arc<ParamSet>>);

impl ParamSource for Once {
    fn poll(&mut self) -> Option<Arc<ParamSet>> {
        self.0.take()
    }
}

/// `episodes` episodes of `env` acting with `params` under `cfg`'s acting policy, the
/// generator seeded by `seed`: one report per episode, and the option map of every episode.
pub fn episodes(
    rt: &tokio::runtime::Runtime,
    cfg: &Config,
    env: &mut dyn Env,
    params: &Arc<ParamSet>,
    episodes: usize,
    seed: u64,
) -> Result<(Vec<EpisodeReport>, Vec<Vec<u64>>)> {
    episodes_into(rt, cfg, env, params, episodes, seed, false, &mut Discard)
}

/// [`episodes`], greedy or not, every chunk into `sink`.
#[allow(clippy::too_many_arguments)]
pub fn episodes_into<S: TrajectorySink>(
    rt: &tokio::runtime::Runtime,
    cfg: &Config,
    env: &mut dyn Env,
    params: &Arc<ParamSet>,
    episodes: usize,
    seed: u64,
    greedy: bool,
    sink: &mut S,
) -> Result<(Vec<EpisodeReport>, Vec<Vec<u64>>)> {
    let spec = env.spec();
    let mut policy = agent::build_policy(cfg, &spec)?;
    policy.set_greedy(greedy);
    let actor = ActorConfig {
        actor_id: 0,
        episodes,
        max_steps: None,
        learning_starts: 0,
        chunk_len: 64,
        seed,
        map_last_episodes: episodes,
    };
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    let summary = rt.block_on(hec_actor::run(
        &actor,
        env,
        policy.as_mut(),
        sink,
        &mut Once(Some(params.clone())),
        tx,
    ))?;
    let mut reports = Vec::new();
    while let Ok(r) = rx.try_recv() {
        reports.push(r);
    }
    Ok((reports, summary.option_map))
}

/// The acting parameters in `path`: an `acting.json`, a learner checkpoint file, or a
/// checkpoint directory. A learner checkpoint must be of `cfg`'s algorithm and nets.
pub fn load_params(path: &Path, cfg: &Config) -> Result<ParamSet> {
    let state = if path.is_dir() {
        let loaded = hec_learner::checkpoint::load_newest(path)?;
        for problem in &loaded.corrupt {
            tracing::warn!(%problem, "damaged checkpoint skipped");
        }
        match loaded.newest {
            Some((_, state)) => state,
            None => bail!("{} holds no readable learner checkpoint", path.display()),
        }
    } else {
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        if bytes.first() == Some(&b'{') {
            let params: ParamSet = serde_json::from_slice(&bytes).with_context(|| {
                format!(
                    "{}: not a set of acting parameters (hec train writes them as {ACTING_PARAMS}; \
                     checkpoint.json holds the learner's nets, not the acting set)",
                    path.display()
                )
            })?;
            if params.nets.is_empty() {
                bail!("{}: the parameter set holds no nets", path.display());
            }
            return Ok(params);
        }
        hec_learner::checkpoint::decode(&bytes)
            .with_context(|| format!("reading the learner checkpoint {}", path.display()))?
    };
    if state.algo != cfg.algo.name {
        bail!(
            "{} is a checkpoint of {}, not of {} (pass --algo {})",
            path.display(),
            state.algo,
            cfg.algo.name.as_str(),
            state.algo
        );
    }
    let spec = crate::env_spec(cfg)?;
    let mut learner = agent::build_learner(cfg, &spec, cfg.seed)?;
    learner.restore(&state).with_context(|| {
        format!(
            "{} does not fit this learner (another environment or net size?)",
            path.display()
        )
    })?;
    Ok(learner.acting_params())
}

/// What `hec eval` reports.
#[derive(Clone, Debug, serde::Serialize)]
pub struct EvalSummary {
    /// The environment.
    pub env: String,
    /// Episodes run.
    pub episodes: usize,
    /// Parameter version of the nets.
    pub version: u64,
    /// The greedy policy (else the acting policy of training).
    pub greedy: bool,
    /// Mean and standard deviation of the return over episodes.
    pub return_mean: f64,
    /// See `return_mean`.
    pub return_sd: f64,
    /// Mean and standard deviation of the steps per episode.
    pub steps_mean: f64,
    /// See `steps_mean`.
    pub steps_sd: f64,
    /// Share of the episodes that succeeded (the environment's own criterion, else a
    /// terminal state).
    pub success_rate: f64,
    /// Terminations per step.
    pub switch_rate: f64,
    /// Each option's share of the steps.
    pub option_share: Vec<f64>,
}

/// Summarises `reports`.
pub fn summarise(env: &str, version: u64, reports: &[EpisodeReport]) -> EvalSummary {
    summarise_policy(env, version, false, reports)
}

/// [`summarise`], saying whether the policy was greedy.
pub fn summarise_policy(
    env: &str,
    version: u64,
    greedy: bool,
    reports: &[EpisodeReport],
) -> EvalSummary {
    let rets: Vec<f64> = reports.iter().map(|r| f64::from(r.ret)).collect();
    let steps: Vec<f64> = reports.iter().map(|r| r.steps as f64).collect();
    let (return_mean, return_sd) = crate::experiments::four_rooms::mean_sd(&rets);
    let (steps_mean, steps_sd) = crate::experiments::four_rooms::mean_sd(&steps);
    let total: f64 = steps.iter().sum::<f64>().max(1.0);
    let k = reports.first().map_or(0, |r| r.option_steps.len());
    EvalSummary {
        env: env.to_string(),
        episodes: reports.len(),
        version,
        greedy,
        return_mean,
        return_sd,
        steps_mean,
        steps_sd,
        success_rate: reports.iter().filter(|r| r.solved).count() as f64
            / reports.len().max(1) as f64,
        switch_rate: reports.iter().map(|r| r.switches as f64).sum::<f64>() / total,
        option_share: (0..k)
            .map(|o| {
                reports
                    .iter()
                    .map(|r| r.option_steps[o] as f64)
                    .sum::<f64>()
                    / total
            })
            .collect(),
    }
}

/// What `hec eval` runs.
#[derive(Clone, Debug, Default)]
pub struct EvalOptions {
    /// Episodes to run.
    pub episodes: usize,
    /// Seed of the environment and the acting generator.
    pub seed: u64,
    /// Act greedily ([`hec_core::agent::Policy::set_greedy`]).
    pub greedy: bool,
    /// Draw the episodes into this GIF.
    pub render: Option<PathBuf>,
}

/// Runs `o.episodes` episodes of `cfg`'s environment with the parameters in `path`.
pub fn run(cfg: &Config, path: &Path, o: &EvalOptions) -> Result<EvalSummary> {
    if o.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    if let Some(gif) = &o.render {
        // Refused before the episodes run: an environment without a picture, a bad path.
        if hec_core::env::place_map(&cfg.env).is_none() {
            bail!(
                "--render draws Four Rooms and the point mazes, not `{}`",
                cfg.env.name
            );
        }
        if gif.extension().and_then(|e| e.to_str()) != Some("gif") {
            bail!("--render {}: the file must end in .gif", gif.display());
        }
    }
    let params = Arc::new(load_params(path, cfg)?);
    let mut env = crate::make_env(cfg, o.seed)?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let mut record = Record::default();
    let (reports, _) = episodes_into(
        &rt,
        cfg,
        env.as_mut(),
        &params,
        o.episodes,
        o.seed,
        o.greedy,
        &mut record,
    )
    .map_err(|e| {
        // A set from another algorithm or environment fails at the first load.
        e.context(format!("acting with the parameters in {}", path.display()))
    })?;
    if let Some(gif) = &o.render {
        if let Some(dir) = gif.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let frames = crate::render::replay_gif(gif, &cfg.env, &record.episodes())?;
        tracing::info!(path = %gif.display(), frames, "replay written");
    }
    Ok(summarise_policy(
        &cfg.env.name,
        params.version,
        o.greedy,
        &reports,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chunk(traj: u64, first: u32, states: &[f32], option: u32) -> Chunk {
        let mut c = Chunk::new(traj, first, 1, 1);
        for w in states.windows(2) {
            c.push(&[w[0]], option, &[0.0], 0.0, &[w[1]], option, 1, 0, 0);
        }
        c
    }

    /// Chunks of one episode join into its steps (each state once, the end state last), and
    /// episodes come in the order they ran, whatever order the chunks came in.
    #[test]
    fn recorded_chunks_make_episodes_in_order() {
        let record = Record(vec![
            chunk(2, 0, &[10.0, 11.0], 0),
            chunk(1, 2, &[3.0, 4.0, 5.0], 1),
            chunk(1, 0, &[1.0, 2.0, 3.0], 0),
        ]);
        let episodes = record.episodes();
        let states: Vec<Vec<(f32, u32)>> = episodes
            .iter()
            .map(|e| e.iter().map(|(s, o)| (s[0], *o)).collect())
            .collect();
        assert_eq!(
            states,
            vec![
                vec![(1.0, 0), (2.0, 0), (3.0, 1), (4.0, 1), (5.0, 1)],
                vec![(10.0, 0), (11.0, 0)],
            ]
        );
    }
}
