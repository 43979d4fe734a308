//! Vectors of `f64` lanes, 4 (AVX2, `__m256d`) or 8 (AVX-512, `__m512d`), behind one trait
//! ([`F64s`]), so a vector kernel is written once and compiled for each width: its body is a
//! generic `#[inline(always)]` function and its callers are `#[target_feature]` functions, one
//! a width (the intrinsics inline into code compiled with their features, and only there).
//!
//! Every operation is the one instruction its name says (a fused multiply-add rounds once), so
//! a lane of either width computes what the other's lane computes, bit for bit.

use std::arch::x86_64::*;

/// A vector of [`LANES`](Self::LANES) `f64`.
///
/// # Safety
/// The methods need the CPU features of the type: AVX2 and FMA for `__m256d`, AVX-512F for
/// `__m512d` (its callers enable AVX2, FMA and AVX-512VL too, for the 4-lane code around).
/// Call them from functions compiled with those features, where they inline.
pub(crate) trait F64s: Copy {
    const LANES: usize;
    unsafe fn splat(x: f64) -> Self;
    unsafe fn zero() -> Self;
    /// The lanes `f(0), f(1), …`.
    unsafe fn from_fn(f: impl Fn(usize) -> f64) -> Self;
    /// Into `out[..LANES]`.
    unsafe fn store(self, out: &mut [f64]);
    unsafe fn add(self, b: Self) -> Self;
    unsafe fn sub(self, b: Self) -> Self;
    unsafe fn mul(self, b: Self) -> Self;
    unsafe fn div(self, b: Self) -> Self;
    /// `self·b + c`, rounded once.
    unsafe fn mul_add(self, b: Self, c: Self) -> Self;
    /// `self·b − c`, rounded once.
    unsafe fn mul_sub(self, b: Self, c: Self) -> Self;
    /// `c − self·b`, rounded once.
    unsafe fn neg_mul_add(self, b: Self, c: Self) -> Self;
    /// Every lane's magnitude below `bound`'s (false for a NaN).
    unsafe fn all_abs_below(self, bound: Self) -> bool;
    /// The lanes moved up by one, `first` in lane 0: `[first, v₀, …, v_{L−2}]` (each row's
    /// previous sample's value, from the samples' own).
    unsafe fn shift_in(self, first: f64) -> Self;
    /// The last lane.
    unsafe fn last(self) -> f64;
    /// Rows `rows[..LANES]` from column vectors (`cols[j]` lane `ℓ` is row `ℓ`'s value `j`),
    /// all `P` values of each row.
    unsafe fn write_rows<const P: usize>(cols: &[Self], rows: &mut [[f64; P]]);
}

/// A 4×4 transpose: four column vectors (four rows' values `j..j + 4`) into the rows.
///
/// # Safety
/// AVX2.
#[inline(always)]
unsafe fn write_4x4<const P: usize>(c: [__m256d; 4], rows: &mut [[f64; P]], j: usize) {
    // SAFETY: the caller vouches for AVX2; each row has `j + 4 ≤ P` values (the callers'
    // column groups end at `P`).
    unsafe {
        let (ab_even, ab_odd) = (
            _mm256_unpacklo_pd(c[0], c[1]),
            _mm256_unpackhi_pd(c[0], c[1]),
        );
        let (cd_even, cd_odd) = (
            _mm256_unpacklo_pd(c[2], c[3]),
            _mm256_unpackhi_pd(c[2], c[3]),
        );
        let out = [
            _mm256_permute2f128_pd::<0x20>(ab_even, cd_even),
            _mm256_permute2f128_pd::<0x20>(ab_odd, cd_odd),
            _mm256_permute2f128_pd::<0x31>(ab_even, cd_even),
            _mm256_permute2f128_pd::<0x31>(ab_odd, cd_odd),
        ];
        for (row, v) in rows[..4].iter_mut().zip(out) {
            _mm256_storeu_pd(row[j..j + 4].as_mut_ptr(), v);
        }
    }
}

