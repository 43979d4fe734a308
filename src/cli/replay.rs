//! `northbench replay`: re-process a recorded procedure into a new record, from the record
//! directory alone.

use super::exit::ExitStatus;
use super::CliError;
use crate::procedure::replay_procedure;
use crate::stop::StopToken;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// A record directory written by `northbench run` (record.json, profile.toml, run-NN/);
    /// it may have been moved or copied.
    pub record: PathBuf,
    /// Output directory; default `RECORD/replay-<UTC time>`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Results database the new record is indexed into (as for `run`).
    #[arg(long)]
    pub db: Option<String>,
    /// Also write the new record as JUnit XML.
    #[arg(long)]
    pub junit: Option<PathBuf>,
}

pub(super) fn replay_cmd(a: ReplayArgs) -> Result<ExitStatus, CliError> {
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| a.record.join(format!("replay-{}", super::run::stamp())));
    let rec = replay_procedure(&a.record, &out, &StopToken::new())?;
    Ok(super::run::after_procedure(
        &rec,
        &out,
        a.db.as_deref(),
        a.junit.as_deref(),
    ))
}
