//! The `northbench` command line: one file per subcommand, the exit codes in `exit`
//! ([`ExitStatus`]), the Ctrl-C handler (which owns the stop token) in `stop_handler`.

mod allan;
mod calibrate;
mod check;
mod device_command;
mod exit;
mod history;
mod replay;
mod reproduce;
mod run;
mod serve;
mod simulate;
mod solve;
mod stop_handler;
mod virtual_cmd;

pub use check::{check_main, CheckArgs};
pub use exit::ExitStatus;
pub use solve::format_solution;
pub use virtual_cmd::{virtual_main, VirtualArgs};

use crate::input::InputError;
use crate::procedure::ProcedureError;
use crate::solve::SolveError;
use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Debug, Parser)]
#[command(
    name = "northbench",
    version,
    about = "Test-bench driver for rate-biased RLG continuous-rotation north-finders"
)]
pub struct Cli {
    /// More log output (-v: debug, -vv: trace). Logs go to stderr.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Simulate a run and write a session directory (no hardware needed).
    Simulate(simulate::SimulateArgs),
    /// Solve one session for the azimuth, or several of one setup jointly.
    Solve(solve::SolveArgs),
    /// Calibrate the turntable encoder's periodic error from CW and CCW RLG runs.
    Calibrate(calibrate::CalibrateArgs),
    /// Run a procedure profile (acceptance, calibration) on the embedded simulator or devices.
    Run(run::RunArgs),
    /// Serve simulated devices behind real protocol servers (Modbus TCP on 127.0.0.1, Modbus
    /// RTU / serial / SLCAN on pseudo-terminals) until SIGTERM or Ctrl-C.
    Virtual(VirtualArgs),
    /// Connect, identify, read status and one second of samples from each device; a pass/fail
    /// line per device.
    Check(CheckArgs),
    /// Re-process a recorded procedure (its sessions and profile) into a new record.
    Replay(replay::ReplayArgs),
    /// The records in the results database (by DUT, turntable, profile, outcome, date), and
    /// `history import` to index record folders.
    History(history::HistoryArgs),
    /// The Allan deviation of the RLG's residual rate and its noise terms (Q, N, B, K, R),
    /// from static or rotating sessions of one gyro.
    Allan(allan::AllanArgs),
    /// The operator panel: run procedures from a browser at the bench (profiles, live view,
    /// prompts, abort and emergency stop, history), and its JSON API.
    Serve(serve::ServeArgs),
    /// Regenerate the paper's Fig. 2, a Table 1 analogue and a Fig. 3 calibration curve from
    /// the simulator (CSV + SVG).
    Reproduce(reproduce::ReproduceArgs),
}

/// Errors that end a command, each with its exit code.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error("{0}")]
    Input(#[from] InputError),
    #[error("{0}")]
    Solve(#[from] SolveError),
    #[error("{0}")]
    Io(String),
    #[error("{0}")]
    Procedure(#[from] ProcedureError),
    #[error("{0}")]
    Allan(#[from] crate::allan::AllanError),
}

impl CliError {
    pub fn exit_status(&self) -> ExitStatus {
        match self {
            CliError::Input(_) | CliError::Solve(_) | CliError::Allan(_) => ExitStatus::BadInput,
            CliError::Io(_) => ExitStatus::Device,
            CliError::Procedure(p) => match p {
                ProcedureError::Input(_) | ProcedureError::Solve(_) | ProcedureError::Allan(_) => {
                    ExitStatus::BadInput
                }
                _ => ExitStatus::Device,
            },
        }
    }
}

/// Entry point: parse, run, map errors to exit codes.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    init_tracing(cli.verbose);
    match run(cli) {
        Ok(status) => status.into(),
        Err(e) => {
            eprintln!("error: {e}");
            e.exit_status().into()
        }
    }
}

fn init_tracing(verbose: u8) {
    let level = match verbose {
        0 => "info",
        1 => "debug",
        _ => "trace",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(level));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false)
        .try_init();
}

pub fn run(cli: Cli) -> Result<ExitStatus, CliError> {
    match cli.command {
        Command::Simulate(a) => simulate::simulate(a),
        Command::Solve(a) => solve::solve_cmd(a),
        Command::Calibrate(a) => calibrate::calibrate_cmd(a),
        Command::Reproduce(a) => reproduce::reproduce_cmd(a),
        Command::Run(a) => run::run_cmd(a),
        Command::Virtual(a) => Ok(virtual_cmd::run_virtual(&a)),
        Command::Check(a) => Ok(check::run_check(&a)),
        Command::Replay(a) => replay::replay_cmd(a),
        Command::History(a) => history::history_cmd(a),
        Command::Allan(a) => allan::allan_cmd(a),
        Command::Serve(a) => serve::serve_cmd(a),
    }
}
