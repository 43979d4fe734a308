//! A block's Gram matrix added to a running sum, `S += Zᵀ Z` (the upper triangle), in AVX2
//! tiles: the whitening accumulator's kernel for rows too wide to keep every sum in registers
//! (a joint fit with encoder harmonics: 20 values a row, 100 sum vectors against 16 registers).
//!
//! The sum is taken a tile at a time: 4 rows of `S` by up to 3 vectors (12 columns), 12
//! accumulators held in registers over the whole block of rows, each row read as 3 vector
//! loads and 4 broadcasts. Tiles cover the upper triangle from the vector holding the diagonal
//! on; the few sums left of the diagonal within it are filled too and never read. Where the CPU
//! has AVX-512, [`add_upper_avx512`] takes tiles of 8 rows by up to 3 eight-lane vectors (24
//! columns): 45 multiply-adds a 21-value row against 81, each sum by the same fused
//! multiply-adds in the same row order, so the sums are the 4-lane tiles' bit for bit.

// Index loops over fixed-size rows are how the tiles unroll into registers.
#![allow(clippy::needless_range_loop)]

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// Add `Σ_r z_r[j]·z_r[i]` to `sums[j][i]` for every `j < M` and `i ≥ 4⌊j/4⌋` (so every
/// `i ≥ j`), over the rows `z`.
///
/// # Safety
/// The CPU must have AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn add_upper<const M: usize, const P: usize>(
    sums: &mut [[f64; P]; M],
    z: &[[f64; P]],
) {
    const { assert!(P.is_multiple_of(4) && P >= M) };
    let lanes = P / 4;
    for j0 in (0..M).step_by(4) {
        let rows = (M - j0).min(4);
        let mut q0 = j0 / 4;
        while q0 < lanes {
            let vectors = (lanes - q0).min(3);
            // SAFETY: j0 + rows ≤ M and 4·(q0 + vectors) ≤ P (the tile's bounds).
            unsafe {
                match (rows, vectors) {
                    (4, 3) => tile::<4, 3, M, P>(sums, z, j0, q0),
                    (4, 2) => tile::<4, 2, M, P>(sums, z, j0, q0),
                    (4, _) => tile::<4, 1, M, P>(sums, z, j0, q0),
                    (3, 3) => tile::<3, 3, M, P>(sums, z, j0, q0),
                    (3, 2) => tile::<3, 2, M, P>(sums, z, j0, q0),
                    (3, _) => tile::<3, 1, M, P>(sums, z, j0, q0),
                    (2, 3) => tile::<2, 3, M, P>(sums, z, j0, q0),
                    (2, 2) => tile::<2, 2, M, P>(sums, z, j0, q0),
                    (2, _) => tile::<2, 1, M, P>(sums, z, j0, q0),
                    (_, 3) => tile::<1, 3, M, P>(sums, z, j0, q0),
                    (_, 2) => tile::<1, 2, M, P>(sums, z, j0, q0),
                    (_, _) => tile::<1, 1, M, P>(sums, z, j0, q0),
                }
            }
            q0 += vectors;
        }
    }
}

/// Rows `j0..j0+R` of `sums` by vectors `q0..q0+Q`, over every row of `z`.
///
/// # Safety
/// AVX2 and FMA; `j0 + R ≤ M`, `4·(q0 + Q) ≤ P`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn tile<const R: usize, const Q: usize, const M: usize, const P: usize>(
    sums: &mut [[f64; P]; M],
    z: &[[f64; P]],
    j0: usize,
    q0: usize,
) {
    let mut acc = [[_mm256_setzero_pd(); Q]; R];
    for jj in 0..R {
        for qq in 0..Q {
            // SAFETY: within the bounds the caller guarantees.
            acc[jj][qq] = unsafe { _mm256_loadu_pd(sums[j0 + jj].as_ptr().add(4 * (q0 + qq))) };
        }
    }
    for row in z {
        let p = row.as_ptr();
        // SAFETY: 4·(q0 + Q) ≤ P and j0 + R ≤ M ≤ P: every read is inside the row.
        unsafe {
            let x: [__m256d; Q] = std::array::from_fn(|qq| _mm256_loadu_pd(p.add(4 * (q0 + qq))));
            for jj in 0..R {
                let b = _mm256_broadcast_sd(&*p.add(j0 + jj));
                for qq in 0..Q {
                    acc[jj][qq] = _mm256_fmadd_pd(b, x[qq], acc[jj][qq]);
                }
            }
        }
    }
    for jj in 0..R {
        for qq in 0..Q {
            // SAFETY: as the loads.
            unsafe { _mm256_storeu_pd(sums[j0 + jj].as_mut_ptr().add(4 * (q0 + qq)), acc[jj][qq]) };
        }
    }
}

