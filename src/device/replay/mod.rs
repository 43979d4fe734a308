//! Recording and replay of a session's raw streams.
//!
//! - The RLG stream is recorded as a candump `-L` log (`(t.tttttt) iface ID#DATA`), one line
//!   per raw frame, through [`RlgSource::set_frame_tap`]; it is read back with socketcan's
//!   `dump::Reader`. Timestamps are whole microseconds on both sides, so the replayed samples
//!   are bit-identical to the live ones.
//! - The turntable is recorded as a text log of every answer the acquisition used
//!   (`status …`, `capture …`, in call order, floats written in shortest round-trip form);
//!   [`ReplayTurntable`] answers the same calls with the same values in the same order.
//!
//! Replay runs as fast as possible or at the recorded timing ([`Pace`]).

use super::can_frame::{CanFrame, RlgDecoder};
use super::counter::StreamStats;
use super::file::{FrameLayout, TurntableConfig};
use super::{
    BoxError, DeviceError, Direction, ErrorKind, Identity, RlgSample, RlgSource, SyncMode,
    Turntable, TurntableLimits, TurntableStatus,
};
use async_trait::async_trait;
use std::collections::VecDeque;
use std::io::{BufRead, Write};
use std::sync::{Arc, Mutex};
use std::time::Duration;

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("replay: {path}: {message}")]
    Io { path: String, message: String },
    #[error("replay: {path}:{line}: {message}")]
    Parse {
        path: String,
        line: usize,
        message: String,
    },
    #[error("replay: the turntable log has no more `{0}` records")]
    Exhausted(&'static str),
    #[error("replay: call does not match the log: {0}")]
    Mismatch(String),
}

impl DeviceError for ReplayError {
    fn kind(&self) -> ErrorKind {
        match self {
            ReplayError::Io { .. } => ErrorKind::Other,
            ReplayError::Parse { .. } | ReplayError::Mismatch(_) => ErrorKind::Protocol,
            ReplayError::Exhausted(_) => ErrorKind::Disconnected,
        }
    }
}

/// Replay timing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pace {
    AsFastAsPossible,
    /// Sleep so that frames come at their recorded spacing.
    Recorded,
}

/// One candump `-L` line for a frame at `t_s` (quantised to µs) on `iface`.
pub fn candump_line(t_s: f64, iface: &str, f: &CanFrame) -> String {
    use std::fmt::Write as _;
    let t_us = (t_s * 1e6).round().max(0.0) as u64;
    let mut s = format!("({}.{:06}) {iface} ", t_us / 1_000_000, t_us % 1_000_000);
    if f.extended {
        let _ = write!(s, "{:08X}#", f.id);
    } else {
        let _ = write!(s, "{:03X}#", f.id);
    }
    if f.rtr {
        s.push('R');
        if f.len > 0 {
            let _ = write!(s, "{}", f.len.min(8));
        }
    } else {
        for b in f.payload() {
            let _ = write!(s, "{b:02X}");
        }
    }
    s
}

/// A frame tap writing a candump log into `w` (errors are counted, not fatal).
pub fn candump_tap<W: Write + Send + 'static>(
    w: W,
    iface: &str,
) -> (super::can_frame::FrameTap, Arc<Mutex<u64>>) {
    let errors = Arc::new(Mutex::new(0u64));
    let e2 = errors.clone();
    let iface = iface.to_string();
    let mut w = std::io::BufWriter::new(w);
    let tap = Box::new(move |t: f64, f: &CanFrame| {
        if writeln!(w, "{}", candump_line(t, &iface, f))
            .and_then(|()| w.flush())
            .is_err()
        {
            *e2.lock().unwrap_or_else(|p| p.into_inner()) += 1;
        }
    });
    (tap, errors)
}

/// Read a candump `-L` log: (t_us, frame) per line; error and CAN FD frames are skipped.
pub fn read_candump<R: BufRead>(r: R, path: &str) -> Result<Vec<(u64, CanFrame)>, ReplayError> {
    use socketcan::dump::Reader;
    use socketcan::CanAnyFrame;
    let mut rd = Reader::from_reader(r);
    let mut out = Vec::new();
    let mut line = 0usize;
    loop {
        line += 1;
        match rd.next_record() {
            Ok(None) => return Ok(out),
            Ok(Some(rec)) => {
                let f = match &rec.frame {
                    CanAnyFrame::Normal(f) => super::socketcan_rlg::convert(f),
                    CanAnyFrame::Remote(f) => super::socketcan_rlg::convert(f),
                    CanAnyFrame::Error(_) | CanAnyFrame::Fd(_) => None,
                };
                if let Some(f) = f {
                    out.push((rec.t_us, f));
                }
            }
            Err(e) => {
                return Err(ReplayError::Parse {
                    path: path.into(),
                    line,
                    message: e.to_string(),
                })
            }
        }
    }
}

