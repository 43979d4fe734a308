//! Noise levels: the white (quantization + encoder) variance the metadata implies, and the
//! angle random walk estimated from a fit's residuals by block variances.

use super::preprocess::Setup;
use super::whitening::IncrementNoise;
use crate::model::{RAD_PER_ARCSEC, S_PER_H};
use crate::session::SessionMeta;

/// Residual statistics for noise estimation: lag-0/1 moments and block sums of 2^l samples.
pub(super) struct ResidualStats {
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
    pub(super) fn new() -> Self {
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
    pub(super) fn push(&mut self, r: f64, dt: f64) {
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
    pub(super) fn estimate(&self, q_rad2: f64) -> Option<IncrementNoise> {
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
pub(super) fn prior_diff_var(meta: &SessionMeta, setup: &Setup) -> f64 {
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

pub(super) fn arw_deg_per_sqrt_h(var_rad2_per_s: f64) -> f64 {
    var_rad2_per_s.max(0.0).sqrt().to_degrees() * S_PER_H.sqrt()
}
