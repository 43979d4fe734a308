//! North-finding solvers.
//!
//! * [`Method::Paper`]: the paper's eqs. (5)–(7) exactly — plain least squares of `Y` on
//!   `[cos η, −sin η]`, `φ = atan2(X2, X1)`. Kept for comparison with the paper.
//! * [`Method::Gls`] (default): generalized least squares with the angle-random-walk plus
//!   quantization covariance ([`gls`]), exact interval averaging (`sinc`), gyro bias and drift
//!   regressors, noise levels from the session or estimated from the data, optional trimming to
//!   whole revolutions. Several sessions of one setup are solved jointly; when they include both
//!   directions, the encoder's first harmonic (or more) is estimated with the azimuth.
//!
//! Everything streams: memory is O(1) in the number of samples; a session file is read once per
//! pass: 2 for one session whose ARW is known (span, fit), 3 when it is estimated (fit,
//! residuals, fit), and for a joint CW+CCW solve with estimated noise 6 per session (those 2,
//! a joint fit with 8 harmonics and its residuals for the noise, then the fit and its
//! η-iteration).

pub mod gls;
mod lanes;
pub mod preprocess;

use crate::error::InputError;
use crate::model::{
    wrap_deg_0_360, EncoderError, Harmonic, ARCSEC_PER_RAD, RAD_PER_ARCSEC, S_PER_H,
};
pub use crate::session::{SampleSource, SliceIter};
use crate::session::{Sample, Session, SessionMeta};
use gls::{merge_chain, solve_normal, GlsAccumulator, IncrementNoise, NormalEquations};
use nalgebra::{DMatrix, DVector};
use preprocess::{Layout, Preprocessor, RowBuilder, Setup};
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

/// Why a solve failed.
#[derive(Debug, thiserror::Error)]
pub enum SolveError {
    #[error(transparent)]
    Input(#[from] InputError),
    #[error("{session}: {message}")]
    Data { session: String, message: String },
    #[error("the fit is singular: {0}")]
    Singular(String),
}

/// The noise levels the fit used.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct NoiseLevels {
    /// Angle random walk, °/√h.
    pub arw_deg_per_sqrt_h: f64,
    /// 1σ of the differenced white term (quantization + encoder noise), arcsec. Pure counter
    /// quantization gives Q/√12.
    pub quantization_sigma_arcsec: f64,
    /// `"session"`, `"estimated"` or `"assumed"` (paper method: white).
    pub source: String,
}

/// Per-session part of a solution.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SessionResult {
    pub name: String,
    /// `"cw"` (angle increasing) or `"ccw"`.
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

/// Counts and extremes of a pass.
#[derive(Debug, Clone, Copy, Default)]
struct Span {
    n: u64,
    t_first: f64,
    t_last: f64,
    angle_first_deg: f64,
    angle_last_deg: f64,
    /// Sum of counts (pulses) over the span.
    counts: i64,
}

impl Span {
    /// `n` more samples after those pushed (at least one), `last` the last of them, `counts`
    /// their sum.
    fn extend(&mut self, last: &Sample, n: u64, counts: i64) {
        self.t_last = last.t_s;
        self.angle_last_deg = last.angle_deg;
        self.counts = self.counts.saturating_add(counts);
        self.n += n;
    }

    fn push(&mut self, s: &Sample) {
        if self.n == 0 {
            self.t_first = s.t_s;
            self.angle_first_deg = s.angle_deg;
        }
        self.t_last = s.t_s;
        self.angle_last_deg = s.angle_deg;
        self.counts = self.counts.saturating_add(s.counts);
        self.n += 1;
    }

    /// How close the mean pulses per sample x is to a fraction p/q with q ≤ 4: the smallest
    /// |q·x − round(q·x)| and its q. Near 0, the counter's sub-pulse phase comes back to the
    /// same value every q samples and only drifts slowly: the quantization error turns slow and
    /// correlated with the signal instead of white (q = 1: a near-whole number of pulses per
    /// sample; q = 2: a near-half, …).
    fn pulse_resonance(&self) -> (f64, u32) {
        let x = self.counts as f64 / (self.n.max(2) - 1) as f64;
        (1..=4u32)
            .map(|q| {
                let y = x * q as f64;
                ((y - y.round()).abs(), q)
            })
            .fold((f64::INFINITY, 1), |a, b| if b.0 < a.0 { b } else { a })
    }

    /// The span of a pass split at `shared`, the sample that ends `first` and starts `second`.
    fn joined(first: &Span, second: &Span, shared: &Sample) -> Span {
        if second.n == 0 {
            return *first;
        }
        Span {
            n: first.n + second.n - 1,
            t_first: first.t_first,
            t_last: second.t_last,
            angle_first_deg: first.angle_first_deg,
            angle_last_deg: second.angle_last_deg,
            counts: first
                .counts
                .saturating_add(second.counts)
                .saturating_sub(shared.counts),
        }
    }

    fn revolutions(&self) -> f64 {
        (self.angle_last_deg - self.angle_first_deg).abs() / 360.0
    }

    fn direction(&self) -> &'static str {
        if self.angle_last_deg >= self.angle_first_deg {
            "cw"
        } else {
            "ccw"
        }
    }
}

/// Residual statistics for noise estimation: lag-0/1 moments and block sums of 2^l samples.
struct ResidualStats {
    n: u64,
    sum_r2: f64,
    dt_sum: f64,
    levels: Vec<BlockLevel>,
}

#[derive(Clone, Copy, Default)]
struct BlockLevel {
    size: u64,
    fill: u64,
    sum: f64,
    sum_sq: f64,
    blocks: u64,
}

impl ResidualStats {
    fn new() -> Self {
        ResidualStats {
            n: 0,
            sum_r2: 0.0,
            dt_sum: 0.0,
            levels: (0..20)
                .map(|l| BlockLevel {
                    size: 1 << l,
                    ..Default::default()
                })
                .collect(),
        }
    }

    #[inline]
    fn push(&mut self, r: f64, dt: f64) {
        self.n += 1;
        self.sum_r2 += r * r;
        self.dt_sum += dt;
        for lv in &mut self.levels {
            lv.sum += r;
            lv.fill += 1;
            if lv.fill == lv.size {
                lv.sum_sq += lv.sum * lv.sum;
                lv.blocks += 1;
                lv.sum = 0.0;
                lv.fill = 0;
            }
        }
    }

    /// Estimate the random-walk variance from the block levels: the variance of a block sum
    /// of M increments is `V_M = M·s + 2q` (the quantization telescopes). `q` is taken from
    /// the physics (`q_rad2`: Q²/12 plus the encoder terms the session states) rather than fitted:
    /// at short blocks the counter's sub-pulse pattern is deterministic (at 38.6 pulses per
    /// sample its fractional part cycles with a short period), so short-block variances scatter by ±50 % and would pull a
    /// fitted intercept. `s` is the weighted mean of `(V_M − 2q)/M` over blocks of ≥ 32
    /// samples, clamped at 0. Returns rad²/s and rad².
    fn estimate(&self, q_rad2: f64) -> Option<IncrementNoise> {
        let dt = self.dt_sum / self.n.max(1) as f64;
        let (mut num, mut den) = (0.0, 0.0);
        for l in self
            .levels
            .iter()
            .filter(|l| l.blocks >= 16 && l.size >= 32)
        {
            let m = l.size as f64;
            let v = l.sum_sq / l.blocks as f64;
            // Var of V_M ≈ 2 V_M² / blocks, so Var of (V_M − 2q)/M ≈ 2 V_M² / (blocks M²).
            let w = l.blocks as f64 * m * m / (2.0 * v * v).max(f64::MIN_POSITIVE);
            num += w * (v - 2.0 * q_rad2) / m;
            den += w;
        }
        if den == 0.0 {
            return None;
        }
        Some(IncrementNoise {
            arw_var_rad2_per_s: (num / den).max(0.0) / dt,
            diff_var_rad2: q_rad2,
        })
    }
}

/// Differenced white variance q (rad²) the session's metadata implies: counter quantization
/// plus encoder resolution and reading noise (both enter Y times sinθ).
fn prior_diff_var(meta: &SessionMeta, setup: &Setup) -> f64 {
    let mut q = setup.q_rad * setup.q_rad / 12.0;
    if let Some(enc) = &meta.encoder {
        let s2 = setup.sin_theta * setup.sin_theta;
        if let Some(r) = enc.resolution_arcsec {
            let r = r * RAD_PER_ARCSEC;
            q += s2 * r * r / 12.0;
        }
        if let Some(n) = enc.noise_arcsec {
            let n = n * RAD_PER_ARCSEC;
            q += s2 * n * n;
        }
    }
    q
}

fn arw_deg_per_sqrt_h(var_rad2_per_s: f64) -> f64 {
    var_rad2_per_s.max(0.0).sqrt().to_degrees() * S_PER_H.sqrt()
}

/// Sum two encoder error models (coefficients add per order).
pub fn add_encoder_errors(a: &EncoderError, b: &EncoderError) -> EncoderError {
    let mut out = a.clone();
    out.a0_arcsec += b.a0_arcsec;
    for h in &b.harmonics {
        match out.harmonics.iter_mut().find(|x| x.k == h.k) {
            Some(x) => {
                x.sin_arcsec += h.sin_arcsec;
                x.cos_arcsec += h.cos_arcsec;
            }
            None => out.harmonics.push(*h),
        }
    }
    out.harmonics.sort_by_key(|h| h.k);
    out
}

/// Per-session working state of the GLS solve.
struct Work {
    setup: Setup,
    noise: IncrementNoise,
    noise_source: &'static str,
    span: Span,
    /// Sample-count limit of the window (whole revolutions), if trimming.
    angle_limit_deg: Option<f64>,
    /// False when the span was left to the final pass (one session, ARW known, no trimming).
    span_known: bool,
}

