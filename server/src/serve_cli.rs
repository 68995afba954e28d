//! `towline serve` / `towline-server`: run a server until SIGINT or SIGTERM.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use clap::Args;

use crate::grpc;
use crate::host::registry::{Host, Limits, RealWorld, ServerTokens};
use crate::mocap::config::RealConfig;
use crate::mocap::link::MocapLink;

/// Arguments of `towline serve`.
#[derive(Args, Debug, Clone)]
pub struct ServeArgs {
    /// Address to listen on (port 0 picks a free port).
    #[arg(long, default_value = "127.0.0.1:50051")]
    pub listen: SocketAddr,
    /// Operator token (control plane); generated and printed when unset.
    #[arg(long, env = "TOWLINE_OPERATOR_TOKEN", hide_env_values = true)]
    pub operator_token: Option<String>,
    /// Trainer token (training plane); generated and printed when unset.
    #[arg(long, env = "TOWLINE_TRAINER_TOKEN", hide_env_values = true)]
    pub trainer_token: Option<String>,
    /// Viewer token (watch only: lists and watches episodes and batches over
    /// gRPC and the web viewer); generated and printed when unset.
    #[arg(long, env = "TOWLINE_VIEWER_TOKEN", hide_env_values = true)]
    pub viewer_token: Option<String>,
    /// Also serve the web viewer on this address (HTTP, or HTTPS with the
    /// TLS flags): live episodes and training batches drawn in a browser.
    #[arg(long)]
    pub http: Option<SocketAddr>,
    /// Folder for replay files of recorded episodes.
    #[arg(long, default_value = "replays")]
    pub record_dir: PathBuf,
    /// Most episodes at once.
    #[arg(long, default_value_t = 512)]
    pub max_episodes: usize,
    /// The world episodes run in: `sim` (rapier2d) or `zenoh` (the real
    /// world: motion capture in, commands out, as ROS 2 messages; needs --config).
    #[arg(long, default_value = "sim", value_parser = ["sim", "zenoh"])]
    pub world: String,
    /// Real-world configuration (JSON, see docs/real-world.md) for --world zenoh.
    #[arg(long, required_if_eq("world", "zenoh"))]
    pub config: Option<PathBuf>,
    /// Largest gRPC message accepted (bytes); larger ones get OUT_OF_RANGE naming both sizes.
    #[arg(long, default_value_t = 64 << 20)]
    pub max_message_bytes: usize,
    /// Bad credentials from one address within 10 s before it is refused for 10 s.
    #[arg(long, default_value_t = 20)]
    pub max_bad_credentials: u32,
    /// Seconds a seat may leave an observation unanswered before its stream is closed.
    #[arg(long, default_value_t = 30.0)]
    pub seat_idle_timeout: f32,
    /// TLS certificate chain (PEM); with --tls-key, the server accepts TLS only.
    #[arg(long, requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// TLS private key (PEM).
    #[arg(long, requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
}

/// The TLS configuration the flags name, if any.
fn tls(args: &ServeArgs) -> Result<Option<tonic::transport::ServerTlsConfig>, String> {
    let (Some(cert), Some(key)) = (&args.tls_cert, &args.tls_key) else {
        return Ok(None);
    };
    let read = |flag: &str, p: &PathBuf| std::fs::read(p).map_err(|e| format!("{flag} {}: {e}", p.display()));
    let identity = tonic::transport::Identity::from_pem(read("--tls-cert", cert)?, read("--tls-key", key)?);
    Ok(Some(tonic::transport::ServerTlsConfig::new().identity(identity)))
}

/// Resolves once SIGINT or SIGTERM arrives.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! { _ = ctrl_c => {}, _ = term => {} }
}

/// Runs the server; prints the address and any generated tokens first.
pub fn run(args: ServeArgs) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let tls = tls(&args)?;
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async move {
        let generated = ServerTokens::generate();
        let tokens = ServerTokens {
            operator: args
                .operator_token
                .clone()
                .unwrap_or_else(|| generated.operator.clone()),
            trainer: args.trainer_token.clone().unwrap_or_else(|| generated.trainer.clone()),
            viewer: args.viewer_token.clone().unwrap_or_else(|| generated.viewer.clone()),
        };
        let limits = Limits {
            max_episodes: args.max_episodes,
            max_bad_credentials: args.max_bad_credentials,
            max_message_bytes: args.max_message_bytes,
            seat_idle_timeout: std::time::Duration::try_from_secs_f32(args.seat_idle_timeout)
                .ok()
                .filter(|d| !d.is_zero())
                .ok_or_else(|| format!("--seat-idle-timeout: {} is not a time > 0 s", args.seat_idle_timeout))?,
            ..Limits::default()
        };
        let mut host = Host::new(tokens.clone(), limits, Some(args.record_dir.clone()));
        if args.world == "zenoh" {
            let path = args.config.clone().ok_or("--world zenoh needs --config")?;
            let config = Arc::new(RealConfig::load(&path)?);
            let mut keys = vec![config.load_pose_key()];
            keys.extend((0..config.robots.len()).map(|k| config.robot_pose_key(k)));
            keys.extend((0..config.obstacle_bodies.len()).map(|k| config.obstacle_pose_key(k)));
            let link = MocapLink::open(&config.zenoh, &keys, &config.frame).await?;
            host = host.with_real_world(RealWorld { link, config });
        }
        let host = Arc::new(host);
        let (listener, addr) = grpc::bind(args.listen)
            .await
            .map_err(|e| format!("--listen {}: {e}", args.listen))?;
        println!(
            "towline server listening on {addr}{}",
            if tls.is_some() { " (TLS only)" } else { "" }
        );
        if let Some(http) = args.http {
            let listener = tokio::net::TcpListener::bind(http)
                .await
                .map_err(|e| format!("--http {http}: {e}"))?;
            let at = listener.local_addr()?;
            match (&args.tls_cert, &args.tls_key) {
                (Some(cert), Some(key)) => {
                    let config = crate::web::tls_config(&std::fs::read(cert)?, &std::fs::read(key)?)?;
                    println!("web viewer on https://{at}");
                    tokio::spawn(crate::web::serve_tls(Arc::clone(&host), listener, config));
                }
                _ => {
                    println!("web viewer on http://{at}");
                    tokio::spawn(crate::web::serve(Arc::clone(&host), listener));
                }
            }
        }
        if let Some(real) = host.real_world() {
            println!(
                "real world over zenoh ({} robots; listening on {:?}, connecting to {:?})",
                real.config.robots.len(),
                real.config.zenoh.listen,
                real.config.zenoh.connect
            );
        }
        if args.operator_token.is_none() {
            println!("operator token: {}", tokens.operator);
        }
        if args.trainer_token.is_none() {
            println!("trainer token: {}", tokens.trainer);
        }
        if args.viewer_token.is_none() {
            println!("viewer token: {}", tokens.viewer);
        }
        grpc::serve(host, listener, tls, shutdown_signal()).await?;
        println!("towline server stopped");
        Ok(())
    })
}
