//! `towline bench service`: the service's figures, measured from the client
//! side over real loopback sockets against an in-process server.
//!
//! * seat round trip: command sent → next observation received, one robot,
//!   lockstep (the step itself is inside the figure);
//! * real-time capacity: how many 4-robot real-time episodes at 10 Hz, each
//!   driven by four baseline seat clients, one server holds with p99 tick
//!   lateness under 10 ms more than the machine's own p99 (an independent
//!   thread's 1 ms deadlines, measured at the same time: on a VM that stalls
//!   every thread for tens of ms, that floor is not the server's);
//! * training-plane throughput: 64 episodes × 4 robots stepped through
//!   StepBatch, against stepping the same batch in-process.

use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::Serialize;
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::Channel;
use tonic::Request;
use towline_core::twist::Twist;
use towline_proto::v1 as pb;
use towline_server::grpc;
use towline_server::host::hosted::{ClockMode, EpisodeOptions};
use towline_server::host::registry::{Host, Limits, ServerTokens};
use towline_server::host::training::TrainingBatch;
use towline_server::host::EpisodeId;
use towline_server::world::scenario::Scenario;
use towline_server::world::EpisodeConfig;

use towline_agent::baseline::Baseline;
use towline_agent::lateness::LatenessHistogram;
use towline_agent::seat_client::{run_seat, SeatConfig};

use super::quantile;

/// The service figures.
#[derive(Clone, Debug, Serialize)]
pub struct ServiceBench {
    /// Seat round trip p50 (µs).
    pub seat_rtt_p50_us: f64,
    /// Seat round trip p99 (µs).
    pub seat_rtt_p99_us: f64,
    /// One row per capacity step tried.
    pub realtime: Vec<RealtimeLoad>,
    /// Most episodes held with p99 lateness < 10 ms above the machine's own
    /// p99 (see [`RealtimeLoad::machine_p99_ms`]).
    pub realtime_capacity: usize,
    /// Training plane agent-steps/s over gRPC.
    pub training_grpc: f64,
    /// The same batch stepped in-process, agent-steps/s.
    pub training_in_process: f64,
    /// training_grpc / training_in_process.
    pub training_ratio: f64,
}

/// Tick lateness of one real-time load step.
#[derive(Clone, Debug, Serialize)]
pub struct RealtimeLoad {
    /// Episodes running.
    pub episodes: usize,
    /// p99 tick lateness over every tick of every episode (ms).
    pub p99_ms: f32,
    /// Worst tick lateness (ms).
    pub max_ms: f32,
    /// p99 lateness of an independent thread's 1 ms deadlines during the
    /// same seconds (ms): what the machine itself adds (scheduler,
    /// hypervisor stalls), which no server can beat.
    pub machine_p99_ms: f32,
}

type Err = Box<dyn std::error::Error + Send + Sync>;

/// One thread pinned to each core, each with a deadline every millisecond,
/// recording for every deadline how late it woke after it: a stall of 30 ms
/// counts as 30 late deadlines (30, 29, … 1 ms), as it would for ticks that
/// fall at random in it, so its p99 compares with the ticks' p99. A VM can
/// stall one virtual CPU while the other runs, so one probe per core (pinned
/// there: an unpinned thread migrates away from a stalled core) catches the
/// stalls the server's threads see. Oversleeps of 1 ms or more are also
/// kept as stalls with the time the probe woke, to match late ticks against.
struct StallProbe {
    stop: Arc<std::sync::atomic::AtomicBool>,
    threads: Vec<std::thread::JoinHandle<(LatenessHistogram, Vec<Stall>)>>,
}

/// A stall a probe saw: which probe, when it woke, and how late (ms).
#[derive(Clone, Copy, Debug)]
struct Stall {
    probe: usize,
    woke: Instant,
    ms: f32,
}

/// Oversleeps kept as stalls (ms).
const STALL_MS: f32 = 1.0;
/// Most stalls kept per probe thread (this machine shows ~2 a second; the
/// buffer is filled at start, so the soak's resident memory does not grow
/// with it).
const STALLS_KEPT: usize = 50_000;

