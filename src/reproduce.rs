//! Reproduce the paper's results from the simulator: Fig. 2 (azimuth error against true
//! azimuth for first-harmonic encoder errors), a Table 1 analogue (uncompensated, compensated,
//! bidirectional) and a Fig. 3-style calibration curve. Each goes out as CSV plus SVG.

use crate::calibration::calibrate;
use crate::cores::joined;
use crate::model::{wrap_deg_pm180, EncoderError, EARTH_RATE_RAD_PER_S, RAD_PER_ARCSEC};
use crate::plot::{line_chart_svg, Series};
use crate::session::Sample;
use crate::simulate::{Direction, Scenario, Simulator};
use crate::solve::{solve, Method, SessionInput, SolveError, SolveOptions};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

/// How much to compute: the paper's full conditions, or a quick pass for tests.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fidelity {
    /// 10-min runs, azimuth every 10°, 10 runs per Table 1 row.
    Paper,
    /// 6-min runs, azimuth every 30°, 3 runs per row.
    Quick,
}

/// `f` of every item, in order, on as many threads as the machine has: every run here is
/// independent and single-threaded (a simulated session is regenerated on each pass, not held),
/// so the sweeps take the cores one run each. The first error in item order is returned.
fn map_parallel<T: Sync, R: Send>(
    items: &[T],
    f: impl Fn(&T) -> Result<R, SolveError> + Sync,
) -> Result<Vec<R>, SolveError> {
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .clamp(1, items.len().max(1));
    let next = AtomicUsize::new(0);
    let worker = || {
        let mut done = Vec::new();
        loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            let Some(item) = items.get(i) else {
                return done;
            };
            done.push((i, f(item)));
        }
    };
    let mut all: Vec<(usize, Result<R, SolveError>)> = std::thread::scope(|scope| {
        let others: Vec<_> = (1..threads).map(|_| scope.spawn(worker)).collect();
        let mut all = worker();
        for h in others {
            all.extend(joined(h));
        }
        all
    });
    all.sort_unstable_by_key(|(i, _)| *i);
    all.into_iter().map(|(_, r)| r).collect()
}

/// The scenario's session, simulated once and held (a solve makes 2 to 6 passes; a
/// `Scenario` source would simulate it again for each, and is solved on one thread).
fn held(name: &str, sc: &Scenario) -> SessionInput<Vec<Sample>> {
    SessionInput {
        name: name.into(),
        meta: sc.session_meta(),
        source: Simulator::new(sc).map(|s| s.sample()).collect(),
    }
}

/// The azimuth (deg) of one simulated session. The paper method makes one pass (no trimming
/// is asked here), so its session streams from the simulator instead of being held: 14 MB
/// less written and read per 10-min run.
fn run_single(sc: &Scenario, opts: &SolveOptions) -> Result<f64, SolveError> {
    let one_pass = opts.method == Method::Paper && opts.whole_revolutions != Some(true);
    let azimuth_deg = if one_pass {
        let streamed = SessionInput {
            name: "sim".into(),
            meta: sc.session_meta(),
            source: sc.clone(),
        };
        solve(&[streamed], opts)?.azimuth_deg
    } else {
        solve(&[held("sim", sc)], opts)?.azimuth_deg
    };
    Ok(azimuth_deg)
}

fn paper_method() -> SolveOptions {
    SolveOptions {
        method: Method::Paper,
        ..SolveOptions::default()
    }
}

/// Fig. 2: the paper method's azimuth error (deg) against the true azimuth, for encoder errors
/// `A·sin α` of several amplitudes. L = θ = 30°, Ω = 10°/s, Δt = 1 ms, Q = 0.466″, no noise.
#[derive(Debug, Clone, Serialize)]
pub struct Fig2 {
    pub amplitudes_arcsec: Vec<f64>,
    /// (true azimuth deg, error deg per amplitude).
    pub rows: Vec<(f64, Vec<f64>)>,
    /// Eq. (11) peak per amplitude: arcsin(A sinθ Ω / (ω_ie cosL cosθ)), deg.
    pub analytic_peak_deg: Vec<f64>,
}

impl Fig2 {
    /// The largest |error| (deg) over azimuth for amplitude number `i`.
    pub fn peak_deg(&self, i: usize) -> f64 {
        self.rows
            .iter()
            .map(|(_, e)| e[i].abs())
            .fold(0.0, f64::max)
    }
}

