//! Replaying a recorded procedure: [`replay_procedure`] re-runs it from its record directory
//! alone (the profile and the calibration copies in it, checked against their hashes), with a
//! [`ReplayAcquirer`] that copies each recorded session in place of a new recording and ends
//! each run the way the original did.

use super::record::{check_copy, Outcome, RunEnd, TestRecord, RECORD_FILE};
use super::{Acquirer, ProcedureError, RunContext, RunPlan, RunRecording};
use crate::device::ErrorKind;
use crate::input::InputError;
use crate::session::{WriteError, SAMPLES_FILE, SESSION_FILE};
use crate::stop::StopToken;
use std::path::{Path, PathBuf};

/// Replays a recorded procedure's sessions (copied into the new record, bit for bit), so
/// re-processing gives the same numbers as the live run. Each run ends as it did in the
/// original record: a run that was aborted (or failed) is copied with what it recorded and
/// ends the replay the same way; an original stopped after a run (before the next run or the
/// evaluation) has the replay's stop token asked to stop after that run too; a run the
/// original never reached (an ERROR record) ends the replay with the original's outcome and
/// error. So an ABORTED record replays as ABORTED.
pub struct ReplayAcquirer {
    /// The original record directory (holding `record.json`, `run-01/`, `run-02/`, …).
    pub source: PathBuf,
}

impl ReplayAcquirer {
    fn original(&self) -> Result<TestRecord, InputError> {
        TestRecord::read(&self.source.join(RECORD_FILE))
    }
}

impl Acquirer for ReplayAcquirer {
    fn describe(&self) -> String {
        match self.original() {
            Ok(o) => format!(
                "replay of the record started {} ({})",
                o.start_utc, o.devices
            ),
            Err(_) => "replay of a record".into(),
        }
    }

    fn record_run(
        &mut self,
        plan: &RunPlan,
        dir: &Path,
        stop: &StopToken,
    ) -> Result<RunRecording, ProcedureError> {
        let original = self.original()?;
        let record_path = self.source.join(RECORD_FILE);
        let n = plan.index + 1;
        let Some(run) = original.runs.iter().find(|r| r.run == n) else {
            let error = original.error.as_deref().unwrap_or("no reason given");
            let why = format!(
                "as recorded, the original procedure ended ({}) before run {n}: {}",
                original.outcome,
                error.strip_prefix("aborted: ").unwrap_or(error)
            );
            return Err(match original.outcome {
                Outcome::Aborted => ProcedureError::Aborted(why),
                Outcome::Error | Outcome::Running => ProcedureError::device(ErrorKind::Other, why),
                _ => InputError::key(
                    &record_path,
                    "runs",
                    format!("lists no run {n}, which the profile asks for"),
                )
                .into(),
            });
        };
        let src = self.source.join(&run.session);
        // A run that failed before it began a session has nothing to copy; it still ends as
        // it did.
        if run.ended == RunEnd::Recorded || src.is_dir() {
            copy_session(&src, dir)?;
        }
        let reason = run.end_reason.as_deref().unwrap_or("no reason given");
        let reason = reason.strip_prefix("aborted: ").unwrap_or(reason);
        match run.ended {
            RunEnd::Recorded => {}
            RunEnd::Aborted => {
                return Err(ProcedureError::Aborted(format!(
                    "as recorded, run {n} was stopped by the operator: {reason}"
                )))
            }
            RunEnd::EmergencyStop => {
                return Err(ProcedureError::Aborted(format!(
                    "as recorded, run {n} ended by the emergency stop: {reason}"
                )))
            }
            RunEnd::Error => {
                return Err(ProcedureError::device(
                    ErrorKind::Other,
                    format!("as recorded, run {n} failed: {reason}"),
                ))
            }
            RunEnd::Running => {
                return Err(ProcedureError::device(
                    ErrorKind::Other,
                    format!("as recorded, run {n} never ended (was the process killed?); what it recorded is kept"),
                ))
            }
        }
        // The original was stopped after this run (before the next run or the evaluation):
        // so is the replay, at the same point.
        if original.outcome == Outcome::Aborted && original.runs.last().is_some_and(|r| r.run == n)
        {
            stop.request();
        }
        let samples = crate::session::Session::open(dir)?
            .samples()?
            .try_fold(0u64, |k, s| s.map(|_| k + 1))?;
        Ok(RunRecording {
            stream_events: Vec::new(),
            inclinometer: None,
            samples,
            sync_mode: "replayed".into(),
            integrity_notes: Vec::new(),
        })
    }
}