/// Pins the calling thread to one CPU (Linux; elsewhere it stays unpinned).
fn pin_to_cpu(cpu: usize) {
    #[cfg(target_os = "linux")]
    {
        use nix::sched::{sched_setaffinity, CpuSet};
        let mut set = CpuSet::new();
        if set.set(cpu).is_ok() {
            // Unpinned, the probe still measures; it only may miss one core's stalls.
            let _ = sched_setaffinity(nix::unistd::Pid::from_raw(0), &set);
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = cpu;
}

impl StallProbe {
    fn start() -> Self {
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let threads = (0..cores)
            .map(|probe| {
                let flag = stop.clone();
                std::thread::spawn(move || {
                    pin_to_cpu(probe);
                    let step = Duration::from_millis(1);
                    let mut late = LatenessHistogram::default();
                    let placeholder = Stall {
                        probe,
                        woke: Instant::now(),
                        ms: 0.0,
                    };
                    let mut stalls = vec![placeholder; STALLS_KEPT];
                    stalls.clear();
                    let mut deadline = Instant::now() + step;
                    while !flag.load(std::sync::atomic::Ordering::Relaxed) {
                        std::thread::sleep(deadline.saturating_duration_since(Instant::now()));
                        let now = Instant::now();
                        let worst = (now - deadline).as_secs_f32() * 1e3;
                        if worst >= STALL_MS && stalls.len() < STALLS_KEPT {
                            stalls.push(Stall {
                                probe,
                                woke: now,
                                ms: worst,
                            });
                        }
                        while deadline <= now {
                            late.add((now - deadline).as_secs_f32() * 1e3);
                            deadline += step;
                        }
                    }
                    (late, stalls)
                })
            })
            .collect();
        Self { stop, threads }
    }

    /// The first probe's oversleep of every deadline (ms), and every
    /// probe's stalls of 1 ms or more.
    fn finish(self) -> (LatenessHistogram, Vec<Stall>) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let mut first = None;
        let mut stalls = Vec::new();
        for t in self.threads {
            let (late, s) = t.join().unwrap_or_default();
            stalls.extend(s);
            first.get_or_insert(late);
        }
        (first.unwrap_or_default(), stalls)
    }
}

/// Each probe thread's stalls that ended between a tick's deadline (it ran
/// at `at`, `ms` late) and 50 ms after it ran, added up (ms), by probe.
fn stalled_ms_by_probe(at: Instant, ms: f32, stalls: &[Stall]) -> Vec<f32> {
    let from = at.checked_sub(Duration::from_secs_f32(ms / 1e3)).unwrap_or(at);
    let to = at + Duration::from_millis(50);
    let probes = stalls.iter().map(|s| s.probe + 1).max().unwrap_or(0);
    (0..probes)
        .map(|p| {
            stalls
                .iter()
                .filter(|s| s.probe == p && s.woke >= from && s.woke <= to)
                .map(|s| s.ms)
                .sum()
        })
        .collect()
}

/// Whether a tick `ms` late was late because the machine stalled: one probe
/// thread's stalls in its window (`stalled_by_probe`, see
/// [`stalled_ms_by_probe`]) add up to its lateness, less 50 ms (the ticks
/// queued behind a stall run one after another).
fn explained_by(stalled_by_probe: &[f32], ms: f32) -> bool {
    stalled_by_probe.iter().any(|&stalled| stalled >= ms - 50.0)
}

struct Server {
    host: Arc<Host>,
    url: String,
    tokens: ServerTokens,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
}

async fn start_server() -> Result<Server, Err> {
    let tokens = ServerTokens::generate();
    let limits = Limits {
        max_episodes: 4096,
        ..Limits::default()
    };
    let host = Arc::new(Host::new(tokens.clone(), limits, None));
    let (listener, addr) = grpc::bind("127.0.0.1:0".parse()?).await?;
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    tokio::spawn(grpc::serve(Arc::clone(&host), listener, None, async {
        let _ = stopped.await;
    }));
    Ok(Server {
        host,
        url: format!("http://{addr}"),
        tokens,
        stop: Some(stop),
    })
}

impl Drop for Server {
    fn drop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
    }
}

async fn seat_round_trip(server: &Server, ticks: usize) -> Result<(f64, f64), Err> {
    let config = EpisodeConfig::new(Scenario::named("random")?, 1, 5);
    let options = EpisodeOptions {
        clock: ClockMode::Lockstep,
        ..EpisodeOptions::default()
    };
    let created = server.host.create_episode(config, options, false)?;
    let token = created.seats[0].1.clone();
    let channel = Channel::from_shared(server.url.clone())?.connect().await?;
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let mut req = Request::new(ReceiverStream::new(rx));
    req.metadata_mut()
        .insert("authorization", format!("Bearer {token}").parse()?);
    let mut updates = pb::seat_client::SeatClient::new(channel).drive(req).await?.into_inner();
    let mut rtts = Vec::with_capacity(ticks);
    let mut sent: Option<Instant> = None;
    while let Some(u) = updates.message().await? {
        let Some(pb::seat_update::Update::Observation(o)) = u.update else {
            break;
        };
        if let Some(t) = sent {
            rtts.push(t.elapsed().as_secs_f64() * 1e6);
        }
        if rtts.len() >= ticks {
            break;
        }
        sent = Some(Instant::now());
        // Turn on the spot: keeps the episode alive for long.
        tx.send(pb::SeatCommand {
            tick: o.tick,
            twist: Some(pb::Twist {
                forward: 0.0,
                lateral: 0.0,
                yaw_rate: 0.2,
            }),
        })
        .await?;
    }
    server.host.close_episode(created.id)?;
    Ok((quantile(&mut rtts, 0.5), quantile(&mut rtts, 0.99)))
}

