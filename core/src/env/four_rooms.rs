//! Sutton's Four Rooms (Sutton, Precup and Singh 1999), as docs/algorithm.md ("Four Rooms") fixes it: the 13×13
//! layout, cells numbered row-major over the 104 free cells, actions up/down/left/right, a
//! random free neighbour instead of the chosen move with probability `slip`, goal cell 62
//! (the east hallway), reward 1 there, a 1000-step cap, and the optional goal switch of the
//! option-critic literature. [`HallwayOptions`] are the fixed options: one per hallway.

use super::{ActionSpace, Env, EnvSpec, FixedOptions, StepOutcome};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// The map: `#` wall, `.` free; rows and columns from 0 at the top left.
pub const LAYOUT: [&str; 13] = [
    "#############",
    "#.....#.....#",
    "#.....#.....#",
    "#...........#",
    "#.....#.....#",
    "#.....#.....#",
    "##.####.....#",
    "#.....###.###",
    "#.....#.....#",
    "#.....#.....#",
    "#...........#",
    "#.....#.....#",
    "#############",
];

const SIZE: usize = 13;
/// Moves in action order: up, down, left, right.
const MOVES: [(isize, isize); 4] = [(-1, 0), (1, 0), (0, -1), (0, 1)];
/// The hallway cells, in the order of the hallway options: north (3,6), west (6,2),
/// east (7,9), south (10,6).
pub const HALLWAYS: [usize; 4] = [25, 51, 62, 88];

/// How a cell is shown to the agent.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ObsEncoding {
    /// A one-hot vector over the 104 cells (the tabular view).
    #[default]
    Onehot,
    /// (row, column) scaled to [0, 1].
    Coords,
    /// (row, column, room), each scaled to [0, 1]: room 0 NW, 1 NE, 2 SW, 3 SE, 4 a hallway,
    /// divided by 4. Our reading of the paper's three-dimensional Four Rooms input, which it
    /// does not spell out.
    CoordsRoom,
}

impl ObsEncoding {
    /// Length of an observation in this encoding.
    pub fn dim(self) -> usize {
        match self {
            Self::Onehot => NUM_CELLS,
            Self::Coords => 2,
            Self::CoordsRoom => 3,
        }
    }
}

/// Four Rooms settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FourRoomsConfig {
    /// Observation encoding.
    pub obs: ObsEncoding,
    /// Probability of moving to a random free neighbour instead of the chosen direction.
    pub slip: f32,
    /// Goal cell (0..104).
    pub goal: usize,
    /// Step cap (truncation).
    pub max_steps: usize,
    /// Episode from which the goal moves to one of cells 74, 75, 84, 85 (None: never).
    pub goal_switch_episode: Option<usize>,
    /// Slip probability after the goal switch.
    pub slip_after_switch: f32,
}

impl Default for FourRoomsConfig {
    fn default() -> Self {
        Self {
            obs: ObsEncoding::Onehot,
            slip: 1.0 / 3.0,
            goal: 62,
            max_steps: 1000,
            goal_switch_episode: None,
            slip_after_switch: 0.45,
        }
    }
}

/// The grid: free cells and their neighbours, shared by the environment and the options.
#[derive(Clone, Debug)]
struct Grid {
    /// (row, col) of each free cell, by cell number.
    cells: Vec<(usize, usize)>,
    /// Cell number at (row, col), None for walls.
    index: [[Option<usize>; SIZE]; SIZE],
}

impl Grid {
    fn new() -> Self {
        let mut cells = Vec::new();
        let mut index = [[None; SIZE]; SIZE];
        for (r, line) in LAYOUT.iter().enumerate() {
            for (c, ch) in line.bytes().enumerate() {
                if ch == b'.' {
                    index[r][c] = Some(cells.len());
                    cells.push((r, c));
                }
            }
        }
        Self { cells, index }
    }

    /// The cell reached from `cell` by move `a`, or None into a wall.
    fn neighbour(&self, cell: usize, a: usize) -> Option<usize> {
        let (r, c) = self.cells[cell];
        let (dr, dc) = MOVES[a];
        let (nr, nc) = (r as isize + dr, c as isize + dc);
        if nr < 0 || nc < 0 || nr as usize >= SIZE || nc as usize >= SIZE {
            return None;
        }
        self.index[nr as usize][nc as usize]
    }

