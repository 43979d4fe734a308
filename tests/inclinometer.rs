//! The base's two-axis inclinometer: read before and after every run, its lean recorded as
//! the session's `[tilt]` and compensated by the solver; read over Modbus TCP, Modbus RTU and
//! serial ASCII from `northbench virtual`; a lean that changes during a run is an integrity
//! event; an inclinometer that cannot be read stops the procedure before the table moves; bad
//! `[inclinometer]` tables are refused with file, line and key.
mod common;

use northbench::device::file::DeviceFile;
use northbench::device::inclinometer::measure;
use northbench::device::open_devices;
use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn northbench() -> Command {
    Command::new(env!("CARGO_BIN_EXE_northbench"))
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// `northbench virtual` serving `file`, once it says it serves; killed on drop.
struct Served(std::process::Child);

impl Served {
    fn start(file: &Path) -> Served {
        let mut child = northbench()
            .args(["virtual", "--devices", file.to_str().unwrap()])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let out = std::io::BufReader::new(child.stdout.take().unwrap());
        let served = Served(child);
        for line in out.lines() {
            if line.unwrap().contains("serving") {
                return served;
            }
        }
        panic!("northbench virtual ended without serving");
    }
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The shipped tilted bench, its text edited.
fn tilted(edit: impl FnOnce(String) -> String) -> String {
    edit(std::fs::read_to_string(root().join("devices/tilted-sim.toml")).unwrap())
}

/// Noise-free, level encoder (no harmonics), the lean towards `lean_az` from north and the
/// inclinometer's +x towards encoder angle `mount`, its +y as `y_axis` says.
fn noise_free(lean_az: f64, mount: f64, y_axis: &str) -> String {
    tilted(|t| {
        let start = t.find("[sim.encoder]").unwrap();
        let end = t.find("# The inclinometer on the base.").unwrap();
        let t = format!(
            "{}[sim.encoder]\na0_arcsec = 0.0\nharmonics = []\n\n{}",
            &t[..start],
            &t[end..]
        );
        t.replace("arw_deg_per_sqrt_h = 0.0003", "arw_deg_per_sqrt_h = 0.0")
            .replace(
                "axis_lean_azimuth_deg = 300.0",
                &format!("axis_lean_azimuth_deg = {lean_az}"),
            )
            .replace(
                "x_axis_toward_encoder_deg = 30.0",
                &format!("x_axis_toward_encoder_deg = {mount}"),
            )
            .replace("y_axis = \"alpha\"", &format!("y_axis = \"{y_axis}\""))
    })
}

/// A CW and a CCW run of 10 revolutions at 20 °/s, no calibration, at the simulated site.
fn profile(dir: &Path, on_event: &str) -> PathBuf {
    let p = dir.join("tilt.toml");
    std::fs::write(
        &p,
        format!(
            r#"[procedure]
name = "tilt"
kind = "acceptance"

[site]
latitude_deg = 28.2
reference_azimuth_deg = 226.54

[runs]
count = 2
duration_s = 180.0
rate_dps = 20.0
directions = "alternate"

[limits]
azimuth_error_arcsec = {{ max = 600.0 }}

[integrity]
on_event = "{on_event}"
"#
        ),
    )
    .unwrap();
    p
}

/// `northbench run` of `profile` on the device-file text `devices`: the output, the record and
/// the record's folder.
fn run(
    dir: &Path,
    devices: &str,
    profile: &Path,
) -> (std::process::Output, serde_json::Value, PathBuf) {
    let d = dir.join(format!("devices-{}.toml", free_port()));
    std::fs::write(&d, devices).unwrap();
    let out = dir.join(format!("rec-{}", free_port()));
    let o = northbench()
        .args([
            "run",
            profile.to_str().unwrap(),
            "--devices",
            d.to_str().unwrap(),
        ])
        .args(["--out", out.to_str().unwrap(), "--non-interactive"])
        .output()
        .unwrap();
    let rec = std::fs::read_to_string(out.join("record.json"))
        .map(|t| serde_json::from_str(&t).unwrap())
        .unwrap_or(serde_json::Value::Null);
    (o, rec, out)
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

fn without_inclinometer(text: &str) -> String {
    let at = text.find("[inclinometer]").unwrap();
    let end = text.find("[faults]").unwrap();
    format!("{}{}", &text[..at], &text[end..])
}

#[test]
fn the_lean_the_inclinometer_reads_is_compensated_in_both_directions() {
    let dir = tempfile::tempdir().unwrap();
    let p = profile(dir.path(), "abort");
    // Two lean directions, two mountings of the inclinometer (the reading is turned into the
    // encoder frame: a wrong turn would compensate the wrong lean).
    for (lean_az, mount, y_axis) in [(300.0, 30.0, "alpha"), (140.0, -200.0, "against-alpha")] {
        let text = noise_free(lean_az, mount, y_axis);
        let (o, rec, out) = run(dir.path(), &text, &p);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{lean_az}/{mount}: {stderr}");
        let (_, bare, _) = run(dir.path(), &without_inclinometer(&text), &p);
        for i in 0..2 {
            let r = &rec["runs"][i];
            let err = r["error_arcsec"].as_f64().unwrap();
            let tilt = r["tilt"].as_str().unwrap();
            assert!(
                tilt.starts_with("compensated") && tilt.contains("(inclinometer)"),
                "{tilt}"
            );
            // Noise-free 180 s: the quantization floor is ~2.8″ (the reported σ); the lean's
            // effect is ~27″.
            let sigma = r["azimuth_sigma_arcsec"].as_f64().unwrap();
            assert!(
                err.abs() < 2.0 && err.abs() < sigma,
                "{lean_az}/{mount} run {i}: {err}″ off (σ {sigma}″) with the lean compensated"
            );
            let uncompensated = bare["runs"][i]["error_arcsec"].as_f64().unwrap();
            assert_eq!(bare["runs"][i]["tilt"], "not compensated");
            assert!(
                uncompensated.abs() > 10.0 && (uncompensated - err).abs() > 10.0,
                "{lean_az}/{mount} run {i}: the 60″ lean moved the azimuth by only {uncompensated}″"
            );
            // The readings, in the encoder frame: 60″ towards β = lean azimuth − φ.
            let beta = (lean_az - 226.54f64).to_radians();
            let incl = &r["inclinometer"];
            for when in ["before", "after"] {
                let x = incl[when]["x_arcsec"].as_f64().unwrap();
                let y = incl[when]["y_arcsec"].as_f64().unwrap();
                assert!(
                    (x - 60.0 * beta.cos()).abs() < 1e-6 && (y - 60.0 * beta.sin()).abs() < 1e-6,
                    "{incl:#}"
                );
            }
            assert_eq!(incl["change_arcsec"].as_f64(), Some(0.0));
            assert_eq!(r["integrity_notes"].as_array().unwrap().len(), 0, "{r:#}");
            // The session says so too, so a solve from disk compensates it again.
            let s =
                northbench::session::SessionMeta::read(&out.join(r["session"].as_str().unwrap()))
                    .unwrap();
            let t = s.tilt.unwrap();
            assert_eq!(t.source, northbench::session::TiltSource::Inclinometer);
            assert!((t.x_arcsec - 60.0 * beta.cos()).abs() < 1e-6, "{t:?}");
        }
    }
}

#[test]
fn a_lean_that_changes_during_a_run_is_an_integrity_event() {
    let dir = tempfile::tempdir().unwrap();
    let p = profile(dir.path(), "mark");
    // 0.2″ a second of bench time: a run of ~190 s drifts ~38″, beyond max_change_arcsec = 5.
    let text = noise_free(300.0, 30.0, "alpha").replace(
        "[faults]\n",
        "[faults]\ninclinometer_drift_arcsec_per_s = 0.2\n",
    );
    let (o, rec, out) = run(dir.path(), &text, &p);
    let stderr = String::from_utf8_lossy(&o.stderr);
    for i in 0..2 {
        let r = &rec["runs"][i];
        let change = r["inclinometer"]["change_arcsec"].as_f64().unwrap_or(0.0);
        assert!(change > 5.0, "run {i}: {change}″\n{stderr}");
        let notes = r["integrity_notes"].to_string();
        assert!(
            notes.contains("the lean changed by") && notes.contains("max_change_arcsec = 5"),
            "{notes}"
        );
        // The session's [tilt] is the mean of the readings before and after.
        let incl = &r["inclinometer"];
        let mean = |k: &str| {
            (incl["before"][k].as_f64().unwrap() + incl["after"][k].as_f64().unwrap()) / 2.0
        };
        let s = northbench::session::SessionMeta::read(&out.join(r["session"].as_str().unwrap()))
            .unwrap();
        let t = s.tilt.unwrap();
        assert!(
            (t.x_arcsec - mean("x_arcsec")).abs() < 1e-9
                && (t.y_arcsec - mean("y_arcsec")).abs() < 1e-9
                && (incl["after"]["x_arcsec"].as_f64().unwrap()
                    - incl["before"]["x_arcsec"].as_f64().unwrap())
                .abs()
                    > 5.0,
            "{t:?} vs {incl:#}"
        );
    }
}

#[test]
fn an_inclinometer_that_cannot_be_read_stops_the_procedure_before_the_table_moves() {
    let dir = tempfile::tempdir().unwrap();
    let p = profile(dir.path(), "abort");
    let port = free_port();
    let text = tilted(|t| {
        t.replace(
            "kind = \"sim\"\nx_axis_toward_encoder_deg",
            "kind = \"modbus-tcp\"\nx_axis_toward_encoder_deg",
        )
        .replace(
            "[faults]\n",
            &format!(
                "[inclinometer.modbus]\naddress = \"127.0.0.1:{port}\"\n[inclinometer.modbus.registers]\nx_arcsec = {{ address = 0, type = \"i32\", scale = 0.001, table = \"input\" }}\ny_arcsec = {{ address = 2, type = \"i32\", scale = 0.001, table = \"input\" }}\n\n[faults]\n"
            ),
        )
    });
    let (o, rec, out) = run(dir.path(), &text, &p);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        o.status.code(),
        Some(3),
        "device failure exit code\n{stderr}"
    );
    let error = rec["error"].as_str().unwrap_or_default();
    assert!(
        error.contains("reading the inclinometer before run 1")
            && error.contains(&port.to_string()),
        "{error}\n{stderr}"
    );
    // Nothing was recorded: the table was never commanded to move.
    let runs = rec["runs"].as_array().unwrap();
    assert!(
        runs.iter().all(|r| r["samples"].as_u64() == Some(0)),
        "{rec:#}"
    );
    let recorded = walk(&out)
        .into_iter()
        .filter(|p| p.ends_with("samples.csv"))
        .count();
    assert_eq!(recorded, 0, "no session was begun");
}

/// The `[inclinometer]` of each transport, reached at `endpoint` (a TCP address or a path).
fn transport_section(kind: &str, endpoint: &str) -> String {
    let head = format!("[inclinometer]\nkind = \"{kind}\"\nx_axis_toward_encoder_deg = 30.0\ny_axis = \"alpha\"\nmax_change_arcsec = 5.0\nreadings = 3\nrequest_timeout_s = 2.0\n");
    let regs = "[inclinometer.modbus.registers]\nx_arcsec = { address = 0, type = \"i32\", scale = 0.001, table = \"input\" }\ny_arcsec = { address = 2, type = \"f32\", word_order = \"little\", scale = 1.0 }\nidentity = { address = 10, type = \"string\", count = 16, table = \"input\" }\n";
    match kind {
        "modbus-tcp" => format!("{head}[inclinometer.modbus]\naddress = \"{endpoint}\"\n{regs}"),
        "modbus-rtu" => format!("{head}[inclinometer.modbus]\npath = \"{endpoint}\"\nslave_id = 7\n{regs}"),
        _ => format!("{head}[inclinometer.serial]\npath = \"{endpoint}\"\nbaud = 9600\nterminator = \"\\r\"\nread = {{ send = \"RD\", expect = \"X{{x_deg:.7}},Y{{y_deg:.7}},T{{_}}\" }}\nidentify = {{ send = \"ID\", expect = \"ID {{id}}\" }}\n"),
    }
}

fn with_section(section: &str) -> String {
    tilted(|t| {
        let at = t.find("[inclinometer]").unwrap();
        let end = t.find("[faults]").unwrap();
        format!("{}{section}\n{}", &t[..at], &t[end..])
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_virtual_inclinometer_is_read_over_modbus_tcp_modbus_rtu_and_serial() {
    for kind in ["modbus-tcp", "modbus-rtu", "serial"] {
        let text = with_section(&transport_section(kind, "127.0.0.1:15021"));
        let served =
            DeviceFile::parse(&text, Path::new("served.toml")).unwrap_or_else(|e| panic!("{e}"));
        let (hw, client) = common::start_virtual(&served).await;
        let mut devices = open_devices(&client).unwrap();
        let dev = devices.inclinometer.as_mut().unwrap();
        let cfg = client.inclinometer.as_ref().unwrap();
        let m = common::bounded(measure(&mut **dev, cfg))
            .await
            .unwrap_or_else(|e| panic!("{kind}: {e}"));
        let (x, y) = hw.bench.lean_encoder_arcsec;
        // Modbus x: 0.001″ a count; f32 y; serial: degrees to 7 places (0.00036″).
        assert!(
            (m.x_arcsec - x).abs() < 0.002 && (m.y_arcsec - y).abs() < 0.002,
            "{kind}: {m:?} vs ({x}, {y})"
        );
        assert_eq!(m.readings, 3);
        let id = dev.identity();
        assert_eq!(id.adapter, kind);
        assert_eq!(
            id.description, "northbench virtual inclinometer",
            "{kind}: {id:?}"
        );
        hw.shutdown().await;
    }
}

#[test]
fn a_procedure_reads_the_inclinometer_from_northbench_virtual_over_tcp() {
    let dir = tempfile::tempdir().unwrap();
    let addr = format!("127.0.0.1:{}", free_port());
    let text = with_section(&transport_section("modbus-tcp", &addr));
    let served = dir.path().join("served.toml");
    std::fs::write(&served, &text).unwrap();
    let v = Served::start(&served);
    let p = profile(dir.path(), "abort");
    let (o, rec, _) = run(dir.path(), &text, &p);
    drop(v);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    for i in 0..2 {
        let r = &rec["runs"][i];
        assert!(
            r["tilt"].as_str().unwrap().contains("(inclinometer)"),
            "{r:#}"
        );
        assert!(
            (r["inclinometer"]["before"]["x_arcsec"].as_f64().unwrap() - 17.081).abs() < 0.01,
            "{r:#}"
        );
    }
}

#[test]
fn bad_inclinometer_tables_are_refused_with_file_line_and_key() {
    let cases: [(&str, &str, &str, &str); 5] = [
        (
            "x_axis_toward_encoder_deg = 30.0",
            "x_axis_toward_encoder_deg = 400.0",
            "inclinometer.x_axis_toward_encoder_deg",
            "[-360, 360]",
        ),
        (
            "max_change_arcsec = 5.0",
            "max_change_arcsec = 0.0",
            "inclinometer.max_change_arcsec",
            "arcsec",
        ),
        (
            "readings = 5",
            "readings = 0",
            "inclinometer.readings",
            "[1, 1000]",
        ),
        (
            "readings = 5",
            "readings = 5\nsamples = 3",
            "samples",
            "unknown field",
        ),
        (
            "kind = \"sim\"\nx_axis",
            "kind = \"modbus-tcp\"\nx_axis",
            "inclinometer.modbus",
            "needs an [inclinometer.modbus] table",
        ),
    ];
    let base = tilted(|t| t);
    for (from, to, key, says) in cases {
        assert_eq!(base.matches(from).count(), 1, "{from}");
        let text = base.replacen(from, to, 1);
        let e = DeviceFile::parse(&text, Path::new("bench.toml")).unwrap_err();
        let msg = e.to_string();
        assert_eq!(e.key.as_deref(), Some(key), "{msg}");
        assert!(
            msg.starts_with("bench.toml:") && e.line.is_some() && msg.contains(says),
            "{msg}"
        );
    }
    // A serial query whose answer captures no reading.
    let text = with_section(
        &transport_section("serial", "/tmp/x").replace("X{x_deg:.7},Y{y_deg:.7}", "X{x_deg:.7}"),
    );
    let e = DeviceFile::parse(&text, Path::new("bench.toml")).unwrap_err();
    assert_eq!(
        e.key.as_deref(),
        Some("inclinometer.serial.read.expect"),
        "{e}"
    );
    // A `sim` inclinometer on real devices would read a bench that is not there.
    let text = std::fs::read_to_string(root().join("devices/virtual-modbus-tcp.toml")).unwrap()
        + "\n[inclinometer]\nkind = \"sim\"\nx_axis_toward_encoder_deg = 0.0\ny_axis = \"alpha\"\nmax_change_arcsec = 5.0\n";
    let e = DeviceFile::parse(&text, Path::new("bench.toml")).unwrap_err();
    assert_eq!(e.key.as_deref(), Some("inclinometer.kind"), "{e}");
    // Overlapping registers.
    let text = with_section(&transport_section("modbus-tcp", "127.0.0.1:502").replace(
        "address = 2, type = \"f32\", word_order = \"little\", scale = 1.0",
        "address = 1, type = \"i32\", scale = 0.001, table = \"input\"",
    ));
    let e = DeviceFile::parse(&text, Path::new("bench.toml")).unwrap_err();
    assert_eq!(
        e.key.as_deref(),
        Some("inclinometer.modbus.registers.y_arcsec"),
        "{e}"
    );
}
