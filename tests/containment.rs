//! A panic inside one episode's step ends that episode with cause FAILED and
//! touches nothing else: the other episode on the same server runs on, the
//! server keeps answering, the failed episode's agents are told and exit.
//! Real gRPC over loopback, seat clients running the baseline.

use std::sync::Arc;
use std::time::Duration;

use tonic::Request;
use towline_agent::baseline::Baseline;
use towline_agent::seat_client::{run_seat, SeatConfig, SeatOutcome};
use towline_core::contact::Contact;
use towline_core::twist::Twist;
use towline_proto::v1 as pb;
use towline_server::grpc;
use towline_server::host::hosted::{ClockMode, EpisodeOptions};
use towline_server::host::registry::{CreatedEpisode, Host, Limits, ServerTokens};
use towline_server::world::backend::{World, WorldFault, WorldRobot};
use towline_server::world::events::EventError;
use towline_server::world::geometry::{Pose2, Vec2};
use towline_server::world::map::Attachment;
use towline_server::world::physics::Physics;
use towline_server::world::randomize::RobotDynamics;
use towline_server::world::scenario::Scenario;
use towline_server::world::{Episode, EpisodeConfig, RobotId};

/// The simulation, except that its `panic_at`-th step panics.
struct PanicsAtStep {
    inner: Physics,
    steps: u32,
    panic_at: u32,
}

impl World for PanicsAtStep {
    fn robots(&self) -> Vec<WorldRobot> {
        World::robots(&self.inner)
    }
    fn robot_pose(&self, id: RobotId) -> Option<Pose2> {
        self.inner.robot_pose(id)
    }
    fn load_pose(&self) -> Pose2 {
        World::load_pose(&self.inner)
    }
    fn cable_taut(&self, id: RobotId) -> bool {
        World::cable_taut(&self.inner, id)
    }
    fn set_commands(&mut self, commands: &[(RobotId, Twist)]) {
        World::set_commands(&mut self.inner, commands)
    }
    fn step(&mut self) -> Result<Option<Contact>, WorldFault> {
        self.steps += 1;
        if self.steps == self.panic_at {
            panic!("injected: step {} of this world panics", self.steps);
        }
        World::step(&mut self.inner)
    }
    fn friction(&self) -> f32 {
        World::friction(&self.inner)
    }
    fn load_mass(&self) -> f32 {
        World::load_mass(&self.inner)
    }
    fn push(&mut self, id: RobotId, displacement: Vec2, duration: f32) -> Result<(), EventError> {
        World::push(&mut self.inner, id, displacement, duration)
    }
    fn add_load_mass(&mut self, kg: f32) -> Result<(), EventError> {
        World::add_load_mass(&mut self.inner, kg)
    }
    fn remove_robot(&mut self, id: RobotId) -> Result<(), EventError> {
        World::remove_robot(&mut self.inner, id)
    }
    fn add_robot(
        &mut self,
        pose: Pose2,
        attachment: Attachment,
        dynamics: RobotDynamics,
    ) -> Result<RobotId, EventError> {
        World::add_robot(&mut self.inner, pose, attachment, dynamics)
    }
}

fn lockstep() -> EpisodeOptions {
    EpisodeOptions {
        clock: ClockMode::Lockstep,
        ..EpisodeOptions::default()
    }
}

fn agents(url: &str, created: &CreatedEpisode) -> Vec<tokio::task::JoinHandle<SeatOutcome>> {
    created
        .seats
        .iter()
        .map(|(_, token)| {
            let config = SeatConfig {
                server: url.to_string(),
                token: token.clone(),
                reconnect: false,
                give_up_after: Duration::from_secs(2),
                tls_ca: None,
            };
            tokio::spawn(async move {
                run_seat(&config, &mut Baseline::default())
                    .await
                    .expect("the seat ends with the episode's end, not an error")
            })
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_panic_in_one_episode_fails_it_and_leaves_the_other_running() {
    const PANIC_AT: u32 = 5;
    let tokens = ServerTokens::generate();
    let host = Arc::new(Host::new(tokens.clone(), Limits::default(), None));
    let (listener, addr) = grpc::bind("127.0.0.1:0".parse().unwrap()).await.unwrap();
    tokio::spawn(grpc::serve(Arc::clone(&host), listener, None, std::future::pending()));
    let url = format!("http://{addr}");

    let config = || EpisodeConfig::new(Scenario::named("narrow-gap").unwrap(), 2, 1);
    let sim = Episode::simulation(&config()).unwrap();
    let world = PanicsAtStep {
        inner: sim.physics,
        steps: 0,
        panic_at: PANIC_AT,
    };
    let faulty = Episode::with_world(config(), sim.map, Box::new(world), sim.load_dynamics).unwrap();
    let failing = host.host_episode(faulty, lockstep(), false).unwrap();
    let healthy = host.create_episode(config(), lockstep(), false).unwrap();
    let (failing_agents, healthy_agents) = (agents(&url, &failing), agents(&url, &healthy));

    for a in failing_agents {
        let outcome = tokio::time::timeout(Duration::from_secs(30), a).await.unwrap().unwrap();
        assert_eq!(outcome.end.cause, pb::EndCause::Failed as i32);
        // The start observation and one per tick before the panicking step;
        // the observation published with the end may be answered or not.
        let answered = outcome.steps;
        assert!(
            (u64::from(PANIC_AT)..=u64::from(PANIC_AT) + 1).contains(&answered),
            "{answered}"
        );
    }
    let mut healthy_steps = Vec::new();
    for a in healthy_agents {
        let outcome = tokio::time::timeout(Duration::from_secs(120), a)
            .await
            .unwrap()
            .unwrap();
        assert_ne!(outcome.end.cause, pb::EndCause::Failed as i32);
        healthy_steps.push(outcome.steps);
    }
    assert!(
        healthy_steps.iter().all(|&s| s > 10 * u64::from(PANIC_AT)),
        "{healthy_steps:?}"
    );

    // The server still answers, and says which episode failed and when.
    let channel = tonic::transport::Channel::from_shared(url)
        .unwrap()
        .connect()
        .await
        .unwrap();
    let bearer: tonic::metadata::MetadataValue<_> = format!("Bearer {}", tokens.operator).parse().unwrap();
    let mut control = pb::control_client::ControlClient::with_interceptor(channel, move |mut r: Request<()>| {
        r.metadata_mut().insert("authorization", bearer.clone());
        Ok(r)
    });
    let mut end_and_tick = Vec::new();
    for id in [failing.id, healthy.id] {
        let request = pb::GetEpisodeRequest {
            episode_id: id.to_string(),
        };
        let info = control
            .get_episode(request)
            .await
            .unwrap()
            .into_inner()
            .episode
            .unwrap();
        end_and_tick.push((info.end.unwrap().cause, info.tick));
    }
    assert_eq!(end_and_tick[0], (pb::EndCause::Failed as i32, u64::from(PANIC_AT)));
    assert_ne!(end_and_tick[1].0, pb::EndCause::Failed as i32);
    assert!(end_and_tick[1].1 > 10 * u64::from(PANIC_AT));
    let listed = control
        .list_episodes(pb::ListEpisodesRequest::default())
        .await
        .unwrap()
        .into_inner();
    assert_eq!(listed.episodes.len(), 2);
}
