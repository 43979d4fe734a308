//! The operator panel's JSON API as a script (or the panel) uses it: `northbench serve` as a
//! process, requests over real TCP sockets. Runs that start from the API give the record the
//! CLI gives; one bench runs one procedure; abort and emergency stop end a real-time run with
//! the table commanded to stop; nothing outside the served folders can be named; a
//! non-loopback bind needs a token and every request must carry it.

mod common;

use common::cpu_hog::CpuHog;
use common::panel::{http, Panel};
use std::time::Duration;

const LIMIT: Duration = Duration::from_secs(60);

fn record_json(dir: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("record.json")).unwrap()).unwrap()
}

/// What must agree between two records of one procedure on one simulated bench.
fn essence(rec: &serde_json::Value) -> serde_json::Value {
    let runs: Vec<serde_json::Value> = rec["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            serde_json::json!([
                r["direction"],
                r["samples"],
                r["azimuth_deg"],
                r["azimuth_sigma_arcsec"],
                r["error_arcsec"],
                r["ended"]
            ])
        })
        .collect();
    let measurements: Vec<serde_json::Value> = rec["phases"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|p| p["measurements"].as_array().unwrap().clone())
        .map(|m| serde_json::json!([m["name"], m["value"], m["outcome"]]))
        .collect();
    serde_json::json!({
        "outcome": rec["outcome"], "dut": rec["dut_serial"], "operator": rec["operator"],
        "profile_name": rec["profile_name"], "profile_sha256": rec["profile_sha256"],
        "calibration_sha256": rec["calibration_sha256"], "devices": rec["devices"],
        "runs": runs, "measurements": measurements,
    })
}

