//! The physics of a simulated bench (paper eq. 1), one definition for the core simulator
//! (`simulate`) and the `sim` device:
//!
//! * [`BenchParams`]: the numbers describing a bench, with the one set of defaults;
//! * [`GyroModel`]: the RLG angle increment over a sample interval in which the table angle
//!   goes linearly from α0 to α1 (β = φ + ψ; Earth rate (ω_x, ω_y, ω_z) in the optionally
//!   tilted table frame):
//!   `ΔG = (1 + k_sf)·[Δα sinθ + sinθ ω_z Δt + cosθ (ω_x ∫cos(α+β) dt + ω_y ∫sin(α+β) dt)]
//!   + bias·Δt`, and the ARW increment;
//! * [`EncoderModel`]: the encoder reading `α′ = α + f(α) + noise`, quantized;
//! * the counter `⌊G/Q⌋` and its wrap: [`super::counter`].
//!
//! Angles inside are radians, times seconds; parameter names carry their units.

use super::phasor::{mul, Phasor};
use super::{
    arw_rad_per_sqrt_s, EncoderError, EncoderEval, EARTH_RATE_RAD_PER_S, RAD_PER_ARCSEC, S_PER_H,
};
use rand::Rng;
use rand_distr::StandardNormal;

/// Default random seed of a simulated bench.
pub const DEFAULT_SEED: u64 = 1;

/// The numbers describing one simulated bench, in the units of their names. The default is
/// the paper's setup at its test site, noise-free (values in parentheses).
#[derive(Debug, Clone, PartialEq)]
pub struct BenchParams {
    /// Latitude L, degrees (28.2).
    pub latitude_deg: f64,
    /// True azimuth φ of the turntable zero reference, degrees, in the α sense (226.54).
    pub azimuth_deg: f64,
    /// Sensitive-axis elevation θ above the table plane, degrees (30).
    pub sensitive_axis_elevation_deg: f64,
    /// Encoder angle ψ of the axis' horizontal projection, degrees (0).
    pub axis_azimuth_offset_deg: f64,
    /// RLG pulse weight Q, arcsec/pulse (0.466).
    pub scale_factor_arcsec_per_pulse: f64,
    /// Scale-factor error k_sf, ppm (0): the true Q differs from the nominal one.
    pub scale_factor_error_ppm: f64,
    /// Constant gyro bias, °/h (0).
    pub bias_deg_per_h: f64,
    /// Angle random walk N, °/√h (0).
    pub angle_random_walk_deg_per_sqrt_h: f64,
    /// Table axis tilt from the vertical (level error), arcsec (0).
    pub level_tilt_arcsec: f64,
    /// Direction the axis tilts towards, degrees from north in the α sense (0).
    pub level_tilt_azimuth_deg: f64,
    /// Encoder periodic error f(α), arcsec, measured minus true (none).
    pub encoder_error: EncoderError,
    /// Encoder resolution (one count), arcsec (0: continuous).
    pub encoder_resolution_arcsec: f64,
    /// Encoder white reading noise, 1σ, arcsec (0).
    pub encoder_noise_arcsec: f64,
}

impl Default for BenchParams {
    fn default() -> Self {
        BenchParams {
            latitude_deg: 28.2,
            azimuth_deg: 226.54,
            sensitive_axis_elevation_deg: 30.0,
            axis_azimuth_offset_deg: 0.0,
            scale_factor_arcsec_per_pulse: 0.466,
            scale_factor_error_ppm: 0.0,
            bias_deg_per_h: 0.0,
            angle_random_walk_deg_per_sqrt_h: 0.0,
            level_tilt_arcsec: 0.0,
            level_tilt_azimuth_deg: 0.0,
            encoder_error: EncoderError::default(),
            encoder_resolution_arcsec: 0.0,
            encoder_noise_arcsec: 0.0,
        }
    }
}

/// `∫ (cos, sin)(α + β) dt` over an interval where α goes linearly from `a0` to `a1` (rad) in
/// `dt` (s); result in s.
#[inline]
pub fn integral_cos_sin(a0: f64, a1: f64, beta: f64, dt: f64) -> (f64, f64) {
    let (s, c) = (0.5 * (a0 + a1) + beta).sin_cos();
    integral_cos_sin_turned(a0, a1, dt, (c, s))
}

