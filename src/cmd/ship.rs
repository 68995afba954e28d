//! `towline ship`: a training run's actor as a policy for the repository:
//! the ONNX file in its deployment form, its evaluation table (policy and
//! baseline on the same unseen maps, run by ONNX Runtime as the agents run
//! it) and a JSON card saying what it is, how it was trained and how it
//! scored against the paper and the project's floor.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use serde::Serialize;
use towline_server::world::params::ForceLimit;
use towline_trainer::eval::{TableRow, EVAL_SEED_BASE};

use towline_agent::shield::ShieldConfig;

use super::eval::{evaluate, write, EvalArgs};
use crate::files::write_atomic;

/// The paper's success rates (Table I, 1024 maps) for 1–4 robots.
pub const PAPER_SUCCESS: [f64; 4] = [0.8098, 0.7146, 0.7190, 0.6894];
/// The project's floor for shipping as the default: 60 % at 1 robot, 40 %
/// at 2, 3 and 4.
pub const FLOOR: [f64; 4] = [0.60, 0.40, 0.40, 0.40];

/// Arguments of `towline ship`.
#[derive(Args, Debug)]
pub struct ShipArgs {
    /// Training run folder (a stage folder of a curriculum): its
    /// checkpoint's actor is exported.
    #[arg(long)]
    pub run: PathBuf,
    /// Folder the policy is written to: actor.onnx, card.json, table.{md,json,png}.
    #[arg(long, default_value = "models/policy")]
    pub out: PathBuf,
    /// Team sizes evaluated, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "1,2,3,4")]
    pub robots: Vec<usize>,
    /// Unseen maps per team size.
    #[arg(long, default_value_t = 200)]
    pub maps: usize,
    /// Worker threads for the evaluation.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Ship the actor behind the safety shield: evaluate it (and the
    /// baseline) with `towline eval --shield` and record the shield's
    /// settings in the card, for agents to run it with `--shield`.
    #[arg(long)]
    pub shield: bool,
    /// Evaluate it with commands sampled from its distribution (`towline
    /// eval --sample`, as the paper executes its policy) instead of its
    /// mean command; the card says which (`execution`), for agents to run
    /// it with `--sample-seed`.
    #[arg(long)]
    pub sample: bool,
}

/// The card written next to a shipped policy.
#[derive(Debug, Serialize)]
pub struct Card {
    /// The model file, relative to the card.
    pub model: String,
    /// What goes in and out of it.
    pub interface: String,
    /// How it was trained.
    pub training: serde_json::Value,
    /// Its evaluation.
    pub evaluation: Evaluated,
    /// Whether it reaches the floor at every team size evaluated (1–4).
    pub meets_floor: bool,
    /// The safety shield it runs behind (agents: `--shield`), if any.
    pub shield: Option<ShieldConfig>,
}

/// The evaluation part of a card.
#[derive(Debug, Serialize)]
pub struct Evaluated {
    /// Scenario of the maps.
    pub scenario: String,
    /// Seeds of the maps (never used in training).
    pub seeds: String,
    /// How the robots' force limit applied (`SimParams::force_limit`): the
    /// one the run trained under.
    pub force_limit: &'static str,
    /// How the policy's commands were chosen: `mean` or `sampled`.
    pub execution: &'static str,
    /// The policy, per team size.
    pub rows: Vec<TableRow>,
    /// The baseline controller on the same maps (behind the same shield).
    pub baseline: Vec<TableRow>,
    /// For a shielded policy: the bare actor on the same maps, without
    /// the shield.
    pub without_shield: Option<Vec<TableRow>>,
    /// The paper's success rates for 1–4 robots.
    pub paper_success: [f64; 4],
    /// The floor for 1–4 robots.
    pub floor: [f64; 4],
}

/// Whether every row for 1–4 robots is at or above the floor (rows for
/// larger teams are not judged); false when none of 1–4 was evaluated.
pub fn meets_floor(rows: &[TableRow]) -> bool {
    let judged: Vec<&TableRow> = rows.iter().filter(|r| (1..=4).contains(&r.robots)).collect();
    !judged.is_empty() && judged.iter().all(|r| r.success_rate >= FLOOR[r.robots - 1])
}

