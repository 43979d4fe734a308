//! Virtual hardware: the simulated bench behind real protocol servers, so the real adapters
//! run over real sockets and pseudo-terminals.
//!
//! What is served follows the device file (the same file the client side uses):
//! - `turntable.kind = "modbus-tcp"`: a Modbus TCP server on `modbus.address` (loopback only);
//! - `"modbus-rtu"` / `"serial"`: Modbus RTU / the ASCII protocol on a pty; `path` becomes a
//!   symlink to the pty's slave side (when links are enabled, as in `northbench virtual`);
//! - `rlg.kind = "slcan"`: an SLCAN dongle on a pty (symlink at `slcan.path`);
//! - `[inclinometer]` `modbus-tcp` / `modbus-rtu` / `serial`: the bench's lean on its own
//!   Modbus TCP server (`inclinometer.modbus.address`) or pty (`path`).
//!
//! The bench runs in real time (one RLG frame per sample period). Faults from `[faults]` apply:
//! frame drop/duplicate/reorder, stall, a Modbus exception on a named register, disconnect
//! after N s (TCP connections are closed and refused, ptys are closed), garbage lines on the
//! serial links, latency jitter on responses.
//!
//! One file per served protocol, mirroring the adapters: `modbus.rs` (Modbus TCP/RTU slave),
//! `serial.rs` (serial ASCII controller), `slcan.rs` (SLCAN dongle), `inclinometer.rs`; `pty.rs` makes the ptys and
//! their links. This file starts them on one shared simulated bench and clock.

mod inclinometer;
mod modbus;
mod pty;
mod serial;
mod slcan;

use crate::device::file::{DeviceFile, InclinometerKind, RlgKind, TurntableKind};
use crate::device::rlg::can_frame::CanFrame;
use crate::device::sim::{tick_frame, FrameFaults, SimBench};
use crate::device::{DeviceError, ErrorKind};
use modbus::{modbus_map, CutStream, TurntableService};
use pty::open_pty;
use serial::SerialTurntableServer;
use slcan::SlcanDongle;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;
use tokio::sync::{broadcast, watch};
use tokio::task::JoinHandle;
use tokio_serial::SerialStream;

#[derive(Debug, thiserror::Error)]
pub enum VirtualError {
    #[error("virtual hardware: {0}")]
    Config(String),
    #[error("virtual hardware: {what}: {message}")]
    Io { what: String, message: String },
}

impl DeviceError for VirtualError {
    fn kind(&self) -> ErrorKind {
        match self {
            VirtualError::Config(_) => ErrorKind::Configuration,
            VirtualError::Io { .. } => ErrorKind::Other,
        }
    }
}

fn io_err(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> VirtualError {
    let what = what.into();
    move |e| VirtualError::Io {
        what,
        message: e.to_string(),
    }
}

/// How to start the virtual hardware.
#[derive(Debug, Clone, Default)]
pub struct VirtualOptions {
    /// Listen here instead of `modbus.address` (tests use `127.0.0.1:0`).
    pub tcp_bind_override: Option<SocketAddr>,
    /// Listen here instead of `inclinometer.modbus.address`.
    pub inclinometer_tcp_bind_override: Option<SocketAddr>,
    /// Create symlinks at the device file's serial paths pointing to the ptys.
    pub link_paths: bool,
}

/// Where the virtual devices can be reached.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Endpoints {
    pub modbus_tcp: Option<SocketAddr>,
    /// Pty (slave side) of the turntable (Modbus RTU or ASCII protocol).
    pub turntable_pty: Option<String>,
    /// Pty (slave side) of the SLCAN dongle.
    pub rlg_pty: Option<String>,
    /// The inclinometer's Modbus TCP server.
    pub inclinometer_modbus_tcp: Option<SocketAddr>,
    /// Pty (slave side) of the inclinometer (Modbus RTU or ASCII).
    pub inclinometer_pty: Option<String>,
    /// Symlinks created (device-file paths → ptys).
    pub links: Vec<(PathBuf, String)>,
}

