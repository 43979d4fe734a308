//! Every shipped device file runs every shipped profile it is meant for, the way a user runs
//! it: `northbench virtual` and `northbench run` as separate processes, over the virtual
//! hardware's real protocols (Modbus TCP, serial ASCII and SLCAN on ptys), in real time, with
//! every core kept busy by a CPU hog (a bench host is busy too). Each run must end PASS with
//! complete sessions that `northbench solve` accepts, and no integrity event.
//!
//! The table below says which profiles each device file is for; a shipped file missing from it
//! fails the test, so a new device file or profile cannot ship untried.
mod common;
use common::cpu_hog::CpuHog;
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Device file → the shipped profiles it is meant to run here (empty: real hardware only;
/// such a file must still load).
const MEANT_FOR: &[(&str, &[&str])] = &[
    // The embedded simulator without a device file (`run PROFILE`): it turns the base for
    // multi-position; the sim devices cannot (their bench has one azimuth).
    (EMBEDDED, &["multi-position.toml"]),
    // The sim devices, as fast as possible: every single-position profile.
    (
        "sim.toml",
        &[
            "ci-smoke.toml",
            "acceptance.toml",
            "turntable-calibration.toml",
        ],
    ),
    // Virtual hardware runs in real time: the seconds-long profile (the others take an hour).
    ("virtual-modbus-tcp.toml", &["ci-smoke.toml"]),
    ("virtual-serial-slcan.toml", &["ci-smoke.toml"]),
    // Real hardware.
    ("modbus-turntable.toml", &[]),
    ("serial-turntable.toml", &[]),
    ("socketcan-rlg.toml", &[]),
];

/// The embedded simulator (no `--devices`).
const EMBEDDED: &str = "(embedded simulator)";

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn shipped(dir: &str) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(root().join(dir))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".toml"))
        .collect();
    v.sort();
    v
}

#[test]
fn every_shipped_file_is_classified_and_loads() {
    for name in shipped("devices") {
        assert!(
            MEANT_FOR.iter().any(|(d, _)| *d == name),
            "devices/{name} is shipped but not in MEANT_FOR: say which profiles it runs"
        );
        northbench::device::file::DeviceFile::load(&root().join("devices").join(&name))
            .unwrap_or_else(|e| panic!("devices/{name} does not load: {e}"));
    }
    for name in shipped("profiles") {
        assert!(
            MEANT_FOR.iter().any(|(_, p)| p.contains(&name.as_str())),
            "profiles/{name} is shipped but no device file runs it in MEANT_FOR"
        );
    }
    for (d, profiles) in MEANT_FOR {
        assert!(
            *d == EMBEDDED || root().join("devices").join(d).exists(),
            "devices/{d} listed but missing"
        );
        for p in *profiles {
            assert!(
                root().join("profiles").join(p).exists(),
                "profiles/{p} listed but missing"
            );
        }
    }
}

/// A child process killed when dropped (a failing test leaves no server behind).
struct Killed(Child);
impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn northbench() -> Command {
    Command::new(env!("CARGO_BIN_EXE_northbench"))
}

/// The shipped device file with only its fixed endpoints moved (a free loopback port, serial
/// links in `dir`), so tests can run side by side; everything else as shipped.
fn with_private_endpoints(name: &str, dir: &Path) -> (PathBuf, Vec<PathBuf>) {
    let mut text = std::fs::read_to_string(root().join("devices").join(name)).unwrap();
    if text.contains("127.0.0.1:15020") {
        let port = TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        text = text.replace("127.0.0.1:15020", &format!("127.0.0.1:{port}"));
    }
    let mut links = Vec::new();
    for link in [
        "northbench-modbus-tcp-rlg",
        "northbench-serial-turntable",
        "northbench-slcan-rlg",
    ] {
        let shipped = format!("/tmp/{link}");
        if text.contains(&shipped) {
            let private = dir.join(link);
            text = text.replace(&shipped, private.to_str().unwrap());
            links.push(private);
        }
    }
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    (path, links)
}

fn run_profile(devices: Option<&Path>, profile: &str, out: &Path) -> std::process::Output {
    let mut c = northbench();
    c.args([
        "run",
        root().join("profiles").join(profile).to_str().unwrap(),
    ]);
    if let Some(d) = devices {
        c.args(["--devices", d.to_str().unwrap()]);
    }
    c.args(["--out", out.to_str().unwrap(), "--non-interactive"])
        .output()
        .unwrap()
}

/// The run passed, every session is complete and solves from disk, and nothing was lost.
fn assert_passed(what: &str, out: &Path, o: &std::process::Output) {
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.success(),
        "{what}: exit {:?}\n{stderr}",
        o.status.code()
    );
    let rec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("record.json")).unwrap()).unwrap();
    assert_eq!(rec["outcome"], "PASS", "{what}: {rec:#}");
    let runs = rec["runs"].as_array().unwrap();
    assert!(!runs.is_empty(), "{what}: no runs recorded");
    for run in runs {
        let notes = run["integrity_notes"].as_array().map(Vec::len).unwrap_or(0);
        assert_eq!(notes, 0, "{what}: integrity notes {run:#}");
    }
    for entry in std::fs::read_dir(out).unwrap() {
        let dir = entry.unwrap().path();
        if !dir.join("samples.csv").exists() {
            continue;
        }
        let meta = northbench::session::SessionMeta::read(&dir).unwrap();
        assert_eq!(
            meta.run.unwrap().complete,
            Some(true),
            "{what}: {}",
            dir.display()
        );
        let solved = northbench()
            .args(["solve", dir.to_str().unwrap()])
            .output()
            .unwrap();
        assert!(
            solved.status.success(),
            "{what}: solve {}: {}",
            dir.display(),
            String::from_utf8_lossy(&solved.stderr)
        );
    }
}

fn over_virtual_hardware(name: &str) {
    let (_, profiles) = MEANT_FOR.iter().find(|(d, _)| *d == name).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let (devices, links) = with_private_endpoints(name, tmp.path());
    let _hog = CpuHog::start();
    let server = Killed(
        northbench()
            .args(["virtual", "--devices", devices.to_str().unwrap()])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let t0 = Instant::now();
    while !links.iter().all(|l| l.exists()) {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "virtual never made {links:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(300)); // the TCP server binds alongside
    for profile in *profiles {
        let out = tmp.path().join(format!("rec-{profile}"));
        let o = run_profile(Some(&devices), profile, &out);
        assert_passed(&format!("{name} × {profile} (loaded host)"), &out, &o);
    }
    drop(server);
}

#[test]
fn virtual_modbus_tcp_runs_its_profiles_on_a_loaded_host() {
    over_virtual_hardware("virtual-modbus-tcp.toml");
}

#[test]
fn virtual_serial_slcan_runs_its_profiles_on_a_loaded_host() {
    over_virtual_hardware("virtual-serial-slcan.toml");
}

#[test]
fn sim_devices_and_embedded_simulator_run_their_profiles() {
    let tmp = tempfile::tempdir().unwrap();
    for (devices, path) in [
        ("sim.toml", Some(root().join("devices/sim.toml"))),
        (EMBEDDED, None),
    ] {
        let (_, profiles) = MEANT_FOR.iter().find(|(d, _)| *d == devices).unwrap();
        for profile in *profiles {
            let out = tmp.path().join(format!("rec-{profile}"));
            let o = run_profile(path.as_deref(), profile, &out);
            assert_passed(&format!("{devices} × {profile}"), &out, &o);
        }
    }
}
