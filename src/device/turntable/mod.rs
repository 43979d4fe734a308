//! The turntable family: the [`Turntable`] trait every table adapter implements, and the
//! adapters — Modbus TCP/RTU ([`modbus`], register codec in `modbus_map`, the out-of-band
//! emergency-stop writes in `modbus_stop`) and serial ASCII ([`serial`], its templates in
//! `serial_template`). The virtual servers mirroring them are in `device::virtual_hw`.
//!
//! Conventions: degrees (`_deg`), degrees per second (`_dps`, signed: positive = CW),
//! deg/s² (`_dps2`).

pub mod modbus;
pub(crate) mod modbus_map;
pub(crate) mod modbus_stop;
pub mod serial;
pub(crate) mod serial_template;

use super::{BoxError, Direction, ErrorKind, GenericError, Identity};
use async_trait::async_trait;
use std::fmt;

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

use crate::input::fmt_num;

impl TurntableLimits {
    /// Refuse a commanded rate beyond the limits (before anything is sent to the device).
    pub fn check_rate(&self, rate_dps: f64) -> Result<(), GenericError> {
        if !rate_dps.is_finite() || rate_dps < 0.0 {
            return Err(GenericError::new(
                ErrorKind::LimitExceeded,
                format!(
                    "commanded rate {} deg/s is not a finite non-negative magnitude",
                    fmt_num(rate_dps)
                ),
            ));
        }
        if rate_dps > self.max_rate_dps {
            return Err(GenericError::new(
                ErrorKind::LimitExceeded,
                format!(
                    "commanded rate {} deg/s exceeds max_rate_dps = {}",
                    fmt_num(rate_dps),
                    fmt_num(self.max_rate_dps)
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
                    "acceleration {} deg/s² is not in (0, max_accel_dps2 = {}]",
                    fmt_num(accel_dps2),
                    fmt_num(self.max_accel_dps2)
                ),
            ));
        }
        Ok(())
    }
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
