//! Turntable over Modbus TCP or RTU (tokio-modbus 0.17 client).
//!
//! - Register map, scaling, word order and slave id come from the device file.
//! - Every request runs under a timeout of `request_timeout_s` of awake time
//!   ([`within_awake`]: tokio-modbus has none of its own, and a loaded host must not turn a
//!   waiting answer into silence); a timed-out link is dropped so a late answer cannot be
//!   taken for the next one.
//! - A lost link is reopened at most `reconnect_attempts` times, waiting
//!   `reconnect_backoff_s`, 2×, 4×… between attempts; then `Disconnected` ("lost after …"). A
//!   link that never opened is reported as such ("cannot connect to …").
//! - Bytes that arrive but make no Modbus answer (garbage, a wrong protocol, a truncated
//!   frame) are a `Protocol` error ("garbled answer"), told apart from no answer at all
//!   (`Timeout`) by counting the bytes received since the request.
//! - RTU: the line's framing (data bits, parity, stop bits) from the file; default 8E1, the
//!   Modbus serial-line specification's default.
//! - Exceptions are reported with the register's name; reads never exceed 125 registers.
//! - A commanded rate beyond `max_rate_dps` is refused (`LimitExceeded`) before anything is
//!   sent.
//!
//! Semantics of the map: `rate_setpoint` is the signed rate (positive = CW), `run` is 1 to
//! run and 0 to stop; `rate`, `angle` read back; bit `zero_pulse_bit` of `status` is the
//! zero-pulse flag; `faults` (optional) are fault bits. The capture buffer: write the first
//! sample number to `capture_select` (u32), then read up to `capture_data.count` angles.

use super::modbus_map::{self as regs, exception_name, MAX_READ_REGISTERS};
use super::modbus_stop::{blocking_tcp_write, rtu_write_frame};
use super::serial::{dup_port, lock_dup, write_by, PortDup};
use crate::device::awake_timeout::within_awake;
use crate::device::file::{
    ModbusConfig, RegisterConfig, RegisterTable, SerialFraming, TurntableConfig, TurntableKind,
};
use crate::device::{
    BoxError, DeviceError, Direction, ErrorKind, Identity, Turntable, TurntableLimits,
    TurntableStatus,
};
use async_trait::async_trait;
use std::time::Duration;
use tokio_modbus::client::{Context, Reader, Writer};
use tokio_modbus::Slave;

#[derive(Debug, thiserror::Error)]
pub enum ModbusError {
    #[error("Modbus: no answer within {after:?} {action} register `{register}`")]
    Timeout {
        register: String,
        action: &'static str,
        after: Duration,
    },
    #[error("Modbus: exception {} {action} register `{register}` (address {address})", exception_name(*code))]
    Exception {
        register: String,
        action: &'static str,
        address: u16,
        /// The exception the controller answered.
        code: tokio_modbus::ExceptionCode,
    },
    #[error("Modbus: link to {endpoint} lost after {attempts} reconnect attempt(s): {last}")]
    Disconnected {
        endpoint: String,
        attempts: u32,
        last: String,
    },
    #[error("Modbus: cannot connect to {endpoint} ({attempts} attempt(s)): {last}")]
    ConnectFailed {
        endpoint: String,
        attempts: u32,
        last: String,
    },
    #[error("Modbus: garbled answer {action} register `{register}`: {detail}")]
    Garbled {
        register: String,
        action: &'static str,
        detail: String,
    },
    #[error("Modbus: protocol error {action} register `{register}`: {message}")]
    Protocol {
        register: String,
        action: &'static str,
        message: String,
    },
    #[error("Modbus: {0}")]
    Limit(String),
    #[error("Modbus: configuration: {0}")]
    Config(String),
}

