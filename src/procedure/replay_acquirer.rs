//! Replays a finished procedure's recorded sessions as an [`Acquirer`].

use super::{Acquirer, ProcedureError, RunPlan, RunRecording};
use crate::input::InputError;
use crate::stop::StopToken;
use std::path::{Path, PathBuf};

/// Replays a finished procedure's recorded sessions (copied into the new record, bit for
/// bit), so re-processing gives the same numbers as the live run.
pub struct ReplayAcquirer {
    /// The original procedure directory (holding `run-01/`, `run-02/`, …).
    pub source: PathBuf,
}

impl Acquirer for ReplayAcquirer {
    fn describe(&self) -> String {
        format!("replay of {}", self.source.display())
    }

    fn record_run(
        &mut self,
        plan: &RunPlan,
        dir: &Path,
        _stop: &StopToken,
    ) -> Result<RunRecording, ProcedureError> {
        let src = self.source.join(format!("run-{:02}", plan.index + 1));
        if !src.is_dir() {
            return Err(InputError::file(
                &src,
                "missing: the recording has fewer runs than its profile asks for",
            )
            .into());
        }
        std::fs::create_dir_all(dir)
            .map_err(|e| InputError::file(dir, format!("cannot create: {e}")))?;
        for f in [crate::session::SESSION_FILE, crate::session::SAMPLES_FILE] {
            std::fs::copy(src.join(f), dir.join(f))
                .map_err(|e| InputError::file(src.join(f), format!("cannot copy: {e}")))?;
        }
        let n = crate::session::Session::open(dir)?.samples()?.count() as u64;
        Ok(RunRecording {
            samples: n,
            sync_mode: "replayed".into(),
            integrity_notes: Vec::new(),
        })
    }
}
