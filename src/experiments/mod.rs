//! The paper's experiments: many seeded runs of several algorithms, their statistics, CSVs,
//! plots and results JSON.
//!
//! ## Where things live
//!
//! Every experiment has the same driver shape: `drive(ExperimentArgs)` in its module checks
//! the arguments that concern it, builds its spec and runs it; [`run`] dispatches on
//! [`ExperimentName`].
//!
//! - [`four_rooms`]: Four Rooms (learned or fixed options, the non-stationary protocol);
//!   [`tune`]: its tuning search (`--tune`);
//! - [`maze`]: the point mazes (`point-umaze`, `point-wall`), and the maze tables and
//!   variants that [`ant`] shares;
//! - [`ant`]: the MuJoCo Ant mazes through Python actors;
//! - [`atari`]: the Atari training-time summary through vectorised Python actors;
//! - [`tracking`]: active tracking with many actor processes;
//! - [`plot`]: the PNG plots every experiment draws.

pub mod ant;
pub mod atari;
pub mod four_rooms;
pub mod maze;
pub mod plot;
pub mod tracking;
pub mod tune;

use anyhow::{bail, Result};
use hec_core::config::AlgoName;
use std::path::PathBuf;

/// The experiments `hec experiment` runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ExperimentName {
    /// Sutton's Four Rooms.
    FourRooms,
    /// The point mass in the U-maze.
    PointUmaze,
    /// The point mass in the arena with walls.
    PointWall,
    /// The MuJoCo Ant mazes.
    AntMaze,
    /// Atari training time per 1000 steps, GEM against OptionEM.
    AtariTiming,
    /// Active tracking.
    Tracking,
}

impl ExperimentName {
    /// The name as the command line spells it (the environment's, for the built-in ones).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::FourRooms => "four-rooms",
            Self::PointUmaze => "point-umaze",
            Self::PointWall => "point-wall",
            Self::AntMaze => "ant-maze",
            Self::AtariTiming => "atari-timing",
            Self::Tracking => "tracking",
        }
    }
}

/// `hec experiment`'s arguments (each experiment reads those that concern it).
#[derive(clap::Args, Debug)]
pub struct ExperimentArgs {
    /// Which experiment.
    pub name: ExperimentName,
    /// Algorithms, comma separated (default: optionem,moc,oc,ac on four-rooms;
    /// optionem,oc,moc,gem,td3 on the point mazes).
    #[arg(long, value_delimiter = ',')]
    pub algos: Option<Vec<String>>,
    /// Mazes: draw the learning curves again from the runs' CSVs under --out, without training;
    /// atari-timing: rewrite the Markdown table from the results JSON.
    #[arg(long)]
    pub replot: bool,
    /// Mazes: the numbers of options of OptionEM and option-critic.
    #[arg(long, value_delimiter = ',', default_value = "2,4,8")]
    pub options: Vec<usize>,
    /// Runs (seeds) per algorithm (default: 10 on four-rooms, 5 on the mazes).
    #[arg(long)]
    pub runs: Option<usize>,
    /// Episodes per run (default: 500 on four-rooms, 100 on the mazes).
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Fixed hallway options (only the option values are learned).
    #[arg(long)]
    pub fixed_options: bool,
    /// four-rooms: the non-stationary protocol (at half the episodes the goal moves to one of
    /// cells 74, 75, 84, 85 and the slip rises to 0.45).
    #[arg(long)]
    pub nonstationary: bool,
    /// four-rooms: run the tuning search instead (the same budget for every algorithm,
    /// successive halving on seeds 100-115; writes docs/results/four-rooms-tuning.json unless
    /// --json says otherwise).
    #[arg(long)]
    pub tune: bool,
    /// --tune: points per algorithm (the paper's Table 1 point included).
    #[arg(long, default_value_t = 12)]
    pub tune_points: usize,
    /// --tune: points of an algorithm with options that switch on more than this share of
    /// their steps rank after those that do not (1: no constraint).
    #[arg(long, default_value_t = 0.5)]
    pub tune_max_switch_rate: f64,
    /// --tune: which stage. 1: the first search (entropy, learning rates, temperature, ξ, the
    /// termination advantage, η, the target period). 2: from the defaults (stage 1's winners),
    /// the warm-up (`train.learning_starts`) for every algorithm and, for OptionEM, the replay
    /// ratio with its policy and termination periods scaled, the target cadence and the
    /// planner; with --fixed-options the warm-up only.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=2))]
    pub tune_stage: u8,
    /// Base seed (run r uses seed + r).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// A TOML file applied over every algorithm's defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Directory for per-run CSVs and plots.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The results JSON (other settings in it are kept; default
    /// docs/results/four-rooms.json, or docs/results/point-maze.json for the mazes).
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Parallel runs (default: the number of cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// ant-maze: the Ant tasks, comma separated.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "ant-umaze,ant-smaze,ant-wall"
    )]
    pub ant_envs: Vec<String>,
    /// ant-maze: the step cap of an episode.
    #[arg(long, default_value_t = 1000)]
    pub max_steps: usize,
    /// ant-maze: walls of Ant-Wall.
    #[arg(long, default_value_t = 2)]
    pub walls: usize,
    /// ant-maze, atari-timing: the Python with hec_gym[mujoco] or hec_gym[atari] (default:
    /// $HEC_PYTHON, else .venv/bin/python).
    #[arg(long)]
    pub python: Option<PathBuf>,
    /// atari-timing: the games, comma separated, or `all` (the 57 of the Atari-57 benchmark).
    #[arg(long, value_delimiter = ',', default_value = "all")]
    pub games: Vec<String>,
    /// atari-timing: environment steps per run (all copies together).
    #[arg(long, default_value_t = 10_000)]
    pub steps: usize,
    /// atari-timing: copies of the game the actor process steps at once.
    #[arg(long, default_value_t = 4)]
    pub num_envs: usize,
    /// atari-timing: a game is cut after this many agent steps.
    #[arg(long, default_value_t = 1250)]
    pub max_game_steps: usize,
    /// atari-timing: OptionEM's number of options (GEM runs one).
    #[arg(long, default_value_t = 4)]
    pub atari_options: usize,
    /// atari-timing: games of the random policy per game.
    #[arg(long, default_value_t = 3)]
    pub random_games: usize,
    /// tracking: actor processes per run.
    #[arg(long, default_value_t = 6)]
    pub actors: usize,
    /// tracking: training steps per actor, the run's budget (each actor stops after the
    /// episode in which it reaches them; --episodes still caps the episodes).
    #[arg(long)]
    pub actor_steps: Option<usize>,
    /// tracking: validation episodes per parameter snapshot validated.
    #[arg(long, default_value_t = 10)]
    pub validation_episodes: usize,
    /// tracking: environment steps (all actors together) between the parameter snapshots
    /// that are validated (the same points of training for every algorithm).
    #[arg(long, default_value_t = 3000)]
    pub validate_every_steps: usize,
    /// tracking: test episodes per variant.
    #[arg(long, default_value_t = 20)]
    pub test_episodes: usize,
}

