#![allow(dead_code)]
pub mod cpu_hog;
pub mod panel;
pub mod postgres;

use northbench::device::file::DeviceFile;
use std::path::{Path, PathBuf};
use std::time::Duration;

pub fn devices_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("devices")
}

pub fn load(name: &str) -> DeviceFile {
    DeviceFile::load(&devices_dir().join(name)).expect("device file parses")
}

pub fn parse(text: &str) -> DeviceFile {
    DeviceFile::parse(text, Path::new("inline.toml")).expect("inline device file parses")
}

/// Every wait in the tests is bounded by this.
pub const LIMIT: Duration = Duration::from_secs(20);

pub async fn bounded<F: std::future::Future>(f: F) -> F::Output {
    tokio::time::timeout(LIMIT, f)
        .await
        .expect("test step timed out")
}

/// One acquisition with the devices, to completion (bounded in time).
pub async fn acquire_once(
    d: &mut northbench::device::Devices,
    cfg: &northbench::device::acquire::AcquireConfig,
) -> Result<northbench::device::acquire::Acquisition, northbench::device::acquire::AcquireError> {
    use northbench::device::acquire::acquire;
    bounded(acquire(
        &mut *d.turntable,
        &mut *d.rlg,
        cfg,
        std::future::pending(),
    ))
    .await
}

/// Wait (at most 2 s) until the bench's table is commanded to rest.
pub async fn wait_stopped(bench: &northbench::device::sim::SimBench) {
    let t0 = std::time::Instant::now();
    while bench.target_dps() != 0.0 {
        assert!(t0.elapsed() < Duration::from_secs(2), "not stopped");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// Checks that the pymodbus peer can be imported; a test that needs it fails (not skips)
/// without it, as one whose server could not start. `.ci/run` installs it.
pub fn require_pymodbus() {
    let ok = std::process::Command::new("python3")
        .args(["-c", "import pymodbus"])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    assert!(
        ok,
        "pymodbus is not importable: python3 -m pip install -r tests/peers/requirements.txt (.ci/run does)"
    );
}

pub fn peer(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests")
        .join("peers")
        .join(name)
}

/// A started virtual bench and the client-side device file for it.
pub async fn start_virtual(
    file: &DeviceFile,
) -> (northbench::device::virtual_hw::VirtualHardware, DeviceFile) {
    use northbench::device::virtual_hw::{VirtualHardware, VirtualOptions};
    let opts = VirtualOptions {
        tcp_bind_override: Some("127.0.0.1:0".parse().unwrap()),
        inclinometer_tcp_bind_override: Some("127.0.0.1:0".parse().unwrap()),
        link_paths: false,
    };
    let hw = VirtualHardware::start(file, &opts)
        .await
        .expect("virtual hardware starts");
    let client = hw.client_file(file);
    (hw, client)
}

/// Edit a shipped device file's text and parse it.
pub fn load_edited(name: &str, edit: impl FnOnce(String) -> String) -> DeviceFile {
    let text = std::fs::read_to_string(devices_dir().join(name)).unwrap();
    let text = edit(text);
    DeviceFile::parse(&text, Path::new(name)).unwrap_or_else(|e| panic!("{e}"))
}
