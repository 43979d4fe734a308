//! The JSON test record, in the spirit of OpenHTF's: who, what, with which devices and
//! profile, phases with start and end, every measurement with value, unit, limits and outcome,
//! and the overall outcome.

use super::profile::{Limit, Profile};
use super::{RunContext, RunPlan, RunRecording};
use crate::input::InputError;
use crate::model::EncoderError;
use crate::solve::Solution;
use crate::time::utc_now;
use serde::Serialize;
use std::path::Path;

/// Outcome of a measurement, a phase or the whole procedure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "UPPERCASE")]
pub enum Outcome {
    Pass,
    /// Within the limit but outside the marginal band: passes, flagged.
    Marginal,
    Fail,
    Aborted,
    Error,
    /// Recorded for information, no limit.
    Info,
}

impl std::fmt::Display for Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Outcome::Pass => "PASS",
            Outcome::Marginal => "MARGINAL",
            Outcome::Fail => "FAIL",
            Outcome::Aborted => "ABORTED",
            Outcome::Error => "ERROR",
            Outcome::Info => "INFO",
        })
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct Measurement {
    pub name: String,
    pub value: f64,
    pub unit: String,
    /// Applies to |value|.
    pub limit: Option<Limit>,
    pub outcome: Outcome,
}

impl Measurement {
    pub fn judged(name: String, value: f64, unit: &str, limit: &Limit) -> Self {
        Measurement {
            name,
            value,
            unit: unit.into(),
            limit: Some(*limit),
            outcome: super::judge(value, limit),
        }
    }

