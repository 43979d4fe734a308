//! The gyro's residual angle of one session: what is left of the RLG's angle when the table
//! term (the encoder increments × sinθ), the vertical Earth rate, the fitted horizontal Earth
//! term and a constant bias are taken out, on the session's sampling grid.
//!
//! Two passes: an ordinary least-squares fit of `Y_i = a·w cos(η+ψ) − b·w sin(η+ψ) + c·Δt`
//! (`w = Δt·sinc(Δα/2)`, the terms of `solve`'s rows), then the residuals summed into the
//! cumulative angle. A static table (less than 1° of travel) cannot separate the Earth term
//! from the bias: both are then taken out as one constant rate. A table that turned more but
//! too little for the fit to tell them apart is refused. No drift is taken out: a rate ramp
//! is the Allan curve's to show.

use super::deviation::AngleSeries;
use crate::input::InputError;
use crate::model::EncoderError;
use crate::session::{SampleSource, SessionMeta};
use crate::solve::{Preprocessor, Setup, PULSES_UNKNOWN};
use nalgebra::{Matrix3, Vector3};

/// Most angle points held per session (256 MiB of f64): a longer session keeps every D-th
/// point of its cumulative angle (exact for τ that are multiples of D·τ0, the only τ then
/// computed).
pub const MAX_POINTS: usize = 1 << 25;

/// One session's residual and how it was obtained.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionResidual {
    pub series: AngleSeries,
    /// Increments used.
    pub increments: u64,
    /// Revolutions the table turned.
    pub revolutions: f64,
    /// True when the Earth term and the bias were taken out as one constant (the table
    /// turned less than 1° in all).
    pub static_table: bool,
    /// Grid points bridged: skipped by a step (dropped samples: the step's pulses spread
    /// evenly over it) or ending an interval whose pulses are unknown (a repaired outlier:
    /// the model's rate).
    pub gap_points: u64,
    /// Every `decimation`-th grid point kept (1 unless the session exceeds [`MAX_POINTS`]).
    pub decimation: usize,
}

/// Longest step between two samples, in sampling periods: a longer one is a break in the
/// recording, not a few lost frames (the curve needs continuous sampling).
pub const MAX_GAP_PERIODS: u64 = 1000;

/// A table that turned less than this (rad, all its travel) is static.
const STATIC_TRAVEL_RAD: f64 = 1.0 * std::f64::consts::PI / 180.0;

/// Why a residual could not be formed.
#[derive(Debug, thiserror::Error)]
pub enum ResidualError {
    #[error(transparent)]
    Input(#[from] InputError),
    /// Too few increments for an Allan curve (it needs at least 3 periods to one τ).
    #[error("{session}: {increments} increments; an Allan curve needs at least 9")]
    TooShort { session: String, increments: u64 },
    /// A time step that is not a whole number of sampling periods.
    #[error("{session}: the step to t = {t_s} s is {periods:.3} sampling periods of {period_s} s, not a whole number; the Allan curve needs uniform sampling (`northbench solve` names such rows; repair or cut the session)")]
    OffGrid {
        session: String,
        t_s: f64,
        periods: f64,
        period_s: f64,
    },
    /// Time going backwards or standing still.
    #[error("{session}: time does not increase at t = {t_s} s")]
    TimeNotIncreasing { session: String, t_s: f64 },
    /// A break in the recording.
    #[error("{session}: {periods} sampling periods without a sample before t = {t_s} s (at most {MAX_GAP_PERIODS}): the Allan curve needs continuous sampling; cut the session there")]
    Gap {
        session: String,
        t_s: f64,
        periods: u64,
    },
    /// Neither static nor turning enough to tell the Earth term from the bias.
    #[error("{session}: the table turned {travel_deg:.1}°: too little to separate the Earth term from the bias, too much for a static session (less than 1°)")]
    NotSeparable { session: String, travel_deg: f64 },
}

fn columns(setup: &Setup, dt: f64, eta: f64, half_step: f64) -> Vector3<f64> {
    let sinc = if half_step.abs() < 1e-8 {
        1.0
    } else {
        half_step.sin() / half_step
    };
    let w = dt * sinc;
    let (s, c) = (eta + setup.psi_rad).sin_cos();
    Vector3::new(w * c, -w * s, dt)
}

/// Steps a session's samples onto its sampling grid: each step a whole number of periods
/// (to ¼ period, step by step, so a clock a little off the nominal period does not build
/// up), at most [`MAX_GAP_PERIODS`].
struct GridStepper<'a> {
    session: &'a str,
    period_s: f64,
    last_t: Option<f64>,
}

