//! The σ beside the azimuth is honest: Monte Carlo over seeds, the session not stating its ARW
//! (as a real device's session does not), against the scatter of the errors.

use northbench::model::{arw_rad_per_sqrt_s, wrap_deg_pm180, ARCSEC_PER_RAD, EARTH_RATE_RAD_PER_S};
use northbench::session::{Sample, SampleSource};
use northbench::simulate::Scenario;
use northbench::solve::{solve, SessionInput, SolveOptions};

struct Grid {
    arw_deg_per_sqrt_h: f64,
    duration_s: f64,
    period_s: f64,
    runs: u64,
    encoder_noise_arcsec: f64,
}

struct Outcome {
    scatter: f64,
    floor: f64,
    median_sigma: f64,
    rms_z: f64,
    median_arw: f64,
}

/// The RMS of the errors and of the errors in units of their σ.
fn scatter_and_rms_z(errs: &[f64], sigmas: &[f64]) -> (f64, f64) {
    let n = errs.len() as f64;
    let rms = |v: &mut dyn Iterator<Item = f64>| (v.map(|x| x * x).sum::<f64>() / n).sqrt();
    let z = &mut errs.iter().zip(sigmas).map(|(e, s)| e / s);
    (rms(&mut errs.iter().copied()), rms(z))
}

fn monte_carlo(g: &Grid) -> Outcome {
    let truth = 226.54;
    let (mut errs, mut sigmas, mut arws) = (Vec::new(), Vec::new(), Vec::new());
    for seed in 0..g.runs {
        let mut sc = Scenario::default();
        sc.sampling.duration_s = g.duration_s;
        sc.sampling.period_s = g.period_s;
        sc.sampling.seed = 1000 + seed;
        sc.rlg.angle_random_walk_deg_per_sqrt_h = g.arw_deg_per_sqrt_h;
        sc.encoder.noise_arcsec = g.encoder_noise_arcsec;
        let samples: Vec<Sample> = sc.pass().unwrap().map(|s| s.unwrap()).collect();
        let input = SessionInput {
            name: format!("seed {seed}"),
            meta: sc.session_meta(),
            source: samples,
        };
        assert!(input.meta.rlg.angle_random_walk_deg_per_sqrt_h.is_none());
        let sol = solve(&[input], &SolveOptions::default()).unwrap();
        errs.push(wrap_deg_pm180(sol.azimuth_deg - truth) * 3600.0);
        sigmas.push(sol.azimuth_sigma_arcsec);
        arws.push(sol.sessions[0].noise.arw_deg_per_sqrt_h);
        if std::env::var_os("HONEST_SIGMA_VERBOSE").is_some() {
            eprintln!(
                "  arw {:.6} σ {:.1} err {:.1}",
                sol.sessions[0].noise.arw_deg_per_sqrt_h,
                sol.azimuth_sigma_arcsec,
                errs.last().unwrap()
            );
        }
    }
    let (scatter, rms_z) = scatter_and_rms_z(&errs, &sigmas);
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let sc = Scenario::default();
    let amp = EARTH_RATE_RAD_PER_S
        * sc.site.latitude_deg.to_radians().cos()
        * sc.rlg.sensitive_axis_elevation_deg.to_radians().cos();
    let floor = 2f64.sqrt() * arw_rad_per_sqrt_s(g.arw_deg_per_sqrt_h)
        / (amp * g.duration_s.sqrt())
        * ARCSEC_PER_RAD;
    Outcome {
        scatter,
        floor,
        median_sigma: median(&mut sigmas),
        rms_z,
        median_arw: median(&mut arws),
    }
}

fn grid(arw: f64, duration_s: f64, runs: u64) -> Grid {
    Grid {
        arw_deg_per_sqrt_h: arw,
        duration_s,
        period_s: 0.001,
        runs,
        encoder_noise_arcsec: 0.0,
    }
}

fn report(g: &Grid, o: &Outcome) -> String {
    format!(
        "ARW {} °/√h, {} s, {} runs: scatter {:.2}″ (floor {:.2}″), median σ {:.2}″ (σ/scatter {:.2}), rms(error/σ) {:.2}, median estimated ARW {:.6}",
        g.arw_deg_per_sqrt_h,
        g.duration_s,
        g.runs,
        o.scatter,
        o.floor,
        o.median_sigma,
        o.median_sigma / o.scatter,
        o.rms_z,
        o.median_arw
    )
}

/// The σ agrees with the scatter; with `at_floor`, the scatter is also near the walk's floor
/// `√2·N/(A√T)` (which a run of one revolution, its bias fitted beside, does not reach).
fn check_honest(g: &Grid, at_floor: bool) {
    let o = monte_carlo(g);
    let what = report(g, &o);
    eprintln!("{what}");
    if at_floor {
        assert!(o.scatter <= 1.15 * o.floor.hypot(0.3), "{what}");
    }
    assert!(
        (0.8..=1.25).contains(&(o.median_sigma / o.scatter)),
        "{what}"
    );
    assert!((0.8..=1.25).contains(&o.rms_z), "{what}");
}

/// The paper's bench, 612 s (17 revolutions), ARW from 0.00003 to 0.003 °/√h estimated: the
/// σ beside each azimuth agrees with the scatter (median σ / scatter and rms(error/σ) in
/// 0.8–1.25), and the scatter is near the walk's floor.
#[test]
fn estimated_noise_gives_an_honest_sigma_at_every_arw() {
    for g in [
        grid(0.0003, 612.0, 48),
        grid(0.003, 612.0, 24),
        grid(0.00003, 612.0, 24),
    ] {
        check_honest(&g, true);
    }
}

