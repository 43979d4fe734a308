//! Gross outliers through the `northbench` binary and a procedure: `solve` refuses a session
//! with a bad row (exit 2, the samples.csv line named), repairs it with `--repair-outliers`
//! (exit 0, a warning per line, the clean session's azimuth), takes a gap as a gap; a run
//! with a bad row is solved repaired under the "mark" integrity policy and stops under
//! "abort".

use northbench::procedure::profile::Profile;
use northbench::procedure::record::Outcome;
use northbench::procedure::{run_procedure, RunContext, SimAcquirer};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn nb(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_northbench"))
        .args(args)
        .output()
        .expect("run northbench")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A 120-s session of the shipped bench at the paper's ARW, stated in session.toml.
fn simulate(dir: &Path, seed: &str) -> PathBuf {
    let scenario = dir.join("scenario.toml");
    std::fs::write(
        &scenario,
        "[rlg]\nangle_random_walk_deg_per_sqrt_h = 0.0003\ndeclare_arw_in_session = true\n",
    )
    .unwrap();
    let out = dir.join(format!("clean-{seed}"));
    let o = nb(&[
        "simulate",
        "--out",
        out.to_str().unwrap(),
        "--scenario",
        scenario.to_str().unwrap(),
        "--duration-s",
        "120",
        "--seed",
        seed,
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    out
}

/// A copy of session `src` named `name` whose samples.csv lines (1-based, header = 1) are
/// edited by `edit` (None deletes the line).
fn edited(src: &Path, name: &str, mut edit: impl FnMut(usize, &str) -> Option<String>) -> PathBuf {
    let dst = src.with_file_name(name);
    std::fs::create_dir(&dst).unwrap();
    std::fs::copy(src.join("session.toml"), dst.join("session.toml")).unwrap();
    let text = std::fs::read_to_string(src.join("samples.csv")).unwrap();
    let mut out = String::with_capacity(text.len());
    for (i, l) in text.lines().enumerate() {
        if let Some(l) = edit(i + 1, l) {
            out.push_str(&l);
            out.push('\n');
        }
    }
    std::fs::write(dst.join("samples.csv"), out).unwrap();
    dst
}

/// Replace field `col` (0 t_s, 1 angle_deg, 2 counts) of a row.
fn with_field(line: &str, col: usize, f: impl Fn(&str) -> String) -> String {
    let mut v: Vec<String> = line.split(',').map(str::to_owned).collect();
    v[col] = f(&v[col]);
    v.join(",")
}

/// `solve --json` of a session: azimuth (deg), σ (arcsec), warnings.
fn solve_json(dir: &Path, extra: &[&str]) -> (f64, f64, Vec<String>, String) {
    let mut args = vec!["solve", dir.to_str().unwrap(), "--json"];
    args.extend_from_slice(extra);
    let o = nb(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let warnings = v["warnings"]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| w.as_str().unwrap().to_owned())
        .collect();
    (
        v["azimuth_deg"].as_f64().unwrap(),
        v["azimuth_sigma_arcsec"].as_f64().unwrap(),
        warnings,
        stderr(&o),
    )
}

fn arcsec_between(a: f64, b: f64) -> f64 {
    ((a - b + 180.0).rem_euclid(360.0) - 180.0) * 3600.0
}

#[test]
fn solve_refuses_a_cut_count_at_its_line_and_repairs_it_when_asked() {
    let tmp = tempfile::tempdir().unwrap();
    let clean = simulate(tmp.path(), "21");
    let (az_clean, sigma, _, _) = solve_json(&clean, &[]);
    // The fault: one count cut from 39 (or 38) to 3, mid-file.
    let cut = edited(&clean, "cut", |n, l| {
        Some(if n == 64_321 {
            with_field(l, 2, |_| "3".into())
        } else {
            l.to_owned()
        })
    });
    let o = nb(&["solve", cut.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("samples.csv:64321: key `counts`"), "{e}");
    assert!(e.contains("1 gross outlier(s)"), "{e}");
    assert!(e.contains("count-outlier: 3 pulses"), "{e}");
    assert!(e.contains("--repair-outliers"), "{e}");
    assert!(o.stdout.is_empty(), "no azimuth is printed");

    let (az, sigma_fixed, warnings, err) = solve_json(&cut, &["--repair-outliers"]);
    let w = warnings
        .iter()
        .find(|w| w.contains("samples.csv:64321"))
        .unwrap_or_else(|| panic!("{warnings:?}"));
    assert!(w.contains("count-outlier") && w.contains("repaired"), "{w}");
    assert!(
        err.contains("samples.csv:64321"),
        "warned on stderr too: {err}"
    );
    let diff = arcsec_between(az, az_clean);
    assert!(diff.abs() < 0.25 * sigma, "{diff}″ (σ {sigma}″)");
    assert!((sigma_fixed / sigma - 1.0).abs() < 0.05);
}

#[test]
fn solve_names_every_fault_and_repairs_them_all() {
    let tmp = tempfile::tempdir().unwrap();
    let clean = simulate(tmp.path(), "22");
    let (az_clean, sigma, _, _) = solve_json(&clean, &[]);
    // A doubled count (line 20 002), an angle glitch of 0.01° (line 40 002), a row deleted
    // (line 60 002: the row after it takes its line), a clock step of half a period (from line
    // 80 002 on).
    let bad = edited(&clean, "bad", |n, l| match n {
        20_002 => Some(with_field(l, 2, |c| {
            (c.parse::<i64>().unwrap() * 2).to_string()
        })),
        40_002 => Some(with_field(l, 1, |a| {
            (a.parse::<f64>().unwrap() + 0.01).to_string()
        })),
        60_002 => None,
        n if n >= 80_003 => Some(with_field(l, 0, |t| {
            (t.parse::<f64>().unwrap() + 0.0005).to_string()
        })),
        _ => Some(l.to_owned()),
    });
    let o = nb(&["solve", bad.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("4 gross outlier(s)"), "{e}");
    for want in [
        "samples.csv:20002: key `counts`",
        "line 20002 count-outlier",
        "line 40002 sample-glitch",
        "line 60002 count-outlier",
        "after a step of 2 periods",
        "line 80002 time-step",
    ] {
        assert!(e.contains(want), "{want}: {e}");
    }
    let (az, _, warnings, _) = solve_json(&bad, &["--repair-outliers"]);
    for line in [20_002, 40_002, 60_002, 80_002] {
        assert!(
            warnings
                .iter()
                .any(|w| w.contains(&format!("samples.csv:{line} ")) && w.contains("repaired")),
            "{line}: {warnings:?}"
        );
    }
    let diff = arcsec_between(az, az_clean);
    assert!(diff.abs() < 0.25 * sigma, "{diff}″ (σ {sigma}″)");
}

/// A frame lost on the way (the counter is cumulative: the next row holds its pulses) is a
/// gap: solved, with a note, not refused.
#[test]
fn solve_takes_a_lost_frame_as_a_gap() {
    let tmp = tempfile::tempdir().unwrap();
    let clean = simulate(tmp.path(), "23");
    let (az_clean, sigma, _, _) = solve_json(&clean, &[]);
    let mut lost = 0i64;
    let gap = edited(&clean, "gap", |n, l| match n {
        50_000 => {
            lost = l.split(',').nth(2).unwrap().parse().unwrap();
            None
        }
        50_001 => Some(with_field(l, 2, |c| {
            (c.parse::<i64>().unwrap() + lost).to_string()
        })),
        _ => Some(l.to_owned()),
    });
    let (az, _, warnings, _) = solve_json(&gap, &[]);
    assert!(
        warnings
            .iter()
            .any(|w| w.contains("1 gap(s)") && w.contains("samples.csv:50000 ")),
        "{warnings:?}"
    );
    assert!(arcsec_between(az, az_clean).abs() < 0.25 * sigma);
}

/// The shipped simulated bench, with an optional edit of every run's samples.
struct Faulty {
    edit: fn(usize, &mut northbench::session::Sample),
}

impl northbench::procedure::Acquirer for Faulty {
    fn describe(&self) -> String {
        "simulator with a bad row".into()
    }
    fn record_run(
        &mut self,
        plan: &northbench::procedure::RunPlan,
        dir: &Path,
        _stop: &northbench::stop::StopToken,
    ) -> Result<northbench::procedure::RunRecording, northbench::procedure::ProcedureError> {
        let mut sc = SimAcquirer::default_world();
        sc.turntable.direction = plan.direction;
        sc.sampling.duration_s = plan.duration_s;
        let mut w = northbench::session::SessionWriter::create(dir, &sc.session_meta())?;
        for (i, s) in northbench::simulate::Simulator::new(&sc).enumerate() {
            let mut x = s.sample();
            (self.edit)(i, &mut x);
            w.push(&x).unwrap();
        }
        w.finish(None).unwrap();
        Ok(northbench::procedure::RunRecording {
            samples: 0,
            ..Default::default()
        })
    }
}

fn smoke_profile(dir: &Path, on_event: &str) -> (Profile, RunContext) {
    let cal = Path::new(env!("CARGO_MANIFEST_DIR")).join("calibrations");
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("profiles/ci-smoke.toml"),
    )
    .unwrap()
    .replace("\"../calibrations/", &format!("\"{}/", cal.display()));
    let p = dir.join(format!("{on_event}.toml"));
    std::fs::write(
        &p,
        format!("{text}\n[integrity]\non_event = \"{on_event}\"\nmax_events = 5\n"),
    )
    .unwrap();
    let ctx = RunContext {
        profile_path: p.clone(),
        dut_serial: Some("NF-0001".into()),
        operator: Some("test".into()),
        station: Some("ci".into()),
        non_interactive: true,
        ..Default::default()
    };
    (Profile::read(&p).unwrap(), ctx)
}

/// Six pulses too few at row 12 000 (line 12 002): within the integrity scan's 10-pulse
/// mismatch tolerance, 14σ for the outlier scan.
fn six_short(i: usize, s: &mut northbench::session::Sample) {
    if i == 12_000 {
        s.counts -= 6;
    }
}

#[test]
fn a_run_with_a_bad_row_is_solved_repaired_under_mark_and_stopped_under_abort() {
    let tmp = tempfile::tempdir().unwrap();
    let (profile, ctx) = smoke_profile(tmp.path(), "mark");
    let clean = run_procedure(
        &profile,
        &mut Faulty { edit: |_, _| {} },
        &ctx,
        &tmp.path().join("clean"),
    )
    .unwrap();
    let marked = run_procedure(
        &profile,
        &mut Faulty { edit: six_short },
        &ctx,
        &tmp.path().join("mark"),
    )
    .unwrap();
    assert!(marked.error.is_none(), "{:?}", marked.error);
    assert_eq!(marked.runs.len(), 2);
    for (c, m) in clean.runs.iter().zip(&marked.runs) {
        assert!(c.integrity_notes.is_empty(), "{:?}", c.integrity_notes);
        let note = m
            .integrity_notes
            .iter()
            .find(|n| n.contains("samples.csv:12002"))
            .unwrap_or_else(|| panic!("{:?}", m.integrity_notes));
        assert!(
            note.contains("count-outlier") && note.contains("repaired"),
            "{note}"
        );
        let diff = arcsec_between(m.azimuth_deg, c.azimuth_deg);
        assert!(
            diff.abs() < 0.25 * c.azimuth_sigma_arcsec,
            "{diff}″ (σ {}″)",
            c.azimuth_sigma_arcsec
        );
    }

    let (profile, ctx) = smoke_profile(tmp.path(), "abort");
    let stopped = run_procedure(
        &profile,
        &mut Faulty { edit: six_short },
        &ctx,
        &tmp.path().join("abort"),
    )
    .unwrap();
    assert_eq!(stopped.outcome, Outcome::Error);
    let e = stopped.error.as_deref().unwrap();
    assert!(
        e.contains("run 1") && e.contains("samples.csv:12002"),
        "{e}"
    );
    assert!(e.contains("count-outlier"), "{e}");
    assert!(
        tmp.path().join("abort/run-01/samples.csv").exists(),
        "the data is kept"
    );
}
