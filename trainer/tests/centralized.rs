//! The centralized MPPI planner: it tows to the goal in the open and
//! through the L-turn, repeats itself for a seed, and plans on copies that
//! step exactly as the episode does.

use towline_server::world::scenario::Scenario;
use towline_server::world::{EndCause, Episode, EpisodeConfig};
use towline_trainer::centralized::{run_episode, Mppi, MppiConfig};

fn episode(name: &str, robots: usize, seed: u64) -> Episode {
    Episode::new(EpisodeConfig::new(Scenario::named(name).expect("named"), robots, seed)).expect("episode")
}

fn towed(name: &str, robots: usize, seed: u64) -> (Option<EndCause>, u64) {
    let mut e = episode(name, robots, seed);
    let mut planner = Mppi::new(MppiConfig::default(), seed).expect("default config");
    let m = run_episode(&mut e, &mut planner, |_| {}).expect("run");
    (m.end, m.steps)
}

#[test]
fn the_planner_tows_to_the_goal_in_the_open_with_one_and_two_robots() {
    for robots in [1, 2] {
        let (end, steps) = towed("open", robots, 3);
        assert_eq!(
            end,
            Some(EndCause::Goal),
            "{robots} robot(s): ended {end:?} after {steps} steps"
        );
    }
}

#[test]
fn the_planner_tows_two_robots_through_the_l_turn() {
    let (end, steps) = towed("l-turn", 2, 3);
    assert_eq!(end, Some(EndCause::Goal), "ended {end:?} after {steps} steps");
}

#[test]
fn a_seed_gives_one_plan_and_another_seed_another() {
    let plans = |seed: u64| {
        let mut e = episode("random", 2, 11);
        let mut planner = Mppi::new(
            MppiConfig {
                seed,
                ..MppiConfig::default()
            },
            11,
        )
        .expect("config");
        let mut commands = Vec::new();
        for _ in 0..5 {
            let c = planner.plan(&e).expect("plan");
            e.step(&c).expect("step");
            commands.push(c);
        }
        commands
    };
    assert_eq!(plans(1), plans(1));
    assert_ne!(plans(1), plans(2));
}

#[test]
fn planning_leaves_the_episode_untouched_and_a_copy_steps_as_it_does() {
    let mut e = episode("u-turn", 4, 5);
    let mut planner = Mppi::new(MppiConfig::default(), 5).expect("config");
    for _ in 0..10 {
        let before = e.snapshot();
        let c = planner.plan(&e).expect("plan");
        assert_eq!(e.snapshot(), before, "planning moved the episode");
        let mut copy = e.try_clone().expect("copy");
        let (a, b) = (e.step(&c).expect("step"), copy.step(&c).expect("step"));
        assert_eq!(a, b);
        assert_eq!(e.snapshot(), copy.snapshot());
        if e.end().is_some() {
            break;
        }
    }
}
