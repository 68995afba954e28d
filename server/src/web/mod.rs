//! The web viewer: an HTTP listener beside the gRPC one that serves one
//! page (plain HTML, CSS and an ES module, embedded in the binary) and the
//! JSON it draws. Frames reach the browser as server-sent events on a
//! `fetch` stream (docs/protocol.md, "Web viewer", says why).
//!
//! Every `/api` route needs `Authorization: Bearer <token>` with the
//! operator's or the viewer's token; a viewer watches and never changes
//! anything, and nothing here changes anything whoever asks.

pub mod view;

use std::convert::Infallible;
use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::sse::{Event, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Serialize;

use crate::host::credentials::Principal;
use crate::host::registry::Host;
use crate::host::{BatchId, EpisodeId, HostError};
use crate::world::RobotId;
use view::{Scene, ViewFrame, ViewGrids, ViewReplay};

const INDEX_HTML: &str = include_str!("assets/index.html");
const APP_JS: &str = include_str!("assets/app.js");
const STYLE_CSS: &str = include_str!("assets/style.css");

/// Largest replay file the page may upload (bytes).
pub const MAX_REPLAY_BYTES: usize = 64 << 20;

/// An `/api` failure: its status and a message naming what went wrong.
#[derive(Debug)]
pub struct ApiError {
    status: StatusCode,
    message: String,
}

impl ApiError {
    fn new(status: StatusCode, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
        }
    }
}

impl From<HostError> for ApiError {
    fn from(e: HostError) -> Self {
        let status = match &e {
            HostError::InvalidArgument { .. } => StatusCode::BAD_REQUEST,
            HostError::NotFound(_) => StatusCode::NOT_FOUND,
            HostError::PermissionDenied(_) => StatusCode::FORBIDDEN,
            HostError::Unauthenticated(_) => StatusCode::UNAUTHORIZED,
            _ => StatusCode::INTERNAL_SERVER_ERROR,
        };
        let message = match e {
            HostError::InvalidArgument { field, problem } => format!("{field}: {problem}"),
            other => other.to_string(),
        };
        Self::new(status, message)
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.status, Json(serde_json::json!({ "error": self.message }))).into_response()
    }
}

/// Checks the request's bearer token: the operator's or the viewer's.
fn authorize(host: &Host, headers: &HeaderMap) -> Result<(), ApiError> {
    let unauthorized = |m: &str| ApiError::new(StatusCode::UNAUTHORIZED, m);
    let value = headers
        .get(header::AUTHORIZATION)
        .ok_or_else(|| unauthorized("authorization: missing (Bearer <operator or viewer token>)"))?;
    let token = value
        .to_str()
        .ok()
        .and_then(|v| v.strip_prefix("Bearer "))
        .ok_or_else(|| unauthorized("authorization: must be `Bearer <token>`"))?;
    match host.authenticate(token) {
        Ok(Principal::Operator | Principal::Viewer) => Ok(()),
        Ok(_) => Err(ApiError::new(
            StatusCode::FORBIDDEN,
            "authorization: only the operator's or the viewer's token opens the viewer",
        )),
        Err(_) => Err(unauthorized("authorization: unknown or expired token")),
    }
}

/// One live episode in the list.
#[derive(Serialize)]
struct ListedEpisode {
    id: String,
    scenario: String,
    clock: &'static str,
    robots: usize,
    connected: usize,
    tick: u64,
    time: f32,
    end: Option<String>,
}

/// One training batch in the list.
#[derive(Serialize)]
struct ListedBatch {
    id: String,
    episodes: usize,
    robots: usize,
}

/// What the server hosts now.
#[derive(Serialize)]
struct Listing {
    episodes: Vec<ListedEpisode>,
    batches: Vec<ListedBatch>,
}

async fn list(State(host): State<Arc<Host>>, headers: HeaderMap) -> Result<Json<Listing>, ApiError> {
    authorize(&host, &headers)?;
    let mut episodes: Vec<ListedEpisode> = host
        .episodes()
        .iter()
        .map(|e| {
            let info = e.info();
            ListedEpisode {
                id: info.id.to_string(),
                scenario: info.scenario,
                clock: match info.clock {
                    crate::host::hosted::ClockMode::Lockstep => "lockstep",
                    crate::host::hosted::ClockMode::RealTime => "real_time",
                },
                robots: info.robots.len(),
                connected: info.connected.len(),
                tick: info.tick,
                time: info.time,
                end: info.end.as_ref().map(view::host_end_text),
            }
        })
        .collect();
    episodes.sort_by(|a, b| a.id.cmp(&b.id));
    let mut batches = Vec::new();
    for (id, batch) in host.batches() {
        let b = batch.lock().await;
        batches.push(ListedBatch {
            id: id.to_string(),
            episodes: b.sim.episodes.len(),
            robots: b.robots(),
        });
    }
    Ok(Json(Listing { episodes, batches }))
}

