//! Continuous point-mass mazes, native and fast: the geometry and rewards of mujoco-maze's
//! PointUMaze, and a wall maze with walls placed at random between start and goal (the
//! paper's Ant-Wall idea, for the point robot).
//!
//! The maze is a grid of square cells of side [`SCALE`] (4, as mujoco-maze scales mazes for the
//! point robot); the robot starts at the centre of its cell, which is the world origin, and a
//! cell at grid row `i`, column `j` is centred at `x = (j − j₀)·SCALE`, `y = (i − i₀)·SCALE`.
//! The robot is a disc of radius 0.4 with a heading θ. An action is `(forward, turn)` in
//! `[−1, 1] × [−0.25, 0.25]`: θ turns first, then the disc moves `forward` along θ. A move that
//! would overlap a block slides along it (the x part, else the y part) or stays put, as the
//! manual collision of the rllab / mujoco-maze point robot does. The goal is reached within
//! 0.6 of its position, which ends the episode. Dense reward: `−distance to goal / SCALE` per
//! step; sparse: 1 at the goal, −0.0001 elsewhere. Observation (7): x, y, θ, the step's
//! displacement dx, dy, dθ (the velocities, per step), and `t / 1000`. Episodes are cut at
//! `max_steps` (1000).

use super::{ActionSpace, Env, EnvSpec, StepOutcome};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::f32::consts::PI;

/// Side of a maze cell (mujoco-maze's point scaling).
pub const SCALE: f32 = 4.0;
/// Radius of the point robot.
pub const RADIUS: f32 = 0.4;
/// Distance to the goal within which it counts as reached.
pub const GOAL_THRESHOLD: f32 = 0.6;
/// Length of an observation.
pub const OBS_DIM: usize = 7;
/// Bounds of an action: forward speed, turn.
pub const ACTION_HIGH: [f32; 2] = [1.0, 0.25];
/// Side of a bin of [`PointMaze::state_id`] (half a cell).
pub const BIN: f32 = SCALE / 2.0;

/// mujoco-maze's U-maze: `#` block, `.` free, `R` robot start, `G` goal.
pub const U_MAZE: [&str; 5] = ["#####", "#R..#", "###.#", "#G..#", "#####"];

/// The open arena of the wall maze, before its random walls.
pub const WALL_ARENA: [&str; 5] = [
    "#########",
    "#R......#",
    "#.......#",
    "#......G#",
    "#########",
];

/// Which maze.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum MazeLayout {
    /// mujoco-maze's PointUMaze.
    #[default]
    UMaze,
    /// The arena with walls at random between start and goal.
    Wall,
}

/// The reward of a step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum MazeReward {
    /// `−distance to goal / SCALE` (mujoco-maze's DistReward tasks).
    #[default]
    Dense,
    /// 1 at the goal, −0.0001 elsewhere (mujoco-maze's GoalReward tasks).
    Sparse,
}

/// Point-maze settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PointMazeConfig {
    /// Dense or sparse reward.
    pub reward: MazeReward,
    /// Step cap (truncation).
    pub max_steps: usize,
    /// Wall maze: how many walls (each closes a column of the arena but for one cell).
    pub walls: usize,
    /// Wall maze: the seed that places the walls. Fixed per run, so every actor of a run sees
    /// the same maze, whatever its own seed.
    pub wall_seed: u64,
}

impl Default for PointMazeConfig {
    fn default() -> Self {
        Self {
            reward: MazeReward::Dense,
            max_steps: 1000,
            walls: 2,
            wall_seed: 0,
        }
    }
}

/// Most walls the arena takes (its inner columns between start and goal, one apart).
pub const MAX_WALLS: usize = 3;

/// The cell grid of a maze: blocks, the start and the goal, in world coordinates.
#[derive(Clone, Debug, PartialEq)]
pub struct MazeMap {
    /// `rows[i][j]`: true where grid cell (i, j) is a block.
    pub blocks: Vec<Vec<bool>>,
    /// Grid cell of the start (row, column).
    pub start: (usize, usize),
    /// Goal position in world coordinates.
    pub goal: [f32; 2],
}

