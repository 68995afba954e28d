//! `towline eval`: a policy on unseen random maps, the paper's Table I.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use towline_agent::baseline::Baseline;
use towline_agent::shield::{ShieldConfig, Shielded};
use towline_core::policy::ActionSampler;
use towline_server::host::hosted::{ClockMode, EpisodeOptions};
use towline_server::world::metrics::EpisodeMetrics;
use towline_server::world::params::{ForceLimit, RandomizationParams};
use towline_server::world::scenario::Scenario;
use towline_server::world::EndCause;
use towline_trainer::centralized::{Mppi, MppiConfig};
use towline_trainer::eval::{self, MapSet, TableRow};

use super::embedded::{run_with_agents, Embedded};
use crate::files::write_atomic;

/// Arguments of `towline eval`.
#[derive(Args, Debug, Clone)]
pub struct EvalArgs {
    /// Policy: `baseline` (the non-learned controller), a training run
    /// folder (its checkpoint's actor in candle, deterministic), an
    /// exported `FILE.onnx` (run by ONNX Runtime, as the agents run it), or
    /// `centralized[:CONFIG.json]`: the centralized MPPI planner over the
    /// joint commands, seeing the global state (not decentralized; the
    /// paper's comparison; CONFIG sets its sample budget, docs/centralized.md).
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
    /// Seed of the first map (map i uses this + i). The default is the
    /// first held-out seed, above every training seed; pick another to
    /// evaluate on maps no earlier table used.
    #[arg(long, default_value_t = eval::EVAL_SEED_BASE)]
    pub first_seed: u64,
    /// Domain-randomization ranges as JSON (fields of RandomizationParams
    /// in docs/world.md; unset fields keep their defaults), e.g. a fixed
    /// load mass or friction.
    #[arg(long)]
    pub randomization: Option<PathBuf>,
    /// Worker threads.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Folder for table.md, table.json, table.png and episodes.csv (one
    /// line per episode: map, seed, how and when it ended).
    #[arg(long, default_value = "out/eval")]
    pub out: PathBuf,
    /// Do not also evaluate the baseline controller on the same maps.
    #[arg(long)]
    pub no_baseline: bool,
    /// Run every map through an embedded gRPC server in lockstep with one
    /// `towline agent` OS process per robot (policy `baseline` or an ONNX
    /// file), as deployed; the table is identical to the in-process one.
    /// `--threads` episodes run at once.
    #[arg(long)]
    pub decentralized: bool,
    /// Draw each command of the learned policy from its Gaussian, as the
    /// paper executes its policy, instead of sending the mean; seeded per
    /// map and robot, so a table repeats (and `--decentralized` gives the
    /// same one).
    #[arg(long)]
    pub sample: bool,
    /// With `--sample`, every std of the policy's Gaussian times this
    /// before drawing (1: the policy's own distribution; 0.5 half as wide,
    /// 2 twice): how the table moves with the exploration noise.
    #[arg(long, default_value_t = 1.0)]
    pub sample_temperature: f32,
    /// How the robots' force limit applies: `body-axes` (forward and lateral
    /// each limited, the default physics), `norm` (the force's norm
    /// limited, the former default physics) or `traction` (the body's own
    /// force limited to 24 N, its pull on a taut cable to 10 N; docs/world.md,
    /// "Force limit"). Evaluate a policy under the physics it trained in.
    #[arg(long, default_value = "body-axes")]
    pub force_limit: ForceLimit,
    /// Run the policy, and the baseline beside it, behind the safety shield
    /// (`towline agent --shield`): each command scaled down or turned aside
    /// when it would close in on what the robot's own grids show.
    #[arg(long)]
    pub shield: bool,
    /// Also draw, per team size, the first N maps the policy did not
    /// finish (`failures/{robots}robots-map{k}-{end}.png` in --out: the
    /// load's trace and eight snapshots), each rerun in-process from its
    /// seed, which repeats it (with --decentralized too).
    #[arg(long, default_value_t = 0)]
    pub pictures: usize,
}

/// What an evaluation found.
pub struct Evaluation {
    /// The policy's rows, one per team size.
    pub rows: Vec<TableRow>,
    /// The baseline controller's rows on the same maps, unless left out.
    pub baseline: Option<Vec<TableRow>>,
    /// Both as markdown, with a caption.
    pub markdown: String,
    /// Every episode of every table, as CSV (`episodes.csv`).
    pub episodes_csv: String,
    /// The randomization ranges the maps drew from.
    pub randomization: RandomizationParams,
}

/// Runs the evaluation, prints the table and writes it.
pub fn run(args: EvalArgs) -> Result<()> {
    let e = evaluate(&args)?;
    print!("{}", e.markdown);
    write(&args, &e)?;
    println!(
        "written: {} (and table.json, table.png, episodes.csv)",
        args.out.join("table.md").display()
    );
    Ok(())
}

