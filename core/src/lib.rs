//! # hec-core: OptionEM as a pure library
//!
//! Hierarchical Episodic Control (OptionEM): option-critic with a generalizable episodic
//! memory, twin networks and implicit memory planning. No I/O lives here; the memory server,
//! learner and actor crates put this code behind their transports.
//!
//! ## Layout
//!
//! - [`nn`]: a small MLP on nalgebra (f32) with LayerNorm, multi-head outputs, backward with
//!   input gradients, Adam, soft target updates, flat versioned parameter vectors.
//! - [`planning`]: the hierarchical implicit memory planner (O(T) twin cross-estimate) and the
//!   O(T²) reference definition it is tested against.
//! - [`trajectory`]: step records, chunks and batches exchanged by actor, memory and learner.
//! - [`env`]: the Gymnasium-like environment trait, Four Rooms, Sutton's hallway options.
//! - [`agent`]: OptionEM, option-critic and actor-critic behind one acting/learning interface.
//! - [`exact`]: exact expected episode length of an option policy on Four Rooms (a known MDP).
//! - [`config`]: the typed configuration, with validation that names the bad field.

pub mod agent;
pub mod config;
pub mod env;
pub mod exact;
pub mod nn;
pub mod planning;
pub mod trajectory;
