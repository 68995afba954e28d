//! Pictures a person can open: the scene of an episode (walls, obstacles, the
//! A* path, goal and local goal, load, robots, cables taut or slack), episode
//! trajectories as overlaid snapshots with later ones fainter (the paper's
//! Figs. 1 and 9), and one robot's three ego grids (Fig. 6). SVG or PNG by
//! the file's extension; written atomically (temporary file, then rename).

use std::path::Path;

use anyhow::{bail, Context, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use towline_server::world::episode::Snapshot;
use towline_server::world::geometry::{Rect, Vec2};
use towline_server::world::map::MapInstance;
use towline_server::world::observe::{Channel, Observation, GRID_SIZE};
use towline_server::world::params::SimParams;

const PIXELS_PER_METRE: f32 = 60.0;
const MARGIN: f32 = 20.0;
const OBSTACLE: RGBColor = RGBColor(70, 110, 170);
const LOAD: RGBColor = RGBColor(150, 95, 45);
const ROBOT: RGBColor = RGBColor(235, 190, 30);
const PATH: RGBColor = RGBColor(220, 40, 40);
const LOCAL_GOAL: RGBColor = RGBColor(255, 140, 0);
const TAUT: RGBColor = RGBColor(30, 30, 30);
const SLACK: RGBColor = RGBColor(150, 150, 150);

/// Output format chosen from a file name.
enum Format {
    Svg,
    Png,
}

fn format_of(path: &Path) -> Result<Format> {
    match path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .as_deref()
    {
        Some("svg") => Ok(Format::Svg),
        Some("png") => Ok(Format::Png),
        _ => bail!("{}: picture files must end in .svg or .png", path.display()),
    }
}

/// Draws with `draw` onto a `size` canvas and writes it to `path` atomically.
fn write_picture(
    path: &Path,
    size: (u32, u32),
    draw: impl Fn(&DrawingArea<SVGBackend, Shift>) -> Result<()>,
    draw_png: impl Fn(&DrawingArea<BitMapBackend, Shift>) -> Result<()>,
) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let tmp = path.with_extension(format!(
        "tmp.{}",
        path.extension().and_then(|e| e.to_str()).unwrap_or("out")
    ));
    match format_of(path)? {
        Format::Svg => {
            let mut svg = String::new();
            {
                let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
                draw(&root)?;
                root.present().context("rendering SVG")?;
            }
            std::fs::write(&tmp, svg).with_context(|| format!("writing {}", tmp.display()))?;
        }
        Format::Png => {
            let root = BitMapBackend::new(&tmp, size).into_drawing_area();
            draw_png(&root)?;
            root.present().with_context(|| format!("writing {}", tmp.display()))?;
        }
    }
    std::fs::rename(&tmp, path).with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))
}

/// Maps world metres to canvas pixels (y up in the world, down on the canvas).
#[derive(Clone, Copy)]
struct View {
    height_m: f32,
}

impl View {
    fn px(&self, p: Vec2) -> (i32, i32) {
        (
            (MARGIN + p.x * PIXELS_PER_METRE).round() as i32,
            (MARGIN + (self.height_m - p.y) * PIXELS_PER_METRE).round() as i32,
        )
    }

    fn polygon(&self, r: &Rect) -> Vec<(i32, i32)> {
        r.corners().iter().map(|c| self.px(*c)).collect()
    }
}

fn canvas_size(map: &MapInstance) -> (u32, u32) {
    let w = map.arena.width * PIXELS_PER_METRE + 2.0 * MARGIN;
    let h = map.arena.height * PIXELS_PER_METRE + 2.0 * MARGIN;
    (w.round() as u32, h.round() as u32)
}

fn star(view: &View, at: Vec2, radius: f32) -> Vec<(i32, i32)> {
    (0..10)
        .map(|k| {
            let r = if k % 2 == 0 { radius } else { radius * 0.45 };
            let a = std::f32::consts::FRAC_PI_2 + k as f32 * std::f32::consts::PI / 5.0;
            view.px(at + Vec2::new(a.cos(), a.sin()) * r)
        })
        .collect()
}

fn err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("drawing failed: {e:?}")
}

/// The fixed part of a scene: background, walls, obstacles, path and goal.
fn draw_map<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, view: &View, map: &MapInstance) -> Result<()> {
    area.fill(&WHITE).map_err(err)?;
    for r in map.walls.iter().chain(&map.obstacles) {
        area.draw(&Polygon::new(view.polygon(r), OBSTACLE.filled()))
            .map_err(err)?;
    }
    let path: Vec<(i32, i32)> = map.path.points.iter().map(|p| view.px(*p)).collect();
    area.draw(&PathElement::new(path, PATH.stroke_width(2))).map_err(err)?;
    area.draw(&Polygon::new(star(view, map.goal, 0.3), PATH.filled()))
        .map_err(err)?;
    Ok(())
}