fn episode_id(s: &str) -> Result<EpisodeId, ApiError> {
    s.parse::<EpisodeId>().map_err(ApiError::from)
}

async fn scene(
    State(host): State<Arc<Host>>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> Result<Json<Scene>, ApiError> {
    authorize(&host, &headers)?;
    let e = host.episode(episode_id(&id)?)?;
    Ok(Json(Scene::new(&e.map(), &e.config().sim)))
}

/// Real-time ticks whose frames a watcher's stream sends in one write: the
/// write, not the frame, is what a watcher costs, and the page spaces the
/// frames out again by their time (at 10 Hz a frame waits up to 200 ms).
const FRAMES_PER_WRITE: u32 = 2;

/// The episode's frames as server-sent events (`event: frame`, JSON data),
/// every frame in order, taken every [`FRAMES_PER_WRITE`] real-time control
/// periods on the clock all watchers share
/// ([`HostedEpisode::watch_paced`](crate::host::hosted::HostedEpisode::watch_paced)):
/// the frames of every watched episode go out in one burst, and no tick
/// wakes a watcher.
async fn frames(
    State(host): State<Arc<Host>>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> Result<Sse<impl tokio_stream::Stream<Item = Result<Event, Infallible>>>, ApiError> {
    authorize(&host, &headers)?;
    let e = host.episode(episode_id(&id)?)?;
    let period = e.options.control_period * FRAMES_PER_WRITE;
    let frames = tokio_stream::StreamExt::map(e.watch_paced(period), |f| {
        // Serialized whole first: axum's `json_data` scans every small
        // write of the serializer for line breaks, several times slower.
        let json = serde_json::to_string(&ViewFrame::from_frame(&f)).unwrap_or_else(|_| "{}".into());
        Ok(Event::default().event("frame").data(json))
    });
    Ok(Sse::new(frames))
}

async fn grids(
    State(host): State<Arc<Host>>,
    headers: HeaderMap,
    Path((id, robot)): Path<(String, u32)>,
) -> Result<Json<ViewGrids>, ApiError> {
    authorize(&host, &headers)?;
    let e = host.episode(episode_id(&id)?)?;
    let o = e
        .observation(RobotId(robot))
        .ok_or_else(|| ApiError::new(StatusCode::NOT_FOUND, format!("robot: {robot} is not in {id}")))?;
    Ok(Json(ViewGrids::new(&o)))
}

/// One episode of a training batch, as it stands now.
#[derive(Serialize)]
struct BatchEpisode {
    batch: String,
    episode: usize,
    seed: u64,
    scene: Scene,
    frame: ViewFrame,
}

async fn batch_episode(
    State(host): State<Arc<Host>>,
    headers: HeaderMap,
    Path((id, k)): Path<(String, usize)>,
) -> Result<Json<BatchEpisode>, ApiError> {
    authorize(&host, &headers)?;
    let batch_id: BatchId = id.parse()?;
    let batch = host.batch(batch_id)?;
    let b = batch.lock().await;
    let e = b.sim.episodes.get(k).ok_or_else(|| {
        ApiError::new(
            StatusCode::NOT_FOUND,
            format!("episode: {k} is not in {id} ({} episodes)", b.sim.episodes.len()),
        )
    })?;
    Ok(Json(BatchEpisode {
        batch: id,
        episode: k,
        seed: b.seeds[k],
        scene: Scene::new(e.map(), &e.config().sim),
        frame: ViewFrame::from_episode(e),
    }))
}

/// The replay file the server recorded for episode `id` (JSON lines, as
/// written), once the episode has ended and the file is complete.
async fn recorded(
    State(host): State<Arc<Host>>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    authorize(&host, &headers)?;
    let e = host.episode(episode_id(&id)?)?;
    let not_yet = || {
        ApiError::new(
            StatusCode::NOT_FOUND,
            format!("replay: {id} was not recorded or has not ended"),
        )
    };
    let path = e.options.record.clone().ok_or_else(not_yet)?;
    let text = tokio::fs::read_to_string(&path).await.map_err(|_| not_yet())?;
    Ok(([(header::CONTENT_TYPE, "application/x-ndjson")], text).into_response())
}

/// A replay file (JSON lines) uploaded by the page, read into its scene and
/// frames; nothing is stored.
async fn replay(State(host): State<Arc<Host>>, headers: HeaderMap, body: Bytes) -> Result<Json<ViewReplay>, ApiError> {
    authorize(&host, &headers)?;
    let text =
        std::str::from_utf8(&body).map_err(|_| ApiError::new(StatusCode::BAD_REQUEST, "replay: not UTF-8 text"))?;
    let parsed = tokio::task::spawn_blocking({
        let text = text.to_string();
        move || {
            let r = crate::host::replay::parse(&text, "replay").map_err(|e| e.to_string())?;
            ViewReplay::new(&r).map_err(|e| format!("replay: {e}"))
        }
    })
    .await
    .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?;
    parsed.map(Json).map_err(|m| ApiError::new(StatusCode::BAD_REQUEST, m))
}

fn asset(content_type: &'static str, body: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, content_type),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
        .into_response()
}

/// The viewer's routes over `host`.
pub fn router(host: Arc<Host>) -> Router {
    Router::new()
        .route("/", get(|| async { asset("text/html; charset=utf-8", INDEX_HTML) }))
        .route(
            "/app.js",
            get(|| async { asset("text/javascript; charset=utf-8", APP_JS) }),
        )
        .route(
            "/style.css",
            get(|| async { asset("text/css; charset=utf-8", STYLE_CSS) }),
        )
        .route("/api/episodes", get(list))
        .route("/api/episodes/{id}/scene", get(scene))
        .route("/api/episodes/{id}/frames", get(frames))
        .route("/api/episodes/{id}/robots/{robot}/grids", get(grids))
        .route("/api/batches/{id}/episodes/{k}", get(batch_episode))
        .route("/api/episodes/{id}/replay", get(recorded))
        .route("/api/replay", post(replay))
        .layer(axum::extract::DefaultBodyLimit::max(MAX_REPLAY_BYTES))
        .with_state(host)
}

/// The name of the viewer's thread.
pub const THREAD_NAME: &str = "towline-web";

/// Runs `serve` on `listener` on a thread of its own ([`THREAD_NAME`], a
/// current-thread runtime) until the returned future is dropped or `serve`
/// fails: page loads and watchers never take a worker from the episodes'
/// clocks. Dropping the future ends the thread and every connection on it.
async fn on_own_thread<F, Fut>(listener: tokio::net::TcpListener, serve: F) -> std::io::Result<()>
where
    F: FnOnce(tokio::net::TcpListener) -> Fut + Send + 'static,
    Fut: std::future::Future<Output = std::io::Result<()>>,
{
    let listener = listener.into_std()?;
    let (done_tx, done_rx) = tokio::sync::oneshot::channel();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    std::thread::Builder::new().name(THREAD_NAME.into()).spawn(move || {
        let run = || -> std::io::Result<()> {
            let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
            rt.block_on(async move {
                let listener = tokio::net::TcpListener::from_std(listener)?;
                tokio::select! {
                    served = serve(listener) => served,
                    // The sender dropped: the caller stopped serving.
                    _ = stop_rx => Ok(()),
                }
            })
        };
        let _ = done_tx.send(run());
    })?;
    let _stop_on_drop = stop_tx;
    done_rx.await.unwrap_or(Ok(()))
}

/// Serves the viewer over plain HTTP on `listener`, on the viewer's own
/// thread, until the task is dropped (with the server: nothing here holds
/// state worth a graceful end).
pub async fn serve(host: Arc<Host>, listener: tokio::net::TcpListener) -> std::io::Result<()> {
    on_own_thread(listener, move |listener| async move {
        axum::serve(listener, router(host)).await
    })
    .await
}

/// The TLS configuration of a certificate chain and its private key (PEM),
/// for [`serve_tls`]; the error names what could not be read.
pub fn tls_config(cert_pem: &[u8], key_pem: &[u8]) -> Result<Arc<tokio_rustls::rustls::ServerConfig>, String> {
    use tokio_rustls::rustls;
    use tokio_rustls::rustls::pki_types::pem::PemObject;
    use tokio_rustls::rustls::pki_types::{CertificateDer, PrivateKeyDer};
    let certs = CertificateDer::pem_slice_iter(cert_pem)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| format!("--tls-cert: {e}"))?;
    let key = PrivateKeyDer::from_pem_slice(key_pem).map_err(|e| format!("--tls-key: {e}"))?;
    // The process-default provider, as the gRPC listener's TLS uses it.
    let config = rustls::ServerConfig::builder()
        .with_no_client_auth()
        .with_single_cert(certs, key)
        .map_err(|e| format!("--tls-cert/--tls-key: {e}"))?;
    Ok(Arc::new(config))
}

/// Serves the viewer over HTTPS on `listener` (the gRPC server's own
/// certificate), on the viewer's own thread, until the task is dropped; a
/// connection whose handshake fails is dropped alone.
pub async fn serve_tls(
    host: Arc<Host>,
    listener: tokio::net::TcpListener,
    config: Arc<tokio_rustls::rustls::ServerConfig>,
) -> std::io::Result<()> {
    on_own_thread(listener, move |listener| async move {
        let acceptor = tokio_rustls::TlsAcceptor::from(config);
        let app = router(host);
        loop {
            let (tcp, _) = listener.accept().await?;
            let (acceptor, app) = (acceptor.clone(), app.clone());
            tokio::spawn(async move {
                let Ok(stream) = acceptor.accept(tcp).await else {
                    return;
                };
                let service = hyper_util::service::TowerToHyperService::new(app);
                let _ = hyper::server::conn::http1::Builder::new()
                    .serve_connection(hyper_util::rt::TokioIo::new(stream), service)
                    .await;
            });
        }
    })
    .await
}
