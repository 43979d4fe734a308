//! Preprocessing of raw samples into increments (paper eq. 5), and the setup constants every
//! solver needs ([`Setup`]). The GLS regressor rows are built in [`super::rows`].
//!
//! For samples i−1, i with (compensated) encoder angles α (rad):
//! `Y_i = counts_i·Q − (α_i − α_{i−1}) sinθ − ω_ie sinL sinθ Δt_i`, the Earth term
//! `A cos(η_i + ψ + φ)·Δt·sinc(Δα/2)` with `η_i = (α_i + α_{i−1})/2` remaining.

use crate::model::{
    expected_earth_amplitude_rad_per_s, vertical_earth_rate_rad_per_s, EncoderError, EncoderEval,
    RAD_PER_ARCSEC,
};
use crate::session::{Sample, SessionMeta};

/// The `counts` of a sample whose pulses are unknown: a count outlier left out by the outlier
/// repair ([`super::outliers`]). No increment ends at such a sample; the next one starts from
/// it (its time and angle are kept). Every pass (rows, span, this preprocessor) honours it.
pub(crate) const PULSES_UNKNOWN: i64 = i64::MIN;

/// The constants a preprocessor needs, from the session metadata.
#[derive(Debug, Clone)]
pub(crate) struct Setup {
    /// Scale factor Q, rad per pulse.
    pub(crate) q_rad: f64,
    pub(crate) sin_theta: f64,
    /// ω_ie sinL sinθ, rad/s.
    pub(crate) vertical_rate_rad_s: f64,
    /// ω_ie cosL cosθ, rad/s.
    pub(crate) expected_amplitude_rad_s: f64,
    /// Mount offset ψ, rad.
    pub(crate) psi_rad: f64,
}

impl Setup {
    pub(crate) fn from_meta(meta: &SessionMeta) -> Self {
        let site = meta.site();
        let mount = meta.mount();
        Setup {
            q_rad: meta.rlg.scale_factor_arcsec_per_pulse * RAD_PER_ARCSEC,
            sin_theta: mount.sensitive_axis_elevation_deg.to_radians().sin(),
            vertical_rate_rad_s: vertical_earth_rate_rad_per_s(&site, &mount),
            expected_amplitude_rad_s: expected_earth_amplitude_rad_per_s(&site, &mount),
            psi_rad: mount.axis_azimuth_offset_deg.to_radians(),
        }
    }
}

/// One preprocessed increment between two samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Increment {
    /// Interval Δt, s.
    pub(crate) dt_s: f64,
    /// Y, rad.
    pub(crate) y_rad: f64,
    /// Mid-interval angle η, rad (compensated encoder).
    pub(crate) eta_rad: f64,
    /// Angle at the end of the interval (compensated), rad.
    pub(crate) alpha_rad: f64,
    /// Angle at the start of the interval (compensated), rad.
    pub(crate) alpha_prev_rad: f64,
    /// Mid-interval time, s.
    pub(crate) t_mid_s: f64,
}

/// Turns samples into increments; keeps the previous sample.
#[derive(Debug, Clone)]
pub(crate) struct Preprocessor {
    setup: Setup,
    compensation: Option<EncoderEval>,
    prev: Option<(f64, f64)>,
}

impl Preprocessor {
    /// `compensation`: the encoder error to remove from every reading (α = α′ − f(α)).
    pub(crate) fn new(setup: Setup, compensation: Option<EncoderError>) -> Self {
        let compensation = compensation.filter(|c| !c.is_zero());
        Preprocessor {
            setup,
            compensation: compensation.as_ref().map(EncoderError::eval),
            prev: None,
        }
    }

    /// The compensated table angle (rad) of a sample.
    #[inline]
    pub(crate) fn angle_rad(&self, s: &Sample) -> f64 {
        let a = s.angle_deg.to_radians();
        match &self.compensation {
            Some(c) => c.compensate_rad(a),
            None => a,
        }
    }

    /// Feed the next sample; the first gives no increment, nor does one whose pulses are
    /// unknown ([`PULSES_UNKNOWN`]: the next increment starts from it).
    #[inline]
    pub(crate) fn push(&mut self, s: &Sample) -> Option<Increment> {
        let alpha = self.angle_rad(s);
        let prev = self.prev.replace((s.t_s, alpha));
        if s.counts == PULSES_UNKNOWN {
            return None;
        }
        let (t0, a0) = prev?;
        let dt = s.t_s - t0;
        let st = &self.setup;
        let y =
            s.counts as f64 * st.q_rad - (alpha - a0) * st.sin_theta - st.vertical_rate_rad_s * dt;
        Some(Increment {
            dt_s: dt,
            y_rad: y,
            eta_rad: 0.5 * (alpha + a0),
            alpha_rad: alpha,
            alpha_prev_rad: a0,
            t_mid_s: 0.5 * (s.t_s + t0),
        })
    }
}
