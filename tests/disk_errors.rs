//! A full disk, for real: `northbench run` in a child process whose file-size limit
//! (`setrlimit(RLIMIT_FSIZE)`, SIGXFSZ ignored) makes the OS refuse a write past it with EFBIG,
//! as a full filesystem refuses one with ENOSPC. The first failed write is reported with its
//! file, the run stops (on devices the table is commanded to stop), the exit status is 3 (not
//! 2, bad input), and `record.json` / `session.toml` are whole files, never truncated.
mod common;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Limit every file the command writes to `limit` bytes.
fn limit_file_size(cmd: &mut Command, limit: u64) {
    // SAFETY: between fork and exec the closure only makes two async-signal-safe system calls.
    unsafe {
        cmd.pre_exec(move || {
            let lim = libc::rlimit {
                rlim_cur: limit as libc::rlim_t,
                rlim_max: limit as libc::rlim_t,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &lim) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            if libc::signal(libc::SIGXFSZ, libc::SIG_IGN) == libc::SIG_ERR {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
}

fn northbench_limited(args: &[&str], limit: u64) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_northbench"));
    cmd.args(args)
        .env("HOSTNAME", "bench")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    limit_file_size(&mut cmd, limit);
    cmd.output().unwrap()
}

fn shipped(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text)
        .unwrap_or_else(|e| panic!("{} is not whole JSON: {e}", path.display()))
}

/// Whole rows (newline-terminated lines after the header) in a session's samples.csv.
fn rows(session: &Path) -> u64 {
    let bytes = std::fs::read(session.join("samples.csv")).unwrap();
    bytes.iter().filter(|&&b| b == b'\n').count() as u64 - 1
}

/// No temporary file of an atomic write is left anywhere under `dir`.
fn assert_no_temporaries(dir: &Path) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        assert!(
            !p.to_string_lossy().ends_with(".tmp"),
            "left behind: {}",
            p.display()
        );
        if p.is_dir() {
            assert_no_temporaries(&p);
        }
    }
}