/// The shortest run a profile allows (36 s, one revolution) and a long one (1 h; 24 h at
/// 10 Hz): the same honesty, where the estimate rests on few bins or the record is summed.
#[test]
fn estimated_noise_is_honest_from_short_to_long_runs() {
    for (g, at_floor) in [
        (grid(0.0003, 36.0, 96), false),
        (grid(0.0003, 3600.0, 16), true),
        (
            Grid {
                period_s: 0.1,
                ..grid(0.0003, 86_400.0, 12)
            },
            true,
        ),
    ] {
        check_honest(&g, at_floor);
    }
}

/// With a white reading noise beside the counter's quantization (1″ of encoder noise) the
/// estimated ARW is the true one, and the σ is the walk's floor.
#[test]
fn with_a_white_floor_the_estimated_arw_is_the_true_one() {
    let g = Grid {
        encoder_noise_arcsec: 1.0,
        ..grid(0.0003, 612.0, 24)
    };
    let o = monte_carlo(&g);
    let what = report(&g, &o);
    eprintln!("{what}");
    assert!((o.median_arw / 0.0003 - 1.0).abs() < 0.15, "{what}");
    assert!((o.median_sigma / o.floor - 1.0).abs() < 0.15, "{what}");
}

/// Noise-free sessions (quantization only), 10 min and 36 s: the σ stays small, where the
/// block estimate found a spurious walk and reported 5–33″.
#[test]
fn noise_free_sessions_get_a_small_sigma() {
    for (duration_s, max_sigma) in [(612.0, 2.0), (36.0, 30.0)] {
        let g = grid(0.0, duration_s, 8);
        let o = monte_carlo(&g);
        let what = report(&g, &o);
        eprintln!("{what}");
        assert!(o.scatter < max_sigma / 4.0, "{what}");
        assert!(o.median_sigma <= max_sigma, "{what}");
    }
}

/// Noise-free, 72 s, at the equator with θ = 42.3° (52.03 pulses a sample, 0.03 from the q = 1
/// resonance): the counter's slow pattern is not taken for random walk. An exact likelihood
/// over the whole record gave σ > 1° here.
#[test]
fn a_slow_counter_pattern_is_not_taken_for_walk() {
    let mut sc = Scenario::default();
    sc.site.azimuth_deg = 0.0;
    sc.site.latitude_deg = 0.0;
    sc.rlg.sensitive_axis_elevation_deg = 42.33434555124558;
    sc.sampling.duration_s = 72.0;
    let input = SessionInput {
        name: "x".into(),
        meta: sc.session_meta(),
        source: sc.clone(),
    };
    let sol = solve(&[input], &SolveOptions::default()).unwrap();
    let err = wrap_deg_pm180(sol.azimuth_deg) * 3600.0;
    assert!(
        sol.azimuth_sigma_arcsec < 30.0,
        "σ {}″, error {err}″",
        sol.azimuth_sigma_arcsec
    );
    assert!(
        err.abs() < 3.0 * sol.azimuth_sigma_arcsec.max(1.0),
        "σ {}″, error {err}″",
        sol.azimuth_sigma_arcsec
    );
}

/// A joint CW + CCW solve with the noise estimated (its noise fit on every 16th sample of
/// 288-s sessions at 1 kHz, the paper's eq. (12) encoder harmonics fitted beside): the σ
/// agrees with the scatter over 60 pairs (rms(error/σ) and median σ / scatter in 0.75–1.3,
/// about 3 of their spreads), where the walk dominates and near the quantization floor.
#[test]
fn joint_solves_with_estimated_noise_give_an_honest_sigma() {
    joint_monte_carlo(0.003);
    joint_monte_carlo(0.00003);
}

fn joint_monte_carlo(arw_deg_per_sqrt_h: f64) {
    use northbench::model::{Direction, EncoderError};
    let truth = 226.54;
    let (mut errs, mut sigmas) = (Vec::new(), Vec::new());
    for pair in 0..60u64 {
        let inputs: Vec<SessionInput<Vec<Sample>>> = [Direction::Cw, Direction::Ccw]
            .into_iter()
            .enumerate()
            .map(|(i, direction)| {
                let mut sc = Scenario::default();
                sc.sampling.duration_s = 288.0;
                sc.sampling.seed = 5000 + 2 * pair + i as u64;
                sc.turntable.direction = direction;
                sc.rlg.angle_random_walk_deg_per_sqrt_h = arw_deg_per_sqrt_h;
                // Its harmonics; its constant term is a shift of the encoder's zero, which
                // no solve can tell from the azimuth.
                sc.encoder.error = EncoderError {
                    a0_arcsec: 0.0,
                    ..EncoderError::paper_eq12()
                };
                SessionInput {
                    name: format!("pair {pair} {direction:?}"),
                    meta: sc.session_meta(),
                    source: sc.pass().unwrap().map(|s| s.unwrap()).collect(),
                }
            })
            .collect();
        let sol = solve(&inputs, &SolveOptions::default()).unwrap();
        errs.push(wrap_deg_pm180(sol.azimuth_deg - truth) * 3600.0);
        sigmas.push(sol.azimuth_sigma_arcsec);
    }
    let (scatter, rms_z) = scatter_and_rms_z(&errs, &sigmas);
    sigmas.sort_by(f64::total_cmp);
    let median_sigma = sigmas[sigmas.len() / 2];
    let what = format!(
        "ARW {arw_deg_per_sqrt_h} °/√h, 60 joint pairs: scatter {scatter:.2}″, median σ {median_sigma:.2}″ (σ/scatter {:.2}), rms(error/σ) {rms_z:.2}",
        median_sigma / scatter
    );
    eprintln!("{what}");
    assert!((0.75..=1.3).contains(&(median_sigma / scatter)), "{what}");
    assert!((0.75..=1.3).contains(&rms_z), "{what}");
}
