//! Procedures over device files: an [`Acquirer`] that records each
//! planned run through the device layer into a session directory.
//!
//! Each run: command the rate and direction, wait for the rate (stall → `DeviceFault`), dwell
//! `settle_time_s`, wait for the zero pulse (none within 1.5 revolutions → `DeviceFault`),
//! record whole revolutions from it (`duration_s` rounded up, [`RunPlan::revolutions`]),
//! always command stop — also on the operator stop (the [`StopToken`] handed to each run) and on
//! a panic in processing (stopped before the panic propagates), and once more when the acquirer
//! is dropped. While a run records, its turntable's emergency stop (if the adapter has one) is
//! registered with that token, for the second Ctrl-C. A failed run leaves a session marked
//! incomplete with what was recorded and returns `ProcedureError::Device` (with the error
//! kind) or `ProcedureError::Aborted`.

use super::{Acquirer, InclinometerReadings, ProcedureError, RunPlan, RunRecording};
use crate::device::acquire::{acquire_streaming, AcquireConfig, AcquireError, Acquisition};
use crate::device::file::DeviceFile;
use crate::device::inclinometer::measure;
use crate::device::pairing::{PairedSample, SessionRows};
use crate::device::TiltMeasurement;
use crate::device::{
    open_devices, BoxError, DeviceError, Devices, EmergencyStopPath, ErrorKind, GenericError,
    SyncMode, Turntable,
};
use crate::input::InputError;
use crate::session::{
    RlgMeta, RunMeta, SamplingMeta, SessionMeta, SessionWriter, SiteMeta, WriteError,
};
use crate::stop::{EmergencyStopGuard, StopToken};
use std::path::{Path, PathBuf};

/// Records runs on the devices of a device file.
pub struct DeviceAcquirer {
    file: DeviceFile,
    source: String,
    meta: SessionMeta,
    rt: tokio::runtime::Runtime,
    devices: Devices,
    turntable_log: SwitchableLog,
    on_block: Option<BlockObserver>,
}

/// Extra processing of each recorded block, see [`DeviceAcquirer::on_block`].
pub type BlockObserver = Box<dyn FnMut(&[PairedSample]) + Send>;

/// A log sink that writes into the current run's file (or nowhere between runs).
#[derive(Clone, Default)]
struct SwitchableLog(std::sync::Arc<std::sync::Mutex<Option<WatchedFile>>>);

impl SwitchableLog {
    fn set(&self, file: Option<WatchedFile>) {
        *self.0.lock().unwrap_or_else(|p| p.into_inner()) = file;
    }
}

impl std::io::Write for SwitchableLog {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        match self.0.lock().unwrap_or_else(|p| p.into_inner()).as_mut() {
            Some(f) => f.write(buf),
            None => Ok(buf.len()),
        }
    }
    fn flush(&mut self) -> std::io::Result<()> {
        match self.0.lock().unwrap_or_else(|p| p.into_inner()).as_mut() {
            Some(f) => f.flush(),
            None => Ok(()),
        }
    }
}

/// The first write of a run that failed (its samples or one of its logs: a full disk): the
/// file and the OS error. The run stops on it and reports it.
#[derive(Clone, Default)]
struct FirstWriteError(std::sync::Arc<std::sync::Mutex<Option<(PathBuf, std::io::Error)>>>);

impl FirstWriteError {
    /// Note `e` on `path` (kept if it is the first) and give back an error to pass on.
    fn note(&self, path: &Path, e: std::io::Error) -> std::io::Error {
        let copy = std::io::Error::new(e.kind(), e.to_string());
        self.0
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get_or_insert_with(|| (path.to_owned(), e));
        copy
    }

    fn is_set(&self) -> bool {
        self.0.lock().unwrap_or_else(|p| p.into_inner()).is_some()
    }

    fn take(&self) -> Option<(PathBuf, std::io::Error)> {
        self.0.lock().unwrap_or_else(|p| p.into_inner()).take()
    }

    /// Resolves once a write has failed (looks every 20 ms).
    async fn failed(&self) {
        while !self.is_set() {
            tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        }
    }
}

/// A run's log file whose failed writes are noted in the run's [`FirstWriteError`].
struct WatchedFile {
    file: std::fs::File,
    path: PathBuf,
    failures: FirstWriteError,
}

