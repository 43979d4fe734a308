//! The solvers against the physics: a known azimuth goes into the simulator, the azimuth that
//! comes out is compared with it. Reproduces the paper's claims (eq. 11, Fig. 2).

use northbench::model::{
    arw_rad_per_sqrt_s, wrap_deg_pm180, EncoderError, ARCSEC_PER_RAD, EARTH_RATE_RAD_PER_S,
    RAD_PER_ARCSEC,
};
use northbench::simulate::{Direction, Scenario};
use northbench::solve::{solve, Method, SessionInput, Solution, SolveOptions};
use proptest::prelude::*;

fn scenario(azimuth_deg: f64, duration_s: f64) -> Scenario {
    let mut s = Scenario::default();
    s.site.azimuth_deg = azimuth_deg;
    s.sampling.duration_s = duration_s;
    s
}

fn run(sc: &Scenario, opts: &SolveOptions) -> Solution {
    let input = SessionInput {
        name: "sim".into(),
        meta: sc.session_meta(),
        source: sc.clone(),
    };
    solve(&[input], opts).expect("solve")
}

fn error_arcsec(sol: &Solution, truth_deg: f64) -> f64 {
    wrap_deg_pm180(sol.azimuth_deg - truth_deg) * 3600.0
}

fn paper() -> SolveOptions {
    SolveOptions {
        method: Method::Paper,
        ..SolveOptions::default()
    }
}

/// Noise-free 10-min data, Q = 0.466″: the GLS stays within 0.3″ of the truth at every
/// azimuth; the paper's plain LS has the end-of-record quantization error of several arcsec.
#[test]
fn gls_reaches_the_quantization_floor_at_every_azimuth() {
    let mut worst_paper: f64 = 0.0;
    for i in 0..24 {
        let az = i as f64 * 15.0 + 7.0;
        let mut sc = scenario(az, 600.0);
        sc.site.latitude_deg = 30.0;
        sc.sampling.seed = 100 + i;
        let gls = run(&sc, &SolveOptions::default());
        let e = error_arcsec(&gls, az);
        assert!(e.abs() <= 0.3, "azimuth {az}°: GLS error {e:.3}″");
        assert!((gls.earth_amplitude_ratio - 1.0).abs() < 1e-3);
        let p = error_arcsec(&run(&sc, &paper()), az);
        worst_paper = worst_paper.max(p.abs());
    }
    assert!(
        worst_paper > 2.0 && worst_paper < 30.0,
        "paper method worst error {worst_paper:.2}″ (expected the 2–19″ quantization term)"
    );
}

/// The paper's eq. (11): a first-harmonic encoder error A·sin(α + ϕ) gives an azimuth error
/// arcsin(C sin(φ − ϕ)/B) with C/B = A sinθ Ω / (ω_ie cosL cosθ). At L = θ = 30°, Ω = 10°/s and
/// A = 1″ that peaks at ≈ 0.44° (the paper prints 0.44″, a unit typo), varying as a sine.
#[test]
fn one_arcsec_first_harmonic_gives_0_44_deg_with_the_paper_method() {
    let (lat, theta, rate) = (30f64.to_radians(), 30f64.to_radians(), 10f64.to_radians());
    let amp = 1.0 * RAD_PER_ARCSEC;
    let c_over_b = amp * theta.sin() * rate / (EARTH_RATE_RAD_PER_S * lat.cos() * theta.cos());
    let peak_deg = c_over_b.asin().to_degrees();

    let mut errs = Vec::new();
    for i in 0..12 {
        let az = i as f64 * 30.0;
        let mut sc = scenario(az, 360.0); // 10 whole revolutions
        sc.site.latitude_deg = 30.0;
        sc.encoder.error = EncoderError::first_harmonic(1.0, 0.0);
        let p = run(&sc, &paper());
        errs.push((az, error_arcsec(&p, az) / 3600.0));
    }
    // Fit e(φ) = a sin φ + b cos φ + c and compare the amplitude and shape.
    let (mut ss, mut cc, mut es, mut ec, mut em) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for &(az, e) in &errs {
        let (s, c) = az.to_radians().sin_cos();
        ss += s * s;
        cc += c * c;
        es += e * s;
        ec += e * c;
        em += e;
    }
    let (a, b, m) = (es / ss, ec / cc, em / errs.len() as f64);
    let fitted_peak = a.hypot(b);
    assert!(
        (fitted_peak - 0.44).abs() < 0.01,
        "simulated peak {fitted_peak:.4}°/″ (≈ 0.44)"
    );
    assert!(
        (fitted_peak - peak_deg).abs() < 0.03 * peak_deg,
        "simulated peak {fitted_peak:.4}° vs eq. 11 {peak_deg:.4}°"
    );
    for &(az, e) in &errs {
        let (s, c) = az.to_radians().sin_cos();
        let model = a * s + b * c + m;
        assert!(
            (e - model).abs() < 0.02 * peak_deg,
            "not sinusoidal at {az}°: {e} vs {model}"
        );
    }
    // The error is ∝ sin(φ − ϕ) with ϕ = 0 here: largest at 90° and 270°, zero at 0°, 180°.
    assert!(errs[3].1.abs() > 0.95 * peak_deg && errs[9].1.abs() > 0.95 * peak_deg);
    assert!(errs[0].1.abs() < 0.05 * peak_deg && errs[6].1.abs() < 0.05 * peak_deg);
}

