//! Streaming generalized least squares for differenced RLG counts.
//!
//! The noise of the preprocessed increments `Y_i` is angle random walk (white, variance
//! `σ²·Δt_i`, σ in rad/√s) plus differenced white noise from counter quantization and encoder
//! reading noise (`e_i − e_{i−1}`, variance `q` each, so `2q` on the diagonal and `−q` beside
//! it). The covariance is tridiagonal, so its Cholesky factor is lower bidiagonal and can be
//! applied on the fly: `z_i = (v_i − m_i z_{i−1}) / l_i` with `l_1² = a_1`,
//! `m_i = −q / l_{i−1}`, `l_i² = a_i − m_i²`. Whitened rows are accumulated into normal
//! equations: memory O(p²), time O(N p²), one pass.

use nalgebra::{DMatrix, DVector};

/// Largest number of regressors one accumulator takes.
pub const MAX_P: usize = 40;

/// Noise model of the increments (all in rad², rad²/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IncrementNoise {
    /// White rate noise density σ² (angle random walk squared), rad²/s.
    pub arw_var_rad2_per_s: f64,
    /// Variance q of the differenced white term (quantization + encoder), rad².
    pub diff_var_rad2: f64,
}

/// Normal equations of a whitened fit, plus their unweighted twins for residual statistics.
#[derive(Debug, Clone)]
pub struct GlsAccumulator {
    p: usize,
    noise: IncrementNoise,
    /// Previous Cholesky diagonal, and the previous whitened row (p regressors, then y).
    l_prev: f64,
    z_prev: [f64; MAX_P + 1],
    started: bool,
    /// Upper triangle of [H y]ᵀ Σ⁻¹ [H y], row-major (p+1)×(p+1).
    wtw: Vec<f64>,
    /// Upper triangle of [H y]ᵀ [H y] (unweighted).
    utu: Vec<f64>,
    n: u64,
    log_det: f64,
}

impl GlsAccumulator {
    pub fn new(p: usize, noise: IncrementNoise) -> Self {
        assert!(p <= MAX_P, "at most {MAX_P} regressors");
        let m = p + 1;
        GlsAccumulator {
            p,
            noise,
            l_prev: 0.0,
            z_prev: [0.0; MAX_P + 1],
            started: false,
            wtw: vec![0.0; m * m],
            utu: vec![0.0; m * m],
            n: 0,
            log_det: 0.0,
        }
    }

    pub fn len(&self) -> u64 {
        self.n
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    pub fn regressors(&self) -> usize {
        self.p
    }

    /// Break the tridiagonal chain (a dropped sample or a new segment): the next row starts a
    /// fresh factorization, as if the segments were independent.
    pub fn restart_chain(&mut self) {
        self.started = false;
    }

    /// Add one increment: regressor row `h` (length p), observation `y` (rad), interval `dt_s`.
    #[inline]
    pub fn push(&mut self, h: &[f64], y: f64, dt_s: f64) {
        let p = self.p;
        debug_assert_eq!(h.len(), p);
        let q = self.noise.diff_var_rad2;
        let a = self.noise.arw_var_rad2_per_s * dt_s + 2.0 * q;
        let mut v = [0.0; MAX_P + 1];
        v[..p].copy_from_slice(h);
        v[p] = y;
        let m1 = p + 1;
        // Unweighted products.
        for i in 0..m1 {
            let vi = v[i];
            let row = &mut self.utu[i * m1..(i + 1) * m1];
            for j in i..m1 {
                row[j] += vi * v[j];
            }
        }
        // Whitening.
        let (l, m) = if self.started {
            let m = -q / self.l_prev;
            ((a - m * m).sqrt(), m)
        } else {
            (a.sqrt(), 0.0)
        };
        let inv_l = 1.0 / l;
        let mut z = [0.0; MAX_P + 1];
        for i in 0..m1 {
            z[i] = (v[i] - m * self.z_prev[i]) * inv_l;
        }
        for i in 0..m1 {
            let zi = z[i];
            let row = &mut self.wtw[i * m1..(i + 1) * m1];
            for j in i..m1 {
                row[j] += zi * z[j];
            }
        }
        self.z_prev[..m1].copy_from_slice(&z[..m1]);
        self.l_prev = l;
        self.started = true;
        self.log_det += 2.0 * l.ln();
        self.n += 1;
    }

    fn full(upper: &[f64], m1: usize) -> DMatrix<f64> {
        DMatrix::from_fn(m1, m1, |i, j| {
            if i <= j {
                upper[i * m1 + j]
            } else {
                upper[j * m1 + i]
            }
        })
    }

    /// The weighted normal matrix `Hᵀ Σ⁻¹ H` and vector `Hᵀ Σ⁻¹ y`, and `yᵀ Σ⁻¹ y`.
    pub fn weighted(&self) -> (DMatrix<f64>, DVector<f64>, f64) {
        split(Self::full(&self.wtw, self.p + 1), self.p)
    }

    /// The unweighted `Hᵀ H`, `Hᵀ y`, `yᵀ y`.
    pub fn unweighted(&self) -> (DMatrix<f64>, DVector<f64>, f64) {
        split(Self::full(&self.utu, self.p + 1), self.p)
    }

    /// Log-determinant of the noise covariance of the pushed rows.
    pub fn log_det(&self) -> f64 {
        self.log_det
    }

    pub fn noise(&self) -> IncrementNoise {
        self.noise
    }
}

fn split(full: DMatrix<f64>, p: usize) -> (DMatrix<f64>, DVector<f64>, f64) {
    let n = full.view((0, 0), (p, p)).into_owned();
    let b = full.view((0, p), (p, 1)).column(0).into_owned();
    (n, b, full[(p, p)])
}

/// Solve `N x = b` for a symmetric positive definite `N`, with Jacobi scaling for conditioning.
/// Returns the solution and `N⁻¹` (the covariance when N is a weighted normal matrix), or
/// `None` when N is singular (a regressor the data cannot tell apart from the others).
pub fn solve_normal(n: &DMatrix<f64>, b: &DVector<f64>) -> Option<(DVector<f64>, DMatrix<f64>)> {
    let p = n.nrows();
    let d: Vec<f64> = (0..p)
        .map(|i| {
            let v = n[(i, i)];
            if v > 0.0 {
                1.0 / v.sqrt()
            } else {
                0.0
            }
        })
        .collect();
    if d.iter().any(|&x| x == 0.0 || !x.is_finite()) {
        return None;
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
            let mut acc = GlsAccumulator::new(2, noise);
            for i in 0..n {
                acc.push(&h[i], y[i], dt[i]);
            }
            let (nm, b, _) = acc.weighted();
            let (x, _) = solve_normal(&nm, &b).unwrap();
            let xd = dense_gls(&h, &y, &dt, noise);
            assert!((x - &xd).norm() < 1e-9 * xd.norm(), "{noise:?}");
        }
    }

    #[test]
    fn collinear_regressors_are_reported_singular() {
        let mut acc = GlsAccumulator::new(
            2,
            IncrementNoise {
                arw_var_rad2_per_s: 1.0,
                diff_var_rad2: 0.0,
            },
        );
        for i in 0..10 {
            let x = i as f64;
            acc.push(&[x, 2.0 * x], x, 1.0);
        }
        let (nm, b, _) = acc.weighted();
        assert!(solve_normal(&nm, &b).is_none());
    }
}
