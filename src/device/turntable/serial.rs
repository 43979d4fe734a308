//! Turntable over a serial ASCII command protocol: command and response templates,
//! terminator and optional checksum from the device file (see `serial_template.rs`).
//!
//! Each command waits for one response line under `request_timeout_s`. Lines that match
//! neither the expected template nor the error prefix (noise, garbage bytes) are skipped and
//! counted; if no valid response arrives in time the error is `Timeout` (or `Protocol` when
//! only unparsable lines came).

use super::serial_template::{seal, unseal, Template, Value};
use crate::device::file::{Parity, SerialFraming, SerialTurntableConfig, TurntableConfig};
use crate::device::{
    BoxError, DeviceError, Direction, ErrorKind, Identity, Turntable, TurntableLimits,
    TurntableStatus,
};
use async_trait::async_trait;
use std::collections::BTreeMap;
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::time::Instant;

/// Longest response line accepted, bytes.
pub(crate) const MAX_RESPONSE: usize = 512;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SerialError {
    #[error("serial turntable: no valid answer to `{command}` within {after:?}{}", if *skipped > 0 { format!(" ({skipped} unparsable line(s) skipped)") } else { String::new() })]
    Timeout {
        command: String,
        after: Duration,
        skipped: u64,
    },
    #[error("serial turntable: answer to `{command}` does not parse: {message}")]
    Protocol { command: String, message: String },
    #[error("serial turntable: device error for `{command}`: {message}")]
    Device { command: String, message: String },
    #[error("serial turntable: port {path}: {message}")]
    Io { path: String, message: String },
    #[error("serial turntable: {0}")]
    Limit(String),
    #[error("serial turntable: {0}")]
    Config(String),
}

impl DeviceError for SerialError {
    fn kind(&self) -> ErrorKind {
        match self {
            SerialError::Timeout { skipped, .. } if *skipped > 0 => ErrorKind::Protocol,
            SerialError::Timeout { .. } => ErrorKind::Timeout,
            SerialError::Protocol { .. } => ErrorKind::Protocol,
            SerialError::Device { .. } => ErrorKind::DeviceFault,
            SerialError::Io { .. } => ErrorKind::Disconnected,
            SerialError::Limit(_) => ErrorKind::LimitExceeded,
            SerialError::Config(_) => ErrorKind::Configuration,
        }
    }
}

struct Templates {
    set_accel: Option<(Template, Template)>,
    identify: (Template, Template),
    set_rate: (Template, Template),
    stop: (Template, Template),
    status: (Template, Template),
}

/// Parse a captured status into a [`TurntableStatus`]. Missing fields default (0/false).
pub(crate) fn parse_status(fields: &BTreeMap<String, &str>) -> Result<TurntableStatus, String> {
    let num = |k: &str| -> Result<Option<f64>, String> {
        match fields.get(k) {
            None => Ok(None),
            Some(s) => s
                .trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .map(Some)
                .ok_or_else(|| format!("field `{k}` = {s:?} is not a number")),
        }
    };
    let zero = match fields.get("zero_pulse").map(|s| s.trim()) {
        None => false,
        Some("1") | Some("Y") | Some("y") | Some("true") => true,
        Some("0") | Some("N") | Some("n") | Some("false") => false,
        Some(s) => return Err(format!("field `zero_pulse` = {s:?} is not 0/1")),
    };
    let faults = match fields.get("faults") {
        None => 0,
        Some(s) => s
            .trim()
            .parse::<u16>()
            .or_else(|_| u16::from_str_radix(s.trim().trim_start_matches("0x"), 16))
            .map_err(|_| format!("field `faults` = {s:?} is not a u16"))?,
    };
    Ok(TurntableStatus {
        rate_dps: num("rate_dps")?.unwrap_or(0.0),
        angle_deg: crate::device::wrap_deg(num("angle_deg")?.unwrap_or(0.0)),
        zero_pulse_seen: zero,
        faults,
    })
}

