//! Helpers: run the real `towline` binary in a fresh folder per test.

use std::path::PathBuf;
use std::process::{Command, Output};
use std::sync::atomic::{AtomicUsize, Ordering};

static NEXT_ID: AtomicUsize = AtomicUsize::new(0);

/// A fresh, empty folder for one test.
pub fn fresh_dir(name: &str) -> PathBuf {
    let id = NEXT_ID.fetch_add(1, Ordering::SeqCst);
    let dir = std::env::temp_dir().join(format!("towline-test-{}-{name}-{id}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create test dir");
    dir
}

/// Runs `towline ARGS` in `dir`.
pub fn towline(dir: &PathBuf, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_towline"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("run towline")
}

/// Standard output and error as text.
pub fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// A `towline serve` child process on a free loopback port, killed on drop.
pub struct ServerProcess {
    child: std::process::Child,
    /// `http://127.0.0.1:PORT`.
    pub url: String,
    /// Its operator token.
    pub operator: String,
    /// Its trainer token.
    pub trainer: String,
    /// Its viewer token.
    pub viewer: String,
    /// The web viewer's `http://127.0.0.1:PORT` (or https), when started
    /// with `--http`.
    pub http: Option<String>,
    /// Its folder (replays land in `replays/`).
    pub dir: PathBuf,
}

impl ServerProcess {
    /// Starts a server in a fresh folder and waits until it listens.
    pub fn start(name: &str) -> Self {
        Self::start_in(fresh_dir(name), name, &[])
    }

    /// Starts a server in `dir` with extra `towline serve` arguments.
    pub fn start_in(dir: PathBuf, name: &str, extra: &[&str]) -> Self {
        Self::start_on(dir, name, "127.0.0.1:0", extra)
    }

    /// Starts a server listening on `listen`, its tokens derived from
    /// `name` (so a restart with the same name takes the same tokens).
    pub fn start_on(dir: PathBuf, name: &str, listen: &str, extra: &[&str]) -> Self {
        use std::io::BufRead;
        let operator = format!("op-{name}-{}", std::process::id());
        let trainer = format!("tr-{name}-{}", std::process::id());
        let viewer = format!("vw-{name}-{}", std::process::id());
        let mut child = Command::new(env!("CARGO_BIN_EXE_towline"))
            .args(["serve", "--listen", listen, "--record-dir", "replays"])
            .args(extra)
            .env("TOWLINE_OPERATOR_TOKEN", &operator)
            .env("TOWLINE_TRAINER_TOKEN", &trainer)
            .env("TOWLINE_VIEWER_TOKEN", &viewer)
            .current_dir(&dir)
            .stdout(std::process::Stdio::piped())
            .spawn()
            .expect("start towline serve");
        let stdout = child.stdout.take().expect("stdout");
        let mut lines = std::io::BufReader::new(stdout).lines();
        let first = lines.next().expect("a line").expect("text");
        let addr = first.split_whitespace().nth(4).expect("address").to_string();
        assert!(first.starts_with("towline server listening on"), "{first}");
        let http = extra.contains(&"--http").then(|| {
            let line = lines.next().expect("a line").expect("text");
            let url = line.strip_prefix("web viewer on ").unwrap_or_else(|| panic!("{line}"));
            url.to_string()
        });
        // Keep draining stdout so the server never blocks on a full pipe.
        std::thread::spawn(move || for _ in lines {});
        Self {
            child,
            url: format!(
                "{}://{addr}",
                if extra.contains(&"--tls-cert") { "https" } else { "http" }
            ),
            operator,
            trainer,
            viewer,
            http,
            dir,
        }
    }

    /// SIGKILLs the server and waits for it.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Whether the server process is still running.
    pub fn alive(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// Sends SIGTERM and waits for the exit status.
    pub fn terminate(mut self) -> std::process::ExitStatus {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        self.child.wait().expect("wait server")
    }
}

impl Drop for ServerProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts `towline agent` for one seat.
pub fn spawn_agent(url: &str, token: &str, extra: &[&str]) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_towline"))
        .args(["agent", "--server", url])
        .args(extra)
        .env("TOWLINE_SEAT_TOKEN", token)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start towline agent")
}

/// Waits for an agent up to `secs` and asserts it exited 0, showing its
/// output otherwise.
pub fn assert_exits_ok(child: &mut std::process::Child, secs: f32) {
    use std::io::Read;
    let status = wait_for(child, secs);
    if !status.is_some_and(|s| s.success()) {
        let mut err = String::new();
        if let Some(e) = child.stderr.as_mut() {
            let _ = e.read_to_string(&mut err);
        }
        panic!("agent {status:?}: {err}");
    }
}

/// Waits for a child up to `secs`, killing it after; its exit status if it exited.
pub fn wait_for(child: &mut std::process::Child, secs: f32) -> Option<std::process::ExitStatus> {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs_f32(secs);
    loop {
        if let Ok(Some(s)) = child.try_wait() {
            return Some(s);
        }
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            return None;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// The first `count` frames of episode `id`'s web-viewer stream (server-sent
/// events on `http`, e.g. `http://127.0.0.1:PORT`), read with `token`.
pub fn viewer_frames(http: &str, token: &str, id: &str, count: usize) -> Vec<serde_json::Value> {
    use std::io::{BufRead, Write};
    let addr = http.trim_start_matches("http://");
    let mut s = std::net::TcpStream::connect(addr).expect("connect to the viewer");
    s.set_read_timeout(Some(std::time::Duration::from_secs(10)))
        .expect("timeout");
    write!(
        s,
        "GET /api/episodes/{id}/frames HTTP/1.1\r\nHost: test\r\nAuthorization: Bearer {token}\r\n\r\n"
    )
    .expect("request");
    let mut frames = Vec::new();
    let reader = std::io::BufReader::new(s);
    for line in reader.lines() {
        let line = line.expect("a line of the stream");
        if let Some(data) = line.strip_prefix("data: ") {
            frames.push(serde_json::from_str(data).expect("a JSON frame"));
            if frames.len() == count {
                break;
            }
        }
    }
    frames
}
