//! Four chunks of a split pass side by side, one in each lane of 4-lane (AVX2) vectors.
//!
//! Lane ℓ carries chunk ℓ's own recursion: its row builder's previous sample and half-angle
//! phasor, its whitening (leading minors, gain, previous whitened row) and its sums. One step
//! takes the next sample of every chunk, builds the four rows, whitens and sums them, with no
//! shuffle between lanes: the lanes never meet until [`super::whitening::merge_chain`] joins the
//! chunks. Rows, whitening and sums are those of [`RowBuilder::push`] and
//! [`GlsAccumulator::push`], to rounding, so a pass gives the same equations either way.
//!
//! It covers the plain case only: no encoder harmonics in the model (`M` ≤ 5), a compensation
//! (if any) evaluated by powers of `e^{iα′}` (carried from reading to reading by the same
//! Taylor step, as the vector row builders carry it), half-steps below
//! [`SMALL_HALF_STEP_RAD`] (as the row builder's Taylor step), |counts| < 2²⁴ a sample,
//! intervals Δt ≥ 0 that keep the minors in range. [`advance`] stops before the
//! first step that is not plain, for the caller to take that one row by row. The unweighted
//! sums (for the residual RMS) are taken on every row, as in the accumulator.

// Index loops over fixed-size rows are how the loops unroll into register code.
#![allow(clippy::needless_range_loop)]

#[cfg(target_arch = "x86_64")]
use super::rows::compensated as compensated_angle;
use super::rows::{RowBuilder, RowState};
use super::whitening::GlsAccumulator;
#[cfg(target_arch = "x86_64")]
use crate::model::phasor::SMALL_HALF_STEP_RAD;
use crate::session::Sample;

/// One lane: a chunk's builder state, its accumulator and the samples it takes next.
pub(super) struct Lane<'a, const M: usize, const P: usize> {
    pub state: &'a mut RowState,
    pub acc: &'a mut GlsAccumulator<M, P>,
    pub samples: &'a [Sample],
}

/// What [`advance`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Advanced {
    /// Samples taken, the same in every lane.
    pub steps: usize,
    /// Sum of their counts, per lane.
    pub counts: [i64; 4],
}

/// Most columns + Y the lanes handle (Earth cos, sin, bias, drift, Y).
const MAX_M: usize = 5;

/// The phasors are re-anchored exactly (a `sin_cos`) every this many steps.
const ANCHOR_STEPS: usize = 1024;

/// Minors are renormalised (by a power of two, exactly) every this many steps.
const NORMALISE_STEPS: usize = 8;

/// True when [`advance`] can take this pass's rows: the plain model (a compensation by
/// powers at most), and a CPU with AVX2 and FMA.
pub(super) fn usable<const M: usize>(builder: &RowBuilder) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        M <= MAX_M
            && builder.layout.harmonics == 0
            && builder.compensator().is_none_or(|c| c.by_powers())
            && super::cpu::vectors().avx2()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = builder;
        false
    }
}

