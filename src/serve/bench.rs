//! The bench the panel drives: one run at a time, each a procedure on a thread of its own
//! (never on the server's tasks, so no client, slow or gone, can stall the acquisition). A run
//! started here is the `run` command's procedure: the same profile copy, record folder,
//! devices, stop rules and results-database indexing.
//!
//! The procedure reports to its [`PanelRun`] through the [`Console`] link (progress about once
//! per second of data, prompts it waits on); the panel reads the rest (runs, phases, the
//! outcome) from the record journal the procedure writes at every step.

use super::files::{resolve_in, Refusal};
use crate::procedure::emergency::{emergency_stop, TableStop};
use crate::procedure::journal::RECORD_WAIT;
use crate::procedure::profile::Profile;
use crate::procedure::record::{Outcome, TestRecord};
use crate::procedure::{
    acquirer_for_device_file, run_procedure, Acquirer, Console, ConsoleLink, RecordJournal,
    RunContext, RunLive, SimAcquirer,
};
use crate::stop::StopToken;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// Where the bench's files are.
#[derive(Debug, Clone)]
pub struct BenchConfig {
    /// The profiles a run may name (by file name).
    pub profiles_dir: PathBuf,
    /// The device file a run uses unless it names another in the same folder; `None`: the
    /// embedded simulator.
    pub devices: Option<PathBuf>,
    /// Where record folders are written (`<profile>-<UTC time>` in it).
    pub records_dir: PathBuf,
    /// The results database (`--db`), as `run` takes it.
    pub db: Option<String>,
}

impl BenchConfig {
    /// The folder device files are named from: that of `--devices`; none on a bench that runs
    /// the embedded simulator (a request cannot switch it to hardware).
    pub fn devices_dir(&self) -> Option<PathBuf> {
        self.devices.as_ref().map(|f| {
            f.parent()
                .filter(|p| !p.as_os_str().is_empty())
                .map_or_else(|| PathBuf::from("."), PathBuf::from)
        })
    }
}

/// What `POST /api/runs` takes.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartRequest {
    /// A file name in the profiles folder.
    pub profile: String,
    pub dut_serial: Option<String>,
    pub operator: Option<String>,
    /// A device file name in the devices folder; default the bench's (`--devices`).
    pub devices: Option<String>,
}

/// The bench: its runs, the one active, and a change counter clients wait on.
pub struct Bench {
    cfg: BenchConfig,
    /// The first run's id: the server's start time in Unix seconds, so that ids (and the
    /// addresses built on them) are not reused by a restarted server.
    first_id: u64,
    runs: Mutex<BTreeMap<u64, Arc<PanelRun>>>,
    changes: tokio::sync::watch::Sender<u64>,
}

impl Bench {
    /// A bench with no run yet.
    pub fn new(cfg: BenchConfig) -> Arc<Self> {
        let first_id = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(1, |d| d.as_secs());
        Arc::new(Bench {
            cfg,
            first_id,
            runs: Mutex::new(BTreeMap::new()),
            changes: tokio::sync::watch::channel(0).0,
        })
    }

    /// Where its files are.
    pub fn config(&self) -> &BenchConfig {
        &self.cfg
    }

    fn runs(&self) -> MutexGuard<'_, BTreeMap<u64, Arc<PanelRun>>> {
        self.runs.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A receiver that sees every change of any run.
    pub fn subscribe(&self) -> tokio::sync::watch::Receiver<u64> {
        self.changes.subscribe()
    }

    /// Run `id`, if this bench started it.
    pub fn run(&self, id: u64) -> Option<Arc<PanelRun>> {
        self.runs().get(&id).cloned()
    }

    /// Every run this bench started, oldest first.
    pub fn all_runs(&self) -> Vec<Arc<PanelRun>> {
        self.runs().values().cloned().collect()
    }

    /// The run whose procedure still holds the devices, if any.
    pub fn active(&self) -> Option<Arc<PanelRun>> {
        active_in(&self.runs()).cloned()
    }