/// The paper's calibrated turntable (eq. 12) at its site: the paper method, uncompensated, is
/// ≈ 0.49° off (docs/physics.md; the paper's Table 1 shows 0.55° with its own θ and L).
#[test]
fn eq12_uncompensated_is_half_a_degree_off() {
    let mut sc = scenario(226.540, 600.0);
    sc.encoder.error = EncoderError::paper_eq12();
    let e = error_arcsec(&run(&sc, &paper()), 226.540) / 3600.0;
    assert!(
        e.abs() > 0.45 && e.abs() < 0.53,
        "uncompensated error {e:.3}°"
    );
}

/// Counter-clockwise runs solve to the same azimuth.
#[test]
fn ccw_runs_and_whole_revolution_trimming() {
    let mut sc = scenario(123.4, 200.0);
    sc.turntable.direction = Direction::Ccw;
    let sol = run(&sc, &SolveOptions::default());
    // 200 s of noise-free data: the quantization floor is about an arcsecond.
    let e = error_arcsec(&sol, 123.4);
    assert!(
        e.abs() < 3.0 && e.abs() < 3.0 * sol.azimuth_sigma_arcsec,
        "{e}″"
    );
    assert_eq!(sol.sessions[0].direction, "ccw");
    let trimmed = run(
        &sc,
        &SolveOptions {
            whole_revolutions: Some(true),
            ..SolveOptions::default()
        },
    );
    assert!((trimmed.sessions[0].revolutions - 5.0).abs() < 0.01);
    assert!(trimmed.samples < sol.samples);
    assert!(error_arcsec(&trimmed, 123.4).abs() < 3.0);
}

/// Gyro bias and scale-factor error are absorbed by the bias regressor; the bias is reported.
#[test]
fn bias_is_estimated_and_does_not_move_the_azimuth() {
    let mut sc = scenario(300.0, 360.0);
    sc.rlg.bias_deg_per_h = 0.5;
    let sol = run(&sc, &SolveOptions::default());
    assert!(error_arcsec(&sol, 300.0).abs() < 0.5);
    let b = sol.sessions[0].gyro_bias_deg_per_h.unwrap();
    assert!((b - 0.5).abs() < 1e-3, "bias {b}");
}

