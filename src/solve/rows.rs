//! The GLS regressor rows `[h…, Y]`, one per increment: which columns ([`Layout`]) and how
//! they are built ([`RowBuilder`]: a phasor recurrence instead of a sine and cosine per
//! sample, and four or eight rows at once in AVX2 or AVX-512 vectors).

use super::preprocess::Setup;
#[cfg(target_arch = "x86_64")]
use super::simd::F64s;
use super::MAX_HARMONICS;
use crate::model::phasor::{mul, small_turn, Phasor, ANCHOR_STEPS, SMALL_HALF_STEP_RAD};
use crate::model::{EncoderError, EncoderEval};
use crate::session::Sample;

/// Which columns a regressor row has, in order: Earth cos, Earth sin, encoder harmonics
/// (sin k, cos k for k = 1..=harmonics), then bias, then drift. The observation Y follows as
/// the last element of every row.
///
/// Parameter units: Earth columns `A cos φ`, `A sin φ` (rad/s); harmonic columns the encoder
/// coefficients in arcsec; bias rad/s; drift rad/s².
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Layout {
    pub(crate) harmonics: usize,
    pub(crate) bias: bool,
    pub(crate) drift: bool,
}

impl Layout {
    pub(crate) fn columns(&self) -> usize {
        2 + 2 * self.harmonics + self.bias as usize + self.drift as usize
    }

    /// Column of the sin kα coefficient (cos kα is the next one).
    pub(crate) fn harmonic_col(&self, k: usize) -> usize {
        2 + 2 * (k - 1)
    }

    pub(crate) fn bias_col(&self) -> Option<usize> {
        self.bias.then_some(2 + 2 * self.harmonics)
    }

    pub(crate) fn drift_col(&self) -> Option<usize> {
        self.drift
            .then_some(2 + 2 * self.harmonics + self.bias as usize)
    }

    /// The layout with a bias column whose rows are `m` long (columns + Y): the row length
    /// fixes harmonics and drift, so the hot loop can know them at compile time.
    pub(crate) const fn with_bias_for_row_len(m: usize) -> Layout {
        let drift = (m - 4) % 2 == 1;
        Layout {
            harmonics: (m - 4 - drift as usize) / 2,
            bias: true,
            drift,
        }
    }
}

/// A row's residual against parameters `x` as one dot product: the row `[h…, y, 0…]` times
/// the weights `[−x, 1, 0…]`, in four interleaved partial sums (a 4-lane vector; summed one
/// after the other, each row was a chain of `M` dependent adds).
#[derive(Debug, Clone, Copy)]
pub(crate) struct ResidualWeights<const P: usize>([f64; P]);

impl<const P: usize> ResidualWeights<P> {
    /// For rows `M` long (`M − 1` columns, then y), `x` at least `M − 1` long (its first
    /// `M − 1` values are used).
    pub(crate) fn new<const M: usize>(x: &[f64]) -> Self {
        const { assert!(P.is_multiple_of(4) && P >= M) };
        let mut w = [0.0; P];
        for (wj, xj) in w.iter_mut().zip(&x[..M - 1]) {
            *wj = -xj;
        }
        w[M - 1] = 1.0;
        ResidualWeights(w)
    }

    /// `y − h·x` of the row `v` (rad).
    #[inline(always)]
    pub(crate) fn residual(&self, v: &[f64; P]) -> f64 {
        let mut lanes = [0.0; 4];
        for (vq, wq) in v.chunks_exact(4).zip(self.0.chunks_exact(4)) {
            for l in 0..4 {
                lanes[l] += vq[l] * wq[l];
            }
        }
        (lanes[0] + lanes[1]) + (lanes[2] + lanes[3])
    }
}

/// What a block of vector rows is made into: `A` holds the sum of squares
/// ([`RowsOut::RowsAndSquares`]): a vector of lanes in a vector step, a number for a block.
#[derive(Debug)]
pub(crate) enum RowsOut<'a, A, const P: usize> {
    /// The rows, written out.
    Rows,
    /// Only each row's residual against the weights, in its first value (a residual pass).
    Residuals(&'a ResidualWeights<P>),
    /// The rows written out, and the squares of their residuals against the weights added
    /// into `A` (an accumulate pass that sums the residual squares against a given fit: from
    /// the columns as they are built, not the rows read back).
    RowsAndSquares(&'a ResidualWeights<P>, &'a mut A),
}

