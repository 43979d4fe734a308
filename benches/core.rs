//! Criterion benchmarks of the core: simulate and solve 10 minutes at 1 kHz (600 k samples).
//! Run with `cargo bench --bench core`; figures go into the README.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use northbench::session::Sample;
use northbench::simulate::{Scenario, Simulator};
use northbench::solve::{solve, Method, SessionInput, SolveOptions};

fn ten_minutes() -> Scenario {
    let mut sc = Scenario::default();
    sc.sampling.duration_s = 600.0;
    sc.rlg.angle_random_walk_deg_per_sqrt_h = 0.003;
    sc
}

fn bench(c: &mut Criterion) {
    let sc = ten_minutes();
    let mut g = c.benchmark_group("600k_samples");
    g.sample_size(20);
    g.bench_function("simulate", |b| {
        b.iter(|| {
            let v: Vec<Sample> = Simulator::new(black_box(&sc)).map(|s| s.sample()).collect();
            black_box(v.len())
        })
    });
    let samples: Vec<Sample> = Simulator::new(&sc).map(|s| s.sample()).collect();
    let mut meta_known = sc.session_meta();
    meta_known.rlg.angle_random_walk_deg_per_sqrt_h = Some(0.003);
    let inputs_known = [SessionInput {
        name: "bench".into(),
        meta: meta_known,
        source: samples.clone(),
    }];
    let inputs_est = [SessionInput {
        name: "bench".into(),
        meta: sc.session_meta(),
        source: samples,
    }];
    g.bench_function("solve_gls_noise_from_session", |b| {
        b.iter(|| solve(black_box(&inputs_known), &SolveOptions::default()).map(|s| s.azimuth_deg))
    });
    g.bench_function("solve_gls_noise_estimated", |b| {
        b.iter(|| solve(black_box(&inputs_est), &SolveOptions::default()).map(|s| s.azimuth_deg))
    });
    let paper = SolveOptions {
        method: Method::Paper,
        ..SolveOptions::default()
    };
    g.bench_function("solve_paper", |b| {
        b.iter(|| solve(black_box(&inputs_est), &paper).map(|s| s.azimuth_deg))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