/// Creates a real-time 4-robot episode of `scenario` and drives each seat
/// with a baseline seat client on `agents_rt`.
fn start_realtime_episode(
    server: &Server,
    agents_rt: &tokio::runtime::Runtime,
    scenario: &str,
    seed: u64,
) -> Result<(EpisodeId, Vec<tokio::task::JoinHandle<()>>), Err> {
    let config = EpisodeConfig::new(Scenario::named(scenario)?, 4, seed);
    let options = EpisodeOptions {
        clock: ClockMode::RealTime,
        ..EpisodeOptions::default()
    };
    let created = tokio::task::block_in_place(|| server.host.create_episode(config, options, false))?;
    let agents = created
        .seats
        .iter()
        .map(|(_, token)| {
            let cfg = SeatConfig {
                server: server.url.clone(),
                token: token.clone(),
                reconnect: false,
                give_up_after: Duration::from_secs(1),
                tls_ca: None,
            };
            agents_rt.spawn(async move {
                let mut policy = Baseline::default();
                let _ = run_seat(&cfg, &mut policy).await;
            })
        })
        .collect();
    Ok((created.id, agents))
}

/// Runs `episodes` real-time 4-robot episodes for `seconds` with baseline
/// agents on `agents_rt` (their own threads, as agent processes would be);
/// returns the tick lateness over all episodes, next to the machine's own.
async fn realtime_load(
    server: &Server,
    agents_rt: &tokio::runtime::Runtime,
    episodes: usize,
    seconds: f32,
) -> Result<RealtimeLoad, Err> {
    let mut ids = Vec::new();
    let mut agents = Vec::new();
    for k in 0..episodes {
        // u-turn has room; long enough to outlast the run.
        let (id, seats) = start_realtime_episode(server, agents_rt, "u-turn", k as u64)?;
        ids.push(id);
        agents.extend(seats);
    }
    let probe = StallProbe::start();
    tokio::time::sleep(Duration::from_secs_f32(seconds)).await;
    let machine_p99_ms = probe.finish().0.quantile(0.99);
    // p99 over every tick of every episode, pooled.
    let mut late = LatenessHistogram::default();
    for id in ids {
        late.extend(server.host.close_episode(id)?.lateness_samples());
    }
    for a in agents {
        let _ = a.await;
    }
    Ok(RealtimeLoad {
        episodes,
        p99_ms: late.quantile(0.99),
        max_ms: late.max_ms(),
        machine_p99_ms,
    })
}

async fn training(server: &Server, steps: usize) -> Result<(f64, f64), Err> {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let channel = grpc::bulk_endpoint(server.url.clone())?.connect().await?;
    let token: tonic::metadata::MetadataValue<_> = format!("Bearer {}", server.tokens.trainer).parse()?;
    let mut client = pb::training_client::TrainingClient::with_interceptor(channel, move |mut r: Request<()>| {
        r.metadata_mut().insert("authorization", token.clone());
        Ok(r)
    });
    let created = client
        .create_batch(pb::CreateBatchRequest {
            scenario: Some(pb::create_batch_request::Scenario::ScenarioName("random".into())),
            robots: 4,
            episodes: 64,
            seed_base: 0,
            threads: threads as u32,
            ..Default::default()
        })
        .await?
        .into_inner();
    let action = pb::Twist {
        forward: 0.3,
        lateral: 0.0,
        yaw_rate: 0.2,
    };
    // The same 64 episodes stepped in-process as one batch.
    let template = EpisodeConfig::new(Scenario::named("random")?, 4, 0);
    let mut batch = tokio::task::block_in_place(|| TrainingBatch::new(template, 64, 0, threads))?;
    let twist = Twist {
        forward: 0.3,
        lateral: 0.0,
        yaw_rate: 0.2,
    };
    // Alternate gRPC and in-process blocks so the machine's hiccups hit both
    // alike; report the median block of each.
    let (mut grpc_rates, mut local_rates) = (Vec::new(), Vec::new());
    for _ in 0..5 {
        let t = Instant::now();
        for _ in 0..steps {
            client
                .step_batch(pb::StepBatchRequest {
                    batch_id: created.batch_id.clone(),
                    actions: vec![action; 256],
                })
                .await?;
        }
        grpc_rates.push((steps * 256) as f64 / t.elapsed().as_secs_f64());
        let t = Instant::now();
        for _ in 0..steps {
            tokio::task::block_in_place(|| batch.step(&[twist; 256]))?;
        }
        local_rates.push((steps * 256) as f64 / t.elapsed().as_secs_f64());
    }
    let (grpc_rate, local_rate) = (quantile(&mut grpc_rates, 0.5), quantile(&mut local_rates, 0.5));
    Ok((grpc_rate, local_rate))
}