#[test]
fn a_run_started_from_the_api_passes_is_indexed_and_gives_the_record_the_cli_gives() {
    let panel = Panel::start(&[]);
    let profiles = panel.get_json("/api/profiles");
    let files: Vec<&str> = profiles["profiles"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["file"].as_str().unwrap())
        .collect();
    assert_eq!(
        files,
        ["ci-smoke.toml", "multi-position.toml"],
        "{profiles}"
    );
    assert_eq!(profiles["profiles"][0]["name"], "ci smoke");
    assert_eq!(profiles["profiles"][0]["kind"], "acceptance");

    let id = panel
        .start_run(r#"{"profile": "ci-smoke.toml", "dut_serial": "SN-P1", "operator": "ana"}"#);
    let st = panel.wait_finished(id, LIMIT);
    assert_eq!(st["outcome"], "PASS", "{st}");
    assert_eq!(st["runs"].as_array().unwrap().len(), 2);
    assert!(st["runs"]
        .as_array()
        .unwrap()
        .iter()
        .all(|r| r["ended"] == "recorded"));
    assert!(
        st["measurements"]
            .as_array()
            .unwrap()
            .iter()
            .any(|m| m["name"] == "mean azimuth − reference" && m["outcome"] == "PASS"),
        "{st}"
    );
    assert_eq!(st["progress"]["fraction"], 1.0);
    let record_id = st["record_id"].as_i64().expect("indexed");
    let report = panel.call("GET", st["report"].as_str().unwrap(), None);
    assert_eq!(report.status, 200);
    assert!(report
        .header("content-type")
        .unwrap()
        .starts_with("text/html"));
    assert!(report.body.contains("PASS") && report.body.contains("SN-P1"));

    // The records filter: this DUT's record, and none of another.
    let recs = panel.get_json("/api/records?dut=SN-P1");
    let list = recs["records"].as_array().unwrap();
    assert_eq!(list.len(), 1, "{recs}");
    assert_eq!(list[0]["id"].as_i64(), Some(record_id));
    assert_eq!(list[0]["outcome"], "PASS");
    let by_id = panel.call("GET", list[0]["report"].as_str().unwrap(), None);
    assert_eq!((by_id.status, by_id.body.len()), (200, report.body.len()));
    assert_eq!(
        panel.get_json("/api/records?dut=SN-OTHER")["records"],
        serde_json::json!([])
    );
    assert_eq!(
        panel.get_json("/api/records?profile=ci%20smoke&outcome=pass")["records"]
            .as_array()
            .unwrap()
            .len(),
        1
    );
    assert_eq!(
        panel.get_json("/api/records?outcome=FAIL")["records"],
        serde_json::json!([])
    );

    // The same procedure from the CLI, on the same simulated bench: the same record.
    let cli_out = panel.path("cli-record");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_northbench"))
        .current_dir(panel.dir.path())
        .args([
            "run",
            "profiles/ci-smoke.toml",
            "--dut",
            "SN-P1",
            "--operator",
            "ana",
            "--out",
        ])
        .arg(&cli_out)
        .args(["--db", "records/northbench.sqlite"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let served = record_json(std::path::Path::new(st["record_dir"].as_str().unwrap()));
    assert_eq!(essence(&served), essence(&record_json(&cli_out)));
    assert_eq!(
        panel.get_json("/api/records?dut=SN-P1")["records"]
            .as_array()
            .unwrap()
            .len(),
        2
    );
}

#[test]
fn one_bench_runs_one_procedure_and_abort_stops_a_real_time_run_under_load() {
    let _hog = CpuHog::start();
    let panel = Panel::start(&["--devices", "devices/real-time-sim.toml"]);
    let id = panel.start_run(r#"{"profile": "ci-smoke.toml", "dut_serial": "SN-RT"}"#);
    let second = panel.call("POST", "/api/runs", Some(r#"{"profile": "ci-smoke.toml"}"#));
    assert_eq!(second.status, 409, "{}", second.body);
    assert!(second.json()["error"]
        .as_str()
        .unwrap()
        .contains("one bench, one run"));
    assert_eq!(panel.get_json("/api/runs")["active"], id);
    // Recording in real time: samples arrive and the live estimate is reported.
    let st = panel.wait_status(id, LIMIT, "recording with a live estimate", |s| {
        s["live"]["samples"].as_u64().unwrap_or(0) > 2000 && s["live"]["azimuth_deg"].is_number()
    });
    assert_eq!(st["state"], "running");
    assert_eq!(st["progress"]["phase"], "run 1 (cw, base 0°)");
    assert_eq!(st["live"]["limit_arcsec"], 600.0);
    assert!(!st["live"]["series"].as_array().unwrap().is_empty());
    let samples_then = st["live"]["samples"].as_u64().unwrap();
    let abort = panel.call("POST", &format!("/api/runs/{id}/abort"), Some("{}"));
    assert_eq!(abort.status, 202, "{}", abort.body);
    let st = panel.wait_finished(id, LIMIT);
    assert_eq!(st["outcome"], "ABORTED", "{st}");
    let run = &st["runs"][0];
    assert_eq!(run["ended"], "aborted", "{st}");
    assert!(
        run["end_reason"]
            .as_str()
            .unwrap()
            .contains("the table was commanded to stop"),
        "{st}"
    );
    assert!(run["samples"].as_u64().unwrap() >= samples_then, "{st}");
    assert_eq!(
        st["runs"].as_array().unwrap().len(),
        1,
        "run 2 never started"
    );
    let rec = record_json(std::path::Path::new(st["record_dir"].as_str().unwrap()));
    assert_eq!(rec["outcome"], "ABORTED");
    assert!(
        st["record_id"].is_i64(),
        "an aborted record is indexed too: {st}"
    );
    // Aborting what has finished is refused; the bench is free again.
    assert_eq!(
        panel
            .call("POST", &format!("/api/runs/{id}/abort"), Some("{}"))
            .status,
        409
    );
    assert_eq!(
        panel.get_json("/api/runs")["active"],
        serde_json::Value::Null
    );
    let next = panel.start_run(r#"{"profile": "ci-smoke.toml"}"#);
    assert_eq!(next, id + 1);
    let es = panel.call(
        "POST",
        &format!("/api/runs/{next}/emergency-stop"),
        Some("{}"),
    );
    assert_eq!(es.status, 200, "{}", es.body);
    let es = es.json();
    let tables = es["tables"].as_array().unwrap();
    // The device acquirer registers its table's own stop path once the run moves it; a stop
    // while the devices were still opening has none to run, and the thread then ends the run.
    assert!(tables.iter().all(|t| t["stopped"] == true), "{es}");
    let st = panel.wait_finished(next, LIMIT);
    assert_eq!(st["outcome"], "ABORTED", "{st}");
    assert!(
        st["error"].as_str().unwrap().contains("emergency stop")
            || st["error"]
                .as_str()
                .unwrap()
                .contains("stopped by the operator"),
        "{st}"
    );
}

#[test]
fn the_emergency_stop_stops_the_table_through_its_own_path_and_closes_the_record() {
    let _hog = CpuHog::start();
    let panel = Panel::start(&["--devices", "devices/real-time-sim.toml"]);
    let id = panel.start_run(r#"{"profile": "ci-smoke.toml"}"#);
    panel.wait_status(id, LIMIT, "recording", |s| {
        s["live"]["samples"].as_u64().unwrap_or(0) > 500
    });
    let es = panel.call(
        "POST",
        &format!("/api/runs/{id}/emergency-stop"),
        Some("{}"),
    );
    assert_eq!(es.status, 200, "{}", es.body);
    let es = es.json();
    let tables = es["tables"].as_array().unwrap();
    assert_eq!(tables.len(), 1, "{es}");
    assert_eq!(tables[0]["stopped"], true, "{es}");
    assert_eq!(es["status"]["state"], "finished");
    assert_eq!(es["status"]["outcome"], "ABORTED");
    assert_eq!(es["status"]["runs"][0]["ended"], "emergency-stop", "{es}");
    let st = panel.wait_finished(id, LIMIT);
    let rec = record_json(std::path::Path::new(st["record_dir"].as_str().unwrap()));
    assert_eq!(rec["outcome"], "ABORTED");
    assert_eq!(rec["runs"][0]["ended"], "emergency-stop");
    assert!(
        rec["error"]
            .as_str()
            .unwrap()
            .contains("emergency stop (the operator panel)"),
        "{rec}"
    );
    assert!(rec["runs"][0]["samples"].as_u64().unwrap() > 0);
    let again = panel.call(
        "POST",
        &format!("/api/runs/{id}/emergency-stop"),
        Some("{}"),
    );
    assert_eq!(again.status, 409, "{}", again.body);
}

#[test]
fn prompts_are_answered_through_the_api_and_an_abort_at_a_prompt_ends_the_run() {
    let panel = Panel::start(&[]);
    let id = panel.start_run(r#"{"profile": "multi-position.toml", "dut_serial": "SN-MP"}"#);
    assert_eq!(
        panel
            .call(
                "POST",
                &format!("/api/runs/{id}/answer"),
                Some(r#"{"prompt_id": 7}"#)
            )
            .status
            / 100,
        4
    );
    for (n, angle) in [0, 90, 180, 270].iter().enumerate() {
        let st = panel.wait_status(id, LIMIT, "waiting for the operator", |s| {
            s["state"] == "waiting_for_operator" && s["prompt"]["id"] == n as u64 + 1
        });
        assert_eq!(
            st["prompt"]["text"],
            format!("turn the base to {angle}°, then press Enter")
        );
        assert_eq!(
            st["runs"].as_array().unwrap().len(),
            n,
            "the run waits for the answer"
        );
        let stale = panel.call(
            "POST",
            &format!("/api/runs/{id}/answer"),
            Some(&format!("{{\"prompt_id\": {n}}}")),
        );
        assert_eq!(
            stale.status, 409,
            "an earlier prompt's answer: {}",
            stale.body
        );
        let ok = panel.call(
            "POST",
            &format!("/api/runs/{id}/answer"),
            Some(&format!("{{\"prompt_id\": {}}}", n + 1)),
        );
        assert_eq!(ok.status, 200, "{}", ok.body);
    }
    let odd = panel.call(
        "POST",
        &format!("/api/runs/{id}/answer"),
        Some(r#"{"prompt": 1}"#),
    );
    assert_eq!(odd.status, 400, "an unknown key: {}", odd.body);
    let st = panel.wait_finished(id, LIMIT);
    assert_eq!(st["runs"].as_array().unwrap().len(), 4, "{st}");
    assert_eq!(common::panel::base_angles(&st), [0.0, 90.0, 180.0, 270.0]);
    assert!(
        ["PASS", "FAIL"].contains(&st["outcome"].as_str().unwrap()),
        "{st}"
    );
    assert_eq!(
        panel
            .call("POST", &format!("/api/runs/{id}/answer"), Some("{}"))
            .status,
        409,
        "no prompt waits"
    );

    // An abort while the prompt waits ends the procedure ABORTED before any run.
    let id = panel.start_run(r#"{"profile": "multi-position.toml"}"#);
    panel.wait_status(id, LIMIT, "waiting", |s| {
        s["state"] == "waiting_for_operator"
    });
    assert_eq!(
        panel
            .call("POST", &format!("/api/runs/{id}/abort"), Some("{}"))
            .status,
        202
    );
    let st = panel.wait_finished(id, LIMIT);
    assert_eq!(st["outcome"], "ABORTED");
    assert!(
        st["error"].as_str().unwrap().contains("at the prompt"),
        "{st}"
    );
    assert_eq!(st["runs"], serde_json::json!([]));
}

#[test]
fn the_events_stream_carries_the_status_until_finished() {
    let panel = Panel::start(&[]);
    let id = panel.start_run(r#"{"profile": "ci-smoke.toml"}"#);
    let r = panel.call("GET", &format!("/api/runs/{id}/events"), None);
    assert_eq!(r.status, 200);
    assert!(r
        .header("content-type")
        .unwrap()
        .starts_with("text/event-stream"));
    let events: Vec<serde_json::Value> = r
        .body
        .lines()
        .filter_map(|l| l.strip_prefix("data: "))
        .map(|d| serde_json::from_str(d).unwrap())
        .collect();
    assert!(r.body.lines().filter(|l| *l == "event: status").count() == events.len());
    let last = events.last().expect("at least one event");
    assert_eq!(
        last["state"], "finished",
        "the stream ends after the finished status"
    );
    assert_eq!(last["outcome"], "PASS");
    assert_eq!(last["devices_busy"], false);
    assert!(events.iter().all(|e| e["id"] == id));
}

#[test]
fn nothing_outside_the_served_folders_can_be_named() {
    let panel = Panel::start(&[]);
    std::fs::write(panel.path("secret.toml"), "[procedure]\n").unwrap();
    for body in [
        r#"{"profile": "../secret.toml"}"#,
        r#"{"profile": "..%2fsecret.toml"}"#,
        r#"{"profile": "%2e%2e%2fsecret.toml"}"#,
        r#"{"profile": "/etc/passwd"}"#,
        r#"{"profile": "ci-smoke.toml", "devices": "../devices/sim.toml"}"#,
        r#"{"profile": "ci-smoke.toml", "devices": "..%2fsim.toml"}"#,
        r#"{"profile": "ci-smoke.toml", "surprise": 1}"#,
        r#"{"profile": 3}"#,
        "not json",
    ] {
        let r = panel.call("POST", "/api/runs", Some(body));
        assert_eq!(r.status, 400, "{body}: {}", r.body);
        assert!(r.json()["error"].is_string(), "{body}: {}", r.body);
    }
    let r = panel.call("POST", "/api/runs", Some(r#"{"profile": "nope.toml"}"#));
    assert_eq!(r.status, 404, "{}", r.body);
    for path in [
        "/api/runs/..%2f..%2fsecret.toml/report",
        "/api/runs/1%2f..%2f..%2fsecret.toml",
        "/records/..%2f..%2fsecret.toml/report",
        "/records/%2e%2e/report",
        "/assets/..%2f..%2fsecret.toml",
        "/assets/../../secret.toml",
        "/../secret.toml",
        "/records/1/report",
        "/api/runs/99",
    ] {
        let r = panel.call("GET", path, None);
        assert!(
            (400..500).contains(&r.status),
            "{path}: {} {}",
            r.status,
            r.body
        );
        assert!(!r.body.contains("[procedure]"), "{path} served the file");
    }
    let big = format!(
        r#"{{"profile": "ci-smoke.toml", "operator": "{}"}}"#,
        "x".repeat(20_000)
    );
    assert_eq!(panel.call("POST", "/api/runs", Some(&big)).status, 413);
    let long = format!(
        r#"{{"profile": "ci-smoke.toml", "operator": "{}"}}"#,
        "x".repeat(300)
    );
    assert_eq!(panel.call("POST", "/api/runs", Some(&long)).status, 400);
    let r = panel.call(
        "POST",
        "/api/runs",
        Some(r#"{"profile": "ci-smoke.toml", "devices": "sim.toml"}"#),
    );
    assert_eq!(
        r.status, 400,
        "a simulator bench cannot be switched to a device file: {}",
        r.body
    );
    assert!(r.json()["error"]
        .as_str()
        .unwrap()
        .contains("serve --devices"));
    // Another site's page in the operator's browser cannot change the bench: a state change
    // needs a JSON body (no form or no-cors fetch sends one) and, with an Origin, this one.
    let host = format!("Host: {}", panel.addr);
    for headers in [
        vec![host.as_str()],
        vec![host.as_str(), "Content-Type: text/plain"],
        vec![
            host.as_str(),
            "Content-Type: application/json",
            "Origin: http://localhost:8999",
        ],
        vec![
            host.as_str(),
            "Content-Type: application/json",
            "Origin: null",
        ],
    ] {
        let r = http(panel.addr, "POST", "/api/runs/1/abort", None, &headers);
        assert_eq!(r.status, 403, "{headers:?}: {}", r.body);
    }
    let own = format!("Origin: http://{}", panel.addr);
    let r = http(
        panel.addr,
        "POST",
        "/api/runs/1/abort",
        None,
        &[
            host.as_str(),
            "Content-Type: application/json",
            own.as_str(),
        ],
    );
    assert_eq!(
        r.status, 404,
        "past the origin rule, to the unknown run: {}",
        r.body
    );
    assert_eq!(
        panel.call("GET", "/api/records?outcome=bogus", None).status,
        400
    );
    // A page elsewhere reaching the bench through the browser (DNS rebinding): refused.
    let r = http(
        panel.addr,
        "GET",
        "/api/profiles",
        None,
        &["Host: bench.example.com"],
    );
    assert_eq!(r.status, 403, "{}", r.body);
}

#[test]
fn a_non_loopback_bind_needs_a_token_and_then_every_request_carries_it() {
    let serve = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_northbench"))
            .args(["serve", "--profiles"])
            .arg(common::panel::root().join("profiles"))
            .args(args)
            .env_remove("NORTHBENCH_PANEL_TOKEN")
            .output()
            .unwrap()
    };
    let out = serve(&["--bind", "0.0.0.0:0"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("not a loopback address") && err.contains("--token"),
        "{err}"
    );
    let out = serve(&["--bind", "0.0.0.0:0", "--token", "short"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("at least 16"));
    let out = serve(&["--bind", "not-an-address"]);
    assert_eq!(out.status.code(), Some(2));

    let token = "bench&7+0123456789%abcdef";
    let panel = Panel::start_in(common::panel::bench_folder(), "0.0.0.0:0", &[], Some(token));
    let bare = http(panel.addr, "GET", "/api/profiles", None, &[]);
    assert_eq!(bare.status, 401, "{}", bare.body);
    assert!(bare.json()["error"].as_str().unwrap().contains("token"));
    let wrong = http(
        panel.addr,
        "GET",
        "/api/profiles",
        None,
        &["Authorization: Bearer bench-7-0123456789abcdeX"],
    );
    assert_eq!(wrong.status, 401);
    assert_eq!(
        http(
            panel.addr,
            "GET",
            "/api/profiles",
            None,
            &["Cookie: northbench_token=nope"]
        )
        .status,
        401
    );
    assert_eq!(
        http(
            panel.addr,
            "POST",
            "/api/runs",
            Some(r#"{"profile": "ci-smoke.toml"}"#),
            &[]
        )
        .status,
        401
    );
    assert_eq!(
        panel.get_json("/api/profiles")["profiles"]
            .as_array()
            .unwrap()
            .len(),
        2
    );
    // The browser: opened once with ?token=, it gets the cookie and carries it after.
    // The browser's address bar sends the token percent-encoded.
    let page = http(
        panel.addr,
        "GET",
        "/?token=bench%267%2B0123456789%25abcdef",
        None,
        &[],
    );
    assert_eq!(page.status, 200);
    let cookie = page.header("set-cookie").expect("the token cookie");
    assert!(
        cookie.contains("HttpOnly") && cookie.contains("SameSite=Strict"),
        "{cookie}"
    );
    let pair = cookie.split(';').next().unwrap();
    let with_cookie = http(
        panel.addr,
        "GET",
        "/api/profiles",
        None,
        &[&format!("Cookie: {pair}")],
    );
    assert_eq!(with_cookie.status, 200);
    assert_eq!(http(panel.addr, "GET", "/", None, &[]).status, 401);
}

#[test]
fn a_panic_in_a_handler_answers_500_and_stops_the_run_with_the_table_commanded_to_stop() {
    use northbench::serve::{router_with, Access, Bench, BenchConfig, StartRequest};
    let _hog = CpuHog::start();
    let dir = common::panel::bench_folder();
    let bench = Bench::new(BenchConfig {
        profiles_dir: dir.path().join("profiles"),
        devices: Some(dir.path().join("devices/real-time-sim.toml")),
        records_dir: dir.path().join("records"),
        db: Some(
            dir.path()
                .join("records/northbench.sqlite")
                .display()
                .to_string(),
        ),
    });
    let rt = tokio::runtime::Runtime::new().unwrap();
    let listener = rt
        .block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))
        .unwrap();
    let addr = listener.local_addr().unwrap();
    let access = Access::new(addr, None).unwrap();
    // A lab's own route with a bug in it.
    let extra = axum::Router::new().route(
        "/lab/buggy",
        axum::routing::get(|| async {
            let v: Vec<u8> = Vec::new();
            let x = v[std::hint::black_box(3)];
            x.to_string()
        }),
    );
    let app = router_with(bench.clone(), access, extra);
    rt.spawn(async move { axum::serve(listener, app).await.unwrap() });
    let run = bench
        .start(StartRequest {
            profile: "ci-smoke.toml".into(),
            dut_serial: None,
            operator: None,
            devices: None,
        })
        .unwrap();
    let t0 = std::time::Instant::now();
    while northbench::serve::RunStatus::of(&run)
        .live
        .is_none_or(|l| l.samples < 500)
    {
        assert!(t0.elapsed() < LIMIT, "not recording");
        std::thread::sleep(Duration::from_millis(50));
    }
    let r = http(addr, "GET", "/lab/buggy", None, &[]);
    assert_eq!(r.status, 500, "{}", r.body);
    assert!(r.json()["error"]
        .as_str()
        .unwrap()
        .contains("asked to stop"));
    let t0 = std::time::Instant::now();
    while !run.procedure_ended() {
        assert!(t0.elapsed() < LIMIT, "the run goes on after the panic");
        std::thread::sleep(Duration::from_millis(50));
    }
    let st = northbench::serve::RunStatus::of(&run);
    assert_eq!(st.outcome, northbench::Outcome::Aborted, "{st:?}");
    assert_eq!(st.runs[0].ended, "aborted");
    assert!(
        st.runs[0]
            .end_reason
            .as_deref()
            .unwrap()
            .contains("the table was commanded to stop"),
        "{st:?}"
    );
    // The server still answers.
    assert_eq!(http(addr, "GET", "/api/profiles", None, &[]).status, 200);
}

#[test]
fn many_clients_that_never_read_do_not_slow_the_acquisition() {
    use std::io::Write;
    let _hog = CpuHog::start();
    let panel = Panel::start(&["--devices", "devices/real-time-sim.toml"]);
    let id = panel.start_run(r#"{"profile": "ci-smoke.toml"}"#);
    panel.wait_status(id, LIMIT, "recording", |s| {
        s["live"]["samples"].as_u64().unwrap_or(0) > 1000
    });
    // 40 event streams whose clients never read a byte (their socket buffers fill, the
    // server's writes to them wait), and 20 more that hang up at once.
    let mut stalled = Vec::new();
    for i in 0..60 {
        let mut s = std::net::TcpStream::connect(panel.addr).unwrap();
        write!(
            s,
            "GET /api/runs/{id}/events HTTP/1.1\r\nHost: {}\r\n\r\n",
            panel.addr
        )
        .unwrap();
        if i < 40 {
            stalled.push(s);
        }
    }
    let samples = |s: &serde_json::Value| s["live"]["samples"].as_u64().unwrap_or(0);
    let t0 = std::time::Instant::now();
    let first = samples(&panel.get_json(&format!("/api/runs/{id}")));
    std::thread::sleep(Duration::from_secs(6));
    let st = panel.get_json(&format!("/api/runs/{id}"));
    let rate = (samples(&st) - first) as f64 / t0.elapsed().as_secs_f64();
    // The simulated RLG runs at 1 kHz of wall-clock time.
    assert!(
        rate > 700.0,
        "{rate:.0} samples/s with 40 stalled clients: {st}"
    );
    assert_eq!(st["state"], "running");
    drop(stalled);
    assert_eq!(
        panel
            .call("POST", &format!("/api/runs/{id}/abort"), Some("{}"))
            .status,
        202
    );
    assert_eq!(panel.wait_finished(id, LIMIT)["outcome"], "ABORTED");
}