impl std::fmt::Display for Endpoints {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if let Some(a) = self.modbus_tcp {
            writeln!(f, "turntable: Modbus TCP on {a}")?;
        }
        if let Some(p) = &self.turntable_pty {
            writeln!(f, "turntable: pty {p}")?;
        }
        if let Some(p) = &self.rlg_pty {
            writeln!(f, "rlg: SLCAN on pty {p}")?;
        }
        if let Some(a) = self.inclinometer_modbus_tcp {
            writeln!(f, "inclinometer: Modbus TCP on {a}")?;
        }
        if let Some(p) = &self.inclinometer_pty {
            writeln!(f, "inclinometer: pty {p}")?;
        }
        for (l, p) in &self.links {
            writeln!(f, "link: {} -> {p}", l.display())?;
        }
        Ok(())
    }
}

/// Running virtual hardware. Dropping it stops the servers and removes the links.
pub struct VirtualHardware {
    pub endpoints: Endpoints,
    pub bench: SimBench,
    shutdown: watch::Sender<bool>,
    tasks: Vec<JoinHandle<()>>,
    _held: Vec<SerialStream>,
}

impl std::fmt::Debug for VirtualHardware {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VirtualHardware")
            .field("endpoints", &self.endpoints)
            .finish()
    }
}

impl Drop for VirtualHardware {
    fn drop(&mut self) {
        let _ = self.shutdown.send(true);
        for t in &self.tasks {
            t.abort();
        }
        for (l, _) in &self.endpoints.links {
            let _ = std::fs::remove_file(l);
        }
    }
}