impl DeviceError for ModbusError {
    fn kind(&self) -> ErrorKind {
        match self {
            ModbusError::Timeout { .. } => ErrorKind::Timeout,
            ModbusError::Exception { .. } => ErrorKind::DeviceFault,
            ModbusError::Disconnected { .. } | ModbusError::ConnectFailed { .. } => {
                ErrorKind::Disconnected
            }
            ModbusError::Garbled { .. } => ErrorKind::Protocol,
            ModbusError::Protocol { .. } => ErrorKind::Protocol,
            ModbusError::Limit(_) => ErrorKind::LimitExceeded,
            ModbusError::Config(_) => ErrorKind::Configuration,
        }
    }
}

enum Link {
    Tcp(String),
    Rtu {
        path: String,
        baud: u32,
        framing: SerialFraming,
    },
    /// An already open context (tests); cannot be reopened.
    Attached,
}

/// A turntable on Modbus.
pub struct ModbusTurntable {
    cfg: TurntableConfig,
    map: ModbusConfig,
    link: Link,
    ctx: Option<Context>,
    timeout: Duration,
    endpoint: String,
    /// RTU: a duplicate of the open port's descriptor for the emergency stop (None while the
    /// link is down, so it never holds the port's lock across a reopen).
    emergency_port: PortDup,
    /// Bytes received since the current request was sent (links this adapter opened).
    rx: RxTally,
    /// Whether the link was ever open (a failed first connect is not a lost link).
    connected_once: bool,
}

/// The bytes a link received since [`reset`](Self::reset): their number and the first few.
#[derive(Debug, Clone, Default)]
struct RxTally(std::sync::Arc<std::sync::Mutex<(usize, Vec<u8>)>>);

impl RxTally {
    const KEEP: usize = 16;

    fn lock(&self) -> std::sync::MutexGuard<'_, (usize, Vec<u8>)> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }
    fn reset(&self) {
        let mut t = self.lock();
        t.0 = 0;
        t.1.clear();
    }
    fn note(&self, bytes: &[u8]) {
        let mut t = self.lock();
        t.0 += bytes.len();
        let room = Self::KEEP.saturating_sub(t.1.len());
        t.1.extend_from_slice(&bytes[..bytes.len().min(room)]);
    }
    /// `None` if nothing came; else "N byte(s) (first: 68 65 …)".
    fn describe(&self) -> Option<String> {
        let t = self.lock();
        (t.0 > 0).then(|| {
            let hex: Vec<String> = t.1.iter().map(|b| format!("{b:02X}")).collect();
            format!(
                "{} byte(s) that make no Modbus reply (first: {}{})",
                t.0,
                hex.join(" "),
                if t.0 > t.1.len() { " …" } else { "" }
            )
        })
    }
}

/// A transport that tallies what it receives into an [`RxTally`].
#[derive(Debug)]
struct Tallied<S> {
    inner: S,
    tally: RxTally,
}

impl<S: tokio::io::AsyncRead + Unpin> tokio::io::AsyncRead for Tallied<S> {
    fn poll_read(
        self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &mut tokio::io::ReadBuf<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        let this = self.get_mut();
        let before = buf.filled().len();
        let r = std::pin::Pin::new(&mut this.inner).poll_read(cx, buf);
        if let std::task::Poll::Ready(Ok(())) = &r {
            this.tally.note(&buf.filled()[before..]);
        }
        r
    }
}

impl<S: tokio::io::AsyncWrite + Unpin> tokio::io::AsyncWrite for Tallied<S> {
    fn poll_write(
        self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &[u8],
    ) -> std::task::Poll<std::io::Result<usize>> {
        std::pin::Pin::new(&mut self.get_mut().inner).poll_write(cx, buf)
    }
    fn poll_flush(
        self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.get_mut().inner).poll_flush(cx)
    }
    fn poll_shutdown(
        self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.get_mut().inner).poll_shutdown(cx)
    }
}

impl Drop for ModbusTurntable {
    fn drop(&mut self) {
        lock_dup(&self.emergency_port).take();
    }
}

