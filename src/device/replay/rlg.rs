//! [`ReplayRlg`]: a recorded candump log played back as an [`RlgSource`], through the same
//! [`RlgDecoder`] as the live transports. Sample times are seconds since a time origin: the
//! log's first frame unless one is given ([`ReplayRlg::with_time_origin_us`]).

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
    /// µs since the epoch that is t = 0 of the replayed samples (None: the first frame).
    origin_us: Option<u64>,
    start: Option<(tokio::time::Instant, u64)>,
}

impl ReplayRlg {
    /// Play back the candump log at `path`.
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
    /// in [`Identity`]. Times are taken from the first frame's.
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
            origin_us: None,
            start: None,
        }
    }

    /// Count sample times from `origin_us` (µs since the epoch) instead of the first frame:
    /// with the [`EpochAnchor`](super::EpochAnchor) of the recording, the replayed times are
    /// the live ones (seconds since connect), bit for bit. Frames logged before the origin get
    /// t = 0.
    pub fn with_time_origin_us(mut self, origin_us: u64) -> Self {
        self.origin_us = Some(origin_us);
        self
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
            } else if self.frames.len().is_multiple_of(256) {
                tokio::task::yield_now().await;
            }
            let origin = *self.origin_us.get_or_insert(t_us);
            let t_s = t_us.saturating_sub(origin) as f64 / 1e6;
            if let Some(s) = self.decoder.push(&f, t_s)? {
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

    /// The replayed frames go to the tap as to a live source's (a run on a replayed RLG keeps
    /// its raw log too), with their replayed times.
    fn set_frame_tap(&mut self, tap: crate::device::rlg::can_frame::FrameTap) {
        self.decoder.set_tap(tap);
    }
}
