//! Streaming generalized least squares for differenced RLG counts.
//!
//! The noise of the preprocessed increments `Y_i` is angle random walk (white, variance
//! `σ²·Δt_i`, σ in rad/√s) plus differenced white noise from counter quantization and encoder
//! reading noise (`e_i − e_{i−1}`, variance `q` each, so `2q` on the diagonal and `−q` beside
//! it). The covariance is tridiagonal, so its Cholesky factor is lower bidiagonal and can be
//! applied on the fly: `z_i = (v_i − m_i z_{i−1}) / l_i` with `l_1² = a_1`,
//! `m_i = −q / l_{i−1}`, `l_i² = a_i − m_i²`. Whitened rows are accumulated into normal
//! equations: memory O(p²), time O(N p²), one pass.
//!
//! The accumulator is generic over `M` = regressors + 1 (the observation rides in the last
//! slot), so the hot loop is fully unrolled for each model size.

use nalgebra::{DMatrix, DVector};

/// Noise model of the increments (all in rad², rad²/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IncrementNoise {
    /// White rate noise density σ² (angle random walk squared), rad²/s.
    pub arw_var_rad2_per_s: f64,
    /// Variance q of the differenced white term (quantization + encoder), rad².
    pub diff_var_rad2: f64,
}

/// Normal equations of a whitened fit (and optionally their unweighted twins, for residual
/// statistics), for rows `[h_1 … h_p, y]` of length `M = p + 1`.
#[derive(Debug, Clone)]
pub struct GlsAccumulator<const M: usize> {
    noise: IncrementNoise,
    unweighted: bool,
    /// Leading principal minors of Σ: `d_prev = D_{i−1}`, `d_prev2 = D_{i−2}` (rescaled; only
    /// their ratios matter). `l_i² = D_i / D_{i−1}` and `D_i = a_i D_{i−1} − q² D_{i−2}`: a
    /// multiply-add chain, so no division or square root sits on the loop-carried path.
    d_prev: f64,
    d_prev2: f64,
    inv_l_prev: f64,
    z_prev: [f64; M],
    /// [H y]ᵀ Σ⁻¹ [H y], upper triangle used.
    wtw: [[f64; M]; M],
    /// [H y]ᵀ [H y], upper triangle used (only when `unweighted`).
    utu: [[f64; M]; M],
    n: u64,
}

/// The accumulated sums, sized at run time.
#[derive(Debug, Clone)]
pub struct NormalEquations {
    /// `Hᵀ Σ⁻¹ H`.
    pub n: DMatrix<f64>,
    /// `Hᵀ Σ⁻¹ y`.
    pub b: DVector<f64>,
    /// `Hᵀ H`, `Hᵀ y`, `yᵀ y` (zero unless accumulated).
    pub un: DMatrix<f64>,
    pub ub: DVector<f64>,
    pub uyy: f64,
    /// Rows pushed.
    pub rows: u64,
}

impl NormalEquations {
    /// Unweighted residual sum of squares for parameters `x`.
    pub fn unweighted_rss(&self, x: &DVector<f64>) -> f64 {
        (self.uyy - 2.0 * x.dot(&self.ub) + (x.transpose() * &self.un * x)[(0, 0)]).max(0.0)
    }
}

impl<const M: usize> GlsAccumulator<M> {
    pub fn new(noise: IncrementNoise, unweighted: bool) -> Self {
        GlsAccumulator {
            noise,
            unweighted,
            d_prev: 1.0,
            d_prev2: 0.0,
            inv_l_prev: 0.0,
            z_prev: [0.0; M],
            wtw: [[0.0; M]; M],
            utu: [[0.0; M]; M],
            n: 0,
        }
    }

    /// Add one row `v = [h…, y]` for an interval of `dt_s` seconds.
    #[inline(always)]
    pub fn push(&mut self, v: &[f64; M], dt_s: f64) {
        if self.unweighted {
            for i in 0..M {
                for j in i..M {
                    self.utu[i][j] += v[i] * v[j];
                }
            }
        }
        let q = self.noise.diff_var_rad2;
        let a = self.noise.arw_var_rad2_per_s * dt_s + 2.0 * q;
        let d = a * self.d_prev - q * q * self.d_prev2;
        let inv_l = (self.d_prev / d).sqrt();
        // m_i = −q / l_{i−1} (0 on the first row, where inv_l_prev is 0).
        let m = -q * self.inv_l_prev;
        let mut z = [0.0; M];
        for i in 0..M {
            z[i] = (v[i] - m * self.z_prev[i]) * inv_l;
        }
        for i in 0..M {
            for j in i..M {
                self.wtw[i][j] += z[i] * z[j];
            }
        }
        self.z_prev = z;
        self.inv_l_prev = inv_l;
        // Keep the minors in range: rescale both by the same factor now and then.
        if !(1e-200..=1e200).contains(&d) {
            let k = 1.0 / d;
            self.d_prev2 = self.d_prev * k;
            self.d_prev = 1.0;
        } else {
            self.d_prev2 = self.d_prev;
            self.d_prev = d;
        }
        self.n += 1;
    }

    pub fn rows(&self) -> u64 {
        self.n
    }

    /// The sums as run-time-sized matrices.
    pub fn equations(&self) -> NormalEquations {
        let p = M - 1;
        let sym = |t: &[[f64; M]; M], i: usize, j: usize| if i <= j { t[i][j] } else { t[j][i] };
        NormalEquations {
            n: DMatrix::from_fn(p, p, |i, j| sym(&self.wtw, i, j)),
            b: DVector::from_fn(p, |i, _| self.wtw[i][p]),
            un: DMatrix::from_fn(p, p, |i, j| sym(&self.utu, i, j)),
            ub: DVector::from_fn(p, |i, _| self.utu[i][p]),
            uyy: self.utu[p][p],
            rows: self.n,
        }
    }
}

/// Solve `N x = b` for a symmetric positive definite `N`, with Jacobi scaling for conditioning.
/// Returns the solution and `N⁻¹` (the covariance when N is a weighted normal matrix), or
/// `None` when N is singular (a regressor the data cannot tell apart from the others).
pub fn solve_normal(n: &DMatrix<f64>, b: &DVector<f64>) -> Option<(DVector<f64>, DMatrix<f64>)> {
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
mod tests {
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
            let mut acc = GlsAccumulator::<3>::new(noise, true);
            for i in 0..n {
                acc.push(&[h[i][0], h[i][1], y[i]], dt[i]);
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

    #[test]
    fn collinear_regressors_are_reported_singular() {
        let mut acc = GlsAccumulator::<3>::new(
            IncrementNoise {
                arw_var_rad2_per_s: 1.0,
                diff_var_rad2: 0.0,
            },
            false,
        );
        for i in 0..10 {
            let x = i as f64;
            acc.push(&[x, 2.0 * x, x], 1.0);
        }
        let eq = acc.equations();
        assert!(solve_normal(&eq.n, &eq.b).is_none());
    }
}
