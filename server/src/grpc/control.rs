//! The control plane: episodes' lifecycle, events and watching.

use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use tokio_stream::Stream;
use tonic::{Request, Response, Status};
use towline_proto::v1 as pb;
use towline_proto::v1::control_server::Control;

use super::{auth, convert, to_status};
use crate::host::hosted::{ClockMode, EpisodeOptions};
use crate::host::registry::Host;
use crate::host::EpisodeId;
use crate::world::events::Event;
use crate::world::RobotId;

/// The control service.
pub struct ControlService {
    host: Arc<Host>,
}

impl ControlService {
    /// Over `host`.
    pub fn new(host: Arc<Host>) -> Self {
        Self { host }
    }
}

fn episode_id(s: &str) -> Result<EpisodeId, Status> {
    s.parse().map_err(to_status)
}

/// Checks an optional duration field: 0 means `default`; else within range.
fn seconds(field: &str, v: f32, default: f32, lo: f32, hi: f32) -> Result<Duration, Status> {
    let v = if v == 0.0 { default } else { v };
    if !v.is_finite() || v < lo || v > hi {
        return Err(Status::invalid_argument(format!(
            "{field}: {v} is outside [{lo}, {hi}]"
        )));
    }
    Ok(Duration::from_secs_f32(v))
}

type WatchStream = Pin<Box<dyn Stream<Item = Result<pb::WatchFrame, Status>> + Send>>;

#[tonic::async_trait]
impl Control for ControlService {
    async fn create_episode(
        &self,
        req: Request<pb::CreateEpisodeRequest>,
    ) -> Result<Response<pb::CreateEpisodeResponse>, Status> {
        auth::require_operator(&req)?;
        let r = req.into_inner();
        let config = convert::episode_config(convert::EpisodeRequest::from(&r))?;
        let clock = match pb::ClockMode::try_from(r.clock) {
            Ok(pb::ClockMode::RealTime) => ClockMode::RealTime,
            Ok(_) => ClockMode::Lockstep,
            Err(_) => {
                return Err(Status::invalid_argument(format!(
                    "clock: {} is not a ClockMode",
                    r.clock
                )))
            }
        };
        let rate = if r.control_rate_hz == 0.0 {
            10.0
        } else {
            r.control_rate_hz
        };
        if !rate.is_finite() || !(1.0..=50.0).contains(&rate) {
            return Err(Status::invalid_argument(format!(
                "control_rate_hz: {rate} is outside [1, 50]"
            )));
        }
        let options = EpisodeOptions {
            clock,
            control_period: Duration::from_secs_f32(1.0 / rate),
            watchdog: seconds("watchdog_s", r.watchdog_s, 0.3, 0.01, 10.0)?,
            lockstep_deadline: seconds("lockstep_deadline_s", r.lockstep_deadline_s, 2.0, 0.01, 60.0)?,
            record: None,
        };
        // Map generation takes milliseconds: off the runtime's workers, so
        // other episodes' ticks stay on time.
        let host = Arc::clone(&self.host);
        let created = tokio::task::spawn_blocking(move || host.create_episode(config, options, r.record))
            .await
            .map_err(|e| Status::internal(format!("creating the episode failed: {e}")))?
            .map_err(to_status)?;
        Ok(Response::new(pb::CreateEpisodeResponse {
            episode_id: created.id.to_string(),
            seats: created
                .seats
                .into_iter()
                .map(|(robot, token)| pb::SeatCredential {
                    robot_id: robot.0,
                    token,
                })
                .collect(),
            replay_path: created.replay.map(|p| p.display().to_string()).unwrap_or_default(),
        }))
    }

    async fn get_episode(
        &self,
        req: Request<pb::GetEpisodeRequest>,
    ) -> Result<Response<pb::GetEpisodeResponse>, Status> {
        let id = episode_id(&req.get_ref().episode_id)?;
        let e = self.host.episode(id).map_err(to_status)?;
        Ok(Response::new(pb::GetEpisodeResponse {
            episode: Some(convert::info(&e.info())),
        }))
    }

    async fn list_episodes(
        &self,
        _req: Request<pb::ListEpisodesRequest>,
    ) -> Result<Response<pb::ListEpisodesResponse>, Status> {
        let episodes = self.host.episodes().iter().map(|e| convert::info(&e.info())).collect();
        Ok(Response::new(pb::ListEpisodesResponse { episodes }))
    }

    async fn close_episode(
        &self,
        req: Request<pb::CloseEpisodeRequest>,
    ) -> Result<Response<pb::CloseEpisodeResponse>, Status> {
        auth::require_operator(&req)?;
        let id = episode_id(&req.get_ref().episode_id)?;
        let e = self.host.close_episode(id).map_err(to_status)?;
        Ok(Response::new(pb::CloseEpisodeResponse {
            metrics: Some(convert::metrics(&e.info().metrics)),
        }))
    }

    async fn inject_event(
        &self,
        req: Request<pb::InjectEventRequest>,
    ) -> Result<Response<pb::InjectEventResponse>, Status> {
        auth::require_operator(&req)?;
        let r = req.into_inner();
        let id = episode_id(&r.episode_id)?;
        use pb::inject_event_request::Event as E;
        let event = match r.event {
            Some(E::Push(p)) => Event::Push {
                robot: RobotId(p.robot_id),
                dx: p.dx,
                dy: p.dy,
                duration: p.duration_s,
            },
            Some(E::AddLoadMass(m)) => Event::AddLoadMass { kg: m.kg },
            Some(E::RemoveRobot(r)) => Event::RemoveRobot {
                robot: RobotId(r.robot_id),
            },
            Some(E::AddRobot(_)) => Event::AddRobot,
            None => {
                return Err(Status::invalid_argument(
                    "event: set one of push, add_load_mass, remove_robot, add_robot",
                ))
            }
        };
        let e = self.host.episode(id).map_err(to_status)?;
        let added = e.inject(event).map_err(to_status)?;
        if let Event::RemoveRobot { robot } = event {
            // Its seat token is revoked like a closed episode's.
            self.host.remove_seat(id, robot);
        }
        let added_seat = added.map(|(robot, token)| {
            self.host.add_seat(id, robot, token.clone());
            pb::SeatCredential {
                robot_id: robot.0,
                token,
            }
        });
        Ok(Response::new(pb::InjectEventResponse { added_seat }))
    }

    type WatchStream = WatchStream;

    async fn watch(&self, req: Request<pb::WatchRequest>) -> Result<Response<Self::WatchStream>, Status> {
        let id = episode_id(&req.get_ref().episode_id)?;
        let e = self.host.episode(id).map_err(to_status)?;
        Ok(Response::new(Box::pin(tokio_stream::StreamExt::map(e.watch(), |f| {
            Ok(convert::frame(&f))
        }))))
    }
}
