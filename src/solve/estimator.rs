//! The GLS estimator: per-session preparation (span, noise, window), the joint fit over
//! sessions, the η-iteration with estimated harmonics; and [`solve`], which picks the method.

use super::decimate::Decimated;
use super::noise::{arw_deg_per_sqrt_h, prior_white_term, GivenArw};
use super::noise_spectrum::{self, held_stride, SpectralNoise};
use super::passes::{accumulate, residuals, run_pass, PassKind, PassOutput, Work};
use super::preprocess::Setup;
use super::rows::Layout;
use super::solution::{azimuth_from, finish};
use super::span::{whole_revolutions_deg, Span};
use super::tilt::{combined_tilt, Untilt};
use super::whitening::{solve_normal, IncrementNoise, NormalEquations, RmsSums};
use super::{
    paper, HarmonicEstimate, Method, NoiseLevels, NoiseSource, SampleSource, SessionInput,
    SessionResult, Solution, SolveError, SolveOptions, TiltCompensation, DEFAULT_HARMONICS,
    MAX_HARMONICS,
};
use crate::cores;
use crate::model::{Direction, EncoderError, Harmonic, ARCSEC_PER_RAD, S_PER_H};
use nalgebra::{DMatrix, DVector};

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

/// Solve one or more sessions of one setup.
pub fn solve<S: SampleSource>(
    inputs: &[SessionInput<S>],
    opts: &SolveOptions,
) -> Result<Solution, SolveError> {
    if inputs.is_empty() {
        return Err(SolveError::NoSessions);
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
            return Err(SolveError::MismatchedSetup {
                session: other.name.clone(),
                first: first.name.clone(),
            });
        }
    }
    Ok(())
}