/// `x.sin_cos()`, never inlined (see [`RowBuilder::push`]).
#[cold]
#[inline(never)]
fn sin_cos_out_of_line(x: f64) -> (f64, f64) {
    x.sin_cos()
}

/// The compensated angle (rad) of the reading `raw_rad`, and `e^{iα′}` of the reading when
/// the error is evaluated by powers (the vector builders carry it on), never inlined (see
/// [`RowBuilder::push`]).
#[inline(never)]
fn compensate_out_of_line(c: &EncoderEval, raw_rad: f64) -> (f64, Phasor) {
    if !c.by_powers() {
        return (c.compensate_rad(raw_rad), (1.0, 0.0));
    }
    let (sn, cs) = raw_rad.sin_cos();
    (c.compensate_from_unit(raw_rad, (cs, sn)), (cs, sn))
}

/// Builds regressor rows `[h…, Y]` from samples, one per increment, without a sine or cosine
/// per sample: the half-angle phasor `e^{iα/2}` advances by the small increment (Taylor to
/// machine precision) and is re-anchored exactly every 4096 samples or on large steps.
#[derive(Debug, Clone)]
pub(crate) struct RowBuilder {
    pub(super) setup: Setup,
    pub(super) layout: Layout,
    /// The compensation ready for evaluation, sample after sample.
    compensator: Option<EncoderEval>,
    pub(super) psi: Phasor,
    pub(super) psi_is_zero: bool,
    pub(super) fixed_t_ref: bool,
    /// What changes from sample to sample (a hot loop copies it into registers).
    pub(crate) state: RowState,
}

/// The per-sample state of a [`RowBuilder`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct RowState {
    pub(super) started: bool,
    /// The previous sample: time (s), angle (rad), e^{iα/2}.
    pub(super) prev_t_s: f64,
    pub(super) prev_alpha_rad: f64,
    pub(super) prev_half: Phasor,
    pub(super) t_ref_s: f64,
    pub(super) since_anchor: u32,
    /// With a compensation: the previous reading α′ (rad) and e^{iα′}, exact from a row built
    /// alone, carried by a Taylor step through vector rows (re-anchored with the half-angle
    /// phasor, every 4096 samples at most).
    pub(super) prev_raw_rad: f64,
    pub(super) prev_raw: Phasor,
}

impl RowBuilder {
    /// `layout` must have the bias column (every solver fit has one).
    pub(crate) fn new(setup: Setup, layout: Layout, compensation: Option<EncoderError>) -> Self {
        assert!(layout.harmonics <= MAX_HARMONICS && layout.bias);
        let psi = (setup.psi_rad.cos(), setup.psi_rad.sin());
        let psi_is_zero = setup.psi_rad == 0.0;
        RowBuilder {
            setup,
            layout,
            compensator: compensation
                .filter(|c| !c.is_zero())
                .as_ref()
                .map(EncoderError::eval),
            psi,
            psi_is_zero,
            fixed_t_ref: false,
            state: RowState {
                started: false,
                prev_t_s: 0.0,
                prev_alpha_rad: 0.0,
                prev_half: (1.0, 0.0),
                t_ref_s: 0.0,
                since_anchor: 0,
                prev_raw_rad: 0.0,
                prev_raw: (1.0, 0.0),
            },
        }
    }

    /// The compensation ready for evaluation, if the rows apply one.
    pub(super) fn compensator(&self) -> Option<&EncoderEval> {
        self.compensator.as_ref()
    }

    /// Measure the drift column's time from `t_s` instead of the first sample's time (a pass
    /// split in two keeps the whole pass's origin).
    pub(crate) fn set_time_origin(&mut self, t_s: f64) {
        self.state.t_ref_s = t_s;
        self.fixed_t_ref = true;
    }

    /// Feed a sample; for every one after the first, fills `out[..M]` (columns, then Y; `M`
    /// fixes the layout, see [`Layout::with_bias_for_row_len`]; the padding up to `P` is left
    /// alone) and returns the interval Δt (s).
    #[inline(always)]
    pub(crate) fn push<const M: usize, const P: usize>(
        &mut self,
        s: &Sample,
        out: &mut [f64; P],
    ) -> Option<f64> {
        let mut state = self.state;
        let r = self.push_with::<M, P>(&mut state, s, out);
        self.state = state;
        r
    }