    pub fn info(name: String, value: f64, unit: &str) -> Self {
        Measurement {
            name,
            value,
            unit: unit.into(),
            limit: None,
            outcome: Outcome::Info,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct Phase {
    pub name: String,
    pub start_utc: String,
    pub end_utc: Option<String>,
    pub outcome: Outcome,
    pub measurements: Vec<Measurement>,
}

impl Phase {
    pub fn start(name: String) -> Self {
        Phase {
            name,
            start_utc: utc_now(),
            end_utc: None,
            outcome: Outcome::Pass,
            measurements: Vec::new(),
        }
    }

    pub fn finish(&mut self) {
        self.end_utc = Some(utc_now());
        self.outcome = worst(self.measurements.iter().map(|m| m.outcome));
    }
}

/// The worst of several outcomes (FAIL beats MARGINAL beats PASS; INFO counts as PASS).
pub fn worst(outcomes: impl Iterator<Item = Outcome>) -> Outcome {
    let rank = |o: Outcome| match o {
        Outcome::Pass | Outcome::Info => 0,
        Outcome::Marginal => 1,
        Outcome::Fail => 2,
        Outcome::Aborted => 3,
        Outcome::Error => 4,
    };
    outcomes.fold(Outcome::Pass, |a, b| if rank(b) > rank(a) { b } else { a })
}

/// One recorded run.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    pub session: String,
    pub direction: String,
    pub base_angle_deg: f64,
    pub samples: u64,
    /// Whole revolutions recorded from the zero pulse (the profile's duration rounded up).
    pub revolutions: u64,
    /// Their nominal time, `revolutions × 360 / rate`, s.
    pub recorded_duration_s: f64,
    pub sync_mode: String,
    pub azimuth_deg: f64,
    pub azimuth_sigma_arcsec: f64,
    pub expected_azimuth_deg: Option<f64>,
    pub error_arcsec: Option<f64>,
    pub earth_amplitude_ratio: f64,
    pub gyro_bias_deg_per_h: Option<f64>,
    pub complete: bool,
    pub integrity_notes: Vec<String>,
    pub warnings: Vec<String>,
    /// Unexplained gyro angle as encoder-equivalent error (arcsec) against table angle
    /// (degrees, bin centres).
    pub residual_profile: Vec<(f64, f64)>,
}

impl RunSummary {
    /// A run that was recorded but not solved (its data failed the integrity policy).
    pub fn unsolved(plan: &RunPlan, dir: &Path, rec: &RunRecording) -> Self {
        RunSummary {
            session: dir.display().to_string(),
            direction: plan.direction.as_str().into(),
            base_angle_deg: plan.base_angle_deg,
            samples: rec.samples,
            revolutions: plan.revolutions(),
            recorded_duration_s: plan.recorded_duration_s(),
            sync_mode: rec.sync_mode.clone(),
            azimuth_deg: f64::NAN,
            azimuth_sigma_arcsec: f64::NAN,
            expected_azimuth_deg: None,
            error_arcsec: None,
            earth_amplitude_ratio: f64::NAN,
            gyro_bias_deg_per_h: None,
            complete: false,
            integrity_notes: rec.integrity_notes.clone(),
            warnings: vec!["not solved: the run failed the integrity policy".into()],
            residual_profile: Vec::new(),
        }
    }

    pub fn new(
        plan: &RunPlan,
        dir: &Path,
        sol: &Solution,
        expected: Option<f64>,
        rec: &RunRecording,
    ) -> Self {
        RunSummary {
            session: dir.display().to_string(),
            direction: plan.direction.as_str().into(),
            base_angle_deg: plan.base_angle_deg,
            samples: rec.samples,
            revolutions: plan.revolutions(),
            recorded_duration_s: plan.recorded_duration_s(),
            sync_mode: rec.sync_mode.clone(),
            azimuth_deg: sol.azimuth_deg,
            azimuth_sigma_arcsec: sol.azimuth_sigma_arcsec,
            expected_azimuth_deg: expected.map(crate::model::wrap_deg_0_360),
            error_arcsec: expected
                .map(|e| crate::model::wrap_deg_pm180(sol.azimuth_deg - e) * 3600.0),
            earth_amplitude_ratio: sol.earth_amplitude_ratio,
            gyro_bias_deg_per_h: sol.sessions.first().and_then(|s| s.gyro_bias_deg_per_h),
            complete: sol.complete(),
            integrity_notes: rec.integrity_notes.clone(),
            warnings: sol.warnings.clone(),
            residual_profile: sol
                .sessions
                .first()
                .map(|s| s.residual_profile.clone())
                .unwrap_or_default(),
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct TestRecord {
    pub station: String,
    pub dut_serial: Option<String>,
    pub operator: Option<String>,
    pub devices: String,
    pub profile: String,
    pub profile_name: String,
    pub software_version: String,
    pub start_utc: String,
    pub end_utc: Option<String>,
    /// `"PASS"`, `"FAIL"`, `"ABORTED"` or `"ERROR"` (a MARGINAL measurement still passes).
    pub outcome: Outcome,
    pub phases: Vec<Phase>,
    pub runs: Vec<RunSummary>,
    pub reference_azimuth_deg: Option<f64>,
    pub calibration_file: Option<String>,
    pub calibration: Option<EncoderError>,
    /// Why the procedure ended early (ABORTED or ERROR).
    pub error: Option<String>,
}

impl TestRecord {
    pub fn new(profile: &Profile, ctx: &RunContext, devices: String) -> Self {
        TestRecord {
            station: ctx
                .station
                .clone()
                .unwrap_or_else(|| std::env::var("HOSTNAME").unwrap_or_else(|_| "unknown".into())),
            dut_serial: ctx.dut_serial.clone(),
            operator: ctx.operator.clone(),
            devices,
            profile: ctx.profile_path.display().to_string(),
            profile_name: profile.procedure.name.clone(),
            software_version: env!("CARGO_PKG_VERSION").into(),
            start_utc: utc_now(),
            end_utc: None,
            outcome: Outcome::Pass,
            phases: Vec::new(),
            runs: Vec::new(),
            reference_azimuth_deg: profile.site.reference_azimuth_deg,
            calibration_file: None,
            calibration: None,
            error: None,
        }
    }

    /// Close the record: the overall outcome is the worst phase outcome, MARGINAL counting as
    /// PASS.
    pub fn finish(&mut self) {
        self.end_utc = Some(utc_now());
        self.outcome = match worst(self.phases.iter().map(|p| p.outcome)) {
            Outcome::Marginal | Outcome::Info => Outcome::Pass,
            o => o,
        };
    }

    pub fn write(&self, path: &Path) -> Result<(), InputError> {
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| InputError::file(path, format!("cannot encode: {e}")))?;
        std::fs::write(path, text).map_err(|e| InputError::file(path, format!("cannot write: {e}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worst_outcome() {
        use Outcome::*;
        assert_eq!(worst([Pass, Marginal, Info].into_iter()), Marginal);
        assert_eq!(worst([Pass, Fail, Marginal].into_iter()), Fail);
        assert_eq!(worst(std::iter::empty()), Pass);
    }
}
