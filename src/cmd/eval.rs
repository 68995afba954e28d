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
    /// Folder for table.md and table.json.
    #[arg(long, default_value = "out/eval")]
    pub out: PathBuf,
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
    let mut rows: Vec<TableRow> = Vec::new();
    for &n in &args.robots {
        let bar = ProgressBar::new(args.maps as u64).with_style(
            ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} maps, eta {eta}").context("progress style")?,
        );
        bar.set_message(format!("{n} robot(s)"));
        let metrics = eval::evaluate(&scenario, n, args.maps, args.threads, &|| make(&learned), &|| {
            bar.inc(1)
        })?;
        bar.finish_and_clear();
        rows.push(TableRow::from_metrics(n, &metrics));
    }
    let table = eval::markdown(&rows);
    print!("{table}");
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    write_atomic(&args.out.join("table.md"), table.as_bytes())?;
    write_atomic(
        &args.out.join("table.json"),
        serde_json::to_string_pretty(&rows)?.as_bytes(),
    )?;
    println!("written: {}", args.out.join("table.md").display());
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
