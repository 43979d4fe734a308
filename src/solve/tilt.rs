//! Tilt of the table axis (`[tilt]` in session.toml): the Earth-rate vector in the tilted
//! table frame, and the azimuth fit taken back to the level one.
//!
//! The table frame has x towards the encoder zero, y towards encoder angle 90° (α sense) and
//! z along the table axis. Level, the Earth rate in it is
//! `e_L = ω_ie (cosL cos φ, −cosL sin φ, sinL)`; the fitted Earth columns are
//! `X = cosθ (e_x, −e_y)`. With the axis leaning by τ towards encoder angle β the gyro sees
//! `e_T = Rᵀ e_L`, R the rotation by τ about `(−sin β, cos β, 0)`: its horizontal part is
//! `M e_L,xy + m ω_ie sinL` with M the upper-left 2×2 block of Rᵀ and m its upper-right
//! column (≈ −τ (cos β, sin β)). The vertical rate then leans into the horizontal plane and
//! moves the azimuth by up to τ·tanL, the same in both directions (the bias absorbs the
//! vertical part's change).
//!
//! The fit is taken back exactly: `X_level = T X − c` with `T = D M⁻¹ D`, `D = diag(1, −1)`,
//! `c = cosθ ω_ie sinL D M⁻¹ m`, and its covariance `T C Tᵀ`. The fitted amplitude carries
//! any scale-factor error into c as a relative error of the same size (ppm: nothing).

use crate::model::{EARTH_RATE_RAD_PER_S, RAD_PER_ARCSEC};
use crate::session::{SessionMeta, TiltMeta};
use nalgebra::{DMatrix, DVector, Matrix2, Rotation3, Unit, Vector2, Vector3};

/// The map from the fitted Earth columns of a tilted table to those of a level one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Untilt {
    t: Matrix2<f64>,
    c: Vector2<f64>,
}

impl Untilt {
    /// The map for `tilt` on the session's site and mount; `None` when M is singular (a lean
    /// of 90°, refused long before: session.toml allows 1°).
    pub(super) fn new(tilt: &TiltMeta, meta: &SessionMeta) -> Option<Self> {
        let (x, y) = (
            tilt.x_arcsec * RAD_PER_ARCSEC,
            tilt.y_arcsec * RAD_PER_ARCSEC,
        );
        let tau = x.hypot(y);
        let beta = y.atan2(x);
        let axis = Unit::new_normalize(Vector3::new(-beta.sin(), beta.cos(), 0.0));
        let rt = Rotation3::from_axis_angle(&axis, tau).inverse();
        let r = rt.matrix();
        let m_block = Matrix2::new(r[(0, 0)], r[(0, 1)], r[(1, 0)], r[(1, 1)]);
        let m_col = Vector2::new(r[(0, 2)], r[(1, 2)]);
        let m_inv = m_block.try_inverse()?;
        let d = Matrix2::new(1.0, 0.0, 0.0, -1.0);
        let lat = meta.site.latitude_deg.to_radians();
        let cos_theta = meta.rlg.sensitive_axis_elevation_deg.to_radians().cos();
        Some(Untilt {
            t: d * m_inv * d,
            c: cos_theta * EARTH_RATE_RAD_PER_S * lat.sin() * (d * m_inv * m_col),
        })
    }

    /// `X` and its covariance taken to the level table: the first two parameters are the
    /// Earth columns; the others are left as they are.
    pub(super) fn apply(
        &self,
        x: &DVector<f64>,
        cov: &DMatrix<f64>,
    ) -> (DVector<f64>, DMatrix<f64>) {
        let n = x.len();
        let mut j = DMatrix::<f64>::identity(n, n);
        for r in 0..2 {
            for c in 0..2 {
                j[(r, c)] = self.t[(r, c)];
            }
        }
        let mut out = &j * x;
        out[0] -= self.c[0];
        out[1] -= self.c[1];
        (out, &j * cov * j.transpose())
    }
}

/// The tilt a set of sessions is solved with: each session's own, weighted by its share of
/// the Earth columns' information (`weight`, e.g. the trace of its normal-matrix block) when
/// they differ. `Ok(None)` when no session states one; `Err(name)` names a session without
/// `[tilt]` among sessions with one (the two cannot be solved as one setup).
pub(super) fn combined_tilt<'a>(
    sessions: impl Iterator<Item = (&'a str, &'a SessionMeta, f64)>,
) -> Result<Option<TiltMeta>, String> {
    let (mut sum_x, mut sum_y, mut sum_w) = (0.0, 0.0, 0.0);
    let mut first: Option<TiltMeta> = None;
    let mut without: Option<String> = None;
    for (name, meta, weight) in sessions {
        match &meta.tilt {
            Some(t) => {
                sum_x += weight * t.x_arcsec;
                sum_y += weight * t.y_arcsec;
                sum_w += weight;
                first.get_or_insert_with(|| t.clone());
            }
            None => {
                without.get_or_insert_with(|| name.to_owned());
            }
        }
    }
    match (first, without) {
        (None, _) => Ok(None),
        (Some(_), Some(name)) => Err(name),
        (Some(mut tilt), None) => {
            if sum_w > 0.0 {
                tilt.x_arcsec = sum_x / sum_w;
                tilt.y_arcsec = sum_y / sum_w;
            }
            Ok(Some(tilt))
        }
    }
}

#[cfg(test)]
mod tests;
