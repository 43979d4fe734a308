//! The virtual inclinometer: the simulated bench's lean (with its injected drift) as the
//! inclinometer the device file describes reads it, served as a Modbus slave
//! ([`InclinometerService`], TCP or RTU) or behind the ASCII query of `[inclinometer.serial]`
//! ([`SerialInclinometerServer`], on a pty), mirroring the adapters in
//! `device::inclinometer`.

use super::VirtualError;
use crate::device::file::{InclinometerConfig, InclinometerModbusConfig, InclinometerSerialConfig};
use crate::device::inclinometer::{LeanReading, Mounting};
use crate::device::sim::SimBench;
use crate::device::turntable::modbus_map::{encode, encode_string};
use crate::device::turntable::serial_template::{Template, Value};
use std::collections::BTreeMap;
use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::watch;
use tokio_modbus::{ExceptionCode, Request, Response, SlaveRequest};
use tokio_serial::SerialStream;

/// Identification the virtual inclinometer gives.
const IDENTITY: &str = "northbench virtual inclinometer";

/// What the inclinometer mounted as `cfg` says reads now.
fn reading(bench: &SimBench, cfg: &InclinometerConfig) -> LeanReading {
    let (x, y) = bench.inclinometer_lean_arcsec();
    Mounting::of(cfg).reading_of(x, y)
}

/// The simulated inclinometer as a Modbus slave.
#[derive(Clone)]
pub(super) struct InclinometerService {
    bench: SimBench,
    cfg: Arc<InclinometerConfig>,
    map: Arc<InclinometerModbusConfig>,
    tcp: bool,
}

type ServiceFuture = Pin<Box<dyn Future<Output = Result<Option<Response>, ExceptionCode>> + Send>>;

impl InclinometerService {
    pub(super) fn new(
        bench: SimBench,
        cfg: &InclinometerConfig,
        tcp: bool,
    ) -> Result<Self, VirtualError> {
        let map = cfg
            .modbus
            .clone()
            .ok_or_else(|| VirtualError::Config("missing [inclinometer.modbus]".into()))?;
        Ok(Self {
            bench,
            cfg: Arc::new(cfg.clone()),
            map: Arc::new(map),
            tcp,
        })
    }

    /// The words of a read of `cnt` registers at `addr` of `table`: the block must be one
    /// mapped register, whole.
    fn read(&self, input: bool, addr: u16, cnt: u16) -> Result<Vec<u16>, ExceptionCode> {
        use crate::device::file::RegisterTable;
        let table = if input {
            RegisterTable::Input
        } else {
            RegisterTable::Holding
        };
        let r = reading(&self.bench, &self.cfg);
        for (name, reg) in self.map.registers.named() {
            if reg.table != table || reg.address != addr || reg.span_words() != u32::from(cnt) {
                continue;
            }
            return match name {
                "identity" => Ok(encode_string(IDENTITY, reg.count)),
                "x_arcsec" => encode(reg, r.x_arcsec).ok_or(ExceptionCode::ServerDeviceFailure),
                _ => encode(reg, r.y_arcsec).ok_or(ExceptionCode::ServerDeviceFailure),
            };
        }
        Err(ExceptionCode::IllegalDataAddress)
    }

    fn handle(&self, req: &Request<'_>) -> Result<Response, ExceptionCode> {
        match req {
            Request::ReadHoldingRegisters(a, n) => {
                self.read(false, *a, *n).map(Response::ReadHoldingRegisters)
            }
            Request::ReadInputRegisters(a, n) => {
                self.read(true, *a, *n).map(Response::ReadInputRegisters)
            }
            _ => Err(ExceptionCode::IllegalFunction),
        }
    }
}

impl tokio_modbus::server::Service for InclinometerService {
    type Request = SlaveRequest<'static>;
    type Response = Option<Response>;
    type Exception = ExceptionCode;
    type Future = ServiceFuture;

    fn call(&self, req: Self::Request) -> Self::Future {
        // RTU: only our slave id answers; TCP: the unit id is not checked.
        if !self.tcp && req.slave != self.map.slave_id {
            return Box::pin(async { Ok(None) });
        }
        let result = self.handle(&req.request).map(Some);
        Box::pin(async move { result })
    }
}

/// The simulated inclinometer behind the ASCII query of `[inclinometer.serial]`.
pub(super) struct SerialInclinometerServer {
    bench: SimBench,
    cfg: InclinometerConfig,
    serial: InclinometerSerialConfig,
    read: (String, Template),
    identify: Option<(String, Template)>,
}

impl SerialInclinometerServer {
    pub(super) fn new(bench: SimBench, cfg: &InclinometerConfig) -> Result<Self, VirtualError> {
        let serial = cfg
            .serial
            .clone()
            .ok_or_else(|| VirtualError::Config("missing [inclinometer.serial]".into()))?;
        let t = |s: &str| Template::parse(s).map_err(VirtualError::Config);
        let sent = |s: &str| -> Result<String, VirtualError> {
            t(s)?.format(&BTreeMap::new()).map_err(VirtualError::Config)
        };
        let read = (sent(&serial.read.send)?, t(&serial.read.expect)?);
        let identify = match &serial.identify {
            Some(i) => Some((sent(&i.send)?, t(&i.expect)?)),
            None => None,
        };
        Ok(Self {
            bench,
            cfg: cfg.clone(),
            serial,
            read,
            identify,
        })
    }

    fn respond(&self, line: &str) -> String {
        let r = reading(&self.bench, &self.cfg);
        let values: BTreeMap<&str, Value> = [
            ("x_arcsec", Value::Num(r.x_arcsec)),
            ("y_arcsec", Value::Num(r.y_arcsec)),
            ("x_deg", Value::Num(r.x_arcsec / 3600.0)),
            ("y_deg", Value::Num(r.y_arcsec / 3600.0)),
            ("id", Value::Text(IDENTITY.into())),
            ("_", Value::Text("0".into())),
        ]
        .into_iter()
        .collect();
        let tpl = if line == self.read.0 {
            &self.read.1
        } else {
            match &self.identify {
                Some((q, tpl)) if line == q => tpl,
                _ => return "ERR unknown command".into(),
            }
        };
        tpl.format(&values).unwrap_or_else(|e| format!("ERR {e}"))
    }

    pub(super) async fn serve(self, port: SerialStream, mut shut: watch::Receiver<bool>) {
        let (mut rd, mut wr) = tokio::io::split(port);
        let term = self.serial.terminator.clone().into_bytes();
        let mut buf = Vec::new();
        let mut chunk = [0u8; 256];
        loop {
            if self.bench.is_disconnected() {
                return;
            }
            let n = tokio::select! {
                r = rd.read(&mut chunk) => match r { Ok(0) | Err(_) => return, Ok(n) => n },
                _ = shut.changed() => return,
                _ = tokio::time::sleep(Duration::from_millis(20)) => continue,
            };
            buf.extend_from_slice(&chunk[..n]);
            if buf.len() > 4096 {
                buf.clear();
            }
            while let Some(pos) = buf.windows(term.len()).position(|w| w == term.as_slice()) {
                let raw: Vec<u8> = buf.drain(..pos + term.len()).take(pos).collect();
                let line = String::from_utf8_lossy(&raw);
                let mut out = self.respond(line.trim_matches(['\r', '\n'])).into_bytes();
                out.extend_from_slice(&term);
                if wr.write_all(&out).await.is_err() || wr.flush().await.is_err() {
                    return;
                }
            }
        }
    }
}