    /// [`push`](Self::push) with the state held apart (in a hot loop's registers).
    #[inline(always)]
    pub(crate) fn push_with<const M: usize, const P: usize>(
        &self,
        st: &mut RowState,
        s: &Sample,
        out: &mut [f64; P],
    ) -> Option<f64> {
        // Known at compile time for each M (the loops below unroll and `out` can live in
        // registers).
        let layout = const { Layout::with_bias_for_row_len(M) };
        debug_assert_eq!(layout, self.layout);
        // The rare paths (first sample, re-anchoring, large steps, compensation) are calls
        // kept out of line, so the hot loop around this keeps its sums in registers.
        let mut alpha = s.angle_deg.to_radians();
        if let Some(c) = &self.compensator {
            st.prev_raw_rad = alpha;
            (alpha, st.prev_raw) = compensate_out_of_line(c, alpha);
        }
        if !st.started {
            let (sh, ch) = sin_cos_out_of_line(0.5 * alpha);
            st.started = true;
            st.prev_t_s = s.t_s;
            st.prev_alpha_rad = alpha;
            st.prev_half = (ch, sh);
            if !self.fixed_t_ref {
                st.t_ref_s = s.t_s;
            }
            return None;
        }
        let half_step = 0.5 * (alpha - st.prev_alpha_rad);
        st.since_anchor += 1;
        let small = half_step.abs() < SMALL_HALF_STEP_RAD;
        let half = if small && st.since_anchor < ANCHOR_STEPS {
            mul(st.prev_half, small_turn(half_step))
        } else {
            st.since_anchor = 0;
            let (sh, ch) = sin_cos_out_of_line(0.5 * alpha);
            (ch, sh)
        };
        let dt = s.t_s - st.prev_t_s;
        let setup = &self.setup;
        let y = s.counts as f64 * setup.q_rad
            - (alpha - st.prev_alpha_rad) * setup.sin_theta
            - setup.vertical_rate_rad_s * dt;
        // sin δ and cos δ of the half step δ.
        let (sinc, cos_half_step) = if small {
            let x2 = half_step * half_step;
            let cos = 1.0 - x2 * (0.5 - x2 * (1.0 / 24.0 - x2 * (1.0 / 720.0)));
            (1.0 - x2 * (1.0 / 6.0 - x2 * (1.0 / 120.0)), cos)
        } else {
            let (sn, cs) = sin_cos_out_of_line(half_step);
            (sn / half_step, cs)
        };
        // e^{i(η+ψ)} = e^{iα_i/2} e^{iα_{i−1}/2} e^{iψ}.
        let eta = mul(half, st.prev_half);
        let (c, sn) = if self.psi_is_zero {
            eta
        } else {
            mul(eta, self.psi)
        };
        let w = dt * sinc;
        out[0] = w * c;
        out[1] = -w * sn;
        if layout.harmonics > 0 {
            // −sinθ·(sin kα_i − sin kα_{i−1}, cos kα_i − cos kα_{i−1}) per arcsec as
            // −sinθ·2 sin kδ·(cos kη, −sin kη): sin kδ by the Chebyshev recurrence, e^{ikη} by
            // powers (no difference of nearly equal values, no previous sample's harmonics).
            let two_scale = -2.0 * setup.sin_theta * crate::model::RAD_PER_ARCSEC;
            let two_cos = 2.0 * cos_half_step;
            let (mut s_prev, mut s_k) = (0.0, two_scale * (half_step * sinc));
            let mut z = eta;
            for k in 0..layout.harmonics {
                out[2 + 2 * k] = s_k * z.0;
                out[3 + 2 * k] = -(s_k * z.1);
                (s_prev, s_k) = (s_k, two_cos * s_k - s_prev);
                z = mul(z, eta);
            }
        }
        let col = 2 + 2 * layout.harmonics;
        out[col] = dt;
        if layout.drift {
            out[col + 1] = dt * (0.5 * (s.t_s + st.prev_t_s) - st.t_ref_s);
        }
        out[M - 1] = y;
        st.prev_t_s = s.t_s;
        st.prev_alpha_rad = alpha;
        st.prev_half = half;
        Some(dt)
    }

