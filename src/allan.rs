//! Gyro characterization by the Allan deviation (IEEE Std 952, Annex C; IEEE Std 647 for
//! RLGs): the overlapping Allan deviation of an RLG's residual rate, with confidence
//! intervals, and the fit of its noise terms (quantization Q, angle random walk N, bias
//! instability B, rate random walk K, rate ramp R).
//!
//! | file | holds |
//! |---|---|
//! | `residual.rs` | a session's residual angle: the RLG minus the table, Earth and bias terms |
//! | `deviation.rs` | the overlapping Allan variance from cumulative sums, its τ grid, degrees of freedom, intervals |
//! | `chi2.rs` | χ² quantiles for the intervals |
//! | `fit.rs` | the noise-term fit |
//!
//! **Units.** Inside: rad, s, rad/s. At the API ([`AllanReport`]): τ in s, deviations in °/h,
//! the terms in the units of their names.

mod chart;
mod chi2;
mod deviation;
mod fit;
mod residual;

pub use deviation::{allan_curve, pooled_edf, tau_grid, AllanPoint, AngleSeries, NoiseType};
pub use fit::{fit_terms, Coefficients, NoiseTerms};
pub use residual::{session_residual, ResidualError, SessionResidual, MAX_GAP_PERIODS, MAX_POINTS};

use crate::model::S_PER_H;
use serde::{Deserialize, Serialize};

/// τ points per decade of the curve.
pub const POINTS_PER_DECADE: usize = 10;

/// rad/s → °/h.
pub(crate) fn deg_per_h(rad_per_s: f64) -> f64 {
    rad_per_s.to_degrees() * S_PER_H
}

/// What one session contributed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionSummary {
    pub name: String,
    pub increments: u64,
    /// The grid's period (the sample period × the decimation), s.
    pub tau0_s: f64,
    pub duration_s: f64,
    pub revolutions: f64,
    /// Earth term and bias taken out as one constant (the table turned < 1 revolution).
    pub static_table: bool,
    /// Grid points bridged: skipped by a step (dropped frames: the step's pulses spread
    /// evenly) or ending an interval with unknown pulses (a repaired row: the model's rate).
    pub gap_points: u64,
    pub decimation: usize,
}

/// The curve and the fit, as `allan --json` prints them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AllanReport {
    pub sessions: Vec<SessionSummary>,
    /// τ, s.
    pub tau_s: Vec<f64>,
    /// σ(τ), °/h, and its 68.3 % interval.
    pub adev_deg_per_h: Vec<f64>,
    pub adev_low_deg_per_h: Vec<f64>,
    pub adev_high_deg_per_h: Vec<f64>,
    /// Second differences summed at each τ (all sessions).
    pub terms: Vec<u64>,
    /// Equivalent degrees of freedom at each τ, and the noise type they were computed for
    /// (the fit's dominant term there).
    pub edf: Vec<f64>,
    pub noise_type: Vec<NoiseType>,
    /// The fitted model's σ(τ), °/h (empty without a fit).
    pub model_adev_deg_per_h: Vec<f64>,
    /// The fitted terms; `None` when no fit was possible.
    pub fit: Option<FitReport>,
}

/// The fitted terms with the fit's quality.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitReport {
    #[serde(flatten)]
    pub terms: NoiseTerms,
    /// Weighted residual sum of squares per degree of freedom, with the model error (1 when
    /// it is > 0).
    pub reduced_chi2: f64,
    /// Relative model error ε added to every point's interval so that the model fits the
    /// curve (reduced χ² 1): 0 when the noise terms explain the curve within its intervals.
    pub model_error: f64,
}