impl WatchedFile {
    /// Create `path` (never overwriting).
    fn create(path: PathBuf, failures: &FirstWriteError) -> Result<Self, WriteError> {
        let file = std::fs::File::options()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(|e| WriteError::new(&path, e))?;
        Ok(WatchedFile {
            file,
            path,
            failures: failures.clone(),
        })
    }
}

impl std::io::Write for WatchedFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.file
            .write(buf)
            .map_err(|e| self.failures.note(&self.path, e))
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.file
            .flush()
            .map_err(|e| self.failures.note(&self.path, e))
    }
}

/// Whatever ends the procedure — success, an error, or a panic in processing that unwinds
/// through the acquirer — the table is commanded to stop once more on the way out (bounded:
/// 2 s; a stopped table ignores it).
impl Drop for DeviceAcquirer {
    fn drop(&mut self) {
        if tokio::runtime::Handle::try_current().is_ok() {
            // Inside another runtime block_on would panic; the acquisition already stopped it.
            return;
        }
        let Devices { turntable, rlg, .. } = &mut self.devices;
        let stopped = self.rt.block_on(async {
            tokio::time::timeout(std::time::Duration::from_secs(2), turntable.stop()).await
        });
        if !matches!(stopped, Ok(Ok(()))) {
            tracing::warn!("could not confirm the turntable stopped on exit: check it before leaving the bench");
        }
        // Leave the RLG adapter as found (an SLCAN dongle closed).
        let closed = self.rt.block_on(async {
            tokio::time::timeout(std::time::Duration::from_secs(1), rlg.close()).await
        });
        if !matches!(closed, Ok(Ok(()))) {
            tracing::debug!("the RLG adapter did not confirm closing");
        }
    }
}

impl std::fmt::Debug for DeviceAcquirer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DeviceAcquirer")
            .field("source", &self.source)
            .finish_non_exhaustive()
    }
}

/// The session metadata a device file implies: its `[instrument]`, or — only when a device
/// is the embedded simulator (`kind = "sim"`) — the simulated bench of its `[sim]` table.
/// Anything else must state the instrument: nothing is guessed from an address (a real
/// controller may well sit behind a gateway on loopback), and `northbench virtual` files state
/// theirs like any other.
pub fn device_session_meta(file: &DeviceFile) -> Result<SessionMeta, String> {
    use crate::device::file::{RlgKind, TurntableKind};
    let counter_width_bits = file
        .rlg
        .frame
        .as_ref()
        .map(|f| f.counter_bits())
        .filter(|&b| b >= 8);
    let (site, rlg) = match &file.instrument {
        Some(i) => (
            SiteMeta { latitude_deg: i.latitude_deg, reference_azimuth_deg: i.reference_azimuth_deg },
            RlgMeta {
                scale_factor_arcsec_per_pulse: i.scale_factor_arcsec_per_pulse,
                sensitive_axis_elevation_deg: i.sensitive_axis_elevation_deg,
                axis_azimuth_offset_deg: None,
                counter_width_bits,
                angle_random_walk_deg_per_sqrt_h: i.angle_random_walk_deg_per_sqrt_h,
            },
        ),
        None if file.rlg.kind == RlgKind::Sim || file.turntable.kind == TurntableKind::Sim => (
            SiteMeta { latitude_deg: file.sim.latitude_deg, reference_azimuth_deg: Some(file.sim.azimuth_deg) },
            RlgMeta {
                scale_factor_arcsec_per_pulse: file.sim.scale_arcsec_per_count,
                sensitive_axis_elevation_deg: file.sim.tilt_deg,
                axis_azimuth_offset_deg: None,
                counter_width_bits,
                angle_random_walk_deg_per_sqrt_h: Some(file.sim.arw_deg_per_sqrt_h).filter(|&n| n > 0.0),
            },
        ),
        None => {
            return Err("needs an [instrument] table (latitude_deg, scale_factor_arcsec_per_pulse, sensitive_axis_elevation_deg) to record sessions: only the embedded simulator (kind = \"sim\") implies one".into())
        }
    };
    Ok(SessionMeta {
        site,
        rlg,
        sampling: SamplingMeta {
            period_s: 1.0 / file.rlg.sample_rate_hz,
        },
        encoder: None,
        run: None,
        tilt: None,
        characterization: None,
    })
}