/// Most encoder harmonics a joint solve or a calibration estimates.
pub const MAX_HARMONICS: usize = 12;

/// Call `$f::<M, P, _>(args)` with the const `M` = `$m` (row length: columns + 1) and `P` the
/// row padded to whole 4-lane vectors.
macro_rules! with_row_len {
    ($m:expr, $f:ident ( $($arg:expr),* )) => {
        match $m {
            4 => $f::<4, 4, _>($($arg),*), 5 => $f::<5, 8, _>($($arg),*),
            6 => $f::<6, 8, _>($($arg),*), 7 => $f::<7, 8, _>($($arg),*),
            8 => $f::<8, 8, _>($($arg),*), 9 => $f::<9, 12, _>($($arg),*),
            10 => $f::<10, 12, _>($($arg),*), 11 => $f::<11, 12, _>($($arg),*),
            12 => $f::<12, 12, _>($($arg),*), 13 => $f::<13, 16, _>($($arg),*),
            14 => $f::<14, 16, _>($($arg),*), 15 => $f::<15, 16, _>($($arg),*),
            16 => $f::<16, 16, _>($($arg),*), 17 => $f::<17, 20, _>($($arg),*),
            18 => $f::<18, 20, _>($($arg),*), 19 => $f::<19, 20, _>($($arg),*),
            20 => $f::<20, 20, _>($($arg),*), 21 => $f::<21, 24, _>($($arg),*),
            22 => $f::<22, 24, _>($($arg),*), 23 => $f::<23, 24, _>($($arg),*),
            24 => $f::<24, 24, _>($($arg),*), 25 => $f::<25, 28, _>($($arg),*),
            26 => $f::<26, 28, _>($($arg),*), 27 => $f::<27, 28, _>($($arg),*),
            28 => $f::<28, 28, _>($($arg),*), 29 => $f::<29, 32, _>($($arg),*),
            other => Err(SolveError::Singular(format!(
                "a model with {} columns is not supported",
                other - 1
            ))),
        }
    };
}

/// What one pass over a session computes.
enum PassKind<'a> {
    /// Whitened normal equations (and unweighted ones when `unweighted`).
    Accumulate {
        noise: IncrementNoise,
        unweighted: bool,
    },
    /// Residual statistics against parameters `x`.
    Residuals { x: &'a DVector<f64> },
    /// Mean residual against table angle, in `bins` bins over a revolution.
    Profile { x: &'a DVector<f64>, bins: usize },
}

enum PassOutput {
    Equations(NormalEquations),
    Residuals(ResidualStats),
    Profile(Vec<(f64, f64)>),
}

/// One pass over a session with a layout: preprocess, build rows, accumulate.
fn run_pass<S: SampleSource>(
    input: &SessionInput<S>,
    work: &Work,
    layout: &Layout,
    compensation: Option<&EncoderError>,
    kind: PassKind<'_>,
) -> Result<(PassOutput, Span), SolveError> {
    with_row_len!(
        layout.columns() + 1,
        run_pass_m(input, work, layout, compensation, kind)
    )
}

fn run_pass_m<const M: usize, const P: usize, S: SampleSource>(
    input: &SessionInput<S>,
    work: &Work,
    layout: &Layout,
    compensation: Option<&EncoderError>,
    kind: PassKind<'_>,
) -> Result<(PassOutput, Span), SolveError> {
    let mut pass = RowPass::<M, P>::new(work, layout, compensation);
    let out = match kind {
        PassKind::Accumulate { noise, unweighted } => {
            if let Some(samples) = input.source.as_slice() {
                let setup = ChunkSetup {
                    work,
                    layout,
                    compensation,
                    noise,
                    unweighted,
                };
                if let Some(r) = accumulate_split::<M, P>(samples, &setup) {
                    let split = r?;
                    tracing::debug!(
                        chunks = split.chunks,
                        rows_in_lanes = 4 * split.lane_steps,
                        rows = split.equations.rows,
                        "pass split"
                    );
                    return Ok((PassOutput::Equations(split.equations), split.span));
                }
            }
            let mut acc = GlsAccumulator::<M, P>::new(noise, unweighted);
            accumulate_rows(&mut pass, input.source.pass()?, &mut acc)?;
            PassOutput::Equations(acc.equations())
        }
        PassKind::Residuals { x } => {
            let mut stats = ResidualStats::new();
            pass.run(&input.source, |v, dt, _| {
                let mut r = v[M - 1];
                for j in 0..M - 1 {
                    r -= v[j] * x[j];
                }
                stats.push(r, dt);
            })?;
            PassOutput::Residuals(stats)
        }
        PassKind::Profile { x, bins } => {
            // The cumulative residual is the gyro angle the model leaves unexplained; an encoder
            // error f puts −sinθ·(f(α) − f(α₀)) there, so −R/sinθ shows f against angle.
            let mut sum = vec![0.0; bins];
            let mut n = vec![0u64; bins];
            let mut cumulative = 0.0;
            pass.run(&input.source, |v, _, angle_deg| {
                let mut r = v[M - 1];
                for j in 0..M - 1 {
                    r -= v[j] * x[j];
                }
                cumulative += r;
                let b = ((crate::model::wrap_deg_0_360(angle_deg) / 360.0 * bins as f64) as usize)
                    .min(bins - 1);
                sum[b] += cumulative;
                n[b] += 1;
            })?;
            let width = 360.0 / bins as f64;
            let scale = -ARCSEC_PER_RAD / work.setup.sin_theta;
            let means: Vec<(f64, f64)> = (0..bins)
                .filter(|&b| n[b] > 0)
                .map(|b| ((b as f64 + 0.5) * width, sum[b] / n[b] as f64 * scale))
                .collect();
            let mean = means.iter().map(|p| p.1).sum::<f64>() / means.len().max(1) as f64;
            PassOutput::Profile(means.into_iter().map(|(a, r)| (a, r - mean)).collect())
        }
    };
    Ok((out, pass.span))
}

/// The per-pass state of row building, with the loop generic over what consumes the rows.
struct RowPass<const M: usize, const P: usize> {
    rows: RowBuilder,
    span: Span,
    limit_deg: f64,
    /// Angle of the session's first sample (the window is measured from it), once seen.
    first_angle_deg: Option<f64>,
    /// The pass reached the end of the window (and stopped there).
    cut: bool,
}

impl<const M: usize, const P: usize> RowPass<M, P> {
    fn new(work: &Work, layout: &Layout, compensation: Option<&EncoderError>) -> Self {
        RowPass {
            rows: RowBuilder::new(work.setup.clone(), *layout, compensation.cloned()),
            span: Span::default(),
            limit_deg: work.angle_limit_deg.unwrap_or(f64::INFINITY),
            first_angle_deg: None,
            cut: false,
        }
    }

    #[inline(always)]
    fn run<S: SampleSource>(
        &mut self,
        source: &S,
        f: impl FnMut(&[f64; P], f64, f64),
    ) -> Result<(), SolveError> {
        self.run_iter(source.pass()?, &mut FnSink(f))
    }

    /// One sample through the pass ([`step`]).
    #[inline(always)]
    fn step_one(&mut self, s: &Sample, row: &mut [f64; P]) -> Step {
        let mut state = self.rows.state;
        let r = step::<M, P>(
            &self.rows,
            &mut state,
            &mut self.span,
            &mut self.first_angle_deg,
            self.limit_deg,
            s,
            row,
        );
        self.rows.state = state;
        r
    }

    /// Feed samples until the window ends; `sink.row(row, dt, angle)` for every row.
    #[inline(always)]
    fn run_iter<I: Iterator<Item = Result<Sample, InputError>>>(
        &mut self,
        samples: I,
        sink: &mut impl RowSink<P>,
    ) -> Result<(), SolveError> {
        let mut feed = Feed::new(self, samples);
        let mut row = [0.0; P];
        while let Some((dt, angle_deg)) = feed.next_row_m::<M, P>(&mut row) {
            sink.row(&row, dt, angle_deg);
        }
        feed.finish(self)
    }
}

/// A pass's samples turned into rows, one at a time: the solver's hot loop pulls from it. It
/// works on copies of the pass's builder and span (put back by [`Feed::finish`]) so that,
/// owned by the loop's function, they can live in registers.
struct Feed<I> {
    rows: RowBuilder,
    span: Span,
    first_angle_deg: Option<f64>,
    limit_deg: f64,
    cut: bool,
    /// The samples ran out.
    ended: bool,
    failed: Option<InputError>,
    samples: I,
}

impl<I: Iterator<Item = Result<Sample, InputError>>> Feed<I> {
    fn new<const M: usize, const P: usize>(pass: &RowPass<M, P>, samples: I) -> Self {
        Feed {
            rows: pass.rows.clone(),
            span: pass.span,
            first_angle_deg: pass.first_angle_deg,
            limit_deg: pass.limit_deg,
            cut: false,
            ended: false,
            failed: None,
            samples,
        }
    }

    /// Put the state back into the pass; the first bad sample, if any, as the error.
    fn finish<const M: usize, const P: usize>(
        self,
        pass: &mut RowPass<M, P>,
    ) -> Result<(), SolveError> {
        pass.rows = self.rows;
        pass.span = self.span;
        pass.first_angle_deg = self.first_angle_deg;
        pass.cut |= self.cut;
        match self.failed {
            Some(e) => Err(e.into()),
            None => Ok(()),
        }
    }

    /// The pass's next sample; `None` at the end or at a bad sample (kept as the error).
    #[inline(always)]
    fn pull(&mut self) -> Option<Sample> {
        match self.samples.next() {
            Some(Ok(s)) => Some(s),
            Some(Err(e)) => {
                self.failed = Some(e);
                None
            }
            None => {
                self.ended = true;
                None
            }
        }
    }

    /// Up to a block of rows (see [`gls::RowFeed::fill`]), with the builder's state and the
    /// span held in locals (registers) for the block.
    #[inline(always)]
    fn fill_m<const M: usize, const P: usize>(
        &mut self,
        rows: &mut [[f64; P]; gls::ROW_BLOCK],
        dts_s: &mut [f64; gls::ROW_BLOCK],
    ) -> usize {
        if self.ended || self.cut || self.failed.is_some() {
            return 0;
        }
        let mut state = self.rows.state;
        let mut span = self.span;
        let mut first_angle_deg = self.first_angle_deg;
        let limit_deg = self.limit_deg;
        let mut k = 0;
        while k < gls::ROW_BLOCK {
            let Some(s) = self.pull() else { break };
            match step::<M, P>(
                &self.rows,
                &mut state,
                &mut span,
                &mut first_angle_deg,
                limit_deg,
                &s,
                &mut rows[k],
            ) {
                Step::Row(dt) => {
                    dts_s[k] = dt;
                    k += 1;
                }
                Step::NoRow => {}
                Step::Cut => {
                    self.cut = true;
                    break;
                }
            }
        }
        self.rows.state = state;
        self.span = span;
        self.first_angle_deg = first_angle_deg;
        k
    }

    /// [`fill_m`](Self::fill_m), four rows at a time in vector lanes where the case is plain
    /// ([`RowBuilder::push4_avx2`]), row by row otherwise.
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn fill_m_avx2<const M: usize, const P: usize>(
        &mut self,
        rows: &mut [[f64; P]; gls::ROW_BLOCK],
        dts_s: &mut [f64; gls::ROW_BLOCK],
    ) -> usize {
        if self.ended || self.cut || self.failed.is_some() {
            return 0;
        }
        let mut state = self.rows.state;
        let mut span = self.span;
        let mut first_angle_deg = self.first_angle_deg;
        let limit_deg = self.limit_deg;
        let mut k = 0;
        // Four samples at a time: each gives at most one row, so the block never overflows.
        'block: while k + 4 <= gls::ROW_BLOCK {
            // Up to four samples; whatever stops the pass ends the block after them.
            let mut four = [Sample {
                t_s: 0.0,
                angle_deg: 0.0,
                counts: 0,
            }; 4];
            let mut got = 0;
            let mut stop = false;
            while got < 4 {
                match self.pull() {
                    Some(s) => {
                        four[got] = s;
                        got += 1;
                    }
                    None => {
                        stop = true;
                        break;
                    }
                }
            }
            if got == 4 {
                if let Some(a0) = first_angle_deg {
                    let inside = four.iter().all(|s| (s.angle_deg - a0).abs() <= limit_deg);
                    if inside
                        && self.rows.push4_avx2::<M, P>(
                            &mut state,
                            &four,
                            &mut rows[k..k + 4],
                            &mut dts_s[k..k + 4],
                        )
                    {
                        for s in &four {
                            span.push(s);
                        }
                        k += 4;
                        continue 'block;
                    }
                }
            }
            // Row by row.
            for s in &four[..got] {
                match step::<M, P>(
                    &self.rows,
                    &mut state,
                    &mut span,
                    &mut first_angle_deg,
                    limit_deg,
                    s,
                    &mut rows[k],
                ) {
                    Step::Row(dt) => {
                        dts_s[k] = dt;
                        k += 1;
                    }
                    Step::NoRow => {}
                    Step::Cut => {
                        self.cut = true;
                        break 'block;
                    }
                }
            }
            if stop {
                break;
            }
        }
        self.rows.state = state;
        self.span = span;
        self.first_angle_deg = first_angle_deg;
        k
    }

    /// The next row of a pass whose rows are `M` long (padded to `P`).
    #[inline(always)]
    fn next_row_m<const M: usize, const P: usize>(
        &mut self,
        row: &mut [f64; P],
    ) -> Option<(f64, f64)> {
        if self.ended || self.cut || self.failed.is_some() {
            return None;
        }
        loop {
            let s = self.pull()?;
            let mut state = self.rows.state;
            let limit_deg = self.limit_deg;
            let r = step::<M, P>(
                &self.rows,
                &mut state,
                &mut self.span,
                &mut self.first_angle_deg,
                limit_deg,
                &s,
                row,
            );
            self.rows.state = state;
            match r {
                Step::Row(dt) => return Some((dt, s.angle_deg)),
                Step::NoRow => {}
                Step::Cut => {
                    self.cut = true;
                    return None;
                }
            }
        }
    }
}

