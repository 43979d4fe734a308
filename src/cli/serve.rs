//! `northbench serve`: the operator panel for one bench (see the `serve` module). The first
//! Ctrl-C stops the run in progress gracefully, waits for its record, then ends the server; the
//! second is the emergency stop of that run (its tables stopped through their own paths, its
//! record closed) and exits 130, as `run` does.

use super::exit::ExitStatus;
use super::CliError;
use crate::input::InputError;
use crate::serve::{router, Access, Bench, BenchConfig};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Arc;
use std::time::Duration;

#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    /// Address to listen on. Loopback unless --token is given.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub bind: String,
    /// The profiles a run may name (by file name).
    #[arg(long, default_value = "profiles")]
    pub profiles: PathBuf,
    /// The bench's device file; default: the embedded simulator. A run may name another
    /// device file in the same folder.
    #[arg(long)]
    pub devices: Option<PathBuf>,
    /// Results database (SQLite file or postgres:// URL), as for `run`.
    #[arg(long)]
    pub db: Option<String>,
    /// Where record folders are written.
    #[arg(long, default_value = "records")]
    pub records: PathBuf,
    /// The token every request must carry (required to bind a non-loopback address; at least
    /// 16 printable characters). From the environment it stays out of the process list.
    #[arg(long, env = "NORTHBENCH_PANEL_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
}

pub(super) fn serve_cmd(a: ServeArgs) -> Result<ExitStatus, CliError> {
    let bind: SocketAddr = std::net::ToSocketAddrs::to_socket_addrs(&a.bind)
        .map_err(|e| InputError::file("--bind", format!("{:?} is not HOST:PORT ({e})", a.bind)))?
        .next()
        .ok_or_else(|| InputError::file("--bind", format!("{:?}: no address", a.bind)))?;
    let access =
        Access::new(bind, a.token.clone()).map_err(|(flag, m)| InputError::file(flag, m))?;
    if !a.profiles.is_dir() {
        return Err(InputError::file(&a.profiles, "--profiles: not a folder").into());
    }
    if let Some(d) = &a.devices {
        crate::device::file::DeviceFile::load(d)?;
    }
    std::fs::create_dir_all(&a.records).map_err(|e| {
        CliError::Io(format!(
            "--records {}: cannot create: {e}",
            a.records.display()
        ))
    })?;
    // Absolute, so a record folder says where it is whatever the reader's directory.
    let records = std::fs::canonicalize(&a.records)
        .map_err(|e| CliError::Io(format!("--records {}: {e}", a.records.display())))?;
    // As for `run`, but beside the records this server writes unless told otherwise.
    let db = a.db.clone().or_else(|| {
        std::env::var_os(crate::results::DB_ENV)
            .is_none()
            .then(|| records.join("northbench.sqlite").display().to_string())
    });
    let bench = Bench::new(BenchConfig {
        profiles_dir: a.profiles.clone(),
        devices: a.devices.clone(),
        records_dir: records,
        db,
    });
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| CliError::Io(format!("cannot start the server's runtime: {e}")))?;
    let server_bench = bench.clone();
    rt.block_on(async move {
        let bench = server_bench;
        let listener = tokio::net::TcpListener::bind(bind)
            .await
            .map_err(|e| CliError::Io(format!("cannot listen on {bind}: {e}")))?;
        let addr = listener
            .local_addr()
            .map_err(|e| CliError::Io(format!("cannot listen on {bind}: {e}")))?;
        let shutdown = Arc::new(tokio::sync::Notify::new());
        install_stop_handler(&bench, &shutdown);
        let app = router(bench.clone(), access.bound_to(addr));
        println!(
            "operator panel: http://{addr}/{}",
            if a.token.is_some() { "?token=…" } else { "" }
        );
        use std::io::Write;
        let _ = std::io::stdout().flush();
        let signal = shutdown.clone();
        axum::serve(listener, app)
            .with_graceful_shutdown(async move { signal.notified().await })
            .await
            .map_err(|e| CliError::Io(format!("the server on {addr} failed: {e}")))?;
        Ok::<_, CliError>(())
    })?;
    // The server is down but a procedure is never left running (it would leave the table
    // turning if the process then ended).
    if !bench.wait_idle(Duration::from_secs(5)) {
        bench.stop_all("the server ended");
        bench.wait_idle(Duration::from_secs(60));
    }
    Ok(ExitStatus::Ok)
}

/// Ctrl-C / SIGTERM: the first stops the run gracefully and then the server; the second is
/// the run's emergency stop and exits 130.
fn install_stop_handler(bench: &Arc<Bench>, shutdown: &Arc<tokio::sync::Notify>) {
    let (bench, shutdown) = (bench.clone(), shutdown.clone());
    let presses = AtomicU32::new(0);
    let r = ctrlc::set_handler(move || {
        if presses.fetch_add(1, Ordering::SeqCst) == 0 {
            eprintln!("stop requested: stopping the run in progress (if any), then the server (press Ctrl-C again for an emergency stop and exit)");
            let (bench, shutdown) = (bench.clone(), shutdown.clone());
            std::thread::spawn(move || {
                bench.stop_all("Ctrl-C on the server");
                while !bench.wait_idle(Duration::from_secs(3600)) {}
                shutdown.notify_one();
            });
        } else {
            if let Some(run) = bench.active() {
                // What it did to each table is logged by the run (stderr).
                run.emergency_stop("a second Ctrl-C on the server");
                if let Some(e) = crate::serve::RunStatus::of(&run).error {
                    eprintln!("second stop request: the record says: {e}");
                }
                eprintln!(
                    "second stop request: record closed in {}",
                    run.out.display()
                );
                // Indexed (or listed for `history import`) before the process ends.
                let _ =
                    crate::results::index_finished_record(bench.config().db.as_deref(), &run.out);
            }
            eprintln!("second stop request: exiting now");
            std::process::exit(ExitStatus::Emergency.code().into());
        }
    });
    if let Err(e) = r {
        tracing::warn!("cannot install the Ctrl-C handler ({e}); a Ctrl-C will end the server without stopping a run");
    }
}
