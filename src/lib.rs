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
