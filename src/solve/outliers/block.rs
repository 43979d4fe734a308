//! One block of the scan ([`BLOCK_ROWS`] rows): its rows held column by column until the
//! block is judged, the block's level and scales ([`Scale`], see the module doc of
//! `outliers.rs`), and each row's verdict against them.
//!
//! The per-row loops run over whole columns with no branch per row, so that where the CPU has
//! AVX2 they are compiled to 4-lane vectors (rounding by `trunc`, which baseline x86-64 lacks;
//! exact either way, so both give the same verdicts). Only the rows marked beyond the noise,
//! off the grid or after a gap (a few per session, if any) are then looked at one by one.

use super::{BLOCK_ROWS, JITTER_LIMIT_PERIODS, MAD_TO_SIGMA, OUTLIER_THRESHOLD_SIGMA};
use crate::session::Sample;
#[cfg(target_arch = "x86_64")]
use crate::solve::cpu;
#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// A block's level and scales.
#[derive(Debug, Clone, Copy)]
pub(super) struct Scale {
    /// Mean residual of the rows within the noise, pulses per period.
    pub level: f64,
    /// σ of the residual, pulses.
    pub sigma: f64,
    /// σ of the time steps' distance from the grid, s.
    pub sigma_t: f64,
    /// Grid tolerance, s.
    pub tau: f64,
    /// The grid test applies.
    pub grid: bool,
}

/// What the scale and the verdicts depend on besides the rows: the session's.
#[derive(Debug, Clone, Copy)]
pub(super) struct Limits {
    /// Sampling period T, s, and 1/T.
    pub period_s: f64,
    pub per_period: f64,
    /// The quantization prior of σ, pulses.
    pub sigma_prior: f64,
    /// The floor of the grid tolerance τ, s.
    pub tau_min_s: f64,
    /// Expected Earth-rate amplitude A/Q, pulses per second.
    pub earth_pulses_per_s: f64,
}

/// A row's verdict bits in [`Held::mark`]'s marks.
pub(super) const COUNT_BAD: u8 = 1;
pub(super) const TIME_BAD: u8 = 2;
/// On the grid, within the noise, and m ≥ 2 periods after the previous row.
pub(super) const GAP: u8 = 4;

/// One row judged against its block's scale.
#[derive(Debug, Clone, Copy)]
pub(super) struct Verdict {
    /// Whole periods in the step, and the step's distance from them (s).
    pub m: f64,
    /// Residual less the expected level, pulses; and its tolerance.
    pub dev: f64,
    pub tol: f64,
    pub count_bad: bool,
    pub time_bad: bool,
}

impl Verdict {
    /// The row's marks ([`COUNT_BAD`], [`TIME_BAD`], [`GAP`]: on a checked grid, m ≥ 2 and
    /// neither bad), and its |dev| if it is within the noise and on the grid (else 0).
    #[inline(always)]
    fn mark(&self, grid: bool) -> (u8, f64) {
        let bad = self.count_bad | self.time_bad;
        let gap = !bad & grid & (self.m >= 2.0);
        let mark = ((self.count_bad as u8) * COUNT_BAD)
            | ((self.time_bad as u8) * TIME_BAD)
            | ((gap as u8) * GAP);
        (mark, if bad { 0.0 } else { self.dev.abs() })
    }
}

/// The rows held until their block is judged, column by column. Row `i` is the increment
/// that ends at sample `first + i`.
#[derive(Debug, Clone)]
pub(super) struct Held {
    pub first: u64,
    pub t_s: Vec<f64>,
    pub dt_s: Vec<f64>,
    pub counts: Vec<i64>,
    /// Residual, pulses.
    pub r: Vec<f64>,
    /// Scratch for the medians.
    scratch: Vec<f64>,
}

impl Held {
    pub(super) fn new() -> Held {
        Held {
            first: 0,
            t_s: Vec::with_capacity(BLOCK_ROWS),
            dt_s: Vec::with_capacity(BLOCK_ROWS),
            counts: Vec::with_capacity(BLOCK_ROWS),
            r: Vec::with_capacity(BLOCK_ROWS),
            scratch: Vec::with_capacity(BLOCK_ROWS),
        }
    }