/// What one sample did to a pass.
enum Step {
    /// It gave a row of this interval (s).
    Row(f64),
    /// It was counted but gave no row (the pass's first sample).
    NoRow,
    /// It lies beyond the window: the pass ends before it.
    Cut,
}

/// One sample through a pass: the window check (angles from the pass's first sample), the span,
/// the row.
#[inline(always)]
fn step<const M: usize, const P: usize>(
    rows: &RowBuilder,
    state: &mut preprocess::RowState,
    span: &mut Span,
    first_angle_deg: &mut Option<f64>,
    limit_deg: f64,
    s: &Sample,
    row: &mut [f64; P],
) -> Step {
    let a0 = *first_angle_deg.get_or_insert(s.angle_deg);
    if (s.angle_deg - a0).abs() > limit_deg {
        return Step::Cut;
    }
    span.push(s);
    match rows.push_with::<M, P>(state, s, row) {
        Some(dt) => Step::Row(dt),
        None => Step::NoRow,
    }
}

/// A [`Feed`] for rows of a fixed length `M`.
struct FeedM<const M: usize, I>(Feed<I>);

impl<const M: usize, const P: usize, I: Iterator<Item = Result<Sample, InputError>>> gls::RowFeed<P>
    for FeedM<M, I>
{
    #[inline(always)]
    fn next_row(&mut self, row: &mut [f64; P]) -> Option<(f64, f64)> {
        self.0.next_row_m::<M, P>(row)
    }

    /// Out of line: one call per block, and the summing loop around it keeps its registers.
    #[inline(never)]
    fn fill(
        &mut self,
        rows: &mut [[f64; P]; gls::ROW_BLOCK],
        dts_s: &mut [f64; gls::ROW_BLOCK],
    ) -> usize {
        self.0.fill_m::<M, P>(rows, dts_s)
    }
}

#[cfg(target_arch = "x86_64")]
impl<const M: usize, const P: usize, I: Iterator<Item = Result<Sample, InputError>>>
    gls::RowFeedAvx2<P> for FeedM<M, I>
{
    #[target_feature(enable = "avx2,fma")]
    #[inline(never)]
    unsafe fn fill_avx2(
        &mut self,
        rows: &mut [[f64; P]; gls::ROW_BLOCK],
        dts_s: &mut [f64; gls::ROW_BLOCK],
    ) -> usize {
        self.0.fill_m_avx2::<M, P>(rows, dts_s)
    }
}

/// What a pass does with each row `v` (interval `dt_s`, table angle at its end).
trait RowSink<const P: usize> {
    fn row(&mut self, v: &[f64; P], dt_s: f64, angle_deg: f64);
}

/// A closure as a [`RowSink`].
struct FnSink<F>(F);

impl<const P: usize, F: FnMut(&[f64; P], f64, f64)> RowSink<P> for FnSink<F> {
    #[inline(always)]
    fn row(&mut self, v: &[f64; P], dt_s: f64, angle_deg: f64) {
        (self.0)(v, dt_s, angle_deg)
    }
}

/// In-memory passes at least this long are split into chunks (threads, vector lanes).
const SPLIT_MIN_SAMPLES: usize = 50_000;

/// True when a second thread can run beside this one.
fn two_threads() -> bool {
    static N: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *N.get_or_init(|| std::thread::available_parallelism().is_ok_and(|n| n.get() >= 2))
}

/// Accumulate the rows of `samples` (the hot loop), with AVX2 vectors when the CPU has them
/// (and AVX-512's extra registers).
#[inline]
fn accumulate_rows<const M: usize, const P: usize>(
    pass: &mut RowPass<M, P>,
    samples: impl Iterator<Item = Result<Sample, InputError>>,
    acc: &mut GlsAccumulator<M, P>,
) -> Result<(), SolveError> {
    let feed = FeedM::<M, _>(Feed::new(pass, samples));
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::is_x86_feature_detected as has;
        if has!("avx2") && has!("fma") {
            let feed = if has!("avx512f") && has!("avx512vl") {
                // SAFETY: the CPU has the features the function is compiled for (checked above).
                unsafe { acc.push_all_avx512(feed) }
            } else {
                // SAFETY: as above.
                unsafe { acc.push_all_avx2(feed) }
            };
            return feed.0.finish(pass);
        }
    }
    acc.push_all::<false, _>(feed).0.finish(pass)
}

/// Consecutive steps the lanes may fail to take (each then goes row by row) before a thread
/// leaves the rest of its chunks to the block loops.
const LANE_MISSES: u32 = 16;

/// One chunk of a split pass: the rows from sample `start` to sample `end`, which the next
/// chunk (if `followed`) shares as its first.
struct Chunk<const M: usize, const P: usize> {
    pass: RowPass<M, P>,
    acc: GlsAccumulator<M, P>,
    start: usize,
    end: usize,
    /// The next sample to take.
    next: usize,
    followed: bool,
}

/// What every chunk of an accumulate pass is built with.
struct ChunkSetup<'a> {
    work: &'a Work,
    layout: &'a Layout,
    compensation: Option<&'a EncoderError>,
    noise: IncrementNoise,
    /// Also sum the unweighted equations (for the residual RMS).
    unweighted: bool,
}

