//! The operator stop, as a token passed in (not a global): whoever owns the token (the CLI's
//! Ctrl-C handler, a test, the operator panel) asks for a stop; the procedure and the
//! acquisition it drives poll it.
//!
//! Two levels, as at the bench:
//! - [`StopToken::request`] (the first Ctrl-C or SIGTERM) asks for a graceful stop: finish
//!   writing what was recorded, command the table to stop, write the record as ABORTED.
//! - [`StopToken::run_emergency_stops`] (the second Ctrl-C) runs every registered
//!   [emergency stop](StopToken::register_emergency_stop): each stops a turntable through a
//!   path of its own, not through the possibly stuck acquisition, all within a time budget.
//!   What happens after (the CLI exits 130) is the owner's business.
//!
//! Clones share one state, so a library user can run two procedures in one process, each with
//! its own token.

use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, Weak};
use std::time::{Duration, Instant};

/// The whole time the emergency stop may take, all hooks together (the CLI's budget).
pub const EMERGENCY_STOP_BUDGET: Duration = Duration::from_millis(1500);

/// How often [`StopToken::requested`] looks at the token.
const POLL: Duration = Duration::from_millis(20);

/// An emergency stop: commands a turntable to stop without the acquisition's adapter (a fresh
/// connection, a shared flag…). It gets the instant by which it must be done (every wait it
/// makes has to end by then) and says what went wrong, if anything.
pub type EmergencyStop = Arc<dyn Fn(Instant) -> Result<(), String> + Send + Sync>;

struct Hook {
    id: u64,
    name: String,
    stop: EmergencyStop,
}

#[derive(Default)]
struct Inner {
    requests: AtomicU32,
    hooks: Mutex<Vec<Hook>>,
    next_id: AtomicU64,
}

impl Inner {
    fn hooks(&self) -> MutexGuard<'_, Vec<Hook>> {
        self.hooks.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// A stop request shared by its clones; see the [module docs](self).
#[derive(Clone, Default)]
pub struct StopToken {
    inner: Arc<Inner>,
}

impl std::fmt::Debug for StopToken {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StopToken")
            .field("requests", &self.requests())
            .field("emergency_stops", &self.registered_emergency_stops())
            .finish()
    }
}

impl StopToken {
    /// A token nobody has asked to stop yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Ask for a (graceful) stop; returns how many requests there have been, this one
    /// included (the CLI treats the second as the emergency stop).
    pub fn request(&self) -> u32 {
        self.inner.requests.fetch_add(1, Ordering::SeqCst) + 1
    }

    /// How many stop requests there have been.
    pub fn requests(&self) -> u32 {
        self.inner.requests.load(Ordering::SeqCst)
    }

    /// True once a stop was requested.
    pub fn is_requested(&self) -> bool {
        self.requests() > 0
    }

    /// Resolves once a stop is requested (looks every 20 ms), for `select!`-style waits.
    pub async fn requested(&self) {
        while !self.is_requested() {
            tokio::time::sleep(POLL).await;
        }
    }

    /// Register `stop` (named `name` in messages, e.g. `turntable modbus-tcp 127.0.0.1:15020`)
    /// to be run by [`run_emergency_stops`](Self::run_emergency_stops); unregistered when the
    /// guard is dropped.
    pub fn register_emergency_stop(
        &self,
        name: impl Into<String>,
        stop: EmergencyStop,
    ) -> EmergencyStopGuard {
        let id = self.inner.next_id.fetch_add(1, Ordering::Relaxed);
        self.inner.hooks().push(Hook {
            id,
            name: name.into(),
            stop,
        });
        EmergencyStopGuard {
            id,
            inner: Arc::downgrade(&self.inner),
        }
    }

    /// Names of the registered emergency stops (for messages and tests).
    pub fn registered_emergency_stops(&self) -> Vec<String> {
        self.inner.hooks().iter().map(|h| h.name.clone()).collect()
    }

    /// Run every registered emergency stop, each on its own thread, and wait for them at most
    /// `budget` in total. Returns each hook's name and outcome; a hook still running at the
    /// end of the budget is reported as failed (its thread is left behind).
    pub fn run_emergency_stops(&self, budget: Duration) -> Vec<(String, Result<(), String>)> {
        let deadline = Instant::now() + budget;
        let snapshot: Vec<(String, EmergencyStop)> = self
            .inner
            .hooks()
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
                    let r =
                        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| stop(deadline)))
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
}

/// Keeps an emergency stop registered with its token; dropping it unregisters the hook.
#[must_use = "the hook is unregistered when the guard is dropped"]
pub struct EmergencyStopGuard {
    id: u64,
    inner: Weak<Inner>,
}

impl std::fmt::Debug for EmergencyStopGuard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EmergencyStopGuard")
            .field("id", &self.id)
            .finish()
    }
}

impl Drop for EmergencyStopGuard {
    fn drop(&mut self) {
        if let Some(inner) = self.inner.upgrade() {
            inner.hooks().retain(|h| h.id != self.id);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hooks_run_within_the_budget_and_unregister_on_drop() {
        let token = StopToken::new();
        let hits = Arc::new(AtomicU32::new(0));
        let h = Arc::clone(&hits);
        let ok = token.register_emergency_stop(
            "test ok",
            Arc::new(move |_| {
                h.fetch_add(1, Ordering::SeqCst);
                Ok(())
            }),
        );
        let stuck = token.register_emergency_stop(
            "test stuck",
            Arc::new(|_| {
                std::thread::sleep(Duration::from_secs(5));
                Ok(())
            }),
        );
        let failing =
            token.register_emergency_stop("test failing", Arc::new(|_| Err("refused".into())));
        let t0 = Instant::now();
        let r = token.run_emergency_stops(Duration::from_millis(300));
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
        assert!(token.registered_emergency_stops().is_empty());
    }

    #[test]
    fn tokens_are_independent_and_clones_share_one_state() {
        let a = StopToken::new();
        let b = StopToken::new();
        let a2 = a.clone();
        let _g = b.register_emergency_stop("b's table", Arc::new(|_| Ok(())));
        assert_eq!(a2.request(), 1);
        assert!(a.is_requested());
        assert!(!b.is_requested());
        assert!(a.registered_emergency_stops().is_empty());
        assert_eq!(
            b.registered_emergency_stops(),
            vec!["b's table".to_string()]
        );
        assert_eq!(a.request(), 2);
    }
}