    pub(super) fn len(&self) -> usize {
        self.r.len()
    }

    /// Hold the row that sample `index` ends (the rows of a block are consecutive).
    #[inline]
    pub(super) fn push(&mut self, index: u64, t_s: f64, dt_s: f64, counts: i64, r: f64) {
        if self.r.is_empty() {
            self.first = index;
        }
        debug_assert_eq!(index, self.first + self.r.len() as u64);
        self.t_s.push(t_s);
        self.dt_s.push(dt_s);
        self.counts.push(counts);
        self.r.push(r);
    }

    /// Hold the rows of `run` (row `i` the increment from `run[i]` to `run[i + 1]`, ending at
    /// sample `index + i`) after those held (consecutive), `residual(p, s)` each one's.
    pub(super) fn extend(
        &mut self,
        index: u64,
        run: &[Sample],
        residual: impl Fn(&Sample, &Sample) -> f64,
    ) {
        if self.r.is_empty() {
            self.first = index;
        }
        debug_assert_eq!(index, self.first + self.r.len() as u64);
        let ends = &run[1..];
        self.t_s.extend(ends.iter().map(|s| s.t_s));
        self.dt_s
            .extend(run.windows(2).map(|w| w[1].t_s - w[0].t_s));
        self.counts.extend(ends.iter().map(|s| s.counts));
        self.r
            .extend(run.windows(2).map(|w| residual(&w[0], &w[1])));
    }

    pub(super) fn clear(&mut self) {
        self.t_s.clear();
        self.dt_s.clear();
        self.counts.clear();
        self.r.clear();
    }

    /// The median of `scratch` (the upper one for an even count) in [`f64::total_cmp`]'s order;
    /// overwrites `scratch` (with the keys, not the values). Selected among integer keys that
    /// sort as
    /// `total_cmp` does (its definition: the bits, the negatives' all but the sign flipped),
    /// made once a value rather than on every compare.
    pub(super) fn median(scratch: &mut [f64]) -> f64 {
        let key = |bits: i64| bits ^ (((bits >> 63) as u64) >> 1) as i64;
        // SAFETY: i64 has f64's size and alignment, and every bit pattern is an i64; the
        // slice is `scratch`'s own memory, borrowed mutably for this function alone.
        let keys: &mut [i64] = unsafe {
            std::slice::from_raw_parts_mut(scratch.as_mut_ptr().cast::<i64>(), scratch.len())
        };
        for k in keys.iter_mut() {
            *k = key(*k);
        }
        let k = keys.len() / 2;
        // The key map is its own inverse.
        f64::from_bits(key(*keys.select_nth_unstable(k).1) as u64)
    }

    /// The level and scales of the rows held (at least one).
    pub(super) fn scale(&mut self, limits: &Limits) -> Scale {
        let t = limits.period_s;
        self.scratch.clear();
        self.scratch.extend_from_slice(&self.r);
        let median = Self::median(&mut self.scratch);
        self.scratch.clear();
        self.scratch
            .extend(self.r.iter().map(|r| (r - median).abs()));
        let sigma = (MAD_TO_SIGMA * Self::median(&mut self.scratch)).max(limits.sigma_prior);
        // The level is the mean of the rows within the noise: the median of whole pulses sits
        // on one of two lattice values, up to half a pulse from the mean, which a gap of m
        // periods would multiply by m. The grid distances go to the scratch for σ_t.
        let (r, dt, scratch) = (&self.r, &self.dt_s, &mut self.scratch);
        let within = OUTLIER_THRESHOLD_SIGMA * sigma;
        #[cfg(target_arch = "x86_64")]
        let (sum, n, largest) = if cpu::vectors().avx2() {
            // SAFETY: the CPU has AVX2 and FMA.
            unsafe { sums_avx2(r, dt, median, within, limits, scratch) }
        } else {
            sums(r, dt, median, within, limits, scratch)
        };
        #[cfg(not(target_arch = "x86_64"))]
        let (sum, n, largest) = sums(r, dt, median, within, limits, scratch);
        let level = if n > 0 { sum / n as f64 } else { median };
        // A sample clock's steps are all within the floor: then σ_t cannot raise τ, and its
        // median is not needed (a third of the scan's time).
        let sigma_t = if MAD_TO_SIGMA * OUTLIER_THRESHOLD_SIGMA * largest <= limits.tau_min_s {
            0.0
        } else {
            MAD_TO_SIGMA * Self::median(&mut self.scratch)
        };
        let tau = (OUTLIER_THRESHOLD_SIGMA * sigma_t).max(limits.tau_min_s);
        Scale {
            level,
            sigma,
            sigma_t,
            tau,
            grid: sigma_t < JITTER_LIMIT_PERIODS * t,
        }
    }