impl<const M: usize, const P: usize> Chunk<M, P> {
    /// A chunk of `samples`, already cut to the pass's window.
    fn new(samples: &[Sample], setup: &ChunkSetup<'_>, start: usize, end: usize) -> Self {
        let (noise, unweighted) = (setup.noise, setup.unweighted);
        let mut pass = RowPass::<M, P>::new(setup.work, setup.layout, setup.compensation);
        // The whole pass's window origin and time origin; the window is applied already.
        pass.first_angle_deg = Some(samples[0].angle_deg);
        pass.rows.set_time_origin(samples[0].t_s);
        pass.limit_deg = f64::INFINITY;
        let acc = if start == 0 {
            GlsAccumulator::new(noise, unweighted)
        } else {
            GlsAccumulator::new_chunk_after(noise, unweighted)
        };
        Chunk {
            pass,
            acc,
            start,
            end,
            next: start,
            followed: end + 1 < samples.len(),
        }
    }

    /// The last sample of the chunk's ordinary rows (a followed chunk's last row is special).
    fn last_plain(&self) -> usize {
        self.end - self.followed as usize
    }

    /// Take samples `next..to` one at a time.
    fn step_to(&mut self, samples: &[Sample], to: usize) {
        let mut row = [0.0; P];
        for s in &samples[self.next..to] {
            // (No cut: the window was applied before the split.)
            if let Step::Row(dt) = self.pass.step_one(s, &mut row) {
                self.acc.push::<false>(&row, dt);
            }
        }
        self.next = self.next.max(to);
    }

    /// The rest of the chunk: its ordinary rows by the block loops, then the shared last row.
    fn finish(&mut self, samples: &[Sample]) -> Result<(), SolveError> {
        let to = self.last_plain() + 1;
        let rest = samples[self.next.min(to)..to].iter().map(|s| Ok(*s));
        accumulate_rows(&mut self.pass, rest, &mut self.acc)?;
        self.next = to;
        if self.followed {
            let mut row = [0.0; P];
            if let Step::Row(dt) = self.pass.step_one(&samples[self.end], &mut row) {
                self.acc.push_last_of_chunk(&row, dt);
            }
            self.next = self.end + 1;
        }
        Ok(())
    }
}

/// Accumulate a thread's chunks: four side by side in vector lanes where [`lanes`] can take
/// them, each after the other otherwise.
/// Returns the steps taken in lanes (four rows each).
fn run_chunks<const M: usize, const P: usize>(
    samples: &[Sample],
    chunks: &mut [Chunk<M, P>],
) -> Result<u64, SolveError> {
    let mut lane_steps = 0;
    // The first sample and the first row (the chunk's shared one) row by row (a one-row
    // chunk's row is its special last one: `finish` takes it).
    for c in chunks.iter_mut() {
        c.step_to(samples, (c.start + 2).min(c.last_plain() + 1));
    }
    if let Ok(four) = <&mut [Chunk<M, P>; 4]>::try_from(&mut *chunks) {
        let config = four[0].pass.rows.clone();
        // Steps in a row the lanes could not take; past a few, the data are not plain here
        // (say, every step too large) and the block loops in `finish` take the rest.
        let mut misses = 0;
        while misses <= LANE_MISSES {
            let steps = four
                .iter()
                .map(|c| (c.last_plain() + 1).saturating_sub(c.next))
                .min()
                .unwrap_or(0);
            if steps == 0 {
                break;
            }
            let done = lanes::advance::<M, P>(
                &config,
                four.each_mut().map(|c| lanes::Lane {
                    state: &mut c.pass.rows.state,
                    acc: &mut c.acc,
                    samples: &samples[c.next..],
                }),
                steps,
            );
            lane_steps += done.steps as u64;
            misses = if done.steps == 0 { misses + 1 } else { 0 };
            for (c, counts) in four.iter_mut().zip(done.counts) {
                if done.steps > 0 {
                    let last = &samples[c.next + done.steps - 1];
                    c.pass.span.extend(last, done.steps as u64, counts);
                }
                c.next += done.steps;
            }
            if done.steps == steps {
                break;
            }
            // A step the lanes do not take: one row by row in every chunk, then on.
            for c in four.iter_mut() {
                c.step_to(samples, c.next + 1);
            }
        }
    }
    for c in chunks.iter_mut() {
        c.finish(samples)?;
    }
    Ok(lane_steps)
}

/// What a split pass gives.
struct Split {
    equations: NormalEquations,
    span: Span,
    /// Chunks, and the steps taken in vector lanes (four rows each).
    chunks: usize,
    lane_steps: u64,
}

/// An accumulate pass over in-memory samples in chunks, merged exactly ([`merge_chain`]): the
/// same equations as one pass, to rounding. Two threads (or one) of four chunks each in
/// vector lanes where the model is plain, of one chunk each otherwise; `None` where the pass
/// is not worth splitting.
fn accumulate_split<const M: usize, const P: usize>(
    samples: &[Sample],
    setup: &ChunkSetup<'_>,
) -> Option<Result<Split, SolveError>> {
    let (work, noise) = (setup.work, setup.noise);
    // The window first, so the chunks need no check of their own.
    let cut = match (work.angle_limit_deg, samples.first()) {
        (Some(limit_deg), Some(first)) => samples
            .iter()
            .position(|s| (s.angle_deg - first.angle_deg).abs() > limit_deg)
            .unwrap_or(samples.len()),
        _ => samples.len(),
    };
    if cut < SPLIT_MIN_SAMPLES {
        return None;
    }
    let samples = &samples[..cut];
    let threads = if two_threads() { 2 } else { 1 };
    let probe = RowBuilder::new(
        work.setup.clone(),
        *setup.layout,
        setup.compensation.cloned(),
    );
    // Chunk bounds (sample indices) for k chunks of equal rows.
    let rows = samples.len() - 1;
    let bounds_for = |k: usize| -> Vec<usize> {
        (0..=k)
            .map(|i| if i == k { rows } else { i * (rows / k) })
            .collect()
    };
    // Four chunks a thread, in vector lanes, where the model is plain and every middle chunk
    // has enough random walk to be whitened apart (see `merge_chain`; a gap in time can make
    // some chunks far shorter than the rest).
    let lane_bounds = bounds_for(4 * threads);
    let shortest_middle_s = lane_bounds[1..]
        .windows(2)
        .take(4 * threads - 2)
        .map(|b| samples[b[1]].t_s - samples[b[0]].t_s)
        .fold(f64::INFINITY, f64::min);
    let walk = noise.arw_var_rad2_per_s * shortest_middle_s;
    let lanes_fit = walk >= gls::MIDDLE_CHUNK_MIN_WALK * noise.diff_var_rad2;
    let (per_thread, bounds) = if lanes_fit && lanes::usable::<M>(&probe) {
        (4, lane_bounds)
    } else {
        (1, bounds_for(threads))
    };
    let k = threads * per_thread;
    if k < 2 {
        return None;
    }
    let mut chunks: Vec<Chunk<M, P>> = bounds
        .windows(2)
        .map(|b| Chunk::new(samples, setup, b[0], b[1]))
        .collect();
    let result = std::thread::scope(|scope| {
        let (mine, theirs) = chunks.split_at_mut(per_thread);
        let other = (!theirs.is_empty()).then(|| scope.spawn(|| run_chunks(samples, theirs)));
        let a = run_chunks(samples, mine);
        let b = other.map_or(Ok(0), |h| {
            h.join()
                .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
        });
        Ok::<_, SolveError>(a? + b?)
    });
    let lane_steps = match result {
        Ok(n) => n,
        Err(e) => return Some(Err(e)),
    };
    let accs: Vec<&GlsAccumulator<M, P>> = chunks.iter().map(|c| &c.acc).collect();
    let eq = merge_chain(&accs);
    let span = chunks[1..].iter().fold(chunks[0].pass.span, |span, c| {
        Span::joined(&span, &c.pass.span, &samples[c.start])
    });
    Some(Ok(Split {
        equations: eq,
        span,
        chunks: k,
        lane_steps,
    }))
}

/// An accumulate pass: the equations and the span.
fn accumulate<S: SampleSource>(
    input: &SessionInput<S>,
    work: &Work,
    layout: &Layout,
    compensation: Option<&EncoderError>,
    noise: IncrementNoise,
    unweighted: bool,
) -> Result<(NormalEquations, Span), SolveError> {
    let kind = PassKind::Accumulate { noise, unweighted };
    match run_pass(input, work, layout, compensation, kind)? {
        (PassOutput::Equations(e), span) => Ok((e, span)),
        _ => Err(SolveError::Singular("internal: wrong pass".into())),
    }
}

/// A residual pass against `x`: the residual statistics.
fn residuals<S: SampleSource>(
    input: &SessionInput<S>,
    work: &Work,
    layout: &Layout,
    compensation: Option<&EncoderError>,
    x: &DVector<f64>,
) -> Result<ResidualStats, SolveError> {
    match run_pass(input, work, layout, compensation, PassKind::Residuals { x })? {
        (PassOutput::Residuals(r), _) => Ok(r),
        _ => Err(SolveError::Singular("internal: wrong pass".into())),
    }
}

/// Solve one or more sessions of one setup.
pub fn solve<S: SampleSource>(
    inputs: &[SessionInput<S>],
    opts: &SolveOptions,
) -> Result<Solution, SolveError> {
    if inputs.is_empty() {
        return Err(SolveError::Singular("no sessions given".into()));
    }
    check_same_setup(inputs)?;
    match opts.method {
        Method::Paper => paper::solve_paper(inputs, opts),
        Method::Gls => solve_gls(inputs, opts),
    }
}

