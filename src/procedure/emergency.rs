//! The emergency stop of a running procedure, wherever it is asked for (the CLI's second
//! Ctrl-C, the operator panel's E-STOP button, the server's second Ctrl-C): every table's own
//! emergency-stop hook runs (bounded by [`EMERGENCY_STOP_BUDGET`]), *then* the record is closed
//! from outside the procedure, which may be stuck (the run in progress marked
//! `emergency-stop`, ABORTED; bounded by [`RECORD_WAIT`]). The callers only say what happened,
//! each in its own way (stderr, the panel's log), and decide whether the process exits.

use super::journal::RECORD_WAIT;
use super::record::Outcome;
use super::RecordJournal;
use crate::stop::{StopToken, EMERGENCY_STOP_BUDGET};
use std::path::PathBuf;

/// What an emergency stop did to one table.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TableStop {
    pub table: String,
    /// Commanded to stop through its own path.
    pub stopped: bool,
    /// Why not, when it failed.
    pub error: Option<String>,
}

/// What an emergency stop did: to each table, and to the record.
#[derive(Debug, Clone)]
pub struct EmergencyStopReport {
    /// Each registered table's stop, in registration order; empty when none was registered
    /// (none moving, or the acquisition had already let go of it).
    pub tables: Vec<TableStop>,
    /// The reason written into the record.
    pub reason: String,
    /// The record closed (its path and outcome), or why it could not be (no record yet: the
    /// devices were still opening).
    pub record: Result<(PathBuf, Outcome), String>,
}

/// Stop every table of the procedure behind `token` through its own emergency path, then close
/// its record in `journal`. `by` says who asked, for the record: "a second Ctrl-C", "the
/// operator panel". The token is raised to its second request first, so the procedure, if it
/// still runs, takes the emergency path too; `wake` is called right after, before the tables'
/// stops, for whatever the procedure may be waiting on besides the token (the panel's prompt).
pub fn emergency_stop(
    token: &StopToken,
    journal: &RecordJournal,
    by: &str,
    wake: impl FnOnce(),
) -> EmergencyStopReport {
    // Held first: the procedure, stopping on the raised token, must not write its graceful
    // abort over the runs the emergency stop is about to mark (it did, from the panel, while
    // the tables' stops ran).
    journal.hold();
    while token.requests() < 2 {
        token.request();
    }
    wake();
    let tables: Vec<TableStop> = token
        .run_emergency_stops(EMERGENCY_STOP_BUDGET)
        .into_iter()
        .map(|(table, r)| TableStop {
            table,
            stopped: r.is_ok(),
            error: r.err(),
        })
        .collect();
    let failed: Vec<&str> = tables
        .iter()
        .filter(|s| !s.stopped)
        .map(|s| s.table.as_str())
        .collect();
    let reason = if failed.is_empty() {
        format!("emergency stop ({by}): the tables were commanded to stop through their own paths")
    } else {
        format!(
            "emergency stop ({by}): the stop FAILED for {}; check the table before leaving the bench",
            failed.join(", ")
        )
    };
    let record = journal.close_from_outside(&reason, RECORD_WAIT);
    if record.is_err() {
        // No record to close (the devices were still opening): the procedure writes its own.
        journal.release();
    }
    EmergencyStopReport {
        tables,
        reason,
        record,
    }
}
