//! What a solve reports ([`Solution`], per session [`SessionResult`]) and how it is put
//! together from the fitted parameters.

use super::preprocess::Setup;
use super::{Method, SessionInput};
use crate::model::{wrap_deg_0_360, ARCSEC_PER_RAD};
use crate::session::TiltSource;
use nalgebra::{DMatrix, DVector};
use serde::Serialize;

/// The noise levels the fit used.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct NoiseLevels {
    /// Angle random walk, °/√h.
    pub arw_deg_per_sqrt_h: f64,
    /// 1σ of an estimated ARW, °/√h (`None` when the ARW was not estimated).
    pub arw_sigma_deg_per_sqrt_h: Option<f64>,
    /// 1σ of the differenced white term (quantization + encoder noise), arcsec. Pure counter
    /// quantization gives Q/√12.
    pub quantization_sigma_arcsec: f64,
    /// Where the ARW came from.
    pub source: NoiseSource,
}

/// Where a session's noise levels came from. JSON and the text report spell it
/// [`NoiseSource::as_str`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NoiseSource {
    /// The ARW the session states (the white term always comes from the metadata).
    Stated,
    /// The ARW of the DUT's characterization file (`[characterization]` in session.toml).
    Characterized,
    /// The ARW estimated from a first fit's residual spectrum near the table frequency.
    Estimated,
    /// Too few samples to estimate the ARW: none assumed (σ is then optimistic).
    AssumedNone,
    /// The paper method: its whole residual taken as white noise.
    PaperWhite,
}

impl NoiseSource {
    /// The spelling in `solve --json` and the text report.
    pub fn as_str(self) -> &'static str {
        match self {
            NoiseSource::Stated => "stated",
            NoiseSource::Characterized => "characterized",
            NoiseSource::Estimated => "estimated",
            NoiseSource::AssumedNone => "assumed none (too few samples to estimate)",
            NoiseSource::PaperWhite => "paper method: the whole residual taken as white noise",
        }
    }
}

impl std::fmt::Display for NoiseSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl Serialize for NoiseSource {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

/// Per-session part of a solution.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SessionResult {
    pub name: String,
    /// `"cw"` (angle increasing) or `"ccw"`: [`Direction::as_str`](crate::model::Direction::as_str)
    /// of the samples used.
    pub direction: String,
    pub samples_used: u64,
    pub samples_total: u64,
    pub duration_s: f64,
    /// Revolutions in the samples used.
    pub revolutions: f64,
    /// Gyro bias, °/h.
    pub gyro_bias_deg_per_h: Option<f64>,
    /// Gyro drift, °/h per hour.
    pub gyro_drift_deg_per_h2: Option<f64>,
    /// RMS of the increment residuals, arcsec per sample.
    pub residual_rms_arcsec: f64,
    pub noise: NoiseLevels,
    /// False when the recording did not finish (or its last line was cut).
    pub complete: bool,
    /// The unexplained gyro angle as an encoder-equivalent error (cumulative residual
    /// ÷ −sinθ, arcsec, mean removed) in 5° bins of table angle (bin centre, degrees), when
    /// asked for: an uncompensated encoder error shows here as its f(α).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub residual_profile: Vec<(f64, f64)>,
}

/// An estimated encoder harmonic, arcsec.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct HarmonicEstimate {
    pub k: u32,
    pub sin_arcsec: f64,
    pub cos_arcsec: f64,
    pub sin_sigma_arcsec: f64,
    pub cos_sigma_arcsec: f64,
}

/// How a solve treated the lean of the table axis (`[tilt]` in session.toml).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TiltCompensation {
    /// False when no session states a tilt ("tilt not compensated"), or the method ignores it.
    pub compensated: bool,
    /// The lean compensated, towards the encoder zero and towards encoder 90°, arcsec.
    pub x_arcsec: Option<f64>,
    pub y_arcsec: Option<f64>,
    /// Who measured it.
    pub source: Option<TiltSource>,
    /// The azimuth compensated minus the azimuth without compensation, arcsec.
    pub azimuth_shift_arcsec: Option<f64>,
}

impl TiltCompensation {
    /// No tilt compensated.
    pub fn none() -> Self {
        TiltCompensation {
            compensated: false,
            x_arcsec: None,
            y_arcsec: None,
            source: None,
            azimuth_shift_arcsec: None,
        }
    }

