//! A server on loopback inside this process (what `demo`, `eval
//! --decentralized` and `robustness` start), and episodes run by one
//! `towline agent` OS process per robot against it.

use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use towline_core::policy::ActionSampler;
use towline_server::grpc;
use towline_server::host::hosted::EpisodeInfo;
use towline_server::host::registry::{CreatedEpisode, Host, Limits, ServerTokens};

use super::Sampling;

/// A gRPC server on an ephemeral loopback port, stopped on [`Embedded::stop`].
pub struct Embedded {
    /// The host it serves.
    pub host: Arc<Host>,
    /// Where it listens.
    pub addr: SocketAddr,
    /// Its credentials.
    pub tokens: ServerTokens,
    stop: tokio::sync::oneshot::Sender<()>,
    task: tokio::task::JoinHandle<Result<(), tonic::transport::Error>>,
    viewer: Option<tokio::task::JoinHandle<std::io::Result<()>>>,
}

impl Embedded {
    /// Starts the server (fresh credentials, default limits), recording
    /// replays into `record_dir` when given.
    pub async fn start(record_dir: Option<std::path::PathBuf>) -> Result<Self> {
        let tokens = ServerTokens::generate();
        let host = Arc::new(Host::new(tokens.clone(), Limits::default(), record_dir));
        let (listener, addr) = grpc::bind("127.0.0.1:0".parse()?).await?;
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(grpc::serve(host.clone(), listener, None, async {
            let _ = stopped.await;
        }));
        Ok(Self {
            host,
            addr,
            tokens,
            stop,
            task,
            viewer: None,
        })
    }

    /// Also serves the web viewer on `addr`, or on a free loopback port
    /// when `addr` is taken; the address it listens on.
    pub async fn serve_viewer(&mut self, addr: SocketAddr) -> Result<SocketAddr> {
        let listener = match tokio::net::TcpListener::bind(addr).await {
            Ok(l) => l,
            Err(_) => tokio::net::TcpListener::bind((addr.ip(), 0))
                .await
                .with_context(|| format!("--http {addr}"))?,
        };
        let bound = listener.local_addr()?;
        let host = self.host.clone();
        self.viewer = Some(tokio::spawn(towline_server::web::serve(host, listener)));
        Ok(bound)
    }

    /// Stops serving and waits for the server to wind down.
    pub async fn stop(self) {
        let _ = self.stop.send(());
        let _ = self.task.await;
        if let Some(viewer) = self.viewer {
            viewer.abort();
        }
    }
}

/// Runs the created episode with one agent process per seat, seat i
/// connecting to `urls[i]` and running `policy`, until it ends (or its time
/// limit plus a minute of wall time passes); closes it and waits for its
/// agents. With `sampling` (its seed the episode's) every agent samples
/// its commands at its temperature, robot r seeded with
/// [`ActionSampler::seed_for`] of it, as in-process evaluation does; with
/// `shield` every agent runs behind the safety shield. Its final info.
pub async fn run_with_agents(
    host: &Arc<Host>,
    created: &CreatedEpisode,
    urls: &[String],
    exe: &Path,
    policy: &str,
    sampling: Option<Sampling>,
    shield: bool,
) -> Result<EpisodeInfo> {
    let mut agents = Vec::with_capacity(created.seats.len());
    for ((robot, token), url) in created.seats.iter().zip(urls) {
        let robot_sampling = sampling.map(|s| Sampling {
            seed: ActionSampler::seed_for(s.seed, *robot),
            ..s
        });
        agents.push(super::spawn_agent(
            exe,
            url,
            token,
            policy,
            robot_sampling,
            shield,
            true,
        )?);
    }
    let hosted = host.episode(created.id)?;
    let limit = Duration::from_secs_f32(hosted.time_limit() + 60.0);
    let started = std::time::Instant::now();
    while !hosted.ended() && started.elapsed() < limit {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let info = hosted.info();
    host.close_episode(created.id)?;
    tokio::task::spawn_blocking(move || {
        for mut a in agents {
            super::wait_child(&mut a, Duration::from_secs(5));
        }
    })
    .await
    .context("waiting for the agents")?;
    Ok(info)
}