/// [`integral_cos_sin`] given `e^{i((a0 + a1)/2 + β)}`, the mid angle's phasor turned by β.
#[inline]
fn integral_cos_sin_turned(a0: f64, a1: f64, dt: f64, (c, s): Phasor) -> (f64, f64) {
    let half = 0.5 * (a1 - a0);
    let sinc = if half.abs() < 1e-4 {
        1.0 - half * half / 6.0
    } else {
        half.sin() / half
    };
    (dt * sinc * c, dt * sinc * s)
}

/// A white Gaussian increment `sigma·N(0, 1)`; 0 without a draw when `sigma` is 0, so a
/// noise-free bench leaves the random stream untouched.
#[inline]
pub fn gaussian<R: Rng + ?Sized>(sigma: f64, rng: &mut R) -> f64 {
    if sigma > 0.0 {
        sigma * rng.sample::<f64, _>(StandardNormal)
    } else {
        0.0
    }
}

/// The RLG's view of eq. 1, precomputed from [`BenchParams`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GyroModel {
    sin_theta: f64,
    cos_theta: f64,
    /// Earth rate in the table frame (x: zero reference, y: 90° in the α sense, z: axis), rad/s.
    earth_table_rad_s: [f64; 3],
    /// β = φ + ψ, rad, and `e^{iβ}`.
    beta_rad: f64,
    beta: Phasor,
    /// 1 + k_sf.
    sf: f64,
    bias_rad_s: f64,
    arw_rad_per_sqrt_s: f64,
}

impl GyroModel {
    pub fn new(p: &BenchParams) -> Self {
        let theta = p.sensitive_axis_elevation_deg.to_radians();
        let lat = p.latitude_deg.to_radians();
        // Earth rate in the level frame (x: north, y: 90° from north in the α sense, z: up),
        // then in the table frame tilted by δ towards the tilt azimuth.
        let w_level = nalgebra::Vector3::new(
            EARTH_RATE_RAD_PER_S * lat.cos(),
            0.0,
            EARTH_RATE_RAD_PER_S * lat.sin(),
        );
        let tilt = p.level_tilt_arcsec * RAD_PER_ARCSEC;
        let w_table = if tilt > 0.0 {
            let g = p.level_tilt_azimuth_deg.to_radians();
            // Tilting the z axis towards horizontal direction g: rotate about (−sin g, cos g, 0).
            let axis =
                nalgebra::Unit::new_normalize(nalgebra::Vector3::new(-g.sin(), g.cos(), 0.0));
            let rot = nalgebra::Rotation3::from_axis_angle(&axis, tilt);
            rot.inverse() * w_level
        } else {
            w_level
        };
        let beta_rad = (p.azimuth_deg + p.axis_azimuth_offset_deg).to_radians();
        GyroModel {
            sin_theta: theta.sin(),
            cos_theta: theta.cos(),
            earth_table_rad_s: [w_table.x, w_table.y, w_table.z],
            beta_rad,
            beta: (beta_rad.cos(), beta_rad.sin()),
            sf: 1.0 + p.scale_factor_error_ppm * 1e-6,
            bias_rad_s: p.bias_deg_per_h.to_radians() / S_PER_H,
            arw_rad_per_sqrt_s: arw_rad_per_sqrt_s(p.angle_random_walk_deg_per_sqrt_h),
        }
    }

    /// Noise-free gyro angle increment ΔG (rad) while the table angle goes linearly from `a0`
    /// to `a1` (rad) in `dt` (s).
    #[inline]
    pub fn increment_rad(&self, a0: f64, a1: f64, dt: f64) -> f64 {
        let (s, c) = (0.5 * (a0 + a1) + self.beta_rad).sin_cos();
        self.increment_turned(a0, a1, dt, (c, s))
    }

    /// [`increment_rad`](Self::increment_rad) given `mid = e^{i(a0 + a1)/2}` (carried by the
    /// caller from sample to sample, [`super::phasor::HalfAngle::mid`]): no sine or cosine.
    #[inline]
    pub(crate) fn increment_from_mid_rad(&self, a0: f64, a1: f64, dt: f64, mid: Phasor) -> f64 {
        self.increment_turned(a0, a1, dt, mul(mid, self.beta))
    }