/// Runs the experiment `args.name` names.
pub fn run(args: ExperimentArgs) -> Result<()> {
    match args.name {
        ExperimentName::FourRooms => four_rooms::drive(args),
        ExperimentName::PointUmaze | ExperimentName::PointWall => maze::drive(args),
        ExperimentName::AntMaze => ant::drive(args),
        ExperimentName::AtariTiming => atari::drive(args),
        ExperimentName::Tracking => tracking::drive(args),
    }
}

/// The Python interpreter with hec_gym: `--python`, else `$HEC_PYTHON`, else `.venv/bin/python`.
pub(crate) fn python_of(flag: Option<PathBuf>) -> PathBuf {
    flag.or_else(|| std::env::var_os("HEC_PYTHON").map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from(".venv/bin/python"))
}

/// The defaults of [`GridRuns`] per experiment.
pub(crate) struct GridDefaults {
    /// Comma-separated algorithms.
    pub(crate) algos: &'static str,
    /// Runs per variant.
    pub(crate) runs: usize,
    /// Episodes per run.
    pub(crate) episodes: usize,
}

impl GridDefaults {
    /// Four Rooms.
    pub(crate) const FOUR_ROOMS: Self = Self {
        algos: "optionem,moc,oc,ac",
        runs: 10,
        episodes: 500,
    };
    /// The point mazes.
    pub(crate) const MAZE: Self = Self {
        algos: "optionem,oc,moc,gem,td3",
        runs: 5,
        episodes: 100,
    };
    /// The Ant mazes (each run a memory server, a learner and a MuJoCo actor).
    pub(crate) const ANT: Self = Self {
        algos: "optionem,oc,gem,td3",
        runs: 2,
        episodes: 40,
    };
}

/// What the grid experiments (Four Rooms, the point and the Ant mazes) share: the algorithms
/// (`--algos`, else the experiment's defaults), the runs, the episodes per run and the
/// parallel jobs.
pub(crate) struct GridRuns {
    pub(crate) algos: Vec<AlgoName>,
    pub(crate) runs: usize,
    pub(crate) episodes: usize,
    pub(crate) jobs: usize,
}

impl GridRuns {
    /// Reads them from `args`, with `defaults` for what they leave out.
    pub(crate) fn of(args: &ExperimentArgs, defaults: GridDefaults) -> Result<Self> {
        let algos = args
            .algos
            .clone()
            .unwrap_or_else(|| defaults.algos.split(',').map(String::from).collect())
            .iter()
            .map(|a| AlgoName::parse(a.trim()))
            .collect::<Result<Vec<_>, _>>()?;
        let runs = args.runs.unwrap_or(defaults.runs);
        let episodes = args.episodes.unwrap_or(defaults.episodes);
        if runs == 0 || episodes == 0 {
            bail!("--runs and --episodes must be at least 1");
        }
        let jobs = args
            .jobs
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
        Ok(Self {
            algos,
            runs,
            episodes,
            jobs,
        })
    }
}
