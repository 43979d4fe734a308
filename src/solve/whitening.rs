//! The whitening accumulator of the GLS fit: the increments' tridiagonal covariance factored
//! square-root-free (`Σ = L D Lᵀ`) and applied row by row as the normal equations are summed;
//! the exact merge of chunks ([`merge_chain`]) and the solve of the result ([`solve_normal`]).
//!
//! The noise of the preprocessed increments `Y_i` is angle random walk (white, variance
//! `σ²·Δt_i`, σ in rad/√s) plus differenced white noise from counter quantization and encoder
//! reading noise (`e_i − e_{i−1}`, variance `q` each, so `2q` on the diagonal and `−q` beside
//! it). The covariance Σ is tridiagonal, so its square-root-free factor `Σ = L D Lᵀ` has a unit
//! lower bidiagonal `L` and can be applied on the fly, one row at a time:
//!
//! - leading minors `P_i = a_i P_{i−1} − q² P_{i−2}` (`a_i` the diagonal), `d_i = P_i / P_{i−1}`;
//! - `u_i = v_i + (q / d_{i−1}) u_{i−1}` (that is `L⁻¹ v`);
//! - `[H y]ᵀ Σ⁻¹ [H y] += u_i u_iᵀ / d_i`.
//!
//! Only multiply-adds sit on the loop-carried paths (`P`, `u`, the sums); the one division per
//! row, `1/d_i = P_{i−1}/P_i`, hangs off them. Σ is held divided by a scale `s` (2q, or σ²·1 s
//! without quantization) so the minors stay near 1 and need rescaling only rarely. Memory
//! O(M²), time O(N M²), one pass.
//!
//! **Chunks at once.** A session held in memory can be accumulated as consecutive chunks in
//! parallel (threads, vector lanes) and merged ([`merge_chain`]). Neighbours share one
//! quantization error `e_k` (sample `k` ends one chunk's last row, `+e_k`, and starts the next
//! one's first row, `−e_k`). Each chunk is whitened without it (`q` off those two diagonals)
//! and every `e_k` is brought back as a random effect of variance `q` and marginalised (a Schur
//! complement): the result is the exact GLS of the whole, not an approximation.
//!
//! The accumulator is generic over `M` = regressors + 1 (the observation rides in slot
//! `M − 1`) and `P` ≥ M, the row length padded with zeros to whole SIMD vectors, so the hot
//! loop is unrolled for each model size into whole-vector multiply-adds; and over `F` (fused
//! multiply-add available: the caller compiles the loop for AVX-512, for AVX2 + FMA and for the
//! baseline, and picks at run time).

// Index loops over fixed-size rows are how the hot loops unroll into vector code.
#![allow(clippy::needless_range_loop)]

use nalgebra::{DMatrix, DVector};

#[cfg(target_arch = "x86_64")]
use super::gram;
use super::rows::ResidualWeights;

/// Noise model of the increments (all in rad², rad²/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct IncrementNoise {
    /// White rate noise density σ² (angle random walk squared), rad²/s.
    pub(crate) arw_var_rad2_per_s: f64,
    /// Variance q of the differenced white term (quantization + encoder), rad².
    pub(crate) diff_var_rad2: f64,
}

/// Least `σ²·T/q` (random walk over a chunk against the quantization variance) for chunks
/// with both ends shared ([`merge_chain`]). The merge loses about `log10(q/σ²T)` digits to
/// cancellation; at 5·10⁻⁴ it still gives the one-pass solution to 10⁻⁶ σ.
pub(crate) const MIDDLE_CHUNK_MIN_WALK: f64 = 0.01;

/// Most 4-lane vectors in a padded row (`P ≤ 32`).
#[cfg(target_arch = "x86_64")]
const MAX_LANES: usize = 8;

