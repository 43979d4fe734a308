//! The paper's method, eqs. (5)–(7): plain least squares on `[cos η, −sin η]`.

use super::noise::arw_deg_per_sqrt_h;
use super::preprocess::{Preprocessor, Setup};
use super::solution::{azimuth_from, finish};
use super::span::{whole_revolutions_deg, Span};
use super::whitening::solve_normal;
use super::{
    Method, NoiseLevels, NoiseSource, SampleSource, SessionInput, SessionResult, Solution,
    SolveError, SolveOptions,
};
use crate::model::phasor::{mul, HalfAngle};
use crate::model::ARCSEC_PER_RAD;
use nalgebra::{DMatrix, DVector};

/// Solve one session by eqs. (5)–(7): `φ = atan2(X2, X1)` of the plain least-squares fit,
/// its σ from the whole residual taken as white noise (optionally over whole revolutions).
pub(super) fn solve_paper<S: SampleSource>(
    inputs: &[SessionInput<S>],
    opts: &SolveOptions,
) -> Result<Solution, SolveError> {
    if inputs.len() != 1 {
        return Err(SolveError::PaperNeedsOneSession);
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
            return Err(SolveError::TooFewRevolutions {
                session: input.name.clone(),
                revolutions: revs,
            });
        }
        limit = Some(whole_revolutions_deg(revs));
        total = Some(span.n);
    }
    let (mut hh, mut hy, mut yy) = ([[0.0f64; 2]; 2], [0.0f64; 2], 0.0f64);
    let mut span = Span::default();
    let mut dt_sum = 0.0;
    let mut first = None;
    // e^{i(η+ψ)} by phasors carried from sample to sample, not a sin_cos each.
    let mut half = HalfAngle::new();
    let psi = (setup.psi_rad.cos(), setup.psi_rad.sin());
    let psi_is_zero = setup.psi_rad == 0.0;
    for s in input.source.pass()? {
        let s = s?;
        let a0 = *first.get_or_insert(s.angle_deg);
        if limit.is_some_and(|l| (s.angle_deg - a0).abs() > l) {
            break;
        }
        span.push(&s);
        if let Some(inc) = pre.push(&s) {
            let eta = half.mid(inc.alpha_prev_rad, inc.alpha_rad);
            let (cs, sn) = if psi_is_zero { eta } else { mul(eta, psi) };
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
        return Err(SolveError::TooFewSamples {
            session: input.name.clone(),
            samples: span.n,
            needed: 4,
        });
    }
    let nm = DMatrix::from_fn(2, 2, |i, j| hh[i][j]);
    let b = DVector::from_fn(2, |i, _| hy[i]);
    let (x, inv) = solve_normal(&nm, &b).ok_or_else(|| SolveError::SingularSession {
        session: input.name.clone(),
        samples: span.n,
    })?;
    let rss = (yy - 2.0 * x.dot(&b) + (x.transpose() * &nm * &x)[(0, 0)]).max(0.0);
    let s2 = rss / (n_inc as f64 - 2.0);
    let cov = inv * s2;
    let (az, sigma, amp_per_sample) = azimuth_from(&x, &cov);
    let mean_dt = dt_sum / n_inc as f64;
    let mut warnings = Vec::new();
    if input.meta.tilt.is_some() {
        warnings.push(format!(
            "{}: the paper method does not model tilt: the session's [tilt] is not compensated (the gls method compensates it)",
            input.name
        ));
    }
    let complete = input.meta.is_complete();
    if !complete {
        warnings.push(format!(
            "{}: the recording is marked incomplete",
            input.name
        ));
    }
    let session = SessionResult {
        name: input.name.clone(),
        direction: span.direction().as_str().into(),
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
            arw_sigma_deg_per_sqrt_h: None,
            quantization_sigma_arcsec: 0.0,
            source: NoiseSource::PaperWhite,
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
