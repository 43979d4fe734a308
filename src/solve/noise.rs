//! Noise levels the metadata implies: the white (quantization + encoder) variance, and the
//! ARW in the units a solution reports. An estimated walk comes from `noise_spectrum.rs`.

use super::noise_spectrum::WhiteTerm;
use super::preprocess::Setup;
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