    /// Judge every row held against `scale`: the rows to look at one by one (their index in
    /// the block and marks, [`COUNT_BAD`], [`TIME_BAD`], [`GAP`]), in order, and the largest
    /// |dev| of the rows within the noise.
    pub(super) fn mark(&self, scale: &Scale, limits: &Limits) -> (Vec<(usize, u8)>, f64) {
        let judge = Judge::new(scale, limits);
        let mut marked = Vec::new();
        #[cfg(target_arch = "x86_64")]
        let largest = if cpu::vectors().avx2() {
            // SAFETY: the CPU has AVX2 and FMA.
            unsafe { marks_avx2(&judge, &self.r, &self.dt_s, &mut marked) }
        } else {
            marks(&judge, &self.r, &self.dt_s, &mut marked)
        };
        #[cfg(not(target_arch = "x86_64"))]
        let largest = marks(&judge, &self.r, &self.dt_s, &mut marked);
        (marked, largest)
    }

    /// Row `i`'s verdict (as [`mark`](Self::mark) took it).
    pub(super) fn verdict(&self, i: usize, scale: &Scale, limits: &Limits) -> Verdict {
        verdict(&Judge::new(scale, limits), self.r[i], self.dt_s[i])
    }
}

/// [`round_half_away`] of four values, by the `trunc` instruction: the same results.
///
/// # Safety
/// The CPU must have AVX2; inlined into functions compiled with it.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
pub(super) unsafe fn round_half_away4(x: __m256d) -> __m256d {
    let one = _mm256_set1_pd(1.0);
    let sign = _mm256_set1_pd(-0.0);
    let whole = _mm256_round_pd::<{ _MM_FROUND_TO_ZERO | _MM_FROUND_NO_EXC }>(x);
    let frac = _mm256_sub_pd(x, whole);
    let up = _mm256_and_pd(_mm256_cmp_pd::<_CMP_GE_OQ>(frac, _mm256_set1_pd(0.5)), one);
    let down = _mm256_and_pd(_mm256_cmp_pd::<_CMP_LE_OQ>(frac, _mm256_set1_pd(-0.5)), one);
    let away = _mm256_sub_pd(_mm256_add_pd(whole, up), down);
    let signed = _mm256_or_pd(_mm256_andnot_pd(sign, away), _mm256_and_pd(sign, x));
    let finite =
        _mm256_cmp_pd::<_CMP_LT_OQ>(_mm256_andnot_pd(sign, x), _mm256_set1_pd(f64::INFINITY));
    _mm256_blendv_pd(x, signed, finite)
}

