//! The physical model of a rate-biased RLG continuous-rotation north-finder.
//!
//! Conventions (exactly those of the paper's eqs. 1–5):
//!
//! ```text
//! Ω_c(t) = Ω(t) sinθ + ω_ie sinL sinθ + ω_ie cosL cosθ cos(α(t) + φ)
//! ```
//!
//! * `α` is the turntable angle, positive in the sense that makes the table term `+Ω sinθ`
//!   (the gyro sensitive axis is tilted `θ` *above* the table plane, towards the table axis).
//! * `φ` is the azimuth of the turntable zero reference from true north, counted in the same
//!   rotational sense as `α`. It is what the instrument reports, in `[0, 360)` degrees. With
//!   the axis tilted up, positive α is counterclockwise seen from above, so φ is too: a
//!   conventional clockwise azimuth A is φ = 360° − A.
//! * With a mount offset `ψ` (the encoder angle at which the horizontal projection of the
//!   sensitive axis lies on the zero reference, [`Mount::axis_azimuth_offset_deg`]), the Earth
//!   term is `cos(α + ψ + φ)`; solvers fit `ψ + φ` and subtract `ψ`.
//! * Encoder periodic error `f(α)` is *measured minus true*, in arcsec: `α′ = α + f(α)`.

use serde::{Deserialize, Serialize};

mod bench;
pub mod counter;
mod direction;
mod encoder_eval;
pub(crate) mod phasor;
pub use bench::{gaussian, integral_cos_sin, BenchParams, EncoderModel, GyroModel, DEFAULT_SEED};
pub use counter::RlgCounter;
pub use direction::Direction;
pub use encoder_eval::EncoderEval;

/// Earth rotation rate, WGS-84, rad/s.
pub const EARTH_RATE_RAD_PER_S: f64 = 7.292_115_146_7e-5;
/// Arcseconds in one radian.
pub const ARCSEC_PER_RAD: f64 = 180.0 * 3600.0 / std::f64::consts::PI;
/// Radians in one arcsecond.
pub const RAD_PER_ARCSEC: f64 = 1.0 / ARCSEC_PER_RAD;
/// Seconds in one hour.
pub const S_PER_H: f64 = 3600.0;

/// Convert an angle random walk from °/√h to rad/√s.
pub fn arw_rad_per_sqrt_s(arw_deg_per_sqrt_h: f64) -> f64 {
    arw_deg_per_sqrt_h.to_radians() / S_PER_H.sqrt()
}

/// Wrap an angle in degrees into `[0, 360)`.
pub fn wrap_deg_0_360(angle_deg: f64) -> f64 {
    let w = angle_deg.rem_euclid(360.0);
    // rem_euclid can return 360.0 for tiny negative inputs through rounding.
    if w >= 360.0 {
        0.0
    } else {
        w
    }
}

/// Wrap an angle difference in degrees into `(-180, 180]`.
pub fn wrap_deg_pm180(angle_deg: f64) -> f64 {
    let w = wrap_deg_0_360(angle_deg);
    if w > 180.0 {
        w - 360.0
    } else {
        w
    }
}

/// Where the instrument stands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Site {
    /// Geodetic latitude L, degrees, north positive.
    pub latitude_deg: f64,
}

/// How the gyro sits on the table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mount {
    /// Sensitive-axis elevation θ above the table plane, degrees.
    pub sensitive_axis_elevation_deg: f64,
    /// Encoder angle ψ of the horizontal projection of the sensitive axis, degrees (0 in the
    /// paper: timing starts when the projection lies on the zero reference).
    pub axis_azimuth_offset_deg: f64,
}

/// The Earth-rate amplitude `ω_ie cosL cosθ` (rad/s) that modulates the gyro output: what the
/// fitted amplitude is checked against.
pub fn expected_earth_amplitude_rad_per_s(site: &Site, mount: &Mount) -> f64 {
    EARTH_RATE_RAD_PER_S
        * site.latitude_deg.to_radians().cos()
        * mount.sensitive_axis_elevation_deg.to_radians().cos()
}