/// Turntable on a serial line. Generic over the byte stream (a pty end in tests).
pub struct SerialTurntable<S> {
    cfg: TurntableConfig,
    scfg: SerialTurntableConfig,
    tpl: Templates,
    stream: Option<S>,
    buf: Vec<u8>,
    opener: Option<Box<dyn Fn() -> Result<S, SerialError> + Send>>,
    timeout: Duration,
    /// Lines skipped because they were neither a response nor an error.
    pub skipped_lines: u64,
    /// A duplicate of the open port's descriptor for the emergency stop (`from_config` only;
    /// None while the port is closed, so it never holds the port's lock across a reopen).
    emergency_port: Option<PortDup>,
}

/// A serial port builder with the line's data bits, parity and stop bits.
pub(crate) fn with_framing(
    b: tokio_serial::SerialPortBuilder,
    framing: SerialFraming,
) -> tokio_serial::SerialPortBuilder {
    let (d, p, s) = port_settings(framing);
    b.data_bits(d).parity(p).stop_bits(s)
}

/// The serial port settings of a framing (values outside 7/8 data bits or 1/2 stop bits are
/// refused when the device file is loaded; here they map to 8 and 1).
fn port_settings(
    framing: SerialFraming,
) -> (
    tokio_serial::DataBits,
    tokio_serial::Parity,
    tokio_serial::StopBits,
) {
    use tokio_serial::{DataBits, Parity as P, StopBits};
    (
        match framing.data_bits {
            7 => DataBits::Seven,
            _ => DataBits::Eight,
        },
        match framing.parity {
            Parity::None => P::None,
            Parity::Even => P::Even,
            Parity::Odd => P::Odd,
        },
        match framing.stop_bits {
            2 => StopBits::Two,
            _ => StopBits::One,
        },
    )
}

/// See [`SerialTurntable::emergency_stop`](Turntable::emergency_stop).
pub(crate) type PortDup = std::sync::Arc<std::sync::Mutex<Option<std::fs::File>>>;

pub(crate) fn lock_dup(d: &PortDup) -> std::sync::MutexGuard<'_, Option<std::fs::File>> {
    d.lock().unwrap_or_else(|p| p.into_inner())
}

/// A blocking handle on the same open port (same open file description: it shares the
/// adapter's exclusive lock, so it needs no second open).
#[cfg(unix)]
pub(crate) fn dup_port(port: &tokio_serial::SerialStream) -> Option<std::fs::File> {
    use std::os::fd::{AsRawFd, BorrowedFd};
    // SAFETY: the descriptor belongs to `port`, which is open for the duration of the borrow.
    let fd = unsafe { BorrowedFd::borrow_raw(port.as_raw_fd()) };
    fd.try_clone_to_owned().ok().map(std::fs::File::from)
}

#[cfg(not(unix))]
pub(crate) fn dup_port(_port: &tokio_serial::SerialStream) -> Option<std::fs::File> {
    None
}

impl<S> Drop for SerialTurntable<S> {
    fn drop(&mut self) {
        if let Some(d) = &self.emergency_port {
            lock_dup(d).take();
        }
    }
}

/// Write all of `bytes` to a (possibly non-blocking) port by `deadline`.
pub(crate) fn write_by(
    mut f: &std::fs::File,
    bytes: &[u8],
    deadline: std::time::Instant,
) -> Result<(), String> {
    use std::io::Write;
    let mut rest = bytes;
    while !rest.is_empty() {
        match f.write(rest) {
            Ok(0) => return Err("the port accepts no more bytes".into()),
            Ok(n) => rest = &rest[n..],
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                if std::time::Instant::now() >= deadline {
                    return Err("out of time with the output buffer full".into());
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e.to_string()),
        }
    }
    Ok(())
}

impl SerialTurntable<tokio_serial::SerialStream> {
    /// An adapter that opens the port named in the device file on `connect`.
    pub fn from_config(cfg: &TurntableConfig) -> Result<Self, SerialError> {
        let scfg = cfg
            .serial
            .clone()
            .ok_or_else(|| SerialError::Config("missing [turntable.serial]".into()))?;
        let (path, baud, framing) = (scfg.path.clone(), scfg.baud, scfg.framing());
        let mut me = Self::build(cfg, None)?;
        let dup: PortDup = Default::default();
        me.emergency_port = Some(dup.clone());
        me.opener = Some(Box::new(move || {
            use tokio_serial::SerialPortBuilderExt;
            let port = with_framing(tokio_serial::new(&path, baud), framing)
                .open_native_async()
                .map_err(|e| SerialError::Io {
                    path: path.clone(),
                    message: e.to_string(),
                })?;
            *lock_dup(&dup) = dup_port(&port);
            Ok(port)
        }));
        Ok(me)
    }
}