/// The server's runtime, and one worker thread for the seat clients (as
/// agent processes would be, off the server's threads).
fn runtimes() -> Result<(tokio::runtime::Runtime, tokio::runtime::Runtime), Err> {
    let rt = tokio::runtime::Runtime::new()?;
    let agents_rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    Ok((rt, agents_rt))
}

/// Runs every service benchmark; `seconds` per real-time load step.
pub fn run(seconds: f32, capacity_steps: &[usize]) -> Result<ServiceBench, Err> {
    let (rt, agents_rt) = runtimes()?;
    let agents_rt = &agents_rt;
    rt.block_on(async {
        let server = start_server().await?;
        let (p50, p99) = seat_round_trip(&server, 2000).await?;
        let mut realtime = Vec::new();
        let mut capacity = 0;
        for &n in capacity_steps {
            let load = realtime_load(&server, agents_rt, n, seconds).await?;
            let held = load.p99_ms < load.machine_p99_ms + 10.0;
            realtime.push(load);
            if !held {
                break;
            }
            capacity = n;
        }
        let (g, l) = training(&server, 100).await?;
        Ok(ServiceBench {
            seat_rtt_p50_us: p50,
            seat_rtt_p99_us: p99,
            realtime,
            realtime_capacity: capacity,
            training_grpc: g,
            training_in_process: l,
            training_ratio: g / l,
        })
    })
}

/// What a soak measured.
#[derive(Clone, Debug, Serialize)]
pub struct SoakReport {
    /// Real-time 4-robot episodes kept running at once.
    pub episodes: usize,
    /// Minutes it ran.
    pub minutes: f32,
    /// Episodes run in all (each one that ends is replaced by a new one).
    pub episodes_run: usize,
    /// Ticks measured.
    pub ticks: usize,
    /// p99 tick lateness (ms).
    pub p99_ms: f32,
    /// Worst tick lateness (ms).
    pub max_ms: f32,
    /// Ticks later than the budget (one control period, 100 ms: a tick
    /// that late is a missed tick).
    pub ticks_over_budget: usize,
    /// Of those, the ticks that did not fall in a stall of the whole machine
    /// (the probe thread woke from one at least as long, less 50 ms, within
    /// 100 ms of the tick): lateness the server itself caused.
    pub ticks_over_budget_outside_machine_stalls: usize,
    /// Those ticks one by one (the first 200), with what else happened then.
    pub unexplained: Vec<UnexplainedTick>,
    /// The machine's own p99 (ms), as in the capacity benchmark.
    pub machine_p99_ms: f32,
    /// The machine's worst stall (ms): the probe thread's latest wake-up.
    pub machine_max_ms: f32,
    /// The probe's deadlines later than the budget: the machine stalled
    /// longer than a control period this often (in 1 ms deadlines).
    pub machine_deadlines_over_budget: usize,
    /// Resident memory after the first minute's warm-up (MiB).
    pub rss_start_mib: f64,
    /// Resident memory half-way (MiB): glibc keeps memory the first minutes'
    /// churn freed, so `rss_end_mib − rss_half_mib` is the steady-state growth.
    pub rss_half_mib: f64,
    /// Resident memory at the end, episodes still running (MiB).
    pub rss_end_mib: f64,
    /// Memory every 30 s, warm-up included.
    pub memory: Vec<MemorySample>,
    /// Runtime tasks alive before the soak.
    pub tasks_before: usize,
    /// Runtime tasks alive after every episode closed and its agents ended.
    pub tasks_after: usize,
}

/// A tick later than the budget that the machine's stalls do not explain,
/// with what was happening around it.
#[derive(Clone, Debug, Serialize)]
pub struct UnexplainedTick {
    /// When it ran (s since the soak started).
    pub at_s: f32,
    /// How late it ran (ms).
    pub late_ms: f32,
    /// Each probe's stalls of 1 ms or more in its window, added up (ms).
    pub stalled_ms_by_probe: Vec<f32>,
    /// Other episodes' ticks over the budget within 50 ms of it: many means
    /// the whole server stopped, none means this episode's own clock.
    pub late_ticks_nearby: usize,
    /// Time since the latest episode creation started (ms): a new
    /// episode's map and path are made on the soak's own thread.
    pub since_episode_created_ms: f32,
}

/// The process's memory at one moment of a soak.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct MemorySample {
    /// Minutes since the soak started.
    pub minute: f32,
    /// Resident set (MiB): what the OS has given the process.
    pub rss_mib: f64,
}

impl MemorySample {
    fn now(minute: f32) -> Self {
        Self {
            minute,
            rss_mib: rss_mib(),
        }
    }
}

