//! Property test of every RPC against a `towline serve` process: random,
//! NaN, infinite, huge and garbage requests. The server never panics or
//! dies, every error is a status other than UNKNOWN with a message that
//! names the problem (`field: problem`), and typed requests never get
//! INTERNAL. Undecodable bytes get INTERNAL from the codec, naming the
//! decode error.

use std::collections::BTreeMap;

use prost::bytes::{Buf, BufMut};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use tonic::codec::{Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};
use tonic::{Code, Request, Status};
use towline_proto::v1 as pb;

use crate::grpc::{self, create};
use crate::util::{fresh_dir, ServerProcess};

fn f32_value(rng: &mut Pcg64) -> f32 {
    match rng.random_range(0..10) {
        0 => f32::NAN,
        1 => f32::INFINITY,
        2 => f32::NEG_INFINITY,
        3 => 0.0,
        4 => -0.0,
        5 => 1e30 * if rng.random() { 1.0 } else { -1.0 },
        6 => f32::from_bits(rng.random()),
        7 => f32::MIN_POSITIVE,
        _ => rng.random_range(-10.0..10.0),
    }
}

fn u32_value(rng: &mut Pcg64) -> u32 {
    match rng.random_range(0..8) {
        0 => 0,
        1 => 1,
        2 => 2,
        3 => 4,
        4 => 12,
        5 => 13,
        6 => u32::MAX,
        _ => rng.random(),
    }
}

fn u64_value(rng: &mut Pcg64) -> u64 {
    match rng.random_range(0..3) {
        0 => 0,
        1 => u64::MAX,
        _ => rng.random(),
    }
}

fn text(rng: &mut Pcg64, known: &[String]) -> String {
    match rng.random_range(0..9) {
        0 => String::new(),
        1 | 2 if !known.is_empty() => known[rng.random_range(0..known.len())].clone(),
        3 => format!("ep-{}", rng.random::<u64>()),
        4 => format!("batch-{}", rng.random::<u32>()),
        5 => "ep-99999999999999999999999".into(),
        6 => "x".repeat(rng.random_range(0..20_000)),
        7 => (0..rng.random_range(1..40)).map(|_| rng.random::<char>()).collect(),
        _ => ["random", "narrow-gap", "u-turn", "l-turn", "nowhere"][rng.random_range(0..5)].into(),
    }
}

fn scenario_json(rng: &mut Pcg64) -> String {
    let base =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/narrow-gap.json")).expect("scenario");
    match rng.random_range(0..4) {
        0 => base,
        1 => base[..rng.random_range(0..base.len())].to_string(),
        2 => base.replacen(
            char::from_digit(rng.random_range(0..10), 10).unwrap_or('1'),
            ["NaN", "-1e39", "1e39", "null", "\"x\""][rng.random_range(0..5)],
            1,
        ),
        _ => format!("{{\"arena\": {{\"width\": {}, \"height\": 1e30}}}}", f32_value(rng)),
    }
}

fn randomization(rng: &mut Pcg64) -> Option<pb::Randomization> {
    rng.random_bool(0.5).then(|| {
        let mut range = || {
            Some(pb::Range {
                lo: f32_value(rng),
                hi: f32_value(rng),
            })
        };
        pb::Randomization {
            friction: range(),
            load_mass: range(),
            cable_length: range(),
            ..Default::default()
        }
    })
}

fn twist(rng: &mut Pcg64) -> pb::Twist {
    pb::Twist {
        forward: f32_value(rng),
        lateral: f32_value(rng),
        yaw_rate: f32_value(rng),
    }
}

/// Sends bytes as they are, reads bytes back.
#[derive(Clone, Copy, Default)]
struct RawCodec;

impl Codec for RawCodec {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = RawCodec;
    type Decoder = RawCodec;
    fn encoder(&mut self) -> Self::Encoder {
        RawCodec
    }
    fn decoder(&mut self) -> Self::Decoder {
        RawCodec
    }
}

impl Encoder for RawCodec {
    type Item = Vec<u8>;
    type Error = Status;
    fn encode(&mut self, item: Vec<u8>, dst: &mut EncodeBuf<'_>) -> Result<(), Status> {
        dst.put_slice(&item);
        Ok(())
    }
}

impl Decoder for RawCodec {
    type Item = Vec<u8>;
    type Error = Status;
    fn decode(&mut self, src: &mut DecodeBuf<'_>) -> Result<Option<Vec<u8>>, Status> {
        let mut v = vec![0; src.remaining()];
        src.copy_to_slice(&mut v);
        Ok(Some(v))
    }
}

/// Tallies answers and checks each error.
#[derive(Default)]
struct Tally {
    codes: BTreeMap<String, usize>,
    inputs: usize,
}

