//! Procedures end to end on the embedded simulator: acceptance passes and fails as it should,
//! replays are bit-identical, calibration profiles write a calibration, profiles with errors
//! are refused with file, line and key.

use northbench::model::EncoderError;
use northbench::procedure::profile::Profile;
use northbench::procedure::record::Outcome;
use northbench::procedure::{run_procedure, ReplayAcquirer, RunContext, SimAcquirer};
use std::path::{Path, PathBuf};
use std::process::Command;

fn shipped(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("profiles")
        .join(name)
}

fn ctx(profile: &Path) -> RunContext {
    RunContext {
        profile_path: profile.to_owned(),
        dut_serial: Some("NF-0001".into()),
        operator: Some("test".into()),
        station: Some("ci".into()),
        non_interactive: true,
    }
}

fn sim() -> SimAcquirer {
    SimAcquirer {
        world: SimAcquirer::default_world(),
    }
}

#[test]
fn every_shipped_profile_reads() {
    for f in [
        "acceptance.toml",
        "multi-position.toml",
        "turntable-calibration.toml",
        "ci-smoke.toml",
    ] {
        Profile::read(&shipped(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
    }
}

#[test]
fn smoke_acceptance_passes_on_the_simulator_and_replays_bit_identically() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rec");
    let p = shipped("ci-smoke.toml");
    let profile = Profile::read(&p).unwrap();
    let rec = run_procedure(&profile, &mut sim(), &ctx(&p), &out).unwrap();
    assert_eq!(rec.outcome, Outcome::Pass, "{:#?}", rec.phases);
    assert_eq!(rec.runs.len(), 2);
    assert_eq!(rec.runs[0].direction, "cw");
    assert_eq!(rec.runs[1].direction, "ccw");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("record.json")).unwrap()).unwrap();
    assert_eq!(json["outcome"], "PASS");
    assert_eq!(json["dut_serial"], "NF-0001");
    for key in [
        "station",
        "operator",
        "devices",
        "profile",
        "software_version",
        "start_utc",
        "end_utc",
        "phases",
    ] {
        assert!(!json[key].is_null(), "record lacks {key}");
    }
    let m = &json["phases"].as_array().unwrap().last().unwrap()["measurements"][0];
    for key in ["name", "value", "unit", "limit", "outcome"] {
        assert!(!m[key].is_null(), "measurement lacks {key}");
    }
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("<svg") && html.contains("PASS"));
    assert!(html.contains("Residuals against angle"));
    assert_eq!(rec.runs[0].residual_profile.len(), 72);
    // Each run is a session in the interchange format, marked complete.
    let s = northbench::session::SessionMeta::read(&out.join("run-01")).unwrap();
    assert!(s.is_complete());

    let replay_out = dir.path().join("replay");
    let mut acq = ReplayAcquirer {
        source: out.clone(),
    };
    let again = run_procedure(&profile, &mut acq, &ctx(&p), &replay_out).unwrap();
    for (a, b) in rec.runs.iter().zip(&again.runs) {
        assert_eq!(
            a.azimuth_deg.to_bits(),
            b.azimuth_deg.to_bits(),
            "replay differs"
        );
    }
    // A recording is never overwritten.
    assert!(run_procedure(&profile, &mut sim(), &ctx(&p), &out).is_err());
}

#[test]
fn a_reference_ten_degrees_off_fails() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("off.toml");
    let text = std::fs::read_to_string(shipped("ci-smoke.toml")).unwrap();
    std::fs::write(
        &p,
        text.replace(
            "reference_azimuth_deg = 226.540",
            "reference_azimuth_deg = 236.540",
        ),
    )
    .unwrap();
    let out = dir.path().join("rec");
    let o = Command::new(env!("CARGO_BIN_EXE_northbench"))
        .args(["run", p.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(
        o.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("record.json")).unwrap()).unwrap();
    assert_eq!(json["outcome"], "FAIL");
}

