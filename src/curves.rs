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

/// Writes `curves.png` (or .svg) for the run whose CSV is `csv`.
pub fn write(csv: &Path, out: &Path) -> Result<()> {
    register_font();
    let p = Progress::read(csv)?;
    let x = p.column("agent_steps")?;
    if x.is_empty() {
        bail!("{}: no updates yet", csv.display());
    }
    let panels = [
        ("success rate", "charts/success_rate"),
        ("reward per step (m)", "charts/reward"),
        ("value loss", "losses/value_loss"),
        ("entropy", "losses/entropy"),
    ];
    let series: Vec<Vec<f64>> = panels.iter().map(|(_, c)| p.column(c)).collect::<Result<_>>()?;
    let tmp = out.with_extension(format!(
        "tmp.{}",
        out.extension().and_then(|e| e.to_str()).unwrap_or("png")
    ));
    match out.extension().and_then(|e| e.to_str()) {
        Some("svg") => draw(
            SVGBackend::new(&tmp, (1000, 700)).into_drawing_area(),
            &x,
            &panels,
            &series,
        )?,
        Some("png") => draw(
            BitMapBackend::new(&tmp, (1000, 700)).into_drawing_area(),
            &x,
            &panels,
            &series,
        )?,
        _ => bail!("{}: curves must be .png or .svg", out.display()),
    }
    std::fs::rename(&tmp, out).with_context(|| format!("writing {}", out.display()))
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    x: &[f64],
    panels: &[(&str, &str)],
    series: &[Vec<f64>],
) -> Result<()> {
    let err = |e: &dyn std::fmt::Debug| anyhow::anyhow!("drawing curves: {e:?}");
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let areas = root.split_evenly((2, 2));
    let xmax = x.iter().cloned().fold(1.0, f64::max);
    for ((area, (title, _)), ys) in areas.iter().zip(panels.iter()).zip(series) {
        let finite: Vec<f64> = ys.iter().copied().filter(|v| v.is_finite()).collect();
        let (lo, hi) = finite
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        let (lo, hi) = if lo < hi {
            (lo, hi + 0.05 * (hi - lo))
        } else {
            (lo - 1.0, lo + 1.0)
        };
        let mut chart = ChartBuilder::on(area)
            .caption(*title, ("sans-serif", 18))
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..xmax, lo..hi)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc("agent-steps")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(|e| err(&e))?;
        let points = x.iter().zip(ys).filter(|(_, y)| y.is_finite()).map(|(a, b)| (*a, *b));
        chart
            .draw_series(LineSeries::new(points, BLUE.stroke_width(2)))
            .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}
