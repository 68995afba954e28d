//! The centralized planner driving an episode over the seat plane: one
//! client holds every seat token, receives every robot's observation and
//! sends every robot's command (not decentralized: the paper's comparison).
//!
//! The planner rolls out on copies of the world, which a gRPC client does not
//! have, so it keeps a mirror: the same episode built from the same config
//! and stepped with the same commands. In lockstep the server's episode
//! steps exactly as the mirror does; every observation that arrives is
//! checked against the mirror's, and a difference stops the run naming the
//! robot and tick.

use anyhow::{bail, Context, Result};
use tonic::metadata::MetadataValue;
use tonic::transport::Channel;
use towline_agent::seat_client::open_seat;
use towline_proto::v1 as pb;
use towline_server::grpc::convert;
use towline_server::world::{Command, Episode, EpisodeConfig, RobotId};
use towline_trainer::centralized::{Mppi, MppiConfig};

/// One robot's open seat stream.
struct Seat {
    robot: RobotId,
    outbound: tokio::sync::mpsc::Sender<pb::SeatCommand>,
    inbound: tonic::Streaming<pb::SeatUpdate>,
}

/// Opens every seat of `seats` on `channel` and drives the episode of
/// `config` (a lockstep episode with no events) to its end with the planner;
/// the replanning steps it took.
pub async fn drive(
    channel: Channel,
    seats: Vec<pb::SeatCredential>,
    config: EpisodeConfig,
    mppi: MppiConfig,
) -> Result<u64> {
    let mut open = Vec::with_capacity(seats.len());
    for s in &seats {
        let auth: MetadataValue<_> = format!("Bearer {}", s.token)
            .parse()
            .context("a seat token is not valid metadata")?;
        let (tx, inbound) = open_seat(channel.clone(), auth)
            .await
            .map_err(|status| anyhow::anyhow!("opening robot {}'s seat: {}", s.robot_id, status.message()))?;
        open.push(Seat {
            robot: RobotId(s.robot_id),
            outbound: tx,
            inbound,
        });
    }
    let seed = config.seed;
    let mut mirror = Episode::new(config)?;
    let mut planner = Mppi::new(mppi, seed).map_err(|e| anyhow::anyhow!("the planner's config: {e}"))?;
    let mut steps = 0;
    loop {
        // Every seat's next update: the observation of this tick, or the end.
        let mut tick = None;
        for seat in &mut open {
            let update = seat
                .inbound
                .message()
                .await
                .map_err(|status| anyhow::anyhow!("robot {}'s seat: {}", seat.robot, status.message()))?
                .with_context(|| format!("robot {}'s seat closed without an end", seat.robot))?;
            match update.update {
                Some(pb::seat_update::Update::Observation(o)) => {
                    let got =
                        convert::observation_from(&o).map_err(|e| anyhow::anyhow!("robot {}: {e}", seat.robot))?;
                    let want = mirror.observations().iter().find(|w| w.robot == seat.robot);
                    if want != Some(&got) {
                        bail!(
                            "robot {} at tick {}: the server's observation differs from the planner's mirror (the episode is not the one the planner models)",
                            seat.robot,
                            o.tick
                        );
                    }
                    tick = Some(o.tick);
                }
                Some(pb::seat_update::Update::End(_)) => return Ok(steps),
                None => bail!("robot {}'s seat sent an empty update", seat.robot),
            }
        }
        let tick = tick.context("the episode has no robots")?;
        if mirror.end().is_some() {
            continue; // the final tick's observations; the end follows
        }
        // Plan on the mirror (the rollouts use every core), then send.
        let (commands, back) = tokio::task::spawn_blocking(move || {
            let commands = planner.plan(&mirror);
            (commands, (planner, mirror))
        })
        .await?;
        (planner, mirror) = back;
        let commands: Vec<Command> = commands?;
        for seat in &open {
            let twist = commands
                .iter()
                .find(|c| c.robot == seat.robot)
                .map(|c| c.twist)
                .unwrap_or_default();
            let cmd = pb::SeatCommand {
                tick,
                twist: Some(convert::twist(&twist)),
            };
            seat.outbound
                .send(cmd)
                .await
                .map_err(|_| anyhow::anyhow!("robot {}'s seat closed", seat.robot))?;
        }
        mirror.step(&commands)?;
        steps += 1;
    }
}
