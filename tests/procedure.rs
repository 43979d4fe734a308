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

/// A shipped profile's text, its relative calibration path made absolute so that the text can
/// be written anywhere.
fn shipped_text(name: &str) -> String {
    let cal = Path::new(env!("CARGO_MANIFEST_DIR")).join("calibrations");
    std::fs::read_to_string(shipped(name))
        .unwrap()
        .replace("\"../calibrations/", &format!("\"{}/", cal.display()))
}

fn ctx(profile: &Path) -> RunContext {
    RunContext {
        profile_path: profile.to_owned(),
        dut_serial: Some("NF-0001".into()),
        operator: Some("test".into()),
        station: Some("ci".into()),
        non_interactive: true,
        stop: Default::default(),
        ..Default::default()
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
    let text = shipped_text("ci-smoke.toml");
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
    let text = shipped_text("multi-position.toml");
    std::fs::write(&p, text.replace("duration_s = 300.0", "duration_s = 72.0")).unwrap();
    let profile = Profile::read(&p).unwrap();
    let rec = run_procedure(&profile, &mut sim(), &ctx(&p), &dir.path().join("a")).unwrap();
    assert_eq!(rec.runs.len(), 4);
    for r in &rec.runs {
        let e = r.error_arcsec.unwrap();
        assert!(e.abs() < 200.0, "base {}: {e}″", r.base_angle_deg);
    }
    assert!(
        matches!(rec.outcome, Outcome::Pass | Outcome::Marginal),
        "{:?}",
        rec.outcome
    );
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
    let text = shipped_text("turntable-calibration.toml");
    std::fs::write(&p, text.replace("duration_s = 600.0", "duration_s = 180.0")).unwrap();
    let profile = Profile::read(&p).unwrap();
    let mut world = SimAcquirer::default_world();
    world.encoder.error = EncoderError::paper_eq12();
    let out = dir.path().join("rec");
    let rec = run_procedure(&profile, &mut SimAcquirer { world }, &ctx(&p), &out).unwrap();
    let cal =
        northbench::calibration::CalibrationFile::read(&out.join("calibration.toml")).unwrap();
    let h1 = cal.encoder_error.harmonics[0];
    let sg = cal.metadata.as_ref().unwrap().harmonic_sigmas[0];
    assert!(sg.sin_sigma_arcsec < 0.03, "{sg:?}");
    assert!(
        (h1.sin_arcsec + 2.2607).abs() < 4.0 * sg.sin_sigma_arcsec,
        "{h1:?} ± {sg:?}"
    );
    assert!(
        (h1.cos_arcsec + 0.8042).abs() < 4.0 * sg.cos_sigma_arcsec,
        "{h1:?} ± {sg:?}"
    );
    assert_eq!(cal.encoder_error.a0_arcsec, 0.0);
    assert!(
        matches!(rec.outcome, Outcome::Pass | Outcome::Marginal),
        "{:#?}",
        rec.phases
    );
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
    let base = shipped_text("ci-smoke.toml");
    let line_of = |text: &str, needle: &str| {
        text.lines()
            .position(|l| l.contains(needle))
            .map(|i| i + 1)
            .unwrap_or_else(|| panic!("{needle} not in the profile"))
    };
    let tilted = format!(
        "{base}\n[tilt]\nx_arcsec = 4000.0\ny_arcsec = 1.0\nmeasured_utc = \"2026-12-01\"\n"
    );
    let cases = [
        (
            base.replace("rate_dps = 10.0", "rate_dps = 10.0\nspeed_rpm = 2"),
            "speed_rpm",
            "speed_rpm",
        ),
        (
            base.replace(
                "{ max = 600.0, marginal = 400.0 }",
                "{ max = 600.0, marginal = 900.0 }",
            ),
            "limits.azimuth_error_arcsec",
            "marginal = 900.0",
        ),
        (
            base.replace("reference_azimuth_deg = 226.540\n", ""),
            "site.reference_azimuth_deg",
            "[site]",
        ),
        (
            base.replace("duration_s = 36.0", "duration_s = \"36 s\""),
            "duration_s",
            "duration_s",
        ),
        (
            base.replace("directions = \"alternate\"", "directions = \"both\""),
            "directions",
            "directions",
        ),
        (
            base.replace("rate_dps = 10.0", "rate_dps = 1000.0"),
            "runs.rate_dps",
            "rate_dps = 1000.0",
        ),
        (tilted.clone(), "tilt.x_arcsec", "x_arcsec = 4000.0"),
        (
            tilted.replace(
                "x_arcsec = 4000.0\ny_arcsec = 1.0",
                "x_arcsec = 3000.0\ny_arcsec = 3000.0",
            ),
            "tilt",
            "[tilt]",
        ),
    ];
    for (text, key, on_line) in cases {
        std::fs::write(&p, &text).unwrap();
        let e = Profile::read(&p).unwrap_err();
        assert_eq!(e.key.as_deref(), Some(key), "{e}");
        assert_eq!(e.line, Some(line_of(&text, on_line)), "{e}");
        assert!(e.to_string().starts_with(p.to_str().unwrap()), "{e}");
    }
}

mod parser_fuzz {
    use northbench::procedure::profile::Profile;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]
        /// Arbitrary edits of a valid profile never panic the reader: they parse or give an error
        /// that names the file.
        #[test]
        fn profile_reader_never_panics(cut in 0usize..1200, junk in "[ -~\n]{0,40}") {
            let base = super::shipped_text("acceptance.toml");
            let cut = cut.min(base.len());
            let cut = (0..=cut).rev().find(|&i| base.is_char_boundary(i)).unwrap_or(0);
            let text = format!("{}{}{}", &base[..cut], junk, &base[cut..]);
            let dir = tempfile::tempdir().unwrap();
            let p = dir.path().join("p.toml");
            std::fs::write(&p, text).unwrap();
            if let Err(e) = Profile::read(&p) {
                prop_assert!(e.to_string().starts_with(p.to_str().unwrap()));
            }
        }
    }
}

