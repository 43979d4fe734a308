//! The `northbench` command line. Exit codes: 0 ok, 1 FAIL (procedures), 2 bad input,
//! 3 aborted or device error.

use crate::error::{read_toml, InputError};
use crate::model::EncoderError;
use crate::simulate::{Direction, Scenario, Simulator};
use crate::solve::{self, Method, SessionInput, SolveError, SolveOptions};
use clap::{Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Exit code: success.
pub const EXIT_OK: u8 = 0;
/// Exit code: a procedure ran and failed its limits.
pub const EXIT_FAIL: u8 = 1;
/// Exit code: bad input (the message says what and where).
pub const EXIT_BAD_INPUT: u8 = 2;
/// Exit code: aborted, or a device error.
pub const EXIT_DEVICE: u8 = 3;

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
    Simulate(SimulateArgs),
    /// Solve one session for the azimuth, or several of one setup jointly.
    Solve(SolveArgs),
}

#[derive(Debug, clap::Args)]
pub struct SimulateArgs {
    /// Session directory to create (must not already hold a session).
    #[arg(long)]
    pub out: PathBuf,
    /// Scenario file (TOML); flags below override its values.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// True azimuth φ of the turntable zero reference, degrees.
    #[arg(long, allow_hyphen_values = true)]
    pub azimuth_deg: Option<f64>,
    /// Latitude, degrees.
    #[arg(long, allow_hyphen_values = true)]
    pub latitude_deg: Option<f64>,
    /// Recorded duration, s.
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Table rate magnitude, °/s.
    #[arg(long)]
    pub rate_dps: Option<f64>,
    /// Direction: cw (encoder angle increasing) or ccw.
    #[arg(long)]
    pub direction: Option<DirectionArg>,
    /// Random seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Encoder periodic error from a calibration file (its [encoder_error] table).
    #[arg(long)]
    pub encoder_error: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum DirectionArg {
    Cw,
    Ccw,
}

#[derive(Debug, clap::Args)]
pub struct SolveArgs {
    /// Session directories. Several are solved jointly (one setup; both directions let the
    /// encoder's first harmonic be estimated with the azimuth).
    #[arg(required = true)]
    pub sessions: Vec<PathBuf>,
    /// Estimator.
    #[arg(long, value_enum, default_value_t = Method::Gls)]
    pub method: Method,
    /// Encoder calibration file to compensate before solving.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Use only whole revolutions of each session.
    #[arg(long)]
    pub whole_revolutions: bool,
    /// Do not fit a gyro drift (bias only).
    #[arg(long)]
    pub no_drift: bool,
    /// Encoder harmonics 1..=K to estimate jointly (default: 1 with both directions, else 0).
    #[arg(long)]
    pub harmonics: Option<usize>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// A calibration file: the `[encoder_error]` table (other tables are metadata).
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct CalibrationFileView {
    encoder_error: EncoderError,
    #[serde(default)]
    #[allow(dead_code)]
    metadata: Option<toml::Table>,
}

/// Read the encoder error model of a calibration file.
pub fn read_encoder_error(path: &Path) -> Result<EncoderError, InputError> {
    let f: CalibrationFileView = read_toml(path)?;
    f.encoder_error
        .validate()
        .map_err(|m| InputError::key(path, "encoder_error", m))?;
    Ok(f.encoder_error)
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
}

impl CliError {
    pub fn exit_code(&self) -> u8 {
        match self {
            CliError::Input(_) | CliError::Solve(_) => EXIT_BAD_INPUT,
            CliError::Io(_) => EXIT_DEVICE,
        }
    }
}

/// Entry point: parse, run, map errors to exit codes.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    init_tracing(cli.verbose);
    match run(cli) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code())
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
        .with_target(false)
        .try_init();
}

pub fn run(cli: Cli) -> Result<u8, CliError> {
    match cli.command {
        Command::Simulate(a) => simulate(a),
        Command::Solve(a) => solve_cmd(a),
    }
}

