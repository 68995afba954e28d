//! A training run on disk: its folder holds `config.json` (written first),
//! `progress.csv` (one row per update), TensorBoard event files (the same
//! figures), the checkpoint, the actor exported as `actor.onnx`, and with
//! `rehearsal_envs` each smaller team's rehearsal (`rehearsal-{k}robots/`,
//! [`crate::rehearsal`]). Starting a run in a folder that has a checkpoint
//! resumes it.

use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use crate::config::PpoConfig;
use crate::env::ServerSpec;
use crate::error::TrainError;
use crate::mappo::{Trainer, UpdateLog};
use crate::nets::Actor;
use crate::policy::{load_actor, load_checkpoint_tensors};
use crate::progress::{open_progress, row};
use crate::rehearsal::{Rehearsal, RehearsedTeam};

/// Where a stage starts from: the previous stage's actor, and the frozen
/// actors of every earlier stage to distil against.
#[derive(Default)]
pub struct StageStart {
    /// Initial actor weights (a fresh actor when `None`).
    pub init: Option<Actor>,
    /// Distillation teachers.
    pub teachers: Vec<Actor>,
    /// The previous stage's checkpoint tensors and team size, to start the
    /// critic from (the "no critic reset" ablation); `None` for a fresh one.
    pub critic: Option<(usize, std::collections::HashMap<String, candle_core::Tensor>)>,
    /// The agent-step budget that holds even when the stage resumes from a
    /// checkpoint (a curriculum line's budget); `None` keeps the checkpoint's.
    pub budget: Option<u64>,
    /// The teams rehearsed beside it (with `rehearsal_envs`); `None`: every
    /// smaller team size on the config's scenario.
    pub rehearse: Option<Vec<RehearsedTeam>>,
}

/// Runs (or resumes) training in `dir` until the config's agent-step budget,
/// `max_updates` more updates, or `stop` is set; checkpoints every
/// `checkpoint_minutes` and at the end. `on_update` sees every update.
pub fn run(
    dir: &Path,
    config: PpoConfig,
    servers: &[ServerSpec],
    max_updates: Option<u64>,
    stop: &AtomicBool,
    start: StageStart,
    mut on_update: impl FnMut(&Trainer, &UpdateLog),
) -> Result<Trainer, TrainError> {
    let io = |e: std::io::Error| TrainError::Checkpoint {
        path: dir.display().to_string(),
        problem: e.to_string(),
    };
    std::fs::create_dir_all(dir).map_err(io)?;
    let mut trainer = if dir.join("checkpoint.json").exists() {
        let mut t = Trainer::resume(dir, servers)?;
        t.set_curriculum(None, start.teachers)?;
        if let Some(budget) = start.budget {
            t.config.total_agent_steps = budget;
        }
        t
    } else {
        let text = serde_json::to_string_pretty(&config).map_err(|e| TrainError::Config(e.to_string()))?;
        std::fs::write(dir.join("config.json"), text).map_err(io)?;
        let mut t = Trainer::new(config, servers)?;
        t.set_curriculum(start.init.as_ref(), start.teachers)?;
        if let Some((robots, tensors)) = &start.critic {
            t.warm_start_critic(tensors, *robots)?;
        }
        t
    };
    let mut csv = open_progress(dir).map_err(io)?;
    let teams = start.rehearse.unwrap_or_else(|| {
        (1..trainer.config.robots)
            .map(|robots| RehearsedTeam {
                robots,
                scenario: trainer.config.scenario.clone(),
            })
            .collect()
    });
    let mut rehearsal = Rehearsal::start(dir, &trainer.config, &teams, servers)?;
    let rehearsal_tags: Vec<String> = rehearsal
        .team_names()
        .iter()
        .map(|name| format!("rehearsal/success_rate_{name}"))
        .collect();
    let mut events = crate::tensorboard::EventWriter::create(dir).map_err(io)?;
    let mut last_save = Instant::now();
    let mut done = 0u64;
    while trainer.progress.agent_steps < trainer.config.total_agent_steps
        && max_updates.is_none_or(|m| done < m)
        && !stop.load(Ordering::SeqCst)
    {
        let (cycle, steps_before) = (Instant::now(), trainer.progress.agent_steps);
        let mut log = trainer.iterate()?;
        let rehearsed = rehearsal.update(&trainer.actor)?;
        // The stage's throughput over its whole cycle, its rehearsals' updates included.
        log.sps = (log.agent_steps - steps_before) as f32 / cycle.elapsed().as_secs_f32();
        writeln!(csv, "{}", row(&log)).map_err(io)?;
        csv.flush().map_err(io)?;
        let scalars = [
            ("charts/success_rate", log.success_rate),
            ("charts/episode_length", log.episode_length),
            ("charts/reward", log.reward),
            ("charts/sps", log.sps),
            ("losses/policy_loss", log.policy_loss),
            ("losses/value_loss", log.value_loss),
            ("losses/entropy", log.entropy),
            ("losses/approx_kl", log.approx_kl),
            ("losses/actor_steps", log.actor_steps as f32),
            ("losses/distill", log.distill_loss),
            ("losses/bound", log.bound_loss),
            ("charts/mean_out_of_bounds", log.mean_out_of_bounds),
            ("curriculum/team_size", trainer.config.robots as f32),
        ];
        events.scalars(log.agent_steps as i64, &scalars).map_err(io)?;
        let rehearsal_scalars: Vec<(&str, f32)> = rehearsal_tags
            .iter()
            .zip(&rehearsed)
            .map(|(tag, l)| (tag.as_str(), l.success_rate))
            .collect();
        events.scalars(log.agent_steps as i64, &rehearsal_scalars).map_err(io)?;
        on_update(&trainer, &log);
        done += 1;
        if last_save.elapsed().as_secs_f64() >= trainer.config.checkpoint_minutes * 60.0 {
            save_run(dir, &trainer, &rehearsal)?;
            last_save = Instant::now();
        }
    }
    save_run(dir, &trainer, &rehearsal)?;
    Ok(trainer)
}

