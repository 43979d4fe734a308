//! What the device commands (`check`, `virtual`) share: their runtime and the device file.

use super::exit::ExitStatus;
use crate::device::file::DeviceFile;
use std::io::Write;
use std::path::Path;

/// The multi-threaded runtime a device command runs on; a failure to start one is reported
/// (and ends the command as a device error).
pub(super) fn runtime() -> Result<tokio::runtime::Runtime, ExitStatus> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| {
            eprintln!("error: cannot start the async runtime: {e}");
            ExitStatus::Device
        })
}

/// Load the device file at `path`; a bad one is reported on `err` as bad input.
pub(super) fn load_device_file(
    path: &Path,
    err: &mut (dyn Write + Send),
) -> Result<DeviceFile, ExitStatus> {
    DeviceFile::load(path).map_err(|e| {
        let _ = writeln!(err, "error: {e}");
        ExitStatus::BadInput
    })
}
