//! The seat plane: one bidirectional stream per robot seat.
//!
//! The token says which seat; optional `x-towline-robot-id` and
//! `x-towline-episode-id` metadata values must agree with it (asking for
//! another robot or episode is PERMISSION_DENIED). A seat that leaves an
//! observation unanswered for the server's idle timeout is closed with
//! DEADLINE_EXCEEDED.
//! The server sends the current observation at once and each new one after
//! every tick; each command names the observation tick it answers. A command
//! with a non-finite value ends the stream with INVALID_ARGUMENT naming the
//! field; the robot then stops and the episode goes on. When the stream
//! ends, for whatever reason, the seat is disconnected and its robot stops.
//! When the episode ends, every seat gets the final tick's observation (if
//! it has not already) and then the `end`, whatever the timing.

use std::pin::Pin;
use std::sync::Arc;

use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};
use towline_proto::v1 as pb;
use towline_proto::v1::seat_server::Seat;

use super::{auth, convert, to_status};
use crate::host::credentials::Principal;
use crate::host::hosted::SeatUpdate;
use crate::host::registry::Host;

/// The seat service.
pub struct SeatService {
    host: Arc<Host>,
}

impl SeatService {
    /// Over `host`.
    pub fn new(host: Arc<Host>) -> Self {
        Self { host }
    }
}

type DriveStream = Pin<Box<dyn Stream<Item = Result<pb::SeatUpdate, Status>> + Send>>;

fn update(u: &SeatUpdate) -> pb::SeatUpdate {
    use pb::seat_update::Update;
    pb::SeatUpdate {
        update: Some(match u {
            SeatUpdate::Observation {
                tick,
                time,
                observation,
            } => Update::Observation(convert::observation(observation, *tick, *time)),
            SeatUpdate::End { end, .. } => Update::End(convert::end(end)),
        }),
    }
}

/// The final tick's observation an end carries, unless the seat already
/// sent the observation of that tick (`sent_tick`).
fn unsent_final_observation(end: &SeatUpdate, sent_tick: Option<u64>) -> Option<pb::SeatUpdate> {
    match end {
        SeatUpdate::End {
            final_observation: Some(last),
            ..
        } => match **last {
            SeatUpdate::Observation { tick, .. } if sent_tick != Some(tick) => Some(update(last)),
            _ => None,
        },
        _ => None,
    }
}

#[tonic::async_trait]
impl Seat for SeatService {
    type DriveStream = DriveStream;

    async fn drive(&self, req: Request<Streaming<pb::SeatCommand>>) -> Result<Response<Self::DriveStream>, Status> {
        let Principal::Seat(seat) = auth::principal(&req)? else {
            return Err(Status::permission_denied("only a seat credential opens a seat"));
        };
        if let Some(asked) = req.metadata().get("x-towline-robot-id") {
            let asked = asked.to_str().unwrap_or("?");
            if asked != seat.robot.0.to_string() {
                return Err(Status::permission_denied(format!(
                    "x-towline-robot-id: this credential opens only robot {}'s seat, not {asked}",
                    seat.robot.0
                )));
            }
        }
        if let Some(asked) = req.metadata().get("x-towline-episode-id") {
            let asked = asked.to_str().unwrap_or("?");
            if asked != seat.episode.to_string() {
                return Err(Status::permission_denied(format!(
                    "x-towline-episode-id: this credential opens a seat of {}, not of {asked}",
                    seat.episode
                )));
            }
        }
        let hosted = self.host.episode(seat.episode).map_err(to_status)?;
        let mut updates = hosted.connect(seat.robot).map_err(to_status)?;
        let mut inbound = req.into_inner();
        let (tx, out) = tokio::sync::mpsc::channel(4);
        let idle = self.host.limits().seat_idle_timeout;
        tokio::spawn(async move {
            let mut send_current = true;
            // The tick of the last observation sent.
            let mut sent_tick: Option<u64> = None;
            // Since when an observation has waited for a command.
            let mut unanswered: Option<tokio::time::Instant> = None;
            loop {
                if send_current {
                    let current = updates.borrow_and_update().clone();
                    if let Some(u) = current {
                        let end = matches!(u, SeatUpdate::End { .. });
                        if end {
                            if let Some(last) = unsent_final_observation(&u, sent_tick) {
                                let _ = tx.send(Ok(last)).await;
                            }
                        }
                        if tx.send(Ok(update(&u))).await.is_err() || end {
                            break;
                        }
                        if let SeatUpdate::Observation { tick, .. } = u {
                            sent_tick = Some(tick);
                        }
                        unanswered.get_or_insert_with(tokio::time::Instant::now);
                    }
                }
                let silent_until = unanswered.map(|t| t + idle);
                tokio::select! {
                    _ = async { tokio::time::sleep_until(silent_until.unwrap_or_else(tokio::time::Instant::now)).await }, if silent_until.is_some() => {
                        let _ = tx
                            .send(Err(Status::deadline_exceeded(format!(
                                "seat: no command for {:.1} s after an observation; the stream is closed and the robot stops",
                                idle.as_secs_f32()
                            ))))
                            .await;
                        break;
                    }
                    changed = updates.changed() => {
                        if changed.is_err() {
                            // The seat is gone (its robot was removed): its last
                            // word is the end it left behind, if not yet sent.
                            let last = updates.borrow().clone();
                            if let Some(u @ SeatUpdate::End { .. }) = last {
                                let _ = tx.send(Ok(update(&u))).await;
                            }
                            break;
                        }
                        send_current = true;
                    }
                    msg = inbound.next() => {
                        send_current = false;
                        unanswered = None;
                        match msg {
                            Some(Ok(cmd)) => {
                                let twist = convert::twist_from(cmd.twist.as_ref());
                                if let Err(e) = hosted.command(seat.robot, cmd.tick, twist) {
                                    // A command racing the seat's end (its robot was
                                    // just removed, or the episode ended): the end
                                    // is the answer, not an error.
                                    let last = updates.borrow().clone();
                                    let reply = match last {
                                        Some(u @ SeatUpdate::End { .. }) => {
                                            if let Some(o) = unsent_final_observation(&u, sent_tick) {
                                                let _ = tx.send(Ok(o)).await;
                                            }
                                            Ok(update(&u))
                                        }
                                        _ => Err(to_status(e)),
                                    };
                                    let _ = tx.send(reply).await;
                                    break;
                                }
                            }
                            // A message that does not decode (INVALID_ARGUMENT)
                            // or is too large (OUT_OF_RANGE) ends the stream
                            // with that status; the robot stops.
                            Some(Err(status)) => {
                                let _ = tx.send(Err(status)).await;
                                break;
                            }
                            // The agent closed its side.
                            None => break,
                        }
                    }
                    _ = tx.closed() => break,
                }
            }
            hosted.disconnect(seat.robot);
        });
        Ok(Response::new(Box::pin(tokio_stream::wrappers::ReceiverStream::new(
            out,
        ))))
    }
}