/// Per-session preparation: the span, the noise levels (from the session, or estimated from a
/// first fit's residuals) and the whole-revolution window. `known_span` is the span when a pass
/// already took it; `estimate_jointly` leaves an unstated noise level at its prior for the
/// joint fit with harmonics to estimate (`solve_gls`), instead of fitting the session alone.
fn prepare<S: SampleSource>(
    input: &SessionInput<S>,
    opts: &SolveOptions,
    need_span: bool,
    known_span: Option<Span>,
    estimate_jointly: bool,
    warnings: &mut Vec<String>,
) -> Result<Work, SolveError> {
    let setup = Setup::from_meta(&input.meta);
    let white = prior_white_term(&input.meta, &setup);
    let q0 = white.q_rad2;
    let given = GivenArw::of(&input.meta);
    let prior = IncrementNoise {
        arw_var_rad2_per_s: given.map_or(0.0, |g| g.var_rad2_per_s()),
        diff_var_rad2: q0,
    };
    let mut work = Work {
        setup,
        noise: prior,
        noise_source: given.map_or(NoiseSource::Estimated, |g| g.source),
        noise_sigma_factor: given.map_or(1.0, |g| g.sigma_factor()),
        walk_relative_sigma: given.and_then(|g| g.walk_relative_sigma),
        span: Span::default(),
        span_known: true,
        window_rows: None,
        angle_limit_deg: None,
    };
    let layout = Layout {
        harmonics: 0,
        bias: true,
        drift: opts.drift,
    };
    let cal = opts.calibration.as_ref();
    let span = if given.is_none() && !estimate_jointly {
        // The span first: it sets the decimation of the first fit, which (as the joint noise
        // fit) only needs parameters good enough to take the Earth term out of the residuals
        // (decimate.rs); the residuals are then the whole session's.
        let span = known_span.map_or_else(|| session_span(input), Ok)?;
        work.span = span;
        let rows = span.n.saturating_sub(1);
        // The residual spectrum's FFT planned meanwhile (its length is known now).
        noise_spectrum::plan_ahead(rows, rows);
        let eq = match Decimated::new(&input.source, &span, work.angle_limit_deg) {
            Some(source) => {
                let decimated = SessionInput {
                    name: input.name.clone(),
                    meta: input.meta.clone(),
                    source,
                };
                accumulate(&decimated, &work, &layout, cal, prior, RmsSums::None)?.0
            }
            None => accumulate(input, &work, &layout, cal, prior, RmsSums::None)?.0,
        };
        let (x, _) = solve_normal(&eq.n, &eq.b).ok_or_else(|| SolveError::SingularSession {
            session: input.name.clone(),
            samples: span.n,
        })?;
        match estimate_noise(input, &work, &layout, cal, &x)? {
            Some(est) => take_estimate(&mut work, &est),
            None => no_estimate(&mut work, &input.name, span.n, warnings),
        }
        span
    } else if let Some(span) = known_span {
        span
    } else if need_span {
        session_span(input)?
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

/// A session's noise from the spectrum of its residuals against a first fit's parameters `x`
/// (in `layout`'s columns, rows compensated by `cal`); `None` when the session is too short
/// for an estimate. The residuals are taken at the stride the series is held at (pairs for a
/// 10-min session at 1 kHz), from the session decimated to it: the same sums, half the rows to
/// build.
fn estimate_noise<S: SampleSource>(
    input: &SessionInput<S>,
    work: &Work,
    layout: &Layout,
    cal: Option<&EncoderError>,
    x: &DVector<f64>,
) -> Result<Option<SpectralNoise>, SolveError> {
    let rows = work.span.n.saturating_sub(1);
    let series = residuals(input, work, layout, cal, x, held_stride(rows))?;
    let white = prior_white_term(&input.meta, &work.setup);
    let started = std::time::Instant::now();
    let estimate = noise_spectrum::estimate(&series, white, work.span.revolutions());
    tracing::debug!(
        session = input.name,
        "noise from the residual spectrum: {:.1} ms",
        started.elapsed().as_secs_f64() * 1e3
    );
    Ok(estimate)
}

/// The span of a session, by a pass over its samples (over the slice when they are in
/// memory: a source that scans for outliers on its first pass scans a slice at once, on both
/// cores, and a pass sample by sample on one).
fn session_span<S: SampleSource>(input: &SessionInput<S>) -> Result<Span, SolveError> {
    if let Some(samples) = input.source.as_slice() {
        return Ok(Span::of_slice(samples));
    }
    let mut span = Span::default();
    for s in input.source.pass()? {
        span.push(&s?);
    }
    Ok(span)
}

/// The warning and source when a session is too short for its noise to be estimated.
fn no_estimate(work: &mut Work, name: &str, samples: u64, warnings: &mut Vec<String>) {
    work.noise_source = NoiseSource::AssumedNone;
    warnings.push(format!(
        "{name}: too few samples ({samples}) to estimate the random walk; assuming none (σ is then optimistic)"
    ))
}

/// Use an estimated noise level: the fit's noise, and how it widens the σ.
fn take_estimate(work: &mut Work, est: &SpectralNoise) {
    work.noise = est.noise;
    work.noise_sigma_factor = est.sigma_factor;
    work.walk_relative_sigma = Some(est.walk_relative_sigma);
}

/// Checks on a session's samples: enough of them, and no pulse resonance.
fn check_span(span: &Span, name: &str, warnings: &mut Vec<String>) -> Result<(), SolveError> {
    if span.n < 3 {
        return Err(SolveError::TooFewSamples {
            session: name.to_owned(),
            samples: span.n,
            needed: 3,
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

/// Encoder harmonics a bidirectional solve fits unless told otherwise, as `calibrate` does
/// (and its noise-estimation fit removes from its residuals): left in, the higher harmonics
/// pass into the azimuth; fitted, they cost little σ (each is modulated at k times the table
/// rate, far from the Earth term).
const JOINT_HARMONICS: usize = DEFAULT_HARMONICS;
const _: () = assert!(JOINT_HARMONICS <= MAX_HARMONICS);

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

/// A joint fit's parameters, their covariance, and each session's equations and span.
type JointFit = (DVector<f64>, DMatrix<f64>, Vec<(NormalEquations, Span)>);

/// Accumulate every session with its own noise and solve jointly; `rms(si)` says what is
/// summed for session `si`'s residual RMS.
fn joint_fit<'a, S: SampleSource>(
    inputs: &[SessionInput<S>],
    works: &[Work],
    joint: &JointLayout,
    compensation: Option<&EncoderError>,
    rms: impl Fn(usize) -> RmsSums<'a> + Sync,
) -> Result<JointFit, SolveError> {
    // The sessions side by side, one a core.
    let sums = cores::each(inputs.len(), |si| {
        let work = &works[si];
        accumulate(
            &inputs[si],
            work,
            &joint.layout,
            compensation,
            work.noise,
            rms(si),
        )
    });
    solve_joint(joint, sums)
}

/// Add every session's equations into the joint ones and solve them.
fn solve_joint(
    joint: &JointLayout,
    sums: Vec<Result<(NormalEquations, Span), SolveError>>,
) -> Result<JointFit, SolveError> {
    let p = joint.params();
    let cols = joint.layout.columns();
    let mut big_n = DMatrix::zeros(p, p);
    let mut big_b = DVector::zeros(p);
    let mut per_session = Vec::with_capacity(sums.len());
    for (si, sum) in sums.into_iter().enumerate() {
        let (eq, span) = sum?;
        for i in 0..cols {
            big_b[joint.global(si, i)] += eq.b[i];
            for j in 0..cols {
                big_n[(joint.global(si, i), joint.global(si, j))] += eq.n[(i, j)];
            }
        }
        per_session.push((eq, span));
    }
    let (x, cov) = solve_normal(&big_n, &big_b).ok_or(SolveError::Singular)?;
    Ok((x, cov, per_session))
}

/// What the final pass sums for session `si`'s residual RMS: the squares against its noise
/// fit's parameters where they are in the final fit's columns, else the equations.
fn final_rms(noise_fit_x: &[Option<Vec<f64>>], si: usize) -> RmsSums<'_> {
    noise_fit_x[si]
        .as_deref()
        .map_or(RmsSums::Equations, RmsSums::Against)
}

/// Every session's window decimated for the noise fit ([`Decimated`]), when all of them are
/// long enough.
fn decimated_inputs<'a, S: SampleSource>(
    inputs: &'a [SessionInput<S>],
    works: &[Work],
) -> Option<Vec<SessionInput<Decimated<'a, S>>>> {
    inputs
        .iter()
        .zip(works)
        .map(|(input, work)| {
            Some(SessionInput {
                name: input.name.clone(),
                meta: input.meta.clone(),
                source: Decimated::new(&input.source, &work.span, work.angle_limit_deg)?,
            })
        })
        .collect()
}

/// The first `harmonics` encoder harmonics of a fit, as an encoder error (arcsec). `layout`
/// places them; a joint vector has them at the same columns (they are shared).
fn harmonic_step(x: &DVector<f64>, layout: &Layout, harmonics: usize) -> EncoderError {
    EncoderError {
        a0_arcsec: 0.0,
        harmonics: (1..=harmonics)
            .map(|k| Harmonic {
                k: k as u32,
                sin_arcsec: x[layout.harmonic_col(k)],
                cos_arcsec: x[layout.harmonic_col(k) + 1],
            })
            .collect(),
    }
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
            return Err(SolveError::TooFewRevolutions {
                session: name.to_owned(),
                revolutions: revs,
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
    // Sessions of both directions that do not state their noise have it estimated from the
    // residuals of the joint fit with harmonics (below), so a fit of each alone is not needed
    // first: their spans tell whether both directions are there.
    let spans = if inputs.len() > 1 && inputs.iter().any(|i| GivenArw::of(&i.meta).is_none()) {
        Some(
            cores::each(inputs.len(), |i| session_span(&inputs[i]))
                .into_iter()
                .collect::<Result<Vec<_>, _>>()?,
        )
    } else {
        None
    };
    let estimate_jointly = spans.as_ref().is_some_and(|spans| {
        spans.iter().any(|s| s.direction() == Direction::Cw)
            && spans.iter().any(|s| s.direction() == Direction::Ccw)
    });
    // The sessions side by side, one a core; their warnings in session order.
    let prepared = cores::each(inputs.len(), |i| {
        let known_span = spans.as_ref().map(|s| s[i]);
        let mut notes = Vec::new();
        let work = prepare(
            &inputs[i],
            opts,
            need_span,
            known_span,
            estimate_jointly,
            &mut notes,
        );
        (work, notes)
    });
    let mut works = Vec::with_capacity(inputs.len());
    for (work, mut notes) in prepared {
        warnings.append(&mut notes);
        works.push(work?);
    }

    let has_cw = works.iter().any(|w| w.span.direction() == Direction::Cw);
    let has_ccw = works.iter().any(|w| w.span.direction() == Direction::Ccw);
    let trim = opts.whole_revolutions.unwrap_or(has_cw && has_ccw);
    for (work, input) in works.iter_mut().zip(inputs) {
        apply_window(work, &input.name, trim, &mut warnings)?;
    }
    // The whole-revolution window of each session held in memory, found once for the split
    // passes and the spectrum's plan to take, the sessions side by side.
    if works.iter().any(|w| w.angle_limit_deg.is_some()) {
        let windows = cores::each(inputs.len(), |i| {
            let samples = inputs[i].source.as_slice()?;
            works[i]
                .angle_limit_deg
                .map(|_| works[i].find_window(samples))
        });
        for (work, found) in works.iter_mut().zip(windows) {
            work.window_rows = found;
        }
    }
    let harmonics = opts.harmonics.unwrap_or(if has_cw && has_ccw {
        JOINT_HARMONICS
    } else {
        0
    });
    if harmonics > 0 && !(has_cw && has_ccw) {
        return Err(SolveError::NeedsBothDirections { harmonics });
    }
    if harmonics > MAX_HARMONICS {
        return Err(SolveError::TooManyHarmonics { harmonics });
    }
    let layout = Layout {
        harmonics,
        bias: true,
        drift: opts.drift,
    };
    let joint = JointLayout::new(layout, works.len());

    // With both directions, estimate the noise of sessions that do not state it from the
    // residuals of a joint fit with JOINT_HARMONICS encoder harmonics: a fit without them
    // leaves the encoder error in its residuals, where it passes for random walk. That fit is
    // weighted by the prior (quantization only), as a session's own first fit is.
    let mut extra = EncoderError::default();
    // The calibration (if any) and the harmonics estimated so far, compensated together.
    let calibrated = |extra: &EncoderError| match &opts.calibration {
        Some(c) => add_encoder_errors(c, extra),
        None => extra.clone(),
    };
    let mut last: Option<JointFit> = None;
    // Each session's noise fit parameters in the final fit's columns, where its noise is
    // estimated from a fit with the same columns: the final pass sums the residuals' squares
    // against them for the session's RMS, a dot product a row, and need not sum a second,
    // unweighted Gram matrix (`noise_fit_rms_is_the_final_fits`). The harmonics are zero: the
    // final rows are compensated by the noise fit's.
    let mut noise_fit_x: Vec<Option<Vec<f64>>> = vec![None; works.len()];
    if estimate_jointly {
        let noise_layout = Layout {
            harmonics: harmonics.max(JOINT_HARMONICS),
            ..layout
        };
        let nj = JointLayout::new(noise_layout, works.len());
        // The residual spectrum's FFT planned meanwhile (the sessions of a joint solve mostly
        // have one length: one plan is kept), for the rows of the window, which a session in
        // memory tells.
        let first_estimated =
            (0..works.len()).find(|&si| works[si].noise_source == NoiseSource::Estimated);
        if let Some(si) = first_estimated {
            if let Some(samples) = inputs[si].source.as_slice() {
                let work = &works[si];
                let in_window = work.window_of(samples).len().saturating_sub(1) as u64;
                noise_spectrum::plan_ahead(work.span.n.saturating_sub(1), in_window);
            }
        }
        // Fitted on every 16th sample (decimate.rs): the fit only takes the Earth term and the
        // harmonics out of the residuals.
        let cal = opts.calibration.as_ref();
        let (x, _, _) = match decimated_inputs(inputs, &works) {
            Some(decimated) => joint_fit(&decimated, &works, &nj, cal, |_| RmsSums::None)?,
            None => joint_fit(inputs, &works, &nj, cal, |_| RmsSums::None)?,
        };
        let estimated = |si: usize| works[si].noise_source == NoiseSource::Estimated;
        for (si, slot) in noise_fit_x.iter_mut().enumerate() {
            if !(estimated(si) && noise_layout.harmonics == harmonics) {
                continue;
            }
            let mut x0: Vec<f64> = nj.local(&x, si).iter().copied().collect();
            for k in 1..=harmonics {
                let c = layout.harmonic_col(k);
                (x0[c], x0[c + 1]) = (0.0, 0.0);
            }
            *slot = Some(x0);
        }
        // Its harmonics are compensated in the final fit, which is this path's one (in place
        // of a first final fit uncompensated and a second compensated, as below).
        extra = harmonic_step(&x, &layout, harmonics);
        let compensation = calibrated(&extra);
        // Each session's noise from its residual spectrum, then its final pass weighted by
        // that noise: the sessions side by side, each on to its final pass without waiting
        // for the other's spectrum. Each returns its session's work with the estimate taken.
        let fused = cores::each(inputs.len(), |si| {
            let (input, mut work) = (&inputs[si], works[si].clone());
            let mut too_short = false;
            if estimated(si) {
                match estimate_noise(input, &work, &noise_layout, cal, &nj.local(&x, si))? {
                    Some(est) => take_estimate(&mut work, &est),
                    None => too_short = true,
                }
            }
            let layout = &joint.layout;
            let sum = accumulate(
                input,
                &work,
                layout,
                Some(&compensation),
                work.noise,
                final_rms(&noise_fit_x, si),
            );
            Ok::<_, SolveError>((work, too_short, sum))
        });
        let mut sums = Vec::with_capacity(fused.len());
        for (si, done) in fused.into_iter().enumerate() {
            let (work, too_short, sum) = done?;
            works[si] = work;
            if too_short {
                let work = &mut works[si];
                no_estimate(work, &inputs[si].name, work.span.n, &mut warnings);
            }
            sums.push(sum);
        }
        let (x, cov, per_session) = solve_joint(&joint, sums)?;
        // Fold the harmonic estimate into the compensation (as an iteration below does).
        extra = add_encoder_errors(&extra, &harmonic_step(&x, &layout, harmonics));
        last = Some((x, cov, per_session));
    }

    // Final pass(es), unless the noise estimate's did it. With harmonics, iterate once more
    // with the estimate compensated, so the encoder error also leaves the regressor angle η.
    let iterations = match (&last, harmonics > 0) {
        (Some(_), _) => 0,
        (None, true) => 2,
        (None, false) => 1,
    };
    for _ in 0..iterations {
        let compensation = calibrated(&extra);
        let (x, cov, per_session) = joint_fit(inputs, &works, &joint, Some(&compensation), |si| {
            final_rms(&noise_fit_x, si)
        })?;
        // Fold the harmonic estimate into the compensation for the next iteration.
        extra = add_encoder_errors(&extra, &harmonic_step(&x, &layout, harmonics));
        last = Some((x, cov, per_session));
    }
    let (x, cov, per_session) = last.ok_or(SolveError::Internal("no pass ran"))?;
    for ((work, input), (_, span)) in works.iter_mut().zip(inputs).zip(&per_session) {
        if !work.span_known {
            check_span(span, &input.name, &mut warnings)?;
            work.span = *span;
            apply_window(work, &input.name, false, &mut warnings)?;
        }
    }
    // The compensation the final fit's rows were built with (before its own step was folded in).
    let extra_compensation = {
        let last_step = harmonic_step(&(-&x), &layout, harmonics);
        let e = add_encoder_errors(&extra, &last_step);
        match &opts.calibration {
            Some(c) => add_encoder_errors(c, &e),
            None => e,
        }
    };

    // An estimated noise level's own scatter widens every σ (noise_spectrum.rs): the widest
    // session's factor.
    let widen = works
        .iter()
        .map(|w| w.noise_sigma_factor)
        .fold(1.0, f64::max);
    let cov = cov * (widen * widen);
    // The lean of the table axis, when the sessions state it (tilt.rs): the Earth columns are
    // taken back to a level table before the azimuth is read from them.
    let tilt = combined_tilt(inputs.iter().zip(&per_session).map(|(input, (eq, _))| {
        (
            input.name.as_str(),
            &input.meta,
            eq.n[(0, 0)] + eq.n[(1, 1)],
        )
    }))
    .map_err(|session| SolveError::MixedTilt { session })?;
    let (azimuth_deg, sigma_arcsec, amplitude, tilt) = match tilt {
        None => {
            let (az, sigma, amp) = azimuth_from(&x, &cov);
            (az, sigma, amp, TiltCompensation::none())
        }
        Some(t) => {
            let untilt = Untilt::new(&t, &inputs[0].meta)
                .ok_or(SolveError::Internal("the tilt map is singular"))?;
            let (x_level, cov_level) = untilt.apply(&x, &cov);
            let (az, sigma, amp) = azimuth_from(&x_level, &cov_level);
            let (az_tilted, _, _) = azimuth_from(&x, &cov);
            let report = TiltCompensation {
                compensated: true,
                x_arcsec: Some(t.x_arcsec),
                y_arcsec: Some(t.y_arcsec),
                source: Some(t.source),
                azimuth_shift_arcsec: Some(crate::model::wrap_deg_pm180(az - az_tilted) * 3600.0),
            };
            (az, sigma, amp, report)
        }
    };
    let mut sessions = Vec::new();
    for (si, ((input, work), (eq, span))) in inputs.iter().zip(&works).zip(&per_session).enumerate()
    {
        let xs = joint.local(&x, si);
        let rss = eq.rss_against.unwrap_or_else(|| eq.unweighted_rss(&xs));
        let rss_rows = eq.rows;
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
            direction: span.direction().as_str().into(),
            samples_used: span.n,
            samples_total: work.span.n,
            duration_s: span.t_last - span.t_first,
            revolutions: span.revolutions(),
            gyro_bias_deg_per_h: bias,
            gyro_drift_deg_per_h2: drift,
            residual_rms_arcsec: (rss / rss_rows.max(1) as f64).sqrt() * ARCSEC_PER_RAD,
            noise: NoiseLevels {
                arw_deg_per_sqrt_h: arw_deg_per_sqrt_h(work.noise.arw_var_rad2_per_s),
                arw_sigma_deg_per_sqrt_h: work.walk_relative_sigma.map(|rel| {
                    // ARW ∝ √w: half the walk variance's relative σ.
                    0.5 * rel * arw_deg_per_sqrt_h(work.noise.arw_var_rad2_per_s)
                }),
                quantization_sigma_arcsec: work.noise.diff_var_rad2.sqrt() * ARCSEC_PER_RAD,
                source: work.noise_source,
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
    let mut solution = finish(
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
    );
    solution.tilt = tilt;
    Ok(solution)
}
