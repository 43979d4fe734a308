//! A procedure recorded through the device layer (the sim devices of a device file) instead of
//! the core's embedded simulator: sessions are written, complete, and solve to the azimuth.
mod common;
use northbench::procedure::profile::Profile;
use northbench::procedure::record::Outcome;
use northbench::procedure::{acquirer_for_device_file, device_session_meta};
use northbench::procedure::{run_procedure, RunContext};
use std::path::Path;

#[test]
fn ci_smoke_procedure_over_the_sim_device_file() {
    let dir = tempfile::tempdir().unwrap();
    // The shipped sim bench: the paper's site and eq. 12 turntable, which the ci-smoke profile
    // compensates with calibrations/paper-eq12.toml.
    let devices = common::devices_dir().join("sim.toml");
    let file = northbench::device::file::DeviceFile::load(&devices).unwrap();
    let meta = device_session_meta(&file).unwrap();
    assert_eq!(meta.site.latitude_deg, 28.2);
    assert_eq!(
        meta.rlg.counter_width_bits, None,
        "sim without a frame layout states no width"
    );

    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("profiles")
        .join("ci-smoke.toml");
    let profile = Profile::read(&p).unwrap();
    let ctx = RunContext {
        profile_path: p.clone(),
        dut_serial: Some("NF-0002".into()),
        operator: Some("test".into()),
        station: Some("ci".into()),
        non_interactive: true,
        stop: Default::default(),
        ..Default::default()
    };
    let mut acq = acquirer_for_device_file(&devices).unwrap();
    assert!(acq
        .describe()
        .contains("turntable sim, RLG sim, sync latched"));
    let out = dir.path().join("rec");
    let rec = run_procedure(&profile, &mut *acq, &ctx, &out).unwrap();
    assert_eq!(rec.runs.len(), 2);
    for run in ["run-01", "run-02"] {
        let s = northbench::session::SessionMeta::read(&out.join(run)).unwrap();
        assert_eq!(s.run.as_ref().unwrap().complete, Some(true));
        assert_eq!(s.site.latitude_deg, 28.2);
    }
    assert_eq!(rec.outcome, Outcome::Pass, "{:#?}", rec.phases);
}

#[test]
fn bad_device_file_is_refused_with_file_line_key() {
    let dir = tempfile::tempdir().unwrap();
    let devices = dir.path().join("bad.toml");
    std::fs::write(
        &devices,
        "[turntable]\nkind = \"sim\"\nmax_rate_dps = 20.0\nmax_accel_dps2 = 5.0\nspeed = 1\n",
    )
    .unwrap();
    let e = acquirer_for_device_file(&devices).err().unwrap();
    let msg = e.to_string();
    assert!(
        msg.contains("bad.toml") && msg.contains('5') && msg.contains("speed"),
        "{msg}"
    );
}

#[test]
fn a_device_fault_keeps_the_partial_session_and_names_the_kind() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(common::devices_dir().join("sim.toml"))
        .unwrap()
        .replace("[faults]\n", "[faults]\ndisconnect_after_s = 20.0\n");
    let devices = dir.path().join("devices.toml");
    std::fs::write(&devices, &text).unwrap();
    let mut acq = acquirer_for_device_file(&devices).unwrap();
    let plan = northbench::procedure::RunPlan {
        index: 0,
        position_index: 0,
        base_angle_deg: 0.0,
        direction: northbench::device::Direction::Cw,
        rate_dps: 10.0,
        duration_s: 36.0,
        settle_tolerance_dps: 0.01,
        settle_time_s: 1.0,
        calibration: None,
        console: Default::default(),
    };
    let out = dir.path().join("run-01");
    let e = acq
        .record_run(&plan, &out, &Default::default())
        .err()
        .unwrap();
    assert!(
        matches!(
            e,
            northbench::procedure::ProcedureError::Device {
                kind: northbench::device::ErrorKind::Disconnected,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("marked incomplete"), "{e}");
    let meta = northbench::session::SessionMeta::read(&out).unwrap();
    assert_eq!(meta.run.unwrap().complete, Some(false));
}

/// A device run off a terminal reports like the simulator's: a log line every tenth of the
/// run with the live azimuth estimate, which ends where the final solve ends.
#[test]
fn device_runs_log_progress_with_the_live_azimuth() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rec");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_northbench"))
        .args([
            "run",
            root.join("profiles/ci-smoke.toml").to_str().unwrap(),
            "--devices",
            root.join("devices/sim.toml").to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    let rec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("record.json")).unwrap()).unwrap();
    for run in 1..=2 {
        let lines: Vec<&str> = stderr
            .lines()
            .filter(|l| l.contains(&format!("run {run}: ")) && l.contains("% recorded"))
            .collect();
        assert!(
            lines.len() >= 9,
            "run {run}: {} progress lines\n{stderr}",
            lines.len()
        );
        let last = lines.last().unwrap();
        assert!(last.contains("100 % recorded"), "{last}");
        let live: f64 = last
            .split("azimuth so far ")
            .nth(1)
            .and_then(|r| r.split('°').next())
            .and_then(|x| x.parse().ok())
            .unwrap_or_else(|| panic!("no live azimuth in {last:?}"));
        let solved = rec["runs"][run - 1]["azimuth_deg"].as_f64().unwrap();
        assert!(
            (live - solved).abs() * 3600.0 < 10.0,
            "run {run}: live {live}° vs solved {solved}°"
        );
        assert_eq!(rec["runs"][run - 1]["revolutions"], 1);
    }
}