#[test]
fn multi_position_non_interactive_and_interactive_without_an_answer() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("mp.toml");
    let text = std::fs::read_to_string(shipped("multi-position.toml")).unwrap();
    std::fs::write(&p, text.replace("duration_s = 300.0", "duration_s = 72.0")).unwrap();
    let profile = Profile::read(&p).unwrap();
    let rec = run_procedure(&profile, &mut sim(), &ctx(&p), &dir.path().join("a")).unwrap();
    assert_eq!(rec.runs.len(), 4);
    for r in &rec.runs {
        let e = r.error_arcsec.unwrap();
        assert!(e.abs() < 200.0, "base {}: {e}″", r.base_angle_deg);
    }
    assert_ne!(rec.outcome, Outcome::Fail);
    // Interactive with stdin closed: aborted (exit 3), with a message saying what to do.
    let o = Command::new(env!("CARGO_BIN_EXE_northbench"))
        .args([
            "run",
            p.to_str().unwrap(),
            "--out",
            dir.path().join("b").to_str().unwrap(),
        ])
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--non-interactive"));
}

#[test]
fn calibration_profile_writes_a_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("cal.toml");
    let text = std::fs::read_to_string(shipped("turntable-calibration.toml")).unwrap();
    std::fs::write(&p, text.replace("duration_s = 600.0", "duration_s = 180.0")).unwrap();
    let profile = Profile::read(&p).unwrap();
    let mut world = SimAcquirer::default_world();
    world.encoder.error = EncoderError::paper_eq12();
    let out = dir.path().join("rec");
    let rec = run_procedure(&profile, &mut SimAcquirer { world }, &ctx(&p), &out).unwrap();
    let cal =
        northbench::calibration::CalibrationFile::read(&out.join("calibration.toml")).unwrap();
    let h1 = cal.encoder_error.harmonics[0];
    assert!(
        (h1.sin_arcsec + 2.2607).abs() < 0.01 && (h1.cos_arcsec + 0.8042).abs() < 0.01,
        "{h1:?}"
    );
    assert_eq!(cal.encoder_error.a0_arcsec, 0.0);
    assert_ne!(rec.outcome, Outcome::Fail, "{:#?}", rec.phases);
    assert!(std::fs::read_to_string(out.join("report.html"))
        .unwrap()
        .contains("Calibration curve"));
    // Uncompensated eq. 12 shows in the residuals against angle as f(α) itself, less what the
    // fit absorbed (its first harmonic goes into the Earth term): the profile follows the
    // k ≥ 2 part of eq. 12 (peak to peak ≈ 5″).
    let truth = EncoderError::paper_eq12();
    let k2plus = |a_deg: f64| {
        let a = a_deg.to_radians();
        truth
            .harmonics
            .iter()
            .filter(|h| h.k >= 2)
            .map(|h| h.sin_arcsec * (h.k as f64 * a).sin() + h.cos_arcsec * (h.k as f64 * a).cos())
            .sum::<f64>()
    };
    let profile = &rec.runs[0].residual_profile;
    assert_eq!(profile.len(), 72);
    for (a, r) in profile {
        assert!(
            (r - k2plus(*a)).abs() < 0.6,
            "at {a}°: residual {r}″ vs eq. 12 (k ≥ 2) {}″",
            k2plus(*a)
        );
    }
}

#[test]
fn profile_errors_name_file_line_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.toml");
    let base = std::fs::read_to_string(shipped("ci-smoke.toml")).unwrap();
    let cases = [
        (
            base.replace("rate_dps = 10.0", "rate_dps = 10.0\nspeed_rpm = 2"),
            "speed_rpm",
        ),
        (
            base.replace(
                "{ max = 600.0, marginal = 400.0 }",
                "{ max = 600.0, marginal = 900.0 }",
            ),
            "limits.azimuth_error_arcsec",
        ),
        (
            base.replace("reference_azimuth_deg = 226.540\n", ""),
            "site.reference_azimuth_deg",
        ),
        (
            base.replace("duration_s = 36.0", "duration_s = \"36 s\""),
            "duration_s",
        ),
        (
            base.replace("directions = \"alternate\"", "directions = \"both\""),
            "directions",
        ),
    ];
    for (text, key) in cases {
        std::fs::write(&p, text).unwrap();
        let e = Profile::read(&p).unwrap_err();
        assert_eq!(e.key.as_deref(), Some(key), "{e}");
        assert!(e.to_string().starts_with(p.to_str().unwrap()), "{e}");
    }
}
