//! The gRPC services of `towline.v1` over the host: thin handlers that
//! decode, validate, call [`crate::host`] and map errors to statuses.
//! Credentials are checked once, in [`auth`]; handlers read the
//! [`Principal`](crate::host::credentials::Principal) from the request.

pub mod auth;
pub mod control;
pub mod convert;
pub mod grid_runs;
pub mod limiter;
pub mod seat;
pub mod spec;
pub mod training;

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use tonic::service::interceptor::InterceptedService;
use tonic::transport::Server;
use towline_proto::v1::control_server::ControlServer;
use towline_proto::v1::seat_server::SeatServer;
use towline_proto::v1::spec_server::SpecServer;
use towline_proto::v1::training_server::TrainingServer;

use crate::host::registry::Host;
use crate::host::HostError;

/// HTTP/2 flow-control window per stream (bytes); clients should use it too.
pub const WINDOW_BYTES: u32 = 8 << 20;

/// Largest HTTP/2 frame either side accepts (bytes); a batched response in
/// default 16 KiB frames costs ~20 frames' worth of wake-ups.
pub const MAX_FRAME_BYTES: u32 = 1 << 20;

/// A client endpoint for bulk traffic (the training plane): the server's
/// flow-control windows and frame size, and TCP_NODELAY.
pub fn bulk_endpoint(url: String) -> Result<tonic::transport::Endpoint, tonic::transport::Error> {
    Ok(tonic::transport::Endpoint::from_shared(url)?
        .initial_stream_window_size(WINDOW_BYTES)
        .initial_connection_window_size(2 * WINDOW_BYTES)
        .max_frame_size(MAX_FRAME_BYTES)
        .tcp_nodelay(true))
}

/// Maps a host error to its gRPC status (one place sets every code).
pub fn to_status(e: HostError) -> tonic::Status {
    use tonic::Status;
    match e {
        HostError::InvalidArgument { field, problem } => {
            Status::invalid_argument(bounded(format!("{field}: {problem}")))
        }
        HostError::NotFound(m) => Status::not_found(bounded(m)),
        HostError::PermissionDenied(m) => Status::permission_denied(bounded(m)),
        HostError::Unauthenticated(m) => Status::unauthenticated(bounded(m)),
        HostError::AlreadyConnected(m) => Status::already_exists(bounded(m)),
        HostError::ResourceExhausted(m) => Status::resource_exhausted(bounded(m)),
        HostError::FailedPrecondition(m) => Status::failed_precondition(bounded(m)),
        HostError::Internal(m) => Status::internal(bounded(m)),
    }
}

/// Longest status message sent (bytes). Messages travel in an HTTP/2
/// header: one that echoes a huge bad input would exceed the client's
/// header-list limit and reach it as a protocol error instead of the status.
pub const MAX_STATUS_MESSAGE: usize = 1024;

/// `msg`, cut to [`MAX_STATUS_MESSAGE`] bytes at a character boundary.
pub fn bounded(msg: String) -> String {
    if msg.len() <= MAX_STATUS_MESSAGE {
        return msg;
    }
    let mut end = MAX_STATUS_MESSAGE - 40;
    while !msg.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}… ({} bytes in all)", &msg[..end], msg.len())
}

/// Serves every plane, health and reflection (v1 and v1alpha) on `listener` until `shutdown`
/// resolves; then every episode is closed (seats get their end, watchers
/// the final frame) before the server stops.
/// With `tls`, only TLS connections are accepted.
pub async fn serve(
    host: Arc<Host>,
    listener: tokio::net::TcpListener,
    tls: Option<tonic::transport::ServerTlsConfig>,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<(), tonic::transport::Error> {
    let max = host.limits().max_message_bytes;
    let control = ControlServer::new(control::ControlService::new(Arc::clone(&host)))
        .max_decoding_message_size(max)
        .max_encoding_message_size(max);
    let seat = SeatServer::new(seat::SeatService::new(Arc::clone(&host)))
        .max_decoding_message_size(max)
        .max_encoding_message_size(max);
    let training = TrainingServer::new(training::TrainingService::new(Arc::clone(&host)))
        .max_decoding_message_size(max)
        .max_encoding_message_size(max);
    let spec = SpecServer::new(spec::SpecService::new(Arc::clone(&host)));
    let (health, health_service) = tonic_health::server::health_reporter();
    health.set_serving::<ControlServer<control::ControlService>>().await;
    health.set_serving::<SeatServer<seat::SeatService>>().await;
    health.set_serving::<TrainingServer<training::TrainingService>>().await;
    // Reflection in both versions: grpcurl speaks v1, many clients (Python's
    // grpcio-reflection among them) still v1alpha.
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(towline_proto::v1::FILE_DESCRIPTOR_SET)
    };
    let reflection = reflection()
        .build_v1()
        .and_then(|v1| Ok((v1, reflection().build_v1alpha()?)));
    let closing = Arc::clone(&host);
    let shutdown = async move {
        shutdown.await;
        closing.close_all();
        // Let the clocks send the final updates before connections close.
        tokio::time::sleep(Duration::from_millis(300)).await;
    };
    // With our own listener, socket options are ours to set: without
    // TCP_NODELAY a large response waits ~40 ms for a delayed ACK.
    let incoming = tokio_stream::StreamExt::map(tokio_stream::wrappers::TcpListenerStream::new(listener), |conn| {
        conn.and_then(|s| {
            s.set_nodelay(true)?;
            Ok(s)
        })
    });
    // Batched training responses are hundreds of KB: wide flow-control
    // windows keep them from stalling on loopback.
    let base = Server::builder()
        .initial_stream_window_size(Some(WINDOW_BYTES))
        .initial_connection_window_size(Some(2 * WINDOW_BYTES))
        .max_frame_size(Some(MAX_FRAME_BYTES))
        .http2_adaptive_window(Some(true));
    let mut builder = match tls {
        Some(tls) => base.tls_config(tls)?,
        None => base,
    };
    let limiter = Arc::new(limiter::FailureLimiter::new(
        host.limits().max_bad_credentials,
        std::time::Duration::from_secs(10),
        std::time::Duration::from_secs(10),
    ));
    let router = builder
        .add_service(InterceptedService::new(
            control,
            auth::plane(Arc::clone(&host), auth::Plane::Control, Arc::clone(&limiter)),
        ))
        .add_service(InterceptedService::new(
            seat,
            auth::plane(Arc::clone(&host), auth::Plane::Seat, Arc::clone(&limiter)),
        ))
        .add_service(InterceptedService::new(
            training,
            auth::plane(Arc::clone(&host), auth::Plane::Training, Arc::clone(&limiter)),
        ))
        .add_service(InterceptedService::new(
            spec,
            auth::plane(Arc::clone(&host), auth::Plane::Spec, Arc::clone(&limiter)),
        ))
        .add_service(health_service);
    let router = match reflection {
        Ok((v1, v1alpha)) => router.add_service(v1).add_service(v1alpha),
        Err(e) => {
            eprintln!("towline: reflection disabled: {e}");
            router
        }
    };
    router.serve_with_incoming_shutdown(incoming, shutdown).await
}

/// Binds `addr` (port 0 picks a free one) and returns the listener and the
/// address actually bound.
pub async fn bind(addr: SocketAddr) -> std::io::Result<(tokio::net::TcpListener, SocketAddr)> {
    let l = tokio::net::TcpListener::bind(addr).await?;
    let a = l.local_addr()?;
    Ok((l, a))
}
