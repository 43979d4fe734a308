//! The noise-term fit: the IEEE 952 model of the Allan variance,
//! `σ²(τ) = 3Q²/τ² + N²/τ + (2 ln2/π)B² + K²τ/3 + R²τ²/2`,
//! fitted by weighted least squares to the curve with every coefficient ≥ 0 (each subset of
//! the five terms is fitted and the best feasible one kept). A term the data does not reach
//! (left out, or fitted within 2σ of zero) is reported as not resolved, never as a guess.
//!
//! Weights: a point's variance is `(2/ν)·σ²_model(τ)²` (ν its degrees of freedom), refitted
//! twice from the model so low points are not weighted up. Points 10 to the decade overlap
//! in what they measure; the covariance is scaled by the points per octave (≈ 3) so the
//! terms' σ are not that many times too small (checked by Monte Carlo in the tests).

use super::deviation::{AllanPoint, NoiseType};
use crate::model::{ARCSEC_PER_RAD, S_PER_H};
use nalgebra::{DMatrix, DVector};

/// The fitted terms, in the units of their names; `None` when the data does not resolve
/// the term (fitted to zero, or within 2σ of it). Each value has its 1σ.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NoiseTerms {
    /// Angle quantization coefficient Q (white angle noise: 3Q²/τ²), arcsec. A counter of
    /// pulse weight q alone gives q/√12.
    pub quantization_arcsec: Option<f64>,
    pub quantization_sigma_arcsec: Option<f64>,
    /// Angle random walk N (σ(τ) = N/√τ; σ at τ = 1 h in °/h), °/√h.
    pub arw_deg_per_sqrt_h: Option<f64>,
    pub arw_sigma_deg_per_sqrt_h: Option<f64>,
    /// Bias instability B (a flicker floor at 0.664·B), °/h.
    pub bias_instability_deg_per_h: Option<f64>,
    pub bias_instability_sigma_deg_per_h: Option<f64>,
    /// Rate random walk K (σ(τ) = K√(τ/3)), °/h/√h.
    pub rate_random_walk_deg_per_h_per_sqrt_h: Option<f64>,
    pub rate_random_walk_sigma_deg_per_h_per_sqrt_h: Option<f64>,
    /// Rate ramp R (σ(τ) = Rτ/√2), °/h².
    pub rate_ramp_deg_per_h2: Option<f64>,
    pub rate_ramp_sigma_deg_per_h2: Option<f64>,
}

/// The five terms' basis functions of τ, in the order of [`Coefficients`].
fn basis(tau: f64) -> [f64; 5] {
    [1.0 / (tau * tau), 1.0 / tau, 1.0, tau, tau * tau]
}

/// The fitted model: coefficients `c` of [`basis`] (SI: rad, s), their covariance.
#[derive(Debug, Clone, PartialEq)]
pub struct Coefficients {
    pub c: [f64; 5],
    /// Which terms are in the fit.
    pub active: [bool; 5],
    pub cov: [[f64; 5]; 5],
    /// Weighted residual sum of squares over degrees of freedom.
    pub reduced_chi2: f64,
    /// The relative model-error floor ε the weights carry (0 when the statistical
    /// intervals cover the misfit).
    pub model_error: f64,
}

impl Coefficients {
    /// σ²(τ) of the model, (rad/s)².
    pub fn avar(&self, tau: f64) -> f64 {
        basis(tau).iter().zip(&self.c).map(|(b, c)| b * c).sum()
    }

    /// Each term's share of σ²(τ).
    pub fn term_avar(&self, k: usize, tau: f64) -> f64 {
        basis(tau)[k] * self.c[k]
    }

    /// The term that dominates σ²(τ), as the noise type for its degrees of freedom.
    pub fn dominant(&self, tau: f64) -> NoiseType {
        let k = (0..5)
            .max_by(|&a, &b| self.term_avar(a, tau).total_cmp(&self.term_avar(b, tau)))
            .unwrap_or(1);
        [
            NoiseType::WhitePhase,
            NoiseType::WhiteRate,
            NoiseType::FlickerRate,
            NoiseType::RandomWalkRate,
            NoiseType::RandomWalkRate,
        ][k]
    }

