//! Device layer: the turntable and the RLG behind object-safe async traits, their adapters
//! (Modbus TCP/RTU, serial ASCII, SocketCAN, SLCAN), the `sim` and `replay` mocks, and the
//! virtual hardware that serves simulated devices over real protocols.
//!
//! Conventions used throughout this module:
//! - angles in degrees (`_deg`), rates in degrees per second (`_dps`), times in seconds (`_s`);
//! - [`Direction::Cw`] makes the turntable angle *increase*, [`Direction::Ccw`] decrease;
//! - an RLG sample's `counts` is the wrap-corrected change of the up/down counter since the
//!   previous *accepted* sample (so a dropped frame loses resolution, never counts).
//!
//! Map: [`file`](mod@file) device files → [`open_devices`] picks the adapters ([`modbus`],
//! [`serial_turntable`], [`slcan`], `socketcan_rlg`, [`sim`]); [`can_frame`] + [`counter`]
//! decode RLG frames for every transport; [`pairing`] and [`acquire`] turn the streams into
//! paired samples (always stopping the table); `replay` records and plays back raw streams;
//! [`virtual_hw`] serves the sim behind real protocols; [`check`] is what `check` runs. Fault behaviour
//! is listed in [`sim`] and `devices/README.md`.

pub mod acquire;
pub mod can_frame;
pub mod check;
pub mod counter;
pub mod expect;
pub mod file;
pub mod modbus;
pub mod pairing;
#[cfg(target_os = "linux")]
pub mod replay;
pub mod serial_template;
pub mod serial_turntable;
pub mod sim;
pub mod slcan;
#[cfg(target_os = "linux")]
pub mod socketcan_rlg;
pub mod virtual_hw;

use async_trait::async_trait;
use std::fmt;

/// What kind of failure a device error is, so generic code (the acquisition loop, `check`)
/// can react without knowing the adapter (embedded-hal style).
#[non_exhaustive]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ErrorKind {
    /// No answer within the configured time.
    Timeout,
    /// The link is gone (socket closed, serial port vanished, reconnect attempts exhausted).
    Disconnected,
    /// The peer answered something that does not follow the protocol.
    Protocol,
    /// The device answered and reported a fault (Modbus exception, fault bits, stall).
    DeviceFault,
    /// The device file or the request is inconsistent with what the device supports.
    Configuration,
    /// A command was refused because it exceeds the device file's limits.
    LimitExceeded,
    /// Anything else.
    Other,
}

impl fmt::Display for ErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = match self {
            ErrorKind::Timeout => "timeout",
            ErrorKind::Disconnected => "disconnected",
            ErrorKind::Protocol => "protocol error",
            ErrorKind::DeviceFault => "device fault",
            ErrorKind::Configuration => "configuration error",
            ErrorKind::LimitExceeded => "limit exceeded",
            ErrorKind::Other => "error",
        };
        f.write_str(s)
    }
}

/// Implemented by every adapter's own error type.
pub trait DeviceError: std::error::Error + Send + Sync + 'static {
    /// The generic kind of this error.
    fn kind(&self) -> ErrorKind;
}

/// A type-erased device error, as returned through the object-safe traits.
pub type BoxError = Box<dyn DeviceError>;

impl<E: DeviceError> From<E> for BoxError {
    fn from(e: E) -> Self {
        Box::new(e)
    }
}

/// A plain device error for code that is not a protocol adapter (the acquisition loop, the
/// pairing, the mocks): a kind and a message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{kind}: {message}")]
pub struct GenericError {
    pub kind: ErrorKind,
    pub message: String,
}

impl GenericError {
    pub fn new(kind: ErrorKind, message: impl Into<String>) -> Self {
        Self {
            kind,
            message: message.into(),
        }
    }
}

impl DeviceError for GenericError {
    fn kind(&self) -> ErrorKind {
        self.kind
    }
}

pub use crate::model::Direction;

/// What a device says it is.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Identity {
    /// Adapter kind, e.g. `modbus-tcp`, `slcan`, `sim`.
    pub adapter: String,
    /// Where it is reached: address, port path, interface, or `embedded`.
    pub endpoint: String,
    /// The device's own identification (model/firmware/serial), as far as the protocol has one.
    pub description: String,
}

/// One RLG sample as delivered by an [`RlgSource`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RlgSample {
    /// Sequence number, unwrapped (monotonic over the stream; gaps mean dropped frames).
    pub seq: u64,
    /// Time of the sample in seconds since the source was connected (receive time, or the
    /// device's own timestamp where the frame carries one).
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

