//! The two-axis inclinometer on the turntable's base behind the [`Inclinometer`] trait: read
//! before and after every run for the lean of the table axis, which the solver compensates
//! (the session's `[tilt]`). Adapters: `modbus.rs` (Modbus TCP/RTU register map), `serial.rs`
//! (ASCII query/response), `sim.rs` (the simulated bench's lean).
//!
//! Conventions (see `device::file::inclinometer`): a reading is `(x, y)` arcsec in the
//! inclinometer's own axes; [`Mounting::to_encoder_frame`] turns it by the mounting into the
//! session's frame (`x = τ cos β`, `y = τ sin β`, β the encoder angle the axis leans towards,
//! α sense). [`measure`] averages `readings` reads into one [`TiltMeasurement`].

pub mod modbus;
pub mod serial;
pub mod sim;

use crate::device::file::{InclinometerConfig, YAxis};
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

/// How an inclinometer is mounted on the base.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mounting {
    /// Encoder angle its `+x` axis points towards, deg (α sense).
    pub x_axis_toward_encoder_deg: f64,
    /// Where its `+y` axis lies from `+x`.
    pub y_axis: YAxis,
}

impl Mounting {
    pub fn of(cfg: &InclinometerConfig) -> Mounting {
        Mounting {
            x_axis_toward_encoder_deg: cfg.x_axis_toward_encoder_deg,
            y_axis: cfg.y_axis,
        }
    }

    /// +1 when `+y` lies in the α sense from `+x`, −1 against it.
    fn y_sign(self) -> f64 {
        match self.y_axis {
            YAxis::Alpha => 1.0,
            YAxis::AgainstAlpha => -1.0,
        }
    }

    /// A reading in the inclinometer's axes turned into the encoder frame: `(x, y)` arcsec,
    /// `x = τ cos β`, `y = τ sin β`.
    pub fn to_encoder_frame(self, r: LeanReading) -> (f64, f64) {
        let (s, c) = self.x_axis_toward_encoder_deg.to_radians().sin_cos();
        let y = self.y_sign() * r.y_arcsec;
        (r.x_arcsec * c - y * s, r.x_arcsec * s + y * c)
    }

    /// The inverse of [`Mounting::to_encoder_frame`]: what an inclinometer so mounted reads for
    /// a lean `(x, y)` arcsec in the encoder frame (the simulated and virtual inclinometers).
    pub fn reading_of(self, x_arcsec: f64, y_arcsec: f64) -> LeanReading {
        let (s, c) = self.x_axis_toward_encoder_deg.to_radians().sin_cos();
        LeanReading {
            x_arcsec: x_arcsec * c + y_arcsec * s,
            y_arcsec: self.y_sign() * (-x_arcsec * s + y_arcsec * c),
        }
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

/// Take `cfg.readings` reads, 50 ms apart (a sensor updates at 10–100 Hz), and average them
/// into the encoder frame. A read that fails is tried once more (the adapter has dropped its
/// link, so the retry reopens it: a gateway may have closed a link idle through a run); a
/// second failure fails the measurement. A non-finite value is a garbled answer; a lean beyond
/// [`crate::session::MAX_TILT_ARCSEC`] (a mis-scaled register, a bench not levelled) is
/// refused, as a session would refuse it.
pub async fn measure(
    dev: &mut dyn Inclinometer,
    cfg: &InclinometerConfig,
) -> Result<TiltMeasurement, BoxError> {
    let utc = crate::time::utc_now();
    let n = cfg.readings.max(1);
    let mut reads = Vec::with_capacity(n as usize);
    let mounting = Mounting::of(cfg);
    for i in 0..n {
        if i > 0 {
            tokio::time::sleep(std::time::Duration::from_millis(50)).await;
        }
        let r = match dev.read().await {
            Ok(r) => r,
            Err(e) => {
                tracing::debug!("inclinometer: {e}; trying once more");
                dev.read().await?
            }
        };
        if !(r.x_arcsec.is_finite() && r.y_arcsec.is_finite()) {
            return Err(Box::new(InclinometerError::Garbled {
                what: "reading the lean".into(),
                message: format!("non-finite reading ({}, {})", r.x_arcsec, r.y_arcsec),
            }));
        }
        reads.push(mounting.to_encoder_frame(r));
    }
    let k = reads.len() as f64;
    let x = reads.iter().map(|r| r.0).sum::<f64>() / k;
    let y = reads.iter().map(|r| r.1).sum::<f64>() / k;
    let spread = reads
        .iter()
        .map(|r| (r.0 - x).hypot(r.1 - y))
        .fold(0.0, f64::max);
    let lean = x.hypot(y);
    if lean > crate::session::MAX_TILT_ARCSEC {
        return Err(Box::new(InclinometerError::Refused {
            what: "reading the lean".into(),
            message: format!(
                "it reads {lean:.0}″, more than the {:.0}″ a session accepts: level the bench first, or check the registers' scale",
                crate::session::MAX_TILT_ARCSEC
            ),
        }));
    }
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
        let m = |deg, y_axis| Mounting {
            x_axis_toward_encoder_deg: deg,
            y_axis,
        };
        let along = |x_arcsec, y_arcsec| LeanReading { x_arcsec, y_arcsec };
        // Mounted with +x towards encoder 90°: a lean read along +x leans towards β = 90°.
        let (x, y) = m(90.0, YAxis::Alpha).to_encoder_frame(along(60.0, 0.0));
        assert!(x.abs() < 1e-12 && (y - 60.0).abs() < 1e-12, "{x} {y}");
        // +y 90° further in the α sense: towards β = 180°.
        let (x, y) = m(90.0, YAxis::Alpha).to_encoder_frame(along(0.0, 60.0));
        assert!((x + 60.0).abs() < 1e-12 && y.abs() < 1e-12, "{x} {y}");
        // +y against the α sense: towards β = 0°.
        let (x, y) = m(90.0, YAxis::AgainstAlpha).to_encoder_frame(along(0.0, 60.0));
        assert!((x - 60.0).abs() < 1e-12 && y.abs() < 1e-12, "{x} {y}");
        for deg in [-300.0, 0.0, 37.0, 181.0] {
            for y_axis in [YAxis::Alpha, YAxis::AgainstAlpha] {
                let r = m(deg, y_axis).reading_of(12.0, -7.0);
                let (x, y) = m(deg, y_axis).to_encoder_frame(r);
                assert!((x - 12.0).abs() < 1e-12 && (y + 7.0).abs() < 1e-12, "{deg}");
            }
        }
    }
}
