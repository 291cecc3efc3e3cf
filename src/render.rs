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
                px: 32,
                enc: cfg.four_rooms.obs,
                goal: cfg.four_rooms.goal,
            });
        }
        match hec_core::env::maze_layout(&cfg.name) {
            Some(layout) => {
                let maze = hec_core::env::PointMaze::new(layout, cfg.point_maze.clone(), 0);
                let map = maze.map().clone();
                let b = map.bounds();
                // About 480 pixels across the longer side.
                let px = 480.0 / (b[2] - b[0]).max(b[3] - b[1]);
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
                flag(&mut img, c as i64 * px, r as i64 * px, *px, px / 4);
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
                flag(&mut img, gx - 8, gy - 8, 16, 4);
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

/// Height of the legend strip under a replay's board.
const LEGEND_PX: usize = 48;
/// The goal is drawn as a chequered flag, a pattern no option's colour can be taken for.
const FLAG: [[u8; 3]; 2] = [[20; 3], [250; 3]];

/// A chequered square of side `w` at (x0, y0), squares of `sq` pixels.
fn flag(img: &mut Image, x0: i64, y0: i64, w: i64, sq: i64) {
    for y in 0..w {
        for x in 0..w {
            let c = FLAG[((x / sq + y / sq) % 2) as usize];
            fill(img, x0 + x, y0 + y, 1, 1, c);
        }
    }
}

/// Draws `text` at (x, y) on `img` in DejaVu Sans where the system has it (nothing where it
/// does not: the legend's swatches and the progress bar are drawn either way).
fn label(img: &mut Image, text: &str, x: i32, y: i32, size: f64) {
    if !crate::experiments::plot::fonts() {
        return;
    }
    let (w, h) = (img.width as u32, img.height as u32);
    let root = BitMapBackend::with_buffer(&mut img.rgb, (w, h)).into_drawing_area();
    let style = ("sans-serif", size)
        .into_font()
        .color(&RGBColor(20, 20, 20));
    let _ = root.draw(&Text::new(text.to_string(), (x, y), style));
    let _ = root.present();
}

/// The legend under a frame of `board_h` pixels of board: a swatch per option (0 to k − 1),
/// the goal and the agent; then "episode e/E, step t/T" over a bar of the episode's progress.
fn legend(img: &mut Image, board_h: usize, k: u32, episode: (usize, usize), step: (usize, usize)) {
    let (w, y0) = (img.width as i64, board_h as i64);
    fill(img, 0, y0, w, LEGEND_PX as i64, [255; 3]);
    fill(img, 0, y0, w, 1, [60; 3]);
    let slots = k as i64 + 2;
    let slot = (w - 8) / slots;
    for i in 0..slots {
        let x = 4 + i * slot;
        let y = y0 + 5;
        let name = if i < k as i64 {
            fill(img, x, y, 12, 12, option_rgb(i as u32));
            // Room for the word with up to four options on the board's width.
            if k <= 4 {
                format!("option {i}")
            } else {
                format!("{i}")
            }
        } else if i == k as i64 {
            flag(img, x, y, 12, 3);
            "goal".into()
        } else {
            fill(img, x, y, 12, 12, [0; 3]);
            fill(img, x + 3, y + 3, 6, 6, [245; 3]);
            "agent".into()
        };
        label(img, &name, x as i32 + 15, y as i32, 12.0);
    }
    let (e, ne) = episode;
    let (t, nt) = step;
    label(
        img,
        &format!("episode {}/{ne}, step {t}/{nt}", e + 1),
        4,
        y0 as i32 + 21,
        12.0,
    );
    let bar = w - 8;
    fill(img, 4, y0 + 38, bar, 5, [220; 3]);
    fill(
        img,
        4,
        y0 + 38,
        bar * t as i64 / nt.max(1) as i64,
        5,
        [60; 3],
    );
}

/// The frames of [`replay_gif`]: each the board (the agent's position over the path it has
/// taken in the episode so far, each step coloured by the option that acted there) above the
/// legend.
pub fn replay_frames(
    cfg: &hec_core::config::EnvConfig,
    episodes: &[ReplaySteps],
) -> Result<Vec<Image>> {
    let board = Board::new(cfg)?;
    let background = board.background();
    let k = episodes
        .iter()
        .flatten()
        .map(|(_, o)| o + 1)
        .max()
        .unwrap_or(1);
    let drawn: Vec<&ReplaySteps> = episodes.iter().filter(|s| !s.is_empty()).collect();
    let mut frames = Vec::new();
    for (e, steps) in drawn.iter().enumerate() {
        let mut img = background.clone();
        let stride = steps.len().div_ceil(REPLAY_FRAMES);
        for (t, (obs, option)) in steps.iter().enumerate() {
            board.mark(&mut img, obs, option_rgb(*option), false);
            if t % stride == 0 || t + 1 == steps.len() {
                let mut on_board = img.clone();
                board.mark(&mut on_board, obs, option_rgb(*option), true);
                let mut frame = Image {
                    width: on_board.width,
                    height: on_board.height + LEGEND_PX,
                    rgb: on_board.rgb,
                };
                frame.rgb.resize(frame.width * frame.height * 3, 255);
                legend(
                    &mut frame,
                    img.height,
                    k,
                    (e, drawn.len()),
                    (t + 1, steps.len()),
                );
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
    Ok(frames)
}

/// Writes `episodes` of `cfg`'s environment (Four Rooms or a point maze) as an animated GIF:
/// frame by frame the agent's position, over the path it has taken in the episode so far,
/// each step coloured by the option that acted there (the dashboard's colours; the goal a
/// chequered flag, walls dark), above a legend (each option's colour, the goal, the agent) with
/// the episode and step. Episodes longer than [`REPLAY_FRAMES`] steps show every n-th step;
/// the last frame of each episode is held. Returns the frames written.
pub fn replay_gif(
    path: &Path,
    cfg: &hec_core::config::EnvConfig,
    episodes: &[ReplaySteps],
) -> Result<usize> {
    let frames = replay_frames(cfg, episodes)?;
    write_gif(path, &frames, 80)?;
    Ok(frames.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn has(img: &Image, c: [u8; 3], rows: std::ops::Range<usize>) -> bool {
        rows.flat_map(|y| (0..img.width).map(move |x| (y, x)))
            .any(|(y, x)| img.rgb[(y * img.width + x) * 3..][..3] == c)
    }

    #[test]
    fn a_replay_frame_is_large_with_a_legend_and_a_goal_no_option_colour_matches() {
        let cfg = hec_core::config::Config::load_for(
            Some(hec_core::config::AlgoName::Optionem),
            Some("four-rooms"),
            None,
        )
        .unwrap()
        .env;
        let mut env = hec_core::env::make(&cfg, 0).unwrap();
        let mut obs = vec![0.0; env.spec().obs_dim];
        env.reset(Some(1), &mut obs);
        // One step of option 0 only: the legend still shows all four options of the run.
        let episodes = vec![vec![(obs.clone(), 0u32), (obs, 3u32)]];
        let frames = replay_frames(&cfg, &episodes).unwrap();
        let f = &frames[0];
        assert_eq!((f.width, f.height), (13 * 32, 13 * 32 + LEGEND_PX));
        let board = 0..13 * 32;
        let strip = 13 * 32..f.height;
        for o in 0..4 {
            assert!(
                has(f, option_rgb(o), strip.clone()),
                "option {o} in the legend"
            );
        }
        // The goal is the flag on the board, and no option's colour is the goal's.
        assert!(has(f, FLAG[0], board.clone()) && has(f, FLAG[1], board.clone()));
        for o in 0..8 {
            assert!(!FLAG.contains(&option_rgb(o)));
        }
        // The progress bar: the first frame shows step 1 of 2, half the bar dark.
        let bar_y = 13 * 32 + 40;
        let dark = (0..f.width)
            .filter(|&x| f.rgb[(bar_y * f.width + x) * 3..][..3] == [60; 3])
            .count();
        assert!(
            (dark as i64 - (f.width as i64 - 8) / 2).abs() <= 1,
            "{dark}"
        );
        assert!(frames
            .iter()
            .all(|g| (g.width, g.height) == (f.width, f.height)));
    }
}
