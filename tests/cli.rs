//! The `northbench` binary as a technician uses it: exit codes, messages, JSON.

use std::path::Path;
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

fn simulate(dir: &Path, extra: &[&str]) {
    let mut args = vec![
        "simulate",
        "--out",
        dir.to_str().unwrap(),
        "--duration-s",
        "72",
    ];
    args.extend_from_slice(extra);
    let o = nb(&args);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn help_on_every_subcommand() {
    for sub in ["simulate", "solve", "calibrate", "reproduce"] {
        let o = nb(&[sub, "--help"]);
        assert!(o.status.success(), "{sub}");
        assert!(
            String::from_utf8_lossy(&o.stdout).contains("Usage"),
            "{sub}"
        );
    }
}

#[test]
fn simulate_then_solve_json() {
    let dir = tempfile::tempdir().unwrap();
    let s = dir.path().join("s");
    simulate(&s, &["--azimuth-deg", "100", "--seed", "3"]);
    let o = nb(&["solve", s.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let az = v["azimuth_deg"].as_f64().unwrap();
    assert!((az - 100.0).abs() * 3600.0 < 10.0, "{az}");
    assert!(v["azimuth_sigma_arcsec"].as_f64().unwrap() > 0.0);
    assert_eq!(v["method"], "gls");
    assert_eq!(v["samples"], 72001);
    let o = nb(&["solve", s.to_str().unwrap(), "--method", "paper", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["method"], "paper");
    // A second simulate into the same place is refused: recordings are never overwritten.
    let o = nb(&["simulate", "--out", s.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("never overwrites"), "{}", stderr(&o));
}

#[test]
fn bad_input_exits_2_naming_file_line_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let s = dir.path().join("s");
    simulate(&s, &[]);
    let toml = s.join("session.toml");
    let text = std::fs::read_to_string(&toml).unwrap();
    std::fs::write(&toml, text.replace("latitude_deg", "latitude")).unwrap();
    let o = nb(&["solve", s.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(
        e.contains("session.toml:") && e.contains("`latitude`"),
        "{e}"
    );

    std::fs::write(&toml, text).unwrap();
    let csv = s.join("samples.csv");
    let mut rows = std::fs::read_to_string(&csv).unwrap();
    rows = rows.replacen("\n0.002,", "\n0.002,abc", 1);
    std::fs::write(&csv, rows).unwrap();
    let o = nb(&["solve", s.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(
        e.contains("samples.csv:4") && e.contains("angle_deg"),
        "{e}"
    );

    let o = nb(&["solve", dir.path().join("nowhere").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("not a directory"));

    let sc = dir.path().join("scenario.toml");
    std::fs::write(&sc, "[turntable]\nrate_dps = 10.0\nrate_rpm = 3\n").unwrap();
    let o = nb(&[
        "simulate",
        "--out",
        dir.path().join("x").to_str().unwrap(),
        "--scenario",
        sc.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(
        e.contains("scenario.toml:3") && e.contains("rate_rpm"),
        "{e}"
    );
}

#[test]
fn a_cut_short_recording_still_solves_marked_incomplete() {
    let dir = tempfile::tempdir().unwrap();
    let s = dir.path().join("s");
    simulate(&s, &[]);
    let csv = s.join("samples.csv");
    let rows = std::fs::read_to_string(&csv).unwrap();
    std::fs::write(&csv, &rows[..rows.len() - 9]).unwrap(); // cut the last row in half
    let o = nb(&["solve", s.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["sessions"][0]["complete"], false);
    assert_eq!(v["samples"], 72000);
}

#[test]
fn calibrate_and_bidirectional_solve_from_the_command_line() {
    let dir = tempfile::tempdir().unwrap();
    let eq12 = Path::new(env!("CARGO_MANIFEST_DIR")).join("calibrations/paper-eq12.toml");
    let (cw, ccw) = (dir.path().join("cw"), dir.path().join("ccw"));
    simulate(&cw, &["--encoder-error", eq12.to_str().unwrap()]);
    simulate(
        &ccw,
        &[
            "--encoder-error",
            eq12.to_str().unwrap(),
            "--direction",
            "ccw",
            "--seed",
            "2",
        ],
    );
    let out = dir.path().join("cal.toml");
    let o = nb(&[
        "calibrate",
        cw.to_str().unwrap(),
        ccw.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--harmonics",
        "5",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["harmonics"].as_array().unwrap().len(), 5);
    assert_eq!(v["a0_observable"], false);
    let s1 = v["harmonics"][0]["sin_arcsec"].as_f64().unwrap();
    assert!((s1 + 2.2607).abs() < 0.01, "{s1}");
    assert!(v["harmonics"][0]["sin_sigma_arcsec"].as_f64().unwrap() > 0.0);
    assert!(std::fs::read_to_string(&out)
        .unwrap()
        .contains("not observable"));

    // The written file compensates a solve.
    let o = nb(&[
        "solve",
        cw.to_str().unwrap(),
        "--calibration",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(
        v["error_vs_reference_arcsec"].as_f64().unwrap().abs() < 30.0,
        "{v}"
    );

    // Jointly, both directions, no calibration: the first harmonic comes out of the solve.
    let o = nb(&[
        "solve",
        cw.to_str().unwrap(),
        ccw.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["encoder_harmonics"][0]["k"], 1);
    assert!(
        v["error_vs_reference_arcsec"].as_f64().unwrap().abs() < 30.0,
        "{v}"
    );
}