/// Evaluates the policy (and the baseline) on the maps `args` name.
pub fn evaluate(args: &EvalArgs) -> Result<Evaluation> {
    let onnx = args
        .policy
        .ends_with(".onnx")
        .then(|| std::path::PathBuf::from(&args.policy));
    if let Some(path) = &onnx {
        // Fail early, naming the file, rather than once per robot.
        towline_agent::onnx_policy::OnnxPolicy::load(path).map_err(|e| anyhow::anyhow!("--policy: {e}"))?;
    }
    let mppi = centralized_config(&args.policy)?;
    if mppi.is_some() {
        for (set, flag) in [
            (args.shield, "--shield"),
            (args.sample, "--sample"),
            (args.decentralized, "--decentralized"),
            (args.pictures > 0, "--pictures"),
        ] {
            if set {
                bail!(
                    "{flag}: the centralized planner has no per-robot policy to shield, sample, run as agents or rerun"
                );
            }
        }
    } else {
        super::check_sample(args.sample, &args.policy)?;
    }
    check_temperature(args)?;
    if args.decentralized && args.policy != "baseline" && onnx.is_none() {
        bail!(
            "--decentralized runs `towline agent` processes, which take `baseline` or an ONNX file; for a run folder pass its actor.onnx"
        );
    }
    let learned = if args.policy == "baseline" || onnx.is_some() || mppi.is_some() {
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
    let make = |learned: &Option<std::sync::Arc<towline_trainer::nets::Actor>>,
                sample_seed: u64|
     -> Box<dyn towline_core::policy::Policy> {
        let sampler = args
            .sample
            .then(|| ActionSampler::new(sample_seed).with_temperature(args.sample_temperature));
        if let Some(path) = &onnx {
            return match towline_agent::onnx_policy::OnnxPolicy::load(path) {
                Ok(p) => Box::new(p.sampled(sampler)),
                // Loaded once already above; a robot whose session cannot be
                // made stands still rather than silently running another policy.
                Err(e) => {
                    eprintln!("towline: warning: {e}: this robot stands still");
                    Box::new(towline_core::policy::Idle)
                }
            };
        }
        match learned {
            Some(a) => Box::new(towline_trainer::policy::ActorPolicy::new(
                std::sync::Arc::clone(a),
                sampler,
            )),
            None => Box::new(Baseline::default()),
        }
    };
    let scenario = Scenario::resolve(&args.scenario)?;
    let randomization = match &args.randomization {
        Some(path) => RandomizationParams::load(path).with_context(|| "--randomization".to_string())?,
        None => RandomizationParams::default(),
    };
    let sets: Vec<MapSet> = args
        .robots
        .iter()
        .map(|&robots| MapSet {
            first_seed: args.first_seed,
            force_limit: args.force_limit,
            randomization: randomization.clone(),
            ..MapSet::new(&scenario, robots)
        })
        .collect();
    let exe = std::env::current_exe().context("finding this program")?;
    // Each map's load, per team size, for both tables' episodes.csv lines.
    let loads = sets
        .iter()
        .map(|set| eval::map_loads(set, args.maps))
        .collect::<Result<Vec<_>, _>>()?;
    // Each table's rows, and its episodes as lines of episodes.csv.
    // `pictures`: how many failed maps per team size to draw.
    let table_of = |label: &str,
                    make: &(dyn Fn(u64) -> Box<dyn towline_core::policy::Policy> + Sync),
                    pictures: usize|
     -> Result<(Vec<TableRow>, String)> {
        let (mut rows, mut csv) = (Vec::new(), String::new());
        for (set, loads) in sets.iter().zip(&loads) {
            let n = set.robots;
            let bar = ProgressBar::new(args.maps as u64).with_style(
                ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} maps, eta {eta}")
                    .context("progress style")?,
            );
            bar.set_message(format!("{label}, {n} robot(s)"));
            let shielded = |seed| {
                let policy = make(seed);
                if args.shield {
                    Box::new(Shielded::new(policy, ShieldConfig::default()))
                } else {
                    policy
                }
            };
            let metrics = if let (Some(config), false) = (&mppi, label == "baseline") {
                centralized(config, set, args.maps, &|| bar.inc(1))?
            } else if args.decentralized {
                // The agents run the policy named on the command line.
                decentralized(args, label == "baseline", set, &exe, &|| bar.inc(1))?
            } else {
                eval::evaluate(set, args.maps, args.threads, &shielded, &|| bar.inc(1))?
            };
            bar.finish_and_clear();
            draw_failures(&args.out.join("failures"), set, &metrics, pictures, &shielded)?;
            csv += &eval::episodes_csv(label, set, &metrics, loads);
            rows.push(TableRow::from_metrics(n, &metrics, loads));
        }
        Ok((rows, csv))
    };
    let (rows, policy_csv) = table_of(&args.policy, &|seed| make(&learned, seed), args.pictures)?;
    let mut episodes_csv = eval::EPISODES_CSV_HEADER.to_string() + &policy_csv;
    // The baseline on the same maps, side by side (unless it is the policy).
    let baseline = if args.policy == "baseline" || args.no_baseline {
        None
    } else {
        let (rows, csv) = table_of("baseline", &|_| Box::new(Baseline::default()), 0)?;
        episodes_csv += &csv;
        Some(rows)
    };
    let mut table = format!(
        "`{}`{}{}{} on {} unseen `{}` maps per team size{}\n\n",
        args.policy,
        match &mppi {
            Some(c) => format!(
                " ({}; centralized, not decentralized: one planner sees the global state and commands every robot)",
                c.label()
            ),
            None => String::new(),
        },
        match (args.sample, args.sample_temperature) {
            (true, t) if t != 1.0 => format!(" (commands sampled from its Gaussian, every std × {t})"),
            (true, _) => " (commands sampled from its Gaussian)".to_string(),
            (false, _) => String::new(),
        },
        if args.shield { " behind the safety shield" } else { "" },
        args.maps,
        args.scenario,
        if args.decentralized {
            " (decentralized: one agent process per robot over gRPC, lockstep)"
        } else {
            ""
        }
    );
    if args.force_limit != ForceLimit::default() {
        table += &format!(
            "the robots' force limit: `{}` (not the default `{}`)\n\n",
            args.force_limit.name(),
            ForceLimit::default().name()
        );
    }
    if args.first_seed != eval::EVAL_SEED_BASE {
        table += &format!(
            "maps' seeds from {} (not the default {})\n\n",
            args.first_seed,
            eval::EVAL_SEED_BASE
        );
    }
    if let Some(path) = &args.randomization {
        table += &format!("randomization from `{}`\n\n", path.display());
    }
    table += &eval::markdown(&rows);
    table += &format!("\n{}", eval::pull_markdown(&rows));
    if let Some(b) = &baseline {
        table += &format!(
            "\nthe baseline controller on the same maps{}\n\n{}",
            if args.shield { ", behind the same shield" } else { "" },
            eval::markdown(b)
        );
        table += &format!("\n{}", eval::pull_markdown(b));
    }
    Ok(Evaluation {
        rows,
        baseline,
        markdown: table,
        episodes_csv,
        randomization,
    })
}

