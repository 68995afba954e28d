//! The [`World`] compliance suite: what every world must do for an episode
//! to run on it, as checks any world can be put through. The simulation
//! and the motion-capture world pass it (`server/tests/world_compliance.rs`);
//! a third world proves itself with the same call:
//!
//! ```text
//! towline_server::world::compliance::check(&mut my_world, &mut || std::thread::sleep(PERIOD))?;
//! ```
//!
//! Each check drives the world only through the trait, from a collision-free
//! start with every cable slack or just taut, and fails with what it saw. A
//! world that is not simulated runs in real time: `pace` waits out one
//! control period before each step (a no-op for a simulation).

use super::backend::World;
use super::geometry::{wrap_angle, Pose2};
use super::ids::RobotId;
use towline_core::twist::Twist;

/// An id no episode hands out (ids count from 0 up to the team limit).
const UNKNOWN: RobotId = RobotId(9_999);

/// Runs every check in turn; the first failure, named.
pub fn check(world: &mut dyn World, pace: &mut dyn FnMut()) -> Result<(), String> {
    ids_and_state(world).map_err(|e| format!("ids and state: {e}"))?;
    unknown_robots_are_refused(world).map_err(|e| format!("unknown robots: {e}"))?;
    still_start(world, pace).map_err(|e| format!("a still start: {e}"))?;
    a_yaw_command_turns_only_its_robot(world, pace).map_err(|e| format!("a yaw command: {e}"))?;
    a_forward_command_drives_along_the_heading(world, pace).map_err(|e| format!("a forward command: {e}"))?;
    halt_stops_every_robot(world, pace).map_err(|e| format!("halt: {e}"))?;
    Ok(())
}

/// Robots listed in increasing id order, each with a finite pose (and the
/// same in `robot_poses`); the load's pose finite; the privileged values in
/// their physical ranges; each cable's tautness agreeing with its length.
pub fn ids_and_state(world: &dyn World) -> Result<(), String> {
    let robots = world.robots();
    if robots.is_empty() {
        return Err("no robots".into());
    }
    if !robots.windows(2).all(|w| w[0].id < w[1].id) {
        return Err(format!(
            "ids not increasing: {:?}",
            robots.iter().map(|r| r.id).collect::<Vec<_>>()
        ));
    }
    let poses = world.robot_poses();
    if poses.iter().map(|p| p.0).ne(robots.iter().map(|r| r.id)) {
        return Err(format!("robot_poses lists {} robots of {}", poses.len(), robots.len()));
    }
    for (id, p) in &poses {
        finite(*p).map_err(|e| format!("{id}: {e}"))?;
    }
    finite(world.load_pose()).map_err(|e| format!("load: {e}"))?;
    let (mu, m) = (world.friction(), world.load_mass());
    if !(mu > 0.0 && mu < 2.0) {
        return Err(format!("friction {mu} outside (0, 2)"));
    }
    if !(m > 0.0 && m.is_finite()) {
        return Err(format!("load mass {m} kg is not positive"));
    }
    for r in &robots {
        let pose = world.robot_pose(r.id).ok_or(format!("{}: no pose", r.id))?;
        let reach = (pose.position() - world.attachment_point(r)).length();
        // Slack by more than 5 cm is never taut; the physics decides near the length.
        if reach < r.dynamics.cable_length - 0.05 && world.cable_taut(r.id) {
            return Err(format!(
                "{}: taut at {reach:.3} m of a {:.3} m cable",
                r.id, r.dynamics.cable_length
            ));
        }
    }
    Ok(())
}

/// A robot the world never had: no pose, a slack cable, and every event
/// naming it refused (an error, never a panic).
pub fn unknown_robots_are_refused(world: &mut dyn World) -> Result<(), String> {
    if world.robot_pose(UNKNOWN).is_some() {
        return Err(format!("{UNKNOWN} has a pose"));
    }
    if world.cable_taut(UNKNOWN) {
        return Err(format!("{UNKNOWN} has a taut cable"));
    }
    if world.remove_robot(UNKNOWN).is_ok() {
        return Err(format!("removing {UNKNOWN} succeeded"));
    }
    if world.push(UNKNOWN, glam::Vec2::new(0.1, 0.0), 0.5).is_ok() {
        return Err(format!("pushing {UNKNOWN} succeeded"));
    }
    Ok(())
}

/// With zero commands, ten steps see no contact and move no robot by more
/// than 2 cm.
pub fn still_start(world: &mut dyn World, pace: &mut dyn FnMut()) -> Result<(), String> {
    world.set_commands(&[]);
    let before = world.robot_poses();
    steps(world, pace, 10)?;
    moved_at_most(&before, &world.robot_poses(), 0.02)
}

