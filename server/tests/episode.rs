//! Episode-level behaviour through the public API: determinism, feasibility
//! of random maps, reward and local goal, commands, events, batching.

use towline_core::twist::Twist;
use towline_server::world::batch::BatchSim;
use towline_server::world::episode::Snapshot;
use towline_server::world::events::{Event, EventError, EventOutcome};
use towline_server::world::geometry::{Rect, Vec2};
use towline_server::world::planner::{inflation_for, OccupancyGrid, GRID_RESOLUTION};
use towline_server::world::scenario::Scenario;
use towline_server::world::{Command, EndCause, Episode, EpisodeConfig, EpisodeError, RobotId};

fn episode(name: &str, robots: usize, seed: u64) -> Episode {
    Episode::new(EpisodeConfig::new(Scenario::named(name).expect("named"), robots, seed)).expect("episode")
}

fn wiggle(e: &Episode) -> Vec<Command> {
    e.observations()
        .iter()
        .map(|o| {
            let t = e.time() + o.robot.0 as f32;
            Command {
                robot: o.robot,
                twist: Twist {
                    forward: 0.3 + 0.3 * t.sin(),
                    lateral: 0.1 * (2.0 * t).cos(),
                    yaw_rate: 0.5 * (0.7 * t).sin(),
                },
            }
        })
        .collect()
}

fn trajectory(name: &str, robots: usize, seed: u64, steps: usize) -> (Vec<Snapshot>, Vec<f32>) {
    let mut e = episode(name, robots, seed);
    let (mut frames, mut rewards) = (vec![e.snapshot()], vec![]);
    for _ in 0..steps {
        if e.end().is_some() {
            break;
        }
        let c = wiggle(&e);
        rewards.push(e.step(&c).expect("step").reward);
        frames.push(e.snapshot());
    }
    (frames, rewards)
}

#[test]
fn same_seed_and_commands_give_bit_identical_trajectories() {
    for (name, n) in [("random", 4), ("narrow-gap", 3), ("u-turn", 12)] {
        let a = trajectory(name, n, 42, 150);
        let b = trajectory(name, n, 42, 150);
        assert!(a.0.len() > 5, "{name}: too short");
        assert_eq!(a, b, "{name}: trajectories differ");
    }
    let c = trajectory("random", 4, 43, 150);
    assert_ne!(
        trajectory("random", 4, 42, 150).0[0],
        c.0[0],
        "another seed must give another start"
    );
}

#[test]
fn a_copy_steps_bit_for_bit_as_the_original_and_stays_independent() {
    for (name, n) in [("random", 3), ("u-turn", 8)] {
        let mut original = episode(name, n, 7);
        for _ in 0..15 {
            let c = wiggle(&original);
            original.step(&c).expect("step");
        }
        let mut copy = original.try_clone().expect("a simulated episode copies");
        assert_eq!(copy.snapshot(), original.snapshot(), "{name}: the copy starts equal");
        let mut steps = 0;
        while original.end().is_none() && steps < 45 {
            let c = wiggle(&original);
            let a = original.step(&c).expect("step");
            let b = copy.step(&c).expect("step");
            assert_eq!(a, b, "{name}: step {steps} outcome");
            assert_eq!(original.snapshot(), copy.snapshot(), "{name}: step {steps} state");
            assert_eq!(
                original.observations(),
                copy.observations(),
                "{name}: step {steps} observations"
            );
            steps += 1;
        }
        assert!(steps >= 10, "{name}: only {steps} steps compared");
        // Independent: stepping the copy alone leaves the original where it was.
        if copy.end().is_none() {
            let before = original.snapshot();
            let c = wiggle(&copy);
            copy.step(&c).expect("step");
            assert_eq!(original.snapshot(), before, "{name}: the original moved with its copy");
            assert_ne!(copy.snapshot(), before, "{name}: the copy did not move");
        }
    }
}