/// The planner's config when `policy` is `centralized` or
/// `centralized:CONFIG.json` (fields of [`MppiConfig`], the rest default).
pub fn centralized_config(policy: &str) -> Result<Option<MppiConfig>> {
    let Some(rest) = policy.strip_prefix("centralized") else {
        return Ok(None);
    };
    let config = match rest.strip_prefix(':') {
        None if rest.is_empty() => MppiConfig::default(),
        None => return Ok(None),
        Some(path) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("--policy: reading {path}"))?;
            serde_json::from_str(&text).with_context(|| format!("--policy: {path}"))?
        }
    };
    config.validate().map_err(|e| anyhow::anyhow!("--policy: {e}"))?;
    Ok(Some(config))
}

/// The maps of `set` under the centralized planner, one at a time (each
/// replanning step's rollouts use every core); metrics in map order.
fn centralized(
    config: &MppiConfig,
    set: &MapSet,
    maps: usize,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<EpisodeMetrics>> {
    (0..maps)
        .map(|k| {
            let episode_config = set.config(k);
            let seed = episode_config.seed;
            let mut episode = towline_server::world::Episode::new(episode_config)?;
            let mut planner = Mppi::new(config.clone(), seed).map_err(|e| anyhow::anyhow!("--policy: {e}"))?;
            let metrics = towline_trainer::centralized::run_episode(&mut episode, &mut planner, |_| {})?;
            progress();
            Ok(metrics)
        })
        .collect()
}

/// `--sample-temperature` other than 1 needs `--sample`, and is a
/// positive number.
fn check_temperature(args: &EvalArgs) -> Result<()> {
    let t = args.sample_temperature;
    if !ActionSampler::is_temperature(t) {
        bail!("--sample-temperature: {t} is not a positive factor on the std");
    }
    if t != 1.0 && !args.sample {
        bail!("--sample-temperature: scales the std of sampled commands; add --sample");
    }
    Ok(())
}

/// Writes table.md, table.json, table.png and episodes.csv into
/// `args.out`, atomically.
pub fn write(args: &EvalArgs, e: &Evaluation) -> Result<()> {
    let (rows, baseline) = (&e.rows, &e.baseline);
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    write_atomic(&args.out.join("table.md"), e.markdown.as_bytes())?;
    write_atomic(&args.out.join("episodes.csv"), e.episodes_csv.as_bytes())?;
    let json = serde_json::json!({
        "policy": args.policy,
        "centralized": centralized_config(&args.policy)?,
        "scenario": args.scenario,
        "sampled": args.sample,
        "sample_temperature": args.sample.then_some(args.sample_temperature),
        "force_limit": args.force_limit.name(),
        "first_seed": args.first_seed,
        "randomization": e.randomization,
        "shield": args.shield.then(ShieldConfig::default),
        "rows": rows,
        "baseline": baseline
    });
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
            series: vec![series(&args.policy, rows, |r| r.success_rate)],
        },
        crate::curves::Panel {
            title: "average load speed (m/s), successes".into(),
            series: vec![series(&args.policy, rows, |r| r.load_speed.mean)],
        },
    ];
    if let Some(b) = baseline {
        panels[0].series.push(series("baseline", b, |r| r.success_rate));
        panels[1].series.push(series("baseline", b, |r| r.load_speed.mean));
    }
    crate::curves::write_panels(&args.out.join("table.png"), "robots", &panels)
}