impl<S: AsyncRead + AsyncWrite + Unpin + Send> SerialTurntable<S> {
    /// An adapter over an open stream.
    pub fn from_stream(cfg: &TurntableConfig, stream: S) -> Result<Self, SerialError> {
        Self::build(cfg, Some(stream))
    }

    fn build(cfg: &TurntableConfig, stream: Option<S>) -> Result<Self, SerialError> {
        let scfg = cfg
            .serial
            .clone()
            .ok_or_else(|| SerialError::Config("missing [turntable.serial]".into()))?;
        let t = |s: &str| Template::parse(s).map_err(SerialError::Config);
        let c = &scfg.commands;
        let set_accel = match &c.set_accel {
            Some(a) => Some((t(&a.send)?, t(&a.expect)?)),
            None => None,
        };
        let tpl = Templates {
            set_accel,
            identify: (t(&c.identify.send)?, t(&c.identify.expect)?),
            set_rate: (t(&c.set_rate.send)?, t(&c.set_rate.expect)?),
            stop: (t(&c.stop.send)?, t(&c.stop.expect)?),
            status: (t(&c.status.send)?, t(&c.status.expect)?),
        };
        Ok(Self {
            cfg: cfg.clone(),
            tpl,
            stream,
            buf: Vec::new(),
            opener: None,
            timeout: Duration::from_secs_f64(cfg.request_timeout_s),
            skipped_lines: 0,
            scfg,
            emergency_port: None,
        })
    }

    /// Drop the port (and the emergency stop's duplicate of it, which would hold its lock).
    fn close(&mut self) {
        self.stream = None;
        if let Some(d) = &self.emergency_port {
            lock_dup(d).take();
        }
    }

    fn ensure(&mut self) -> Result<(), SerialError> {
        if self.stream.is_none() {
            let open = self
                .opener
                .as_ref()
                .ok_or_else(|| SerialError::Config("port closed and no way to reopen it".into()))?;
            self.stream = Some(open()?);
        }
        Ok(())
    }

    /// Send `command`, wait for a line matching `expect`; returns its fields.
    async fn transact(
        &mut self,
        command: String,
        expect: &Template,
    ) -> Result<BTreeMap<String, String>, SerialError> {
        self.ensure()?;
        let term = self.scfg.terminator.clone().into_bytes();
        let line = seal(self.scfg.checksum, &self.scfg.checksum_separator, &command);
        let path = self.scfg.path.clone();
        let io = |e: std::io::Error| SerialError::Io {
            path: path.clone(),
            message: e.to_string(),
        };
        {
            let s = self
                .stream
                .as_mut()
                .ok_or_else(|| SerialError::Config("no port".into()))?;
            let mut out = line.into_bytes();
            out.extend_from_slice(&term);
            let r = tokio::time::timeout(self.timeout, async {
                s.write_all(&out).await?;
                s.flush().await
            })
            .await;
            match r {
                Err(_) => {
                    return Err(SerialError::Timeout {
                        command,
                        after: self.timeout,
                        skipped: 0,
                    })
                }
                Ok(Err(e)) => {
                    self.close();
                    return Err(io(e));
                }
                Ok(Ok(())) => {}
            }
        }
        let deadline = Instant::now() + self.timeout;
        let mut skipped = 0u64;
        loop {
            while let Some(pos) = self
                .buf
                .windows(term.len())
                .position(|w| w == term.as_slice())
            {
                let raw: Vec<u8> = self.buf.drain(..pos + term.len()).take(pos).collect();
                let Ok(text) = String::from_utf8(raw) else {
                    skipped += 1;
                    continue;
                };
                let text = text.trim_matches(['\r', '\n']);
                if text.is_empty() {
                    continue;
                }
                let msg = match unseal(self.scfg.checksum, &self.scfg.checksum_separator, text) {
                    Ok(m) => m,
                    Err(_) => {
                        skipped += 1;
                        continue;
                    }
                };
                if let Some(rest) = msg.strip_prefix(self.scfg.error_prefix.as_str()) {
                    return Err(SerialError::Device {
                        command,
                        message: rest.trim().to_string(),
                    });
                }
                if let Some(f) = expect.capture(msg) {
                    self.skipped_lines += skipped;
                    return Ok(f.into_iter().map(|(k, v)| (k, v.to_string())).collect());
                }
                skipped += 1;
            }
            if self.buf.len() > MAX_RESPONSE {
                self.buf.clear();
                skipped += 1;
            }
            let s = self
                .stream
                .as_mut()
                .ok_or_else(|| SerialError::Config("no port".into()))?;
            let mut chunk = [0u8; 256];
            // Silence is counted in awake time (a stall of this process is not the
            // controller's); `deadline` caps the wall time spent on unparsable lines.
            if Instant::now() >= deadline + self.timeout * 3 {
                self.skipped_lines += skipped;
                return Err(SerialError::Timeout {
                    command,
                    after: self.timeout,
                    skipped,
                });
            }
            match crate::device::awake_timeout::within_awake(self.timeout, s.read(&mut chunk)).await
            {
                Err(_) => {
                    self.skipped_lines += skipped;
                    return Err(SerialError::Timeout {
                        command,
                        after: self.timeout,
                        skipped,
                    });
                }
                Ok(Ok(0)) => {
                    self.close();
                    return Err(io(std::io::Error::new(
                        std::io::ErrorKind::UnexpectedEof,
                        "port closed",
                    )));
                }
                Ok(Err(e)) => {
                    self.close();
                    return Err(io(e));
                }
                Ok(Ok(n)) => self.buf.extend_from_slice(&chunk[..n]),
            }
        }
    }

