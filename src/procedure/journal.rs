//! The record while the procedure runs: a [`RecordJournal`] holds the latest [`TestRecord`]
//! and writes it as `record.json` at every step (start, each run's start and end, the end), so
//! the record on disk always says how far the procedure got. It is shared with whoever may
//! have to close the record from outside the procedure: the CLI's emergency stop (the second
//! Ctrl-C), which exits at once while the procedure may be stuck, closes it with
//! [`RecordJournal::close_from_outside`] after the tables are stopped.
//!
//! Also here: the run provenance added to a session's `session.toml` ([`stamp_session`]) and
//! the rows a session holds on disk ([`rows_on_disk`]).

use super::record::{Outcome, Phase, RunEnd, RunSummary, TestRecord, RECORD_FILE, REPORT_FILE};
use super::ProcedureError;
use crate::session::{
    CharacterizationMeta, SessionMeta, TiltMeta, WriteError, SAMPLES_FILE, SESSION_FILE,
};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, TryLockError};
use std::time::{Duration, Instant};

/// How long an emergency stop waits for the procedure to finish a write of the record it may
/// be in the middle of, before closing the record itself ([`RecordJournal::close_from_outside`]).
pub const RECORD_WAIT: Duration = Duration::from_millis(1000);

/// The latest record of a running procedure and the directory it goes to; clones share it.
/// See the [module docs](self).
#[derive(Clone, Default)]
pub struct RecordJournal(Arc<Shared>);

#[derive(Default)]
struct Shared {
    journal: Mutex<Option<Journal>>,
    /// An emergency stop holds the record ([`RecordJournal::hold`]): the procedure's own
    /// writes are dropped from then on, so the stop it set off cannot be written as a graceful
    /// abort while the tables are being stopped, before the record is closed from outside.
    held: AtomicBool,
    /// Notified when a held record is closed from outside or given back ([`RecordJournal::settled`]
    /// waits on it).
    settled: Condvar,
}

struct Journal {
    dir: PathBuf,
    rec: TestRecord,
    /// `"NAME (PATH)"` of the profile, for the sessions' provenance.
    stamp: SessionStamp,
    /// Written for the last time (by the procedure or from outside): later updates are
    /// dropped.
    closed: bool,
}

impl std::fmt::Debug for RecordJournal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let g = self.lock();
        f.debug_struct("RecordJournal")
            .field("dir", &g.as_ref().map(|j| j.dir.clone()))
            .field("closed", &g.as_ref().map(|j| j.closed))
            .finish()
    }
}

impl RecordJournal {
    /// A journal no procedure has started yet.
    pub fn new() -> Self {
        Self::default()
    }