impl std::fmt::Debug for ModbusTurntable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModbusTurntable")
            .field("endpoint", &self.endpoint)
            .finish()
    }
}

impl ModbusTurntable {
    /// An adapter for a `modbus-tcp` or `modbus-rtu` device file section (connects lazily).
    pub fn from_config(cfg: &TurntableConfig) -> Result<Self, ModbusError> {
        let map = cfg
            .modbus
            .clone()
            .ok_or_else(|| ModbusError::Config("missing [turntable.modbus]".into()))?;
        let link = match cfg.kind {
            TurntableKind::ModbusTcp => Link::Tcp(
                map.address
                    .clone()
                    .ok_or_else(|| ModbusError::Config("modbus-tcp needs `address`".into()))?,
            ),
            TurntableKind::ModbusRtu => Link::Rtu {
                path: map
                    .path
                    .clone()
                    .ok_or_else(|| ModbusError::Config("modbus-rtu needs `path`".into()))?,
                baud: map.baud,
                framing: map.framing(),
            },
            k => {
                return Err(ModbusError::Config(format!(
                    "kind {} is not Modbus",
                    k.as_str()
                )))
            }
        };
        let endpoint = match &link {
            Link::Tcp(a) => format!("tcp://{a}"),
            Link::Rtu {
                path,
                baud,
                framing,
            } => format!("rtu://{path} ({baud} {framing})"),
            Link::Attached => "attached".into(),
        };
        Ok(Self {
            cfg: cfg.clone(),
            map,
            link,
            ctx: None,
            timeout: Duration::from_secs_f64(cfg.request_timeout_s),
            endpoint,
            emergency_port: Default::default(),
            rx: RxTally::default(),
            connected_once: false,
        })
    }

    /// An adapter over an already attached tokio-modbus context (no reconnect).
    pub fn from_context(cfg: &TurntableConfig, ctx: Context) -> Result<Self, ModbusError> {
        let mut c = cfg.clone();
        c.kind = TurntableKind::ModbusTcp;
        if let Some(m) = c.modbus.as_mut() {
            m.address.get_or_insert_with(|| "attached".into());
        }
        let mut me = Self::from_config(&c)?;
        me.link = Link::Attached;
        me.endpoint = "attached".into();
        me.ctx = Some(ctx);
        me.connected_once = true;
        Ok(me)
    }

    /// Drop the link (and the emergency stop's duplicate of an RTU port, which would hold its
    /// lock).
    fn drop_link(&mut self) {
        self.ctx = None;
        lock_dup(&self.emergency_port).take();
    }

    /// Open the link; for RTU also a duplicate of the port's descriptor.
    async fn open(
        link: &Link,
        slave_id: u8,
        timeout: Duration,
        rx: &RxTally,
    ) -> Result<(Context, Option<std::fs::File>), String> {
        let slave = Slave(slave_id);
        match link {
            Link::Tcp(addr) => {
                let sa = tokio::net::lookup_host(addr.as_str())
                    .await
                    .map_err(|e| format!("cannot resolve {addr}: {e}"))?
                    .next()
                    .ok_or_else(|| format!("{addr} resolves to nothing"))?;
                match within_awake(timeout, tokio::net::TcpStream::connect(sa)).await {
                    Err(_) => Err(format!("connect to {addr} timed out")),
                    Ok(Err(e)) => Err(format!("connect to {addr}: {e}")),
                    Ok(Ok(stream)) => {
                        let _ = stream.set_nodelay(true);
                        let t = Tallied {
                            inner: stream,
                            tally: rx.clone(),
                        };
                        Ok((tokio_modbus::client::tcp::attach_slave(t, slave), None))
                    }
                }
            }
            Link::Rtu {
                path,
                baud,
                framing,
            } => {
                use tokio_serial::SerialPortBuilderExt;
                let port = super::serial::with_framing(tokio_serial::new(path, *baud), *framing)
                    .open_native_async()
                    .map_err(|e| format!("open {path}: {e}"))?;
                let dup = dup_port(&port);
                let t = Tallied {
                    inner: port,
                    tally: rx.clone(),
                };
                Ok((tokio_modbus::client::rtu::attach_slave(t, slave), dup))
            }
            Link::Attached => Err("attached context closed".into()),
        }
    }

