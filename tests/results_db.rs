//! The results database through the command line, as a lab uses it: `run --db` from several
//! benches (two finishing at the same moment), `history` filters, `history import` rebuilding
//! the same rows from the record folders, the `sqlite3` shell reading the file, JUnit XML
//! validated against the JUnit schema by an independent validator (Python `xmlschema`), and a
//! database that cannot be written leaving the record intact and listed for import.

use northbench::results::{DbTarget, ResultsDb};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn nb() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_northbench"));
    c.current_dir(root()).env_remove("NORTHBENCH_DB");
    c
}

fn text(o: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// `northbench run PROFILE --db DB --dut SERIAL --out OUT [extra]` (started, not waited for).
fn run_cmd(profile: &Path, db: &Path, dut: &str, out: &Path, extra: &[&str]) -> Command {
    let mut c = nb();
    c.arg("run")
        .arg(profile)
        .arg("--db")
        .arg(db)
        .args(["--dut", dut, "--non-interactive", "--out"])
        .arg(out)
        .args(extra);
    c
}

fn history_json(db: &Path, filters: &[&str]) -> Vec<Value> {
    let o = nb()
        .arg("history")
        .arg("--db")
        .arg(db)
        .arg("--json")
        .args(filters)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    v["records"].as_array().unwrap().clone()
}

fn smoke() -> PathBuf {
    root().join("profiles/ci-smoke.toml")
}

fn record_json(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("record.json")).unwrap()).unwrap()
}

/// Validate JUnit files with the peer; its test cases as JSON.
fn junit_cases(files: &[&Path]) -> Vec<Value> {
    let o = Command::new("python3")
        .arg(root().join("tests/peers/junit_validate.py"))
        .args(files)
        .output()
        .expect("python3 (with tests/peers/requirements.txt installed) must be there");
    assert!(o.status.success(), "JUnit validation: {}", text(&o));
    serde_json::from_slice(&o.stdout).unwrap()
}

#[test]
fn four_runs_two_at_once_all_land_and_import_rebuilds_the_same_rows() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("lab.sqlite");
    let out = |n: &str| dir.path().join(n);
    for (dut, name) in [("SN-A", "a1"), ("SN-B", "b1")] {
        let o = run_cmd(&smoke(), &db, dut, &out(name), &[])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", text(&o));
    }
    // Two benches finishing at the same moment.
    let mut both: Vec<_> = ["a2", "a3"]
        .iter()
        .map(|n| {
            run_cmd(&smoke(), &db, "SN-A", &out(n), &[])
                .spawn()
                .unwrap()
        })
        .collect();
    for child in &mut both {
        let status = child.wait().unwrap();
        assert!(status.success(), "a concurrent run failed: {status:?}");
    }

    let a = history_json(&db, &["--dut", "SN-A"]);
    assert_eq!(a.len(), 3, "{a:#?}");
    for r in &a {
        assert_eq!(r["dut_serial"], "SN-A");
        assert_eq!(r["outcome"], "PASS");
        assert_eq!(r["profile"], "ci smoke");
        // The indexed mean error is the record's runs' mean, read here from record.json.
        let rec = record_json(Path::new(r["path"].as_str().unwrap()));
        let errs: Vec<f64> = rec["runs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["error_arcsec"].as_f64().unwrap())
            .collect();
        let mean = errs.iter().sum::<f64>() / errs.len() as f64;
        let got = r["mean_azimuth_error_arcsec"].as_f64().unwrap();
        assert!((got - mean).abs() < 1e-9, "{got} vs {mean}");
        assert_eq!(r["start_utc"], rec["start_utc"]);
    }
    let all = history_json(&db, &[]);
    assert_eq!(all.len(), 4);
    assert_eq!(history_json(&db, &["--dut", "SN-B"]).len(), 1);
    assert_eq!(history_json(&db, &["--outcome", "fail"]).len(), 0);
    assert_eq!(
        history_json(&db, &["--profile", "ci smoke", "--since", "2000-01-01"]).len(),
        4
    );
    assert_eq!(history_json(&db, &["--since", "2999-01-01"]).len(), 0);
    assert_eq!(
        history_json(&db, &["--turntable", "paper-prototype"]).len(),
        4
    );

    // The sqlite3 shell reads the file and its tables.
    let measurements: usize = ["a1", "b1", "a2", "a3"]
        .iter()
        .map(|n| {
            record_json(&out(n))["phases"]
                .as_array()
                .unwrap()
                .iter()
                .map(|p| p["measurements"].as_array().unwrap().len())
                .sum::<usize>()
        })
        .sum();
    let o = Command::new("sqlite3")
        .arg(&db)
        .arg("SELECT count(*) FROM records; SELECT count(*) FROM runs; SELECT count(*) FROM measurements; SELECT count(DISTINCT dut_serial) FROM records;")
        .output()
        .expect("the sqlite3 shell must be installed (.ci/run installs it)");
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(
        String::from_utf8_lossy(&o.stdout)
            .split_whitespace()
            .collect::<Vec<_>>(),
        ["4", "8", &measurements.to_string(), "2"]
    );

    // An index rebuilt from the folders holds the same rows.
    let db2 = dir.path().join("rebuilt.sqlite");
    let o = nb()
        .args(["history", "import"])
        .arg(dir.path())
        .arg("--db")
        .arg(&db2)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("indexed 4 record(s)"),
        "{}",
        text(&o)
    );
    let first = ResultsDb::open(&DbTarget::Sqlite(db.clone())).unwrap();
    let second = ResultsDb::open(&DbTarget::Sqlite(db2.clone())).unwrap();
    let rebuilt = history_json(&db2, &[]);
    assert_eq!(rebuilt.len(), 4);
    for r in &all {
        let twin = rebuilt.iter().find(|x| x["path"] == r["path"]).unwrap();
        let a = first
            .record_rows(r["id"].as_i64().unwrap())
            .unwrap()
            .unwrap();
        let b = second
            .record_rows(twin["id"].as_i64().unwrap())
            .unwrap()
            .unwrap();
        assert_eq!(a, b, "{}", r["path"]);
        assert_eq!(a.runs.len(), 2);
    }
    // Importing again replaces, never duplicates.
    let o = nb()
        .args(["history", "import"])
        .arg(dir.path())
        .arg("--db")
        .arg(&db2)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(history_json(&db2, &[]).len(), 4);
}

