//! rapier2d physics of the towing system, seen from above (no gravity in the
//! plane).
//!
//! * Robots: dynamic boxes. Each physics substep a PD law tracks the commanded
//!   (forward, lateral, yaw-rate) velocity in the robot frame; the force is
//!   limited as `SimParams::force_limit` says and the torque clipped — this
//!   is what makes the number of robots a load needs depend on its mass and
//!   friction.
//! * Load: a dynamic square box. Coulomb ground friction is a free joint to the
//!   ground whose velocity motors target zero velocity with their force capped
//!   at μ·m·g (and the yaw torque at μ·m·g·r̄, r̄ ≈ 0.383·edge the mean lever arm
//!   of a uniformly pressed square). The constraint solver therefore gives true
//!   static friction (a load pulled below the threshold does not creep) and
//!   kinetic friction above it. The linear axes are turned to the load's
//!   direction of motion each substep so the friction cone is round, not square.
//! * Cables: rope joints from each robot's centroid to its attachment point:
//!   no force while slack (shorter than the cable), inextensible when taut.
//!   Rope joints do not collide with anything, so cables pass over obstacles.
//! * Walls and obstacles: colliders of one fixed body.
//!
//! Any contact between two bodies is reported by [`Physics::step`] as a
//! [`Contact`] naming both bodies; the episode ends on it.

use rapier2d::prelude::*;
use towline_core::contact::Contact;
use towline_core::twist::Twist;

use super::geometry::{Pose2, Rect, Vec2};
use super::ids::RobotId;
use super::map::{Attachment, MapInstance};
use super::params::{ForceLimit, SimParams};
use super::randomize::{LoadDynamics, RobotDynamics};

/// Mean distance from the centre of a unit square to its points: the lever
/// arm of uniformly distributed Coulomb friction against yaw.
const SQUARE_MEAN_LEVER: f32 = 0.382_598;
/// Damping of the friction motors: stiff enough to stop the load in one step.
const FRICTION_MOTOR_DAMPING: f32 = 1.0e9;
/// Cables within this distance (m) of their length count as taut.
pub const TAUT_TOLERANCE: f32 = 0.01;

/// A displacement being applied to a robot by a push event.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Push {
    velocity: Vec2,
    remaining: f32,
}

/// One robot in the physics.
#[derive(Clone, Debug)]
pub struct RobotBody {
    /// Its id.
    pub id: RobotId,
    /// Where its cable meets the load.
    pub attachment: Attachment,
    /// Its randomized dynamics.
    pub dynamics: RobotDynamics,
    body: RigidBodyHandle,
    cable: ImpulseJointHandle,
    command: Twist,
    prev_error: [f32; 3],
    push: Option<Push>,
}

/// The physics of one episode.
pub struct Physics {
    world: PhysicsWorld,
    sim: SimParams,
    load: RigidBodyHandle,
    friction_joint: ImpulseJointHandle,
    robots: Vec<RobotBody>,
    obstacles: Vec<Rect>,
    walls: Vec<Rect>,
    next_id: u32,
    friction: f32,
    load_mass: f32,
}

impl Clone for Physics {
    /// Every set the step reads (bodies, colliders, joints, contacts,
    /// islands, the broad phase) and every robot's PD memory and push;
    /// the pipelines are fresh, as they hold only per-step workspace.
    fn clone(&self) -> Self {
        let w = &self.world;
        let world = PhysicsWorld {
            gravity: w.gravity,
            integration_parameters: w.integration_parameters,
            physics_pipeline: PhysicsPipeline::new(),
            collision_pipeline: CollisionPipeline::new(),
            islands: w.islands.clone(),
            broad_phase: w.broad_phase.clone(),
            narrow_phase: w.narrow_phase.clone(),
            bodies: w.bodies.clone(),
            colliders: w.colliders.clone(),
            impulse_joints: w.impulse_joints.clone(),
            multibody_joints: w.multibody_joints.clone(),
            soft_bodies: w.soft_bodies.clone(),
            ccd_solver: w.ccd_solver.clone(),
        };
        Self {
            world,
            sim: self.sim.clone(),
            load: self.load,
            friction_joint: self.friction_joint,
            robots: self.robots.clone(),
            obstacles: self.obstacles.clone(),
            walls: self.walls.clone(),
            next_id: self.next_id,
            friction: self.friction,
            load_mass: self.load_mass,
        }
    }
}