    /// Make sure a context is open, reconnecting with backoff.
    async fn ensure(&mut self) -> Result<(), ModbusError> {
        if self.ctx.is_some() {
            return Ok(());
        }
        let attempts = self.cfg.reconnect_attempts.max(1);
        let mut backoff = Duration::from_secs_f64(self.cfg.reconnect_backoff_s);
        let mut last = String::new();
        for i in 0..attempts {
            if i > 0 {
                tokio::time::sleep(backoff).await;
                backoff = backoff.saturating_mul(2);
            }
            match Self::open(&self.link, self.map.slave_id, self.timeout, &self.rx).await {
                Ok((c, dup)) => {
                    self.ctx = Some(c);
                    self.connected_once = true;
                    *lock_dup(&self.emergency_port) = dup;
                    return Ok(());
                }
                Err(e) => {
                    tracing::warn!("Modbus connect attempt {} to {}: {e}", i + 1, self.endpoint);
                    last = e;
                }
            }
        }
        let endpoint = self.endpoint.clone();
        Err(if self.connected_once {
            ModbusError::Disconnected {
                endpoint,
                attempts,
                last,
            }
        } else {
            ModbusError::ConnectFailed {
                endpoint,
                attempts,
                last,
            }
        })
    }

    fn reg(&self, name: &str) -> Result<RegisterConfig, ModbusError> {
        self.map
            .registers
            .get(name)
            .cloned()
            .ok_or_else(|| ModbusError::Config(format!("register `{name}` not in the device file")))
    }

