//! The solver's public types: what to solve ([`SolveOptions`], [`SessionInput`]), what comes
//! back ([`Solution`]) and why it can fail ([`SolveError`]).

use crate::error::InputError;
use crate::model::EncoderError;
use crate::session::{Session, SessionMeta};
use serde::Serialize;

/// Which estimator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// The paper's plain least squares, eqs. (5)–(7).
    Paper,
    /// Generalized least squares with quantization + ARW covariance (default).
    Gls,
}

/// How to solve.
#[derive(Debug, Clone, PartialEq)]
pub struct SolveOptions {
    pub method: Method,
    /// Use only whole revolutions of each session (from its first sample). `None`: yes for a
    /// joint solve over both directions (unmodelled harmonics would leak over partial
    /// revolutions), no otherwise.
    pub whole_revolutions: Option<bool>,
    /// Fit a linear gyro drift besides the bias (GLS).
    pub drift: bool,
    /// Encoder error to compensate in every reading before solving.
    pub calibration: Option<EncoderError>,
    /// Encoder harmonics (1..=K) to estimate jointly with the azimuth. `None`: 1 when the
    /// sessions include both directions, else 0.
    pub harmonics: Option<usize>,
    /// Also compute each session's mean residual against table angle (one more pass).
    pub residual_profile: bool,
}

impl Default for SolveOptions {
    fn default() -> Self {
        SolveOptions {
            method: Method::Gls,
            whole_revolutions: None,
            drift: true,
            calibration: None,
            harmonics: None,
            residual_profile: false,
        }
    }
}

/// Most encoder harmonics a solve or a calibration estimates (`harmonics` here, `--harmonics`,
/// a calibration profile's `harmonics`): 12 sin/cos pairs with Earth, bias and drift are the
/// longest row the solver compiles (28 columns), and the row builder holds as many.
pub const MAX_HARMONICS: usize = 12;

/// One session to solve: its metadata, its samples, a name for messages.
pub struct SessionInput<S> {
    pub name: String,
    pub meta: SessionMeta,
    pub source: S,
}

impl SessionInput<Session> {
    pub fn open(dir: &std::path::Path) -> Result<Self, InputError> {
        let s = Session::open(dir)?;
        let mut meta = s.meta.clone();
        // A last line cut short (a recording killed mid-write) makes the session incomplete.
        if !ends_with_newline(&s.samples_path()) {
            meta.run.get_or_insert_with(Default::default).complete = Some(false);
        }
        Ok(SessionInput {
            name: dir.display().to_string(),
            meta,
            source: s,
        })
    }
}

/// True when the file's last byte is a newline (or the file is empty).
fn ends_with_newline(path: &std::path::Path) -> bool {
    use std::io::{Read, Seek, SeekFrom};
    let Ok(mut f) = std::fs::File::open(path) else {
        return true;
    };
    if f.seek(SeekFrom::End(-1)).is_err() {
        return true;
    }
    let mut b = [0u8; 1];
    f.read_exact(&mut b).map_or(true, |_| b[0] == b'\n')
}

/// Why a solve failed. Each variant's message is its `#[error]` text.
#[derive(Debug, thiserror::Error)]
pub enum SolveError {
    /// A session could not be read (its metadata or a sample).
    #[error(transparent)]
    Input(#[from] InputError),
    /// No sessions to solve.
    #[error("no sessions given")]
    NoSessions,
    /// Sessions of a joint solve that do not share one setup.
    #[error("{session}: its latitude, sensitive-axis elevation, axis offset or reference azimuth differs from {first}: a joint solve needs one setup (the base must not have been turned)")]
    MismatchedSetup { session: String, first: String },
    /// The paper method given several sessions.
    #[error("the paper method solves one session at a time; use --method gls for a joint solve")]
    PaperNeedsOneSession,
    /// A session with fewer samples than the fit needs.
    #[error("{session}: only {samples} samples: at least {needed} are needed")]
    TooFewSamples {
        session: String,
        samples: u64,
        needed: u64,
    },
    /// Trimming to whole revolutions asked of a session shorter than one.
    #[error("{session}: only {revolutions:.3} revolutions: cannot trim to whole revolutions")]
    TooFewRevolutions { session: String, revolutions: f64 },
    /// Encoder harmonics asked of sessions that do not include both directions.
    #[error("estimating {harmonics} encoder harmonic(s) needs sessions in both directions (cw and ccw); the first harmonic cannot be told from the Earth rate otherwise")]
    NeedsBothDirections { harmonics: usize },
    /// More encoder harmonics asked for than [`MAX_HARMONICS`].
    #[error("{harmonics} harmonics asked for; at most {MAX_HARMONICS} are supported")]
    TooManyHarmonics { harmonics: usize },
    /// A calibration asked for no harmonics.
    #[error("calibrate needs at least 1 harmonic (--harmonics)")]
    NoHarmonicsToCalibrate,
    /// One session's own fit is singular.
    #[error(
        "{session}: the fit is singular ({samples} samples: too few, or the table did not turn?)"
    )]
    SingularSession { session: String, samples: u64 },
    /// The joint fit is singular.
    #[error("the fit is singular: the regressors cannot be told apart (too little data, or a direction missing)")]
    Singular,
    /// A model with more columns than the solver is compiled for (cannot happen within
    /// [`MAX_HARMONICS`]).
    #[error("a model with {columns} columns is not supported")]
    UnsupportedModel { columns: usize },
    /// A solver bug: an invariant did not hold.
    #[error("internal error: {0}")]
    Internal(&'static str),
}

/// The noise levels the fit used.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct NoiseLevels {
    /// Angle random walk, °/√h.
    pub arw_deg_per_sqrt_h: f64,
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
    Session,
    /// The ARW estimated from the residuals of a first fit.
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
            NoiseSource::Session => "session",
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