/// [`sums`] in 4-lane vectors.
///
/// # Safety
/// The CPU must have AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn sums_avx2(
    r: &[f64],
    dt: &[f64],
    median: f64,
    within: f64,
    limits: &Limits,
    grid_d: &mut Vec<f64>,
) -> (f64, u32, f64) {
    let sign = _mm256_set1_pd(-0.0);
    let (m, w) = (_mm256_set1_pd(median), _mm256_set1_pd(within));
    let (t, per) = (
        _mm256_set1_pd(limits.period_s),
        _mm256_set1_pd(limits.per_period),
    );
    let one = _mm256_set1_pd(1.0);
    let (mut sum, mut n, mut largest) = (
        _mm256_setzero_pd(),
        _mm256_setzero_pd(),
        _mm256_setzero_pd(),
    );
    grid_d.clear();
    grid_d.resize(r.len(), 0.0);
    let whole = r.len().min(dt.len()) / LANES * LANES;
    for i in (0..whole).step_by(LANES) {
        // SAFETY: i + 4 ≤ whole ≤ the length of r, dt and grid_d.
        unsafe {
            let rv = _mm256_loadu_pd(r.as_ptr().add(i));
            let dv = _mm256_loadu_pd(dt.as_ptr().add(i));
            let inside =
                _mm256_cmp_pd::<_CMP_LE_OQ>(_mm256_andnot_pd(sign, _mm256_sub_pd(rv, m)), w);
            sum = _mm256_add_pd(sum, _mm256_and_pd(inside, rv));
            n = _mm256_add_pd(n, _mm256_and_pd(inside, one));
            let k = round_half_away4(_mm256_mul_pd(dv, per));
            let d = _mm256_andnot_pd(sign, _mm256_sub_pd(dv, _mm256_mul_pd(k, t)));
            _mm256_storeu_pd(grid_d.as_mut_ptr().add(i), d);
            // A NaN distance leaves the maximum as it was, as `f64::max` does.
            largest = _mm256_max_pd(d, largest);
        }
    }
    let (mut s, mut c, mut g) = ([0.0; LANES], [0.0; LANES], [0.0; LANES]);
    // SAFETY: four values each into four-value arrays.
    unsafe {
        _mm256_storeu_pd(s.as_mut_ptr(), sum);
        _mm256_storeu_pd(c.as_mut_ptr(), n);
        _mm256_storeu_pd(g.as_mut_ptr(), largest);
    }
    let mut count = c.iter().sum::<f64>() as u32;
    let mut most = g.iter().fold(0.0f64, |a, &d| a.max(d));
    for i in whole..r.len() {
        let inside = (r[i] - median).abs() <= within;
        s[i % LANES] += if inside { r[i] } else { 0.0 };
        count += inside as u32;
        let d = (dt[i] - round_half_away(dt[i] * limits.per_period) * limits.period_s).abs();
        grid_d[i] = d;
        most = most.max(d);
    }
    ((s[0] + s[1]) + (s[2] + s[3]), count, most)
}

/// [`marks`] in 4-lane vectors.
///
/// # Safety
/// The CPU must have AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn marks_avx2(j: &Judge, r: &[f64], dt: &[f64], marked: &mut Vec<(usize, u8)>) -> f64 {
    let sign = _mm256_set1_pd(-0.0);
    let set = _mm256_set1_pd;
    let (t, per, level) = (set(j.period_s), set(j.per_period), set(j.level_per_s));
    let (sigma_tol, earth2, tau) = (set(j.sigma_tol), set(j.earth2), set(j.tau));
    let grid = _mm256_castsi256_pd(_mm256_set1_epi64x(-(j.grid as i64)));
    let abs = |v: __m256d| _mm256_andnot_pd(sign, v);
    let mut largest = _mm256_setzero_pd();
    let whole = r.len().min(dt.len()) / LANES * LANES;
    for i in (0..whole).step_by(LANES) {
        // SAFETY: i + 4 ≤ whole ≤ the length of r and dt.
        let (rv, dv) = unsafe {
            (
                _mm256_loadu_pd(r.as_ptr().add(i)),
                _mm256_loadu_pd(dt.as_ptr().add(i)),
            )
        };
        let m = round_half_away4(_mm256_mul_pd(dv, per));
        let d = _mm256_sub_pd(dv, _mm256_mul_pd(m, t));
        let dev = _mm256_sub_pd(rv, _mm256_mul_pd(level, dv));
        let tol = _mm256_add_pd(sigma_tol, _mm256_mul_pd(earth2, abs(_mm256_sub_pd(dv, t))));
        let count_bad = _mm256_or_pd(
            _mm256_cmp_pd::<_CMP_GT_OQ>(abs(dev), tol),
            _mm256_cmp_pd::<_CMP_UNORD_Q>(dev, dev),
        );
        let time_bad = _mm256_and_pd(
            grid,
            _mm256_or_pd(
                _mm256_cmp_pd::<_CMP_LT_OQ>(m, set(1.0)),
                _mm256_cmp_pd::<_CMP_GT_OQ>(abs(d), tau),
            ),
        );
        let bad = _mm256_or_pd(count_bad, time_bad);
        let gap = _mm256_andnot_pd(
            bad,
            _mm256_and_pd(grid, _mm256_cmp_pd::<_CMP_GE_OQ>(m, set(2.0))),
        );
        let (cb, tb, gp) = (
            _mm256_movemask_pd(count_bad),
            _mm256_movemask_pd(time_bad),
            _mm256_movemask_pd(gap),
        );
        if cb | tb | gp != 0 {
            for l in 0..LANES {
                let bit = |mask: i32, value: u8| if mask >> l & 1 != 0 { value } else { 0 };
                let mark = bit(cb, COUNT_BAD) | bit(tb, TIME_BAD) | bit(gp, GAP);
                if mark != 0 {
                    marked.push((i + l, mark));
                }
            }
        }
        largest = _mm256_max_pd(largest, _mm256_andnot_pd(bad, abs(dev)));
    }
    let mut g = [0.0; LANES];
    // SAFETY: four values into a four-value array.
    unsafe { _mm256_storeu_pd(g.as_mut_ptr(), largest) };
    for i in whole..r.len() {
        let (mark, within) = verdict(j, r[i], dt[i]).mark(j.grid);
        if mark != 0 {
            marked.push((i, mark));
        }
        g[i % LANES] = g[i % LANES].max(within);
    }
    g.iter().fold(0.0f64, |a, &d| a.max(d))
}