    /// Four rows at once, in 4-lane AVX2 vectors ([`push_lanes`](Self::push_lanes)). Out of
    /// line: one function a row length, not one a pass that calls it (inlined into every
    /// pass's feed, the builder had grown the program's code by 18 MB).
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[inline(never)]
    pub(crate) unsafe fn push4_avx2<const M: usize, const P: usize>(
        &self,
        st: &mut RowState,
        s: &[Sample],
        rows: &mut [[f64; P]],
        dts_s: &mut [f64],
        out: RowsOut<'_, std::arch::x86_64::__m256d, P>,
    ) -> bool {
        // SAFETY: this function is compiled with AVX2 and FMA (its caller vouches for the CPU).
        unsafe { self.push_lanes::<_, M, P>(st, s, rows, dts_s, out) }
    }

    /// Eight rows at once, in 8-lane AVX-512 vectors ([`push_lanes`](Self::push_lanes)).
    ///
    /// # Safety
    /// The CPU must have AVX2, FMA, AVX-512F and AVX-512VL.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,avx512f,avx512vl")]
    #[inline(never)]
    pub(crate) unsafe fn push8_avx512<const M: usize, const P: usize>(
        &self,
        st: &mut RowState,
        s: &[Sample],
        rows: &mut [[f64; P]],
        dts_s: &mut [f64],
        out: RowsOut<'_, std::arch::x86_64::__m512d, P>,
    ) -> bool {
        // SAFETY: this function is compiled with the features `__m512d` needs (its caller
        // vouches for the CPU).
        unsafe { self.push_lanes::<_, M, P>(st, s, rows, dts_s, out) }
    }

