//! `northbench history`: the records in the results database, filtered, as a table, JSON,
//! CSV or JUnit XML; `history import DIR…` indexes record folders (rebuilding the index from
//! the folders, which stay the source of truth). Also the indexing every procedure does when
//! it ends (`results::index_finished_record`).

use super::exit::ExitStatus;
use super::CliError;
use crate::input::InputError;
use crate::results::{
    clear_not_indexed, import_records, read_not_indexed, write_junit, DbTarget, HistoryFilter,
    HistoryRecord, RecordRows, ResultsDb, ResultsError,
};
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct HistoryArgs {
    #[command(subcommand)]
    pub action: Option<HistoryAction>,
    /// Results database: a SQLite file, or a postgres:// URL; default $NORTHBENCH_DB, else
    /// records/northbench.sqlite.
    #[arg(long)]
    pub db: Option<String>,
    /// Only this DUT serial.
    #[arg(long)]
    pub dut: Option<String>,
    /// Only records with this turntable (the calibration applied or written).
    #[arg(long)]
    pub turntable: Option<String>,
    /// Only this profile name (`[procedure] name`).
    #[arg(long)]
    pub profile: Option<String>,
    /// Only this outcome: PASS, FAIL, ABORTED, ERROR or RUNNING.
    #[arg(long)]
    pub outcome: Option<String>,
    /// Only records started on or after this UTC date (YYYY-MM-DD) or time (RFC 3339).
    #[arg(long)]
    pub since: Option<String>,
    /// Print `{"records": [...]}`.
    #[arg(long, conflicts_with = "csv")]
    pub json: bool,
    /// Print CSV.
    #[arg(long)]
    pub csv: bool,
    /// Also write the selected records as JUnit XML.
    #[arg(long)]
    pub junit: Option<PathBuf>,
    /// Also write a self-contained HTML page: the records, the azimuth error per DUT over
    /// time with its limit, the turntables' first harmonic over time with 1σ bars.
    #[arg(long)]
    pub html: Option<PathBuf>,
}

#[derive(Debug, clap::Subcommand)]
pub enum HistoryAction {
    /// Index record folders (each folder holding record.json, searched recursively), and the
    /// folders listed as not indexed beside the database.
    Import(ImportArgs),
}

#[derive(Debug, clap::Args)]
pub struct ImportArgs {
    /// Record folders, or folders of them.
    pub dirs: Vec<PathBuf>,
    /// Results database (as for `history`).
    #[arg(long)]
    pub db: Option<String>,
}

pub(super) fn history_cmd(a: HistoryArgs) -> Result<ExitStatus, CliError> {
    if let Some(HistoryAction::Import(i)) = a.action {
        return import_cmd(i);
    }
    let target = DbTarget::resolve(a.db.as_deref()).map_err(db_error)?;
    let filter = HistoryFilter {
        dut_serial: a.dut,
        turntable_id: a.turntable,
        profile_name: a.profile,
        outcome: a.outcome.as_deref().map(parse_outcome).transpose()?,
        since_utc: a.since.as_deref().map(parse_since).transpose()?,
    };
    let mut db = ResultsDb::open(&target).map_err(db_error)?;
    let records = db.history(&filter).map_err(db_error)?;
    if let Some(path) = &a.junit {
        let mut rows = Vec::with_capacity(records.len());
        for r in &records {
            if let Some(row) = db.record_rows(r.id).map_err(db_error)? {
                rows.push(row);
            }
        }
        write_junit(path, &rows)
            .map_err(|e| CliError::Io(format!("{}: cannot write: {e}", path.display())))?;
    }
    if let Some(path) = &a.html {
        let page = history_page(&mut db, &filter, &records)?;
        crate::session::write_atomically(path, page.as_bytes())
            .map_err(|e| CliError::Io(format!("{}: cannot write: {e}", path.display())))?;
    }
    let mut out = std::io::stdout().lock();
    let written = if a.json {
        serde_json::to_string_pretty(&serde_json::json!({ "records": records }))
            .map_err(std::io::Error::other)
            .and_then(|s| writeln!(out, "{s}"))
    } else if a.csv {
        write_csv(&mut out, &records)
    } else {
        write_table(&mut out, &records)
    };
    written.map_err(|e| CliError::Io(format!("stdout: {e}")))?;
    Ok(ExitStatus::Ok)
}

