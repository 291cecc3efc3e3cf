//! PNG plots with plotters: learning curves (mean with a ±sd band, as the paper's Figure 2)
//! and option maps on the Four Rooms grid (where each option is active, Figure 1). Text needs
//! a TrueType font; DejaVu Sans is used where the system has it, and plots are drawn without
//! labels where it does not.

use anyhow::{anyhow, Result};
use hec_core::env::point_maze::MazeMap;
use hec_core::env::{FourRooms, LAYOUT, NUM_CELLS};
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

const FONT_PATHS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

/// Registers a system font once; false when none is found.
pub(crate) fn fonts() -> bool {
    static OK: OnceLock<bool> = OnceLock::new();
    *OK.get_or_init(|| {
        for p in FONT_PATHS {
            if let Ok(bytes) = std::fs::read(p) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    })
}

/// Colours of the series, in order.
const COLOURS: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
];

/// One curve: a name, its per-episode mean and standard deviation.
pub struct Curve<'a> {
    /// Legend label.
    pub label: &'a str,
    /// Mean per episode.
    pub mean: &'a [f64],
    /// Standard deviation per episode.
    pub sd: &'a [f64],
}

pub(crate) fn err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("plot: {e}")
}

/// A per-episode quantity (steps, return), mean line and ±sd band per curve.
pub fn learning_curves(
    path: &Path,
    title: &str,
    y_label: &str,
    curves: &[Curve<'_>],
) -> Result<()> {
    draw(path, title, y_label, curves, None)
}

/// [`learning_curves`] of a positive quantity (steps) on a log axis, so that a curve that falls
/// from hundreds to tens stays readable at its low end; the band's lower edge is clamped at
/// the smallest mean.
pub fn learning_curves_log(
    path: &Path,
    title: &str,
    y_label: &str,
    curves: &[Curve<'_>],
) -> Result<()> {
    let floor = curves
        .iter()
        .flat_map(|c| c.mean.iter().copied())
        .filter(|m| *m > 0.0)
        .fold(f64::INFINITY, f64::min);
    let floor = if floor.is_finite() { floor * 0.8 } else { 1.0 };
    let logged: Vec<(Vec<f64>, Vec<f64>, Vec<f64>)> = curves
        .iter()
        .map(|c| {
            let lo = c
                .mean
                .iter()
                .zip(c.sd)
                .map(|(m, s)| (m - s).max(floor).log10());
            let hi = c
                .mean
                .iter()
                .zip(c.sd)
                .map(|(m, s)| (m + s).max(floor).log10());
            let mid = c.mean.iter().map(|m| m.max(floor).log10());
            (mid.collect(), lo.collect(), hi.collect())
        })
        .collect();
    // A log-space curve: mean = the midpoint line, the band drawn from lo to hi.
    let bands: Vec<(Vec<f64>, Vec<f64>)> = logged
        .iter()
        .map(|(_, lo, hi)| {
            let centre = lo.iter().zip(hi).map(|(l, h)| (l + h) / 2.0).collect();
            let half = lo.iter().zip(hi).map(|(l, h)| (h - l) / 2.0).collect();
            (centre, half)
        })
        .collect();
    let band_curves: Vec<Curve<'_>> = curves
        .iter()
        .zip(&bands)
        .map(|(c, (m, s))| Curve {
            label: c.label,
            mean: m,
            sd: s,
        })
        .collect();
    let lines: Vec<&[f64]> = logged.iter().map(|(m, _, _)| m.as_slice()).collect();
    draw(path, title, y_label, &band_curves, Some(&lines))
}

/// Draws bands (mean ± sd of each curve) and lines (`log_lines`: log10 values drawn on a
/// log-labelled axis, else each curve's mean).
fn draw(
    path: &Path,
    title: &str,
    y_label: &str,
    curves: &[Curve<'_>],
    log_lines: Option<&[&[f64]]>,
) -> Result<()> {
    let text = fonts();
    let root = BitMapBackend::new(path, (900, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let n = curves
        .iter()
        .map(|c| c.mean.len())
        .max()
        .unwrap_or(1)
        .max(1);
    // Counts (steps) start the axis at 0; returns may be negative; a log axis spans the data.
    let lows = curves
        .iter()
        .flat_map(|c| c.mean.iter().zip(c.sd).map(|(m, s)| m - s));
    let highs = curves
        .iter()
        .flat_map(|c| c.mean.iter().zip(c.sd).map(|(m, s)| m + s));
    let (y_min, y_max) = if log_lines.is_some() {
        let lo = lows.fold(f64::INFINITY, f64::min);
        let hi = highs.fold(f64::NEG_INFINITY, f64::max);
        if lo.is_finite() && hi.is_finite() {
            (lo - 0.05, hi + 0.05)
        } else {
            (0.0, 1.0)
        }
    } else {
        let y_min = lows.fold(0.0f64, f64::min) * 1.05;
        let y_max = highs.fold(if y_min < 0.0 { 0.0 } else { 1.0f64 }, f64::max) * 1.05;
        (y_min, y_max)
    };
    let mut builder = ChartBuilder::on(&root);
    builder.margin(12);
    if text {
        builder
            .caption(title, ("sans-serif", 22))
            .x_label_area_size(40)
            .y_label_area_size(60);
    } else {
        builder.x_label_area_size(10).y_label_area_size(10);
    }
    let mut chart = builder
        .build_cartesian_2d(0f64..n as f64, y_min..y_max.max(y_min + 1e-9))
        .map_err(err)?;
    let log_label = |v: &f64| {
        let x = 10f64.powf(*v);
        if x >= 10.0 {
            format!("{x:.0}")
        } else {
            format!("{x:.1}")
        }
    };
    if text && log_lines.is_some() {
        chart
            .configure_mesh()
            .x_desc("episode")
            .y_desc(y_label)
            .y_label_formatter(&log_label)
            .draw()
            .map_err(err)?;
    } else if text {
        chart
            .configure_mesh()
            .x_desc("episode")
            .y_desc(y_label)
            .draw()
            .map_err(err)?;
    } else {
        chart
            .configure_mesh()
            .disable_x_mesh()
            .disable_y_mesh()
            .draw()
            .map_err(err)?;
    }
    // Every band first, then every line, so that no band veils another curve's line.
    for (i, c) in curves.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let upper: Vec<(f64, f64)> = c
            .mean
            .iter()
            .zip(c.sd)
            .enumerate()
            .map(|(x, (m, s))| (x as f64, m + s))
            .collect();
        let lower: Vec<(f64, f64)> = c
            .mean
            .iter()
            .zip(c.sd)
            .enumerate()
            .rev()
            .map(|(x, (m, s))| (x as f64, (m - s).max(y_min)))
            .collect();
        let band: Vec<(f64, f64)> = upper.into_iter().chain(lower).collect();
        chart
            .draw_series(std::iter::once(Polygon::new(
                band,
                colour.mix(0.12).filled(),
            )))
            .map_err(err)?;
    }
    for (i, c) in curves.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let line = log_lines.map_or(c.mean, |l| l[i]);
        let series = chart
            .draw_series(LineSeries::new(
                line.iter().enumerate().map(|(x, &m)| (x as f64, m)),
                colour.stroke_width(2),
            ))
            .map_err(err)?;
        if text {
            series.label(c.label).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(3))
            });
        }
    }
    if text {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// The blue of a cell where `used` of its `total` steps were in the panel's option.
fn share_colour(used: u64, total: u64) -> RGBColor {
    let share = used as f64 / total as f64;
    let fade = |full: u8| (255.0 - (255.0 - full as f64) * share).round() as u8;
    RGBColor(fade(30), fade(80), fade(220))
}

/// Percentage of all steps in `counts[cell][option]` spent in option `o`.
fn option_percent(counts: &[Vec<u64>], o: usize) -> f64 {
    let used: u64 = counts
        .iter()
        .map(|row| row.get(o).copied().unwrap_or(0))
        .sum();
    let all: u64 = counts.iter().map(|row| row.iter().sum::<u64>()).sum();
    100.0 * used as f64 / all.max(1) as f64
}

/// Where each option is active: one grid panel per option; a cell's blue is the share of the
/// steps in that cell spent in that option. `counts[cell][option]`; the goal cell is green.
pub fn option_map(path: &Path, title: &str, counts: &[Vec<u64>], goal: usize) -> Result<()> {
    let text = fonts();
    let k = counts.iter().map(Vec::len).max().unwrap_or(1).max(1);
    let cell = 22i32;
    let panel = 13 * cell;
    let gap = 16i32;
    let top = if text { 40 } else { 8 };
    let width = (k as i32 * (panel + gap) + gap) as u32;
    let height = (panel + top + if text { 30 } else { 8 }) as u32;
    let root = BitMapBackend::new(path, (width, height)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    if text {
        root.draw(&Text::new(title, (gap, 8), ("sans-serif", 20)))
            .map_err(err)?;
    }
    for o in 0..k {
        let x0 = gap + o as i32 * (panel + gap);
        for (r, line) in LAYOUT.iter().enumerate() {
            for (c, ch) in line.bytes().enumerate() {
                let (x, y) = (x0 + c as i32 * cell, top + r as i32 * cell);
                let colour = if ch == b'#' {
                    RGBColor(60, 60, 60)
                } else {
                    RGBColor(255, 255, 255)
                };
                root.draw(&Rectangle::new(
                    [(x, y), (x + cell, y + cell)],
                    colour.filled(),
                ))
                .map_err(err)?;
            }
        }
        for (id, row) in counts.iter().enumerate().take(NUM_CELLS) {
            let total: u64 = row.iter().sum();
            let (r, c) = FourRooms::coords(id);
            let (x, y) = (x0 + c as i32 * cell, top + r as i32 * cell);
            let colour = if id == goal {
                RGBColor(40, 170, 60)
            } else if total == 0 {
                RGBColor(235, 235, 235)
            } else {
                share_colour(row.get(o).copied().unwrap_or(0), total)
            };
            root.draw(&Rectangle::new(
                [(x + 1, y + 1), (x + cell - 1, y + cell - 1)],
                colour.filled(),
            ))
            .map_err(err)?;
        }
        if text {
            let percent = option_percent(counts, o);
            root.draw(&Text::new(
                format!("option {o}: {percent:.0}% of steps"),
                (x0, top + panel + 6),
                ("sans-serif", 15),
            ))
            .map_err(err)?;
        }
    }
    root.present().map_err(err)?;
    Ok(())
}

/// The point maze's version of [`option_map`]: one panel per option over the maze's half-cell
/// bins (`counts[bin][option]`, bins of [`MazeMap::bin_of`]); blocks dark, the goal green, a
/// bin's blue the share of its steps spent in that option.
pub fn maze_option_map(path: &Path, title: &str, counts: &[Vec<u64>], map: &MazeMap) -> Result<()> {
    let text = fonts();
    let k = counts.iter().map(Vec::len).max().unwrap_or(1).max(1);
    let (rows, cols) = map.bins();
    let px = 22i32;
    let (pw, ph) = (cols as i32 * px, rows as i32 * px);
    let gap = 16i32;
    let top = if text { 40 } else { 8 };
    let width = (k as i32 * (pw + gap) + gap).max(620) as u32;
    let height = (ph + top + if text { 30 } else { 8 }) as u32;
    let root = BitMapBackend::new(path, (width, height)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    if text {
        root.draw(&Text::new(title, (gap, 8), ("sans-serif", 18)))
            .map_err(err)?;
    }
    let goal_bin = map.bin_of(map.goal);
    for o in 0..k {
        let x0 = gap + o as i32 * (pw + gap);
        for r in 0..rows {
            for c in 0..cols {
                let bin = r * cols + c;
                let blocked = map.blocks[r / 2][c / 2];
                let row = counts.get(bin);
                let total: u64 = row.map_or(0, |v| v.iter().sum());
                let colour = if blocked {
                    RGBColor(60, 60, 60)
                } else if bin == goal_bin {
                    RGBColor(40, 170, 60)
                } else if total == 0 {
                    RGBColor(235, 235, 235)
                } else {
                    share_colour(row.and_then(|v| v.get(o)).copied().unwrap_or(0), total)
                };
                // Rows of bins grow with y; draw y upwards.
                let (x, y) = (x0 + c as i32 * px, top + (rows - 1 - r) as i32 * px);
                root.draw(&Rectangle::new(
                    [(x + 1, y + 1), (x + px - 1, y + px - 1)],
                    colour.filled(),
                ))
                .map_err(err)?;
            }
        }
        if text {
            let percent = option_percent(counts, o);
            root.draw(&Text::new(
                format!("option {o}: {percent:.0}%"),
                (x0, top + ph + 6),
                ("sans-serif", 15),
            ))
            .map_err(err)?;
        }
    }
    root.present().map_err(err)?;
    Ok(())
}

/// Series of positive (x, y) points on log–log axes (both drawn as log10, labelled as powers
/// of ten), one colour each, points joined by lines. Each series is scaled to its own first
/// point (y / y₀), so that quantities of different units share the axes and a slope reads as
/// growth: 1 is linear, 0 is flat.
pub fn log_log(
    path: &Path,
    title: &str,
    x_label: &str,
    series: &[(&str, &[(f64, f64)])],
) -> Result<()> {
    let text = fonts();
    let logged: Vec<(&str, Vec<(f64, f64)>)> = series
        .iter()
        .map(|(name, pts)| {
            let pts: Vec<(f64, f64)> = pts
                .iter()
                .copied()
                .filter(|(x, y)| *x > 0.0 && *y > 0.0)
                .collect();
            let y0 = pts.first().map_or(1.0, |p| p.1);
            (
                *name,
                pts.iter()
                    .map(|(x, y)| (x.log10(), (y / y0).log10()))
                    .collect(),
            )
        })
        .collect();
    let all = logged.iter().flat_map(|(_, p)| p.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, 0.0f64, 0.0f64);
    for &(x, y) in all {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !x0.is_finite() {
        (x0, x1) = (0.0, 1.0);
    }
    let (x0, x1) = (x0.floor(), x1.ceil().max(x0.floor() + 1.0));
    let (y0, y1) = ((y0 - 0.2).floor(), (y1 + 0.2).ceil());
    let root = BitMapBackend::new(path, (900, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let mut builder = ChartBuilder::on(&root);
    builder.margin(15);
    if text {
        builder
            .caption(title, ("sans-serif", 22))
            .x_label_area_size(45)
            .y_label_area_size(70);
    }
    let mut chart = builder.build_cartesian_2d(x0..x1, y0..y1).map_err(err)?;
    if text {
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc("relative to the smallest size")
            .x_label_formatter(&|v| format!("1e{v:.0}"))
            .y_label_formatter(&|v| format!("1e{v:.0}"))
            .x_labels((x1 - x0) as usize + 1)
            .y_labels((y1 - y0) as usize + 1)
            .draw()
            .map_err(err)?;
    }
    for (i, (name, pts)) in logged.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let s = chart
            .draw_series(LineSeries::new(pts.iter().copied(), colour.stroke_width(2)))
            .map_err(err)?;
        if text {
            s.label(*name).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
        }
        chart
            .draw_series(pts.iter().map(|&p| Circle::new(p, 4, colour.filled())))
            .map_err(err)?;
    }
    if text {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .draw()
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// The tracking version of [`option_map`] (the paper's Figure 6): one panel per option; in
/// each, the target's distance (columns, near to far) against its bearing (rows, left of the
/// view at the top) for a target seen from behind and, below it, one seen from the front,
/// then a strip for a target out of view. A cell's blue is the share of its steps spent in
/// that option; grey cells were never visited. `counts[state][option]` over the state ids of
/// [`hec_core::env::tracking::StateBin`].
pub fn tracking_option_map(path: &Path, title: &str, counts: &[Vec<u64>]) -> Result<()> {
    use hec_core::env::tracking::{BEARING_BINS, DISTANCE_BIN, DISTANCE_BINS, UNSEEN_STATE};
    let text = fonts();
    let k = counts.iter().map(Vec::len).max().unwrap_or(1).max(1);
    let cell = 18i32;
    let (cols, rows) = (DISTANCE_BINS as i32, BEARING_BINS as i32);
    let label_h = if text { 18 } else { 4 };
    let panel_w = cols * cell;
    let panel_h = 2 * (rows * cell + label_h) + cell + label_h;
    let gap = 20i32;
    let top = if text { 40 } else { 8 };
    let width = (k as i32 * (panel_w + gap) + gap) as u32;
    let height = (top + panel_h + if text { 30 } else { 8 }) as u32;
    let root = BitMapBackend::new(path, (width, height)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    if text {
        root.draw(&Text::new(title, (gap, 8), ("sans-serif", 18)))
            .map_err(err)?;
    }
    let colour_of = |id: usize, o: usize| {
        let row = counts.get(id);
        let total: u64 = row.map_or(0, |r| r.iter().sum());
        if total == 0 {
            RGBColor(225, 225, 225)
        } else {
            share_colour(row.and_then(|r| r.get(o)).copied().unwrap_or(0), total)
        }
    };
    for o in 0..k {
        let x0 = gap + o as i32 * (panel_w + gap);
        let mut y = top;
        for (block, name) in [(0usize, "seen from behind"), (1, "seen from the front")] {
            if text {
                root.draw(&Text::new(name, (x0, y), ("sans-serif", 13)))
                    .map_err(err)?;
            }
            y += label_h;
            for b in 0..BEARING_BINS {
                for d in 0..DISTANCE_BINS {
                    let id = (block * DISTANCE_BINS + d) * BEARING_BINS + b;
                    let (x, yy) = (x0 + d as i32 * cell, y + b as i32 * cell);
                    root.draw(&Rectangle::new(
                        [(x + 1, yy + 1), (x + cell - 1, yy + cell - 1)],
                        colour_of(id, o).filled(),
                    ))
                    .map_err(err)?;
                }
            }
            y += rows * cell;
        }
        if text {
            root.draw(&Text::new("out of view", (x0, y), ("sans-serif", 13)))
                .map_err(err)?;
        }
        y += label_h;
        root.draw(&Rectangle::new(
            [(x0 + 1, y + 1), (x0 + panel_w - 1, y + cell - 1)],
            colour_of(UNSEEN_STATE, o).filled(),
        ))
        .map_err(err)?;
        if text {
            let percent = option_percent(counts, o);
            root.draw(&Text::new(
                format!(
                    "option {o}: {percent:.0}% of steps (0–{:.0} m →)",
                    DISTANCE_BINS as f32 * DISTANCE_BIN
                ),
                (x0, y + cell + 6),
                ("sans-serif", 13),
            ))
            .map_err(err)?;
        }
    }
    root.present().map_err(err)?;
    Ok(())
}