    /// Run one request with timeout and the reconnect policy. `f` gets the context.
    async fn call<T, F>(
        &mut self,
        register: &str,
        action: &'static str,
        address: u16,
        f: F,
    ) -> Result<T, ModbusError>
    where
        F: for<'a> Fn(
            &'a mut Context,
        ) -> std::pin::Pin<
            Box<dyn std::future::Future<Output = tokio_modbus::Result<T>> + Send + 'a>,
        >,
    {
        let attempts = self.cfg.reconnect_attempts.max(1);
        let mut tries = 0;
        loop {
            self.ensure().await?;
            let Some(ctx) = self.ctx.as_mut() else {
                return Err(ModbusError::Config("no link".into()));
            };
            self.rx.reset();
            match within_awake(self.timeout, f(ctx)).await {
                Err(_) => {
                    self.drop_link();
                    if let Some(got) = self.rx.describe() {
                        return Err(ModbusError::Garbled {
                            register: register.into(),
                            action,
                            detail: format!("within {:?}, {got}", self.timeout),
                        });
                    }
                    return Err(ModbusError::Timeout {
                        register: register.into(),
                        action,
                        after: self.timeout,
                    });
                }
                Ok(Ok(Ok(v))) => return Ok(v),
                Ok(Ok(Err(code))) => {
                    return Err(ModbusError::Exception {
                        register: register.into(),
                        action,
                        address,
                        code,
                    })
                }
                Ok(Err(tokio_modbus::Error::Protocol(p))) => {
                    self.drop_link();
                    return Err(ModbusError::Protocol {
                        register: register.into(),
                        action,
                        message: p.to_string(),
                    });
                }
                Ok(Err(tokio_modbus::Error::Transport(e)))
                    if e.kind() == std::io::ErrorKind::InvalidData =>
                {
                    // The codec could not make a reply of what came: the link is out of step.
                    self.drop_link();
                    let got = self.rx.describe().unwrap_or_default();
                    return Err(ModbusError::Garbled {
                        register: register.into(),
                        action,
                        detail: format!("{e}; {got}"),
                    });
                }
                Ok(Err(tokio_modbus::Error::Transport(e))) => {
                    self.drop_link();
                    tries += 1;
                    if tries > attempts || matches!(self.link, Link::Attached) {
                        return Err(ModbusError::Disconnected {
                            endpoint: self.endpoint.clone(),
                            attempts: tries.min(attempts),
                            last: e.to_string(),
                        });
                    }
                    let backoff = Duration::from_secs_f64(self.cfg.reconnect_backoff_s)
                        .saturating_mul(1u32 << (tries - 1).min(16));
                    tracing::warn!(
                        "Modbus transport error on {}: {e}; reconnecting",
                        self.endpoint
                    );
                    tokio::time::sleep(backoff).await;
                }
            }
        }
    }

    async fn read_words(
        &mut self,
        name: &str,
        reg: &RegisterConfig,
        offset: u16,
        cnt: u16,
    ) -> Result<Vec<u16>, ModbusError> {
        if cnt == 0 || cnt > MAX_READ_REGISTERS {
            return Err(ModbusError::Config(format!(
                "read of {cnt} registers (max {MAX_READ_REGISTERS})"
            )));
        }
        let addr = reg.address.saturating_add(offset);
        let table = reg.table;
        let words = self
            .call(name, "reading", addr, move |ctx| {
                Box::pin(async move {
                    match table {
                        RegisterTable::Holding => ctx.read_holding_registers(addr, cnt).await,
                        RegisterTable::Input => ctx.read_input_registers(addr, cnt).await,
                    }
                })
            })
            .await?;
        if words.len() != usize::from(cnt) {
            return Err(ModbusError::Protocol {
                register: name.into(),
                action: "reading",
                message: format!("asked for {cnt} registers, got {}", words.len()),
            });
        }
        Ok(words)
    }

    /// Read several numeric registers with as few requests as possible: registers of one
    /// table that follow each other without a gap are read together (≤ 125 a read). Exceptions name
    /// the registers of the failed block.
    async fn read_values<'n>(
        &mut self,
        names: &[&'n str],
    ) -> Result<Vec<(&'n str, f64)>, ModbusError> {
        let mut regs = Vec::with_capacity(names.len());
        for &n in names {
            regs.push((n, self.reg(n)?));
        }
        regs.sort_by_key(|(_, r)| (r.table == RegisterTable::Input, r.address));
        let mut out = Vec::with_capacity(names.len());
        let mut i = 0;
        while i < regs.len() {
            let (table, start) = (regs[i].1.table, regs[i].1.address);
            let mut j = i + 1;
            let mut end = u32::from(start) + regs[i].1.span_words();
            // Only registers that follow each other without a gap: a device may refuse an
            // unmapped address inside a block.
            while j < regs.len()
                && regs[j].1.table == table
                && u32::from(regs[j].1.address) == end
                && end + regs[j].1.span_words() - u32::from(start) <= u32::from(MAX_READ_REGISTERS)
            {
                end += regs[j].1.span_words();
                j += 1;
            }
            let block = &regs[i..j];
            let label = block
                .iter()
                .map(|(n, _)| *n)
                .collect::<Vec<_>>()
                .join("`, `");
            let words = self
                .read_words(&label, &block[0].1, 0, (end - u32::from(start)) as u16)
                .await?;
            for (n, r) in block {
                let off = usize::from(r.address - start);
                let v = regs::decode(r, &words[off..]).ok_or_else(|| ModbusError::Protocol {
                    register: (*n).into(),
                    action: "reading",
                    message: "cannot decode value".into(),
                })?;
                out.push((*n, v));
            }
            i = j;
        }
        Ok(out)
    }

    async fn write_value(&mut self, name: &str, value: f64) -> Result<(), ModbusError> {
        let reg = self.reg(name)?;
        let words = regs::encode(&reg, value).ok_or_else(|| {
            ModbusError::Limit(format!(
                "value {} does not fit register `{name}` ({:?}, scale {})",
                crate::input::fmt_num(value),
                reg.ty,
                crate::input::fmt_num(reg.scale)
            ))
        })?;
        let addr = reg.address;
        self.call(name, "writing", addr, move |ctx| {
            let words = words.clone();
            Box::pin(async move {
                if words.len() == 1 {
                    ctx.write_single_register(addr, words[0]).await
                } else {
                    ctx.write_multiple_registers(addr, &words).await
                }
            })
        })
        .await
    }
}

