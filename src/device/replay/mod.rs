//! Recording and replay of a session's raw streams.
//!
//! - The RLG stream is recorded as a candump `-L` log (`(t.tttttt) iface ID#DATA`), one line
//!   per raw frame, through [`RlgSource::set_frame_tap`](crate::device::RlgSource::set_frame_tap); it is read back with socketcan's
//!   `dump::Reader`. Timestamps are whole microseconds on both sides, so the replayed samples
//!   are bit-identical to the live ones.
//! - The turntable is recorded as a text log of every answer the acquisition used
//!   (`status …`, `capture …`, in call order, floats written in shortest round-trip form);
//!   [`ReplayTurntable`] answers the same calls with the same values in the same order.
//!
//! Replay runs as fast as possible or at the recorded timing ([`Pace`]).
//!
//! Files: [`candump`] (the RLG log, writer and reader), [`rlg`] ([`ReplayRlg`]), [`turntable`]
//! ([`RecordingTurntable`], [`ReplayTurntable`], [`TurntableRecord`]). Only the candump
//! *reader* needs the socketcan crate and so is Linux only; recording works everywhere.

pub mod candump;
pub mod rlg;
pub mod turntable;

#[cfg(target_os = "linux")]
pub use candump::read_candump;
pub use candump::{candump_line, candump_tap};
pub use rlg::ReplayRlg;
pub use turntable::{RecordingTurntable, ReplayTurntable, TurntableRecord};

use crate::device::{DeviceError, ErrorKind};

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