    /// The terms in their units.
    pub fn terms(&self) -> NoiseTerms {
        // value = scale·√(c/div); σ by the derivative scale/(2√(c·div)).
        let term = |k: usize, div: f64, scale: f64| -> (Option<f64>, Option<f64>) {
            let c = self.c[k];
            if !self.active[k] || c <= 0.0 {
                return (None, None);
            }
            let v = scale * (c / div).sqrt();
            let s = scale * self.cov[k][k].max(0.0).sqrt() / (2.0 * (c * div).sqrt());
            // A value within twice its σ of zero is not a measurement of the term.
            if v <= 2.0 * s {
                return (None, None);
            }
            (Some(v), Some(s))
        };
        let deg = 1f64.to_degrees();
        let (q, qs) = term(0, 3.0, ARCSEC_PER_RAD);
        let (n, ns) = term(1, 1.0, deg * S_PER_H.sqrt());
        let (b, bs) = term(
            2,
            2.0 * std::f64::consts::LN_2 / std::f64::consts::PI,
            deg * S_PER_H,
        );
        let (k, ks) = term(3, 1.0 / 3.0, deg * S_PER_H.powf(1.5));
        let (r, rs) = term(4, 0.5, deg * S_PER_H * S_PER_H);
        NoiseTerms {
            quantization_arcsec: q,
            quantization_sigma_arcsec: qs,
            arw_deg_per_sqrt_h: n,
            arw_sigma_deg_per_sqrt_h: ns,
            bias_instability_deg_per_h: b,
            bias_instability_sigma_deg_per_h: bs,
            rate_random_walk_deg_per_h_per_sqrt_h: k,
            rate_random_walk_sigma_deg_per_h_per_sqrt_h: ks,
            rate_ramp_deg_per_h2: r,
            rate_ramp_sigma_deg_per_h2: rs,
        }
    }
}

/// Weighted least squares of the terms in `active` with point weights `w` (1/variance);
/// `None` when singular.
fn wls(points: &[AllanPoint], w: &[f64], active: [bool; 5]) -> Option<Coefficients> {
    let cols: Vec<usize> = (0..5).filter(|&k| active[k]).collect();
    let (n, p) = (points.len(), cols.len());
    if p == 0 || n < p {
        return None;
    }
    let mut a = DMatrix::<f64>::zeros(n, p);
    let mut y = DVector::<f64>::zeros(n);
    for (i, pt) in points.iter().enumerate() {
        let sw = w[i].sqrt();
        let b = basis(pt.tau_s);
        for (j, &k) in cols.iter().enumerate() {
            a[(i, j)] = b[k] * sw;
        }
        y[i] = pt.avar * sw;
    }
    // Columns scaled to unit norm: the basis spans twelve decades over the τ range.
    let norms: Vec<f64> = (0..p).map(|j| a.column(j).norm()).collect();
    if norms.iter().any(|&s| !(s > 0.0 && s.is_finite())) {
        return None;
    }
    for (j, s) in norms.iter().enumerate() {
        a.column_mut(j).scale_mut(1.0 / s);
    }
    let svd = a.clone().svd(true, true);
    let smax = svd.singular_values.max();
    if svd.singular_values.min() <= smax * 1e-12 {
        return None;
    }
    let x = svd.solve(&y, smax * 1e-12).ok()?;
    let ata_inv = (a.transpose() * &a).try_inverse()?;
    let r = &a * &x - &y;
    let dof = (n - p).max(1) as f64;
    let mut c = [0.0; 5];
    let mut cov = [[0.0; 5]; 5];
    for (j, &k) in cols.iter().enumerate() {
        c[k] = x[j] / norms[j];
        for (l, &kk) in cols.iter().enumerate() {
            cov[k][kk] = ata_inv[(j, l)] / (norms[j] * norms[l]);
        }
    }
    Some(Coefficients {
        c,
        active,
        cov,
        reduced_chi2: r.norm_squared() / dof,
        model_error: 0.0,
    })
}

/// The best non-negative fit over every subset of the terms, with weights from `model`.
fn best_subset(points: &[AllanPoint], w: &[f64]) -> Option<Coefficients> {
    let mut best: Option<(f64, Coefficients)> = None;
    for mask in 1u32..32 {
        let active = [0, 1, 2, 3, 4].map(|k| mask & (1 << k) != 0);
        let Some(f) = wls(points, w, active) else {
            continue;
        };
        if (0..5).any(|k| active[k] && f.c[k] < 0.0) {
            continue;
        }
        let dof = points
            .len()
            .saturating_sub(active.iter().filter(|a| **a).count())
            .max(1);
        let chi2 = f.reduced_chi2 * dof as f64;
        if best.as_ref().is_none_or(|(b, _)| chi2 < *b) {
            best = Some((chi2, f));
        }
    }
    best.map(|(_, f)| f)
}

/// Points per octave of a log-spaced τ grid (≥ 1): how many points share one octave's
/// information, the factor the covariance is scaled by.
fn points_per_octave(points: &[AllanPoint]) -> f64 {
    if points.len() < 2 {
        return 1.0;
    }
    let (a, b) = (points[0].tau_s, points[points.len() - 1].tau_s);
    let octaves = (b / a).log2();
    if octaves <= 0.0 {
        return 1.0;
    }
    ((points.len() - 1) as f64 / octaves).max(1.0)
}

/// Point weights for `fit` with a relative model-error floor `eps2`: a point's variance is
/// `(2/ν + ε²)·σ²_model(τ)²`.
fn weights(points: &[AllanPoint], fit: &Coefficients, eps2: f64) -> Vec<f64> {
    points
        .iter()
        .map(|p| {
            let m = fit.avar(p.tau_s).max(p.avar * 1e-3);
            1.0 / ((2.0 / p.edf + eps2) * m * m)
        })
        .collect()
}