/// The vertical Earth-rate term `ω_ie sinL sinθ` (rad/s) removed in preprocessing (eq. 5).
pub fn vertical_earth_rate_rad_per_s(site: &Site, mount: &Mount) -> f64 {
    EARTH_RATE_RAD_PER_S
        * site.latitude_deg.to_radians().sin()
        * mount.sensitive_axis_elevation_deg.to_radians().sin()
}

/// One harmonic of the encoder periodic error: `sin_arcsec·sin kα + cos_arcsec·cos kα`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Harmonic {
    /// Harmonic order k ≥ 1 (cycles per revolution).
    pub k: u32,
    /// Coefficient of sin kα, arcsec.
    pub sin_arcsec: f64,
    /// Coefficient of cos kα, arcsec.
    pub cos_arcsec: f64,
}

/// Encoder periodic error `f(α) = A0 + Σ_k (A_k sin kα + B_k cos kα)`, arcsec, measured minus
/// true (paper eq. 10). The paper's calibrated turntable is [`EncoderError::paper_eq12`].
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderError {
    /// Constant term A0, arcsec. It defines the zero reference and is not observable from the
    /// RLG (only increments are).
    #[serde(default)]
    pub a0_arcsec: f64,
    /// Harmonics, any order, each k at most once.
    #[serde(default)]
    pub harmonics: Vec<Harmonic>,
}

impl EncoderError {
    /// The paper's calibrated turntable, eq. (12).
    pub fn paper_eq12() -> Self {
        let h = |k, s, c| Harmonic {
            k,
            sin_arcsec: s,
            cos_arcsec: c,
        };
        EncoderError {
            a0_arcsec: 2.0549,
            harmonics: vec![
                h(1, -2.2607, -0.8042),
                h(2, 0.0953, -1.6863),
                h(3, -0.2602, 0.9975),
                h(4, 0.0083, 0.0769),
                h(5, 0.0693, -0.0006),
            ],
        }
    }

    /// A pure first harmonic `amplitude·sin(α + phase)`, arcsec (the paper's §2 example).
    pub fn first_harmonic(amplitude_arcsec: f64, phase_rad: f64) -> Self {
        EncoderError {
            a0_arcsec: 0.0,
            harmonics: vec![Harmonic {
                k: 1,
                sin_arcsec: amplitude_arcsec * phase_rad.cos(),
                cos_arcsec: amplitude_arcsec * phase_rad.sin(),
            }],
        }
    }

    /// True when f ≡ 0.
    pub fn is_zero(&self) -> bool {
        self.a0_arcsec == 0.0
            && self
                .harmonics
                .iter()
                .all(|h| h.sin_arcsec == 0.0 && h.cos_arcsec == 0.0)
    }

    /// Check the coefficients are finite and each order appears once, k ≥ 1.
    pub fn validate(&self) -> Result<(), String> {
        if !self.a0_arcsec.is_finite() {
            return Err("a0_arcsec is not a finite number".into());
        }
        let mut seen = std::collections::BTreeSet::new();
        for h in &self.harmonics {
            if h.k == 0 {
                return Err("harmonic k = 0: the constant term is a0_arcsec".into());
            }
            if !seen.insert(h.k) {
                return Err(format!("harmonic k = {} appears more than once", h.k));
            }
            if !h.sin_arcsec.is_finite() || !h.cos_arcsec.is_finite() {
                return Err(format!("harmonic k = {} has a non-finite coefficient", h.k));
            }
            if h.sin_arcsec.abs() > 3600.0 || h.cos_arcsec.abs() > 3600.0 {
                return Err(format!(
                    "harmonic k = {} has a coefficient over 3600″: encoder errors are arcseconds, check the units",
                    h.k
                ));
            }
        }
        // Compensation inverts α′ = α + f(α) by fixed-point iteration, which needs |f′| ≪ 1.
        let slope: f64 = self
            .harmonics
            .iter()
            .map(|h| h.k as f64 * h.sin_arcsec.hypot(h.cos_arcsec) * RAD_PER_ARCSEC)
            .sum();
        if slope > 0.05 {
            return Err(format!(
                "the error's slope Σ k·|A_k, B_k| is {slope:.3} rad/rad; compensation needs it well under 0.05"
            ));
        }
        Ok(())
    }

