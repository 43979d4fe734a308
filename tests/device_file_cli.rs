//! `check` and `run` refuse a bad device file (exit 2, file:line: key) before anything starts:
//! no connection is opened to the turntable's address and no record directory is written.
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn nb(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_northbench"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("northbench runs")
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// 1-based line of the first line of `text` that starts with `prefix`.
fn line_of(text: &str, prefix: &str) -> usize {
    text.lines()
        .position(|l| l.trim_start().starts_with(prefix))
        .unwrap_or_else(|| panic!("no line starts with {prefix:?}"))
        + 1
}

/// No client has connected to `l` (non-blocking accept).
fn nobody_connected(l: &TcpListener) -> bool {
    l.set_nonblocking(true).unwrap();
    matches!(l.accept(), Err(e) if e.kind() == std::io::ErrorKind::WouldBlock)
}

#[test]
fn check_and_run_refuse_bad_values_before_anything_starts() {
    let dir = tempfile::tempdir().unwrap();
    // A live "controller": if anything tried to connect, it would be seen here.
    let controller = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = controller.local_addr().unwrap().port();
    let good = std::fs::read_to_string(root().join("devices/virtual-modbus-tcp.toml"))
        .unwrap()
        .replace("127.0.0.1:15020", &format!("127.0.0.1:{port}"));
    let cases = [
        (
            "sample_rate_hz",
            "sample_rate_hz = 1e-308",
            "rlg.sample_rate_hz",
            "1e-308 Hz is outside the allowed range [1, 100000] Hz",
        ),
        (
            "sample_rate_hz",
            "sample_rate_hz = 1e308",
            "rlg.sample_rate_hz",
            "1e308 Hz is outside",
        ),
        (
            "azimuth_deg",
            "azimuth_deg = inf",
            "sim.azimuth_deg",
            "inf is not a finite number",
        ),
        (
            "latitude_deg",
            "latitude_deg = nan",
            "instrument.latitude_deg",
            "NaN is not a finite number",
        ),
        (
            "baud",
            "baud = 0",
            "rlg.slcan.baud",
            "0 bit/s is outside the allowed range [300, 4000000] bit/s",
        ),
    ];
    for (i, (prefix, replacement, key, says)) in cases.iter().enumerate() {
        let line = line_of(&good, prefix);
        let text: String = good
            .lines()
            .enumerate()
            .map(|(n, l)| if n + 1 == line { *replacement } else { l })
            .collect::<Vec<_>>()
            .join("\n");
        // The key that is wrong sits on the last line of the replacement.
        let bad_line = line + replacement.lines().count() - 1;
        let path = dir.path().join(format!("bad-{i}.toml"));
        std::fs::write(&path, &text).unwrap();
        let p = path.to_str().unwrap();
        let expect = format!("{p}:{bad_line}: key `{key}`: ");

        let out = nb(&["check", "--devices", p]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "check {replacement}: {err}");
        assert!(err.contains(&expect), "check {replacement}: {err}");
        assert!(err.contains(says), "check {replacement}: {err}");
        assert!(out.stdout.is_empty(), "nothing was checked");

        let rec = dir.path().join(format!("rec-{i}"));
        let out = nb(&[
            "run",
            "profiles/ci-smoke.toml",
            "--devices",
            p,
            "--non-interactive",
            "--out",
            rec.to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "run {replacement}: {err}");
        assert!(err.contains(&expect), "run {replacement}: {err}");
        assert!(err.contains(says), "run {replacement}: {err}");
        assert!(!rec.exists(), "run {replacement}: nothing recorded");
        assert!(
            nobody_connected(&controller),
            "{replacement}: a connection was opened"
        );
    }
}

#[test]
fn a_device_file_that_is_not_utf8_is_bad_input_with_its_line() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("latin1.toml");
    let mut bytes = std::fs::read(root().join("devices/sim.toml")).unwrap();
    // "max_rate_dps = 20.0" with a Latin-1 degree sign in a comment on line 6.
    let text = String::from_utf8(bytes.clone()).unwrap();
    let line = line_of(&text, "max_rate_dps");
    let at = text.find("max_rate_dps").unwrap();
    bytes.splice(at..at, b"# 20\xB0/s\n".iter().copied());
    std::fs::write(&path, &bytes).unwrap();
    for cmd in [
        vec!["check", "--devices", path.to_str().unwrap()],
        vec![
            "run",
            "profiles/ci-smoke.toml",
            "--devices",
            path.to_str().unwrap(),
            "--out",
            dir.path().join("rec").to_str().unwrap(),
        ],
    ] {
        let out = nb(&cmd);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{cmd:?}: {err}");
        assert!(
            err.contains(&format!("{}:{line}: not UTF-8: byte 0xB0", path.display())),
            "{cmd:?}: {err}"
        );
    }
}

/// The `[instrument]` of the simulated bench (devices/sim.toml), for a replay device file.
const INSTRUMENT: &str = "[instrument]\nlatitude_deg = 28.2\nscale_factor_arcsec_per_pulse = 0.466\nsensitive_axis_elevation_deg = 30.0\nreference_azimuth_deg = 226.54\nangle_random_walk_deg_per_sqrt_h = 0.0003\n";

/// The default frame layout of the simulated RLG (what `sim` writes into its candump log).
const SIM_FRAME: &str = "[rlg.frame]\ncan_id = 0x101\ncounter = { offset_byte = 0, width_bytes = 2, wrap_bits = 16 }\nsequence = { offset_byte = 2, width_bytes = 1 }\nstatus = { offset_byte = 3, fault_mask = 0xF0 }\nlatched_angle = { offset_byte = 4, width_bytes = 4, scale_deg_per_lsb = 8.381903171539307e-8 }\n";

fn record(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("record.json")).unwrap()).unwrap()
}