/// One snapshot: cables, load, robots (with a heading notch), at `opacity`.
fn draw_snapshot<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    view: &View,
    s: &Snapshot,
    sim: &SimParams,
    opacity: f64,
) -> Result<()> {
    for r in &s.robots {
        let (color, width) = if r.taut { (TAUT, 2) } else { (SLACK, 1) };
        let line = vec![view.px(r.pose.position()), view.px(r.attachment)];
        area.draw(&PathElement::new(line, color.mix(opacity).stroke_width(width)))
            .map_err(err)?;
    }
    let load = Rect::new(s.load, sim.load_size, sim.load_size);
    area.draw(&Polygon::new(view.polygon(&load), LOAD.mix(opacity).filled()))
        .map_err(err)?;
    for r in &s.robots {
        let body = Rect::new(r.pose, sim.robot_length, sim.robot_width);
        area.draw(&Polygon::new(view.polygon(&body), ROBOT.mix(opacity).filled()))
            .map_err(err)?;
        area.draw(&Polygon::new(
            view.polygon(&body),
            BLACK.mix(opacity * 0.6).stroke_width(1),
        ))
        .map_err(err)?;
        let nose = r.pose.transform_point(Vec2::new(0.5 * sim.robot_length, 0.0));
        let left = r
            .pose
            .transform_point(Vec2::new(0.1 * sim.robot_length, 0.35 * sim.robot_width));
        let right = r
            .pose
            .transform_point(Vec2::new(0.1 * sim.robot_length, -0.35 * sim.robot_width));
        area.draw(&Polygon::new(
            vec![view.px(nose), view.px(left), view.px(right)],
            BLACK.mix(opacity * 0.7).filled(),
        ))
        .map_err(err)?;
    }
    Ok(())
}

fn draw_trajectory<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    map: &MapInstance,
    frames: &[Snapshot],
    sim: &SimParams,
) -> Result<()> {
    let view = View {
        height_m: map.arena.height,
    };
    draw_map(area, &view, map)?;
    // The load's trace, through every frame, under everything moving.
    let trace: Vec<(i32, i32)> = frames.iter().map(|f| view.px(f.load.position())).collect();
    area.draw(&PathElement::new(trace, LOAD.mix(0.6).stroke_width(2)))
        .map_err(err)?;
    let shown = pick_frames(frames, SNAPSHOTS_SHOWN);
    let n = shown.len();
    for (k, f) in shown.iter().enumerate() {
        // Earliest frame opaque, later ones fainter (down to 0.25).
        let opacity = if n > 1 {
            1.0 - 0.75 * k as f64 / (n - 1) as f64
        } else {
            1.0
        };
        draw_snapshot(area, &view, f, sim, opacity)?;
    }
    if let Some(last) = frames.last() {
        area.draw(&Polygon::new(star(&view, last.local_goal, 0.2), LOCAL_GOAL.filled()))
            .map_err(err)?;
    }
    Ok(())
}

/// How many of a trajectory's frames are drawn as snapshots.
const SNAPSHOTS_SHOWN: usize = 8;

/// Writes a scene (one frame) or a trajectory: the load's trace through
/// every frame, and eight of them, evenly spaced from the first to the
/// last, overlaid (later ones fainter).
pub fn write_trajectory(path: &Path, map: &MapInstance, frames: &[Snapshot], sim: &SimParams) -> Result<()> {
    write_picture(
        path,
        canvas_size(map),
        |a| draw_trajectory(a, map, frames, sim),
        |a| draw_trajectory(a, map, frames, sim),
    )
}

/// Picks up to `count` evenly spaced frames, always including the first and last.
fn pick_frames(frames: &[Snapshot], count: usize) -> Vec<&Snapshot> {
    if frames.len() <= count || count < 2 {
        return frames.iter().collect();
    }
    (0..count)
        .map(|k| &frames[k * (frames.len() - 1) / (count - 1)])
        .collect()
}

const CELL_PX: i32 = 6;
const PANEL_GAP: i32 = 16;

fn draw_grids<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, obs: &Observation) -> Result<()> {
    area.fill(&WHITE).map_err(err)?;
    let colors = [LOAD, OBSTACLE, ROBOT];
    for (k, channel) in [Channel::Load, Channel::Obstacles, Channel::Teammates]
        .into_iter()
        .enumerate()
    {
        let x0 = PANEL_GAP + k as i32 * (GRID_SIZE as i32 * CELL_PX + PANEL_GAP);
        let y0 = PANEL_GAP;
        let side = GRID_SIZE as i32 * CELL_PX;
        area.draw(&Rectangle::new(
            [(x0 - 1, y0 - 1), (x0 + side, y0 + side)],
            BLACK.stroke_width(1),
        ))
        .map_err(err)?;
        for r in 0..GRID_SIZE {
            for c in 0..GRID_SIZE {
                if obs.cell(channel, r, c) {
                    let (x, y) = (x0 + c as i32 * CELL_PX, y0 + r as i32 * CELL_PX);
                    area.draw(&Rectangle::new(
                        [(x, y), (x + CELL_PX, y + CELL_PX)],
                        colors[k].filled(),
                    ))
                    .map_err(err)?;
                }
            }
        }
        // The observing robot: a red mark at the centre cell, nose up.
        let c = (GRID_SIZE / 2) as i32 * CELL_PX;
        let (cx, cy) = (x0 + c + CELL_PX / 2, y0 + c + CELL_PX / 2);
        area.draw(&Polygon::new(
            vec![(cx, cy - 8), (cx - 5, cy + 5), (cx + 5, cy + 5)],
            PATH.filled(),
        ))
        .map_err(err)?;
    }
    Ok(())
}

/// Writes one robot's three ego grids (load, obstacles, teammates) side by side.
pub fn write_grids(path: &Path, obs: &Observation) -> Result<()> {
    let side = GRID_SIZE as i32 * CELL_PX;
    let size = ((3 * side + 4 * PANEL_GAP) as u32, (side + 2 * PANEL_GAP) as u32);
    write_picture(path, size, |a| draw_grids(a, obs), |a| draw_grids(a, obs))
}