    /// f(α) in arcsec at the angle `angle_rad`.
    pub fn error_arcsec(&self, angle_rad: f64) -> f64 {
        let mut f = self.a0_arcsec;
        for h in &self.harmonics {
            let (s, c) = (h.k as f64 * angle_rad).sin_cos();
            f += h.sin_arcsec * s + h.cos_arcsec * c;
        }
        f
    }

    /// f(α) in radians at the angle `angle_rad`.
    pub fn error_rad(&self, angle_rad: f64) -> f64 {
        self.error_arcsec(angle_rad) * RAD_PER_ARCSEC
    }

    /// The error prepared for evaluation at many angles ([`EncoderEval`]): what a loop over
    /// samples should hold.
    pub fn eval(&self) -> EncoderEval {
        EncoderEval::new(self)
    }

    /// f(α) (rad) and its slope f′(α) (rad/rad), from one sine and cosine
    /// ([`EncoderEval::error_and_slope_rad`]).
    pub fn error_and_slope_rad(&self, angle_rad: f64) -> (f64, f64) {
        self.eval().error_and_slope_rad(angle_rad)
    }

    /// The true angle (rad) from an encoder reading (rad) ([`EncoderEval::compensate_rad`]).
    pub fn compensate_rad(&self, measured_rad: f64) -> f64 {
        self.eval().compensate_rad(measured_rad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn eq12_at_zero_is_a0_plus_cosines() {
        let f = EncoderError::paper_eq12();
        let expected = 2.0549 - 0.8042 - 1.6863 + 0.9975 + 0.0769 - 0.0006;
        assert!((f.error_arcsec(0.0) - expected).abs() < 1e-12);
    }

    #[test]
    fn first_harmonic_is_amplitude_sin_alpha_plus_phase() {
        let f = EncoderError::first_harmonic(1.5, 0.3);
        for i in 0..20 {
            let a = i as f64 * 0.37;
            assert!((f.error_arcsec(a) - 1.5 * (a + 0.3).sin()).abs() < 1e-12);
        }
    }

    #[test]
    fn fast_evaluation_matches_direct() {
        let f = EncoderError::paper_eq12();
        for i in 0..100 {
            let a = i as f64 * 0.731 - 20.0;
            let (v, d) = f.error_and_slope_rad(a);
            assert!((v - f.error_rad(a)).abs() < 1e-18);
            let h = 1e-6;
            let numeric = (f.error_rad(a + h) - f.error_rad(a - h)) / (2.0 * h);
            assert!((d - numeric).abs() < 1e-12, "{d} vs {numeric}");
        }
    }

    #[test]
    fn validation_rejects_duplicates_and_k0() {
        let mut f = EncoderError::paper_eq12();
        f.harmonics.push(f.harmonics[0]);
        assert!(f.validate().unwrap_err().contains("more than once"));
        let f = EncoderError {
            a0_arcsec: 0.0,
            harmonics: vec![Harmonic {
                k: 0,
                sin_arcsec: 1.0,
                cos_arcsec: 0.0,
            }],
        };
        assert!(f.validate().is_err());
    }

    #[test]
    fn earth_amplitude_at_30_30() {
        let a = expected_earth_amplitude_rad_per_s(
            &Site { latitude_deg: 30.0 },
            &Mount {
                sensitive_axis_elevation_deg: 30.0,
                axis_azimuth_offset_deg: 0.0,
            },
        );
        assert!((a - EARTH_RATE_RAD_PER_S * 0.75).abs() < 1e-18);
    }

    proptest! {
        #[test]
        fn compensation_inverts_the_error(angle in -20.0f64..20.0) {
            let f = EncoderError::paper_eq12();
            let measured = angle + f.error_rad(angle);
            let back = f.compensate_rad(measured);
            prop_assert!((back - angle).abs() < 1e-12);
        }

        #[test]
        fn wrap_stays_in_range(a in -1e6f64..1e6) {
            let w = wrap_deg_0_360(a);
            prop_assert!((0.0..360.0).contains(&w));
            let d = wrap_deg_pm180(a);
            prop_assert!(d > -180.0 && d <= 180.0);
        }
    }
}
