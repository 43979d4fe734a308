//! A solve whose sessions are scanned for gross outliers in the solve's own first pass
//! ([`solve_checked`]): a clean session costs no read of its own for the scan. When the scan
//! finds outliers, the solution of that pass is thrown away and the session is refused, or
//! solved again repaired.

use super::{scan_outliers, scan_slice, OutlierScan, Repaired, Scanner};
use crate::input::InputError;
use crate::session::{Sample, SessionMeta};
use crate::solve::{solve, SampleSource, SessionInput, Solution, SolveError, SolveOptions};
use std::sync::Mutex;

/// What [`solve_checked`] did.
pub enum Checked<S> {
    /// Solved: every session clean, or repaired when that was allowed. `inputs` are the
    /// sessions as solved (repairs applied, none for a clean one), for further solves.
    Solved {
        solution: Solution,
        scans: Vec<OutlierScan>,
        inputs: Vec<SessionInput<Repaired<S>>>,
    },
    /// Refused: a session has gross outliers; `refusal` is the first such session's error
    /// ([`OutlierScan::refusal`]).
    Refused {
        scans: Vec<OutlierScan>,
        refusal: SolveError,
    },
}

/// Solve `inputs` (as [`solve`]) with every session scanned for gross outliers
/// ([`scan_outliers`]) on the solve's first pass over it. A session whose first pass did not
/// run to its end (an error, a fit that stopped early) is scanned in a pass of its own. With
/// outliers found, the first solution (or error) is discarded: refused, or with `repair`,
/// solved again with the repairs.
pub fn solve_checked<S: SampleSource>(
    inputs: Vec<SessionInput<S>>,
    opts: &SolveOptions,
    repair: bool,
) -> Result<Checked<S>, SolveError> {
    let teed: Vec<SessionInput<Scanning<S>>> = inputs
        .into_iter()
        .map(|i| SessionInput {
            source: Scanning::new(i.source, &i.meta, &i.name),
            name: i.name,
            meta: i.meta,
        })
        .collect();
    let first = solve(&teed, opts);
    let mut scans = Vec::with_capacity(teed.len());
    for input in &teed {
        let scan = match input.source.take_scan() {
            Some(scan) => scan,
            None => scan_outliers(input)?,
        };
        scans.push(scan);
    }
    let plain = teed.into_iter().map(|i| SessionInput {
        name: i.name,
        meta: i.meta,
        source: i.source.inner,
    });
    let repaired = |plain: Vec<SessionInput<S>>, scans: &[OutlierScan]| {
        plain
            .into_iter()
            .zip(scans)
            .map(|(i, s)| s.repair(i))
            .collect::<Result<Vec<_>, _>>()
    };
    if let Some(refusal) = scans.iter().find_map(OutlierScan::refusal) {
        if !repair {
            return Ok(Checked::Refused { scans, refusal });
        }
        let inputs = repaired(plain.collect(), &scans)?;
        let solution = solve(&inputs, opts)?;
        return Ok(Checked::Solved {
            solution,
            scans,
            inputs,
        });
    }
    let solution = first?;
    let inputs = repaired(plain.collect(), &scans)?;
    Ok(Checked::Solved {
        solution,
        scans,
        inputs,
    })
}

/// A source whose first pass also scans for gross outliers; the scan is there once that pass
/// has run to its end ([`Scanning::take_scan`]).
pub struct Scanning<S> {
    inner: S,
    name: String,
    /// The scanner, until the first pass takes it.
    scanner: Mutex<Option<Scanner>>,
    scan: Mutex<Option<OutlierScan>>,
}

impl<S> Scanning<S> {
    pub fn new(inner: S, meta: &SessionMeta, name: &str) -> Self {
        Scanning {
            inner,
            name: name.to_owned(),
            scanner: Mutex::new(Some(Scanner::new(meta))),
            scan: Mutex::new(None),
        }
    }

    /// The scan, when the first pass ran to its end.
    pub fn take_scan(&self) -> Option<OutlierScan> {
        lock(&self.scan).take()
    }
}

impl<S: SampleSource> SampleSource for Scanning<S> {
    type Iter<'a>
        = ScanningIter<'a, S::Iter<'a>>
    where
        Self: 'a;

    fn pass(&self) -> Result<Self::Iter<'_>, InputError> {
        let inner = self.inner.pass()?;
        Ok(ScanningIter {
            inner,
            state: lock(&self.scanner).take().map(|scanner| Tee {
                scanner,
                prev: None,
                n: 0,
            }),
            name: &self.name,
            out: &self.scan,
        })
    }

    /// Samples in memory: scanned here, at once, by the first call (the scan of a slice takes
    /// milliseconds), so the solve's passes can split the slice between threads.
    fn as_slice(&self) -> Option<&[Sample]> {
        let slice = self.inner.as_slice()?;
        let scanner = lock(&self.scanner).take();
        if let Some(scanner) = scanner {
            let started = std::time::Instant::now();
            let scanner = scan_slice(scanner, slice);
            *lock(&self.scan) = Some(scanner.finish(&self.name, slice.len() as u64));
            tracing::debug!(
                session = self.name,
                "outlier scan: {:.1} ms",
                started.elapsed().as_secs_f64() * 1e3
            );
        }
        Some(slice)
    }
}

/// The value behind `m`: a panic elsewhere while it was held leaves nothing half-done here (the
/// scanner and its scan are each replaced whole).
fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The scanner's state along the first pass.
struct Tee {
    scanner: Scanner,
    prev: Option<Sample>,
    n: u64,
}

/// One pass of a [`Scanning`] source.
pub struct ScanningIter<'a, I> {
    inner: I,
    state: Option<Tee>,
    name: &'a str,
    out: &'a Mutex<Option<OutlierScan>>,
}

impl<I: Iterator<Item = Result<Sample, InputError>>> Iterator for ScanningIter<'_, I> {
    type Item = Result<Sample, InputError>;

    #[inline]
    fn next(&mut self) -> Option<Self::Item> {
        let item = self.inner.next();
        if let Some(tee) = &mut self.state {
            match &item {
                Some(Ok(s)) => {
                    if let Some(p) = &tee.prev {
                        tee.scanner.push(tee.n, p, s);
                    }
                    tee.prev = Some(*s);
                    tee.n += 1;
                }
                // A bad row ends the pass (and the solve) with its error: no scan.
                Some(Err(_)) => self.state = None,
                None => {
                    if let Some(tee) = self.state.take() {
                        *lock(self.out) = Some(tee.scanner.finish(self.name, tee.n));
                    }
                }
            }
        }
        item
    }
}
