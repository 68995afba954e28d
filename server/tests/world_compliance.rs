//! The World compliance suite (`towline_server::world::compliance`) against
//! every world this project has: the simulation, and the motion-capture
//! world driven by the fake robots over real zenoh on loopback. A world that
//! ignores its commands fails it, by name.

use std::sync::Arc;
use std::time::Duration;

use towline_core::contact::Contact;
use towline_core::twist::Twist;
use towline_server::mocap::config::RealConfig;
use towline_server::mocap::link::MocapLink;
use towline_server::world::backend::{World, WorldFault, WorldRobot};
use towline_server::world::compliance;
use towline_server::world::events::EventError;
use towline_server::world::geometry::{Pose2, Vec2};
use towline_server::world::ids::RobotId;
use towline_server::world::map::Attachment;
use towline_server::world::physics::Physics;
use towline_server::world::randomize::RobotDynamics;
use towline_server::world::scenario::Scenario;
use towline_server::world::{Episode, EpisodeConfig};

fn simulation(scenario: &str, robots: usize, seed: u64) -> Physics {
    let config = EpisodeConfig::new(Scenario::named(scenario).expect("scenario"), robots, seed);
    Episode::simulation(&config).expect("simulation").physics
}

#[test]
fn the_simulation_passes_on_open_and_narrow_gap_maps() {
    for (scenario, robots, seed) in [("open", 1, 1), ("open", 4, 2), ("narrow-gap", 4, 1), ("random", 3, 7)] {
        let mut world = simulation(scenario, robots, seed);
        compliance::check(&mut world, &mut || {}).unwrap_or_else(|e| panic!("{scenario}, {robots} robots: {e}"));
    }
}

/// A world whose robots ignore every command: the simulation underneath,
/// commands dropped.
struct Deaf(Box<dyn World>);

impl World for Deaf {
    fn robots(&self) -> Vec<WorldRobot> {
        self.0.robots()
    }
    fn robot_pose(&self, id: RobotId) -> Option<Pose2> {
        self.0.robot_pose(id)
    }
    fn load_pose(&self) -> Pose2 {
        self.0.load_pose()
    }
    fn cable_taut(&self, id: RobotId) -> bool {
        self.0.cable_taut(id)
    }
    fn set_commands(&mut self, _: &[(RobotId, Twist)]) {
        self.0.set_commands(&[]);
    }
    fn step(&mut self) -> Result<Option<Contact>, WorldFault> {
        self.0.step()
    }
    fn friction(&self) -> f32 {
        self.0.friction()
    }
    fn load_mass(&self) -> f32 {
        self.0.load_mass()
    }
    fn push(&mut self, id: RobotId, d: Vec2, s: f32) -> Result<(), EventError> {
        self.0.push(id, d, s)
    }
    fn add_load_mass(&mut self, kg: f32) -> Result<(), EventError> {
        self.0.add_load_mass(kg)
    }
    fn remove_robot(&mut self, id: RobotId) -> Result<(), EventError> {
        self.0.remove_robot(id)
    }
    fn add_robot(&mut self, pose: Pose2, a: Attachment, d: RobotDynamics) -> Result<RobotId, EventError> {
        self.0.add_robot(pose, a, d)
    }
}

#[test]
fn a_world_that_ignores_its_commands_fails_the_yaw_check() {
    let mut world = Deaf(Box::new(simulation("open", 2, 1)));
    let e = compliance::check(&mut world, &mut || {}).expect_err("a deaf world must fail");
    assert!(e.starts_with("a yaw command: robot 0 turned 0.000 rad"), "{e}");
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_motion_capture_world_with_fake_robots_passes() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/real-narrow-gap.json");
    let mut config = RealConfig::load(std::path::Path::new(path)).expect("config");
    config.zenoh.listen = vec![format!("tcp/127.0.0.1:{}", free_port())];
    let config = Arc::new(config);
    let mut keys = vec![config.load_pose_key()];
    keys.extend((0..config.robots.len()).map(|k| config.robot_pose_key(k)));
    let link = MocapLink::open(&config.zenoh, &keys, &config.frame)
        .await
        .expect("zenoh link");
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let fake = tokio::spawn(towline_server::mocap::fake::run(config.clone(), async move {
        let _ = stopped.await;
    }));
    // The fake robots connect and start publishing.
    let mut tracked = false;
    for _ in 0..100 {
        if keys.iter().all(|k| link.pose(k).is_some()) {
            tracked = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(tracked, "the fake robots' poses never arrived");
    let (_, _, mut world, _) = towline_server::mocap::world::world(link, config).expect("mocap world");
    let period = Duration::from_millis(100);
    let outcome = tokio::task::block_in_place(|| compliance::check(&mut world, &mut || std::thread::sleep(period)));
    let _ = stop.send(());
    let stats = fake.await.expect("fake robots task").expect("fake robots");
    outcome.unwrap_or_else(|e| panic!("motion-capture world: {e}"));
    assert!(stats.commands > 100, "the fake robots got {} commands", stats.commands);
    assert_eq!(stats.bad_commands, 0);
}