#[test]
fn random_maps_are_always_feasible_over_1000_seeds() {
    let scenario = Scenario::named("random").expect("random");
    for seed in 0..1000u64 {
        let n = 1 + (seed % 12) as usize;
        let e = Episode::new(EpisodeConfig::new(scenario.clone(), n, seed))
            .unwrap_or_else(|err| panic!("seed {seed}: {err}"));
        let map = e.map();
        let sim = &e.config().sim;
        assert_eq!(map.obstacles.len(), 10);
        assert_eq!(map.robots.len(), n);
        // The path runs from the load to the goal through free cells of the inflated grid.
        let grid = OccupancyGrid::new(
            10.0,
            10.0,
            &map.obstacles,
            inflation_for(sim.load_size),
            GRID_RESOLUTION,
        );
        let path = &map.path.points;
        assert_eq!(path[0], map.load.position(), "seed {seed}");
        assert_eq!(*path.last().expect("path"), map.goal, "seed {seed}");
        for w in path.windows(2) {
            assert!(grid.segment_free(w[0], w[1]), "seed {seed}: path crosses an obstacle");
        }
        // Bodies start apart and cables within reach.
        let load = Rect::new(map.load, sim.load_size, sim.load_size);
        assert!(
            !map.fixed_shapes().any(|o| o.overlaps(&load)),
            "seed {seed}: load in an obstacle"
        );
        let bodies: Vec<Rect> = map
            .robots
            .iter()
            .map(|p| Rect::new(*p, sim.robot_length, sim.robot_width))
            .collect();
        for (k, b) in bodies.iter().enumerate() {
            assert!(!b.overlaps(&load), "seed {seed}: robot {k} on the load");
            assert!(
                !map.fixed_shapes().any(|o| o.overlaps(b)),
                "seed {seed}: robot {k} in an obstacle"
            );
            assert!(
                !bodies[k + 1..].iter().any(|o| o.overlaps(b)),
                "seed {seed}: robot {k} on a robot"
            );
            let robots = e.world().robots();
            let r = &robots[k];
            let reach = (map.robots[k].position() - e.world().attachment_point(r)).length();
            assert!(
                reach <= r.dynamics.cable_length,
                "seed {seed}: robot {k} beyond its cable"
            );
        }
    }
}

#[test]
fn reward_is_the_load_progress_toward_the_local_goal() {
    let mut e = episode("narrow-gap", 4, 8);
    let mut total_progress = 0.0;
    for _ in 0..60 {
        let lg = e.local_goal();
        let before = e.world().load_pose().position();
        let cmds = wiggle(&e);
        let out = e.step(&cmds).expect("step");
        if out.end.is_some() {
            break;
        }
        let after = e.world().load_pose().position();
        let progress = (lg - before).length() - (lg - after).length();
        assert!(
            (out.reward - progress).abs() < 1e-6,
            "reward {} vs progress {progress}",
            out.reward
        );
        total_progress += progress;
    }
    assert!(total_progress.abs() > 1e-3, "the load must have moved");
}

#[test]
fn local_goal_starts_1_8_m_along_the_path_and_timeout_is_8d_plus_20() {
    let e = episode("l-turn", 2, 1);
    let map = e.map();
    assert!(map.path.length() > 1.8);
    let along = map.path.point_at(1.8);
    assert!((e.local_goal() - along).length() < 1e-5);
    // Straight first leg: the local goal is 1.8 m from the load.
    let d = (map.goal - map.load.position()).length();
    assert!((e.time_limit() - (8.0 * d + 20.0)).abs() < 1e-4);
}