/// Turntable state as read back from the controller.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TurntableStatus {
    /// Measured rate, degrees per second, signed (positive = CW).
    pub rate_dps: f64,
    /// Encoder angle, degrees in [0, 360).
    pub angle_deg: f64,
    /// True once the encoder zero pulse has been seen since power-up/homing.
    pub zero_pulse_seen: bool,
    /// Controller fault bits (0 = none).
    pub faults: u16,
}

/// Rate and acceleration limits from the device file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TurntableLimits {
    pub max_rate_dps: f64,
    pub max_accel_dps2: f64,
}

impl TurntableLimits {
    /// Refuse a commanded rate beyond the limits (before anything is sent to the device).
    pub fn check_rate(&self, rate_dps: f64) -> Result<(), GenericError> {
        if !rate_dps.is_finite() || rate_dps < 0.0 {
            return Err(GenericError::new(
                ErrorKind::LimitExceeded,
                format!("commanded rate {rate_dps} deg/s is not a finite non-negative magnitude"),
            ));
        }
        if rate_dps > self.max_rate_dps {
            return Err(GenericError::new(
                ErrorKind::LimitExceeded,
                format!(
                    "commanded rate {rate_dps} deg/s exceeds max_rate_dps = {}",
                    self.max_rate_dps
                ),
            ));
        }
        Ok(())
    }

    /// Refuse an acceleration beyond the limits (before anything is sent to the device).
    pub fn check_accel(&self, accel_dps2: f64) -> Result<(), GenericError> {
        if !(accel_dps2.is_finite() && accel_dps2 > 0.0 && accel_dps2 <= self.max_accel_dps2) {
            return Err(GenericError::new(
                ErrorKind::LimitExceeded,
                format!(
                    "acceleration {accel_dps2} deg/s² is not in (0, max_accel_dps2 = {}]",
                    self.max_accel_dps2
                ),
            ));
        }
        Ok(())
    }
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

/// A rotary table with an encoder.
#[async_trait]
pub trait Turntable: Send {
    /// Open the link (idempotent).
    async fn connect(&mut self) -> Result<(), BoxError>;
    /// Read the controller's identification.
    async fn identify(&mut self) -> Result<Identity, BoxError>;
    /// Command a constant rate magnitude `rate_dps` in `direction`. Refused with
    /// [`ErrorKind::LimitExceeded`] beyond the device file's limits, before anything is sent.
    async fn command_rate(&mut self, rate_dps: f64, direction: Direction) -> Result<(), BoxError>;
    /// Command the table to stop (rate 0).
    async fn stop(&mut self) -> Result<(), BoxError>;
    /// Set the ramp acceleration used by later rate commands, deg/s². Refused with
    /// [`ErrorKind::LimitExceeded`] beyond `max_accel_dps2`, before anything is sent; adapters
    /// whose device file maps no acceleration command return [`ErrorKind::Configuration`].
    async fn set_acceleration(&mut self, accel_dps2: f64) -> Result<(), BoxError> {
        self.limits().check_accel(accel_dps2)?;
        Err(GenericError::new(
            ErrorKind::Configuration,
            "this turntable's device file maps no acceleration command",
        )
        .into())
    }
    /// Read rate, angle, zero-pulse and fault state.
    async fn status(&mut self) -> Result<TurntableStatus, BoxError>;
    /// Read encoder angles latched at RLG sample numbers `first_seq ..first_seq + count` from
    /// the controller's capture buffer (degrees). Adapters without one return
    /// [`ErrorKind::Configuration`].
    async fn read_capture(&mut self, first_seq: u64, count: usize) -> Result<Vec<f64>, BoxError> {
        let _ = (first_seq, count);
        Err(GenericError::new(
            ErrorKind::Configuration,
            "this turntable has no capture buffer configured",
        )
        .into())
    }
    /// The limits this adapter enforces.
    fn limits(&self) -> TurntableLimits;
    /// A way to stop the table that does not go through this adapter (whose link may be stuck
    /// in the acquisition), for the emergency stop of a second Ctrl-C
    /// ([`crate::stop`]). Adapters without one say why.
    fn emergency_stop(&self) -> EmergencyStopPath {
        EmergencyStopPath::Unavailable("this turntable adapter has no stop path of its own".into())
    }
}

/// What [`Turntable::emergency_stop`] offers.
pub enum EmergencyStopPath {
    /// A stop that works on its own (a fresh connection, a shared flag): `describe` names it
    /// in messages.
    Available {
        describe: String,
        stop: crate::stop::EmergencyStop,
    },
    /// None; the reason goes into the warning logged when the acquirer is built.
    Unavailable(String),
}

impl std::fmt::Debug for EmergencyStopPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EmergencyStopPath::Available { describe, .. } => f
                .debug_struct("Available")
                .field("describe", describe)
                .finish_non_exhaustive(),
            EmergencyStopPath::Unavailable(why) => f.debug_tuple("Unavailable").field(why).finish(),
        }
    }
}