/// [`add_upper`] in 8-lane AVX-512 vectors: tiles of 8 rows of `S` by up to 3 vectors (24
/// columns), and a 4-lane vector for the last 4 columns where `P` is not a whole number of
/// 8-lane ones. A last group of fewer than 8 (or 4) rows is summed through a scratch of
/// whole tile rows: its rows past `M` multiply the zero padding of `z` and are dropped.
///
/// # Safety
/// The CPU must have AVX-512F (and AVX2, FMA).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,avx512f")]
pub(super) unsafe fn add_upper_avx512<const M: usize, const P: usize>(
    sums: &mut [[f64; P]; M],
    z: &[[f64; P]],
) {
    const { assert!(P.is_multiple_of(4) && P >= M) };
    let wide = P / 8;
    let tail = P % 8 == 4;
    for j0 in (0..M).step_by(8) {
        let rows = (M - j0).min(8);
        let tile_rows = if rows > 4 { 8 } else { 4 };
        let mut scratch = [[0.0; P]; 8];
        let whole = j0 + tile_rows <= M;
        let target: &mut [[f64; P]] = if whole {
            &mut sums[j0..j0 + tile_rows]
        } else {
            scratch[..rows].copy_from_slice(&sums[j0..M]);
            &mut scratch[..tile_rows]
        };
        let mut q0 = j0 / 8;
        loop {
            let mut vectors = (wide - q0).min(3);
            let mut last = q0 + vectors == wide;
            if last && tail && vectors == 3 {
                (vectors, last) = (2, false);
            }
            let with_tail = last && tail;
            // SAFETY: 8·(q0 + vectors) (+ 4 with the tail) ≤ P, j0 + tile_rows ≤ P (P is a
            // multiple of 4 at least M), and `target` holds tile_rows rows.
            unsafe {
                match (tile_rows, vectors) {
                    (8, 3) => tile512::<8, 3, P>(target, z, j0, q0, with_tail),
                    (8, 2) => tile512::<8, 2, P>(target, z, j0, q0, with_tail),
                    (8, 1) => tile512::<8, 1, P>(target, z, j0, q0, with_tail),
                    (8, _) => tile512::<8, 0, P>(target, z, j0, q0, with_tail),
                    (_, 3) => tile512::<4, 3, P>(target, z, j0, q0, with_tail),
                    (_, 2) => tile512::<4, 2, P>(target, z, j0, q0, with_tail),
                    (_, 1) => tile512::<4, 1, P>(target, z, j0, q0, with_tail),
                    (_, _) => tile512::<4, 0, P>(target, z, j0, q0, with_tail),
                }
            }
            q0 += vectors;
            if last {
                break;
            }
        }
        if !whole {
            sums[j0..M].copy_from_slice(&scratch[..rows]);
        }
    }
}