#[test]
fn nan_command_is_rejected_naming_the_field_and_changes_nothing() {
    let mut e = episode("random", 2, 5);
    let before = e.snapshot();
    let bad = [
        Command {
            robot: RobotId(0),
            twist: Twist::default(),
        },
        Command {
            robot: RobotId(1),
            twist: Twist {
                forward: 0.1,
                lateral: f32::NAN,
                yaw_rate: 0.0,
            },
        },
    ];
    let err = e.step(&bad).unwrap_err();
    assert_eq!(err.to_string(), "commands[1].lateral: NaN is not a finite number");
    let inf = [Command {
        robot: RobotId(0),
        twist: Twist {
            forward: f32::INFINITY,
            lateral: 0.0,
            yaw_rate: 0.0,
        },
    }];
    assert!(
        matches!(e.step(&inf), Err(EpisodeError::InvalidCommand { ref field, .. }) if field == "commands[0].forward")
    );
    let unknown = [Command {
        robot: RobotId(9),
        twist: Twist::default(),
    }];
    assert_eq!(
        e.step(&unknown).unwrap_err().to_string(),
        "commands[0].robot: robot 9 is not in this episode"
    );
    assert_eq!(e.snapshot(), before, "a rejected step must not move anything");
    assert_eq!(e.time(), 0.0);
}

#[test]
fn out_of_range_commands_are_clipped_to_the_robot_limits() {
    let mut a = episode("random", 1, 6);
    let mut b = episode("random", 1, 6);
    let huge = [Command {
        robot: RobotId(0),
        twist: Twist {
            forward: 50.0,
            lateral: -9.0,
            yaw_rate: 40.0,
        },
    }];
    let limit = [Command {
        robot: RobotId(0),
        twist: Twist {
            forward: 0.6,
            lateral: -0.3,
            yaw_rate: 1.0,
        },
    }];
    for _ in 0..5 {
        a.step(&huge).expect("clipped, not rejected");
        b.step(&limit).expect("step");
    }
    assert_eq!(a.snapshot(), b.snapshot());
}

#[test]
fn events_push_add_mass_remove_and_add_robots() {
    let mut e = episode("random", 3, 11);
    let start = e.world().robot_pose(RobotId(1)).expect("robot 1").position();
    // Push: 0.36 m along +x within 1.5 s while the robot holds still.
    assert_eq!(e.apply(Event::paper_push(RobotId(1), 0.0)), Ok(EventOutcome::Applied));
    for _ in 0..15 {
        e.step(&[]).expect("step");
    }
    let moved = e.world().robot_pose(RobotId(1)).expect("robot 1").position() - start;
    assert!(
        (moved.x - 0.36).abs() < 0.03 && moved.y.abs() < 0.03,
        "push moved {moved:?}"
    );

    let mass = e.world().load_mass();
    e.apply(Event::AddLoadMass { kg: 3.6 }).expect("mass");
    assert!((e.world().load_mass() - mass - 3.6).abs() < 1e-5);
    assert!(
        (e.privileged()[1] - e.world().load_mass()).abs() < 1e-6,
        "critic sees the new mass"
    );

    e.apply(Event::RemoveRobot { robot: RobotId(2) }).expect("remove");
    assert_eq!(e.robot_ids(), vec![RobotId(0), RobotId(1)]);
    assert_eq!(e.observations().len(), 2);
    assert_eq!(
        e.apply(Event::RemoveRobot { robot: RobotId(2) }),
        Err(EventError::UnknownRobot(RobotId(2)))
    );
    let stale = [Command {
        robot: RobotId(2),
        twist: Twist::default(),
    }];
    assert!(matches!(e.step(&stale), Err(EpisodeError::UnknownRobot { .. })));

    let added = e.apply(Event::AddRobot).expect("add");
    assert_eq!(added, EventOutcome::RobotAdded(RobotId(3)), "ids are never reused");
    assert_eq!(e.observations().len(), 3);
    assert_eq!(e.global_state().vector.len(), 3 * 10 + 4 + 3 * 5);

    let bad = Event::Push {
        robot: RobotId(0),
        dx: f32::NAN,
        dy: 0.0,
        duration: 1.0,
    };
    assert_eq!(
        e.apply(bad).unwrap_err().to_string(),
        "push.dx: NaN is not a finite displacement within ±2 m"
    );
}

