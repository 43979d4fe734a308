//! Criterion benchmarks of the core: simulate and solve 10 minutes at 1 kHz (600 k samples).
//! Run with `cargo bench --bench core`; figures go into the README.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use northbench::input::InputError;
use northbench::session::Sample;
use northbench::simulate::{Scenario, Simulator};
use northbench::solve::{solve, Method, SampleSource, SessionInput, SolveOptions};

fn ten_minutes() -> Scenario {
    let mut sc = Scenario::default();
    sc.sampling.duration_s = 600.0;
    sc.rlg.angle_random_walk_deg_per_sqrt_h = 0.003;
    sc
}

/// In-memory samples without [`SampleSource::as_slice`]: solved on one thread.
struct OneThread(Vec<Sample>);

impl SampleSource for OneThread {
    type Iter<'a> =
        std::iter::Map<std::slice::Iter<'a, Sample>, fn(&Sample) -> Result<Sample, InputError>>;
    fn pass(&self) -> Result<Self::Iter<'_>, InputError> {
        Ok(self.0.iter().map(|s| Ok(*s)))
    }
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
    // The same solve on one thread: a source that does not offer its samples as one slice
    // (as a session read from disk) is not split between threads.
    let inputs_one_thread = [SessionInput {
        name: "bench".into(),
        meta: inputs_known[0].meta.clone(),
        source: OneThread(inputs_known[0].source.clone()),
    }];
    g.bench_function("solve_gls_noise_from_session_one_thread", |b| {
        b.iter(|| {
            solve(black_box(&inputs_one_thread), &SolveOptions::default()).map(|s| s.azimuth_deg)
        })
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

/// A mock acceptance run: one 10-min run on the embedded simulator, recorded to disk, solved,
/// judged, with record and report. It records 17 whole revolutions (612 s of real time) after
/// the spin to the zero pulse; the target is ≥ 1000× (≤ 0.61 s).
fn bench_procedure(c: &mut Criterion) {
    use northbench::procedure::{profile::Profile, run_procedure, RunContext, SimAcquirer};
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("p.toml");
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/profiles/acceptance.toml"
    ))
    .expect("shipped profile")
    .replace("count = 4", "count = 1")
    .replace(
        "\"../calibrations/",
        concat!("\"", env!("CARGO_MANIFEST_DIR"), "/calibrations/"),
    );
    std::fs::write(&path, text).expect("write profile");
    let profile = Profile::read(&path).expect("profile");
    let ctx = RunContext {
        profile_path: path.clone(),
        non_interactive: true,
        ..RunContext::default()
    };
    let mut g = c.benchmark_group("procedure");
    g.sample_size(10);
    let mut i = 0;
    g.bench_function("acceptance_run_10_min_simulated", |b| {
        b.iter(|| {
            i += 1;
            let out = dir.path().join(format!("rec-{i}"));
            let mut acq = SimAcquirer {
                world: SimAcquirer::default_world(),
            };
            let rec = run_procedure(&profile, &mut acq, &ctx, &out).expect("the mock run records");
            assert!(rec.error.is_none(), "{:?}", rec.error);
            rec.outcome
        })
    });
    g.finish();
}

/// The whole Allan curve (57 τ, 10 to the decade, to T/3) and its fit of a 1-h, 1 kHz
/// residual (3.6 M samples): issue 14's "well under 1 s".
fn bench_allan(c: &mut Criterion) {
    use northbench::allan::{allan_curve, fit_terms, tau_grid, AngleSeries, NoiseType};
    let n = 3_600_000;
    let mut x = Vec::with_capacity(n + 1);
    let (mut a, mut state) = (0.0f64, 1u64);
    x.push(a);
    for _ in 0..n {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        a += ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 1e-8;
        x.push(a);
    }
    let series = [AngleSeries {
        tau0_s: 1e-3,
        angle_rad: x,
    }];
    let grid = tau_grid(n, 10);
    let mut g = c.benchmark_group("allan");
    g.sample_size(10);
    g.bench_function("curve_and_fit_1h_1khz", |b| {
        b.iter(|| {
            let pts = allan_curve(black_box(&series), &grid, |_| NoiseType::WhiteRate);
            black_box(fit_terms(&pts))
        })
    });
    g.finish();
}

/// Issue 13's Fig. 2 sweep: 360 true azimuths (every 1°), a 10-min noise-free session each at
/// 1 kHz with a 1″ first harmonic, simulated and solved by the paper method on every core
/// (goal ≤ 10 s on two cores). A sample is one whole sweep.
fn bench_fig2_sweep(c: &mut Criterion) {
    use northbench::reproduce::fig2_errors;
    let runs: Vec<(f64, f64)> = (0..360).map(|az| (f64::from(az), 1.0)).collect();
    let mut g = c.benchmark_group("fig2");
    g.sample_size(10);
    g.measurement_time(std::time::Duration::from_secs(60));
    g.bench_function("sweep_360_azimuths_10_min", |b| {
        b.iter(|| black_box(fig2_errors(black_box(&runs), 600.0).expect("the sweep solves")))
    });
    g.finish();
}

criterion_group!(
    benches,
    bench,
    bench_procedure,
    bench_allan,
    bench_fig2_sweep
);
criterion_main!(benches);
