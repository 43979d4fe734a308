//! χ² quantiles, for the confidence interval of a variance estimated with ν degrees of
//! freedom (ν may be fractional, as an Allan variance's equivalent degrees of freedom are).

/// ln Γ(x) for x > 0 (Lanczos, g = 7, 9 terms: ~1e-15 relative).
fn ln_gamma(x: f64) -> f64 {
    const G: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let t = x + 7.5;
    let a = G[1..]
        .iter()
        .enumerate()
        .fold(G[0], |a, (i, g)| a + g / (x + 1.0 + i as f64));
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// The regularized lower incomplete gamma function P(a, x), a > 0, x ≥ 0 (series below
/// a + 1, continued fraction above).
fn gamma_p(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    let log_front = -x + a * x.ln() - ln_gamma(a);
    if x < a + 1.0 {
        let (mut sum, mut term, mut n) = (1.0 / a, 1.0 / a, a);
        for _ in 0..1000 {
            n += 1.0;
            term *= x / n;
            sum += term;
            if term.abs() < sum.abs() * 1e-16 {
                break;
            }
        }
        (sum.ln() + log_front).exp()
    } else {
        // Lentz's continued fraction for Q(a, x).
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..1000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let delta = d * c;
            h *= delta;
            if (delta - 1.0).abs() < 1e-16 {
                break;
            }
        }
        1.0 - (log_front.exp() * h)
    }
}

/// The χ² cumulative distribution with `nu` degrees of freedom at `x`.
pub(crate) fn chi2_cdf(x: f64, nu: f64) -> f64 {
    gamma_p(0.5 * nu, 0.5 * x)
}

/// The standard normal's `p` quantile (Acklam's rational approximation, ~1e-9 relative).
fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.02425 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.02425 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

/// Above this many degrees of freedom the quantile is the Wilson–Hilferty approximation
/// (relative error below 1e-5 there), where the series would need ~8√(ν/2) terms.
const WILSON_HILFERTY_ABOVE: f64 = 2000.0;

/// The `p` quantile (0 < p < 1) of the χ² distribution with `nu` > 0 degrees of freedom:
/// bisection on the CDF in log x up to [`WILSON_HILFERTY_ABOVE`] (~1e-12 relative), the
/// Wilson–Hilferty cube above it.
pub(crate) fn chi2_quantile(p: f64, nu: f64) -> f64 {
    debug_assert!(p > 0.0 && p < 1.0 && nu > 0.0);
    if nu > WILSON_HILFERTY_ABOVE {
        let k = 2.0 / (9.0 * nu);
        return nu * (1.0 - k + normal_quantile(p) * k.sqrt()).powi(3);
    }
    let (mut lo, mut hi) = (nu.max(1e-3), nu.max(1e-3));
    while chi2_cdf(lo, nu) > p && lo > 1e-300 {
        lo *= 0.5;
    }
    while chi2_cdf(hi, nu) < p && hi < 1e300 {
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = (lo * hi).sqrt();
        if chi2_cdf(mid, nu) < p {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi / lo - 1.0 < 1e-13 {
            break;
        }
    }
    (lo * hi).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Table values (e.g. NIST/SEMATECH e-Handbook, the χ² critical values), and two cases
    /// with closed forms: ν = 2 (x = −2 ln(1 − p)) and ν = 1 (the normal's square).
    #[test]
    fn quantiles_match_tables_and_closed_forms() {
        let table = [
            (0.95, 1.0, 3.841),
            (0.05, 1.0, 0.00393),
            (0.95, 10.0, 18.307),
            (0.05, 10.0, 3.940),
            (0.975, 30.0, 46.979),
            (0.025, 30.0, 16.791),
            (0.99, 100.0, 135.807),
        ];
        for (p, nu, want) in table {
            let got = chi2_quantile(p, nu);
            assert!(
                (got / want - 1.0).abs() < 1e-3,
                "p {p} ν {nu}: {got} vs {want}"
            );
        }
        for p in [0.1585, 0.5, 0.8415] {
            let got = chi2_quantile(p, 2.0);
            let want = -2.0 * (1.0 - p).ln();
            assert!((got / want - 1.0).abs() < 1e-10, "{got} {want}");
        }
        // P(Z² ≤ 1) = 0.682689…: the 1σ band.
        assert!((chi2_cdf(1.0, 1.0) - 0.682_689_492_137_086).abs() < 1e-12);
        // The two regimes meet: the exact quantile just below the switch, Wilson–Hilferty
        // just above, within 1e-5; and the normal quantile at its table values.
        for p in [0.1587, 0.8413] {
            let a = chi2_quantile(p, WILSON_HILFERTY_ABOVE);
            let b = chi2_quantile(p, WILSON_HILFERTY_ABOVE * (1.0 + 1e-9));
            assert!((a / b - 1.0).abs() < 1e-5, "{a} {b}");
        }
        assert!((normal_quantile(0.975) - 1.959_963_985).abs() < 1e-8);
        assert!((normal_quantile(0.001) + 3.090_232_306).abs() < 1e-8);
        // Fractional ν lies between its neighbours.
        let (a, b, c) = (
            chi2_quantile(0.8, 3.0),
            chi2_quantile(0.8, 3.5),
            chi2_quantile(0.8, 4.0),
        );
        assert!(a < b && b < c);
        assert!((ln_gamma(5.0) - 24f64.ln()).abs() < 1e-13);
        assert!((ln_gamma(0.5) - std::f64::consts::PI.sqrt().ln()).abs() < 1e-13);
    }
}