/// Monte Carlo with angle random walk dominating: the scatter is at the Cramér–Rao bound
/// √2·N / (ω_ie cosL cosθ √T) within 5 %, and the formal σ agrees with the scatter (0.9–1.1).
#[test]
fn arw_monte_carlo_meets_the_cramer_rao_bound() {
    let arw_deg_sqrt_h = 0.01;
    let duration = 180.0; // 5 revolutions at 10°/s
    let runs = 1200;
    let mut errs = Vec::with_capacity(runs);
    let mut formal = Vec::with_capacity(runs);
    for seed in 0..runs as u64 {
        let mut sc = scenario(45.0, duration);
        sc.site.latitude_deg = 30.0;
        sc.sampling.period_s = 0.01;
        sc.sampling.seed = seed;
        sc.rlg.angle_random_walk_deg_per_sqrt_h = arw_deg_sqrt_h;
        let sol = run(&sc, &SolveOptions::default());
        errs.push(error_arcsec(&sol, 45.0));
        formal.push(sol.azimuth_sigma_arcsec);
    }
    let mean = errs.iter().sum::<f64>() / runs as f64;
    let sd = (errs.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (runs as f64 - 1.0)).sqrt();
    let amp = EARTH_RATE_RAD_PER_S * 30f64.to_radians().cos() * 30f64.to_radians().cos();
    let crb =
        2f64.sqrt() * arw_rad_per_sqrt_s(arw_deg_sqrt_h) / (amp * duration.sqrt()) * ARCSEC_PER_RAD;
    let ratio = sd / crb;
    assert!(
        (ratio - 1.0).abs() < 0.05,
        "MC σ {sd:.1}″ vs CRB {crb:.1}″ (ratio {ratio:.3})"
    );
    let formal_mean = formal.iter().sum::<f64>() / runs as f64;
    let fr = formal_mean / sd;
    assert!(
        (0.9..=1.1).contains(&fr),
        "formal σ {formal_mean:.1}″ / MC σ {sd:.1}″ = {fr:.3}"
    );
    assert!(
        mean.abs() < 4.0 * sd / (runs as f64).sqrt(),
        "biased: mean {mean:.1}″"
    );
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]
    /// Any azimuth, latitude and axis elevation: the GLS finds the azimuth from two noise-free
    /// revolutions, reports it in [0, 360), and the amplitude check passes.
    #[test]
    fn gls_finds_any_azimuth(
        az in 0.0f64..360.0,
        lat in -60.0f64..60.0,
        theta in 15.0f64..60.0,
        seed in 0u64..1000,
    ) {
        let mut sc = scenario(az, 72.0);
        sc.site.latitude_deg = lat;
        sc.rlg.sensitive_axis_elevation_deg = theta;
        sc.sampling.seed = seed;
        let sol = run(&sc, &SolveOptions::default());
        // A pulses-per-sample near a fraction p/q (q ≤ 4) makes the quantization error slow and
        // signal-correlated; the solver warns about it (tested below), and it is no floor.
        let resonant = sol.warnings.iter().any(|w| w.contains("pulses per sample ("));
        prop_assume!(!resonant);
        prop_assert!((0.0..360.0).contains(&sol.azimuth_deg));
        let e = error_arcsec(&sol, az);
        // Two noise-free revolutions: the counter's deterministic sub-pulse pattern can leave
        // tens of arcsec at some θ (near p/q pulses per sample with a fast beat), more than the
        // formal σ says; the floors proper are asserted on 10-min runs above. This catches
        // conventions, quadrants and gross errors at any azimuth, latitude and elevation.
        prop_assert!(e.abs() < (3.0 * sol.azimuth_sigma_arcsec).max(40.0), "error {}″ (σ {}″)", e, sol.azimuth_sigma_arcsec);
        // Noise-free: σ comes from the noise estimated in the data (quantization patterns can pass
        // for a little random walk); it must still be sane.
        prop_assert!(sol.azimuth_sigma_arcsec < 3600.0);
        prop_assert!((sol.earth_amplitude_ratio - 1.0).abs() < 1e-2);
    }
}

/// At θ = 15° and 10°/s the table moves 19.99 pulses per sample: the solver says so.
#[test]
fn near_whole_pulses_per_sample_is_warned_about() {
    let mut sc = scenario(0.0, 72.0);
    sc.rlg.sensitive_axis_elevation_deg = 15.0;
    let sol = run(&sc, &SolveOptions::default());
    assert!(
        sol.warnings
            .iter()
            .any(|w| w.contains("pulses per sample (")),
        "{:?}",
        sol.warnings
    );
    sc.rlg.sensitive_axis_elevation_deg = 30.0;
    let sol = run(&sc, &SolveOptions::default());
    assert!(
        !sol.warnings
            .iter()
            .any(|w| w.contains("pulses per sample (")),
        "{:?}",
        sol.warnings
    );
}