impl DeviceAcquirer {
    /// Open the adapters of `file` (read from `source`, named in messages) and record on them.
    pub fn new(file: DeviceFile, source: &Path) -> Result<Self, ProcedureError> {
        let devices = open_devices(&file)
            .map_err(|e| ProcedureError::device(e.kind(), format!("{e} [{}]", e.kind())))?;
        Self::with_devices(file, source, devices)
    }

    /// Record on `devices` already opened (adapters of a library user's own, mocks); `file`
    /// still gives the session metadata, the sample rate and the settle timeout.
    pub fn with_devices(
        file: DeviceFile,
        source: &Path,
        mut devices: Devices,
    ) -> Result<Self, ProcedureError> {
        if tokio::runtime::Handle::try_current().is_ok() {
            return Err(ProcedureError::device(
                ErrorKind::Configuration,
                "DeviceAcquirer runs its own runtime: call it from synchronous code",
            ));
        }
        let meta = device_session_meta(&file).map_err(|m| InputError::file(source, m))?;
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| ProcedureError::device(ErrorKind::Other, format!("async runtime: {e}")))?;
        // Every turntable answer the acquisition uses goes into the run's turntable log.
        let turntable_log = SwitchableLog::default();
        let inner = devices.turntable;
        devices.turntable = Box::new(crate::device::replay::RecordingTurntable::new(
            inner,
            Box::new(turntable_log.clone()),
        ));
        Ok(Self {
            file,
            source: source.display().to_string(),
            meta,
            rt,
            devices,
            turntable_log,
            on_block: None,
        })
    }

    /// Run `f` on every block of recorded samples (about one second each), after it is
    /// written to the session: live displays, checks. It runs inside the acquisition; if it
    /// panics, the table is commanded to stop (2 s at most) before the panic propagates.
    pub fn on_block(&mut self, f: impl FnMut(&[PairedSample]) + Send + 'static) {
        self.on_block = Some(Box::new(f));
    }

    /// The simulated bench, when the device file uses `sim` devices (tests, demonstrations).
    pub fn sim_bench(&self) -> Option<&crate::device::sim::SimBench> {
        self.devices.bench.as_ref()
    }

    /// One measurement of the lean by the inclinometer (None on a bench without one), `when`
    /// (`"before"`/`"after"`) the run; a failed one is a device error naming the run.
    fn read_lean(
        &mut self,
        plan: &RunPlan,
        when: &str,
    ) -> Result<Option<TiltMeasurement>, ProcedureError> {
        let (Some(dev), Some(cfg)) = (self.devices.inclinometer.as_mut(), &self.file.inclinometer)
        else {
            return Ok(None);
        };
        self.rt
            .block_on(measure(&mut **dev, cfg))
            .map(Some)
            .map_err(|e| {
                ProcedureError::device(
                    e.kind(),
                    format!(
                        "reading the inclinometer {when} run {}: {e} [{}]",
                        plan.index + 1,
                        e.kind()
                    ),
                )
            })
    }

    /// Before the reading after a run: wait (polling the status every 100 ms) until the table
    /// has come to rest, so its braking is not read as a change of the lean; at most the
    /// ramp-down time at `max_accel_dps2` plus 2 s, then the reading is taken anyway (with a
    /// warning). A simulated bench running as fast as possible has no wall time to wait.
    fn wait_at_rest(&mut self, plan: &RunPlan) {
        use crate::device::file::SimClock;
        if self
            .devices
            .bench
            .as_ref()
            .is_some_and(|b| b.clock == SimClock::AsFastAsPossible)
        {
            return;
        }
        let tol = self.file.turntable.rate_tolerance_dps;
        let limit = std::time::Duration::from_secs_f64(
            plan.rate_dps / self.file.turntable.max_accel_dps2 + 2.0,
        );
        let turntable = &mut self.devices.turntable;
        let at_rest = self.rt.block_on(async {
            let t0 = tokio::time::Instant::now();
            while t0.elapsed() < limit {
                if let Ok(st) = turntable.status().await {
                    if st.rate_dps.abs() <= tol {
                        return true;
                    }
                }
                tokio::time::sleep(std::time::Duration::from_millis(100)).await;
            }
            false
        });
        if !at_rest {
            tracing::warn!(
                "run {}: the table did not report rest within {limit:?} of the stop; the inclinometer is read anyway",
                plan.index + 1
            );
        }
    }

    /// The record of the readings around a run: `after` is None while the run goes on.
    fn readings(
        &self,
        before: &TiltMeasurement,
        after: Option<Result<Option<TiltMeasurement>, ProcedureError>>,
    ) -> InclinometerReadings {
        let (after, after_error) = match after {
            Some(Ok(Some(a))) => (Some(a), None),
            Some(Ok(None)) => (None, Some("no inclinometer".to_string())),
            Some(Err(e)) => (None, Some(e.to_string())),
            None => (None, None),
        };
        InclinometerReadings {
            before: before.into(),
            change_arcsec: after.as_ref().map(|a| a.change_from(before)),
            after: after.as_ref().map(Into::into),
            after_error,
            max_change_arcsec: self
                .file
                .inclinometer
                .as_ref()
                .map_or(f64::INFINITY, |i| i.max_change_arcsec),
        }
    }

    /// The session metadata of a run (`complete` as given).
    fn run_meta(&self, plan: &RunPlan, complete: bool) -> SessionMeta {
        let mut meta = self.meta.clone();
        meta.run = Some(RunMeta {
            source: Some(format!("run (devices {})", self.source)),
            rate_dps: Some(plan.rate_dps),
            direction: Some(plan.direction.as_str().into()),
            seed: None,
            complete: Some(complete),
            software_version: Some(env!("CARGO_PKG_VERSION").into()),
            ..RunMeta::default()
        });
        meta
    }
}

