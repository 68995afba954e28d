//! The seat plane: one bidirectional stream per robot seat.
//!
//! The token says which seat; an optional `x-towline-robot-id` metadata
//! value must agree with it (asking for another robot is PERMISSION_DENIED).
//! The server sends the current observation at once and each new one after
//! every tick; each command names the observation tick it answers. A command
//! with a non-finite value ends the stream with INVALID_ARGUMENT naming the
//! field; the robot then stops and the episode goes on. When the stream
//! ends, for whatever reason, the seat is disconnected and its robot stops.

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
            SeatUpdate::End(e) => Update::End(convert::end(e)),
        }),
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
        let hosted = self.host.episode(seat.episode).map_err(to_status)?;
        let mut updates = hosted.connect(seat.robot).map_err(to_status)?;
        let mut inbound = req.into_inner();
        let (tx, out) = tokio::sync::mpsc::channel(4);
        tokio::spawn(async move {
            let mut send_current = true;
            loop {
                if send_current {
                    let current = updates.borrow_and_update().clone();
                    if let Some(u) = current {
                        let end = matches!(u, SeatUpdate::End(_));
                        if tx.send(Ok(update(&u))).await.is_err() || end {
                            break;
                        }
                    }
                }
                tokio::select! {
                    changed = updates.changed() => {
                        if changed.is_err() {
                            // The seat is gone (its robot was removed): its last
                            // word is the end it left behind, if not yet sent.
                            let last = updates.borrow().clone();
                            if let Some(u @ SeatUpdate::End(_)) = last {
                                let _ = tx.send(Ok(update(&u))).await;
                            }
                            break;
                        }
                        send_current = true;
                    }
                    msg = inbound.next() => {
                        send_current = false;
                        match msg {
                            Some(Ok(cmd)) => {
                                let twist = convert::twist_from(cmd.twist.as_ref());
                                if let Err(e) = hosted.command(seat.robot, cmd.tick, twist) {
                                    // A command racing the seat's end (its robot was
                                    // just removed, or the episode ended): the end
                                    // is the answer, not an error.
                                    let last = updates.borrow().clone();
                                    let reply = match last {
                                        Some(u @ SeatUpdate::End(_)) => Ok(update(&u)),
                                        _ => Err(to_status(e)),
                                    };
                                    let _ = tx.send(reply).await;
                                    break;
                                }
                            }
                            // The agent closed its side or the connection broke.
                            Some(Err(_)) | None => break,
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