    /// `L` rows at once (`L` = `V::LANES`, one sample a lane; `s` the `L` samples): small
    /// steps, the builder started and not due to re-anchor, a compensation (if any) evaluated
    /// by powers. The
    /// encoder harmonic columns are taken as [`push`](Self::push) takes them.
    /// Fills `rows[..L]` (all `P` values: the padding past `M` zero) and `dts_s[..L]` and
    /// returns true; returns false (and changes nothing) where the case is not plain, for the
    /// caller to go row by row. What is made of the rows is `out`'s: a residual's is taken by
    /// the sums [`ResidualWeights::residual`] takes, bit for bit, from the columns as they are
    /// built.
    ///
    /// The half-angle phasors come from the previous sample's by a 7th-order Taylor step of
    /// up to `L` samples' travel, so the recurrence is carried once per `L` samples; the rows
    /// agree with [`push`](Self::push)'s to rounding. A row's arithmetic does not depend on
    /// its lane, so the widths differ only by where each step starts.
    ///
    /// # Safety
    /// The CPU features `V` needs ([`F64s`]); inlined into a function compiled with them.
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn push_lanes<V: F64s, const M: usize, const P: usize>(
        &self,
        st: &mut RowState,
        s: &[Sample],
        rows: &mut [[f64; P]],
        dts_s: &mut [f64],
        out: RowsOut<'_, V, P>,
    ) -> bool {
        let layout = const { Layout::with_bias_for_row_len(M) };
        let lanes = V::LANES;
        if !st.started
            || st.since_anchor + lanes as u32 >= ANCHOR_STEPS
            || s.len() < lanes
            || rows.len() < lanes
            || dts_s.len() < lanes
        {
            return false;
        }
        // SAFETY: the caller vouches for the features `V` needs.
        unsafe {
            let t = V::from_fn(|l| s[l].t_s);
            let raw = V::from_fn(|l| s[l].angle_deg).mul(V::splat(std::f64::consts::PI / 180.0));
            // α as `push` takes it: the reading, compensated when a calibration is applied,
            // from e^{iα′} turned on from the previous reading's.
            let (alpha, raw_phasor) = match &self.compensator {
                None => (raw, None),
                Some(c) if !c.by_powers() => return false,
                Some(c) => {
                    let delta = raw.sub(V::splat(st.prev_raw_rad));
                    if !delta.all_abs_below(V::splat(2.0 * lanes as f64 * SMALL_HALF_STEP_RAD)) {
                        return false;
                    }
                    let (c1, s1) = turn(st.prev_raw, taylor_turn(delta));
                    (compensated(c, raw, c1, s1), Some((c1, s1)))
                }
            };
            // The previous sample of each lane: [prev, s0, s1, …].
            let alpha_prev = alpha.shift_in(st.prev_alpha_rad);
            let t_prev = t.shift_in(st.prev_t_s);
            let diff = alpha.sub(alpha_prev);
            let half_step = V::splat(0.5).mul(diff);
            if !half_step.all_abs_below(V::splat(SMALL_HALF_STEP_RAD)) {
                return false;
            }
            // e^{iα_i/2}: the previous half angle's turned by δ = (α_i − α_prev)/2 < 1.6·10⁻².
            let delta = V::splat(0.5).mul(alpha.sub(V::splat(st.prev_alpha_rad)));
            let (hc, hs) = turn(st.prev_half, taylor_turn(delta));
            let hpc = hc.shift_in(st.prev_half.0);
            let hps = hs.shift_in(st.prev_half.1);
            // e^{iη} = e^{iα_i/2} e^{iα_{i−1}/2} (then e^{iψ}).
            let mut ec = hc.mul_sub(hpc, hs.mul(hps));
            let mut es = hc.mul_add(hps, hs.mul(hpc));
            let eta = (ec, es);
            if !self.psi_is_zero {
                let (c, sn) = (V::splat(self.psi.0), V::splat(self.psi.1));
                let rc = ec.mul_sub(c, es.mul(sn));
                es = ec.mul_add(sn, es.mul(c));
                ec = rc;
            }
            let dt = t.sub(t_prev);
            let hx2 = half_step.mul(half_step);
            let sinc = hx2.neg_mul_add(
                hx2.neg_mul_add(V::splat(1.0 / 120.0), V::splat(1.0 / 6.0)),
                V::splat(1.0),
            );
            let w = dt.mul(sinc);
            let setup = &self.setup;
            let counts = V::from_fn(|l| s[l].counts as f64);
            let y = V::splat(setup.vertical_rate_rad_s).neg_mul_add(
                dt,
                diff.neg_mul_add(V::splat(setup.sin_theta), counts.mul(V::splat(setup.q_rad))),
            );
            let drift = dt.mul(V::splat(0.5).mul_sub(t.add(t_prev), V::splat(st.t_ref_s)));
            // The row's columns as vectors of the `L` rows, in the layout's order (zero past
            // `M`: the padding), then written out by transposes.
            const { assert!(P.is_multiple_of(4) && P >= M && P <= 32) };
            let zero = V::zero();
            let mut cols = [zero; 32];
            cols[0] = w.mul(ec);
            cols[1] = zero.sub(w.mul(es));
            // The harmonic columns: −sinθ·(sin kα_i − sin kα_{i−1}, cos kα_i − cos kα_{i−1})
            // per arcsec, as `push` takes them: −sinθ·2 sin kδ·(cos kη, −sin kη). The orders
            // are taken two apart (e^{i(k+2)η} = e^{ikη}·e^{2iη}; sin (k+2)δ by the Chebyshev
            // recurrence of step 2δ), in two chains half as long as one.
            if layout.harmonics > 0 {
                const H: usize = MAX_HARMONICS;
                let cos_half_step = hx2.neg_mul_add(
                    hx2.neg_mul_add(
                        hx2.neg_mul_add(V::splat(1.0 / 720.0), V::splat(1.0 / 24.0)),
                        V::splat(0.5),
                    ),
                    V::splat(1.0),
                );
                let two_cos = cos_half_step.add(cos_half_step);
                // 2 cos 2δ = (2 cos δ)² − 2.
                let two_cos2 = two_cos.mul_sub(two_cos, V::splat(2.0));
                let two_scale = V::splat(-2.0 * setup.sin_theta * crate::model::RAD_PER_ARCSEC);
                let (c1, s1) = eta;
                let c2 = c1.mul_sub(c1, s1.mul(s1));
                let s2 = c1.add(c1).mul(s1);
                let (mut zc, mut zs, mut sk) = ([zero; H], [zero; H], [zero; H]);
                let s_1 = two_scale.mul(half_step.mul(sinc));
                (zc[0], zs[0], sk[0]) = (c1, s1, s_1);
                if layout.harmonics > 1 {
                    (zc[1], zs[1], sk[1]) = (c2, s2, two_cos.mul(s_1));
                }
                for k in 2..layout.harmonics {
                    zc[k] = zc[k - 2].mul_sub(c2, zs[k - 2].mul(s2));
                    zs[k] = zc[k - 2].mul_add(s2, zs[k - 2].mul(c2));
                    // sin (k+1)δ from orders k−1 and k−3 (sin(−δ) = −sin δ, sin 0 = 0).
                    let before = match k {
                        2 => zero.sub(s_1),
                        3 => zero,
                        _ => sk[k - 4],
                    };
                    sk[k] = two_cos2.mul_sub(sk[k - 2], before);
                }
                for k in 0..layout.harmonics {
                    cols[2 + 2 * k] = sk[k].mul(zc[k]);
                    cols[3 + 2 * k] = zero.sub(sk[k].mul(zs[k]));
                }
            }
            let bias = 2 + 2 * layout.harmonics;
            cols[bias] = dt;
            if layout.drift {
                cols[bias + 1] = drift;
            }
            cols[M - 1] = y;
            match out {
                RowsOut::Rows => V::write_rows::<P>(&cols, rows),
                RowsOut::Residuals(weights) => {
                    let mut each = [0.0; 8];
                    residual_lanes(&cols, weights).store(&mut each);
                    for (row, r) in rows[..lanes].iter_mut().zip(each) {
                        row[0] = r;
                    }
                }
                RowsOut::RowsAndSquares(weights, squares) => {
                    let r = residual_lanes(&cols, weights);
                    *squares = r.mul_add(r, *squares);
                    V::write_rows::<P>(&cols, rows);
                }
            }
            dt.store(dts_s);
            st.prev_t_s = s[lanes - 1].t_s;
            st.prev_alpha_rad = alpha.last();
            if let Some((c1, s1)) = raw_phasor {
                st.prev_raw = (c1.last(), s1.last());
                st.prev_raw_rad = s[lanes - 1].angle_deg.to_radians();
            }
            st.prev_half = (hc.last(), hs.last());
            st.since_anchor += lanes as u32;
        }
        true
    }
}

