//! The CLI's Ctrl-C / SIGTERM handler: it owns the process's [`StopToken`]. The first press
//! asks the procedure to stop gracefully (keep what was recorded, stop the table, write the
//! record as ABORTED); the second is the emergency stop: every emergency-stop hook registered
//! with the token runs (bounded by [`EMERGENCY_STOP_BUDGET`]), *then* the record is closed
//! from here (the run in progress marked `emergency-stop` with the rows it has on disk,
//! ABORTED; bounded by [`RECORD_WAIT`] for the procedure to let go of it), and the process
//! exits at once with [`ExitStatus::Emergency`] (130).

use super::exit::ExitStatus;
use crate::procedure::journal::RECORD_WAIT;
use crate::procedure::RecordJournal;
use crate::stop::{StopToken, EMERGENCY_STOP_BUDGET};

/// Install the handler for `token`, closing the record in `journal` on an emergency stop (once
/// per process: a later call is refused by `ctrlc` and logged).
pub(super) fn install(token: &StopToken, journal: &RecordJournal) {
    let token = token.clone();
    let journal = journal.clone();
    let r = ctrlc::set_handler(move || {
        if token.request() == 1 {
            eprintln!("stop requested: keeping the data recorded so far and stopping the table (press Ctrl-C again for an immediate stop and exit)");
        } else {
            emergency_exit(&token, &journal);
        }
    });
    if let Err(e) = r {
        tracing::warn!("cannot install the Ctrl-C handler ({e}); a Ctrl-C will end the program without a record");
    }
}

/// The second stop request: stop every registered table directly, then write the record,
/// then exit 130.
fn emergency_exit(token: &StopToken, journal: &RecordJournal) -> ! {
    let results = token.run_emergency_stops(EMERGENCY_STOP_BUDGET);
    if results.is_empty() {
        eprintln!("second stop request: no turntable has an emergency stop registered");
    }
    let mut failed = Vec::new();
    for (name, r) in &results {
        match r {
            Ok(()) => eprintln!("second stop request: {name}: commanded to stop"),
            Err(e) => {
                eprintln!(
                    "second stop request: {name}: STOP FAILED ({e}); check the table before leaving the bench"
                );
                failed.push(name.as_str());
            }
        }
    }
    let reason = if failed.is_empty() {
        "emergency stop (a second Ctrl-C): the tables were commanded to stop through their own paths and the program exited (130)".to_string()
    } else {
        format!(
            "emergency stop (a second Ctrl-C): the stop FAILED for {}; the program exited (130)",
            failed.join(", ")
        )
    };
    match journal.close_from_outside(&reason, RECORD_WAIT) {
        Ok((path, outcome)) => eprintln!(
            "second stop request: record written: {} ({outcome})",
            path.display()
        ),
        Err(e) => eprintln!("second stop request: NO RECORD WRITTEN: {e}"),
    }
    eprintln!("second stop request: exiting now");
    std::process::exit(ExitStatus::Emergency.code().into());
}
