//! The virtual serial-ASCII controller: the simulated turntable behind the command/response
//! templates of the device file, on a pty, mirroring the adapter in
//! `device::turntable::serial` (same templates, terminator and checksum).

use super::pty::garbage;
use super::VirtualError;
use crate::device::file::SerialTurntableConfig;
use crate::device::sim::SimBench;
use crate::device::turntable::serial_template::{seal, unseal, Template, Value};
use crate::device::Direction;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::watch;
use tokio_serial::SerialStream;

/// The simulated turntable behind the serial ASCII protocol.
pub(super) struct SerialTurntableServer {
    bench: SimBench,
    cfg: SerialTurntableConfig,
    set_accel: Option<(Template, Template)>,
    identify: (Template, Template),
    set_rate: (Template, Template),
    stop: (Template, Template),
    status: (Template, Template),
}

impl SerialTurntableServer {
    pub(super) fn new(bench: SimBench, cfg: SerialTurntableConfig) -> Result<Self, VirtualError> {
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

    pub(super) async fn serve(self, port: SerialStream, mut shut: watch::Receiver<bool>) {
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
                    && lines.is_multiple_of(self.bench.faults.garbage_every_n)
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