#[test]
fn a_recorded_run_replays_through_a_device_file_for_check_run_and_replay() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // One run of one revolution at 20°/s on the simulator, 100 samples a second.
    let profile = d.join("one-run.toml");
    std::fs::write(
        &profile,
        format!(
            "[procedure]\nname = \"one run\"\nkind = \"acceptance\"\ncalibration_file = \"{}\"\n\
             [site]\nlatitude_deg = 28.2\nreference_azimuth_deg = 226.540\n\
             [runs]\ncount = 1\nduration_s = 18.0\nrate_dps = 20.0\ndirections = \"cw\"\n\
             [limits]\nazimuth_error_arcsec = {{ max = 900.0 }}\n",
            root().join("calibrations/paper-eq12.toml").display()
        ),
    )
    .unwrap();
    let sim = d.join("sim100.toml");
    let sim_text = std::fs::read_to_string(root().join("devices/sim.toml"))
        .unwrap()
        .replace("sample_rate_hz = 1000.0", "sample_rate_hz = 100.0");
    assert!(sim_text.contains("sample_rate_hz = 100.0"));
    std::fs::write(&sim, sim_text).unwrap();
    let live = d.join("live");
    let out = nb(&[
        "run",
        profile.to_str().unwrap(),
        "--devices",
        sim.to_str().unwrap(),
        "--out",
        live.to_str().unwrap(),
    ]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let log = std::fs::read_to_string(live.join("run-01/rlg.candump.log")).unwrap();
    assert!(
        log.starts_with("(17") || log.starts_with("(18"),
        "epoch time: {}",
        &log[..40]
    );

    // The replay device file sits next to the record; its paths are relative to it.
    let replay = live.join("replay.toml");
    std::fs::write(
        &replay,
        format!(
            "[turntable]\nkind = \"replay\"\nmax_rate_dps = 20.0\nmax_accel_dps2 = 10.0\n\
             [turntable.replay]\npath = \"run-01/turntable.log\"\n\
             [rlg]\nkind = \"replay\"\nsync = \"latched\"\nsample_rate_hz = 100.0\n\
             [rlg.replay]\npath = \"run-01/rlg.candump.log\"\n{SIM_FRAME}{INSTRUMENT}"
        ),
    )
    .unwrap();

    let out = nb(&["check", "--devices", replay.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}");
    assert!(stdout.contains("PASS turntable: replay"), "{stdout}");
    assert!(stdout.contains("PASS rlg: replay"), "{stdout}");
    assert!(stdout.contains("100 samples (0 dropped"), "{stdout}");

    let again = d.join("again");
    let out = nb(&[
        "run",
        profile.to_str().unwrap(),
        "--devices",
        replay.to_str().unwrap(),
        "--out",
        again.to_str().unwrap(),
    ]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (a, b) = (record(&live), record(&again));
    let (ra, rb) = (&a["runs"][0], &b["runs"][0]);
    assert_eq!(ra["samples"], rb["samples"]);
    let (aza, azb) = (
        ra["azimuth_deg"].as_f64().unwrap(),
        rb["azimuth_deg"].as_f64().unwrap(),
    );
    // The same samples; the replay counts time from the log's first frame, so the session
    // times are shifted by that frame's time since connect: the azimuth moves by rounding only.
    assert!((aza - azb).abs() < 1e-6, "{aza} vs {azb}");
    assert!(
        b["devices"].as_str().unwrap().contains("RLG replay"),
        "{}",
        b["devices"]
    );
    // The replayed run's raw RLG frames are logged again, frame for frame.
    let relog = std::fs::read_to_string(again.join("run-01/rlg.candump.log")).unwrap();
    let frames = |t: &str| -> Vec<String> {
        t.lines()
            .map(|l| l.split_once(") ").unwrap().1.to_string())
            .collect()
    };
    let (relogged, logged) = (frames(&relog), frames(&log));
    assert_eq!(relogged.len(), logged.len());
    assert!(relogged == logged, "the same frames in the same order");

    // And `northbench replay` re-processes that record.
    let re = d.join("re");
    let out = nb(&[
        "replay",
        again.to_str().unwrap(),
        "--out",
        re.to_str().unwrap(),
    ]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(record(&re)["runs"][0]["azimuth_deg"], rb["azimuth_deg"]);
}

#[test]
fn the_shipped_replay_example_checks_and_runs() {
    let out = nb(&["check", "--devices", "devices/replay-session.toml"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("PASS rlg: replay"), "{stdout}");
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let out = nb(&[
        "run",
        "devices/replay/profile.toml",
        "--devices",
        "devices/replay-session.toml",
        "--out",
        rec.to_str().unwrap(),
    ]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(record(&rec)["outcome"], "PASS");
}