/// The process's resident memory (MiB), from /proc (0 where there is none).
fn rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0)
}

/// A bounded soak: `episodes` real-time 4-robot episodes on the random
/// scenario for `minutes`, each ended one replaced at once by a new one.
/// `progress` is called about once a second with the elapsed fraction.
pub fn soak(episodes: usize, minutes: f32, mut progress: impl FnMut(f32)) -> Result<SoakReport, Err> {
    let (rt, agents_rt) = runtimes()?;
    let agents_rt = &agents_rt;
    rt.block_on(async {
        let server = start_server().await?;
        tokio::time::sleep(Duration::from_millis(200)).await;
        let metrics = tokio::runtime::Handle::current().metrics();
        let tasks_before = metrics.num_alive_tasks();
        let total = Duration::from_secs_f32(minutes * 60.0);
        let warm_up = total.min(Duration::from_secs(60)) / 2;
        let started = Instant::now();
        let mut seed = 0u64;
        let mut running = Vec::new();
        for _ in 0..episodes {
            running.push(start_realtime_episode(&server, agents_rt, "random", seed)?);
            seed += 1;
        }
        let probe = StallProbe::start();
        let (mut late, mut agents_done) = (LatenessHistogram::default(), Vec::new());
        let mut late_ticks = Vec::new();
        let mut created = vec![started];
        let (mut rss_start, mut rss_half) = (None, None);
        let mut memory = vec![MemorySample::now(0.0)];
        while started.elapsed() < total {
            tokio::time::sleep(Duration::from_millis(500)).await;
            progress(started.elapsed().as_secs_f32() / total.as_secs_f32());
            let minute = started.elapsed().as_secs_f32() / 60.0;
            if minute >= memory.len() as f32 * 0.5 {
                memory.push(MemorySample::now(minute));
            }
            if rss_start.is_none() && started.elapsed() >= warm_up {
                rss_start = Some(rss_mib());
            }
            if rss_half.is_none() && started.elapsed() >= total / 2 {
                rss_half = Some(rss_mib());
            }
            for slot in running.iter_mut() {
                if server.host.episode(slot.0)?.ended() {
                    let closed = server.host.close_episode(slot.0)?;
                    late.extend(closed.lateness_samples());
                    late_ticks.extend(closed.late_ticks());
                    created.push(Instant::now());
                    let fresh = start_realtime_episode(&server, agents_rt, "random", seed)?;
                    seed += 1;
                    agents_done.extend(std::mem::replace(slot, fresh).1);
                }
            }
            // A finished task's memory lives as long as its handle: keep only
            // the running ones, or the harness itself grows.
            agents_done.retain(|h| !h.is_finished());
        }
        let rss_end = rss_mib();
        memory.push(MemorySample::now(started.elapsed().as_secs_f32() / 60.0));
        let (machine, stalls) = probe.finish();
        for (id, agents) in running {
            let closed = server.host.close_episode(id)?;
            late.extend(closed.lateness_samples());
            late_ticks.extend(closed.late_ticks());
            agents_done.extend(agents);
        }
        for a in agents_done {
            let _ = a.await;
        }
        // Let closed episodes' clocks and streams wind down.
        tokio::time::sleep(Duration::from_secs(2)).await;
        let tasks_after = metrics.num_alive_tasks();
        let budget = 100.0;
        let unexplained = unexplained_ticks(&late_ticks, &stalls, &created, started);
        Ok(SoakReport {
            episodes,
            minutes,
            episodes_run: seed as usize,
            ticks: late.len(),
            p99_ms: late.quantile(0.99),
            max_ms: late.max_ms(),
            ticks_over_budget: late.count_over(budget),
            ticks_over_budget_outside_machine_stalls: unexplained.len(),
            unexplained: unexplained.into_iter().take(200).collect(),
            machine_p99_ms: machine.quantile(0.99),
            machine_max_ms: machine.max_ms(),
            machine_deadlines_over_budget: machine.count_over(budget),
            rss_start_mib: rss_start.unwrap_or(rss_end),
            rss_half_mib: rss_half.unwrap_or(rss_end),
            rss_end_mib: rss_end,
            memory,
            tasks_before,
            tasks_after,
        })
    })
}

