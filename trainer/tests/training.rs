//! A tiny-budget MAPPO run through a real (embedded) training-plane server:
//! the losses are finite, progress counts agent-steps, and a checkpoint
//! resumes with the same weights, optimizer step and progress.

use towline_trainer::config::PpoConfig;

use towline_trainer::mappo::{Trainer, UpdateLog};

/// An empty scratch folder for one test, named after it and this process.
fn fresh_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("towline-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn tiny(robots: usize) -> PpoConfig {
    PpoConfig {
        robots,
        envs: 2,
        rollout_steps: 10,
        chunk_len: 5,
        ppo_epochs: 2,
        minibatches: 2,
        ..PpoConfig::default()
    }
}

/// Frozen weights (learning rates 0), one epoch of two minibatches with
/// several chunks per part, 2 robots: a sample put on the wrong (step,
/// robot) slot would show.
fn frozen_layout_config() -> PpoConfig {
    PpoConfig {
        ppo_epochs: 1,
        minibatches: 2,
        actor_lr: 0.0,
        critic_lr: 0.0,
        envs: 4,
        learner_threads: 1,
        ..tiny(2)
    }
}

/// Every loss of an update is finite and its approx-KL in [0, 1).
fn assert_sane_losses(log: &UpdateLog) {
    for (name, v) in [
        ("policy", log.policy_loss),
        ("value", log.value_loss),
        ("entropy", log.entropy),
        ("kl", log.approx_kl),
    ] {
        assert!(v.is_finite(), "{name} loss {v}");
    }
    assert!(
        log.approx_kl >= -1e-6 && log.approx_kl < 1.0,
        "approx_kl {}",
        log.approx_kl
    );
}