    fn len(&self) -> usize {
        self.cells.len()
    }
}

/// The Four Rooms environment.
#[derive(Clone, Debug)]
pub struct FourRooms {
    cfg: FourRoomsConfig,
    grid: Grid,
    rng: ChaCha8Rng,
    cell: usize,
    goal: usize,
    slip: f32,
    steps: usize,
    episodes: usize,
}

/// Number of free cells.
pub const NUM_CELLS: usize = 104;

impl FourRooms {
    /// A new environment with its own generator seeded by `seed`.
    pub fn new(cfg: FourRoomsConfig, seed: u64) -> Self {
        let grid = Grid::new();
        debug_assert_eq!(grid.len(), NUM_CELLS);
        let goal = cfg.goal.min(NUM_CELLS - 1);
        let slip = cfg.slip;
        Self {
            cfg,
            grid,
            rng: ChaCha8Rng::seed_from_u64(seed),
            cell: 0,
            goal,
            slip,
            steps: 0,
            episodes: 0,
        }
    }

    /// (row, col) of a cell number.
    pub fn coords(cell: usize) -> (usize, usize) {
        Grid::new().cells[cell]
    }

    /// The cells reached from `cell` by each action (up, down, left, right), None into a wall.
    pub fn neighbours(cell: usize) -> [Option<usize>; 4] {
        let g = Grid::new();
        [0, 1, 2, 3].map(|a| g.neighbour(cell, a))
    }

    /// Writes the observation of `cell` in encoding `enc` into `obs` (`enc.dim()` floats).
    pub fn obs_of(cell: usize, enc: ObsEncoding, obs: &mut [f32]) {
        write_cell(cell, Grid::new().cells[cell], enc, obs);
    }
}

/// The observation of `cell` at (row, col) `rc` in encoding `enc`.
fn write_cell(cell: usize, rc: (usize, usize), enc: ObsEncoding, obs: &mut [f32]) {
    let (r, c) = rc;
    match enc {
        ObsEncoding::Onehot => {
            obs.fill(0.0);
            obs[cell] = 1.0;
        }
        ObsEncoding::Coords | ObsEncoding::CoordsRoom => {
            obs[0] = r as f32 / (SIZE - 1) as f32;
            obs[1] = c as f32 / (SIZE - 1) as f32;
            if enc == ObsEncoding::CoordsRoom {
                obs[2] = room_of(cell).unwrap_or(4) as f32 / 4.0;
            }
        }
    }
}

impl FourRooms {
    /// The current goal cell.
    pub fn goal(&self) -> usize {
        self.goal
    }

    /// The current cell.
    pub fn cell(&self) -> usize {
        self.cell
    }

    /// (row, column) of every cell, by cell number, on the 13 × 13 map (walls included).
    pub fn cell_positions() -> Vec<(usize, usize)> {
        Grid::new().cells
    }

    /// Decodes an observation (either encoding) back to its cell number.
    pub fn cell_of(obs: &[f32], enc: ObsEncoding) -> usize {
        match enc {
            ObsEncoding::Onehot => obs
                .iter()
                .position(|&x| x > 0.5)
                .unwrap_or(0)
                .min(NUM_CELLS - 1),
            ObsEncoding::Coords | ObsEncoding::CoordsRoom => {
                let r = (obs[0] * (SIZE - 1) as f32).round() as usize;
                let c = (obs[1] * (SIZE - 1) as f32).round() as usize;
                Grid::new().index[r.min(SIZE - 1)][c.min(SIZE - 1)].unwrap_or(0)
            }
        }
    }

    fn write_obs(&self, obs: &mut [f32]) {
        write_cell(self.cell, self.grid.cells[self.cell], self.cfg.obs, obs);
    }
}