fn check_same_setup<S>(inputs: &[SessionInput<S>]) -> Result<(), SolveError> {
    let first = &inputs[0];
    for other in &inputs[1..] {
        let same = first.meta.site.latitude_deg == other.meta.site.latitude_deg
            && first.meta.rlg.sensitive_axis_elevation_deg
                == other.meta.rlg.sensitive_axis_elevation_deg
            && first.meta.rlg.axis_azimuth_offset_deg == other.meta.rlg.axis_azimuth_offset_deg
            && first.meta.site.reference_azimuth_deg == other.meta.site.reference_azimuth_deg;
        if !same {
            return Err(SolveError::Data {
                session: other.name.clone(),
                message: format!(
                    "its latitude, sensitive-axis elevation, axis offset or reference azimuth differs from {}: a joint solve needs one setup (the base must not have been turned)",
                    first.name
                ),
            });
        }
    }
    Ok(())
}

/// Per-session preparation: the span, the noise levels (from the session, or estimated from a
/// first fit's residuals) and the whole-revolution window.
fn prepare<S: SampleSource>(
    input: &SessionInput<S>,
    opts: &SolveOptions,
    need_span: bool,
    warnings: &mut Vec<String>,
) -> Result<Work, SolveError> {
    let setup = Setup::from_meta(&input.meta);
    let q0 = prior_diff_var(&input.meta, &setup);
    let known_arw = input.meta.rlg.angle_random_walk_deg_per_sqrt_h;
    let prior = IncrementNoise {
        arw_var_rad2_per_s: known_arw
            .map(|n| crate::model::arw_rad_per_sqrt_s(n).powi(2))
            .unwrap_or(0.0),
        diff_var_rad2: q0,
    };
    let mut work = Work {
        setup,
        noise: prior,
        noise_source: if known_arw.is_some() {
            "session"
        } else {
            "estimated"
        },
        span: Span::default(),
        span_known: true,
        angle_limit_deg: None,
    };
    let layout = Layout {
        harmonics: 0,
        bias: true,
        drift: opts.drift,
    };
    let cal = opts.calibration.as_ref();
    let span = if known_arw.is_none() {
        let (eq, span) = accumulate(input, &work, &layout, cal, prior, false)?;
        let (x, _) = solve_normal(&eq.n, &eq.b).ok_or_else(|| SolveError::Data {
            session: input.name.clone(),
            message: format!(
                "the fit is singular ({} samples: too few, or the table did not turn?)",
                span.n
            ),
        })?;
        let stats = residuals(input, &work, &layout, cal, &x)?;
        match stats.estimate(q0) {
            Some(est) => work.noise = est,
            None => {
                work.noise_source = "assumed none (too few samples to estimate)";
                warnings.push(format!(
                    "{}: too few samples ({}) to estimate the random walk; assuming none (σ is then optimistic)",
                    input.name, span.n
                ))
            }
        }
        span
    } else if need_span {
        let mut span = Span::default();
        for s in input.source.pass()? {
            span.push(&s?);
        }
        span
    } else {
        // Nothing before the final pass needs the span: it is taken from that pass.
        work.span_known = false;
        Span::default()
    };
    if work.span_known {
        check_span(&span, &input.name, warnings)?;
    }
    work.span = span;
    Ok(work)
}

/// Checks on a session's samples: enough of them, and no pulse resonance.
fn check_span(span: &Span, name: &str, warnings: &mut Vec<String>) -> Result<(), SolveError> {
    if span.n < 3 {
        return Err(SolveError::Data {
            session: name.to_owned(),
            message: format!("only {} samples: at least 3 are needed", span.n),
        });
    }
    let (distance, q) = span.pulse_resonance();
    if distance < 0.02 {
        let what = if q == 1 {
            "a near-whole number of".to_string()
        } else {
            format!("close to a whole number of 1/{q}")
        };
        warnings.push(format!(
            "{name}: the table moves {what} pulses per sample ({:.3}); quantization error is then slow and not averaged out: change the rate by a few percent",
            span.counts as f64 / (span.n - 1) as f64
        ));
    }
    Ok(())
}

/// Harmonics the noise-estimation fit of a bidirectional solve removes from its residuals.
const NOISE_HARMONICS: usize = 8;

/// How a per-session layout maps into a joint parameter vector: the Earth and harmonic columns
/// are shared, bias and drift are per session.
struct JointLayout {
    layout: Layout,
    shared: usize,
    local: usize,
    sessions: usize,
}

impl JointLayout {
    fn new(layout: Layout, sessions: usize) -> Self {
        let shared = 2 + 2 * layout.harmonics;
        JointLayout {
            layout,
            shared,
            local: layout.columns() - shared,
            sessions,
        }
    }

    fn params(&self) -> usize {
        self.shared + self.local * self.sessions
    }

    /// Index in the joint vector of column `j` of session `si`.
    fn global(&self, si: usize, j: usize) -> usize {
        if j < self.shared {
            j
        } else {
            self.shared + si * self.local + (j - self.shared)
        }
    }

    /// Session `si`'s parameter vector, in its own column order.
    fn local(&self, x: &DVector<f64>, si: usize) -> DVector<f64> {
        DVector::from_fn(self.layout.columns(), |j, _| x[self.global(si, j)])
    }
}

/// Accumulate every session with its own noise and solve jointly.
#[allow(clippy::type_complexity)]
fn joint_fit<S: SampleSource>(
    inputs: &[SessionInput<S>],
    works: &[Work],
    joint: &JointLayout,
    compensation: Option<&EncoderError>,
) -> Result<(DVector<f64>, DMatrix<f64>, Vec<(NormalEquations, Span)>), SolveError> {
    let p = joint.params();
    let cols = joint.layout.columns();
    let mut big_n = DMatrix::zeros(p, p);
    let mut big_b = DVector::zeros(p);
    let mut per_session = Vec::with_capacity(works.len());
    for (si, (input, work)) in inputs.iter().zip(works).enumerate() {
        let (eq, span) = accumulate(input, work, &joint.layout, compensation, work.noise, true)?;
        for i in 0..cols {
            big_b[joint.global(si, i)] += eq.b[i];
            for j in 0..cols {
                big_n[(joint.global(si, i), joint.global(si, j))] += eq.n[(i, j)];
            }
        }
        per_session.push((eq, span));
    }
    let (x, cov) = solve_normal(&big_n, &big_b).ok_or_else(|| {
        SolveError::Singular(
            "the regressors cannot be told apart (too little data, or a direction missing)".into(),
        )
    })?;
    Ok((x, cov, per_session))
}

/// The angle window (deg) of the whole revolutions in `revs` revolutions. A run of exactly N
/// revolutions measures N·360° less a little encoder noise: 0.001 rev (0.36°) of slack keeps it
/// at N instead of cutting it to N − 1.
fn whole_revolutions_deg(revs: f64) -> f64 {
    (revs + 1e-3).floor() * 360.0 + 0.36
}

/// Restrict a session to whole revolutions, or warn that it is not made of them.
fn apply_window(
    work: &mut Work,
    name: &str,
    trim: bool,
    warnings: &mut Vec<String>,
) -> Result<(), SolveError> {
    let revs = work.span.revolutions();
    if trim {
        if whole_revolutions_deg(revs) < 360.0 {
            return Err(SolveError::Data {
                session: name.to_owned(),
                message: format!("only {revs:.3} revolutions: cannot trim to whole revolutions"),
            });
        }
        work.angle_limit_deg = Some(whole_revolutions_deg(revs));
    } else if (revs - revs.round()).abs() > 0.02 {
        warnings.push(format!(
            "{name}: {revs:.2} revolutions, not whole: unmodelled encoder harmonics leak into the azimuth (--whole-revolutions trims)"
        ));
    }
    Ok(())
}

