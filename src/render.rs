//! `hec render`: pictures of the tracking world, so a user can see what the tracker sees: the
//! world from above and the camera's view as PNGs, and an episode as an animated GIF (each
//! frame the view above the map).

use crate::experiments::plot::err;
use anyhow::{bail, Context, Result};
use hec_core::env::tracking::{self, Image, Tracking, TrackingConfig};
use hec_core::env::Env;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// Pixels per metre of the map.
const MAP_PX: usize = 24;
/// Pixels per ray of the view, and its height.
const VIEW_COL: usize = 10;
const VIEW_HEIGHT: usize = 160;
/// The GIF's frames: smaller, and one every other step.
const GIF_MAP_PX: usize = 14;
const GIF_VIEW_COL: usize = 6;
const GIF_VIEW_HEIGHT: usize = 96;
const GIF_EVERY: usize = 2;

fn blit(backend: &mut BitMapBackend, img: &Image) -> Result<()> {
    backend
        .blit_bitmap((0, 0), (img.width as u32, img.height as u32), &img.rgb)
        .map_err(err)?;
    backend.present().map_err(err)
}

/// Writes `img` as a PNG.
pub fn write_png(path: &Path, img: &Image) -> Result<()> {
    let mut b = BitMapBackend::new(path, (img.width as u32, img.height as u32));
    blit(&mut b, img).with_context(|| format!("writing {}", path.display()))
}

/// Writes `frames` (all of one size) as an animated GIF, `delay_ms` per frame.
pub fn write_gif(path: &Path, frames: &[Image], delay_ms: u32) -> Result<()> {
    let first = frames.first().context("no frames to write")?;
    let mut b = BitMapBackend::gif(path, (first.width as u32, first.height as u32), delay_ms)
        .map_err(err)
        .with_context(|| format!("creating {}", path.display()))?;
    for f in frames {
        blit(&mut b, f)?;
    }
    Ok(())
}

/// What `hec render` wrote.
#[derive(Debug)]
pub struct Rendered {
    /// The files.
    pub files: Vec<PathBuf>,
    /// Steps in the GIF's episode and how it ended.
    pub steps: usize,
    /// The ending, if the episode ended within the steps drawn.
    pub ending: Option<tracking::Ending>,
}

/// Renders `env_name` (a tracking variant) at reset with `seed`, then an episode of up to
/// `steps` steps of the scripted follower (which reads the true poses: an illustration, not a
/// learned tracker), into `out`: `top-down.png`, `view.png` and `episode.gif`.
pub fn tracking(
    env_name: &str,
    cfg: TrackingConfig,
    seed: u64,
    steps: usize,
    out: &Path,
) -> Result<Rendered> {
    let variant = tracking::variant(env_name).with_context(|| {
        format!(
            "`{env_name}` is no tracking environment (expected one of {})",
            tracking::VARIANTS.map(|(n, _)| n).join(", ")
        )
    })?;
    cfg.validate()
        .map_err(|e| anyhow::anyhow!("env.tracking: {e}"))?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut env = Tracking::new(variant, cfg, seed);
    let mut obs = vec![0.0; env.spec().obs_dim];
    env.reset(Some(seed), &mut obs);
    let top = out.join("top-down.png");
    let view = out.join("view.png");
    write_png(&top, &env.render_top_down(MAP_PX))?;
    write_png(&view, &env.render_view(VIEW_COL, VIEW_HEIGHT))?;
    let frame = |e: &Tracking| {
        e.render_view(GIF_VIEW_COL, GIF_VIEW_HEIGHT)
            .stack(&e.render_top_down(GIF_MAP_PX))
    };
    let mut frames = vec![frame(&env)];
    let mut taken = 0;
    for _ in 0..steps {
        let o = env.step(&[env.scripted_action() as f32], &mut obs);
        taken += 1;
        let end = o.terminal || o.truncated;
        if taken % GIF_EVERY == 0 || end {
            frames.push(frame(&env));
        }
        if end {
            break;
        }
    }
    let gif = out.join("episode.gif");
    // Twice real time.
    let delay = tracking::DT * 1000.0 * GIF_EVERY as f32 / 2.0;
    write_gif(&gif, &frames, delay as u32)?;
    Ok(Rendered {
        files: vec![top, view, gif],
        steps: taken,
        ending: env.ending(),
    })
}

