//! Encoder compensation, calibration from RLG reference runs, and the self-calibrating
//! bidirectional solve, against the simulator's known encoder error and azimuth.

use northbench::calibration::{calibrate, CalibrationFile};
use northbench::model::{
    arw_rad_per_sqrt_s, wrap_deg_pm180, EncoderError, Harmonic, ARCSEC_PER_RAD,
    EARTH_RATE_RAD_PER_S,
};
use northbench::simulate::{Direction, Scenario};
use northbench::solve::{solve, Method, SessionInput, Solution, SolveError, SolveOptions};

const PAPER_AZ: f64 = 226.540;

fn eq12_run(direction: Direction, duration_s: f64, seed: u64) -> Scenario {
    let mut s = Scenario::default(); // L = 28.2°, θ = 30°, 10°/s, φ = 226.540°
    s.turntable.direction = direction;
    s.sampling.duration_s = duration_s;
    s.sampling.seed = seed;
    s.encoder.error = EncoderError::paper_eq12();
    s
}

fn input(sc: &Scenario, name: &str) -> SessionInput<Scenario> {
    SessionInput {
        name: name.into(),
        meta: sc.session_meta(),
        source: sc.clone(),
    }
}

fn err_arcsec(sol: &Solution, truth: f64) -> f64 {
    wrap_deg_pm180(sol.azimuth_deg - truth) * 3600.0
}

#[test]
fn compensation_removes_the_half_degree() {
    let sc = eq12_run(Direction::Cw, 600.0, 7);
    let paper = SolveOptions {
        method: Method::Paper,
        ..SolveOptions::default()
    };
    let raw = solve(&[input(&sc, "cw")], &paper).unwrap();
    let e_raw = err_arcsec(&raw, PAPER_AZ) / 3600.0;
    assert!(
        e_raw.abs() > 0.45 && e_raw.abs() < 0.53,
        "uncompensated {e_raw:.3}°"
    );

    let cal = CalibrationFile::read(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("calibrations/paper-eq12.toml"),
    )
    .unwrap();
    let opts = SolveOptions {
        calibration: Some(cal.encoder_error),
        ..SolveOptions::default()
    };
    let comp = solve(&[input(&sc, "cw")], &opts).unwrap();
    let e = err_arcsec(&comp, PAPER_AZ);
    assert!(e.abs() <= 1.0, "compensated GLS {e:.2}″");
    assert!(comp.calibration_applied);
}

#[test]
fn calibration_recovers_eq12_to_5_milliarcsec() {
    let cw = eq12_run(Direction::Cw, 600.0, 1);
    let ccw = eq12_run(Direction::Ccw, 600.0, 2);
    let cal = calibrate(&[input(&cw, "cw"), input(&ccw, "ccw")], 8, None).unwrap();
    let truth = EncoderError::paper_eq12();
    assert_eq!(
        cal.encoder_error.a0_arcsec, 0.0,
        "A0 is not observable: written as 0"
    );
    assert_eq!(cal.encoder_error.harmonics.len(), 8);
    for h in &cal.encoder_error.harmonics {
        let t = truth.harmonics.iter().find(|t| t.k == h.k);
        let (ts, tc) = t.map_or((0.0, 0.0), |t| (t.sin_arcsec, t.cos_arcsec));
        assert!(
            (h.sin_arcsec - ts).abs() <= 0.005,
            "k={} sin {} vs {}",
            h.k,
            h.sin_arcsec,
            ts
        );
        assert!(
            (h.cos_arcsec - tc).abs() <= 0.005,
            "k={} cos {} vs {}",
            h.k,
            h.cos_arcsec,
            tc
        );
    }
    // Both directions are needed: one direction alone cannot separate k = 1 from the Earth.
    assert!(calibrate(&[input(&cw, "cw")], 8, None).is_err());
    // A prior calibration is compensated and the result is the total.
    let cal2 = calibrate(&[input(&cw, "cw"), input(&ccw, "ccw")], 8, Some(&truth)).unwrap();
    for h in &cal2.encoder_error.harmonics {
        let t = truth.harmonics.iter().find(|t| t.k == h.k);
        let ts = t.map_or(0.0, |t| t.sin_arcsec);
        assert!((h.sin_arcsec - ts).abs() <= 0.005);
    }
}

