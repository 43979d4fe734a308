//! The gyro's residual angle of one session: what is left of the RLG's angle when the table
//! term (the encoder increments × sinθ), the vertical Earth rate, the fitted horizontal Earth
//! term and a constant bias are taken out, on the session's sampling grid.
//!
//! Two passes: an ordinary least-squares fit of `Y_i = a·w cos(η+ψ) − b·w sin(η+ψ) + c·Δt`
//! (`w = Δt·sinc(Δα/2)`, the terms of `solve`'s rows), then the residuals summed into the
//! cumulative angle. A table that turns less than one revolution cannot separate the Earth
//! term from the bias: both are then taken out as one constant rate (a static session). No
//! drift is taken out: a rate ramp is the Allan curve's to show.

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
    /// True when the Earth term and the bias were taken out as one constant (< 1 revolution).
    pub static_table: bool,
    /// Grid points with no sample of their own (a dropped sample, a repaired outlier): the
    /// residual angle across them interpolated linearly (a constant rate over the gap).
    pub gap_points: u64,
    /// Every `decimation`-th grid point kept (1 unless the session exceeds [`MAX_POINTS`]).
    pub decimation: usize,
}

/// Why a residual could not be formed.
#[derive(Debug, thiserror::Error)]
pub enum ResidualError {
    #[error(transparent)]
    Input(#[from] InputError),
    /// Too few increments for an Allan curve (it needs at least 3 periods to one τ).
    #[error("{session}: {increments} increments; an Allan curve needs at least 9")]
    TooShort { session: String, increments: u64 },
    /// A time step far off the sampling grid.
    #[error("{session}: the sample at t = {t_s} s is {off:.2} periods off the {period_s} s grid; the Allan curve needs uniform sampling (repair or cut the session)")]
    OffGrid {
        session: String,
        t_s: f64,
        off: f64,
        period_s: f64,
    },
    /// Time going backwards or standing still.
    #[error("{session}: time does not increase at t = {t_s} s")]
    TimeNotIncreasing { session: String, t_s: f64 },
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

/// The residual angle of a session (`name` for messages), with `compensation` applied to
/// its encoder readings (a calibration, or the harmonics a joint solve estimated).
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
    let mut ata = Matrix3::<f64>::zeros();
    let mut aty = Vector3::<f64>::zeros();
    let (mut n, mut travel_rad) = (0u64, 0.0f64);
    let (mut t_first, mut t_last) = (None, 0.0f64);
    for s in source.pass()? {
        let s = s?;
        t_first.get_or_insert(s.t_s);
        t_last = s.t_s;
        if let Some(inc) = pre.push(&s) {
            let half = 0.5 * (inc.alpha_rad - inc.alpha_prev_rad);
            let h = columns(&setup, inc.dt_s, inc.eta_rad, half);
            ata += h * h.transpose();
            aty += h * inc.y_rad;
            travel_rad += inc.alpha_rad - inc.alpha_prev_rad;
            n += 1;
        }
    }
    if n < 9 {
        return Err(ResidualError::TooShort {
            session: name.into(),
            increments: n,
        });
    }
    let t0 = t_first.unwrap_or(0.0);
    let revolutions = travel_rad.abs() / std::f64::consts::TAU;
    let static_table = revolutions < 1.0;
    let x = if static_table {
        Vector3::new(0.0, 0.0, aty[2] / ata[(2, 2)])
    } else {
        ata.try_inverse()
            .map(|inv| inv * aty)
            .unwrap_or_else(|| Vector3::new(0.0, 0.0, aty[2] / ata[(2, 2)]))
    };
    let grid_len = ((t_last - t0) / period).round() as usize + 1;
    let decimation = grid_len.div_ceil(MAX_POINTS).max(1);

    // Pass 2: residuals into the cumulative angle on the grid (every `decimation`-th point).
    let mut out: Vec<f64> = Vec::with_capacity(grid_len / decimation + 1);
    let mut pre = Preprocessor::new(setup.clone(), compensation);
    let (mut cum, mut last_k, mut gaps) = (0.0f64, 0usize, 0u64);
    let (mut last_t, mut first) = (f64::NEG_INFINITY, true);
    out.push(0.0);
    for s in source.pass()? {
        let s = s?;
        if s.t_s <= last_t {
            return Err(ResidualError::TimeNotIncreasing {
                session: name.into(),
                t_s: s.t_s,
            });
        }
        last_t = s.t_s;
        let pos = (s.t_s - t0) / period;
        let k = pos.round() as usize;
        if (pos - k as f64).abs() > 0.25 {
            return Err(ResidualError::OffGrid {
                session: name.into(),
                t_s: s.t_s,
                off: pos - k as f64,
                period_s: period,
            });
        }
        let inc = pre.push(&s);
        if first {
            first = false;
            last_k = k;
            continue;
        }
        // A sample whose pulses are unknown (a repaired outlier) ends an interval whose
        // residual is unknown: it counts as a gap (the model's rate across it).
        let r = match inc {
            Some(inc) if s.counts != PULSES_UNKNOWN => {
                let half = 0.5 * (inc.alpha_rad - inc.alpha_prev_rad);
                inc.y_rad - columns(&setup, inc.dt_s, inc.eta_rad, half).dot(&x)
            }
            _ => {
                gaps += 1;
                0.0
            }
        };
        // Grid points between the last sample and this one get the angle at constant rate.
        let steps = k - last_k;
        for j in 1..=steps {
            let g = last_k + j;
            if g % decimation == 0 {
                out.push(cum + r * j as f64 / steps as f64);
            }
        }
        gaps += steps.saturating_sub(1) as u64;
        cum += r;
        last_k = k;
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
