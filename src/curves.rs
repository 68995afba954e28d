//! Training curves as a picture: success rate, reward per step, losses and
//! entropy against agent-steps, read from a run's `progress.csv`. Text is
//! drawn with DejaVu Sans, shipped in `assets/fonts` (no system fonts are
//! needed).

use std::path::Path;
use std::sync::Once;

use anyhow::{bail, Context, Result};
use plotters::prelude::*;

static FONT: Once = Once::new();

/// Registers the bundled font once.
pub fn register_font() {
    FONT.call_once(|| {
        let bytes: &'static [u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, bytes);
    });
}

/// Columns of `progress.csv`, by header name.
pub struct Progress {
    header: Vec<String>,
    rows: Vec<Vec<f64>>,
}

impl Progress {
    /// Reads `progress.csv`.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let mut lines = text.lines();
        let header: Vec<String> = lines.next().unwrap_or_default().split(',').map(String::from).collect();
        let rows = lines
            .filter(|l| !l.trim().is_empty())
            .map(|l| l.split(',').map(|v| v.parse::<f64>().unwrap_or(f64::NAN)).collect())
            .collect();
        Ok(Self { header, rows })
    }

    /// One column.
    pub fn column(&self, name: &str) -> Result<Vec<f64>> {
        let k = self
            .header
            .iter()
            .position(|h| h == name)
            .with_context(|| format!("progress.csv has no column {name}"))?;
        Ok(self
            .rows
            .iter()
            .map(|r| r.get(k).copied().unwrap_or(f64::NAN))
            .collect())
    }
}

/// One panel of a figure: a title and labelled lines of (x, y) points.
pub struct Panel {
    /// Caption.
    pub title: String,
    /// (legend label, points); non-finite points are skipped.
    pub series: Vec<(String, Vec<(f64, f64)>)>,
}

/// The panels of a run's curves, and the CSV column each draws.
const PANELS: [(&str, &str); 4] = [
    ("success rate", "charts/success_rate"),
    ("reward per step (m)", "charts/reward"),
    ("value loss", "losses/value_loss"),
    ("entropy", "losses/entropy"),
];

/// Writes `curves.png` (or .svg) for the run whose CSV is `csv`: every
/// update and their rolling mean.
pub fn write(csv: &Path, out: &Path) -> Result<()> {
    write_runs(&[(String::new(), csv)], out)
}

/// Whether the run whose CSV is `csv` has logged an update (a run stopped
/// before its first has only the header, and no curves to draw).
pub fn has_updates(csv: &Path) -> Result<bool> {
    Ok(!Progress::read(csv)?.column("agent_steps")?.is_empty())
}

