//! The two-axis inclinometer on the turntable's base behind the [`Inclinometer`] trait: read
//! before and after every run for the lean of the table axis, which the solver compensates
//! (the session's `[tilt]`). Adapters: `modbus.rs` (Modbus TCP/RTU register map), `serial.rs`
//! (ASCII query/response), `sim.rs` (the simulated bench's lean).
//!
//! Conventions (see `device::file::inclinometer`): a reading is `(x, y)` arcsec in the
//! inclinometer's own axes; [`to_encoder_frame`] turns it by the mounting angle into the
//! session's frame (`x = τ cos β`, `y = τ sin β`, β the encoder angle the axis leans towards,
//! α sense). [`measure`] averages `readings` reads into one [`TiltMeasurement`].

pub mod modbus;
pub mod serial;
pub mod sim;

use crate::device::file::InclinometerConfig;
use crate::device::{BoxError, DeviceError, ErrorKind, Identity};
use async_trait::async_trait;

/// One reading, arcsec, in the inclinometer's own axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeanReading {
    pub x_arcsec: f64,
    pub y_arcsec: f64,
}

/// A two-axis inclinometer.
#[async_trait]
pub trait Inclinometer: Send {
    /// One reading (opening the link on first use).
    async fn read(&mut self) -> Result<LeanReading, BoxError>;
    /// What it is and where it is reached.
    fn identity(&self) -> Identity;
}

/// An inclinometer adapter's errors; the doc comment of each variant is its message.
#[derive(Debug, thiserror::Error)]
pub enum InclinometerError {
    /// No answer within the request timeout.
    #[error("inclinometer: no answer within {after_s} s {what}")]
    Timeout { what: String, after_s: f64 },
    /// The link could not be opened, or was lost.
    #[error("inclinometer: cannot reach {endpoint}: {message}")]
    Unreachable { endpoint: String, message: String },
    /// The device answered with an error (a Modbus exception, an error line).
    #[error("inclinometer: the device refused {what}: {message}")]
    Refused { what: String, message: String },
    /// The answer does not follow the protocol or holds no number.
    #[error("inclinometer: garbled answer {what}: {message}")]
    Garbled { what: String, message: String },
    /// The device file and the adapter disagree.
    #[error("inclinometer: configuration: {0}")]
    Config(String),
}

impl DeviceError for InclinometerError {
    fn kind(&self) -> ErrorKind {
        match self {
            InclinometerError::Timeout { .. } => ErrorKind::Timeout,
            InclinometerError::Unreachable { .. } => ErrorKind::Disconnected,
            InclinometerError::Refused { .. } => ErrorKind::DeviceFault,
            InclinometerError::Garbled { .. } => ErrorKind::Protocol,
            InclinometerError::Config(_) => ErrorKind::Configuration,
        }
    }
}

/// A reading in the inclinometer's axes turned into the encoder frame: its `+x` axis points
/// towards encoder angle `x_axis_toward_encoder_deg`, `+y` 90° further in the α sense.
/// Returns `(x, y)` arcsec, `x = τ cos β`, `y = τ sin β`.
pub fn to_encoder_frame(r: LeanReading, x_axis_toward_encoder_deg: f64) -> (f64, f64) {
    let (s, c) = x_axis_toward_encoder_deg.to_radians().sin_cos();
    (
        r.x_arcsec * c - r.y_arcsec * s,
        r.x_arcsec * s + r.y_arcsec * c,
    )
}

/// The inverse of [`to_encoder_frame`]: what an inclinometer so mounted reads for a lean
/// `(x, y)` arcsec in the encoder frame (the simulated and virtual inclinometers).
pub fn from_encoder_frame(
    x_arcsec: f64,
    y_arcsec: f64,
    x_axis_toward_encoder_deg: f64,
) -> LeanReading {
    let (s, c) = x_axis_toward_encoder_deg.to_radians().sin_cos();
    LeanReading {
        x_arcsec: x_arcsec * c + y_arcsec * s,
        y_arcsec: -x_arcsec * s + y_arcsec * c,
    }
}

/// One measurement of the lean: `readings` reads averaged, in the encoder frame.
#[derive(Debug, Clone, PartialEq)]
pub struct TiltMeasurement {
    /// `τ cos β`, arcsec (encoder frame).
    pub x_arcsec: f64,
    /// `τ sin β`, arcsec (encoder frame).
    pub y_arcsec: f64,
    /// Reads averaged.
    pub readings: u32,
    /// Largest distance of one read from their mean, arcsec (how steady the bench was).
    pub spread_arcsec: f64,
    /// When the first read was taken, UTC RFC 3339.
    pub utc: String,
}

impl TiltMeasurement {
    /// Magnitude of the change from `earlier` to this one, arcsec.
    pub fn change_from(&self, earlier: &TiltMeasurement) -> f64 {
        (self.x_arcsec - earlier.x_arcsec).hypot(self.y_arcsec - earlier.y_arcsec)
    }
}

/// Take `cfg.readings` reads and average them into the encoder frame. A read that fails fails
/// the measurement (the error names the read); a non-finite value is a garbled answer.
pub async fn measure(
    dev: &mut dyn Inclinometer,
    cfg: &InclinometerConfig,
) -> Result<TiltMeasurement, BoxError> {
    let utc = crate::time::utc_now();
    let n = cfg.readings.max(1);
    let mut reads = Vec::with_capacity(n as usize);
    for _ in 0..n {
        let r = dev.read().await?;
        if !(r.x_arcsec.is_finite() && r.y_arcsec.is_finite()) {
            return Err(Box::new(InclinometerError::Garbled {
                what: "reading the lean".into(),
                message: format!("non-finite reading ({}, {})", r.x_arcsec, r.y_arcsec),
            }));
        }
        reads.push(to_encoder_frame(r, cfg.x_axis_toward_encoder_deg));
    }
    let k = reads.len() as f64;
    let x = reads.iter().map(|r| r.0).sum::<f64>() / k;
    let y = reads.iter().map(|r| r.1).sum::<f64>() / k;
    let spread = reads
        .iter()
        .map(|r| (r.0 - x).hypot(r.1 - y))
        .fold(0.0, f64::max);
    Ok(TiltMeasurement {
        x_arcsec: x,
        y_arcsec: y,
        readings: n,
        spread_arcsec: spread,
        utc,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mounting_turns_readings_into_the_encoder_frame_and_back() {
        // Mounted with +x towards encoder 90°: a lean read along +x leans towards β = 90°.
        let (x, y) = to_encoder_frame(
            LeanReading {
                x_arcsec: 60.0,
                y_arcsec: 0.0,
            },
            90.0,
        );
        assert!(x.abs() < 1e-12 && (y - 60.0).abs() < 1e-12, "{x} {y}");
        // +y is 90° further in the α sense: towards β = 180°.
        let (x, y) = to_encoder_frame(
            LeanReading {
                x_arcsec: 0.0,
                y_arcsec: 60.0,
            },
            90.0,
        );
        assert!((x + 60.0).abs() < 1e-12 && y.abs() < 1e-12, "{x} {y}");
        for m in [-300.0, 0.0, 37.0, 181.0] {
            let r = from_encoder_frame(12.0, -7.0, m);
            let (x, y) = to_encoder_frame(r, m);
            assert!((x - 12.0).abs() < 1e-12 && (y + 7.0).abs() < 1e-12, "{m}");
        }
    }
}