impl VirtualHardware {
    /// Start serving what `file` describes. Must be called inside a tokio runtime.
    pub async fn start(
        file: &DeviceFile,
        opts: &VirtualOptions,
    ) -> Result<VirtualHardware, VirtualError> {
        let bench = SimBench::new(file);
        // The sessions are recorded with what `[instrument]` states; say so where that is not
        // what this bench simulates (the solve would then be off by design).
        for d in file
            .instrument
            .iter()
            .flat_map(|i| i.differences_from_sim(&file.sim))
        {
            tracing::warn!("{d}: sessions recorded on this virtual bench will say so");
        }
        let (shutdown, shut_rx) = watch::channel(false);
        let (frames_tx, _) = broadcast::channel::<CanFrame>(8192);
        let mut tasks = Vec::new();
        let mut held = Vec::new();
        let mut endpoints = Endpoints::default();

        // The clock: one step per sample period, real time. It wakes every millisecond at most
        // and produces every sample due by the wall clock in one go (at 1 kHz and above, one
        // wake-up per sample would lose to a loaded host's scheduler and fall ever further
        // behind); the frames go out as they would from a real RLG, in bursts the adapters
        // read as one.
        {
            let bench = bench.clone();
            let layout = file
                .rlg
                .frame
                .clone()
                .unwrap_or_else(crate::device::file::FrameLayout::default_virtual);
            let tx = frames_tx.clone();
            let mut faults = FrameFaults::new(&file.faults);
            let period = Duration::from_secs_f64(1.0 / file.rlg.sample_rate_hz);
            let mut shut = shut_rx.clone();
            let wake = period.max(Duration::from_millis(1));
            tasks.push(tokio::spawn(async move {
                let start = tokio::time::Instant::now();
                let mut produced: u64 = 0;
                let mut out = Vec::with_capacity(2);
                loop {
                    let due = (start.elapsed().as_secs_f64() / period.as_secs_f64()) as u64 + 1;
                    for _ in produced..due {
                        let tick = bench.step();
                        let at_rate = bench.lock().physics.at_rate(bench.rate_tolerance_dps);
                        out.clear();
                        faults.apply(tick_frame(&layout, &tick, at_rate), &mut out);
                        for f in out.drain(..) {
                            let _ = tx.send(f);
                        }
                    }
                    produced = produced.max(due);
                    tokio::select! {
                        _ = tokio::time::sleep(wake) => {}
                        _ = shut.changed() => break,
                    }
                }
            }));
        }

        match file.turntable.kind {
            // Played back by the client itself: nothing to serve.
            TurntableKind::Sim | TurntableKind::Replay => {}
            TurntableKind::ModbusTcp => {
                let map = modbus_map(file)?;
                let listener = bind_loopback(
                    opts.tcp_bind_override,
                    map.address.as_deref(),
                    "modbus.address",
                )
                .await?;
                endpoints.modbus_tcp = Some(listener.local_addr().map_err(io_err("local_addr"))?);
                let svc = TurntableService::new(bench.clone(), map, true);
                let bench2 = bench.clone();
                let on_connected = move |stream: tokio::net::TcpStream, _a: SocketAddr| {
                    let svc = svc.clone();
                    let bench = bench2.clone();
                    async move {
                        if bench.is_disconnected() {
                            return Ok(None);
                        }
                        let opened_at_s = bench.lock().physics.t_s();
                        Ok(Some((
                            svc,
                            CutStream {
                                inner: stream,
                                bench,
                                opened_at_s,
                            },
                        )))
                    }
                };
                let server = tokio_modbus::server::tcp::Server::new(listener);
                tasks.push(tokio::spawn(async move {
                    let _ = server
                        .serve(&on_connected, |e| {
                            tracing::debug!("virtual Modbus TCP: {e}")
                        })
                        .await;
                }));
            }
            TurntableKind::ModbusRtu => {
                let map = modbus_map(file)?;
                let link_to = map.path.as_deref().filter(|_| opts.link_paths);
                let (master, name) = open_pty(&mut held, link_to, &mut endpoints.links)?;
                endpoints.turntable_pty = Some(name);
                let svc = TurntableService::new(bench.clone(), map, false);
                let abort = until_down(bench.clone(), shut_rx.clone());
                tasks.push(tokio::spawn(async move {
                    let server = tokio_modbus::server::rtu::Server::new(master);
                    let _ = server.serve_until(svc, abort).await;
                }));
            }
            TurntableKind::Serial => {
                let cfg = file
                    .turntable
                    .serial
                    .clone()
                    .ok_or_else(|| VirtualError::Config("missing [turntable.serial]".into()))?;
                let link_to = Some(cfg.path.as_str()).filter(|_| opts.link_paths);
                let (master, name) = open_pty(&mut held, link_to, &mut endpoints.links)?;
                endpoints.turntable_pty = Some(name);
                let server = SerialTurntableServer::new(bench.clone(), cfg)?;
                let shut = shut_rx.clone();
                tasks.push(tokio::spawn(
                    async move { server.serve(master, shut).await },
                ));
            }
        }

        match file.rlg.kind {
            RlgKind::Sim | RlgKind::Replay => {}
            RlgKind::Socketcan => {
                return Err(VirtualError::Config(
                    "rlg.kind = \"socketcan\" cannot be served here (no CAN in this kernel); use \"slcan\"".into(),
                ))
            }
            RlgKind::Slcan => {
                let cfg = file
                    .rlg
                    .slcan
                    .clone()
                    .ok_or_else(|| VirtualError::Config("missing [rlg.slcan]".into()))?;
                let link_to = Some(cfg.path.as_str()).filter(|_| opts.link_paths);
                let (master, name) = open_pty(&mut held, link_to, &mut endpoints.links)?;
                endpoints.rlg_pty = Some(name);
                let dongle = SlcanDongle {
                    bench: bench.clone(),
                    frames: frames_tx.subscribe(),
                    garbage_every_n: file.faults.garbage_every_n,
                    jitter_max_s: file.faults.jitter_max_s,
                };
                let shut = shut_rx.clone();
                tasks.push(tokio::spawn(async move { dongle.serve(master, shut).await }));
            }
        }

        if let Some(i) = &file.inclinometer {
            match i.kind {
                InclinometerKind::Sim => {}
                InclinometerKind::ModbusTcp => {
                    let address = i.modbus.as_ref().and_then(|m| m.address.as_deref());
                    let listener = bind_loopback(
                        opts.inclinometer_tcp_bind_override,
                        address,
                        "inclinometer.modbus.address",
                    )
                    .await?;
                    endpoints.inclinometer_modbus_tcp =
                        Some(listener.local_addr().map_err(io_err("local_addr"))?);
                    let svc = inclinometer::InclinometerService::new(bench.clone(), i, true)?;
                    let on_connected = move |stream: tokio::net::TcpStream, _a: SocketAddr| {
                        let svc = svc.clone();
                        async move { Ok(Some((svc, stream))) }
                    };
                    let server = tokio_modbus::server::tcp::Server::new(listener);
                    tasks.push(tokio::spawn(async move {
                        let _ = server
                            .serve(&on_connected, |e| {
                                tracing::debug!("virtual inclinometer Modbus TCP: {e}")
                            })
                            .await;
                    }));
                }
                InclinometerKind::ModbusRtu => {
                    let link_to = i
                        .modbus
                        .as_ref()
                        .and_then(|m| m.path.as_deref())
                        .filter(|_| opts.link_paths);
                    let (master, name) = open_pty(&mut held, link_to, &mut endpoints.links)?;
                    endpoints.inclinometer_pty = Some(name);
                    let svc = inclinometer::InclinometerService::new(bench.clone(), i, false)?;
                    let abort = until_down(bench.clone(), shut_rx.clone());
                    tasks.push(tokio::spawn(async move {
                        let server = tokio_modbus::server::rtu::Server::new(master);
                        let _ = server.serve_until(svc, abort).await;
                    }));
                }
                InclinometerKind::Serial => {
                    let link_to = i
                        .serial
                        .as_ref()
                        .map(|s| s.path.as_str())
                        .filter(|_| opts.link_paths);
                    let (master, name) = open_pty(&mut held, link_to, &mut endpoints.links)?;
                    endpoints.inclinometer_pty = Some(name);
                    let server = inclinometer::SerialInclinometerServer::new(bench.clone(), i)?;
                    let shut = shut_rx.clone();
                    tasks.push(tokio::spawn(
                        async move { server.serve(master, shut).await },
                    ));
                }
            }
        }

        Ok(VirtualHardware {
            endpoints,
            bench,
            shutdown,
            tasks,
            _held: held,
        })
    }

