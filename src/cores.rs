//! How many threads the in-memory work (reading a session, a split pass) may use.

/// True when a second thread can run beside this one (the machine has two cores or more).
pub(crate) fn two_threads() -> bool {
    static N: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *N.get_or_init(|| std::thread::available_parallelism().is_ok_and(|n| n.get() >= 2))
}

/// A scoped thread's result; its panic, if it panicked, raised again on this thread.
pub(crate) fn joined<T>(handle: std::thread::ScopedJoinHandle<'_, T>) -> T {
    handle
        .join()
        .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
}
