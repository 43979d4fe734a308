//! North-finding solvers: the azimuth of the turntable's zero reference from RLG counts and
//! encoder angles.
//!
//! * [`Method::Paper`]: the paper's eqs. (5)–(7) exactly — plain least squares of `Y` on
//!   `[cos η, −sin η]`, `φ = atan2(X2, X1)`. Kept for comparison with the paper.
//! * [`Method::Gls`] (default): generalized least squares with the angle-random-walk plus
//!   quantization covariance, exact interval averaging (`sinc`), gyro bias and drift
//!   regressors, noise levels from the session or estimated from the data, optional trimming to
//!   whole revolutions. Several sessions of one setup are solved jointly; when they include both
//!   directions, the encoder's harmonics 1..=[`DEFAULT_HARMONICS`] (or as many as asked, up to
//!   [`MAX_HARMONICS`]) are estimated with the azimuth.
//!
//! A session opened by [`SessionInput::open`] is read once into memory when its samples file
//! is at most [`crate::session::IN_MEMORY_MAX_FILE_BYTES`]; beyond, and for any source that
//! is not held in memory, everything streams: memory is O(1) in the number of samples (an
//! estimated noise holds at most 2^19 residuals, 4 MB); a streamed session file is read once
//! per pass: 2 for one session whose ARW is known (span, fit), 3 when it is estimated (fit,
//! residuals, fit), and for a joint CW+CCW solve with estimated noise 6 per session (those 2,
//! a joint fit with 8 harmonics on every 16th sample (`decimate.rs`) and its residuals for the
//! noise, then the fit and its η-iteration). Samples held in memory
//! ([`SampleSource::as_slice`]) are accumulated in chunks on two threads, to the same
//! equations.
//!
//! **Units and conventions.** At the API: azimuth in degrees from true north to the table's
//! zero reference, `[0, 360)`; its σ and the encoder harmonics in arcsec; ARW in °/√h; gyro
//! bias in °/h. Inside: radians, seconds, rad/s, variances in rad² and rad²/s. `cw` means the
//! encoder angle increases ([`crate::model::Direction`]). A regressor row is its columns
//! (Earth `A cos φ` and `A sin φ` terms, encoder harmonics sin kα and cos kα for k = 1..=K,
//! bias, drift) then `Y`; the kernels are generic over its length `M` and that length padded
//! to whole 4-lane vectors, `P`.
//!
//! **Map.** Each file uses only those in its row or below (the public types are used
//! throughout):
//!
//! | files | hold |
//! |---|---|
//! | `options.rs`, `solution.rs`, `error.rs` | the public types: what to solve ([`SolveOptions`], [`SessionInput`], [`MAX_HARMONICS`]), what comes back ([`Solution`], and how it is assembled from the fitted parameters), why it fails ([`SolveError`]) |
//! | `estimator.rs`, `paper.rs`, `live.rs` | [`solve`] and the GLS estimator (per-session span, noise and window; the joint fit; the η-iteration with harmonics); [`Method::Paper`]; [`LiveEstimate`] |
//! | `decimate.rs` | a session's window decimated to every 16th sample (the pulses summed between them), for the joint noise fit |
//! | `passes.rs`, `split.rs`, `lanes.rs` | one pass over a session (window, rows, what consumes them: accumulator, residual series, residual profile); the same pass over in-memory samples in chunks on two threads; four chunks side by side in AVX2 lanes |
//! | `tilt.rs` | the table axis' lean: the fitted Earth columns taken back to a level table |
//! | `span.rs`, `noise.rs`, `noise_spectrum.rs` | a pass's extent and the whole-revolution window; noise levels (the prior white term; the ARW estimated from the residual spectrum near the table frequency, robust to the counter's deterministic pattern) |
//! | `rows.rs`, `simd.rs`, `cpu.rs`, `preprocess.rs` | the GLS regressor rows (which columns, and the row builder: one row, or four or eight at once in vectors); `f64` vectors of 4 (AVX2) or 8 (AVX-512) lanes behind one trait, so a kernel is written once for both widths; which of the widths this CPU runs; the setup constants and the eq. (5) increments |
//! | `outliers.rs`, `outliers/checked.rs` | the gross-outlier scan of a session ([`scan_outliers`]: rows far beyond the per-sample noise, time steps off the sampling grid) and its repair ([`Repaired`]); a solve that scans in its own first pass and refuses or repairs ([`solve_checked`]) |
//! | `whitening.rs`, `gram.rs` | the `L D Lᵀ` whitening accumulator, its normal equations, the exact merge of chunks, their solve; a block's Gram matrix in AVX2 tiles (the accumulator's kernel for wide rows) |
//!
//! Unit tests are in `tests.rs` (passes, split, live, noise) and in `whitening/`, `rows/` and
//! `lanes/` `tests.rs`; their fixtures come from the simulator.

#[cfg(target_arch = "x86_64")]
mod cpu;
mod decimate;
mod error;
mod estimator;
mod gram;
mod lanes;
mod live;
mod noise;
mod noise_spectrum;
mod options;
mod outliers;
mod paper;
mod passes;
mod periodogram;
mod preprocess;
mod rows;
#[cfg(target_arch = "x86_64")]
mod simd;
mod solution;
mod span;
mod split;
#[cfg(test)]
mod tests;
mod tilt;
mod whitening;

pub use crate::session::{SampleSource, SliceIter};
pub use error::SolveError;
pub use estimator::{add_encoder_errors, solve};
pub use live::LiveEstimate;
pub use options::{Method, SessionInput, SolveOptions, DEFAULT_HARMONICS, MAX_HARMONICS};
pub use outliers::{
    scan_outliers, solve_checked, Checked, Finding, FindingKind, OutlierScan, Repaired,
    RepairedIter, Scanning, ScanningIter, BLOCK_ROWS, JITTER_LIMIT_PERIODS, MAX_REPAIRS,
    OUTLIER_THRESHOLD_SIGMA,
};
pub(crate) use preprocess::{Preprocessor, Setup, PULSES_UNKNOWN};
pub use solution::{
    HarmonicEstimate, NoiseLevels, NoiseSource, SessionResult, Solution, TiltCompensation,
};
