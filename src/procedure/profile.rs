//! Procedure profiles (`profiles/*.toml`): what a technician runs. User input: unknown keys are
//! errors, units are in the key names, and impossible limits are refused with file and key.

use crate::input::{check_latitude, check_range, read_toml_checked, InputError};
use crate::session::{check_tilt, TiltMeta, TiltSource};
use crate::simulate::Direction;
use crate::solve::Method;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A whole profile.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Profile {
    pub procedure: ProcedureSection,
    pub site: SiteSection,
    pub runs: RunsSection,
    #[serde(default)]
    pub positions: Option<PositionsSection>,
    #[serde(default)]
    pub limits: LimitsSection,
    #[serde(default)]
    pub calibration: Option<CalibrationSection>,
    /// What to do about timestamp jumps and angle/count mismatches (default: mark, ≤ 10).
    #[serde(default)]
    pub integrity: Option<super::integrity::IntegrityPolicy>,
    /// The table axis' lean measured with a level: written into every run's session (source
    /// "level") unless the run measured its own (an inclinometer, the simulator's truth).
    #[serde(default)]
    pub tilt: Option<TiltSection>,
}

/// `[tilt]`: the lean of the table axis as a level measured it at base angle 0, in the
/// session's convention (towards the encoder zero, towards encoder 90° in the α sense). The
/// lean is the floor's: a run at another base angle gets it turned with the base
/// ([`TiltMeta::turned_with_base`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TiltSection {
    pub x_arcsec: f64,
    pub y_arcsec: f64,
    /// When it was measured (a date, or UTC RFC 3339): a level reading goes stale.
    pub measured_utc: String,
}

impl TiltSection {
    /// The session's `[tilt]`.
    pub fn session_meta(&self) -> TiltMeta {
        TiltMeta {
            x_arcsec: self.x_arcsec,
            y_arcsec: self.y_arcsec,
            source: TiltSource::Level,
            measured_utc: Some(self.measured_utc.clone()),
        }
    }
}

/// What kind of procedure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ProcedureKind {
    /// North-finding acceptance against a reference azimuth.
    Acceptance,
    /// Turntable encoder calibration: writes a calibration file.
    TurntableCalibration,
    /// RLG characterization: the Allan deviation of its runs pooled, the noise terms fitted,
    /// a DUT characterization file (`dut.toml`) written.
    GyroCharacterization,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcedureSection {
    pub name: String,
    pub kind: ProcedureKind,
    /// Estimator for each run.
    #[serde(default = "default_method")]
    pub method: Method,
    /// Encoder calibration to compensate in every solve, relative to the profile's directory.
    #[serde(default)]
    pub calibration_file: Option<PathBuf>,
    /// DUT characterization file (`dut.toml`), relative to the profile's directory: its ARW
    /// replaces the estimate in every solve (noise source "characterized").
    #[serde(default)]
    pub dut_file: Option<PathBuf>,
}

fn default_method() -> Method {
    Method::Gls
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SiteSection {
    /// Latitude of the bench, degrees.
    pub latitude_deg: f64,
    /// Surveyed azimuth of the turntable zero reference at base angle 0, degrees. Required for
    /// acceptance.
    #[serde(default)]
    pub reference_azimuth_deg: Option<f64>,
}

/// How runs alternate direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DirectionScheme {
    Cw,
    Ccw,
    /// cw, ccw, cw, …
    Alternate,
}

