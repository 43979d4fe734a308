//! The running estimate shown while a run records.

use super::noise::{prior_diff_var, GivenArw};
use super::preprocess::Setup;
use super::rows::{Layout, RowBuilder};
use super::solution::azimuth_from;
use super::tilt::Untilt;
use super::whitening::{solve_normal, GlsAccumulator, IncrementNoise};
use crate::model::EncoderError;
use crate::session::{Sample, SessionMeta};

/// A running azimuth estimate while a run records: the GLS accumulated sample by sample, with
/// the noise the session states (or quantization only), solved on demand. For progress
/// displays; the final result comes from [`solve`](super::solve).
pub struct LiveEstimate {
    rows: RowBuilder,
    untilt: Option<Untilt>,
    acc: GlsAccumulator<5, 8>,
    row: [f64; 8],
}

impl LiveEstimate {
    /// `compensation`: the encoder calibration the final solve will apply.
    pub fn new(meta: &SessionMeta, compensation: Option<EncoderError>) -> Self {
        let setup = Setup::from_meta(meta);
        let noise = IncrementNoise {
            arw_var_rad2_per_s: GivenArw::of(meta).map_or(0.0, |g| g.var_rad2_per_s()),
            diff_var_rad2: prior_diff_var(meta, &setup),
        };
        let layout = Layout {
            harmonics: 0,
            bias: true,
            drift: true,
        };
        LiveEstimate {
            untilt: meta.tilt.as_ref().and_then(|t| Untilt::new(t, meta)),
            rows: RowBuilder::new(setup, layout, compensation),
            acc: GlsAccumulator::new(noise, false),
            row: [0.0; 8],
        }
    }

    #[inline]
    pub fn push(&mut self, s: &Sample) {
        if let Some(dt) = self.rows.push::<5, 8>(s, &mut self.row) {
            self.acc.push::<false>(&self.row, dt);
        }
    }

    /// Azimuth (deg) and formal σ (arcsec) so far, once the data can tell.
    pub fn estimate(&self) -> Option<(f64, f64)> {
        if self.acc.rows() < 100 {
            return None;
        }
        let eq = self.acc.equations();
        let (mut x, mut cov) = solve_normal(&eq.n, &eq.b)?;
        if let Some(u) = &self.untilt {
            (x, cov) = u.apply(&x, &cov);
        }
        let (az, sigma, _) = azimuth_from(&x, &cov);
        Some((az, sigma))
    }
}
