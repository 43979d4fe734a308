//! The CLI's Ctrl-C / SIGTERM handler: it owns the process's [`StopToken`]. The first press
//! asks the procedure to stop gracefully (keep what was recorded, stop the table, write the
//! record as ABORTED); the second is the emergency stop ([`emergency_stop`]: every table's own
//! stop path, then the record closed from outside, the run in progress marked
//! `emergency-stop`, ABORTED), and the process exits at once with [`ExitStatus::Emergency`]
//! (130).

use super::exit::ExitStatus;
use crate::procedure::emergency::emergency_stop;
use crate::procedure::RecordJournal;
use crate::stop::StopToken;

/// Install the handler for `token`, closing the record in `journal` on an emergency stop and
/// indexing it into the results database `db` (as `--db` gives it) (once per process: a later
/// call is refused by `ctrlc` and logged).
pub(super) fn install(token: &StopToken, journal: &RecordJournal, db: Option<String>) {
    let token = token.clone();
    let journal = journal.clone();
    let r = ctrlc::set_handler(move || {
        if token.request() == 1 {
            eprintln!("stop requested: keeping the data recorded so far and stopping the table (press Ctrl-C again for an immediate stop and exit)");
        } else {
            emergency_exit(&token, &journal, db.as_deref());
        }
    });
    if let Err(e) = r {
        tracing::warn!("cannot install the Ctrl-C handler ({e}); a Ctrl-C will end the program without a record");
    }
}

/// The second stop request: stop every registered table directly, then write the record and
/// index it, then exit 130.
fn emergency_exit(token: &StopToken, journal: &RecordJournal, db: Option<&str>) -> ! {
    let report = emergency_stop(token, journal, "a second Ctrl-C", || {});
    if report.tables.is_empty() {
        eprintln!("second stop request: no turntable has an emergency stop registered");
    }
    for s in &report.tables {
        match &s.error {
            None => eprintln!("second stop request: {}: commanded to stop", s.table),
            Some(e) => eprintln!(
                "second stop request: {}: STOP FAILED ({e}); check the table before leaving the bench",
                s.table
            ),
        }
    }
    match &report.record {
        Ok((path, outcome)) => {
            eprintln!(
                "second stop request: record written: {} ({outcome})",
                path.display()
            );
            // Indexed (or listed for `history import`) before the process ends.
            if let Some(dir) = path.parent() {
                let _ = crate::results::index_finished_record(db, dir);
            }
        }
        Err(e) => eprintln!("second stop request: NO RECORD WRITTEN: {e}"),
    }
    eprintln!("second stop request: exiting now");
    std::process::exit(ExitStatus::Emergency.code().into());
}