/// Robot 0 told to turn at 0.5 rad/s for 2 s turns by 0.6–1.2 rad and
/// stays within 10 cm of where it was; the others move by at most 2 cm.
pub fn a_yaw_command_turns_only_its_robot(world: &mut dyn World, pace: &mut dyn FnMut()) -> Result<(), String> {
    let first = first_robot(world)?;
    let before = world.robot_poses();
    let turn = Twist {
        yaw_rate: 0.5,
        ..Twist::default()
    };
    world.set_commands(&[(first, turn)]);
    steps(world, pace, 20)?;
    world.set_commands(&[]);
    let after = world.robot_poses();
    let (b, a) = (pose_of(&before, first)?, pose_of(&after, first)?);
    let turned = wrap_angle(a.yaw - b.yaw);
    if !(0.6..=1.2).contains(&turned) {
        return Err(format!("{first} turned {turned:.3} rad, expected 0.6–1.2"));
    }
    let shift = (a.position() - b.position()).length();
    if shift > 0.1 {
        return Err(format!("{first} moved {shift:.3} m while turning in place"));
    }
    moved_at_most(&others(&before, first), &others(&after, first), 0.02)
}

/// Robot 0 told to go forward at 0.2 m/s for 2 s covers 0.15–0.5 m along
/// the heading it started with, drifting sideways by at most 10 cm.
pub fn a_forward_command_drives_along_the_heading(world: &mut dyn World, pace: &mut dyn FnMut()) -> Result<(), String> {
    let first = first_robot(world)?;
    let b = world.robot_pose(first).ok_or("no pose")?;
    let forward = Twist {
        forward: 0.2,
        ..Twist::default()
    };
    world.set_commands(&[(first, forward)]);
    steps(world, pace, 20)?;
    world.set_commands(&[]);
    let a = world.robot_pose(first).ok_or("no pose")?;
    let d = a.position() - b.position();
    let along = d.dot(b.heading());
    let across = d.perp_dot(b.heading()).abs();
    if !(0.15..=0.5).contains(&along) {
        return Err(format!(
            "{first} went {along:.3} m along its heading, expected 0.15–0.5"
        ));
    }
    if across > 0.1 {
        return Err(format!("{first} drifted {across:.3} m sideways"));
    }
    Ok(())
}

/// A robot moving at 0.2 m/s, then `halt`: within 1 s every robot is still
/// (each moves at most 2 cm over the next half second).
pub fn halt_stops_every_robot(world: &mut dyn World, pace: &mut dyn FnMut()) -> Result<(), String> {
    let first = first_robot(world)?;
    let back = Twist {
        forward: -0.2,
        ..Twist::default()
    };
    world.set_commands(&[(first, back)]);
    steps(world, pace, 5)?;
    world.halt();
    world.set_commands(&[]);
    steps(world, pace, 10)?;
    let before = world.robot_poses();
    steps(world, pace, 5)?;
    moved_at_most(&before, &world.robot_poses(), 0.02)
}

fn steps(world: &mut dyn World, pace: &mut dyn FnMut(), n: usize) -> Result<(), String> {
    for k in 0..n {
        pace();
        match world.step() {
            Ok(None) => {}
            Ok(Some(c)) => return Err(format!("step {k}: contact {}", c.kind())),
            Err(f) => return Err(format!("step {k}: {f}")),
        }
    }
    Ok(())
}

fn first_robot(world: &dyn World) -> Result<RobotId, String> {
    world.robots().first().map(|r| r.id).ok_or_else(|| "no robots".into())
}

fn finite(p: Pose2) -> Result<(), String> {
    if p.x.is_finite() && p.y.is_finite() && p.yaw.is_finite() {
        Ok(())
    } else {
        Err(format!("pose ({}, {}, {}) is not finite", p.x, p.y, p.yaw))
    }
}

fn pose_of(poses: &[(RobotId, Pose2)], id: RobotId) -> Result<Pose2, String> {
    poses
        .iter()
        .find(|p| p.0 == id)
        .map(|p| p.1)
        .ok_or(format!("{id}: no pose"))
}

fn others(poses: &[(RobotId, Pose2)], id: RobotId) -> Vec<(RobotId, Pose2)> {
    poses.iter().copied().filter(|p| p.0 != id).collect()
}

fn moved_at_most(before: &[(RobotId, Pose2)], after: &[(RobotId, Pose2)], limit: f32) -> Result<(), String> {
    for (id, b) in before {
        let a = pose_of(after, *id)?;
        let d = (a.position() - b.position()).length();
        if d > limit {
            return Err(format!("{id} moved {d:.3} m, more than {limit} m"));
        }
    }
    Ok(())
}