/// Register the turntable's own stop path for the second Ctrl-C; without one, say so loudly:
/// that Ctrl-C will then exit without commanding the table to stop.
fn register_emergency_stop(tt: &dyn Turntable, token: &StopToken) -> Option<EmergencyStopGuard> {
    match tt.emergency_stop() {
        EmergencyStopPath::Available { describe, stop } => {
            tracing::debug!("emergency stop for a second Ctrl-C: {describe}");
            Some(token.register_emergency_stop(describe, stop))
        }
        EmergencyStopPath::Unavailable(why) => {
            tracing::warn!(
                "no emergency stop for this turntable ({why}): a second Ctrl-C exits WITHOUT commanding the table to stop; stop with one Ctrl-C and let the run stop the table, and rely on the controller's watchdog otherwise"
            );
            None
        }
    }
}

/// Adapter-level integrity events (see [`RunRecording::stream_events`]).
fn stream_events(a: &Acquisition) -> Vec<String> {
    let n = a.stats.possible_lost_wraps;
    if n == 0 {
        return Vec::new();
    }
    vec![format!(
        "rlg: {n} gap(s) in the RLG stream longer than half the sequence number's range: whole turns of it may be lost there, so times and counts across them cannot be trusted"
    )]
}

fn notes(a: &Acquisition) -> Vec<String> {
    let s = a.stats;
    let mut n = Vec::new();
    if s.dropped > 0 {
        n.push(format!(
            "{} RLG frames missing (sequence gaps); counts across them kept whole",
            s.dropped
        ));
    }
    if s.duplicates > 0 {
        n.push(format!("{} duplicated RLG frames discarded", s.duplicates));
    }
    if s.out_of_order > 0 {
        n.push(format!(
            "{} late (out-of-order) RLG frames discarded",
            s.out_of_order
        ));
    }
    if s.decode_errors > 0 {
        n.push(format!(
            "{} undecodable frames or lines skipped",
            s.decode_errors
        ));
    }
    n
}

/// Name of the raw CAN frame log (candump `-L` format) in a session directory.
pub const RAW_CAN_LOG: &str = "rlg.candump.log";
/// Name of the turntable log (every answer the acquisition used) in a session directory.
pub const TURNTABLE_LOG: &str = "turntable.log";

impl Acquirer for DeviceAcquirer {
    fn latitude_deg(&self) -> Option<f64> {
        Some(self.meta.site.latitude_deg)
    }

    fn describe(&self) -> String {
        format!(
            "devices {} (turntable {}, RLG {}, sync {})",
            self.source,
            self.file.turntable.kind.as_str(),
            self.file.rlg.kind.as_str(),
            match self.file.rlg.sync {
                SyncMode::Latched => "latched",
                SyncMode::Timestamped => "timestamped (weaker)",
            }
        )
    }