/// One episode of a replay: each step's state and the option that acted there, then the
/// state it ended in (with the last option).
pub type ReplaySteps = Vec<(Vec<f32>, u32)>;

/// Frames at most per episode of a replay GIF: longer episodes show every n-th step.
pub const REPLAY_FRAMES: usize = 150;

/// The option colours of the replays (those of the dashboard).
const OPTION_RGB: [[u8; 3]; 8] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
];

fn option_rgb(o: u32) -> [u8; 3] {
    OPTION_RGB[o as usize % OPTION_RGB.len()]
}

fn fill(img: &mut Image, x0: i64, y0: i64, w: i64, h: i64, c: [u8; 3]) {
    for y in y0.max(0)..(y0 + h).min(img.height as i64) {
        for x in x0.max(0)..(x0 + w).min(img.width as i64) {
            let o = (y as usize * img.width + x as usize) * 3;
            img.rgb[o..o + 3].copy_from_slice(&c);
        }
    }
}

/// Where a replay draws: the background and a state's pixel.
enum Board {
    /// Four Rooms: cells of `px` pixels; the observation encoding; the goal cell.
    Grid {
        px: i64,
        enc: hec_core::env::ObsEncoding,
        goal: usize,
    },
    /// A point maze: `px` pixels per world unit over the maze's bounds.
    Maze {
        map: hec_core::env::point_maze::MazeMap,
        px: f32,
    },
}

impl Board {
    fn new(cfg: &hec_core::config::EnvConfig) -> Result<Self> {
        if cfg.builtin() == Some(hec_core::env::EnvName::FourRooms) {
            return Ok(Self::Grid {
                px: 16,
                enc: cfg.four_rooms.obs,
                goal: cfg.four_rooms.goal,
            });
        }
        match hec_core::env::maze_layout(&cfg.name) {
            Some(layout) => {
                let maze = hec_core::env::PointMaze::new(layout, cfg.point_maze.clone(), 0);
                let map = maze.map().clone();
                let b = map.bounds();
                // About 320 pixels across the longer side.
                let px = 320.0 / (b[2] - b[0]).max(b[3] - b[1]);
                Ok(Self::Maze { map, px })
            }
            None => bail!(
                "--render draws Four Rooms and the point mazes, not `{}` (see `hec render` for \
                 the tracking world)",
                cfg.name
            ),
        }
    }

    fn size(&self) -> (usize, usize) {
        match self {
            Self::Grid { px, .. } => (13 * *px as usize, 13 * *px as usize),
            Self::Maze { map, px } => {
                let b = map.bounds();
                (
                    ((b[2] - b[0]) * px).ceil() as usize,
                    ((b[3] - b[1]) * px).ceil() as usize,
                )
            }
        }
    }

    fn background(&self) -> Image {
        let (w, h) = self.size();
        let mut img = Image {
            width: w,
            height: h,
            rgb: vec![245; w * h * 3],
        };
        match self {
            Self::Grid { px, goal, .. } => {
                for (r, line) in hec_core::env::LAYOUT.iter().enumerate() {
                    for (c, ch) in line.bytes().enumerate() {
                        if ch == b'#' {
                            fill(&mut img, c as i64 * px, r as i64 * px, *px, *px, [60; 3]);
                        }
                    }
                }
                let (r, c) = hec_core::env::FourRooms::coords(*goal);
                fill(
                    &mut img,
                    c as i64 * px,
                    r as i64 * px,
                    *px,
                    *px,
                    [40, 170, 60],
                );
            }
            Self::Maze { map, .. } => {
                for y in 0..h {
                    for x in 0..w {
                        let (i, j) = map.cell_of(self.world(x as i64, y as i64));
                        if map
                            .blocks
                            .get(i)
                            .and_then(|r| r.get(j))
                            .copied()
                            .unwrap_or(true)
                        {
                            let o = (y * w + x) * 3;
                            img.rgb[o..o + 3].copy_from_slice(&[60; 3]);
                        }
                    }
                }
                let (gx, gy) = self.pixel(map.goal);
                fill(&mut img, gx - 5, gy - 5, 11, 11, [40, 170, 60]);
            }
        }
        img
    }

