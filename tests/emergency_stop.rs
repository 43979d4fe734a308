//! The second Ctrl-C is an immediate stop: `northbench run` against `northbench virtual`
//! (Modbus TCP turntable, SLCAN RLG), its Modbus link stuck so the graceful stop of the first
//! Ctrl-C cannot get through; the second Ctrl-C stops the table through a connection of its
//! own and exits 130. Alone in its binary (signals, child processes).
mod common;
use northbench::device::file::DeviceFile;
use northbench::device::Turntable;
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Children are killed (by their own pid) whatever happens to the test.
struct Kill(Child);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn lines_of(r: impl std::io::Read + Send + 'static) -> Arc<Mutex<Vec<String>>> {
    let v = Arc::new(Mutex::new(Vec::new()));
    let w = Arc::clone(&v);
    std::thread::spawn(move || {
        for l in BufReader::new(r).lines().map_while(Result::ok) {
            w.lock().unwrap().push(l);
        }
    });
    v
}

fn wait_for(lines: &Arc<Mutex<Vec<String>>>, what: &str, limit: Duration) {
    let t0 = Instant::now();
    while !lines.lock().unwrap().iter().any(|l| l.contains(what)) {
        assert!(
            t0.elapsed() < limit,
            "no line containing {what:?} within {limit:?}: {:#?}",
            lines.lock().unwrap()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn sigint(pid: u32) {
    let ok = Command::new("kill")
        .args(["-INT", &pid.to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
}

/// The table's measured rate, read over a fresh Modbus connection of the test's own.
fn rate_dps(file: &DeviceFile) -> f64 {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let mut tt =
            northbench::device::turntable::modbus::ModbusTurntable::from_config(&file.turntable)
                .unwrap();
        common::bounded(tt.status()).await.unwrap().rate_dps
    })
}

#[test]
fn second_sigint_stops_the_table_on_its_own_connection_and_exits_130() {
    let dir = tempfile::tempdir().unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let hang_after_s = 8.0;
    // Requests on the stuck link wait 5 s: the graceful stop cannot reach the table before
    // the second Ctrl-C has exited.
    let text = std::fs::read_to_string(common::devices_dir().join("virtual-modbus-tcp.toml"))
        .unwrap()
        .replace("127.0.0.1:15020", &format!("127.0.0.1:{port}"))
        .replace(
            "/tmp/northbench-modbus-tcp-rlg",
            dir.path().join("rlg").to_str().unwrap(),
        )
        .replace("request_timeout_s = 2.0", "request_timeout_s = 5.0")
        + &format!("\n[faults]\nunresponsive_after_s = {hang_after_s}\n");
    let devices = dir.path().join("devices.toml");
    std::fs::write(&devices, &text).unwrap();
    let file = DeviceFile::load(&devices).unwrap();

    let bin = env!("CARGO_BIN_EXE_northbench");
    let mut virt = Kill(
        Command::new(bin)
            .args(["virtual", "--devices", devices.to_str().unwrap()])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let virt_out = lines_of(virt.0.stdout.take().unwrap());
    wait_for(&virt_out, "serving", Duration::from_secs(10));
    let served = Instant::now();

    // One run at the virtual bench's site (its [sim] defaults: latitude 28.2°).
    let profile = dir.path().join("profile.toml");
    std::fs::write(
        &profile,
        "[procedure]\nname = \"emergency stop\"\nkind = \"acceptance\"\n\
         [site]\nlatitude_deg = 28.2\nreference_azimuth_deg = 0.0\n\
         [runs]\ncount = 1\nduration_s = 36.0\nrate_dps = 10.0\ndirections = \"cw\"\n\
         [limits]\nazimuth_error_arcsec = { max = 600.0 }\n",
    )
    .unwrap();
    let out = dir.path().join("rec");
    let db = dir.path().join("results.sqlite");
    let mut run = Kill(
        Command::new(bin)
            .args([
                "run",
                profile.to_str().unwrap(),
                "--devices",
                devices.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
                "--db",
                db.to_str().unwrap(),
                "--non-interactive",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let run_err = lines_of(run.0.stderr.take().unwrap());
    wait_for(
        &run_err,
        "waiting for the zero pulse",
        Duration::from_secs(15),
    );
    // Past the spin-up (which polls the status) and into the stuck link, which the latched
    // recording does not use.
    while served.elapsed() < Duration::from_secs_f64(hang_after_s + 0.5) {
        assert!(
            run.0.try_wait().unwrap().is_none(),
            "the run ended early: {:#?}",
            run_err.lock().unwrap()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let spinning = rate_dps(&file);
    assert!(
        (spinning - 10.0).abs() < 0.1,
        "the table should spin at 10 °/s before the stop, reads {spinning}"
    );

    sigint(run.0.id());
    std::thread::sleep(Duration::from_millis(300));
    sigint(run.0.id());
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = run.0.try_wait().unwrap() {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(4),
            "no exit after the second SIGINT: {:#?}",
            run_err.lock().unwrap()
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    // The reader thread may still be behind the exited process: wait for its last line.
    wait_for(&run_err, "exiting now", Duration::from_secs(2));
    let stderr = run_err.lock().unwrap().join("\n");
    assert_eq!(status.code(), Some(130), "{stderr}");
    assert!(
        stderr.contains("modbus-tcp") && stderr.contains("commanded to stop"),
        "{stderr}"
    );
    // The record is written after the table stop and lists the run it interrupted.
    let stopped_at = stderr.find("commanded to stop").unwrap();
    let recorded_at = stderr.find("record written").expect(&stderr);
    assert!(stopped_at < recorded_at, "{stderr}");
    let rec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("record.json")).unwrap()).unwrap();
    assert_eq!(rec["outcome"], "ABORTED");
    assert!(rec["error"].as_str().unwrap().contains("emergency stop"));
    assert_eq!(rec["runs"][0]["ended"], "emergency-stop");
    let csv = std::fs::read(out.join("run-01/samples.csv")).unwrap();
    let rows = (csv.iter().filter(|&&b| b == b'\n').count() as u64).saturating_sub(1);
    assert!(rec["runs"][0]["samples"].as_u64().unwrap() <= rows);
    let meta = northbench::session::SessionMeta::read(&out.join("run-01")).unwrap();
    assert_eq!(meta.run.unwrap().outcome.as_deref(), Some("emergency-stop"));
    // Indexed before the exit, as every finished record is.
    let history = Command::new(bin)
        .args(["history", "--json", "--db", db.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(history.status.success(), "{history:?}");
    let listed: serde_json::Value = serde_json::from_slice(&history.stdout).unwrap();
    let records = listed["records"].as_array().unwrap();
    assert_eq!(records.len(), 1, "{listed:#}");
    assert_eq!(records[0]["outcome"], "ABORTED", "{listed:#}");
    // The controller ramps down at 10 °/s²: at rest within about a second.
    let t0 = Instant::now();
    loop {
        let r = rate_dps(&file);
        if r.abs() < 1e-6 {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(3),
            "the table still turns at {r} °/s after the emergency stop"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}
