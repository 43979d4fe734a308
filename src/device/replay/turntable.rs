//! The turntable side of a recording: [`RecordingTurntable`] logs every answer the acquisition
//! used, one [`TurntableRecord`] a line; [`ReplayTurntable`] answers the same calls with the
//! same values in the same order.

use super::ReplayError;
use crate::device::file::TurntableConfig;
use crate::device::{BoxError, Direction, Identity, Turntable, TurntableLimits, TurntableStatus};
use async_trait::async_trait;
use std::collections::VecDeque;
use std::io::Write;

/// One record of the turntable log.
#[derive(Debug, Clone, PartialEq)]
pub enum TurntableRecord {
    Status(TurntableStatus),
    Capture {
        first_seq: u64,
        angles_deg: Vec<f64>,
    },
}

impl TurntableRecord {
    pub fn to_line(&self) -> String {
        match self {
            TurntableRecord::Status(s) => format!(
                "status {:?} {:?} {} {}",
                s.rate_dps,
                s.angle_deg,
                u8::from(s.zero_pulse_seen),
                s.faults
            ),
            TurntableRecord::Capture {
                first_seq,
                angles_deg,
            } => {
                let mut l = format!("capture {first_seq} {}", angles_deg.len());
                for a in angles_deg {
                    l.push_str(&format!(" {a:?}"));
                }
                l
            }
        }
    }

    /// Parse a log line; `Ok(None)` for blank lines, comments and informational records.
    pub fn parse(line: &str) -> Result<Option<TurntableRecord>, String> {
        let mut it = line.split_whitespace();
        let f = |s: Option<&str>, what: &str| -> Result<f64, String> {
            s.and_then(|v| v.parse::<f64>().ok())
                .ok_or_else(|| format!("bad or missing {what}"))
        };
        match it.next() {
            None => Ok(None),
            Some(c) if c.starts_with('#') => Ok(None),
            Some("identify" | "command" | "stop" | "accel") => Ok(None),
            Some("status") => {
                let rate_dps = f(it.next(), "rate_dps")?;
                let angle_deg = f(it.next(), "angle_deg")?;
                let zero = match it.next() {
                    Some("1") => true,
                    Some("0") => false,
                    _ => return Err("bad or missing zero_pulse".into()),
                };
                let faults = it
                    .next()
                    .and_then(|v| v.parse::<u16>().ok())
                    .ok_or("bad or missing faults")?;
                Ok(Some(TurntableRecord::Status(TurntableStatus {
                    rate_dps,
                    angle_deg,
                    zero_pulse_seen: zero,
                    faults,
                })))
            }
            Some("capture") => {
                let first_seq = it
                    .next()
                    .and_then(|v| v.parse::<u64>().ok())
                    .ok_or("bad first_seq")?;
                let n = it
                    .next()
                    .and_then(|v| v.parse::<usize>().ok())
                    .ok_or("bad count")?;
                if n > 1_000_000 {
                    return Err("count too large".into());
                }
                let mut angles_deg = Vec::with_capacity(n);
                for _ in 0..n {
                    angles_deg.push(f(it.next(), "angle")?);
                }
                Ok(Some(TurntableRecord::Capture {
                    first_seq,
                    angles_deg,
                }))
            }
            Some(other) => Err(format!("unknown record `{other}`")),
        }
    }
}

/// Wraps a turntable and logs every answer the caller used.
pub struct RecordingTurntable<T> {
    inner: T,
    log: Box<dyn Write + Send>,
}

impl<T: Turntable> RecordingTurntable<T> {
    pub fn new(inner: T, log: Box<dyn Write + Send>) -> Self {
        Self { inner, log }
    }

    fn write(&mut self, line: &str) {
        if writeln!(self.log, "{line}")
            .and_then(|()| self.log.flush())
            .is_err()
        {
            tracing::warn!("turntable log: write failed");
        }
    }

    pub fn into_inner(self) -> T {
        self.inner
    }
}

#[async_trait]
impl<T: Turntable> Turntable for RecordingTurntable<T> {
    async fn connect(&mut self) -> Result<(), BoxError> {
        self.inner.connect().await
    }
    async fn identify(&mut self) -> Result<Identity, BoxError> {
        let i = self.inner.identify().await?;
        self.write(&format!("identify {}", i.description.replace('\n', " ")));
        Ok(i)
    }
    async fn command_rate(&mut self, rate_dps: f64, direction: Direction) -> Result<(), BoxError> {
        self.inner.command_rate(rate_dps, direction).await?;
        self.write(&format!(
            "command {rate_dps:?} {}",
            direction.as_protocol_str()
        ));
        Ok(())
    }
    async fn stop(&mut self) -> Result<(), BoxError> {
        let r = self.inner.stop().await;
        self.write("stop");
        r
    }
    async fn set_acceleration(&mut self, accel_dps2: f64) -> Result<(), BoxError> {
        self.inner.set_acceleration(accel_dps2).await?;
        self.write(&format!("accel {accel_dps2:?}"));
        Ok(())
    }
    async fn status(&mut self) -> Result<TurntableStatus, BoxError> {
        let s = self.inner.status().await?;
        self.write(&TurntableRecord::Status(s).to_line());
        Ok(s)
    }
    async fn read_capture(&mut self, first_seq: u64, count: usize) -> Result<Vec<f64>, BoxError> {
        let a = self.inner.read_capture(first_seq, count).await?;
        self.write(
            &TurntableRecord::Capture {
                first_seq,
                angles_deg: a.clone(),
            }
            .to_line(),
        );
        Ok(a)
    }
    fn limits(&self) -> TurntableLimits {
        self.inner.limits()
    }
    fn emergency_stop(&self) -> crate::device::EmergencyStopPath {
        self.inner.emergency_stop()
    }
}

