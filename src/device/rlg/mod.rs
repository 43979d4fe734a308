//! The RLG family: the [`RlgSource`] trait every RLG adapter implements, the shared CAN frame
//! decoding ([`can_frame`] + the counter/sequence tracking in [`counter`]), and the transports —
//! SLCAN over a serial port ([`slcan`]) and SocketCAN (`socketcan`, Linux only). The virtual
//! SLCAN dongle mirroring them is in `device::virtual_hw::slcan`.
//!
//! Conventions: an [`RlgSample`]'s `counts` is the wrap-corrected change of the up/down counter
//! since the previous *accepted* sample (RLG pulses); timestamps are seconds since connect.

pub mod can_frame;
pub mod counter;
pub mod slcan;
#[cfg(target_os = "linux")]
pub mod socketcan;

use super::{BoxError, Identity};
use async_trait::async_trait;

/// One RLG sample as delivered by an [`RlgSource`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RlgSample {
    /// Sequence number, unwrapped (monotonic over the stream; gaps mean dropped frames).
    pub seq: u64,
    /// Time of the sample on the RLG's clock, s since the source was connected: sequence
    /// number × period, anchored once to the first frame's receive time (`SampleClock` in
    /// [`can_frame`]); strictly increasing.
    pub timestamp_s: f64,
    /// The up/down counter as read, masked to its wrap width.
    pub counter_raw: u64,
    /// Wrap-corrected counter change since the previous accepted sample (RLG pulses).
    pub counts: i64,
    /// The encoder angle latched by the RLG electronics at this sample, degrees, if the
    /// frame carries one.
    pub latched_angle_deg: Option<f64>,
    /// Status byte from the frame (0 when the layout has none).
    pub status: u8,
}

/// How RLG samples get their encoder angle (device file `sync`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SyncMode {
    /// The angle is latched on the same clock as the RLG sample: in the RLG frame, or in the
    /// turntable's capture buffer indexed by the sample counter.
    Latched,
    /// The angle is polled and interpolated at the RLG timestamps: the weaker fallback.
    Timestamped,
}

/// A source of RLG count samples.
#[async_trait]
pub trait RlgSource: Send {
    /// Open the link and start the stream (idempotent).
    async fn connect(&mut self) -> Result<(), BoxError>;
    /// What the source is.
    async fn identify(&mut self) -> Result<Identity, BoxError>;
    /// The next sample. `Ok(None)` means the stream has ended (replay finished). Waits at most
    /// the adapter's configured receive timeout, then fails with [`ErrorKind::Timeout`](crate::device::ErrorKind::Timeout).
    async fn next_sample(&mut self) -> Result<Option<RlgSample>, BoxError>;
    /// Stream statistics so far (drops, duplicates, out-of-order frames, decode errors).
    fn stats(&self) -> counter::StreamStats;
    /// Whether samples carry a latched angle (`Latched`) or must be paired by timestamp.
    fn sync_mode(&self) -> SyncMode;
    /// Record every raw frame (with its timestamp) through `tap`, e.g. into a candump log.
    /// Sources without raw frames ignore it.
    fn set_frame_tap(&mut self, tap: can_frame::FrameTap) {
        let _ = tap;
    }
    /// Stop the stream and leave the adapter as found (an SLCAN dongle is closed with `C`);
    /// `connect` opens it again. Sources with nothing to close do nothing.
    async fn close(&mut self) -> Result<(), BoxError> {
        Ok(())
    }
}

#[async_trait]
impl<T: RlgSource + ?Sized> RlgSource for Box<T> {
    async fn connect(&mut self) -> Result<(), BoxError> {
        (**self).connect().await
    }
    async fn identify(&mut self) -> Result<Identity, BoxError> {
        (**self).identify().await
    }
    async fn next_sample(&mut self) -> Result<Option<RlgSample>, BoxError> {
        (**self).next_sample().await
    }
    fn stats(&self) -> counter::StreamStats {
        (**self).stats()
    }
    fn sync_mode(&self) -> SyncMode {
        (**self).sync_mode()
    }
    fn set_frame_tap(&mut self, tap: can_frame::FrameTap) {
        (**self).set_frame_tap(tap)
    }
    async fn close(&mut self) -> Result<(), BoxError> {
        (**self).close().await
    }
}