#[test]
fn junit_files_validate_and_a_failing_record_has_a_failing_case() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("lab.sqlite");
    // ci-smoke with a limit no run can meet.
    let strict = dir.path().join("strict.toml");
    let profile = std::fs::read_to_string(smoke())
        .unwrap()
        .replace(
            "../calibrations/paper-eq12.toml",
            root()
                .join("calibrations/paper-eq12.toml")
                .to_str()
                .unwrap(),
        )
        .replace(
            "azimuth_error_arcsec = { max = 600.0, marginal = 400.0 }",
            "azimuth_error_arcsec = { max = 0.001 }",
        );
    assert!(profile.contains("max = 0.001"));
    std::fs::write(&strict, profile).unwrap();

    let (pass_xml, fail_xml) = (dir.path().join("pass.xml"), dir.path().join("fail.xml"));
    let o = run_cmd(
        &smoke(),
        &db,
        "SN-1",
        &dir.path().join("p"),
        &["--junit", pass_xml.to_str().unwrap()],
    )
    .output()
    .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let o = run_cmd(
        &strict,
        &db,
        "SN-2",
        &dir.path().join("f"),
        &["--junit", fail_xml.to_str().unwrap()],
    )
    .output()
    .unwrap();
    assert_eq!(
        o.status.code(),
        Some(1),
        "a failed limit exits 1: {}",
        text(&o)
    );

    let pass = junit_cases(&[&pass_xml]);
    assert_eq!(pass.len(), 5);
    assert!(pass
        .iter()
        .all(|c| c["kind"].is_null() && c["suite"] == "ci smoke"));
    // One failing case for each FAIL measurement of the record, with its value and limit.
    let failed_in_record: Vec<(String, f64)> = record_json(&dir.path().join("f"))["phases"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|p| p["measurements"].as_array().unwrap().clone())
        .filter(|m| m["outcome"] == "FAIL")
        .map(|m| {
            (
                m["name"].as_str().unwrap().to_owned(),
                m["value"].as_f64().unwrap(),
            )
        })
        .collect();
    assert!(!failed_in_record.is_empty());
    let fail = junit_cases(&[&fail_xml]);
    let failing: Vec<&Value> = fail.iter().filter(|c| c["kind"] == "failure").collect();
    assert_eq!(failing.len(), failed_in_record.len(), "{fail:#?}");
    for (c, (name, value)) in failing.iter().zip(&failed_in_record) {
        assert_eq!(c["type"], "FAIL");
        assert_eq!(c["name"].as_str().unwrap(), name);
        assert_eq!(c["failures"], failed_in_record.len());
        let msg = c["message"].as_str().unwrap();
        assert!(
            msg.contains(&format!("{value} arcsec")) && msg.contains("≤ 0.001 arcsec"),
            "{msg}"
        );
    }

    // history --junit of the FAIL records gives the same failing case.
    assert_eq!(history_json(&db, &["--outcome", "FAIL"]).len(), 1);
    let from_db = dir.path().join("history.xml");
    let o = nb()
        .arg("history")
        .arg("--db")
        .arg(&db)
        .args(["--outcome", "FAIL", "--junit"])
        .arg(&from_db)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let again = junit_cases(&[&from_db]);
    assert_eq!(
        again.iter().filter(|c| c["kind"] == "failure").count(),
        failed_in_record.len(),
        "{again:#?}"
    );

    // The validator does refuse a file that breaks the schema (no hostname).
    let broken = dir.path().join("broken.xml");
    let xml = std::fs::read_to_string(&pass_xml).unwrap();
    std::fs::write(&broken, xml.replace(" hostname=\"", " host=\"")).unwrap();
    let o = Command::new("python3")
        .arg(root().join("tests/peers/junit_validate.py"))
        .arg(&broken)
        .output()
        .unwrap();
    assert!(!o.status.success(), "the validator accepted a broken file");
}