fn solve_gls<S: SampleSource>(
    inputs: &[SessionInput<S>],
    opts: &SolveOptions,
) -> Result<Solution, SolveError> {
    let mut warnings = Vec::new();
    let need_span = inputs.len() > 1 || opts.whole_revolutions == Some(true);
    let mut works = inputs
        .iter()
        .map(|input| prepare(input, opts, need_span, &mut warnings))
        .collect::<Result<Vec<_>, _>>()?;

    let has_cw = works.iter().any(|w| w.span.direction() == "cw");
    let has_ccw = works.iter().any(|w| w.span.direction() == "ccw");
    let trim = opts.whole_revolutions.unwrap_or(has_cw && has_ccw);
    for (work, input) in works.iter_mut().zip(inputs) {
        apply_window(work, &input.name, trim, &mut warnings)?;
    }
    let harmonics = opts
        .harmonics
        .unwrap_or(if has_cw && has_ccw { 1 } else { 0 });
    if harmonics > 0 && !(has_cw && has_ccw) {
        return Err(SolveError::Singular(format!(
            "estimating {harmonics} encoder harmonic(s) needs sessions in both directions (cw and ccw); the first harmonic cannot be told from the Earth rate otherwise"
        )));
    }
    if harmonics > MAX_HARMONICS {
        return Err(SolveError::Singular(format!(
            "{harmonics} harmonics asked for; at most {MAX_HARMONICS} are supported"
        )));
    }
    let layout = Layout {
        harmonics,
        bias: true,
        drift: opts.drift,
    };
    let joint = JointLayout::new(layout, works.len());

    // With both directions, re-estimate the noise of sessions that do not state it from the
    // residuals of a joint fit with NOISE_HARMONICS encoder harmonics: a fit without them
    // leaves the encoder error in its residuals, where it passes for random walk.
    if has_cw && has_ccw && works.iter().any(|w| w.noise_source == "estimated") {
        let noise_layout = Layout {
            harmonics: harmonics.max(NOISE_HARMONICS),
            ..layout
        };
        let nj = JointLayout::new(noise_layout, works.len());
        let (x, _, _) = joint_fit(inputs, &works, &nj, opts.calibration.as_ref())?;
        for (si, (input, work)) in inputs.iter().zip(works.iter_mut()).enumerate() {
            if work.noise_source != "estimated" {
                continue;
            }
            let xs = nj.local(&x, si);
            let stats = residuals(input, work, &noise_layout, opts.calibration.as_ref(), &xs)?;
            if let Some(est) = stats.estimate(work.noise.diff_var_rad2) {
                work.noise = est;
            }
        }
    }

    // Final pass(es). With harmonics, iterate once more with the estimate compensated, so the
    // encoder error also leaves the regressor angle η.
    let iterations = if harmonics > 0 { 2 } else { 1 };
    let mut extra = EncoderError::default();
    let mut last = None;
    for _ in 0..iterations {
        let compensation = match &opts.calibration {
            Some(c) => add_encoder_errors(c, &extra),
            None => extra.clone(),
        };
        let (x, cov, per_session) = joint_fit(inputs, &works, &joint, Some(&compensation))?;
        // Fold the harmonic estimate into the compensation for the next iteration.
        let step = EncoderError {
            a0_arcsec: 0.0,
            harmonics: (1..=harmonics)
                .map(|k| Harmonic {
                    k: k as u32,
                    sin_arcsec: x[layout.harmonic_col(k)],
                    cos_arcsec: x[layout.harmonic_col(k) + 1],
                })
                .collect(),
        };
        extra = add_encoder_errors(&extra, &step);
        last = Some((x, cov, per_session));
    }
    let (x, cov, per_session) = last.ok_or_else(|| SolveError::Singular("no pass ran".into()))?;
    for ((work, input), (_, span)) in works.iter_mut().zip(inputs).zip(&per_session) {
        if !work.span_known {
            check_span(span, &input.name, &mut warnings)?;
            work.span = *span;
            apply_window(work, &input.name, false, &mut warnings)?;
        }
    }
    // The compensation the final fit's rows were built with (before its own step was folded in).
    let extra_compensation = {
        let last_step = EncoderError {
            a0_arcsec: 0.0,
            harmonics: (1..=harmonics)
                .map(|k| Harmonic {
                    k: k as u32,
                    sin_arcsec: -x[layout.harmonic_col(k)],
                    cos_arcsec: -x[layout.harmonic_col(k) + 1],
                })
                .collect(),
        };
        let e = add_encoder_errors(&extra, &last_step);
        match &opts.calibration {
            Some(c) => add_encoder_errors(c, &e),
            None => e,
        }
    };

    let (azimuth_deg, sigma_arcsec, amplitude) = azimuth_from(&x, &cov);
    let mut sessions = Vec::new();
    for (si, ((input, work), (eq, span))) in inputs.iter().zip(&works).zip(&per_session).enumerate()
    {
        let xs = joint.local(&x, si);
        let rss = eq.unweighted_rss(&xs);
        let bias = layout.bias_col().map(|c| xs[c].to_degrees() * S_PER_H);
        let drift = layout
            .drift_col()
            .map(|c| xs[c].to_degrees() * S_PER_H * S_PER_H);
        let complete = input.meta.is_complete();
        if !complete {
            warnings.push(format!(
                "{}: the recording is marked incomplete",
                input.name
            ));
        }
        let residual_profile = if opts.residual_profile {
            let kind = PassKind::Profile { x: &xs, bins: 72 };
            match run_pass(input, work, &layout, Some(&extra_compensation), kind)? {
                (PassOutput::Profile(p), _) => p,
                _ => Vec::new(),
            }
        } else {
            Vec::new()
        };
        sessions.push(SessionResult {
            residual_profile,
            name: input.name.clone(),
            direction: span.direction().into(),
            samples_used: span.n,
            samples_total: work.span.n,
            duration_s: span.t_last - span.t_first,
            revolutions: span.revolutions(),
            gyro_bias_deg_per_h: bias,
            gyro_drift_deg_per_h2: drift,
            residual_rms_arcsec: (rss / eq.rows.max(1) as f64).sqrt() * ARCSEC_PER_RAD,
            noise: NoiseLevels {
                arw_deg_per_sqrt_h: arw_deg_per_sqrt_h(work.noise.arw_var_rad2_per_s),
                quantization_sigma_arcsec: work.noise.diff_var_rad2.sqrt() * ARCSEC_PER_RAD,
                source: work.noise_source.into(),
            },
            complete,
        });
    }
    let encoder_harmonics = (1..=harmonics)
        .map(|k| {
            let c = layout.harmonic_col(k);
            let h = extra.harmonics.iter().find(|h| h.k == k as u32);
            HarmonicEstimate {
                k: k as u32,
                sin_arcsec: h.map_or(0.0, |h| h.sin_arcsec),
                cos_arcsec: h.map_or(0.0, |h| h.cos_arcsec),
                sin_sigma_arcsec: cov[(c, c)].sqrt(),
                cos_sigma_arcsec: cov[(c + 1, c + 1)].sqrt(),
            }
        })
        .collect();
    Ok(finish(
        Method::Gls,
        inputs,
        &works[0].setup,
        azimuth_deg,
        sigma_arcsec,
        amplitude,
        encoder_harmonics,
        opts.calibration.is_some(),
        sessions,
        warnings,
    ))
}

/// Azimuth (deg, [0,360)), its 1σ (arcsec) and the amplitude from `X = [A cosφ, A sinφ, …]`.
fn azimuth_from(x: &DVector<f64>, cov: &DMatrix<f64>) -> (f64, f64, f64) {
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

#[allow(clippy::too_many_arguments)]
fn finish<S>(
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
        sessions,
        warnings,
    }
}

pub mod paper {
    //! The paper's method, eqs. (5)–(7): plain least squares on `[cos η, −sin η]`.
    use super::*;

    pub(super) fn solve_paper<S: SampleSource>(
        inputs: &[SessionInput<S>],
        opts: &SolveOptions,
    ) -> Result<Solution, SolveError> {
        if inputs.len() != 1 {
            return Err(SolveError::Singular(
                "the paper method solves one session at a time; use --method gls for a joint solve"
                    .into(),
            ));
        }
        let input = &inputs[0];
        let setup = Setup::from_meta(&input.meta);
        let mut pre = Preprocessor::new(setup.clone(), opts.calibration.clone());
        // Pass over the data (one, or two when trimming to whole revolutions).
        let mut limit = None;
        let mut total = None;
        if opts.whole_revolutions == Some(true) {
            let mut span = Span::default();
            for s in input.source.pass()? {
                span.push(&s?);
            }
            let revs = span.revolutions();
            if whole_revolutions_deg(revs) < 360.0 {
                return Err(SolveError::Data {
                    session: input.name.clone(),
                    message: "less than one revolution: cannot trim to whole revolutions".into(),
                });
            }
            limit = Some(whole_revolutions_deg(revs));
            total = Some(span.n);
        }
        let (mut hh, mut hy, mut yy) = ([[0.0f64; 2]; 2], [0.0f64; 2], 0.0f64);
        let mut span = Span::default();
        let mut dt_sum = 0.0;
        let mut first = None;
        for s in input.source.pass()? {
            let s = s?;
            let a0 = *first.get_or_insert(s.angle_deg);
            if limit.is_some_and(|l| (s.angle_deg - a0).abs() > l) {
                break;
            }
            span.push(&s);
            if let Some(inc) = pre.push(&s) {
                let (sn, cs) = (inc.eta_rad + setup.psi_rad).sin_cos();
                let h = [cs, -sn];
                for i in 0..2 {
                    hy[i] += h[i] * inc.y_rad;
                    for j in 0..2 {
                        hh[i][j] += h[i] * h[j];
                    }
                }
                yy += inc.y_rad * inc.y_rad;
                dt_sum += inc.dt_s;
            }
        }
        let n_inc = span.n.saturating_sub(1);
        if n_inc < 3 {
            return Err(SolveError::Data {
                session: input.name.clone(),
                message: format!("only {} samples: at least 4 are needed", span.n),
            });
        }
        let nm = DMatrix::from_fn(2, 2, |i, j| hh[i][j]);
        let b = DVector::from_fn(2, |i, _| hy[i]);
        let (x, inv) = solve_normal(&nm, &b).ok_or_else(|| SolveError::Data {
            session: input.name.clone(),
            message: "the fit is singular: did the table turn?".into(),
        })?;
        let rss = (yy - 2.0 * x.dot(&b) + (x.transpose() * &nm * &x)[(0, 0)]).max(0.0);
        let s2 = rss / (n_inc as f64 - 2.0);
        let cov = inv * s2;
        let (az, sigma, amp_per_sample) = azimuth_from(&x, &cov);
        let mean_dt = dt_sum / n_inc as f64;
        let mut warnings = Vec::new();
        let complete = input.meta.is_complete();
        if !complete {
            warnings.push(format!(
                "{}: the recording is marked incomplete",
                input.name
            ));
        }
        let session = SessionResult {
            name: input.name.clone(),
            direction: span.direction().into(),
            samples_used: span.n,
            samples_total: total.unwrap_or(span.n),
            duration_s: span.t_last - span.t_first,
            revolutions: span.revolutions(),
            gyro_bias_deg_per_h: None,
            gyro_drift_deg_per_h2: None,
            residual_profile: Vec::new(),
            residual_rms_arcsec: s2.sqrt() * ARCSEC_PER_RAD,
            noise: NoiseLevels {
                arw_deg_per_sqrt_h: arw_deg_per_sqrt_h(s2 / mean_dt),
                quantization_sigma_arcsec: 0.0,
                source: "paper method: the whole residual taken as white noise".into(),
            },
            complete,
        };
        Ok(finish(
            Method::Paper,
            inputs,
            &setup,
            az,
            sigma,
            amp_per_sample / mean_dt,
            Vec::new(),
            opts.calibration.is_some(),
            vec![session],
            warnings,
        ))
    }
}