/// The late ticks (`(ran at, ms late)`) the machine's stalls do not
/// explain, each with its surroundings; `created` holds when each episode
/// creation started.
fn unexplained_ticks(
    late_ticks: &[(Instant, f32)],
    stalls: &[Stall],
    created: &[Instant],
    started: Instant,
) -> Vec<UnexplainedTick> {
    let near = Duration::from_millis(50);
    late_ticks
        .iter()
        .filter_map(|&(at, ms)| {
            let stalled = stalled_ms_by_probe(at, ms, stalls);
            (!explained_by(&stalled, ms)).then_some((at, ms, stalled))
        })
        .map(|(at, ms, stalled)| UnexplainedTick {
            at_s: at.saturating_duration_since(started).as_secs_f32(),
            late_ms: ms,
            stalled_ms_by_probe: stalled,
            late_ticks_nearby: late_ticks
                .iter()
                .filter(|(other, _)| *other != at && other.max(&at).duration_since(*other.min(&at)) <= near)
                .count(),
            since_episode_created_ms: created
                .iter()
                .filter(|c| **c <= at)
                .map(|c| (at - *c).as_secs_f32() * 1e3)
                .fold(f32::INFINITY, f32::min),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn in_machine_stall(at: Instant, ms: f32, stalls: &[Stall]) -> bool {
        explained_by(&stalled_ms_by_probe(at, ms, stalls), ms)
    }

    #[test]
    fn a_late_tick_is_the_machines_when_one_probe_stalled_as_long() {
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        let stall = |probe, woke, ms| Stall {
            probe,
            woke: at(woke),
            ms,
        };
        let stalls = [stall(0, 1_000, 180.0), stall(0, 1_100, 100.0), stall(1, 1_000, 180.0)];
        // 30 ms after the probe woke from 180 ms: the same stall.
        assert!(in_machine_stall(at(1_030), 210.0, &stalls));
        assert!(in_machine_stall(at(1_000), 180.0, &stalls));
        // Two stalls back to back add up (on one probe; the other probe's
        // copy of the first stall is not counted twice).
        assert!(in_machine_stall(at(1_100), 290.0, &stalls));
        assert!(!in_machine_stall(at(1_100), 400.0, &stalls));
        // A stall that ended before the tick's deadline is not its cause.
        assert!(!in_machine_stall(at(1_500), 120.0, &stalls));
        assert!(!in_machine_stall(at(1_000), 120.0, &[]));
    }

    #[test]
    fn unexplained_ticks_name_their_neighbours_and_the_latest_creation() {
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        let stalls = [Stall {
            probe: 1,
            woke: at(5_000),
            ms: 150.0,
        }];
        // Two ticks late together at 2 s, one alone at 9 s, one the stall explains.
        let late = [
            (at(2_000), 130.0),
            (at(2_020), 110.0),
            (at(9_000), 101.0),
            (at(5_010), 160.0),
        ];
        let created = [t0, at(1_500), at(8_000)];
        let u = unexplained_ticks(&late, &stalls, &created, t0);
        assert_eq!(u.len(), 3);
        assert_eq!(
            (u[0].late_ticks_nearby, u[1].late_ticks_nearby, u[2].late_ticks_nearby),
            (1, 1, 0)
        );
        assert!((u[0].since_episode_created_ms - 500.0).abs() < 1.0);
        assert!((u[2].since_episode_created_ms - 1_000.0).abs() < 1.0);
        assert!((u[2].at_s - 9.0).abs() < 1e-3);
        assert_eq!(u[0].stalled_ms_by_probe, vec![0.0, 0.0]);
    }
}

/// The web viewer's cost: the same real-time episodes with and without one
/// browser's worth of watchers each (`towline bench viewer`).
#[derive(Clone, Debug, Serialize)]
pub struct ViewerBench {
    /// Real-time 4-robot u-turn episodes at 10 Hz, each seat answered by a
    /// client that keeps its robot still, their time limit an hour (so none
    /// ends during the run).
    pub episodes: usize,
    /// Watchers in the watched phases: each streams one episode's frames
    /// and lists the server every 5 s, as the page does.
    pub watchers: usize,
    /// Seconds per phase; phases alternate unwatched, watched.
    pub seconds: f32,
    /// Phase pairs run.
    pub rounds: usize,
    /// The server's CPU (% of one core: its runtime's threads and the
    /// viewer's thread) in each unwatched phase.
    pub cpu_unwatched: Vec<f64>,
    /// The server's CPU (% of one core) in each watched phase.
    pub cpu_watched: Vec<f64>,
    /// Median watched minus median unwatched, over the median unwatched (%):
    /// the whole cost, within the machine's phase-to-phase noise.
    pub added_cpu_percent: f64,
    /// The viewer thread's CPU (% of one core) in each watched phase: what
    /// serving the watchers took, measured apart from the episodes.
    pub web_cpu_watched: Vec<f64>,
    /// The viewer thread's median over the server's median unwatched (%).
    pub web_cpu_percent: f64,
    /// Frames each watcher received per second (median watcher).
    pub frames_per_watcher_s: f64,
    /// p99 tick lateness over every episode, unwatched phases (ms).
    pub p99_unwatched_ms: f32,
    /// p99 tick lateness over every episode, watched phases (ms).
    pub p99_watched_ms: f32,
    /// The machine's own p99 over the unwatched phases (ms).
    pub machine_p99_unwatched_ms: f32,
    /// The machine's own p99 over the watched phases (ms).
    pub machine_p99_watched_ms: f32,
}

/// CPU seconds so far of this process's threads named `prefix…` (Linux;
/// 0 elsewhere): `se.sum_exec_runtime` of /proc/self/task/*/sched, the
/// scheduler's own count (microseconds, where utime and stime count ticks
/// of 10 ms).
fn threads_cpu_s(prefix: &str) -> f64 {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return 0.0;
    };
    let mut ms = 0.0;
    for t in tasks.flatten() {
        let named = std::fs::read_to_string(t.path().join("comm")).is_ok_and(|c| c.starts_with(prefix));
        if !named {
            continue;
        }
        let Ok(sched) = std::fs::read_to_string(t.path().join("sched")) else {
            continue;
        };
        ms += sched
            .lines()
            .find_map(|l| l.strip_prefix("se.sum_exec_runtime"))
            .and_then(|rest| rest.trim_start_matches([' ', ':']).trim().parse::<f64>().ok())
            .unwrap_or(0.0);
    }
    ms / 1e3
}

/// One browser's worth of watching: episode `id`'s frame stream, and the
/// listing every 5 s (as the page refreshes its list), until `stop`; the
/// frames received.
async fn watcher(
    addr: std::net::SocketAddr,
    token: String,
    id: String,
    stop: Arc<std::sync::atomic::AtomicBool>,
) -> usize {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let request = |path: &str| format!("GET {path} HTTP/1.1\r\nHost: bench\r\nAuthorization: Bearer {token}\r\n\r\n");
    let Ok(mut stream) = tokio::net::TcpStream::connect(addr).await else {
        return 0;
    };
    if stream
        .write_all(request(&format!("/api/episodes/{id}/frames")).as_bytes())
        .await
        .is_err()
    {
        return 0;
    }
    // The listing on one kept-alive connection, as a browser reuses one.
    let lister = {
        let (request, stop) = (request("/api/episodes"), stop.clone());
        tokio::spawn(async move {
            let Ok(mut s) = tokio::net::TcpStream::connect(addr).await else {
                return;
            };
            let mut buf = vec![0u8; 64 << 10];
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                if s.write_all(request.as_bytes()).await.is_err() {
                    return;
                }
                // One response: its headers, then Content-Length bytes.
                let mut got = Vec::new();
                let complete = |got: &[u8]| -> bool {
                    let text = String::from_utf8_lossy(got);
                    let Some((head, body)) = text.split_once("\r\n\r\n") else {
                        return false;
                    };
                    let length = head
                        .lines()
                        .find_map(|l| {
                            l.strip_prefix("content-length: ")
                                .and_then(|v| v.trim().parse::<usize>().ok())
                        })
                        .unwrap_or(0);
                    body.len() >= length
                };
                while !complete(&got) {
                    match s.read(&mut buf).await {
                        Ok(0) | Err(_) => return,
                        Ok(n) => got.extend_from_slice(&buf[..n]),
                    }
                }
                tokio::time::sleep(Duration::from_secs(5)).await;
            }
        })
    };
    let mut frames = 0;
    let mut buf = vec![0u8; 64 << 10];
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        match tokio::time::timeout(Duration::from_millis(200), stream.read(&mut buf)).await {
            Ok(Ok(0)) | Ok(Err(_)) => break,
            Ok(Ok(n)) => frames += buf[..n].windows(12).filter(|w| w == b"event: frame").count(),
            Err(_) => {}
        }
    }
    let _ = lister.await;
    frames
}