/// The `--html` page of the selected records: the limit of the newest record's mean-azimuth
/// measurement, the calibrations of the turntable asked for (or all).
fn history_page(
    db: &mut ResultsDb,
    filter: &HistoryFilter,
    records: &[HistoryRecord],
) -> Result<String, CliError> {
    let mut limit = None;
    for r in records.iter().rev() {
        let rows = db.record_rows(r.id).map_err(db_error)?;
        let found = rows.and_then(|rows| {
            rows.measurements
                .iter()
                .find(|m| m.name.starts_with("mean azimuth"))
                .and_then(|m| {
                    Some(crate::results::AzimuthLimit {
                        max_arcsec: m.limit_max?,
                        marginal_arcsec: m.limit_marginal,
                        profile: rows.profile_name.clone(),
                    })
                })
        });
        if found.is_some() {
            limit = found;
            break;
        }
    }
    let calibrations = db
        .calibration_history(filter.turntable_id.as_deref())
        .map_err(db_error)?;
    let words: Vec<String> = [
        ("DUT", &filter.dut_serial),
        ("turntable", &filter.turntable_id),
        ("profile", &filter.profile_name),
        ("outcome", &filter.outcome),
        ("since", &filter.since_utc),
    ]
    .iter()
    .filter_map(|(k, v)| v.as_ref().map(|v| format!("{k} {v}")))
    .collect();
    let selection = if words.is_empty() {
        "all records".to_owned()
    } else {
        words.join(", ")
    };
    Ok(crate::results::history_html(
        &selection,
        records,
        limit.as_ref(),
        &calibrations,
    ))
}

fn import_cmd(a: ImportArgs) -> Result<ExitStatus, CliError> {
    let target = DbTarget::resolve(a.db.as_deref()).map_err(db_error)?;
    let listed = read_not_indexed(&target);
    if a.dirs.is_empty() && listed.is_empty() {
        return Err(InputError::file(
            "history import",
            "give the record folders (or folders of them) to index",
        )
        .into());
    }
    for d in &a.dirs {
        if !d.is_dir() {
            return Err(InputError::file(d, "not a folder").into());
        }
    }
    let mut db = ResultsDb::open(&target).map_err(db_error)?;
    let existing: Vec<PathBuf> = listed.iter().filter(|p| p.is_dir()).cloned().collect();
    let roots: Vec<PathBuf> = a.dirs.iter().chain(&existing).cloned().collect();
    let report = import_records(&mut db, &roots).map_err(db_error)?;
    clear_not_indexed(&target);
    for (dir, why) in &report.failed {
        eprintln!("not indexed: {}: {why}", dir.display());
    }
    println!(
        "indexed {} record(s) into {}{}",
        report.indexed.len(),
        target.display(),
        if report.failed.is_empty() {
            String::new()
        } else {
            format!("; {} could not be read (above)", report.failed.len())
        }
    );
    Ok(if report.failed.is_empty() {
        ExitStatus::Ok
    } else {
        ExitStatus::BadInput
    })
}

/// Index a calibration file `calibrate` wrote. A database that cannot be written is
/// reported; the file stays and the exit status is unchanged.
pub(super) fn index_calibration_file(db_flag: Option<&str>, file: &Path) {
    let result = DbTarget::resolve(db_flag).and_then(|target| {
        let row = crate::results::CalibrationRow::from_file(file)?;
        ResultsDb::open(&target)?.index_calibration(&row)?;
        Ok(target)
    });
    match result {
        Ok(target) => tracing::info!("calibration indexed in {}", target.display()),
        Err(e) => eprintln!("calibration not indexed (the file is written): {e}"),
    }
}

