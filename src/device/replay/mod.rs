//! Recording and replay of a session's raw streams.
//!
//! - The RLG stream is recorded as a candump `-L` log (`(1700000000.123456) can0 ID#DATA`,
//!   epoch time stamps in whole microseconds, as can-utils write it), one line per raw frame,
//!   through [`RlgSource::set_frame_tap`](crate::device::RlgSource::set_frame_tap); it is read
//!   back by a plain-text reader that works on any OS ([`read_candump`]).
//! - The turntable is recorded as a text log of every answer the acquisition used
//!   (`status …`, `capture …`, in call order, floats written in shortest round-trip form);
//!   [`ReplayTurntable`] answers the same calls with the same values in the same order.
//!
//! A replayed RLG's sample times are seconds since the log's first frame, or since a given
//! origin ([`ReplayRlg::with_time_origin_us`]: with the [`EpochAnchor`] of the recording, the
//! replayed samples are bit-identical to the live ones). Replay runs as fast as possible or at
//! the recorded timing ([`Pace`]). Device files reach both mocks with `kind = "replay"`
//! (`[rlg.replay]`, `[turntable.replay]`).
//!
//! Files: [`candump`] (the RLG log, writer and reader), [`rlg`] ([`ReplayRlg`]), [`turntable`]
//! ([`RecordingTurntable`], [`ReplayTurntable`], [`TurntableRecord`]).

pub mod candump;
pub mod rlg;
pub mod turntable;

pub use candump::{
    candump_line, candump_tap, candump_tap_anchored, parse_candump_line, read_candump,
    scan_candump_file, EpochAnchor,
};
pub use rlg::ReplayRlg;
pub use turntable::{RecordingTurntable, ReplayTurntable, TurntableRecord};

use crate::device::{DeviceError, ErrorKind};
use crate::input::InputError;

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

impl ReplayError {
    /// As user input: a log that cannot be read is reported at `key` of `device_file` (the
    /// loader adds the line), a bad line at the log's own line.
    pub fn into_input_error(self, device_file: &std::path::Path, key: &str) -> InputError {
        match self {
            ReplayError::Io { path, message } => {
                InputError::key(device_file, key, format!("cannot read {path}: {message}"))
            }
            ReplayError::Parse {
                path,
                line,
                message,
            } => InputError::at(path, line, None, message),
            other => InputError::key(device_file, key, other.to_string()),
        }
    }
}

/// Replay timing (device file `rlg.replay.pace`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Pace {
    /// Frames as fast as they are read.
    #[default]
    AsFastAsPossible,
    /// Sleep so that frames come at their recorded spacing.
    Recorded,
}
