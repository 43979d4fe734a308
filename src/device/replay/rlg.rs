//! [`ReplayRlg`]: a recorded candump log played back as an [`RlgSource`], through the same
//! [`RlgDecoder`] as the live transports.

use super::{Pace, ReplayError};
use crate::device::file::FrameLayout;
use crate::device::rlg::can_frame::{CanFrame, RlgDecoder};
use crate::device::rlg::counter::StreamStats;
use crate::device::{BoxError, Identity, RlgSample, RlgSource, SyncMode};
use async_trait::async_trait;
use std::collections::VecDeque;
use std::time::Duration;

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
    /// Play back the candump log at `path` (Linux only: see [`super::read_candump`]).
    #[cfg(target_os = "linux")]
    pub fn from_file(
        path: &std::path::Path,
        layout: FrameLayout,
        period_s: f64,
        sync: SyncMode,
        pace: Pace,
    ) -> Result<Self, ReplayError> {
        let p = path.display().to_string();
        let f = std::fs::File::open(path).map_err(|e| ReplayError::Io {
            path: p.clone(),
            message: e.to_string(),
        })?;
        let frames = super::read_candump(std::io::BufReader::new(f), &p)?;
        Ok(Self::from_frames(frames, layout, period_s, sync, pace, p))
    }

    /// Play back `(t_us, frame)` pairs, e.g. from [`super::read_candump`]; `source` names them
    /// in [`Identity`].
    pub fn from_frames(
        frames: Vec<(u64, CanFrame)>,
        layout: FrameLayout,
        period_s: f64,
        sync: SyncMode,
        pace: Pace,
        source: String,
    ) -> Self {
        Self {
            frames: frames.into(),
            decoder: RlgDecoder::new(layout, period_s),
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
