//! Turntable over Modbus TCP or RTU (tokio-modbus 0.17 client).
//!
//! - Register map, scaling, word order and slave id come from the device file.
//! - Every request runs under `tokio::time::timeout(request_timeout_s)` (tokio-modbus has
//!   none of its own); a timed-out link is dropped so a late answer cannot be taken for the
//!   next one.
//! - A lost link is reopened at most `reconnect_attempts` times, waiting
//!   `reconnect_backoff_s`, 2×, 4×… between attempts; then `Disconnected`.
//! - Exceptions are reported with the register's name; reads never exceed 125 registers.
//! - A commanded rate beyond `max_rate_dps` is refused (`LimitExceeded`) before anything is
//!   sent.
//!
//! Semantics of the map: `rate_setpoint` is the signed rate (positive = CW), `run` is 1 to
//! run and 0 to stop; `rate`, `angle` read back; bit `zero_pulse_bit` of `status` is the
//! zero-pulse flag; `faults` (optional) are fault bits. The capture buffer: write the first
//! sample number to `capture_select` (u32), then read up to `capture_data.count` angles.

use super::file::{
    ModbusConfig, RegisterConfig, RegisterTable, RegisterType, TurntableConfig, TurntableKind,
    WordOrder,
};
use super::{
    BoxError, DeviceError, Direction, ErrorKind, Identity, Turntable, TurntableLimits,
    TurntableStatus,
};
use async_trait::async_trait;
use std::time::Duration;
use tokio_modbus::client::{Context, Reader, Writer};
use tokio_modbus::{ExceptionCode, Slave};

/// Most registers one read may ask for (Modbus spec).
pub const MAX_READ_REGISTERS: u16 = 125;

#[derive(Debug, thiserror::Error)]
pub enum ModbusError {
    #[error("Modbus: no answer within {after:?} {action} register `{register}`")]
    Timeout {
        register: String,
        action: &'static str,
        after: Duration,
    },
    #[error("Modbus: exception {code} {action} register `{register}` (address {address})")]
    Exception {
        register: String,
        action: &'static str,
        address: u16,
        code: String,
    },
    #[error("Modbus: link to {endpoint} lost after {attempts} reconnect attempt(s): {last}")]
    Disconnected {
        endpoint: String,
        attempts: u32,
        last: String,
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
            ModbusError::Disconnected { .. } => ErrorKind::Disconnected,
            ModbusError::Protocol { .. } => ErrorKind::Protocol,
            ModbusError::Limit(_) => ErrorKind::LimitExceeded,
            ModbusError::Config(_) => ErrorKind::Configuration,
        }
    }
}

/// Register value codec, shared with the virtual server.
pub mod regs {
    use super::*;

    fn join(words: &[u16], order: WordOrder) -> u32 {
        let (hi, lo) = match order {
            WordOrder::Big => (words[0], words[1]),
            WordOrder::Little => (words[1], words[0]),
        };
        (u32::from(hi) << 16) | u32::from(lo)
    }

    fn split(v: u32, order: WordOrder) -> [u16; 2] {
        let (hi, lo) = ((v >> 16) as u16, v as u16);
        match order {
            WordOrder::Big => [hi, lo],
            WordOrder::Little => [lo, hi],
        }
    }

    /// Physical value of one (numeric) register value; `words` must hold `ty.words()` words.
    pub fn decode(reg: &RegisterConfig, words: &[u16]) -> Option<f64> {
        if words.len() < usize::from(reg.ty.words()) {
            return None;
        }
        let raw = match reg.ty {
            RegisterType::U16 => f64::from(words[0]),
            RegisterType::I16 => f64::from(words[0] as i16),
            RegisterType::U32 => f64::from(join(words, reg.word_order)),
            RegisterType::I32 => f64::from(join(words, reg.word_order) as i32),
            RegisterType::F32 => f64::from(f32::from_bits(join(words, reg.word_order))),
            RegisterType::String => return None,
        };
        Some(raw * reg.scale)
    }

    /// Words of a physical value; `None` when it does not fit the type.
    pub fn encode(reg: &RegisterConfig, value: f64) -> Option<Vec<u16>> {
        let raw = value / reg.scale;
        if !raw.is_finite() {
            return None;
        }
        let r = raw.round();
        let in_range = |lo: f64, hi: f64| r >= lo && r <= hi;
        Some(match reg.ty {
            RegisterType::U16 if in_range(0.0, 65535.0) => vec![r as u16],
            RegisterType::I16 if in_range(-32768.0, 32767.0) => vec![(r as i16) as u16],
            RegisterType::U32 if in_range(0.0, 4_294_967_295.0) => {
                split(r as u32, reg.word_order).to_vec()
            }
            RegisterType::I32 if in_range(-2_147_483_648.0, 2_147_483_647.0) => {
                split((r as i32) as u32, reg.word_order).to_vec()
            }
            RegisterType::F32 => split((raw as f32).to_bits(), reg.word_order).to_vec(),
            _ => return None,
        })
    }

