//! Profiling aid: solve a simulated 10-min session held in memory, ARW stated in the session
//! (the single-pass GLS path), `N` times. `cargo run --release --example solve_known_noise [N]`

use northbench::session::Sample;
use northbench::simulate::{Scenario, Simulator};
use northbench::solve::{solve, SessionInput, SolveOptions};

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    let mut sc = Scenario::default();
    sc.rlg.angle_random_walk_deg_per_sqrt_h = 0.003;
    sc.rlg.declare_arw_in_session = true;
    let samples: Vec<Sample> = Simulator::new(&sc).map(|s| s.sample()).collect();
    let input = [SessionInput {
        name: "mem".into(),
        meta: sc.session_meta(),
        source: samples,
    }];
    let t0 = std::time::Instant::now();
    let mut az = 0.0;
    for _ in 0..n {
        az = solve(&input, &SolveOptions::default())
            .map(|s| s.azimuth_deg)
            .unwrap_or(f64::NAN);
    }
    println!(
        "azimuth {az:.5}°, {:.2} ms per solve",
        t0.elapsed().as_secs_f64() * 1e3 / n as f64
    );
}
