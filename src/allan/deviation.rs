//! The overlapping Allan deviation of a rate, from its cumulative angle (IEEE Std 952,
//! Annex C; the estimator with full overlap), with the equivalent degrees of freedom and the
//! 68.3 % confidence interval of every point.
//!
//! With `x_k` the angle (rad) at `k·τ0`, k = 0..n, and `τ = m·τ0`:
//! `σ²(τ) = Σ_k (x_{k+2m} − 2x_{k+m} + x_k)² / (2τ²(n + 1 − 2m))`, k = 0..=n − 2m: O(n) per
//! τ. Several series (sessions) of one gyro pool their terms at each τ.

use super::chi2::chi2_quantile;
use crate::cores::joined;

/// A gyro's residual angle on a uniform grid: `angle_rad[k]` at `k·tau0_s` (the rate it
/// integrates is the residual rate, rad/s).
#[derive(Debug, Clone, PartialEq)]
pub struct AngleSeries {
    /// Sample period τ0, s.
    pub tau0_s: f64,
    /// Cumulative residual angle, rad, starting at 0.
    pub angle_rad: Vec<f64>,
}

impl AngleSeries {
    /// Rate samples it holds (one fewer than angles).
    pub fn rate_samples(&self) -> usize {
        self.angle_rad.len().saturating_sub(1)
    }
}

/// The noise type a point's degrees of freedom are computed for (the power-law types of
/// the rate: the IEEE 952 terms they come from in brackets).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoiseType {
    /// White angle noise (quantization).
    WhitePhase,
    /// White rate noise (angle random walk).
    WhiteRate,
    /// Flicker rate noise (bias instability).
    FlickerRate,
    /// Random-walk rate noise (rate random walk, and rate ramp).
    RandomWalkRate,
}

impl NoiseType {
    /// Equivalent degrees of freedom of the overlapping Allan variance at `m` from `n_phase`
    /// angle points (the simple approximations of Howe, Allan and Barnes (1981), NIST SP 1065
    /// Table 5; flicker rate at m = 1 as 2(n−2)²/(2.3n−4.9), the form that grows with n as
    /// the others do).
    pub fn edf(self, n_phase: usize, m: usize) -> f64 {
        let n = n_phase as f64;
        let m = m as f64;
        let v = match self {
            NoiseType::WhitePhase => (n + 1.0) * (n - 2.0 * m) / (2.0 * (n - m)),
            NoiseType::WhiteRate => {
                (3.0 * (n - 1.0) / (2.0 * m) - 2.0 * (n - 2.0) / n) * 4.0 * m * m
                    / (4.0 * m * m + 5.0)
            }
            NoiseType::FlickerRate if m == 1.0 => 2.0 * (n - 2.0).powi(2) / (2.3 * n - 4.9),
            NoiseType::FlickerRate => 5.0 * n * n / (4.0 * m * (n + 3.0 * m)),
            NoiseType::RandomWalkRate => {
                (n - 2.0) / m * ((n - 1.0).powi(2) - 3.0 * m * (n - 1.0) + 4.0 * m * m)
                    / (n - 3.0).powi(2)
            }
        };
        // A variance from two or three terms still has at least one degree of freedom.
        v.max(1.0)
    }
}

/// One point of the curve.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct AllanPoint {
    /// τ, s.
    pub tau_s: f64,
    /// τ in sample periods.
    pub m: usize,
    /// Allan variance σ²(τ), (rad/s)².
    pub avar: f64,
    /// Second differences summed (over all series).
    pub terms: u64,
    /// Equivalent degrees of freedom (summed over the series).
    pub edf: f64,
    /// The noise type `edf` was computed for.
    pub noise_type: NoiseType,
}

impl AllanPoint {
    /// σ(τ), rad/s.
    pub fn adev(&self) -> f64 {
        self.avar.sqrt()
    }

