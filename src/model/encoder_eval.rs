//! An encoder error prepared for evaluation at sample after sample ([`EncoderEval`]): its
//! harmonics as dense coefficients by order, so that `f(α)` and `f′(α)` take one sine and
//! cosine and `k_max − 1` complex products (the harmonics' `e^{ikα}` are powers of `e^{iα}`),
//! with nothing looked up or allocated per sample.

use super::{EncoderError, Harmonic, RAD_PER_ARCSEC};

/// Highest order evaluated by powers of `e^{iα}`; beyond it, each harmonic by its own sine.
const MAX_POWER_ORDER: usize = 16;

/// [`EncoderError`] ready for evaluation ([`EncoderError::eval`]).
#[derive(Debug, Clone, PartialEq)]
pub struct EncoderEval {
    a0_arcsec: f64,
    /// (sin, cos) coefficient of order k at index k − 1, arcsec (zero for orders not given).
    coef_arcsec: [(f64, f64); MAX_POWER_ORDER],
    /// Highest order with a harmonic (0: the constant only).
    k_max: usize,
    /// The harmonics themselves, when an order is beyond [`MAX_POWER_ORDER`].
    direct: Option<Vec<Harmonic>>,
}

impl EncoderEval {
    pub fn new(error: &EncoderError) -> Self {
        let k_max = error
            .harmonics
            .iter()
            .map(|h| h.k as usize)
            .max()
            .unwrap_or(0);
        let mut coef_arcsec = [(0.0, 0.0); MAX_POWER_ORDER];
        let mut a0_arcsec = error.a0_arcsec;
        let direct = if k_max > MAX_POWER_ORDER {
            Some(error.harmonics.clone())
        } else {
            for h in &error.harmonics {
                if h.k == 0 {
                    // cos 0α = 1: a constant.
                    a0_arcsec += h.cos_arcsec;
                } else {
                    let c = &mut coef_arcsec[h.k as usize - 1];
                    c.0 += h.sin_arcsec;
                    c.1 += h.cos_arcsec;
                }
            }
            None
        };
        EncoderEval {
            a0_arcsec,
            coef_arcsec,
            k_max,
            direct,
        }
    }

    /// f(α) (rad) and its slope f′(α) (rad/rad) at `angle_rad`.
    #[inline]
    pub fn error_and_slope_rad(&self, angle_rad: f64) -> (f64, f64) {
        if self.k_max == 0 {
            return (self.a0_arcsec * RAD_PER_ARCSEC, 0.0);
        }
        let mut f = self.a0_arcsec;
        let mut d = 0.0;
        if let Some(harmonics) = &self.direct {
            // Unusual orders: each harmonic directly.
            for h in harmonics {
                let k = h.k as f64;
                let (sn, cs) = (k * angle_rad).sin_cos();
                f += h.sin_arcsec * sn + h.cos_arcsec * cs;
                d += k * (h.sin_arcsec * cs - h.cos_arcsec * sn);
            }
            return (f * RAD_PER_ARCSEC, d * RAD_PER_ARCSEC);
        }
        let (s1, c1) = angle_rad.sin_cos();
        self.error_and_slope_from_unit((c1, s1))
    }

    /// f(α) (rad) at `angle_rad`, given `e1 = (cos α, sin α)` as well (carried by the caller):
    /// no sine or cosine here when the error is evaluated by powers.
    #[inline]
    pub fn error_rad_with_unit(&self, angle_rad: f64, e1: (f64, f64)) -> f64 {
        if self.k_max > 0 && self.by_powers() {
            self.error_and_slope_from_unit(e1).0
        } else {
            self.error_and_slope_rad(angle_rad).0
        }
    }

    /// True when the error is evaluated by powers of `e^{iα}` (every order ≤ 16), so that
    /// [`error_and_slope_from_unit`](Self::error_and_slope_from_unit) applies.
    pub fn by_powers(&self) -> bool {
        self.direct.is_none()
    }

    /// The constant term, arcsec.
    pub fn a0_arcsec(&self) -> f64 {
        self.a0_arcsec
    }

