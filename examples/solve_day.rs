//! Streams a simulated 24-hour session (86.4 M samples at 1 kHz) through the GLS solver and
//! prints the azimuth and the peak resident memory. The samples are regenerated on every pass,
//! never held: this measures the solver's own memory.
//!
//! `cargo run --release --example solve_day [HOURS]`

use northbench::simulate::Scenario;
use northbench::solve::{solve, SessionInput, SolveOptions};

fn peak_rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn main() {
    let hours: f64 = std::env::args()
        .nth(1)
        .and_then(|h| h.parse().ok())
        .unwrap_or(24.0);
    let mut sc = Scenario::default();
    sc.sampling.duration_s = hours * 3600.0;
    sc.rlg.angle_random_walk_deg_per_sqrt_h = 0.003;
    let input = SessionInput {
        name: format!("{hours} h simulated"),
        meta: sc.session_meta(),
        source: sc.clone(),
    };
    let t0 = std::time::Instant::now();
    match solve(&[input], &SolveOptions::default()) {
        Ok(sol) => println!(
            "{} samples: azimuth {:.5}° ± {:.2}″ (truth {:.3}°) in {:.1} s; peak RSS {:.1} MB",
            sol.samples,
            sol.azimuth_deg,
            sol.azimuth_sigma_arcsec,
            sc.site.azimuth_deg,
            t0.elapsed().as_secs_f64(),
            peak_rss_mb()
        ),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(2);
        }
    }
}