/// Copy a recorded session's `session.toml` and `samples.csv` from `src` into `dir`: reading
/// the original is input (exit 2 when it is missing), writing the copy a recording.
fn copy_session(src: &Path, dir: &Path) -> Result<(), ProcedureError> {
    if !src.is_dir() {
        return Err(InputError::file(src, "missing: the record lists this run's session").into());
    }
    std::fs::create_dir_all(dir).map_err(|e| WriteError::new(dir, e))?;
    for f in [SESSION_FILE, SAMPLES_FILE] {
        let (from, to) = (src.join(f), dir.join(f));
        let mut r = std::fs::File::open(&from)
            .map_err(|e| InputError::file(&from, format!("cannot read: {e}")))?;
        let mut w = std::fs::File::options()
            .write(true)
            .create_new(true)
            .open(&to)
            .map_err(|e| WriteError::new(&to, e))?;
        // A read error names the original, a write error the copy.
        let mut buf = vec![0u8; 1 << 16];
        loop {
            use std::io::{Read as _, Write as _};
            let k = match r.read(&mut buf) {
                Ok(0) => break,
                Ok(k) => k,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(InputError::file(&from, format!("cannot read: {e}")).into()),
            };
            w.write_all(&buf[..k])
                .map_err(|e| WriteError::new(&to, e))?;
        }
        w.sync_all().map_err(|e| WriteError::new(&to, e))?;
    }
    Ok(())
}

/// Replay the record in `record_dir` into `out`, from the record alone: its `record.json`,
/// the profile copy and the calibration copy it names (each checked against its SHA-256),
/// and its sessions. DUT, operator and station come from the record; prompts are answered.
/// The outcome is the original's when the original ended early (ABORTED replays as ABORTED).
pub fn replay_procedure(
    record_dir: &Path,
    out: &Path,
    stop: &StopToken,
) -> Result<super::record::TestRecord, ProcedureError> {
    let record_path = record_dir.join(RECORD_FILE);
    let original = TestRecord::read(&record_path)?;
    let profile_path = record_dir.join(&original.profile);
    check_copy(
        &record_path,
        "profile_sha256",
        &profile_path,
        &original.profile_sha256,
    )?;
    let profile = super::profile::Profile::read(&profile_path)?;
    let calibration = applied_copy(
        record_dir,
        &record_path,
        AppliedKind::Calibration,
        profile.procedure.calibration_file.as_deref(),
        (&original.calibration_file, &original.calibration_sha256),
    )?;
    let dut = applied_copy(
        record_dir,
        &record_path,
        AppliedKind::Dut,
        profile.procedure.dut_file.as_deref(),
        (&original.dut_file, &original.dut_sha256),
    )?;
    let ctx = RunContext {
        profile_path,
        dut_serial: original.dut_serial.clone(),
        operator: original.operator.clone(),
        station: Some(original.station.clone()),
        non_interactive: true,
        stop: stop.clone(),
        journal: Default::default(),
        console: Default::default(),
    };
    let mut acq = ReplayAcquirer {
        source: record_dir.to_owned(),
    };
    let applied = super::run::AppliedFiles {
        calibration: calibration.as_deref(),
        dut: dut.as_deref(),
    };
    super::run::run_procedure_applying(&profile, &mut acq, &ctx, out, applied)
}

/// A file a profile applies, of which a record holds a copy.
#[derive(Debug, Clone, Copy)]
enum AppliedKind {
    Calibration,
    Dut,
}

impl AppliedKind {
    /// The record's key naming the copy, the one holding its hash, and what it is.
    fn keys(self) -> (&'static str, &'static str, &'static str) {
        match self {
            AppliedKind::Calibration => ("calibration_file", "calibration_sha256", "a calibration"),
            AppliedKind::Dut => ("dut_file", "dut_sha256", "a DUT file"),
        }
    }
}

/// The record's copy of a file the profile applies (`named`), checked against its hash;
/// `None` when the profile applies none. A profile that applies one the record holds no copy
/// of, or the reverse, is an error naming the record's key.
fn applied_copy(
    record_dir: &Path,
    record_path: &Path,
    kind: AppliedKind,
    named: Option<&Path>,
    (copy, sha): (&Option<String>, &Option<String>),
) -> Result<Option<PathBuf>, ProcedureError> {
    let (file_key, sha_key, what) = kind.keys();
    match (named, copy, sha) {
        (Some(_), Some(copy), Some(sha)) => {
            let p = record_dir.join(copy);
            check_copy(record_path, sha_key, &p, sha)?;
            Ok(Some(p))
        }
        (None, None, _) => Ok(None),
        (Some(f), _, _) => Err(InputError::key(
            record_path,
            file_key,
            format!(
                "null, but the profile applies `{}`: the record holds no copy of it, and a replay reads nothing outside the record",
                f.display()
            ),
        )
        .into()),
        (None, Some(_), _) => Err(InputError::key(
            record_path,
            file_key,
            format!("names {what}, but the record's profile applies none"),
        )
        .into()),
    }
}