/// A vector width the row builder has a step for: [`RowBuilder::push4_avx2`] for
/// `__m256d`, [`RowBuilder::push8_avx512`] for `__m512d` (for code generic over the width).
#[cfg(target_arch = "x86_64")]
pub(crate) trait RowStep: F64s {
    /// The width's step.
    ///
    /// # Safety
    /// The CPU features of the width ([`F64s`]).
    unsafe fn step<const M: usize, const P: usize>(
        builder: &RowBuilder,
        st: &mut RowState,
        s: &[Sample],
        rows: &mut [[f64; P]],
        dts_s: &mut [f64],
        out: RowsOut<'_, Self, P>,
    ) -> bool;
}

#[cfg(target_arch = "x86_64")]
impl RowStep for std::arch::x86_64::__m256d {
    #[inline(always)]
    unsafe fn step<const M: usize, const P: usize>(
        builder: &RowBuilder,
        st: &mut RowState,
        s: &[Sample],
        rows: &mut [[f64; P]],
        dts_s: &mut [f64],
        out: RowsOut<'_, Self, P>,
    ) -> bool {
        // SAFETY: the caller vouches for AVX2 and FMA.
        unsafe { builder.push4_avx2::<M, P>(st, s, rows, dts_s, out) }
    }
}

#[cfg(target_arch = "x86_64")]
impl RowStep for std::arch::x86_64::__m512d {
    #[inline(always)]
    unsafe fn step<const M: usize, const P: usize>(
        builder: &RowBuilder,
        st: &mut RowState,
        s: &[Sample],
        rows: &mut [[f64; P]],
        dts_s: &mut [f64],
        out: RowsOut<'_, Self, P>,
    ) -> bool {
        // SAFETY: the caller vouches for the features of __m512d.
        unsafe { builder.push8_avx512::<M, P>(st, s, rows, dts_s, out) }
    }
}

/// Each lane's row's residual `y − h·x` against `weights`, from the rows' columns `cols`
/// (`cols[j]` lane ℓ is row ℓ's value `j`), by the sums of [`ResidualWeights::residual`].
///
/// # Safety
/// As [`taylor_turn`].
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn residual_lanes<V: F64s, const P: usize>(
    cols: &[V; 32],
    weights: &ResidualWeights<P>,
) -> V {
    // SAFETY: the caller vouches for the features.
    unsafe {
        let w = &weights.0;
        let mut sums = [V::zero(); 4];
        for q in 0..P / 4 {
            for l in 0..4 {
                sums[l] = sums[l].add(cols[4 * q + l].mul(V::splat(w[4 * q + l])));
            }
        }
        sums[0].add(sums[1]).add(sums[2].add(sums[3]))
    }
}