/// Rows `j0..j0+R` of the sums (`target`, R rows) by 8-lane vectors `q0..q0+Q` and, with
/// `tail`, the 4-lane vector after them, over every row of `z`.
///
/// # Safety
/// AVX-512F; `target` has R rows, `j0 + R ≤ P`, `8·(q0 + Q) + 4·tail ≤ P`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,avx512f")]
#[inline]
unsafe fn tile512<const R: usize, const Q: usize, const P: usize>(
    target: &mut [[f64; P]],
    z: &[[f64; P]],
    j0: usize,
    q0: usize,
    tail: bool,
) {
    let target: &mut [[f64; P]; R] = target.try_into().expect("a tile's rows");
    let t0 = 8 * (q0 + Q);
    let mut acc = [[_mm512_setzero_pd(); Q]; R];
    let mut acc_tail = [_mm256_setzero_pd(); R];
    for jj in 0..R {
        // SAFETY: within the bounds the caller guarantees.
        unsafe {
            for qq in 0..Q {
                acc[jj][qq] = _mm512_loadu_pd(target[jj].as_ptr().add(8 * (q0 + qq)));
            }
            if tail {
                acc_tail[jj] = _mm256_loadu_pd(target[jj].as_ptr().add(t0));
            }
        }
    }
    for row in z {
        let p = row.as_ptr();
        // SAFETY: 8·(q0 + Q) + 4·tail ≤ P and j0 + R ≤ P: every read is inside the row.
        unsafe {
            let x: [__m512d; Q] = std::array::from_fn(|qq| _mm512_loadu_pd(p.add(8 * (q0 + qq))));
            let xt = if tail {
                _mm256_loadu_pd(p.add(t0))
            } else {
                _mm256_setzero_pd()
            };
            for jj in 0..R {
                let v = *p.add(j0 + jj);
                let b = _mm512_set1_pd(v);
                for qq in 0..Q {
                    acc[jj][qq] = _mm512_fmadd_pd(b, x[qq], acc[jj][qq]);
                }
                if tail {
                    acc_tail[jj] = _mm256_fmadd_pd(_mm256_set1_pd(v), xt, acc_tail[jj]);
                }
            }
        }
    }
    for jj in 0..R {
        // SAFETY: as the loads.
        unsafe {
            for qq in 0..Q {
                _mm512_storeu_pd(target[jj].as_mut_ptr().add(8 * (q0 + qq)), acc[jj][qq]);
            }
            if tail {
                _mm256_storeu_pd(target[jj].as_mut_ptr().add(t0), acc_tail[jj]);
            }
        }
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::{add_upper, add_upper_avx512};

    /// The tiles add the plain double loop's sums, exactly (the values are quarters, so every
    /// product and sum is exact whatever the order), for every shape of tile.
    #[test]
    fn tiles_add_the_upper_triangle_of_the_gram_matrix() {
        use std::arch::is_x86_feature_detected as has;
        if !(has!("avx2") && has!("fma")) {
            eprintln!("no AVX2 + FMA here: nothing to compare");
            return;
        }
        fn check<const M: usize, const P: usize>() {
            let z: Vec<[f64; P]> = (0..37)
                .map(|r| std::array::from_fn(|i| ((r * 31 + i * 7) % 13) as f64 - 6.0 + 0.25))
                .collect();
            let start: [[f64; P]; M] =
                std::array::from_fn(|j| std::array::from_fn(|i| (j * P + i) as f64));
            let mut got = start;
            // SAFETY: checked above.
            unsafe { add_upper::<M, P>(&mut got, &z) };
            let mut got_512 = has!("avx512f").then_some(start);
            if let Some(g) = &mut got_512 {
                // SAFETY: checked just now.
                unsafe { add_upper_avx512::<M, P>(g, &z) };
            }
            for j in 0..M {
                for i in j..P {
                    let want = start[j][i] + z.iter().map(|r| r[j] * r[i]).sum::<f64>();
                    assert_eq!(got[j][i], want, "M = {M}, P = {P}, [{j}][{i}]");
                    if let Some(g) = &got_512 {
                        assert_eq!(g[j][i], want, "AVX-512: M = {M}, P = {P}, [{j}][{i}]");
                    }
                }
            }
        }
        check::<20, 20>();
        check::<9, 12>();
        check::<13, 16>();
        check::<6, 8>();
        check::<3, 4>();
        check::<18, 32>();
        check::<21, 24>();
        check::<29, 32>();
        check::<25, 28>();
        check::<17, 20>();
        check::<11, 12>();
    }
}