/// Plays back a candump log as an [`RlgSource`].
#[derive(Debug)]
pub struct ReplayRlg {
    frames: VecDeque<(u64, CanFrame)>,
    decoder: RlgDecoder,
    pace: Pace,
    sync: SyncMode,
    source: String,
    start: Option<(tokio::time::Instant, u64)>,
}

impl ReplayRlg {
    pub fn from_file(
        path: &std::path::Path,
        layout: FrameLayout,
        sync: SyncMode,
        pace: Pace,
    ) -> Result<Self, ReplayError> {
        let p = path.display().to_string();
        let f = std::fs::File::open(path).map_err(|e| ReplayError::Io {
            path: p.clone(),
            message: e.to_string(),
        })?;
        let frames = read_candump(std::io::BufReader::new(f), &p)?;
        Ok(Self::from_frames(frames, layout, sync, pace, p))
    }

    pub fn from_frames(
        frames: Vec<(u64, CanFrame)>,
        layout: FrameLayout,
        sync: SyncMode,
        pace: Pace,
        source: String,
    ) -> Self {
        Self {
            frames: frames.into(),
            decoder: RlgDecoder::new(layout),
            pace,
            sync,
            source,
            start: None,
        }
    }
}

#[async_trait]
impl RlgSource for ReplayRlg {
    async fn connect(&mut self) -> Result<(), BoxError> {
        Ok(())
    }

    async fn identify(&mut self) -> Result<Identity, BoxError> {
        Ok(Identity {
            adapter: "replay".into(),
            endpoint: self.source.clone(),
            description: format!("candump log, {} frames left", self.frames.len()),
        })
    }

    async fn next_sample(&mut self) -> Result<Option<RlgSample>, BoxError> {
        while let Some((t_us, f)) = self.frames.pop_front() {
            if self.pace == Pace::Recorded {
                let (t0, first) = *self
                    .start
                    .get_or_insert((tokio::time::Instant::now(), t_us));
                tokio::time::sleep_until(t0 + Duration::from_micros(t_us.saturating_sub(first)))
                    .await;
            } else if self.frames.len() % 256 == 0 {
                tokio::task::yield_now().await;
            }
            if let Some(s) = self.decoder.push(&f, t_us as f64 / 1e6)? {
                return Ok(Some(s));
            }
        }
        Ok(None)
    }

    fn stats(&self) -> StreamStats {
        self.decoder.stats()
    }

    fn sync_mode(&self) -> SyncMode {
        self.sync
    }
}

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
    fn emergency_stop(&self) -> super::EmergencyStopPath {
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
        Ok(Self {
            records,
            limits: cfg.limits(),
            source: source.into(),
        })
    }

    pub fn from_file(path: &std::path::Path, cfg: &TurntableConfig) -> Result<Self, ReplayError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ReplayError::Io {
            path: p.clone(),
            message: e.to_string(),
        })?;
        Self::from_text(&text, cfg, &p)
    }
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
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn candump_line_roundtrips_through_socketcan_reader() {
        let frames = [
            CanFrame::new(0x101, false, &[0x34, 0x12, 7, 1, 0, 0, 0, 0x40]).unwrap(),
            CanFrame::new(0x1ABCDEF0, true, &[]).unwrap(),
        ];
        let text: String = frames
            .iter()
            .enumerate()
            .map(|(i, f)| candump_line(1.000001 + i as f64, "can0", f) + "\n")
            .collect();
        let back = read_candump(text.as_bytes(), "mem").unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back[0].0, 1_000_001);
        assert_eq!(back[0].1, frames[0]);
        assert_eq!(back[1].1, frames[1]);
        assert!(read_candump("(1.5) can0 101#00\n".as_bytes(), "mem").is_err());
    }

    proptest! {
        #[test]
        fn candump_parser_never_panics(s in "\\PC{0,120}") {
            let _ = read_candump(s.as_bytes(), "mem");
        }

        #[test]
        fn candump_like_lines_never_panic(t in "[0-9.()]{0,20}", id in "[0-9A-Fa-f]{0,9}", d in "[0-9A-FR#.a-f]{0,20}") {
            let line = format!("{t} can0 {id}#{d}\n");
            let _ = read_candump(line.as_bytes(), "mem");
        }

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