    fn fmt(t: &Template, v: &BTreeMap<&str, Value>) -> Result<String, SerialError> {
        t.format(v).map_err(SerialError::Config)
    }
}

#[async_trait]
impl<S: AsyncRead + AsyncWrite + Unpin + Send> Turntable for SerialTurntable<S> {
    async fn connect(&mut self) -> Result<(), BoxError> {
        Ok(self.ensure()?)
    }

    async fn identify(&mut self) -> Result<Identity, BoxError> {
        let cmd = Self::fmt(&self.tpl.identify.0, &BTreeMap::new())?;
        let expect = self.tpl.identify.1.clone();
        let f = self.transact(cmd, &expect).await?;
        let description = f
            .get("id")
            .cloned()
            .unwrap_or_else(|| "serial turntable".into());
        Ok(Identity {
            adapter: "serial".into(),
            endpoint: self.scfg.path.clone(),
            description,
        })
    }

    async fn command_rate(&mut self, rate_dps: f64, direction: Direction) -> Result<(), BoxError> {
        self.cfg.limits().check_rate(rate_dps)?;
        let mut v = BTreeMap::new();
        v.insert("rate_dps", Value::Num(rate_dps));
        v.insert("dir", Value::Text(direction.as_protocol_str().into()));
        let cmd = Self::fmt(&self.tpl.set_rate.0, &v)?;
        let expect = self.tpl.set_rate.1.clone();
        self.transact(cmd, &expect).await?;
        Ok(())
    }

    async fn set_acceleration(&mut self, accel_dps2: f64) -> Result<(), BoxError> {
        self.cfg.limits().check_accel(accel_dps2)?;
        let Some((send, expect)) = self.tpl.set_accel.clone() else {
            return Err(
                SerialError::Config("no `set_accel` command in the device file".into()).into(),
            );
        };
        let mut v = BTreeMap::new();
        v.insert("accel_dps2", Value::Num(accel_dps2));
        let cmd = Self::fmt(&send, &v)?;
        self.transact(cmd, &expect).await?;
        Ok(())
    }

    async fn stop(&mut self) -> Result<(), BoxError> {
        let cmd = Self::fmt(&self.tpl.stop.0, &BTreeMap::new())?;
        let expect = self.tpl.stop.1.clone();
        self.transact(cmd, &expect).await?;
        Ok(())
    }