/// Why no curve could be computed.
#[derive(Debug, thiserror::Error)]
pub enum AllanError {
    #[error(transparent)]
    Residual(#[from] ResidualError),
    /// Sessions on different grids cannot be pooled.
    #[error("{a}'s grid is {a_s} s and {b}'s {b_s} s (the sample period, times the decimation of a session longer than 2^25 samples): sessions pooled into one curve need one")]
    PeriodsDiffer {
        a: String,
        a_s: f64,
        b: String,
        b_s: f64,
    },
    /// Nothing to compute.
    #[error("no session given")]
    NoSessions,
}

/// The curve of the pooled `residuals` (named `names`), its fit, and the report.
pub fn analyze(residuals: &[(String, SessionResidual)]) -> Result<AllanReport, AllanError> {
    let (first_name, first) = residuals.first().ok_or(AllanError::NoSessions)?;
    for (name, r) in &residuals[1..] {
        if (r.series.tau0_s / first.series.tau0_s - 1.0).abs() > 1e-9 {
            return Err(AllanError::PeriodsDiffer {
                a: first_name.clone(),
                a_s: first.series.tau0_s,
                b: name.clone(),
                b_s: r.series.tau0_s,
            });
        }
    }
    let series: Vec<AngleSeries> = residuals.iter().map(|(_, r)| r.series.clone()).collect();
    let longest = series
        .iter()
        .map(AngleSeries::rate_samples)
        .max()
        .unwrap_or(0);
    let grid = tau_grid(longest, POINTS_PER_DECADE);
    let mut points = allan_curve(&series, &grid, |_| NoiseType::WhiteRate);
    let mut fit = fit_terms(&points);
    // Degrees of freedom for the noise that dominates each τ, then the fit again with them.
    if let Some(f) = &fit {
        for p in &mut points {
            p.noise_type = f.dominant(p.tau_s);
            p.edf = pooled_edf(&series, p.m, p.noise_type);
        }
        fit = fit_terms(&points);
    }
    let sessions = residuals
        .iter()
        .map(|(name, r)| SessionSummary {
            name: name.clone(),
            increments: r.increments,
            tau0_s: r.series.tau0_s,
            duration_s: r.series.rate_samples() as f64 * r.series.tau0_s,
            revolutions: r.revolutions,
            static_table: r.static_table,
            gap_points: r.gap_points,
            decimation: r.decimation,
        })
        .collect();
    let intervals: Vec<(f64, f64)> = points.iter().map(AllanPoint::adev_interval).collect();
    Ok(AllanReport {
        sessions,
        tau_s: points.iter().map(|p| p.tau_s).collect(),
        adev_deg_per_h: points.iter().map(|p| deg_per_h(p.adev())).collect(),
        adev_low_deg_per_h: intervals.iter().map(|i| deg_per_h(i.0)).collect(),
        adev_high_deg_per_h: intervals.iter().map(|i| deg_per_h(i.1)).collect(),
        terms: points.iter().map(|p| p.terms).collect(),
        edf: points.iter().map(|p| p.edf).collect(),
        noise_type: points.iter().map(|p| p.noise_type).collect(),
        model_adev_deg_per_h: fit
            .as_ref()
            .map(|f| {
                points
                    .iter()
                    .map(|p| deg_per_h(f.avar(p.tau_s).sqrt()))
                    .collect()
            })
            .unwrap_or_default(),
        fit: fit.map(|f| FitReport {
            terms: f.terms(),
            reduced_chi2: f.reduced_chi2,
            model_error: f.model_error,
        }),
    })
}

impl AllanReport {
    /// The curve as CSV: `tau_s,adev_deg_per_h,adev_low_deg_per_h,adev_high_deg_per_h,terms,edf,noise_type,model_adev_deg_per_h`.
    pub fn to_csv(&self) -> String {
        let mut s = String::from(
            "tau_s,adev_deg_per_h,adev_low_deg_per_h,adev_high_deg_per_h,terms,edf,noise_type,model_adev_deg_per_h\n",
        );
        for i in 0..self.tau_s.len() {
            let kind = serde_json::to_value(self.noise_type[i])
                .ok()
                .and_then(|v| v.as_str().map(str::to_owned))
                .unwrap_or_default();
            let model = self
                .model_adev_deg_per_h
                .get(i)
                .map_or(String::new(), |m| format!("{m:.6e}"));
            s.push_str(&format!(
                "{},{:.6e},{:.6e},{:.6e},{},{:.2},{},{}\n",
                self.tau_s[i],
                self.adev_deg_per_h[i],
                self.adev_low_deg_per_h[i],
                self.adev_high_deg_per_h[i],
                self.terms[i],
                self.edf[i],
                kind,
                model
            ));
        }
        s
    }
}