impl Physics {
    /// Builds the bodies, colliders and cables of `map`.
    pub fn new(map: &MapInstance, robots: &[RobotDynamics], load: LoadDynamics, sim: &SimParams) -> Self {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::ZERO;
        world.integration_parameters.dt = sim.physics_dt();
        // Without the position-only stabilization pass every correction of a
        // stretched cable goes through velocities, where the friction motors see
        // it: a load held by static friction then stays put (creep < 0.1 mm/s)
        // instead of being walked forward by the cable's position corrections.
        world.integration_parameters.num_internal_stabilization_iterations = 0;
        let fixed = world.insert_body(RigidBodyBuilder::fixed());
        for o in &map.obstacles {
            insert_box(&mut world, fixed, o.pose, o.length, o.width, 1.0, true);
        }
        for w in &map.walls {
            insert_box(&mut world, fixed, w.pose, w.length, w.width, 1.0, true);
        }
        let load_body = world.insert_body(
            RigidBodyBuilder::dynamic()
                .translation(map.load.position())
                .rotation(map.load.yaw)
                .can_sleep(false),
        );
        let s = sim.load_size;
        insert_box(
            &mut world,
            load_body,
            Pose2::default(),
            s,
            s,
            load.load_mass / (s * s),
            false,
        );
        let ground = world.insert_body(RigidBodyBuilder::fixed());
        let friction = GenericJointBuilder::new(JointAxesMask::empty())
            .local_frame1(Pose::from_translation(map.load.position()))
            .local_frame2(Pose::IDENTITY)
            .motor_model(JointAxis::LinX, MotorModel::ForceBased)
            .motor_model(JointAxis::LinY, MotorModel::ForceBased)
            .motor_model(JointAxis::AngX, MotorModel::ForceBased)
            .motor_velocity(JointAxis::LinX, 0.0, FRICTION_MOTOR_DAMPING)
            .motor_velocity(JointAxis::LinY, 0.0, FRICTION_MOTOR_DAMPING)
            .motor_velocity(JointAxis::AngX, 0.0, FRICTION_MOTOR_DAMPING)
            .contacts_enabled(false)
            .build();
        let friction_joint = world.insert_impulse_joint(ground, load_body, friction);
        let mut physics = Self {
            world,
            sim: sim.clone(),
            load: load_body,
            friction_joint,
            robots: Vec::with_capacity(robots.len()),
            obstacles: map.obstacles.clone(),
            walls: map.walls.clone(),
            next_id: 0,
            friction: load.friction,
            load_mass: load.load_mass,
        };
        physics.update_friction_limits();
        for ((pose, attachment), dynamics) in map.robots.iter().zip(&map.attachments).zip(robots) {
            physics.add_robot(*pose, *attachment, *dynamics);
        }
        physics
    }

    /// Adds a robot at `pose` with its cable to `attachment`; returns its new id.
    pub fn add_robot(&mut self, pose: Pose2, attachment: Attachment, dynamics: RobotDynamics) -> RobotId {
        let id = RobotId(self.next_id);
        self.next_id += 1;
        let body = self.world.insert_body(
            RigidBodyBuilder::dynamic()
                .translation(pose.position())
                .rotation(pose.yaw)
                .can_sleep(false),
        );
        let (l, w) = (self.sim.robot_length, self.sim.robot_width);
        insert_box(
            &mut self.world,
            body,
            Pose2::default(),
            l,
            w,
            self.sim.robot_mass / (l * w),
            false,
        );
        let rope = RopeJointBuilder::new(dynamics.cable_length)
            .local_anchor1(Vector::ZERO)
            .local_anchor2(attachment.local)
            .contacts_enabled(true)
            .build();
        let cable = self.world.insert_impulse_joint(body, self.load, rope);
        self.robots.push(RobotBody {
            id,
            attachment,
            dynamics,
            body,
            cable,
            command: Twist::default(),
            prev_error: [0.0; 3],
            push: None,
        });
        id
    }

    /// Removes a robot and its cable. Returns false for an unknown id.
    pub fn remove_robot(&mut self, id: RobotId) -> bool {
        let Some(k) = self.robots.iter().position(|r| r.id == id) else {
            return false;
        };
        let r = self.robots.remove(k);
        self.world.remove_impulse_joint(r.cable);
        self.world.remove_body(r.body);
        true
    }

    /// Adds `kg` to the load's mass (may be negative down to a small floor).
    pub fn add_load_mass(&mut self, kg: f32) {
        self.load_mass = (self.load_mass + kg).max(0.05);
        let base = self.sim.load_size * self.sim.load_size;
        let density = self.load_mass / base;
        let colliders: Vec<ColliderHandle> = self.world.bodies[self.load].colliders().to_vec();
        for c in colliders {
            if let Some(col) = self.world.colliders.get_mut(c) {
                col.set_density(density);
            }
        }
        self.update_friction_limits();
    }

    /// Starts displacing robot `id` by `displacement` (m, world frame) spread
    /// evenly over `duration` seconds, regardless of its own control.
    pub fn push(&mut self, id: RobotId, displacement: Vec2, duration: f32) -> bool {
        let Some(r) = self.robots.iter_mut().find(|r| r.id == id) else {
            return false;
        };
        let duration = duration.max(self.sim.physics_dt());
        r.push = Some(Push {
            velocity: displacement / duration,
            remaining: duration,
        });
        true
    }

