//! How a run's recording is reported while it goes on: a progress bar on a terminal, log
//! lines otherwise, both with the live azimuth estimate.

use super::RunPlan;
use crate::session::SessionMeta;

/// How a run's recording is reported, the same on every acquirer: on a terminal a progress
/// bar with the phase, the ETA and the live azimuth estimate ± σ (formal, arcsec) converging
/// as data arrives; otherwise a plain log line at every tenth of the run, with the estimate.
/// The run's [console](super::ConsoleLink), if any, is told the same at every update.
pub struct RunProgress {
    bar: indicatif::ProgressBar,
    live: crate::solve::LiveEstimate,
    run: usize,
    /// The run as the console is told it.
    console: super::ConsoleLink,
    live_report: super::RunLive,
    total: u64,
    n: u64,
    next_log: u64,
}

impl RunProgress {
    /// For run `plan` of `total_samples` samples described by `meta` (the session's metadata,
    /// which the live estimate uses like the final solve).
    pub fn new(plan: &RunPlan, meta: &SessionMeta, total_samples: u64) -> Self {
        let total = total_samples.max(1);
        RunProgress {
            bar: progress_bar(
                total,
                &format!("run {} ({})", plan.index + 1, plan.direction.as_str()),
            ),
            live: crate::solve::LiveEstimate::new(meta, plan.calibration.clone()),
            run: plan.index + 1,
            console: plan.console.clone(),
            live_report: super::RunLive {
                run_index: plan.index,
                direction: plan.direction,
                base_angle_deg: plan.base_angle_deg,
                samples: 0,
                expected_samples: total,
                estimate: None,
            },
            total,
            n: 0,
            next_log: (total / 10).max(1),
        }
    }

    /// One recorded sample (as written to the session).
    pub fn push(&mut self, s: &crate::session::Sample) {
        self.live.push(s);
        self.n += 1;
    }

    /// Samples pushed so far.
    pub fn samples(&self) -> u64 {
        self.n
    }

    /// Show where the run stands (call every block, e.g. once per second of data).
    pub fn update(&mut self) {
        self.bar.set_position(self.n.min(self.total));
        let estimate = self.live.estimate();
        if let Some((az, sigma)) = estimate {
            self.bar
                .set_message(format!("run {} azimuth {az:.4}° ± {sigma:.0}″", self.run));
        }
        self.live_report.samples = self.n;
        self.live_report.estimate = estimate;
        self.console.progress(&self.live_report);
        if self.bar.is_hidden() && self.n >= self.next_log {
            while self.next_log <= self.n {
                self.next_log += (self.total / 10).max(1);
            }
            tracing::info!(
                "run {}: {:.0} % recorded{}",
                self.run,
                (100.0 * self.n as f64 / self.total as f64).min(100.0),
                estimate
                    .map(|(a, s)| format!(", azimuth so far {a:.4}° ± {s:.0}″"))
                    .unwrap_or_default()
            );
        }
    }

    /// The estimate so far: azimuth (deg) and formal σ (arcsec).
    pub fn estimate(&self) -> Option<(f64, f64)> {
        self.live.estimate()
    }

    /// Clear the bar.
    pub fn finish(self) {
        self.bar.finish_and_clear();
    }
}

/// A progress bar on a terminal; nothing (plain log lines only) otherwise.
pub fn progress_bar(total: u64, phase: &str) -> indicatif::ProgressBar {
    use std::io::IsTerminal;
    if !std::io::stderr().is_terminal() {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(total);
    if let Ok(style) =
        indicatif::ProgressStyle::with_template("{msg:24} [{bar:40}] {percent:>3}% ETA {eta}")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_message(phase.to_string());
    bar
}
