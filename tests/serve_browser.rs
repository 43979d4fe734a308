//! The operator panel in a real browser: headless Chromium (Debian's `chromium`) driven over
//! WebDriver (`chromedriver`, Debian's `chromium-driver`; `.ci/run` installs both) by
//! fantoccini, against `northbench serve` started as a process. A technician's paths: start
//! ci-smoke and see PASS; answer the multi-position prompts in the page; start a real-time
//! run, be refused a second start, press Abort, see ABORTED with the table stopped; browse
//! the history. Without chromium or chromedriver the tests fail, naming what is missing.

mod common;

use common::cpu_hog::CpuHog;
use common::panel::Panel;
use fantoccini::{Client, ClientBuilder, Locator};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const LIMIT: Duration = Duration::from_secs(60);

/// A chromedriver on a free loopback port, killed on drop.
struct Driver {
    child: Child,
    port: u16,
    profile: tempfile::TempDir,
}

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn chromedriver() -> Driver {
    for bin in ["/usr/bin/chromedriver", "/usr/bin/chromium"] {
        assert!(
            std::path::Path::new(bin).exists(),
            "{bin} is missing: install Debian's chromium and chromium-driver (.ci/run does)"
        );
    }
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let child = Command::new("/usr/bin/chromedriver")
        .arg(format!("--port={port}"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("chromedriver starts");
    let t0 = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "chromedriver did not listen on {port}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    Driver {
        child,
        port,
        profile: tempfile::tempdir().unwrap(),
    }
}

async fn browser(d: &Driver) -> Client {
    let mut caps = serde_json::Map::new();
    caps.insert(
        "goog:chromeOptions".into(),
        serde_json::json!({
            "binary": "/usr/bin/chromium",
            "args": [
                "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--disable-quic", "--no-first-run", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--window-size=1280,1100",
                format!("--user-data-dir={}", d.profile.path().display()),
            ]
        }),
    );
    ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
        .capabilities(caps)
        .connect(&format!("http://127.0.0.1:{}", d.port))
        .await
        .expect("a Chromium session through chromedriver")
}

async fn click(c: &Client, css: &str) {
    c.find(Locator::Css(css))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
}

async fn type_into(c: &Client, css: &str, keys: &str) {
    c.find(Locator::Css(css))
        .await
        .unwrap()
        .send_keys(keys)
        .await
        .unwrap();
}

async fn text(c: &Client, css: &str) -> String {
    c.find(Locator::Css(css))
        .await
        .unwrap()
        .text()
        .await
        .unwrap()
}

/// Wait until the text of `css` satisfies `ok`; that text.
async fn wait_text(c: &Client, css: &str, what: &str, ok: impl Fn(&str) -> bool) -> String {
    let t0 = Instant::now();
    loop {
        if let Ok(e) = c.find(Locator::Css(css)).await {
            if let Ok(t) = e.text().await {
                if ok(&t) {
                    return t;
                }
            }
        }
        assert!(
            t0.elapsed() < LIMIT,
            "{css}: not {what} within {LIMIT:?}; page says: {}",
            text(c, "body").await
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// The run holding the devices.
fn active(panel: &Panel) -> u64 {
    panel.get_json("/api/runs")["active"]
        .as_u64()
        .expect("a run is active")
}

/// The newest run.
fn last(panel: &Panel) -> u64 {
    let runs = panel.get_json("/api/runs");
    runs["runs"].as_array().unwrap().last().unwrap()["id"]
        .as_u64()
        .unwrap()
}

async fn start_in_page(c: &Client, profile: &str, dut: &str) {
    c.wait()
        .for_element(Locator::Css(&format!("#profile option[value='{profile}']")))
        .await
        .unwrap();
    c.find(Locator::Css("#profile"))
        .await
        .unwrap()
        .select_by_value(profile)
        .await
        .unwrap();
    type_into(c, "#dut", dut).await;
    type_into(c, "#operator", "browser test").await;
    click(c, "#start").await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ci_smoke_started_in_the_page_shows_pass_its_report_and_the_history() {
    let panel = Panel::start(&[]);
    let driver = chromedriver();
    let c = browser(&driver).await;
    c.goto(&panel.url("/")).await.unwrap();
    start_in_page(&c, "ci-smoke.toml", "SN-BR1").await;
    let outcome = wait_text(&c, "#outcome", "a final outcome", |t| !t.is_empty()).await;
    assert_eq!(outcome, "PASS", "{}", text(&c, "body").await);
    assert_eq!(c.find_all(Locator::Css("#runs tr")).await.unwrap().len(), 2);
    let measurements = text(&c, "#measurements").await;
    assert!(
        measurements.contains("mean azimuth − reference"),
        "{measurements}"
    );
    // Abort and emergency stop stay on the page, disabled once the run has finished.
    for b in ["#abort", "#estop"] {
        let e = c.find(Locator::Css(b)).await.unwrap();
        assert!(e.is_displayed().await.unwrap());
        assert!(!e.is_enabled().await.unwrap());
    }
    let report = c.find(Locator::Css("#report")).await.unwrap();
    let href = report.attr("href").await.unwrap().expect("a report link");
    report.click().await.unwrap();
    let body = wait_text(&c, "body", "the report", |t| t.contains("SN-BR1")).await;
    assert!(body.contains("PASS"), "{href}: {body}");

    // The history page lists the record from the results database, filtered by DUT.
    c.goto(&panel.url("/history")).await.unwrap();
    wait_text(&c, "#message", "loaded", |t| t.contains("record(s)")).await;
    type_into(&c, "#filter #dut", "SN-BR1").await;
    click(&c, "#filter button").await;
    wait_text(&c, "#message", "filtered", |t| t == "1 record(s)").await;
    let row = text(&c, "#records tr").await;
    assert!(
        row.contains("SN-BR1") && row.contains("PASS") && row.contains("ci smoke"),
        "{row}"
    );
    click(&c, "#records a").await;
    wait_text(&c, "body", "the record's report", |t| {
        t.contains("SN-BR1") && t.contains("PASS")
    })
    .await;
    c.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_multi_position_prompts_are_answered_in_the_page() {
    let panel = Panel::start(&[]);
    let driver = chromedriver();
    let c = browser(&driver).await;
    c.goto(&panel.url("/")).await.unwrap();
    start_in_page(&c, "multi-position.toml", "SN-BR2").await;
    for angle in [0, 90, 180, 270] {
        let want = format!("turn the base to {angle}°");
        wait_text(&c, "dialog#prompt[open] #prompt-text", "the prompt", |t| {
            t.starts_with(&want)
        })
        .await;
        let status = panel.get_json(&format!("/api/runs/{}", active(&panel)));
        assert_eq!(status["state"], "waiting_for_operator", "{status}");
        click(&c, "#prompt-done").await;
        // The dialog closes and the run at this base angle records.
        panel.wait_status(active(&panel), LIMIT, "past the prompt", |s| {
            s["prompt"].is_null()
                || !s["prompt"]["text"]
                    .as_str()
                    .unwrap_or("")
                    .starts_with(&want)
        });
    }
    let outcome = wait_text(&c, "#outcome", "a final outcome", |t| !t.is_empty()).await;
    assert!(["PASS", "FAIL"].contains(&outcome.as_str()), "{outcome}");
    assert_eq!(c.find_all(Locator::Css("#runs tr")).await.unwrap().len(), 4);
    let st = panel.get_json(&format!("/api/runs/{}", last(&panel)));
    assert_eq!(common::panel::base_angles(&st), [0.0, 90.0, 180.0, 270.0]);
    c.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_real_time_run_is_refused_a_second_start_and_abort_shows_aborted_with_the_table_stopped()
{
    let _hog = CpuHog::start();
    let panel = Panel::start(&["--devices", "devices/real-time-sim.toml"]);
    let driver = chromedriver();
    let c = browser(&driver).await;
    c.goto(&panel.url("/")).await.unwrap();
    start_in_page(&c, "ci-smoke.toml", "SN-BR3").await;
    // The live estimate converging, in real time.
    wait_text(&c, "#live-azimuth", "a live estimate", |t| {
        t.contains("azimuth")
    })
    .await;
    // A third of the run in: the plot has a converging curve to show.
    let id = active(&panel);
    panel.wait_status(id, LIMIT, "a third recorded", |s| {
        s["live"]["samples"].as_u64().unwrap_or(0) > 12_000
    });
    let t0 = Instant::now();
    while c
        .find_all(Locator::Css("#plot polyline"))
        .await
        .unwrap()
        .is_empty()
    {
        assert!(t0.elapsed() < LIMIT, "no live plot");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    // Two 36-s runs at 1 kHz, a third of the first recorded: about 60 s of recording left.
    let st = panel.get_json(&format!("/api/runs/{id}"));
    let eta = st["progress"]["eta_s"].as_f64().expect("an ETA");
    assert!((30.0..120.0).contains(&eta), "ETA {eta} s: {st}");
    assert!(text(&c, "#eta").await.contains("min"), "the page shows it");
    let shot = c.screenshot().await.unwrap();
    assert!(shot.starts_with(b"\x89PNG"));
    std::fs::write(
        std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("panel-mid-run.png"),
        &shot,
    )
    .unwrap();
    // One bench, one run: the page's Start is disabled, and a start from another page is 409.
    assert!(!c
        .find(Locator::Css("#start"))
        .await
        .unwrap()
        .is_enabled()
        .await
        .unwrap());
    let status = c
        .execute(
            "return fetch('/api/runs', {method: 'POST', headers: {'Content-Type': 'application/json'}, body: JSON.stringify({profile: 'ci-smoke.toml'})}).then(r => r.status)",
            vec![],
        )
        .await
        .unwrap();
    assert_eq!(status, 409);
    click(&c, "#abort").await;
    let outcome = wait_text(&c, "#outcome", "a final outcome", |t| !t.is_empty()).await;
    assert_eq!(outcome, "ABORTED");
    let st = panel.wait_finished(id, LIMIT);
    assert_eq!(st["runs"][0]["ended"], "aborted", "{st}");
    assert!(
        st["runs"][0]["end_reason"]
            .as_str()
            .unwrap()
            .contains("the table was commanded to stop"),
        "{st}"
    );
    let rows = text(&c, "#runs").await;
    assert!(rows.contains("aborted"), "{rows}");
    // The devices are free again: Start is enabled.
    let t0 = Instant::now();
    while !c
        .find(Locator::Css("#start"))
        .await
        .unwrap()
        .is_enabled()
        .await
        .unwrap()
    {
        assert!(t0.elapsed() < LIMIT, "Start stays disabled");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    c.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_stops_stay_reachable_at_a_prompt_and_the_page_follows_a_run_started_elsewhere() {
    let panel = Panel::start(&[]);
    let driver = chromedriver();
    let c = browser(&driver).await;
    c.goto(&panel.url("/")).await.unwrap();
    start_in_page(&c, "multi-position.toml", "SN-BR4").await;
    wait_text(&c, "dialog#prompt[open] #prompt-text", "the prompt", |t| {
        t.starts_with("turn the base to 0°")
    })
    .await;
    // The page's own EMERGENCY STOP, not only the dialog's, takes a click while the prompt is up.
    click(&c, "#controls #estop").await;
    let outcome = wait_text(&c, "#outcome", "a final outcome", |t| !t.is_empty()).await;
    assert_eq!(outcome, "ABORTED");
    let first = last(&panel);
    let st = panel.wait_finished(first, LIMIT);
    // No table moves at a prompt: no emergency stop to run, and the record is closed ABORTED
    // by whichever comes first, the procedure seeing the stop or the emergency path.
    assert_eq!(st["emergency_stop"], serde_json::json!([]), "{st}");
    let why = st["error"].as_str().unwrap();
    assert!(
        why.contains("emergency stop (the operator panel)") || why.contains("at the prompt"),
        "{st}"
    );
    assert!(!c
        .find(Locator::Css("dialog#prompt"))
        .await
        .unwrap()
        .is_displayed()
        .await
        .unwrap());

    // A script starts the next run: the open page follows it, stops enabled.
    let second =
        panel.start_run(r#"{"profile": "multi-position.toml", "dut_serial": "SN-SCRIPT"}"#);
    wait_text(&c, "#title", "the new run", |t| {
        t.contains(&format!("run {second}"))
    })
    .await;
    wait_text(&c, "dialog#prompt[open] #prompt-text", "its prompt", |t| {
        t.starts_with("turn the base to 0°")
    })
    .await;
    assert!(c
        .find(Locator::Css("#estop"))
        .await
        .unwrap()
        .is_enabled()
        .await
        .unwrap());
    click(&c, "#prompt-abort").await;
    wait_text(&c, "#outcome", "ABORTED", |t| t == "ABORTED").await;
    let st = panel.wait_finished(second, LIMIT);
    assert!(
        st["error"].as_str().unwrap().contains("at the prompt"),
        "{st}"
    );
    c.close().await.unwrap();
}
