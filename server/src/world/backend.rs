//! What an episode needs from its world, behind one trait: the simulation
//! ([`super::physics::Physics`]) and the real world over motion capture
//! (`crate::mocap::MocapWorld`) both implement it, so observations, reward,
//! termination, metrics, events and everything above them are one code.

use super::events::EventError;
use super::geometry::{Pose2, Rect, Vec2};
use super::ids::RobotId;
use super::map::Attachment;
use super::randomize::RobotDynamics;
use towline_core::contact::{BodyRef, Contact};
use towline_core::twist::Twist;

/// One robot as the episode sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WorldRobot {
    /// Its id.
    pub id: RobotId,
    /// Where its cable meets the load.
    pub attachment: Attachment,
    /// Its dynamics (drawn in simulation, nominal in the real world).
    pub dynamics: RobotDynamics,
}

/// Why a world could not advance.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum WorldFault {
    /// Motion capture was silent for longer than its timeout.
    #[error("mocap: no pose of {body} for {silent_s:.2} s (timeout {timeout_s:.2} s)")]
    MocapLost {
        /// The silent body.
        body: String,
        /// How long it has been silent.
        silent_s: f32,
        /// The timeout.
        timeout_s: f32,
    },
}

/// A world: bodies with poses, cables, contacts, and commands in.
pub trait World: Send + Sync {
    /// The robots, in id order.
    fn robots(&self) -> Vec<WorldRobot>;
    /// Pose of robot `id`.
    fn robot_pose(&self, id: RobotId) -> Option<Pose2>;
    /// The load's pose.
    fn load_pose(&self) -> Pose2;
    /// Whether robot `id`'s cable is taut.
    fn cable_taut(&self, id: RobotId) -> bool;
    /// The commands to track until the next call; robots not listed get zero.
    fn set_commands(&mut self, commands: &[(RobotId, Twist)]);
    /// Advances one control period; the first contact seen, if any.
    fn step(&mut self) -> Result<Option<Contact>, WorldFault>;
    /// Stops every robot at once (episode over, operator stop).
    fn halt(&mut self) {}
    /// An independent copy of this world's whole state that steps exactly as
    /// the original would under the same commands (for planners that roll
    /// out on copies); `None` where the world cannot be copied, as the real
    /// world cannot.
    fn try_clone(&self) -> Option<Box<dyn World>> {
        None
    }
    /// Load–ground friction coefficient (privileged state).
    fn friction(&self) -> f32;
    /// Load mass (kg, privileged state).
    fn load_mass(&self) -> f32;
    /// Displaces robot `id` by `displacement` over `duration` s.
    fn push(&mut self, id: RobotId, displacement: Vec2, duration: f32) -> Result<(), EventError>;
    /// Adds `kg` to the load.
    fn add_load_mass(&mut self, kg: f32) -> Result<(), EventError>;
    /// Takes robot `id` out of the episode.
    fn remove_robot(&mut self, id: RobotId) -> Result<(), EventError>;
    /// Adds a robot at `pose`; its new id.
    fn add_robot(
        &mut self,
        pose: Pose2,
        attachment: Attachment,
        dynamics: RobotDynamics,
    ) -> Result<RobotId, EventError>;

    /// Pose of each robot, in id order.
    fn robot_poses(&self) -> Vec<(RobotId, Pose2)> {
        self.robots()
            .iter()
            .filter_map(|r| Some((r.id, self.robot_pose(r.id)?)))
            .collect()
    }

    /// World position of robot `r`'s attachment point on the load.
    fn attachment_point(&self, r: &WorldRobot) -> Vec2 {
        self.load_pose().transform_point(r.attachment.local)
    }
}

/// Distance (m) below which two bodies count as touching.
pub const CONTACT_DISTANCE: f32 = 1e-3;

/// The first pair of bodies touching, by exact geometry of the boxes
/// (separating axes, [`CONTACT_DISTANCE`] of slack), in a fixed order:
/// robots against robots, the load, obstacles, walls; then the load. Two
/// robots also collide within `min_robot_gap` (m) of each other
/// (`SimParams::min_robot_gap`: each box grown by half of it).
pub fn first_contact(
    robots: &[(RobotId, Rect)],
    load: &Rect,
    obstacles: &[Rect],
    walls: &[Rect],
    min_robot_gap: f32,
) -> Option<Contact> {
    // Each robot's box as tested against everything, and as tested against
    // the other robots (grown by half the buffer as well).
    let robots: Vec<(RobotId, Rect, Rect)> = robots
        .iter()
        .map(|(id, r)| {
            let body = r.inflated(CONTACT_DISTANCE);
            (*id, body, body.inflated(0.5 * min_robot_gap))
        })
        .collect();
    let load = load.inflated(CONTACT_DISTANCE);
    let fixed = obstacles
        .iter()
        .enumerate()
        .map(|(i, o)| (BodyRef::Obstacle(i as u32), o))
        .chain(walls.iter().enumerate().map(|(i, w)| (BodyRef::Wall(i as u32), w)));
    for (k, (id, body, spaced)) in robots.iter().enumerate() {
        if let Some((other, _, _)) = robots[k + 1..].iter().find(|(_, _, o)| spaced.overlaps(o)) {
            return Some(Contact::new(BodyRef::Robot(*id), BodyRef::Robot(*other)));
        }
        if body.overlaps(&load) {
            return Some(Contact::new(BodyRef::Robot(*id), BodyRef::Load));
        }
        if let Some((tag, _)) = fixed.clone().find(|(_, o)| body.overlaps(o)) {
            return Some(Contact::new(BodyRef::Robot(*id), tag));
        }
    }
    fixed
        .clone()
        .find(|(_, o)| load.overlaps(o))
        .map(|(tag, _)| Contact::new(BodyRef::Load, tag))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn robot(x: f32, y: f32) -> Rect {
        Rect::new(Pose2::new(x, y, 0.0), 0.6, 0.3)
    }

    #[test]
    fn robots_within_the_safety_buffer_collide_and_nothing_else_does() {
        // Two robots side by side with 4 cm between them; an obstacle 4 cm
        // beyond robot 1's far side; the load far away.
        let robots = [(RobotId(0), robot(5.0, 5.0)), (RobotId(1), robot(5.0, 5.34))];
        let load = Rect::new(Pose2::new(2.0, 2.0, 0.0), 0.5, 0.5);
        let obstacles = [Rect::new(Pose2::new(5.0, 6.03, 0.0), 1.0, 1.0)];
        let contact = |gap: f32| first_contact(&robots, &load, &obstacles, &[], gap);
        assert_eq!(contact(0.0), None, "4 cm apart do not touch");
        assert_eq!(contact(0.03), None, "a 3 cm buffer is kept");
        assert_eq!(
            contact(0.05),
            Some(Contact::new(BodyRef::Robot(RobotId(0)), BodyRef::Robot(RobotId(1)))),
            "a 5 cm buffer is broken"
        );
        // The buffer is between robots only: robot 1 alone, 4 cm from the obstacle.
        assert_eq!(first_contact(&robots[1..], &load, &obstacles, &[], 0.5), None);
    }
}
