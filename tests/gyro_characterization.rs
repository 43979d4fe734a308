//! The gyro-characterization procedure on the embedded simulator, then an acceptance that
//! names the DUT file it wrote: the path a lab takes from a new RLG to its acceptance.

use northbench::characterization::DutFile;
use std::path::{Path, PathBuf};
use std::process::Command;

fn northbench(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_northbench"))
        .args(args)
        .output()
        .unwrap()
}

fn shipped(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

fn record(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("record.json")).unwrap()).unwrap()
}

/// `run profiles/gyro-characterization.toml --dut SN-C1` (1 h at 10°/s on the embedded
/// simulator, ARW 0.0003°/√h): PASS; the record carries the curve and the fit, the folder
/// `allan.csv`, `allan.svg` and a `dut.toml` whose N is within 2σ of the simulator's and
/// whose serial is the DUT's; the report shows the curve. Then an acceptance of 8 one-
/// revolution runs naming that file: every run's noise source is "characterized" with the
/// file's N, and the quoted σ agrees with the scatter of the azimuths about the reference
/// (their RMS over the mean σ within 0.5–1.6, the 8-run χ² band).
#[test]
fn a_characterization_writes_a_dut_file_that_an_acceptance_uses() {
    let tmp = tempfile::tempdir().unwrap();
    let char_dir = tmp.path().join("char");
    let profile = shipped("profiles/gyro-characterization.toml");
    let o = northbench(&[
        "run",
        profile.to_str().unwrap(),
        "--dut",
        "SN-C1",
        "--out",
        char_dir.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rec = record(&char_dir);
    assert_eq!(rec["outcome"], "PASS");
    let allan = &rec["allan"];
    let taus = allan["tau_s"].as_array().unwrap();
    assert!(taus.len() > 40 && allan["adev_deg_per_h"].as_array().unwrap().len() == taus.len());
    for f in ["allan.csv", "allan.svg", "dut.toml"] {
        assert!(char_dir.join(f).is_file(), "{f}");
    }
    assert_eq!(rec["written_dut_file"], "dut.toml");
    let dut = DutFile::read(&char_dir.join("dut.toml")).expect("the written DUT file reads");
    assert_eq!(dut.dut.serial, "SN-C1");
    let (n, ns) = (
        dut.noise.arw_deg_per_sqrt_h,
        dut.noise.arw_sigma_deg_per_sqrt_h.unwrap(),
    );
    assert!(
        (n - 0.0003).abs() <= 2.0 * ns,
        "N {n} ± {ns} against 0.0003"
    );
    let html = std::fs::read_to_string(char_dir.join("report.html")).unwrap();
    assert!(html.contains("Allan deviation") && html.contains("<svg"));

    // The acceptance names the DUT file (paths absolute: the profile lives in the temp dir).
    let acc = std::fs::read_to_string(shipped("profiles/ci-smoke.toml"))
        .unwrap()
        .replace(
            "calibration_file = \"../calibrations/paper-eq12.toml\"",
            &format!(
                "calibration_file = {:?}\ndut_file = {:?}",
                shipped("calibrations/paper-eq12.toml").to_str().unwrap(),
                char_dir.join("dut.toml").to_str().unwrap()
            ),
        )
        .replace("count = 2", "count = 8")
        .replace("directions = \"alternate\"", "directions = \"cw\"")
        .replace("joint_bidirectional = true", "")
        .replace(
            "[limits]",
            "[limits]\narw_vs_dut_ratio_error = { max = 1.0 }",
        );
    let acc_path = tmp.path().join("acceptance-with-dut.toml");
    std::fs::write(&acc_path, acc).unwrap();
    let acc_dir = tmp.path().join("acc");
    let o = northbench(&[
        "run",
        acc_path.to_str().unwrap(),
        "--dut",
        "SN-C1",
        "--out",
        acc_dir.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rec = record(&acc_dir);
    let runs = rec["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 8);
    let (mut sq, mut sig) = (0.0, 0.0);
    for r in runs {
        assert_eq!(r["noise_source"], "characterized", "{r}");
        assert!((r["arw_deg_per_sqrt_h"].as_f64().unwrap() / n - 1.0).abs() < 1e-12);
        sq += r["error_arcsec"].as_f64().unwrap().powi(2);
        sig += r["azimuth_sigma_arcsec"].as_f64().unwrap();
    }
    // Each run's own ARW estimate against the DUT file's, judged.
    let checks: Vec<&serde_json::Value> = rec["phases"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|p| p["measurements"].as_array().unwrap())
        .filter(|m| {
            m["name"]
                .as_str()
                .unwrap()
                .contains("estimated ARW / DUT file's")
        })
        .collect();
    assert_eq!(checks.len(), 8, "{rec:#}");
    for m in &checks {
        eprintln!("{}: {} {}", m["name"], m["value"], m["outcome"]);
        assert!(m["value"].as_f64().is_some_and(f64::is_finite), "{m}");
    }
    let ratio = (sq / 8.0).sqrt() / (sig / 8.0);
    eprintln!("acceptance with the DUT's N: RMS error / mean σ = {ratio:.2}");
    assert!((0.5..=1.6).contains(&ratio), "RMS/σ {ratio}");
}

/// A characterization needs the DUT's serial (it writes that unit's file), and cannot itself
/// name a DUT file: both refused before the table moves, exit 2, naming the key.
#[test]
fn a_characterization_without_a_serial_or_with_a_dut_file_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let profile = shipped("profiles/gyro-characterization.toml");
    let out = tmp.path().join("x");
    let o = northbench(&[
        "run",
        profile.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--dut") && err.contains("procedure.kind"),
        "{err}"
    );
    assert!(!out.join("run-01").exists());

    let text = std::fs::read_to_string(&profile).unwrap().replace(
        "kind = \"gyro-characterization\"",
        "kind = \"gyro-characterization\"\ndut_file = \"dut.toml\"",
    );
    let bad = tmp.path().join("bad.toml");
    std::fs::write(&bad, text).unwrap();
    let o = northbench(&[
        "run",
        bad.to_str().unwrap(),
        "--dut",
        "SN-1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("procedure.dut_file") && err.contains("bad.toml"),
        "{err}"
    );
}
