//! # hec: Hierarchical Episodic Control as a service
//!
//! The root package: the one CLI (`src/main.rs`, which only parses and dispatches) and the
//! pieces it drives.
//!
//! ## Where things live
//!
//! The processes:
//! - [`embedded`]: one training run with actor, memory and learner as tasks of one process,
//!   talking over in-process channels through the same interfaces the distributed mode uses.
//! - [`serve`]: `hec memory-server`, the memory as a gRPC process.
//! - [`distributed`]: `hec learner` and `hec actor`, the other two processes.
//! - [`security`]: the token and TLS flags every process shares.
//!
//! What they serve and write:
//! - [`metrics`]: the Prometheus text endpoint every process can serve.
//! - [`dashboard`]: the live page (`GET /`) and its JSON (`/api/status`) on the memory
//!   server's and the learner's metrics port.
//! - [`tensorboard`]: TensorBoard event files of episodes and learner progress.
//!
//! Tools:
//! - [`query`]: `hec query`, memory contents and stats from the command line over gRPC.
//! - [`eval`]: `hec eval`, a trained policy's episodes (and their replay, [`render`]).
//! - [`render`]: pictures of the built-in worlds and of episodes in them.
//!
//! Measuring:
//! - [`experiments`]: the paper's experiments, one module each with the same driver shape,
//!   and their plots.
//! - [`bench`]: `hec bench` measurements that run the peer beside us and write JSON under
//!   `docs/bench/`, one submodule per larger benchmark.
//! - [`abuse`]: hostile clients written from the protocol alone (raw HTTP/2 gRPC calls),
//!   for `hec bench abuse` and the abuse tests.

pub mod abuse;
pub mod bench;
pub mod dashboard;
pub mod distributed;
pub mod embedded;
pub mod eval;
pub mod experiments;
pub mod metrics;
pub mod query;
pub mod render;
pub mod security;
pub mod serve;
pub mod tensorboard;

/// The configuration flags every command that runs an agent shares: an algorithm's defaults
/// on an environment, overridden key by key by a TOML file.
#[derive(clap::Args, Debug, Clone)]
pub struct ConfigArgs {
    /// Environment: four-rooms, point-umaze, point-wall, tracking-s1sp1, tracking-s1mp1,
    /// tracking-s1sp2, tracking-s2mp2, or gym:<id> with its [env.gym] spec in --config
    /// (default: the config's env.name, else four-rooms).
    #[arg(long)]
    pub env: Option<String>,
    /// Algorithm: optionem, oc, moc or ac (discrete); optionem, oc, moc, gem or td3
    /// (continuous). Every process of one run takes the same.
    #[arg(long, default_value = "optionem")]
    pub algo: String,
    /// A TOML file overriding the algorithm's defaults, key by key.
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
}

impl ConfigArgs {
    /// The configuration these flags name, validated.
    pub fn load(&self) -> anyhow::Result<hec_core::config::Config> {
        let algo = hec_core::config::AlgoName::parse(&self.algo)?;
        let text = read_config(&self.config)?;
        Ok(hec_core::config::Config::load_for(
            Some(algo),
            self.env.as_deref(),
            text.as_deref(),
        )?)
    }
}

/// The text of the TOML file at `path`, if one is given.
pub fn read_config(path: &Option<std::path::PathBuf>) -> anyhow::Result<Option<String>> {
    use anyhow::Context;
    path.as_ref()
        .map(|p| {
            std::fs::read_to_string(p).with_context(|| format!("reading config {}", p.display()))
        })
        .transpose()
}

/// The configured environment's shape (an external `gym:` one's from its `[env.gym]` spec).
pub fn env_spec(cfg: &hec_core::config::Config) -> anyhow::Result<hec_core::env::EnvSpec> {
    hec_core::env::spec(&cfg.env)
        .ok_or_else(|| anyhow::anyhow!("unknown environment `{}`", cfg.env.name))
}

/// Builds the configured built-in environment; an external `gym:` one runs only in the Python
/// actor, which this says.
pub fn make_env(
    cfg: &hec_core::config::Config,
    seed: u64,
) -> anyhow::Result<Box<dyn hec_core::env::Env>> {
    if let Some(id) = cfg.gym_id() {
        anyhow::bail!(
            "environment `gym:{id}` is a Gymnasium environment: it runs in the Python actor \
             (pip install actor/python; hec-gym actor --env {id} ...), while hec memory-server \
             and hec learner take its [env.gym] spec"
        );
    }
    hec_core::env::make(&cfg.env, seed)
        .ok_or_else(|| anyhow::anyhow!("unknown environment `{}`", cfg.env.name))
}

/// How the CLI prints an error: its message, then each cause the message before it does not
/// already name. The project's errors name their cause in their message and also keep it as
/// their typed `source()` (for programs that inspect the chain); printing both would repeat
/// the cause, so a cause whose text the message above it contains is shown once, there.
pub fn error_report(e: &anyhow::Error) -> String {
    let mut out = e.to_string();
    let mut above = out.clone();
    let mut causes = Vec::new();
    for cause in e.chain().skip(1) {
        let text = cause.to_string();
        if !above.contains(&text) {
            causes.push(text.clone());
        }
        above = text;
    }
    match causes.as_slice() {
        [] => {}
        [one] => out.push_str(&format!("\n\nCaused by:\n    {one}")),
        many => {
            out.push_str("\n\nCaused by:");
            for (i, c) in many.iter().enumerate() {
                out.push_str(&format!("\n    {i}: {c}"));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::error_report;
    use anyhow::Context;

    #[test]
    fn a_cause_the_message_names_is_printed_once_and_a_context_keeps_its_cause() {
        let bad = hec_core::config::Config::from_toml("[algo]\nnope = 1").unwrap_err();
        let text = bad.to_string();
        assert!(std::error::Error::source(&bad).is_some(), "a typed source");
        // The message names its cause: the report shows it once.
        let report = error_report(&anyhow::Error::new(bad.clone()));
        assert_eq!(report, text);
        // A context above it names nothing below: the chain follows, the toml cause once.
        let report = error_report(&Err::<(), _>(bad).context("loading run.toml").unwrap_err());
        assert!(
            report.starts_with("loading run.toml\n\nCaused by:\n    "),
            "{report}"
        );
        assert_eq!(report.matches("unknown field").count(), 1, "{report}");
        assert!(report.contains(&text), "{report}");
    }
}