impl MazeMap {
    /// Parses a layout of `#`, `.`, `R` and `G`.
    ///
    /// # Panics
    /// If the layout has no `R` or no `G` (the layouts are constants of this module).
    pub fn parse(rows: &[&str]) -> Self {
        let mut start = None;
        let mut goal = None;
        let blocks = rows
            .iter()
            .enumerate()
            .map(|(i, row)| {
                row.chars()
                    .enumerate()
                    .map(|(j, c)| {
                        match c {
                            'R' => start = Some((i, j)),
                            'G' => goal = Some((i, j)),
                            _ => {}
                        }
                        c == '#'
                    })
                    .collect()
            })
            .collect();
        let start = start.expect("layout has a start");
        let (gi, gj) = goal.expect("layout has a goal");
        let mut map = Self {
            blocks,
            start,
            goal: [0.0, 0.0],
        };
        map.goal = map.centre(gi, gj);
        map
    }

    /// The U-maze.
    pub fn u_maze() -> Self {
        Self::parse(&U_MAZE)
    }

    /// The wall maze: `walls` walls drawn with `seed`, each filling one inner column of the
    /// arena but for a gap of one cell at a random row; columns are at least two apart, so
    /// the robot weaves between them.
    pub fn wall_maze(walls: usize, seed: u64) -> Self {
        let mut map = Self::parse(&WALL_ARENA);
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x3a11_5eed);
        let rows = map.blocks.len();
        let inner_rows: Vec<usize> = (1..rows - 1).collect();
        // Candidate columns strictly between the start's and the goal's column.
        let (_, gj) = map.cell_of(map.goal);
        let mut columns: Vec<usize> = Vec::new();
        let mut free: Vec<usize> = (map.start.1 + 1..gj).collect();
        for _ in 0..walls.min(MAX_WALLS) {
            free.retain(|c| columns.iter().all(|&w| c.abs_diff(w) >= 2));
            if free.is_empty() {
                break;
            }
            columns.push(free[rng.gen_range(0..free.len())]);
        }
        for c in columns {
            let gap = inner_rows[rng.gen_range(0..inner_rows.len())];
            for &r in &inner_rows {
                if r != gap {
                    map.blocks[r][c] = true;
                }
            }
        }
        map
    }

    /// Centre of grid cell (i, j) in world coordinates.
    pub fn centre(&self, i: usize, j: usize) -> [f32; 2] {
        [
            (j as f32 - self.start.1 as f32) * SCALE,
            (i as f32 - self.start.0 as f32) * SCALE,
        ]
    }

    /// Grid cell (row, column) holding world point `p`.
    pub fn cell_of(&self, p: [f32; 2]) -> (usize, usize) {
        let j = (p[0] / SCALE + self.start.1 as f32 + 0.5).floor().max(0.0) as usize;
        let i = (p[1] / SCALE + self.start.0 as f32 + 0.5).floor().max(0.0) as usize;
        (i, j)
    }

    /// Rows and columns of the grid.
    pub fn shape(&self) -> (usize, usize) {
        (self.blocks.len(), self.blocks[0].len())
    }

    /// World bounds `[x_min, y_min, x_max, y_max]` of the whole grid.
    pub fn bounds(&self) -> [f32; 4] {
        let (rows, cols) = self.shape();
        let lo = self.centre(0, 0);
        let hi = self.centre(rows - 1, cols - 1);
        [
            lo[0] - SCALE / 2.0,
            lo[1] - SCALE / 2.0,
            hi[0] + SCALE / 2.0,
            hi[1] + SCALE / 2.0,
        ]
    }

    /// Whether a disc of [`RADIUS`] at `p` overlaps a block (or leaves the grid).
    pub fn collides(&self, p: [f32; 2]) -> bool {
        let (rows, cols) = self.shape();
        let (ci, cj) = self.cell_of(p);
        for i in ci.saturating_sub(1)..=(ci + 1).min(rows - 1) {
            for j in cj.saturating_sub(1)..=(cj + 1).min(cols - 1) {
                if !self.blocks[i][j] {
                    continue;
                }
                let c = self.centre(i, j);
                let h = SCALE / 2.0;
                let dx = (p[0] - c[0]).abs() - h;
                let dy = (p[1] - c[1]).abs() - h;
                let (ox, oy) = (dx.max(0.0), dy.max(0.0));
                if (dx <= 0.0 && dy <= 0.0) || ox * ox + oy * oy < RADIUS * RADIUS {
                    return true;
                }
            }
        }
        let b = self.bounds();
        p[0] - RADIUS < b[0] || p[1] - RADIUS < b[1] || p[0] + RADIUS > b[2] || p[1] + RADIUS > b[3]
    }

    /// Number of [`BIN`]-sized bins per row and column of the grid.
    pub fn bins(&self) -> (usize, usize) {
        let (rows, cols) = self.shape();
        (rows * 2, cols * 2)
    }

    /// The bin (row-major over [`MazeMap::bins`]) holding world point `p`.
    pub fn bin_of(&self, p: [f32; 2]) -> usize {
        let b = self.bounds();
        let (br, bc) = self.bins();
        let c = (((p[0] - b[0]) / BIN).floor().max(0.0) as usize).min(bc - 1);
        let r = (((p[1] - b[1]) / BIN).floor().max(0.0) as usize).min(br - 1);
        r * bc + c
    }
}

