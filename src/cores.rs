//! How many threads the in-memory work (reading a session, a split pass) may use, and
//! [`each`]: independent jobs (the sessions of a joint solve) one per core.

use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

thread_local! {
    /// Set while this thread runs one of [`each`]'s jobs beside another: it has one core.
    static SHARING: Cell<bool> = const { Cell::new(false) };
}

/// True when the machine has two cores or more.
fn machine_has_two() -> bool {
    static N: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *N.get_or_init(|| std::thread::available_parallelism().is_ok_and(|n| n.get() >= 2))
}

/// True when a second thread can run beside this one: the machine has two cores or more, and
/// this thread is not one of [`each`]'s jobs running beside another (which has the other).
pub(crate) fn two_threads() -> bool {
    machine_has_two() && !SHARING.with(Cell::get)
}

/// `job(0..n)`, in order of index in the result: on two threads (this one and one more), each
/// job on one core ([`two_threads`] is false within it), when there are two jobs or more and
/// two cores; one after the other here otherwise. Jobs are taken in index order as threads
/// come free. A panic in a job is raised again here.
pub(crate) fn each<T: Send>(n: usize, job: impl Fn(usize) -> T + Sync) -> Vec<T> {
    if n < 2 || !two_threads() {
        return (0..n).map(&job).collect();
    }
    let next = AtomicUsize::new(0);
    /// Gives the thread back its cores when its jobs end (or one panics).
    struct Shared(bool);
    impl Drop for Shared {
        fn drop(&mut self) {
            SHARING.with(|s| s.set(self.0));
        }
    }
    let work = || {
        let _shared = Shared(SHARING.with(|s| s.replace(true)));
        let mut done = Vec::new();
        loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            if i >= n {
                break;
            }
            done.push((i, job(i)));
        }
        done
    };
    let (mine, theirs) = std::thread::scope(|scope| {
        let other = scope.spawn(work);
        let mine = work();
        (mine, joined(other))
    });
    let mut slots: Vec<Option<T>> = (0..n).map(|_| None).collect();
    for (i, t) in mine.into_iter().chain(theirs) {
        slots[i] = Some(t);
    }
    slots
        .into_iter()
        .map(|t| t.expect("every index is taken once"))
        .collect()
}

/// A scoped thread's result; its panic, if it panicked, raised again on this thread.
pub(crate) fn joined<T>(handle: std::thread::ScopedJoinHandle<'_, T>) -> T {
    handle
        .join()
        .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every job runs once, the results come back in index order, and a job running beside
    /// another sees one core.
    #[test]
    fn each_runs_every_job_once_in_order() {
        let ran = AtomicUsize::new(0);
        let out = each(7, |i| {
            ran.fetch_add(1, Ordering::Relaxed);
            (i * i, two_threads())
        });
        assert_eq!(ran.load(Ordering::Relaxed), 7);
        assert_eq!(
            out.iter().map(|o| o.0).collect::<Vec<_>>(),
            (0..7).map(|i| i * i).collect::<Vec<_>>()
        );
        if machine_has_two() {
            assert!(
                out.iter().all(|o| !o.1),
                "a job beside another had two cores"
            );
            // Back on this thread, both cores again.
            assert!(two_threads());
        }
        assert_eq!(each(1, |i| (i, two_threads()))[0].1, machine_has_two());
        assert!(each(0, |i| i).is_empty());
    }
}