    /// ASCII string, two characters per register (high byte first), NULs trimmed.
    pub fn decode_string(words: &[u16]) -> String {
        let bytes: Vec<u8> = words
            .iter()
            .flat_map(|w| [(w >> 8) as u8, *w as u8])
            .collect();
        String::from_utf8_lossy(&bytes)
            .trim_end_matches('\0')
            .chars()
            .map(|c| if c.is_control() { '?' } else { c })
            .collect()
    }

    pub fn encode_string(s: &str, count: u16) -> Vec<u16> {
        let mut b: Vec<u8> = s.bytes().take(usize::from(count) * 2).collect();
        b.resize(usize::from(count) * 2, 0);
        b.chunks(2)
            .map(|c| (u16::from(c[0]) << 8) | u16::from(c[1]))
            .collect()
    }
}

enum Link {
    Tcp(String),
    Rtu {
        path: String,
        baud: u32,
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
    emergency_port: super::serial_turntable::PortDup,
}

impl Drop for ModbusTurntable {
    fn drop(&mut self) {
        super::serial_turntable::lock_dup(&self.emergency_port).take();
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
            Link::Rtu { path, .. } => format!("rtu://{path}"),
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
        Ok(me)
    }

    /// Drop the link (and the emergency stop's duplicate of an RTU port, which would hold its
    /// lock).
    fn drop_link(&mut self) {
        self.ctx = None;
        super::serial_turntable::lock_dup(&self.emergency_port).take();
    }

