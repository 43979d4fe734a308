//! What a procedure asks of whatever records its runs: the [`Acquirer`] trait, the
//! [`RunPlan`] it is handed and the [`RunRecording`] it returns.

use crate::device::ErrorKind;
use crate::input::InputError;
use crate::model::Direction;
use crate::stop::StopToken;
use std::path::{Path, PathBuf};

/// One run to record.
#[derive(Debug, Clone, PartialEq)]
pub struct RunPlan {
    /// 0-based over the whole procedure.
    pub index: usize,
    pub position_index: usize,
    /// Base angle of this position, degrees.
    pub base_angle_deg: f64,
    pub direction: Direction,
    pub rate_dps: f64,
    pub duration_s: f64,
    pub settle_tolerance_dps: f64,
    pub settle_time_s: f64,
    /// The encoder calibration the solves will apply (for live estimates).
    pub calibration: Option<crate::model::EncoderError>,
    /// The operator panel the run's progress is also reported to (none from the CLI).
    pub console: super::ConsoleLink,
}

impl RunPlan {
    /// Whole revolutions a run records, starting at the zero pulse: `duration_s` rounded up to
    /// whole revolutions, `ceil(duration_s · rate_dps / 360)` (≥ 1 for a validated profile).
    pub fn revolutions(&self) -> u64 {
        crate::device::acquire::revolutions_for(self.duration_s, self.rate_dps)
    }

    /// The nominal recorded time, `revolutions × 360 / rate_dps`, s.
    pub fn recorded_duration_s(&self) -> f64 {
        self.revolutions() as f64 * 360.0 / self.rate_dps
    }
}

/// What recording a run produced.
#[derive(Debug, Clone, Default)]
pub struct RunRecording {
    pub samples: u64,
    /// `"latched"` or `"timestamped"` (the weaker mode).
    pub sync_mode: String,
    /// Integrity events (gaps, duplicates, wraps), each with where it happened.
    pub integrity_notes: Vec<String>,
    /// Events the adapter saw that the session cannot show (e.g. a gap long enough to hide
    /// whole turns of the sequence number): each counts as an integrity event of the run.
    pub stream_events: Vec<String>,
    /// The inclinometer's readings before and after the run, when the bench has one.
    pub inclinometer: Option<InclinometerReadings>,
}

/// The lean read by the base's inclinometer around one run (encoder frame, arcsec).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InclinometerReadings {
    pub before: LeanSample,
    /// Null when the reading after the run failed (then `after_error` says why).
    pub after: Option<LeanSample>,
    #[serde(default)]
    pub after_error: Option<String>,
    /// |after − before|, arcsec; null without an after reading.
    pub change_arcsec: Option<f64>,
    /// The device file's `inclinometer.max_change_arcsec`.
    pub max_change_arcsec: f64,
}

/// One averaged reading of the lean, encoder frame.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LeanSample {
    /// `τ cos β`, arcsec.
    pub x_arcsec: f64,
    /// `τ sin β`, arcsec.
    pub y_arcsec: f64,
    /// Reads averaged, and the largest distance of one from their mean, arcsec.
    pub readings: u32,
    pub spread_arcsec: f64,
    pub utc: String,
}

impl From<&crate::device::TiltMeasurement> for LeanSample {
    fn from(m: &crate::device::TiltMeasurement) -> Self {
        LeanSample {
            x_arcsec: m.x_arcsec,
            y_arcsec: m.y_arcsec,
            readings: m.readings,
            spread_arcsec: m.spread_arcsec,
            utc: m.utc.clone(),
        }
    }
}

impl InclinometerReadings {
    /// The session's `[tilt]`: the mean of the readings before and after (the one before
    /// alone when there is no after), source `"inclinometer"`, dated by the one before.
    pub fn session_tilt(&self) -> crate::session::TiltMeta {
        let (x, y) = match &self.after {
            Some(a) => (
                (self.before.x_arcsec + a.x_arcsec) / 2.0,
                (self.before.y_arcsec + a.y_arcsec) / 2.0,
            ),
            None => (self.before.x_arcsec, self.before.y_arcsec),
        };
        crate::session::TiltMeta {
            x_arcsec: x,
            y_arcsec: y,
            source: crate::session::TiltSource::Inclinometer,
            measured_utc: Some(self.before.utc.clone()),
        }
    }

