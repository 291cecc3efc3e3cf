//! # hec: Hierarchical Episodic Control as a service
//!
//! The root package: the one CLI (`src/main.rs`) and the pieces it drives.
//!
//! ## Layout
//!
//! - [`embedded`]: one training run with actor, memory and learner as tasks of one process,
//!   talking over in-process channels through the same interfaces the distributed mode uses.
//! - [`experiment`]: many seeded runs of several algorithms (the paper's Four Rooms figure),
//!   statistics, CSVs, plots and the results JSON.
//! - [`experiment_ant`]: `hec experiment ant-maze`, the MuJoCo Ant tasks through Python actors.
//! - [`experiment_atari`]: `hec experiment atari-timing`, training time per 1000 steps of GEM
//!   and OptionEM on the 57 Atari games through vectorised Python actors.
//! - [`metrics`]: the Prometheus text endpoint every process can serve.
//! - [`dashboard`]: the live page (`GET /`) and its JSON (`/api/status`) on the memory
//!   server's and the learner's metrics port.
//! - [`plot`]: PNG plots (learning curves with a ±sd band, option maps on the grid).
//! - [`distributed`]: `hec learner` and `hec actor`, the other two processes.
//! - [`serve`]: `hec memory-server`, the memory as a gRPC process.
//! - [`query`]: `hec query`, memory contents and stats from the command line over gRPC.
//! - [`abuse`]: hostile clients written from the protocol alone (raw HTTP/2 gRPC calls),
//!   for `hec bench abuse` and the abuse tests.
//! - [`bench_abuse`]: `hec bench abuse`, a training run through the memory server with and
//!   without attackers beside it.
//! - [`bench`]: `hec bench` measurements written as JSON under `docs/bench/`.
//! - [`bench_transport`]: `hec bench transport`, our gRPC and shared-memory rates beside
//!   Reverb's.

pub mod abuse;
pub mod bench;
pub mod bench_abuse;
pub mod bench_learner;
pub mod bench_load;
pub mod bench_scaling;
pub mod bench_transport;
pub mod dashboard;
pub mod distributed;
pub mod embedded;
pub mod eval;
pub mod experiment;
pub mod experiment_ant;
pub mod experiment_atari;
pub mod experiment_maze;
pub mod experiment_tracking;
pub mod metrics;
pub mod plot;
pub mod query;
pub mod render;
pub mod security;
pub mod serve;
pub mod tensorboard;
pub mod tune;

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
