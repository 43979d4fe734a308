//! North-finding solvers.
//!
//! * [`Method::Paper`]: the paper's eqs. (5)–(7) exactly — plain least squares of `Y` on
//!   `[cos η, −sin η]`, `φ = atan2(X2, X1)`. Kept for comparison with the paper.
//! * [`Method::Gls`] (default): generalized least squares with the angle-random-walk plus
//!   quantization covariance, exact interval averaging (`sinc`), gyro bias and drift
//!   regressors, noise levels from the session or estimated from the data, optional trimming to
//!   whole revolutions. Several sessions of one setup are solved jointly; when they include both
//!   directions, the encoder's first harmonic (or more) is estimated with the azimuth.
//!
//! Everything streams: memory is O(1) in the number of samples; a session file is read once per
//! pass: 2 for one session whose ARW is known (span, fit), 3 when it is estimated (fit,
//! residuals, fit), and for a joint CW+CCW solve with estimated noise 6 per session (those 2,
//! a joint fit with 8 harmonics and its residuals for the noise, then the fit and its
//! η-iteration).

mod api;
mod estimator;
mod lanes;
mod live;
mod noise;
mod paper;
mod passes;
mod preprocess;
mod rows;
mod span;
mod split;
#[cfg(test)]
mod tests;
mod whitening;

pub use crate::session::{SampleSource, SliceIter};
pub use api::{
    HarmonicEstimate, Method, NoiseLevels, NoiseSource, SessionInput, SessionResult, Solution,
    SolveError, SolveOptions, MAX_HARMONICS,
};
pub use estimator::{add_encoder_errors, solve};
pub use live::LiveEstimate;
