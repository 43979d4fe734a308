//! Unit phasors `e^{ix} = (cos x, sin x)` carried from sample to sample instead of a `sin_cos`
//! per sample (the simulator's angles, the solvers' regressor rows): a small step turns the previous phasor by its Taylor series (exact to rounding
//! for steps under [`SMALL_HALF_STEP_RAD`]); the phasor is set exactly again every
//! [`ANCHOR_STEPS`] steps, and after any large step, so rounding never builds up.

/// A unit phasor `(cos x, sin x)`.
pub(crate) type Phasor = (f64, f64);

/// Largest half-angle step (rad) taken by [`small_turn`]: its truncation error is below
/// `x⁶/720 ≈ 9·10⁻²⁰` there (a step of 0.23°: the solver's decimated increments, 0.2° at
/// most, take it too).
pub(crate) const SMALL_HALF_STEP_RAD: f64 = 2e-3;

/// Steps between two exact settings of a carried phasor.
pub(crate) const ANCHOR_STEPS: u32 = 4096;

/// The product of two phasors: the sum of their angles.
#[inline(always)]
pub(crate) fn mul(a: Phasor, b: Phasor) -> Phasor {
    (a.0 * b.0 - a.1 * b.1, a.0 * b.1 + a.1 * b.0)
}

/// `e^{ix}` for `|x| <` [`SMALL_HALF_STEP_RAD`], by Taylor to `x⁴` and `x⁵`.
#[inline(always)]
pub(crate) fn small_turn(x: f64) -> Phasor {
    let x2 = x * x;
    // Multiplications by the reciprocals (a division by a constant stays a division).
    let c = 1.0 - x2 * (0.5 - x2 * (1.0 / 24.0));
    let sn = x * (1.0 - x2 * (1.0 / 6.0 - x2 * (1.0 / 120.0)));
    (c, sn)
}

/// The half-angle phasor `e^{iα/2}` of a sequence of angles α (rad), carried from each angle
/// to the next: `e^{iη}` of every interval, `η` its mid angle, and `e^{iα}` of its end, with a
/// `sin_cos` every [`ANCHOR_STEPS`] samples instead of one per sample.
#[derive(Debug, Clone, Copy)]
pub(crate) struct HalfAngle {
    alpha_rad: f64,
    half: Phasor,
    since_anchor: u32,
    started: bool,
}

impl HalfAngle {
    pub(crate) fn new() -> Self {
        HalfAngle {
            alpha_rad: 0.0,
            half: (1.0, 0.0),
            since_anchor: 0,
            started: false,
        }
    }

    /// `e^{i(a0 + a1)/2}` (rad) for the interval from `a0` to `a1`, carried on from the last
    /// interval's end when `a0` is it (set exactly otherwise).
    #[inline]
    pub(crate) fn mid(&mut self, a0_rad: f64, a1_rad: f64) -> Phasor {
        if !self.started || a0_rad != self.alpha_rad {
            self.set(a0_rad);
        }
        let h0 = self.half;
        let half_step = 0.5 * (a1_rad - a0_rad);
        self.since_anchor += 1;
        if half_step.abs() < SMALL_HALF_STEP_RAD && self.since_anchor < ANCHOR_STEPS {
            self.half = mul(h0, small_turn(half_step));
            self.alpha_rad = a1_rad;
        } else {
            self.set(a1_rad);
        }
        mul(h0, self.half)
    }

    /// `e^{iα}` of the last interval's end α (its half-angle phasor squared); `None` before any.
    #[inline]
    pub(crate) fn end(&self) -> Option<Phasor> {
        self.started.then(|| mul(self.half, self.half))
    }

    #[cold]
    fn set(&mut self, alpha_rad: f64) {
        let (s, c) = (0.5 * alpha_rad).sin_cos();
        *self = HalfAngle {
            alpha_rad,
            half: (c, s),
            since_anchor: 0,
            started: true,
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The carried mid-interval phasor is the exact one to rounding over many anchors, through
    /// small and large steps, backwards and after a break in the chain.
    #[test]
    fn the_carried_phasor_is_the_exact_one() {
        let mut h = HalfAngle::new();
        let mut a = 0.3;
        let mut worst: f64 = 0.0;
        for i in 0..20_000u32 {
            let step = match i % 5000 {
                0 => 0.4,                   // a large step: set exactly
                _ if i > 15_000 => -1.7e-4, // turning the other way
                _ => 1.7e-4 + 1e-6 * f64::from(i % 7),
            };
            // A break: the next interval does not start where the last one ended.
            let a0 = if i == 12_345 { a + 0.01 } else { a };
            let a1 = a0 + step;
            let (c, s) = h.mid(a0, a1);
            let (s_want, c_want) = (0.5 * (a0 + a1)).sin_cos();
            worst = worst.max((c - c_want).abs()).max((s - s_want).abs());
            a = a1;
        }
        assert!(worst < 1e-12, "worst deviation {worst}");
    }
}