    /// The world point at pixel (x, y) of a maze (y grows downwards on the picture).
    fn world(&self, x: i64, y: i64) -> [f32; 2] {
        match self {
            Self::Maze { map, px } => {
                let b = map.bounds();
                [b[0] + (x as f32 + 0.5) / px, b[3] - (y as f32 + 0.5) / px]
            }
            Self::Grid { .. } => [0.0, 0.0],
        }
    }

    fn pixel(&self, p: [f32; 2]) -> (i64, i64) {
        match self {
            Self::Maze { map, px } => {
                let b = map.bounds();
                (((p[0] - b[0]) * px) as i64, ((b[3] - p[1]) * px) as i64)
            }
            Self::Grid { .. } => (0, 0),
        }
    }

    /// Marks the state `obs`: a cell filled, or a dot; `big` for the agent's own position.
    fn mark(&self, img: &mut Image, obs: &[f32], c: [u8; 3], big: bool) {
        match self {
            Self::Grid { px, enc, .. } => {
                let (r, col) =
                    hec_core::env::FourRooms::coords(hec_core::env::FourRooms::cell_of(obs, *enc));
                let (x, y) = (col as i64 * px, r as i64 * px);
                if big {
                    fill(img, x + 2, y + 2, px - 4, px - 4, [0; 3]);
                    fill(img, x + 5, y + 5, px - 10, px - 10, c);
                } else {
                    fill(img, x + 1, y + 1, px - 2, px - 2, c);
                }
            }
            Self::Maze { .. } => {
                let (x, y) = self.pixel([obs[0], obs[1]]);
                if big {
                    fill(img, x - 5, y - 5, 11, 11, [0; 3]);
                    fill(img, x - 3, y - 3, 7, 7, c);
                } else {
                    fill(img, x - 1, y - 1, 3, 3, c);
                }
            }
        }
    }
}

/// Writes `episodes` of `cfg`'s environment (Four Rooms or a point maze) as an animated GIF:
/// frame by frame the agent's position, over the path it has taken in the episode so far,
/// each step coloured by the option that acted there (the dashboard's colours; the goal green,
/// walls dark). Episodes longer than [`REPLAY_FRAMES`] steps show every n-th step; the last
/// frame of each episode is held. Returns the frames written.
pub fn replay_gif(
    path: &Path,
    cfg: &hec_core::config::EnvConfig,
    episodes: &[ReplaySteps],
) -> Result<usize> {
    let board = Board::new(cfg)?;
    let background = board.background();
    let mut frames = Vec::new();
    for steps in episodes.iter().filter(|s| !s.is_empty()) {
        let mut img = background.clone();
        let stride = steps.len().div_ceil(REPLAY_FRAMES);
        for (t, (obs, option)) in steps.iter().enumerate() {
            board.mark(&mut img, obs, option_rgb(*option), false);
            if t % stride == 0 || t + 1 == steps.len() {
                let mut frame = img.clone();
                board.mark(&mut frame, obs, option_rgb(*option), true);
                frames.push(frame);
            }
        }
        // Hold the end of the episode for a second.
        let last = frames.last().cloned().expect("a frame per episode");
        frames.extend(std::iter::repeat_n(last, 12));
    }
    if frames.is_empty() {
        bail!("no steps to draw");
    }
    write_gif(path, &frames, 80)?;
    Ok(frames.len())
}