    /// Open the link; for RTU also a duplicate of the port's descriptor.
    async fn open(
        link: &Link,
        slave_id: u8,
        timeout: Duration,
    ) -> Result<(Context, Option<std::fs::File>), String> {
        let slave = Slave(slave_id);
        match link {
            Link::Tcp(addr) => {
                let sa = tokio::net::lookup_host(addr.as_str())
                    .await
                    .map_err(|e| format!("cannot resolve {addr}: {e}"))?
                    .next()
                    .ok_or_else(|| format!("{addr} resolves to nothing"))?;
                match tokio::time::timeout(
                    timeout,
                    tokio_modbus::client::tcp::connect_slave(sa, slave),
                )
                .await
                {
                    Err(_) => Err(format!("connect to {addr} timed out")),
                    Ok(Err(e)) => Err(format!("connect to {addr}: {e}")),
                    Ok(Ok(c)) => Ok((c, None)),
                }
            }
            Link::Rtu { path, baud } => {
                use tokio_serial::SerialPortBuilderExt;
                let port = tokio_serial::new(path, *baud)
                    .open_native_async()
                    .map_err(|e| format!("open {path}: {e}"))?;
                let dup = super::serial_turntable::dup_port(&port);
                Ok((tokio_modbus::client::rtu::attach_slave(port, slave), dup))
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
            match Self::open(&self.link, self.map.slave_id, self.timeout).await {
                Ok((c, dup)) => {
                    self.ctx = Some(c);
                    *super::serial_turntable::lock_dup(&self.emergency_port) = dup;
                    return Ok(());
                }
                Err(e) => {
                    tracing::warn!("Modbus connect attempt {} to {}: {e}", i + 1, self.endpoint);
                    last = e;
                }
            }
        }
        Err(ModbusError::Disconnected {
            endpoint: self.endpoint.clone(),
            attempts,
            last,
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
            match tokio::time::timeout(self.timeout, f(ctx)).await {
                Err(_) => {
                    self.drop_link();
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
                        code: exception_name(code),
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
                "value {value} does not fit register `{name}` ({:?}, scale {})",
                reg.ty, reg.scale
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

/// The emergency stop of a Modbus TCP turntable ([`Turntable::emergency_stop`]): a fresh
/// blocking connection to `address` (no tokio, nothing shared with the async adapter, whose
/// link may be stuck) writing each `(name, register, value)` in turn as one request (function
/// 06 for a one-word register, 16 for more; values through [`regs::encode`]). Every wait ends by
/// `deadline`. All writes are attempted; the first error is returned.
pub fn blocking_tcp_write(
    address: &str,
    unit: u8,
    writes: &[(String, RegisterConfig, f64)],
    deadline: std::time::Instant,
) -> Result<(), String> {
    use std::io::{Read, Write};
    use std::net::{TcpStream, ToSocketAddrs};
    let left = || {
        deadline
            .checked_duration_since(std::time::Instant::now())
            .filter(|d| !d.is_zero())
            .ok_or_else(|| format!("Modbus TCP {address}: out of time"))
    };
    let sa = address
        .to_socket_addrs()
        .map_err(|e| format!("cannot resolve {address}: {e}"))?
        .next()
        .ok_or_else(|| format!("{address} resolves to nothing"))?;
    let mut s = TcpStream::connect_timeout(&sa, left()?)
        .map_err(|e| format!("connect to {address}: {e}"))?;
    let _ = s.set_nodelay(true);
    let mut first_err = None;
    for (i, (name, reg, value)) in writes.iter().enumerate() {
        let mut one = || -> Result<(), String> {
            let words = regs::encode(reg, *value).ok_or_else(|| {
                format!(
                    "value {value} does not fit register `{name}` ({:?})",
                    reg.ty
                )
            })?;
            let mut pdu = Vec::with_capacity(6 + 2 * words.len());
            if words.len() == 1 {
                pdu.push(0x06);
                pdu.extend(reg.address.to_be_bytes());
                pdu.extend(words[0].to_be_bytes());
            } else {
                pdu.push(0x10);
                pdu.extend(reg.address.to_be_bytes());
                pdu.extend((words.len() as u16).to_be_bytes());
                pdu.push((2 * words.len()) as u8);
                for w in &words {
                    pdu.extend(w.to_be_bytes());
                }
            }
            let tid = 0xE500u16.wrapping_add(i as u16).to_be_bytes();
            let mut adu = Vec::with_capacity(7 + pdu.len());
            adu.extend(tid);
            adu.extend([0, 0]);
            adu.extend(((pdu.len() + 1) as u16).to_be_bytes());
            adu.push(unit);
            adu.extend(&pdu);
            let io = |e: std::io::Error| format!("writing register `{name}` on {address}: {e}");
            s.set_write_timeout(Some(left()?)).map_err(io)?;
            s.write_all(&adu).map_err(io)?;
            s.set_read_timeout(Some(left()?)).map_err(io)?;
            let mut head = [0u8; 7];
            s.read_exact(&mut head).map_err(io)?;
            let len = usize::from(u16::from_be_bytes([head[4], head[5]]));
            if !(2..=254).contains(&len) || head[..2] != tid {
                return Err(format!(
                    "writing register `{name}` on {address}: not an answer to the request (header {head:02X?})"
                ));
            }
            let mut body = vec![0u8; len - 1];
            s.read_exact(&mut body).map_err(io)?;
            match body.first() {
                Some(&f) if f == pdu[0] => Ok(()),
                Some(&f) if f == pdu[0] | 0x80 => Err(format!(
                    "exception {:#04X} writing register `{name}` (address {}) on {address}",
                    body.get(1).copied().unwrap_or(0),
                    reg.address
                )),
                _ => Err(format!(
                    "writing register `{name}` on {address}: unexpected answer {body:02X?}"
                )),
            }
        };
        if let Err(e) = one() {
            first_err.get_or_insert(e);
        }
    }
    first_err.map_or(Ok(()), Err)
}

/// A Modbus RTU request writing `words` at `address` of `slave` (function 06 for one word,
/// 16 for more), CRC appended.
pub fn rtu_write_frame(slave: u8, address: u16, words: &[u16]) -> Vec<u8> {
    let mut f = vec![slave];
    if words.len() == 1 {
        f.push(0x06);
        f.extend(address.to_be_bytes());
        f.extend(words[0].to_be_bytes());
    } else {
        f.push(0x10);
        f.extend(address.to_be_bytes());
        f.extend((words.len() as u16).to_be_bytes());
        f.push((2 * words.len()) as u8);
        for w in words {
            f.extend(w.to_be_bytes());
        }
    }
    let crc = crc16_modbus(&f);
    f.extend(crc.to_le_bytes());
    f
}

/// CRC-16/MODBUS (reflected polynomial 0xA001, initial value 0xFFFF).
pub fn crc16_modbus(bytes: &[u8]) -> u16 {
    let mut crc = 0xFFFFu16;
    for &b in bytes {
        crc ^= u16::from(b);
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0xA001
            } else {
                crc >> 1
            };
        }
    }
    crc
}

/// Name of an exception code, e.g. `ServerDeviceFailure (0x04)`.
pub fn exception_name(code: ExceptionCode) -> String {
    let n: u8 = code.into();
    format!("{code:?} ({n:#04X})")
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
            angle_deg: super::wrap_deg(get("angle")),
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
                out.push(super::wrap_deg(v));
            }
        }
        Ok(out)
    }

    fn limits(&self) -> TurntableLimits {
        self.cfg.limits()
    }

    /// Modbus TCP: [`blocking_tcp_write`] of `run = 0`, then `rate_setpoint = 0` (what
    /// [`Turntable::stop`] writes) over a fresh connection. Modbus RTU: the adapter holds its
    /// port exclusively (TIOCEXCL and an exclusive flock), so a second open is refused; the
    /// same two requests ([`rtu_write_frame`]) are written through a duplicate of the adapter's
    /// own descriptor, after 3.5 character times of silence (at least 2 ms) and 50 ms apart;
    /// the answers go to the adapter's reader, so the stop is sent, not confirmed.
    fn emergency_stop(&self) -> super::EmergencyStopPath {
        use super::EmergencyStopPath;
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
            Link::Rtu { path, baud } => {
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
                        let port = super::serial_turntable::lock_dup(&dup);
                        let f = port
                            .as_ref()
                            .ok_or_else(|| format!("serial port {path} is not open"))?;
                        for (i, frame) in frames.iter().enumerate() {
                            std::thread::sleep(if i == 0 { gap } else { gap.max(Duration::from_millis(50)) });
                            super::serial_turntable::write_by(f, frame, deadline)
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

#[cfg(test)]
mod tests {
    use super::regs::*;
    use super::*;
    use proptest::prelude::*;

    fn reg(ty: RegisterType, scale: f64, word_order: WordOrder) -> RegisterConfig {
        RegisterConfig {
            address: 0,
            ty,
            scale,
            word_order,
            table: RegisterTable::Holding,
            count: 1,
        }
    }

    #[test]
    fn rtu_frames_carry_the_standard_crc() {
        // The specification's example: read 10 registers from 0x006B of slave 0x11 ends in
        // CRC 0x8776 (sent low byte first).
        assert_eq!(
            crc16_modbus(&[0x11, 0x03, 0x00, 0x6B, 0x00, 0x03]).to_le_bytes(),
            [0x76, 0x87]
        );
        let f = rtu_write_frame(1, 2, &[0, 0]);
        assert_eq!(&f[..7], &[1, 0x10, 0, 2, 0, 2, 4]);
        assert_eq!(crc16_modbus(&f), 0, "a frame with its CRC checks to 0");
    }

    #[test]
    fn word_orders() {
        let r = reg(RegisterType::U32, 1.0, WordOrder::Big);
        assert_eq!(encode(&r, 0x0001_0002 as f64).unwrap(), vec![1, 2]);
        let r = reg(RegisterType::U32, 1.0, WordOrder::Little);
        assert_eq!(encode(&r, 0x0001_0002 as f64).unwrap(), vec![2, 1]);
        let r = reg(RegisterType::I16, 0.01, WordOrder::Big);
        assert_eq!(decode(&r, &[0xFFFF]).unwrap(), -0.01);
        assert!(encode(&r, 400.0).is_none());
        assert_eq!(decode_string(&encode_string("NB-1", 4)), "NB-1");
    }

    proptest! {
        #[test]
        fn encode_decode_roundtrip(v in -1.0e5f64..1.0e5, ty in prop_oneof![Just(RegisterType::I32), Just(RegisterType::F32)], big in any::<bool>()) {
            let r = reg(ty, 1e-4, if big { WordOrder::Big } else { WordOrder::Little });
            let w = encode(&r, v).unwrap();
            let back = decode(&r, &w).unwrap();
            let tol = if ty == RegisterType::F32 { v.abs() * 1e-6 + 1e-4 } else { 1e-4 };
            prop_assert!((back - v).abs() <= tol, "{} vs {}", back, v);
        }

        #[test]
        fn decode_never_panics(words in proptest::collection::vec(any::<u16>(), 0..4), ty in prop_oneof![Just(RegisterType::U16), Just(RegisterType::I16), Just(RegisterType::U32), Just(RegisterType::I32), Just(RegisterType::F32), Just(RegisterType::String)]) {
            let _ = decode(&reg(ty, 1.0, WordOrder::Big), &words);
            let _ = decode_string(&words);
        }
    }
}
