//! Preprocessing of raw samples into increments (paper eq. 5), and the regressor rows.
//!
//! For samples i−1, i with (compensated) encoder angles α (rad):
//! `Y_i = counts_i·Q − (α_i − α_{i−1}) sinθ − ω_ie sinL sinθ Δt_i`, the Earth term
//! `A cos(η_i + ψ + φ)·Δt·sinc(Δα/2)` with `η_i = (α_i + α_{i−1})/2` remaining.

use crate::model::{
    expected_earth_amplitude_rad_per_s, vertical_earth_rate_rad_per_s, EncoderError, Mount, Site,
    RAD_PER_ARCSEC,
};
use crate::session::{Sample, SessionMeta};

/// The constants a preprocessor needs, from the session metadata.
#[derive(Debug, Clone)]
pub struct Setup {
    pub site: Site,
    pub mount: Mount,
    /// Scale factor Q, rad per pulse.
    pub q_rad: f64,
    pub sin_theta: f64,
    /// ω_ie sinL sinθ, rad/s.
    pub vertical_rate_rad_s: f64,
    /// ω_ie cosL cosθ, rad/s.
    pub expected_amplitude_rad_s: f64,
    /// Mount offset ψ, rad.
    pub psi_rad: f64,
}

impl Setup {
    pub fn from_meta(meta: &SessionMeta) -> Self {
        let site = meta.site();
        let mount = meta.mount();
        Setup {
            site,
            mount,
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
pub struct Increment {
    /// Interval Δt, s.
    pub dt_s: f64,
    /// Y, rad.
    pub y_rad: f64,
    /// Mid-interval angle η, rad (compensated encoder).
    pub eta_rad: f64,
    /// Angle at the end of the interval (compensated), rad.
    pub alpha_rad: f64,
    /// Angle at the start of the interval (compensated), rad.
    pub alpha_prev_rad: f64,
    /// Mid-interval time, s.
    pub t_mid_s: f64,
}

impl Increment {
    /// `sin(Δα/2)/(Δα/2)`: the averaging of cos over the interval.
    #[inline]
    pub fn sinc(&self) -> f64 {
        let half = 0.5 * (self.alpha_rad - self.alpha_prev_rad);
        if half.abs() < 1e-4 {
            1.0 - half * half / 6.0
        } else {
            half.sin() / half
        }
    }
}

/// Turns samples into increments; keeps the previous sample.
#[derive(Debug, Clone)]
pub struct Preprocessor {
    setup: Setup,
    compensation: Option<EncoderError>,
    prev: Option<(f64, f64)>,
}

impl Preprocessor {
    /// `compensation`: the encoder error to remove from every reading (α = α′ − f(α)).
    pub fn new(setup: Setup, compensation: Option<EncoderError>) -> Self {
        let compensation = compensation.filter(|c| !c.is_zero());
        Preprocessor {
            setup,
            compensation,
            prev: None,
        }
    }

    pub fn setup(&self) -> &Setup {
        &self.setup
    }

    /// The compensated table angle (rad) of a sample.
    #[inline]
    pub fn angle_rad(&self, s: &Sample) -> f64 {
        let a = s.angle_deg.to_radians();
        match &self.compensation {
            Some(c) => c.compensate_rad(a),
            None => a,
        }
    }

    /// Feed the next sample; the first gives no increment.
    #[inline]
    pub fn push(&mut self, s: &Sample) -> Option<Increment> {
        let alpha = self.angle_rad(s);
        let prev = self.prev.replace((s.t_s, alpha));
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

/// Which columns a regressor row has, in order: Earth cos, Earth sin, encoder harmonics
/// (sin k, cos k for k = 1..=harmonics), then bias, then drift.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Layout {
    pub harmonics: usize,
    pub bias: bool,
    pub drift: bool,
}

impl Layout {
    pub fn columns(&self) -> usize {
        2 + 2 * self.harmonics + self.bias as usize + self.drift as usize
    }

    /// Index of the first harmonic column (sin 1α).
    pub fn harmonic_col(&self, k: usize) -> usize {
        2 + 2 * (k - 1)
    }

    pub fn bias_col(&self) -> Option<usize> {
        self.bias.then_some(2 + 2 * self.harmonics)
    }

    pub fn drift_col(&self) -> Option<usize> {
        self.drift
            .then_some(2 + 2 * self.harmonics + self.bias as usize)
    }

    /// Fill `row` for an increment. `t_ref_s` anchors the drift term. Earth columns carry the
    /// parameters `A cos φ′`, `A sin φ′` (rad/s); harmonic columns the encoder coefficients in
    /// arcsec; bias in rad/s; drift in rad/s².
    #[inline]
    pub fn fill(
        &self,
        inc: &Increment,
        sin_theta: f64,
        psi_rad: f64,
        t_ref_s: f64,
        row: &mut [f64],
    ) {
        let w = inc.dt_s * inc.sinc();
        let (s, c) = (inc.eta_rad + psi_rad).sin_cos();
        row[0] = w * c;
        row[1] = -w * s;
        if self.harmonics > 0 {
            let scale = -sin_theta * RAD_PER_ARCSEC;
            let (s1, c1) = inc.alpha_rad.sin_cos();
            let (s0, c0) = inc.alpha_prev_rad.sin_cos();
            let (mut sk1, mut ck1) = (s1, c1);
            let (mut sk0, mut ck0) = (s0, c0);
            for k in 1..=self.harmonics {
                let col = self.harmonic_col(k);
                row[col] = scale * (sk1 - sk0);
                row[col + 1] = scale * (ck1 - ck0);
                // Advance to harmonic k+1 by angle addition.
                let (ns1, nc1) = (sk1 * c1 + ck1 * s1, ck1 * c1 - sk1 * s1);
                let (ns0, nc0) = (sk0 * c0 + ck0 * s0, ck0 * c0 - sk0 * s0);
                (sk1, ck1, sk0, ck0) = (ns1, nc1, ns0, nc0);
            }
        }
        if let Some(b) = self.bias_col() {
            row[b] = inc.dt_s;
        }
        if let Some(d) = self.drift_col() {
            row[d] = inc.dt_s * (inc.t_mid_s - t_ref_s);
        }
    }
}