#[test]
fn a_full_disk_during_a_run_names_samples_csv_stops_and_exits_3() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rec");
    let profile = shipped("profiles/ci-smoke.toml");
    // A 36-s run writes about 1.3 MB of samples: the limit cuts run 1 short.
    let o = northbench_limited(
        &[
            "run",
            profile.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        300_000,
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(3), "{stderr}");
    let samples = out.join("run-01").join("samples.csv");
    assert_eq!(std::fs::metadata(&samples).unwrap().len(), 300_000);
    assert!(
        stderr.contains(&format!(
            "recording to {}: File too large",
            samples.display()
        )),
        "{stderr}"
    );
    // The run stopped at the failed write: no second run.
    assert!(!out.join("run-02").exists());
    let rec = json(&out.join("record.json"));
    assert_eq!(rec["outcome"], "ERROR");
    assert!(
        rec["error"]
            .as_str()
            .unwrap()
            .contains("run-01/samples.csv"),
        "{}",
        rec["error"]
    );
    let runs = rec["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 1);
    assert_eq!(runs[0]["ended"], "error");
    assert_eq!(runs[0]["session"], "run-01");
    let kept = rows(&out.join("run-01"));
    assert!(kept > 1000, "{kept}");
    assert_eq!(runs[0]["samples"].as_u64(), Some(kept));
    assert!(runs[0]["azimuth_deg"].is_null(), "not solved, not made up");
    // The session is kept, marked incomplete, its provenance says how it ended, and the rows
    // on disk still solve (the cut last line dropped).
    let meta = northbench::session::SessionMeta::read(&out.join("run-01")).unwrap();
    assert!(!meta.is_complete());
    assert_eq!(meta.run.unwrap().outcome.as_deref(), Some("error"));
    let solved = Command::new(env!("CARGO_BIN_EXE_northbench"))
        .args(["solve", out.join("run-01").to_str().unwrap(), "--json"])
        .output()
        .unwrap();
    assert!(
        solved.status.success(),
        "{}",
        String::from_utf8_lossy(&solved.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&solved.stdout).unwrap();
    assert_eq!(v["samples"].as_u64(), Some(kept));
    assert!(out.join("report.html").exists());
    assert_no_temporaries(&out);
}

#[test]
fn a_record_that_cannot_be_written_stops_the_procedure_before_any_run() {
    let dir = tempfile::tempdir().unwrap();
    // A small profile without a calibration: its copy fits under the limit, the record
    // (which grows as the first run is listed) does not.
    let profile = dir.path().join("p.toml");
    std::fs::write(
        &profile,
        "[procedure]\nname = \"full disk\"\nkind = \"acceptance\"\n\
         [site]\nlatitude_deg = 28.2\nreference_azimuth_deg = 226.54\n\
         [runs]\ncount = 1\nduration_s = 36.0\nrate_dps = 10.0\ndirections = \"cw\"\n\
         [limits]\nazimuth_error_arcsec = { max = 600.0 }\n",
    )
    .unwrap();
    let limit = 1000;
    assert!(std::fs::metadata(&profile).unwrap().len() < limit);
    let out = dir.path().join("rec");
    let o = northbench_limited(
        &[
            "run",
            profile.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        limit,
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(3), "{stderr}");
    let record = out.join("record.json");
    assert!(
        stderr.contains(&format!(
            "recording to {}: File too large",
            record.display()
        )),
        "{stderr}"
    );
    assert!(
        !out.join("run-01").exists(),
        "no run starts without a record"
    );
    // What is on disk is a whole record (the last version that could be written), never a
    // truncated one.
    if record.exists() {
        let rec = json(&record);
        assert_eq!(rec["outcome"], "RUNNING");
    }
    assert_no_temporaries(&out);
}

#[test]
fn a_full_disk_on_a_device_run_names_the_file_and_stops_the_table() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rec");
    let profile = shipped("profiles/ci-smoke.toml");
    let devices = shipped("devices/sim.toml");
    let limit = 200_000;
    let o = northbench_limited(
        &[
            "run",
            profile.to_str().unwrap(),
            "--devices",
            devices.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        limit,
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(3), "{stderr}");
    let rec = json(&out.join("record.json"));
    assert_eq!(rec["outcome"], "ERROR");
    assert_eq!(rec["runs"][0]["ended"], "error");
    // The error names the file that reached the limit (the raw frame log grows fastest).
    let error = rec["error"].as_str().unwrap();
    let run = out.join("run-01");
    let full: Vec<_> = ["samples.csv", "rlg.candump.log", "turntable.log"]
        .into_iter()
        .filter(|f| std::fs::metadata(run.join(f)).unwrap().len() == limit)
        .collect();
    assert_eq!(full.len(), 1, "{full:?}");
    assert!(
        error.contains(&format!("run-01/{}: File too large", full[0])),
        "{error}"
    );
    assert!(
        stderr.contains(full[0]) && stderr.contains("File too large"),
        "{stderr}"
    );
    // The acquisition stopped on it and commanded the table to stop (the last turntable call).
    let tt = std::fs::read_to_string(run.join("turntable.log")).unwrap();
    assert_eq!(tt.lines().last(), Some("stop"), "{tt}");
    assert!(
        stderr.contains("the table was commanded to stop"),
        "{stderr}"
    );
    assert_no_temporaries(&out);
}

/// Children are killed (by their own pid) whatever happens to the test.
struct Kill(std::process::Child);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Against `northbench virtual` (a Modbus TCP table in another process, SLCAN RLG on a pty):
/// after the failed write the real table is at rest.
#[test]
fn a_full_disk_against_a_virtual_modbus_table_leaves_it_at_rest() {
    use std::io::{BufRead, BufReader};
    let _load = common::cpu_hog::CpuHog::start();
    let dir = tempfile::tempdir().unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let text = std::fs::read_to_string(common::devices_dir().join("virtual-modbus-tcp.toml"))
        .unwrap()
        .replace("127.0.0.1:15020", &format!("127.0.0.1:{port}"))
        .replace(
            "/tmp/northbench-modbus-tcp-rlg",
            dir.path().join("rlg").to_str().unwrap(),
        );
    let devices = dir.path().join("devices.toml");
    std::fs::write(&devices, &text).unwrap();
    let file = northbench::device::file::DeviceFile::load(&devices).unwrap();
    let bin = env!("CARGO_BIN_EXE_northbench");
    let mut virt = Kill(
        Command::new(bin)
            .args(["virtual", "--devices", devices.to_str().unwrap()])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let mut lines = BufReader::new(virt.0.stdout.take().unwrap()).lines();
    let t0 = Instant::now();
    loop {
        let l = lines.next().expect("virtual ended").unwrap();
        if l.contains("serving") {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "virtual never served"
        );
    }
    std::thread::spawn(move || for _ in lines {});
    let profile = dir.path().join("profile.toml");
    std::fs::write(
        &profile,
        "[procedure]\nname = \"full disk\"\nkind = \"acceptance\"\n\
         [site]\nlatitude_deg = 28.2\nreference_azimuth_deg = 0.0\n\
         [runs]\ncount = 1\nduration_s = 36.0\nrate_dps = 10.0\ndirections = \"cw\"\n\
         [limits]\nazimuth_error_arcsec = { max = 600.0 }\n",
    )
    .unwrap();
    let out = dir.path().join("rec");
    // 150 kB of raw frames take a few seconds at 1 kHz: the table is spinning by then.
    let mut cmd = Command::new(bin);
    cmd.args([
        "run",
        profile.to_str().unwrap(),
        "--devices",
        devices.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--non-interactive",
    ])
    .stdout(Stdio::null())
    .stderr(Stdio::piped());
    limit_file_size(&mut cmd, 150_000);
    let mut run = Kill(cmd.spawn().unwrap());
    let mut err = String::new();
    let mut stderr = run.0.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        std::io::Read::read_to_string(&mut stderr, &mut err).unwrap();
        err
    });
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = run.0.try_wait().unwrap() {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(90),
            "the run never ended"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let stderr = reader.join().unwrap();
    assert_eq!(status.code(), Some(3), "{stderr}");
    assert!(stderr.contains("File too large"), "{stderr}");
    let rec = json(&out.join("record.json"));
    assert_eq!(rec["outcome"], "ERROR", "{stderr}");
    assert!(rec["error"].as_str().unwrap().contains("File too large"));
    let tt = std::fs::read_to_string(out.join("run-01/turntable.log")).unwrap();
    assert!(
        tt.lines().any(|l| l.starts_with("command")),
        "the table was commanded to turn: {tt}"
    );
    assert_eq!(tt.lines().last(), Some("stop"), "{tt}");
    // The controller ramps down at 10 °/s²: at rest within about a second.
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let rate = || {
        rt.block_on(async {
            use northbench::device::Turntable;
            let mut tt = northbench::device::turntable::modbus::ModbusTurntable::from_config(
                &file.turntable,
            )
            .unwrap();
            common::bounded(tt.status()).await.unwrap().rate_dps
        })
    };
    let t0 = Instant::now();
    loop {
        let r = rate();
        if r.abs() < 1e-6 {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "the table still turns at {r} °/s after the failed write"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// `session.toml` and `record.json` are rewritten atomically: when the new version cannot be
/// written (here: the file-size limit of a child process, so the OS refuses it), the old one
/// is left whole and no temporary file remains. The child is this test binary, re-run on
/// this one test.
#[test]
fn atomic_rewrites_keep_the_old_file_when_the_new_one_cannot_be_written() {
    if let Ok(dir) = std::env::var("NORTHBENCH_DISK_ERRORS_CHILD") {
        child_rewrites(Path::new(&dir));
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let meta = northbench::simulate::Scenario::default().session_meta();
    meta.write(&dir.path().join("session.toml")).unwrap();
    let old_session = std::fs::read(dir.path().join("session.toml")).unwrap();
    std::fs::write(dir.path().join("record.json"), "{\"old\": true}\n").unwrap();
    let mut cmd = Command::new(std::env::current_exe().unwrap());
    cmd.args([
        "atomic_rewrites_keep_the_old_file_when_the_new_one_cannot_be_written",
        "--exact",
        "--nocapture",
        "--test-threads=1",
    ])
    .env("NORTHBENCH_DISK_ERRORS_CHILD", dir.path());
    limit_file_size(&mut cmd, 2000);
    let o = cmd.output().unwrap();
    assert!(
        o.status.success(),
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(String::from_utf8_lossy(&o.stdout).contains("child: both rewrites refused"));
    assert_eq!(
        std::fs::read(dir.path().join("session.toml")).unwrap(),
        old_session
    );
    assert_eq!(
        std::fs::read_to_string(dir.path().join("record.json")).unwrap(),
        "{\"old\": true}\n"
    );
    assert_no_temporaries(dir.path());
}

/// In the child (file size limited to 2000 bytes): rewrites larger than that must fail with
/// the OS error and leave the old files.
fn child_rewrites(dir: &Path) {
    let mut meta = northbench::simulate::Scenario::default().session_meta();
    meta.run.get_or_insert_with(Default::default).profile = Some("x".repeat(4000));
    let e = meta.write(&dir.join("session.toml")).unwrap_err();
    assert_eq!(e.raw_os_error(), Some(libc::EFBIG), "{e}");
    let p =
        northbench::procedure::profile::Profile::read(&shipped("profiles/ci-smoke.toml")).unwrap();
    let ctx = northbench::procedure::RunContext {
        operator: Some("y".repeat(4000)),
        ..Default::default()
    };
    let rec = northbench::procedure::record::TestRecord::new(&p, &ctx, "devices".into());
    let e = rec.write(&dir.join("record.json")).unwrap_err();
    assert_eq!(e.source.raw_os_error(), Some(libc::EFBIG), "{e}");
    assert!(e.to_string().contains("record.json"), "{e}");
    println!("child: both rewrites refused");
}
