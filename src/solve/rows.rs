//! The GLS regressor rows `[h…, Y]`, one per increment: which columns ([`Layout`]) and how
//! they are built ([`RowBuilder`]: a phasor recurrence instead of a sine and cosine per
//! sample, and four rows at once in AVX2 vectors).

use super::preprocess::Setup;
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

/// `x.sin_cos()`, never inlined (see [`RowBuilder::push`]).
#[cold]
#[inline(never)]
fn sin_cos_out_of_line(x: f64) -> (f64, f64) {
    x.sin_cos()
}

/// The compensated angle (rad) of the reading `raw_rad`, and `e^{iα′}` of the reading when
/// the error is evaluated by powers (the four-lane builder carries it on), never inlined (see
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
    /// alone, carried by a Taylor step through four-lane rows (re-anchored with the half-angle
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

    /// Four rows at once, in 4-lane vectors: small steps, the builder started and not due to
    /// re-anchor, a compensation (if any) evaluated by powers. The encoder harmonic columns
    /// are taken as [`push`](Self::push) takes them.
    /// Fills `rows[..4]` (all `P` values: the padding past `M` zero) and `dts_s[..4]` and
    /// returns true; returns false (and changes nothing) where the case is not plain, for the
    /// caller to go row by row. With `residuals`, a residual pass's: only each row's residual
    /// against those weights, in its first value (by the sums [`ResidualWeights::residual`]
    /// takes, bit for bit, from the columns as they are built: no row is written out).
    ///
    /// The half-angle phasors come from the previous sample's by a 7th-order Taylor step of
    /// up to four samples' travel, so the recurrence is carried once per four samples; the
    /// rows agree with [`push`](Self::push)'s to rounding.
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(crate) unsafe fn push4_avx2<const M: usize, const P: usize>(
        &self,
        st: &mut RowState,
        s: &[Sample; 4],
        rows: &mut [[f64; P]],
        dts_s: &mut [f64],
        residuals: Option<&ResidualWeights<P>>,
    ) -> bool {
        use std::arch::x86_64::*;
        let layout = const { Layout::with_bias_for_row_len(M) };
        if !st.started || st.since_anchor + 4 >= ANCHOR_STEPS || rows.len() < 4 || dts_s.len() < 4 {
            return false;
        }
        let set = |a: [f64; 4]| _mm256_set_pd(a[3], a[2], a[1], a[0]);
        let one = _mm256_set1_pd;
        let t = set([s[0].t_s, s[1].t_s, s[2].t_s, s[3].t_s]);
        let raw = _mm256_mul_pd(
            set([
                s[0].angle_deg,
                s[1].angle_deg,
                s[2].angle_deg,
                s[3].angle_deg,
            ]),
            one(std::f64::consts::PI / 180.0),
        );
        // e^{iδ} for |δ| < 1.6·10⁻² (rad): Taylor to x⁶ and x⁷ (error below δ⁸/8! < 10⁻¹⁹).
        // Both phasors carried from sample to sample (the reading's and the half angle's)
        // step by it: up to four samples' travel, each under 2·SMALL_HALF_STEP_RAD.
        let taylor = |delta: __m256d| {
            let x2 = _mm256_mul_pd(delta, delta);
            let poly = |c: [f64; 4]| {
                let mut r = one(c[3]);
                for &k in c[..3].iter().rev() {
                    r = _mm256_fmadd_pd(r, x2, one(k));
                }
                r
            };
            (
                poly([1.0, -0.5, 1.0 / 24.0, -1.0 / 720.0]),
                _mm256_mul_pd(delta, poly([1.0, -1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0])),
            )
        };
        // The phasor p turned by e^{iδ} = (cd, sd).
        let turn = |p: Phasor, (cd, sd): (__m256d, __m256d)| {
            let (pc, ps) = (one(p.0), one(p.1));
            (
                _mm256_fmsub_pd(pc, cd, _mm256_mul_pd(ps, sd)),
                _mm256_fmadd_pd(pc, sd, _mm256_mul_pd(ps, cd)),
            )
        };
        // α as `push` takes it: the reading, compensated when a calibration is applied, by
        // `EncoderEval::compensate_from_unit`'s arithmetic, operation by operation (no fused
        // products in the sum), from e^{iα′} turned on from the previous reading's.
        let (alpha, raw_phasor) = match &self.compensator {
            None => (raw, None),
            Some(c) if !c.by_powers() => return false,
            Some(c) => {
                let delta = _mm256_sub_pd(raw, one(st.prev_raw_rad));
                let abs = _mm256_andnot_pd(one(-0.0), delta);
                let most = one(8.0 * SMALL_HALF_STEP_RAD);
                if _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_LT_OQ>(abs, most)) != 0b1111 {
                    return false;
                }
                let (c1, s1) = turn(st.prev_raw, taylor(delta));
                // SAFETY: this function is compiled with AVX2 (its caller vouches for the CPU).
                let alpha = unsafe { compensated4(c, raw, c1, s1) };
                (alpha, Some((c1, s1)))
            }
        };
        // The previous sample of each lane: [prev, s0, s1, s2].
        let shift_in = |v: __m256d, first: f64| {
            _mm256_blend_pd::<0b0001>(_mm256_permute4x64_pd::<0b10_01_00_00>(v), one(first))
        };
        // The fourth row's value of a vector.
        let last_lane = |v: __m256d| _mm256_cvtsd_f64(_mm256_permute4x64_pd::<0xFF>(v));
        let alpha_prev = shift_in(alpha, st.prev_alpha_rad);
        let t_prev = shift_in(t, st.prev_t_s);
        let diff = _mm256_sub_pd(alpha, alpha_prev);
        let half_step = _mm256_mul_pd(one(0.5), diff);
        let abs = _mm256_andnot_pd(one(-0.0), half_step);
        let small = one(SMALL_HALF_STEP_RAD);
        if _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_LT_OQ>(abs, small)) != 0b1111 {
            return false;
        }
        // e^{iα_i/2}: the previous half angle's turned by δ = (α_i − α_prev)/2 < 8·10⁻³.
        let delta = _mm256_mul_pd(one(0.5), _mm256_sub_pd(alpha, one(st.prev_alpha_rad)));
        let (hc, hs) = turn(st.prev_half, taylor(delta));
        let hpc = shift_in(hc, st.prev_half.0);
        let hps = shift_in(hs, st.prev_half.1);
        // e^{iη} = e^{iα_i/2} e^{iα_{i−1}/2} (then e^{iψ}).
        let mut ec = _mm256_fmsub_pd(hc, hpc, _mm256_mul_pd(hs, hps));
        let mut es = _mm256_fmadd_pd(hc, hps, _mm256_mul_pd(hs, hpc));
        let eta = (ec, es);
        if !self.psi_is_zero {
            let (c, sn) = (one(self.psi.0), one(self.psi.1));
            let rc = _mm256_fmsub_pd(ec, c, _mm256_mul_pd(es, sn));
            es = _mm256_fmadd_pd(ec, sn, _mm256_mul_pd(es, c));
            ec = rc;
        }
        let dt = _mm256_sub_pd(t, t_prev);
        let hx2 = _mm256_mul_pd(half_step, half_step);
        let sinc = _mm256_fnmadd_pd(
            hx2,
            _mm256_fnmadd_pd(hx2, one(1.0 / 120.0), one(1.0 / 6.0)),
            one(1.0),
        );
        let w = _mm256_mul_pd(dt, sinc);
        let setup = &self.setup;
        let counts = set([
            s[0].counts as f64,
            s[1].counts as f64,
            s[2].counts as f64,
            s[3].counts as f64,
        ]);
        let y = _mm256_fnmadd_pd(
            one(setup.vertical_rate_rad_s),
            dt,
            _mm256_fnmadd_pd(
                diff,
                one(setup.sin_theta),
                _mm256_mul_pd(counts, one(setup.q_rad)),
            ),
        );
        let drift = _mm256_mul_pd(
            dt,
            _mm256_fmsub_pd(one(0.5), _mm256_add_pd(t, t_prev), one(st.t_ref_s)),
        );
        // The row's columns as vectors of the four rows, in the layout's order (zero past
        // `M`: the padding), then written out four columns at a time by 4×4 transposes.
        const { assert!(P.is_multiple_of(4) && P >= M && P <= 32) };
        let zero = _mm256_setzero_pd();
        let mut cols = [zero; 32];
        cols[0] = _mm256_mul_pd(w, ec);
        cols[1] = _mm256_sub_pd(zero, _mm256_mul_pd(w, es));
        // The harmonic columns: −sinθ·(sin kα_i − sin kα_{i−1}, cos kα_i − cos kα_{i−1}) per
        // arcsec, as `push` takes them: −sinθ·2 sin kδ·(cos kη, −sin kη). The orders are
        // taken two apart (e^{i(k+2)η} = e^{ikη}·e^{2iη}; sin (k+2)δ by the Chebyshev
        // recurrence of step 2δ), in two chains half as long as one.
        if layout.harmonics > 0 {
            const H: usize = MAX_HARMONICS;
            let cos_half_step = _mm256_fnmadd_pd(
                hx2,
                _mm256_fnmadd_pd(
                    hx2,
                    _mm256_fnmadd_pd(hx2, one(1.0 / 720.0), one(1.0 / 24.0)),
                    one(0.5),
                ),
                one(1.0),
            );
            let two_cos = _mm256_add_pd(cos_half_step, cos_half_step);
            // 2 cos 2δ = (2 cos δ)² − 2.
            let two_cos2 = _mm256_fmsub_pd(two_cos, two_cos, one(2.0));
            let two_scale = one(-2.0 * setup.sin_theta * crate::model::RAD_PER_ARCSEC);
            let (c1, s1) = eta;
            let c2 = _mm256_fmsub_pd(c1, c1, _mm256_mul_pd(s1, s1));
            let s2 = _mm256_mul_pd(_mm256_add_pd(c1, c1), s1);
            let (mut zc, mut zs, mut sk) = ([zero; H], [zero; H], [zero; H]);
            let s_1 = _mm256_mul_pd(two_scale, _mm256_mul_pd(half_step, sinc));
            (zc[0], zs[0], sk[0]) = (c1, s1, s_1);
            if layout.harmonics > 1 {
                (zc[1], zs[1], sk[1]) = (c2, s2, _mm256_mul_pd(two_cos, s_1));
            }
            for k in 2..layout.harmonics {
                zc[k] = _mm256_fmsub_pd(zc[k - 2], c2, _mm256_mul_pd(zs[k - 2], s2));
                zs[k] = _mm256_fmadd_pd(zc[k - 2], s2, _mm256_mul_pd(zs[k - 2], c2));
                // sin (k+1)δ from orders k−1 and k−3 (sin(−δ) = −sin δ, sin 0 = 0).
                let before = match k {
                    2 => _mm256_sub_pd(zero, s_1),
                    3 => zero,
                    _ => sk[k - 4],
                };
                sk[k] = _mm256_fmsub_pd(two_cos2, sk[k - 2], before);
            }
            for k in 0..layout.harmonics {
                cols[2 + 2 * k] = _mm256_mul_pd(sk[k], zc[k]);
                cols[3 + 2 * k] = _mm256_sub_pd(zero, _mm256_mul_pd(sk[k], zs[k]));
            }
        }
        let bias = 2 + 2 * layout.harmonics;
        cols[bias] = dt;
        if layout.drift {
            cols[bias + 1] = drift;
        }
        cols[M - 1] = y;
        match residuals {
            Some(weights) => {
                let w = &weights.0;
                let mut lanes = [zero; 4];
                for q in 0..P / 4 {
                    for l in 0..4 {
                        let term = _mm256_mul_pd(cols[4 * q + l], one(w[4 * q + l]));
                        lanes[l] = _mm256_add_pd(lanes[l], term);
                    }
                }
                let r = _mm256_add_pd(
                    _mm256_add_pd(lanes[0], lanes[1]),
                    _mm256_add_pd(lanes[2], lanes[3]),
                );
                let mut each = [0.0; 4];
                _mm256_storeu_pd(each.as_mut_ptr(), r);
                for (row, r) in rows[..4].iter_mut().zip(each) {
                    row[0] = r;
                }
            }
            None => {
                for g in 0..P / 4 {
                    let (a, b, c, d) = (
                        cols[4 * g],
                        cols[4 * g + 1],
                        cols[4 * g + 2],
                        cols[4 * g + 3],
                    );
                    let (ab_even, ab_odd) = (_mm256_unpacklo_pd(a, b), _mm256_unpackhi_pd(a, b));
                    let (cd_even, cd_odd) = (_mm256_unpacklo_pd(c, d), _mm256_unpackhi_pd(c, d));
                    let out = [
                        _mm256_permute2f128_pd::<0x20>(ab_even, cd_even),
                        _mm256_permute2f128_pd::<0x20>(ab_odd, cd_odd),
                        _mm256_permute2f128_pd::<0x31>(ab_even, cd_even),
                        _mm256_permute2f128_pd::<0x31>(ab_odd, cd_odd),
                    ];
                    for (row, v) in rows[..4].iter_mut().zip(out) {
                        _mm256_storeu_pd(row[4 * g..].as_mut_ptr(), v);
                    }
                }
            }
        }
        _mm256_storeu_pd(dts_s.as_mut_ptr(), dt);
        let (hc3, hs3) = (last_lane(hc), last_lane(hs));
        st.prev_t_s = s[3].t_s;
        let mut a = [0.0; 4];
        _mm256_storeu_pd(a.as_mut_ptr(), alpha);
        st.prev_alpha_rad = a[3];
        if let Some((c1, s1)) = raw_phasor {
            st.prev_raw = (last_lane(c1), last_lane(s1));
            st.prev_raw_rad = s[3].angle_deg.to_radians();
        }
        st.prev_half = (hc3, hs3);
        st.since_anchor += 4;
        true
    }
}

