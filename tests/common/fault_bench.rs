//! The fault matrix's bench, run the way a user runs it: `northbench virtual --devices F` and
//! `northbench run PROFILE --devices F --out DIR --non-interactive` as two child processes,
//! with a shipped device file given private endpoints (a free loopback port, pty links in a
//! temp dir) and a `[faults]` table, a private copy of `profiles/ci-smoke.toml` (one 20 °/s
//! revolution, 18 s), peers of the test's own (silent or garbage, on TCP or a pty), and read
//! backs of the table's rate from the virtual server (Modbus TCP input register, serial
//! `STAT?`) that use none of northbench's adapters.
#![allow(dead_code)]
use rand::{Rng, SeedableRng};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpListener};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio_modbus::client::Reader;

pub fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

pub fn northbench() -> Command {
    Command::new(env!("CARGO_BIN_EXE_northbench"))
}

/// One busy-looping thread per core while any hog lives, shared (a bench host is busy too).
#[path = "cpu_hog.rs"]
mod cpu_hog;
pub use cpu_hog::CpuHog;

/// One bench on the host at a time, within a test binary: every test that starts `virtual`
/// takes its turn (the loaded ones add a CPU hog per core, a busy bench host). Two benches at
/// once on this 2-core VM starved a virtual SLCAN server past the 2-s silence limit (CI,
/// 2026-12-16) and stalled the kernel's delivery of pty data for seconds: a virtual dongle's
/// 44-byte write blocked 2.8–3.9 s on a full pty while `run` was awake with 0 bytes waiting
/// at its port, and a separate pty probe stalled 4.6 s at the same moment (2026-12-18). That
/// silence is the host's, not the bench's, and no real RLG has it.
pub fn one_bench() -> std::sync::MutexGuard<'static, ()> {
    static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());
    ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner())
}

/// Lines a child wrote, collected by a thread of their own.
pub type Lines = Arc<Mutex<Vec<String>>>;

fn collect(r: impl Read + Send + 'static) -> Lines {
    let v: Lines = Arc::default();
    let w = Arc::clone(&v);
    std::thread::spawn(move || {
        for l in BufReader::new(r).lines().map_while(Result::ok) {
            w.lock().unwrap().push(l);
        }
    });
    v
}

pub fn joined(lines: &Lines) -> String {
    lines.lock().unwrap().join("\n")
}

/// A child process (with its output lines), killed by its own pid when dropped and resumed
/// first if the test stopped it, so a failing test leaves nothing behind.
pub struct Proc {
    pub child: Child,
    pub stdout: Lines,
    pub stderr: Lines,
    pub status: Option<ExitStatus>,
}

