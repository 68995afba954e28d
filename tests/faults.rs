//! Decentralized control under faults, across processes: agents stalled or
//! cut off from the server (through the `towline-chaos` proxy), against a
//! `towline serve` process.

use towline_chaos::{FaultPlan, Proxy};
use towline_proto::v1 as pb;

use crate::grpc::{self, create};
use crate::util::{assert_exits_ok, spawn_agent, ServerProcess};

fn moving(r: &pb::RobotFrame) -> bool {
    r.command
        .as_ref()
        .is_some_and(|c| c.forward != 0.0 || c.lateral != 0.0 || c.yaw_rate != 0.0)
}

/// A real-time u-turn episode (room to drive for many seconds) for
/// `robots`, watched; agents are started by the caller.
async fn realtime_episode(
    server: &ServerProcess,
    robots: u32,
) -> (
    pb::CreateEpisodeResponse,
    tonic::Streaming<pb::WatchFrame>,
    impl FnMut() -> std::pin::Pin<Box<dyn std::future::Future<Output = ()>>>,
) {
    let mut control = grpc::control(&server.url, Some(&server.operator)).await;
    let created = control
        .create_episode(create("u-turn", robots, 3, pb::ClockMode::RealTime))
        .await
        .expect("create")
        .into_inner();
    let watch = control
        .watch(pb::WatchRequest {
            episode_id: created.episode_id.clone(),
        })
        .await
        .expect("watch")
        .into_inner();
    let id = created.episode_id.clone();
    let close = move || {
        let (mut c, id) = (control.clone(), id.clone());
        Box::pin(async move {
            let _ = c.close_episode(pb::CloseEpisodeRequest { episode_id: id }).await;
        }) as std::pin::Pin<Box<dyn std::future::Future<Output = ()>>>
    };
    (created, watch, close)
}

fn signal(child: &std::process::Child, sig: &str) {
    let ok = std::process::Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .expect("kill")
        .success();
    assert!(ok, "kill {sig} failed");
}

#[test]
fn an_agent_stalled_for_two_seconds_stops_its_robot_and_drives_again_after() {
    let server = ServerProcess::start("stalled-agent");
    tokio::runtime::Runtime::new().expect("runtime").block_on(async {
        // One robot: a stopped teammate in a team is often run into by the
        // load it no longer tows, which would end the episode mid-test.
        let (created, mut watch, mut close) = realtime_episode(&server, 1).await;
        let mut agents: Vec<_> = created
            .seats
            .iter()
            .map(|s| spawn_agent(&server.url, &s.token, &[]))
            .collect();
        let (mut stopped_at, mut resumed_at, mut moving_again) = (None, None, None);
        while let Some(f) = watch.message().await.expect("frame") {
            assert!(f.end.is_none(), "the episode ended at {} s: {:?}", f.time, f.end);
            let r0 = f.robots.iter().find(|r| r.robot_id == 0).expect("robot 0");
            if stopped_at.is_none() && f.time >= 1.0 {
                signal(&agents[0], "-STOP");
                stopped_at = Some(f.time);
            }
            if let Some(t0) = stopped_at {
                let dt = f.time - t0;
                // Past the 0.3 s watchdog (plus a tick), while stalled: zero.
                if (0.45..1.9).contains(&dt) {
                    assert!(!moving(r0), "robot 0 moves {dt:.1} s into its agent's stall");
                }
                if resumed_at.is_none() && dt >= 2.0 {
                    signal(&agents[0], "-CONT");
                    resumed_at = Some(f.time);
                }
            }
            if let Some(t1) = resumed_at {
                if moving(r0) && moving_again.is_none() {
                    moving_again = Some(f.time - t1);
                }
                if f.time - t1 > 1.5 {
                    assert!(r0.connected, "the stalled agent lost its seat");
                    break;
                }
            }
        }
        let again = moving_again.expect("robot 0 never drove again after the stall");
        assert!(
            again < 1.0,
            "robot 0 drove again only {again} s after its agent resumed"
        );
        close().await;
        for a in &mut agents {
            assert_exits_ok(a, 10.0);
        }
    });
}

#[test]
fn a_seat_whose_connection_is_reset_reconnects_and_drives_again() {
    let server = ServerProcess::start("reset-seat");
    tokio::runtime::Runtime::new().expect("runtime").block_on(async {
        let (created, mut watch, mut close) = realtime_episode(&server, 2).await;
        let upstream = server.url.trim_start_matches("http://").to_string();
        // Robot 0's agent dials through a proxy that resets its connection
        // 1.5 s after the proxy starts; robot 1's agent dials directly.
        let plan = FaultPlan {
            windows: vec![FaultPlan::parse_window("reset@1.5").expect("window")],
            ..FaultPlan::default()
        };
        let proxy = Proxy::start("127.0.0.1:0".parse().expect("addr"), upstream, plan)
            .await
            .expect("proxy");
        let seat = |r: u32| created.seats.iter().find(|s| s.robot_id == r).expect("seat");
        let mut agents = vec![
            spawn_agent(&format!("http://{}", proxy.local_addr()), &seat(0).token, &[]),
            spawn_agent(&server.url, &seat(1).token, &[]),
        ];
        let mut moving_after_reset = 0;
        while let Some(f) = watch.message().await.expect("frame") {
            assert!(f.end.is_none(), "the episode ended at {} s: {:?}", f.time, f.end);
            if proxy.stats().resets == 0 {
                continue;
            }
            let r0 = f.robots.iter().find(|r| r.robot_id == 0).expect("robot 0");
            if r0.connected && moving(r0) {
                moving_after_reset += 1;
            }
            if moving_after_reset >= 10 {
                break;
            }
            assert!(f.time < 15.0, "robot 0 did not drive again after the reset");
        }
        let stats = proxy.stats();
        assert_eq!(stats.resets, 1, "{stats:?}");
        assert!(stats.connections >= 2, "the agent never reconnected: {stats:?}");
        close().await;
        for a in &mut agents {
            assert_exits_ok(a, 10.0);
        }
    });
}