impl F64s for __m256d {
    const LANES: usize = 4;
    #[inline(always)]
    unsafe fn splat(x: f64) -> Self {
        unsafe { _mm256_set1_pd(x) }
    }
    #[inline(always)]
    unsafe fn zero() -> Self {
        unsafe { _mm256_setzero_pd() }
    }
    #[inline(always)]
    unsafe fn from_fn(f: impl Fn(usize) -> f64) -> Self {
        unsafe { _mm256_set_pd(f(3), f(2), f(1), f(0)) }
    }
    #[inline(always)]
    unsafe fn store(self, out: &mut [f64]) {
        unsafe { _mm256_storeu_pd(out[..4].as_mut_ptr(), self) }
    }
    #[inline(always)]
    unsafe fn add(self, b: Self) -> Self {
        unsafe { _mm256_add_pd(self, b) }
    }
    #[inline(always)]
    unsafe fn sub(self, b: Self) -> Self {
        unsafe { _mm256_sub_pd(self, b) }
    }
    #[inline(always)]
    unsafe fn mul(self, b: Self) -> Self {
        unsafe { _mm256_mul_pd(self, b) }
    }
    #[inline(always)]
    unsafe fn div(self, b: Self) -> Self {
        unsafe { _mm256_div_pd(self, b) }
    }
    #[inline(always)]
    unsafe fn mul_add(self, b: Self, c: Self) -> Self {
        unsafe { _mm256_fmadd_pd(self, b, c) }
    }
    #[inline(always)]
    unsafe fn mul_sub(self, b: Self, c: Self) -> Self {
        unsafe { _mm256_fmsub_pd(self, b, c) }
    }
    #[inline(always)]
    unsafe fn neg_mul_add(self, b: Self, c: Self) -> Self {
        unsafe { _mm256_fnmadd_pd(self, b, c) }
    }
    #[inline(always)]
    unsafe fn all_abs_below(self, bound: Self) -> bool {
        unsafe {
            let abs = _mm256_andnot_pd(_mm256_set1_pd(-0.0), self);
            _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_LT_OQ>(abs, bound)) == 0b1111
        }
    }
    #[inline(always)]
    unsafe fn shift_in(self, first: f64) -> Self {
        unsafe {
            _mm256_blend_pd::<0b0001>(
                _mm256_permute4x64_pd::<0b10_01_00_00>(self),
                _mm256_set1_pd(first),
            )
        }
    }
    #[inline(always)]
    unsafe fn last(self) -> f64 {
        unsafe { _mm256_cvtsd_f64(_mm256_permute4x64_pd::<0xFF>(self)) }
    }
    #[inline(always)]
    unsafe fn write_rows<const P: usize>(cols: &[Self], rows: &mut [[f64; P]]) {
        const { assert!(P.is_multiple_of(4)) };
        for g in 0..P / 4 {
            let c = [
                cols[4 * g],
                cols[4 * g + 1],
                cols[4 * g + 2],
                cols[4 * g + 3],
            ];
            unsafe { write_4x4(c, rows, 4 * g) };
        }
    }
}

impl F64s for __m512d {
    const LANES: usize = 8;
    #[inline(always)]
    unsafe fn splat(x: f64) -> Self {
        unsafe { _mm512_set1_pd(x) }
    }
    #[inline(always)]
    unsafe fn zero() -> Self {
        unsafe { _mm512_setzero_pd() }
    }
    #[inline(always)]
    unsafe fn from_fn(f: impl Fn(usize) -> f64) -> Self {
        unsafe { _mm512_set_pd(f(7), f(6), f(5), f(4), f(3), f(2), f(1), f(0)) }
    }
    #[inline(always)]
    unsafe fn store(self, out: &mut [f64]) {
        unsafe { _mm512_storeu_pd(out[..8].as_mut_ptr(), self) }
    }
    #[inline(always)]
    unsafe fn add(self, b: Self) -> Self {
        unsafe { _mm512_add_pd(self, b) }
    }
    #[inline(always)]
    unsafe fn sub(self, b: Self) -> Self {
        unsafe { _mm512_sub_pd(self, b) }
    }
    #[inline(always)]
    unsafe fn mul(self, b: Self) -> Self {
        unsafe { _mm512_mul_pd(self, b) }
    }
    #[inline(always)]
    unsafe fn div(self, b: Self) -> Self {
        unsafe { _mm512_div_pd(self, b) }
    }
    #[inline(always)]
    unsafe fn mul_add(self, b: Self, c: Self) -> Self {
        unsafe { _mm512_fmadd_pd(self, b, c) }
    }
    #[inline(always)]
    unsafe fn mul_sub(self, b: Self, c: Self) -> Self {
        unsafe { _mm512_fmsub_pd(self, b, c) }
    }
    #[inline(always)]
    unsafe fn neg_mul_add(self, b: Self, c: Self) -> Self {
        unsafe { _mm512_fnmadd_pd(self, b, c) }
    }
    #[inline(always)]
    unsafe fn all_abs_below(self, bound: Self) -> bool {
        unsafe { _mm512_cmp_pd_mask::<_CMP_LT_OQ>(_mm512_abs_pd(self), bound) == 0xFF }
    }
    #[inline(always)]
    unsafe fn shift_in(self, first: f64) -> Self {
        // (self : first…) shifted down by seven lanes: first's last lane, then self's first
        // seven.
        unsafe {
            _mm512_castsi512_pd(_mm512_alignr_epi64::<7>(
                _mm512_castpd_si512(self),
                _mm512_castpd_si512(_mm512_set1_pd(first)),
            ))
        }
    }
    #[inline(always)]
    unsafe fn last(self) -> f64 {
        unsafe { _mm512_extractf64x4_pd::<1>(self).last() }
    }
    #[inline(always)]
    unsafe fn write_rows<const P: usize>(cols: &[Self], rows: &mut [[f64; P]]) {
        // Each group of four columns as two 4×4 transposes: rows 0..4 from the low halves,
        // rows 4..8 from the high ones.
        const { assert!(P.is_multiple_of(4)) };
        for g in 0..P / 4 {
            // (No closures: they would not be compiled with the caller's features.)
            let c = &cols[4 * g..4 * g + 4];
            unsafe {
                let low = [
                    _mm512_castpd512_pd256(c[0]),
                    _mm512_castpd512_pd256(c[1]),
                    _mm512_castpd512_pd256(c[2]),
                    _mm512_castpd512_pd256(c[3]),
                ];
                let high = [
                    _mm512_extractf64x4_pd::<1>(c[0]),
                    _mm512_extractf64x4_pd::<1>(c[1]),
                    _mm512_extractf64x4_pd::<1>(c[2]),
                    _mm512_extractf64x4_pd::<1>(c[3]),
                ];
                write_4x4(low, rows, 4 * g);
                write_4x4(high, &mut rows[4..], 4 * g);
            }
        }
    }
}