    /// The increment given the mid angle's phasor turned by β.
    #[inline]
    fn increment_turned(&self, a0: f64, a1: f64, dt: f64, turned: Phasor) -> f64 {
        let (ic, is) = integral_cos_sin_turned(a0, a1, dt, turned);
        let [wx, wy, wz] = self.earth_table_rad_s;
        let rate_term = (a1 - a0) * self.sin_theta
            + self.sin_theta * wz * dt
            + self.cos_theta * (wx * ic + wy * is);
        self.sf * rate_term + self.bias_rad_s * dt
    }

    /// 1σ of the angle-random-walk increment over `dt` (s), rad: `N·√dt`.
    pub fn arw_step_rad(&self, dt: f64) -> f64 {
        self.arw_rad_per_sqrt_s * dt.sqrt()
    }
}

/// The encoder: `α′ = α + f(α) + noise`, rounded to its resolution (radians).
#[derive(Debug, Clone, PartialEq)]
pub struct EncoderModel {
    error: EncoderError,
    /// `error`, ready for evaluation at every sample.
    eval: EncoderEval,
    resolution_rad: f64,
    noise_rad: f64,
}

impl EncoderModel {
    pub fn new(p: &BenchParams) -> Self {
        EncoderModel {
            error: p.encoder_error.clone(),
            eval: p.encoder_error.eval(),
            resolution_rad: p.encoder_resolution_arcsec * RAD_PER_ARCSEC,
            noise_rad: p.encoder_noise_arcsec * RAD_PER_ARCSEC,
        }
    }

    /// The periodic error f(α).
    pub fn error(&self) -> &EncoderError {
        &self.error
    }

    /// The reading (rad) for a true angle (rad), with noise drawn from `rng` if it has any.
    #[inline]
    pub fn read_rad<R: Rng + ?Sized>(&self, true_rad: f64, rng: &mut R) -> f64 {
        let reading = true_rad + self.eval.error_and_slope_rad(true_rad).0;
        self.quantize(reading + gaussian(self.noise_rad, rng))
    }

    /// [`read_rad`](Self::read_rad) given `e1 = e^{iα}` of the true angle too (carried by the
    /// caller, [`super::phasor::HalfAngle::end`]).
    #[inline]
    pub(crate) fn read_with_unit_rad<R: Rng + ?Sized>(
        &self,
        true_rad: f64,
        e1: Phasor,
        rng: &mut R,
    ) -> f64 {
        let reading = true_rad + self.eval.error_rad_with_unit(true_rad, e1);
        self.quantize(reading + gaussian(self.noise_rad, rng))
    }

    /// The reading (rad) for a true angle (rad) without the reading noise.
    #[inline]
    pub fn read_noise_free_rad(&self, true_rad: f64) -> f64 {
        self.quantize(true_rad + self.eval.error_and_slope_rad(true_rad).0)
    }

    #[inline]
    fn quantize(&self, reading_rad: f64) -> f64 {
        if self.resolution_rad > 0.0 {
            (reading_rad / self.resolution_rad).round() * self.resolution_rad
        } else {
            reading_rad
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn increment_is_eq2_without_tilt() {
        // Eq. (2) over one interval at constant rate Ω.
        let p = BenchParams::default();
        let g = GyroModel::new(&p);
        let (a0, a1, dt) = (0.3f64, 0.3 + 10f64.to_radians() * 0.5, 0.5);
        let (lat, th, phi) = (
            p.latitude_deg.to_radians(),
            p.sensitive_axis_elevation_deg.to_radians(),
            p.azimuth_deg.to_radians(),
        );
        let w = EARTH_RATE_RAD_PER_S;
        let expected = (a1 - a0) * th.sin()
            + w * lat.sin() * th.sin() * dt
            + w * lat.cos() * th.cos() / 10f64.to_radians() * ((a1 + phi).sin() - (a0 + phi).sin());
        assert!((g.increment_rad(a0, a1, dt) - expected).abs() < 1e-15);
    }

    #[test]
    fn noise_free_draws_nothing() {
        use rand::SeedableRng;
        let mut a = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let b = a.clone();
        assert_eq!(gaussian(0.0, &mut a), 0.0);
        let e = EncoderModel::new(&BenchParams::default());
        assert_eq!(e.read_rad(1.0, &mut a), 1.0);
        assert_eq!(a, b);
    }
}
