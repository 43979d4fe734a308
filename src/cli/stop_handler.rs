//! The CLI's Ctrl-C / SIGTERM handler: it owns the process's [`StopToken`]. The first press
//! asks the procedure to stop gracefully (keep what was recorded, stop the table, write the
//! record as ABORTED); the second is the emergency stop: every emergency-stop hook registered
//! with the token runs (bounded by [`EMERGENCY_STOP_BUDGET`]) and the process exits at once
//! with [`ExitStatus::Emergency`] (130).

use super::exit::ExitStatus;
use crate::stop::{StopToken, EMERGENCY_STOP_BUDGET};

/// Install the handler for `token` (once per process: a later call is refused by `ctrlc` and
/// logged).
pub(super) fn install(token: &StopToken) {
    let token = token.clone();
    let r = ctrlc::set_handler(move || {
        if token.request() == 1 {
            eprintln!("stop requested: keeping the data recorded so far and stopping the table (press Ctrl-C again for an immediate stop and exit)");
        } else {
            emergency_exit(&token);
        }
    });
    if let Err(e) = r {
        tracing::warn!("cannot install the Ctrl-C handler ({e}); a Ctrl-C will end the program without a record");
    }
}

/// The second stop request: stop every registered table directly, then exit 130.
fn emergency_exit(token: &StopToken) -> ! {
    let results = token.run_emergency_stops(EMERGENCY_STOP_BUDGET);
    if results.is_empty() {
        eprintln!(
            "second stop request: no turntable has an emergency stop registered; exiting now"
        );
    }
    for (name, r) in &results {
        match r {
            Ok(()) => eprintln!("second stop request: {name}: commanded to stop"),
            Err(e) => eprintln!(
                "second stop request: {name}: STOP FAILED ({e}); check the table before leaving the bench"
            ),
        }
    }
    eprintln!("second stop request: exiting now");
    std::process::exit(ExitStatus::Emergency.code().into());
}