#[test]
fn a_database_that_cannot_be_written_leaves_the_record_and_lists_it_for_import() {
    let dir = tempfile::tempdir().unwrap();
    // A folder where the database file should be: SQLite cannot open it.
    let db = dir.path().join("lab.sqlite");
    std::fs::create_dir(&db).unwrap();
    let rec = dir.path().join("r");
    let o = run_cmd(&smoke(), &db, "SN-9", &rec, &[]).output().unwrap();
    assert!(
        o.status.success(),
        "the outcome's exit code stays: {}",
        text(&o)
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("record not indexed") && err.contains("lab.sqlite"),
        "{err}"
    );
    assert!(err.contains("history import"), "{err}");
    assert_eq!(record_json(&rec)["outcome"], "PASS");
    let list = dir.path().join("lab.sqlite.not-indexed");
    let listed = std::fs::read_to_string(&list).unwrap();
    assert!(
        listed.contains(std::fs::canonicalize(&rec).unwrap().to_str().unwrap()),
        "{listed}"
    );

    // Once the database can be written, import catches up from the list alone.
    std::fs::remove_dir(&db).unwrap();
    let o = nb()
        .args(["history", "import", "--db"])
        .arg(&db)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let all = history_json(&db, &[]);
    assert_eq!(all.len(), 1);
    assert_eq!(all[0]["dut_serial"], "SN-9");
    assert!(!list.exists(), "the list is cleared once imported");
}

#[test]
fn bad_history_input_and_a_newer_schema_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("lab.sqlite");
    let history = |args: &[&str]| {
        nb().arg("history")
            .arg("--db")
            .arg(&db)
            .args(args)
            .output()
            .unwrap()
    };
    for (args, key) in [
        (&["--since", "2026-13"][..], "--since"),
        (&["--outcome", "GREEN"][..], "--outcome"),
    ] {
        let o = history(args);
        assert_eq!(o.status.code(), Some(2), "{}", text(&o));
        assert!(
            String::from_utf8_lossy(&o.stderr).contains(key),
            "{}",
            text(&o)
        );
    }
    let o = nb()
        .args(["history", "--db", "mysql://lab/x"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("mysql://"),
        "{}",
        text(&o)
    );

    // A database from a newer northbench is refused, not rewritten.
    assert!(history(&[]).status.success());
    let c = rusqlite::Connection::open(&db).unwrap();
    c.execute("INSERT INTO schema_version (version) VALUES (99)", [])
        .unwrap();
    drop(c);
    let o = history(&[]);
    assert_eq!(o.status.code(), Some(3), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("schema version 99"),
        "{}",
        text(&o)
    );
}

/// Many writers at once, each with its own connection (as separate benches have): every
/// index lands, none is lost to a lock.
#[test]
fn concurrent_writers_all_land() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("lab.sqlite");
    let rec = dir.path().join("r");
    let o = run_cmd(&smoke(), &db, "SN-C", &rec, &[]).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let rows = northbench::results::RecordRows::from_folder(&rec).unwrap();
    let (writers, each) = (6, 15);
    std::thread::scope(|s| {
        for w in 0..writers {
            let (db, rows) = (db.clone(), rows.clone());
            s.spawn(move || {
                let mut store = ResultsDb::open(&DbTarget::Sqlite(db)).unwrap();
                for i in 0..each {
                    let mut r = rows.clone();
                    r.path = format!("{}-copy-{w}-{i}", rows.path);
                    store.index(&r).unwrap();
                }
            });
        }
    });
    assert_eq!(history_json(&db, &[]).len(), 1 + writers * each);
}