    fn record_run(
        &mut self,
        plan: &RunPlan,
        dir: &Path,
        stop: &StopToken,
    ) -> Result<RunRecording, ProcedureError> {
        // The table's own stop path, for a second Ctrl-C while this run moves it.
        let _emergency_stop = register_emergency_stop(&*self.devices.turntable, stop);
        // Whole revolutions from the zero pulse.
        let mut cfg =
            AcquireConfig::whole_revolutions(plan.rate_dps, plan.direction, plan.duration_s);
        debug_assert_eq!(cfg.revolutions, Some(plan.revolutions()));
        cfg.rate_tolerance_dps = plan.settle_tolerance_dps;
        cfg.settle_timeout_s = self.file.turntable.settle_timeout_s;
        cfg.dwell_s = plan.settle_time_s;
        let (mut meta_recording, mut meta_done) =
            (self.run_meta(plan, false), self.run_meta(plan, true));
        // The lean before the table moves; a bench whose inclinometer cannot be read does not
        // run (its tilt compensation would be a guess).
        let lean_before = self.read_lean(plan, "before")?;
        if let Some(b) = &lean_before {
            let t = self.readings(b, None).session_tilt();
            meta_recording.tilt = Some(t.clone());
            meta_done.tilt = Some(t);
        }
        let Devices { turntable, rlg, .. } = &mut self.devices;
        let on_block = &mut self.on_block;
        // The first failed write (samples or logs) ends the run: it is noted here, the
        // acquisition is aborted (which commands the table to stop) and the file reported.
        let failures = FirstWriteError::default();
        // The raw RLG frames go into the session directory as a candump -L log, as they arrive.
        std::fs::create_dir_all(dir).map_err(|e| WriteError::new(dir, e))?;
        let log = WatchedFile::create(dir.join(RAW_CAN_LOG), &failures)?;
        let (tap, _errors) = crate::device::replay::candump_tap(log, "can0");
        rlg.set_frame_tap(tap);
        let tt_log = WatchedFile::create(dir.join(TURNTABLE_LOG), &failures)?;
        self.turntable_log.set(Some(tt_log));
        // The operator's stop (Ctrl-C / SIGTERM through the token), or a failed write, polled.
        let watch = failures.clone();
        let abort = async move {
            tokio::select! {
                () = stop.requested() => {}
                () = watch.failed() => {}
            }
        };
        // The session is written while the run goes on, flushed every SINK_BLOCK samples
        // (1 s at 1 kHz): a crash keeps everything up to the last block.
        let mut writer = SessionWriter::create(dir, &meta_recording)?;
        let mut rows = SessionRows::default();
        let mut written = 0u64;
        let mut sink_failed = false;
        // The same progress bar / log lines (and live azimuth) as the embedded simulator's.
        let expected =
            (plan.recorded_duration_s() * self.file.rlg.sample_rate_hz).round() as u64 + 1;
        let mut progress = super::RunProgress::new(plan, &meta_recording, expected);
        let samples_path = writer.samples_path();
        let mut sink = |block: &[PairedSample]| -> Result<(), BoxError> {
            let disk = |e: std::io::Error| -> BoxError {
                let e = failures.note(&samples_path, e);
                GenericError::new(ErrorKind::Other, format!("writing the session: {e}")).into()
            };
            let mut write = || -> Result<(), BoxError> {
                for r in rows.convert(block) {
                    writer.push(&r).map_err(disk)?;
                    progress.push(&r);
                }
                writer.flush().map_err(disk)
            };
            if let Err(e) = write() {
                sink_failed = true;
                return Err(e);
            }
            written += block.len() as u64;
            progress.update();
            if let Some(f) = on_block.as_mut() {
                f(block);
            }
            Ok(())
        };
        // A panic in processing (the sink, the live estimate, an observer) unwinds out of the
        // acquisition before it could stop the table: stop it here, then let the panic go on.
        let rt = &self.rt;
        let res = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            rt.block_on(acquire_streaming(
                &mut **turntable,
                &mut **rlg,
                &cfg,
                abort,
                &mut sink,
            ))
        }));
        let res: Result<Acquisition, AcquireError> = match res {
            Ok(r) => r,
            Err(panic) => {
                self.turntable_log.set(None);
                let stopped = rt.block_on(async {
                    tokio::time::timeout(std::time::Duration::from_secs(2), turntable.stop()).await
                });
                match stopped {
                    Ok(Ok(())) => tracing::error!(
                        "run {}: panic in processing; the table was commanded to stop",
                        plan.index + 1
                    ),
                    _ => tracing::error!(
                        "run {}: panic in processing and the table could NOT be commanded to stop: check it before leaving the bench",
                        plan.index + 1
                    ),
                }
                std::panic::resume_unwind(panic);
            }
        };
        self.turntable_log.set(None);
        progress.finish();
        let io = |e: std::io::Error| ProcedureError::Recording {
            path: samples_path.clone(),
            source: e,
        };
        // The first failed write, if any, is what ended the run (the acquisition was aborted
        // on it and commanded the table to stop).
        let write_failed = |failures: &FirstWriteError, kept: u64, stop_error: Option<String>| {
            let (path, source) = failures.take()?;
            match stop_error {
                None => tracing::error!(
                    "run {}: writing {} failed: {source}; the table was commanded to stop; {kept} samples kept in {} (marked incomplete)",
                    plan.index + 1,
                    path.display(),
                    dir.display()
                ),
                Some(s) => tracing::error!(
                    "run {}: writing {} failed: {source}; the table could NOT be commanded to stop ({s}): check it before leaving the bench",
                    plan.index + 1,
                    path.display()
                ),
            }
            Some(ProcedureError::Recording { path, source })
        };
        match res {
            Ok(a) => {
                // The sink had every block; anything left over is written too.
                for r in rows.convert(&a.samples) {
                    writer.push(&r).map_err(io)?;
                    written += 1;
                }
                // The lean after the table stopped: the session gets the mean of the two, and
                // a change beyond the limit (or no reading) is an integrity event of the run.
                let inclinometer = match &lean_before {
                    None => None,
                    Some(b) => {
                        self.wait_at_rest(plan);
                        let after = self.read_lean(plan, "after");
                        let r = self.readings(b, Some(after));
                        meta_done.tilt = Some(r.session_tilt());
                        Some(r)
                    }
                };
                writer.finish(Some(&meta_done))?;
                if let Some(e) = write_failed(&failures, written, None) {
                    return Err(e);
                }
                Ok(RunRecording {
                    samples: written,
                    sync_mode: match a.sync {
                        SyncMode::Latched => "latched".into(),
                        SyncMode::Timestamped => "timestamped".into(),
                    },
                    integrity_notes: notes(&a),
                    stream_events: stream_events(&a)
                        .into_iter()
                        .chain(inclinometer.as_ref().and_then(|r| r.event()))
                        .collect(),
                    inclinometer,
                })
            }
            Err(e) => {
                // Keep what came after the last block handed to the sink, too (unless writing
                // is what failed: the refused block may be half written).
                debug_assert_eq!(e.handed, written);
                let mut kept = written;
                if !sink_failed && !failures.is_set() {
                    for r in rows.convert(&e.partial) {
                        if writer.push(&r).is_err() {
                            break;
                        }
                        kept += 1;
                    }
                }
                if let Err(w) = writer.finish(Some(&meta_recording)) {
                    failures.note(&w.path, w.source);
                }
                let stop_error = e.stop_error.as_ref().map(|s| s.to_string());
                if let Some(w) = write_failed(&failures, kept, stop_error) {
                    return Err(w);
                }
                if stop.is_requested() {
                    return Err(ProcedureError::Aborted(format!(
                        "stopped by the operator during run {}; the table was commanded to stop{}; its {kept} samples are kept in {} (marked incomplete)",
                        plan.index + 1,
                        e.stop_error.as_ref().map(|s| format!(" (stop failed: {s})")).unwrap_or_default(),
                        dir.display()
                    )));
                }
                Err(ProcedureError::device(
                    e.kind(),
                    format!(
                        "{e} [{}]; {kept} samples kept in {} (marked incomplete)",
                        e.kind(),
                        dir.display()
                    ),
                ))
            }
        }
    }
}

/// The acquirer for `--devices FILE`: load the file (errors with file, line and key) and
/// open its adapters.
pub fn acquirer_for_device_file(path: &Path) -> Result<Box<dyn Acquirer>, ProcedureError> {
    let file = DeviceFile::load(path)?;
    Ok(Box::new(DeviceAcquirer::new(file, path)?))
}