/// Fig. 2's conditions: L = 30°, θ = 30°, Ω = 10°/s.
const FIG2_LATITUDE_DEG: f64 = 30.0;
const FIG2_ELEVATION_DEG: f64 = 30.0;
const FIG2_RATE_DPS: f64 = 10.0;

/// The paper method's azimuth error (deg, wrapped to ±180°) for every `(true azimuth deg,
/// first-harmonic amplitude arcsec)` of `runs`, each a noise-free session of `duration_s` in
/// Fig. 2's conditions, on every core. The Fig. 2 sweep (and its benchmark).
pub fn fig2_errors(runs: &[(f64, f64)], duration_s: f64) -> Result<Vec<f64>, SolveError> {
    map_parallel(runs, |&(az, a)| {
        let mut sc = Scenario::default();
        sc.site.latitude_deg = FIG2_LATITUDE_DEG;
        sc.site.azimuth_deg = az;
        sc.rlg.sensitive_axis_elevation_deg = FIG2_ELEVATION_DEG;
        sc.turntable.rate_dps = FIG2_RATE_DPS;
        sc.sampling.duration_s = duration_s;
        sc.encoder.error = EncoderError::first_harmonic(a, 0.0);
        let got = run_single(&sc, &paper_method())?;
        Ok(wrap_deg_pm180(got - az))
    })
}

pub fn fig2(fidelity: Fidelity) -> Result<Fig2, SolveError> {
    let (step, duration) = match fidelity {
        Fidelity::Paper => (10.0, 600.0),
        Fidelity::Quick => (30.0, 360.0),
    };
    let amplitudes = vec![0.5, 1.0, 2.0];
    let (lat, theta, rate) = (FIG2_LATITUDE_DEG, FIG2_ELEVATION_DEG, FIG2_RATE_DPS);
    let analytic = amplitudes
        .iter()
        .map(|a| {
            let cb = a * RAD_PER_ARCSEC * theta.to_radians().sin() * rate.to_radians()
                / (EARTH_RATE_RAD_PER_S * lat.to_radians().cos() * theta.to_radians().cos());
            cb.asin().to_degrees()
        })
        .collect();
    let azimuths: Vec<f64> = (0..)
        .map(|i| i as f64 * step)
        .take_while(|az| *az < 360.0 - 1e-9)
        .collect();
    let runs: Vec<(f64, f64)> = azimuths
        .iter()
        .flat_map(|&az| amplitudes.iter().map(move |&a| (az, a)))
        .collect();
    let errors = fig2_errors(&runs, duration)?;
    let rows = azimuths
        .iter()
        .zip(errors.chunks(amplitudes.len()))
        .map(|(&az, e)| (az, e.to_vec()))
        .collect();
    Ok(Fig2 {
        amplitudes_arcsec: amplitudes,
        rows,
        analytic_peak_deg: analytic,
    })
}

/// One row of the Table 1 analogue.
#[derive(Debug, Clone, Serialize)]
pub struct Table1Row {
    pub case: String,
    pub method: String,
    pub runs: usize,
    pub mean_azimuth_deg: f64,
    pub mean_error_deg: f64,
    pub std_arcsec: f64,
}

