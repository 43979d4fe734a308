//! The virtual Modbus controller: the simulated turntable as a Modbus slave
//! ([`TurntableService`], served over TCP or RTU by `tokio_modbus::server`), mirroring the
//! adapter in `device::turntable::modbus`. Register values go through the same codec
//! (`device::turntable::modbus_map`).

use super::VirtualError;
use crate::device::file::{DeviceFile, ModbusConfig, RegisterConfig, RegisterTable};
use crate::device::sim::SimBench;
use crate::device::turntable::modbus_map::{self as regs, MAX_READ_REGISTERS};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::future::Future;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio_modbus::{ExceptionCode, Request, Response, SlaveRequest};

pub(super) fn modbus_map(file: &DeviceFile) -> Result<ModbusConfig, VirtualError> {
    file.turntable
        .modbus
        .clone()
        .ok_or_else(|| VirtualError::Config("missing [turntable.modbus]".into()))
}

/// A TCP stream that reads EOF once the injected disconnect has happened, so the server
/// closes the connection, and that goes silent (never reads again) once the injected
/// unresponsiveness has begun, if it was opened before.
pub(super) struct CutStream<T> {
    pub(super) inner: T,
    pub(super) bench: SimBench,
    /// Bench time when the connection was accepted, s.
    pub(super) opened_at_s: f64,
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
pub(super) struct TurntableService {
    bench: SimBench,
    map: Arc<ModbusConfig>,
    holding: Arc<Mutex<Holding>>,
    rng: Arc<Mutex<ChaCha8Rng>>,
    tcp: bool,
}

type ServiceFuture = Pin<Box<dyn Future<Output = Result<Option<Response>, ExceptionCode>> + Send>>;

impl TurntableService {
    pub(crate) fn new(bench: SimBench, map: ModbusConfig, tcp: bool) -> Self {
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
    pub(crate) fn handle(&self, req: &Request<'_>) -> Result<Response, ExceptionCode> {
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
