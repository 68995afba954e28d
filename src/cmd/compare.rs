//! `towline compare`: two evaluations paired on the same maps, the
//! difference per team size with its 95 % interval.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use towline_trainer::paired::{self, EpisodeEnd, PairedRow};

use crate::curves::{write_panels, Panel};
use crate::files::write_atomic;

/// Arguments of `towline compare`.
#[derive(Args, Debug)]
pub struct CompareArgs {
    /// Evaluation A: a `towline eval` output folder or its `episodes.csv`.
    pub a: PathBuf,
    /// Evaluation B, on the same maps (same `--first-seed`, `--maps` and
    /// `--randomization`): B − A is reported.
    pub b: PathBuf,
    /// Which of A's tables to compare (its `policy` column, e.g.
    /// `baseline`); by default the evaluated policy's.
    #[arg(long)]
    pub policy_a: Option<String>,
    /// Which of B's tables to compare; by default the evaluated policy's.
    #[arg(long)]
    pub policy_b: Option<String>,
    /// Folder for compare.md, compare.json and compare.png.
    #[arg(long, default_value = "out/compare")]
    pub out: PathBuf,
}

/// Compares, prints the table and writes it with its picture.
pub fn run(args: CompareArgs) -> Result<()> {
    let (file_a, a) = load(&args.a, args.policy_a.as_deref(), "A")?;
    let (file_b, b) = load(&args.b, args.policy_b.as_deref(), "B")?;
    let rows = paired::compare((&file_a, &a), (&file_b, &b))?;
    let (label_a, label_b) = (&a[0].policy, &b[0].policy);
    let md = paired::markdown(&rows, label_a, label_b);
    print!("{md}");
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    write_atomic(&args.out.join("compare.md"), md.as_bytes())?;
    let json = serde_json::json!({
        "a": {"file": file_a, "policy": label_a},
        "b": {"file": file_b, "policy": label_b},
        "rows": rows,
    });
    write_atomic(
        &args.out.join("compare.json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    write_panels(
        &args.out.join("compare.png"),
        "robots",
        &panels(&rows, label_a, label_b),
    )?;
    eprintln!(
        "written: {} (and compare.json, compare.png)",
        args.out.join("compare.md").display()
    );
    Ok(())
}

/// One side's episodes: the file (a folder means its `episodes.csv`), read
/// and narrowed to one policy's table; errors name the side.
fn load(path: &Path, policy: Option<&str>, side: &str) -> Result<(String, Vec<EpisodeEnd>)> {
    let file = if path.is_dir() {
        path.join("episodes.csv")
    } else {
        path.to_path_buf()
    };
    let name = file.display().to_string();
    let text = std::fs::read_to_string(&file).with_context(|| format!("evaluation {side}: reading {name}"))?;
    let episodes = paired::read_episodes(&name, &text)?;
    // Never empty: a label without episodes is an error.
    let selected = paired::select(&name, &episodes, policy)?;
    Ok((name, selected))
}

/// The success rates of A and B, and B − A with its interval, against the
/// team size (in points).
fn panels(rows: &[PairedRow], label_a: &str, label_b: &str) -> [Panel; 2] {
    let series = |label: String, f: &dyn Fn(&PairedRow) -> f64| {
        (label, rows.iter().map(|r| (r.robots as f64, 100.0 * f(r))).collect())
    };
    [
        Panel {
            title: "success rate (%), paired maps".into(),
            series: vec![
                series(format!("A: {label_a}"), &|r| r.success_a),
                series(format!("B: {label_b}"), &|r| r.success_b),
            ],
        },
        Panel {
            title: "B − A (points), 95 % interval".into(),
            series: vec![
                series("B − A".into(), &|r| r.difference),
                series("95 % upper".into(), &|r| r.difference + r.interval),
                series("95 % lower".into(), &|r| r.difference - r.interval),
                series("0".into(), &|_| 0.0),
            ],
        },
    ]
}
