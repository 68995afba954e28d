//! The agent's seat loop: connect to a towline server with one seat
//! credential, then observation → policy → command until the episode ends.
//!
//! The agent keeps its own recurrent state, also across reconnects. When a
//! connection drops (the server is unreachable or the stream breaks without
//! an end), it reconnects with exponential backoff if `reconnect` is set; a
//! refused credential is final.

use std::time::Duration;

use tokio_stream::wrappers::ReceiverStream;
use tonic::metadata::MetadataValue;
use tonic::transport::{Channel, Endpoint};
use tonic::{Code, Request};
use towline_core::seat_plane;
use towline_proto::v1 as pb;
use towline_proto::v1::seat_client::SeatClient;

use towline_core::policy::Policy;

/// How to reach the seat.
#[derive(Clone, Debug, PartialEq)]
pub struct SeatConfig {
    /// Server URL, e.g. `http://127.0.0.1:50051`.
    pub server: String,
    /// The seat credential.
    pub token: String,
    /// Reconnect after a dropped connection.
    pub reconnect: bool,
    /// Give up after this long without a connection (s).
    pub give_up_after: Duration,
    /// PEM certificate of the authority to trust for an `https://` server.
    pub tls_ca: Option<Vec<u8>>,
}

/// How a seat's run ended.
#[derive(Clone, Debug, PartialEq)]
pub struct SeatOutcome {
    /// The end the server reported.
    pub end: pb::EpisodeEnd,
    /// Observations answered.
    pub steps: u64,
    /// Connections made.
    pub connections: u32,
}

/// The seat loop failed.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// The server URL is not usable.
    #[error("--server: {0}")]
    BadUrl(String),
    /// The server refused the stream.
    #[error("the server refused the seat: {0}")]
    Refused(tonic::Status),
    /// No connection within the give-up time.
    #[error("no connection to {server} for {secs:.1} s: {last}")]
    Unreachable {
        /// The URL.
        server: String,
        /// Seconds tried.
        secs: f32,
        /// The last error.
        last: String,
    },
    /// The server sent something malformed.
    #[error("bad message from the server: {0}")]
    Protocol(String),
}

enum Attempt {
    Ended(pb::EpisodeEnd),
    Dropped(String),
}

/// Runs the seat with `policy` until the episode ends.
pub async fn run_seat(config: &SeatConfig, policy: &mut dyn Policy) -> Result<SeatOutcome, AgentError> {
    let mut endpoint = Endpoint::from_shared(config.server.clone()).map_err(|e| AgentError::BadUrl(e.to_string()))?;
    if let Some(ca) = &config.tls_ca {
        let tls = tonic::transport::ClientTlsConfig::new().ca_certificate(tonic::transport::Certificate::from_pem(ca));
        endpoint = endpoint
            .tls_config(tls)
            .map_err(|e| AgentError::BadUrl(e.to_string()))?;
    }
    let auth: MetadataValue<_> = format!("Bearer {}", config.token)
        .parse()
        .map_err(|_| AgentError::BadUrl("the seat token is not valid metadata".into()))?;
    let mut hidden = policy.initial_hidden();
    let (mut steps, mut connections) = (0u64, 0u32);
    let mut backoff = Duration::from_millis(50);
    // When the seat last lost (or has not yet had) a connection.
    let mut down_since = tokio::time::Instant::now();
    loop {
        let attempt = match endpoint.connect().await {
            Ok(channel) => {
                connections += 1;
                backoff = Duration::from_millis(50);
                let a = drive(channel, auth.clone(), policy, &mut hidden, &mut steps).await?;
                down_since = tokio::time::Instant::now();
                a
            }
            Err(e) => Attempt::Dropped(e.to_string()),
        };
        let why = match attempt {
            Attempt::Ended(end) => {
                return Ok(SeatOutcome {
                    end,
                    steps,
                    connections,
                })
            }
            Attempt::Dropped(why) => why,
        };
        let down = down_since.elapsed();
        if !config.reconnect || down > config.give_up_after {
            return Err(AgentError::Unreachable {
                server: config.server.clone(),
                secs: down.as_secs_f32(),
                last: why,
            });
        }
        tokio::time::sleep(backoff).await;
        backoff = (backoff * 2).min(Duration::from_secs(2));
    }
}

/// Opens the seat stream of the credential `auth` (`Bearer TOKEN`) on
/// `channel`: the sender of its commands and the stream of its updates.
pub async fn open_seat(
    channel: Channel,
    auth: MetadataValue<tonic::metadata::Ascii>,
) -> Result<
    (
        tokio::sync::mpsc::Sender<pb::SeatCommand>,
        tonic::Streaming<pb::SeatUpdate>,
    ),
    tonic::Status,
> {
    let (tx, rx) = tokio::sync::mpsc::channel::<pb::SeatCommand>(4);
    let mut req = Request::new(ReceiverStream::new(rx));
    req.metadata_mut().insert("authorization", auth);
    Ok((tx, SeatClient::new(channel).drive(req).await?.into_inner()))
}

async fn drive(
    channel: Channel,
    auth: MetadataValue<tonic::metadata::Ascii>,
    policy: &mut dyn Policy,
    hidden: &mut Vec<f32>,
    steps: &mut u64,
) -> Result<Attempt, AgentError> {
    let (tx, mut inbound) = match open_seat(channel, auth).await {
        Ok(opened) => opened,
        Err(s) if s.code() == Code::Unavailable || s.code() == Code::Unknown => {
            return Ok(Attempt::Dropped(s.to_string()))
        }
        Err(s) => return Err(AgentError::Refused(s)),
    };
    loop {
        let msg = match inbound.message().await {
            Ok(Some(m)) => m,
            Ok(None) => return Ok(Attempt::Dropped("the stream ended without an end".into())),
            Err(s) if matches!(s.code(), Code::Unavailable | Code::Unknown | Code::Cancelled) => {
                return Ok(Attempt::Dropped(s.to_string()))
            }
            Err(s) => return Err(AgentError::Refused(s)),
        };
        match msg.update {
            Some(pb::seat_update::Update::Observation(o)) => {
                let obs = seat_plane::observation_from(&o).map_err(AgentError::Protocol)?;
                let out = policy.act(&obs, hidden);
                *hidden = out.hidden;
                *steps += 1;
                let cmd = pb::SeatCommand {
                    tick: o.tick,
                    twist: Some(seat_plane::twist(&out.command)),
                };
                // A closed outbound side means the server is ending the
                // call: keep reading, its end (if any) is still on the way.
                let _ = tx.send(cmd).await;
            }
            Some(pb::seat_update::Update::End(e)) => return Ok(Attempt::Ended(e)),
            None => return Err(AgentError::Protocol("an update with nothing in it".into())),
        }
    }
}
