//! The whitening accumulator against dense GLS: one pass, rescaling, split chunks merged,
//! the block loops, and singular systems.

use super::*;

/// Dense reference: build Σ and solve (HᵀΣ⁻¹H) x = HᵀΣ⁻¹y directly.
fn dense_gls(h: &[[f64; 2]], y: &[f64], dt: &[f64], noise: IncrementNoise) -> DVector<f64> {
    let n = y.len();
    let mut s = DMatrix::zeros(n, n);
    for i in 0..n {
        s[(i, i)] = noise.arw_var_rad2_per_s * dt[i] + 2.0 * noise.diff_var_rad2;
        if i + 1 < n {
            s[(i, i + 1)] = -noise.diff_var_rad2;
            s[(i + 1, i)] = -noise.diff_var_rad2;
        }
    }
    let hm = DMatrix::from_fn(n, 2, |i, j| h[i][j]);
    let yv = DVector::from_column_slice(y);
    let si = s.try_inverse().unwrap();
    let nm = hm.transpose() * &si * &hm;
    let b = hm.transpose() * &si * yv;
    nm.try_inverse().unwrap() * b
}

#[test]
fn streaming_whitening_matches_dense_gls() {
    let n = 60;
    let h: Vec<[f64; 2]> = (0..n)
        .map(|i| [(i as f64 * 0.3).cos(), 1.0 + 0.01 * i as f64])
        .collect();
    let dt: Vec<f64> = (0..n).map(|i| 0.5 + 0.01 * (i % 7) as f64).collect();
    let y: Vec<f64> = (0..n)
        .map(|i| 2.0 * h[i][0] - 0.5 * h[i][1] + ((i * 7919) % 13) as f64 * 0.01)
        .collect();
    for noise in [
        IncrementNoise {
            arw_var_rad2_per_s: 1.0,
            diff_var_rad2: 0.3,
        },
        IncrementNoise {
            arw_var_rad2_per_s: 0.0,
            diff_var_rad2: 1.0,
        },
        IncrementNoise {
            arw_var_rad2_per_s: 1.0,
            diff_var_rad2: 0.0,
        },
    ] {
        let mut acc = GlsAccumulator::<3, 4>::new(noise, true);
        for i in 0..n {
            acc.push::<false>(&[h[i][0], h[i][1], y[i], 0.0], dt[i]);
        }
        let eq = acc.equations();
        let (x, _) = solve_normal(&eq.n, &eq.b).unwrap();
        let xd = dense_gls(&h, &y, &dt, noise);
        assert!((x.clone() - &xd).norm() < 1e-9 * xd.norm(), "{noise:?}");
        // The unweighted sums give the ordinary residual.
        let rss: f64 = (0..n)
            .map(|i| (y[i] - x[0] * h[i][0] - x[1] * h[i][1]).powi(2))
            .sum();
        assert!((eq.unweighted_rss(&x) - rss).abs() < 1e-9 * rss.max(1e-12));
    }
}

/// Real noise levels (q ≈ 4e-13 rad²) drive the minors through the rescaling branch every
/// few rows; the result still matches the dense solution.
#[test]
fn rescaling_at_real_noise_levels_matches_dense_gls() {
    let n = 300;
    let h: Vec<[f64; 2]> = (0..n)
        .map(|i| [(i as f64 * 0.05).cos() * 1e-3, 1e-3])
        .collect();
    let dt = vec![1e-3; n];
    let y: Vec<f64> = (0..n)
        .map(|i| 5e-5 * h[i][0] + 1e-7 * h[i][1] + (((i * 7919) % 13) as f64 - 6.0) * 1e-7)
        .collect();
    let noise = IncrementNoise {
        arw_var_rad2_per_s: 7.6e-13,
        diff_var_rad2: 4.26e-13,
    };
    let mut acc = GlsAccumulator::<3, 4>::new(noise, false);
    for i in 0..n {
        acc.push::<false>(&[h[i][0], h[i][1], y[i], 0.0], dt[i]);
    }
    let eq = acc.equations();
    let (x, _) = solve_normal(&eq.n, &eq.b).unwrap();
    let xd = dense_gls(&h, &y, &dt, noise);
    assert!((x.clone() - &xd).norm() < 1e-8 * xd.norm(), "{x} vs {xd}");
}