/// Writes one picture of the runs whose CSVs are `runs` (label, path): for
/// one run as [`write`], for several (the arms of an experiment) each run's
/// rolling mean labelled by its name.
pub fn write_runs(runs: &[(String, &Path)], out: &Path) -> Result<()> {
    let mut progress = Vec::with_capacity(runs.len());
    for (label, csv) in runs {
        let p = Progress::read(csv)?;
        let x = p.column("agent_steps")?;
        if x.is_empty() {
            bail!("{}: no updates yet", csv.display());
        }
        progress.push((label, p, x));
    }
    let panels = PANELS
        .iter()
        .map(|(title, column)| {
            let mut series = Vec::new();
            for (label, p, x) in &progress {
                let y = p.column(column)?;
                let smoothed = || x.iter().copied().zip(rolling_mean(&y, SMOOTHING)).collect();
                if progress.len() == 1 {
                    series.push((
                        "per update".to_string(),
                        x.iter().copied().zip(y.iter().copied()).collect(),
                    ));
                    if y.len() >= 2 * SMOOTHING {
                        series.push((smoothed_label(), smoothed()));
                    }
                } else {
                    series.push((format!("{label} ({})", smoothed_label()), smoothed()));
                }
            }
            Ok(Panel {
                title: title.to_string(),
                series,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    write_panels(out, "agent-steps", &panels)
}

/// Updates per point of the smoothed training curves: single updates'
/// success rates (a dozen episodes each) swing between 0 and 1.
const SMOOTHING: usize = 50;

/// The legend label of a smoothed training curve; [`draw`] draws the raw
/// series before a series so labelled faintly.
fn smoothed_label() -> String {
    format!("mean of {SMOOTHING} updates")
}

/// The mean of each value and up to `window − 1` values before it (skipping
/// non-finite ones; NaN where all are).
fn rolling_mean(y: &[f64], window: usize) -> Vec<f64> {
    (0..y.len())
        .map(|i| {
            let w = y[i.saturating_sub(window - 1)..=i].iter().filter(|v| v.is_finite());
            let (sum, n) = w.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
            if n == 0 {
                f64::NAN
            } else {
                sum / n as f64
            }
        })
        .collect()
}

/// An axis value in few characters: 1.5 M, 250 k, 0.42.
fn compact(v: f64) -> String {
    let a = v.abs();
    if a >= 1e6 {
        format!("{:.1} M", v / 1e6)
    } else if a >= 1e4 {
        format!("{:.0} k", v / 1e3)
    } else if a >= 100.0 || v == v.trunc() {
        format!("{v:.0}")
    } else if a >= 1.0 {
        format!("{v:.1}")
    } else if a >= 0.1 {
        format!("{v:.2}")
    } else {
        format!("{v:.3}")
    }
}

/// Writes panels side by side (two per row) as PNG or SVG, atomically.
pub fn write_panels(out: &Path, x_label: &str, panels: &[Panel]) -> Result<()> {
    register_font();
    let tmp = out.with_extension(format!(
        "tmp.{}",
        out.extension().and_then(|e| e.to_str()).unwrap_or("png")
    ));
    let cols = panels.len().clamp(1, 2);
    let rows = panels.len().div_ceil(cols).max(1) as u32;
    let size = (500 * cols as u32, 350 * rows);
    match out.extension().and_then(|e| e.to_str()) {
        Some("svg") => draw(SVGBackend::new(&tmp, size).into_drawing_area(), x_label, panels)?,
        Some("png") => draw(BitMapBackend::new(&tmp, size).into_drawing_area(), x_label, panels)?,
        _ => bail!("{}: pictures must be .png or .svg", out.display()),
    }
    std::fs::rename(&tmp, out).with_context(|| format!("writing {}", out.display()))
}

const COLORS: [RGBColor; 6] = [
    BLUE,
    RED,
    RGBColor(0, 140, 0),
    RGBColor(200, 120, 0),
    RGBColor(120, 0, 160),
    RGBColor(0, 150, 160),
];

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    x_label: &str,
    panels: &[Panel],
) -> Result<()> {
    let err = |e: &dyn std::fmt::Debug| anyhow::anyhow!("drawing curves: {e:?}");
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let cols = panels.len().clamp(1, 2);
    let areas = root.split_evenly((panels.len().div_ceil(cols).max(1), cols));
    for (area, panel) in areas.iter().zip(panels) {
        let points = || {
            panel
                .series
                .iter()
                .flat_map(|(_, p)| p.iter())
                .filter(|(x, y)| x.is_finite() && y.is_finite())
        };
        let (xlo, xhi) = points().fold((f64::MAX, f64::MIN), |(a, b), &(x, _)| (a.min(x), b.max(x)));
        let (lo, hi) = points().fold((f64::MAX, f64::MIN), |(a, b), &(_, y)| (a.min(y), b.max(y)));
        let (xlo, xhi) = if xlo < xhi {
            (xlo, xhi)
        } else {
            (xlo.min(0.0), xlo.max(0.0) + 1.0)
        };
        let (lo, hi) = if lo < hi {
            (lo, hi + 0.05 * (hi - lo))
        } else {
            (lo.min(0.0) - 0.5, lo.max(0.0) + 0.5)
        };
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, ("sans-serif", 18))
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(55)
            .build_cartesian_2d(xlo..xhi, lo..hi)
            .map_err(|e| err(&e))?;
        // Whole-number x (team sizes) over a short range: one label per value.
        let whole = points().all(|(x, _)| x.fract() == 0.0) && xhi - xlo <= 16.0;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .x_labels(if whole { (xhi - xlo) as usize + 1 } else { 10 })
            .x_label_formatter(&|x| compact(*x))
            .y_label_formatter(&|y| compact(*y))
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(|e| err(&e))?;
        // A smoothed companion: its raw series drawn faint beneath it.
        let smoothed = panel.series.len() == 2 && panel.series[1].0 == smoothed_label();
        for (k, (label, pts)) in panel.series.iter().enumerate() {
            let color = COLORS[k % COLORS.len()];
            let color = if smoothed && k == 0 {
                color.mix(0.25)
            } else {
                color.to_rgba()
            };
            let line = pts.iter().copied().filter(|(x, y)| x.is_finite() && y.is_finite());
            let drawn = chart
                .draw_series(LineSeries::new(line.clone(), color.stroke_width(2)))
                .map_err(|e| err(&e))?;
            if !label.is_empty() {
                drawn
                    .label(label.as_str())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
            }
            if pts.len() < 30 {
                chart
                    .draw_series(line.map(|p| Circle::new(p, 3, color.filled())))
                    .map_err(|e| err(&e))?;
            }
        }
        if panel.series.iter().any(|(l, _)| !l.is_empty()) {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 12))
                .draw()
                .map_err(|e| err(&e))?;
        }
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rolling_mean_averages_the_window_before_each_point_and_skips_gaps() {
        let m = rolling_mean(&[1.0, 3.0, f64::NAN, 5.0, 7.0], 2);
        assert_eq!(m[..2], [1.0, 2.0]);
        assert_eq!(m[2], 3.0);
        assert_eq!(m[3..], [5.0, 6.0]);
        assert!(rolling_mean(&[f64::NAN], 3)[0].is_nan());
    }

    #[test]
    fn axis_values_are_compact() {
        assert_eq!(compact(1_500_000.0), "1.5 M");
        assert_eq!(compact(250_000.0), "250 k");
        assert_eq!(compact(400.0), "400");
        assert_eq!(compact(3.0), "3");
        assert_eq!(compact(2.5), "2.5");
        assert_eq!(compact(0.42), "0.42");
        assert_eq!(compact(0.015), "0.015");
    }
}
