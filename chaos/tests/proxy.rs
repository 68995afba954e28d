//! The proxy's faults, measured on real loopback sockets against an echo
//! server.

#![allow(clippy::unwrap_used)] // a failed setup step is the test failing

use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use towline_chaos::{FaultPlan, Proxy};

/// An echo server; returns its address.
async fn echo() -> String {
    let l = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = l.local_addr().unwrap().to_string();
    tokio::spawn(async move {
        while let Ok((mut s, _)) = l.accept().await {
            tokio::spawn(async move {
                let mut buf = vec![0u8; 65536];
                while let Ok(n) = s.read(&mut buf).await {
                    if n == 0 || s.write_all(&buf[..n]).await.is_err() {
                        break;
                    }
                }
            });
        }
    });
    addr
}

async fn proxy(plan: FaultPlan) -> (Proxy, TcpStream) {
    let p = Proxy::start("127.0.0.1:0".parse().unwrap(), echo().await, plan)
        .await
        .unwrap();
    let c = TcpStream::connect(p.local_addr()).await.unwrap();
    c.set_nodelay(true).unwrap();
    (p, c)
}

/// Sends `msg` and reads it back; returns the round-trip time.
async fn round_trip(c: &mut TcpStream, msg: &[u8]) -> std::io::Result<Duration> {
    let t = Instant::now();
    c.write_all(msg).await?;
    let mut back = vec![0u8; msg.len()];
    c.read_exact(&mut back).await?;
    assert_eq!(back, msg);
    Ok(t.elapsed())
}

#[tokio::test]
async fn latency_and_jitter_delay_each_direction_and_keep_order() {
    let (_p, mut c) = proxy(FaultPlan {
        latency_ms: 50.0,
        jitter_ms: 20.0,
        ..FaultPlan::default()
    })
    .await;
    for k in 0..5u8 {
        let rtt = round_trip(&mut c, &[k; 100]).await.unwrap();
        // 50 ms each way, plus up to 20 ms jitter each way.
        assert!(rtt >= Duration::from_millis(100), "round trip {rtt:?}");
        assert!(rtt < Duration::from_millis(400), "round trip {rtt:?}");
    }
    // Many small writes arrive in order despite jitter.
    let msg: Vec<u8> = (0..=255).collect();
    c.write_all(&msg[..128]).await.unwrap();
    c.write_all(&msg[128..]).await.unwrap();
    let mut back = vec![0u8; 256];
    c.read_exact(&mut back).await.unwrap();
    assert_eq!(back, msg);
}

#[tokio::test]
async fn bandwidth_limits_throughput() {
    let (p, mut c) = proxy(FaultPlan {
        bandwidth_bytes_per_s: 100_000,
        ..FaultPlan::default()
    })
    .await;
    // 30 kB up and 30 kB down at 100 kB/s each way: ≥ 0.3 s.
    let rtt = round_trip(&mut c, &vec![7u8; 30_000]).await.unwrap();
    assert!(rtt >= Duration::from_millis(290), "took {rtt:?}");
    assert_eq!(p.stats().bytes_up, 30_000);
}

#[tokio::test]
async fn a_stall_holds_bytes_until_it_ends_and_loses_none() {
    let before_start = Instant::now();
    let (p, mut c) = proxy(FaultPlan {
        windows: vec![FaultPlan::parse_window("stall@0.3+1").unwrap()],
        ..FaultPlan::default()
    })
    .await;
    round_trip(&mut c, b"before").await.unwrap();
    tokio::time::sleep_until((before_start + Duration::from_millis(400)).into()).await;
    let sent = before_start.elapsed();
    round_trip(&mut c, b"during").await.unwrap();
    // Sent inside the window, back no earlier than its end (1.3 s after the
    // proxy started, which was after `before_start`).
    assert!(sent < Duration::from_millis(1300), "sent at {sent:?}, after the window");
    assert!(
        before_start.elapsed() >= Duration::from_millis(1300),
        "came back at {:?}",
        before_start.elapsed()
    );
    assert_eq!(p.stats().bytes_dropped, 0);
}

#[tokio::test]
async fn a_reset_breaks_open_connections_and_new_ones_work() {
    let (p, mut c) = proxy(FaultPlan {
        windows: vec![FaultPlan::parse_window("reset@1").unwrap()],
        ..FaultPlan::default()
    })
    .await;
    round_trip(&mut c, b"hello").await.unwrap();
    tokio::time::sleep(Duration::from_millis(1200)).await;
    let err = round_trip(&mut c, b"again").await.unwrap_err();
    assert!(
        matches!(
            err.kind(),
            std::io::ErrorKind::ConnectionReset | std::io::ErrorKind::UnexpectedEof | std::io::ErrorKind::BrokenPipe
        ),
        "{err:?}"
    );
    assert_eq!(p.stats().resets, 1);
    let mut fresh = TcpStream::connect(p.local_addr()).await.unwrap();
    round_trip(&mut fresh, b"fresh").await.unwrap();
    assert_eq!(p.stats().connections, 2);
}

#[tokio::test]
async fn a_blackhole_drops_bytes_then_resets() {
    let before_start = Instant::now();
    let (p, mut c) = proxy(FaultPlan {
        windows: vec![FaultPlan::parse_window("blackhole@0.2+1").unwrap()],
        ..FaultPlan::default()
    })
    .await;
    tokio::time::sleep_until((before_start + Duration::from_millis(300)).into()).await;
    c.write_all(b"lost").await.unwrap();
    assert!(
        before_start.elapsed() < Duration::from_millis(1200),
        "written after the window"
    );
    let mut buf = [0u8; 4];
    let read = tokio::time::timeout(Duration::from_millis(250), c.read(&mut buf)).await;
    assert!(read.is_err(), "nothing comes back from a blackhole: {read:?}");
    assert_eq!(p.stats().bytes_dropped, 4);
    // At its end (1.2 s) the connection is reset.
    let r = tokio::time::timeout(Duration::from_secs(2), c.read(&mut buf))
        .await
        .unwrap();
    assert!(matches!(r, Ok(0) | Err(_)), "{r:?}");
    assert_eq!(p.stats().resets, 1);
}