impl<'a> GridStepper<'a> {
    fn new(session: &'a str, period_s: f64) -> Self {
        GridStepper {
            session,
            period_s,
            last_t: None,
        }
    }

    /// Grid periods from the previous sample to one at `t_s` (0 for the first).
    fn step(&mut self, t_s: f64) -> Result<u64, ResidualError> {
        let Some(last) = self.last_t.replace(t_s) else {
            return Ok(0);
        };
        let session = self.session.to_owned();
        if t_s <= last || t_s.is_nan() {
            return Err(ResidualError::TimeNotIncreasing { session, t_s });
        }
        let periods = (t_s - last) / self.period_s;
        if periods > MAX_GAP_PERIODS as f64 + 0.5 {
            return Err(ResidualError::Gap {
                session,
                t_s,
                periods: periods.round() as u64,
            });
        }
        let steps = periods.round();
        if steps < 1.0 || (periods - steps).abs() > 0.25 {
            return Err(ResidualError::OffGrid {
                session,
                t_s,
                periods,
                period_s: self.period_s,
            });
        }
        Ok(steps as u64)
    }
}

/// The residual angle of a session (`name` for messages), with `compensation` applied to
/// its encoder readings (a calibration, or the harmonics a joint solve estimated). A sample
/// whose pulses are unknown ([`PULSES_UNKNOWN`], an outlier repair's) ends an interval whose
/// residual is unknown: it is bridged like a gap.
pub fn session_residual<S: SampleSource>(
    name: &str,
    meta: &SessionMeta,
    source: &S,
    compensation: Option<EncoderError>,
) -> Result<SessionResidual, ResidualError> {
    let setup = Setup::from_meta(meta);
    let period = meta.sampling.period_s;
    // Pass 1: the normal equations, the extent of the grid, the table's travel.
    let mut pre = Preprocessor::new(setup.clone(), compensation.clone());
    let mut grid = GridStepper::new(name, period);
    let mut ata = Matrix3::<f64>::zeros();
    let mut aty = Vector3::<f64>::zeros();
    let (mut n, mut travel_rad, mut grid_len) = (0u64, 0.0f64, 1u64);
    for s in source.pass()? {
        let s = s?;
        grid_len += grid.step(s.t_s)?;
        if let Some(inc) = pre.push(&s) {
            let half = 0.5 * (inc.alpha_rad - inc.alpha_prev_rad);
            let h = columns(&setup, inc.dt_s, inc.eta_rad, half);
            ata += h * h.transpose();
            aty += h * inc.y_rad;
            travel_rad += (inc.alpha_rad - inc.alpha_prev_rad).abs();
            n += 1;
        }
    }
    if n < 9 {
        return Err(ResidualError::TooShort {
            session: name.into(),
            increments: n,
        });
    }
    let revolutions = travel_rad / std::f64::consts::TAU;
    let static_table = travel_rad < STATIC_TRAVEL_RAD;
    let x = if static_table {
        Vector3::new(0.0, 0.0, aty[2] / ata[(2, 2)])
    } else {
        // Columns of very different sizes (w·cos, w·sin, Δt are alike here): a plain inverse
        // whose failure says the Earth term cannot be told from the bias.
        ata.try_inverse()
            .filter(|inv| inv.iter().all(|v| v.is_finite()))
            .map(|inv| inv * aty)
            .ok_or_else(|| ResidualError::NotSeparable {
                session: name.into(),
                travel_deg: travel_rad.to_degrees(),
            })?
    };
    let decimation = (grid_len as usize).div_ceil(MAX_POINTS).max(1);

    // Pass 2: residuals into the cumulative angle on the grid (every `decimation`-th point).
    let mut out: Vec<f64> = Vec::with_capacity(grid_len as usize / decimation + 1);
    let mut pre = Preprocessor::new(setup.clone(), compensation);
    let mut grid = GridStepper::new(name, period);
    let (mut cum, mut k, mut gaps) = (0.0f64, 0u64, 0u64);
    out.push(0.0);
    for s in source.pass()? {
        let s = s?;
        let steps = grid.step(s.t_s)?;
        let inc = pre.push(&s);
        if steps == 0 {
            continue;
        }
        let r = match inc {
            Some(inc) if s.counts != PULSES_UNKNOWN => {
                let half = 0.5 * (inc.alpha_rad - inc.alpha_prev_rad);
                inc.y_rad - columns(&setup, inc.dt_s, inc.eta_rad, half).dot(&x)
            }
            // Pulses unknown: the model's rate across the interval (no residual).
            _ => {
                gaps += 1;
                0.0
            }
        };
        // The kept grid points this step reaches get the angle at a constant residual rate
        // across the step (the step's pulses spread evenly over a gap).
        let d = decimation as u64;
        let mut g = (k / d + 1) * d;
        while g <= k + steps {
            out.push(cum + r * (g - k) as f64 / steps as f64);
            g += d;
        }
        gaps += steps - 1;
        cum += r;
        k += steps;
    }
    Ok(SessionResidual {
        series: AngleSeries {
            tau0_s: period * decimation as f64,
            angle_rad: out,
        },
        increments: n,
        revolutions,
        static_table,
        gap_points: gaps,
        decimation,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::Sample;
    use crate::simulate::Scenario;

    fn session(sc: &Scenario) -> (SessionMeta, Vec<Sample>) {
        let s: Vec<Sample> = crate::simulate::Simulator::new(sc)
            .map(|s| s.sample())
            .collect();
        (sc.session_meta(), s)
    }

    /// Noise-free, the residual is the counter's quantization alone: within a pulse of
    /// zero everywhere, whatever the azimuth and bias.
    #[test]
    fn a_noise_free_session_leaves_only_the_quantization() {
        let mut sc = Scenario::default();
        sc.sampling.duration_s = 72.0;
        sc.rlg.bias_deg_per_h = 0.7;
        let (meta, samples) = session(&sc);
        let r = session_residual("t", &meta, &samples, None).unwrap();
        assert!(!r.static_table && (r.revolutions - 2.0).abs() < 0.01);
        assert_eq!(r.series.angle_rad.len(), samples.len());
        let q = meta.rlg.scale_factor_arcsec_per_pulse * crate::model::RAD_PER_ARCSEC;
        let worst = r
            .series
            .angle_rad
            .iter()
            .fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(worst < 1.5 * q, "{worst} vs a pulse {q}");
    }

    /// A dropped sample is bridged (one gap point, the angle there between its neighbours);
    /// a step off the grid and a long break are refused with the time.
    #[test]
    fn gaps_are_bridged_and_broken_grids_refused() {
        let mut sc = Scenario::default();
        sc.sampling.duration_s = 2.0;
        let (meta, mut samples) = session(&sc);
        let full = session_residual("t", &meta, &samples, None).unwrap();
        samples.remove(1000);
        let r = session_residual("t", &meta, &samples, None).unwrap();
        assert_eq!(r.gap_points, 1);
        assert_eq!(r.series.angle_rad.len(), full.series.angle_rad.len());
        let mut off = samples.clone();
        off[500].t_s += 0.4e-3;
        let e = session_residual("t", &meta, &off, None).unwrap_err();
        assert!(matches!(e, ResidualError::OffGrid { .. }), "{e}");
        let mut broken = samples.clone();
        for s in &mut broken[1500..] {
            s.t_s += 5.0;
        }
        let e = session_residual("t", &meta, &broken, None).unwrap_err();
        assert!(matches!(e, ResidualError::Gap { periods: 5001, .. }), "{e}");
    }

    /// A clock a little off the nominal period (1e-4 relative, 6 ms over 60 s) is not
    /// taken for steps off the grid: each step is checked, not the absolute time.
    #[test]
    fn a_clock_slightly_off_the_nominal_period_is_accepted() {
        let mut sc = Scenario::default();
        sc.sampling.duration_s = 60.0;
        let (meta, mut samples) = session(&sc);
        for s in &mut samples {
            s.t_s *= 1.0 + 1e-4;
        }
        let r = session_residual("t", &meta, &samples, None).unwrap();
        assert_eq!(r.gap_points, 0);
    }
}
