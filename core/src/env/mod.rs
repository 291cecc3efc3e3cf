//! Environments behind a Gymnasium-like trait: `reset` with a seed, `step` returning the reward
//! and the terminal / truncated flags, observations written into a caller's buffer so the
//! acting loop does not allocate.

mod four_rooms;
pub mod point_maze;
pub mod tracking;

pub use four_rooms::{
    FourRooms, FourRoomsConfig, HallwayOptions, ObsEncoding, HALLWAYS, LAYOUT, NUM_CELLS,
};
pub use point_maze::{MazeLayout, MazeReward, PointMaze, PointMazeConfig};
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

/// Builds the built-in environment the configuration's `env.name` names, with its settings
/// (None for an unknown name and for an external `gym:` environment, which runs in Python).
pub fn make(cfg: &crate::config::EnvConfig, seed: u64) -> Option<Box<dyn Env>> {
    match cfg.name.as_str() {
        "four-rooms" => Some(Box::new(FourRooms::new(cfg.four_rooms.clone(), seed))),
        "point-umaze" => Some(Box::new(PointMaze::new(
            MazeLayout::UMaze,
            cfg.point_maze.clone(),
            seed,
        ))),
        "point-wall" => Some(Box::new(PointMaze::new(
            MazeLayout::Wall,
            cfg.point_maze.clone(),
            seed,
        ))),
        other => tracking::variant(other)
            .map(|v| Box::new(Tracking::new(v, cfg.tracking.clone(), seed)) as Box<dyn Env>),
    }
}

/// The shape of the configured environment: an external one's from its `[env.gym]` spec, a
/// built-in one's from building it. None for an unknown name.
pub fn spec(cfg: &crate::config::EnvConfig) -> Option<EnvSpec> {
    if cfg.name.starts_with(crate::config::GYM_PREFIX) {
        return Some(cfg.gym.spec());
    }
    make(cfg, 0).map(|e| e.spec())
}

/// The maze of a point-maze environment name, None for other environments.
pub fn maze_layout(name: &str) -> Option<MazeLayout> {
    match name {
        "point-umaze" => Some(MazeLayout::UMaze),
        "point-wall" => Some(MazeLayout::Wall),
        _ => None,
    }
}

/// Number of Four Rooms cells (for validating a goal).
pub fn four_rooms_cells() -> usize {
    four_rooms::NUM_CELLS
}

/// Names accepted by [`make`].
pub const ENV_NAMES: &[&str] = &[
    "four-rooms",
    "point-umaze",
    "point-wall",
    "tracking-s1sp1",
    "tracking-s1mp1",
    "tracking-s1sp2",
    "tracking-s2mp2",
];

/// Decodes an observation to its place on a [`PlaceMap`].
type PlaceOf = Box<dyn Fn(&[f32]) -> Option<usize> + Send + Sync>;

/// Where an observation of a built-in 2D task lies on its map: the places (Four Rooms' cells,
/// a point maze's bins), each at a (row, column) of a `rows` × `cols` grid with row 0 at the
/// top. What the memory server's dashboard draws its option map on.
pub struct PlaceMap {
    /// Grid rows.
    pub rows: usize,
    /// Grid columns.
    pub cols: usize,
    /// (row, column) of each place.
    pub cells: Vec<(usize, usize)>,
    place: PlaceOf,
}

impl PlaceMap {
    /// The place of observation `obs` (None: not on the map, e.g. a wrong length).
    pub fn place(&self, obs: &[f32]) -> Option<usize> {
        (self.place)(obs).filter(|&p| p < self.cells.len())
    }
}

impl std::fmt::Debug for PlaceMap {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PlaceMap")
            .field("rows", &self.rows)
            .field("cols", &self.cols)
            .field("places", &self.cells.len())
            .finish()
    }
}

/// The map of the configured environment, for Four Rooms and the point mazes (None for other
/// environments).
pub fn place_map(cfg: &crate::config::EnvConfig) -> Option<PlaceMap> {
    if cfg.name == "four-rooms" {
        let enc = cfg.four_rooms.obs;
        let dim = enc.dim();
        return Some(PlaceMap {
            rows: 13,
            cols: 13,
            cells: FourRooms::cell_positions(),
            place: Box::new(move |obs| (obs.len() == dim).then(|| FourRooms::cell_of(obs, enc))),
        });
    }
    let layout = maze_layout(&cfg.name)?;
    let maze = PointMaze::new(layout, cfg.point_maze.clone(), 0)
        .map()
        .clone();
    let (rows, cols) = maze.bins();
    let dim = PointMaze::new(layout, cfg.point_maze.clone(), 0)
        .spec()
        .obs_dim;
    Some(PlaceMap {
        rows,
        cols,
        // Bins count rows up from the maze's lower edge; the map's row 0 is the top.
        cells: (0..rows * cols)
            .map(|i| (rows - 1 - i / cols, i % cols))
            .collect(),
        place: Box::new(move |obs| (obs.len() == dim).then(|| maze.bin_of([obs[0], obs[1]]))),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every Four Rooms cell's observation (both encodings) lands on that cell's place, and a
    /// point maze's start lands on the bin of its position; other tasks have no map.
    #[test]
    fn place_maps_put_observations_where_the_agent_is() {
        let mut cfg = crate::config::Config::defaults_for(crate::config::AlgoName::Optionem).env;
        for enc in [ObsEncoding::Onehot, ObsEncoding::Coords] {
            cfg.four_rooms.obs = enc;
            let map = place_map(&cfg).expect("four rooms has a map");
            assert_eq!((map.rows, map.cols, map.cells.len()), (13, 13, 104));
            let mut obs = vec![0.0; enc.dim()];
            for cell in 0..104 {
                FourRooms::obs_of(cell, enc, &mut obs);
                assert_eq!(map.place(&obs), Some(cell), "{enc:?} cell {cell}");
            }
            assert_eq!(map.place(&[0.5; 7]), None, "a wrong length is off the map");
        }
        cfg.name = "point-umaze".into();
        let map = place_map(&cfg).expect("the U-maze has a map");
        let mut env = make(&cfg, 3).unwrap();
        let mut obs = vec![0.0; env.spec().obs_dim];
        env.reset(Some(3), &mut obs);
        let maze = PointMaze::new(MazeLayout::UMaze, cfg.point_maze.clone(), 0);
        let bin = maze.map().bin_of([obs[0], obs[1]]);
        assert_eq!(map.place(&obs), Some(bin));
        let (r, c) = map.cells[bin];
        assert!(r < map.rows && c < map.cols);
        cfg.name = "tracking-s1sp1".into();
        assert!(place_map(&cfg).is_none());
    }
}