/// A running azimuth estimate while a run records: the GLS accumulated sample by sample, with
/// the noise the session states (or quantization only), solved on demand. For progress
/// displays; the final result comes from [`solve`].
pub struct LiveEstimate {
    rows: RowBuilder,
    acc: GlsAccumulator<5, 8>,
    row: [f64; 8],
}

impl LiveEstimate {
    /// `compensation`: the encoder calibration the final solve will apply.
    pub fn new(meta: &SessionMeta, compensation: Option<EncoderError>) -> Self {
        let setup = Setup::from_meta(meta);
        let noise = IncrementNoise {
            arw_var_rad2_per_s: meta
                .rlg
                .angle_random_walk_deg_per_sqrt_h
                .map_or(0.0, |n| crate::model::arw_rad_per_sqrt_s(n).powi(2)),
            diff_var_rad2: prior_diff_var(meta, &setup),
        };
        let layout = Layout {
            harmonics: 0,
            bias: true,
            drift: true,
        };
        LiveEstimate {
            rows: RowBuilder::new(setup, layout, compensation),
            acc: GlsAccumulator::new(noise, false),
            row: [0.0; 8],
        }
    }

    #[inline]
    pub fn push(&mut self, s: &Sample) {
        if let Some(dt) = self.rows.push::<5, 8>(s, &mut self.row) {
            self.acc.push::<false>(&self.row, dt);
        }
    }

    /// Azimuth (deg) and formal σ (arcsec) so far, once the data can tell.
    pub fn estimate(&self) -> Option<(f64, f64)> {
        if self.acc.rows() < 100 {
            return None;
        }
        let eq = self.acc.equations();
        let (x, cov) = solve_normal(&eq.n, &eq.b)?;
        let (az, sigma, _) = azimuth_from(&x, &cov);
        Some((az, sigma))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// All rows of a pass, through the portable `fill` or the four-lane one.
    fn rows_of<const M: usize, const P: usize>(
        work: &Work,
        samples: &[Sample],
        vector: bool,
    ) -> (Vec<[f64; P]>, Vec<f64>, Span) {
        let layout = Layout::with_bias_for_row_len(M);
        let pass = RowPass::<M, P>::new(work, &layout, None);
        let mut feed = Feed::new(&pass, samples.iter().map(|s| Ok(*s)));
        let (mut rows, mut dts) = (vec![], vec![]);
        let mut block = [[0.0; P]; gls::ROW_BLOCK];
        let mut block_dts = [0.0; gls::ROW_BLOCK];
        loop {
            let k = if vector {
                #[cfg(target_arch = "x86_64")]
                // SAFETY: the caller checked the CPU.
                unsafe {
                    feed.fill_m_avx2::<M, P>(&mut block, &mut block_dts)
                }
                #[cfg(not(target_arch = "x86_64"))]
                feed.fill_m::<M, P>(&mut block, &mut block_dts)
            } else {
                feed.fill_m::<M, P>(&mut block, &mut block_dts)
            };
            if k == 0 {
                break;
            }
            rows.extend_from_slice(&block[..k]);
            dts.extend_from_slice(&block_dts[..k]);
        }
        (rows, dts, feed.span)
    }

    /// The four-lane row builder gives the row-by-row builder's rows to rounding, with and
    /// without drift and mount offset, over re-anchoring points and a trimmed window.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn four_lane_rows_match_row_by_row() {
        use std::arch::is_x86_feature_detected as has;
        if !(has!("avx2") && has!("fma")) {
            eprintln!("no AVX2 + FMA here: nothing to compare");
            return;
        }
        fn compare<const M: usize, const P: usize>(work: &Work, samples: &[Sample]) {
            let (ra, da, sa) = rows_of::<M, P>(work, samples, false);
            let (rb, db, sb) = rows_of::<M, P>(work, samples, true);
            assert_eq!(ra.len(), rb.len(), "M = {M}");
            assert_eq!((sa.n, sa.counts, sa.t_last), (sb.n, sb.counts, sb.t_last));
            for j in 0..M {
                let scale = ra.iter().map(|r| r[j].abs()).fold(0.0, f64::max);
                for (i, (a, b)) in ra.iter().zip(&rb).enumerate() {
                    assert!(
                        (a[j] - b[j]).abs() <= 1e-12 * scale,
                        "M = {M}, row {i}, column {j}: {} vs {}",
                        a[j],
                        b[j]
                    );
                }
            }
            assert!(da.iter().zip(&db).all(|(a, b)| (a - b).abs() <= 1e-15));
        }
        for (psi_deg, limit_deg) in [(0.0, None), (7.5, None), (0.0, Some(100.0))] {
            let mut sc = crate::simulate::Scenario::default();
            sc.sampling.duration_s = 12.0;
            sc.rlg.axis_azimuth_offset_deg = psi_deg;
            let samples = simulated(&sc);
            let work = Work {
                setup: Setup::from_meta(&sc.session_meta()),
                noise: IncrementNoise {
                    arw_var_rad2_per_s: 0.0,
                    diff_var_rad2: 1.0,
                },
                noise_source: "test",
                span: Span::default(),
                angle_limit_deg: limit_deg,
                span_known: true,
            };
            compare::<5, 8>(&work, &samples);
            compare::<4, 4>(&work, &samples);
        }
    }

    /// The samples of a simulated run.
    fn simulated(sc: &crate::simulate::Scenario) -> Vec<Sample> {
        crate::simulate::Simulator::new(sc)
            .map(|s| s.sample())
            .collect()
    }

    /// A pass's working state for a simulated run, with the noise and window given.
    fn test_work(
        sc: &crate::simulate::Scenario,
        noise: IncrementNoise,
        angle_limit_deg: Option<f64>,
    ) -> Work {
        Work {
            setup: Setup::from_meta(&sc.session_meta()),
            noise,
            noise_source: "test",
            span: Span::default(),
            angle_limit_deg,
            span_known: true,
        }
    }

    /// A pass split into chunks (in vector lanes where it can) gives the one-pass equations
    /// to rounding and the same span: with and without drift, mount offset, either direction,
    /// over steps the lanes do not take, with a trimmed window, and without random walk (two
    /// chunks, no lanes).
    #[test]
    fn split_pass_matches_one_pass() {
        struct Case {
            name: &'static str,
            drift: bool,
            psi_deg: f64,
            ccw: bool,
            /// Random walk σ² (rad²/s).
            arw: f64,
            glitches: bool,
            limit_deg: Option<f64>,
            /// Sampling period (s), run length (s), rate (°/s).
            period_s: f64,
            duration_s: f64,
            rate_dps: f64,
        }
        let base = Case {
            name: "plain",
            drift: true,
            psi_deg: 0.0,
            ccw: false,
            arw: 2.0e-12,
            glitches: false,
            limit_deg: None,
            period_s: 0.001,
            duration_s: 90.0,
            rate_dps: 10.0,
        };
        let cases = [
            Case { ..base },
            Case {
                name: "no drift, offset, ccw",
                drift: false,
                psi_deg: 7.5,
                ccw: true,
                ..base
            },
            Case {
                name: "glitches",
                glitches: true,
                ..base
            },
            Case {
                name: "window",
                limit_deg: Some(600.0),
                ..base
            },
            Case {
                name: "no random walk",
                arw: 0.0,
                ..base
            },
            // σ²T/q ≈ 0.02 over a chunk of 11 s: just above the floor for lanes.
            Case {
                name: "little random walk",
                arw: 8.0e-16,
                ..base
            },
            // 30 °/s at 100 Hz: every step too large for the lanes; the block loops take over.
            Case {
                name: "steps too large",
                period_s: 0.01,
                duration_s: 600.0,
                rate_dps: 30.0,
                ..base
            },
        ];
        for case in cases {
            let mut sc = crate::simulate::Scenario::default();
            sc.sampling.duration_s = case.duration_s;
            sc.sampling.period_s = case.period_s;
            sc.turntable.rate_dps = case.rate_dps;
            sc.rlg.axis_azimuth_offset_deg = case.psi_deg;
            if case.ccw {
                sc.turntable.direction = crate::simulate::Direction::Ccw;
            }
            let mut samples = simulated(&sc);
            if case.glitches {
                // A jump the lanes leave to the row-by-row builder, and an outsize count.
                let sign = if case.ccw { -1.0 } else { 1.0 };
                for s in &mut samples[30_001..] {
                    s.angle_deg += 0.5 * sign;
                }
                samples[61_234].counts += 1 << 26;
            }
            let noise = IncrementNoise {
                arw_var_rad2_per_s: case.arw,
                diff_var_rad2: 4.3e-13,
            };
            let work = test_work(&sc, noise, case.limit_deg);
            let layout = Layout {
                harmonics: 0,
                bias: true,
                drift: case.drift,
            };
            compare_split(
                case.name,
                &samples,
                &work,
                &layout,
                !case.glitches,
                (case.period_s == 0.001).then_some(case.arw > 0.0),
            );
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(10))]

