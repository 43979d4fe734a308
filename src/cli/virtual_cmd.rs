//! `northbench virtual`: serve simulated devices behind real protocol servers until SIGTERM
//! or Ctrl-C.

use super::device_command::{load_device_file, runtime};
use super::exit::ExitStatus;
use crate::device::virtual_hw::{VirtualHardware, VirtualOptions};
use crate::device::{DeviceError, ErrorKind};
use std::io::Write;
use std::path::PathBuf;

/// `northbench virtual`: serve simulated devices over real protocols until SIGTERM/Ctrl-C.
#[derive(Debug, Clone, clap::Args)]
pub struct VirtualArgs {
    /// Device file describing what to serve (e.g. devices/virtual-modbus-tcp.toml).
    #[arg(long)]
    pub devices: PathBuf,
    /// Stop by itself after this many seconds (default: serve until stopped).
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Do not create symlinks at the device file's serial paths (print the pty paths only).
    #[arg(long)]
    pub no_links: bool,
}

/// Blocking entry for `northbench virtual`.
pub(crate) fn run_virtual(args: &VirtualArgs) -> ExitStatus {
    match runtime() {
        Ok(rt) => rt.block_on(virtual_main(
            args,
            &mut std::io::stdout(),
            &mut std::io::stderr(),
        )),
        Err(status) => status,
    }
}

/// SIGTERM / Ctrl-C, registered up front so a signal arriving right after the endpoints are
/// printed is not lost.
struct StopSignals {
    #[cfg(unix)]
    term: Option<tokio::signal::unix::Signal>,
    #[cfg(unix)]
    int: Option<tokio::signal::unix::Signal>,
}

impl StopSignals {
    fn register() -> Self {
        #[cfg(unix)]
        {
            use tokio::signal::unix::{signal, SignalKind};
            StopSignals {
                term: signal(SignalKind::terminate()).ok(),
                int: signal(SignalKind::interrupt()).ok(),
            }
        }
        #[cfg(not(unix))]
        {
            StopSignals {}
        }
    }

    async fn wait(&mut self) {
        #[cfg(unix)]
        {
            async fn recv(s: &mut Option<tokio::signal::unix::Signal>) {
                match s {
                    Some(s) => {
                        s.recv().await;
                    }
                    None => std::future::pending::<()>().await,
                }
            }
            tokio::select! {
                _ = recv(&mut self.term) => {}
                _ = recv(&mut self.int) => {}
            }
        }
        #[cfg(not(unix))]
        {
            let _ = tokio::signal::ctrl_c().await;
        }
    }
}

/// `northbench virtual` inside a runtime; output goes to `out`, errors to `err`.
pub async fn virtual_main(
    args: &VirtualArgs,
    out: &mut (dyn Write + Send),
    err: &mut (dyn Write + Send),
) -> ExitStatus {
    let file = match load_device_file(&args.devices, err) {
        Ok(f) => f,
        Err(status) => return status,
    };
    let opts = VirtualOptions {
        link_paths: !args.no_links,
        ..VirtualOptions::default()
    };
    let hw = match VirtualHardware::start(&file, &opts).await {
        Ok(h) => h,
        Err(e) => {
            let _ = writeln!(err, "error: {e}");
            return if e.kind() == ErrorKind::Configuration {
                ExitStatus::BadInput
            } else {
                ExitStatus::Device
            };
        }
    };
    let mut signals = StopSignals::register();
    let _ = write!(out, "{}", hw.endpoints);
    let _ = writeln!(
        out,
        "serving {} until SIGTERM or Ctrl-C",
        args.devices.display()
    );
    let _ = out.flush();
    match args.duration_s {
        Some(d) if d.is_finite() && d >= 0.0 => {
            tokio::select! {
                _ = signals.wait() => {}
                _ = tokio::time::sleep(std::time::Duration::from_secs_f64(d)) => {}
            }
        }
        _ => signals.wait().await,
    }
    hw.shutdown().await;
    let _ = writeln!(out, "stopped");
    ExitStatus::Ok
}