/// `a·b + c`, fused when `F` (the caller compiled with FMA), plain otherwise (a library call
/// for a fused one would be slow).
#[inline(always)]
fn fma<const F: bool>(a: f64, b: f64, c: f64) -> f64 {
    if F {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// The scalar recursion of the factor `Σ/s = L D Lᵀ`: one step per row.
#[derive(Debug, Clone, Copy)]
pub(super) struct Weights {
    /// σ²/s (1/s), 2q/s, q/s and (q/s)².
    pub(super) arw_n: f64,
    pub(super) two_c: f64,
    pub(super) c: f64,
    pub(super) c2: f64,
    /// Leading minors `P_{i−1}`, `P_{i−2}` of Σ/s (rescaled now and then; only ratios matter).
    pub(super) p1: f64,
    pub(super) p2: f64,
    /// `q/(s·d_{i−1})` for the next row (0 before the first).
    pub(super) gain: f64,
}

impl Weights {
    /// The next row, of `dt_s` seconds, its diagonal lowered by `adjust` (in units of s):
    /// returns `(g, 1/d)`, the gain that row applies to `u_{i−1}` and its weight.
    #[inline(always)]
    fn next<const F: bool>(&mut self, dt_s: f64, adjust: f64) -> (f64, f64) {
        let a = fma::<F>(self.arw_n, dt_s, self.two_c) - adjust;
        let p = fma::<F>(a, self.p1, -self.c2 * self.p2);
        let inv_d = self.p1 / p;
        let gain = self.gain;
        self.gain = self.c * inv_d;
        self.p2 = self.p1;
        self.p1 = p;
        (gain, inv_d)
    }

    /// [`next`](Self::next), keeping the minors in range on every row.
    #[inline(always)]
    fn next_checked<const F: bool>(&mut self, dt_s: f64, adjust: f64) -> (f64, f64) {
        let r = self.next::<F>(dt_s, adjust);
        self.keep_in_range(1e-250);
        r
    }

    /// Rescale the minors when the newer one left `[tiny, 1/tiny]` (only their ratio
    /// matters). A real (cold) branch, so the division does not become a select on the
    /// loop-carried chain of every row. With Σ scaled by 2q the minors shrink by about 2 per
    /// row where quantization dominates.
    #[inline(always)]
    fn keep_in_range(&mut self, tiny: f64) {
        if !(tiny..=1.0 / tiny).contains(&self.p1) {
            (self.p1, self.p2) = rescale_minors(self.p1, self.p2);
        }
    }

    /// True while the minors are usable (no overflow or underflow happened).
    #[inline(always)]
    fn in_range(&self) -> bool {
        (1e-290..=1e290).contains(&self.p1) && self.p2.is_finite()
    }
}

/// Pull blocks of rows with `fill` (its count; 0 at the end) and hand each to `add`.
#[inline(always)]
fn for_each_block<const P: usize>(
    mut fill: impl FnMut(&mut [[f64; P]; ROW_BLOCK], &mut [f64; ROW_BLOCK]) -> usize,
    mut add: impl FnMut(&[[f64; P]; ROW_BLOCK], &[f64; ROW_BLOCK], usize),
) {
    // The padding after M stays zero: rows only ever write their first M values.
    let mut rows = [[0.0; P]; ROW_BLOCK];
    let mut dts = [0.0; ROW_BLOCK];
    loop {
        let k = fill(&mut rows, &mut dts);
        if k == 0 {
            return;
        }
        add(&rows, &dts, k);
    }
}

/// Divide both minors by the newer one (only their ratio matters).
#[cold]
#[inline(never)]
fn rescale_minors(p1: f64, p2: f64) -> (f64, f64) {
    (1.0, p2 / p1)
}

/// Rows for an accumulator, one at a time (the solver's pass over a session).
pub(crate) trait RowFeed<const P: usize> {
    /// Write the next row into `row[..M]` and return its interval (s) and the table angle at
    /// its end (deg); `None` when the pass is over.
    fn next_row(&mut self, row: &mut [f64; P]) -> Option<(f64, f64)>;

    /// Fill `rows[..k]` and `dts_s[..k]` with the next `k` rows (`k` = 0 when the pass is
    /// over). The accumulators pull rows a block at a time: building rows and summing them
    /// are then two tight loops instead of one with everything live at once.
    fn fill(&mut self, rows: &mut [[f64; P]; ROW_BLOCK], dts_s: &mut [f64; ROW_BLOCK]) -> usize {
        let mut k = 0;
        while k < ROW_BLOCK {
            match self.next_row(&mut rows[k]) {
                Some((dt, _)) => dts_s[k] = dt,
                None => break,
            }
            k += 1;
        }
        k
    }
}

/// [`RowFeed::fill`] compiled for AVX2 + FMA, and for AVX-512, where a feed offers it.
#[cfg(target_arch = "x86_64")]
pub(crate) trait RowFeedAvx2<const P: usize>: RowFeed<P> {
    /// # Safety
    /// The CPU must have AVX2 and FMA.
    unsafe fn fill_avx2(
        &mut self,
        rows: &mut [[f64; P]; ROW_BLOCK],
        dts_s: &mut [f64; ROW_BLOCK],
    ) -> usize;

    /// [`fill_avx2`](Self::fill_avx2) where the CPU has AVX-512 too (a feed with 8-lane code
    /// of its own overrides it).
    ///
    /// # Safety
    /// The CPU must have AVX2, FMA, AVX-512F and AVX-512VL.
    unsafe fn fill_avx512(
        &mut self,
        rows: &mut [[f64; P]; ROW_BLOCK],
        dts_s: &mut [f64; ROW_BLOCK],
    ) -> usize {
        // SAFETY: the caller vouches for AVX2 and FMA (and more).
        unsafe { self.fill_avx2(rows, dts_s) }
    }
}

/// Rows per block handed from a [`RowFeed`] to an accumulator.
pub(crate) const ROW_BLOCK: usize = 128;

/// The body of the vector block kernels ([`GlsAccumulator::push_all_avx2`] and its AVX-512
/// twin), stamped into each target-feature function (intrinsics only inline into functions
/// that have the features). The sums are loaded into registers, the block's rows added, the
/// sums stored back: no calls in between, so nothing spills.
#[cfg(target_arch = "x86_64")]
macro_rules! push_block_simd {
    ($self:ident, $rows:ident, $dts:ident, $k:ident) => {{
        use std::arch::x86_64::*;
        const { assert!(P % 4 == 0 && P >= M && P <= 4 * MAX_LANES) };
        let lanes = P / 4;
        // Plain arrays indexed by constants once unrolled, so they can stay in registers.
        let zero = _mm256_setzero_pd();
        let load = |a: &[f64; P]| {
            let mut v = [zero; MAX_LANES];
            for q in 0..lanes {
                v[q] = _mm256_loadu_pd(a[4 * q..].as_ptr());
            }
            v
        };
        let store = |v: &[__m256d; MAX_LANES], a: &mut [f64; P]| {
            for q in 0..lanes {
                _mm256_storeu_pd(a[4 * q..].as_mut_ptr(), v[q]);
            }
        };
        // Lane j of a row held as vectors, broadcast.
        let lane = |v: &[__m256d; MAX_LANES], j: usize| -> __m256d {
            let x = v[j / 4];
            match j % 4 {
                0 => _mm256_permute4x64_pd::<0x00>(x),
                1 => _mm256_permute4x64_pd::<0x55>(x),
                2 => _mm256_permute4x64_pd::<0xAA>(x),
                _ => _mm256_permute4x64_pd::<0xFF>(x),
            }
        };
        // The minors are checked once per block, not per row; should they leave the range
        // within the block (rows of very unequal noise), the block is done again from here
        // with a check on every row.
        let saved = $self.clone();
        let mut wtw = [[zero; MAX_LANES]; M];
        for j in 0..M {
            wtw[j] = load(&$self.wtw[j]);
        }
        let mut cross = load(&$self.cross_front);
        let mut u_prev = load(&$self.u_prev);
        let mut weights = $self.weights;
        let mut n = $self.n;
        let take_unweighted = $self.unweighted;
        let coupled = $self.front;
        let c = weights.c;
        let (mut ug_prev, mut gg) = ($self.ug_prev, $self.gg_front);
        for r in 0..$k {
            let (row, dt) = (&$rows[r], $dts[r]);
            let v = load(row);
            if take_unweighted {
                // Summed in memory, not in registers (the registers hold the weighted sums).
                for j in 0..M {
                    let b = _mm256_set1_pd(row[j]);
                    let mut t = load(&$self.utu[j]);
                    for q in 0..lanes {
                        t[q] = _mm256_fmadd_pd(b, v[q], t[q]);
                    }
                    store(&t, &mut $self.utu[j]);
                }
            }
            let adjust = if coupled && n == 0 { c } else { 0.0 };
            let (gain, inv_d) = weights.next::<true>(dt, adjust);
            let g = _mm256_set1_pd(gain);
            let w = _mm256_set1_pd(inv_d);
            let mut u = [zero; MAX_LANES];
            let mut wu = [zero; MAX_LANES];
            for q in 0..lanes {
                u[q] = _mm256_fmadd_pd(g, u_prev[q], v[q]);
                wu[q] = _mm256_mul_pd(w, u[q]);
            }
            for j in 0..M {
                let b = lane(&wu, j);
                for q in 0..lanes {
                    wtw[j][q] = _mm256_fmadd_pd(b, u[q], wtw[j][q]);
                }
            }
            if coupled {
                let ug = if n == 0 { -1.0 } else { gain * ug_prev };
                let wg = inv_d * ug;
                gg += wg * ug;
                ug_prev = if ug.abs() < 1e-150 { 0.0 } else { ug };
                let b = _mm256_set1_pd(wg);
                for q in 0..lanes {
                    cross[q] = _mm256_fmadd_pd(b, u[q], cross[q]);
                }
            }
            u_prev = u;
            n += 1;
        }
        if weights.in_range() {
            $self.rss += $self.rss_of(&$rows[..$k]);
            for j in 0..M {
                store(&wtw[j], &mut $self.wtw[j]);
            }
            store(&cross, &mut $self.cross_front);
            store(&u_prev, &mut $self.u_prev);
            $self.weights = weights;
            $self.weights.keep_in_range(1e-100);
            $self.n = n;
            ($self.ug_prev, $self.gg_front) = (ug_prev, gg);
        } else {
            *$self = saved;
            for r in 0..$k {
                $self.push_row::<true>(&$rows[r], $dts[r], false);
            }
        }
    }};
}

/// Normal equations of a whitened fit (and optionally their unweighted twins, for residual
/// statistics), for rows `[h_1 … h_p, y, 0 …]` of `M = p + 1` values padded to `P`.
#[derive(Debug, Clone)]
pub(crate) struct GlsAccumulator<const M: usize, const P: usize> {
    /// Σ is accumulated as Σ/s; `scale` is s (rad²).
    pub(super) scale: f64,
    pub(super) weights: Weights,
    /// Also sum the unweighted `[H y]ᵀ [H y]` (for the residual RMS).
    pub(super) unweighted: bool,
    /// Or only the residual sum of squares against given parameters x: the row weights
    /// `[−x, 1, 0 …]` of its residual ([`with_rss_against`](Self::with_rss_against)), and the
    /// sum (rad²).
    pub(super) rss_weights: Option<ResidualWeights<P>>,
    pub(super) rss: f64,
    pub(super) u_prev: [f64; P],
    /// [H y]ᵀ (Σ/s)⁻¹ [H y] (the upper triangle is read; the lanes keep only that).
    pub(super) wtw: [[f64; P]; M],
    /// [H y]ᵀ [H y] (the upper triangle is read).
    pub(super) utu: [[f64; P]; M],
    pub(super) n: u64,
    /// A chunk after the first of a split pass: its first row's `−e_k` is carried as the
    /// column `g_front` (whitened, `ug_prev` its last value).
    pub(super) front: bool,
    pub(super) ug_prev: f64,
    /// `[H y]ᵀ (Σ/s)⁻¹ g_front` and `g_frontᵀ (Σ/s)⁻¹ g_front`.
    pub(super) cross_front: [f64; P],
    pub(super) gg_front: f64,
    /// The same for `g_back`, the `+e_k` of the chunk's last row
    /// ([`push_last_of_chunk`](Self::push_last_of_chunk)), and `g_frontᵀ (Σ/s)⁻¹ g_back`.
    pub(super) cross_back: [f64; P],
    pub(super) gg_back: f64,
    pub(super) front_back: f64,
}

/// What an accumulate pass sums, besides the whitened equations, for a residual RMS.
#[derive(Debug, Clone, Copy)]
pub(crate) enum RmsSums<'a> {
    /// Nothing (a fit whose RMS is not reported).
    None,
    /// The unweighted equations: the RMS against any parameters, the fit's own among them,
    /// for a second Gram matrix as costly as the first.
    Equations,
    /// Only the residual sum of squares against these parameters (a dot product a row;
    /// [`GlsAccumulator::with_rss_against`]).
    Against(&'a [f64]),
}

impl RmsSums<'_> {
    /// An accumulator that sums these: a pass's first chunk (or whole pass), or with
    /// `chunk_after` a later chunk of a split pass ([`GlsAccumulator::new_chunk_after`]).
    pub(crate) fn accumulator<const M: usize, const P: usize>(
        self,
        noise: IncrementNoise,
        chunk_after: bool,
    ) -> GlsAccumulator<M, P> {
        let unweighted = matches!(self, RmsSums::Equations);
        let acc = if chunk_after {
            GlsAccumulator::new_chunk_after(noise, unweighted)
        } else {
            GlsAccumulator::new(noise, unweighted)
        };
        match self {
            RmsSums::Against(x) => acc.with_rss_against(x),
            _ => acc,
        }
    }
}

/// The accumulated sums, sized at run time.
#[derive(Debug, Clone)]
pub(crate) struct NormalEquations {
    /// `Hᵀ Σ⁻¹ H`.
    pub(crate) n: DMatrix<f64>,
    /// `Hᵀ Σ⁻¹ y`.
    pub(crate) b: DVector<f64>,
    /// `Hᵀ H`, `Hᵀ y`, `yᵀ y` over the `unweighted_rows` rows (all rows, or none and zero).
    pub(crate) un: DMatrix<f64>,
    pub(crate) ub: DVector<f64>,
    pub(crate) uyy: f64,
    pub(crate) unweighted_rows: u64,
    /// The unweighted residual sum of squares over all rows against the parameters the
    /// accumulator was given ([`GlsAccumulator::with_rss_against`]), rad².
    pub(crate) rss_against: Option<f64>,
    /// Rows pushed.
    pub(crate) rows: u64,
}

impl NormalEquations {
    /// Unweighted residual sum of squares for parameters `x` over all rows (0 without the
    /// unweighted sums).
    pub(crate) fn unweighted_rss(&self, x: &DVector<f64>) -> f64 {
        if self.unweighted_rows == 0 {
            return 0.0;
        }
        (self.uyy - 2.0 * x.dot(&self.ub) + (x.transpose() * &self.un * x)[(0, 0)]).max(0.0)
    }
}

impl<const M: usize, const P: usize> GlsAccumulator<M, P> {
    /// `unweighted`: also sum the unweighted equations (for the residual RMS).
    pub(crate) fn new(noise: IncrementNoise, unweighted: bool) -> Self {
        let q = noise.diff_var_rad2;
        let scale = if q > 0.0 {
            2.0 * q
        } else if noise.arw_var_rad2_per_s > 0.0 {
            noise.arw_var_rad2_per_s
        } else {
            1.0
        };
        let c = q / scale;
        GlsAccumulator {
            scale,
            weights: Weights {
                arw_n: noise.arw_var_rad2_per_s / scale,
                two_c: 2.0 * c,
                c,
                c2: c * c,
                p1: 1.0,
                p2: 0.0,
                gain: 0.0,
            },
            unweighted,
            rss_weights: None,
            rss: 0.0,
            u_prev: [0.0; P],
            wtw: [[0.0; P]; M],
            utu: [[0.0; P]; M],
            n: 0,
            front: false,
            ug_prev: 0.0,
            cross_front: [0.0; P],
            gg_front: 0.0,
            cross_back: [0.0; P],
            gg_back: 0.0,
            front_back: 0.0,
        }
    }

    /// The accumulator of a chunk after the first of a split pass ([`merge_chain`]): its
    /// first row shares a sample with the previous chunk's last.
    pub(crate) fn new_chunk_after(noise: IncrementNoise, unweighted: bool) -> Self {
        GlsAccumulator {
            front: true,
            ..Self::new(noise, unweighted)
        }
    }

    /// Also sum the unweighted residual sum of squares against parameters `x` (the first
    /// `M − 1` values): `Σ (y − h·x)²`, a dot product a row where the unweighted equations
    /// would be a second Gram matrix. A pass's feed may take the weights and sum the squares
    /// itself as it builds the rows, then add its sum to [`rss`](Self::rss)
    /// (`passes::accumulate_rows`).
    pub(crate) fn with_rss_against(mut self, x: &[f64]) -> Self {
        self.rss_weights = Some(ResidualWeights::new::<M>(x));
        self
    }

    /// The residuals' squares of `rows` against the given parameters, summed (0 without).
    #[inline(always)]
    fn rss_of(&self, rows: &[[f64; P]]) -> f64 {
        let Some(w) = &self.rss_weights else {
            return 0.0;
        };
        rows.iter().map(|v| w.residual(v).powi(2)).sum()
    }

    /// Add one row `v = [h…, y, 0…]` for an interval of `dt_s` seconds.
    #[inline(always)]
    pub(crate) fn push<const F: bool>(&mut self, v: &[f64; P], dt_s: f64) {
        self.push_row::<F>(v, dt_s, false);
    }

    /// Add the last row of a chunk that the next chunk of a split pass follows
    /// ([`merge_chain`]).
    pub(crate) fn push_last_of_chunk(&mut self, v: &[f64; P], dt_s: f64) {
        self.push_row::<false>(v, dt_s, true);
    }

    #[inline(always)]
    fn push_row<const F: bool>(&mut self, v: &[f64; P], dt_s: f64, last_of_chunk: bool) {
        self.rss += self.rss_of(std::slice::from_ref(v));
        if self.unweighted {
            for j in 0..M {
                for i in 0..P {
                    self.utu[j][i] = fma::<F>(v[j], v[i], self.utu[j][i]);
                }
            }
        }
        let (gain, inv_d) = self
            .weights
            .next_checked::<F>(dt_s, self.diag_adjust(last_of_chunk));
        let mut u = [0.0; P];
        for i in 0..P {
            u[i] = fma::<F>(gain, self.u_prev[i], v[i]);
        }
        for j in 0..M {
            let wj = inv_d * u[j];
            for i in 0..P {
                self.wtw[j][i] = fma::<F>(wj, u[i], self.wtw[j][i]);
            }
        }
        if self.front {
            let wg = self.next_coupling(gain, inv_d);
            for i in 0..P {
                self.cross_front[i] = fma::<F>(wg, u[i], self.cross_front[i]);
            }
            if last_of_chunk {
                self.front_back += wg;
            }
        }
        if last_of_chunk {
            // g_back = +e_k on this row only: L⁻¹g is g itself (L is unit lower triangular).
            for i in 0..P {
                self.cross_back[i] += inv_d * u[i];
            }
            self.gg_back += inv_d;
        }
        self.u_prev = u;
        self.n += 1;
    }

    /// The shared e_k leave the boundary rows' diagonals (they come back in the merge).
    #[inline(always)]
    fn diag_adjust(&self, last_of_chunk: bool) -> f64 {
        let shared = (self.front && self.n == 0) as u32 + last_of_chunk as u32;
        self.weights.c * shared as f64
    }

    /// A chunk after the first: advance the whitened coupling column `g` by one row (gain and weight of
    /// the row), add its own term; returns its weighted value for the cross terms.
    #[inline(always)]
    fn next_coupling(&mut self, gain: f64, inv_d: f64) -> f64 {
        let ug = if self.n == 0 {
            -1.0
        } else {
            gain * self.ug_prev
        };
        let wg = inv_d * ug;
        self.gg_front += wg * ug;
        // g's whitened column decays geometrically with random walk: stop before it turns
        // subnormal (slow arithmetic; its terms are far below rounding by then).
        self.ug_prev = if ug.abs() < 1e-150 { 0.0 } else { ug };
        wg
    }

    /// Push every row of `feed` (the portable loop; `F`: fused multiply-adds).
    #[inline(always)]
    pub(crate) fn push_all<const F: bool, R: RowFeed<P>>(&mut self, mut feed: R) -> R {
        let mut local = self.clone();
        for_each_block(
            |rows, dts| feed.fill(rows, dts),
            |rows, dts, k| {
                for r in 0..k {
                    local.push_row::<F>(&rows[r], dts[r], false);
                }
            },
        );
        *self = local;
        feed
    }

    /// [`push_all`](Self::push_all) with AVX2 vectors, a block of rows at a time (the sums
    /// held in registers as `P/4` vectors per row while a block is added).
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    pub(crate) unsafe fn push_all_avx2<R: RowFeedAvx2<P>>(&mut self, mut feed: R) -> R {
        if M * (P / 4) > 12 {
            // SAFETY: the caller vouches for the CPU.
            return unsafe { self.push_all_wide(feed) };
        }
        for_each_block(
            // SAFETY: the caller vouches for the CPU.
            |rows, dts| unsafe { feed.fill_avx2(rows, dts) },
            |rows, dts, k| unsafe { self.push_block_avx2(rows, dts, k) },
        );
        feed
    }

    /// [`push_all_avx2`](Self::push_all_avx2) compiled with AVX-512's 32 vector registers
    /// (the accumulator's arithmetic is the same 4-lane arithmetic; a feed may build its rows
    /// eight at a time here, [`RowFeedAvx2::fill_avx512`], which moves them at rounding).
    ///
    /// # Safety
    /// The CPU must have AVX2, FMA, AVX-512F and AVX-512VL.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,avx512f,avx512vl")]
    pub(crate) unsafe fn push_all_avx512<R: RowFeedAvx2<P>>(&mut self, mut feed: R) -> R {
        if M * (P / 4) > 24 {
            // SAFETY: the caller vouches for the CPU.
            return unsafe { self.push_all_wide_avx512(feed) };
        }
        for_each_block(
            // SAFETY: the caller vouches for the CPU.
            |rows, dts| unsafe { feed.fill_avx512(rows, dts) },
            |rows, dts, k| unsafe { self.push_block_avx512(rows, dts, k) },
        );
        feed
    }

    /// [`push_all_avx2`](Self::push_all_avx2) for rows too wide for the register kernel
    /// (`M` sums of `P/4` vectors each beyond the registers): each block is whitened row by
    /// row into `z_r = u_r/√d_i`, then its Gram matrix `Σ z_r z_rᵀ` added in register tiles
    /// ([`gram::add_upper`]), and the unweighted rows' likewise.
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn push_all_wide<R: RowFeedAvx2<P>>(&mut self, mut feed: R) -> R {
        let mut z = [[0.0; P]; ROW_BLOCK];
        for_each_block(
            // SAFETY: the caller vouches for the CPU.
            |rows, dts| unsafe { feed.fill_avx2(rows, dts) },
            |rows, dts, k| unsafe { self.push_block_wide(rows, dts, k, &mut z) },
        );
        feed
    }

    /// [`push_all_wide`](Self::push_all_wide) with the Gram matrix in 8-lane AVX-512 tiles
    /// ([`gram::add_upper_avx512`]; its sums are the 4-lane tiles' to rounding).
    ///
    /// # Safety
    /// As [`push_all_avx512`](Self::push_all_avx512).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,avx512f,avx512vl")]
    unsafe fn push_all_wide_avx512<R: RowFeedAvx2<P>>(&mut self, mut feed: R) -> R {
        let mut z = [[0.0; P]; ROW_BLOCK];
        for_each_block(
            // SAFETY: the caller vouches for the CPU.
            |rows, dts| unsafe { feed.fill_avx512(rows, dts) },
            |rows, dts, k| unsafe { self.push_block_wide_avx512(rows, dts, k, &mut z) },
        );
        feed
    }

    /// The first `k` rows of a block, through `z` ([`push_all_wide`](Self::push_all_wide)).
    ///
    /// # Safety
    /// As [`push_all_avx2`](Self::push_all_avx2).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[inline(never)]
    unsafe fn push_block_wide(
        &mut self,
        rows: &[[f64; P]; ROW_BLOCK],
        dts: &[f64; ROW_BLOCK],
        k: usize,
        z: &mut [[f64; P]; ROW_BLOCK],
    ) {
        // SAFETY: the caller vouches for the CPU.
        unsafe { self.push_block_wide_with::<false>(rows, dts, k, z) }
    }

    /// [`push_block_wide`](Self::push_block_wide) compiled with AVX-512 (the Gram matrix in
    /// 8-lane tiles).
    ///
    /// # Safety
    /// As [`push_all_avx512`](Self::push_all_avx512).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,avx512f,avx512vl")]
    #[inline(never)]
    unsafe fn push_block_wide_avx512(
        &mut self,
        rows: &[[f64; P]; ROW_BLOCK],
        dts: &[f64; ROW_BLOCK],
        k: usize,
        z: &mut [[f64; P]; ROW_BLOCK],
    ) {
        // SAFETY: the caller vouches for the CPU.
        unsafe { self.push_block_wide_with::<true>(rows, dts, k, z) }
    }

    /// The body of [`push_block_wide`](Self::push_block_wide) and its AVX-512 twin (inlined
    /// into each, compiled with its features); `AVX512`: the Gram matrix in 8-lane tiles.
    ///
    /// # Safety
    /// AVX2 and FMA, and AVX-512F with `AVX512`.
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn push_block_wide_with<const AVX512: bool>(
        &mut self,
        rows: &[[f64; P]; ROW_BLOCK],
        dts: &[f64; ROW_BLOCK],
        k: usize,
        z: &mut [[f64; P]; ROW_BLOCK],
    ) {
        let mut weights = self.weights;
        let mut u_prev = self.u_prev;
        let mut cross = self.cross_front;
        let (mut ug_prev, mut gg) = (self.ug_prev, self.gg_front);
        let mut n = self.n;
        let coupled = self.front;
        let c = weights.c;
        let mut roots_usable = true;
        for r in 0..k {
            let adjust = if coupled && n == 0 { c } else { 0.0 };
            let (gain, inv_d) = weights.next::<true>(dts[r], adjust);
            let root = inv_d.sqrt();
            roots_usable &= root.is_finite() && root > 0.0;
            let mut u = [0.0; P];
            for i in 0..P {
                u[i] = gain.mul_add(u_prev[i], rows[r][i]);
                z[r][i] = root * u[i];
            }
            if coupled {
                let ug = if n == 0 { -1.0 } else { gain * ug_prev };
                let wg = inv_d * ug;
                gg += wg * ug;
                ug_prev = if ug.abs() < 1e-150 { 0.0 } else { ug };
                for i in 0..P {
                    cross[i] = wg.mul_add(u[i], cross[i]);
                }
            }
            u_prev = u;
            n += 1;
        }
        if !(weights.in_range() && roots_usable) {
            // The minors left their range within the block (see push_block_simd): again,
            // with a check on every row. Nothing of the block was kept.
            for r in 0..k {
                self.push_row::<true>(&rows[r], dts[r], false);
            }
            return;
        }
        self.rss += self.rss_of(&rows[..k]);
        self.weights = weights;
        self.weights.keep_in_range(1e-100);
        self.u_prev = u_prev;
        self.cross_front = cross;
        (self.ug_prev, self.gg_front) = (ug_prev, gg);
        self.n = n;
        // SAFETY: the caller vouches for the CPU.
        unsafe {
            if AVX512 {
                gram::add_upper_avx512::<M, P>(&mut self.wtw, &z[..k]);
                if self.unweighted {
                    gram::add_upper_avx512::<M, P>(&mut self.utu, &rows[..k]);
                }
            } else {
                gram::add_upper::<M, P>(&mut self.wtw, &z[..k]);
                if self.unweighted {
                    gram::add_upper::<M, P>(&mut self.utu, &rows[..k]);
                }
            }
        }
    }

    /// The first `k` rows of a block (AVX2 + FMA).
    ///
    /// # Safety
    /// As [`push_all_avx2`](Self::push_all_avx2).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[inline(never)]
    unsafe fn push_block_avx2(
        &mut self,
        rows: &[[f64; P]; ROW_BLOCK],
        dts: &[f64; ROW_BLOCK],
        k: usize,
    ) {
        push_block_simd!(self, rows, dts, k)
    }

    /// The first `k` rows of a block (AVX-512 registers).
    ///
    /// # Safety
    /// As [`push_all_avx512`](Self::push_all_avx512).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,avx512f,avx512vl")]
    #[inline(never)]
    unsafe fn push_block_avx512(
        &mut self,
        rows: &[[f64; P]; ROW_BLOCK],
        dts: &[f64; ROW_BLOCK],
        k: usize,
    ) {
        push_block_simd!(self, rows, dts, k)
    }

    pub(crate) fn rows(&self) -> u64 {
        self.n
    }

    /// The sums as run-time-sized matrices.
    pub(crate) fn equations(&self) -> NormalEquations {
        let unweighted_rows = if self.unweighted { self.n } else { 0 };
        let rss = self.rss_weights.map(|_| self.rss);
        assemble(
            &self.wtw,
            self.scale,
            &self.utu,
            self.n,
            unweighted_rows,
            rss,
        )
    }
}

/// The normal equations from the (Σ/s)-weighted full square `w` and the unweighted sums.
fn assemble<const M: usize, const P: usize>(
    w: &[[f64; P]; M],
    scale: f64,
    utu: &[[f64; P]; M],
    rows: u64,
    unweighted_rows: u64,
    rss_against: Option<f64>,
) -> NormalEquations {
    let p = M - 1;
    let sym = |t: &[[f64; P]; M], i: usize, j: usize| if i <= j { t[i][j] } else { t[j][i] };
    let inv_s = 1.0 / scale;
    NormalEquations {
        n: DMatrix::from_fn(p, p, |i, j| sym(w, i, j) * inv_s),
        b: DVector::from_fn(p, |i, _| w[i][p] * inv_s),
        un: DMatrix::from_fn(p, p, |i, j| sym(utu, i, j)),
        ub: DVector::from_fn(p, |i, _| utu[i][p]),
        uyy: utu[p][p],
        unweighted_rows,
        rss_against,
        rows,
    }
}

/// The exact normal equations of a pass split into consecutive `chunks` that share their
/// boundary samples: each chunk but the last took its last row through
/// [`GlsAccumulator::push_last_of_chunk`], each but the first was made with
/// [`GlsAccumulator::new_chunk_after`]; all with the same noise.
///
/// With `G` the columns of the shared errors (`e` of variance `q` each, prior precision `1/c`
/// in the scaled units), `Σ = Σ' + q G Gᵀ` and Woodbury gives
/// `[H y]ᵀ Σ⁻¹ [H y] = W' − C (I/c + Gᵀ Σ'⁻¹ G)⁻¹ Cᵀ`, `C = [H y]ᵀ Σ'⁻¹ G`. `Gᵀ Σ'⁻¹ G` is
/// tridiagonal: an error meets only its two chunks, and neighbouring errors meet within the
/// chunk between them.
///
/// A middle chunk (both ends shared) needs random walk: its rows sum to the difference of its
/// two shared errors plus the random walk over it, so with too little of it (against `q`) its
/// own covariance is near singular. [`MIDDLE_CHUNK_MIN_WALK`] is the floor a caller keeps.
pub(crate) fn merge_chain<const M: usize, const P: usize>(
    chunks: &[&GlsAccumulator<M, P>],
) -> NormalEquations {
    let mut w = [[0.0; P]; M];
    let mut utu = [[0.0; P]; M];
    let (mut rows, mut unweighted_rows) = (0, 0);
    let rss = chunks
        .first()
        .and_then(|a| a.rss_weights)
        .map(|_| chunks.iter().map(|a| a.rss).sum());
    for a in chunks {
        for j in 0..M {
            for i in 0..P {
                w[j][i] += a.wtw[j][i];
                utu[j][i] += a.utu[j][i];
            }
        }
        rows += a.n;
        unweighted_rows += if a.unweighted { a.n } else { 0 };
    }
    let Some(first) = chunks.first() else {
        return assemble(&w, 1.0, &utu, 0, 0, None);
    };
    // Without quantization (c = 0) the chunks are independent and nothing is coupled.
    let c = first.weights.c;
    let b = chunks.len() - 1;
    if c > 0.0 && b > 0 {
        let s = DMatrix::from_fn(b, b, |i, j| match j as isize - i as isize {
            0 => 1.0 / c + chunks[i].gg_back + chunks[i + 1].gg_front,
            1 => chunks[j].front_back,
            -1 => chunks[i].front_back,
            _ => 0.0,
        });
        let cross = DMatrix::from_fn(b, M, |e, j| {
            chunks[e].cross_back[j] + chunks[e + 1].cross_front[j]
        });
        // S is I/c plus a Gram matrix: positive definite, so Cholesky fails only on
        // non-finite sums, which then stay non-finite (and the solve reports them).
        let x = nalgebra::linalg::Cholesky::new(s).map_or_else(
            || DMatrix::from_element(b, M, f64::NAN),
            |ch| ch.solve(&cross),
        );
        for j in 0..M {
            for i in j..M {
                let mut t = 0.0;
                for e in 0..b {
                    t += cross[(e, j)] * x[(e, i)];
                }
                w[j][i] -= t;
            }
        }
    }
    assemble(&w, first.scale, &utu, rows, unweighted_rows, rss)
}

/// Solve `N x = b` for a symmetric positive definite `N`, with Jacobi scaling for conditioning.
/// Returns the solution and `N⁻¹` (the covariance when N is a weighted normal matrix), or
/// `None` when N is singular (a regressor the data cannot tell apart from the others).
pub(crate) fn solve_normal(
    n: &DMatrix<f64>,
    b: &DVector<f64>,
) -> Option<(DVector<f64>, DMatrix<f64>)> {
    let p = n.nrows();
    let mut d = Vec::with_capacity(p);
    for i in 0..p {
        let v = n[(i, i)];
        if !(v > 0.0 && v.is_finite()) {
            return None;
        }
        d.push(1.0 / v.sqrt());
    }
    let scaled = DMatrix::from_fn(p, p, |i, j| n[(i, j)] * d[i] * d[j]);
    let chol = nalgebra::linalg::Cholesky::new(scaled)?;
    // Reject numerically singular systems: a near-zero pivot means collinear regressors.
    let l = chol.l();
    let min_pivot = (0..p).map(|i| l[(i, i)]).fold(f64::INFINITY, f64::min);
    if min_pivot < 1e-7 {
        return None;
    }
    let sb = DVector::from_fn(p, |i, _| b[i] * d[i]);
    let sx = chol.solve(&sb);
    let sinv = chol.inverse();
    let x = DVector::from_fn(p, |i, _| sx[i] * d[i]);
    let cov = DMatrix::from_fn(p, p, |i, j| sinv[(i, j)] * d[i] * d[j]);
    Some((x, cov))
}

#[cfg(test)]
mod tests;