    /// The 68.3 % (1σ-equivalent) interval of σ(τ), rad/s: `σ²·ν/χ²_ν(0.8413)` to
    /// `σ²·ν/χ²_ν(0.1587)`, square-rooted.
    pub fn adev_interval(&self) -> (f64, f64) {
        let nu = self.edf;
        let lo = self.avar * nu / chi2_quantile(0.841_344_746, nu);
        let hi = self.avar * nu / chi2_quantile(0.158_655_254, nu);
        (lo.sqrt(), hi.sqrt())
    }
}

/// τ in sample periods, log-spaced `per_decade` to the decade from 1 to the longest with at
/// least `n/3` samples left over (τ ≤ T/3), each m once.
pub fn tau_grid(rate_samples: usize, per_decade: usize) -> Vec<usize> {
    let m_max = rate_samples / 3;
    let mut out: Vec<usize> = Vec::new();
    let mut i = 0usize;
    loop {
        let m = 10f64.powf(i as f64 / per_decade as f64).round() as usize;
        if m > m_max {
            break;
        }
        if out.last() != Some(&m) {
            out.push(m);
        }
        i += 1;
    }
    out
}

/// Σ (x_{k+2m} − 2x_{k+m} + x_k)² over k and the number of terms, for one series.
fn second_difference_sum(x: &[f64], m: usize) -> (f64, u64) {
    if x.len() <= 2 * m {
        return (0.0, 0);
    }
    let terms = x.len() - 2 * m;
    let (a, b, c) = (&x[..terms], &x[m..m + terms], &x[2 * m..]);
    // Four partial sums so the loop vectorizes (a sum in order would not).
    let mut acc = [0.0f64; 4];
    let (ca, cb, cc) = (a.chunks_exact(4), b.chunks_exact(4), c.chunks_exact(4));
    let (ra, rb, rc) = (ca.remainder(), cb.remainder(), cc.remainder());
    for ((a, b), c) in ca.zip(cb).zip(cc) {
        for (l, acc) in acc.iter_mut().enumerate() {
            let d = c[l] - 2.0 * b[l] + a[l];
            *acc += d * d;
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for ((a, b), c) in ra.iter().zip(rb).zip(rc) {
        let d = c - 2.0 * b + a;
        s += d * d;
    }
    (s, terms as u64)
}

/// Degrees of freedom of the pooled variance at `m` for `kind`: the sum over the series long
/// enough to give one term there (more than 2m angle points).
pub fn pooled_edf(series: &[AngleSeries], m: usize, kind: NoiseType) -> f64 {
    series
        .iter()
        .map(|s| s.angle_rad.len())
        .filter(|&n| n > 2 * m)
        .map(|n| kind.edf(n, m))
        .sum()
}

/// The overlapping Allan variance at each `m` of `grid`, pooled over `series` (which must
/// share one τ0), with degrees of freedom for `noise_type(m)`.
pub fn allan_curve(
    series: &[AngleSeries],
    grid: &[usize],
    noise_type: impl Fn(usize) -> NoiseType + Sync,
) -> Vec<AllanPoint> {
    let tau0 = series.first().map_or(1.0, |s| s.tau0_s);
    let one = |m: usize| -> Option<AllanPoint> {
        let (mut sum, mut terms) = (0.0, 0u64);
        let kind = noise_type(m);
        for s in series {
            let (ss, t) = second_difference_sum(&s.angle_rad, m);
            sum += ss;
            terms += t;
        }
        let edf = pooled_edf(series, m, kind);
        // m·τ0 to the nanosecond (13 × 0.001 is 0.013000000000000001 in binary).
        let tau = (m as f64 * tau0 * 1e9).round() / 1e9;
        (terms > 0).then(|| AllanPoint {
            tau_s: tau,
            m,
            avar: sum / (2.0 * tau * tau * terms as f64),
            terms,
            edf,
            noise_type: kind,
        })
    };
    // The points are independent: two threads take every other one (the long sums of the
    // short τ and the short sums of the long τ spread evenly).
    let mut out: Vec<Option<AllanPoint>> = vec![None; grid.len()];
    let (even, odd): (Vec<_>, Vec<_>) = out.iter_mut().enumerate().partition(|(i, _)| i % 2 == 0);
    std::thread::scope(|sc| {
        let h = sc.spawn(|| {
            for (i, slot) in odd {
                *slot = one(grid[i]);
            }
        });
        for (i, slot) in even {
            *slot = one(grid[i]);
        }
        joined(h);
    });
    out.into_iter().flatten().collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    fn white_rate(n: usize, sigma: f64, tau0: f64, seed: u64) -> AngleSeries {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut x = Vec::with_capacity(n + 1);
        let mut a = 0.0;
        x.push(a);
        for _ in 0..n {
            let y: f64 = StandardNormal.sample(&mut rng);
            a += sigma * y * tau0;
            x.push(a);
        }
        AngleSeries {
            tau0_s: tau0,
            angle_rad: x,
        }
    }

    /// The estimator against its definition, term by term, on a short series.
    #[test]
    fn the_sum_is_the_definition() {
        let s = white_rate(101, 1.0, 0.01, 1);
        for m in [1, 2, 7, 33] {
            let x = &s.angle_rad;
            let n = x.len() - 2 * m;
            let want: f64 = (0..n)
                .map(|k| (x[k + 2 * m] - 2.0 * x[k + m] + x[k]).powi(2))
                .sum::<f64>()
                / (2.0 * (m as f64 * 0.01).powi(2) * n as f64);
            let p = &allan_curve(std::slice::from_ref(&s), &[m], |_| NoiseType::WhiteRate)[0];
            assert!((p.avar / want - 1.0).abs() < 1e-12, "m {m}");
            assert_eq!(p.terms, n as u64);
        }
    }

    /// White rate noise of σ per sample: σ²(τ) = σ²τ0/τ, within the interval at the stated
    /// coverage: over 40 seeds and every τ, the truth falls inside the 68 % interval about as
    /// often as it should (60–76 % of the points).
    #[test]
    fn white_rate_noise_gives_its_slope_and_honest_intervals() {
        let (n, sigma, tau0) = (20_000, 2.0, 0.001);
        let grid = tau_grid(n, 10);
        assert_eq!(grid[0], 1);
        assert!(*grid.last().unwrap() <= n / 3);
        let (mut inside, mut all) = (0, 0);
        for seed in 0..40 {
            let s = white_rate(n, sigma, tau0, seed);
            for p in allan_curve(&[s], &grid, |_| NoiseType::WhiteRate) {
                let truth = (sigma * sigma * tau0 / p.tau_s).sqrt();
                let (lo, hi) = p.adev_interval();
                assert!(lo < p.adev() && p.adev() < hi);
                inside += (lo <= truth && truth <= hi) as u32;
                all += 1;
            }
        }
        let frac = inside as f64 / all as f64;
        assert!((0.60..=0.76).contains(&frac), "coverage {frac}");
    }

    #[test]
    fn the_grid_is_log_spaced_and_unique() {
        let g = tau_grid(3_600_000, 10);
        assert_eq!(&g[..4], &[1, 2, 3, 4]);
        assert!(g.windows(2).all(|w| w[0] < w[1]));
        assert!(*g.last().unwrap() <= 1_200_000 && *g.last().unwrap() > 900_000);
        assert!(tau_grid(2, 10).is_empty());
    }

    /// Pooled series: two halves give the variance of their pooled terms, and twice the
    /// degrees of freedom of one.
    #[test]
    fn sessions_pool_their_terms() {
        let a = white_rate(5000, 1.0, 0.01, 3);
        let b = white_rate(5000, 1.0, 0.01, 4);
        let pa = &allan_curve(std::slice::from_ref(&a), &[10], |_| NoiseType::WhiteRate)[0];
        let pb = &allan_curve(std::slice::from_ref(&b), &[10], |_| NoiseType::WhiteRate)[0];
        let p = &allan_curve(&[a, b], &[10], |_| NoiseType::WhiteRate)[0];
        assert_eq!(p.terms, pa.terms + pb.terms);
        let want = (pa.avar * pa.terms as f64 + pb.avar * pb.terms as f64) / p.terms as f64;
        assert!((p.avar / want - 1.0).abs() < 1e-12);
        assert!((p.edf - pa.edf - pb.edf).abs() < 1e-9);
    }
}
