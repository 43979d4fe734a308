//! Abort paths of `northbench run`: SIGINT mid-run keeps the data and writes an ABORTED record
//! (exit 3); SIGKILL mid-run leaves sessions that still solve, marked incomplete.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn start_run(out: &Path) -> Child {
    start_run_with(out, &[])
}

fn start_run_with(out: &Path, extra: &[&str]) -> Child {
    let profile = Path::new(env!("CARGO_MANIFEST_DIR")).join("profiles/acceptance.toml");
    Command::new(env!("CARGO_BIN_EXE_northbench"))
        .args([
            "run",
            profile.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Wait (bounded) until the second run has started writing samples.
fn wait_for_second_run(out: &Path, child: &mut Child) {
    let t0 = Instant::now();
    let f = out.join("run-02").join("samples.csv");
    while std::fs::metadata(&f).map_or(true, |m| m.len() < 100_000) {
        assert!(
            child.try_wait().unwrap().is_none(),
            "run ended before it could be interrupted"
        );
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "run-02 never started"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// `northbench solve DIR --json`, which must succeed.
fn solve_json(dir: &Path) -> serde_json::Value {
    let o = Command::new(env!("CARGO_BIN_EXE_northbench"))
        .args(["solve", dir.to_str().unwrap(), "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

fn signal(child: &Child, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
}

fn wait_bounded(child: &mut Child) -> std::process::ExitStatus {
    let t0 = Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "no exit after the signal"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn sigint_keeps_the_data_and_records_aborted() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rec");
    let mut child = start_run(&out);
    wait_for_second_run(&out, &mut child);
    signal(&child, "-INT");
    let status = wait_bounded(&mut child);
    assert_eq!(status.code(), Some(3));
    let rec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("record.json")).unwrap()).unwrap();
    assert_eq!(rec["outcome"], "ABORTED");
    assert!(
        rec["error"].as_str().unwrap().contains("kept"),
        "{}",
        rec["error"]
    );
    // The interrupted run's session is kept, marked incomplete, and solves.
    let interrupted = (1..=4)
        .rev()
        .map(|i| out.join(format!("run-{i:02}")))
        .find(|d| d.exists())
        .unwrap();
    let meta = northbench::session::SessionMeta::read(&interrupted).unwrap();
    assert!(!meta.is_complete());
    let v = solve_json(&interrupted);
    assert_eq!(v["sessions"][0]["complete"], false);
}

#[test]
fn sigkill_leaves_a_readable_session() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rec");
    let mut child = start_run(&out);
    wait_for_second_run(&out, &mut child);
    signal(&child, "-KILL");
    wait_bounded(&mut child);
    let run2 = out.join("run-02");
    let v = solve_json(&run2);
    assert_eq!(v["sessions"][0]["complete"], false);
    assert!(v["samples"].as_u64().unwrap() > 1000);
    // The run before it is complete.
    assert!(northbench::session::SessionMeta::read(&out.join("run-01"))
        .unwrap()
        .is_complete());
}

/// Through the device layer too: samples reach the disk while the run goes on.
#[test]
fn sigkill_during_a_device_run_leaves_a_readable_session() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rec");
    let devices = Path::new(env!("CARGO_MANIFEST_DIR")).join("devices/sim.toml");
    let mut child = start_run_with(&out, &["--devices", devices.to_str().unwrap()]);
    wait_for_second_run(&out, &mut child);
    signal(&child, "-KILL");
    wait_bounded(&mut child);
    let run2 = out.join("run-02");
    let v = solve_json(&run2);
    assert_eq!(v["sessions"][0]["complete"], false);
    assert!(v["samples"].as_u64().unwrap() >= 1000);
    assert!(run2.join("rlg.candump.log").exists());
}