/// A pass split at any samples, the chunks whitened apart and merged, is the dense GLS of
/// the whole (the shared quantization errors marginalised, not dropped), fused or not.
#[test]
fn split_chunks_merge_to_the_dense_gls() {
    let n = 80;
    let h: Vec<[f64; 2]> = (0..n)
        .map(|i| [(i as f64 * 0.21).sin(), 1.0 + 0.02 * i as f64])
        .collect();
    let dt: Vec<f64> = (0..n).map(|i| 0.7 + 0.03 * (i % 5) as f64).collect();
    let y: Vec<f64> = (0..n)
        .map(|i| 1.5 * h[i][0] + 0.25 * h[i][1] + ((i * 104_729) % 17) as f64 * 0.01)
        .collect();
    let row = |i: usize| [h[i][0], h[i][1], y[i], 0.0];
    for noise in [
        IncrementNoise {
            arw_var_rad2_per_s: 0.8,
            diff_var_rad2: 0.4,
        },
        IncrementNoise {
            arw_var_rad2_per_s: 0.0,
            diff_var_rad2: 1.0,
        },
        IncrementNoise {
            arw_var_rad2_per_s: 1.0,
            diff_var_rad2: 0.0,
        },
    ] {
        let xd = dense_gls(&h, &y, &dt, noise);
        // Each list: the rows that start a new chunk (one-row chunks included).
        let splits: [&[usize]; 9] = [
            &[1],
            &[2],
            &[17],
            &[40],
            &[n - 2],
            &[n - 1],
            &[10, 20, 30, 40, 50, 60, 70],
            &[1, 2, 3, 40, 41, 79],
            &[5, 6, 7, 8],
        ];
        for starts in splits {
            // A middle chunk (both ends shared) needs random walk: its rows sum to the
            // difference of its two shared errors plus random walk, so without any its
            // whitened rows are singular (the solver splits such passes in two at most).
            if starts.len() > 1 && noise.arw_var_rad2_per_s == 0.0 {
                continue;
            }
            let mut bounds = vec![0];
            bounds.extend_from_slice(starts);
            bounds.push(n);
            let chunks: Vec<GlsAccumulator<3, 4>> = bounds
                .windows(2)
                .enumerate()
                .map(|(ci, w)| {
                    let mut a = if ci == 0 {
                        GlsAccumulator::new(noise, true)
                    } else {
                        GlsAccumulator::new_chunk_after(noise, true)
                    };
                    let last = ci + 2 < bounds.len();
                    for i in w[0]..w[1] {
                        if last && i + 1 == w[1] {
                            a.push_last_of_chunk(&row(i), dt[i]);
                        } else if ci % 2 == 0 {
                            a.push::<true>(&row(i), dt[i]);
                        } else {
                            a.push::<false>(&row(i), dt[i]);
                        }
                    }
                    a
                })
                .collect();
            let refs: Vec<_> = chunks.iter().collect();
            let eq = merge_chain(&refs);
            assert_eq!(eq.rows, n as u64);
            let (x, _) = solve_normal(&eq.n, &eq.b).unwrap();
            assert!(
                (x.clone() - &xd).norm() < 1e-9 * xd.norm(),
                "{noise:?} {starts:?}: {x} vs {xd}"
            );
            // Dropping the coupling instead would be visibly wrong with quantization noise.
            if noise.diff_var_rad2 > 0.0 && starts == [40] {
                let mut wa = chunks[0].equations();
                let wb = chunks[1].equations();
                wa.n += wb.n;
                wa.b += wb.b;
                let (xu, _) = solve_normal(&wa.n, &wa.b).unwrap();
                assert!((xu - &xd).norm() > 1e-6 * xd.norm(), "{noise:?}");
            }
        }
    }
}