/// The relative model-error floor ε² that brings the reduced χ² of `fit` to 1 (0 when it is
/// at most 1 already): what the statistical intervals do not cover (a counter's
/// quantization is a deterministic pattern, not white angle noise, and its curve wiggles
/// far outside them at short τ).
fn model_error_floor(points: &[AllanPoint], fit: &Coefficients) -> f64 {
    let p = fit.active.iter().filter(|a| **a).count();
    let dof = points.len().saturating_sub(p).max(1) as f64;
    let chi2 = |eps2: f64| -> f64 {
        points
            .iter()
            .zip(weights(points, fit, eps2))
            .map(|(pt, w)| (pt.avar - fit.avar(pt.tau_s)).powi(2) * w)
            .sum()
    };
    if chi2(0.0) <= dof {
        return 0.0;
    }
    let (mut lo, mut hi) = (0.0f64, 1e-6f64);
    while chi2(hi) > dof && hi < 1e6 {
        lo = hi;
        hi *= 4.0;
    }
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if chi2(mid) > dof {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    hi
}

/// Fit the five terms to `points`. `None` when no subset can be fitted (fewer points than
/// terms, or nothing but zeros).
pub fn fit_terms(points: &[AllanPoint]) -> Option<Coefficients> {
    let usable: Vec<AllanPoint> = points
        .iter()
        .filter(|p| p.avar > 0.0 && p.avar.is_finite())
        .cloned()
        .collect();
    // First weighted by the measured values, then by the model with the model-error floor
    // the misfit asks for, until the floor settles.
    let w: Vec<f64> = usable
        .iter()
        .map(|p| p.edf / (2.0 * p.avar * p.avar))
        .collect();
    let mut fit = best_subset(&usable, &w)?;
    let mut eps2 = 0.0;
    for _ in 0..6 {
        eps2 = model_error_floor(&usable, &fit);
        fit = best_subset(&usable, &weights(&usable, &fit, eps2))?;
    }
    fit.model_error = eps2.sqrt();
    let inflate = points_per_octave(&usable);
    for row in fit.cov.iter_mut() {
        for v in row.iter_mut() {
            *v *= inflate;
        }
    }
    Some(fit)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(tau: f64, avar: f64) -> AllanPoint {
        AllanPoint {
            tau_s: tau,
            m: 1,
            avar,
            terms: 1000,
            edf: 1000.0,
            noise_type: NoiseType::WhiteRate,
        }
    }

    /// An exact model curve is fitted back to its terms, in their units; a term that is not
    /// there is not resolved.
    #[test]
    fn an_exact_curve_gives_back_its_terms() {
        let n_rad = crate::model::arw_rad_per_sqrt_s(0.003);
        let q_rad = 0.466 / 12f64.sqrt() / ARCSEC_PER_RAD;
        let k = 0.01f64.to_radians() / S_PER_H.powf(1.5);
        let truth = [3.0 * q_rad * q_rad, n_rad * n_rad, 0.0, k * k / 3.0, 0.0];
        let pts: Vec<AllanPoint> = (0..60)
            .map(|i| {
                let tau = 1e-3 * 10f64.powf(i as f64 / 10.0);
                point(tau, basis(tau).iter().zip(&truth).map(|(b, c)| b * c).sum())
            })
            .collect();
        let f = fit_terms(&pts).expect("fits");
        let t = f.terms();
        let close = |a: Option<f64>, b: f64| (a.expect("resolved") / b - 1.0).abs() < 1e-6;
        assert!(close(t.arw_deg_per_sqrt_h, 0.003), "{t:?}");
        assert!(close(t.quantization_arcsec, 0.466 / 12f64.sqrt()), "{t:?}");
        assert!(
            close(t.rate_random_walk_deg_per_h_per_sqrt_h, 0.01),
            "{t:?}"
        );
        assert_eq!(t.bias_instability_deg_per_h, None);
        assert_eq!(t.rate_ramp_deg_per_h2, None);
        assert_eq!(f.dominant(1e-3), NoiseType::WhitePhase);
        assert_eq!(f.dominant(100.0), NoiseType::WhiteRate);
    }

    /// A flat floor of σ = 0.664·B is read as B.
    #[test]
    fn a_flicker_floor_reads_as_its_bias_instability() {
        let b = 0.002f64.to_radians() / S_PER_H;
        let n = crate::model::arw_rad_per_sqrt_s(0.001);
        let c2 = 2.0 * std::f64::consts::LN_2 / std::f64::consts::PI * b * b;
        assert!(((c2.sqrt() / b) - 0.664).abs() < 1e-3);
        let pts: Vec<AllanPoint> = (0..50)
            .map(|i| {
                let tau = 0.01 * 10f64.powf(i as f64 / 10.0);
                point(tau, n * n / tau + c2)
            })
            .collect();
        let t = fit_terms(&pts).unwrap().terms();
        assert!((t.bias_instability_deg_per_h.unwrap() / 0.002 - 1.0).abs() < 1e-6);
        assert!((t.arw_deg_per_sqrt_h.unwrap() / 0.001 - 1.0).abs() < 1e-6);
    }
}
