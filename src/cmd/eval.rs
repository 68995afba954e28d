//! `towline eval`: a policy on unseen random maps, the paper's Table I.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use towline_agent::baseline::Baseline;
use towline_server::world::scenario::Scenario;
use towline_trainer::eval::{self, TableRow};

/// Arguments of `towline eval`.
#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Policy: `baseline` (the non-learned controller), a training run
    /// folder (its checkpoint's actor in candle, deterministic) or an
    /// exported `FILE.onnx` (run by ONNX Runtime, as the agents run it).
    #[arg(long, default_value = "baseline")]
    pub policy: String,
    /// Team sizes, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "1,2,3,4")]
    pub robots: Vec<usize>,
    /// Maps per team size.
    #[arg(long, default_value_t = 200)]
    pub maps: usize,
    /// Scenario the maps are drawn from.
    #[arg(long, default_value = "random")]
    pub scenario: String,
    /// Worker threads.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Folder for table.md, table.json and table.png.
    #[arg(long, default_value = "out/eval")]
    pub out: PathBuf,
    /// Do not also evaluate the baseline controller on the same maps.
    #[arg(long)]
    pub no_baseline: bool,
}

/// Runs the evaluation and writes the table.
pub fn run(args: EvalArgs) -> Result<()> {
    let onnx = args
        .policy
        .ends_with(".onnx")
        .then(|| std::path::PathBuf::from(&args.policy));
    if let Some(path) = &onnx {
        // Fail early, naming the file, rather than once per robot.
        towline_agent::onnx_policy::OnnxPolicy::load(path).map_err(|e| anyhow::anyhow!("--policy: {e}"))?;
    }
    let learned = if args.policy == "baseline" || onnx.is_some() {
        None
    } else {
        let dir = std::path::Path::new(&args.policy);
        if !dir.join("checkpoint.safetensors").exists() {
            bail!(
                "--policy: {:?} is neither `baseline` nor a run folder with a checkpoint",
                args.policy
            );
        }
        Some(std::sync::Arc::new(towline_trainer::policy::load_actor(dir)?))
    };
    let make =
        |learned: &Option<std::sync::Arc<towline_trainer::nets::Actor>>| -> Box<dyn towline_agent::policy::Policy> {
            if let Some(path) = &onnx {
                return match towline_agent::onnx_policy::OnnxPolicy::load(path) {
                    Ok(p) => Box::new(p),
                    // Loaded once already above; a robot whose session cannot be
                    // made stands still rather than silently running another policy.
                    Err(e) => {
                        eprintln!("towline: warning: {e}: this robot stands still");
                        Box::new(Idle)
                    }
                };
            }
            match learned {
                Some(a) => Box::new(towline_trainer::policy::ActorPolicy::new(std::sync::Arc::clone(a))),
                None => Box::new(Baseline::default()),
            }
        };
    let scenario = Scenario::resolve(&args.scenario)?;
    let table_of =
        |label: &str, make: &(dyn Fn() -> Box<dyn towline_agent::policy::Policy> + Sync)| -> Result<Vec<TableRow>> {
            let mut rows = Vec::new();
            for &n in &args.robots {
                let bar = ProgressBar::new(args.maps as u64).with_style(
                    ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} maps, eta {eta}")
                        .context("progress style")?,
                );
                bar.set_message(format!("{label}, {n} robot(s)"));
                let metrics = eval::evaluate(&scenario, n, args.maps, args.threads, make, &|| bar.inc(1))?;
                bar.finish_and_clear();
                rows.push(TableRow::from_metrics(n, &metrics));
            }
            Ok(rows)
        };
    let rows = table_of(&args.policy, &|| make(&learned))?;
    // The baseline on the same maps, side by side (unless it is the policy).
    let baseline = if args.policy == "baseline" || args.no_baseline {
        None
    } else {
        Some(table_of("baseline", &|| Box::new(Baseline::default()))?)
    };
    let mut table = format!(
        "`{}` on {} unseen `{}` maps per team size\n\n",
        args.policy, args.maps, args.scenario
    );
    table += &eval::markdown(&rows);
    if let Some(b) = &baseline {
        table += &format!("\nthe baseline controller on the same maps\n\n{}", eval::markdown(b));
    }
    print!("{table}");
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    write_atomic(&args.out.join("table.md"), table.as_bytes())?;
    let json =
        serde_json::json!({ "policy": args.policy, "scenario": args.scenario, "rows": rows, "baseline": baseline });
    write_atomic(
        &args.out.join("table.json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    let series = |label: &str, rows: &[TableRow], f: fn(&TableRow) -> f64| {
        (
            label.to_string(),
            rows.iter().map(|r| (r.robots as f64, f(r))).collect::<Vec<_>>(),
        )
    };
    let mut panels = vec![
        crate::curves::Panel {
            title: "success rate".into(),
            series: vec![series(&args.policy, &rows, |r| r.success_rate)],
        },
        crate::curves::Panel {
            title: "average load speed (m/s), successes".into(),
            series: vec![series(&args.policy, &rows, |r| r.load_speed.mean)],
        },
    ];
    if let Some(b) = &baseline {
        panels[0].series.push(series("baseline", b, |r| r.success_rate));
        panels[1].series.push(series("baseline", b, |r| r.load_speed.mean));
    }
    crate::curves::write_panels(&args.out.join("table.png"), "robots", &panels)?;
    println!(
        "written: {} (and table.json, table.png)",
        args.out.join("table.md").display()
    );
    Ok(())
}

/// A robot that never moves.
struct Idle;

impl towline_agent::policy::Policy for Idle {
    fn initial_hidden(&self) -> Vec<f32> {
        Vec::new()
    }

    fn act(
        &mut self,
        _: &towline_server::world::observe::Observation,
        _: &[f32],
    ) -> towline_agent::policy::PolicyOutput {
        towline_agent::policy::PolicyOutput {
            mean: Default::default(),
            std: [0.0; 3],
            hidden: Vec::new(),
        }
    }
}

/// Writes `bytes` to `path` through a temporary file and a rename.
pub fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))
}
