//! The operator panel as a user meets it: `northbench serve` started as a process on a free
//! loopback port (in a folder of its own: profiles, devices, records, database), and a plain
//! HTTP/1.1 client over a real TCP socket.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

pub fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// A served bench: its folder (profiles copied from the shipped ones, a real-time simulator
/// device file beside the shipped sim.toml) and the process.
pub struct Panel {
    pub dir: tempfile::TempDir,
    pub addr: SocketAddr,
    pub child: Child,
    pub stderr: Arc<Mutex<Vec<String>>>,
    pub token: Option<String>,
}

/// The bench folder every panel test starts from.
pub fn bench_folder() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let profiles = dir.path().join("profiles");
    let calibrations = dir.path().join("calibrations");
    std::fs::create_dir_all(&profiles).unwrap();
    std::fs::create_dir_all(&calibrations).unwrap();
    for p in ["ci-smoke.toml", "multi-position.toml"] {
        std::fs::copy(root().join("profiles").join(p), profiles.join(p)).unwrap();
    }
    std::fs::copy(
        root().join("calibrations/paper-eq12.toml"),
        calibrations.join("paper-eq12.toml"),
    )
    .unwrap();
    let devices = dir.path().join("devices");
    std::fs::create_dir_all(&devices).unwrap();
    let sim = std::fs::read_to_string(root().join("devices/sim.toml")).unwrap();
    std::fs::write(devices.join("sim.toml"), &sim).unwrap();
    let rt = sim.replacen(
        "clock = \"as-fast-as-possible\"",
        "clock = \"real-time\"",
        1,
    );
    assert_ne!(rt, sim, "devices/sim.toml has the clock key");
    std::fs::write(devices.join("real-time-sim.toml"), rt).unwrap();
    dir
}

impl Panel {
    /// `northbench serve` in a new bench folder with `extra` arguments.
    pub fn start(extra: &[&str]) -> Panel {
        Self::start_in(bench_folder(), "127.0.0.1:0", extra, None)
    }

