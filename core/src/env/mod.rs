//! Environments behind a Gymnasium-like trait: `reset` with a seed, `step` returning the reward
//! and the terminal / truncated flags, observations written into a caller's buffer so the
//! acting loop does not allocate.
//!
//! ## Where things live
//!
//! - this file: the [`Env`] trait, its shapes ([`EnvSpec`], [`ActionSpace`]) and the
//!   designer's [`FixedOptions`];
//! - `registry.rs`: the built-in environments by name ([`EnvName`]), the `[env]` section
//!   ([`EnvConfig`], [`GymSpec`] for external ones) and [`make`];
//! - `four_rooms.rs`, `point_maze.rs`, `tracking.rs`: the environments;
//! - `place_map.rs`: where an observation lies on a 2D task's map (the dashboard's option map).

mod four_rooms;
mod place_map;
pub mod point_maze;
mod registry;
pub mod tracking;

pub use four_rooms::{
    FourRooms, FourRoomsConfig, HallwayOptions, ObsEncoding, HALLWAYS, LAYOUT, NUM_CELLS,
};
pub use place_map::{place_map, PlaceMap};
pub use point_maze::{MazeLayout, MazeReward, PointMaze, PointMazeConfig};
pub use registry::{
    four_rooms_cells, make, maze_layout, spec, EnvConfig, EnvName, GymSpec, ENV_NAMES, GYM_PREFIX,
};
pub use tracking::{Tracking, TrackingConfig};

/// The action space of an environment.
#[derive(Clone, Debug, PartialEq)]
pub enum ActionSpace {
    /// `n` discrete actions; an action vector holds the index as f32.
    Discrete(usize),
    /// A box of `low.len()` continuous dimensions.
    Continuous {
        /// Lower bounds.
        low: Vec<f32>,
        /// Upper bounds.
        high: Vec<f32>,
    },
}

impl ActionSpace {
    /// Length of an action vector.
    pub fn dim(&self) -> usize {
        match self {
            Self::Discrete(_) => 1,
            Self::Continuous { low, .. } => low.len(),
        }
    }
}

/// Shape of an environment.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvSpec {
    /// Length of an observation vector.
    pub obs_dim: usize,
    /// What an action is.
    pub actions: ActionSpace,
    /// Step cap after which an episode is truncated.
    pub max_steps: usize,
}

/// What one step returns besides the next observation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOutcome {
    /// r_t.
    pub reward: f32,
    /// The episode truly ended (stop bootstrapping).
    pub terminal: bool,
    /// The step cap cut the episode (keep bootstrapping).
    pub truncated: bool,
}

/// A Gymnasium-like environment.
pub trait Env: Send {
    /// Observation and action shapes.
    fn spec(&self) -> EnvSpec;
    /// Starts an episode; `seed` reseeds the environment's generator (None: continue its stream).
    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]);
    /// Applies `action` and writes s_{t+1} into `obs`.
    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> StepOutcome;
    /// Whether the episode that just ended succeeded, where success is not the same as
    /// ending in a terminal state (tracking: 500 steps tracked, which is a truncation, while
    /// a terminal step is a failure). None: success is reaching a terminal state.
    fn success(&self) -> Option<bool> {
        None
    }
    /// A discrete id of the current state, where the environment has one (grid cell).
    fn state_id(&self) -> Option<usize> {
        None
    }
    /// The goal state's id and the slip probability in force, where the environment is a
    /// known grid MDP (Four Rooms): what an exact evaluation of a policy needs.
    fn grid_task(&self) -> Option<(usize, f32)> {
        None
    }
}

/// Options given by the designer and kept fixed (the paper's fixed-options setting): their
/// policies, terminations and initiation sets, read from observations.
pub trait FixedOptions: Send + Sync {
    /// Number of options.
    fn num_options(&self) -> usize;
    /// Options whose initiation set holds the state of `obs`, one bit each.
    fn mask(&self, obs: &[f32]) -> u64;
    /// The primitive action option `option` takes at `obs`.
    fn action(&self, option: usize, obs: &[f32]) -> usize;
    /// β(s, ω): probability that `option` terminates at `obs`.
    fn termination(&self, option: usize, obs: &[f32]) -> f32;
}
