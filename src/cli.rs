//! The `northbench` command line. Exit codes: 0 ok, 1 FAIL (procedures), 2 bad input,
//! 3 aborted or device error.

use crate::calibration::CalibrationFile;
use crate::error::InputError;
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
    /// Calibrate the turntable encoder's periodic error from CW and CCW RLG runs.
    Calibrate(CalibrateArgs),
    /// Run a procedure profile (acceptance, calibration) on the embedded simulator or devices.
    Run(RunArgs),
    /// Serve simulated devices behind real protocol servers (Modbus TCP on 127.0.0.1, Modbus
    /// RTU / serial / SLCAN on pseudo-terminals) until SIGTERM or Ctrl-C.
    Virtual(crate::device::cli::VirtualArgs),
    /// Connect, identify, read status and one second of samples from each device; a pass/fail
    /// line per device.
    Check(crate::device::cli::CheckArgs),
    /// Re-process a recorded procedure (its sessions and profile) into a new record.
    Replay(ReplayArgs),
    /// Regenerate the paper's Fig. 2, a Table 1 analogue and a Fig. 3 calibration curve from
    /// the simulator (CSV + SVG).
    Reproduce(ReproduceArgs),
}

#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Procedure profile (TOML), e.g. profiles/acceptance.toml.
    pub profile: PathBuf,
    /// Device file; default: the embedded simulator.
    #[arg(long)]
    pub devices: Option<PathBuf>,
    /// Serial number of the unit under test.
    #[arg(long)]
    pub dut: Option<String>,
    /// Who runs it.
    #[arg(long)]
    pub operator: Option<String>,
    /// Output directory (new or empty); default `records/<profile>-<UTC time>`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Answer operator prompts from the profile.
    #[arg(long)]
    pub non_interactive: bool,
}

#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// A procedure directory written by `northbench run` (with record.json and run-NN/).
    pub record: PathBuf,
    /// Output directory; default `RECORD/replay-<UTC time>`.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct ReproduceArgs {
    /// Directory for the CSV and SVG files (created; existing files are not overwritten).
    #[arg(long)]
    pub out: PathBuf,
    /// Shorter runs and a coarser azimuth grid (seconds instead of a minute).
    #[arg(long)]
    pub quick: bool,
}

#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// Session directories, in both directions (cw and ccw), of one setup.
    #[arg(required = true)]
    pub sessions: Vec<PathBuf>,
    /// Calibration file to write (never overwritten).
    #[arg(long)]
    pub out: PathBuf,
    /// Harmonics 1..=K to estimate.
    #[arg(long, default_value_t = crate::calibration::DEFAULT_HARMONICS)]
    pub harmonics: usize,
    /// An existing calibration to compensate first (the result is the total).
    #[arg(long)]
    pub prior: Option<PathBuf>,
    /// Turntable id to record in the file.
    #[arg(long)]
    pub turntable_id: Option<String>,
    /// Print the harmonics and their uncertainties as JSON.
    #[arg(long)]
    pub json: bool,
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
    /// Encoder periodic error from a calibration file (its `[encoder_error]` table).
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
    /// Use only whole revolutions of each session (the default for a joint solve over both
    /// directions).
    #[arg(long, conflicts_with = "all_samples")]
    pub whole_revolutions: bool,
    /// Use every sample, even in a joint solve over both directions.
    #[arg(long)]
    pub all_samples: bool,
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

