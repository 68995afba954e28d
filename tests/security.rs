//! The server under misuse: credentials used where they do not belong,
//! repeated bad credentials, oversized messages and silent streams, against
//! a `towline serve` process (TLS-only mode is in `service`).

// Ok values of streaming calls are not Debug, so `expect_err` cannot be used.
#![allow(clippy::err_expect)]

use std::time::{Duration, Instant};

use tonic::{Code, Request};
use towline_proto::v1 as pb;

use crate::grpc::{self, create, open_seat};
use crate::util::{fresh_dir, ServerProcess};

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Runtime::new().expect("runtime")
}

#[test]
fn a_seat_token_opens_nothing_of_another_episode() {
    let server = ServerProcess::start("foreign-episode");
    rt().block_on(async {
        let mut control = grpc::control(&server.url, Some(&server.operator)).await;
        let a = control
            .create_episode(create("random", 1, 1, pb::ClockMode::Lockstep))
            .await
            .expect("a")
            .into_inner();
        let b = control
            .create_episode(create("random", 1, 2, pb::ClockMode::Lockstep))
            .await
            .expect("b")
            .into_inner();
        // A's seat token asking for B's seat.
        let (_tx, rx) = tokio::sync::mpsc::channel::<pb::SeatCommand>(1);
        let mut req = Request::new(tokio_stream::wrappers::ReceiverStream::new(rx));
        req.metadata_mut()
            .insert("x-towline-episode-id", b.episode_id.parse().expect("metadata"));
        let err = grpc::seat(&server.url, Some(&a.seats[0].token))
            .await
            .drive(req)
            .await
            .err()
            .expect("refused");
        assert_eq!(err.code(), Code::PermissionDenied, "{err}");
        assert!(err.message().starts_with("x-towline-episode-id:"), "{}", err.message());
        // Nor B's state through the control plane.
        let mut as_seat = grpc::control(&server.url, Some(&a.seats[0].token)).await;
        let err = as_seat
            .get_episode(pb::GetEpisodeRequest {
                episode_id: b.episode_id.clone(),
            })
            .await
            .err()
            .expect("refused");
        assert_eq!(err.code(), Code::PermissionDenied);
        // B is untouched: its own token still opens its seat.
        assert!(open_seat(&server.url, &b.seats[0].token, None).await.is_ok());
    });
}

#[test]
fn repeated_bad_tokens_lock_the_address_out_for_a_while() {
    let server = ServerProcess::start_in(fresh_dir("bad-tokens"), "bad-tokens", &["--max-bad-credentials", "5"]);
    rt().block_on(async {
        for k in 0..5 {
            let mut c = grpc::control(&server.url, Some(&format!("guess{k:028}"))).await;
            let err = c.list_episodes(pb::ListEpisodesRequest {}).await.err().expect("bad");
            assert_eq!(err.code(), Code::Unauthenticated, "guess {k}: {err}");
        }
        // Now even the right token is refused from this address, unchecked.
        let mut op = grpc::control(&server.url, Some(&server.operator)).await;
        let err = op
            .list_episodes(pb::ListEpisodesRequest {})
            .await
            .err()
            .expect("locked");
        assert_eq!(err.code(), Code::ResourceExhausted, "{err}");
        assert!(err.message().contains("too many bad credentials"), "{}", err.message());
        // After the 10 s lockout it works again.
        tokio::time::sleep(Duration::from_secs(11)).await;
        assert!(op.list_episodes(pb::ListEpisodesRequest {}).await.is_ok());
    });
}

#[test]
fn an_oversized_message_is_refused_naming_the_limit_and_the_server_goes_on() {
    let server = ServerProcess::start_in(fresh_dir("oversized"), "oversized", &["--max-message-bytes", "1000000"]);
    rt().block_on(async {
        let mut control = grpc::control(&server.url, Some(&server.operator)).await;
        let huge = format!("{{\"name\": \"{}\"}}", "x".repeat(2_000_000));
        let err = control
            .create_episode(pb::CreateEpisodeRequest {
                scenario: Some(pb::create_episode_request::Scenario::ScenarioJson(huge)),
                robots: 1,
                ..Default::default()
            })
            .await
            .err()
            .expect("too large");
        assert_eq!(err.code(), Code::OutOfRange, "{err}");
        assert!(
            err.message().contains("the limit is: 1000000 bytes"),
            "{}",
            err.message()
        );
        // The server still serves.
        let ok = control
            .create_episode(create("random", 1, 1, pb::ClockMode::Lockstep))
            .await;
        assert!(ok.is_ok(), "{ok:?}");
    });
}

#[test]
fn a_seat_that_never_answers_is_timed_out_and_its_robot_stops() {
    let server = ServerProcess::start_in(fresh_dir("idle-seat"), "idle-seat", &["--seat-idle-timeout", "0.5"]);
    rt().block_on(async {
        let mut control = grpc::control(&server.url, Some(&server.operator)).await;
        let created = control
            .create_episode(create("random", 1, 1, pb::ClockMode::RealTime))
            .await
            .expect("create")
            .into_inner();
        let (_tx, mut updates) = open_seat(&server.url, &created.seats[0].token, None)
            .await
            .expect("seat");
        let opened = Instant::now();
        // Observations arrive; we never answer.
        let err = loop {
            match updates.message().await {
                Ok(Some(_)) => assert!(opened.elapsed() < Duration::from_secs(5), "never timed out"),
                Ok(None) => panic!("the stream ended without a status"),
                Err(e) => break e,
            }
        };
        assert_eq!(err.code(), Code::DeadlineExceeded, "{err}");
        assert!(err.message().starts_with("seat: no command"), "{}", err.message());
        let waited = opened.elapsed();
        assert!(waited >= Duration::from_millis(450), "timed out after {waited:?}");
        // The robot is counted as disconnected (the server lets go of the
        // seat just after the status is sent) and the seat opens again.
        let deadline = Instant::now() + Duration::from_secs(3);
        loop {
            let info = control
                .get_episode(pb::GetEpisodeRequest {
                    episode_id: created.episode_id.clone(),
                })
                .await
                .expect("get")
                .into_inner()
                .episode
                .expect("info");
            if info.connected.is_empty() {
                break;
            }
            assert!(Instant::now() < deadline, "still connected: {:?}", info.connected);
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        assert!(open_seat(&server.url, &created.seats[0].token, None).await.is_ok());
    });
}