/// Checkpoints the stage and its rehearsals and exports the actor to
/// `actor.onnx`, so the deployment file always holds the checkpoint's actor
/// (an agent pointed at a run mid-training gets its latest weights).
fn save_run(dir: &Path, trainer: &Trainer, rehearsal: &Rehearsal) -> Result<(), TrainError> {
    trainer.save(dir)?;
    rehearsal.save()?;
    let onnx = dir.join("actor.onnx");
    crate::onnx::export_actor(&trainer.actor, &onnx).map_err(|problem| TrainError::Checkpoint {
        path: onnx.display().to_string(),
        problem,
    })
}

/// One curriculum stage: a team size, its budget in environment steps (one
/// step of the whole team, as MAPPO and the paper count them) and the
/// scenario its episodes are drawn from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Stage {
    /// Team size.
    pub robots: usize,
    /// Environment steps of this stage.
    pub env_steps: u64,
    /// The scenario of its episodes; `None` keeps the config's.
    pub scenario: Option<String>,
}

impl Stage {
    /// The stage's budget in agent-steps (one robot's step): environment
    /// steps times the team size, what the trainer counts.
    pub fn agent_steps(&self) -> u64 {
        self.env_steps * self.robots as u64
    }

    /// The scenario it trains on under the base config `base`.
    pub fn scenario_or<'a>(&'a self, base: &'a PpoConfig) -> &'a str {
        self.scenario.as_deref().unwrap_or(&base.scenario)
    }
}

/// The paper's pipeline: 15 M / 10 M / 10 M / 15 M environment steps for 1–4
/// robots (15 / 20 / 30 / 60 M agent-steps), on the config's scenario.
pub const PAPER_STAGES: [Stage; 4] = [
    Stage {
        robots: 1,
        env_steps: 15_000_000,
        scenario: None,
    },
    Stage {
        robots: 2,
        env_steps: 10_000_000,
        scenario: None,
    },
    Stage {
        robots: 3,
        env_steps: 10_000_000,
        scenario: None,
    },
    Stage {
        robots: 4,
        env_steps: 15_000_000,
        scenario: None,
    },
];

/// Parses a curriculum line: stages `ROBOTS:ENV_STEPS[@SCENARIO]` separated
/// by commas, and `paper` for [`PAPER_STAGES`] — e.g.
/// `paper,6:2_000_000@u-turn,12:1_000_000@u-turn`. A scenario must exist
/// and hold the stage's team.
pub fn parse_stages(s: &str) -> Result<Vec<Stage>, String> {
    let mut stages = Vec::new();
    for part in s.split(',').map(str::trim) {
        if part == "paper" {
            stages.extend(PAPER_STAGES);
            continue;
        }
        let (budget, scenario) = match part.split_once('@') {
            Some((b, name)) => (b, Some(name.trim().to_string())),
            None => (part, None),
        };
        let (r, n) = budget.split_once(':').ok_or(format!(
            "--curriculum: {part:?} is not ROBOTS:ENV_STEPS[@SCENARIO] or `paper`"
        ))?;
        let robots = r
            .trim()
            .parse()
            .map_err(|_| format!("--curriculum: {r:?} is not a team size"))?;
        let env_steps = n
            .trim()
            .replace('_', "")
            .parse()
            .map_err(|_| format!("--curriculum: {n:?} is not a step count"))?;
        if !(1..=12).contains(&robots) {
            return Err(format!("--curriculum: team size {robots} is outside 1..=12"));
        }
        if let Some(name) = &scenario {
            let found = towline_server::world::scenario::Scenario::resolve(name)
                .map_err(|e| format!("--curriculum: {part:?}: {e}"))?;
            if robots > found.max_robots as usize {
                return Err(format!(
                    "--curriculum: {part:?}: scenario {name:?} holds at most {} robots",
                    found.max_robots
                ));
            }
        }
        stages.push(Stage {
            robots,
            env_steps,
            scenario,
        });
    }
    Ok(stages)
}

