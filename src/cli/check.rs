//! `northbench check`: connect, identify, read status and a second of samples per device.

use super::device_command::{load_device_file, runtime};
use super::exit::ExitStatus;
use crate::device::check::check_devices;
use std::io::Write;
use std::path::PathBuf;

/// `northbench check`: connect, identify, read status and one second of samples.
#[derive(Debug, Clone, clap::Args)]
pub struct CheckArgs {
    /// Device file (e.g. devices/sim.toml).
    #[arg(long)]
    pub devices: PathBuf,
    /// Seconds of RLG samples to read.
    #[arg(long, default_value_t = 1.0)]
    pub window_s: f64,
}

/// Blocking entry for `northbench check`.
pub(crate) fn run_check(args: &CheckArgs) -> ExitStatus {
    match runtime() {
        Ok(rt) => rt.block_on(check_main(
            args,
            &mut std::io::stdout(),
            &mut std::io::stderr(),
        )),
        Err(status) => status,
    }
}

/// `northbench check` inside a runtime.
pub async fn check_main(
    args: &CheckArgs,
    out: &mut (dyn Write + Send),
    err: &mut (dyn Write + Send),
) -> ExitStatus {
    let file = match load_device_file(&args.devices, err) {
        Ok(f) => f,
        Err(status) => return status,
    };
    if !(args.window_s.is_finite() && args.window_s > 0.0 && args.window_s <= 60.0) {
        let _ = writeln!(err, "error: --window-s must be in (0, 60]");
        return ExitStatus::BadInput;
    }
    let lines = check_devices(&file, args.window_s).await;
    for l in &lines {
        let _ = writeln!(out, "{l}");
    }
    if lines.iter().all(|l| l.pass) {
        ExitStatus::Ok
    } else {
        ExitStatus::Device
    }
}