    /// `northbench serve --bind BIND` in `dir`, with `token` and `extra` arguments.
    pub fn start_in(
        dir: tempfile::TempDir,
        bind: &str,
        extra: &[&str],
        token: Option<&str>,
    ) -> Panel {
        let mut c = Command::new(env!("CARGO_BIN_EXE_northbench"));
        c.current_dir(dir.path())
            .args([
                "serve",
                "--bind",
                bind,
                "--profiles",
                "profiles",
                "--records",
                "records",
            ])
            .args(["--db", "records/northbench.sqlite"])
            .args(extra)
            .env_remove("NORTHBENCH_DB")
            .env_remove("NORTHBENCH_PANEL_TOKEN")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        if let Some(t) = token {
            c.env("NORTHBENCH_PANEL_TOKEN", t);
        }
        let mut child = c.spawn().unwrap();
        let stderr: Arc<Mutex<Vec<String>>> = Arc::default();
        let lines = stderr.clone();
        let err = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for l in BufReader::new(err).lines().map_while(Result::ok) {
                lines.lock().unwrap().push(l);
            }
        });
        let mut out = BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        out.read_line(&mut line).unwrap();
        let addr = line
            .trim()
            .strip_prefix("operator panel: http://")
            .and_then(|s| s.split('/').next())
            .and_then(|s| s.parse::<SocketAddr>().ok())
            .unwrap_or_else(|| {
                panic!(
                    "serve did not say where it listens: {line:?}; stderr:\n{}",
                    stderr.lock().unwrap().join("\n")
                )
            });
        // Reach a server bound to every address through loopback.
        let addr = if addr.ip().is_unspecified() {
            SocketAddr::from(([127, 0, 0, 1], addr.port()))
        } else {
            addr
        };
        Panel {
            dir,
            addr,
            child,
            stderr,
            token: token.map(str::to_string),
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    pub fn path(&self, p: &str) -> PathBuf {
        self.dir.path().join(p)
    }

    pub fn stderr(&self) -> String {
        self.stderr.lock().unwrap().join("\n")
    }

    /// A request with the panel's token (when it has one).
    pub fn call(&self, method: &str, path: &str, body: Option<&str>) -> Reply {
        let auth = self
            .token
            .as_ref()
            .map(|t| format!("Authorization: Bearer {t}"));
        http(
            self.addr,
            method,
            path,
            body,
            auth.as_deref().into_iter().collect::<Vec<_>>().as_slice(),
        )
    }

    pub fn get_json(&self, path: &str) -> serde_json::Value {
        let r = self.call("GET", path, None);
        assert_eq!(r.status, 200, "GET {path}: {}", r.body);
        r.json()
    }

    /// Start a run; the 202's id.
    pub fn start_run(&self, body: &str) -> u64 {
        let r = self.call("POST", "/api/runs", Some(body));
        assert_eq!(r.status, 202, "POST /api/runs {body}: {}", r.body);
        r.json()["id"].as_u64().unwrap()
    }

    /// Poll `GET /api/runs/{id}` until `done` holds (at most `limit`); the status then.
    pub fn wait_status(
        &self,
        id: u64,
        limit: Duration,
        what: &str,
        done: impl Fn(&serde_json::Value) -> bool,
    ) -> serde_json::Value {
        let t0 = Instant::now();
        loop {
            let s = self.get_json(&format!("/api/runs/{id}"));
            if done(&s) {
                return s;
            }
            assert!(
                t0.elapsed() < limit,
                "run {id}: not {what} within {limit:?}: {s}\nserver stderr:\n{}",
                self.stderr()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// The run finished and its procedure let go of the devices.
    pub fn wait_finished(&self, id: u64, limit: Duration) -> serde_json::Value {
        self.wait_status(id, limit, "finished", |s| {
            s["state"] == "finished" && s["devices_busy"] == false
        })
    }
}

impl Drop for Panel {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The base angle of each run in a run status, in order.
pub fn base_angles(status: &serde_json::Value) -> Vec<f64> {
    status["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["base_angle_deg"].as_f64().unwrap())
        .collect()
}

/// An HTTP answer.
#[derive(Debug)]
pub struct Reply {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: String,
}

impl Reply {
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_str(&self.body).unwrap_or_else(|e| panic!("not JSON ({e}): {}", self.body))
    }

    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }
}

/// One HTTP/1.1 request (`Connection: close`), the path sent as given (no normalization).
pub fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    body: Option<&str>,
    headers: &[&str],
) -> Reply {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let mut req = format!("{method} {path} HTTP/1.1\r\nConnection: close\r\n");
    if !headers
        .iter()
        .any(|h| h.to_ascii_lowercase().starts_with("host:"))
    {
        req.push_str(&format!("Host: {addr}\r\n"));
    }
    for h in headers {
        req.push_str(h);
        req.push_str("\r\n");
    }
    if let Some(b) = body {
        req.push_str(&format!(
            "Content-Type: application/json\r\nContent-Length: {}\r\n",
            b.len()
        ));
    }
    req.push_str("\r\n");
    s.write_all(req.as_bytes()).unwrap();
    if let Some(b) = body {
        s.write_all(b.as_bytes()).unwrap();
    }
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).unwrap();
    parse_reply(&raw)
}

fn parse_reply(raw: &[u8]) -> Reply {
    let text = String::from_utf8_lossy(raw);
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    let mut lines = head.lines();
    let status = lines
        .next()
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("no status line: {head:?}"));
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
        .collect();
    let chunked = headers
        .iter()
        .any(|(k, v)| k.eq_ignore_ascii_case("transfer-encoding") && v.contains("chunked"));
    let body = if chunked {
        dechunk(body)
    } else {
        body.to_string()
    };
    Reply {
        status,
        headers,
        body,
    }
}

fn dechunk(mut s: &str) -> String {
    let mut out = String::new();
    while let Some((size, rest)) = s.split_once("\r\n") {
        let n = usize::from_str_radix(size.trim(), 16).unwrap_or(0);
        if n == 0 || rest.len() < n {
            break;
        }
        out.push_str(&rest[..n]);
        s = rest[n..].trim_start_matches("\r\n");
    }
    out
}