    /// One line for the text report and the record.
    pub fn summary(&self) -> String {
        match (self.compensated, self.x_arcsec, self.y_arcsec, self.source) {
            (true, Some(x), Some(y), Some(src)) => format!(
                "compensated: x {x:.1}″, y {y:.1}″ ({}), azimuth moved {:+.2}″",
                src.as_str(),
                self.azimuth_shift_arcsec.unwrap_or(0.0)
            ),
            _ => "not compensated".into(),
        }
    }
}

/// What a solve reports.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Solution {
    pub method: Method,
    /// Azimuth φ of the turntable zero reference from true north, degrees, [0, 360).
    pub azimuth_deg: f64,
    /// Formal 1σ of the azimuth, arcsec.
    pub azimuth_sigma_arcsec: f64,
    /// Fitted Earth-rate amplitude, rad/s.
    pub earth_amplitude_rad_per_s: f64,
    /// Expected ω_ie cosL cosθ, rad/s.
    pub expected_earth_amplitude_rad_per_s: f64,
    /// Fitted / expected amplitude: ≈ 1 when the setup (latitude, θ, Q) is right.
    pub earth_amplitude_ratio: f64,
    /// Samples used, all sessions.
    pub samples: u64,
    /// Known reference azimuth (from the first session), degrees.
    pub reference_azimuth_deg: Option<f64>,
    /// Azimuth minus reference, arcsec, wrapped to ±180°.
    pub error_vs_reference_arcsec: Option<f64>,
    /// Encoder harmonics estimated jointly (residual after any calibration), arcsec.
    pub encoder_harmonics: Vec<HarmonicEstimate>,
    /// Calibration applied before solving, when one was.
    pub calibration_applied: bool,
    /// Whether the table axis' lean was compensated, and by how much.
    pub tilt: TiltCompensation,
    pub sessions: Vec<SessionResult>,
    /// Things the technician should know (incomplete data, partial revolutions, …).
    pub warnings: Vec<String>,
}

impl Solution {
    /// True when every session is complete.
    pub fn complete(&self) -> bool {
        self.sessions.iter().all(|s| s.complete)
    }
}

/// Azimuth (deg, [0,360)), its 1σ (arcsec) and the amplitude from `X = [A cosφ, A sinφ, …]`.
pub(super) fn azimuth_from(x: &DVector<f64>, cov: &DMatrix<f64>) -> (f64, f64, f64) {
    let (x1, x2) = (x[0], x[1]);
    let a2 = x1 * x1 + x2 * x2;
    let phi = x2.atan2(x1);
    // Var φ = J C Jᵀ with J = [−x2, x1] / A².
    let var =
        (x2 * x2 * cov[(0, 0)] - 2.0 * x1 * x2 * cov[(0, 1)] + x1 * x1 * cov[(1, 1)]) / (a2 * a2);
    (
        wrap_deg_0_360(phi.to_degrees()),
        var.max(0.0).sqrt() * ARCSEC_PER_RAD,
        a2.sqrt(),
    )
}

/// The [`Solution`] from its parts, with the reference error and a warning when the fitted
/// Earth-rate amplitude is more than 5 % off the expected one.
#[allow(clippy::too_many_arguments)]
pub(super) fn finish<S>(
    method: Method,
    inputs: &[SessionInput<S>],
    setup: &Setup,
    azimuth_deg: f64,
    sigma_arcsec: f64,
    amplitude: f64,
    encoder_harmonics: Vec<HarmonicEstimate>,
    calibration_applied: bool,
    sessions: Vec<SessionResult>,
    mut warnings: Vec<String>,
) -> Solution {
    let reference = inputs[0].meta.site.reference_azimuth_deg;
    let expected = setup.expected_amplitude_rad_s;
    let ratio = amplitude / expected;
    if (ratio - 1.0).abs() > 0.05 {
        warnings.push(format!(
            "the fitted Earth-rate amplitude is {ratio:.3}× the expected ω_ie·cosL·cosθ: check the latitude, the axis elevation and the scale factor"
        ));
    }
    Solution {
        method,
        azimuth_deg,
        azimuth_sigma_arcsec: sigma_arcsec,
        earth_amplitude_rad_per_s: amplitude,
        expected_earth_amplitude_rad_per_s: expected,
        earth_amplitude_ratio: ratio,
        samples: sessions.iter().map(|s| s.samples_used).sum(),
        reference_azimuth_deg: reference,
        error_vs_reference_arcsec: reference
            .map(|r| crate::model::wrap_deg_pm180(azimuth_deg - r) * 3600.0),
        encoder_harmonics,
        calibration_applied,
        tilt: TiltCompensation::none(),
        sessions,
        warnings,
    }
}