/// Rows from a vector, as a pass would hand them over.
struct VecFeed(std::vec::IntoIter<([f64; 4], f64)>);

impl RowFeed<4> for VecFeed {
    fn next_row(&mut self, row: &mut [f64; 4]) -> Option<(f64, f64)> {
        let (r, dt) = self.0.next()?;
        *row = r;
        Some((dt, 0.0))
    }
}

#[cfg(target_arch = "x86_64")]
impl RowFeedAvx2<4> for VecFeed {
    unsafe fn fill_avx2(
        &mut self,
        rows: &mut [[f64; 4]; ROW_BLOCK],
        dts_s: &mut [f64; ROW_BLOCK],
    ) -> usize {
        self.fill(rows, dts_s)
    }
}

/// The block loops (portable, AVX2, AVX-512 registers) give the dense GLS over many
/// blocks, also where the minors would overflow inside a block (rows whose random walk
/// dwarfs the quantization: the block is redone with a check on every row).
#[test]
fn block_loops_match_the_dense_gls() {
    let n = 700;
    let h: Vec<[f64; 2]> = (0..n).map(|i| [(i as f64 * 0.013).cos(), 1.0]).collect();
    let y: Vec<f64> = (0..n)
        .map(|i| 0.7 * h[i][0] - 0.2 + (((i * 7919) % 23) as f64 - 11.0) * 0.01)
        .collect();
    let cases = [
        // Quantization-dominated, even rows (the solver's case).
        (
            IncrementNoise {
                arw_var_rad2_per_s: 1e-3,
                diff_var_rad2: 1.0,
            },
            vec![1.0; n],
        ),
        // Random walk 1e4–1e5 times the quantization per row: minors overflow in a block.
        (
            IncrementNoise {
                arw_var_rad2_per_s: 1.0,
                diff_var_rad2: 1e-4,
            },
            (0..n).map(|i| 1.0 + 9.0 * (i % 2) as f64).collect(),
        ),
    ];
    for (noise, dt) in cases {
        let xd = dense_gls(&h, &y, &dt, noise);
        let rows: Vec<([f64; 4], f64)> = (0..n)
            .map(|i| ([h[i][0], h[i][1], y[i], 0.0], dt[i]))
            .collect();
        let mut results = Vec::new();
        let mut a = GlsAccumulator::<3, 4>::new(noise, false);
        a.push_all::<false, _>(VecFeed(rows.clone().into_iter()));
        results.push(("portable", a.equations()));
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            if has!("avx2") && has!("fma") {
                let mut a = GlsAccumulator::<3, 4>::new(noise, false);
                // SAFETY: checked just above.
                unsafe { a.push_all_avx2(VecFeed(rows.clone().into_iter())) };
                results.push(("avx2", a.equations()));
                if has!("avx512f") && has!("avx512vl") {
                    let mut a = GlsAccumulator::<3, 4>::new(noise, false);
                    // SAFETY: checked just above.
                    unsafe { a.push_all_avx512(VecFeed(rows.clone().into_iter())) };
                    results.push(("avx512", a.equations()));
                }
            }
        }
        for (name, eq) in results {
            assert_eq!(eq.rows, n as u64);
            let (x, _) = solve_normal(&eq.n, &eq.b).unwrap();
            assert!(
                (x.clone() - &xd).norm() < 1e-8 * xd.norm(),
                "{name} {noise:?}: {x} vs {xd}"
            );
        }
    }
}