    /// Start a procedure: the profile (and device file) by name, read before anything moves.
    /// Refused while another run's procedure has not ended (409).
    pub fn start(&self, req: StartRequest) -> Result<Arc<PanelRun>, Refusal> {
        let profile_path = resolve_in(&self.cfg.profiles_dir, &req.profile, "profile")?;
        let profile =
            Profile::read(&profile_path).map_err(|e| Refusal::BadRequest(e.to_string()))?;
        let devices = match &req.devices {
            Some(name) => {
                let dir = self.cfg.devices_dir().ok_or_else(|| {
                    Refusal::BadRequest(format!(
                        "devices {name:?}: this bench runs the embedded simulator; a device file is chosen with serve --devices FILE (then any file in its folder)"
                    ))
                })?;
                Some(resolve_in(&dir, name, "device file")?)
            }
            None => self.cfg.devices.clone(),
        };
        let text = |s: &Option<String>, what: &str| -> Result<Option<String>, Refusal> {
            match s.as_deref().map(str::trim) {
                None | Some("") => Ok(None),
                Some(v) if v.chars().count() > 200 || v.chars().any(is_hidden_control) => {
                    Err(Refusal::BadRequest(format!(
                        "{what}: at most 200 characters, no control or text-direction characters"
                    )))
                }
                Some(v) => Ok(Some(v.to_string())),
            }
        };
        let dut_serial = text(&req.dut_serial, "dut_serial")?;
        let operator = text(&req.operator, "operator")?;
        let mut runs = self.runs();
        if let Some(active) = active_in(&runs) {
            return Err(Refusal::Conflict(format!(
                "run {} ({}) is {}: one bench, one run",
                active.id,
                active.profile_file,
                if active.status_word() == "finished" {
                    "closed but its procedure has not yet let go of the devices"
                } else {
                    "still going"
                }
            )));
        }
        let id = runs.keys().next_back().map_or(self.first_id, |k| k + 1);
        let stem = req.profile.trim_end_matches(".toml");
        let out = unused_folder(
            &self.cfg.records_dir,
            &format!("{stem}-{}", crate::time::utc_stamp()),
        );
        let run = Arc::new(PanelRun {
            id,
            profile_file: req.profile.clone(),
            runs_total: profile.base_angles_deg().len() * profile.runs.count,
            profile,
            profile_path,
            devices,
            dut_serial,
            operator,
            out,
            stop: StopToken::new(),
            journal: RecordJournal::new(),
            started: Instant::now(),
            state: Mutex::new(LiveState::default()),
            answered: Condvar::new(),
            ended: AtomicBool::new(false),
            changes: self.changes.clone(),
        });
        runs.insert(id, run.clone());
        drop(runs);
        let (thread_run, db) = (run.clone(), self.cfg.db.clone());
        let spawned = std::thread::Builder::new()
            .name(format!("procedure-{id}"))
            .spawn(move || thread_run.execute(db.as_deref()));
        if let Err(e) = spawned {
            run.end(
                Outcome::Error,
                Some(format!("cannot start the procedure's thread: {e}")),
                None,
            );
            run.ended.store(true, Ordering::SeqCst);
        }
        run.changed();
        Ok(run)
    }

    /// Ask every run still going to stop gracefully (the server is going down, or panicked).
    pub fn stop_all(&self, why: &str) {
        // One bench, one run: `start` refuses another while one is active.
        if let Some(r) = self.active() {
            tracing::warn!("run {}: stopping: {why}", r.id);
            r.abort();
        }
    }

    /// Wait until no procedure holds the devices, at most `limit`; whether none does.
    pub fn wait_idle(&self, limit: Duration) -> bool {
        let deadline = Instant::now() + limit;
        while self.active().is_some() {
            if Instant::now() > deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        true
    }
}

/// A control character, or one that reorders or hides text (bidi overrides and isolates,
/// zero-width marks): a record's names must read as they are.
fn is_hidden_control(c: char) -> bool {
    c.is_control()
        || matches!(c, '\u{200B}'..='\u{200F}' | '\u{202A}'..='\u{202E}' | '\u{2066}'..='\u{2069}' | '\u{FEFF}')
}

/// `root/name`, or `root/name-2`, `-3`… when that exists (two starts in one second).
fn unused_folder(root: &std::path::Path, name: &str) -> PathBuf {
    let mut out = root.join(name);
    let mut n = 2;
    while out.exists() {
        out = root.join(format!("{name}-{n}"));
        n += 1;
    }
    out
}

/// The run among `runs` whose procedure still holds the devices (one at most).
fn active_in(runs: &BTreeMap<u64, Arc<PanelRun>>) -> Option<&Arc<PanelRun>> {
    runs.values().find(|r| !r.procedure_ended())
}

/// How a run ended, as the panel shows it.
#[derive(Debug, Clone)]
pub(super) struct RunEnded {
    /// The outcome when no record says it (the procedure failed before its record existed).
    pub(super) outcome: Outcome,
    pub(super) error: Option<String>,
    /// Its id in the results database, once indexed.
    pub(super) record_id: Option<i64>,
    /// Why the record is not in the results database (the folder is complete).
    pub(super) not_indexed: Option<String>,
    pub(super) at: Instant,
}

/// What the procedure told the panel (the rest is in the journal).
#[derive(Debug, Default)]
pub(super) struct LiveState {
    pub(super) live: Option<RunLive>,
    /// The run the series is of, and its live estimates: (fraction of the run recorded,
    /// azimuth deg, σ arcsec).
    pub(super) series_run: usize,
    pub(super) series: Vec<[f64; 3]>,
    /// The first progress report of the run recording now: (when, samples then), for the
    /// recording rate the ETA is worked out from.
    pub(super) rate_origin: Option<(Instant, u64)>,
    /// The prompt waiting for the operator: (id, text).
    pub(super) prompt: Option<(u64, String)>,
    next_prompt: u64,
    answered_prompt: u64,
    pub(super) ended: Option<RunEnded>,
    pub(super) emergency: Option<Vec<TableStop>>,
}

/// The most live estimates kept per run (thinned by half when reached).
const MAX_SERIES: usize = 400;

/// One procedure started from the panel.
pub struct PanelRun {
    pub id: u64,
    /// The profile's file name in the profiles folder.
    pub profile_file: String,
    pub(super) profile: Profile,
    profile_path: PathBuf,
    devices: Option<PathBuf>,
    pub(super) dut_serial: Option<String>,
    pub(super) operator: Option<String>,
    /// The record folder.
    pub out: PathBuf,
    stop: StopToken,
    journal: RecordJournal,
    pub(super) started: Instant,
    pub(super) runs_total: usize,
    state: Mutex<LiveState>,
    answered: Condvar,
    /// The procedure's thread has returned (the devices are free).
    ended: AtomicBool,
    changes: tokio::sync::watch::Sender<u64>,
}

impl PanelRun {
    pub(super) fn state(&self) -> MutexGuard<'_, LiveState> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn changed(&self) {
        self.changes.send_modify(|v| *v = v.wrapping_add(1));
    }