#[async_trait]
impl Turntable for ModbusTurntable {
    async fn connect(&mut self) -> Result<(), BoxError> {
        Ok(self.ensure().await?)
    }

    async fn identify(&mut self) -> Result<Identity, BoxError> {
        let description = if let Some(reg) = self.map.registers.get("identity").cloned() {
            let mut words = Vec::new();
            let mut off = 0u16;
            while off < reg.count {
                let n = (reg.count - off).min(MAX_READ_REGISTERS);
                words.extend(self.read_words("identity", &reg, off, n).await?);
                off += n;
            }
            regs::decode_string(&words)
        } else {
            self.ensure().await?;
            format!("Modbus slave {}", self.map.slave_id)
        };
        Ok(Identity {
            adapter: self.cfg.kind.as_str().into(),
            endpoint: self.endpoint.clone(),
            description,
        })
    }

    async fn command_rate(&mut self, rate_dps: f64, direction: Direction) -> Result<(), BoxError> {
        self.cfg.limits().check_rate(rate_dps)?;
        self.write_value("rate_setpoint", rate_dps * direction.sign())
            .await?;
        self.write_value("run", 1.0).await?;
        Ok(())
    }

    async fn set_acceleration(&mut self, accel_dps2: f64) -> Result<(), BoxError> {
        self.cfg.limits().check_accel(accel_dps2)?;
        if !self.map.registers.contains_key("accel_setpoint") {
            return Err(ModbusError::Config(
                "no `accel_setpoint` register in the device file".into(),
            )
            .into());
        }
        self.write_value("accel_setpoint", accel_dps2).await?;
        Ok(())
    }

    async fn stop(&mut self) -> Result<(), BoxError> {
        // Both writes are attempted; the first error is reported.
        let a = self.write_value("run", 0.0).await;
        let b = self.write_value("rate_setpoint", 0.0).await;
        a?;
        b?;
        Ok(())
    }

    async fn status(&mut self) -> Result<TurntableStatus, BoxError> {
        let mut names = vec!["rate", "angle", "status"];
        if self.map.registers.contains_key("faults") {
            names.push("faults");
        }
        let v = self.read_values(&names).await?;
        let get = |n: &str| {
            v.iter()
                .find(|(k, _)| *k == n)
                .map(|(_, x)| *x)
                .unwrap_or(0.0)
        };
        let status = get("status") as u64;
        Ok(TurntableStatus {
            rate_dps: get("rate"),
            angle_deg: crate::device::wrap_deg(get("angle")),
            zero_pulse_seen: (status >> self.map.zero_pulse_bit.min(15)) & 1 == 1,
            faults: get("faults") as u16,
        })
    }

    async fn read_capture(&mut self, first_seq: u64, count: usize) -> Result<Vec<f64>, BoxError> {
        let data = self
            .map
            .registers
            .get("capture_data")
            .cloned()
            .ok_or_else(|| {
                ModbusError::Config(
                    "no capture buffer (capture_select + capture_data) in the device file".into(),
                )
            })?;
        let per_value = data.ty.words();
        let per_read = usize::from(data.count)
            .min(usize::from(MAX_READ_REGISTERS / per_value))
            .max(1);
        let mut out = Vec::with_capacity(count);
        while out.len() < count {
            let n = (count - out.len()).min(per_read);
            let seq = first_seq + out.len() as u64;
            self.write_value(
                "capture_select",
                (seq & 0xFFFF_FFFF) as f64 * self.reg("capture_select")?.scale,
            )
            .await?;
            let words = self
                .read_words("capture_data", &data, 0, n as u16 * per_value)
                .await?;
            for c in words.chunks(usize::from(per_value)) {
                let v = regs::decode(&data, c).ok_or_else(|| ModbusError::Protocol {
                    register: "capture_data".into(),
                    action: "reading",
                    message: "cannot decode value".into(),
                })?;
                out.push(crate::device::wrap_deg(v));
            }
        }
        Ok(out)
    }