    fn lock(&self) -> MutexGuard<'_, Option<Journal>> {
        self.0.journal.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The record as it stands and the directory it is written to (none before the procedure
    /// started one): what the operator panel shows between the runs' progress reports.
    pub fn snapshot(&self) -> Option<(PathBuf, TestRecord)> {
        self.lock().as_ref().map(|j| (j.dir.clone(), j.rec.clone()))
    }

    /// Start the journal of a procedure recording into `dir` and write its first record.
    pub(crate) fn begin(
        &self,
        dir: &Path,
        rec: &TestRecord,
        stamp: SessionStamp,
    ) -> Result<(), ProcedureError> {
        let mut g = self.lock();
        let j = g.insert(Journal {
            dir: dir.to_owned(),
            rec: rec.clone(),
            stamp,
            closed: false,
        });
        j.rec.write(&dir.join(RECORD_FILE))?;
        Ok(())
    }

    /// Hold the record for an emergency stop, at once (no lock is taken): the procedure's
    /// writes from now on are dropped, until [`close_from_outside`](Self::close_from_outside)
    /// closes it or [`release`](Self::release) gives it back.
    pub fn hold(&self) {
        self.0.held.store(true, Ordering::SeqCst);
    }

    /// Give a held record back to the procedure (an emergency stop found no record to close:
    /// the procedure then writes how it ended itself).
    pub fn release(&self) {
        self.0.held.store(false, Ordering::SeqCst);
        // Under the lock: a waiter in `settled` is either before its check (and sees the
        // release) or waiting (and is woken).
        let _g = self.lock();
        self.0.settled.notify_all();
    }

    /// When an emergency stop holds the record: wait at most `wait` for it to close it, and
    /// give the record it closed (`None` when none holds it, or it gave it back). After the
    /// wait the record as it stands is given (the procedure's writes stay dropped).
    pub(crate) fn settled(&self, wait: Duration) -> Option<TestRecord> {
        let deadline = Instant::now() + wait;
        let mut g = self.lock();
        loop {
            if !self.0.held.load(Ordering::SeqCst) {
                return None;
            }
            let j = g.as_ref()?;
            let now = Instant::now();
            if j.closed || now >= deadline {
                if !j.closed {
                    tracing::error!(
                        "the emergency stop did not close the record within {wait:?}; it stands as last written"
                    );
                }
                return Some(j.rec.clone());
            }
            g = self
                .0
                .settled
                .wait_timeout(g, deadline - now)
                .map_or_else(|p| p.into_inner().0, |(g, _)| g);
        }
    }

    /// The procedure's journal, while it may still write it (not closed, not held).
    fn writable<'a>(&self, g: &'a mut Option<Journal>) -> Option<&'a mut Journal> {
        let held = self.0.held.load(Ordering::SeqCst);
        g.as_mut().filter(|j| !j.closed && !held)
    }

    /// The record as it stands now: written as `record.json` (unless the record was closed
    /// or held from outside meanwhile).
    pub(crate) fn update(&self, rec: &TestRecord) -> Result<(), ProcedureError> {
        let mut g = self.lock();
        let Some(j) = self.writable(&mut g) else {
            return Ok(());
        };
        j.rec = rec.clone();
        j.rec.write(&j.dir.join(RECORD_FILE))?;
        Ok(())
    }

    /// The final record: `record.json` and `report.html`. The first write that fails is
    /// returned (the other is still tried).
    pub(crate) fn finish(&self, rec: &TestRecord) -> Result<(), ProcedureError> {
        let mut g = self.lock();
        let Some(j) = self.writable(&mut g) else {
            return Ok(());
        };
        j.rec = rec.clone();
        j.closed = true;
        write_record_and_report(&j.dir, &j.rec).map_err(ProcedureError::from)
    }

    /// Stamp run `run`'s session in `dir` ([`stamp_session`]) unless the record was closed or
    /// held from outside meanwhile (which stamps it itself): under the journal's lock, so the
    /// two never interleave.
    pub(crate) fn stamp(
        &self,
        dir: &Path,
        rec: &TestRecord,
        run: &RunSummary,
    ) -> Result<(), ProcedureError> {
        let mut g = self.lock();
        let Some(j) = self.writable(&mut g) else {
            return Ok(());
        };
        stamp_session(dir, rec, run, &j.stamp)
    }

    /// Close the record from outside the procedure (the emergency stop), waiting at most
    /// `wait` for the procedure to let go of it: every run still recording is marked
    /// [`RunEnd::EmergencyStop`] with the rows it has on disk (its session stamped so too), a
    /// last phase `stopped` is ABORTED, `error` is `reason`; then `record.json` and
    /// `report.html` are written. Returns the record's path and outcome (also when the
    /// procedure had already closed it), or why it could not.
    pub fn close_from_outside(
        &self,
        reason: &str,
        wait: Duration,
    ) -> Result<(PathBuf, Outcome), String> {
        let deadline = Instant::now() + wait;
        let mut g = loop {
            match self.0.journal.try_lock() {
                Ok(g) => break g,
                Err(TryLockError::Poisoned(p)) => break p.into_inner(),
                Err(TryLockError::WouldBlock) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(10));
                }
                Err(TryLockError::WouldBlock) => {
                    return Err(format!(
                        "the procedure was writing its record and did not finish within {} ms",
                        wait.as_millis()
                    ))
                }
            }
        };
        let Some(j) = g.as_mut() else {
            return Err("no procedure had started a record".into());
        };
        let path = j.dir.join(RECORD_FILE);
        if j.closed {
            return Ok((path, j.rec.outcome));
        }
        j.closed = true;
        let now = crate::time::utc_now();
        for i in 0..j.rec.runs.len() {
            if j.rec.runs[i].ended != RunEnd::Running {
                continue;
            }
            let session = j.dir.join(&j.rec.runs[i].session);
            let r = &mut j.rec.runs[i];
            r.ended = RunEnd::EmergencyStop;
            r.ended_utc = Some(now.clone());
            r.end_reason = Some(reason.to_string());
            r.samples = rows_on_disk(&session);
            r.warnings
                .push("not solved: the recording ended early".into());
            if let Err(e) = stamp_session(&session, &j.rec, &j.rec.runs[i], &j.stamp) {
                tracing::warn!("{e}");
            }
        }
        let mut phase = Phase::start("stopped".into());
        phase.outcome = Outcome::Aborted;
        phase.end_utc = Some(now);
        j.rec.phases.push(phase);
        j.rec.error = Some(reason.to_string());
        j.rec.finish();
        // Closed: a procedure waiting for the record (`settled`) takes it as it is written.
        self.0.settled.notify_all();
        write_record_and_report(&j.dir, &j.rec).map_err(|e| e.to_string())?;
        Ok((path, j.rec.outcome))
    }
}

