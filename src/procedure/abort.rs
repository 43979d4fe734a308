//! Operator stop: the first Ctrl-C (or SIGTERM) asks the procedure to stop gracefully — finish
//! writing what was recorded, command the table to stop, write the record as ABORTED; a second
//! one exits at once (exit code 130).

use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Once;

static PRESSES: AtomicU32 = AtomicU32::new(0);
static INSTALL: Once = Once::new();

/// Install the handler (once per process; later calls do nothing).
pub fn install() {
    INSTALL.call_once(|| {
        let r = ctrlc::set_handler(|| {
            let n = PRESSES.fetch_add(1, Ordering::SeqCst) + 1;
            if n == 1 {
                eprintln!("stop requested: keeping the data recorded so far and stopping the table (press Ctrl-C again to exit at once)");
            } else {
                eprintln!("second stop request: exiting now");
                std::process::exit(130);
            }
        });
        if let Err(e) = r {
            tracing::warn!("cannot install the Ctrl-C handler ({e}); a Ctrl-C will end the program without a record");
        }
    });
}

/// True once a stop was requested.
pub fn requested() -> bool {
    PRESSES.load(Ordering::SeqCst) > 0
}

/// Ask for a stop from inside the program (tests, fault handling).
pub fn request() {
    PRESSES.fetch_add(1, Ordering::SeqCst);
}