/// The folder of stage `k` (0-based) inside a curriculum run:
/// `stage{k+1}-{robots}robots`, then `-{scenario}` when the stage names one.
pub fn stage_dir(dir: &Path, k: usize, stage: &Stage) -> std::path::PathBuf {
    match &stage.scenario {
        None => dir.join(format!("stage{}-{}robots", k + 1, stage.robots)),
        Some(name) => dir.join(format!("stage{}-{}robots-{}", k + 1, stage.robots, folder_name(name))),
    }
}

/// A scenario's name as a folder-name part (a scenario file's stem).
pub(crate) fn folder_name(scenario: &str) -> String {
    Path::new(scenario)
        .file_stem()
        .map_or_else(|| scenario.to_string(), |s| s.to_string_lossy().into_owned())
}

/// The teams a stage rehearses: each earlier stage's team size on its
/// scenario, once, leaving out the stage's own.
pub fn rehearsed_teams(base: &PpoConfig, stages: &[Stage], k: usize) -> Vec<RehearsedTeam> {
    let own = (stages[k].robots, stages[k].scenario_or(base));
    let mut teams: Vec<RehearsedTeam> = Vec::new();
    for earlier in &stages[..k] {
        let team = (earlier.robots, earlier.scenario_or(base));
        if team != own && !teams.iter().any(|t| (t.robots, t.scenario.as_str()) == team) {
            teams.push(RehearsedTeam {
                robots: team.0,
                scenario: team.1.to_string(),
            });
        }
    }
    teams
}

/// Runs a curriculum in `dir`: stage k trains on its team size and
/// scenario, starting from stage k−1's final actor with a fresh critic,
/// distilling against the frozen final actors of every earlier stage and
/// rehearsing every earlier stage's team ([`rehearsed_teams`]). A finished stage leaves a
/// `done` marker; a rerun resumes at the first unfinished stage. Returns the
/// stages finished.
pub fn run_curriculum(
    dir: &Path,
    base: PpoConfig,
    stages: &[Stage],
    servers: &[ServerSpec],
    stop: &AtomicBool,
    mut on_update: impl FnMut(usize, &Trainer, &UpdateLog),
) -> Result<usize, TrainError> {
    let mut finished = 0;
    for (k, stage) in stages.iter().enumerate() {
        let sdir = stage_dir(dir, k, stage);
        if sdir.join("done").exists() {
            finished += 1;
            continue;
        }
        // Teachers only where distillation uses them: each is stepped on
        // every rollout step.
        let mut teachers = Vec::with_capacity(k);
        if base.distill_coef > 0.0 {
            for (j, earlier) in stages[..k].iter().enumerate() {
                teachers.push(load_actor(&stage_dir(dir, j, earlier))?);
            }
        }
        let previous = (k > 0).then(|| (stages[k - 1].robots, stage_dir(dir, k - 1, &stages[k - 1])));
        let init = previous.as_ref().map(|(_, d)| load_actor(d)).transpose()?;
        let critic = match &previous {
            Some((robots, d)) if !base.critic_reset => Some((*robots, load_checkpoint_tensors(d)?)),
            _ => None,
        };
        let config = PpoConfig {
            robots: stage.robots,
            total_agent_steps: stage.agent_steps(),
            scenario: stage.scenario_or(&base).to_string(),
            ..base.clone()
        };
        let trainer = run(
            &sdir,
            config,
            servers,
            None,
            stop,
            StageStart {
                init,
                teachers,
                critic,
                budget: Some(stage.agent_steps()),
                rehearse: Some(rehearsed_teams(&base, stages, k)),
            },
            |t, l| on_update(k, t, l),
        )?;
        if trainer.progress.agent_steps < stage.agent_steps() {
            break; // stopped from outside
        }
        std::fs::write(sdir.join("done"), format!("{}\n", trainer.progress.agent_steps)).map_err(|e| {
            TrainError::Checkpoint {
                path: sdir.display().to_string(),
                problem: e.to_string(),
            }
        })?;
        finished += 1;
    }
    Ok(finished)
}
