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
//! - [`metrics`]: the Prometheus text endpoint every process can serve.
//! - [`plot`]: PNG plots (learning curves with a ±sd band, option maps on the grid).
//! - [`distributed`]: `hec learner` and `hec actor`, the other two processes.
//! - [`serve`]: `hec memory-server`, the memory as a gRPC process.
//! - [`query`]: `hec query`, memory contents and stats from the command line over gRPC.
//! - [`bench`]: `hec bench` measurements written as JSON under `docs/bench/`.
//! - [`bench_transport`]: `hec bench transport`, our gRPC and shared-memory rates beside
//!   Reverb's.

pub mod bench;
pub mod bench_learner;
pub mod bench_load;
pub mod bench_transport;
pub mod distributed;
pub mod embedded;
pub mod experiment;
pub mod experiment_maze;
pub mod metrics;
pub mod plot;
pub mod query;
pub mod security;
pub mod serve;
