//! # hec-memory: the episodic memory table
//!
//! The memory server's state: every transition the actors pushed, stitched back into
//! trajectories, each step carrying the twin returns R¹, R² that hierarchical implicit memory
//! planning assigns it (see `hec_core::planning`). Learners sample batches from it; when the
//! target nets move, the whole table is re-planned.
//!
//! ## Layout
//!
//! - [`table`]: [`EpisodicMemory`], the preallocated ring of transitions with its trajectory
//!   links and index: insert (validate, evaluate, store, evict, re-plan the trajectory),
//!   uniform sampling, the insertion-order cursor for on-policy learners, full re-planning.
//! - [`actor_ids`]: the counter that hands every actor's environment loops ids of their own.
//! - [`config`]: [`MemoryConfig`], the sizes and planning constants.
//! - `validate`: the checks an incoming chunk must pass before anything is stored.
//! - [`grpc`] and [`shm`]: the gRPC and iceoryx2 shared-memory front ends, both feeding
//!   the one [`MemoryHandle`].
//! - [`persist`]: snapshots and the log of acknowledged chunks in a data directory, and
//!   recovery from them.
//! - [`error`]: [`MemoryError`], one variant per way an input can be wrong, each message
//!   naming the field and the values (they become gRPC `INVALID_ARGUMENT` messages).
//! - [`bench`](mod@bench): [`bench_planning`], the O(T) planner against the O(T²) definition.
//!
//! ## How data flows
//!
//! ```text
//! Chunk ──validate──▶ bootstrap new s′ (target nets) ──▶ ring slots (evicting the oldest)
//!                                                          │ re-walk the trajectory (plan_linear)
//! Batch ◀──sample / recent── slots with R¹, R² ◀───────────┘
//! replan(targets): every slot's s′ in batches ──▶ B¹, B² ──▶ walk every trajectory once
//! ```

pub mod actor_ids;
pub mod bench;
pub mod config;
pub mod error;
#[cfg(feature = "server")]
pub mod grpc;
pub mod limiter;
pub mod persist;
pub mod service;
#[cfg(feature = "shm")]
pub mod shm;
pub mod table;
mod validate;

pub use actor_ids::{ActorIdError, ActorIds, MAX_ACTOR_ID};
pub use bench::{bench_planning, PlanningBench};
pub use config::{Footprint, MemoryConfig};
pub use error::MemoryError;
pub use limiter::RateLimiter;
pub use persist::{Durability, PersistConfig, PersistError, RecoveryReport};
pub use service::{
    spawn, spawn_persistent, BootstrapFactory, InsertAck, MemoryHandle, MemoryStats, ReplanMode,
    RequestError, ServiceConfig, SpawnError, Stopped, MAX_WAITING_INSERTS,
    MAX_WAITING_INSERT_BYTES,
};
pub use table::{
    EpisodicMemory, InsertOutcome, NearTransition, PlannedStep, ReplanStats, TrajectorySummary,
};