/// The constants of a block's verdicts.
struct Judge {
    period_s: f64,
    per_period: f64,
    level_per_s: f64,
    /// K·σ, and 2·A/Q (pulses per s): a row's tolerance is `K·σ + 2(A/Q)|Δt − T|`.
    sigma_tol: f64,
    earth2: f64,
    grid: bool,
    tau: f64,
}

impl Judge {
    fn new(scale: &Scale, limits: &Limits) -> Judge {
        Judge {
            period_s: limits.period_s,
            per_period: limits.per_period,
            level_per_s: scale.level * limits.per_period,
            sigma_tol: OUTLIER_THRESHOLD_SIGMA * scale.sigma,
            earth2: 2.0 * limits.earth_pulses_per_s,
            grid: scale.grid,
            tau: scale.tau,
        }
    }
}

#[inline(always)]
fn verdict(j: &Judge, r: f64, dt: f64) -> Verdict {
    let m = round_half_away(dt * j.per_period);
    let d = dt - m * j.period_s;
    let dev = r - j.level_per_s * dt;
    let tol = j.sigma_tol + j.earth2 * (dt - j.period_s).abs();
    // A NaN (an absurd count from a non-file source) is beyond too.
    let count_bad = (dev.abs() > tol) | dev.is_nan();
    let time_bad = j.grid & ((m < 1.0) | (d.abs() > j.tau));
    Verdict {
        m,
        dev,
        tol,
        count_bad,
        time_bad,
    }
}

/// Lanes of the loops below: the partial sums and maxima one 4-lane vector holds.
const LANES: usize = 4;

/// The level's sum and count over the rows within `K·σ` of `median`, in [`LANES`] interleaved
/// partial sums (row i in sum i mod 4, as the vector loop adds them); the rows' distances from
/// the grid (into `grid_d`) and the largest.
#[inline(always)]
fn sums(
    r: &[f64],
    dt: &[f64],
    median: f64,
    within: f64,
    limits: &Limits,
    grid_d: &mut Vec<f64>,
) -> (f64, u32, f64) {
    let (t, per_period) = (limits.period_s, limits.per_period);
    let mut sum = [0.0f64; LANES];
    let mut n = 0u32;
    let mut largest = 0.0f64;
    grid_d.clear();
    for (i, (&r, &dt)) in r.iter().zip(dt).enumerate() {
        let inside = (r - median).abs() <= within;
        sum[i % LANES] += if inside { r } else { 0.0 };
        n += inside as u32;
        let d = (dt - round_half_away(dt * per_period) * t).abs();
        grid_d.push(d);
        largest = largest.max(d);
    }
    ((sum[0] + sum[1]) + (sum[2] + sum[3]), n, largest)
}