/// Take up to `steps` samples in every lane (each lane's `samples` at least that long), while
/// every step is plain; returns how many were taken. The lanes must be started (a row each
/// already pushed, the same number of rows in each) and `builder` their common configuration.
/// Takes nothing where [`usable`] is false or the lanes do not fit.
pub(super) fn advance<const M: usize, const P: usize>(
    builder: &RowBuilder,
    mut lanes: [Lane<'_, M, P>; 4],
    steps: usize,
) -> Advanced {
    let none = Advanced {
        steps: 0,
        counts: [0; 4],
    };
    let n = lanes[0].acc.n;
    let fits = usable::<M>(builder)
        && lanes.iter().all(|l| {
            l.state.started
                && l.acc.n == n
                && n > 0
                && l.samples.len() >= steps
                && l.acc.unweighted == lanes[0].acc.unweighted
                && l.acc.weights.c == lanes[0].acc.weights.c
                && l.acc.weights.arw_n == lanes[0].acc.weights.arw_n
        });
    if !fits {
        return none;
    }
    #[cfg(target_arch = "x86_64")]
    {
        let avx512 = super::cpu::vectors().avx512();
        // SAFETY (both calls): the CPU has the features (checked here and in `usable`).
        let run = |lanes: &mut [Lane<'_, M, P>; 4], from: usize, coupled: bool| unsafe {
            match (avx512, coupled) {
                (true, true) => advance_avx512::<M, P, true>(builder, lanes, from, steps - from),
                (true, false) => advance_avx512::<M, P, false>(builder, lanes, from, steps - from),
                (false, true) => advance_avx2::<M, P, true>(builder, lanes, from, steps - from),
                (false, false) => advance_avx2::<M, P, false>(builder, lanes, from, steps - from),
            }
        };
        let coupled = |lanes: &[Lane<'_, M, P>; 4]| lanes.iter().any(|l| l.acc.ug_prev != 0.0);
        let was_coupled = coupled(&lanes);
        let first = run(&mut lanes, 0, was_coupled);
        if first.steps == steps || !was_coupled || coupled(&lanes) {
            return first;
        }
        // The coupling columns died away (or were never there): on without them.
        let rest = run(&mut lanes, first.steps, false);
        let mut counts = first.counts;
        for (c, r) in counts.iter_mut().zip(rest.counts) {
            *c += r;
        }
        Advanced {
            steps: first.steps + rest.steps,
            counts,
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = &mut lanes;
        none
    }
}

/// `sin_cos`, out of line (rare: the anchors).
#[cold]
#[inline(never)]
fn half_phasor(alpha_rad: f64) -> (f64, f64) {
    unit_phasor(0.5 * alpha_rad)
}

/// `(cos x, sin x)`, out of line (rare: the anchors).
#[cold]
#[inline(never)]
fn unit_phasor(x: f64) -> (f64, f64) {
    let (s, c) = x.sin_cos();
    (c, s)
}

/// The body of [`advance_avx2`] and its AVX-512 twin (the same 4-lane arithmetic; AVX-512
/// gives it 32 registers), stamped into each target-feature function: take samples
/// `from..from + steps` of every lane. With `COUPLED` the chunks' coupling columns are carried
/// too, until they have died away in every lane (then it stops, for the caller to go on
/// without them and their seven registers).
#[cfg(target_arch = "x86_64")]
macro_rules! advance_body {
    ($builder:ident, $lanes:ident, $from:ident, $steps:ident) => {{
        use std::arch::x86_64::*;
        let m = M.min(MAX_M);
        let drift = m == 5;
        let zero = _mm256_setzero_pd();
        let one = _mm256_set1_pd;
        let gather = |f: &dyn Fn(usize) -> f64| _mm256_set_pd(f(3), f(2), f(1), f(0));
        let lanes_of = |v: __m256d| {
            let mut a = [0.0; 4];
            _mm256_storeu_pd(a.as_mut_ptr(), v);
            a
        };
        let ls = $lanes;
        let range = $from..$from + $steps;
        let samples: [&[Sample]; 4] = [
            &ls[0].samples[range.clone()],
            &ls[1].samples[range.clone()],
            &ls[2].samples[range.clone()],
            &ls[3].samples[range],
        ];

        // Configuration (the same in every lane).
        let setup = &$builder.setup;
        let (q_rad, sin_theta, vertical) = (
            one(setup.q_rad),
            one(setup.sin_theta),
            one(setup.vertical_rate_rad_s),
        );
        let psi_is_zero = $builder.psi_is_zero;
        let (psi_c, psi_s) = (one($builder.psi.0), one($builder.psi.1));
        let w0 = ls[0].acc.weights;
        let (arw_n, two_c, c, c2) = (one(w0.arw_n), one(w0.two_c), one(w0.c), one(w0.c2));
        // The diagonal must not fall below 2c/s (that is Δt ≥ 0: Σ stays positive definite)
        // nor leave [10⁻³⁰, 10³⁰] (the minors stay in range between renormalisations).
        let a_min = one(w0.two_c.max(1e-30));
        // The encoder compensation, when the rows apply one (by powers, `usable`): each lane
        // carries its reading α′ and e^{iα′}, and evaluates f, f′ as
        // `EncoderEval::error_and_slope_from_unit` does, operation by operation.
        let compensated = $builder.compensator().is_some();
        let mut raw_prev = gather(&|l| ls[l].state.prev_raw_rad);
        let mut rc_prev = gather(&|l| ls[l].state.prev_raw.0);
        let mut rs_prev = gather(&|l| ls[l].state.prev_raw.1);
        let small_half_step = one(SMALL_HALF_STEP_RAD);
        let unweighted = ls[0].acc.unweighted;
        let mut n = ls[0].acc.n;

        // Per-lane state into vectors.
        let mut t_prev = gather(&|l| ls[l].state.prev_t_s);
        let mut alpha_prev = gather(&|l| ls[l].state.prev_alpha_rad);
        let t_ref = gather(&|l| ls[l].state.t_ref_s);
        // (Re-anchored exactly at the first step.)
        let mut hc_prev = gather(&|l| ls[l].state.prev_half.0);
        let mut hs_prev = gather(&|l| ls[l].state.prev_half.1);
        let mut p1 = gather(&|l| ls[l].acc.weights.p1);
        let mut p2 = gather(&|l| ls[l].acc.weights.p2);
        let mut gain = gather(&|l| ls[l].acc.weights.gain);
        let mut ug_prev = gather(&|l| ls[l].acc.ug_prev);
        let mut gg = gather(&|l| ls[l].acc.gg_front);
        let mut u_prev = [zero; MAX_M];
        let mut cross = [zero; MAX_M];
        let mut wtw = [[zero; MAX_M]; MAX_M];
        let mut utu = [[zero; MAX_M]; MAX_M];
        for j in 0..m {
            u_prev[j] = gather(&|l| ls[l].acc.u_prev[j]);
            cross[j] = gather(&|l| ls[l].acc.cross_front[j]);
            for k in j..m {
                wtw[j][k] = gather(&|l| ls[l].acc.wtw[j][k]);
                utu[j][k] = gather(&|l| ls[l].acc.utu[j][k]);
            }
        }
        let mut counts_sum = _mm256_setzero_si256();

        // 1.5·2⁵²: adding an integer |x| < 2⁵¹ to its bits gives x + 1.5·2⁵² as a double.
        let magic_i = _mm256_set1_epi64x(0x4338_0000_0000_0000);
        let magic_d = one(6_755_399_441_055_744.0);
        let abs_mask = one(-0.0);
        let deg = one(std::f64::consts::PI / 180.0);

        let mut k = 0;
        while k < $steps {
            if COUPLED
                && k % NORMALISE_STEPS == 0
                && _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_EQ_OQ>(ug_prev, zero)) == 0b1111
            {
                break;
            }
            if k % ANCHOR_STEPS == 0 {
                // Each lane's phasor `phasor(x)` of its value of `v`, set exactly.
                let exact = |v: __m256d, phasor: fn(f64) -> (f64, f64)| {
                    let e = lanes_of(v).map(phasor);
                    (
                        _mm256_set_pd(e[3].0, e[2].0, e[1].0, e[0].0),
                        _mm256_set_pd(e[3].1, e[2].1, e[1].1, e[0].1),
                    )
                };
                (hc_prev, hs_prev) = exact(alpha_prev, half_phasor);
                if compensated {
                    (rc_prev, rs_prev) = exact(raw_prev, unit_phasor);
                }
            }
            if k % NORMALISE_STEPS == 0 {
                // Multiply both minors by 2^−e, e the newer one's exponent: exact, and only
                // their ratio matters.
                let e = _mm256_srli_epi64::<52>(_mm256_castpd_si256(p1));
                let scale = _mm256_castsi256_pd(_mm256_slli_epi64::<52>(_mm256_sub_epi64(
                    _mm256_set1_epi64x(2046),
                    e,
                )));
                p1 = _mm256_mul_pd(p1, scale);
                p2 = _mm256_mul_pd(p2, scale);
            }
            let s = [&samples[0][k], &samples[1][k], &samples[2][k], &samples[3][k]];
            let t = _mm256_set_pd(s[3].t_s, s[2].t_s, s[1].t_s, s[0].t_s);
            let raw = _mm256_mul_pd(
                _mm256_set_pd(
                    s[3].angle_deg,
                    s[2].angle_deg,
                    s[1].angle_deg,
                    s[0].angle_deg,
                ),
                deg,
            );
            // α: the reading, compensated (α′ − f/(1 + f′)) when a calibration is applied,
            // from e^{iα′} turned on from the previous reading's by the Taylor step.
            let (alpha, rc, rs, raw_small) = if let Some(compensator) = $builder.compensator() {
                let delta = _mm256_sub_pd(raw, raw_prev);
                let x2 = _mm256_mul_pd(delta, delta);
                let cd =
                    _mm256_fnmadd_pd(x2, _mm256_fnmadd_pd(x2, one(1.0 / 24.0), one(0.5)), one(1.0));
                let sd = _mm256_mul_pd(
                    delta,
                    _mm256_fnmadd_pd(
                        x2,
                        _mm256_fnmadd_pd(x2, one(1.0 / 120.0), one(1.0 / 6.0)),
                        one(1.0),
                    ),
                );
                let rc = _mm256_fmsub_pd(rc_prev, cd, _mm256_mul_pd(rs_prev, sd));
                let rs = _mm256_fmadd_pd(rc_prev, sd, _mm256_mul_pd(rs_prev, cd));
                let alpha = compensated_angle(compensator, raw, rc, rs);
                // The reading's own step within the Taylor step's reach.
                let within = _mm256_cmp_pd::<_CMP_LT_OQ>(
                    _mm256_andnot_pd(abs_mask, delta),
                    _mm256_add_pd(small_half_step, small_half_step),
                );
                (alpha, rc, rs, within)
            } else {
                (raw, zero, zero, _mm256_castsi256_pd(_mm256_set1_epi64x(-1)))
            };
            let counts_i = _mm256_set_epi64x(s[3].counts, s[2].counts, s[1].counts, s[0].counts);
            let counts = _mm256_sub_pd(
                _mm256_castsi256_pd(_mm256_add_epi64(counts_i, magic_i)),
                magic_d,
            );
            let diff = _mm256_sub_pd(alpha, alpha_prev);
            let half_step = _mm256_mul_pd(one(0.5), diff);
            let dt = _mm256_sub_pd(t, t_prev);
            let a = _mm256_fmadd_pd(arw_n, dt, two_c);
            let plain = _mm256_and_pd(
                _mm256_and_pd(
                    _mm256_and_pd(
                        _mm256_cmp_pd::<_CMP_LT_OQ>(
                            _mm256_andnot_pd(abs_mask, half_step),
                            small_half_step,
                        ),
                        raw_small,
                    ),
                    _mm256_cmp_pd::<_CMP_LT_OQ>(_mm256_andnot_pd(abs_mask, counts), one(16_777_216.0)),
                ),
                _mm256_and_pd(
                    _mm256_cmp_pd::<_CMP_GE_OQ>(a, a_min),
                    _mm256_cmp_pd::<_CMP_LE_OQ>(a, one(1e30)),
                ),
            );
            if _mm256_movemask_pd(plain) != 0b1111 {
                break;
            }

            // The row (as RowBuilder::push_with).
            let x2 = _mm256_mul_pd(half_step, half_step);
            let cd = _mm256_fnmadd_pd(x2, _mm256_fnmadd_pd(x2, one(1.0 / 24.0), one(0.5)), one(1.0));
            let sinc =
                _mm256_fnmadd_pd(x2, _mm256_fnmadd_pd(x2, one(1.0 / 120.0), one(1.0 / 6.0)), one(1.0));
            let sd = _mm256_mul_pd(half_step, sinc);
            let hc = _mm256_fmsub_pd(hc_prev, cd, _mm256_mul_pd(hs_prev, sd));
            let hs = _mm256_fmadd_pd(hc_prev, sd, _mm256_mul_pd(hs_prev, cd));
            let mut ec = _mm256_fmsub_pd(hc, hc_prev, _mm256_mul_pd(hs, hs_prev));
            let mut es = _mm256_fmadd_pd(hc, hs_prev, _mm256_mul_pd(hs, hc_prev));
            if !psi_is_zero {
                let rc = _mm256_fmsub_pd(ec, psi_c, _mm256_mul_pd(es, psi_s));
                es = _mm256_fmadd_pd(ec, psi_s, _mm256_mul_pd(es, psi_c));
                ec = rc;
            }
            let w = _mm256_mul_pd(dt, sinc);
            let y = _mm256_fnmadd_pd(
                vertical,
                dt,
                _mm256_fnmadd_pd(diff, sin_theta, _mm256_mul_pd(counts, q_rad)),
            );
            let mut v = [zero; MAX_M];
            v[0] = _mm256_mul_pd(w, ec);
            v[1] = _mm256_xor_pd(_mm256_mul_pd(w, es), abs_mask);
            v[2] = dt;
            if drift {
                v[3] = _mm256_mul_pd(
                    dt,
                    _mm256_fmsub_pd(one(0.5), _mm256_add_pd(t, t_prev), t_ref),
                );
            }
            v[m - 1] = y;

            // Unweighted sums of the raw rows (for the residual RMS).
            if unweighted {
                for j in 0..m {
                    for i in j..m {
                        utu[j][i] = _mm256_fmadd_pd(v[j], v[i], utu[j][i]);
                    }
                }
            }

            // Whitening (as GlsAccumulator::push_row): the minors, the gain, the row.
            let p = _mm256_fmsub_pd(a, p1, _mm256_mul_pd(c2, p2));
            let inv_d = _mm256_div_pd(p1, p);
            let g = gain;
            gain = _mm256_mul_pd(c, inv_d);
            p2 = p1;
            p1 = p;
            let mut u = [zero; MAX_M];
            for j in 0..m {
                u[j] = _mm256_fmadd_pd(g, u_prev[j], v[j]);
            }
            for j in 0..m {
                let wu = _mm256_mul_pd(inv_d, u[j]);
                for i in j..m {
                    wtw[j][i] = _mm256_fmadd_pd(wu, u[i], wtw[j][i]);
                }
            }
            if COUPLED {
                // The coupling column of chunks after the first (zero in the first's lane).
                let ug = _mm256_mul_pd(g, ug_prev);
                let wg = _mm256_mul_pd(inv_d, ug);
                gg = _mm256_fmadd_pd(wg, ug, gg);
                for j in 0..m {
                    cross[j] = _mm256_fmadd_pd(wg, u[j], cross[j]);
                }
                // Stop before it turns subnormal (as the accumulator).
                let tiny =
                    _mm256_cmp_pd::<_CMP_LT_OQ>(_mm256_andnot_pd(abs_mask, ug), one(1e-150));
                ug_prev = _mm256_andnot_pd(tiny, ug);
            }

            counts_sum = _mm256_add_epi64(counts_sum, counts_i);
            u_prev = u;
            alpha_prev = alpha;
            t_prev = t;
            hc_prev = hc;
            hs_prev = hs;
            if compensated {
                raw_prev = raw;
                rc_prev = rc;
                rs_prev = rs;
            }
            n += 1;
            k += 1;
        }

        // Vectors back into the lanes.
        let mut counts = [0i64; 4];
        _mm256_storeu_si256(counts.as_mut_ptr().cast(), counts_sum);
        let (t_prev, alpha_prev) = (lanes_of(t_prev), lanes_of(alpha_prev));
        let (hc_prev, hs_prev) = (lanes_of(hc_prev), lanes_of(hs_prev));
        let (raw_prev, rc_prev, rs_prev) = (lanes_of(raw_prev), lanes_of(rc_prev), lanes_of(rs_prev));
        let (p1, p2, gain) = (lanes_of(p1), lanes_of(p2), lanes_of(gain));
        let (ug_prev, gg) = (lanes_of(ug_prev), lanes_of(gg));
        let u_prev = u_prev.map(lanes_of);
        let cross = cross.map(lanes_of);
        let wtw = wtw.map(|r| r.map(lanes_of));
        let utu = utu.map(|r| r.map(lanes_of));
        for (l, lane) in ls.iter_mut().enumerate() {
            let st = &mut *lane.state;
            st.prev_t_s = t_prev[l];
            st.prev_alpha_rad = alpha_prev[l];
            st.prev_half = (hc_prev[l], hs_prev[l]);
            if compensated {
                st.prev_raw_rad = raw_prev[l];
                st.prev_raw = (rc_prev[l], rs_prev[l]);
            }
            // Steps since the last exact phasor (at k = 0 and every ANCHOR_STEPS).
            st.since_anchor = if k == 0 { 0 } else { ((k - 1) % ANCHOR_STEPS + 1) as u32 };
            let acc = &mut *lane.acc;
            acc.weights.p1 = p1[l];
            acc.weights.p2 = p2[l];
            acc.weights.gain = gain[l];
            if COUPLED {
                acc.ug_prev = ug_prev[l];
                acc.gg_front = gg[l];
            }
            for j in 0..m {
                acc.u_prev[j] = u_prev[j][l];
                if COUPLED {
                    acc.cross_front[j] = cross[j][l];
                }
                for i in j..m {
                    acc.wtw[j][i] = wtw[j][i][l];
                    acc.utu[j][i] = utu[j][i][l];
                }
            }
            acc.n = n;
        }
        Advanced { steps: k, counts }
    }};
}

/// [`advance`] with AVX2 + FMA.
///
/// # Safety
/// The CPU must have AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline(never)]
unsafe fn advance_avx2<const M: usize, const P: usize, const COUPLED: bool>(
    builder: &RowBuilder,
    lanes: &mut [Lane<'_, M, P>; 4],
    from: usize,
    steps: usize,
) -> Advanced {
    advance_body!(builder, lanes, from, steps)
}

/// [`advance`] with AVX-512's registers.
///
/// # Safety
/// The CPU must have AVX2, FMA, AVX-512F and AVX-512VL.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,avx512f,avx512vl")]
#[inline(never)]
unsafe fn advance_avx512<const M: usize, const P: usize, const COUPLED: bool>(
    builder: &RowBuilder,
    lanes: &mut [Lane<'_, M, P>; 4],
    from: usize,
    steps: usize,
) -> Advanced {
    advance_body!(builder, lanes, from, steps)
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests;
