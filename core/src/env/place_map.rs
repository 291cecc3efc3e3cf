//! Where an observation of a built-in 2D task lies on its map (Four Rooms' cells, a point
//! maze's bins): what the memory server's dashboard draws its option map on.

use super::{maze_layout, Env, EnvConfig, EnvName, FourRooms, PointMaze};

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
pub fn place_map(cfg: &EnvConfig) -> Option<PlaceMap> {
    if cfg.builtin() == Some(EnvName::FourRooms) {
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
    use crate::env::{make, MazeLayout, ObsEncoding};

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
