//! Reward and termination, exactly as in the paper:
//! r = α·r_ex + r_in with r_ex = 1 when the load centre is within T_d of the
//! goal, r_in = the load's progress toward the local goal during the step
//! (‖p_local − x_t‖ − ‖p_local − x_{t+1}‖, with the local goal of step t), and
//! α the robots' top speed. No collision penalty: a collision ends the episode.

use serde::{Deserialize, Serialize};

use super::geometry::Vec2;
use super::params::SimParams;
use towline_core::contact::Contact;

/// Why an episode ended.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "cause", rename_all = "snake_case")]
pub enum EndCause {
    /// The load reached the goal (success).
    Goal,
    /// T_max = 8·d + 20 s passed (truncation, not failure of the dynamics).
    Timeout,
    /// Two bodies touched.
    Collision {
        /// The bodies.
        contact: Contact,
    },
    /// The episode was closed from outside (e.g. all robots removed).
    Aborted,
    /// Motion capture went silent for longer than its timeout (real world
    /// only): every robot was stopped.
    MocapLost,
}

impl EndCause {
    /// Short name: `goal`, `timeout`, `collision` or `aborted`.
    pub fn name(&self) -> &'static str {
        match self {
            EndCause::Goal => "goal",
            EndCause::Timeout => "timeout",
            EndCause::Collision { .. } => "collision",
            EndCause::Aborted => "aborted",
            EndCause::MocapLost => "mocap_lost",
        }
    }
}

/// The local-goal tracking reward r_in of one step.
pub fn intrinsic(local_goal: Vec2, load_before: Vec2, load_after: Vec2) -> f32 {
    (local_goal - load_before).length() - (local_goal - load_after).length()
}

/// The task-completion reward r_ex: 1 within the goal threshold, else 0.
pub fn extrinsic(goal: Vec2, load: Vec2, sim: &SimParams) -> f32 {
    if (goal - load).length() < sim.goal_threshold {
        1.0
    } else {
        0.0
    }
}

/// What happened in one control step, as far as reward and termination care.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transition {
    /// The local goal during the step.
    pub local_goal: Vec2,
    /// Load centre before the step.
    pub load_before: Vec2,
    /// Load centre after the step.
    pub load_after: Vec2,
    /// A contact seen during the step.
    pub contact: Option<Contact>,
    /// Episode time after the step (s).
    pub elapsed: f32,
}

/// The step reward and, if the episode ends, why; `time_limit` is T_max.
pub fn evaluate(sim: &SimParams, goal: Vec2, time_limit: f32, t: &Transition) -> (f32, Option<EndCause>) {
    let r_ex = extrinsic(goal, t.load_after, sim);
    let reward = sim.alpha() * r_ex + intrinsic(t.local_goal, t.load_before, t.load_after);
    let end = if let Some(contact) = t.contact {
        Some(EndCause::Collision { contact })
    } else if r_ex > 0.0 {
        Some(EndCause::Goal)
    } else if t.elapsed >= time_limit - 1e-4 {
        Some(EndCause::Timeout)
    } else {
        None
    };
    (reward, end)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(local_goal: Vec2, load_before: Vec2, load_after: Vec2, elapsed: f32) -> Transition {
        Transition {
            local_goal,
            load_before,
            load_after,
            contact: None,
            elapsed,
        }
    }

    #[test]
    fn reward_is_progress_plus_alpha_at_goal() {
        let sim = SimParams::default();
        let lg = Vec2::new(5.0, 0.0);
        let goal = Vec2::new(9.0, 0.0);
        let (r, end) = evaluate(
            &sim,
            goal,
            30.0,
            &step(lg, Vec2::new(1.0, 0.0), Vec2::new(1.3, 0.4), 1.0),
        );
        let expected = 4.0 - (Vec2::new(3.7, -0.4)).length();
        assert!((r - expected).abs() < 1e-6, "{r} vs {expected}");
        assert_eq!(end, None);
        // Inside 0.5 m of the goal: + α (0.6) and the episode ends with success.
        let (r, end) = evaluate(
            &sim,
            goal,
            30.0,
            &step(goal, Vec2::new(8.3, 0.0), Vec2::new(8.6, 0.0), 5.0),
        );
        assert!((r - (0.6 + 0.3)).abs() < 1e-5, "{r}");
        assert_eq!(end, Some(EndCause::Goal));
        // Moving away is negative reward.
        assert!(intrinsic(lg, Vec2::new(1.0, 0.0), Vec2::new(0.5, 0.0)) < -0.49);
    }

    #[test]
    fn timeout_formula() {
        let sim = SimParams::default();
        assert_eq!(sim.timeout(5.0), 60.0);
        assert_eq!(sim.timeout(0.0), 20.0);
        let goal = Vec2::new(9.0, 0.0);
        let (_, end) = evaluate(&sim, goal, 60.0, &step(Vec2::ZERO, Vec2::ZERO, Vec2::ZERO, 60.0));
        assert_eq!(end, Some(EndCause::Timeout));
        let (_, end) = evaluate(&sim, goal, 60.0, &step(Vec2::ZERO, Vec2::ZERO, Vec2::ZERO, 59.9));
        assert_eq!(end, None);
    }
}
