//! Why a solve fails.

use super::MAX_HARMONICS;
use crate::input::InputError;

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
    /// Sessions of a joint solve of which some state a tilt and this one does not.
    #[error("{session}: no [tilt] in its session.toml while other sessions of the joint solve state one: measure it for every run, or remove it from all")]
    MixedTilt { session: String },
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
