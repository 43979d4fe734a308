//! Every shipped device file runs every shipped profile it is meant for, the way a user runs
//! it: `northbench virtual` and `northbench run` as separate processes, over the virtual
//! hardware's real protocols (Modbus TCP, serial ASCII and SLCAN on ptys), in real time, with
//! every core kept busy by a CPU hog (a bench host is busy too). Each run must end PASS with
//! complete sessions that `northbench solve` accepts, and no integrity event.
//!
//! The table below says which profiles each device file is for; a shipped file missing from it
//! fails the test, so a new device file or profile cannot ship untried.
#[path = "common/fault_bench.rs"]
mod fault_bench;
use fault_bench::{northbench, one_bench, root, CpuHog, Endpoints, Transport};
use std::path::Path;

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
            "gyro-characterization.toml",
        ],
    ),
    // The sim devices on a bench that is not level, with the base's inclinometer.
    ("tilted-sim.toml", &["ci-smoke.toml"]),
    // Virtual hardware runs in real time: the seconds-long profile (the others take an hour).
    ("virtual-modbus-tcp.toml", &["ci-smoke.toml"]),
    ("virtual-serial-slcan.toml", &["ci-smoke.toml"]),
    // A recording played back: it runs only the profile it was recorded with,
    // devices/replay/profile.toml (device_file_cli's the_shipped_replay_example_checks_and_runs).
    ("replay-session.toml", &[]),
    // Real hardware.
    ("modbus-turntable.toml", &[]),
    ("serial-turntable.toml", &[]),
    ("socketcan-rlg.toml", &[]),
];

/// The embedded simulator (no `--devices`).
const EMBEDDED: &str = "(embedded simulator)";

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

fn run_profile(devices: Option<&Path>, profile: &str, out: &Path) -> std::process::Output {
    let mut c = northbench();
    c.args([
        "run",
        root().join("profiles").join(profile).to_str().unwrap(),
    ]);
    if let Some(d) = devices {
        c.args(["--devices", d.to_str().unwrap()]);
    }
    // Every run names its DUT, as a technician does (a characterization needs it).
    c.args(["--dut", "SN-SHIPPED-FILES"]);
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

/// One bench at a time on the loaded host ([`one_bench`]): a hog per core and one virtual
/// bench is a busy bench host.
fn over_virtual_hardware(transport: Transport) {
    let _one = one_bench();
    let name = transport.file_name();
    let (_, profiles) = MEANT_FOR.iter().find(|(d, _)| *d == name).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let (text, endpoints) = Endpoints::private(transport, tmp.path());
    // Where the virtual table rests before the first run is the simulator's, not the device
    // file's: at 300° its zero pulse comes right after the settle, not up to a revolution
    // (36 s of real time) later.
    assert!(text.contains("\n[sim]\n"), "{name} has no [sim] table");
    let text = text.replacen("\n[sim]\n", "\n[sim]\ninitial_angle_deg = 300.0\n", 1);
    let devices = tmp.path().join(name);
    std::fs::write(&devices, text).unwrap();
    let _hog = CpuHog::start();
    let _server = endpoints.start_virtual(&devices);
    for profile in *profiles {
        let out = tmp.path().join(format!("rec-{profile}"));
        let o = run_profile(Some(&devices), profile, &out);
        assert_passed(&format!("{name} × {profile} (loaded host)"), &out, &o);
    }
}

#[test]
fn virtual_modbus_tcp_runs_its_profiles_on_a_loaded_host() {
    over_virtual_hardware(Transport::ModbusTcp);
}

#[test]
fn virtual_serial_slcan_runs_its_profiles_on_a_loaded_host() {
    over_virtual_hardware(Transport::Serial);
}

#[test]
fn sim_devices_and_embedded_simulator_run_their_profiles() {
    let tmp = tempfile::tempdir().unwrap();
    for (devices, path) in [
        ("sim.toml", Some(root().join("devices/sim.toml"))),
        (
            "tilted-sim.toml",
            Some(root().join("devices/tilted-sim.toml")),
        ),
        (EMBEDDED, None),
    ] {
        let (_, profiles) = MEANT_FOR.iter().find(|(d, _)| *d == devices).unwrap();
        for profile in *profiles {
            let out = tmp.path().join(format!("rec-{devices}-{profile}"));
            let o = run_profile(path.as_deref(), profile, &out);
            assert_passed(&format!("{devices} × {profile}"), &out, &o);
        }
    }
}
