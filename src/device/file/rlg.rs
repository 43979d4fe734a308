//! `[rlg]`: which adapter reads the RLG counter, its sync mode and the transport settings
//! (the frame layout is in [`super::frame`]), or the candump log a `replay` RLG plays back.

use super::frame::FrameLayout;
use super::turntable::default_baud;
use crate::device::SyncMode;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum RlgKind {
    Sim,
    Socketcan,
    Slcan,
    /// Plays back a candump `-L` log (`[rlg.replay]`).
    Replay,
}

impl RlgKind {
    pub fn as_str(self) -> &'static str {
        match self {
            RlgKind::Sim => "sim",
            RlgKind::Socketcan => "socketcan",
            RlgKind::Slcan => "slcan",
            RlgKind::Replay => "replay",
        }
    }
}

fn default_sample_rate_hz() -> f64 {
    1000.0
}
fn default_receive_timeout_s() -> f64 {
    0.5
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RlgConfig {
    pub kind: RlgKind,
    pub sync: SyncMode,
    /// Nominal RLG sample rate, Hz.
    #[serde(default = "default_sample_rate_hz")]
    pub sample_rate_hz: f64,
    /// `next_sample` fails with `Timeout` after this long without a frame, s.
    #[serde(default = "default_receive_timeout_s")]
    pub receive_timeout_s: f64,
    /// CAN frame layout (required for `socketcan` and `slcan`; `sim` uses it to encode its
    /// frames when given, else [`FrameLayout::default_virtual`]).
    pub frame: Option<FrameLayout>,
    pub slcan: Option<SlcanConfig>,
    pub socketcan: Option<SocketcanConfig>,
    /// `replay` kind: the candump log to play back.
    pub replay: Option<ReplayRlgConfig>,
}

/// `[rlg.replay]`: a candump `-L` log (`(1700000000.123456) can0 101#…` lines, as `candump -L`
/// and a recording's `rlg.candump.log` write them) played back as the RLG. Frames of every
/// interface in the log are read; `[rlg.frame]` picks the RLG's by `can_id`. Sample times are
/// seconds since the log's first frame.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayRlgConfig {
    /// The log; a relative path is relative to the device file's directory.
    pub path: std::path::PathBuf,
    /// `"as-fast-as-possible"` (default) or `"recorded"` (frames at their logged spacing).
    #[serde(default)]
    pub pace: crate::device::replay::Pace,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SlcanConfig {
    pub path: String,
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// Lawicel `S` bit-rate code: 0=10k … 6=500k, 8=1M.
    #[serde(default = "default_bitrate_code")]
    pub bitrate_code: u8,
}

fn default_bitrate_code() -> u8 {
    6
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SocketcanConfig {
    pub interface: String,
}