/// Table 1 analogue at the paper's site (φ = 226.540°, L = 28.2°, θ = 30°, 10°/s, 10 min),
/// eq. (12) encoder error, ARW 0.0003°/√h (what the paper's 19″ σ implies).
pub fn table1(fidelity: Fidelity) -> Result<Vec<Table1Row>, SolveError> {
    let (runs, duration) = match fidelity {
        Fidelity::Paper => (10, 600.0),
        Fidelity::Quick => (3, 360.0),
    };
    let truth = 226.540;
    let base = |seed: u64, dir: Direction, dur: f64| {
        let mut sc = Scenario::default();
        sc.site.azimuth_deg = truth;
        sc.sampling.duration_s = dur;
        sc.sampling.seed = seed;
        sc.turntable.direction = dir;
        sc.rlg.angle_random_walk_deg_per_sqrt_h = 0.0003;
        sc.encoder.error = EncoderError::paper_eq12();
        sc
    };
    let compensated = |method| SolveOptions {
        method,
        calibration: Some(EncoderError::paper_eq12()),
        ..SolveOptions::default()
    };
    let cases: Vec<(&str, &str)> = vec![
        ("uncompensated", "paper"),
        ("compensated (eq. 12)", "paper"),
        ("compensated (eq. 12)", "gls"),
        ("bidirectional CW+CCW, uncompensated", "gls"),
    ];
    let all: Vec<(usize, u64)> = (0..cases.len())
        .flat_map(|ci| (0..runs as u64).map(move |r| (ci, r)))
        .collect();
    let azimuths = map_parallel(&all, |&(ci, r)| {
        let seed = 1000 * ci as u64 + r;
        let a = match ci {
            0 => run_single(&base(seed, Direction::Cw, duration), &paper_method())?,
            1 => run_single(
                &base(seed, Direction::Cw, duration),
                &compensated(Method::Paper),
            )?,
            2 => run_single(
                &base(seed, Direction::Cw, duration),
                &compensated(Method::Gls),
            )?,
            _ => {
                let cw = base(seed, Direction::Cw, duration / 2.0);
                let ccw = base(seed + 500, Direction::Ccw, duration / 2.0);
                let inputs = [held("cw", &cw), held("ccw", &ccw)];
                solve(&inputs, &SolveOptions::default())?.azimuth_deg
            }
        };
        Ok(truth + wrap_deg_pm180(a - truth))
    })?;
    let mut out = Vec::new();
    for ((case, method), az) in cases.iter().zip(azimuths.chunks(runs)) {
        let n = az.len() as f64;
        let mean = az.iter().sum::<f64>() / n;
        let sd = if az.len() > 1 {
            (az.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt() * 3600.0
        } else {
            f64::NAN
        };
        out.push(Table1Row {
            case: case.to_string(),
            method: method.to_string(),
            runs,
            mean_azimuth_deg: mean,
            mean_error_deg: mean - truth,
            std_arcsec: sd,
        });
    }
    Ok(out)
}

/// Fig. 3: the encoder error curve calibrated from CW + CCW runs, against the truth (both
/// without A0, which the RLG cannot observe), arcsec.
#[derive(Debug, Clone, Serialize)]
pub struct Fig3 {
    /// (angle deg, true f − A0, calibrated f) arcsec.
    pub rows: Vec<(f64, f64, f64)>,
    pub max_abs_difference_arcsec: f64,
}

pub fn fig3(fidelity: Fidelity) -> Result<Fig3, SolveError> {
    let duration = match fidelity {
        Fidelity::Paper => 600.0,
        Fidelity::Quick => 360.0,
    };
    let truth = EncoderError::paper_eq12();
    let mk = |dir, seed| {
        let mut sc = Scenario::default();
        sc.sampling.duration_s = duration;
        sc.sampling.seed = seed;
        sc.turntable.direction = dir;
        sc.rlg.angle_random_walk_deg_per_sqrt_h = 0.0003;
        sc.encoder.error = truth.clone();
        held(&format!("{dir:?}"), &sc)
    };
    let cal = calibrate(&[mk(Direction::Cw, 1), mk(Direction::Ccw, 2)], 8, None)?;
    let mut rows = Vec::new();
    let mut worst: f64 = 0.0;
    for i in 0..=360 {
        let a = (i as f64).to_radians();
        let t = truth.error_arcsec(a) - truth.a0_arcsec;
        let c = cal.encoder_error.error_arcsec(a);
        worst = worst.max((t - c).abs());
        rows.push((i as f64, t, c));
    }
    Ok(Fig3 {
        rows,
        max_abs_difference_arcsec: worst,
    })
}

/// Everything, written into `out` (created; existing files are not overwritten).
#[derive(Debug, Clone, Serialize)]
pub struct Reproduction {
    pub fig2: Fig2,
    pub table1: Vec<Table1Row>,
    pub fig3: Fig3,
}

/// The files `reproduce` writes.
pub const OUTPUTS: [&str; 6] = [
    "fig2.csv",
    "fig2.svg",
    "table1.csv",
    "fig3.csv",
    "fig3.svg",
    "reproduction.json",
];

pub fn reproduce(out: &Path, fidelity: Fidelity) -> Result<Reproduction, String> {
    std::fs::create_dir_all(out).map_err(|e| format!("{}: cannot create: {e}", out.display()))?;
    for name in OUTPUTS {
        let p = out.join(name);
        if p.exists() {
            return Err(format!(
                "{}: exists already; choose an empty --out",
                p.display()
            ));
        }
    }
    let timed = |what: &str, started: std::time::Instant| {
        tracing::debug!("{what}: {:.2} s", started.elapsed().as_secs_f64());
    };
    let started = std::time::Instant::now();
    let fig2 = fig2(fidelity).map_err(|e| e.to_string())?;
    timed("Fig. 2", started);
    let started = std::time::Instant::now();
    let table1 = table1(fidelity).map_err(|e| e.to_string())?;
    timed("Table 1", started);
    let started = std::time::Instant::now();
    let fig3 = fig3(fidelity).map_err(|e| e.to_string())?;
    timed("Fig. 3", started);
    let write = |name: &str, text: &str| -> Result<(), String> {
        let p = out.join(name);
        if p.exists() {
            return Err(format!(
                "{}: exists already; choose an empty --out",
                p.display()
            ));
        }
        std::fs::write(&p, text).map_err(|e| format!("{}: {e}", p.display()))
    };

    let mut csv = String::from("true_azimuth_deg");
    for a in &fig2.amplitudes_arcsec {
        let _ = write!(csv, ",error_deg_amplitude_{a}_arcsec");
    }
    csv.push('\n');
    for (az, errs) in &fig2.rows {
        let _ = write!(csv, "{az}");
        for e in errs {
            let _ = write!(csv, ",{e}");
        }
        csv.push('\n');
    }
    write("fig2.csv", &csv)?;
    let series: Vec<Series> = fig2
        .amplitudes_arcsec
        .iter()
        .enumerate()
        .map(|(i, a)| {
            Series::line(
                format!("{a}″ first harmonic"),
                fig2.rows.iter().map(|(az, e)| (*az, e[i])).collect(),
            )
        })
        .collect();
    let svg = line_chart_svg(
        "Fig. 2: azimuth error from encoder first harmonic (paper method)",
        "true azimuth (deg)",
        "azimuth error (deg)",
        &series,
    )?;
    write("fig2.svg", &svg)?;

    let mut t = String::from("case,method,runs,mean_azimuth_deg,mean_error_deg,std_arcsec\n");
    for r in &table1 {
        let _ = writeln!(
            t,
            "{},{},{},{},{},{}",
            r.case, r.method, r.runs, r.mean_azimuth_deg, r.mean_error_deg, r.std_arcsec
        );
    }
    write("table1.csv", &t)?;

    let mut c = String::from("angle_deg,true_error_minus_a0_arcsec,calibrated_error_arcsec\n");
    for (a, tr, ca) in &fig3.rows {
        let _ = writeln!(c, "{a},{tr},{ca}");
    }
    write("fig3.csv", &c)?;
    let svg = line_chart_svg(
        "Fig. 3: encoder periodic error, calibrated from CW + CCW RLG runs",
        "table angle (deg)",
        "f(α) − A0 (arcsec)",
        &[
            Series::line(
                "truth (eq. 12)",
                fig3.rows.iter().map(|r| (r.0, r.1)).collect(),
            ),
            Series::line("calibrated", fig3.rows.iter().map(|r| (r.0, r.2)).collect()),
        ],
    )?;
    write("fig3.svg", &svg)?;
    let rep = Reproduction { fig2, table1, fig3 };
    let json = serde_json::to_string_pretty(&rep).map_err(|e| e.to_string())?;
    write("reproduction.json", &json)?;
    Ok(rep)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The parallel map keeps the items' order (the figures' rows depend on it) and returns
    /// the first failing item's error, whichever thread met it first.
    #[test]
    fn map_parallel_keeps_order_and_the_first_error() {
        let items: Vec<u64> = (0..101).collect();
        let got = map_parallel(&items, |&i| {
            // Uneven work, so the threads finish out of order.
            let spin: u64 = (0..(i % 7) * 10_000).fold(0, |a, x| a ^ x.wrapping_mul(i));
            Ok((i, spin))
        })
        .unwrap();
        assert_eq!(got.iter().map(|(i, _)| *i).collect::<Vec<_>>(), items);
        let err = map_parallel(&items, |&i| match i {
            17 | 60 => Err(SolveError::Internal(if i == 17 { "17" } else { "60" })),
            _ => Ok(i),
        })
        .unwrap_err();
        assert!(matches!(err, SolveError::Internal("17")), "{err}");
    }
}