/// The compensated angle `α = α′ − f(α′)/(1 + f′(α′))` (rad) of four readings `raw` (rad),
/// given `e^{iα′} = (c1, s1)`: `f` and `f′` as [`EncoderEval::error_and_slope_from_unit`] takes
/// them, but with the powers two orders apart in two chains and the sums by fused multiply-adds
/// (f is arcseconds: its rounding moves α far below an ulp). For the four-sample builder and
/// the vector lanes alike.
///
/// # Safety
/// The CPU must have AVX2 and FMA; call it from code compiled with them, where it is inlined.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(super) unsafe fn compensated4(
    c: &EncoderEval,
    raw: std::arch::x86_64::__m256d,
    c1: std::arch::x86_64::__m256d,
    s1: std::arch::x86_64::__m256d,
) -> std::arch::x86_64::__m256d {
    use std::arch::x86_64::*;
    // SAFETY: the caller vouches for AVX2 and FMA.
    unsafe {
        let one = _mm256_set1_pd;
        // cos kα′ and sin kα′ two orders apart (e^{i(k+2)α′} = e^{ikα′}·e^{2iα′}): the odd
        // orders and the even ones in two chains, each summed into sums of its own.
        let c2 = _mm256_fmsub_pd(c1, c1, _mm256_mul_pd(s1, s1));
        let s2 = _mm256_mul_pd(_mm256_add_pd(c1, c1), s1);
        let zero = _mm256_setzero_pd();
        let (mut f_odd, mut f_even) = (one(c.a0_arcsec()), zero);
        let (mut d_odd, mut d_even) = (zero, zero);
        let (mut co, mut so) = (c1, s1);
        let (mut ce, mut se) = (c2, s2);
        for (j, pair) in c.coefficients_arcsec().chunks(2).enumerate() {
            if j > 0 {
                (co, so) = (
                    _mm256_fmsub_pd(co, c2, _mm256_mul_pd(so, s2)),
                    _mm256_fmadd_pd(co, s2, _mm256_mul_pd(so, c2)),
                );
                (ce, se) = (
                    _mm256_fmsub_pd(ce, c2, _mm256_mul_pd(se, s2)),
                    _mm256_fmadd_pd(ce, s2, _mm256_mul_pd(se, c2)),
                );
            }
            let (a, b) = pair[0];
            let order = (2 * j + 1) as f64;
            f_odd = _mm256_fmadd_pd(one(a), so, _mm256_fmadd_pd(one(b), co, f_odd));
            d_odd = _mm256_fmadd_pd(
                one(order * a),
                co,
                _mm256_fnmadd_pd(one(order * b), so, d_odd),
            );
            if let Some(&(a, b)) = pair.get(1) {
                let order = order + 1.0;
                f_even = _mm256_fmadd_pd(one(a), se, _mm256_fmadd_pd(one(b), ce, f_even));
                d_even = _mm256_fmadd_pd(
                    one(order * a),
                    ce,
                    _mm256_fnmadd_pd(one(order * b), se, d_even),
                );
            }
        }
        let (f, d) = (_mm256_add_pd(f_odd, f_even), _mm256_add_pd(d_odd, d_even));
        let rad = one(crate::model::RAD_PER_ARCSEC);
        let (f, d) = (_mm256_mul_pd(f, rad), _mm256_mul_pd(d, rad));
        _mm256_sub_pd(raw, _mm256_div_pd(f, _mm256_add_pd(one(1.0), d)))
    }
}

#[cfg(test)]
mod tests;