#[test]
fn removing_the_last_robot_aborts_the_episode() {
    let mut e = episode("random", 1, 2);
    e.apply(Event::RemoveRobot { robot: RobotId(0) }).expect("remove");
    assert_eq!(e.end(), Some(EndCause::Aborted));
    assert!(matches!(e.step(&[]), Err(EpisodeError::Ended("aborted"))));
}

#[test]
fn scenario_with_no_path_is_an_error_not_a_hang() {
    let text = r#"{"name": "walled", "arena": {"width": 10, "height": 10},
        "obstacles": [{"x": 5, "y": 5, "length": 1, "width": 10}],
        "load": {"x": 2, "y": 5}, "goal": {"x": 8, "y": 5}}"#;
    let s = Scenario::parse(text, "walled.json").expect("schema ok");
    let err = Episode::new(EpisodeConfig::new(s, 1, 0)).err().expect("no path");
    assert_eq!(
        err.to_string(),
        "scenario walled: no collision-free path for the load from its start to the goal"
    );
    let err = Episode::new(EpisodeConfig::new(Scenario::named("narrow-gap").expect("ng"), 5, 0))
        .err()
        .expect("too many");
    assert_eq!(
        err.to_string(),
        "robots: 5 asked but scenario narrow-gap has room for at most 4"
    );
}

#[test]
fn a_goal_inside_the_success_radius_of_the_start_is_refused_naming_the_field() {
    let text = r#"{"name": "there", "arena": {"width": 10, "height": 10},
        "load": {"x": 2, "y": 5}, "goal": {"x": 2.3, "y": 5}}"#;
    let s = Scenario::parse(text, "there.json").expect("schema ok");
    let err = Episode::new(EpisodeConfig::new(s, 1, 0)).err().expect("refused");
    assert!(
        err.to_string()
            .starts_with("scenario.goal: (2.3, 5) is 0.30 m from the load's start, within the 0.5 m success radius"),
        "{err}"
    );
    let text = r#"{"name": "near", "arena": {"width": 10, "height": 10}, "min_goal_distance": 0.2}"#;
    let s = Scenario::parse(text, "near.json").expect("schema ok");
    let err = Episode::new(EpisodeConfig::new(s, 1, 0)).err().expect("refused");
    assert!(
        err.to_string().starts_with("scenario.min_goal_distance: 0.2 m"),
        "{err}"
    );
    // Just outside the radius is an episode.
    let text = r#"{"name": "far", "arena": {"width": 10, "height": 10},
        "load": {"x": 2, "y": 5}, "goal": {"x": 2.6, "y": 5}}"#;
    assert!(Episode::new(EpisodeConfig::new(Scenario::parse(text, "far.json").expect("ok"), 1, 0)).is_ok());
}

#[test]
fn batched_stepping_on_two_threads_equals_one_thread() {
    let make = || (0..6).map(|s| episode("random", 2, 100 + s)).collect::<Vec<_>>();
    let mut one = BatchSim::new(make(), 1);
    let mut two = BatchSim::new(make(), 2);
    for _ in 0..30 {
        let cmds: Vec<Vec<Command>> = one.episodes.iter().map(wiggle).collect();
        let a = one.step(&cmds);
        let b = two.step(&cmds);
        assert_eq!(a, b);
    }
    let snaps = |b: &BatchSim| b.episodes.iter().map(|e| e.snapshot()).collect::<Vec<_>>();
    assert_eq!(snaps(&one), snaps(&two));
}

#[test]
fn observation_vector_is_relative_to_the_local_goal() {
    let e = episode("narrow-gap", 2, 3);
    let o = &e.observations()[0];
    let lg = e.local_goal();
    let pose = e.world().robot_pose(RobotId(0)).expect("robot 0");
    // Noise is at most a few cm with the default std of at most 2 cm.
    let own = Vec2::new(o.vector[0], o.vector[1]) + lg;
    assert!((own - pose.position()).length() < 0.15);
    assert!((o.vector[2] - pose.yaw.sin()).abs() < 1e-6);
    assert!((o.vector[3] - pose.yaw.cos()).abs() < 1e-6);
}