    fn update_friction_limits(&mut self) {
        let normal = self.friction * self.load_mass * self.sim.gravity;
        let torque = normal * SQUARE_MEAN_LEVER * self.sim.load_size;
        if let Some(j) = self.world.impulse_joints.get_mut(self.friction_joint, false) {
            j.data
                .set_motor_max_force(JointAxis::LinX, normal)
                .set_motor_max_force(JointAxis::LinY, normal)
                .set_motor_max_force(JointAxis::AngX, torque);
        }
    }

    /// Sets the command each robot tracks until the next call; robots not
    /// listed keep a zero command.
    pub fn set_commands(&mut self, commands: &[(RobotId, Twist)]) {
        for r in &mut self.robots {
            r.command = Twist::for_robot(commands, r.id);
        }
    }

    /// Advances one control period (the configured substeps). Returns the
    /// first contact seen, after which the caller ends the episode; the
    /// substeps stop at the contact.
    pub fn step(&mut self) -> Option<Contact> {
        let dt = self.sim.physics_dt();
        for _ in 0..self.sim.substeps {
            self.apply_robot_control(dt);
            self.align_friction_frame();
            self.world.step();
            self.apply_pushes(dt);
            if let Some(c) = self.first_contact() {
                return Some(c);
            }
        }
        None
    }

    /// PD velocity tracking with limited force (`SimParams::force_limit`) and
    /// clipped torque, as impulses.
    fn apply_robot_control(&mut self, dt: f32) {
        let (max_f, body_f, max_t, limit) = (
            self.sim.robot_max_force,
            self.sim.robot_body_force,
            self.sim.robot_max_torque,
            self.sim.force_limit,
        );
        // Each robot's taut cable direction (attachment → robot), for the
        // traction limit.
        let cables: Vec<Option<(Vec2, f32)>> = match limit {
            ForceLimit::Traction => self.robots.iter().map(|r| self.taut_direction(r)).collect(),
            _ => vec![None; self.robots.len()],
        };
        for (r, cable) in self.robots.iter_mut().zip(cables) {
            let Some(rb) = self.world.bodies.get_mut(r.body) else {
                continue;
            };
            let yaw = rb.rotation().angle();
            let (s, c) = yaw.sin_cos();
            let want = Vec2::new(
                c * r.command.forward - s * r.command.lateral,
                s * r.command.forward + c * r.command.lateral,
            );
            let v = rb.linvel();
            let e = want - v;
            let ew = r.command.yaw_rate - rb.angvel();
            let de = Vec2::new(e.x - r.prev_error[0], e.y - r.prev_error[1]) / dt;
            let dew = (ew - r.prev_error[2]) / dt;
            r.prev_error = [e.x, e.y, ew];
            let d = r.dynamics;
            let force = limit.apply(
                (e * d.kp_linear + de * d.kd_linear) * rb.mass(),
                Vec2::new(c, s),
                cable,
                max_f,
                body_f,
            );
            let inertia = rb.mass_properties().local_mprops.principal_inertia();
            let torque = ((ew * d.kp_yaw + dew * d.kd_yaw) * inertia).clamp(-max_t, max_t);
            rb.apply_impulse(force * dt, true);
            rb.apply_torque_impulse(torque * dt, true);
        }
    }

    /// Keeps the friction joint's frame at the load, its x axis along the
    /// load's velocity, so the per-axis friction caps form a round cone.
    fn align_friction_frame(&mut self) {
        let rb = &self.world.bodies[self.load];
        let p = rb.translation();
        let v = rb.linvel();
        let Some(j) = self.world.impulse_joints.get_mut(self.friction_joint, false) else {
            return;
        };
        let angle = if v.length_squared() > 1e-8 {
            v.y.atan2(v.x)
        } else {
            j.data.local_frame1.rotation.angle()
        };
        j.data.set_local_frame1(Pose::new(p, angle));
    }

    fn apply_pushes(&mut self, dt: f32) {
        for r in &mut self.robots {
            let Some(push) = r.push.as_mut() else {
                continue;
            };
            let Some(rb) = self.world.bodies.get_mut(r.body) else {
                continue;
            };
            let step = dt.min(push.remaining);
            rb.set_translation(rb.translation() + push.velocity * step, true);
            push.remaining -= step;
            if push.remaining <= 0.0 {
                r.push = None;
            }
        }
    }

