//! `towline train`: MAPPO on one team size, resumable, with a progress bar.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use towline_trainer::config::PpoConfig;
use towline_trainer::env::ServerSpec;

/// Arguments of `towline train`.
#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Run folder: config.json, progress.csv and the checkpoint. A folder
    /// with a checkpoint is resumed.
    #[arg(long, default_value = "runs/train")]
    pub out: PathBuf,
    /// Hyper-parameters as JSON (fields of PpoConfig; unset keep defaults).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Team size (overrides the config).
    #[arg(long)]
    pub robots: Option<usize>,
    /// Training-plane server URLs, comma-separated (the episodes are split
    /// over them; a lost server is waited for, then left out); none starts
    /// an embedded server on loopback.
    #[arg(long, alias = "server", value_delimiter = ',')]
    pub servers: Vec<String>,
    /// Seconds a lost server gets to come back before training goes on
    /// without it (when others remain; with none left it waits 10 min).
    #[arg(long, default_value_t = 10.0)]
    pub server_grace: f32,
    /// Trainer token for --servers (the same on every server).
    #[arg(long, env = "TOWLINE_TRAINER_TOKEN", hide_env_values = true)]
    pub trainer_token: Option<String>,
    /// Stop after this many more updates (the budget otherwise); not with
    /// --curriculum, whose stages run to their budgets.
    #[arg(long, conflicts_with = "curriculum")]
    pub updates: Option<u64>,
    /// A team-size curriculum ROBOTS:ENV_STEPS[@SCENARIO],... run stage by
    /// stage in --out (stage k starts from stage k−1's actor, distils
    /// against every earlier stage's, and with `rehearsal_envs` rehearses
    /// every earlier stage's team on its scenario); budgets count
    /// environment steps (one step of the whole team, as the paper); a
    /// stage without @SCENARIO trains on the config's; `paper` is
    /// 1:15000000,2:10000000,3:10000000,4:15000000, and may begin a longer
    /// line (`paper,6:2000000@u-turn`). A resumed stage takes its budget
    /// from this line.
    #[arg(long)]
    pub curriculum: Option<String>,
}

/// glibc's allocator settings for the learner: one arena, and blocks below
/// 32 MiB (glibc's largest threshold) kept in the heap, never trimmed back.
/// With the defaults, every few-MB tensor candle allocates per operation
/// was a fresh mmap, page-faulted in and unmapped again (~2 M page faults
/// per update, a fifth of the learner's samples in the kernel's memory
/// management); with these, half the faults, and an update of the default
/// config learns in ~5.5 s instead of ~6.2 s here (the first one is slower
/// while the heap grows).
pub const LEARNER_MALLOC: &str =
    "glibc.malloc.arena_max=1:glibc.malloc.mmap_threshold=33554432:glibc.malloc.trim_threshold=4294967296";

/// Runs this same command again with [`LEARNER_MALLOC`] in
/// `GLIBC_TUNABLES` (glibc reads it only at start), unless the variable is
/// set already (a user's own settings are kept). Returns only if that
/// cannot be done; training then goes on with the defaults.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn rerun_with_learner_malloc() {
    use std::os::unix::process::CommandExt;
    if std::env::var_os("GLIBC_TUNABLES").is_some() {
        return;
    }
    let Ok(exe) = std::env::current_exe() else { return };
    let err = std::process::Command::new(exe)
        .args(std::env::args_os().skip(1))
        .env("GLIBC_TUNABLES", LEARNER_MALLOC)
        .exec();
    eprintln!("towline train: could not re-run with the learner's allocator settings ({err}); going on without");
}

/// Sets up this process as the learner runs in it (`towline train` and
/// `towline bench learner` alike): glibc's [`LEARNER_MALLOC`] settings
/// (re-running the command with them), and one thread per candle operation
/// (`RAYON_NUM_THREADS=1`, read on each call and by candle's own pool when
/// it starts): the learner already runs one part of each minibatch per core
/// (`learner_threads`), and a second thread team per operation spins at its
/// barrier for the other part (7.6 → 5.9 s per default update here). Call
/// before any thread starts; values the user set are kept.
pub fn learner_process() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    rerun_with_learner_malloc();
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
}

