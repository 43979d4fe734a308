//! The results database through the command line, as a lab uses it: `run --db` from several
//! benches (two finishing at the same moment), `history` filters, `history import` rebuilding
//! the same rows from the record folders, the database's own shell reading the tables, JUnit
//! XML validated against the JUnit schema by an independent validator (Python `xmlschema`),
//! and a database that cannot be written leaving the record intact and listed for import.
//! Each scenario runs on a SQLite file and on a private PostgreSQL server.

mod common;

use common::postgres::PgServer;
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
fn run_cmd(profile: &Path, db: &str, dut: &str, out: &Path, extra: &[&str]) -> Command {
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

fn history_json(db: &str, filters: &[&str]) -> Vec<Value> {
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

/// `northbench history import DIR --db DB`.
fn import(dir: &Path, db: &str) -> Output {
    nb().args(["history", "import"])
        .arg(dir)
        .arg("--db")
        .arg(db)
        .output()
        .unwrap()
}

/// Where a scenario's database is: a SQLite file in the test's folder, or a new database on
/// a private PostgreSQL server (kept running while the scenario holds it).
enum Lab {
    Sqlite(PathBuf),
    Postgres(PgServer, u32),
}

impl Lab {
    fn sqlite(dir: &Path) -> Lab {
        Lab::Sqlite(dir.join("lab.sqlite"))
    }

    fn postgres() -> Lab {
        Lab::Postgres(PgServer::start(), 0)
    }

    /// A new database's `--db` argument (`name` tells them apart).
    fn db(&mut self, name: &str) -> String {
        match self {
            Lab::Sqlite(p) => p
                .with_file_name(format!("{name}.sqlite"))
                .display()
                .to_string(),
            Lab::Postgres(server, n) => {
                *n += 1;
                server.new_database(&format!("{}_{n}", name.replace('-', "_")))
            }
        }
    }

    /// The database's own shell: each query's single value.
    fn shell(&self, db: &str, queries: &[&str]) -> Vec<String> {
        let mut c = match self {
            Lab::Sqlite(_) => {
                let mut c = Command::new("sqlite3");
                c.arg(db).arg(queries.join("; "));
                c
            }
            Lab::Postgres(..) => {
                let mut c = Command::new("psql");
                c.arg(db).arg("-At");
                for q in queries {
                    c.arg("-c").arg(q);
                }
                c
            }
        };
        let o = c.output().expect(
            "the database shell (sqlite3 or psql) must be installed (.ci/run installs them)",
        );
        assert!(o.status.success(), "{}", text(&o));
        String::from_utf8_lossy(&o.stdout)
            .split_whitespace()
            .map(str::to_owned)
            .collect()
    }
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
fn four_runs_two_at_once_all_land_and_import_rebuilds_the_same_rows_sqlite() {
    let dir = tempfile::tempdir().unwrap();
    four_runs_scenario(&mut Lab::sqlite(dir.path()), dir.path());
}

#[test]
fn four_runs_two_at_once_all_land_and_import_rebuilds_the_same_rows_postgres() {
    let dir = tempfile::tempdir().unwrap();
    four_runs_scenario(&mut Lab::postgres(), dir.path());
}

fn four_runs_scenario(lab: &mut Lab, dir: &Path) {
    let db = &lab.db("lab");
    let out = |n: &str| dir.join(n);
    for (dut, name) in [("SN-A", "a1"), ("SN-B", "b1")] {
        let o = run_cmd(&smoke(), db, dut, &out(name), &[])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", text(&o));
    }
    // Two benches finishing at the same moment.
    let mut both: Vec<_> = ["a2", "a3"]
        .iter()
        .map(|n| run_cmd(&smoke(), db, "SN-A", &out(n), &[]).spawn().unwrap())
        .collect();
    for child in &mut both {
        let status = child.wait().unwrap();
        assert!(status.success(), "a concurrent run failed: {status:?}");
    }

    let a = history_json(db, &["--dut", "SN-A"]);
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
    let all = history_json(db, &[]);
    assert_eq!(all.len(), 4);
    assert_eq!(history_json(db, &["--dut", "SN-B"]).len(), 1);
    assert_eq!(history_json(db, &["--outcome", "fail"]).len(), 0);
    assert_eq!(
        history_json(db, &["--profile", "ci smoke", "--since", "2000-01-01"]).len(),
        4
    );
    assert_eq!(history_json(db, &["--since", "2999-01-01"]).len(), 0);
    assert_eq!(
        history_json(db, &["--turntable", "paper-prototype"]).len(),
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
    let counts = lab.shell(
        db,
        &[
            "SELECT count(*) FROM records",
            "SELECT count(*) FROM runs",
            "SELECT count(*) FROM measurements",
            "SELECT count(DISTINCT dut_serial) FROM records",
        ],
    );
    assert_eq!(counts, ["4", "8", &measurements.to_string(), "2"]);

    // An index rebuilt from the folders holds the same rows.
    let db2 = &lab.db("rebuilt");
    let o = import(dir, db2);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("indexed 4 record(s)"),
        "{}",
        text(&o)
    );
    let mut first = ResultsDb::open(&DbTarget::parse(db).unwrap()).unwrap();
    let mut second = ResultsDb::open(&DbTarget::parse(db2).unwrap()).unwrap();
    let rebuilt = history_json(db2, &[]);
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
    let o = import(dir, db2);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(history_json(db2, &[]).len(), 4);
}

#[test]
fn junit_files_validate_and_a_failing_record_has_a_failing_case_sqlite() {
    let dir = tempfile::tempdir().unwrap();
    junit_scenario(&mut Lab::sqlite(dir.path()), dir.path());
}

#[test]
fn junit_files_validate_and_a_failing_record_has_a_failing_case_postgres() {
    let dir = tempfile::tempdir().unwrap();
    junit_scenario(&mut Lab::postgres(), dir.path());
}

fn junit_scenario(lab: &mut Lab, dir: &Path) {
    let db = &lab.db("lab");
    // ci-smoke with a limit no run can meet.
    let strict = dir.join("strict.toml");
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

    let (pass_xml, fail_xml) = (dir.join("pass.xml"), dir.join("fail.xml"));
    let o = run_cmd(
        &smoke(),
        db,
        "SN-1",
        &dir.join("p"),
        &["--junit", pass_xml.to_str().unwrap()],
    )
    .output()
    .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let o = run_cmd(
        &strict,
        db,
        "SN-2",
        &dir.join("f"),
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
    let failed_in_record: Vec<(String, f64)> = record_json(&dir.join("f"))["phases"]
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
    assert_eq!(history_json(db, &["--outcome", "FAIL"]).len(), 1);
    let from_db = dir.join("history.xml");
    let o = nb()
        .arg("history")
        .arg("--db")
        .arg(db)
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
    let broken = dir.join("broken.xml");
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
    let db_path = dir.path().join("lab.sqlite");
    std::fs::create_dir(&db_path).unwrap();
    let db = db_path.to_str().unwrap();
    let rec = dir.path().join("r");
    let o = run_cmd(&smoke(), db, "SN-9", &rec, &[]).output().unwrap();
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
    std::fs::remove_dir(&db_path).unwrap();
    let o = nb()
        .args(["history", "import", "--db"])
        .arg(db)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let all = history_json(db, &[]);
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

    // A server that does not answer: a clear error naming it.
    let closed = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = closed.local_addr().unwrap().port();
    drop(closed);
    let url = format!("postgres://lab:secret@127.0.0.1:{port}/nb");
    let o = nb().args(["history", "--db", &url]).output().unwrap();
    assert_eq!(o.status.code(), Some(3), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("cannot open") && err.contains(&format!("127.0.0.1:{port}")),
        "{err}"
    );
    assert!(!err.contains("secret"), "the password is printed: {err}");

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
fn concurrent_writers_all_land_sqlite() {
    let dir = tempfile::tempdir().unwrap();
    concurrent_writers_scenario(&mut Lab::sqlite(dir.path()), dir.path());
}

#[test]
fn concurrent_writers_all_land_postgres() {
    let dir = tempfile::tempdir().unwrap();
    concurrent_writers_scenario(&mut Lab::postgres(), dir.path());
}

fn concurrent_writers_scenario(lab: &mut Lab, dir: &Path) {
    let db = &lab.db("lab");
    let rec = dir.join("r");
    let o = run_cmd(&smoke(), db, "SN-C", &rec, &[]).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let rows = northbench::results::RecordRows::from_folder(&rec).unwrap();
    let (writers, each) = (6, 15);
    std::thread::scope(|s| {
        for w in 0..writers {
            let (db, rows) = (db.clone(), rows.clone());
            s.spawn(move || {
                let mut store = ResultsDb::open(&DbTarget::parse(&db).unwrap()).unwrap();
                for i in 0..each {
                    let mut r = rows.clone();
                    r.path = format!("{}-copy-{w}-{i}", rows.path);
                    store.index(&r).unwrap();
                }
            });
        }
    });
    assert_eq!(history_json(db, &[]).len(), 1 + writers * each);
}

/// `history --html`: a self-contained page with the DUT trend (a marker per record, the
/// limit band) and the turntable trend (k = 1 sin and cos of each calibration with σ bars).
#[test]
fn the_history_page_plots_duts_and_turntables_sqlite() {
    let dir = tempfile::tempdir().unwrap();
    history_page_scenario(&mut Lab::sqlite(dir.path()), dir.path());
}

#[test]
fn the_history_page_plots_duts_and_turntables_postgres() {
    let dir = tempfile::tempdir().unwrap();
    history_page_scenario(&mut Lab::postgres(), dir.path());
}

fn history_page_scenario(lab: &mut Lab, dir: &Path) {
    let db = &lab.db("lab");
    for (i, dut) in ["SN-A", "SN-B", "SN-A"].iter().enumerate() {
        let o = run_cmd(&smoke(), db, dut, &dir.join(format!("r{i}")), &[])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", text(&o));
    }
    // A turntable calibration from a CW and a CCW session of the eq. 12 turntable.
    let cal_file = root().join("calibrations/paper-eq12.toml");
    let mut sessions = Vec::new();
    for (direction, seed) in [("cw", "1"), ("ccw", "2")] {
        let s = dir.join(direction);
        let o = nb()
            .arg("simulate")
            .arg("--out")
            .arg(&s)
            .args([
                "--duration-s",
                "180",
                "--direction",
                direction,
                "--seed",
                seed,
            ])
            .arg("--encoder-error")
            .arg(&cal_file)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", text(&o));
        sessions.push(s);
    }
    let written = dir.join("tt3.toml");
    let o = nb()
        .arg("calibrate")
        .args(&sessions)
        .arg("--out")
        .arg(&written)
        .args(["--turntable-id", "TT-3", "--db"])
        .arg(db)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));

    let page = dir.join("history.html");
    let o = nb()
        .arg("history")
        .arg("--db")
        .arg(db)
        .arg("--html")
        .arg(&page)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let html = std::fs::read_to_string(&page).unwrap();
    // Self-contained: nothing fetched (the SVG namespace URI is a name, not a fetch).
    for fetch in ["<script", "<link", " src=", "url("] {
        assert!(!html.contains(fetch), "the page fetches: {fetch}");
    }
    let section = |id: &str| {
        let start = html
            .find(&format!("id=\"{id}\""))
            .unwrap_or_else(|| panic!("no {id}"));
        let end = html[start..]
            .find("</figure>")
            .map_or(html.len(), |e| start + e);
        html[start..end].to_owned()
    };
    let duts = section("dut-trend");
    assert_eq!(duts.matches("<circle").count(), 3, "a marker per record");
    for label in [
        "SN-A",
        "SN-B",
        "limit ±600″ (ci smoke)",
        "marginal ±400″ (ci smoke)",
    ] {
        assert!(duts.contains(label), "{label} missing from the DUT plot");
    }
    let tables = section("turntable-trend");
    assert_eq!(tables.matches("<circle").count(), 2, "k = 1 sin and cos");
    assert!(tables.contains("TT-3 k=1 sin (A1)") && tables.contains("TT-3 k=1 cos (B1)"));
    // Each record's row links its report, which is there.
    let links: Vec<&str> = html
        .split("href=\"file://")
        .skip(1)
        .map(|s| &s[..s.find('"').unwrap()])
        .collect();
    assert_eq!(links.len(), 3);
    for l in links {
        assert!(Path::new(l).is_file(), "{l}");
    }
    // The calibration is in the database with its σ.
    let mut store = ResultsDb::open(&DbTarget::parse(db).unwrap()).unwrap();
    let cals = store.calibration_history(Some("TT-3")).unwrap();
    assert_eq!(cals.len(), 1);
    let h = cals[0].first_harmonic.as_ref().unwrap();
    assert!(h.sin_sigma_arcsec.unwrap() > 0.0 && h.cos_sigma_arcsec.unwrap() > 0.0);
    // Against the truth the sessions were simulated with (eq. 12: sin −2.2607″, cos −0.8042″).
    assert!(
        (h.sin_arcsec + 2.2607).abs() < 5.0 * h.sin_sigma_arcsec.unwrap() + 0.01,
        "{h:?}"
    );
    assert!(
        (h.cos_arcsec + 0.8042).abs() < 5.0 * h.cos_sigma_arcsec.unwrap() + 0.01,
        "{h:?}"
    );
}
