//! Inclinometer over Modbus TCP or RTU (tokio-modbus client), on its own link.
//!
//! `x_arcsec` and `y_arcsec` are read each time (arcsec = raw × scale); `identity`, when
//! mapped, once per connection. Every request runs under `request_timeout_s` of awake time
//! ([`within_awake`]); a failed request drops the link, so the next read reopens it and a
//! late answer is never taken for the next one.

use super::{Inclinometer, InclinometerError, LeanReading};
use crate::device::awake_timeout::within_awake;
use crate::device::file::{
    InclinometerConfig, InclinometerKind, InclinometerModbusConfig, RegisterConfig, RegisterTable,
};
use crate::device::turntable::modbus_map::{decode, decode_string, exception_name};
use crate::device::{BoxError, Identity};
use async_trait::async_trait;
use std::time::Duration;
use tokio_modbus::client::{Context, Reader};
use tokio_modbus::Slave;

/// An inclinometer on Modbus.
pub struct ModbusInclinometer {
    map: InclinometerModbusConfig,
    tcp: bool,
    timeout: Duration,
    ctx: Option<Context>,
    description: String,
    /// The identity was asked for (once: a device that cannot say costs one request).
    identified: bool,
}

impl ModbusInclinometer {
    pub fn from_config(cfg: &InclinometerConfig) -> Result<Self, InclinometerError> {
        let map = cfg
            .modbus
            .clone()
            .ok_or_else(|| InclinometerError::Config("missing [inclinometer.modbus]".into()))?;
        Ok(Self {
            map,
            tcp: cfg.kind == InclinometerKind::ModbusTcp,
            timeout: Duration::from_secs_f64(cfg.request_timeout_s),
            ctx: None,
            description: String::new(),
            identified: false,
        })
    }

    fn endpoint(&self) -> String {
        if self.tcp {
            self.map.address.clone().unwrap_or_default()
        } else {
            self.map.path.clone().unwrap_or_default()
        }
    }

    /// Open the link (a free function of its settings: `self` is not `Sync` across awaits).
    async fn open(
        tcp: bool,
        endpoint: String,
        map: InclinometerModbusConfig,
        timeout: Duration,
    ) -> Result<Context, InclinometerError> {
        let unreachable = |message: String| InclinometerError::Unreachable {
            endpoint: endpoint.clone(),
            message,
        };
        let slave = Slave(map.slave_id);
        if tcp {
            let sa = tokio::net::lookup_host(endpoint.as_str())
                .await
                .map_err(|e| unreachable(format!("cannot resolve it: {e}")))?
                .next()
                .ok_or_else(|| unreachable("it resolves to nothing".into()))?;
            match within_awake(timeout, tokio::net::TcpStream::connect(sa)).await {
                Err(_) => Err(unreachable("connecting timed out".into())),
                Ok(Err(e)) => Err(unreachable(e.to_string())),
                Ok(Ok(s)) => {
                    let _ = s.set_nodelay(true);
                    Ok(tokio_modbus::client::tcp::attach_slave(s, slave))
                }
            }
        } else {
            use tokio_serial::SerialPortBuilderExt;
            let port = crate::device::turntable::serial::with_framing(
                tokio_serial::new(&endpoint, map.baud),
                map.framing(),
            )
            .open_native_async()
            .map_err(|e| unreachable(e.to_string()))?;
            // A late answer to a request that timed out on the previous link is not the
            // answer to the next one.
            {
                use tokio_serial::SerialPort;
                let _ = port.clear(tokio_serial::ClearBuffer::Input);
            }
            Ok(tokio_modbus::client::rtu::attach_slave(port, slave))
        }
    }

    /// Read the words of register `name`; any failure drops the link.
    async fn words(
        &mut self,
        name: &str,
        reg: &RegisterConfig,
    ) -> Result<Vec<u16>, InclinometerError> {
        if self.ctx.is_none() {
            let ctx = Self::open(self.tcp, self.endpoint(), self.map.clone(), self.timeout).await?;
            self.ctx = Some(ctx);
        }
        let Some(ctx) = self.ctx.as_mut() else {
            return Err(InclinometerError::Config("no link".into()));
        };
        let (addr, cnt) = (reg.address, reg.span_words() as u16);
        let what = format!("reading register `{name}` (address {addr})");
        let timeout = self.timeout;
        let answer = match reg.table {
            RegisterTable::Holding => {
                within_awake(timeout, ctx.read_holding_registers(addr, cnt)).await
            }
            RegisterTable::Input => {
                within_awake(timeout, ctx.read_input_registers(addr, cnt)).await
            }
        };
        let result = match answer {
            Err(_) => Err(InclinometerError::Timeout {
                what,
                after_s: timeout.as_secs_f64(),
            }),
            Ok(Err(tokio_modbus::Error::Transport(e))) => Err(InclinometerError::Unreachable {
                endpoint: self.endpoint(),
                message: format!("{what}: {e}"),
            }),
            Ok(Err(e)) => Err(InclinometerError::Garbled {
                what,
                message: e.to_string(),
            }),
            Ok(Ok(Err(code))) => Err(InclinometerError::Refused {
                what,
                message: format!("exception {}", exception_name(code)),
            }),
            Ok(Ok(Ok(w))) if w.len() == usize::from(cnt) => Ok(w),
            Ok(Ok(Ok(w))) => Err(InclinometerError::Garbled {
                what,
                message: format!("asked for {cnt} registers, got {}", w.len()),
            }),
        };
        if result.is_err() {
            self.ctx = None;
        }
        result
    }

    async fn value(&mut self, name: &str, reg: &RegisterConfig) -> Result<f64, InclinometerError> {
        let w = self.words(name, reg).await?;
        decode(reg, &w).ok_or_else(|| InclinometerError::Garbled {
            what: format!("reading register `{name}`"),
            message: "not a number".into(),
        })
    }
}

#[async_trait]
impl Inclinometer for ModbusInclinometer {
    async fn read(&mut self) -> Result<LeanReading, BoxError> {
        let regs = self.map.registers.clone();
        let x_arcsec = self.value("x_arcsec", &regs.x_arcsec).await?;
        let y_arcsec = self.value("y_arcsec", &regs.y_arcsec).await?;
        if let (false, Some(id)) = (self.identified, &regs.identity) {
            self.identified = true;
            match self.words("identity", id).await {
                Ok(w) => self.description = decode_string(&w),
                Err(e) => tracing::warn!("inclinometer {}: {e}", self.endpoint()),
            }
        }
        Ok(LeanReading { x_arcsec, y_arcsec })
    }

    fn identity(&self) -> Identity {
        Identity {
            adapter: if self.tcp { "modbus-tcp" } else { "modbus-rtu" }.into(),
            endpoint: self.endpoint(),
            description: self.description.clone(),
        }
    }
}
