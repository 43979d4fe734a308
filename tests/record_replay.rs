//! A record replays from itself alone: moved or copied, with the original profiles and
//! calibrations deleted; the copies in it are checked against their hashes; every path in
//! `record.json` is relative. Interrupted runs are listed with what they recorded, and an
//! ABORTED record replays as ABORTED (same outcome, same exit status); a killed procedure's
//! record says how far it got.

use northbench::procedure::profile::Profile;
use northbench::procedure::record::{Outcome, RunEnd, TestRecord};
use northbench::procedure::{
    replay_procedure, run_procedure, Acquirer, ProcedureError, RunContext, RunPlan, RunRecording,
    SimAcquirer,
};
use northbench::stop::StopToken;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

fn northbench(cwd: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_northbench"))
        .current_dir(cwd)
        .args(args)
        .output()
        .unwrap()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest as _;
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Every string in the record that could be a path is relative and stays inside.
fn assert_no_outside_path(v: &serde_json::Value, tmp: &Path) {
    match v {
        serde_json::Value::String(s) => {
            assert!(
                !Path::new(s).is_absolute(),
                "absolute path in record.json: {s}"
            );
            assert!(
                !s.contains(tmp.to_str().unwrap()),
                "outside path in record.json: {s}"
            );
            assert!(
                !s.contains("../"),
                "path leaving the record in record.json: {s}"
            );
        }
        serde_json::Value::Array(a) => a.iter().for_each(|x| assert_no_outside_path(x, tmp)),
        serde_json::Value::Object(o) => o.values().for_each(|x| assert_no_outside_path(x, tmp)),
        _ => {}
    }
}

fn cp_r(from: &Path, to: &Path) {
    let ok = Command::new("cp")
        .args(["-r", from.to_str().unwrap(), to.to_str().unwrap()])
        .status()
        .unwrap();
    assert!(ok.success());
}

fn azimuths(rec: &serde_json::Value) -> Vec<String> {
    rec["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["azimuth_deg"].to_string())
        .collect()
}

#[test]
fn a_moved_or_copied_record_replays_from_itself_alone() {
    let tmp = tempfile::tempdir().unwrap();
    let bench = tmp.path().join("bench");
    std::fs::create_dir_all(bench.join("profiles")).unwrap();
    std::fs::create_dir_all(bench.join("calibrations")).unwrap();
    std::fs::copy(
        repo("profiles/ci-smoke.toml"),
        bench.join("profiles/ci-smoke.toml"),
    )
    .unwrap();
    std::fs::copy(
        repo("calibrations/paper-eq12.toml"),
        bench.join("calibrations/paper-eq12.toml"),
    )
    .unwrap();
    // As a technician runs it: relative paths, from the bench directory.
    let o = northbench(
        &bench,
        &["run", "profiles/ci-smoke.toml", "--out", "records/a"],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rec_dir = bench.join("records/a");
    let rec = json(&rec_dir.join("record.json"));
    assert_eq!(rec["outcome"], "PASS");
    assert_eq!(rec["record_format"], 2);
    assert_eq!(rec["profile"], "profile.toml");
    assert_eq!(rec["calibration_file"], "applied-calibration.toml");
    let cal = std::fs::read(bench.join("calibrations/paper-eq12.toml")).unwrap();
    assert_eq!(rec["calibration_sha256"], sha256_hex(&cal).as_str());
    assert_eq!(
        std::fs::read(rec_dir.join("applied-calibration.toml")).unwrap(),
        cal
    );
    let prof = std::fs::read(bench.join("profiles/ci-smoke.toml")).unwrap();
    assert_eq!(rec["profile_sha256"], sha256_hex(&prof).as_str());
    assert_eq!(rec["runs"][0]["session"], "run-01");
    assert_eq!(rec["runs"][1]["ended"], "recorded");
    assert_no_outside_path(&rec, tmp.path());
    let original = azimuths(&rec);

    // Move it, copy it, and take away what it came from.
    let elsewhere = tmp.path().join("elsewhere");
    std::fs::create_dir_all(&elsewhere).unwrap();
    let moved = elsewhere.join("moved");
    std::fs::rename(&rec_dir, &moved).unwrap();
    let copy = elsewhere.join("copy");
    cp_r(&moved, &copy);
    std::fs::remove_dir_all(bench.join("profiles")).unwrap();
    std::fs::remove_dir_all(bench.join("calibrations")).unwrap();
    let cwd = tmp.path().join("cwd");
    std::fs::create_dir_all(&cwd).unwrap();

    let o = northbench(&cwd, &["replay", moved.to_str().unwrap(), "--out", "r1"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r1 = json(&cwd.join("r1/record.json"));
    assert_eq!(r1["outcome"], "PASS");
    assert_eq!(azimuths(&r1), original, "replay differs");
    assert_eq!(r1["runs"][0]["sync_mode"], "replayed");
    assert_eq!(r1["calibration_sha256"], rec["calibration_sha256"]);

    // The copy never reads the original: break the original's copies and delete it.
    std::fs::write(moved.join("applied-calibration.toml"), "garbage").unwrap();
    std::fs::write(moved.join("profile.toml"), "garbage").unwrap();
    let o = northbench(&cwd, &["replay", copy.to_str().unwrap(), "--out", "r2"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::remove_dir_all(&moved).unwrap();
    let o = northbench(&cwd, &["replay", copy.to_str().unwrap(), "--out", "r3"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(azimuths(&json(&cwd.join("r3/record.json"))), original);

    // A copy changed after it was recorded is refused (bad input), naming the hash's key.
    let tampered = elsewhere.join("tampered");
    cp_r(&copy, &tampered);
    let cal_copy = tampered.join("applied-calibration.toml");
    let text = std::fs::read_to_string(&cal_copy).unwrap();
    std::fs::write(&cal_copy, text.replace("-2.2607", "-2.2608")).unwrap();
    let o = northbench(&cwd, &["replay", tampered.to_str().unwrap(), "--out", "r4"]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("calibration_sha256"), "{err}");

    // A record of the old kind, naming the profile by an absolute path, is refused: it would
    // read files outside itself.
    let old = elsewhere.join("old");
    cp_r(&copy, &old);
    let mut v = json(&old.join("record.json"));
    v["profile"] = serde_json::Value::String(copy.join("profile.toml").display().to_string());
    std::fs::write(old.join("record.json"), v.to_string()).unwrap();
    let o = northbench(&cwd, &["replay", old.to_str().unwrap(), "--out", "r5"]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("key `profile`") && err.contains("inside the record"),
        "{err}"
    );
    // So is a record with keys it does not know, at the line of the key.
    let mut v = json(&copy.join("record.json"));
    v["operator_badge"] = serde_json::Value::Bool(true);
    std::fs::write(
        old.join("record.json"),
        serde_json::to_string_pretty(&v).unwrap(),
    )
    .unwrap();
    let o = northbench(&cwd, &["replay", old.to_str().unwrap(), "--out", "r6"]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("record.json:") && err.contains("operator_badge"),
        "{err}"
    );
}

fn start_acceptance(out: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_northbench"))
        .args([
            "run",
            repo("profiles/acceptance.toml").to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Wait (bounded) until run 2 has written some samples.
fn wait_for_second_run(out: &Path, child: &mut Child) {
    let t0 = Instant::now();
    let f = out.join("run-02").join("samples.csv");
    while std::fs::metadata(&f).map_or(true, |m| m.len() < 100_000) {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before it could be interrupted"
        );
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "run-02 never started"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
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

fn rows(session: &Path) -> u64 {
    let bytes = std::fs::read(session.join("samples.csv")).unwrap();
    bytes.iter().filter(|&&b| b == b'\n').count() as u64 - 1
}

#[test]
fn an_interrupted_run_is_listed_and_an_aborted_record_replays_as_aborted() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rec");
    let mut child = start_acceptance(&out);
    wait_for_second_run(&out, &mut child);
    signal(&child, "-INT");
    let status = wait_bounded(&mut child);
    assert_eq!(status.code(), Some(3));
    let rec = json(&out.join("record.json"));
    assert_eq!(rec["outcome"], "ABORTED");
    let runs = rec["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2, "{runs:#?}");
    assert_eq!(runs[0]["ended"], "recorded");
    assert!(runs[0]["azimuth_deg"].is_number());
    let r2 = &runs[1];
    assert_eq!(r2["run"], 2);
    assert_eq!(r2["ended"], "aborted");
    assert_eq!(r2["direction"], "ccw");
    assert_eq!(r2["rate_dps"], 10.0);
    assert_eq!(r2["session"], "run-02");
    assert!(r2["azimuth_deg"].is_null());
    assert!(
        r2["end_reason"]
            .as_str()
            .unwrap()
            .contains("stopped by the operator"),
        "{}",
        r2["end_reason"]
    );
    let kept = rows(&out.join("run-02"));
    assert!(kept > 1000);
    assert_eq!(r2["samples"].as_u64(), Some(kept));
    let meta = northbench::session::SessionMeta::read(&out.join("run-02")).unwrap();
    assert_eq!(meta.run.unwrap().outcome.as_deref(), Some("aborted"));

    // Replayed: the same ending, the same exit status, the same numbers.
    let o = northbench(
        dir.path(),
        &["replay", out.to_str().unwrap(), "--out", "replayed"],
    );
    assert_eq!(
        o.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let again = json(&dir.path().join("replayed/record.json"));
    assert_eq!(again["outcome"], "ABORTED");
    let runs2 = again["runs"].as_array().unwrap();
    assert_eq!(runs2.len(), 2);
    assert_eq!(runs2[1]["ended"], "aborted");
    assert_eq!(runs2[1]["samples"].as_u64(), Some(kept));
    assert_eq!(runs2[0]["azimuth_deg"], runs[0]["azimuth_deg"]);
    assert!(
        again["error"].as_str().unwrap().contains("as recorded"),
        "{}",
        again["error"]
    );
}

#[test]
fn a_killed_procedure_leaves_a_record_of_how_far_it_got() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rec");
    let mut child = start_acceptance(&out);
    wait_for_second_run(&out, &mut child);
    signal(&child, "-KILL");
    wait_bounded(&mut child);
    let rec = json(&out.join("record.json"));
    assert_eq!(rec["outcome"], "RUNNING");
    let runs = rec["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2);
    assert_eq!(runs[0]["ended"], "recorded");
    assert_eq!(runs[1]["ended"], "running");
    // The replay says so: ERROR, exit 3, the run recorded before it the same.
    let o = northbench(
        dir.path(),
        &["replay", out.to_str().unwrap(), "--out", "replayed"],
    );
    assert_eq!(
        o.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let again = json(&dir.path().join("replayed/record.json"));
    assert_eq!(again["outcome"], "ERROR");
    assert_eq!(again["runs"][0]["azimuth_deg"], runs[0]["azimuth_deg"]);
    assert!(
        again["error"].as_str().unwrap().contains("never ended"),
        "{}",
        again["error"]
    );
}

/// The simulator, with the operator's stop requested once run `stop_after` (1-based) is
/// recorded.
struct StopsAfter {
    sim: SimAcquirer,
    stop_after: usize,
}

impl Acquirer for StopsAfter {
    fn describe(&self) -> String {
        self.sim.describe()
    }
    fn latitude_deg(&self) -> Option<f64> {
        self.sim.latitude_deg()
    }
    fn record_run(
        &mut self,
        plan: &RunPlan,
        dir: &Path,
        stop: &StopToken,
    ) -> Result<RunRecording, ProcedureError> {
        let r = self.sim.record_run(plan, dir, stop);
        if plan.index + 1 == self.stop_after {
            stop.request();
        }
        r
    }
}

/// Stopped between runs, or after the last run before the evaluation: the replay ends at
/// the same point, ABORTED, with the original's message.
#[test]
fn a_record_stopped_between_runs_or_before_the_evaluation_replays_to_the_same_point() {
    let dir = tempfile::tempdir().unwrap();
    let p = repo("profiles/ci-smoke.toml");
    let profile = Profile::read(&p).unwrap();
    for (stop_after, words) in [(1, "before run 2"), (2, "before the evaluation")] {
        let out = dir.path().join(format!("rec-{stop_after}"));
        let ctx = RunContext {
            profile_path: p.clone(),
            non_interactive: true,
            ..Default::default()
        };
        let mut acq = StopsAfter {
            sim: SimAcquirer {
                world: SimAcquirer::default_world(),
            },
            stop_after,
        };
        let rec = run_procedure(&profile, &mut acq, &ctx, &out).unwrap();
        assert_eq!(rec.outcome, Outcome::Aborted);
        assert!(
            rec.error.as_deref().unwrap().contains(words),
            "{:?}",
            rec.error
        );
        assert_eq!(rec.runs.len(), stop_after);
        assert!(rec.runs.iter().all(|r| r.ended == RunEnd::Recorded));
        let read = TestRecord::read(&out.join("record.json")).unwrap();
        assert_eq!(read.runs.len(), stop_after);

        let again = replay_procedure(
            &out,
            &dir.path().join(format!("replay-{stop_after}")),
            &StopToken::new(),
        )
        .unwrap();
        assert_eq!(again.outcome, Outcome::Aborted, "{:?}", again.error);
        assert!(
            again.error.as_deref().unwrap().contains(words),
            "{:?}",
            again.error
        );
        assert_eq!(again.runs.len(), stop_after);
        for (a, b) in rec.runs.iter().zip(&again.runs) {
            assert_eq!(a.azimuth_deg.to_bits(), b.azimuth_deg.to_bits());
        }
    }
}
