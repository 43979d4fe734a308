//! `northbench allan` against an independent peer and against the physics: the curve of a
//! session written by an independent simulator against the `allantools` package on the true
//! residual; the fitted noise terms against the simulator's truth over many seeds; a
//! Gauss–Markov bias against that process's exact Allan variance.

mod common;

use northbench::allan::{analyze, session_residual, AllanReport};
use northbench::session::Sample;
use northbench::simulate::{Scenario, Simulator};
use std::path::Path;
use std::process::{Command, Stdio};

fn require_allantools() {
    let ok = Command::new("python3")
        .args(["-c", "import allantools"])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    assert!(
        ok,
        "allantools is not importable: python3 -m pip install -r tests/peers/requirements.txt (.ci/run does)"
    );
}

fn peer(args: &[&str], stdin: Option<&str>) -> String {
    let mut child = Command::new("python3")
        .arg(common::peer("allan_peer.py"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("python3 starts");
    {
        use std::io::Write;
        let mut i = child.stdin.take().unwrap();
        i.write_all(stdin.unwrap_or("").as_bytes()).unwrap();
    }
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "allan_peer.py {args:?} failed");
    String::from_utf8(out.stdout).unwrap()
}

/// A 1-h rotating session (ARW 0.003°/√h, Q = 0.466″, 10°/s, 1 kHz) written by the
/// independent simulator of `tests/peers/allan_peer.py`: `northbench allan --json` matches
/// `allantools.oadev` on the true residual within 3 % at every τ from 0.01 s to 100 s, and
/// the fitted N is within 10 % of the truth; `--out` writes the CSV, the SVG and the JSON.
#[test]
fn the_curve_matches_allantools_on_an_independent_session() {
    require_allantools();
    let tmp = tempfile::tempdir().unwrap();
    let session = tmp.path().join("session");
    let truth = tmp.path().join("truth.npy");
    let (s, t) = (session.to_str().unwrap(), truth.to_str().unwrap());
    peer(
        &["sim", "--out", s, "--truth", t, "--seconds", "3600"],
        None,
    );
    let out = tmp.path().join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_northbench"))
        .args(["allan", s, "--json", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ours: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let taus: Vec<f64> = ours["tau_s"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let adev: Vec<f64> = ours["adev_deg_per_h"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let theirs: serde_json::Value = serde_json::from_str(&peer(
        &["adev", "--truth", t],
        Some(&serde_json::to_string(&taus).unwrap()),
    ))
    .unwrap();
    // allantools keeps the τ whose m it can use; match them by m.
    let peer_at: std::collections::HashMap<u64, f64> = theirs["tau_s"]
        .as_array()
        .unwrap()
        .iter()
        .zip(theirs["adev_deg_per_h"].as_array().unwrap())
        .map(|(t, d)| {
            (
                (t.as_f64().unwrap() * 1000.0).round() as u64,
                d.as_f64().unwrap(),
            )
        })
        .collect();
    let (mut compared, mut worst) = (0, 0.0f64);
    for (tau, ours) in taus.iter().zip(&adev) {
        if !(0.01..=100.0).contains(tau) {
            continue;
        }
        let Some(&theirs) = peer_at.get(&((tau * 1000.0).round() as u64)) else {
            continue;
        };
        let rel = ours / theirs - 1.0;
        assert!(
            rel.abs() < 0.03,
            "τ {tau} s: {ours} vs allantools {theirs} °/h"
        );
        worst = worst.max(rel.abs());
        compared += 1;
    }
    assert!(compared >= 25, "only {compared} τ compared");
    eprintln!(
        "{compared} τ from 0.01 to 100 s compared; worst {:.2} %",
        100.0 * worst
    );
    let n = ours["fit"]["arw_deg_per_sqrt_h"]
        .as_f64()
        .expect("N fitted");
    assert!((n / 0.003 - 1.0).abs() < 0.10, "N {n}");
    for f in ["allan.csv", "allan.svg", "allan.json"] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let csv = std::fs::read_to_string(out.join("allan.csv")).unwrap();
    assert_eq!(csv.lines().count(), taus.len() + 1);
    let svg = std::fs::read_to_string(out.join("allan.svg")).unwrap();
    assert!(
        svg.contains("N = ") && svg.contains("slope −½"),
        "legend: {svg:.400}"
    );
}

fn simulated(sc: &Scenario) -> Vec<Sample> {
    Simulator::new(sc).map(|s| s.sample()).collect()
}

fn report_of(sessions: &[(Scenario, Vec<Sample>)]) -> AllanReport {
    let residuals: Vec<_> = sessions
        .iter()
        .enumerate()
        .map(|(i, (sc, samples))| {
            let r = session_residual(&format!("seed {i}"), &sc.session_meta(), samples, None)
                .expect("residual");
            (format!("seed {i}"), r)
        })
        .collect();
    analyze(&residuals).expect("curve")
}

/// The fitted N and Q against the simulator's truth (Q: the counter's q/√12) on 16 seeds of
/// 15 min: each within 2σ of its truth on at least 13 of 16 (a 2σ interval should hold
/// ~95 %). The fraction is printed.
#[test]
fn fitted_terms_cover_the_simulators_truth() {
    let (n_true, q_true) = (0.003, 0.466 / 12f64.sqrt());
    let (mut n_in, mut q_in) = (0, 0);
    let seeds = 16;
    for seed in 0..seeds {
        let mut sc = Scenario::default();
        sc.rlg.angle_random_walk_deg_per_sqrt_h = n_true;
        sc.sampling.duration_s = 900.0;
        sc.sampling.seed = 100 + seed;
        let samples = simulated(&sc);
        let r = report_of(&[(sc, samples)]);
        let f = r.fit.expect("a fit").terms;
        let (n, ns) = (
            f.arw_deg_per_sqrt_h.unwrap(),
            f.arw_sigma_deg_per_sqrt_h.unwrap(),
        );
        let (q, qs) = (
            f.quantization_arcsec.unwrap(),
            f.quantization_sigma_arcsec.unwrap(),
        );
        eprintln!("seed {seed}: N {n:.6} ± {ns:.6}, Q {q:.5} ± {qs:.5}");
        n_in += ((n - n_true).abs() <= 2.0 * ns) as u32;
        q_in += ((q - q_true).abs() <= 2.0 * qs) as u32;
    }
    eprintln!("within 2σ: N {n_in}/{seeds}, Q {q_in}/{seeds}");
    assert!(n_in >= 13, "N within 2σ on {n_in} of {seeds} seeds");
    assert!(q_in >= 13, "Q within 2σ on {q_in} of {seeds} seeds");
}

/// The Allan variance of the discrete first-order Gauss–Markov rate the simulator draws
/// (`x_{k+1} = a x_k + w`, variance σ², `a = e^{−Δt/T}`), averaged over m samples:
/// `(4V(m) − V(2m))/(2m²)` with `V(m) = Var Σ_{j<m} x_j`.
fn gauss_markov_avar(sigma: f64, a: f64, m: usize) -> f64 {
    let v = |m: f64| {
        sigma
            * sigma
            * (m * (1.0 + a) / (1.0 - a) - 2.0 * a * (1.0 - a.powf(m)) / (1.0 - a).powi(2))
    };
    let m = m as f64;
    (4.0 * v(m) - v(2.0 * m)) / (2.0 * m * m)
}

/// A Gauss–Markov bias (σ 0.01°/h, T 100 s) with a small ARW, on a fine counter: six 1-h
/// sessions pooled into one curve follow the process's exact Allan variance plus the ARW's
/// N²/τ within their 68 % interval widened by 10 % at every τ from 1 s to 1000 s.
#[test]
fn a_gauss_markov_bias_gives_its_exact_allan_variance() {
    let (sigma_dph, tc, n_arw) = (0.01, 100.0, 0.0005);
    let sessions: Vec<(Scenario, Vec<Sample>)> = (0..6)
        .map(|seed| {
            let mut sc = Scenario::default();
            sc.rlg.scale_factor_arcsec_per_pulse = 0.01;
            sc.rlg.angle_random_walk_deg_per_sqrt_h = n_arw;
            sc.rlg.bias_instability_deg_per_h = sigma_dph;
            sc.rlg.bias_instability_correlation_s = tc;
            sc.sampling.duration_s = 3600.0;
            sc.sampling.seed = 200 + seed;
            let s = simulated(&sc);
            (sc, s)
        })
        .collect();
    let r = report_of(&sessions);
    eprintln!("Gauss–Markov fit: {:?}", r.fit);
    let dt: f64 = 1e-3;
    let sigma = sigma_dph.to_radians() / 3600.0;
    let n = northbench::model::arw_rad_per_sqrt_s(n_arw);
    let mut checked = 0;
    for i in 0..r.tau_s.len() {
        let tau = r.tau_s[i];
        if !(1.0..=1000.0).contains(&tau) {
            continue;
        }
        let m = (tau / dt).round() as usize;
        let model = (gauss_markov_avar(sigma, (-dt / tc).exp(), m) + n * n / tau)
            .sqrt()
            .to_degrees()
            * 3600.0;
        let (lo, hi) = (
            r.adev_low_deg_per_h[i] / 1.1,
            r.adev_high_deg_per_h[i] * 1.1,
        );
        assert!(
            lo <= model && model <= hi,
            "τ {tau} s: model {model:.5} °/h outside {lo:.5}..{hi:.5} (measured {:.5})",
            r.adev_deg_per_h[i]
        );
        checked += 1;
    }
    assert!(checked >= 25, "{checked}");
}

/// A rate random walk (K = 0.05°/h/√h, with N = 0.0005°/√h on a fine counter): on 8 seeds of
/// 1 h each, the fitted K is within 2σ of the truth on at least 6 (printed), and N on as many.
#[test]
fn a_rate_random_walk_is_fitted_as_k() {
    let (k_true, n_true) = (0.05, 0.0005);
    let (mut k_in, mut n_in) = (0, 0);
    for seed in 0..8 {
        let mut sc = Scenario::default();
        sc.rlg.scale_factor_arcsec_per_pulse = 0.01;
        sc.rlg.angle_random_walk_deg_per_sqrt_h = n_true;
        sc.rlg.rate_random_walk_deg_per_h_per_sqrt_h = k_true;
        sc.sampling.duration_s = 3600.0;
        sc.sampling.seed = 400 + seed;
        let samples = simulated(&sc);
        let f = report_of(&[(sc, samples)]).fit.expect("a fit").terms;
        let k = f.rate_random_walk_deg_per_h_per_sqrt_h;
        let ks = f.rate_random_walk_sigma_deg_per_h_per_sqrt_h;
        let (n, ns) = (
            f.arw_deg_per_sqrt_h.unwrap(),
            f.arw_sigma_deg_per_sqrt_h.unwrap(),
        );
        eprintln!("seed {seed}: K {k:?} ± {ks:?}, N {n:.6} ± {ns:.6}");
        if let (Some(k), Some(ks)) = (k, ks) {
            k_in += ((k - k_true).abs() <= 2.0 * ks) as u32;
        }
        n_in += ((n - n_true).abs() <= 2.0 * ns) as u32;
    }
    eprintln!("within 2σ: K {k_in}/8, N {n_in}/8");
    assert!(k_in >= 6 && n_in >= 6, "K {k_in}/8, N {n_in}/8");
}

/// A static table (no rotation: the Earth term and the bias one constant): the residual is
/// formed as static, and the fitted N is within 2σ of the truth.
#[test]
fn a_static_session_gives_its_arw() {
    let mut sc = Scenario::default();
    sc.turntable.rate_dps = 0.0;
    sc.rlg.angle_random_walk_deg_per_sqrt_h = 0.003;
    sc.sampling.duration_s = 1800.0;
    sc.sampling.seed = 300;
    let samples = simulated(&sc);
    let r = session_residual("static", &sc.session_meta(), &samples, None).unwrap();
    assert!(r.static_table, "{} rev", r.revolutions);
    let report = analyze(&[("static".into(), r)]).unwrap();
    let f = report.fit.expect("a fit").terms;
    let (n, ns) = (
        f.arw_deg_per_sqrt_h.unwrap(),
        f.arw_sigma_deg_per_sqrt_h.unwrap(),
    );
    eprintln!("static: N {n:.6} ± {ns:.6}");
    assert!((n - 0.003).abs() <= 2.0 * ns, "N {n} ± {ns}");
}

/// A session folder that is not one is refused with its path, exit 2.
#[test]
fn a_missing_session_is_refused_with_its_path() {
    let o = Command::new(env!("CARGO_BIN_EXE_northbench"))
        .args(["allan", "/nonexistent/session-x"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("/nonexistent/session-x"), "{err}");
    let _ = Path::new("");
}