/// An acquirer whose runs record too little to solve.
struct TooShort;

impl northbench::procedure::Acquirer for TooShort {
    fn describe(&self) -> String {
        "two samples per run".into()
    }
    fn record_run(
        &mut self,
        _plan: &northbench::procedure::RunPlan,
        dir: &Path,
        _stop: &northbench::stop::StopToken,
    ) -> Result<northbench::procedure::RunRecording, northbench::procedure::ProcedureError> {
        let meta = northbench::simulate::Scenario::default().session_meta();
        let mut w = northbench::session::SessionWriter::create(dir, &meta)?;
        for (t, a, c) in [(0.0, 0.0, 0), (0.001, 0.01, 38)] {
            w.push(&northbench::session::Sample {
                t_s: t,
                angle_deg: a,
                counts: c,
            })
            .unwrap();
        }
        w.finish(None).unwrap();
        Ok(northbench::procedure::RunRecording {
            stream_events: Vec::new(),
            samples: 2,
            ..Default::default()
        })
    }
}

#[test]
fn a_run_that_cannot_be_solved_still_gets_a_record() {
    let dir = tempfile::tempdir().unwrap();
    let p = shipped("ci-smoke.toml");
    let profile = Profile::read(&p).unwrap();
    let out = dir.path().join("rec");
    let rec = run_procedure(&profile, &mut TooShort, &ctx(&p), &out).unwrap();
    assert_eq!(rec.outcome, Outcome::Error);
    assert!(
        rec.error.as_deref().unwrap().contains("samples"),
        "{:?}",
        rec.error
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("record.json")).unwrap()).unwrap();
    assert_eq!(json["outcome"], "ERROR");
    assert!(
        out.join("run-01/samples.csv").exists(),
        "the recording is kept"
    );
    assert!(
        out.join("profile.toml").exists(),
        "the profile is kept with the record"
    );
}

#[test]
fn a_profile_at_another_latitude_than_the_bench_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("lat.toml");
    let text = shipped_text("ci-smoke.toml");
    std::fs::write(
        &p,
        text.replace("latitude_deg = 28.2", "latitude_deg = 45.0"),
    )
    .unwrap();
    let profile = Profile::read(&p).unwrap();
    let e = run_procedure(&profile, &mut sim(), &ctx(&p), &dir.path().join("rec")).unwrap_err();
    assert!(e.to_string().contains("site.latitude_deg"), "{e}");
}

/// The simulator, with one RLG frame counted twice in every run (row 2001 gets 40 extra pulses).
struct Glitchy;

impl northbench::procedure::Acquirer for Glitchy {
    fn describe(&self) -> String {
        "simulator with a duplicated frame".into()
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
            if i == 2000 {
                x.counts += 40;
            }
            w.push(&x).unwrap();
        }
        w.finish(None).unwrap();
        Ok(northbench::procedure::RunRecording {
            stream_events: Vec::new(),
            samples: 0,
            ..Default::default()
        })
    }
}

