//! Noise levels the metadata implies: the white (quantization + encoder) variance, and the
//! ARW in the units a solution reports. An estimated walk comes from `noise_spectrum.rs`.

use super::noise_spectrum::{student_widening, WhiteTerm};
use super::preprocess::Setup;
use super::NoiseSource;
use crate::model::{RAD_PER_ARCSEC, S_PER_H};
use crate::session::SessionMeta;

/// Differenced white variance q (rad²) the session's metadata implies: counter quantization
/// plus encoder resolution and reading noise (both enter Y times sinθ).
pub(super) fn prior_diff_var(meta: &SessionMeta, setup: &Setup) -> f64 {
    prior_white_term(meta, setup).q_rad2
}

/// The white term the metadata implies, and which part of it is random (the encoder's
/// reading noise) rather than a quantization's deterministic pattern.
pub(super) fn prior_white_term(meta: &SessionMeta, setup: &Setup) -> WhiteTerm {
    let mut q = setup.q_rad * setup.q_rad / 12.0;
    let mut random = 0.0;
    if let Some(enc) = &meta.encoder {
        let s2 = setup.sin_theta * setup.sin_theta;
        if let Some(r) = enc.resolution_arcsec {
            let r = r * RAD_PER_ARCSEC;
            q += s2 * r * r / 12.0;
        }
        if let Some(n) = enc.noise_arcsec {
            let n = n * RAD_PER_ARCSEC;
            q += s2 * n * n;
            random += s2 * n * n;
        }
    }
    WhiteTerm {
        q_rad2: q,
        random_rad2: random,
    }
}

pub(super) fn arw_deg_per_sqrt_h(var_rad2_per_s: f64) -> f64 {
    var_rad2_per_s.max(0.0).sqrt().to_degrees() * S_PER_H.sqrt()
}

/// An ARW the session gives the solver, so that it need not estimate one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct GivenArw {
    /// N, °/√h.
    pub(super) arw_deg_per_sqrt_h: f64,
    /// [`NoiseSource::Characterized`] (its `[characterization]`, which wins) or
    /// [`NoiseSource::Stated`] (`rlg.angle_random_walk_deg_per_sqrt_h`).
    pub(super) source: NoiseSource,
    /// Relative 1σ of the walk variance N², when the characterization states σ_N: 2σ_N/N.
    pub(super) walk_relative_sigma: Option<f64>,
}

impl GivenArw {
    /// The session's ARW: from its DUT characterization, else its own statement; `None` when
    /// it gives none (the solver estimates it).
    pub(super) fn of(meta: &SessionMeta) -> Option<Self> {
        if let Some(c) = &meta.characterization {
            return Some(GivenArw {
                arw_deg_per_sqrt_h: c.arw_deg_per_sqrt_h,
                source: NoiseSource::Characterized,
                walk_relative_sigma: c
                    .arw_sigma_deg_per_sqrt_h
                    .map(|s| 2.0 * s / c.arw_deg_per_sqrt_h),
            });
        }
        meta.rlg.angle_random_walk_deg_per_sqrt_h.map(|n| GivenArw {
            arw_deg_per_sqrt_h: n,
            source: NoiseSource::Stated,
            walk_relative_sigma: None,
        })
    }

    /// Walk variance, rad²/s.
    pub(super) fn var_rad2_per_s(&self) -> f64 {
        crate::model::arw_rad_per_sqrt_s(self.arw_deg_per_sqrt_h).powi(2)
    }

    /// How much the ARW's own uncertainty widens the azimuth σ: `√(1 + 2/(ν − 2))` with
    /// `ν = 2/rel²` the degrees of freedom of a variance known to `rel`, the walk's share of
    /// the table bin taken as 1 (an upper bound). 1 when no σ is given.
    pub(super) fn sigma_factor(&self) -> f64 {
        match self.walk_relative_sigma {
            Some(rel) if rel > 0.0 => student_widening(2.0 / (rel * rel), 1.0),
            _ => 1.0,
        }
    }
}