/// The rows to look at one by one (index, marks), in order, and the largest |dev| of the rows
/// within the noise (kept in [`LANES`] partial maxima, as the vector loop keeps them).
#[inline(always)]
fn marks(j: &Judge, r: &[f64], dt: &[f64], marked: &mut Vec<(usize, u8)>) -> f64 {
    let mut largest = [0.0f64; LANES];
    for (i, (&r, &dt)) in r.iter().zip(dt).enumerate() {
        let l = i % LANES;
        let (mark, within) = verdict(j, r, dt).mark(j.grid);
        if mark != 0 {
            marked.push((i, mark));
        }
        largest[l] = largest[l].max(within);
    }
    largest.iter().fold(0.0f64, |a, &d| a.max(d))
}

/// `x.round()` (halves away from zero), without the library call `round` is on a baseline
/// x86-64 (no SSE4.1): the scan rounds every time step twice. Exact: below 2⁵² the fraction
/// `x − trunc(x)` is exact; beyond, every double is whole.
#[inline(always)]
pub(super) fn round_half_away(x: f64) -> f64 {
    if x.abs() < 4_503_599_627_370_496.0 {
        let whole = x as i64;
        let frac = x - whole as f64;
        // `copysign`: a result of zero keeps the sign of `x`, as `round` gives it.
        ((whole + (frac >= 0.5) as i64 - (frac <= -0.5) as i64) as f64).copysign(x)
    } else {
        x.round()
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;

    /// The vector loops give the portable loops' results bit for bit, on rows with every kind
    /// of finding (pulses far off, NaN, steps off the grid, gaps, a zero step), at every length
    /// mod 4 and on a jittery block.
    #[test]
    fn vector_loops_are_the_portable_ones() {
        if !cpu::vectors().avx2() {
            eprintln!("no AVX2 + FMA here: nothing to compare");
            return;
        }
        let limits = Limits {
            period_s: 0.001,
            per_period: 1000.0,
            sigma_prior: 0.4,
            tau_min_s: 1.1e-6,
            earth_pulses_per_s: 0.05,
        };
        let mut seed = 7u64;
        let mut rnd = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for len in [1, 2, 3, 4, 5, 63, 64, 1021, 1024] {
            for jitter in [0.0, 1e-4] {
                let mut r: Vec<f64> = (0..len).map(|_| rnd() - 0.5).collect();
                let mut dt: Vec<f64> = (0..len).map(|_| 0.001 + jitter * (rnd() - 0.5)).collect();
                let at = [
                    (0, 0),
                    (len / 3, 1),
                    (len / 2, 2),
                    (len - 1, 3),
                    (len / 4, 4),
                    (len / 5, 5),
                ];
                for (i, kind) in at {
                    match kind {
                        0 => r[i] = 90.0,
                        1 => r[i] = f64::NAN,
                        2 => dt[i] = 0.0025,
                        3 => dt[i] = 0.003,
                        4 => dt[i] = 0.0,
                        _ => dt[i] = 0.002,
                    }
                }
                let median = 0.01;
                let (mut a, mut b) = (Vec::new(), Vec::new());
                let sums_v = unsafe { sums_avx2(&r, &dt, median, 3.2, &limits, &mut a) };
                let sums_p = sums(&r, &dt, median, 3.2, &limits, &mut b);
                assert_eq!(sums_v.0.to_bits(), sums_p.0.to_bits(), "len {len}");
                assert_eq!(sums_v.1, sums_p.1, "len {len}");
                assert_eq!(sums_v.2.to_bits(), sums_p.2.to_bits(), "len {len}");
                assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
                for grid in [true, false] {
                    let scale = Scale {
                        level: 0.02,
                        sigma: 0.4,
                        sigma_t: 0.0,
                        tau: 1.1e-6,
                        grid,
                    };
                    let judge = Judge::new(&scale, &limits);
                    let (mut mv, mut mp) = (Vec::new(), Vec::new());
                    let lv = unsafe { marks_avx2(&judge, &r, &dt, &mut mv) };
                    let lp = marks(&judge, &r, &dt, &mut mp);
                    assert_eq!(mv, mp, "len {len}, grid {grid}");
                    assert_eq!(lv.to_bits(), lp.to_bits(), "len {len}, grid {grid}");
                    assert!(!mp.is_empty());
                }
            }
        }
    }
}
