//! The built-in environments by name ([`EnvName`]), the `[env]` section that picks one
//! ([`EnvConfig`]), and the constructors that build the one it names.

use super::{
    tracking, ActionSpace, Env, EnvSpec, FourRooms, FourRoomsConfig, MazeLayout, PointMaze,
    PointMazeConfig, Tracking, TrackingConfig,
};
use serde::{Deserialize, Serialize};
use std::fmt;

/// A built-in environment (an external one is named `gym:<id>` instead, see [`GYM_PREFIX`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum EnvName {
    /// `four-rooms`: Sutton's Four Rooms.
    FourRooms,
    /// `point-umaze`: the point mass in mujoco-maze's U-maze.
    PointUmaze,
    /// `point-wall`: the point mass in the arena with walls.
    PointWall,
    /// `tracking-s1sp1`: active tracking, the training variant.
    TrackingS1sp1,
    /// `tracking-s1mp1`: active tracking with a new target.
    TrackingS1mp1,
    /// `tracking-s1sp2`: active tracking with a new path.
    TrackingS1sp2,
    /// `tracking-s2mp2`: active tracking with a new map, target and path.
    TrackingS2mp2,
}

impl EnvName {
    /// Every built-in environment, in the order the help text lists them.
    pub const ALL: [EnvName; 7] = [
        Self::FourRooms,
        Self::PointUmaze,
        Self::PointWall,
        Self::TrackingS1sp1,
        Self::TrackingS1mp1,
        Self::TrackingS1sp2,
        Self::TrackingS2mp2,
    ];

    /// The name as configurations and command lines spell it.
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::FourRooms => "four-rooms",
            Self::PointUmaze => "point-umaze",
            Self::PointWall => "point-wall",
            Self::TrackingS1sp1 => "tracking-s1sp1",
            Self::TrackingS1mp1 => "tracking-s1mp1",
            Self::TrackingS1sp2 => "tracking-s1sp2",
            Self::TrackingS2mp2 => "tracking-s2mp2",
        }
    }

    /// The built-in environment `name` names (None for any other name, `gym:` ones included).
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|e| e.as_str() == name)
    }

    /// The maze of a point-maze environment, None for the others.
    pub fn maze_layout(self) -> Option<MazeLayout> {
        match self {
            Self::PointUmaze => Some(MazeLayout::UMaze),
            Self::PointWall => Some(MazeLayout::Wall),
            _ => None,
        }
    }

    /// The variant of an active-tracking environment, None for the others.
    pub fn tracking_variant(self) -> Option<tracking::Variant> {
        tracking::variant(self.as_str())
    }

    /// Whether its actions are continuous (the point mazes).
    pub fn is_continuous(self) -> bool {
        self.maze_layout().is_some()
    }
}

impl fmt::Display for EnvName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Names accepted by [`make`], those of [`EnvName::ALL`].
pub const ENV_NAMES: &[&str] = &{
    let mut names = [""; EnvName::ALL.len()];
    let mut i = 0;
    while i < names.len() {
        names[i] = EnvName::ALL[i].as_str();
        i += 1;
    }
    names
};

/// Environment section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// Environment name (four-rooms, point-umaze, point-wall, tracking-s1sp1, tracking-s1mp1,
    /// tracking-s1sp2, tracking-s2mp2).
    pub name: String,
    /// Use the environment's fixed options (Sutton's hallway options) instead of learning them.
    pub fixed_options: bool,
    /// Four Rooms settings.
    pub four_rooms: FourRoomsConfig,
    /// Point-maze settings (point-umaze, point-wall).
    pub point_maze: PointMazeConfig,
    /// Active-tracking settings (the tracking-* environments).
    pub tracking: TrackingConfig,
    /// The shape of an environment that runs outside Rust (`name = "gym:<id>"`: a Gymnasium
    /// environment in the Python actor, `actor/python`); the memory server and learner need
    /// only its shape.
    pub gym: GymSpec,
}