/// A source of RLG count samples.
#[async_trait]
pub trait RlgSource: Send {
    /// Open the link and start the stream (idempotent).
    async fn connect(&mut self) -> Result<(), BoxError>;
    /// What the source is.
    async fn identify(&mut self) -> Result<Identity, BoxError>;
    /// The next sample. `Ok(None)` means the stream has ended (replay finished). Waits at most
    /// the adapter's configured receive timeout, then fails with [`ErrorKind::Timeout`].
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
}

#[async_trait]
impl<T: Turntable + ?Sized> Turntable for Box<T> {
    async fn connect(&mut self) -> Result<(), BoxError> {
        (**self).connect().await
    }
    async fn identify(&mut self) -> Result<Identity, BoxError> {
        (**self).identify().await
    }
    async fn command_rate(&mut self, rate_dps: f64, direction: Direction) -> Result<(), BoxError> {
        (**self).command_rate(rate_dps, direction).await
    }
    async fn stop(&mut self) -> Result<(), BoxError> {
        (**self).stop().await
    }
    async fn set_acceleration(&mut self, accel_dps2: f64) -> Result<(), BoxError> {
        (**self).set_acceleration(accel_dps2).await
    }
    async fn status(&mut self) -> Result<TurntableStatus, BoxError> {
        (**self).status().await
    }
    async fn read_capture(&mut self, first_seq: u64, count: usize) -> Result<Vec<f64>, BoxError> {
        (**self).read_capture(first_seq, count).await
    }
    fn limits(&self) -> TurntableLimits {
        (**self).limits()
    }
    fn emergency_stop(&self) -> EmergencyStopPath {
        (**self).emergency_stop()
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
}

/// The adapters a device file selects, ready to connect.
pub struct Devices {
    pub turntable: Box<dyn Turntable>,
    pub rlg: Box<dyn RlgSource>,
    /// The simulated bench, when either device is `sim`.
    pub bench: Option<sim::SimBench>,
}

impl std::fmt::Debug for Devices {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Devices").finish_non_exhaustive()
    }
}

/// Create the adapters named in a device file (nothing is opened until `connect`).
pub fn open_devices(file: &file::DeviceFile) -> Result<Devices, BoxError> {
    use file::{RlgKind, TurntableKind};
    let needs_bench = file.turntable.kind == TurntableKind::Sim || file.rlg.kind == RlgKind::Sim;
    let bench = needs_bench.then(|| sim::SimBench::new(file));
    let turntable: Box<dyn Turntable> = match file.turntable.kind {
        TurntableKind::Sim => match &bench {
            Some(b) => Box::new(sim::SimTurntable::new(b.clone())),
            None => return Err(GenericError::new(ErrorKind::Other, "no sim bench").into()),
        },
        TurntableKind::ModbusTcp | TurntableKind::ModbusRtu => {
            Box::new(modbus::ModbusTurntable::from_config(&file.turntable)?)
        }
        TurntableKind::Serial => Box::new(serial_turntable::SerialTurntable::from_config(
            &file.turntable,
        )?),
    };
    let rlg: Box<dyn RlgSource> = match file.rlg.kind {
        RlgKind::Sim => match &bench {
            Some(b) => Box::new(sim::SimRlg::new(
                b.clone(),
                file.rlg
                    .frame
                    .clone()
                    .unwrap_or_else(file::FrameLayout::default_virtual),
                file.rlg.sync,
            )),
            None => return Err(GenericError::new(ErrorKind::Other, "no sim bench").into()),
        },
        RlgKind::Slcan => Box::new(slcan::SlcanRlg::from_config(&file.rlg)?),
        #[cfg(target_os = "linux")]
        RlgKind::Socketcan => Box::new(socketcan_rlg::SocketcanRlg::from_config(&file.rlg)?),
        #[cfg(not(target_os = "linux"))]
        RlgKind::Socketcan => {
            return Err(
                GenericError::new(ErrorKind::Configuration, "SocketCAN is Linux-only").into(),
            )
        }
    };
    Ok(Devices {
        turntable,
        rlg,
        bench,
    })
}

/// Normalise an angle to [0, 360) degrees (the core's [`crate::model::wrap_deg_0_360`]).
pub use crate::model::wrap_deg_0_360 as wrap_deg;