    /// The (sin, cos) coefficients of orders 1..=k_max, arcsec (zero for orders not given).
    pub fn coefficients_arcsec(&self) -> &[(f64, f64)] {
        &self.coef_arcsec[..self.k_max]
    }

    /// f(α) (rad) and f′(α) (rad/rad) from `e1 = (cos α, sin α)`, for an error evaluated
    /// [`by_powers`](Self::by_powers). A vector version may take the powers and sums
    /// otherwise (f is arcseconds: its last bits move the compensated angle far below an ulp).
    #[inline]
    pub fn error_and_slope_from_unit(&self, e1: (f64, f64)) -> (f64, f64) {
        debug_assert!(self.by_powers());
        let (c1, s1) = e1;
        let mut f = self.a0_arcsec;
        let mut d = 0.0;
        let (mut cs, mut sn) = (c1, s1);
        for (k, &(a, b)) in self.coefficients_arcsec().iter().enumerate() {
            if k > 0 {
                (cs, sn) = (cs * c1 - sn * s1, cs * s1 + sn * c1);
            }
            f += a * sn + b * cs;
            d += (k + 1) as f64 * (a * cs - b * sn);
        }
        (f * RAD_PER_ARCSEC, d * RAD_PER_ARCSEC)
    }

    /// [`compensate_rad`](Self::compensate_rad) given `e1 = (cos α′, sin α′)` too.
    #[inline]
    pub fn compensate_from_unit(&self, measured_rad: f64, e1: (f64, f64)) -> f64 {
        let (f, d) = self.error_and_slope_from_unit(e1);
        measured_rad - f / (1.0 + d)
    }

    /// Invert `α′ = α + f(α)`: the true angle (rad) from an encoder reading (rad). With
    /// `δ = α′ − α = f(α′ − δ) ≈ f(α′) − f′(α′)·δ`, `α = α′ − f(α′)/(1 + f′(α′))`; what is
    /// left is of order f″·f², under 1e-12 rad (2e-7″) for arcsecond-sized errors.
    #[inline]
    pub fn compensate_rad(&self, measured_rad: f64) -> f64 {
        let (f, d) = self.error_and_slope_rad(measured_rad);
        measured_rad - f / (1.0 + d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The dense evaluation is the sum over the harmonics, term by term: eq. 12, orders given
    /// out of order and with gaps, a constant alone, and an order past the powers.
    #[test]
    fn evaluation_is_the_sum_of_the_harmonics() {
        let h = |k, s, c| Harmonic {
            k,
            sin_arcsec: s,
            cos_arcsec: c,
        };
        let cases = [
            EncoderError::paper_eq12(),
            EncoderError {
                a0_arcsec: -1.0,
                harmonics: vec![h(7, 0.3, -0.2), h(1, 2.0, 0.5), h(3, 0.0, 1.0)],
            },
            EncoderError {
                a0_arcsec: 3.0,
                harmonics: vec![],
            },
            EncoderError {
                a0_arcsec: 0.0,
                harmonics: vec![h(2, 0.4, 0.1), h(40, 0.02, -0.05)],
            },
        ];
        for e in &cases {
            let eval = EncoderEval::new(e);
            for i in 0..500 {
                let a = -20.0 + i as f64 * 0.0873;
                let (mut f, mut d) = (e.a0_arcsec, 0.0);
                for h in &e.harmonics {
                    let k = h.k as f64;
                    f += h.sin_arcsec * (k * a).sin() + h.cos_arcsec * (k * a).cos();
                    d += k * (h.sin_arcsec * (k * a).cos() - h.cos_arcsec * (k * a).sin());
                }
                let (gf, gd) = eval.error_and_slope_rad(a);
                assert!((gf - f * RAD_PER_ARCSEC).abs() < 1e-17, "{e:?} at {a}");
                assert!((gd - d * RAD_PER_ARCSEC).abs() < 1e-15, "{e:?} at {a}");
                // The inverse reads the true angle back from its reading.
                let reading = a + eval.error_and_slope_rad(a).0;
                assert!((eval.compensate_rad(reading) - a).abs() < 1e-12);
            }
        }
    }
}
