//! `northbench run`: a procedure on the embedded simulator or on devices.

use super::exit::ExitStatus;
use super::CliError;
use crate::procedure::profile::Profile;
use crate::procedure::record::{Outcome, TestRecord};
use crate::procedure::{
    acquirer_for_device_file, run_procedure, Acquirer, RecordJournal, RunContext, SimAcquirer,
};
use crate::stop::StopToken;
use std::path::{Path, PathBuf};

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
    /// Results database the record is indexed into: a SQLite file or a postgres:// URL;
    /// default $NORTHBENCH_DB, else records/northbench.sqlite.
    #[arg(long)]
    pub db: Option<String>,
    /// Also write the record as JUnit XML (one test case per measurement).
    #[arg(long)]
    pub junit: Option<PathBuf>,
}

pub(super) fn run_cmd(a: RunArgs) -> Result<ExitStatus, CliError> {
    let profile = Profile::read(&a.profile)?;
    let mut acquirer: Box<dyn Acquirer> = match &a.devices {
        None => Box::new(SimAcquirer {
            world: SimAcquirer::default_world(),
        }),
        Some(path) => acquirer_for_device_file(path)?,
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
        stop: StopToken::new(),
        journal: RecordJournal::new(),
        console: Default::default(),
    };
    // The handler gets the journal too: the emergency stop writes the record, and indexes it,
    // before it exits.
    super::stop_handler::install(&ctx.stop, &ctx.journal, a.db.clone());
    let rec = run_procedure(&profile, acquirer.as_mut(), &ctx, &out)?;
    Ok(after_procedure(
        &rec,
        &out,
        a.db.as_deref(),
        a.junit.as_deref(),
    ))
}

/// What every procedure does once its record folder is complete: print the measurements,
/// index the record, write the JUnit XML when asked; the exit status of the outcome.
pub(super) fn after_procedure(
    rec: &TestRecord,
    out: &Path,
    db: Option<&str>,
    junit: Option<&Path>,
) -> ExitStatus {
    let status = finish_procedure(rec, out);
    // A failure is reported (and listed) there; the exit status stays the outcome's.
    let _ = crate::results::index_finished_record(db, out);
    match junit {
        Some(path) => super::history::junit_after_procedure(path, out, status),
        None => status,
    }
}

/// The UTC time for a directory name: `YYYYMMDDTHHMMSSZ`.
pub(super) fn stamp() -> String {
    crate::time::utc_stamp()
}

/// A measured value in 5 significant digits: fixed point from 0.01 up (arcsec, ratios),
/// scientific below (an ARW of 0.000337°/√h is not "0.0003").
fn measured_value(v: f64) -> String {
    if v == 0.0 || !v.is_finite() || v.abs() >= 0.01 {
        format!("{v:.4}")
    } else {
        format!("{v:.4e}")
    }
}

/// Print the measurements and the outcome; the exit status of the outcome.
fn finish_procedure(rec: &TestRecord, out: &Path) -> ExitStatus {
    for p in &rec.phases {
        for m in &p.measurements {
            if m.outcome != Outcome::Info {
                println!(
                    "  {:<48} {:>12} {:<7} {}",
                    m.name,
                    measured_value(m.value),
                    m.unit,
                    m.outcome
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
    ExitStatus::of_outcome(rec.outcome)
}
