//! Command-line entry points of the device layer: `northbench virtual` and `northbench check`.
//! Exit codes: 0 ok, 2 bad input (device file), 3 device error / check failed.

use super::check::check_devices;
use super::file::DeviceFile;
use super::virtual_hw::{VirtualHardware, VirtualOptions};
use std::io::Write;
use std::path::PathBuf;

pub const EXIT_OK: i32 = 0;
pub const EXIT_BAD_INPUT: i32 = 2;
pub const EXIT_DEVICE: i32 = 3;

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

fn runtime() -> Result<tokio::runtime::Runtime, std::io::Error> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
}

/// Blocking entry for `northbench virtual`.
pub fn run_virtual(args: &VirtualArgs) -> i32 {
    match runtime() {
        Ok(rt) => rt.block_on(virtual_main(
            args,
            &mut std::io::stdout(),
            &mut std::io::stderr(),
        )),
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            EXIT_DEVICE
        }
    }
}

/// Blocking entry for `northbench check`.
pub fn run_check(args: &CheckArgs) -> i32 {
    match runtime() {
        Ok(rt) => rt.block_on(check_main(
            args,
            &mut std::io::stdout(),
            &mut std::io::stderr(),
        )),
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            EXIT_DEVICE
        }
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
) -> i32 {
    let file = match DeviceFile::load(&args.devices) {
        Ok(f) => f,
        Err(e) => {
            let _ = writeln!(err, "error: {e}");
            return EXIT_BAD_INPUT;
        }
    };
    let opts = VirtualOptions {
        tcp_bind_override: None,
        link_paths: !args.no_links,
    };
    let hw = match VirtualHardware::start(&file, &opts).await {
        Ok(h) => h,
        Err(e) => {
            let _ = writeln!(err, "error: {e}");
            return if e.kind() == super::ErrorKind::Configuration {
                EXIT_BAD_INPUT
            } else {
                EXIT_DEVICE
            };
        }
    };
    use super::DeviceError;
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
    EXIT_OK
}

/// `northbench check` inside a runtime.
pub async fn check_main(
    args: &CheckArgs,
    out: &mut (dyn Write + Send),
    err: &mut (dyn Write + Send),
) -> i32 {
    let file = match DeviceFile::load(&args.devices) {
        Ok(f) => f,
        Err(e) => {
            let _ = writeln!(err, "error: {e}");
            return EXIT_BAD_INPUT;
        }
    };
    if !(args.window_s.is_finite() && args.window_s > 0.0 && args.window_s <= 60.0) {
        let _ = writeln!(err, "error: --window-s must be in (0, 60]");
        return EXIT_BAD_INPUT;
    }
    let lines = check_devices(&file, args.window_s).await;
    for l in &lines {
        let _ = writeln!(out, "{l}");
    }
    if lines.iter().all(|l| l.pass) {
        EXIT_OK
    } else {
        EXIT_DEVICE
    }
}
