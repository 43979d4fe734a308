//! Operator stop: the first Ctrl-C (or SIGTERM) asks the procedure to stop gracefully — finish
//! writing what was recorded, command the table to stop, write the record as ABORTED; a second
//! one is the emergency stop: it runs every registered [emergency-stop
//! hook](register_emergency_stop) (each stops a turntable through a path of its own, not
//! through the possibly stuck acquisition), bounded by [`EMERGENCY_STOP_BUDGET`] in total, and
//! then exits at once (exit code 130).

use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, Once};
use std::time::{Duration, Instant};

static PRESSES: AtomicU32 = AtomicU32::new(0);
static INSTALL: Once = Once::new();

/// Exit code of the second Ctrl-C (128 + SIGINT, as a shell reports it).
pub const EXIT_EMERGENCY: i32 = 130;

/// The whole time the emergency stop may take, all hooks together, before the process exits.
pub const EMERGENCY_STOP_BUDGET: Duration = Duration::from_millis(1500);

/// An emergency stop: commands a turntable to stop without the acquisition's adapter (a fresh
/// connection, a shared flag…). It gets the instant by which it must be done (every wait it
/// makes has to end by then) and says what went wrong, if anything.
pub type EmergencyStop = Arc<dyn Fn(Instant) -> Result<(), String> + Send + Sync>;

struct Hook {
    id: u64,
    name: String,
    stop: EmergencyStop,
}

static HOOKS: Mutex<Vec<Hook>> = Mutex::new(Vec::new());
static NEXT_ID: AtomicU64 = AtomicU64::new(1);

fn hooks() -> std::sync::MutexGuard<'static, Vec<Hook>> {
    HOOKS.lock().unwrap_or_else(|p| p.into_inner())
}

/// Keeps an emergency stop registered; dropping it unregisters the hook.
#[must_use = "the hook is unregistered when the guard is dropped"]
#[derive(Debug)]
pub struct EmergencyStopGuard {
    id: u64,
}

impl Drop for EmergencyStopGuard {
    fn drop(&mut self) {
        hooks().retain(|h| h.id != self.id);
    }
}

/// Register `stop` (named `name` in messages, e.g. `turntable modbus-tcp 127.0.0.1:15020`) to
/// be run by the second Ctrl-C. Process-wide; unregistered when the guard is dropped.
pub fn register_emergency_stop(name: impl Into<String>, stop: EmergencyStop) -> EmergencyStopGuard {
    let id = NEXT_ID.fetch_add(1, Ordering::Relaxed);
    hooks().push(Hook {
        id,
        name: name.into(),
        stop,
    });
    EmergencyStopGuard { id }
}

/// Names of the registered emergency stops (for messages and tests).
pub fn registered_emergency_stops() -> Vec<String> {
    hooks().iter().map(|h| h.name.clone()).collect()
}

/// Run every registered emergency stop, each on its own thread, and wait for them at most
/// `budget` in total. Returns each hook's name and outcome; a hook still running at the end
/// of the budget is reported as failed (its thread is left behind).
pub fn run_emergency_stops(budget: Duration) -> Vec<(String, Result<(), String>)> {
    let deadline = Instant::now() + budget;
    let snapshot: Vec<(String, EmergencyStop)> = hooks()
        .iter()
        .map(|h| (h.name.clone(), Arc::clone(&h.stop)))
        .collect();
    let (tx, rx) = std::sync::mpsc::channel();
    let mut results: Vec<(String, Option<Result<(), String>>)> = Vec::new();
    for (i, (name, stop)) in snapshot.into_iter().enumerate() {
        let tx = tx.clone();
        let spawned = std::thread::Builder::new()
            .name("emergency-stop".into())
            .spawn(move || {
                let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| stop(deadline)))
                    .unwrap_or_else(|_| Err("the stop hook panicked".into()));
                let _ = tx.send((i, r));
            });
        let slot = match spawned {
            Ok(_) => None,
            Err(e) => Some(Err(format!("cannot start a thread: {e}"))),
        };
        results.push((name, slot));
    }
    drop(tx);
    while results.iter().any(|(_, r)| r.is_none()) {
        let left = deadline.saturating_duration_since(Instant::now());
        match rx.recv_timeout(left) {
            Ok((i, r)) => results[i].1 = Some(r),
            Err(_) => break,
        }
    }
    results
        .into_iter()
        .map(|(n, r)| {
            let r = r.unwrap_or_else(|| {
                Err(format!(
                    "no answer within the {} ms emergency-stop budget",
                    budget.as_millis()
                ))
            });
            (n, r)
        })
        .collect()
}

/// The second stop request: stop every registered table directly, then exit 130.
fn emergency_exit() -> ! {
    let results = run_emergency_stops(EMERGENCY_STOP_BUDGET);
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
    std::process::exit(EXIT_EMERGENCY);
}

/// Install the handler (once per process; later calls do nothing).
pub fn install() {
    INSTALL.call_once(|| {
        let r = ctrlc::set_handler(|| {
            let n = PRESSES.fetch_add(1, Ordering::SeqCst) + 1;
            if n == 1 {
                eprintln!("stop requested: keeping the data recorded so far and stopping the table (press Ctrl-C again for an immediate stop and exit)");
            } else {
                emergency_exit();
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hooks_run_within_the_budget_and_unregister_on_drop() {
        let hits = Arc::new(AtomicU32::new(0));
        let h = Arc::clone(&hits);
        let ok = register_emergency_stop(
            "test ok",
            Arc::new(move |_| {
                h.fetch_add(1, Ordering::SeqCst);
                Ok(())
            }),
        );
        let stuck = register_emergency_stop(
            "test stuck",
            Arc::new(|_| {
                std::thread::sleep(Duration::from_secs(5));
                Ok(())
            }),
        );
        let failing = register_emergency_stop("test failing", Arc::new(|_| Err("refused".into())));
        let t0 = Instant::now();
        let r = run_emergency_stops(Duration::from_millis(300));
        assert!(
            t0.elapsed() < Duration::from_millis(1000),
            "{:?}",
            t0.elapsed()
        );
        let get = |n: &str| r.iter().find(|(k, _)| k == n).map(|(_, v)| v.clone());
        assert_eq!(get("test ok"), Some(Ok(())));
        assert!(get("test stuck").unwrap().unwrap_err().contains("budget"));
        assert_eq!(get("test failing"), Some(Err("refused".into())));
        assert_eq!(hits.load(Ordering::SeqCst), 1);
        drop((ok, stuck, failing));
        assert!(!registered_emergency_stops()
            .iter()
            .any(|n| n.starts_with("test ")));
    }
}
