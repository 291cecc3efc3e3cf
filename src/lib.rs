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
//! - [`plot`]: PNG plots (learning curves with a ±sd band, option maps on the grid).
//! - [`bench`]: `hec bench` measurements written as JSON under `docs/bench/`.

pub mod bench;
pub mod embedded;
pub mod experiment;
pub mod plot;
