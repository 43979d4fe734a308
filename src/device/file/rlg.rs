//! `[rlg]`: which adapter reads the RLG counter, its sync mode and the transport settings
//! (the frame layout is in [`super::frame`]).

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
}

impl RlgKind {
    pub fn as_str(self) -> &'static str {
        match self {
            RlgKind::Sim => "sim",
            RlgKind::Socketcan => "socketcan",
            RlgKind::Slcan => "slcan",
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