impl Env for FourRooms {
    fn spec(&self) -> EnvSpec {
        EnvSpec {
            obs_dim: self.cfg.obs.dim(),
            actions: ActionSpace::Discrete(4),
            max_steps: self.cfg.max_steps,
        }
    }

    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        if let Some(s) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(s);
        }
        if let Some(at) = self.cfg.goal_switch_episode {
            if self.episodes == at {
                const NEW_GOALS: [usize; 4] = [74, 75, 84, 85];
                self.goal = NEW_GOALS[self.rng.gen_range(0..4)];
                self.slip = self.cfg.slip_after_switch;
            }
        }
        self.episodes += 1;
        self.steps = 0;
        // Start uniform over every cell but the goal.
        let k = self.rng.gen_range(0..NUM_CELLS - 1);
        self.cell = if k >= self.goal { k + 1 } else { k };
        self.write_obs(obs);
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> StepOutcome {
        let a = (action[0].max(0.0) as usize).min(3);
        let next = if self.rng.gen::<f32>() < self.slip {
            let free: Vec<usize> = (0..4)
                .filter_map(|m| self.grid.neighbour(self.cell, m))
                .collect();
            free[self.rng.gen_range(0..free.len())]
        } else {
            self.grid.neighbour(self.cell, a).unwrap_or(self.cell)
        };
        self.cell = next;
        self.steps += 1;
        self.write_obs(obs);
        let terminal = self.cell == self.goal;
        StepOutcome {
            reward: if terminal { 1.0 } else { 0.0 },
            terminal,
            truncated: !terminal && self.steps >= self.cfg.max_steps,
        }
    }

    fn state_id(&self) -> Option<usize> {
        Some(self.cell)
    }

    fn grid_task(&self) -> Option<(usize, f32)> {
        Some((self.goal, self.slip))
    }
}

/// Which room a cell is in: 0 NW, 1 NE, 2 SW, 3 SE, or None for a hallway.
fn room_of(cell: usize) -> Option<usize> {
    if HALLWAYS.contains(&cell) {
        return None;
    }
    let (r, c) = Grid::new().cells[cell];
    Some(match (r, c) {
        (r, c) if r <= 5 && c <= 5 => 0,
        (r, c) if r <= 6 && c >= 7 => 1,
        (r, c) if r >= 7 && c <= 5 => 2,
        _ => 3,
    })
}

/// The two rooms each hallway joins, in HALLWAYS order.
const HALLWAY_ROOMS: [[usize; 2]; 4] = [[0, 1], [0, 2], [1, 3], [2, 3]];

/// Sutton's hallway options, one per hallway: option h may start anywhere in the two rooms
/// that hallway h joins and at the other hallways of those rooms, walks the shortest path to
/// hallway h inside them, and terminates on reaching h or on leaving its region (a slip).
#[derive(Clone, Debug)]
pub struct HallwayOptions {
    enc: ObsEncoding,
    /// region[h][cell]: the cell lies in option h's rooms (hallway h included).
    region: Vec<Vec<bool>>,
    /// action[h][cell]: first move of a shortest path to hallway h within its region.
    action: Vec<Vec<usize>>,
    /// Initiation mask of each cell.
    masks: Vec<u64>,
}

impl HallwayOptions {
    /// The four hallway options for observations in encoding `enc`.
    pub fn new(enc: ObsEncoding) -> Self {
        let grid = Grid::new();
        let n = grid.len();
        let mut region = vec![vec![false; n]; 4];
        for (h, rooms) in HALLWAY_ROOMS.iter().enumerate() {
            for (cell, inside) in region[h].iter_mut().enumerate() {
                *inside = match room_of(cell) {
                    Some(room) => rooms.contains(&room),
                    // A hallway belongs to the region when it borders one of its rooms.
                    None => {
                        let g = HALLWAYS.iter().position(|&x| x == cell).unwrap_or(0);
                        HALLWAY_ROOMS[g].iter().any(|r| rooms.contains(r))
                    }
                };
            }
        }
        let mut action = vec![vec![0usize; n]; 4];
        for h in 0..4 {
            // Breadth-first search from the hallway, inside the region.
            let mut dist = vec![usize::MAX; n];
            let target = HALLWAYS[h];
            dist[target] = 0;
            let mut queue = VecDeque::from([target]);
            while let Some(c) = queue.pop_front() {
                for m in 0..4 {
                    if let Some(nb) = grid.neighbour(c, m) {
                        if region[h][nb] && dist[nb] == usize::MAX {
                            dist[nb] = dist[c] + 1;
                            queue.push_back(nb);
                        }
                    }
                }
            }
            for cell in 0..n {
                let best = (0..4)
                    .filter_map(|m| grid.neighbour(cell, m).map(|nb| (m, dist[nb])))
                    .min_by_key(|&(_, d)| d);
                action[h][cell] = best.map(|(m, _)| m).unwrap_or(0);
            }
        }
        let masks = (0..n)
            .map(|cell| {
                (0..4)
                    .filter(|&h| region[h][cell] && HALLWAYS[h] != cell)
                    .fold(0u64, |m, h| m | (1 << h))
            })
            .collect();
        Self {
            enc,
            region,
            action,
            masks,
        }
    }
}