/// The calibration's 1σ agrees with the scatter over noisy runs: pooled over all 16
/// coefficients and 30 run pairs, the mean of (error/σ)² is 1 within its sampling spread.
#[test]
fn calibration_uncertainties_match_monte_carlo() {
    let truth = EncoderError::paper_eq12();
    let mut z2 = Vec::new();
    for seed in 0..30u64 {
        let mut cw = eq12_run(Direction::Cw, 72.0, 2 * seed);
        let mut ccw = eq12_run(Direction::Ccw, 72.0, 2 * seed + 1);
        for s in [&mut cw, &mut ccw] {
            s.rlg.angle_random_walk_deg_per_sqrt_h = 0.01;
            s.sampling.period_s = 0.005;
        }
        let cal = calibrate(&[input(&cw, "cw"), input(&ccw, "ccw")], 8, None).unwrap();
        for (h, sg) in cal.encoder_error.harmonics.iter().zip(&cal.sigmas) {
            let t = truth.harmonics.iter().find(|t| t.k == h.k);
            let (ts, tc) = t.map_or((0.0, 0.0), |t| (t.sin_arcsec, t.cos_arcsec));
            z2.push(((h.sin_arcsec - ts) / sg.sin_sigma_arcsec).powi(2));
            z2.push(((h.cos_arcsec - tc) / sg.cos_sigma_arcsec).powi(2));
        }
    }
    let mean = z2.iter().sum::<f64>() / z2.len() as f64;
    // 480 values of χ²(1): the mean has a spread of √(2/480) ≈ 0.065.
    assert!((0.8..=1.2).contains(&mean), "mean (error/σ)² = {mean:.3}");
}

#[test]
fn bidirectional_solve_needs_no_calibration() {
    let cw = eq12_run(Direction::Cw, 300.0, 11);
    let ccw = eq12_run(Direction::Ccw, 300.0, 12);
    let sol = solve(
        &[input(&cw, "cw"), input(&ccw, "ccw")],
        &SolveOptions::default(),
    )
    .unwrap();
    let e = err_arcsec(&sol, PAPER_AZ);
    assert!(
        e.abs() <= 3.0,
        "bidirectional, uncompensated eq. 12: {e:.2}″"
    );
    let h1 = &sol.encoder_harmonics[0];
    assert_eq!(h1.k, 1);
    assert!(
        (h1.sin_arcsec + 2.2607).abs() < 0.01 && (h1.cos_arcsec + 0.8042).abs() < 0.01,
        "{h1:?}"
    );
    // The same data one direction at a time is half a degree off.
    let single = solve(&[input(&cw, "cw")], &SolveOptions::default()).unwrap();
    assert!(err_arcsec(&single, PAPER_AZ).abs() > 1000.0);
    // Asking for harmonics with one direction only is refused with a reason.
    let opts = SolveOptions {
        harmonics: Some(1),
        ..SolveOptions::default()
    };
    let e = solve(&[input(&cw, "cw")], &opts).unwrap_err();
    assert!(
        matches!(e, SolveError::NeedsBothDirections { harmonics: 1 }),
        "{e}"
    );
    assert!(e.to_string().contains("both directions"), "{e}");
}

