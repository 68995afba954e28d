//! Running whole episodes in-process with one policy instance per robot, as
//! the decentralized agents would (each sees only its own observation).

use towline_server::world::metrics::EpisodeMetrics;
use towline_server::world::{Command, Episode, EpisodeError, RobotId};

use towline_core::policy::{ActionSampler, Policy};

/// One robot's policy and its recurrent state.
pub struct Seat {
    /// The robot it drives.
    pub robot: RobotId,
    /// Its policy.
    pub policy: Box<dyn Policy>,
    /// Its hidden state.
    pub hidden: Vec<f32>,
}

/// Runs `episode` to its end, each robot acting on its own observation with
/// a policy made by `make_policy`, which gets the robot's sample seed
/// ([`ActionSampler::seed_for`] of the episode's seed; policies that do not
/// sample ignore it); `on_step` sees the episode after every step.
pub fn run_episode(
    episode: &mut Episode,
    make_policy: &dyn Fn(u64) -> Box<dyn Policy>,
    mut on_step: impl FnMut(&Episode),
) -> Result<EpisodeMetrics, EpisodeError> {
    let mut seats: Vec<Seat> = Vec::new();
    on_step(episode);
    while episode.end().is_none() {
        // Robots may come and go through events: keep one seat per robot.
        seats.retain(|s| episode.observations().iter().any(|o| o.robot == s.robot));
        let mut commands = Vec::with_capacity(episode.observations().len());
        for o in episode.observations() {
            if !seats.iter().any(|s| s.robot == o.robot) {
                let policy = make_policy(ActionSampler::seed_for(episode.config().seed, o.robot));
                let hidden = policy.initial_hidden();
                seats.push(Seat {
                    robot: o.robot,
                    policy,
                    hidden,
                });
            }
            if let Some(seat) = seats.iter_mut().find(|s| s.robot == o.robot) {
                let out = seat.policy.act(o, &seat.hidden);
                seat.hidden = out.hidden;
                commands.push(Command {
                    robot: o.robot,
                    twist: out.command,
                });
            }
        }
        episode.step(&commands)?;
        on_step(episode);
    }
    Ok(episode.metrics())
}