    /// The procedure's thread has returned.
    pub fn procedure_ended(&self) -> bool {
        self.ended.load(Ordering::SeqCst)
    }

    /// The record as the journal holds it (none before the procedure started one).
    pub(super) fn record(&self) -> Option<TestRecord> {
        self.journal.snapshot().map(|(_, r)| r)
    }

    /// `running`, `waiting_for_operator` or `finished`.
    pub fn status_word(&self) -> &'static str {
        let g = self.state();
        if g.ended.is_some() {
            "finished"
        } else if g.prompt.is_some() {
            "waiting_for_operator"
        } else {
            "running"
        }
    }

    /// The procedure, on its own thread: the `run` command's steps, then the indexing.
    fn execute(self: Arc<Self>, db: Option<&str>) {
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| self.procedure()));
        let (outcome, error) = match result {
            Ok(Ok(rec)) => (rec.outcome, rec.error.clone()),
            Ok(Err(e)) => (Outcome::Error, Some(e)),
            Err(panic) => {
                let what = panic
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "a panic".into());
                let reason = format!("the procedure panicked ({what}); the acquisition's own guard commanded the table to stop");
                // What was recorded is kept: the record is closed with what is on disk.
                if let Err(e) = self.journal.close_from_outside(&reason, RECORD_WAIT) {
                    tracing::error!("run {}: record not closed after a panic: {e}", self.id);
                }
                (Outcome::Error, Some(reason))
            }
        };
        let indexed = if self
            .out
            .join(crate::procedure::record::RECORD_FILE)
            .is_file()
        {
            Some(crate::results::index_finished_record(db, &self.out))
        } else {
            None
        };
        match (&outcome, &error) {
            (Outcome::Error, Some(e)) => tracing::error!("run {}: ERROR: {e}", self.id),
            (o, Some(e)) => tracing::warn!("run {}: {o}: {e}", self.id),
            (o, None) => tracing::info!("run {}: {o}", self.id),
        }
        self.end(
            outcome,
            error,
            indexed.as_ref().and_then(|r| r.as_ref().ok().copied()),
        );
        if let Some(Err(why)) = indexed {
            if let Some(e) = self.state().ended.as_mut() {
                e.not_indexed = Some(why);
            }
        }
        self.ended.store(true, Ordering::SeqCst);
        self.changed();
    }

    fn procedure(self: &Arc<Self>) -> Result<TestRecord, String> {
        let mut acquirer: Box<dyn Acquirer> = match &self.devices {
            None => Box::new(SimAcquirer {
                world: SimAcquirer::default_world(),
            }),
            Some(path) => acquirer_for_device_file(path).map_err(|e| e.to_string())?,
        };
        let ctx = RunContext {
            profile_path: std::fs::canonicalize(&self.profile_path)
                .unwrap_or(self.profile_path.clone()),
            dut_serial: self.dut_serial.clone(),
            operator: self.operator.clone(),
            station: None,
            non_interactive: false,
            stop: self.stop.clone(),
            journal: self.journal.clone(),
            console: ConsoleLink::to(self.clone()),
        };
        run_procedure(&self.profile, acquirer.as_mut(), &ctx, &self.out).map_err(|e| e.to_string())
    }

    /// Note how the run ended (the first note stays: an emergency stop's, then the thread's
    /// indexing adds the record id).
    fn end(&self, outcome: Outcome, error: Option<String>, record_id: Option<i64>) {
        let mut g = self.state();
        g.prompt = None;
        match &mut g.ended {
            Some(e) => e.record_id = e.record_id.or(record_id),
            None => {
                g.ended = Some(RunEnded {
                    outcome,
                    error,
                    record_id,
                    not_indexed: None,
                    at: Instant::now(),
                })
            }
        }
    }

    /// The graceful stop (the first Ctrl-C): keep what was recorded, stop the table, write the
    /// record ABORTED. A second press is not an escalation: that is [`Self::emergency_stop`].
    pub fn abort(&self) {
        if self.stop.requests() == 0 {
            self.stop.request();
        }
        self.answered.notify_all();
        self.changed();
    }

    /// The emergency stop (the second Ctrl-C's path): every registered table stopped through
    /// its own path within [`EMERGENCY_STOP_BUDGET`], then the record closed from here
    /// (ABORTED, the run in progress marked so). Blocks up to ~2.5 s. The procedure's thread
    /// ends when it notices; until then the bench refuses a new run.
    pub fn emergency_stop(&self, by: &str) -> Vec<TableStop> {
        tracing::warn!("run {}: EMERGENCY STOP ({by})", self.id);
        // A procedure waiting at a prompt wakes to the stop at once, not after the tables.
        let report = emergency_stop(&self.stop, &self.journal, by, || self.answered.notify_all());
        for s in &report.tables {
            match &s.error {
                None => tracing::warn!("run {}: emergency stop: {}: commanded to stop", self.id, s.table),
                Some(e) => tracing::error!(
                    "run {}: emergency stop: {}: STOP FAILED ({e}); check the table before leaving the bench",
                    self.id,
                    s.table
                ),
            }
        }
        if report.tables.is_empty() {
            tracing::warn!(
                "run {}: emergency stop: no table had an emergency stop registered (none moving, or the acquisition had already let go of it: see the record)",
                self.id
            );
        }
        {
            let mut g = self.state();
            g.emergency = Some(report.tables.clone());
        }
        match report.record {
            Ok((_, outcome)) => self.end(outcome, Some(report.reason), None),
            // No record yet (the devices were still opening): the thread ends the run.
            Err(e) => tracing::warn!("run {}: emergency stop: record not closed: {e}", self.id),
        }
        self.changed();
        report.tables
    }

    /// Answer the prompt waiting (`prompt_id`, when given, must be the one shown).
    pub fn answer(&self, prompt_id: Option<u64>) -> Result<(), Refusal> {
        let mut g = self.state();
        let Some((id, _)) = &g.prompt else {
            return Err(Refusal::Conflict(format!(
                "run {}: no prompt is waiting for an answer",
                self.id
            )));
        };
        let id = *id;
        if prompt_id.is_some_and(|p| p != id) {
            return Err(Refusal::Conflict(format!(
                "run {}: prompt {} is no longer waiting (prompt {id} is)",
                self.id,
                prompt_id.unwrap_or_default()
            )));
        }
        g.answered_prompt = id;
        g.prompt = None;
        drop(g);
        self.answered.notify_all();
        Ok(())
    }
}

