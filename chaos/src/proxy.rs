//! The proxy: accepts connections, dials the upstream for each, and pumps
//! bytes both ways through the plan's faults.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{mpsc, watch};
use tokio::time::Instant;

use crate::plan::{FaultPlan, PlanError, WindowKind};

/// Counters of one proxy, for tests and reports.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ProxyStats {
    /// Connections accepted.
    pub connections: u64,
    /// Connections reset by the schedule.
    pub resets: u64,
    /// Bytes delivered client → upstream.
    pub bytes_up: u64,
    /// Bytes delivered upstream → client.
    pub bytes_down: u64,
    /// Bytes dropped by blackholes.
    pub bytes_dropped: u64,
}

#[derive(Default)]
struct Counters {
    connections: AtomicU64,
    resets: AtomicU64,
    bytes_up: AtomicU64,
    bytes_down: AtomicU64,
    bytes_dropped: AtomicU64,
}

/// A running proxy; it stops when dropped.
pub struct Proxy {
    addr: SocketAddr,
    counters: Arc<Counters>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

/// What one pump shares with the connection.
struct Link {
    plan: Arc<FaultPlan>,
    start: Instant,
    counters: Arc<Counters>,
}

impl Proxy {
    /// Listens on `listen` (port 0 picks one) and forwards to `upstream`
    /// (`host:port`), applying `plan`. Must run inside a tokio runtime.
    pub async fn start(listen: SocketAddr, upstream: String, plan: FaultPlan) -> std::io::Result<Proxy> {
        plan.validate()
            .map_err(|e: PlanError| std::io::Error::new(std::io::ErrorKind::InvalidInput, e.to_string()))?;
        let listener = TcpListener::bind(listen).await?;
        let addr = listener.local_addr()?;
        let counters = Arc::new(Counters::default());
        let start = Instant::now();
        let plan = Arc::new(plan);
        let (reset_tx, reset_rx) = watch::channel(0u64);
        let resets = plan.reset_times();
        let scheduler = tokio::spawn(async move {
            for (k, at) in resets.into_iter().enumerate() {
                tokio::time::sleep_until(start + at).await;
                let _ = reset_tx.send(k as u64 + 1);
            }
            // Keep the sender alive so connections never see it closed.
            std::future::pending::<()>().await;
        });
        let shared = counters.clone();
        let acceptor = tokio::spawn(async move {
            let mut index = 0u64;
            while let Ok((client, _)) = listener.accept().await {
                shared.connections.fetch_add(1, Ordering::Relaxed);
                index += 1;
                let link = Link {
                    plan: plan.clone(),
                    start,
                    counters: shared.clone(),
                };
                let (upstream, resets) = (upstream.clone(), reset_rx.clone());
                tokio::spawn(connection(client, upstream, link, resets, index));
            }
        });
        Ok(Proxy {
            addr,
            counters,
            tasks: vec![scheduler, acceptor],
        })
    }

    /// The address agents should dial.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The counters so far.
    pub fn stats(&self) -> ProxyStats {
        let c = &self.counters;
        ProxyStats {
            connections: c.connections.load(Ordering::Relaxed),
            resets: c.resets.load(Ordering::Relaxed),
            bytes_up: c.bytes_up.load(Ordering::Relaxed),
            bytes_down: c.bytes_down.load(Ordering::Relaxed),
            bytes_dropped: c.bytes_dropped.load(Ordering::Relaxed),
        }
    }
}

impl Drop for Proxy {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

/// One proxied connection, until both directions end or a reset comes.
async fn connection(client: TcpStream, upstream: String, link: Link, mut resets: watch::Receiver<u64>, index: u64) {
    let Ok(server) = TcpStream::connect(upstream).await else {
        return;
    };
    let _ = (client.set_nodelay(true), server.set_nodelay(true));
    let (mut cr, mut cw) = client.into_split();
    let (mut sr, mut sw) = server.into_split();
    let seed = link.plan.seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    let reset = {
        let up = pump(&mut cr, &mut sw, &link, seed, &link.counters.bytes_up);
        let down = pump(&mut sr, &mut cw, &link, seed ^ 1, &link.counters.bytes_down);
        let seen = *resets.borrow_and_update();
        tokio::select! {
            _ = async { tokio::join!(up, down) } => false,
            _ = async {
                while resets.changed().await.is_ok() {
                    if *resets.borrow() != seen {
                        return;
                    }
                }
                std::future::pending::<()>().await
            } => true,
        }
    };
    if reset {
        // SO_LINGER 0: closing sends RST, as a dropped network path would
        // end in the peers' eyes.
        let _ = (cw.as_ref().set_zero_linger(), sw.as_ref().set_zero_linger());
        link.counters.resets.fetch_add(1, Ordering::Relaxed);
    }
}

/// Moves bytes from `rd` to `wr` through the plan: each chunk is due at its
/// arrival plus latency plus jitter (never before the previous one), waits
/// out stalls and the bandwidth budget, and is dropped in a blackhole.
async fn pump(rd: &mut OwnedReadHalf, wr: &mut OwnedWriteHalf, link: &Link, seed: u64, delivered: &AtomicU64) {
    let plan = &link.plan;
    // Bounded: a stalled link pushes back on the sender, as TCP's window would.
    let (tx, mut rx) = mpsc::channel::<(Instant, Vec<u8>)>(256);
    let reader = async {
        let mut rng = Pcg64::seed_from_u64(seed);
        let mut buf = vec![0u8; 64 * 1024];
        let mut last = Instant::now();
        while let Ok(n) = rd.read(&mut buf).await {
            if n == 0 {
                break;
            }
            let now = Instant::now();
            if plan.active(WindowKind::Blackhole, now - link.start).is_some() {
                link.counters.bytes_dropped.fetch_add(n as u64, Ordering::Relaxed);
                continue;
            }
            let jitter = if plan.jitter_ms > 0.0 {
                rng.random_range(0.0..plan.jitter_ms)
            } else {
                0.0
            };
            let due = (now + Duration::from_secs_f64((plan.latency_ms + jitter) / 1e3)).max(last);
            last = due;
            if tx.send((due, buf[..n].to_vec())).await.is_err() {
                break;
            }
        }
        drop(tx);
    };
    let writer = async {
        let mut free_at = Instant::now();
        while let Some((due, bytes)) = rx.recv().await {
            tokio::time::sleep_until(due).await;
            while let Some(w) = plan.active(WindowKind::Stall, Instant::now() - link.start) {
                tokio::time::sleep_until(link.start + w.end()).await;
            }
            if plan
                .active(WindowKind::Blackhole, Instant::now() - link.start)
                .is_some()
            {
                link.counters
                    .bytes_dropped
                    .fetch_add(bytes.len() as u64, Ordering::Relaxed);
                continue;
            }
            if plan.bandwidth_bytes_per_s > 0 {
                let cost = Duration::from_secs_f64(bytes.len() as f64 / plan.bandwidth_bytes_per_s as f64);
                free_at = free_at.max(Instant::now()) + cost;
                tokio::time::sleep_until(free_at).await;
            }
            if wr.write_all(&bytes).await.is_err() {
                return;
            }
            delivered.fetch_add(bytes.len() as u64, Ordering::Relaxed);
        }
        let _ = wr.shutdown().await;
    };
    tokio::join!(reader, writer);
}