    async fn status(&mut self) -> Result<TurntableStatus, BoxError> {
        let cmd = Self::fmt(&self.tpl.status.0, &BTreeMap::new())?;
        let expect = self.tpl.status.1.clone();
        let f = self.transact(cmd.clone(), &expect).await?;
        let borrowed: BTreeMap<String, &str> =
            f.iter().map(|(k, v)| (k.clone(), v.as_str())).collect();
        parse_status(&borrowed).map_err(|message| {
            SerialError::Protocol {
                command: cmd,
                message,
            }
            .into()
        })
    }

    fn limits(&self) -> TurntableLimits {
        self.cfg.limits()
    }

    /// The adapter holds its port exclusively (TIOCEXCL and an exclusive flock), so a second
    /// open is refused. Instead the stop command is written, blocking, through a duplicate of
    /// the adapter's own descriptor, taken when the port is opened: a terminator first, to end
    /// whatever line may be half sent, then the sealed stop command and its terminator. The
    /// controller's answers (to the blank line, too) go to the adapter's reader, so the stop is
    /// sent, not confirmed, and the adapter's next request may fail on them (the process exits
    /// right after an emergency stop anyway).
    /// Adapters over a stream of their own (`from_stream`) have none.
    fn emergency_stop(&self) -> crate::device::EmergencyStopPath {
        use crate::device::EmergencyStopPath;
        let Some(dup) = self.emergency_port.clone() else {
            return EmergencyStopPath::Unavailable(
                "a serial turntable over an attached stream has no port to write to".into(),
            );
        };
        let cmd = match Self::fmt(&self.tpl.stop.0, &BTreeMap::new()) {
            Ok(c) => c,
            Err(e) => return EmergencyStopPath::Unavailable(e.to_string()),
        };
        let term = self.scfg.terminator.clone().into_bytes();
        let mut bytes = term.clone();
        bytes.extend(seal(self.scfg.checksum, &self.scfg.checksum_separator, &cmd).into_bytes());
        bytes.extend(&term);
        let path = self.scfg.path.clone();
        EmergencyStopPath::Available {
            describe: format!(
                "turntable serial {path} (stop command written on the open port, unconfirmed)"
            ),
            stop: std::sync::Arc::new(move |deadline| {
                let port = lock_dup(&dup);
                let f = port
                    .as_ref()
                    .ok_or_else(|| format!("serial port {path} is not open"))?;
                write_by(f, &bytes, deadline)
                    .map_err(|e| format!("writing the stop command to {path}: {e}"))
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn framing_maps_to_the_port_settings() {
        use tokio_serial::{DataBits, Parity as P, StopBits};
        let f = |data_bits, parity, stop_bits| {
            port_settings(SerialFraming {
                data_bits,
                parity,
                stop_bits,
            })
        };
        assert_eq!(
            f(8, Parity::Even, 1),
            (DataBits::Eight, P::Even, StopBits::One)
        );
        assert_eq!(
            f(7, Parity::Odd, 2),
            (DataBits::Seven, P::Odd, StopBits::Two)
        );
        assert_eq!(
            f(8, Parity::None, 2),
            (DataBits::Eight, P::None, StopBits::Two)
        );
    }

    proptest! {
        /// Whatever a response line contains, matching + status parsing never panics.
        #[test]
        fn status_parse_never_panics(s in "\\PC{0,80}") {
            let t = Template::parse("STAT {rate_dps} {angle_deg} {zero_pulse} {faults}").unwrap();
            if let Some(c) = t.capture(&s) {
                let _ = parse_status(&c);
            }
        }
    }

    #[test]
    fn status_fields() {
        let t = Template::parse("STAT {rate_dps} {angle_deg} {zero_pulse} {faults}").unwrap();
        let c = t.capture("STAT -10.5 370.0 1 3").unwrap();
        let s = parse_status(&c).unwrap();
        assert_eq!(s.rate_dps, -10.5);
        assert!((s.angle_deg - 10.0).abs() < 1e-12);
        assert!(s.zero_pulse_seen);
        assert_eq!(s.faults, 3);
        let c = t.capture("STAT x 1 1 1").unwrap();
        assert!(parse_status(&c).is_err());
    }
}