    /// The device file a client uses to reach these virtual devices (the served file with its
    /// addresses and paths replaced by the actual endpoints).
    pub fn client_file(&self, file: &DeviceFile) -> DeviceFile {
        let mut f = file.clone();
        if let (Some(a), Some(m)) = (self.endpoints.modbus_tcp, f.turntable.modbus.as_mut()) {
            m.address = Some(a.to_string());
        }
        if let Some(p) = &self.endpoints.turntable_pty {
            if let Some(m) = f.turntable.modbus.as_mut() {
                m.path = Some(p.clone());
            }
            if let Some(s) = f.turntable.serial.as_mut() {
                s.path = p.clone();
            }
        }
        if let (Some(p), Some(s)) = (&self.endpoints.rlg_pty, f.rlg.slcan.as_mut()) {
            s.path = p.clone();
        }
        if let Some(i) = f.inclinometer.as_mut() {
            if let (Some(a), Some(m)) = (self.endpoints.inclinometer_modbus_tcp, i.modbus.as_mut())
            {
                m.address = Some(a.to_string());
            }
            if let Some(p) = &self.endpoints.inclinometer_pty {
                if let Some(m) = i.modbus.as_mut() {
                    m.path = Some(p.clone());
                }
                if let Some(s) = i.serial.as_mut() {
                    s.path = p.clone();
                }
            }
        }
        f
    }

    /// Stop serving and remove links.
    pub async fn shutdown(mut self) {
        let _ = self.shutdown.send(true);
        for t in self.tasks.drain(..) {
            t.abort();
            let _ = t.await;
        }
    }
}

/// A TCP listener on `over` or else on the device file's `address` (key `key`), refused
/// unless it is on loopback.
async fn bind_loopback(
    over: Option<SocketAddr>,
    address: Option<&str>,
    key: &str,
) -> Result<tokio::net::TcpListener, VirtualError> {
    let addr: SocketAddr = match over {
        Some(a) => a,
        None => address
            .unwrap_or("")
            .parse()
            .map_err(|e| VirtualError::Config(format!("{key} must be ip:port to serve: {e}")))?,
    };
    if !addr.ip().is_loopback() {
        return Err(VirtualError::Config(format!(
            "refusing to serve on {addr}: the virtual hardware listens on loopback only"
        )));
    }
    tokio::net::TcpListener::bind(addr)
        .await
        .map_err(io_err(format!("bind {addr}")))
}

/// Resolves when shutdown is requested or the injected disconnect has happened.
async fn until_down(bench: SimBench, mut shut: watch::Receiver<bool>) {
    loop {
        if *shut.borrow() || bench.is_disconnected() {
            return;
        }
        tokio::select! {
            _ = shut.changed() => {}
            _ = tokio::time::sleep(Duration::from_millis(10)) => {}
        }
    }
}