/// Draws the first `count` maps of `set` whose episode in `metrics` did
/// not reach the goal into `dir`, each rerun in-process with
/// `make_policy` and named by the map and how the rerun ended.
fn draw_failures(
    dir: &std::path::Path,
    set: &MapSet,
    metrics: &[EpisodeMetrics],
    count: usize,
    make_policy: &dyn Fn(u64) -> Box<dyn towline_core::policy::Policy>,
) -> Result<()> {
    let failed = metrics
        .iter()
        .enumerate()
        .filter(|(_, m)| m.end != Some(EndCause::Goal));
    for (k, _) in failed.take(count) {
        let mut episode = towline_server::world::Episode::new(set.config(k))?;
        let mut frames = Vec::new();
        let rerun =
            towline_trainer::decentralized::run_episode(&mut episode, make_policy, |e| frames.push(e.snapshot()))?;
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let end = eval::end_label(&rerun).replace(':', "-");
        let path = dir.join(format!("{}robots-map{k}-{end}.png", set.robots));
        crate::picture::write_trajectory(&path, episode.map(), &frames, &episode.config().sim)?;
    }
    Ok(())
}

/// The evaluation maps run as deployed: an embedded server, lockstep, one
/// agent process per robot running the baseline or `args.policy` (sampling
/// its commands with `args.sample`, behind the shield with `args.shield`);
/// `args.threads` episodes at once.
/// Metrics in map order, as [`eval::evaluate`] gives them.
fn decentralized(
    args: &EvalArgs,
    baseline: bool,
    set: &MapSet,
    exe: &std::path::Path,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<EpisodeMetrics>> {
    let (shield, temperature) = (args.shield, args.sample_temperature);
    let (policy, sample) = if baseline {
        ("baseline", false)
    } else {
        (args.policy.as_str(), args.sample)
    };
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async {
        let server = Embedded::start(None).await?;
        let url = format!("http://{}", server.addr);
        let gate = Arc::new(tokio::sync::Semaphore::new(args.threads.max(1)));
        let mut jobs = tokio::task::JoinSet::new();
        let robots = set.robots;
        for k in 0..args.maps {
            let config = set.config(k);
            let seed = config.seed;
            let (host, gate, exe, policy, url) = (
                server.host.clone(),
                gate.clone(),
                exe.to_path_buf(),
                policy.to_string(),
                url.clone(),
            );
            jobs.spawn(async move {
                let _permit = gate.acquire_owned().await;
                let options = EpisodeOptions {
                    clock: ClockMode::Lockstep,
                    // A slow agent must not be mistaken for a silent one.
                    lockstep_deadline: Duration::from_secs(30),
                    ..EpisodeOptions::default()
                };
                let h = host.clone();
                let created = tokio::task::spawn_blocking(move || h.create_episode(config, options, false)).await??;
                let info = run_with_agents(
                    &host,
                    &created,
                    &vec![url; robots],
                    &exe,
                    &policy,
                    sample.then_some(super::Sampling { seed, temperature }),
                    shield,
                )
                .await?;
                if info.metrics.end.is_none() {
                    bail!("map seed {seed}: the agents did not finish the episode");
                }
                anyhow::Ok((k, info.metrics))
            });
        }
        let mut metrics: Vec<Option<EpisodeMetrics>> = vec![None; args.maps];
        while let Some(done) = jobs.join_next().await {
            let (k, m) = done.context("an episode task failed")??;
            metrics[k] = Some(m);
            progress();
        }
        server.stop().await;
        Ok(metrics.into_iter().flatten().collect())
    })
}