#[test]
fn integrity_policy_marks_or_aborts_and_says_where() {
    let dir = tempfile::tempdir().unwrap();
    let base = shipped_text("ci-smoke.toml");
    let mark = dir.path().join("mark.toml");
    std::fs::write(
        &mark,
        format!("{base}\n[integrity]\non_event = \"mark\"\nmax_events = 5\n"),
    )
    .unwrap();
    let profile = Profile::read(&mark).unwrap();
    let rec = run_procedure(&profile, &mut Glitchy, &ctx(&mark), &dir.path().join("a")).unwrap();
    // Marked, not stopped: both runs are solved (a 40-pulse glitch moves a 36-s azimuth a lot,
    // so the limits may fail it; that is the limits' call, not the integrity policy's).
    assert!(rec.error.is_none(), "{:?}", rec.error);
    assert_eq!(rec.runs.len(), 2);
    assert!(
        rec.runs[0].integrity_notes[0].contains("samples.csv:2002"),
        "{:?}",
        rec.runs[0].integrity_notes
    );
    assert!(rec.runs[0].integrity_notes[0].contains("angle-count-mismatch"));

    let abort = dir.path().join("abort.toml");
    std::fs::write(
        &abort,
        format!("{base}\n[integrity]\non_event = \"abort\"\n"),
    )
    .unwrap();
    let profile = Profile::read(&abort).unwrap();
    let rec = run_procedure(&profile, &mut Glitchy, &ctx(&abort), &dir.path().join("b")).unwrap();
    assert_eq!(rec.outcome, Outcome::Error);
    assert!(
        rec.error.as_deref().unwrap().contains("samples.csv:2002"),
        "{:?}",
        rec.error
    );
    assert!(
        dir.path().join("b/run-01/samples.csv").exists(),
        "the data is kept"
    );
}

#[test]
fn sessions_carry_provenance_and_device_runs_keep_raw_frames() {
    let dir = tempfile::tempdir().unwrap();
    let p = shipped("ci-smoke.toml");
    let profile = Profile::read(&p).unwrap();
    let out = dir.path().join("sim");
    run_procedure(&profile, &mut sim(), &ctx(&p), &out).unwrap();
    let meta = northbench::session::SessionMeta::read(&out.join("run-01")).unwrap();
    let run = meta.run.unwrap();
    assert_eq!(run.operator.as_deref(), Some("test"));
    assert_eq!(run.dut_serial.as_deref(), Some("NF-0001"));
    assert_eq!(run.outcome.as_deref(), Some("recorded"));
    assert!(run.profile.unwrap().contains("ci smoke"));
    assert!(run.started_utc.is_some() && run.ended_utc.is_some() && run.devices.is_some());

    // Through the device layer (devices/sim.toml): the raw CAN frames are kept as a candump log.
    let devices = Path::new(env!("CARGO_MANIFEST_DIR")).join("devices/sim.toml");
    let mut acq = northbench::procedure::acquirer_for_device_file(&devices).unwrap();
    let out = dir.path().join("dev");
    let rec = run_procedure(&profile, acq.as_mut(), &ctx(&p), &out).unwrap();
    assert!(rec.error.is_none(), "{:?}", rec.error);
    let log = out.join("run-01").join(northbench::procedure::RAW_CAN_LOG);
    let text = std::fs::read_to_string(&log).unwrap();
    let frames = northbench::device::replay::read_candump(text.as_bytes(), "log").unwrap();
    let tt_log = std::fs::read_to_string(
        out.join("run-01")
            .join(northbench::procedure::TURNTABLE_LOG),
    )
    .unwrap();
    let records: Vec<_> = tt_log
        .lines()
        .filter_map(|l| northbench::device::replay::TurntableRecord::parse(l).unwrap())
        .collect();
    assert!(
        !records.is_empty(),
        "the turntable log records the answers used"
    );
    assert!(
        frames.len() as u64 >= rec.runs[0].samples,
        "{} frames for {} samples",
        frames.len(),
        rec.runs[0].samples
    );
}

