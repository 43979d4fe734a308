//! RLG over SocketCAN (Linux). The socket is read on a dedicated blocking thread that
//! forwards frames with their receive time; decoding is the shared [`RlgDecoder`].
//!
//! This machine's kernel has no CAN, so only compilation and the frame conversion are tested
//! here; tests that open an interface are behind the `hardware_tests` feature.

use super::counter::StreamStats;
use crate::device::file::RlgConfig;
use crate::device::rlg::can_frame::{CanFrame, FrameTap, RlgDecoder};
use crate::device::{BoxError, DeviceError, ErrorKind, Identity, RlgSample, RlgSource, SyncMode};
use ::socketcan::{EmbeddedFrame, Frame, Id};
use async_trait::async_trait;
use std::time::Duration;
use tokio::sync::mpsc;
use tokio::time::Instant;

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SocketcanError {
    #[error("SocketCAN: cannot open {iface}: {message}")]
    Open { iface: String, message: String },
    #[error("SocketCAN: read error on {iface}: {message}")]
    Read { iface: String, message: String },
    #[error("SocketCAN: no frame on {iface} within {after:?}")]
    Timeout { iface: String, after: Duration },
    #[error("SocketCAN: {0}")]
    Config(String),
    #[error("SocketCAN frame: {0}")]
    Frame(#[from] crate::device::rlg::can_frame::FrameError),
}

impl DeviceError for SocketcanError {
    fn kind(&self) -> ErrorKind {
        match self {
            SocketcanError::Open { .. } | SocketcanError::Read { .. } => ErrorKind::Disconnected,
            SocketcanError::Timeout { .. } => ErrorKind::Timeout,
            SocketcanError::Config(_) => ErrorKind::Configuration,
            SocketcanError::Frame(e) => e.kind(),
        }
    }
}

/// Convert a socketcan frame to ours; error frames and CAN FD frames (more than 8 bytes)
/// give `None`.
pub(crate) fn convert<F: EmbeddedFrame + Frame>(f: &F) -> Option<CanFrame> {
    if f.is_error_frame() {
        return None;
    }
    let (id, extended) = match EmbeddedFrame::id(f) {
        Id::Standard(s) => (u32::from(s.as_raw()), false),
        Id::Extended(e) => (e.as_raw(), true),
    };
    let data = f.data();
    if data.len() > 8 {
        return None;
    }
    let mut out = CanFrame::new(id, extended, if f.is_remote_frame() { &[] } else { data })?;
    if f.is_remote_frame() {
        out.rtr = true;
        out.len = f.dlc().min(8) as u8;
    }
    Some(out)
}

type Msg = Result<(Instant, CanFrame), String>;

pub struct SocketcanRlg {
    iface: String,
    decoder: RlgDecoder,
    rx: Option<mpsc::Receiver<Msg>>,
    receive_timeout: Duration,
    sync: SyncMode,
    t0: Instant,
}

impl SocketcanRlg {
    pub fn from_config(rlg: &RlgConfig) -> Result<Self, SocketcanError> {
        let iface = rlg
            .socketcan
            .as_ref()
            .ok_or_else(|| SocketcanError::Config("missing [rlg.socketcan]".into()))?
            .interface
            .clone();
        let layout = rlg
            .frame
            .clone()
            .ok_or_else(|| SocketcanError::Config("missing [rlg.frame]".into()))?;
        Ok(Self {
            iface,
            decoder: RlgDecoder::new(layout, 1.0 / rlg.sample_rate_hz),
            rx: None,
            receive_timeout: Duration::from_secs_f64(rlg.receive_timeout_s),
            sync: rlg.sync,
            t0: Instant::now(),
        })
    }
}

#[async_trait]
impl RlgSource for SocketcanRlg {
    async fn connect(&mut self) -> Result<(), BoxError> {
        if self.rx.is_some() {
            return Ok(());
        }
        use socketcan::{CanSocket, Socket};
        let sock = CanSocket::open(&self.iface).map_err(|e| SocketcanError::Open {
            iface: self.iface.clone(),
            message: e.to_string(),
        })?;
        sock.set_read_timeout(Duration::from_millis(100))
            .map_err(|e| SocketcanError::Open {
                iface: self.iface.clone(),
                message: e.to_string(),
            })?;
        let (tx, rx) = mpsc::channel::<Msg>(65_536);
        std::thread::spawn(move || loop {
            match sock.read_frame() {
                Ok(f) => {
                    if let Some(cf) = convert(&f) {
                        if tx.blocking_send(Ok((Instant::now(), cf))).is_err() {
                            return;
                        }
                    }
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    if tx.is_closed() {
                        return;
                    }
                }
                Err(e) => {
                    let _ = tx.blocking_send(Err(e.to_string()));
                    return;
                }
            }
        });
        self.rx = Some(rx);
        self.t0 = Instant::now();
        Ok(())
    }

    async fn identify(&mut self) -> Result<Identity, BoxError> {
        self.connect().await?;
        Ok(Identity {
            adapter: "socketcan".into(),
            endpoint: self.iface.clone(),
            description: format!("SocketCAN interface {}", self.iface),
        })
    }

    async fn next_sample(&mut self) -> Result<Option<RlgSample>, BoxError> {
        self.connect().await?;
        let deadline = Instant::now() + self.receive_timeout;
        loop {
            let rx = self
                .rx
                .as_mut()
                .ok_or_else(|| SocketcanError::Config("not connected".into()))?;
            match tokio::time::timeout_at(deadline, rx.recv()).await {
                Err(_) => {
                    return Err(SocketcanError::Timeout {
                        iface: self.iface.clone(),
                        after: self.receive_timeout,
                    }
                    .into())
                }
                Ok(None) => {
                    self.rx = None;
                    return Err(SocketcanError::Read {
                        iface: self.iface.clone(),
                        message: "reader stopped".into(),
                    }
                    .into());
                }
                Ok(Some(Err(message))) => {
                    self.rx = None;
                    return Err(SocketcanError::Read {
                        iface: self.iface.clone(),
                        message,
                    }
                    .into());
                }
                Ok(Some(Ok((t, f)))) => {
                    let ts = t.saturating_duration_since(self.t0).as_secs_f64();
                    if let Some(s) = self.decoder.push(&f, ts).map_err(SocketcanError::from)? {
                        return Ok(Some(s));
                    }
                }
            }
        }
    }

    fn stats(&self) -> StreamStats {
        self.decoder.stats()
    }

    fn sync_mode(&self) -> SyncMode {
        self.sync
    }

    fn set_frame_tap(&mut self, tap: FrameTap) {
        self.decoder.set_tap(tap);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use socketcan::{CanDataFrame, CanRemoteFrame, ExtendedId, StandardId};

    #[test]
    fn converts_data_and_remote_frames() {
        let f = CanDataFrame::new(StandardId::new(0x101).unwrap(), &[1, 2, 3]).unwrap();
        let c = convert(&f).unwrap();
        assert_eq!(
            (c.id, c.extended, c.rtr, c.payload()),
            (0x101, false, false, &[1u8, 2, 3][..])
        );
        let f = CanRemoteFrame::new_remote(ExtendedId::new(0x1ABCDEF).unwrap(), 4).unwrap();
        let c = convert(&f).unwrap();
        assert_eq!((c.id, c.extended, c.rtr, c.len), (0x1ABCDEF, true, true, 4));
    }

    #[cfg(feature = "hardware_tests")]
    #[tokio::test]
    async fn reads_frames_from_can0() {
        // Needs a CAN interface named by NORTHBENCH_CAN_IFACE (default can0) carrying RLG frames
        // in the default virtual layout.
        let iface = std::env::var("NORTHBENCH_CAN_IFACE").unwrap_or_else(|_| "can0".into());
        let cfg = RlgConfig {
            kind: crate::device::file::RlgKind::Socketcan,
            sync: SyncMode::Latched,
            sample_rate_hz: 1000.0,
            receive_timeout_s: 2.0,
            frame: Some(crate::device::file::FrameLayout::default_virtual()),
            slcan: None,
            socketcan: Some(crate::device::file::SocketcanConfig { interface: iface }),
            replay: None,
        };
        let mut r = SocketcanRlg::from_config(&cfg).unwrap();
        r.connect().await.unwrap();
        let s = r.next_sample().await.unwrap();
        assert!(s.is_some());
    }
}
