//! `towline bench centralized`: the paper's Fig. 11 comparison, planning
//! time per replanning step against team size, for the centralized MPPI
//! planner (one process for the whole team) and the learned actor (each
//! robot decides for itself, so its time per step is one robot's inference).

use std::path::Path;

use anyhow::{bail, Result};
use serde::Serialize;
use towline_server::world::scenario::Scenario;
use towline_server::world::EpisodeConfig;
use towline_trainer::centralized::{planning_times, MppiConfig};

use super::median;
use crate::files::write_atomic;

/// One team size's figures.
#[derive(Clone, Debug, Serialize)]
pub struct PlanningRow {
    /// Team size.
    pub robots: usize,
    /// Median planning time per replanning step (ms), one per sample budget
    /// in [`PlanningTime::budgets`] order.
    pub centralized_ms: Vec<f64>,
    /// The learned actor's median decision time per robot, batch 1 (ms):
    /// the decentralized team's time per step, each robot on its own computer.
    pub learned_per_robot_ms: f64,
}

/// What the benchmark measured.
#[derive(Clone, Debug, Serialize)]
pub struct PlanningTime {
    /// The planner's config apart from its sample budgets.
    pub config: MppiConfig,
    /// The sample budgets measured.
    pub budgets: Vec<Budget>,
    /// Scenario of the episodes.
    pub scenario: String,
    /// Replanning steps measured per team size and budget.
    pub steps: usize,
    /// Threads the planner's rollouts ran on.
    pub threads: usize,
    /// One row per team size.
    pub rows: Vec<PlanningRow>,
}

/// A sample budget: samples per iteration and the horizon in control steps.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct Budget {
    /// Sampled joint sequences per iteration.
    pub samples: usize,
    /// Control steps each rollout looks ahead.
    pub horizon: usize,
}

impl std::str::FromStr for Budget {
    type Err = String;

    /// `SAMPLESxHORIZON`, e.g. `64x15`.
    fn from_str(s: &str) -> Result<Self, String> {
        let parse = |v: &str| v.trim().parse::<usize>().ok().filter(|n| *n > 0);
        match s.split_once('x').map(|(a, b)| (parse(a), parse(b))) {
            Some((Some(samples), Some(horizon))) => Ok(Self { samples, horizon }),
            _ => Err(format!("{s:?} is not SAMPLESxHORIZON with both positive, e.g. 64x15")),
        }
    }
}

impl std::fmt::Display for Budget {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} samples × {} steps", self.samples, self.horizon)
    }
}

/// Measures every team size of `robots` at every budget of `budgets`
/// (episodes of `scenario`, seed 1) and the actor `policy`'s inference.
pub fn run(
    base: &MppiConfig,
    budgets: &[Budget],
    robots: &[usize],
    steps: usize,
    scenario: &str,
    policy: &Path,
) -> Result<PlanningTime> {
    if steps == 0 {
        bail!("--steps: must be at least 1");
    }
    let resolved = Scenario::resolve(scenario)?;
    let inference = super::inference::run(policy, robots, 200).map_err(|e| anyhow::anyhow!("--policy: {e}"))?;
    let bar = indicatif::ProgressBar::new((robots.len() * budgets.len()) as u64).with_style(
        indicatif::ProgressStyle::with_template("planning time [{bar:30}] {pos}/{len}  eta {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut rows = Vec::with_capacity(robots.len());
    for (&n, learned) in robots.iter().zip(&inference) {
        let mut centralized_ms = Vec::with_capacity(budgets.len());
        for b in budgets {
            let config = MppiConfig {
                samples: b.samples,
                horizon: b.horizon,
                ..base.clone()
            };
            config.validate().map_err(|e| anyhow::anyhow!("--budgets: {e}"))?;
            let times = planning_times(EpisodeConfig::new(resolved.clone(), n, 1), &config, steps)?;
            centralized_ms.push(1e3 * median(times));
            bar.inc(1);
        }
        rows.push(PlanningRow {
            robots: n,
            centralized_ms,
            learned_per_robot_ms: learned.per_robot_us / 1e3,
        });
    }
    bar.finish_and_clear();
    Ok(PlanningTime {
        config: base.clone(),
        budgets: budgets.to_vec(),
        scenario: scenario.to_string(),
        steps,
        threads: rayon::current_num_threads(),
        rows,
    })
}

impl PlanningTime {
    /// The table as markdown, under a caption naming the budgets.
    pub fn markdown(&self) -> String {
        let heads: Vec<String> = self
            .budgets
            .iter()
            .map(|b| format!("centralized MPPI, {b} (ms)"))
            .collect();
        let mut md = format!(
            "planning time per replanning step, `{}`, median of {} steps; MPPI {} iteration(s) on {} threads; the learned actor per robot at batch 1 (ONNX Runtime, 1 thread); in brackets the centralized time over the learned one\n\n| robots | {} | learned, per robot (ms) |\n|---|{}---|\n",
            self.scenario,
            self.steps,
            self.config.iterations,
            self.threads,
            heads.join(" | "),
            "---|".repeat(heads.len())
        );
        for r in &self.rows {
            let cells: Vec<String> = r
                .centralized_ms
                .iter()
                .map(|t| format!("{t:.1} ({:.0}×)", t / r.learned_per_robot_ms))
                .collect();
            md += &format!(
                "| {} | {} | {:.3} |\n",
                r.robots,
                cells.join(" | "),
                r.learned_per_robot_ms
            );
        }
        md
    }

    /// Writes planning-time.md, planning-time.json and planning-time.png
    /// into `out`.
    pub fn write(&self, out: &Path) -> Result<()> {
        std::fs::create_dir_all(out)?;
        write_atomic(&out.join("planning-time.md"), self.markdown().as_bytes())?;
        write_atomic(
            &out.join("planning-time.json"),
            serde_json::to_string_pretty(self)?.as_bytes(),
        )?;
        let mut series: Vec<(String, Vec<(f64, f64)>)> = self
            .budgets
            .iter()
            .enumerate()
            .map(|(k, b)| {
                (
                    format!("centralized MPPI, {b}"),
                    self.rows
                        .iter()
                        .map(|r| (r.robots as f64, r.centralized_ms[k].max(1e-3).log10()))
                        .collect(),
                )
            })
            .collect();
        series.push((
            "learned, per robot (decentralized)".into(),
            self.rows
                .iter()
                .map(|r| (r.robots as f64, r.learned_per_robot_ms.max(1e-3).log10()))
                .collect(),
        ));
        let panels = [crate::curves::Panel {
            title: "planning time per replanning step, log10 ms".into(),
            series,
        }];
        crate::curves::write_panels(&out.join("planning-time.png"), "robots", &panels)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_budget_reads_as_samples_x_horizon_and_names_what_is_wrong() {
        assert_eq!(
            "64x15".parse::<Budget>(),
            Ok(Budget {
                samples: 64,
                horizon: 15
            })
        );
        assert_eq!(
            "16x30".parse::<Budget>().map(|b| b.to_string()),
            Ok("16 samples × 30 steps".into())
        );
        for bad in ["64", "0x15", "64x", "ax15"] {
            let e = bad.parse::<Budget>().unwrap_err();
            assert!(e.contains("SAMPLESxHORIZON"), "{bad}: {e}");
        }
    }
}
