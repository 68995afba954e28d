//! The web viewer in a real browser: headless Chromium (Debian's
//! `chromium`), driven over the DevTools protocol, against a real server
//! process whose lockstep episode real agent processes drive.

use std::io::{BufRead, Read, Write};
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{json, Value};
use towline_chaos::{FaultPlan, Proxy};
use towline_proto::v1 as pb;

use crate::grpc::{self, create};
use crate::util::{assert_exits_ok, fresh_dir, spawn_agent, ServerProcess};

/// Debian's Chromium, installed through apt when it is missing (as
/// `.ci/run` does), so the test runs as written on a fresh machine.
fn chromium() -> &'static str {
    const PATH: &str = "/usr/bin/chromium";
    if !std::path::Path::new(PATH).exists() {
        let installed = Command::new("sh")
            .args(["-c", "apt-get update -qq && apt-get install -y -qq chromium"])
            .stdout(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        assert!(
            installed,
            "the viewer test needs Debian's chromium: `apt-get install chromium` failed"
        );
    }
    PATH
}

/// A headless Chromium, killed on drop, with one page to drive.
struct Browser {
    child: Child,
    _profile: std::path::PathBuf,
    page: tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<TcpStream>>,
    next_id: u64,
}

impl Browser {
    /// Starts Chromium on `url` and attaches to its page.
    fn open(url: &str, profile: std::path::PathBuf) -> Self {
        let mut child = Command::new(chromium())
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-dev-shm-usage",
                "--remote-debugging-port=0",
                "--window-size=1280,900",
            ])
            .arg(format!("--user-data-dir={}", profile.display()))
            .arg(url)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start chromium");
        // "DevTools listening on ws://127.0.0.1:PORT/devtools/browser/…"
        let stderr = child.stderr.take().expect("stderr");
        let mut lines = std::io::BufReader::new(stderr).lines();
        let port = loop {
            let line = lines
                .next()
                .expect("chromium printed its DevTools address")
                .expect("text");
            if let Some(rest) = line.strip_prefix("DevTools listening on ws://127.0.0.1:") {
                break rest.split('/').next().expect("port").to_string();
            }
        };
        std::thread::spawn(move || for _ in lines {});
        let deadline = Instant::now() + Duration::from_secs(20);
        let ws = loop {
            let targets: Value =
                serde_json::from_str(&http_get(&format!("127.0.0.1:{port}"), "/json/list")).expect("targets");
            let page = targets
                .as_array()
                .and_then(|t| t.iter().find(|t| t["type"] == "page"))
                .and_then(|t| t["webSocketDebuggerUrl"].as_str().map(str::to_string));
            if let Some(ws) = page {
                break ws;
            }
            assert!(Instant::now() < deadline, "chromium opened no page");
            std::thread::sleep(Duration::from_millis(100));
        };
        let (page, _) = tungstenite::connect(ws).expect("connect to the page");
        Self {
            child,
            _profile: profile,
            page,
            next_id: 1,
        }
    }

    /// Sends one DevTools command and returns its result.
    fn call(&mut self, method: &str, params: Value) -> Value {
        let id = self.next_id;
        self.next_id += 1;
        let msg = json!({ "id": id, "method": method, "params": params }).to_string();
        self.page.send(tungstenite::Message::text(msg)).expect("send");
        loop {
            let reply = self.page.read().expect("read");
            let Ok(text) = reply.to_text() else { continue };
            let v: Value = serde_json::from_str(text).expect("json");
            if v["id"] == id {
                assert!(v.get("error").is_none(), "{method}: {v}");
                return v["result"].clone();
            }
        }
    }

    /// The value of a JavaScript expression in the page.
    fn eval(&mut self, expression: &str) -> Value {
        self.call(
            "Runtime.evaluate",
            json!({ "expression": expression, "returnByValue": true }),
        )["result"]["value"]
            .clone()
    }

    /// The text of the element with id `id`.
    fn text(&mut self, id: &str) -> String {
        self.eval(&format!("document.getElementById('{id}').textContent"))
            .as_str()
            .unwrap_or_default()
            .to_string()
    }

    /// Waits up to `secs` for `ok` of the text of element `id`.
    fn wait_text(&mut self, id: &str, secs: f32, ok: impl Fn(&str) -> bool) -> String {
        let deadline = Instant::now() + Duration::from_secs_f32(secs);
        loop {
            let t = self.text(id);
            if ok(&t) || Instant::now() > deadline {
                return t;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// A screenshot: its pixels' RGB values.
    fn screenshot(&mut self) -> Vec<[u8; 3]> {
        use base64::Engine;
        let data = self.call("Page.captureScreenshot", json!({ "format": "png" }))["data"]
            .as_str()
            .expect("png data")
            .to_string();
        let bytes = base64::engine::general_purpose::STANDARD.decode(data).expect("base64");
        let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut reader = decoder.read_info().expect("png");
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).expect("frame");
        buf.truncate(info.buffer_size());
        let channels = match info.color_type {
            png::ColorType::Rgb => 3,
            png::ColorType::Rgba => 4,
            other => panic!("a screenshot in {other:?}"),
        };
        buf.chunks(channels).map(|p| [p[0], p[1], p[2]]).collect()
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A plain HTTP/1.1 GET on loopback: the body (read to its Content-Length,
/// or to the end when it has none).
fn http_get(addr: &str, path: &str) -> String {
    let mut s = TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(10))).expect("timeout");
    write!(s, "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").expect("write");
    let mut reader = std::io::BufReader::new(s);
    let mut length = None;
    loop {
        let mut line = String::new();
        reader.read_line(&mut line).expect("header");
        let line = line.trim_end();
        if line.is_empty() {
            break;
        }
        if let Some((name, value)) = line.split_once(':') {
            if name.eq_ignore_ascii_case("content-length") {
                length = value.trim().parse::<usize>().ok();
            }
        }
    }
    let mut body = Vec::new();
    match length {
        Some(n) => {
            body.resize(n, 0);
            reader.read_exact(&mut body).expect("body");
        }
        None => {
            reader.read_to_end(&mut body).expect("body");
        }
    }
    String::from_utf8_lossy(&body).into_owned()
}

/// Pixels of exactly `rgb`.
fn count_colour(pixels: &[[u8; 3]], rgb: [u8; 3]) -> usize {
    pixels.iter().filter(|p| **p == rgb).count()
}

/// The load's colour on the page (style of `towline render`).
const LOAD_RGB: [u8; 3] = [150, 95, 45];

#[test]
fn the_viewer_draws_a_live_episode_refuses_a_wrong_token_and_replays_the_end() {
    let server = ServerProcess::start_in(fresh_dir("viewer"), "viewer", &["--http", "127.0.0.1:0"]);
    let http = server.http.clone().expect("the viewer's address");
    tokio::runtime::Runtime::new().expect("runtime").block_on(async {
        let mut control = grpc::control(&server.url, Some(&server.operator)).await;
        let created = control
            .create_episode(pb::CreateEpisodeRequest {
                record: true,
                ..create("random", 2, 7, pb::ClockMode::Lockstep)
            })
            .await
            .expect("create")
            .into_inner();
        let id = created.episode_id.clone();
        // The agents dial through a proxy that delays every packet 40 ms, so
        // the lockstep episode ticks at a pace a person (and a screenshot)
        // can follow.
        let upstream = server.url.trim_start_matches("http://").to_string();
        let plan = FaultPlan {
            latency_ms: 40.0,
            ..FaultPlan::default()
        };
        let proxy = Proxy::start("127.0.0.1:0".parse().expect("addr"), upstream, plan)
            .await
            .expect("proxy");
        let via = format!("http://{}", proxy.local_addr());
        let seats: Vec<String> = created.seats.iter().map(|s| s.token.clone()).collect();

        let page = format!("{http}/#token={}&episode={id}", server.viewer);
        let dir = server.dir.clone();
        let shown = id.clone();
        let (live, blank, load_pixels, mut agents) = tokio::task::spawn_blocking(move || {
            let mut b = Browser::open(&page, dir.join("chromium-profile"));
            // The agents start once the page shows the episode, so however
            // slowly the browser starts, the episode is still running.
            b.wait_text("episode-id", 60.0, |t| t == shown);
            let agents: Vec<Child> = seats.iter().map(|t| spawn_agent(&via, t, &[])).collect();
            let first = b.wait_text("tick", 30.0, |t| t.parse::<u64>().is_ok_and(|n| n > 0));
            std::thread::sleep(Duration::from_millis(1500));
            let later = b.text("tick");
            let live = (b.text("episode-id"), b.text("robot-count"), first, later);
            let pixels = b.screenshot();
            let blank = pixels.iter().all(|p| *p == pixels[0]);
            (live, blank, count_colour(&pixels, LOAD_RGB), agents)
        })
        .await
        .expect("browser");
        let (shown_id, robots, first, later) = live;
        assert_eq!(shown_id, id);
        assert_eq!(robots, "2");
        let (first, later): (u64, u64) = (first.parse().expect("tick"), later.parse().expect("tick"));
        assert!(later > first, "the tick shown did not advance: {first} then {later}");
        assert!(!blank, "the screenshot is blank");
        // The 0.5 m load at the page's scale covers hundreds of pixels.
        assert!(load_pixels > 200, "only {load_pixels} pixels of the load's colour");

        // A wrong token: an error on the page and no frames.
        let wrong = format!("{http}/#token=not-a-token&episode={id}");
        let dir = server.dir.clone();
        let (error, tick) = tokio::task::spawn_blocking(move || {
            let mut b = Browser::open(&wrong, dir.join("chromium-wrong"));
            let error = b.wait_text("error", 10.0, |t| !t.is_empty());
            std::thread::sleep(Duration::from_millis(500));
            (error, b.text("tick"))
        })
        .await
        .expect("browser");
        assert!(error.contains("unknown or expired token"), "{error:?}");
        assert_eq!(tick, "–", "frames were drawn for a wrong token");

        // The episode runs to its end; its replay, opened in the page, ends
        // on the episode's own last tick and cause.
        let mut watch = grpc::watch(&mut control, &id).await;
        let last = grpc::final_frame(&mut watch).await;
        for a in &mut agents {
            assert_exits_ok(a, 10.0);
        }
        let cause = pb::EndCause::try_from(last.end.expect("end").cause).expect("cause");
        let want_end = match cause {
            pb::EndCause::Goal => "goal",
            pb::EndCause::Timeout => "timeout",
            pb::EndCause::Collision => "collision",
            other => panic!("unexpected end {other:?}"),
        };
        let replay = format!("{http}/#token={}&replay={id}", server.viewer);
        let dir = server.dir.clone();
        let (tick, end, slider) = tokio::task::spawn_blocking(move || {
            let mut b = Browser::open(&replay, dir.join("chromium-replay"));
            let tick = b.wait_text("tick", 20.0, |t| t.parse::<u64>().is_ok());
            (
                tick,
                b.text("end-cause"),
                b.eval("document.getElementById('slider').max"),
            )
        })
        .await
        .expect("browser");
        assert_eq!(tick, last.tick.to_string());
        assert_eq!(end, want_end);
        assert_eq!(
            slider,
            Value::String(last.tick.to_string()),
            "one slider step per frame"
        );
    });
}

#[test]
fn the_viewer_api_needs_the_operator_or_viewer_token_and_never_a_seat_or_trainer_one() {
    let server = ServerProcess::start_in(fresh_dir("viewer-api"), "viewer-api", &["--http", "127.0.0.1:0"]);
    let addr = server
        .http
        .clone()
        .expect("http")
        .trim_start_matches("http://")
        .to_string();
    let status = |token: Option<&str>| -> (u16, String) {
        let mut s = TcpStream::connect(&addr).expect("connect");
        let auth = token
            .map(|t| format!("Authorization: Bearer {t}\r\n"))
            .unwrap_or_default();
        write!(
            s,
            "GET /api/episodes HTTP/1.1\r\nHost: x\r\n{auth}Connection: close\r\n\r\n"
        )
        .expect("write");
        let mut out = String::new();
        s.read_to_string(&mut out).expect("read");
        let code = out.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
        (
            code,
            out.split_once("\r\n\r\n")
                .map(|(_, b)| b.to_string())
                .unwrap_or_default(),
        )
    };
    assert_eq!(status(Some(&server.viewer)).0, 200);
    assert_eq!(status(Some(&server.operator)).0, 200);
    let (code, body) = status(Some(&server.trainer));
    assert_eq!(code, 403, "{body}");
    let (code, body) = status(None);
    assert_eq!(code, 401);
    assert!(body.contains("authorization: missing"), "{body}");
    // The page itself needs no token (it asks for one).
    assert!(http_get(&addr, "/").contains("<canvas id=\"view\""));
    tokio::runtime::Runtime::new().expect("runtime").block_on(async {
        // The viewer token watches over gRPC too, and never creates.
        let mut viewer = grpc::control(&server.url, Some(&server.viewer)).await;
        let err = viewer
            .create_episode(create("random", 1, 1, pb::ClockMode::Lockstep))
            .await
            .expect_err("a viewer creates nothing");
        assert_eq!(err.code(), tonic::Code::PermissionDenied, "{err:?}");
        let mut operator = grpc::control(&server.url, Some(&server.operator)).await;
        let created = operator
            .create_episode(create("random", 1, 1, pb::ClockMode::Lockstep))
            .await
            .expect("create")
            .into_inner();
        let listed = viewer
            .list_episodes(pb::ListEpisodesRequest {})
            .await
            .expect("list")
            .into_inner();
        assert_eq!(listed.episodes.len(), 1);
        let err = viewer
            .close_episode(pb::CloseEpisodeRequest {
                episode_id: created.episode_id.clone(),
            })
            .await
            .expect_err("a viewer closes nothing");
        assert_eq!(err.code(), tonic::Code::PermissionDenied);
        // A seat token opens nothing of the viewer's.
        assert_eq!(status(Some(&created.seats[0].token)).0, 403);
    });
}