/// Answers from a turntable log, in order.
#[derive(Debug)]
pub struct ReplayTurntable {
    records: VecDeque<TurntableRecord>,
    limits: TurntableLimits,
    source: String,
}

impl ReplayTurntable {
    pub fn from_text(text: &str, cfg: &TurntableConfig, source: &str) -> Result<Self, ReplayError> {
        Ok(Self {
            records: parse_log(text, source)?,
            limits: cfg.limits(),
            source: source.into(),
        })
    }

    pub fn from_file(path: &std::path::Path, cfg: &TurntableConfig) -> Result<Self, ReplayError> {
        let p = path.display().to_string();
        Self::from_text(&read_log(path)?, cfg, &p)
    }
}

/// The records of a turntable log; a bad line is an error at its line.
fn parse_log(text: &str, source: &str) -> Result<VecDeque<TurntableRecord>, ReplayError> {
    let mut records = VecDeque::new();
    for (i, l) in text.lines().enumerate() {
        match TurntableRecord::parse(l) {
            Ok(Some(r)) => records.push_back(r),
            Ok(None) => {}
            Err(message) => {
                return Err(ReplayError::Parse {
                    path: source.into(),
                    line: i + 1,
                    message,
                })
            }
        }
    }
    Ok(records)
}

/// A turntable log's text; bytes that are not UTF-8 are an error at their line.
fn read_log(path: &std::path::Path) -> Result<String, ReplayError> {
    let p = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| ReplayError::Io {
        path: p.clone(),
        message: e.to_string(),
    })?;
    String::from_utf8(bytes).map_err(|e| {
        let at = e.utf8_error().valid_up_to();
        ReplayError::Parse {
            line: e.as_bytes()[..at].iter().filter(|&&b| b == b'\n').count() + 1,
            path: p,
            message: format!("not UTF-8 (byte offset {at}); not a turntable log?"),
        }
    })
}

/// Check a turntable log line by line (what a device file's `[turntable.replay]` names):
/// the number of records, at least one `status`.
pub fn check_turntable_log(path: &std::path::Path) -> Result<usize, ReplayError> {
    let p = path.display().to_string();
    let records = parse_log(&read_log(path)?, &p)?;
    if !records
        .iter()
        .any(|r| matches!(r, TurntableRecord::Status(_)))
    {
        return Err(ReplayError::Parse {
            path: p,
            line: 1,
            message: "no `status` record: not a turntable log of a recorded run?".into(),
        });
    }
    Ok(records.len())
}

#[async_trait]
impl Turntable for ReplayTurntable {
    async fn connect(&mut self) -> Result<(), BoxError> {
        Ok(())
    }
    async fn identify(&mut self) -> Result<Identity, BoxError> {
        Ok(Identity {
            adapter: "replay".into(),
            endpoint: self.source.clone(),
            description: "turntable log".into(),
        })
    }
    async fn command_rate(&mut self, rate_dps: f64, _direction: Direction) -> Result<(), BoxError> {
        self.limits.check_rate(rate_dps)?;
        Ok(())
    }
    async fn stop(&mut self) -> Result<(), BoxError> {
        Ok(())
    }
    async fn set_acceleration(&mut self, accel_dps2: f64) -> Result<(), BoxError> {
        self.limits.check_accel(accel_dps2)?;
        Ok(())
    }
    async fn status(&mut self) -> Result<TurntableStatus, BoxError> {
        match self.records.pop_front() {
            Some(TurntableRecord::Status(s)) => Ok(s),
            Some(other) => {
                Err(ReplayError::Mismatch(format!("status read, but the log has {other:?}")).into())
            }
            None => Err(ReplayError::Exhausted("status").into()),
        }
    }
    async fn read_capture(&mut self, first_seq: u64, count: usize) -> Result<Vec<f64>, BoxError> {
        match self.records.pop_front() {
            Some(TurntableRecord::Capture {
                first_seq: f,
                angles_deg,
            }) if f == first_seq && angles_deg.len() == count => Ok(angles_deg),
            Some(other) => Err(ReplayError::Mismatch(format!(
                "capture {first_seq}+{count}, but the log has {other:?}"
            ))
            .into()),
            None => Err(ReplayError::Exhausted("capture").into()),
        }
    }
    fn limits(&self) -> TurntableLimits {
        self.limits
    }
    /// Nothing moves: the second Ctrl-C's stop has nothing to do.
    fn emergency_stop(&self) -> crate::device::EmergencyStopPath {
        crate::device::EmergencyStopPath::Available {
            describe: format!("turntable replay of {} (nothing moves)", self.source),
            stop: std::sync::Arc::new(|_deadline| Ok(())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn turntable_log_roundtrip(rate in -100.0f64..100.0, angle in 0.0f64..360.0, z in any::<bool>(), f in any::<u16>(), seq in any::<u32>(), a in proptest::collection::vec(0.0f64..360.0, 0..10)) {
            let r = TurntableRecord::Status(TurntableStatus { rate_dps: rate, angle_deg: angle, zero_pulse_seen: z, faults: f });
            prop_assert_eq!(TurntableRecord::parse(&r.to_line()).unwrap(), Some(r));
            let c = TurntableRecord::Capture { first_seq: u64::from(seq), angles_deg: a };
            prop_assert_eq!(TurntableRecord::parse(&c.to_line()).unwrap(), Some(c));
        }

        #[test]
        fn turntable_log_parser_never_panics(s in "\\PC{0,80}") {
            let _ = TurntableRecord::parse(&s);
        }
    }
}