impl Proc {
    pub fn spawn(mut c: Command) -> Proc {
        let mut child = c
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let stdout = collect(child.stdout.take().unwrap());
        let stderr = collect(child.stderr.take().unwrap());
        Proc {
            child,
            stdout,
            stderr,
            status: None,
        }
    }

    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own child's pid.
        let r = unsafe { libc::kill(self.pid(), sig) };
        assert_eq!(r, 0, "kill({}, {sig})", self.pid());
    }

    pub fn running(&mut self) -> bool {
        if self.status.is_none() {
            self.status = self.child.try_wait().unwrap();
        }
        self.status.is_none()
    }

    /// Wait for the exit, at most `limit`; the stderr reader is given a moment to catch up.
    pub fn wait(&mut self, limit: Duration) -> ExitStatus {
        let t0 = Instant::now();
        while self.running() {
            assert!(
                t0.elapsed() < limit,
                "no exit within {limit:?}; stderr so far:\n{}",
                joined(&self.stderr)
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        std::thread::sleep(Duration::from_millis(200));
        self.status.unwrap()
    }

    /// Wait for a line on stdout or stderr containing `what`.
    pub fn wait_line(&mut self, what: &str, limit: Duration) {
        let t0 = Instant::now();
        loop {
            let seen = |l: &Lines| l.lock().unwrap().iter().any(|l| l.contains(what));
            if seen(&self.stdout) || seen(&self.stderr) {
                return;
            }
            assert!(
                t0.elapsed() < limit && self.running(),
                "no line containing {what:?} (exited: {:?}); stderr:\n{}",
                self.status,
                joined(&self.stderr)
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.status.is_none() {
            // SAFETY: our own child's pid; it may be stopped.
            unsafe { libc::kill(self.pid(), libc::SIGCONT) };
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Which shipped virtual device file a case runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transport {
    /// `devices/virtual-modbus-tcp.toml`: Modbus TCP turntable, SLCAN RLG on a pty.
    ModbusTcp,
    /// `devices/virtual-serial-slcan.toml`: serial ASCII turntable and SLCAN RLG on ptys.
    Serial,
}

impl Transport {
    pub fn file_name(self) -> &'static str {
        match self {
            Transport::ModbusTcp => "virtual-modbus-tcp.toml",
            Transport::Serial => "virtual-serial-slcan.toml",
        }
    }
}

fn replace_once(text: &str, from: &str, to: &str, what: &str) -> String {
    assert_eq!(
        text.matches(from).count(),
        1,
        "{what}: expected one {from:?} to replace"
    );
    text.replacen(from, to, 1)
}

pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Where a shipped virtual device file, given private endpoints, serves and is reached.
#[derive(Debug, Clone)]
pub struct Endpoints {
    /// The Modbus TCP address (`ModbusTcp`).
    pub modbus: Option<SocketAddr>,
    /// The turntable's serial link (`Serial`).
    pub turntable_link: Option<PathBuf>,
    /// The RLG's SLCAN link.
    pub rlg_link: PathBuf,
}

impl Endpoints {
    /// The text of the shipped file of `transport` with its fixed endpoints moved (a free
    /// loopback port, pty links in `dir`), so tests can run side by side; nothing else changed.
    pub fn private(transport: Transport, dir: &Path) -> (String, Endpoints) {
        let name = transport.file_name();
        let mut text = std::fs::read_to_string(root().join("devices").join(name)).unwrap();
        let mut modbus = None;
        let mut turntable_link = None;
        if transport == Transport::ModbusTcp {
            let addr: SocketAddr = format!("127.0.0.1:{}", free_port()).parse().unwrap();
            text = replace_once(&text, "127.0.0.1:15020", &addr.to_string(), name);
            modbus = Some(addr);
        } else {
            let l = dir.join("turntable");
            text = replace_once(
                &text,
                "\"/tmp/northbench-serial-turntable\"",
                &format!("{:?}", l.to_str().unwrap()),
                name,
            );
            turntable_link = Some(l);
        }
        let rlg_link = dir.join("rlg");
        let shipped_rlg = match transport {
            Transport::ModbusTcp => "\"/tmp/northbench-modbus-tcp-rlg\"",
            Transport::Serial => "\"/tmp/northbench-slcan-rlg\"",
        };
        text = replace_once(
            &text,
            shipped_rlg,
            &format!("{:?}", rlg_link.to_str().unwrap()),
            name,
        );
        let endpoints = Endpoints {
            modbus,
            turntable_link,
            rlg_link,
        };
        (text, endpoints)
    }

    /// Serve the device file `served` with `northbench virtual`; returns once it says it
    /// serves and the links `served` names exist.
    ///
    /// The virtual devices stand in for hardware, which streams whatever the host's load: they
    /// run at a higher priority than the loaded host's other processes (nice -10, when the
    /// tests may raise it; as root in CI), so the CPU hogs load `run`, the program under test,
    /// and do not make the simulated RLG fall silent for seconds, which no real one does.
    pub fn start_virtual(&self, served: &Path) -> Proc {
        use std::os::unix::process::CommandExt;
        let mut c = northbench();
        c.args(["virtual", "--devices", served.to_str().unwrap()]);
        // SAFETY: setpriority(2) on the child itself between fork and exec (async-signal-safe);
        // its threads inherit the value. Refused without the privilege: then it stays at 0.
        unsafe {
            c.pre_exec(|| {
                libc::setpriority(libc::PRIO_PROCESS, 0, -10);
                Ok(())
            });
        }
        let mut p = Proc::spawn(c);
        p.wait_line("serving", Duration::from_secs(60));
        let t0 = Instant::now();
        let text = std::fs::read_to_string(served).unwrap();
        let links: Vec<&PathBuf> = [Some(&self.rlg_link), self.turntable_link.as_ref()]
            .into_iter()
            .flatten()
            .filter(|l| text.contains(l.to_str().unwrap()))
            .collect();
        while !links.iter().all(|l| l.exists()) {
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "virtual never made {links:?}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        p
    }
}

/// A private bench: a temp dir holding the device file(s), the profile and the record.
pub struct Bench {
    pub dir: tempfile::TempDir,
    pub transport: Transport,
    /// The device file `run` uses.
    pub devices: PathBuf,
    /// The device file `virtual` serves (the same unless a peer replaces one of its devices).
    pub served: PathBuf,
    pub profile: PathBuf,
    /// `--out` of the run.
    pub out: PathBuf,
    pub endpoints: Endpoints,
}

/// What to change in the shipped device file besides the endpoints.
#[derive(Debug, Clone, Default)]
pub struct Edits<'a> {
    /// The body of a `[faults]` table (TOML lines).
    pub faults: &'a str,
    /// Lines added to `[turntable]`.
    pub turntable: &'a str,
}

/// The RLG stream's silence limit in the fault matrix's device files, s (the shipped files
/// say 2.0).
pub const RLG_SILENCE_LIMIT_S: f64 = 3.5;

impl Bench {
    /// The shipped file of `transport` with private endpoints, the table starting at 300° (the
    /// zero pulse comes 1 s after the settle, not a revolution later) and `edits`; the
    /// shipped ci-smoke profile with `count = 1`, 20 °/s and 10 s (one revolution: 18 s).
    pub fn new(transport: Transport, edits: &Edits) -> Bench {
        let dir = tempfile::tempdir().unwrap();
        let name = transport.file_name();
        let (mut text, endpoints) = Endpoints::private(transport, dir.path());
        text = replace_once(
            &text,
            "\n[sim]\n",
            "\n[sim]\ninitial_angle_deg = 300.0\n",
            name,
        );
        text = replace_once(
            &text,
            "\n[turntable]\n",
            &format!("\n[turntable]\n{}\n", edits.turntable),
            name,
        );
        // The RLG's silence limit with a margin for this host: under a hog per core the VM has
        // starved the virtual SLCAN dongle past the shipped 2 s mid-run (CI, 2026-12-18, with
        // the server already at nice -10), a silence no real RLG has. The stall cases keep
        // their sides of it: 1 s survives, 6 s is a timeout.
        text = replace_once(
            &text,
            "receive_timeout_s = 2.0",
            &format!("receive_timeout_s = {RLG_SILENCE_LIMIT_S:.1}"),
            name,
        );
        if !edits.faults.is_empty() {
            text.push_str(&format!("\n[faults]\n{}\n", edits.faults));
        }
        let devices = dir.path().join(name);
        std::fs::write(&devices, &text).unwrap();

        let p = "ci-smoke.toml";
        let mut prof = std::fs::read_to_string(root().join("profiles").join(p)).unwrap();
        let cal = root().join("calibrations/paper-eq12.toml");
        prof = replace_once(
            &prof,
            "\"../calibrations/paper-eq12.toml\"",
            &format!("{:?}", cal.to_str().unwrap()),
            p,
        );
        prof = replace_once(&prof, "count = 2\n", "count = 1\n", p);
        prof = replace_once(&prof, "duration_s = 36.0", "duration_s = 10.0", p);
        prof = replace_once(&prof, "rate_dps = 10.0", "rate_dps = 20.0", p);
        let profile = dir.path().join("fault-matrix.toml");
        std::fs::write(&profile, prof).unwrap();
        let out = dir.path().join("rec");
        Bench {
            transport,
            served: devices.clone(),
            devices,
            profile,
            out,
            endpoints,
            dir,
        }
    }

    /// Serve `served` with `northbench virtual`; returns once it says it serves and its links
    /// exist.
    pub fn start_virtual(&self) -> Proc {
        self.endpoints.start_virtual(&self.served)
    }

    /// `northbench run PROFILE --devices F --out DIR --non-interactive`, started.
    pub fn start_run(&self) -> Proc {
        let mut c = northbench();
        c.args([
            "run",
            self.profile.to_str().unwrap(),
            "--devices",
            self.devices.to_str().unwrap(),
            "--out",
            self.out.to_str().unwrap(),
            "--non-interactive",
        ]);
        Proc::spawn(c)
    }

    pub fn session(&self, run: usize) -> PathBuf {
        self.out.join(format!("run-{run:02}"))
    }

    pub fn record(&self) -> serde_json::Value {
        let path = self.out.join("record.json");
        let text =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        serde_json::from_str(&text).unwrap()
    }

    /// Wait until run `run`'s samples.csv has at least `rows` whole rows on disk.
    pub fn wait_rows(&self, run_proc: &mut Proc, run: usize, rows: u64, limit: Duration) {
        let t0 = Instant::now();
        while rows_on_disk(&self.session(run)) < rows {
            assert!(
                run_proc.running(),
                "the run ended (exit {:?}) before {rows} rows of run {run}:\n{}",
                run_proc.status,
                joined(&run_proc.stderr)
            );
            assert!(
                t0.elapsed() < limit,
                "run {run} has not {rows} rows within {limit:?}:\n{}",
                joined(&run_proc.stderr)
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The table's measured rate, read back from the virtual server by the test's own client.
    pub fn table_rate_dps(&self) -> Result<f64, String> {
        match self.transport {
            Transport::ModbusTcp => modbus_rate_dps(self.endpoints.modbus.unwrap()),
            Transport::Serial => serial_rate_dps(self.endpoints.turntable_link.as_ref().unwrap()),
        }
    }

    /// From here on `run`'s device file may differ from the one `virtual` serves (a copy).
    pub fn split_served(&mut self) {
        if self.served == self.devices {
            self.served = self.dir.path().join("served.toml");
            std::fs::copy(&self.devices, &self.served).unwrap();
        }
    }

    /// Point `run`'s turntable at a peer of the test's own: the serial link at
    /// `dir/peer-turntable` (returned), or Modbus TCP at `addr`; `virtual` serves the rest.
    pub fn turntable_elsewhere_for_run(&mut self, addr: Option<SocketAddr>) -> PathBuf {
        self.split_served();
        let text = std::fs::read_to_string(&self.devices).unwrap();
        let peer = self.dir.path().join("peer-turntable");
        let text = match addr {
            Some(a) => replace_once(
                &text,
                &self.endpoints.modbus.unwrap().to_string(),
                &a.to_string(),
                "run's copy",
            ),
            None => replace_once(
                &text,
                self.endpoints
                    .turntable_link
                    .as_ref()
                    .unwrap()
                    .to_str()
                    .unwrap(),
                peer.to_str().unwrap(),
                "run's copy",
            ),
        };
        std::fs::write(&self.devices, text).unwrap();
        peer
    }

    /// Point `run`'s RLG at `self.endpoints.rlg_link` (for a peer of the test's own) and have `virtual`
    /// serve its SLCAN dongle elsewhere.
    pub fn rlg_elsewhere_for_virtual(&mut self) {
        self.split_served();
        let text = std::fs::read_to_string(&self.devices).unwrap();
        let other = self.dir.path().join("virtual-rlg");
        let text = replace_once(
            &text,
            self.endpoints.rlg_link.to_str().unwrap(),
            other.to_str().unwrap(),
            "served copy",
        );
        self.served = self.dir.path().join("served.toml");
        std::fs::write(&self.served, text).unwrap();
    }

    /// Modbus only: the holding registers `run` (0) and `rate_setpoint` (i32 at 2, 0.0001 °/s)
    /// as the controller holds them, over a fresh connection of the test's own.
    pub fn modbus_commanded(&self) -> Result<(u16, f64), String> {
        modbus_read(self.endpoints.modbus.unwrap(), async |ctx| {
            let run = ctx
                .read_holding_registers(0, 1)
                .await
                .map_err(|e| format!("read run: {e}"))?
                .map_err(|e| format!("exception: {e:?}"))?;
            let w = ctx
                .read_holding_registers(2, 2)
                .await
                .map_err(|e| format!("read rate_setpoint: {e}"))?
                .map_err(|e| format!("exception: {e:?}"))?;
            Ok((run[0], rate_from_words(&w)))
        })
    }

    /// The virtual table comes to rest (reads 0 °/s) within `limit`: it was commanded to stop.
    pub fn assert_table_comes_to_rest(&self, limit: Duration) {
        let t0 = Instant::now();
        loop {
            let r = self.table_rate_dps();
            if r == Ok(0.0) {
                return;
            }
            assert!(
                t0.elapsed() < limit,
                "the table was not stopped: rate {r:?} {limit:?} after the run ended"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

/// Whole (newline-terminated) rows in a session's samples.csv, the header not counted.
pub fn rows_on_disk(session: &Path) -> u64 {
    std::fs::read(session.join("samples.csv"))
        .map(|b| (b.iter().filter(|&&c| c == b'\n').count() as u64).saturating_sub(1))
        .unwrap_or(0)
}

/// The last line of a session's turntable.log (what the acquisition last did to the table).
pub fn last_turntable_log_line(session: &Path) -> String {
    let text = std::fs::read_to_string(session.join("turntable.log")).unwrap_or_default();
    text.lines().last().unwrap_or("").to_string()
}

/// `northbench solve DIR --json`.
pub fn solve_json(session: &Path) -> Result<serde_json::Value, String> {
    solve_json_with(session, &[])
}

/// `northbench solve DIR --json EXTRA…`.
pub fn solve_json_with(session: &Path, extra: &[&str]) -> Result<serde_json::Value, String> {
    let o = northbench()
        .args(["solve", session.to_str().unwrap(), "--json"])
        .args(extra)
        .output()
        .unwrap();
    if o.status.success() {
        Ok(serde_json::from_slice(&o.stdout).unwrap())
    } else {
        Err(format!(
            "exit {:?}: {}",
            o.status.code(),
            String::from_utf8_lossy(&o.stderr)
        ))
    }
}

/// The measured rate (input register `rate`: i32 at 0, big word order, scale 0.0001 °/s, as
/// the shipped Modbus file maps it), over a fresh connection of tokio-modbus's own client.
pub fn modbus_rate_dps(addr: SocketAddr) -> Result<f64, String> {
    modbus_read(addr, async |ctx| {
        let w = ctx
            .read_input_registers(0, 2)
            .await
            .map_err(|e| format!("read: {e}"))?
            .map_err(|e| format!("exception: {e:?}"))?;
        Ok(rate_from_words(&w))
    })
}

/// An i32 rate in two registers, big word order, 0.0001 °/s per count (the shipped map).
fn rate_from_words(w: &[u16]) -> f64 {
    f64::from(((u32::from(w[0]) << 16) | u32::from(w[1])) as i32) * 0.0001
}

/// `read` over a fresh tokio-modbus TCP connection to `addr`, on a runtime of its own, given
/// 5 s in all.
fn modbus_read<T>(
    addr: SocketAddr,
    read: impl AsyncFnOnce(&mut tokio_modbus::client::Context) -> Result<T, String>,
) -> Result<T, String> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let session = async {
            let mut ctx = tokio_modbus::client::tcp::connect(addr)
                .await
                .map_err(|e| format!("connect {addr}: {e}"))?;
            read(&mut ctx).await
        };
        tokio::time::timeout(Duration::from_secs(5), session)
            .await
            .unwrap_or_else(|_| Err(format!("no answer from {addr} in 5 s")))
    })
}

fn xor8(msg: &str) -> String {
    format!("{:02X}", msg.bytes().fold(0u8, |a, b| a ^ b))
}

/// A pty side (a link to the virtual server's pty) opened raw, read and write.
fn open_raw(path: &Path) -> std::fs::File {
    let f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .custom_flags(libc::O_NOCTTY | libc::O_NONBLOCK)
        .open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    // SAFETY: termios calls on an fd we own.
    unsafe {
        let mut t: libc::termios = std::mem::zeroed();
        assert_eq!(libc::tcgetattr(f.as_raw_fd(), &mut t), 0);
        libc::cfmakeraw(&mut t);
        assert_eq!(libc::tcsetattr(f.as_raw_fd(), libc::TCSANOW, &t), 0);
    }
    f
}

use std::os::unix::fs::OpenOptionsExt;

/// `STAT?` on the serial turntable's link (xor8 checksum after `*`, `\r\n`, as the shipped
/// serial file says); the answer `STAT {rate} {angle} {zero} {faults}*CS` gives the rate.
pub fn serial_rate_dps(link: &Path) -> Result<f64, String> {
    let mut f = open_raw(link);
    let cmd = format!("STAT?*{}\r\n", xor8("STAT?"));
    f.write_all(cmd.as_bytes()).map_err(|e| e.to_string())?;
    let t0 = Instant::now();
    let mut got = Vec::new();
    let mut buf = [0u8; 256];
    loop {
        match f.read(&mut buf) {
            Ok(n) => got.extend_from_slice(&buf[..n]),
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
            Err(e) => return Err(e.to_string()),
        }
        let text = String::from_utf8_lossy(&got).to_string();
        if let Some(line) = text.split("\r\n").find(|l| l.starts_with("STAT ")) {
            if text.contains(&format!("{line}\r\n")) {
                let (msg, cs) = line
                    .rsplit_once('*')
                    .ok_or(format!("no checksum: {line}"))?;
                if xor8(msg) != cs {
                    return Err(format!("bad checksum: {line:?}"));
                }
                let rate = msg.split(' ').nth(1).ok_or(format!("no rate: {line}"))?;
                return rate.parse().map_err(|e| format!("{line}: {e}"));
            }
        }
        if t0.elapsed() > Duration::from_secs(5) {
            return Err(format!("no STAT answer in 5 s: {text:?}"));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// What a peer of the test's own does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PeerMode {
    /// Nobody answers: reads what comes, writes nothing.
    Silent,
    /// Random bytes, 64 every 10 ms, whatever comes.
    Garbage,
}

/// A peer, stopped when dropped.
pub struct Peer {
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
    _master: Option<Arc<OwnedFd>>,
}

impl Drop for Peer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// Serve `mode` on `io` until stopped; a TCP peer ends with its connection, a pty master
/// goes on through the times no one holds the slave side (EIO).
fn serve_bytes(
    mode: PeerMode,
    stop: Arc<AtomicBool>,
    mut io: impl Read + Write,
    seed: u64,
    tcp: bool,
) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut buf = [0u8; 512];
    while !stop.load(Ordering::Relaxed) {
        match io.read(&mut buf) {
            Ok(0) if tcp => return,
            Ok(_) => {}
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(_) if tcp => return,
            Err(_) => {}
        }
        if mode == PeerMode::Garbage {
            let junk: Vec<u8> = (0..64).map(|_| rng.random()).collect();
            if let Err(e) = io.write_all(&junk) {
                if tcp && e.kind() != std::io::ErrorKind::WouldBlock {
                    return;
                }
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

impl Peer {
    /// A TCP listener on a free loopback port; each connection gets `mode`.
    pub fn tcp(mode: PeerMode) -> (Peer, SocketAddr) {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        l.set_nonblocking(true).unwrap();
        let addr = l.local_addr().unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let t = std::thread::spawn(move || {
            let mut conns = Vec::new();
            let mut n = 0;
            while !s.load(Ordering::Relaxed) {
                match l.accept() {
                    Ok((c, _)) => {
                        c.set_nonblocking(false).unwrap();
                        c.set_read_timeout(Some(Duration::from_millis(10))).unwrap();
                        let s2 = s.clone();
                        n += 1;
                        conns.push(std::thread::spawn(move || {
                            serve_bytes(mode, s2, c, n, true)
                        }));
                    }
                    Err(_) => std::thread::sleep(Duration::from_millis(10)),
                }
            }
            for c in conns {
                let _ = c.join();
            }
        });
        (
            Peer {
                stop,
                threads: vec![t],
                _master: None,
            },
            addr,
        )
    }

    /// A pty whose slave side is linked at `link`; its master side gets `mode`.
    pub fn pty(mode: PeerMode, link: &Path) -> Peer {
        // SAFETY: plain POSIX pty calls; the fd is owned from here on.
        let (master, slave) = unsafe {
            let fd = libc::posix_openpt(libc::O_RDWR | libc::O_NOCTTY | libc::O_NONBLOCK);
            assert!(fd >= 0, "posix_openpt");
            assert_eq!(libc::grantpt(fd), 0);
            assert_eq!(libc::unlockpt(fd), 0);
            let mut name = [0 as libc::c_char; 128];
            assert_eq!(libc::ptsname_r(fd, name.as_mut_ptr(), name.len()), 0);
            let slave = std::ffi::CStr::from_ptr(name.as_ptr())
                .to_str()
                .unwrap()
                .to_string();
            (Arc::new(OwnedFd::from_raw_fd(fd)), slave)
        };
        std::os::unix::fs::symlink(&slave, link).unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let m = Arc::clone(&master);
        let t = std::thread::spawn(move || {
            let file = std::fs::File::from(m.try_clone().unwrap());
            serve_bytes(mode, s, file, 99, false)
        });
        Peer {
            stop,
            threads: vec![t],
            _master: Some(master),
        }
    }
}
