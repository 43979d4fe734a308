//! The Allan deviation as an SVG log-log chart: the curve with its 68.3 % band, and each
//! fitted term as the straight line of its slope (−1 Q, −½ N, 0 B, +½ K, +1 R), its value in
//! the legend.

use super::{deg_per_h, AllanReport};
use crate::model::RAD_PER_ARCSEC;
use crate::plot::{log_log_chart_svg, Band, Series};

impl AllanReport {
    /// The chart, titled `title`.
    pub fn to_svg(&self, title: &str) -> Result<String, String> {
        let band = Band {
            name: "68 % interval".into(),
            points: (0..self.tau_s.len())
                .map(|i| {
                    (
                        self.tau_s[i],
                        self.adev_low_deg_per_h[i],
                        self.adev_high_deg_per_h[i],
                    )
                })
                .collect(),
        };
        let curve: Vec<(f64, f64)> = self
            .tau_s
            .iter()
            .copied()
            .zip(self.adev_deg_per_h.iter().copied())
            .collect();
        let mut series = vec![Series::markers("σ(τ), overlapping", curve)];
        if let Some(fit) = &self.fit {
            let t = &fit.terms;
            let line = |f: &dyn Fn(f64) -> f64| -> Vec<(f64, f64)> {
                self.tau_s.iter().map(|&tau| (tau, f(tau))).collect()
            };
            let pm = |v: f64, s: Option<f64>, digits: usize| match s {
                Some(s) => format!("{v:.digits$} ± {s:.digits$}"),
                None => format!("{v:.digits$}"),
            };
            if let Some(q) = t.quantization_arcsec {
                series.push(Series::line(
                    format!("Q = {}″ (slope −1)", pm(q, t.quantization_sigma_arcsec, 4)),
                    line(&|tau| deg_per_h(3f64.sqrt() * q * RAD_PER_ARCSEC / tau)),
                ));
            }
            if let Some(n) = t.arw_deg_per_sqrt_h {
                series.push(Series::line(
                    format!(
                        "N = {} °/√h (slope −½)",
                        pm(n, t.arw_sigma_deg_per_sqrt_h, 6)
                    ),
                    line(&|tau| n * 60.0 / tau.sqrt()),
                ));
            }
            if let Some(b) = t.bias_instability_deg_per_h {
                series.push(Series::line(
                    format!(
                        "B = {} °/h (0.664·B, slope 0)",
                        pm(b, t.bias_instability_sigma_deg_per_h, 5)
                    ),
                    line(&|_| 0.664 * b),
                ));
            }
            if let Some(k) = t.rate_random_walk_deg_per_h_per_sqrt_h {
                series.push(Series::line(
                    format!(
                        "K = {} °/h/√h (slope +½)",
                        pm(k, t.rate_random_walk_sigma_deg_per_h_per_sqrt_h, 5)
                    ),
                    line(&|tau| k * (tau / 3600.0 / 3.0).sqrt()),
                ));
            }
            if let Some(r) = t.rate_ramp_deg_per_h2 {
                series.push(Series::line(
                    format!(
                        "R = {} °/h² (slope +1)",
                        pm(r, t.rate_ramp_sigma_deg_per_h2, 5)
                    ),
                    line(&|tau| r * tau / 3600.0 / 2f64.sqrt()),
                ));
            }
        }
        log_log_chart_svg(title, "τ (s)", "σ(τ) (°/h)", &[band], &series)
    }
}