        /// The same for random runs: rate, direction, mount offset, drift column, noise level
        /// given to the solver, jumps, outsize counts and a gap in time anywhere, a window or
        /// none.
        #[test]
        fn split_pass_matches_one_pass_for_random_runs(
            samples_n in 57_000usize..66_000,
            rate_dps in 3.0f64..30.0,
            ccw: bool,
            psi_deg in -180.0f64..180.0,
            drift: bool,
            log_arw in -16.0f64..-10.0,
            jumps in proptest::collection::vec((0.0f64..1.0, 0.05f64..2.0), 0..3),
            outsize in proptest::collection::vec(0.0f64..1.0, 0..2),
            gap in proptest::option::of((0.0f64..1.0, 0.01f64..100.0)),
            window_fraction in proptest::option::of(0.93f64..1.0),
        ) {
            let mut sc = crate::simulate::Scenario::default();
            sc.sampling.duration_s = (samples_n - 1) as f64 * sc.sampling.period_s;
            sc.turntable.rate_dps = rate_dps;
            sc.rlg.axis_azimuth_offset_deg = psi_deg;
            sc.rlg.angle_random_walk_deg_per_sqrt_h = 0.003;
            if ccw {
                sc.turntable.direction = crate::simulate::Direction::Ccw;
            }
            let mut samples = simulated(&sc);
            let n = samples.len();
            let sign = if ccw { -1.0 } else { 1.0 };
            for &(at, deg) in &jumps {
                for s in &mut samples[1 + (at * (n - 2) as f64) as usize..] {
                    s.angle_deg += sign * deg;
                }
            }
            for &at in &outsize {
                samples[1 + (at * (n - 2) as f64) as usize].counts += 1 << 25;
            }
            if let Some((at, gap_s)) = gap {
                for s in &mut samples[1 + (at * (n - 2) as f64) as usize..] {
                    s.t_s += gap_s;
                }
            }
            let span_deg = (samples[n - 1].angle_deg - samples[0].angle_deg).abs();
            let noise = IncrementNoise {
                arw_var_rad2_per_s: 10f64.powf(log_arw),
                diff_var_rad2: 4.3e-13,
            };
            let work = test_work(&sc, noise, window_fraction.map(|f| f * span_deg));
            let layout = Layout { harmonics: 0, bias: true, drift };
            // Lanes where a chunk of an eighth has walk enough (a window makes it shorter:
            // no claim then).
            let chunk_s = (samples[n - 1].t_s - samples[0].t_s) / 8.0;
            let enough = noise.arw_var_rad2_per_s * chunk_s
                >= gls::MIDDLE_CHUNK_MIN_WALK * noise.diff_var_rad2;
            let expect = (window_fraction.is_none() && gap.is_none() && enough).then_some(true);
            let clean = jumps.is_empty() && outsize.is_empty();
            compare_split("random run", &samples, &work, &layout, clean, expect);
        }
    }

    /// Check that the split pass of `samples` gives the one-pass equations, solution, span
    /// and (for `clean` data) residual RMS; `expect_lanes`: whether the lanes must have taken
    /// it. Data with outliers (jumps, outsize counts) are not `clean`: the outliers pull the
    /// solution off, and rounding grows with it.
    fn compare_split(
        name: &str,
        samples: &[Sample],
        work: &Work,
        layout: &Layout,
        clean: bool,
        expect_lanes: Option<bool>,
    ) {
        // Outliers pull the solution far off, and rounding scales with it.
        let (tol, rel) = if clean { (1e-6, 0.0) } else { (1e-4, 1e-8) };
        fn both<const M: usize, const P: usize>(
            samples: &[Sample],
            work: &Work,
            layout: &Layout,
            noise: IncrementNoise,
        ) -> (NormalEquations, Span, Split) {
            let mut pass = RowPass::<M, P>::new(work, layout, None);
            let mut acc = GlsAccumulator::<M, P>::new(noise, true);
            accumulate_rows(&mut pass, samples.iter().map(|s| Ok(*s)), &mut acc).unwrap();
            let setup = ChunkSetup {
                work,
                layout,
                compensation: None,
                noise,
                unweighted: true,
            };
            let split = accumulate_split::<M, P>(samples, &setup)
                .expect("long enough to split")
                .unwrap();
            (acc.equations(), pass.span, split)
        }
        let (one, span, split) = if layout.drift {
            both::<5, 8>(samples, work, layout, work.noise)
        } else {
            both::<4, 4>(samples, work, layout, work.noise)
        };
        let rows = one.rows;
        assert_eq!(split.equations.rows, rows, "{name}");
        assert_eq!(
            (span.n, span.counts, span.t_first, span.t_last),
            (
                split.span.n,
                split.span.counts,
                split.span.t_first,
                split.span.t_last
            ),
            "{name}"
        );
        assert_eq!(span.angle_last_deg, split.span.angle_last_deg, "{name}");
        // The lanes took (nearly) every row where they could.
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            if let Some(true) = expect_lanes {
                assert!(split.chunks >= 4, "{name}: {} chunks", split.chunks);
                assert!(
                    4 * split.lane_steps + 64 >= rows,
                    "{name}: {} lane steps for {rows} rows",
                    split.lane_steps
                );
            } else if let Some(false) = expect_lanes {
                assert!(split.chunks <= 2, "{name}: {} chunks", split.chunks);
            }
        }
        let p = one.n.nrows();
        for i in 0..p {
            for j in 0..p {
                let scale = (one.n[(i, i)] * one.n[(j, j)]).sqrt();
                let d = (one.n[(i, j)] - split.equations.n[(i, j)]).abs();
                assert!(
                    d <= 1e-9 * scale,
                    "{name}: N[{i},{j}] {} vs {}",
                    one.n[(i, j)],
                    split.equations.n[(i, j)]
                );
            }
        }
        let (x1, cov) = solve_normal(&one.n, &one.b).unwrap();
        let (x2, _) = solve_normal(&split.equations.n, &split.equations.b).unwrap();
        for i in 0..p {
            let sigma = cov[(i, i)].sqrt();
            assert!(
                (x1[i] - x2[i]).abs() <= tol * sigma + rel * x1[i].abs(),
                "{name}: x[{i}] {} vs {} (σ {sigma})",
                x1[i],
                x2[i]
            );
        }
        // The residual sums are over every row in both.
        let (r1, r2) = (one.unweighted_rss(&x1), split.equations.unweighted_rss(&x2));
        assert!((r1 / r2 - 1.0).abs() < 1e-6, "{name}: RSS {r1} vs {r2}");
    }

    /// The residual RSS is the sum over every row, exactly, through the split pass: near a
    /// pulse resonance (72.0 and 38.5 pulses a sample: the quantization residual is a few rare
    /// one-pulse jumps, or alternates) and across a gap in time (one row of a minute). A
    /// subsample of rows gets these wrong (by 7 % at 72.0 pulses a sample with every 8th row).
    #[test]
    fn residual_rss_is_the_sum_over_every_row() {
        for (rate_dps, gap_s) in [(18.64, 0.0), (9.967, 0.0), (10.0, 60.0)] {
            let mut sc = crate::simulate::Scenario::default();
            sc.sampling.duration_s = 90.0;
            sc.turntable.rate_dps = rate_dps;
            let mut samples = simulated(&sc);
            for s in &mut samples[20_003..] {
                s.t_s += gap_s;
            }
            let noise = IncrementNoise {
                arw_var_rad2_per_s: 2e-12,
                diff_var_rad2: 4.3e-13,
            };
            let work = test_work(&sc, noise, None);
            let layout = Layout::with_bias_for_row_len(4);
            let setup = ChunkSetup {
                work: &work,
                layout: &layout,
                compensation: None,
                noise,
                unweighted: true,
            };
            let split = accumulate_split::<4, 4>(&samples, &setup).unwrap().unwrap();
            let eq = split.equations;
            let (x, _) = solve_normal(&eq.n, &eq.b).unwrap();
            let mut direct = 0.0;
            let mut pass = RowPass::<4, 4>::new(&work, &layout, None);
            pass.run(&samples, |v, _, _| {
                let r = v[3] - v[0] * x[0] - v[1] * x[1] - v[2] * x[2];
                direct += r * r;
            })
            .unwrap();
            let rss = eq.unweighted_rss(&x);
            assert!(
                (rss / direct - 1.0).abs() < 1e-6,
                "{rate_dps} °/s, gap {gap_s} s: RSS {rss} from the sums, {direct} row by row"
            );
        }
    }

    /// The live estimate, fed the whole run, is the final solve (same noise, same model).
    #[test]
    fn live_estimate_converges_to_the_solve() {
        let mut sc = crate::simulate::Scenario::default();
        sc.sampling.duration_s = 72.0;
        sc.rlg.angle_random_walk_deg_per_sqrt_h = 0.003;
        sc.rlg.declare_arw_in_session = true;
        let samples = simulated(&sc);
        let mut live = LiveEstimate::new(&sc.session_meta(), None);
        assert!(live.estimate().is_none());
        for s in &samples {
            live.push(s);
        }
        let (az, sigma) = live.estimate().unwrap();
        let input = SessionInput {
            name: "x".into(),
            meta: sc.session_meta(),
            source: samples,
        };
        let sol = solve(&[input], &SolveOptions::default()).unwrap();
        assert!(
            (az - sol.azimuth_deg).abs() < 1e-9,
            "{az} vs {}",
            sol.azimuth_deg
        );
        assert!((sigma / sol.azimuth_sigma_arcsec - 1.0).abs() < 1e-6);
    }

    /// Residuals made of white noise (variance s per sample) plus differenced white noise
    /// (variance q): the block-variance estimate recovers s.
    #[test]
    fn noise_estimate_separates_random_walk_from_quantization() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for (s, q) in [
            (7.6e-16f64, 4.26e-13f64),
            (1e-14, 4.26e-13),
            (0.0, 4.26e-13),
        ] {
            let mut stats = ResidualStats::new();
            let mut e_prev: f64 = rng.sample(rand_distr::StandardNormal);
            for _ in 0..600_000 {
                let w: f64 = rng.sample(rand_distr::StandardNormal);
                let e: f64 = rng.sample(rand_distr::StandardNormal);
                let r = w * f64::sqrt(s) + (e - e_prev) * q.sqrt();
                e_prev = e;
                stats.push(r, 0.001);
            }
            let est = stats.estimate(q).unwrap();
            let s_est = est.arw_var_rad2_per_s * 0.001;
            if s > 0.0 {
                assert!((s_est / s - 1.0).abs() < 0.3, "s {s_est} vs {s}");
            } else {
                assert!(s_est < 2e-17, "s {s_est}");
            }
        }
    }
}