fn simulate(a: SimulateArgs) -> Result<u8, CliError> {
    let mut sc = match &a.scenario {
        Some(p) => Scenario::read(p)?,
        None => Scenario::default(),
    };
    if let Some(v) = a.azimuth_deg {
        sc.site.azimuth_deg = v;
    }
    if let Some(v) = a.latitude_deg {
        sc.site.latitude_deg = v;
    }
    if let Some(v) = a.duration_s {
        sc.sampling.duration_s = v;
    }
    if let Some(v) = a.rate_dps {
        sc.turntable.rate_dps = v;
    }
    if let Some(d) = a.direction {
        sc.turntable.direction = match d {
            DirectionArg::Cw => Direction::Cw,
            DirectionArg::Ccw => Direction::Ccw,
        };
    }
    if let Some(v) = a.seed {
        sc.sampling.seed = v;
    }
    if let Some(p) = &a.encoder_error {
        sc.encoder.error = read_encoder_error(p)?;
    }
    let origin = a
        .scenario
        .clone()
        .unwrap_or_else(|| PathBuf::from("the command line"));
    sc.validate(&origin)?;
    let n = Simulator::new(&sc).write_session(&a.out)?;
    tracing::info!(
        "wrote {} samples ({} s at {} °/s {}) to {}",
        n,
        sc.sampling.duration_s,
        sc.turntable.rate_dps,
        sc.turntable.direction.as_str(),
        a.out.display()
    );
    println!("{}", a.out.display());
    Ok(EXIT_OK)
}

fn solve_cmd(a: SolveArgs) -> Result<u8, CliError> {
    let calibration = a
        .calibration
        .as_deref()
        .map(read_encoder_error)
        .transpose()?;
    let opts = SolveOptions {
        method: a.method,
        whole_revolutions: a.whole_revolutions,
        drift: !a.no_drift,
        calibration,
        harmonics: a.harmonics,
    };
    let inputs = a
        .sessions
        .iter()
        .map(|d| SessionInput::open(d))
        .collect::<Result<Vec<_>, _>>()?;
    let sol = solve::solve(&inputs, &opts)?;
    for w in &sol.warnings {
        tracing::warn!("{w}");
    }
    if a.json {
        let text = serde_json::to_string_pretty(&sol).map_err(|e| CliError::Io(e.to_string()))?;
        println!("{text}");
    } else {
        print!("{}", format_solution(&sol));
    }
    Ok(EXIT_OK)
}

/// A technician-readable summary.
pub fn format_solution(sol: &solve::Solution) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "azimuth      {:.4}° ± {:.1}″ (1σ, {:?})",
        sol.azimuth_deg, sol.azimuth_sigma_arcsec, sol.method
    );
    if let (Some(r), Some(e)) = (sol.reference_azimuth_deg, sol.error_vs_reference_arcsec) {
        let _ = writeln!(s, "reference    {r:.4}°  (azimuth − reference: {e:+.1}″)");
    }
    let _ = writeln!(
        s,
        "earth rate   {:.4e} rad/s fitted, {:.4e} expected (ratio {:.4})",
        sol.earth_amplitude_rad_per_s,
        sol.expected_earth_amplitude_rad_per_s,
        sol.earth_amplitude_ratio
    );
    for h in &sol.encoder_harmonics {
        let _ = writeln!(
            s,
            "encoder k={}  sin {:+.4}″ ± {:.4}, cos {:+.4}″ ± {:.4}",
            h.k, h.sin_arcsec, h.sin_sigma_arcsec, h.cos_arcsec, h.cos_sigma_arcsec
        );
    }
    for ss in &sol.sessions {
        let _ = writeln!(
            s,
            "session      {} ({}, {} of {} samples, {:.1} s, {:.2} rev){}",
            ss.name,
            ss.direction,
            ss.samples_used,
            ss.samples_total,
            ss.duration_s,
            ss.revolutions,
            if ss.complete { "" } else { " INCOMPLETE" }
        );
        if let Some(b) = ss.gyro_bias_deg_per_h {
            let _ = writeln!(s, "  gyro bias  {b:+.5} °/h");
        }
        let _ = writeln!(
            s,
            "  residual   {:.4}″ rms per sample; noise: ARW {:.5} °/√h, quantization {:.4}″ ({})",
            ss.residual_rms_arcsec,
            ss.noise.arw_deg_per_sqrt_h,
            ss.noise.quantization_sigma_arcsec,
            ss.noise.source
        );
    }
    s
}