/// Exports, evaluates and writes the card.
pub fn run(args: ShipArgs) -> Result<()> {
    let checkpoint = args.run.join("checkpoint.json");
    let text = std::fs::read_to_string(&checkpoint)
        .with_context(|| format!("--run: no checkpoint at {}", checkpoint.display()))?;
    let saved: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", checkpoint.display()))?;
    let (Some(config), Some(progress)) = (saved.get("config"), saved.get("progress")) else {
        bail!("{}: no `config` or `progress` field", checkpoint.display());
    };
    let force_limit = match config.get("force_limit") {
        None => ForceLimit::default(),
        Some(v) => serde_json::from_value(v.clone())
            .with_context(|| format!("{}: config.force_limit", checkpoint.display()))?,
    };
    let actor = towline_trainer::policy::load_actor(&args.run)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let model = args.out.join("actor.onnx");
    towline_trainer::onnx::export_actor(&actor, &model).map_err(|e| anyhow::anyhow!("exporting: {e}"))?;
    let eval_args = EvalArgs {
        policy: model.display().to_string(),
        robots: args.robots.clone(),
        maps: args.maps,
        scenario: "random".into(),
        first_seed: EVAL_SEED_BASE,
        randomization: None,
        threads: args.threads,
        out: args.out.clone(),
        no_baseline: false,
        decentralized: false,
        sample: args.sample,
        sample_temperature: 1.0,
        force_limit,
        shield: args.shield,
        pictures: 0,
    };
    let e = evaluate(&eval_args)?;
    print!("{}", e.markdown);
    write(&eval_args, &e)?;
    let without_shield = if args.shield {
        let bare = EvalArgs {
            shield: false,
            no_baseline: true,
            out: args.out.join("without-shield"),
            ..eval_args.clone()
        };
        let e = evaluate(&bare)?;
        print!("{}", e.markdown);
        write(&bare, &e)?;
        Some(e.rows)
    } else {
        None
    };
    let card = Card {
        model: "actor.onnx".into(),
        interface: "inputs vector [B,10], grids [B,3·57·57] (0/1 as f32), hidden [B,128]; outputs mean [B,3], std [B,3], next hidden [B,128]; actions in units of the robot's limits (forward, lateral, yaw rate)".into(),
        training: serde_json::json!({
            "run": args.run.display().to_string(),
            "config": config,
            "progress": progress,
        }),
        meets_floor: meets_floor(&e.rows),
        shield: args.shield.then(ShieldConfig::default),
        evaluation: Evaluated {
            scenario: "random".into(),
            seeds: format!("{EVAL_SEED_BASE} + i for map i (training seeds are below {EVAL_SEED_BASE})"),
            force_limit: eval_args.force_limit.name(),
            execution: if args.sample { "sampled" } else { "mean" },
            rows: e.rows,
            baseline: e.baseline.unwrap_or_default(),
            without_shield,
            paper_success: PAPER_SUCCESS,
            floor: FLOOR,
        },
    };
    let card_path = args.out.join("card.json");
    write_atomic(&card_path, serde_json::to_string_pretty(&card)?.as_bytes())?;
    println!(
        "written: {} ({}), {}, table.md, table.json, table.png",
        card_path.display(),
        if card.meets_floor {
            "meets the floor at every team size"
        } else {
            "below the floor: not fit to be the demo's default"
        },
        model.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use towline_trainer::eval::MeanSd;

    fn row(robots: usize, success_rate: f64) -> TableRow {
        let z = MeanSd { mean: 0.0, sd: 0.0 };
        TableRow {
            robots,
            maps: 10,
            success_rate,
            load_speed: z,
            heading_cosine: z,
            collisions: 0,
            timeouts: 0,
            collisions_by_kind: Default::default(),
            success_by_pull: Vec::new(),
        }
    }

    #[test]
    fn the_floor_is_60_percent_alone_and_40_in_teams() {
        assert!(meets_floor(&[row(1, 0.6), row(2, 0.4), row(4, 0.41)]));
        assert!(!meets_floor(&[row(1, 0.59), row(2, 0.9)]));
        assert!(!meets_floor(&[row(1, 0.9), row(3, 0.39)]));
        // Teams beyond 4 are not judged; nothing judged is not a pass.
        assert!(meets_floor(&[row(1, 0.7), row(8, 0.0)]));
        assert!(!meets_floor(&[row(8, 1.0)]));
    }
}