impl FixedOptions for HallwayOptions {
    fn num_options(&self) -> usize {
        4
    }

    fn mask(&self, obs: &[f32]) -> u64 {
        self.masks[FourRooms::cell_of(obs, self.enc)]
    }

    fn action(&self, option: usize, obs: &[f32]) -> usize {
        self.action[option][FourRooms::cell_of(obs, self.enc)]
    }

    fn termination(&self, option: usize, obs: &[f32]) -> f32 {
        let cell = FourRooms::cell_of(obs, self.enc);
        if cell == HALLWAYS[option] || !self.region[option][cell] {
            1.0
        } else {
            0.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbering_matches_algorithm_md() {
        let g = Grid::new();
        assert_eq!(g.len(), 104);
        assert_eq!(g.cells[62], (7, 9));
        assert_eq!(g.cells[25], (3, 6));
        assert_eq!(g.cells[51], (6, 2));
        assert_eq!(g.cells[88], (10, 6));
        assert_eq!(g.cells[74], (9, 2));
        assert_eq!(g.cells[75], (9, 3));
        assert_eq!(g.cells[84], (10, 2));
        assert_eq!(g.cells[85], (10, 3));
    }

    #[test]
    fn walls_block_and_moves_follow_action_order() {
        let g = Grid::new();
        // Cell 0 is (1,1): up and left are walls, down is (2,1) = 10, right is (1,2) = 1.
        assert_eq!(g.neighbour(0, 0), None);
        assert_eq!(g.neighbour(0, 2), None);
        assert_eq!(g.neighbour(0, 1), Some(10));
        assert_eq!(g.neighbour(0, 3), Some(1));
    }

    #[test]
    fn deterministic_without_slip_and_reward_at_goal() {
        let cfg = FourRoomsConfig {
            slip: 0.0,
            ..Default::default()
        };
        let mut env = FourRooms::new(cfg, 1);
        let mut obs = vec![0.0; 104];
        env.reset(Some(3), &mut obs);
        // Put the agent just west of the east hallway's north neighbour: (6,9) is above 62.
        env.cell = g_index(6, 9);
        let out = env.step(&[1.0], &mut obs);
        assert_eq!(env.cell, 62);
        assert!(out.terminal && !out.truncated);
        assert_eq!(out.reward, 1.0);
        assert_eq!(FourRooms::cell_of(&obs, ObsEncoding::Onehot), 62);
    }

    fn g_index(r: usize, c: usize) -> usize {
        Grid::new().index[r][c].expect("free cell")
    }

    #[test]
    fn slip_is_about_one_third_and_goes_to_free_neighbours() {
        let mut env = FourRooms::new(FourRoomsConfig::default(), 7);
        let mut obs = vec![0.0; 104];
        env.reset(None, &mut obs);
        let start = g_index(2, 2); // interior: four free neighbours
        let mut slipped = 0;
        let n = 30_000;
        for _ in 0..n {
            env.cell = start;
            env.steps = 0;
            env.step(&[0.0], &mut obs);
            let moved_up = env.cell == g_index(1, 2);
            assert!(
                Grid::new().cells[env.cell].0.abs_diff(2)
                    + Grid::new().cells[env.cell].1.abs_diff(2)
                    == 1
            );
            if !moved_up {
                slipped += 1;
            }
        }
        // Slips land on "up" a quarter of the time: P(not up) = 1/3 · 3/4 = 1/4.
        let frac = slipped as f64 / n as f64;
        assert!((frac - 0.25).abs() < 0.015, "fraction not up: {frac}");
    }

    #[test]
    fn truncates_at_cap_and_starts_off_goal() {
        let cfg = FourRoomsConfig {
            max_steps: 5,
            ..Default::default()
        };
        let mut env = FourRooms::new(cfg, 2);
        let mut obs = vec![0.0; 104];
        for _ in 0..200 {
            env.reset(None, &mut obs);
            assert_ne!(env.cell, env.goal);
            let mut last = None;
            for _ in 0..5 {
                let o = env.step(&[0.0], &mut obs);
                last = Some(o);
                if o.terminal {
                    break;
                }
            }
            let o = last.expect("stepped");
            assert!(o.terminal || o.truncated);
        }
    }

    #[test]
    fn goal_switch_moves_goal_and_raises_slip() {
        let cfg = FourRoomsConfig {
            goal_switch_episode: Some(2),
            ..Default::default()
        };
        let mut env = FourRooms::new(cfg, 5);
        let mut obs = vec![0.0; 104];
        env.reset(None, &mut obs);
        env.reset(None, &mut obs);
        assert_eq!(env.goal, 62);
        env.reset(None, &mut obs);
        assert!([74, 75, 84, 85].contains(&env.goal));
        assert!((env.slip - 0.45).abs() < 1e-6);
    }

    #[test]
    fn coords_encoding_round_trips() {
        for cell in 0..104 {
            let (r, c) = FourRooms::coords(cell);
            let obs = [r as f32 / 12.0, c as f32 / 12.0];
            assert_eq!(FourRooms::cell_of(&obs, ObsEncoding::Coords), cell);
            let mut three = [0.0; 3];
            FourRooms::obs_of(cell, ObsEncoding::CoordsRoom, &mut three);
            assert_eq!(&three[..2], &obs[..]);
            assert_eq!(FourRooms::cell_of(&three, ObsEncoding::CoordsRoom), cell);
            let room = (three[2] * 4.0).round() as usize;
            assert_eq!(room == 4, HALLWAYS.contains(&cell), "cell {cell}");
        }
        // The room flag splits the grid into the four rooms: NW holds cell 0, SE the last.
        let mut o = [0.0; 3];
        FourRooms::obs_of(0, ObsEncoding::CoordsRoom, &mut o);
        assert_eq!(o[2], 0.0);
        FourRooms::obs_of(103, ObsEncoding::CoordsRoom, &mut o);
        assert_eq!(o[2], 0.75);
    }

    #[test]
    fn hallway_options_reach_their_hallway_without_slip() {
        let opts = HallwayOptions::new(ObsEncoding::Onehot);
        let g = Grid::new();
        for h in 0..4 {
            for start in 0..104 {
                let mut obs = vec![0.0; 104];
                obs[start] = 1.0;
                if opts.mask(&obs) & (1 << h) == 0 {
                    continue;
                }
                let mut cell = start;
                let mut steps = 0;
                while cell != HALLWAYS[h] {
                    let mut o = vec![0.0; 104];
                    o[cell] = 1.0;
                    assert_eq!(
                        opts.termination(h, &o),
                        0.0,
                        "option {h} stops early at {cell}"
                    );
                    cell = g
                        .neighbour(cell, opts.action(h, &o))
                        .expect("never walks into a wall");
                    steps += 1;
                    assert!(steps < 30, "option {h} loops from {start}");
                }
                let mut o = vec![0.0; 104];
                o[cell] = 1.0;
                assert_eq!(opts.termination(h, &o), 1.0);
            }
        }
    }

    #[test]
    fn every_cell_has_two_hallway_options() {
        let opts = HallwayOptions::new(ObsEncoding::Onehot);
        for cell in 0..104 {
            let mut obs = vec![0.0; 104];
            obs[cell] = 1.0;
            assert_eq!(opts.mask(&obs).count_ones(), 2, "cell {cell}");
        }
    }
}
