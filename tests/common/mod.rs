#![allow(dead_code)]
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
    tokio::time::timeout(LIMIT, f).await.expect("test step timed out")
}