/// With ARW, the bidirectional solve is at the noise floor for the total time.
#[test]
fn bidirectional_sigma_is_at_the_noise_floor_for_the_total_time() {
    let arw = 0.01;
    let (t_each, runs) = (72.0, 300);
    let mut errs = Vec::new();
    let mut formal = 0.0;
    for seed in 0..runs {
        let mut cw = eq12_run(Direction::Cw, t_each, 2 * seed);
        let mut ccw = eq12_run(Direction::Ccw, t_each, 2 * seed + 1);
        for s in [&mut cw, &mut ccw] {
            s.rlg.angle_random_walk_deg_per_sqrt_h = arw;
            s.sampling.period_s = 0.01;
        }
        let sol = solve(
            &[input(&cw, "cw"), input(&ccw, "ccw")],
            &SolveOptions::default(),
        )
        .unwrap();
        errs.push(err_arcsec(&sol, PAPER_AZ));
        formal += sol.azimuth_sigma_arcsec / runs as f64;
    }
    let n = errs.len() as f64;
    let mean = errs.iter().sum::<f64>() / n;
    let sd = (errs.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    let amp = EARTH_RATE_RAD_PER_S * 28.2f64.to_radians().cos() * 30f64.to_radians().cos();
    let floor =
        2f64.sqrt() * arw_rad_per_sqrt_s(arw) / (amp * (2.0 * t_each).sqrt()) * ARCSEC_PER_RAD;
    // The extra nuisance parameters (per-session bias and drift, the encoder harmonics) cost a
    // few percent over two revolutions per direction. The formal σ is widened a little more for
    // the estimated ARW's own scatter (24 periodogram bins a session: ×1.07).
    assert!(
        (sd / floor - 1.0).abs() < 0.10,
        "MC σ {sd:.1}″ vs floor {floor:.1}″"
    );
    assert!(
        (0.95..1.2).contains(&(formal / floor)),
        "formal σ {formal:.1}″ vs floor {floor:.1}″"
    );
    // Honest: not below the scatter, and above it by no more than the widening and the
    // estimate's spread.
    assert!(
        (0.95..=1.15).contains(&(formal / sd)),
        "formal {formal:.1}″ / MC {sd:.1}″"
    );
}

/// A joint CW + CCW solve fits encoder harmonics 1..8 by default (as `calibrate` does): the
/// higher harmonics no longer pass into the azimuth. Noise-free, 8 revolutions each way,
/// uncompensated: the paper's eq. 12 turntable and one with harmonics 1, 2 and 4. Both come
/// out within 3″ of φ − A0 (with the first harmonic alone, eq. 12 was −6.6″ off and the other
/// −4.95″), and the defaults cost the σ little against the first harmonic alone.
#[test]
fn joint_solve_fits_the_higher_harmonics_by_default() {
    let other = EncoderError {
        a0_arcsec: -1.2,
        harmonics: vec![
            Harmonic {
                k: 1,
                sin_arcsec: 1.5,
                cos_arcsec: -0.7,
            },
            Harmonic {
                k: 2,
                sin_arcsec: -2.4,
                cos_arcsec: 1.1,
            },
            Harmonic {
                k: 4,
                sin_arcsec: 0.9,
                cos_arcsec: 0.6,
            },
        ],
    };
    for (name, encoder) in [("eq. 12", EncoderError::paper_eq12()), ("1, 2, 4", other)] {
        let run = |direction, seed| {
            let mut s = eq12_run(direction, 8.0 * 36.0, seed);
            s.encoder.error = encoder.clone();
            s
        };
        let (cw, ccw) = (run(Direction::Cw, 21), run(Direction::Ccw, 22));
        let inputs = [input(&cw, "cw"), input(&ccw, "ccw")];
        let sol = solve(&inputs, &SolveOptions::default()).unwrap();
        assert_eq!(sol.encoder_harmonics.len(), 8, "{name}");
        let e = err_arcsec(&sol, PAPER_AZ) + encoder.a0_arcsec;
        assert!(e.abs() <= 3.0, "{name}: {e:.2}″ from φ − A0");
        let first_only = solve(
            &inputs,
            &SolveOptions {
                harmonics: Some(1),
                ..SolveOptions::default()
            },
        )
        .unwrap();
        let e1 = err_arcsec(&first_only, PAPER_AZ) + encoder.a0_arcsec;
        eprintln!(
            "{name}: defaults {e:.2}″ (σ {:.2}″), first harmonic only {e1:.2}″ (σ {:.2}″)",
            sol.azimuth_sigma_arcsec, first_only.azimuth_sigma_arcsec
        );
        assert!(
            sol.azimuth_sigma_arcsec <= 1.5 * first_only.azimuth_sigma_arcsec.max(0.5),
            "{name}: σ {:.2}″ with the defaults, {:.2}″ with the first harmonic",
            sol.azimuth_sigma_arcsec,
            first_only.azimuth_sigma_arcsec
        );
    }
}