    fn first_contact(&self) -> Option<Contact> {
        let (l, w) = (self.sim.robot_length, self.sim.robot_width);
        let robots: Vec<(RobotId, Rect)> = self
            .robots
            .iter()
            .map(|r| (r.id, Rect::new(self.pose_of(r.body), l, w)))
            .collect();
        let s = self.sim.load_size;
        let load = Rect::new(self.pose_of(self.load), s, s);
        super::backend::first_contact(&robots, &load, &self.obstacles, &self.walls, self.sim.min_robot_gap)
    }

    /// The robots, in id order.
    pub fn robots(&self) -> &[RobotBody] {
        &self.robots
    }

    /// Pose of robot `id`, or `None` if unknown.
    pub fn robot_pose(&self, id: RobotId) -> Option<Pose2> {
        let r = self.robots.iter().find(|r| r.id == id)?;
        Some(self.pose_of(r.body))
    }

    /// Pose of each robot, in id order.
    pub fn robot_poses(&self) -> Vec<(RobotId, Pose2)> {
        self.robots.iter().map(|r| (r.id, self.pose_of(r.body))).collect()
    }

    /// Linear velocity (m/s, world) of robot `id`.
    pub fn robot_velocity(&self, id: RobotId) -> Option<Vec2> {
        let r = self.robots.iter().find(|r| r.id == id)?;
        Some(self.world.bodies[r.body].linvel())
    }

    /// The load's pose.
    pub fn load_pose(&self) -> Pose2 {
        self.pose_of(self.load)
    }

    /// The load's linear velocity (m/s, world).
    pub fn load_velocity(&self) -> Vec2 {
        self.world.bodies[self.load].linvel()
    }

    /// The load's current mass (kg).
    pub fn load_mass(&self) -> f32 {
        self.load_mass
    }

    /// The load–ground friction coefficient.
    pub fn friction(&self) -> f32 {
        self.friction
    }

    /// World position of robot `r`'s attachment point on the load.
    pub fn attachment_point(&self, r: &RobotBody) -> Vec2 {
        self.load_pose().transform_point(r.attachment.local)
    }

    /// Whether robot `r`'s cable is taut (stretched to its length, within
    /// [`TAUT_TOLERANCE`]).
    pub fn cable_taut(&self, r: &RobotBody) -> bool {
        let p = self.pose_of(r.body).position();
        (p - self.attachment_point(r)).length() >= r.dynamics.cable_length - TAUT_TOLERANCE
    }

    /// While robot `r`'s cable is taut: the unit vector from its attachment
    /// point to the robot, and the tension its swing about the attachment
    /// puts on the cable (m·v²/ℓ of its velocity across the cable relative to
    /// the attachment point, N); `None` while slack.
    fn taut_direction(&self, r: &RobotBody) -> Option<(Vec2, f32)> {
        let attachment = self.attachment_point(r);
        let d = self.pose_of(r.body).position() - attachment;
        let length = d.length();
        // Taut as `cable_taut` says, from the distance already at hand.
        if length < r.dynamics.cable_length - TAUT_TOLERANCE || length <= 0.0 {
            return None;
        }
        let u = d / length;
        let load = &self.world.bodies[self.load];
        let lever = attachment - load.translation();
        let attachment_velocity = load.linvel() + Vec2::new(-lever.y, lever.x) * load.angvel();
        let body = &self.world.bodies[r.body];
        let relative = body.linvel() - attachment_velocity;
        let across = relative - u * relative.dot(u);
        Some((u, body.mass() * across.length_squared() / length))
    }

    /// The next id a robot added to this episode would get.
    pub fn next_robot_id(&self) -> RobotId {
        RobotId(self.next_id)
    }

    fn pose_of(&self, h: RigidBodyHandle) -> Pose2 {
        let rb = &self.world.bodies[h];
        let p = rb.translation();
        Pose2::new(p.x, p.y, rb.rotation().angle())
    }
}

fn insert_box(
    world: &mut PhysicsWorld,
    body: RigidBodyHandle,
    local: Pose2,
    length: f32,
    width: f32,
    density: f32,
    fixed: bool,
) {
    let mut builder = ColliderBuilder::cuboid(0.5 * length, 0.5 * width)
        .position(Pose::new(local.position(), local.yaw))
        .friction(0.0)
        .restitution(0.0);
    if !fixed {
        builder = builder.density(density);
    }
    world.insert_collider(builder, Some(body));
}

impl super::backend::World for Physics {
    fn robots(&self) -> Vec<super::backend::WorldRobot> {
        self.robots
            .iter()
            .map(|r| super::backend::WorldRobot {
                id: r.id,
                attachment: r.attachment,
                dynamics: r.dynamics,
            })
            .collect()
    }

    fn robot_pose(&self, id: RobotId) -> Option<Pose2> {
        Physics::robot_pose(self, id)
    }

    fn robot_poses(&self) -> Vec<(RobotId, Pose2)> {
        Physics::robot_poses(self)
    }