impl DirectionScheme {
    pub fn direction(self, run_index: usize) -> Direction {
        match self {
            DirectionScheme::Cw => Direction::Cw,
            DirectionScheme::Ccw => Direction::Ccw,
            DirectionScheme::Alternate if run_index.is_multiple_of(2) => Direction::Cw,
            DirectionScheme::Alternate => Direction::Ccw,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunsSection {
    /// Runs per position.
    pub count: usize,
    /// Recorded time per run, s, rounded up to whole revolutions: each run records
    /// `ceil(duration_s · rate_dps / 360)` revolutions starting at the zero pulse.
    pub duration_s: f64,
    /// Table rate magnitude, °/s.
    pub rate_dps: f64,
    pub directions: DirectionScheme,
    /// The rate counts as reached within this, °/s.
    #[serde(default = "default_tol")]
    pub settle_tolerance_dps: f64,
    /// …for this long before recording starts, s.
    #[serde(default = "default_settle")]
    pub settle_time_s: f64,
    /// With both directions, also solve consecutive CW + CCW pairs jointly (self-calibrating).
    #[serde(default)]
    pub joint_bidirectional: bool,
}

fn default_tol() -> f64 {
    0.05
}
fn default_settle() -> f64 {
    1.0
}

/// Multi-position acceptance: the base is turned between groups of runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PositionsSection {
    /// Base angles, degrees, in the α sense (the expected azimuth is reference + base angle).
    pub base_angles_deg: Vec<f64>,
    /// Operator prompt; `{angle}` is replaced by the base angle.
    #[serde(default = "default_prompt")]
    pub prompt: String,
}

fn default_prompt() -> String {
    "turn the base to {angle}°, then press Enter".into()
}

/// A limit with a marginal band: |value| ≤ marginal passes; marginal < |value| ≤ max passes
/// marked MARGINAL; beyond max fails.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limit {
    pub max: f64,
    #[serde(default)]
    pub marginal: Option<f64>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitsSection {
    /// |mean azimuth − reference|, arcsec.
    #[serde(default)]
    pub azimuth_error_arcsec: Option<Limit>,
    /// Standard deviation of the run azimuths, arcsec.
    #[serde(default)]
    pub azimuth_std_arcsec: Option<Limit>,
    /// |fitted / expected Earth-rate amplitude − 1|, per run.
    #[serde(default)]
    pub earth_amplitude_ratio_error: Option<Limit>,
    /// Calibration: 1σ of the first-harmonic coefficients, arcsec.
    #[serde(default)]
    pub first_harmonic_sigma_arcsec: Option<Limit>,
    /// Gyro characterization: the fitted angle random walk N, °/√h.
    #[serde(default)]
    pub arw_deg_per_sqrt_h: Option<Limit>,
    /// Gyro characterization: the fitted bias instability B, °/h.
    #[serde(default)]
    pub bias_instability_deg_per_h: Option<Limit>,
    /// With a `dut_file`: |ARW estimated from the run alone / the DUT file's N − 1|, per run
    /// (the gyro still the one characterized).
    #[serde(default)]
    pub arw_vs_dut_ratio_error: Option<Limit>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationSection {
    /// Harmonics 1..=K to estimate.
    pub harmonics: usize,
    /// Turntable id written into the calibration file.
    #[serde(default)]
    pub turntable_id: Option<String>,
}

impl Profile {
    /// Read and validate a profile.
    pub fn read(path: &Path) -> Result<Self, InputError> {
        read_toml_checked(path, |p: &Profile| p.validate(path))
    }

    fn validate(&self, path: &Path) -> Result<(), InputError> {
        check_latitude(path, "site.latitude_deg", self.site.latitude_deg)?;
        let r = &self.runs;
        check_range(path, "runs.count", r.count as f64, 1.0, 1000.0, "runs")?;
        check_range(
            path,
            "runs.duration_s",
            r.duration_s,
            1.0,
            7.0 * 86400.0,
            "s",
        )?;
        check_range(path, "runs.rate_dps", r.rate_dps, 0.1, 360.0, "deg/s")?;
        check_range(
            path,
            "runs.settle_tolerance_dps",
            r.settle_tolerance_dps,
            1e-6,
            r.rate_dps,
            "deg/s",
        )?;
        check_range(path, "runs.settle_time_s", r.settle_time_s, 0.0, 600.0, "s")?;
        if let Some(t) = &self.tilt {
            check_tilt(path, "tilt", t.x_arcsec, t.y_arcsec)?;
            if t.measured_utc.trim().is_empty() {
                return Err(InputError::key(
                    path,
                    "tilt.measured_utc",
                    "is empty: say when the level was read",
                ));
            }
        }
        if let Some(p) = &self.positions {
            if p.base_angles_deg.is_empty() {
                return Err(InputError::key(
                    path,
                    "positions.base_angles_deg",
                    "lists no base angle",
                ));
            }
            for a in &p.base_angles_deg {
                check_range(path, "positions.base_angles_deg", *a, -360.0, 360.0, "deg")?;
            }
        }
        // Each with the widest max that can still fail (beyond it a limit judges nothing).
        let limits = [
            (
                "limits.azimuth_error_arcsec",
                self.limits.azimuth_error_arcsec,
                648_000.0,
                "arcsec",
            ),
            (
                "limits.azimuth_std_arcsec",
                self.limits.azimuth_std_arcsec,
                648_000.0,
                "arcsec",
            ),
            (
                "limits.earth_amplitude_ratio_error",
                self.limits.earth_amplitude_ratio_error,
                10.0,
                "",
            ),
            (
                "limits.first_harmonic_sigma_arcsec",
                self.limits.first_harmonic_sigma_arcsec,
                3600.0,
                "arcsec",
            ),
            (
                "limits.arw_deg_per_sqrt_h",
                self.limits.arw_deg_per_sqrt_h,
                10.0,
                "deg/sqrt(h)",
            ),
            (
                "limits.bias_instability_deg_per_h",
                self.limits.bias_instability_deg_per_h,
                100.0,
                "deg/h",
            ),
            (
                "limits.arw_vs_dut_ratio_error",
                self.limits.arw_vs_dut_ratio_error,
                100.0,
                "",
            ),
        ];
        for (key, lim, widest, unit) in limits {
            if let Some(l) = lim {
                if !(l.max.is_finite() && l.max > 0.0 && l.max <= widest) {
                    return Err(InputError::key(
                        path,
                        key,
                        format!(
                            "max = {} must be a positive number, at most {widest} {unit} (a wider limit can never fail)",
                            l.max
                        ),
                    ));
                }
                if let Some(m) = l.marginal {
                    if !(m.is_finite() && m > 0.0 && m <= l.max) {
                        return Err(InputError::key(
                            path,
                            key,
                            format!(
                                "marginal = {m} must be positive and not above max = {}",
                                l.max
                            ),
                        ));
                    }
                }
            }
        }
        if self.limits.arw_vs_dut_ratio_error.is_some() && self.procedure.dut_file.is_none() {
            return Err(InputError::key(
                path,
                "limits.arw_vs_dut_ratio_error",
                "compares each run's ARW with the DUT file's: name one as procedure.dut_file",
            ));
        }
        match self.procedure.kind {
            ProcedureKind::Acceptance => {
                let Some(az) = self.site.reference_azimuth_deg else {
                    return Err(InputError::key(
                        path,
                        "site.reference_azimuth_deg",
                        "an acceptance profile needs the reference azimuth",
                    ));
                };
                check_range(path, "site.reference_azimuth_deg", az, -360.0, 720.0, "deg")?;
                if self.limits.azimuth_error_arcsec.is_none() {
                    return Err(InputError::key(
                        path,
                        "limits.azimuth_error_arcsec",
                        "an acceptance profile needs a limit on the azimuth error",
                    ));
                }
            }
            ProcedureKind::TurntableCalibration => {
                let Some(c) = &self.calibration else {
                    return Err(InputError::key(
                        path,
                        "calibration",
                        "a turntable-calibration profile needs a [calibration] table",
                    ));
                };
                check_range(
                    path,
                    "calibration.harmonics",
                    c.harmonics as f64,
                    1.0,
                    crate::solve::MAX_HARMONICS as f64,
                    "harmonics",
                )?;
                if r.directions != DirectionScheme::Alternate || r.count < 2 {
                    return Err(InputError::key(path, "runs.directions", "calibration needs runs in both directions: directions = \"alternate\" and count ≥ 2"));
                }
            }
            ProcedureKind::GyroCharacterization => {
                // τ reaches T/3: shorter runs leave the walk under the quantization.
                check_range(
                    path,
                    "runs.duration_s",
                    r.duration_s,
                    60.0,
                    7.0 * 86400.0,
                    "s",
                )?;
                // Whole revolutions separate the Earth term from the bias in the residual.
                if r.duration_s * r.rate_dps < 360.0 {
                    return Err(InputError::key(
                        path,
                        "runs.duration_s",
                        format!(
                            "{} s at {} °/s is less than one revolution: the residual needs the Earth term separated from the bias",
                            r.duration_s, r.rate_dps
                        ),
                    ));
                }
                if self.procedure.dut_file.is_some() {
                    return Err(InputError::key(
                        path,
                        "procedure.dut_file",
                        "a gyro characterization writes the DUT file; it cannot use one",
                    ));
                }
            }
        }
        Ok(())
    }

    /// Base angles of the positions (one position at 0° when none are given).
    pub fn base_angles_deg(&self) -> Vec<f64> {
        self.positions
            .as_ref()
            .map_or_else(|| vec![0.0], |p| p.base_angles_deg.clone())
    }
}

/// The shipped profiles directory (next to the crate).
pub fn shipped_profiles_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("profiles")
}