#[test]
fn tiny_run_trains_and_resumes_exactly() {
    let mut t = Trainer::new(tiny(2), &[]).expect("trainer");
    let before = first_actor_param(&t);
    assert!(!before.is_empty());
    for k in 1..=2 {
        let log = t.iterate().expect("iterate");
        assert_eq!(log.update, k);
        assert_eq!(log.agent_steps, k * 10 * 2 * 2);
        assert_sane_losses(&log);
    }
    let after = first_actor_param(&t);
    assert_ne!(before, after, "the actor must learn something");

    let dir = fresh_dir("ckpt");
    t.save(&dir).expect("save");
    let r = Trainer::resume(&dir, &[]).expect("resume");
    assert_eq!(r.progress, t.progress);
    for ((n1, v1), (n2, v2)) in t
        .actor
        .params
        .vars
        .iter()
        .chain(&t.critic.params.vars)
        .zip(r.actor.params.vars.iter().chain(&r.critic.params.vars))
    {
        assert_eq!(n1, n2);
        let a: Vec<f32> = v1.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
        let b: Vec<f32> = v2.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(a, b, "{n1} differs after resume");
    }
    assert!(!dir.join("checkpoint.json.tmp").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

/// The actor's first parameter tensor, flattened.
fn first_actor_param(t: &Trainer) -> Vec<f32> {
    let values = t.actor.params.vars[0].1.as_tensor().flatten_all();
    values.and_then(|v| v.to_vec1()).unwrap_or_default()
}

#[test]
fn overlapped_rollouts_lag_the_learner_by_exactly_one_update() {
    let mut in_turn = Trainer::new(tiny(1), &[]).expect("trainer");
    let mut overlapped = Trainer::new(
        PpoConfig {
            overlap: true,
            ..tiny(1)
        },
        &[],
    )
    .expect("trainer");
    // The first rollout is collected before any update either way, so the
    // first update is the same ...
    let (a, b) = (
        in_turn.iterate().expect("iterate"),
        overlapped.iterate().expect("iterate"),
    );
    assert!(!first_actor_param(&in_turn).is_empty());
    assert_eq!(first_actor_param(&in_turn), first_actor_param(&overlapped));
    assert_eq!((a.agent_steps, a.reward), (b.agent_steps, b.reward));
    // ... the second learns on a rollout sampled by the weights before the
    // first update (in turn: after it), so the weights part.
    let (a, b) = (
        in_turn.iterate().expect("iterate"),
        overlapped.iterate().expect("iterate"),
    );
    assert_eq!(a.agent_steps, 2 * 10 * 2);
    assert_eq!(b.agent_steps, 2 * 10 * 2);
    assert!(b.env_seconds > 0.0 && b.learn_seconds > 0.0);
    assert_ne!(first_actor_param(&in_turn), first_actor_param(&overlapped));
    for v in [b.policy_loss, b.value_loss, b.entropy, b.approx_kl] {
        assert!(v.is_finite(), "{b:?}");
    }
}

#[test]
fn a_stale_rollout_is_clipped_against_the_weights_it_is_learned_from() {
    // One epoch of one minibatch: the loss terms are taken before the only
    // optimizer step, so against the proximal policy (the weights at the
    // start of the update) the ratio is exactly 1 and approx-KL 0, even
    // though the rollout was sampled by the weights one big step earlier.
    let config = PpoConfig {
        overlap: true,
        ppo_epochs: 1,
        minibatches: 1,
        actor_lr: 0.05,
        ..tiny(1)
    };
    let mut t = Trainer::new(config, &[]).expect("trainer");
    let first = t.iterate().expect("iterate");
    assert!(first.approx_kl.abs() < 1e-6, "in-turn start: {first:?}");
    let before = first_actor_param(&t);
    let second = t.iterate().expect("iterate");
    assert!(second.approx_kl.abs() < 1e-6, "against the proximal policy: {second:?}");
    assert!(second.policy_loss.is_finite());
    assert_ne!(before, first_actor_param(&t), "the actor must still learn");
}

#[test]
fn proximal_log_probabilities_land_on_their_own_samples_across_minibatches() {
    // Frozen weights: behaviour and proximal policy are the same network, so
    // every sample's proximal log-probability equals the one it was sampled
    // with (KL exactly 0) only if each minibatch group's values are put back
    // on their own (step, agent) slots.
    let config = PpoConfig {
        overlap: true,
        ..frozen_layout_config()
    };
    let mut t = Trainer::new(config, &[]).expect("trainer");
    t.iterate().expect("iterate");
    let second = t.iterate().expect("iterate");
    assert!(second.approx_kl.abs() < 1e-6, "{second:?}");
}

#[test]
fn bad_configs_name_the_field() {
    let c = PpoConfig {
        rollout_steps: 12,
        chunk_len: 5,
        ..PpoConfig::default()
    };
    assert!(c.validate().unwrap_err().starts_with("rollout_steps:"));
    let c = PpoConfig {
        robots: 13,
        ..PpoConfig::default()
    };
    assert!(c.validate().unwrap_err().starts_with("robots:"));
}

#[test]
fn curriculum_budgets_count_environment_steps() {
    use towline_trainer::run::{parse_stages, PAPER_STAGES};
    let paper: Vec<(u64, u64)> = PAPER_STAGES.iter().map(|s| (s.env_steps, s.agent_steps())).collect();
    assert_eq!(
        paper,
        vec![
            (15_000_000, 15_000_000),
            (10_000_000, 20_000_000),
            (10_000_000, 30_000_000),
            (15_000_000, 60_000_000)
        ]
    );
    let stages = parse_stages("1:2_000,3:1000").expect("valid");
    assert_eq!(
        stages.iter().map(|s| s.agent_steps()).collect::<Vec<_>>(),
        vec![2_000, 3_000]
    );
    assert!(parse_stages("3").unwrap_err().contains("ROBOTS:ENV_STEPS"));
    // `paper` expands in place; a stage may name its scenario.
    let twelve = parse_stages("paper, 6:2_000_000@u-turn,12:1000@u-turn").expect("valid");
    assert_eq!(twelve.len(), 6);
    assert_eq!(twelve[..4], PAPER_STAGES);
    assert_eq!((twelve[4].robots, twelve[4].scenario.as_deref()), (6, Some("u-turn")));
    assert_eq!(twelve[5].agent_steps(), 12_000);
    // A scenario that does not exist, or that cannot hold the team, is
    // refused when the line is read, not when its stage starts.
    assert!(parse_stages("1:10@nowhere").unwrap_err().contains("\"1:10@nowhere\""));
    assert!(parse_stages("5:10@narrow-gap")
        .unwrap_err()
        .contains("holds at most 4 robots"));
}

#[test]
fn a_stage_on_its_own_scenario_rehearses_the_earlier_stages_on_theirs() {
    use std::sync::atomic::AtomicBool;
    use towline_trainer::run::{parse_stages, rehearsed_teams, run_curriculum, stage_dir};
    let dir = fresh_dir("curriculum-scenario");
    let base = PpoConfig {
        rehearsal_envs: 1,
        ..tiny(1)
    };
    let stages = parse_stages("1:10,2:10@u-turn,3:10@u-turn").expect("valid");
    let teams: Vec<(usize, String)> = rehearsed_teams(&base, &stages, 2)
        .into_iter()
        .map(|t| (t.robots, t.scenario))
        .collect();
    assert_eq!(teams, vec![(1, "random".to_string()), (2, "u-turn".to_string())]);
    let stop = AtomicBool::new(false);
    let done = run_curriculum(&dir, base, &stages[..2], &[], &stop, |_, _, _| {}).expect("curriculum");
    assert_eq!(done, 2);
    let second = stage_dir(&dir, 1, &stages[1]);
    assert!(second.ends_with("stage2-2robots-u-turn"), "{second:?}");
    let scenario_of = |d: &std::path::Path| {
        let text = std::fs::read_to_string(d.join("checkpoint.json")).expect("checkpoint");
        serde_json::from_str::<serde_json::Value>(&text).expect("json")["config"]["scenario"].clone()
    };
    assert_eq!(scenario_of(&second), "u-turn");
    assert_eq!(scenario_of(&stage_dir(&dir, 0, &stages[0])), "random");
    // The one-robot stage's team is rehearsed on its own maps.
    assert_eq!(scenario_of(&second.join("rehearsal-1robots-random")), "random");
    // Its TensorBoard curve is named after the team and its scenario.
    let events: Vec<u8> = std::fs::read_dir(&second)
        .expect("stage folder")
        .map(|e| e.expect("entry").path())
        .filter(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with("events.out"))
        })
        .flat_map(|p| std::fs::read(p).expect("events"))
        .collect();
    let tag = b"rehearsal/success_rate_1robots-random";
    assert!(
        events.windows(tag.len()).any(|w| w == tag),
        "no {:?} scalar",
        std::str::from_utf8(tag)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_resumed_stage_takes_its_budget_from_the_curriculum_line() {
    use std::sync::atomic::AtomicBool;
    use towline_trainer::run::{run_curriculum, stage_dir, Stage};
    let dir = fresh_dir("curriculum-budget");
    let base = PpoConfig {
        envs: 2,
        rollout_steps: 10,
        chunk_len: 5,
        ppo_epochs: 1,
        ..PpoConfig::default()
    };
    let stop = AtomicBool::new(false);
    let short = [Stage {
        robots: 1,
        env_steps: 20,
        scenario: None,
    }];
    let mut steps = Vec::new();
    run_curriculum(&dir, base.clone(), &short, &[], &stop, |_, t, _| {
        steps.push(t.progress.agent_steps)
    })
    .expect("short");
    assert_eq!(steps, vec![20]);
    // The budget grows: the finished stage's marker goes and the stage resumes
    // from its checkpoint to the longer line's budget.
    std::fs::remove_file(stage_dir(&dir, 0, &short[0]).join("done")).expect("marker");
    let long = [Stage {
        robots: 1,
        env_steps: 60,
        scenario: None,
    }];
    run_curriculum(&dir, base, &long, &[], &stop, |_, t, _| {
        steps.push(t.progress.agent_steps)
    })
    .expect("long");
    assert_eq!(steps, vec![20, 40, 60]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn two_stage_curriculum_starts_from_the_previous_actor_and_distils() {
    use std::sync::atomic::AtomicBool;
    use towline_trainer::run::{run_curriculum, stage_dir, Stage};
    let dir = fresh_dir("curriculum");
    let stages = [
        Stage {
            robots: 1,
            env_steps: 40,
            scenario: None,
        },
        Stage {
            robots: 2,
            env_steps: 40,
            scenario: None,
        },
    ];
    let base = PpoConfig {
        envs: 2,
        rollout_steps: 10,
        chunk_len: 5,
        ppo_epochs: 2,
        ..PpoConfig::default()
    };
    let mut distill = [Vec::new(), Vec::new()];
    let mut first_actor_of_stage2 = None;
    let stop = AtomicBool::new(false);
    let done = run_curriculum(&dir, base, &stages, &[], &stop, |k, t, log| {
        distill[k].push(log.distill_loss);
        if k == 1 && first_actor_of_stage2.is_none() {
            first_actor_of_stage2 = Some(t.config.robots);
        }
    })
    .expect("curriculum");
    assert_eq!(done, 2);
    assert_eq!(first_actor_of_stage2, Some(2));
    assert_eq!(distill[0], vec![0.0, 0.0], "stage 1 has nothing to distil from");
    assert_eq!(distill[1].len(), 2);
    assert!(
        distill[1].iter().all(|d| d.is_finite() && *d >= 0.0),
        "{:?}",
        distill[1]
    );
    assert!(
        distill[1].iter().any(|d| *d > 0.0),
        "the student drifts from its teacher: {:?}",
        distill[1]
    );
    for (k, s) in stages.iter().enumerate() {
        assert!(stage_dir(&dir, k, s).join("done").exists());
    }
    // Rerunning finds both stages done and trains nothing.
    let again = run_curriculum(&dir, PpoConfig::default(), &stages, &[], &stop, |_, _, _| {
        panic!("no training expected")
    })
    .expect("rerun");
    assert_eq!(again, 2);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn without_critic_reset_a_stage_starts_from_the_previous_critic_where_shapes_agree() {
    use rand::SeedableRng;
    use towline_trainer::nets::Critic;
    let previous =
        Critic::new(1, &mut rand_pcg::Pcg64Mcg::seed_from_u64(9), &candle_core::Device::Cpu).expect("critic");
    let tensors: std::collections::HashMap<String, candle_core::Tensor> = previous
        .params
        .vars
        .iter()
        .map(|(name, var)| (format!("param/{name}"), var.as_tensor().clone()))
        .collect();
    let mut t = Trainer::new(
        PpoConfig {
            critic_reset: false,
            ..tiny(2)
        },
        &[],
    )
    .expect("trainer");
    let copied = t.warm_start_critic(&tensors, 1).expect("warm start");
    let values = |c: &Critic, suffix: &str| -> Vec<f32> {
        let (_, v) = c.params.vars.iter().find(|(n, _)| n.ends_with(suffix)).expect("param");
        v.as_tensor().flatten_all().unwrap().to_vec1().unwrap()
    };
    // The GRU, the later layers and the value head carry over; the first
    // MLP layer and first convolution see a larger global state and stay fresh.
    for same in [".gru.w_i", ".gru.w_h", ".value.out.w", ".mlp2.w", ".conv1.w", ".mlp1.b"] {
        assert_eq!(values(&t.critic, same), values(&previous, same), "{same}");
    }
    for fresh in [".mlp1.w", ".conv0.w"] {
        assert_ne!(
            values(&t.critic, fresh).len(),
            values(&previous, fresh).len(),
            "{fresh}"
        );
    }
    let total = t.critic.params.vars.len();
    assert_eq!(copied, total - 2, "all but mlp1.w and conv0.w of {total}");
}

#[test]
fn distillation_targets_are_the_teachers_own_outputs_on_every_sample() {
    // A teacher identical to the frozen student: KL(teacher ‖ student) is 0
    // on every sample only if each sample's recorded teacher distribution
    // is put against the student's output for that same (step, robot).
    use rand::SeedableRng;
    use towline_trainer::nets::Actor;
    let config = frozen_layout_config();
    let mut t = Trainer::new(config.clone(), &[]).expect("trainer");
    let twin = Actor::new(&mut rand_pcg::Pcg64Mcg::seed_from_u64(3), &candle_core::Device::Cpu).expect("actor");
    twin.params.copy_from(&t.actor.params).expect("copy");
    t.set_curriculum(None, vec![twin]).expect("curriculum");
    for _ in 0..2 {
        let log = t.iterate().expect("iterate");
        // (A one-step shift of the targets reads ~2e-5 here.)
        assert!(log.distill_loss.abs() < 1e-9, "{log:?}");
    }
    // A different teacher is a real distance.
    let mut t = Trainer::new(config, &[]).expect("trainer");
    let other = Actor::new(&mut rand_pcg::Pcg64Mcg::seed_from_u64(3), &candle_core::Device::Cpu).expect("actor");
    t.set_curriculum(None, vec![other]).expect("curriculum");
    let log = t.iterate().expect("iterate");
    assert!(log.distill_loss > 1e-3, "{log:?}");
}

#[test]
fn a_stage_with_rehearsal_also_updates_the_shared_actor_on_the_smaller_team_and_resumes_it() {
    use std::sync::atomic::AtomicBool;
    use towline_trainer::policy::load_actor;
    use towline_trainer::run::{run, StageStart};
    let root = fresh_dir("rehearsal");
    let (with_dir, without_dir) = (root.join("with"), root.join("without"));
    let stop = AtomicBool::new(false);
    let rehearsing = PpoConfig {
        rehearsal_envs: 2,
        ..tiny(2)
    };
    let go = |dir: &std::path::Path, c: &PpoConfig, updates| {
        run(
            dir,
            c.clone(),
            &[],
            Some(updates),
            &stop,
            StageStart::default(),
            |_, _| {},
        )
        .expect("run")
    };
    let with = go(&with_dir, &rehearsing, 2);
    let without = go(
        &without_dir,
        &PpoConfig {
            rehearsal_envs: 0,
            ..rehearsing.clone()
        },
        2,
    );
    assert_eq!(
        with.progress.agent_steps,
        2 * 10 * 2 * 2,
        "rehearsal steps are not the stage's"
    );
    assert_ne!(
        first_actor_param(&with),
        first_actor_param(&without),
        "the rehearsal updates move the shared actor"
    );
    let one = with_dir.join("rehearsal-1robots");
    // One column of a run's progress.csv, a value per update.
    let column = |dir: &std::path::Path, name: &str| -> Vec<f64> {
        let text = std::fs::read_to_string(dir.join("progress.csv")).unwrap();
        let at = text.lines().next().unwrap().split(',').position(|c| c == name).unwrap();
        text.lines()
            .skip(1)
            .map(|l| l.split(',').nth(at).unwrap().parse().unwrap())
            .collect()
    };
    let rows = |dir: &std::path::Path| column(dir, "update").len();
    assert_eq!(rows(&one), 2, "one rehearsal update per stage update");
    // The stage's agent-steps/s counts its whole cycle: no more than its
    // 40 steps over its own learning and the rehearsal's, done in turn
    // (each time printed to the millisecond, sps to 0.1).
    let (sps, learn) = (column(&with_dir, "charts/sps"), column(&with_dir, "time/learn_s"));
    for (i, (s, rehearsed)) in sps.iter().zip(column(&one, "time/learn_s")).enumerate() {
        let serial = learn[i] + rehearsed - 0.001;
        assert!(
            serial > 0.0 && *s <= 40.0 / serial + 0.05,
            "update {i}: {s} sps over {serial} s of learning"
        );
    }
    assert!(!without_dir.join("rehearsal-1robots").exists());
    // The rehearsal's checkpoint holds the same (shared) actor as the stage's.
    let saved = load_actor(&one).expect("rehearsal checkpoint");
    let saved: Vec<f32> = saved.params.vars[0]
        .1
        .as_tensor()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    assert_eq!(saved, first_actor_param(&with));
    let steps = |dir: &std::path::Path| -> u64 {
        let meta: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("checkpoint.json")).unwrap()).unwrap();
        meta["progress"]["agent_steps"].as_u64().unwrap()
    };
    assert_eq!(steps(&one), 2 * 10 * 2);
    // Resuming continues both where they were.
    let resumed = go(&with_dir, &rehearsing, 1);
    assert_eq!(resumed.progress.agent_steps, 3 * 10 * 2 * 2);
    assert_eq!((steps(&one), rows(&one)), (3 * 10 * 2, 3));
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn during_the_critic_warmup_only_the_critic_learns() {
    let mut t = Trainer::new(
        PpoConfig {
            critic_warmup: 2,
            ..tiny(1)
        },
        &[],
    )
    .expect("trainer");
    let critic = |t: &Trainer| -> Vec<f32> {
        let values = t.critic.params.vars[0].1.as_tensor().flatten_all();
        values.and_then(|v| v.to_vec1()).unwrap_or_default()
    };
    let (actor0, critic0) = (first_actor_param(&t), critic(&t));
    t.iterate().expect("iterate");
    t.iterate().expect("iterate");
    assert_eq!(first_actor_param(&t), actor0, "the actor waits for the critic");
    assert_ne!(critic(&t), critic0, "the critic learns from the first update");
    t.iterate().expect("iterate");
    assert_ne!(first_actor_param(&t), actor0, "after the warm-up the actor learns");
}

#[test]
fn a_kl_early_stop_ends_the_actors_steps_once_a_minibatch_passes_the_target() {
    // tiny: 2 epochs × 2 minibatches = 4 steps per update.
    let mut free = Trainer::new(tiny(1), &[]).expect("trainer");
    assert_eq!(free.iterate().expect("iterate").actor_steps, 4);
    // The first minibatch meets the weights the update started from (KL 0)
    // and steps; the next one has moved past any positive target.
    let mut stopped = Trainer::new(
        PpoConfig {
            target_kl: 1e-12,
            ..tiny(1)
        },
        &[],
    )
    .expect("trainer");
    let log = stopped.iterate().expect("iterate");
    assert_eq!(log.actor_steps, 1, "approx_kl {}", log.approx_kl);
    // During the critic warm-up the actor takes no step at all.
    let mut warming = Trainer::new(
        PpoConfig {
            critic_warmup: 1,
            ..tiny(1)
        },
        &[],
    )
    .expect("trainer");
    assert_eq!(warming.iterate().expect("iterate").actor_steps, 0);
}

#[test]
fn with_clipped_log_probs_the_actor_learns_with_finite_losses_and_a_small_first_kl() {
    let log = first_update_learns(PpoConfig {
        clipped_log_prob: true,
        ..tiny(2)
    });
    assert_eq!(log.actor_steps, 4);
}

/// A fresh trainer's first update under `config`: its losses are finite
/// and the actor's weights move.
fn first_update_learns(config: PpoConfig) -> UpdateLog {
    let mut t = Trainer::new(config, &[]).expect("trainer");
    let before = first_actor_param(&t);
    let log = t.iterate().expect("iterate");
    assert_sane_losses(&log);
    assert_ne!(first_actor_param(&t), before, "the actor must learn something");
    log
}

#[test]
fn the_squashed_entropy_bonus_is_the_commands_entropy_and_the_actor_learns_with_it() {
    use towline_core::policy::ActionDistribution;
    let first_update = |squashed_entropy: bool| {
        first_update_learns(PpoConfig {
            action_distribution: ActionDistribution::TanhSquashed,
            squashed_entropy,
            ..tiny(2)
        })
        .entropy
    };
    let (gaussian, commands) = (first_update(false), first_update(true));
    // The squash scales each dimension by its half-width (0.75, 1, 1 for
    // forward, lateral, yaw) times 1 − tanh²(u) < 1: below the Gaussian's
    // entropy by more than ln(1 / 0.75) = 0.29.
    assert!(
        commands < gaussian - 0.29,
        "the commands' entropy {commands} against the Gaussian's {gaussian}"
    );
}

#[test]
fn a_shield_in_the_config_changes_the_commands_sent_and_survives_a_resume() {
    use towline_agent::shield::ShieldConfig;
    // The first rollout runs before any learning: with one seed its mean
    // reward repeats exactly, so a different one means other commands.
    let first_reward = |config: PpoConfig| {
        let mut t = Trainer::new(config, &[]).expect("trainer");
        let log = t.iterate().expect("iterate");
        assert_sane_losses(&log);
        (log.reward, t)
    };
    let (plain, _) = first_reward(tiny(2));
    assert_eq!(plain, first_reward(tiny(2)).0, "a seeded rollout repeats");
    // A 1 m margin: robots a cable's length from the load and each other
    // are inside it from the start, so the shield holds back their
    // approaching commands.
    let shield = ShieldConfig {
        margin: 1.0,
        ..ShieldConfig::default()
    };
    let (shielded, t) = first_reward(PpoConfig {
        shield: Some(shield),
        ..tiny(2)
    });
    assert!(shielded.is_finite());
    assert_ne!(plain, shielded, "the shield changed what the robots did");
    let dir = fresh_dir("ckpt-shield");
    t.save(&dir).expect("save");
    let r = Trainer::resume(&dir, &[]).expect("resume");
    assert_eq!(r.config.shield, Some(shield));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn every_checkpoint_also_exports_the_actor_it_holds() {
    use std::sync::atomic::AtomicBool;
    use towline_trainer::run::{run, StageStart};
    let dir = fresh_dir("export");
    let config = PpoConfig {
        checkpoint_minutes: 0.0,
        ..tiny(1)
    };
    let stop = AtomicBool::new(false);
    let onnx = dir.join("actor.onnx");
    // Seen at each update, before that update's checkpoint: update 1 finds
    // none, update 2 the export of update 1's checkpoint.
    let mut seen: Vec<Option<Vec<u8>>> = Vec::new();
    run(&dir, config, &[], Some(2), &stop, StageStart::default(), |_, _| {
        seen.push(std::fs::read(&onnx).ok());
    })
    .expect("run");
    let last = std::fs::read(&onnx).expect("actor.onnx after the run");
    assert_eq!(seen.len(), 2);
    assert!(seen[0].is_none(), "no export before the first checkpoint");
    let mid = seen[1]
        .as_ref()
        .expect("the first periodic checkpoint exported actor.onnx");
    assert_ne!(mid, &last, "each export holds its own checkpoint's actor");
    let _ = std::fs::remove_dir_all(&dir);
}