    /// The integrity event these readings make, if any: a change beyond the limit, or no
    /// reading after the run (the lean's stability unverified).
    pub fn event(&self) -> Option<String> {
        match (&self.after, self.change_arcsec) {
            (Some(a), Some(c)) if c > self.max_change_arcsec => Some(format!(
                "inclinometer: the lean changed by {c:.2}″ during the run ({:.2}″, {:.2}″ before; {:.2}″, {:.2}″ after), more than max_change_arcsec = {}″: the bench moved, so its tilt compensation cannot be trusted",
                self.before.x_arcsec, self.before.y_arcsec, a.x_arcsec, a.y_arcsec, self.max_change_arcsec
            )),
            (None, _) => Some(format!(
                "inclinometer: no reading after the run ({}): whether the lean held during the run is unverified",
                self.after_error.as_deref().unwrap_or("not taken")
            )),
            _ => None,
        }
    }
}

/// Why a procedure could not finish. Device problems map to exit code 3.
#[derive(Debug, thiserror::Error)]
pub enum ProcedureError {
    /// Bad input: a profile, device file, calibration or session (file, line, key).
    #[error(transparent)]
    Input(#[from] InputError),
    /// A device failed; `kind` says how (the adapter's [`ErrorKind`]), `message` what and where.
    #[error("device: {message}")]
    Device { kind: ErrorKind, message: String },
    /// Writing the recording failed (a full disk, a vanished folder): `path` is the file or
    /// folder the write failed on.
    #[error("recording to {}: {source}", path.display())]
    Recording {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The operator stopped the procedure; what was recorded is kept.
    #[error("aborted: {0}")]
    Aborted(String),
    /// A recorded session failed its integrity checks.
    #[error("data integrity: {0}")]
    Integrity(String),
    /// A session could not be solved.
    #[error("{0}")]
    Solve(#[from] crate::solve::SolveError),
    /// The runs' Allan curve could not be formed (a gyro characterization).
    #[error("{0}")]
    Allan(#[from] crate::allan::AllanError),
}

impl ProcedureError {
    /// A device error of `kind` with `message`.
    pub fn device(kind: ErrorKind, message: impl Into<String>) -> Self {
        ProcedureError::Device {
            kind,
            message: message.into(),
        }
    }
}

/// Records runs: the embedded simulator, or real devices.
pub trait Acquirer {
    /// A one-line description for the record.
    fn describe(&self) -> String;
    /// Record one run into the session directory `dir` (created; never overwritten).
    /// `stop` is the operator's stop: once requested, end the run as soon as is safe (table
    /// commanded to stop, what was recorded kept) and return [`ProcedureError::Aborted`].
    fn record_run(
        &mut self,
        plan: &RunPlan,
        dir: &Path,
        stop: &StopToken,
    ) -> Result<RunRecording, ProcedureError>;
    /// The latitude the bench is at, when it knows (a simulator does): checked against the
    /// profile.
    fn latitude_deg(&self) -> Option<f64> {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x_arcsec: f64, y_arcsec: f64) -> LeanSample {
        LeanSample {
            x_arcsec,
            y_arcsec,
            readings: 5,
            spread_arcsec: 0.0,
            utc: "2026-12-17T00:00:00Z".into(),
        }
    }

    fn readings(after: Option<LeanSample>) -> InclinometerReadings {
        let before = at(10.0, -4.0);
        InclinometerReadings {
            change_arcsec: after
                .as_ref()
                .map(|a| (a.x_arcsec - before.x_arcsec).hypot(a.y_arcsec - before.y_arcsec)),
            before,
            after,
            after_error: None,
            max_change_arcsec: 5.0,
        }
    }

    #[test]
    fn the_session_gets_the_mean_and_a_moved_or_unread_lean_is_an_event() {
        let held = readings(Some(at(13.0, 0.0)));
        assert_eq!(held.event(), None, "a 5″ change is within the limit");
        let t = held.session_tilt();
        assert_eq!((t.x_arcsec, t.y_arcsec), (11.5, -2.0));
        assert_eq!(t.source, crate::session::TiltSource::Inclinometer);
        let moved = readings(Some(at(13.0, 0.1)));
        let e = moved.event().unwrap();
        assert!(
            e.contains("changed by 5.08″") && e.contains("max_change_arcsec = 5"),
            "{e}"
        );
        let mut unread = readings(None);
        unread.after_error = Some("inclinometer: no answer within 1 s".into());
        let e = unread.event().unwrap();
        assert!(
            e.contains("no reading after the run") && e.contains("no answer"),
            "{e}"
        );
        let t = unread.session_tilt();
        assert_eq!(
            (t.x_arcsec, t.y_arcsec),
            (10.0, -4.0),
            "the reading before alone"
        );
    }
}