/// Shape of an external (Gymnasium) environment: `hec-gym spec <id>` prints it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct GymSpec {
    /// Length of the (flattened) observation vector.
    pub obs_dim: usize,
    /// Number of discrete actions; 0 for a continuous box (then `low` and `high`).
    pub actions: usize,
    /// Lower bounds of a continuous action box.
    pub low: Vec<f32>,
    /// Upper bounds of a continuous action box.
    pub high: Vec<f32>,
    /// Step cap of an episode (the environment's `max_episode_steps`).
    pub max_steps: usize,
}

/// The prefix of an external environment's name.
pub const GYM_PREFIX: &str = "gym:";

impl GymSpec {
    /// The environment's shape.
    pub fn spec(&self) -> EnvSpec {
        EnvSpec {
            obs_dim: self.obs_dim,
            actions: if self.low.is_empty() {
                ActionSpace::Discrete(self.actions)
            } else {
                ActionSpace::Continuous {
                    low: self.low.clone(),
                    high: self.high.clone(),
                }
            },
            max_steps: self.max_steps,
        }
    }
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            name: EnvName::FourRooms.as_str().into(),
            fixed_options: false,
            four_rooms: FourRoomsConfig::default(),
            point_maze: PointMazeConfig::default(),
            tracking: TrackingConfig::default(),
            gym: GymSpec::default(),
        }
    }
}

impl EnvConfig {
    /// The built-in environment this section names (None for a `gym:` one or an unknown name).
    pub fn builtin(&self) -> Option<EnvName> {
        EnvName::parse(&self.name)
    }
}

/// Builds the built-in environment the configuration's `env.name` names, with its settings
/// (None for an unknown name and for an external `gym:` environment, which runs in Python).
pub fn make(cfg: &EnvConfig, seed: u64) -> Option<Box<dyn Env>> {
    let name = cfg.builtin()?;
    Some(match name {
        EnvName::FourRooms => Box::new(FourRooms::new(cfg.four_rooms.clone(), seed)),
        EnvName::PointUmaze | EnvName::PointWall => Box::new(PointMaze::new(
            name.maze_layout()?,
            cfg.point_maze.clone(),
            seed,
        )),
        EnvName::TrackingS1sp1
        | EnvName::TrackingS1mp1
        | EnvName::TrackingS1sp2
        | EnvName::TrackingS2mp2 => Box::new(Tracking::new(
            name.tracking_variant()?,
            cfg.tracking.clone(),
            seed,
        )),
    })
}

/// The shape of the configured environment: an external one's from its `[env.gym]` spec, a
/// built-in one's from building it. None for an unknown name.
pub fn spec(cfg: &EnvConfig) -> Option<EnvSpec> {
    if cfg.name.starts_with(GYM_PREFIX) {
        return Some(cfg.gym.spec());
    }
    make(cfg, 0).map(|e| e.spec())
}

/// The maze of a point-maze environment name, None for other environments.
pub fn maze_layout(name: &str) -> Option<MazeLayout> {
    EnvName::parse(name).and_then(EnvName::maze_layout)
}

/// Number of Four Rooms cells (for validating a goal).
pub fn four_rooms_cells() -> usize {
    super::four_rooms::NUM_CELLS
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every name parses back to itself, the list of names is the list of variants, and the
    /// constructors build exactly the named environments.
    #[test]
    fn every_name_round_trips_and_builds_its_environment() {
        assert_eq!(ENV_NAMES.len(), EnvName::ALL.len());
        for (name, &text) in EnvName::ALL.iter().zip(ENV_NAMES) {
            assert_eq!(EnvName::parse(text), Some(*name));
            assert_eq!(name.to_string(), text);
            let cfg = EnvConfig {
                name: text.into(),
                ..EnvConfig::default()
            };
            assert!(make(&cfg, 1).is_some(), "{text}");
            let continuous = matches!(spec(&cfg).unwrap().actions, ActionSpace::Continuous { .. });
            assert_eq!(continuous, name.is_continuous(), "{text}");
        }
        assert_eq!(EnvName::parse("gym:CartPole-v1"), None);
        assert_eq!(EnvName::parse("four_rooms"), None);
    }
}