/// A point-mass maze.
pub struct PointMaze {
    cfg: PointMazeConfig,
    map: MazeMap,
    rng: ChaCha8Rng,
    pos: [f32; 2],
    heading: f32,
    steps: usize,
}

impl PointMaze {
    /// A maze of `layout`; `seed` seeds the start noise (the walls come from the config).
    pub fn new(layout: MazeLayout, cfg: PointMazeConfig, seed: u64) -> Self {
        let map = match layout {
            MazeLayout::UMaze => MazeMap::u_maze(),
            MazeLayout::Wall => MazeMap::wall_maze(cfg.walls, cfg.wall_seed),
        };
        Self {
            cfg,
            map,
            rng: ChaCha8Rng::seed_from_u64(seed),
            pos: [0.0, 0.0],
            heading: 0.0,
            steps: 0,
        }
    }

    /// The maze's grid.
    pub fn map(&self) -> &MazeMap {
        &self.map
    }

    /// Position of the robot.
    pub fn position(&self) -> [f32; 2] {
        self.pos
    }

    /// Distance from the robot to the goal.
    pub fn distance_to_goal(&self) -> f32 {
        let d = [
            self.pos[0] - self.map.goal[0],
            self.pos[1] - self.map.goal[1],
        ];
        (d[0] * d[0] + d[1] * d[1]).sqrt()
    }

    fn write_obs(&self, delta: [f32; 3], obs: &mut [f32]) {
        obs[0] = self.pos[0];
        obs[1] = self.pos[1];
        obs[2] = self.heading;
        obs[3..6].copy_from_slice(&delta);
        obs[6] = self.steps as f32 * 0.001;
    }

    /// Sets the robot's pose (for tests and plots); the pose must be free of blocks.
    pub fn set_pose(&mut self, pos: [f32; 2], heading: f32) {
        self.pos = pos;
        self.heading = heading;
    }
}

fn wrap_angle(a: f32) -> f32 {
    if a < -PI {
        a + 2.0 * PI
    } else if a > PI {
        a - 2.0 * PI
    } else {
        a
    }
}