/// Runs `episodes` real-time episodes on an in-process server with the web
/// viewer (their seats answered on `agents_rt` with zero commands), and
/// alternates `rounds` times a phase of `seconds` without
/// watchers and one with a watcher per episode. The server's CPU is its own
/// runtime's threads and the viewer's thread: the watchers and the seat
/// clients run on runtimes of their own.
pub fn viewer(episodes: usize, seconds: f32, rounds: usize) -> Result<ViewerBench, Err> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .thread_name("towline-server")
        .enable_all()
        .build()?;
    let watchers_rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("towline-watcher")
        .enable_all()
        .build()?;
    // The seat clients stand in for agent processes: off the server's threads.
    let agents_rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("towline-agents")
        .enable_all()
        .build()?;
    rt.block_on(async {
        let server = start_server().await?;
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let http = listener.local_addr()?;
        tokio::spawn(towline_server::web::serve(Arc::clone(&server.host), listener));
        let mut ids = Vec::new();
        let mut seats = Vec::new();
        for k in 0..episodes {
            let mut config = EpisodeConfig::new(Scenario::named("u-turn")?, 4, k as u64);
            // An hour's time limit: none times out during the run.
            config.sim.timeout_offset = 3600.0;
            let options = EpisodeOptions {
                clock: ClockMode::RealTime,
                ..EpisodeOptions::default()
            };
            let created = tokio::task::block_in_place(|| server.host.create_episode(config, options, false))?;
            ids.push(created.id);
            for (_, token) in created.seats {
                let cfg = SeatConfig {
                    server: server.url.clone(),
                    token,
                    reconnect: false,
                    give_up_after: Duration::from_secs(1),
                    tls_ca: None,
                };
                seats.push(agents_rt.spawn(async move {
                    let _ = run_seat(&cfg, &mut towline_core::policy::Idle).await;
                }));
            }
        }
        // Let every clock settle in before measuring.
        tokio::time::sleep(Duration::from_secs(1)).await;
        let samples_so_far = |host: &Host| -> Vec<usize> {
            ids.iter()
                .map(|id| host.episode(*id).map_or(0, |e| e.lateness_samples().len()))
                .collect()
        };
        // (viewer thread, whole server) CPU seconds so far.
        let cpu_s = || {
            let web = threads_cpu_s(towline_server::web::THREAD_NAME);
            (web, web + threads_cpu_s("towline-server"))
        };
        let (mut cpu_unwatched, mut cpu_watched, mut web_cpu_watched) = (Vec::new(), Vec::new(), Vec::new());
        let (mut late_unwatched, mut late_watched) = (LatenessHistogram::default(), LatenessHistogram::default());
        let (mut machine_unwatched, mut machine_watched) = (LatenessHistogram::default(), LatenessHistogram::default());
        let mut frame_rates = Vec::new();
        for _ in 0..rounds {
            for watched in [false, true] {
                let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
                let clients: Vec<_> = if watched {
                    ids.iter()
                        .map(|id| {
                            watchers_rt.spawn(watcher(
                                http,
                                server.tokens.viewer.clone(),
                                id.to_string(),
                                stop.clone(),
                            ))
                        })
                        .collect()
                } else {
                    Vec::new()
                };
                // The watchers connect and get their first frames before the window.
                tokio::time::sleep(Duration::from_millis(300)).await;
                let before = samples_so_far(&server.host);
                let probe = StallProbe::start();
                let ((web0, cpu0), t0) = (cpu_s(), Instant::now());
                tokio::time::sleep(Duration::from_secs_f32(seconds)).await;
                let elapsed = t0.elapsed().as_secs_f64();
                let (web1, cpu1) = cpu_s();
                let cpu = 100.0 * (cpu1 - cpu0) / elapsed;
                if watched {
                    web_cpu_watched.push(100.0 * (web1 - web0) / elapsed);
                }
                let machine = probe.finish().0;
                stop.store(true, std::sync::atomic::Ordering::Relaxed);
                let (late, machine_all, cpus) = if watched {
                    (&mut late_watched, &mut machine_watched, &mut cpu_watched)
                } else {
                    (&mut late_unwatched, &mut machine_unwatched, &mut cpu_unwatched)
                };
                cpus.push(cpu);
                machine_all.merge(&machine);
                for (id, from) in ids.iter().zip(before) {
                    if let Ok(e) = server.host.episode(*id) {
                        late.extend(e.lateness_samples().into_iter().skip(from));
                    }
                }
                for c in clients {
                    let frames = c.await.unwrap_or(0);
                    frame_rates.push(frames as f64 / (f64::from(seconds) + 0.3));
                }
            }
        }
        let ended = ids
            .iter()
            .filter(|id| server.host.episode(**id).map_or(true, |e| e.ended()))
            .count();
        if ended > 0 {
            return Err(format!("{ended} of the {episodes} episodes ended during the run").into());
        }
        for id in ids {
            let _ = server.host.close_episode(id);
        }
        for s in seats {
            let _ = s.await;
        }
        let median = |v: &[f64]| quantile(&mut v.to_vec(), 0.5);
        let (a, b) = (median(&cpu_unwatched), median(&cpu_watched));
        Ok(ViewerBench {
            episodes,
            watchers: episodes,
            seconds,
            rounds,
            added_cpu_percent: 100.0 * (b - a) / a.max(1e-9),
            web_cpu_percent: 100.0 * median(&web_cpu_watched) / a.max(1e-9),
            web_cpu_watched,
            frames_per_watcher_s: if frame_rates.is_empty() {
                0.0
            } else {
                median(&frame_rates)
            },
            cpu_unwatched,
            cpu_watched,
            p99_unwatched_ms: late_unwatched.quantile(0.99),
            p99_watched_ms: late_watched.quantile(0.99),
            machine_p99_unwatched_ms: machine_unwatched.quantile(0.99),
            machine_p99_watched_ms: machine_watched.quantile(0.99),
        })
    })
}
