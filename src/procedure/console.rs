//! The operator's console other than the terminal (the operator panel): what a procedure tells
//! it while a run records, and how the procedure asks it the operator prompts. Without one
//! ([`ConsoleLink::none`], the default), progress goes to the terminal only and prompts are
//! read from stdin, as `run` does.

use crate::model::Direction;
use crate::stop::StopToken;
use std::sync::Arc;

/// Where a run's recording stands, as the progress bar shows it.
#[derive(Debug, Clone, PartialEq)]
pub struct RunLive {
    /// 0-based over the whole procedure.
    pub run_index: usize,
    pub direction: Direction,
    /// Base angle of the run's position, degrees.
    pub base_angle_deg: f64,
    /// Samples recorded so far.
    pub samples: u64,
    /// Samples the run is expected to record.
    pub expected_samples: u64,
    /// The live azimuth estimate (degrees) and its formal 1σ (arcsec), once there is one.
    pub estimate: Option<(f64, f64)>,
}

/// A console the procedure reports to and asks: implemented by the operator panel.
pub trait Console: Send + Sync {
    /// A run's progress, about once per second of recorded data, from the acquisition's
    /// thread: it must return at once (never wait on a client).
    fn progress(&self, live: &RunLive);
    /// Show the operator `prompt` and wait for the answer. `Err(reason)` ends the procedure
    /// ABORTED with `reason`; an implementation returns it once `stop` is requested.
    fn ask(&self, prompt: &str, stop: &StopToken) -> Result<(), String>;
}

/// A shared handle to a [`Console`], or none.
#[derive(Clone, Default)]
pub struct ConsoleLink(Option<Arc<dyn Console>>);

impl ConsoleLink {
    /// No console: the terminal and stdin only.
    pub fn none() -> Self {
        ConsoleLink(None)
    }

    /// Report to and ask `console`.
    pub fn to(console: Arc<dyn Console>) -> Self {
        ConsoleLink(Some(console))
    }

    /// Tell the console (if any) where the run stands.
    pub fn progress(&self, live: &RunLive) {
        if let Some(c) = &self.0 {
            c.progress(live);
        }
    }

    /// Ask the console; `None` when there is none (then the caller asks on the terminal).
    pub fn ask(&self, prompt: &str, stop: &StopToken) -> Option<Result<(), String>> {
        self.0.as_ref().map(|c| c.ask(prompt, stop))
    }
}

impl std::fmt::Debug for ConsoleLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(if self.0.is_some() {
            "ConsoleLink(console)"
        } else {
            "ConsoleLink(none)"
        })
    }
}

/// Two links are equal when they reach the same console (or both none).
impl PartialEq for ConsoleLink {
    fn eq(&self, other: &Self) -> bool {
        match (&self.0, &other.0) {
            (None, None) => true,
            (Some(a), Some(b)) => Arc::ptr_eq(a, b),
            _ => false,
        }
    }
}