/// Trains until the budget, --updates, or Ctrl-C / SIGTERM (which saves a
/// checkpoint first).
pub fn run(args: TrainArgs) -> Result<()> {
    learner_process();
    let mut config: PpoConfig = match &args.config {
        Some(p) => towline_server::world::params::load_json(p)?,
        None => PpoConfig::default(),
    };
    if let Some(n) = args.robots {
        config.robots = n;
    }
    let servers: Vec<ServerSpec> = match (&args.servers[..], &args.trainer_token) {
        ([], _) => Vec::new(),
        (urls, Some(t)) => urls
            .iter()
            .map(|u| ServerSpec {
                url: u.clone(),
                token: t.clone(),
                grace_s: args.server_grace,
            })
            .collect(),
        (_, None) => anyhow::bail!("--servers needs --trainer-token (or TOWLINE_TRAINER_TOKEN)"),
    };
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    std::thread::spawn(move || {
        if let Ok(rt) = tokio::runtime::Builder::new_current_thread().enable_all().build() {
            rt.block_on(towline_server::serve_cli::shutdown_signal());
            flag.store(true, Ordering::SeqCst);
        }
    });
    let total = config.total_agent_steps;
    let bar = ProgressBar::new(total).with_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {human_pos}/{human_len} agent-steps, eta {eta}")
            .context("progress style")?,
    );
    let robots = config.robots;
    if let Some(spec) = &args.curriculum {
        let stages = towline_trainer::run::parse_stages(spec).map_err(|e| anyhow::anyhow!(e))?;
        let plan: Vec<String> = stages
            .iter()
            .map(|s| {
                format!(
                    "{} robot(s) for {} M environment steps ({} M agent-steps) on {}",
                    s.robots,
                    s.env_steps as f64 / 1e6,
                    s.agent_steps() as f64 / 1e6,
                    s.scenario_or(&config)
                )
            })
            .collect();
        println!(
            "training the curriculum {} into {} (a finished stage is skipped)",
            plan.join(", then "),
            args.out.display()
        );
        let total: u64 = stages.iter().map(|s| s.agent_steps()).sum();
        bar.set_length(total);
        let offsets: Vec<u64> = stages
            .iter()
            .scan(0, |acc, s| {
                let o = *acc;
                *acc += s.agent_steps();
                Some(o)
            })
            .collect();
        let done = towline_trainer::run::run_curriculum(&args.out, config, &stages, &servers, &stop, |k, t, log| {
            bar.set_position(offsets[k] + t.progress.agent_steps);
            bar.set_message(format!(
                "stage {}/{} ({} robots), update {}, success {:.0} %",
                k + 1,
                stages.len(),
                stages[k].robots,
                log.update,
                100.0 * log.success_rate
            ));
        })?;
        bar.finish_and_clear();
        for (k, s) in stages.iter().enumerate() {
            let dir = towline_trainer::run::stage_dir(&args.out, k, s);
            let csv = dir.join("progress.csv");
            if csv.exists() && crate::curves::has_updates(&csv)? {
                crate::curves::write(&csv, &dir.join("curves.png"))?;
            }
        }
        println!(
            "curriculum: {done} of {} stages finished in {}",
            stages.len(),
            args.out.display()
        );
        return Ok(());
    }
    println!(
        "training {} robot(s) on {} into {}",
        robots,
        config.scenario,
        args.out.display()
    );
    let csv = args.out.join("progress.csv");
    let curves = args.out.join("curves.png");
    let start = towline_trainer::run::StageStart::default();
    let trainer = towline_trainer::run::run(&args.out, config, &servers, args.updates, &stop, start, |t, log| {
        bar.set_position(t.progress.agent_steps);
        if log.update % 10 == 0 {
            if let Err(e) = crate::curves::write(&csv, &curves) {
                bar.println(format!("curves not drawn: {e:#}"));
            }
        }
        bar.set_message(format!(
            "stage {robots} robot(s), update {}, success {:.0} %, {:.0} sps",
            log.update,
            100.0 * log.success_rate,
            log.sps
        ));
    })?;
    bar.finish_and_clear();
    if crate::curves::has_updates(&csv)? {
        crate::curves::write(&csv, &curves)?;
        println!("curves: {}", curves.display());
    }
    println!(
        "stopped after {} updates, {} agent-steps, {} episodes; checkpoint in {}",
        trainer.progress.updates,
        trainer.progress.agent_steps,
        trainer.progress.episodes,
        args.out.display()
    );
    Ok(())
}

/// Arguments of `towline curves`.
#[derive(Args, Debug)]
pub struct CurvesArgs {
    /// The run folder (with progress.csv); several draw the runs' smoothed
    /// curves over each other, labelled by folder name (an experiment's arms).
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// Output picture; default FIRST_RUN/curves.png.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Draws the runs' curves.
pub fn curves(args: CurvesArgs) -> Result<()> {
    let out = args.out.unwrap_or_else(|| args.runs[0].join("curves.png"));
    let csvs: Vec<PathBuf> = args.runs.iter().map(|r| r.join("progress.csv")).collect();
    let runs: Vec<(String, &std::path::Path)> = args
        .runs
        .iter()
        .zip(&csvs)
        .map(|(run, csv)| {
            let name = run
                .file_name()
                .map_or_else(|| run.display().to_string(), |n| n.to_string_lossy().into_owned());
            (name, csv.as_path())
        })
        .collect();
    crate::curves::write_runs(&runs, &out)?;
    println!("{}", out.display());
    Ok(())
}

/// Arguments of `towline export`.
#[derive(Args, Debug)]
pub struct ExportArgs {
    /// The run (or stage) folder with a checkpoint.
    pub run: PathBuf,
    /// Output model; default RUN/actor.onnx.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Writes the checkpoint's actor as ONNX.
pub fn export(args: ExportArgs) -> Result<()> {
    let out = args.out.unwrap_or_else(|| args.run.join("actor.onnx"));
    let actor = towline_trainer::policy::load_actor(&args.run)?;
    towline_trainer::onnx::export_actor(&actor, &out).map_err(|e| anyhow::anyhow!(e))?;
    println!("{}", out.display());
    Ok(())
}