#[test]
fn collinear_regressors_are_reported_singular() {
    let mut acc = GlsAccumulator::<3, 4>::new(
        IncrementNoise {
            arw_var_rad2_per_s: 1.0,
            diff_var_rad2: 0.0,
        },
        false,
    );
    for i in 0..10 {
        let x = i as f64;
        acc.push::<false>(&[x, 2.0 * x, x, 0.0], 1.0);
    }
    let eq = acc.equations();
    assert!(solve_normal(&eq.n, &eq.b).is_none());
}

/// Rows of any padded length, from a vector.
struct RowsFeed<const P: usize>(std::vec::IntoIter<([f64; P], f64)>);

impl<const P: usize> RowFeed<P> for RowsFeed<P> {
    fn next_row(&mut self, row: &mut [f64; P]) -> Option<(f64, f64)> {
        let (r, dt) = self.0.next()?;
        *row = r;
        Some((dt, 0.0))
    }
}

#[cfg(target_arch = "x86_64")]
impl<const P: usize> RowFeedAvx2<P> for RowsFeed<P> {
    unsafe fn fill_avx2(
        &mut self,
        rows: &mut [[f64; P]; ROW_BLOCK],
        dts_s: &mut [f64; ROW_BLOCK],
    ) -> usize {
        self.fill(rows, dts_s)
    }
}

/// Rows too wide for the register kernel (a joint fit's harmonics) go through the tiled Gram
/// kernel and sum what the row-by-row accumulator sums: the weighted and unweighted equations
/// and a split chunk's coupling terms, over many blocks with uneven intervals.
#[cfg(target_arch = "x86_64")]
#[test]
fn wide_rows_sum_as_row_by_row() {
    use std::arch::is_x86_feature_detected as has;
    if !(has!("avx2") && has!("fma")) {
        eprintln!("no AVX2 + FMA here: nothing to compare");
        return;
    }
    fn check<const M: usize, const P: usize>() {
        assert!(
            M * (P / 4) > 12,
            "this shape would take the register kernel"
        );
        let rows: Vec<([f64; P], f64)> = (0..1000)
            .map(|i| {
                let t = i as f64 * 0.01;
                let mut r = [0.0; P];
                for j in 0..M - 1 {
                    r[j] = ((j + 1) as f64 * t + j as f64).sin();
                }
                r[M - 1] = 0.3 * r[0] - 0.1 + ((i * 7919) % 23) as f64 * 1e-3;
                (r, 0.01 * (1.0 + 0.1 * (i % 3) as f64))
            })
            .collect();
        let noise = IncrementNoise {
            arw_var_rad2_per_s: 1e-3,
            diff_var_rad2: 1e-4,
        };
        for front in [false, true] {
            let make = || match front {
                true => GlsAccumulator::<M, P>::new_chunk_after(noise, true),
                false => GlsAccumulator::<M, P>::new(noise, true),
            };
            let mut a = make();
            a.push_all::<false, _>(RowsFeed(rows.clone().into_iter()));
            let mut b = make();
            // SAFETY: checked above.
            unsafe { b.push_all_avx2(RowsFeed(rows.clone().into_iter())) };
            assert_eq!(a.n, b.n);
            for (name, x, y) in [("wtw", &a.wtw, &b.wtw), ("utu", &a.utu, &b.utu)] {
                for j in 0..M {
                    for i in j..M {
                        let scale = (x[j][j] * x[i][i]).sqrt();
                        assert!(
                            (x[j][i] - y[j][i]).abs() <= 1e-12 * scale,
                            "M = {M}, front {front}, {name}[{j}][{i}]: {} vs {}",
                            x[j][i],
                            y[j][i]
                        );
                    }
                }
            }
            let most = a.cross_front.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
            assert!(!front || most > 0.0, "a front chunk has coupling terms");
            for i in 0..M {
                assert!((a.cross_front[i] - b.cross_front[i]).abs() <= 1e-12 * most);
            }
            assert!((a.gg_front - b.gg_front).abs() <= 1e-12 * a.gg_front.abs());
        }
    }
    check::<20, 20>();
    check::<13, 16>();
    check::<9, 12>();
}