/// `record.json`, then `report.html`, both atomically; the first error.
fn write_record_and_report(dir: &Path, rec: &TestRecord) -> Result<(), WriteError> {
    let record = rec.write(&dir.join(RECORD_FILE));
    let report_path = dir.join(REPORT_FILE);
    let report =
        crate::session::write_atomically(&report_path, super::report::render(rec).as_bytes())
            .map_err(|e| WriteError::new(&report_path, e));
    record.and(report)
}

/// Whole rows (newline-terminated lines after the header) in the session's `samples.csv`: what
/// a run that ended early left on disk. 0 when there is no such file.
pub fn rows_on_disk(session_dir: &Path) -> u64 {
    use std::io::Read as _;
    let Ok(mut f) = std::fs::File::open(session_dir.join(SAMPLES_FILE)) else {
        return 0;
    };
    let mut buf = vec![0u8; 1 << 16];
    let mut lines = 0u64;
    loop {
        match f.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => lines += buf[..n].iter().filter(|&&b| b == b'\n').count() as u64,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(_) => break,
        }
    }
    lines.saturating_sub(1)
}

/// What every session of a procedure gets in its `session.toml` beside the run provenance.
#[derive(Debug, Clone, Default)]
pub(crate) struct SessionStamp {
    /// The profile, as the session's `run.profile` names it.
    pub(crate) profile_label: String,
    /// The noise of the DUT file the profile names (`[characterization]`): it replaces any
    /// the session holds.
    pub(crate) characterization: Option<CharacterizationMeta>,
    /// The profile's level reading (`[tilt]`, at base angle 0): used, turned with the run's
    /// base angle, when the run measured no tilt itself.
    pub(crate) tilt: Option<TiltMeta>,
}

/// Add the procedure's provenance (profile, devices, operator, DUT, times, how the run ended)
/// and what it knows of the bench (`stamp`: the DUT's characterization, the profile's tilt)
/// to run `run`'s `session.toml` in `dir`, atomically. A session with no `session.toml` (the
/// run failed before it began one) is left alone, as is one that cannot be re-read (with a
/// warning: the recording matters more than its label); a failed write is an error naming
/// the file.
pub(crate) fn stamp_session(
    dir: &Path,
    rec: &TestRecord,
    run: &RunSummary,
    stamp: &SessionStamp,
) -> Result<(), ProcedureError> {
    let path = dir.join(SESSION_FILE);
    if !path.exists() {
        return Ok(());
    }
    let mut meta = match SessionMeta::read(dir) {
        Ok(m) => m,
        Err(e) => {
            tracing::warn!("cannot add the provenance to {}: {e}", path.display());
            return Ok(());
        }
    };
    let m = meta.run.get_or_insert_with(Default::default);
    m.profile = Some(stamp.profile_label.clone());
    m.devices = Some(rec.devices.clone());
    m.operator = rec.operator.clone();
    m.dut_serial = rec.dut_serial.clone();
    m.started_utc = Some(run.started_utc.clone());
    m.ended_utc = run.ended_utc.clone();
    m.outcome = Some(run.ended.as_str().into());
    if stamp.characterization.is_some() {
        meta.characterization = stamp.characterization.clone();
    }
    if meta.tilt.is_none() {
        meta.tilt = stamp
            .tilt
            .as_ref()
            .map(|t| t.turned_with_base(run.base_angle_deg));
    }
    meta.write(&path)
        .map_err(|e| ProcedureError::from(WriteError::new(&path, e)))
}

/// Write a new file of the record folder with `write` (a calibration, a DUT file) and return
/// the SHA-256 of what is on disk, for the record. A failed write is a recording failure
/// naming the file.
pub(super) fn write_new_hashed(
    path: &Path,
    write: impl FnOnce(&Path) -> Result<(), crate::input::InputError>,
) -> Result<String, ProcedureError> {
    write(path).map_err(|e| ProcedureError::Recording {
        path: path.to_owned(),
        source: std::io::Error::other(e.message),
    })?;
    let written = std::fs::read(path).map_err(|e| ProcedureError::Recording {
        path: path.to_owned(),
        source: e,
    })?;
    Ok(super::record::sha256_hex(&written))
}