/// A profile naming a DUT file and a level reading: every run's session carries them, each
/// solve uses the DUT's ARW (noise source "characterized") and compensates the tilt, the
/// record keeps the DUT file's copy with its hash and says so per run, and the replay (from
/// the record alone) gives the same azimuths. A DUT file of another unit is refused before
/// anything is recorded.
#[test]
fn a_dut_file_and_a_level_reading_reach_every_solve_and_the_record() {
    let dir = tempfile::tempdir().unwrap();
    // The bench leans 60″ towards 90° from north; it has no inclinometer, the technician
    // read it with a level: towards encoder angle 90° − φ.
    let mut world = SimAcquirer::default_world();
    world.rlg.declare_arw_in_session = false;
    world.turntable.tilt_arcsec = 60.0;
    world.turntable.tilt_azimuth_deg = 90.0;
    world.turntable.declare_tilt_in_session = false;
    let beta = (90.0 - world.site.azimuth_deg).to_radians();
    let (x, y) = (60.0 * beta.cos(), 60.0 * beta.sin());
    let dut = |serial: &str| {
        format!(
            "[dut]\nserial = \"{serial}\"\ncharacterized_utc = \"2026-12-01\"\n[noise]\narw_deg_per_sqrt_h = 0.00031\narw_sigma_deg_per_sqrt_h = 0.00001\n"
        )
    };
    std::fs::write(dir.path().join("dut.toml"), dut("NF-0001")).unwrap();
    std::fs::write(dir.path().join("other.toml"), dut("NF-0002")).unwrap();
    let text = shipped_text("ci-smoke.toml")
        .replace("[procedure]\n", "[procedure]\ndut_file = \"dut.toml\"\n")
        + &format!(
            "\n[positions]\nbase_angles_deg = [0.0, 180.0]\n\n[tilt]\nx_arcsec = {x}\ny_arcsec = {y}\nmeasured_utc = \"2026-12-15\"\n"
        );
    let p = dir.path().join("p.toml");
    std::fs::write(&p, &text).unwrap();
    let profile = Profile::read(&p).unwrap();
    let out = dir.path().join("rec");
    let mut acq = SimAcquirer {
        world: world.clone(),
    };
    let rec = run_procedure(&profile, &mut acq, &ctx(&p), &out).unwrap();
    assert_eq!(rec.dut_file.as_deref(), Some("applied-dut.toml"));
    assert_eq!(rec.dut_sha256.as_ref().map(String::len), Some(64));
    assert_eq!(rec.runs.len(), 4);
    assert_eq!(rec.runs[3].base_angle_deg, 180.0);
    for r in &rec.runs {
        assert_eq!(
            r.noise_source.as_deref(),
            Some("characterized"),
            "run {}",
            r.run
        );
        assert!((r.arw_deg_per_sqrt_h.unwrap() / 0.00031 - 1.0).abs() < 1e-12);
        let tilt = r.tilt.as_deref().unwrap();
        assert!(
            tilt.starts_with("compensated") && tilt.contains("(level)"),
            "{tilt}"
        );
        // The compensation moved the azimuth by −τ·tanL·sin 90° = −32.2″ at every base angle
        // (the lean is the floor's, towards 90° from north whatever the base; the map's shift
        // on the fit, whatever the noise did to it).
        let moved: f64 = tilt
            .split("moved ")
            .nth(1)
            .unwrap()
            .trim_end_matches('″')
            .parse()
            .unwrap();
        let expected = -60.0 * 28.2f64.to_radians().tan();
        assert!(
            (moved - expected).abs() < 1.0,
            "{tilt}: expected {expected:.2}″"
        );
        let s = northbench::session::SessionMeta::read(&out.join(&r.session)).unwrap();
        let c = s
            .characterization
            .expect("[characterization] in the session");
        assert_eq!(
            (c.dut_serial.as_str(), c.arw_deg_per_sqrt_h),
            ("NF-0001", 0.00031)
        );
        // The floor's lean, read at base 0, seen from the base turned by b: towards β − b.
        let t = s.tilt.expect("[tilt] in the session");
        let (sb, cb) = r.base_angle_deg.to_radians().sin_cos();
        let (xb, yb) = (x * cb + y * sb, -x * sb + y * cb);
        assert!(
            (t.x_arcsec - xb).abs() < 1e-9 && (t.y_arcsec - yb).abs() < 1e-9,
            "base {}°: {t:?}",
            r.base_angle_deg
        );
        assert_eq!(t.measured_utc.as_deref(), Some("2026-12-15"));
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("record.json")).unwrap()).unwrap();
    assert_eq!(json["dut_file"], "applied-dut.toml");
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("0.00031 (characterized)") && html.contains("(level)"));

    let replay_out = dir.path().join("replay");
    let again =
        northbench::procedure::replay_procedure(&out, &replay_out, &Default::default()).unwrap();
    for (a, b) in rec.runs.iter().zip(&again.runs) {
        assert_eq!(a.azimuth_deg.to_bits(), b.azimuth_deg.to_bits());
        assert_eq!(b.noise_source.as_deref(), Some("characterized"));
    }

    // Another unit's characterization: refused, nothing recorded.
    let wrong = dir.path().join("wrong.toml");
    std::fs::write(&wrong, text.replace("\"dut.toml\"", "\"other.toml\"")).unwrap();
    let wrong_profile = Profile::read(&wrong).unwrap();
    let out2 = dir.path().join("rec2");
    let e = run_procedure(&wrong_profile, &mut acq, &ctx(&wrong), &out2).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("other.toml") && msg.contains("dut.serial") && msg.contains("NF-0002"),
        "{msg}"
    );
    assert!(!out2.exists());
}