impl Env for PointMaze {
    fn spec(&self) -> EnvSpec {
        EnvSpec {
            obs_dim: OBS_DIM,
            actions: ActionSpace::Continuous {
                low: ACTION_HIGH.iter().map(|h| -h).collect(),
                high: ACTION_HIGH.to_vec(),
            },
            max_steps: self.cfg.max_steps,
        }
    }

    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        if let Some(s) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(s);
        }
        self.steps = 0;
        let start = self.map.centre(self.map.start.0, self.map.start.1);
        self.pos = [
            start[0] + self.rng.gen_range(-0.1..0.1),
            start[1] + self.rng.gen_range(-0.1..0.1),
        ];
        self.heading = self.rng.gen_range(-0.1..0.1);
        self.write_obs([0.0; 3], obs);
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> StepOutcome {
        let clean = |v: f32, h: f32| if v.is_finite() { v.clamp(-h, h) } else { 0.0 };
        let forward = clean(action[0], ACTION_HIGH[0]);
        let turn = clean(action[1], ACTION_HIGH[1]);
        let before = (self.pos, self.heading);
        self.heading = wrap_angle(self.heading + turn);
        let (s, c) = self.heading.sin_cos();
        let target = [self.pos[0] + c * forward, self.pos[1] + s * forward];
        // Slide along a block: the whole move, else its x part, else its y part, else stay.
        for p in [target, [target[0], self.pos[1]], [self.pos[0], target[1]]] {
            if !self.map.collides(p) {
                self.pos = p;
                break;
            }
        }
        self.steps += 1;
        let delta = [
            self.pos[0] - before.0[0],
            self.pos[1] - before.0[1],
            wrap_angle(self.heading - before.1),
        ];
        self.write_obs(delta, obs);
        let reached = self.distance_to_goal() <= GOAL_THRESHOLD;
        let reward = match self.cfg.reward {
            MazeReward::Dense => -self.distance_to_goal() / SCALE,
            MazeReward::Sparse => {
                if reached {
                    1.0
                } else {
                    -0.0001
                }
            }
        };
        StepOutcome {
            reward,
            terminal: reached,
            truncated: !reached && self.steps >= self.cfg.max_steps,
        }
    }

    fn state_id(&self) -> Option<usize> {
        Some(self.map.bin_of(self.pos))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn free_cells(map: &MazeMap) -> Vec<(usize, usize)> {
        let (rows, cols) = map.shape();
        (0..rows)
            .flat_map(|i| (0..cols).map(move |j| (i, j)))
            .filter(|&(i, j)| !map.blocks[i][j])
            .collect()
    }

    #[test]
    fn u_maze_matches_mujoco_maze_geometry() {
        let map = MazeMap::u_maze();
        assert_eq!(map.start, (1, 1));
        assert_eq!(map.goal, [0.0, 2.0 * SCALE]);
        assert_eq!(free_cells(&map).len(), 7);
        assert_eq!(map.centre(1, 3), [8.0, 0.0]);
        assert!(!map.collides([0.0, 0.0]));
        // The block between start and goal, and the outer wall.
        assert!(map.collides([0.0, 4.0]));
        assert!(map.collides([-1.7, 0.0]));
        assert!(!map.collides([-1.5, 0.0]));
    }

    /// Drives the robot with a fixed (forward, turn) and returns the episode's outcome.
    fn drive(env: &mut PointMaze, plan: &[(usize, [f32; 2])]) -> (f32, StepOutcome, usize) {
        let mut obs = [0.0; OBS_DIM];
        env.reset(Some(1), &mut obs);
        env.set_pose([0.0, 0.0], 0.0);
        let mut ret = 0.0;
        let mut steps = 0;
        let mut last = StepOutcome {
            reward: 0.0,
            terminal: false,
            truncated: false,
        };
        for &(n, a) in plan {
            for _ in 0..n {
                last = env.step(&a, &mut obs);
                ret += last.reward;
                steps += 1;
                if last.terminal || last.truncated {
                    return (ret, last, steps);
                }
            }
        }
        (ret, last, steps)
    }

    #[test]
    fn a_scripted_path_reaches_the_goal_and_walls_block() {
        let mut env = PointMaze::new(
            MazeLayout::UMaze,
            PointMazeConfig {
                reward: MazeReward::Sparse,
                ..Default::default()
            },
            0,
        );
        // Turning on the spot for 300 steps never reaches the goal: the cap truncates.
        let (_, out, steps) = drive(&mut env, &[(2000, [0.0, 0.25])]);
        assert!(out.truncated && !out.terminal && steps == 1000);
        // East 8, turn to +y, north 8, turn to −x, west: the U.
        let turn = PI / 2.0 / 7.0;
        let plan = [
            (8, [1.0, 0.0]),
            (7, [0.0, turn]),
            (8, [1.0, 0.0]),
            (7, [0.0, turn]),
            (12, [1.0, 0.0]),
        ];
        let mut env2 = PointMaze::new(
            MazeLayout::UMaze,
            PointMazeConfig {
                reward: MazeReward::Sparse,
                ..Default::default()
            },
            0,
        );
        let (ret, out, steps) = drive(&mut env2, &plan);
        assert!(out.terminal, "the U path reaches the goal");
        assert_eq!(steps, 8 + 7 + 8 + 7 + 8);
        assert!(ret > 0.99, "sparse return {ret}");
    }

    #[test]
    fn going_north_from_the_start_hits_the_block() {
        let mut env = PointMaze::new(MazeLayout::UMaze, PointMazeConfig::default(), 0);
        let mut obs = [0.0; OBS_DIM];
        env.reset(Some(0), &mut obs);
        env.set_pose([0.0, 0.0], PI / 2.0);
        for _ in 0..20 {
            env.step(&[1.0, 0.0], &mut obs);
        }
        // The block below the goal starts at y = 2: the disc stops within a step of 2 − RADIUS.
        let y = env.position()[1];
        assert!(y <= 2.0 - RADIUS && y > 2.0 - RADIUS - 1.0, "y = {y}");
        assert!(obs[4].abs() < 1e-6, "no velocity against the block");
    }

    #[test]
    fn dense_reward_is_minus_scaled_distance_and_the_cap_truncates() {
        let cfg = PointMazeConfig {
            max_steps: 5,
            ..Default::default()
        };
        let mut env = PointMaze::new(MazeLayout::UMaze, cfg, 3);
        let mut obs = [0.0; OBS_DIM];
        env.reset(None, &mut obs);
        for t in 1..=5 {
            let out = env.step(&[0.0, 0.0], &mut obs);
            assert!((out.reward + env.distance_to_goal() / SCALE).abs() < 1e-6);
            assert_eq!(out.truncated, t == 5);
            assert!(!out.terminal);
            assert!((obs[6] - t as f32 * 0.001).abs() < 1e-7);
        }
    }

    #[test]
    fn actions_are_clipped_and_nan_is_no_move() {
        let mut env = PointMaze::new(MazeLayout::UMaze, PointMazeConfig::default(), 0);
        let mut obs = [0.0; OBS_DIM];
        env.reset(Some(0), &mut obs);
        env.set_pose([0.0, 0.0], 0.0);
        env.step(&[50.0, 9.0], &mut obs);
        assert!((obs[5] - 0.25).abs() < 1e-6);
        let d = (obs[3] * obs[3] + obs[4] * obs[4]).sqrt();
        assert!((d - 1.0).abs() < 1e-5);
        env.step(&[f32::NAN, f32::INFINITY], &mut obs);
        assert_eq!(&obs[3..6], &[0.0, 0.0, 0.0]);
    }

    #[test]
    fn wall_maze_is_seeded_two_walls_and_connected() {
        for seed in 0..20 {
            let map = MazeMap::wall_maze(2, seed);
            assert_eq!(map, MazeMap::wall_maze(2, seed), "same seed, same maze");
            // Walls: inner columns with all but one inner row blocked.
            let (rows, cols) = map.shape();
            let walls: Vec<usize> = (1..cols - 1)
                .filter(|&j| (1..rows - 1).filter(|&i| map.blocks[i][j]).count() == rows - 3)
                .collect();
            assert_eq!(walls.len(), 2, "seed {seed}: {:?}", map.blocks);
            assert!(walls[1] - walls[0] >= 2);
            // Connected: flood fill from the start reaches the goal's cell.
            let goal = map.cell_of(map.goal);
            let mut seen = vec![vec![false; cols]; rows];
            let mut stack = vec![map.start];
            while let Some((i, j)) = stack.pop() {
                if map.blocks[i][j] || seen[i][j] {
                    continue;
                }
                seen[i][j] = true;
                stack.extend([(i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1)]);
            }
            assert!(seen[goal.0][goal.1], "seed {seed}: goal unreachable");
        }
        assert_ne!(MazeMap::wall_maze(2, 0), MazeMap::wall_maze(2, 1));
    }

    #[test]
    fn bins_cover_the_grid() {
        let map = MazeMap::u_maze();
        let (r, c) = map.bins();
        assert_eq!((r, c), (10, 10));
        let b = map.bounds();
        assert_eq!(map.bin_of([b[0] + 0.1, b[1] + 0.1]), 0);
        assert_eq!(map.bin_of([b[2] - 0.1, b[3] - 0.1]), r * c - 1);
    }
}
