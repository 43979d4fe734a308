//! `northbench replay`: re-process a recorded procedure into a new record.

use super::exit::ExitStatus;
use super::CliError;
use crate::input::InputError;
use crate::procedure::profile::Profile;
use crate::procedure::{run_procedure, ReplayAcquirer, RunContext};
use crate::stop::StopToken;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// A procedure directory written by `northbench run` (with record.json and run-NN/).
    pub record: PathBuf,
    /// Output directory; default `RECORD/replay-<UTC time>`.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub(super) fn replay_cmd(a: ReplayArgs) -> Result<ExitStatus, CliError> {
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
        .unwrap_or_else(|| a.record.join(format!("replay-{}", super::run::stamp())));
    let ctx = RunContext {
        profile_path,
        dut_serial: v["dut_serial"].as_str().map(str::to_owned),
        operator: v["operator"].as_str().map(str::to_owned),
        station: v["station"].as_str().map(str::to_owned),
        non_interactive: true,
        stop: StopToken::new(),
    };
    let mut acq = ReplayAcquirer {
        source: a.record.clone(),
    };
    let rec = run_procedure(&profile, &mut acq, &ctx, &out)?;
    Ok(super::run::finish_procedure(&rec, &out))
}