/// Read the encoder error model of a calibration file.
pub fn read_encoder_error(path: &Path) -> Result<EncoderError, InputError> {
    Ok(CalibrationFile::read(path)?.encoder_error)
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
    Procedure(#[from] crate::procedure::ProcedureError),
}

impl CliError {
    pub fn exit_code(&self) -> u8 {
        match self {
            CliError::Input(_) | CliError::Solve(_) => EXIT_BAD_INPUT,
            CliError::Io(_) => EXIT_DEVICE,
            CliError::Procedure(p) => match p {
                crate::procedure::ProcedureError::Input(_)
                | crate::procedure::ProcedureError::Solve(_) => EXIT_BAD_INPUT,
                _ => EXIT_DEVICE,
            },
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
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false)
        .try_init();
}

pub fn run(cli: Cli) -> Result<u8, CliError> {
    match cli.command {
        Command::Simulate(a) => simulate(a),
        Command::Solve(a) => solve_cmd(a),
        Command::Calibrate(a) => calibrate_cmd(a),
        Command::Reproduce(a) => reproduce_cmd(a),
        Command::Run(a) => run_cmd(a),
        Command::Virtual(a) => Ok(exit_u8(crate::device::cli::run_virtual(&a))),
        Command::Check(a) => Ok(exit_u8(crate::device::cli::run_check(&a))),
        Command::Replay(a) => replay_cmd(a),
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
    if a.method == Method::Paper {
        let conflicts = [
            ("--harmonics", a.harmonics.is_some()),
            ("--no-drift", a.no_drift),
            ("--all-samples", a.all_samples),
        ];
        if let Some((flag, _)) = conflicts.iter().find(|(_, set)| *set) {
            return Err(InputError::file(
                flag,
                "has no meaning with --method paper (the paper's fit has no harmonic, bias or drift terms)",
            )
            .into());
        }
    }
    let calibration = a
        .calibration
        .as_deref()
        .map(read_encoder_error)
        .transpose()?;
    let opts = SolveOptions {
        method: a.method,
        whole_revolutions: match (a.whole_revolutions, a.all_samples) {
            (true, _) => Some(true),
            (_, true) => Some(false),
            _ => None,
        },
        drift: !a.no_drift,
        calibration,
        harmonics: a.harmonics,
        residual_profile: false,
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

fn calibrate_cmd(a: CalibrateArgs) -> Result<u8, CliError> {
    if a.harmonics == 0 {
        return Err(InputError::file("--harmonics", "must be at least 1").into());
    }
    let prior = a.prior.as_deref().map(read_encoder_error).transpose()?;
    if a.out.exists() {
        return Err(InputError::file(
            &a.out,
            "exists already; calibration files are never overwritten",
        )
        .into());
    }
    let inputs = a
        .sessions
        .iter()
        .map(|d| SessionInput::open(d))
        .collect::<Result<Vec<_>, _>>()?;
    let cal = crate::calibration::calibrate(&inputs, a.harmonics, prior.as_ref())?;
    for w in &cal.solution.warnings {
        tracing::warn!("{w}");
    }
    let names = a.sessions.iter().map(|p| p.display().to_string()).collect();
    cal.to_file(names, a.turntable_id.clone())
        .write_new(&a.out)?;
    if a.json {
        let v = serde_json::json!({
            "out": a.out.display().to_string(),
            "a0_arcsec": 0.0,
            "a0_observable": false,
            "harmonics": cal.solution.encoder_harmonics.iter().zip(&cal.encoder_error.harmonics).map(|(est, total)| serde_json::json!({
                "k": total.k,
                "sin_arcsec": total.sin_arcsec,
                "cos_arcsec": total.cos_arcsec,
                "sin_sigma_arcsec": est.sin_sigma_arcsec,
                "cos_sigma_arcsec": est.cos_sigma_arcsec,
            })).collect::<Vec<_>>(),
            "azimuth_deg": cal.solution.azimuth_deg,
            "sessions": cal.solution.sessions,
        });
        println!(
            "{}",
            serde_json::to_string_pretty(&v).map_err(|e| CliError::Io(e.to_string()))?
        );
    } else {
        println!("encoder periodic error, arcsec (measured minus true); A0 is not observable from RLG increments: written as 0");
        for (h, s) in cal.encoder_error.harmonics.iter().zip(&cal.sigmas) {
            println!(
                "  k={:<2} sin {:+.4} ± {:.4}   cos {:+.4} ± {:.4}",
                h.k, h.sin_arcsec, s.sin_sigma_arcsec, h.cos_arcsec, s.cos_sigma_arcsec
            );
        }
        println!("wrote {}", a.out.display());
    }
    Ok(EXIT_OK)
}

fn reproduce_cmd(a: ReproduceArgs) -> Result<u8, CliError> {
    use crate::reproduce::{reproduce, Fidelity};
    let fidelity = if a.quick {
        Fidelity::Quick
    } else {
        Fidelity::Paper
    };
    for name in crate::reproduce::OUTPUTS {
        let p = a.out.join(name);
        if p.exists() {
            return Err(InputError::file(p, "exists already; choose an empty --out").into());
        }
    }
    let rep = reproduce(&a.out, fidelity).map_err(CliError::Io)?;
    println!("Fig. 2 (paper method, L = θ = 30°, 10°/s): peak azimuth error per first-harmonic amplitude");
    for (i, amp) in rep.fig2.amplitudes_arcsec.iter().enumerate() {
        let peak = rep.fig2.peak_deg(i);
        println!(
            "  {amp}″: {peak:.4}° simulated, {:.4}° eq. (11)",
            rep.fig2.analytic_peak_deg[i]
        );
    }
    println!(
        "Table 1 analogue (φ = 226.540°, L = 28.2°, θ = 30°, eq. 12 encoder, ARW 0.0003°/√h):"
    );
    for r in &rep.table1 {
        println!(
            "  {:<38} {:<5} mean {:.4}° (error {:+.4}°), σ {:.1}″ over {} runs",
            r.case, r.method, r.mean_azimuth_deg, r.mean_error_deg, r.std_arcsec, r.runs
        );
    }
    println!(
        "Fig. 3: calibrated encoder curve within {:.4}″ of eq. (12) (A0 excluded)",
        rep.fig3.max_abs_difference_arcsec
    );
    println!(
        "wrote fig2.csv/svg, table1.csv, fig3.csv/svg, reproduction.json to {}",
        a.out.display()
    );
    Ok(EXIT_OK)
}

/// An exit code from the device layer's `i32`.
fn exit_u8(code: i32) -> u8 {
    u8::try_from(code).unwrap_or(EXIT_DEVICE)
}

fn stamp() -> String {
    crate::procedure::record::utc_now().replace([':', '-'], "")
}

fn finish_procedure(rec: &crate::procedure::record::TestRecord, out: &Path) -> u8 {
    use crate::procedure::record::Outcome;
    for p in &rec.phases {
        for m in &p.measurements {
            if m.outcome != Outcome::Info {
                println!(
                    "  {:<48} {:>12.4} {:<7} {}",
                    m.name, m.value, m.unit, m.outcome
                );
            }
        }
    }
    if let Some(e) = &rec.error {
        eprintln!("{}: {e}", rec.outcome);
    }
    println!(
        "{}: record {}, report {}",
        rec.outcome,
        out.join("record.json").display(),
        out.join("report.html").display()
    );
    match rec.outcome {
        Outcome::Pass | Outcome::Marginal | Outcome::Info => EXIT_OK,
        Outcome::Fail => EXIT_FAIL,
        Outcome::Aborted | Outcome::Error => EXIT_DEVICE,
    }
}

fn run_cmd(a: RunArgs) -> Result<u8, CliError> {
    use crate::procedure::{profile::Profile, run_procedure, RunContext, SimAcquirer};
    let profile = Profile::read(&a.profile)?;
    let mut acquirer: Box<dyn crate::procedure::Acquirer> = match &a.devices {
        None => Box::new(SimAcquirer {
            world: SimAcquirer::default_world(),
        }),
        Some(path) => crate::procedure::devices::acquirer_for(path)?,
    };
    let stem = a
        .profile
        .file_stem()
        .map_or("run".into(), |s| s.to_string_lossy().into_owned());
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("records").join(format!("{stem}-{}", stamp())));
    let ctx = RunContext {
        profile_path: std::fs::canonicalize(&a.profile).unwrap_or(a.profile.clone()),
        dut_serial: a.dut.clone(),
        operator: a.operator.clone(),
        station: None,
        non_interactive: a.non_interactive,
    };
    crate::procedure::abort::install();
    let rec = run_procedure(&profile, acquirer.as_mut(), &ctx, &out)?;
    Ok(finish_procedure(&rec, &out))
}

fn replay_cmd(a: ReplayArgs) -> Result<u8, CliError> {
    use crate::procedure::{profile::Profile, run_procedure, ReplayAcquirer, RunContext};
    let rec_path = a.record.join("record.json");
    let text = std::fs::read_to_string(&rec_path).map_err(|e| {
        InputError::file(
            &rec_path,
            format!("cannot read: {e} (is this a directory written by `northbench run`?)"),
        )
    })?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| InputError::at(&rec_path, e.line(), None, format!("not JSON: {e}")))?;
    let profile_path = v["profile"]
        .as_str()
        .map(PathBuf::from)
        .ok_or_else(|| InputError::key(&rec_path, "profile", "missing"))?;
    let profile = Profile::read(&profile_path)?;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| a.record.join(format!("replay-{}", stamp())));
    let ctx = RunContext {
        profile_path,
        dut_serial: v["dut_serial"].as_str().map(str::to_owned),
        operator: v["operator"].as_str().map(str::to_owned),
        station: v["station"].as_str().map(str::to_owned),
        non_interactive: true,
    };
    let mut acq = ReplayAcquirer {
        source: a.record.clone(),
    };
    let rec = run_procedure(&profile, &mut acq, &ctx, &out)?;
    Ok(finish_procedure(&rec, &out))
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