    fn load_pose(&self) -> Pose2 {
        Physics::load_pose(self)
    }

    fn cable_taut(&self, id: RobotId) -> bool {
        self.robots
            .iter()
            .find(|r| r.id == id)
            .is_some_and(|r| Physics::cable_taut(self, r))
    }

    fn set_commands(&mut self, commands: &[(RobotId, Twist)]) {
        Physics::set_commands(self, commands)
    }

    fn step(&mut self) -> Result<Option<Contact>, super::backend::WorldFault> {
        Ok(Physics::step(self))
    }

    fn try_clone(&self) -> Option<Box<dyn super::backend::World>> {
        Some(Box::new(self.clone()))
    }

    fn friction(&self) -> f32 {
        self.friction
    }

    fn load_mass(&self) -> f32 {
        self.load_mass
    }

    fn push(&mut self, id: RobotId, displacement: Vec2, duration: f32) -> Result<(), super::events::EventError> {
        Physics::push(self, id, displacement, duration)
            .then_some(())
            .ok_or(super::events::EventError::UnknownRobot(id))
    }

    fn add_load_mass(&mut self, kg: f32) -> Result<(), super::events::EventError> {
        Physics::add_load_mass(self, kg);
        Ok(())
    }

    fn remove_robot(&mut self, id: RobotId) -> Result<(), super::events::EventError> {
        Physics::remove_robot(self, id)
            .then_some(())
            .ok_or(super::events::EventError::UnknownRobot(id))
    }