/// Write the JUnit XML of the record folder a procedure completed; a failure is an error
/// (exit 3) unless the procedure's own outcome already failed the command.
pub(super) fn junit_after_procedure(
    path: &Path,
    record_dir: &Path,
    status: ExitStatus,
) -> ExitStatus {
    let result = RecordRows::from_folder(record_dir)
        .map_err(|e| e.to_string())
        .and_then(|rows| write_junit(path, &[rows]).map_err(|e| e.to_string()));
    match result {
        Ok(()) => status,
        Err(e) => {
            eprintln!("error: {}: JUnit XML not written: {e}", path.display());
            if status == ExitStatus::Ok {
                ExitStatus::Device
            } else {
                status
            }
        }
    }
}

fn db_error(e: ResultsError) -> CliError {
    match e {
        ResultsError::Record(i) => CliError::Input(i),
        ResultsError::Unsupported { .. } => {
            CliError::Input(InputError::file("--db", e.to_string()))
        }
        other => CliError::Io(other.to_string()),
    }
}

fn parse_outcome(s: &str) -> Result<String, CliError> {
    let up = s.to_ascii_uppercase();
    match up.as_str() {
        "PASS" | "FAIL" | "ABORTED" | "ERROR" | "RUNNING" => Ok(up),
        _ => Err(InputError::file(
            "--outcome",
            format!("`{s}`: one of PASS, FAIL, ABORTED, ERROR, RUNNING"),
        )
        .into()),
    }
}

/// `YYYY-MM-DD` or `YYYY-MM-DDTHH:MM:SSZ`, compared with the records' RFC 3339 start times.
fn parse_since(s: &str) -> Result<String, CliError> {
    match crate::time::parse_utc(s) {
        Some(_) => Ok(s.to_owned()),
        None => Err(InputError::file(
            "--since",
            format!("`{s}`: a UTC date YYYY-MM-DD or time YYYY-MM-DDTHH:MM:SSZ"),
        )
        .into()),
    }
}

fn opt(v: &Option<String>) -> &str {
    v.as_deref().unwrap_or("-")
}

fn write_table(out: &mut impl Write, records: &[HistoryRecord]) -> std::io::Result<()> {
    writeln!(
        out,
        "{:>5}  {:<20}  {:<12}  {:<24}  {:<8}  {:>14}  path",
        "id", "start (UTC)", "DUT", "profile", "outcome", "mean error ″"
    )?;
    for r in records {
        let err = r
            .mean_azimuth_error_arcsec
            .map_or("-".to_owned(), |e| format!("{e:+.2}"));
        writeln!(
            out,
            "{:>5}  {:<20}  {:<12}  {:<24}  {:<8}  {:>14}  {}",
            r.id,
            r.start_utc,
            opt(&r.dut_serial),
            r.profile,
            r.outcome,
            err,
            r.path
        )?;
    }
    writeln!(out, "{} record(s)", records.len())
}

fn write_csv(out: &mut impl Write, records: &[HistoryRecord]) -> std::io::Result<()> {
    let q = |s: &str| {
        if s.contains([',', '"', '\n']) {
            format!("\"{}\"", s.replace('"', "\"\""))
        } else {
            s.to_owned()
        }
    };
    let num = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
    writeln!(out, "id,start_utc,end_utc,dut_serial,profile,outcome,mean_azimuth_error_arcsec,reference_azimuth_deg,runs,turntable_id,station,operator,software_version,path")?;
    for r in records {
        writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.id,
            r.start_utc,
            r.end_utc.as_deref().unwrap_or(""),
            q(r.dut_serial.as_deref().unwrap_or("")),
            q(&r.profile),
            r.outcome,
            num(r.mean_azimuth_error_arcsec),
            num(r.reference_azimuth_deg),
            r.runs,
            q(r.turntable_id.as_deref().unwrap_or("")),
            q(&r.station),
            q(r.operator.as_deref().unwrap_or("")),
            q(&r.software_version),
            q(&r.path)
        )?;
    }
    Ok(())
}