/// `e^{iδ}` for |δ| < 3.2·10⁻² (rad): Taylor to δ⁶ and δ⁷ (error below δ⁸/8! < 3·10⁻¹⁸).
/// The vector builders carry both phasors by it over up to 8 samples' travel: the reading's
/// (each step under 2·[`SMALL_HALF_STEP_RAD`], so δ < 3.2·10⁻²) and the half angle's (each
/// half step under [`SMALL_HALF_STEP_RAD`], so δ < 1.6·10⁻²).
///
/// # Safety
/// As [`RowBuilder::push_lanes`] (a function, not a closure: a closure would not be compiled
/// with its caller's features, and its intrinsics would not inline).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn taylor_turn<V: F64s>(delta: V) -> (V, V) {
    // SAFETY: the caller vouches for the features.
    unsafe {
        let x2 = delta.mul(delta);
        (
            poly(x2, [1.0, -0.5, 1.0 / 24.0, -1.0 / 720.0]),
            delta.mul(poly(x2, [1.0, -1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0])),
        )
    }
}

/// `c₀ + c₁x + c₂x² + c₃x³` by Horner's rule, in every lane.
///
/// # Safety
/// As [`taylor_turn`].
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn poly<V: F64s>(x: V, c: [f64; 4]) -> V {
    // SAFETY: the caller vouches for the features.
    unsafe {
        let mut r = V::splat(c[3]);
        for &k in c[..3].iter().rev() {
            r = r.mul_add(x, V::splat(k));
        }
        r
    }
}

/// The phasor `p` turned by `e^{iδ} = (cd, sd)`, in every lane.
///
/// # Safety
/// As [`taylor_turn`].
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn turn<V: F64s>(p: Phasor, (cd, sd): (V, V)) -> (V, V) {
    // SAFETY: the caller vouches for the features.
    unsafe {
        let (pc, ps) = (V::splat(p.0), V::splat(p.1));
        (pc.mul_sub(cd, ps.mul(sd)), pc.mul_add(sd, ps.mul(cd)))
    }
}

/// The compensated angle `α = α′ − f(α′)/(1 + f′(α′))` (rad) of readings `raw` (rad), given
/// `e^{iα′} = (c1, s1)`: `f` and `f′` as [`EncoderEval::error_and_slope_from_unit`] takes
/// them, but with the powers two orders apart in two chains and the sums by fused multiply-adds
/// (f is arcseconds: its rounding moves α far below an ulp). For the vector row builders and
/// the vector lanes alike.
///
/// # Safety
/// The CPU features `V` needs ([`F64s`]); call it from code compiled with them, where it is
/// inlined.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(super) unsafe fn compensated<V: F64s>(c: &EncoderEval, raw: V, c1: V, s1: V) -> V {
    // SAFETY: the caller vouches for the features.
    unsafe {
        // cos kα′ and sin kα′ two orders apart (e^{i(k+2)α′} = e^{ikα′}·e^{2iα′}): the odd
        // orders and the even ones in two chains, each summed into sums of its own.
        let c2 = c1.mul_sub(c1, s1.mul(s1));
        let s2 = c1.add(c1).mul(s1);
        let zero = V::zero();
        let (mut f_odd, mut f_even) = (V::splat(c.a0_arcsec()), zero);
        let (mut d_odd, mut d_even) = (zero, zero);
        let (mut co, mut so) = (c1, s1);
        let (mut ce, mut se) = (c2, s2);
        for (j, pair) in c.coefficients_arcsec().chunks(2).enumerate() {
            if j > 0 {
                (co, so) = (co.mul_sub(c2, so.mul(s2)), co.mul_add(s2, so.mul(c2)));
                (ce, se) = (ce.mul_sub(c2, se.mul(s2)), ce.mul_add(s2, se.mul(c2)));
            }
            let (a, b) = pair[0];
            let order = (2 * j + 1) as f64;
            f_odd = V::splat(a).mul_add(so, V::splat(b).mul_add(co, f_odd));
            d_odd = V::splat(order * a).mul_add(co, V::splat(order * b).neg_mul_add(so, d_odd));
            if let Some(&(a, b)) = pair.get(1) {
                let order = order + 1.0;
                f_even = V::splat(a).mul_add(se, V::splat(b).mul_add(ce, f_even));
                d_even =
                    V::splat(order * a).mul_add(ce, V::splat(order * b).neg_mul_add(se, d_even));
            }
        }
        let (f, d) = (f_odd.add(f_even), d_odd.add(d_even));
        let rad = V::splat(crate::model::RAD_PER_ARCSEC);
        let (f, d) = (f.mul(rad), d.mul(rad));
        raw.sub(f.div(V::splat(1.0).add(d)))
    }
}

#[cfg(test)]
mod tests;