    fn add_robot(
        &mut self,
        pose: Pose2,
        attachment: Attachment,
        dynamics: RobotDynamics,
    ) -> Result<RobotId, super::events::EventError> {
        Ok(Physics::add_robot(self, pose, attachment, dynamics))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::map::attachment_layout;
    use crate::world::planner::Path;
    use crate::world::scenario::ArenaSpec;
    use towline_core::contact::BodyRef;

    /// A 20 x 20 m empty arena, load at (10, 10) facing +x, the given robots
    /// on the standard attachment layout.
    fn scene(robots: &[Pose2], load_mass: f32) -> Physics {
        scene_with(robots, attachment_layout(robots.len(), 0.5), load_mass)
    }

    fn scene_with(robots: &[Pose2], attachments: Vec<Attachment>, load_mass: f32) -> Physics {
        scene_full(robots, attachments, load_mass, vec![], vec![])
    }

    fn scene_full(
        robots: &[Pose2],
        attachments: Vec<Attachment>,
        load_mass: f32,
        obstacles: Vec<Rect>,
        walls: Vec<Rect>,
    ) -> Physics {
        let sim = SimParams::default();
        let map = MapInstance {
            arena: ArenaSpec {
                width: 20.0,
                height: 20.0,
            },
            obstacles,
            walls,
            load: Pose2::new(10.0, 10.0, 0.0),
            goal: Vec2::new(18.0, 10.0),
            robots: robots.to_vec(),
            attachments,
            path: Path::new(vec![Vec2::new(10.0, 10.0), Vec2::new(18.0, 10.0)]),
        };
        let dynamics = RobotDynamics {
            kp_linear: 5.5,
            kd_linear: 0.05,
            kp_yaw: 5.5,
            kd_yaw: 0.05,
            cable_length: 1.0,
        };
        let load = LoadDynamics {
            friction: 0.5,
            load_mass,
            obs_noise: 0.0,
        };
        Physics::new(&map, &vec![dynamics; robots.len()], load, &sim)
    }

    fn run(p: &mut Physics, steps: usize, twist: Twist) {
        let cmds: Vec<_> = p.robots().iter().map(|r| (r.id, twist)).collect();
        p.set_commands(&cmds);
        for _ in 0..steps {
            assert_eq!(p.step(), None, "unexpected contact");
        }
    }

    const FORWARD: Twist = Twist {
        forward: 0.6,
        lateral: 0.0,
        yaw_rate: 0.0,
    };

    /// `n` robots pulling forward (+x) together in a fan: cables to points
    /// spread along the load's front edge, each robot 0.999 m from its point
    /// (just taut) and facing along its cable, the robots 0.7 m apart sideways.
    fn pullers(n: usize) -> (Vec<Pose2>, Vec<Attachment>) {
        let attachments: Vec<Attachment> = (0..n)
            .map(|k| Attachment {
                local: Vec2::new(0.25, (k as f32 - (n as f32 - 1.0) / 2.0) * 0.15),
                edge_angle: 0.0,
            })
            .collect();
        let robots = (0..n)
            .map(|k| {
                let y = 10.0 + (k as f32 - (n as f32 - 1.0) / 2.0) * 0.7;
                let a = Vec2::new(10.0, 10.0) + attachments[k].local;
                let dy = y - a.y;
                let dx = (0.999f32 * 0.999 - dy * dy).sqrt();
                Pose2::new(a.x + dx, y, dy.atan2(dx))
            })
            .collect();
        (robots, attachments)
    }

    #[test]
    fn slack_cable_leaves_load_still_taut_cable_tows() {
        // Robot 0.5 m from its attachment (0.25 ahead of the load centre): slack.
        let mut p = scene(&[Pose2::new(10.75, 10.0, 0.0)], 1.0);
        // Circle slowly inside the cable length for 2 s.
        run(
            &mut p,
            20,
            Twist {
                forward: 0.1,
                lateral: 0.0,
                yaw_rate: 0.5,
            },
        );
        let r = &p.robots()[0];
        assert!(!p.cable_taut(r));
        let moved = (p.load_pose().position() - Vec2::new(10.0, 10.0)).length();
        assert_eq!(moved, 0.0, "slack cable moved the load by {moved} m");
        // Now walk away: the cable goes taut and the 1 kg load follows.
        run(&mut p, 80, FORWARD);
        assert!(p.cable_taut(&p.robots()[0]));
        let moved = p.load_pose().x - 10.0;
        assert!(moved > 1.0, "taut cable moved the load only {moved} m in 8 s");
    }

    #[test]
    fn one_robot_tows_1kg_but_not_4_6kg_three_robots_tow_4_6kg() {
        for (_, limit) in ForceLimit::ALL {
            tows_1kg_alone_and_4_6kg_with_three(limit);
        }
    }

    fn tows_1kg_alone_and_4_6kg_with_three(limit: ForceLimit) {
        let fan = |n: usize, mass: f32| {
            let (r, a) = pullers(n);
            let mut p = scene_with(&r, a, mass);
            p.sim.force_limit = limit;
            p
        };
        let mut light = fan(1, 1.0);
        run(&mut light, 100, FORWARD);
        let d_light = light.load_pose().x - 10.0;
        assert!(d_light > 2.0, "one robot moved 1 kg only {d_light} m in 10 s");

        // Below the friction threshold the load may give a little when the cable
        // snaps taut, then stays put: it is held, not creeping.
        for n in [1, 2] {
            let mut heavy = fan(n, 4.6);
            run(&mut heavy, 20, FORWARD);
            let settled = heavy.load_pose().position();
            run(&mut heavy, 80, FORWARD);
            let d = (heavy.load_pose().position() - settled).length();
            let total = (heavy.load_pose().position() - Vec2::new(10.0, 10.0)).length();
            assert!(d < 2e-3, "{limit:?}: {n} robot(s) kept moving 4.6 kg: {d} m in 8 s");
            assert!(total < 0.05, "{limit:?}: {n} robot(s) moved 4.6 kg by {total} m");
        }
        let mut three = fan(3, 4.6);
        run(&mut three, 100, FORWARD);
        let d3 = three.load_pose().x - 10.0;
        assert!(d3 > 0.5, "{limit:?}: three robots moved 4.6 kg only {d3} m in 10 s");
    }

    /// The farthest (m) `n` robots of a fan keep moving a load of `mass` kg
    /// by steady pulling: between 6 and 10 s with every cable taut
    /// throughout (a robot whose cable goes slack and snaps taut again
    /// yanks the load with its momentum, which is not a pull), over every
    /// start heading (12, each robot turned the same from its cable) and
    /// every steady command they can send together (forward and lateral at
    /// their limits and zero), under `limit`.
    fn worst_steady_drag(limit: ForceLimit, n: usize, mass: f32) -> f32 {
        let mut worst = 0.0f32;
        for k in 0..12 {
            let turn = k as f32 * std::f32::consts::TAU / 12.0;
            for forward in [-0.3, 0.0, 0.6] {
                for lateral in [-0.3, 0.0, 0.3] {
                    let (mut robots, a) = pullers(n);
                    for r in &mut robots {
                        r.yaw += turn;
                    }
                    let mut p = scene_with(&robots, a, mass);
                    p.sim.force_limit = limit;
                    let twist = Twist {
                        forward,
                        lateral,
                        yaw_rate: 0.0,
                    };
                    let cmds: Vec<_> = p.robots().iter().map(|r| (r.id, twist)).collect();
                    p.set_commands(&cmds);
                    let mut settled = None;
                    let mut steady = true;
                    for t in 0..100 {
                        if t == 60 {
                            settled = Some(p.load_pose().position());
                        }
                        if p.step().is_some() {
                            steady = false;
                            break;
                        }
                        steady &= t < 60 || p.robots().iter().all(|r| p.cable_taut(r));
                    }
                    if let (Some(s), true) = (settled, steady) {
                        worst = worst.max((p.load_pose().position() - s).length());
                    }
                }
            }
        }
        worst
    }

    #[test]
    fn under_traction_no_heading_and_no_command_keeps_pulling_harder_than_the_limit() {
        // 2.2 kg needs 10.8 N, over one robot's 10: one robot cannot keep
        // it moving and two cannot keep 4.6 kg (22.6 N) moving, whatever
        // their heading and command.
        // (Within 5 cm: swinging about its attachment a robot turns the
        // load a little, which moves its centre by a few centimetres.)
        let one = worst_steady_drag(ForceLimit::Traction, 1, 2.2);
        assert!(one < 0.05, "one robot kept moving 2.2 kg: {one} m in 4 s");
        let two = worst_steady_drag(ForceLimit::Traction, 2, 4.6);
        assert!(two < 0.05, "two robots kept moving 4.6 kg: {two} m in 4 s");
        // Per body axis a robot pulling along a diagonal of its own frame
        // gets up to √2 × the limit and keeps dragging the same 2.2 kg.
        let body_axes = worst_steady_drag(ForceLimit::BodyAxes, 1, 2.2);
        assert!(
            body_axes > 0.5,
            "per body axis one robot kept moving 2.2 kg only {body_axes} m in 4 s"
        );
    }

    #[test]
    fn under_traction_a_robot_tracks_its_command_faster_than_it_can_pull() {
        // Seconds for a robot on a slack cable to reach 0.5 m/s from rest.
        let rise = |limit: ForceLimit| {
            let mut p = scene(&[Pose2::new(10.6, 10.0, 0.0)], 1.0);
            p.sim.force_limit = limit;
            p.set_commands(&[(RobotId(0), FORWARD)]);
            (1..=20)
                .find(|_| {
                    assert_eq!(p.step(), None);
                    let v = p.robot_velocity(RobotId(0)).unwrap_or_default().length();
                    v >= 0.5
                })
                .map(|k| k as f32 * 0.1)
        };
        let (traction, body_axes) = (rise(ForceLimit::Traction), rise(ForceLimit::BodyAxes));
        assert!(traction.is_some_and(|t| t <= 0.4), "traction: {traction:?} s");
        assert!(body_axes.is_some_and(|t| t >= 0.6), "body axes: {body_axes:?} s");
    }

    /// How far (m) one robot drags a load of `mass` kg in 10 s on the
    /// command `twist`, its force limited as `limit` says.
    fn dragged(limit: ForceLimit, mass: f32, twist: Twist) -> f32 {
        let (r, a) = pullers(1);
        let mut p = scene_with(&r, a, mass);
        p.sim.force_limit = limit;
        run(&mut p, 100, twist);
        (p.load_pose().position() - Vec2::new(10.0, 10.0)).length()
    }

    #[test]
    fn a_sideways_command_takes_the_pull_only_under_the_norm_limit() {
        let sideways = Twist {
            lateral: 0.3,
            ..FORWARD
        };
        // Straight ahead along its cable the two limits are the same physics.
        for mass in [1.8, 2.0] {
            let (body, norm) = (
                dragged(ForceLimit::BodyAxes, mass, FORWARD),
                dragged(ForceLimit::Norm, mass, FORWARD),
            );
            assert!((body - norm).abs() < 1e-3, "{mass} kg: {body} against {norm} m");
        }
        // 1.8 kg (8.8 N of friction, 88 % of the limit) while also stepping
        // sideways: under the norm limit the sideways force is taken from
        // the pull; per body axis the pull keeps its 10 N.
        let (body, norm) = (
            dragged(ForceLimit::BodyAxes, 1.8, sideways),
            dragged(ForceLimit::Norm, 1.8, sideways),
        );
        assert!(body > 3.5 && norm < 1.5, "1.8 kg: {body} m per axis, {norm} m by norm");
        // 2 kg (98 % of the limit): pulling along a diagonal of its frame a
        // robot exceeds the limit per axis (up to √2 × 10 N), not by norm.
        let (body, norm) = (
            dragged(ForceLimit::BodyAxes, 2.0, sideways),
            dragged(ForceLimit::Norm, 2.0, sideways),
        );
        let straight = dragged(ForceLimit::BodyAxes, 2.0, FORWARD);
        assert!(
            body > 2.0 * straight && norm < 0.5,
            "2 kg: {body} m per axis, {norm} m by norm, {straight} m straight"
        );
    }

    #[test]
    fn contact_names_both_bodies() {
        // Two robots nose to tail 0.1 m apart, inside cable reach, driven into each other.
        let mut p = scene(&[Pose2::new(10.5, 10.9, 0.0), Pose2::new(9.8, 10.9, 0.0)], 1.0);
        let cmds = [
            (
                RobotId(0),
                Twist {
                    forward: -0.3,
                    lateral: 0.0,
                    yaw_rate: 0.0,
                },
            ),
            (
                RobotId(1),
                Twist {
                    forward: 0.3,
                    lateral: 0.0,
                    yaw_rate: 0.0,
                },
            ),
        ];
        p.set_commands(&cmds);
        let contact = (0..30).find_map(|_| p.step()).expect("robots must touch");
        assert_eq!(
            contact,
            Contact {
                a: BodyRef::Robot(RobotId(0)),
                b: BodyRef::Robot(RobotId(1))
            }
        );
    }

    /// Drives robot 0 with `twist` until a contact; fails after 10 s.
    fn first_contact_of(mut p: Physics, twist: Twist) -> Contact {
        p.set_commands(&[(RobotId(0), twist)]);
        (0..100).find_map(|_| p.step()).expect("no contact within 10 s")
    }

    fn unit_box(x: f32, y: f32) -> Rect {
        Rect::new(Pose2::new(x, y, 0.0), 1.0, 1.0)
    }

    #[test]
    fn robot_obstacle_and_robot_wall_contacts() {
        let robot = [Pose2::new(11.2, 10.0, 0.0)];
        let slow = Twist {
            forward: 0.3,
            lateral: 0.0,
            yaw_rate: 0.0,
        };
        let p = scene_full(
            &robot,
            attachment_layout(1, 0.5),
            1.0,
            vec![unit_box(12.2, 10.0)],
            vec![],
        );
        assert_eq!(
            first_contact_of(p, slow),
            Contact {
                a: BodyRef::Robot(RobotId(0)),
                b: BodyRef::Obstacle(0)
            }
        );
        let p = scene_full(
            &robot,
            attachment_layout(1, 0.5),
            1.0,
            vec![],
            vec![unit_box(12.2, 10.0)],
        );
        assert_eq!(
            first_contact_of(p, slow),
            Contact {
                a: BodyRef::Robot(RobotId(0)),
                b: BodyRef::Wall(0)
            }
        );
    }

    #[test]
    fn robot_load_contact() {
        // Facing the load, 0.45 m from its front face: drive into it.
        let p = scene(&[Pose2::new(11.0, 10.0, std::f32::consts::PI)], 1.0);
        let c = first_contact_of(
            p,
            Twist {
                forward: 0.3,
                lateral: 0.0,
                yaw_rate: 0.0,
            },
        );
        assert_eq!(
            c,
            Contact {
                a: BodyRef::Robot(RobotId(0)),
                b: BodyRef::Load
            }
        );
    }

    #[test]
    fn load_obstacle_and_load_wall_contacts() {
        // The robot tows along y = 10 (its body spans y 9.85..10.15); the box
        // spans y 10.2..11.2 from x = 11: only the load (y up to 10.25) hits it.
        let robot = [Pose2::new(11.2, 10.0, 0.0)];
        let block = Rect::new(Pose2::new(11.5, 10.7, 0.0), 1.0, 1.0);
        let p = scene_full(&robot, attachment_layout(1, 0.5), 1.0, vec![block], vec![]);
        assert_eq!(
            first_contact_of(p, FORWARD),
            Contact {
                a: BodyRef::Load,
                b: BodyRef::Obstacle(0)
            }
        );
        let p = scene_full(&robot, attachment_layout(1, 0.5), 1.0, vec![], vec![block]);
        assert_eq!(
            first_contact_of(p, FORWARD),
            Contact {
                a: BodyRef::Load,
                b: BodyRef::Wall(0)
            }
        );
    }

    #[test]
    fn a_robot_yanking_its_cable_moves_a_load_too_heavy_to_pull() {
        // 4 kg needs 19.6 N, twice one robot's pull under `traction`: held
        // when pulled steadily. Backing up for half a second slackens the
        // cable; pulling away again, the robot reaches speed on its body
        // force (24 N) and the cable snaps taut, handing the load part of
        // the robot's momentum. The force limits bound forces, not impulses.
        let moved = |yank: bool| {
            let (r, a) = pullers(1);
            let mut p = scene_with(&r, a, 4.0);
            p.sim.force_limit = ForceLimit::Traction;
            for t in 0..200 {
                let back = yank && (t / 5) % 2 == 1;
                let twist = if back {
                    Twist {
                        forward: -0.3,
                        ..FORWARD
                    }
                } else {
                    FORWARD
                };
                p.set_commands(&[(RobotId(0), twist)]);
                assert_eq!(p.step(), None, "unexpected contact");
            }
            (p.load_pose().position() - Vec2::new(10.0, 10.0)).length()
        };
        let (steady, yanked) = (moved(false), moved(true));
        assert!(steady < 0.05, "pulled steadily, 4 kg moved {steady} m in 20 s");
        assert!(yanked > 0.4, "yanked, 4 kg moved only {yanked} m in 20 s");
    }
}