    fn limits(&self) -> TurntableLimits {
        self.cfg.limits()
    }

    /// Modbus TCP: `blocking_tcp_write` of `run = 0`, then `rate_setpoint = 0` (what
    /// [`Turntable::stop`] writes) over a fresh connection. Modbus RTU: the adapter holds its
    /// port exclusively (TIOCEXCL and an exclusive flock), so a second open is refused; the
    /// same two requests (`rtu_write_frame`) are written through a duplicate of the adapter's
    /// own descriptor, after 3.5 character times of silence (at least 2 ms) and 50 ms apart;
    /// the answers go to the adapter's reader, so the stop is sent, not confirmed.
    fn emergency_stop(&self) -> crate::device::EmergencyStopPath {
        use crate::device::EmergencyStopPath;
        match &self.link {
            Link::Tcp(addr) => {
                let mut writes = Vec::new();
                for name in ["run", "rate_setpoint"] {
                    match self.reg(name) {
                        Ok(r) => writes.push((name.to_string(), r, 0.0)),
                        Err(e) => return EmergencyStopPath::Unavailable(e.to_string()),
                    }
                }
                let (addr, unit) = (addr.clone(), self.map.slave_id);
                EmergencyStopPath::Available {
                    describe: format!("turntable modbus-tcp {addr} (fresh connection)"),
                    stop: std::sync::Arc::new(move |deadline| {
                        blocking_tcp_write(&addr, unit, &writes, deadline)
                    }),
                }
            }
            Link::Rtu { path, baud, .. } => {
                let mut frames = Vec::new();
                for name in ["run", "rate_setpoint"] {
                    let words = match self.reg(name) {
                        Ok(r) => match regs::encode(&r, 0.0) {
                            Some(w) => (r.address, w),
                            None => {
                                return EmergencyStopPath::Unavailable(format!(
                                    "0 does not fit register `{name}`"
                                ))
                            }
                        },
                        Err(e) => return EmergencyStopPath::Unavailable(e.to_string()),
                    };
                    frames.push(rtu_write_frame(self.map.slave_id, words.0, &words.1));
                }
                // 3.5 character times of silence delimit a frame (11 bits a character), at
                // least 2 ms; the controller's answer gets 50 ms before the next request.
                let gap =
                    Duration::from_secs_f64((3.5 * 11.0 / f64::from(*baud.max(&1))).max(0.002));
                let (dup, path) = (self.emergency_port.clone(), path.clone());
                EmergencyStopPath::Available {
                    describe: format!(
                        "turntable modbus-rtu {path} (run = 0, rate_setpoint = 0 written on the open port, unconfirmed)"
                    ),
                    stop: std::sync::Arc::new(move |deadline| {
                        let port = lock_dup(&dup);
                        let f = port
                            .as_ref()
                            .ok_or_else(|| format!("serial port {path} is not open"))?;
                        for (i, frame) in frames.iter().enumerate() {
                            std::thread::sleep(if i == 0 { gap } else { gap.max(Duration::from_millis(50)) });
                            write_by(f, frame, deadline)
                                .map_err(|e| format!("writing the stop to {path}: {e}"))?;
                        }
                        Ok(())
                    }),
                }
            }
            Link::Attached => EmergencyStopPath::Unavailable(
                "an attached Modbus context has no address to reconnect to".into(),
            ),
        }
    }
}