impl Tally {
    fn check<T>(&mut self, what: &str, r: Result<T, Status>, garbage: bool) {
        self.inputs += 1;
        let code = match &r {
            Ok(_) => "OK".to_string(),
            Err(s) => format!("{:?}", s.code()),
        };
        *self.codes.entry(code).or_default() += 1;
        let Err(s) = r else { return };
        assert_ne!(s.code(), Code::Unknown, "{what}: UNKNOWN: {}", s.message());
        assert!(!s.message().trim().is_empty(), "{what}: {:?} with no message", s.code());
        if !garbage {
            assert_ne!(s.code(), Code::Internal, "{what}: INTERNAL: {}", s.message());
        }
        if s.code() == Code::InvalidArgument {
            let field = s.message().split(": ").next().unwrap_or("");
            assert!(
                s.message().contains(": ") && !field.is_empty() && field.len() < 80,
                "{what}: INVALID_ARGUMENT that names no field: {}",
                s.message()
            );
        }
    }
}

#[test]
fn random_nan_huge_and_garbage_requests_never_break_the_server() {
    let mut server = ServerProcess::start_in(
        fresh_dir("hardening"),
        "hardening",
        &["--max-bad-credentials", "1000000"],
    );
    let rt = tokio::runtime::Runtime::new().expect("runtime");
    let tally = rt.block_on(async {
        let mut rng = Pcg64::seed_from_u64(42);
        let mut control = grpc::control(&server.url, Some(&server.operator)).await;
        let mut training = grpc::training(&server.url, Some(&server.trainer)).await;
        let mut tally = Tally::default();
        let mut episodes: Vec<String> = Vec::new();
        let mut batches: Vec<String> = Vec::new();
        let mut seats: Vec<String> = Vec::new();
        // A few real ones for the random requests to hit.
        for seed in 0..3 {
            let c = control
                .create_episode(create("random", 2, seed, pb::ClockMode::Lockstep))
                .await
                .expect("create")
                .into_inner();
            episodes.push(c.episode_id);
            seats.extend(c.seats.into_iter().map(|s| s.token));
        }
        let b = training
            .create_batch(pb::CreateBatchRequest {
                scenario: Some(pb::create_batch_request::Scenario::ScenarioName("random".into())),
                robots: 2,
                episodes: 2,
                ..Default::default()
            })
            .await
            .expect("batch")
            .into_inner();
        batches.push(b.batch_id);
        for round in 0..5000 {
            match rng.random_range(0..9) {
                0 => {
                    let scenario = if rng.random() {
                        pb::create_episode_request::Scenario::ScenarioName(text(&mut rng, &[]))
                    } else {
                        pb::create_episode_request::Scenario::ScenarioJson(scenario_json(&mut rng))
                    };
                    let req = pb::CreateEpisodeRequest {
                        scenario: rng.random_bool(0.9).then_some(scenario),
                        robots: u32_value(&mut rng),
                        seed: u64_value(&mut rng),
                        clock: rng.random_range(-1..4),
                        control_rate_hz: f32_value(&mut rng),
                        watchdog_s: f32_value(&mut rng),
                        lockstep_deadline_s: f32_value(&mut rng),
                        randomization: randomization(&mut rng),
                        record: false,
                        min_robot_gap: rng.random_bool(0.5).then(|| f32_value(&mut rng)),
                        force_limit: rng.random_range(-1..4),
                    };
                    let r = control.create_episode(req).await;
                    if let Ok(c) = &r {
                        // Keep the server under its episode limit.
                        let _ = control
                            .close_episode(pb::CloseEpisodeRequest {
                                episode_id: c.get_ref().episode_id.clone(),
                            })
                            .await;
                    }
                    tally.check("CreateEpisode", r, false);
                }
                1 => {
                    let id = text(&mut rng, &episodes);
                    let r = control.get_episode(pb::GetEpisodeRequest { episode_id: id }).await;
                    tally.check("GetEpisode", r, false);
                }
                2 => {
                    use pb::inject_event_request::Event;
                    let event = match rng.random_range(0..5) {
                        0 => Some(Event::Push(pb::Push {
                            robot_id: u32_value(&mut rng),
                            dx: f32_value(&mut rng),
                            dy: f32_value(&mut rng),
                            duration_s: f32_value(&mut rng),
                        })),
                        1 => Some(Event::AddLoadMass(pb::AddLoadMass {
                            kg: f32_value(&mut rng),
                        })),
                        2 => Some(Event::RemoveRobot(pb::RemoveRobot {
                            robot_id: u32_value(&mut rng),
                        })),
                        3 => Some(Event::AddRobot(pb::AddRobot {})),
                        _ => None,
                    };
                    let r = control
                        .inject_event(pb::InjectEventRequest {
                            episode_id: text(&mut rng, &episodes),
                            event,
                        })
                        .await;
                    tally.check("InjectEvent", r, false);
                }
                3 => {
                    let r = control
                        .watch(pb::WatchRequest {
                            episode_id: text(&mut rng, &episodes),
                        })
                        .await;
                    tally.check("Watch", r, false);
                }
                4 => {
                    let req = pb::CreateBatchRequest {
                        scenario: Some(pb::create_batch_request::Scenario::ScenarioName(text(&mut rng, &[]))),
                        robots: u32_value(&mut rng),
                        episodes: u32_value(&mut rng).min(if rng.random() { 4 } else { u32::MAX }),
                        seed_base: u64_value(&mut rng),
                        threads: u32_value(&mut rng),
                        randomization: randomization(&mut rng),
                        min_robot_gap: rng.random_bool(0.5).then(|| f32_value(&mut rng)),
                        force_limit: rng.random_range(-1..4),
                    };
                    let r = training.create_batch(req).await;
                    if let Ok(b) = &r {
                        let _ = training
                            .close_batch(pb::CloseBatchRequest {
                                batch_id: b.get_ref().batch_id.clone(),
                            })
                            .await;
                    }
                    tally.check("CreateBatch", r, false);
                }
                5 => {
                    let n = [0, 1, 4, 5, 100][rng.random_range(0..5)];
                    let actions = (0..n).map(|_| twist(&mut rng)).collect();
                    let r = training
                        .step_batch(pb::StepBatchRequest {
                            batch_id: text(&mut rng, &batches),
                            actions,
                        })
                        .await;
                    tally.check("StepBatch", r, false);
                }
                6 => {
                    let seeds = (0..rng.random_range(0..4)).map(|_| u64_value(&mut rng)).collect();
                    let r = training
                        .reset_batch(pb::ResetBatchRequest {
                            batch_id: text(&mut rng, &batches),
                            seeds,
                        })
                        .await;
                    tally.check("ResetBatch", r, false);
                }
                7 => {
                    // A seat (real or made-up token) sent random commands.
                    // Metadata must be visible ASCII, or the client refuses to send it.
                    let token: String = text(&mut rng, &seats)
                        .chars()
                        .filter(|c| c.is_ascii_graphic())
                        .take(4000)
                        .collect();
                    let commands: Vec<pb::SeatCommand> = (0..rng.random_range(1..4))
                        .map(|_| pb::SeatCommand {
                            tick: u64_value(&mut rng),
                            twist: rng.random_bool(0.9).then(|| twist(&mut rng)),
                        })
                        .collect();
                    let mut seat = grpc::seat(&server.url, Some(&token)).await;
                    let r = seat.drive(Request::new(tokio_stream::iter(commands))).await;
                    match r {
                        Ok(resp) => {
                            let mut stream = resp.into_inner();
                            // Read until the stream ends or errs (briefly).
                            for _ in 0..3 {
                                let next =
                                    tokio::time::timeout(std::time::Duration::from_millis(200), stream.message()).await;
                                match next {
                                    Ok(Ok(Some(_))) => continue,
                                    Ok(Ok(None)) | Err(_) => break,
                                    Ok(Err(s)) => {
                                        tally.check("Drive (stream)", Err::<(), _>(s), false);
                                        break;
                                    }
                                }
                            }
                            tally.check("Drive", Ok::<(), Status>(()), false);
                        }
                        Err(s) => tally.check("Drive", Err::<(), _>(s), false),
                    }
                }
                _ => {
                    // Bytes that are not the message, to every unary method.
                    let methods = [
                        "/towline.v1.Control/CreateEpisode",
                        "/towline.v1.Control/GetEpisode",
                        "/towline.v1.Control/CloseEpisode",
                        "/towline.v1.Control/InjectEvent",
                        "/towline.v1.Training/CreateBatch",
                        "/towline.v1.Training/StepBatch",
                        "/towline.v1.Training/ResetBatch",
                    ];
                    let path = methods[rng.random_range(0..methods.len())];
                    let token = if path.contains("Training") {
                        &server.trainer
                    } else {
                        &server.operator
                    };
                    let bytes: Vec<u8> = (0..rng.random_range(0..200)).map(|_| rng.random()).collect();
                    let mut req = Request::new(bytes);
                    req.metadata_mut()
                        .insert("authorization", format!("Bearer {token}").parse().expect("metadata"));
                    let mut client = tonic::client::Grpc::new(grpc::channel(&server.url).await);
                    client.ready().await.expect("ready");
                    let r = client
                        .unary(
                            req,
                            tonic::codegen::http::uri::PathAndQuery::from_static(path),
                            RawCodec,
                        )
                        .await;
                    tally.check(path, r, true);
                }
            }
            if round % 100 == 0 {
                assert!(server.alive(), "the server died by round {round}");
            }
        }
        // Still serving, and the real episodes are intact.
        for id in &episodes {
            control
                .get_episode(pb::GetEpisodeRequest { episode_id: id.clone() })
                .await
                .expect("a real episode survives");
        }
        tally
    });
    assert!(server.alive(), "the server died");
    println!("{} requests: {:?}", tally.inputs, tally.codes);
    assert!(tally.inputs >= 5000);
    assert!(
        tally.codes.get("OK").copied().unwrap_or(0) > 0,
        "some requests should pass"
    );
    assert!(tally.codes.get("InvalidArgument").copied().unwrap_or(0) > 100);
}