impl Console for PanelRun {
    fn progress(&self, live: &RunLive) {
        {
            let mut g = self.state();
            if g.series_run != live.run_index || g.live.is_none() {
                g.series.clear();
                g.series_run = live.run_index;
                g.rate_origin = Some((Instant::now(), live.samples));
            }
            if let Some((az, sigma)) = live.estimate {
                let fraction = live.samples as f64 / live.expected_samples.max(1) as f64;
                g.series.push([fraction, az, sigma]);
                if g.series.len() >= MAX_SERIES {
                    let thinned = g.series.iter().step_by(2).copied().collect();
                    g.series = thinned;
                }
            }
            g.live = Some(live.clone());
        }
        self.changed();
    }

    fn ask(&self, prompt: &str, stop: &StopToken) -> Result<(), String> {
        let mut g = self.state();
        g.next_prompt += 1;
        let id = g.next_prompt;
        g.prompt = Some((id, prompt.to_string()));
        drop(g);
        self.changed();
        let mut g = self.state();
        let answer = loop {
            if g.answered_prompt >= id {
                break Ok(());
            }
            if stop.is_requested() {
                break Err(format!(
                    "stopped by the operator at the prompt \"{prompt}\""
                ));
            }
            g = self
                .answered
                .wait_timeout(g, Duration::from_millis(50))
                .map_or_else(|p| p.into_inner().0, |(g, _)| g);
        };
        g.prompt = None;
        drop(g);
        self.changed();
        answer
    }
}
