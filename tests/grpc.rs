//! gRPC clients for the tests: the real wire, real sockets.

use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;
use tonic::{Request, Status};
use towline_proto::v1 as pb;
use towline_proto::v1::control_client::ControlClient;
use towline_proto::v1::seat_client::SeatClient;
use towline_proto::v1::training_client::TrainingClient;

pub use towline_proto::auth::Bearer;

/// The interceptor that sends `token` (None: no credential).
pub fn bearer(token: Option<&str>) -> Bearer {
    token.map_or_else(Bearer::none, |t| Bearer::new(t).expect("metadata"))
}

/// A plaintext channel to `url`.
pub async fn channel(url: &str) -> Channel {
    Channel::from_shared(url.to_string())
        .expect("url")
        .connect()
        .await
        .expect("connect")
}

/// A control-plane client with `token` (None: no credential).
pub async fn control(url: &str, token: Option<&str>) -> ControlClient<InterceptedService<Channel, Bearer>> {
    ControlClient::with_interceptor(channel(url).await, bearer(token))
}

/// A seat-plane client with `token`.
pub async fn seat(url: &str, token: Option<&str>) -> SeatClient<InterceptedService<Channel, Bearer>> {
    SeatClient::with_interceptor(channel(url).await, bearer(token))
}

/// A training-plane client with `token`.
pub async fn training(url: &str, token: Option<&str>) -> TrainingClient<InterceptedService<Channel, Bearer>> {
    TrainingClient::with_interceptor(channel(url).await, bearer(token))
}

/// A create request for `robots` robots of `scenario`.
pub fn create(scenario: &str, robots: u32, seed: u64, clock: pb::ClockMode) -> pb::CreateEpisodeRequest {
    pb::CreateEpisodeRequest {
        scenario: Some(pb::create_episode_request::Scenario::ScenarioName(scenario.into())),
        robots,
        seed,
        clock: clock as i32,
        ..Default::default()
    }
}

/// Opens a seat stream; returns the command sender and the update stream.
pub async fn open_seat(
    url: &str,
    token: &str,
    robot_header: Option<&str>,
) -> Result<
    (
        tokio::sync::mpsc::Sender<pb::SeatCommand>,
        tonic::Streaming<pb::SeatUpdate>,
    ),
    Status,
> {
    let (tx, rx) = tokio::sync::mpsc::channel(8);
    let mut req = Request::new(tokio_stream::wrappers::ReceiverStream::new(rx));
    if let Some(r) = robot_header {
        req.metadata_mut()
            .insert("x-towline-robot-id", r.parse().expect("metadata"));
    }
    let stream = seat(url, Some(token)).await.drive(req).await?.into_inner();
    Ok((tx, stream))
}

/// The watch stream of `episode_id` through `control`.
pub async fn watch(
    control: &mut ControlClient<InterceptedService<Channel, Bearer>>,
    episode_id: &str,
) -> tonic::Streaming<pb::WatchFrame> {
    control
        .watch(pb::WatchRequest {
            episode_id: episode_id.to_string(),
        })
        .await
        .expect("watch")
        .into_inner()
}

/// Reads `watch` to its final frame and returns it.
pub async fn final_frame(watch: &mut tonic::Streaming<pb::WatchFrame>) -> pb::WatchFrame {
    let mut last = None;
    while let Some(f) = watch.message().await.expect("frame") {
        let done = f.end.is_some();
        last = Some(f);
        if done {
            break;
        }
    }
    last.expect("frames")
}
