//! Virtual hardware: the simulated bench behind real protocol servers, so the real adapters
//! run over real sockets and pseudo-terminals.
//!
//! What is served follows the device file (the same file the client side uses):
//! - `turntable.kind = "modbus-tcp"`: a Modbus TCP server on `modbus.address` (loopback only);
//! - `"modbus-rtu"` / `"serial"`: Modbus RTU / the ASCII protocol on a pty; `path` becomes a
//!   symlink to the pty's slave side (when links are enabled, as in `northbench virtual`);
//! - `rlg.kind = "slcan"`: an SLCAN dongle on a pty (symlink at `slcan.path`).
//!
//! The bench runs in real time (one RLG frame per sample period). Faults from `[faults]` apply:
//! frame drop/duplicate/reorder, stall, a Modbus exception on a named register, disconnect
//! after N s (TCP connections are closed and refused, ptys are closed), garbage lines on the
//! serial links, latency jitter on responses.

use super::can_frame::CanFrame;
use super::file::{
    DeviceFile, ModbusConfig, RegisterConfig, RegisterTable, RlgKind, SerialTurntableConfig,
    TurntableKind,
};
use super::modbus::{regs, MAX_READ_REGISTERS};
use super::serial_template::{seal, unseal, Template, Value};
use super::sim::{tick_frame, FrameFaults, SimBench};
use super::slcan::{encode_frame, parse_command, Command, LineSplitter, Token};
use super::{DeviceError, Direction, ErrorKind};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::future::Future;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt, ReadBuf};
use tokio::sync::{broadcast, watch};
use tokio::task::JoinHandle;
use tokio_modbus::{ExceptionCode, Request, Response, SlaveRequest};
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
        let (shutdown, shut_rx) = watch::channel(false);
        let (frames_tx, _) = broadcast::channel::<CanFrame>(8192);
        let mut tasks = Vec::new();
        let mut held = Vec::new();
        let mut endpoints = Endpoints::default();

        // The clock: one step per sample period, real time.
        {
            let bench = bench.clone();
            let layout = file
                .rlg
                .frame
                .clone()
                .unwrap_or_else(super::file::FrameLayout::default_virtual);
            let tx = frames_tx.clone();
            let mut faults = FrameFaults::new(&file.faults);
            let period = Duration::from_secs_f64(1.0 / file.rlg.sample_rate_hz);
            let mut shut = shut_rx.clone();
            tasks.push(tokio::spawn(async move {
                let mut iv = tokio::time::interval(period);
                iv.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
                let mut out = Vec::with_capacity(2);
                loop {
                    tokio::select! {
                        _ = iv.tick() => {}
                        _ = shut.changed() => break,
                    }
                    let tick = bench.step();
                    let at_rate = bench.lock().physics.at_rate(bench.rate_tolerance_dps);
                    out.clear();
                    faults.apply(tick_frame(&layout, &tick, at_rate), &mut out);
                    for f in out.drain(..) {
                        let _ = tx.send(f);
                    }
                }
            }));
        }

        match file.turntable.kind {
            TurntableKind::Sim => {}
            TurntableKind::ModbusTcp => {
                let map = modbus_map(file)?;
                let addr: SocketAddr = match opts.tcp_bind_override {
                    Some(a) => a,
                    None => map.address.as_deref().unwrap_or("").parse().map_err(|e| {
                        VirtualError::Config(format!(
                            "modbus.address must be ip:port to serve: {e}"
                        ))
                    })?,
                };
                if !addr.ip().is_loopback() {
                    return Err(VirtualError::Config(format!(
                        "refusing to serve on {addr}: the virtual hardware listens on loopback only"
                    )));
                }
                let listener = tokio::net::TcpListener::bind(addr)
                    .await
                    .map_err(io_err(format!("bind {addr}")))?;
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
            RlgKind::Sim => {}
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

fn modbus_map(file: &DeviceFile) -> Result<ModbusConfig, VirtualError> {
    file.turntable
        .modbus
        .clone()
        .ok_or_else(|| VirtualError::Config("missing [turntable.modbus]".into()))
}

/// Open a pty pair for a served device: the slave end is kept open in `held` (so clients can
/// come and go), and linked from `link_to` when given. Returns the master end and the pty path.
fn open_pty(
    held: &mut Vec<SerialStream>,
    link_to: Option<&str>,
    links: &mut Vec<(PathBuf, String)>,
) -> Result<(SerialStream, String), VirtualError> {
    let (master, slave) = SerialStream::pair().map_err(|e| VirtualError::Io {
        what: "pty pair".into(),
        message: e.to_string(),
    })?;
    let name = pty_name(&slave)?;
    held.push(slave);
    if let Some(p) = link_to {
        links.push((link(p, &name)?, name.clone()));
    }
    Ok((master, name))
}

fn pty_name(s: &SerialStream) -> Result<String, VirtualError> {
    use tokio_serial::SerialPort;
    s.name()
        .ok_or_else(|| VirtualError::Config("pty has no name".into()))
}

/// Create (or replace) a symlink `path` → `target`. An existing non-symlink is not touched.
fn link(path: &str, target: &str) -> Result<PathBuf, VirtualError> {
    let p = PathBuf::from(path);
    if let Ok(meta) = std::fs::symlink_metadata(&p) {
        if meta.file_type().is_symlink() {
            std::fs::remove_file(&p).map_err(io_err(format!("remove old link {path}")))?;
        } else {
            return Err(VirtualError::Config(format!(
                "{path} exists and is not a symlink; not replacing it"
            )));
        }
    }
    std::os::unix::fs::symlink(target, &p)
        .map_err(io_err(format!("symlink {path} -> {target}")))?;
    Ok(p)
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

/// A TCP stream that reads EOF once the injected disconnect has happened, so the server
/// closes the connection, and that goes silent (never reads again) once the injected
/// unresponsiveness has begun, if it was opened before.
struct CutStream<T> {
    inner: T,
    bench: SimBench,
    /// Bench time when the connection was accepted, s.
    opened_at_s: f64,
}

impl<T> CutStream<T> {
    fn stuck(&self) -> bool {
        self.bench
            .faults
            .unresponsive_after_s
            .is_some_and(|h| self.opened_at_s < h && self.bench.lock().physics.t_s() >= h)
    }
}

impl<T: AsyncRead + Unpin> AsyncRead for CutStream<T> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<std::io::Result<()>> {
        if self.bench.is_disconnected() {
            return Poll::Ready(Ok(()));
        }
        if self.stuck() {
            // Never woken: the connection hangs until the client gives up or the server stops.
            return Poll::Pending;
        }
        Pin::new(&mut self.inner).poll_read(cx, buf)
    }
}

impl<T: AsyncWrite + Unpin> AsyncWrite for CutStream<T> {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<std::io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write(cx, buf)
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

#[derive(Debug, Default)]
struct Holding {
    /// Raw words written to the writable registers, by address.
    words: BTreeMap<u16, u16>,
}

/// The simulated turntable controller as a Modbus slave.
#[derive(Clone)]
pub struct TurntableService {
    bench: SimBench,
    map: Arc<ModbusConfig>,
    holding: Arc<Mutex<Holding>>,
    rng: Arc<Mutex<ChaCha8Rng>>,
    tcp: bool,
}

type ServiceFuture = Pin<Box<dyn Future<Output = Result<Option<Response>, ExceptionCode>> + Send>>;

impl TurntableService {
    pub fn new(bench: SimBench, map: ModbusConfig, tcp: bool) -> Self {
        Self {
            bench,
            map: Arc::new(map),
            holding: Arc::new(Mutex::new(Holding::default())),
            rng: Arc::new(Mutex::new(ChaCha8Rng::seed_from_u64(7))),
            tcp,
        }
    }

    fn overlapping(
        &self,
        table: RegisterTable,
        addr: u16,
        cnt: u16,
    ) -> Vec<(&String, &RegisterConfig)> {
        let (a0, a1) = (u32::from(addr), u32::from(addr) + u32::from(cnt));
        self.map
            .registers
            .iter()
            .filter(|(_, r)| {
                r.table == table
                    && u32::from(r.address) < a1
                    && a0 < u32::from(r.address) + r.span_words()
            })
            .collect()
    }

    fn fault_check(&self, regs: &[(&String, &RegisterConfig)]) -> Result<(), ExceptionCode> {
        let names: Vec<&str> = regs.iter().map(|(n, _)| n.as_str()).collect();
        if self.bench.exception_on(&names).is_some() {
            return Err(ExceptionCode::ServerDeviceFailure);
        }
        Ok(())
    }

    fn value_words(&self, name: &str, reg: &RegisterConfig) -> Result<Vec<u16>, ExceptionCode> {
        let st = self.bench.status();
        let holding = self.holding.lock().unwrap_or_else(|p| p.into_inner());
        let num = |v: f64| regs::encode(reg, v).ok_or(ExceptionCode::ServerDeviceFailure);
        match name {
            "rate" => num(st.rate_dps),
            "angle" => num(st.angle_deg),
            "status" => num(if st.zero_pulse_seen {
                f64::from(1u32 << self.map.zero_pulse_bit.min(15))
            } else {
                0.0
            }),
            "faults" => num(f64::from(st.faults)),
            "identity" => Ok(regs::encode_string(&self.bench.identity, reg.count)),
            "run" | "rate_setpoint" | "accel_setpoint" | "capture_select" => Ok((0..reg
                .span_words())
                .map(|i| {
                    holding
                        .words
                        .get(&reg.address.wrapping_add(i as u16))
                        .copied()
                        .unwrap_or(0)
                })
                .collect()),
            "capture_data" => {
                let sel_reg = self
                    .map
                    .registers
                    .get("capture_select")
                    .ok_or(ExceptionCode::IllegalDataAddress)?;
                let sel_words: Vec<u16> = (0..sel_reg.span_words())
                    .map(|i| {
                        holding
                            .words
                            .get(&sel_reg.address.wrapping_add(i as u16))
                            .copied()
                            .unwrap_or(0)
                    })
                    .collect();
                let first = regs::decode(sel_reg, &sel_words)
                    .ok_or(ExceptionCode::ServerDeviceFailure)?
                    / sel_reg.scale;
                drop(holding);
                let angles = self
                    .bench
                    .capture(first.round().max(0.0) as u64, usize::from(reg.count))
                    .or_else(|| {
                        // Near the head of the buffer: serve what exists, pad with the last.
                        (1..usize::from(reg.count))
                            .rev()
                            .find_map(|n| self.bench.capture(first.round().max(0.0) as u64, n))
                    })
                    .ok_or(ExceptionCode::IllegalDataValue)?;
                let mut w = Vec::new();
                for i in 0..usize::from(reg.count) {
                    let a = angles.get(i).or(angles.last()).copied().unwrap_or(0.0);
                    w.extend(
                        regs::encode(
                            &RegisterConfig {
                                count: 1,
                                ..reg.clone()
                            },
                            a,
                        )
                        .ok_or(ExceptionCode::ServerDeviceFailure)?,
                    );
                }
                Ok(w)
            }
            _ => Err(ExceptionCode::IllegalDataAddress),
        }
    }

    fn read(&self, table: RegisterTable, addr: u16, cnt: u16) -> Result<Vec<u16>, ExceptionCode> {
        if cnt == 0 || cnt > MAX_READ_REGISTERS {
            return Err(ExceptionCode::IllegalDataValue);
        }
        let regs_hit = self.overlapping(table, addr, cnt);
        self.fault_check(&regs_hit)?;
        let mut image: BTreeMap<u32, u16> = BTreeMap::new();
        for (name, reg) in &regs_hit {
            for (i, w) in self.value_words(name, reg)?.into_iter().enumerate() {
                image.insert(u32::from(reg.address) + i as u32, w);
            }
        }
        (u32::from(addr)..u32::from(addr) + u32::from(cnt))
            .map(|a| {
                image
                    .get(&a)
                    .copied()
                    .ok_or(ExceptionCode::IllegalDataAddress)
            })
            .collect()
    }

    fn write(&self, addr: u16, words: &[u16]) -> Result<(), ExceptionCode> {
        if words.is_empty() || words.len() > 123 {
            return Err(ExceptionCode::IllegalDataValue);
        }
        let cnt = words.len() as u16;
        if u32::from(addr) + u32::from(cnt) > 0x1_0000 {
            return Err(ExceptionCode::IllegalDataAddress);
        }
        let hit = self.overlapping(RegisterTable::Holding, addr, cnt);
        self.fault_check(&hit)?;
        let (a0, a1) = (u32::from(addr), u32::from(addr) + u32::from(cnt));
        for (name, reg) in &hit {
            if !matches!(
                name.as_str(),
                "run" | "rate_setpoint" | "accel_setpoint" | "capture_select"
            ) {
                return Err(ExceptionCode::IllegalDataAddress);
            }
            // Multi-word registers must be written whole.
            if u32::from(reg.address) < a0 || u32::from(reg.address) + reg.span_words() > a1 {
                return Err(ExceptionCode::IllegalDataAddress);
            }
        }
        let covered: u32 = hit.iter().map(|(_, r)| r.span_words()).sum();
        if covered != u32::from(cnt) {
            return Err(ExceptionCode::IllegalDataAddress);
        }
        let mut h = self.holding.lock().unwrap_or_else(|p| p.into_inner());
        let old = h.words.clone();
        for (i, w) in words.iter().enumerate() {
            h.words.insert(addr.wrapping_add(i as u16), *w);
        }
        let value = |name: &str, h: &Holding| -> Option<f64> {
            let r = self.map.registers.get(name)?;
            let w: Vec<u16> = (0..r.span_words())
                .map(|i| {
                    h.words
                        .get(&r.address.wrapping_add(i as u16))
                        .copied()
                        .unwrap_or(0)
                })
                .collect();
            regs::decode(r, &w)
        };
        let setpoint = value("rate_setpoint", &h).unwrap_or(0.0);
        let run = value("run", &h).unwrap_or(0.0) != 0.0;
        if !setpoint.is_finite() || setpoint.abs() > self.bench.limits.max_rate_dps + 1e-9 {
            h.words = old;
            return Err(ExceptionCode::IllegalDataValue);
        }
        if hit.iter().any(|(n, _)| n.as_str() == "accel_setpoint") {
            let a = value("accel_setpoint", &h).unwrap_or(0.0);
            if !(a.is_finite() && a > 0.0 && a <= self.bench.limits.max_accel_dps2 + 1e-9) {
                h.words = old;
                return Err(ExceptionCode::IllegalDataValue);
            }
            self.bench.set_accel(a);
        }
        drop(h);
        self.bench.command(if run { setpoint } else { 0.0 });
        Ok(())
    }

    /// Answer one request (what the Modbus servers call).
    pub fn handle(&self, req: &Request<'_>) -> Result<Response, ExceptionCode> {
        match req {
            Request::ReadHoldingRegisters(a, n) => self
                .read(RegisterTable::Holding, *a, *n)
                .map(Response::ReadHoldingRegisters),
            Request::ReadInputRegisters(a, n) => self
                .read(RegisterTable::Input, *a, *n)
                .map(Response::ReadInputRegisters),
            Request::WriteSingleRegister(a, w) => self
                .write(*a, &[*w])
                .map(|()| Response::WriteSingleRegister(*a, *w)),
            Request::WriteMultipleRegisters(a, ws) => self
                .write(*a, ws)
                .map(|()| Response::WriteMultipleRegisters(*a, ws.len() as u16)),
            _ => Err(ExceptionCode::IllegalFunction),
        }
    }
}

impl tokio_modbus::server::Service for TurntableService {
    type Request = SlaveRequest<'static>;
    type Response = Option<Response>;
    type Exception = ExceptionCode;
    type Future = ServiceFuture;

    fn call(&self, req: Self::Request) -> Self::Future {
        // RTU: answer only our slave id (others stay silent, as on a shared bus). TCP: the
        // unit id is not checked (gateways use 0 or 255).
        if !self.tcp && req.slave != self.map.slave_id {
            return Box::pin(async { Ok(None) });
        }
        let delay = {
            let mut rng = self.rng.lock().unwrap_or_else(|p| p.into_inner());
            self.bench.jitter(&mut rng)
        };
        let result = self.handle(&req.request).map(Some);
        Box::pin(async move {
            if !delay.is_zero() {
                tokio::time::sleep(delay).await;
            }
            result
        })
    }
}

/// The simulated turntable behind the serial ASCII protocol.
struct SerialTurntableServer {
    bench: SimBench,
    cfg: SerialTurntableConfig,
    set_accel: Option<(Template, Template)>,
    identify: (Template, Template),
    set_rate: (Template, Template),
    stop: (Template, Template),
    status: (Template, Template),
}

impl SerialTurntableServer {
    fn new(bench: SimBench, cfg: SerialTurntableConfig) -> Result<Self, VirtualError> {
        let t = |s: &str| Template::parse(s).map_err(VirtualError::Config);
        let c = &cfg.commands;
        let set_accel = match &c.set_accel {
            Some(a) => Some((t(&a.send)?, t(&a.expect)?)),
            None => None,
        };
        Ok(Self {
            set_accel,
            identify: (t(&c.identify.send)?, t(&c.identify.expect)?),
            set_rate: (t(&c.set_rate.send)?, t(&c.set_rate.expect)?),
            stop: (t(&c.stop.send)?, t(&c.stop.expect)?),
            status: (t(&c.status.send)?, t(&c.status.expect)?),
            bench,
            cfg,
        })
    }

    fn respond(&self, line: &str) -> String {
        let err = |m: &str| format!("{} {m}", self.cfg.error_prefix);
        let msg = match unseal(self.cfg.checksum, &self.cfg.checksum_separator, line) {
            Ok(m) => m,
            Err(_) => return err("checksum"),
        };
        let st = self.bench.status();
        let mut v: BTreeMap<&str, Value> = BTreeMap::new();
        v.insert("id", Value::Text(self.bench.identity.clone()));
        v.insert("rate_dps", Value::Num(st.rate_dps));
        v.insert("angle_deg", Value::Num(st.angle_deg));
        v.insert(
            "zero_pulse",
            Value::Text(u8::from(st.zero_pulse_seen).to_string()),
        );
        v.insert("faults", Value::Text(st.faults.to_string()));
        v.insert("_", Value::Text(String::new()));
        let fmt = |t: &Template| t.format(&v).unwrap_or_else(|e| err(&e));
        if self.identify.0.capture(msg).is_some() {
            return fmt(&self.identify.1);
        }
        if self.stop.0.capture(msg).is_some() {
            self.bench.command(0.0);
            return fmt(&self.stop.1);
        }
        if self.status.0.capture(msg).is_some() {
            return fmt(&self.status.1);
        }
        if let Some((send, expect)) = &self.set_accel {
            if let Some(c) = send.capture(msg) {
                return match c
                    .get("accel_dps2")
                    .and_then(|s| s.trim().parse::<f64>().ok())
                {
                    Some(a)
                        if a.is_finite()
                            && a > 0.0
                            && a <= self.bench.limits.max_accel_dps2 + 1e-9 =>
                    {
                        self.bench.set_accel(a);
                        fmt(expect)
                    }
                    Some(_) => err("accel limit"),
                    None => err("bad argument"),
                };
            }
        }
        if let Some(c) = self.set_rate.0.capture(msg) {
            let rate = c.get("rate_dps").and_then(|s| s.trim().parse::<f64>().ok());
            let dir = match c.get("dir") {
                Some(d) => Direction::parse(d.trim()),
                None => Some(Direction::Cw),
            };
            return match (rate, dir) {
                (Some(r), Some(d))
                    if r.is_finite() && r >= 0.0 && r <= self.bench.limits.max_rate_dps + 1e-9 =>
                {
                    if self.bench.exception_on(&["rate_setpoint", "run"]).is_some() {
                        return err("device failure");
                    }
                    self.bench.command(r * d.sign());
                    fmt(&self.set_rate.1)
                }
                (Some(_), Some(_)) => err("rate limit"),
                _ => err("bad argument"),
            };
        }
        err("unknown command")
    }

    async fn serve(self, port: SerialStream, mut shut: watch::Receiver<bool>) {
        let (mut rd, mut wr) = tokio::io::split(port);
        let mut buf = Vec::new();
        let mut chunk = [0u8; 256];
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut lines: u64 = 0;
        let term = self.cfg.terminator.clone().into_bytes();
        loop {
            if self.bench.is_disconnected() {
                return;
            }
            let n = tokio::select! {
                r = rd.read(&mut chunk) => match r { Ok(0) | Err(_) => return, Ok(n) => n },
                _ = shut.changed() => return,
                _ = tokio::time::sleep(Duration::from_millis(20)) => continue,
            };
            if self.bench.is_disconnected() {
                return;
            }
            buf.extend_from_slice(&chunk[..n]);
            if buf.len() > 4096 {
                buf.clear();
            }
            while let Some(pos) = find(&buf, &term) {
                let line: Vec<u8> = buf.drain(..pos + term.len()).take(pos).collect();
                let line = String::from_utf8_lossy(&line).into_owned();
                let resp = seal(
                    self.cfg.checksum,
                    &self.cfg.checksum_separator,
                    &self.respond(line.trim_start_matches(['\r', '\n'])),
                );
                let d = self.bench.jitter(&mut rng);
                if !d.is_zero() {
                    tokio::time::sleep(d).await;
                }
                lines += 1;
                let mut out = Vec::new();
                if self.bench.faults.garbage_every_n > 0
                    && lines % self.bench.faults.garbage_every_n == 0
                {
                    out.extend_from_slice(&garbage(&mut rng));
                    out.extend_from_slice(&term);
                }
                out.extend_from_slice(resp.as_bytes());
                out.extend_from_slice(&term);
                if wr.write_all(&out).await.is_err() || wr.flush().await.is_err() {
                    return;
                }
            }
        }
    }
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    if needle.is_empty() {
        return None;
    }
    hay.windows(needle.len()).position(|w| w == needle)
}

/// Garbage: printable-looking noise and high bytes, never a valid line of either protocol.
fn garbage(rng: &mut ChaCha8Rng) -> Vec<u8> {
    let n = rng.random_range(3..20);
    let mut v = vec![b'~'];
    v.extend((0..n).map(|_| {
        let b: u8 = rng.random();
        if b == b'\r' || b == b'\n' || b == 0x07 {
            b'#'
        } else {
            b
        }
    }));
    v
}

/// The simulated SLCAN dongle.
struct SlcanDongle {
    bench: SimBench,
    frames: broadcast::Receiver<CanFrame>,
    garbage_every_n: u64,
    jitter_max_s: f64,
}

impl SlcanDongle {
    async fn serve(mut self, port: SerialStream, mut shut: watch::Receiver<bool>) {
        let (mut rd, mut wr) = tokio::io::split(port);
        let mut splitter = LineSplitter::default();
        let mut chunk = [0u8; 256];
        let mut open = false;
        let mut timestamps = false;
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let mut sent: u64 = 0;
        let t0 = tokio::time::Instant::now();
        let mut out: Vec<u8> = Vec::with_capacity(4096);
        loop {
            if self.bench.is_disconnected() {
                return;
            }
            out.clear();
            tokio::select! {
                r = rd.read(&mut chunk) => {
                    let n = match r { Ok(0) | Err(_) => return, Ok(n) => n };
                    if self.bench.is_disconnected() {
                        return;
                    }
                    let mut toks = Vec::new();
                    splitter.push(&chunk[..n], &mut toks);
                    for t in toks {
                        let reply: &[u8] = match t {
                            Token::Line(l) => match parse_command(&l) {
                                Ok(Command::Open) if !open => { open = true; b"\r" }
                                Ok(Command::Close) if open => { open = false; b"\r" }
                                Ok(Command::Bitrate(_)) | Ok(Command::Timestamps(_)) if open => b"\x07",
                                Ok(Command::Bitrate(_)) => b"\r",
                                Ok(Command::Timestamps(on)) => { timestamps = on; b"\r" }
                                Ok(Command::Version) => b"V1013\r",
                                Ok(Command::Serial) => b"NNB01\r",
                                Ok(Command::Transmit(f)) if open => if f.extended { b"Z\r" } else { b"z\r" },
                                _ => b"\x07",
                            },
                            Token::Bel | Token::TooLong => b"\x07",
                        };
                        out.extend_from_slice(reply);
                    }
                }
                f = self.frames.recv() => {
                    match f {
                        Ok(f) if open => {
                            let d = if self.jitter_max_s > 0.0 {
                                Duration::from_secs_f64(rng.random_range(0.0..self.jitter_max_s))
                            } else { Duration::ZERO };
                            if !d.is_zero() { tokio::time::sleep(d).await; }
                            sent += 1;
                            if self.garbage_every_n > 0 && sent % self.garbage_every_n == 0 {
                                out.extend_from_slice(&garbage(&mut rng));
                                out.push(b'\r');
                            }
                            let ts = timestamps.then(|| (t0.elapsed().as_millis() % 60000) as u16);
                            out.extend_from_slice(encode_frame(&f, ts).as_bytes());
                        }
                        Ok(_) => {}
                        Err(broadcast::error::RecvError::Lagged(n)) => {
                            tracing::warn!("virtual SLCAN dongle: {n} frames lost (writer too slow)");
                        }
                        Err(broadcast::error::RecvError::Closed) => return,
                    }
                }
                _ = shut.changed() => return,
                _ = tokio::time::sleep(Duration::from_millis(20)) => {}
            }
            if !out.is_empty() && (wr.write_all(&out).await.is_err() || wr.flush().await.is_err()) {
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn service() -> TurntableService {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("devices/virtual-modbus-tcp.toml");
        let file = DeviceFile::load(&path).unwrap();
        let map = file.turntable.modbus.clone().unwrap();
        TurntableService::new(SimBench::new(&file), map, true)
    }

    proptest! {
        /// Whatever a client sends, the virtual controller answers or raises an exception,
        /// never panics, and never commands a rate beyond its limit.
        #[test]
        fn arbitrary_requests_never_panic(ops in proptest::collection::vec((0u8..4, any::<u16>(), 0u16..130, proptest::collection::vec(any::<u16>(), 0..6)), 1..40)) {
            let svc = service();
            for (op, addr, cnt, words) in ops {
                let addr = if addr % 3 == 0 { addr % 128 } else { addr };
                let req = match op {
                    0 => Request::ReadHoldingRegisters(addr, cnt),
                    1 => Request::ReadInputRegisters(addr, cnt),
                    2 => Request::WriteSingleRegister(addr, words.first().copied().unwrap_or(0)),
                    _ => Request::WriteMultipleRegisters(addr, std::borrow::Cow::Owned(words)),
                };
                if let Ok(Response::ReadHoldingRegisters(w) | Response::ReadInputRegisters(w)) = svc.handle(&req) {
                    prop_assert_eq!(w.len(), usize::from(cnt));
                }
                prop_assert!(svc.bench.target_dps().abs() <= svc.bench.limits.max_rate_dps);
            }
        }
    }
}
