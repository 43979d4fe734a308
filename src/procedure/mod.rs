//! Procedures: what a technician runs. A profile says which runs to record and which limits
//! to hold; an [`Acquirer`] records each run into a session directory; the runs are solved,
//! the measurements judged against the limits, and a JSON test record plus a self-contained
//! HTML report are written next to the sessions.

mod device_acquirer;
pub mod integrity;
pub mod profile;
pub mod record;
pub mod report;

pub use device_acquirer::{
    acquirer_for_device_file, device_session_meta, BlockObserver, DeviceAcquirer, RAW_CAN_LOG,
    TURNTABLE_LOG,
};

use crate::calibration::calibrate;
use crate::error::InputError;
use crate::model::wrap_deg_pm180;
use crate::session::{SessionMeta, SessionWriter};
use crate::simulate::{Direction, Scenario, Simulator};
use crate::solve::{solve, SessionInput, Solution, SolveOptions};
use crate::stop::StopToken;
use profile::{Limit, ProcedureKind, Profile};
use record::{Measurement, Outcome, Phase, RunSummary, TestRecord};
use std::io::BufRead;
use std::path::{Path, PathBuf};

/// One run to record.
#[derive(Debug, Clone, PartialEq)]
pub struct RunPlan {
    /// 0-based over the whole procedure.
    pub index: usize,
    pub position_index: usize,
    /// Base angle of this position, degrees.
    pub base_angle_deg: f64,
    pub direction: Direction,
    pub rate_dps: f64,
    pub duration_s: f64,
    pub settle_tolerance_dps: f64,
    pub settle_time_s: f64,
    /// The encoder calibration the solves will apply (for live estimates).
    pub calibration: Option<crate::model::EncoderError>,
}

impl RunPlan {
    /// Whole revolutions a run records, starting at the zero pulse: `duration_s` rounded up to
    /// whole revolutions, `ceil(duration_s · rate_dps / 360)` (≥ 1 for a validated profile).
    pub fn revolutions(&self) -> u64 {
        crate::device::acquire::revolutions_for(self.duration_s, self.rate_dps)
    }

    /// The nominal recorded time, `revolutions × 360 / rate_dps`, s.
    pub fn recorded_duration_s(&self) -> f64 {
        self.revolutions() as f64 * 360.0 / self.rate_dps
    }
}

/// What recording a run produced.
#[derive(Debug, Clone, Default)]
pub struct RunRecording {
    pub samples: u64,
    /// `"latched"` or `"timestamped"` (the weaker mode).
    pub sync_mode: String,
    /// Integrity events (gaps, duplicates, wraps), each with where it happened.
    pub integrity_notes: Vec<String>,
}

/// Why a procedure could not finish. Device problems map to exit code 3.
#[derive(Debug, thiserror::Error)]
pub enum ProcedureError {
    #[error(transparent)]
    Input(#[from] InputError),
    #[error("device: {0}")]
    Device(String),
    #[error("aborted: {0}")]
    Aborted(String),
    #[error("data integrity: {0}")]
    Integrity(String),
    #[error("{0}")]
    Solve(#[from] crate::solve::SolveError),
}

/// Records runs: the embedded simulator, or real devices.
pub trait Acquirer {
    /// A one-line description for the record.
    fn describe(&self) -> String;
    /// Record one run into the session directory `dir` (created; never overwritten).
    /// `stop` is the operator's stop: once requested, end the run as soon as is safe (table
    /// commanded to stop, what was recorded kept) and return [`ProcedureError::Aborted`].
    fn record_run(
        &mut self,
        plan: &RunPlan,
        dir: &Path,
        stop: &StopToken,
    ) -> Result<RunRecording, ProcedureError>;
    /// The latitude the bench is at, when it knows (a simulator does): checked against the
    /// profile.
    fn latitude_deg(&self) -> Option<f64> {
        None
    }
}

/// The embedded simulator as an acquirer: runs as fast as the machine goes.
pub struct SimAcquirer {
    /// The simulated world (true azimuth at base angle 0, noise, encoder error).
    pub world: Scenario,
}

impl SimAcquirer {
    /// The default simulated bench, the same as `devices/sim.toml`: the paper's site and its
    /// turntable (encoder error of eq. 12, `calibrations/paper-eq12.toml`), an RLG with ARW
    /// 0.0003°/√h (what the paper's 19″ σ implies), stated in each session as a gyro's
    /// datasheet value would be.
    pub fn default_world() -> Scenario {
        let mut s = Scenario::default();
        s.rlg.angle_random_walk_deg_per_sqrt_h = 0.0003;
        s.rlg.declare_arw_in_session = true;
        s.encoder.error = crate::model::EncoderError::paper_eq12();
        s
    }
}

impl Acquirer for SimAcquirer {
    fn latitude_deg(&self) -> Option<f64> {
        Some(self.world.site.latitude_deg)
    }

    fn describe(&self) -> String {
        format!(
            "embedded simulator (true azimuth {}° at base 0°, latitude {}°, ARW {}°/√h)",
            self.world.site.azimuth_deg,
            self.world.site.latitude_deg,
            self.world.rlg.angle_random_walk_deg_per_sqrt_h
        )
    }

    fn record_run(
        &mut self,
        plan: &RunPlan,
        dir: &Path,
        stop: &StopToken,
    ) -> Result<RunRecording, ProcedureError> {
        let mut sc = self.world.clone();
        sc.site.azimuth_deg = self.world.site.azimuth_deg + plan.base_angle_deg;
        sc.turntable.direction = plan.direction;
        sc.turntable.rate_dps = plan.rate_dps;
        sc.turntable.settle_s = plan.settle_time_s;
        // Whole revolutions from the zero pulse (Simulator::new_at_zero_pulse).
        sc.sampling.duration_s = plan.recorded_duration_s();
        sc.sampling.seed = self.world.sampling.seed.wrapping_add(plan.index as u64);
        sc.validate(Path::new("the simulated bench"))?;
        let mut meta = sc.session_meta();
        if let Some(run) = meta.run.as_mut() {
            run.complete = Some(false);
            run.source = Some("run (embedded simulator)".into());
        }
        let sim = Simulator::new_at_zero_pulse(&sc).ok_or_else(|| {
            ProcedureError::Device(format!(
                "run {}: no zero pulse within 1.5 revolutions at {} °/s",
                plan.index + 1,
                plan.rate_dps
            ))
        })?;
        let mut w = SessionWriter::create(dir, &meta)?;
        let io = |e: std::io::Error| ProcedureError::Device(format!("{}: {e}", dir.display()));
        let mut n = 0u64;
        // Flush once per simulated second, as a live recording does.
        let flush_every = (1.0 / sc.sampling.period_s).max(1.0) as u64;
        let total = sc.sample_count() as u64;
        let mut progress = RunProgress::new(plan, &meta, total);
        let mut stopped = false;
        for s in sim {
            let sample = s.sample();
            w.push(&sample).map_err(io)?;
            progress.push(&sample);
            n += 1;
            if n % flush_every == 0 {
                w.flush().map_err(io)?;
                progress.update();
                if stop.is_requested() {
                    stopped = true;
                    break;
                }
            }
        }
        progress.finish();
        if let Some(run) = meta.run.as_mut() {
            run.complete = Some(!stopped);
        }
        w.finish(Some(&meta)).map_err(io)?;
        if stopped {
            return Err(ProcedureError::Aborted(format!(
                "stopped by the operator after {:.1} s of run {}; its {n} samples are kept in {} (marked incomplete)",
                n as f64 * sc.sampling.period_s,
                plan.index + 1,
                dir.display()
            )));
        }
        Ok(RunRecording {
            samples: n,
            sync_mode: "latched".into(),
            integrity_notes: Vec::new(),
        })
    }
}

/// Replays a finished procedure's recorded sessions (copied into the new record, bit for
/// bit), so re-processing gives the same numbers as the live run.
pub struct ReplayAcquirer {
    /// The original procedure directory (holding `run-01/`, `run-02/`, …).
    pub source: PathBuf,
}

impl Acquirer for ReplayAcquirer {
    fn describe(&self) -> String {
        format!("replay of {}", self.source.display())
    }

    fn record_run(
        &mut self,
        plan: &RunPlan,
        dir: &Path,
        _stop: &StopToken,
    ) -> Result<RunRecording, ProcedureError> {
        let src = self.source.join(format!("run-{:02}", plan.index + 1));
        if !src.is_dir() {
            return Err(InputError::file(
                &src,
                "missing: the recording has fewer runs than its profile asks for",
            )
            .into());
        }
        std::fs::create_dir_all(dir)
            .map_err(|e| InputError::file(dir, format!("cannot create: {e}")))?;
        for f in [crate::session::SESSION_FILE, crate::session::SAMPLES_FILE] {
            std::fs::copy(src.join(f), dir.join(f))
                .map_err(|e| InputError::file(src.join(f), format!("cannot copy: {e}")))?;
        }
        let n = crate::session::Session::open(dir)?.samples()?.count() as u64;
        Ok(RunRecording {
            samples: n,
            sync_mode: "replayed".into(),
            integrity_notes: Vec::new(),
        })
    }
}

/// How a run's recording is reported, the same on every acquirer: on a terminal a progress
/// bar with the phase, the ETA and the live azimuth estimate ± σ (formal, arcsec) converging
/// as data arrives; otherwise a plain log line at every tenth of the run, with the estimate.
pub struct RunProgress {
    bar: indicatif::ProgressBar,
    live: crate::solve::LiveEstimate,
    run: usize,
    total: u64,
    n: u64,
    next_log: u64,
}

impl RunProgress {
    /// For run `plan` of `total_samples` samples described by `meta` (the session's metadata,
    /// which the live estimate uses like the final solve).
    pub fn new(plan: &RunPlan, meta: &SessionMeta, total_samples: u64) -> Self {
        let total = total_samples.max(1);
        RunProgress {
            bar: progress_bar(
                total,
                &format!("run {} ({})", plan.index + 1, plan.direction.as_str()),
            ),
            live: crate::solve::LiveEstimate::new(meta, plan.calibration.clone()),
            run: plan.index + 1,
            total,
            n: 0,
            next_log: (total / 10).max(1),
        }
    }

    /// One recorded sample (as written to the session).
    pub fn push(&mut self, s: &crate::session::Sample) {
        self.live.push(s);
        self.n += 1;
    }

    /// Samples pushed so far.
    pub fn samples(&self) -> u64 {
        self.n
    }

    /// Show where the run stands (call every block, e.g. once per second of data).
    pub fn update(&mut self) {
        self.bar.set_position(self.n.min(self.total));
        let estimate = self.live.estimate();
        if let Some((az, sigma)) = estimate {
            self.bar
                .set_message(format!("run {} azimuth {az:.4}° ± {sigma:.0}″", self.run));
        }
        if self.bar.is_hidden() && self.n >= self.next_log {
            while self.next_log <= self.n {
                self.next_log += (self.total / 10).max(1);
            }
            tracing::info!(
                "run {}: {:.0} % recorded{}",
                self.run,
                (100.0 * self.n as f64 / self.total as f64).min(100.0),
                estimate
                    .map(|(a, s)| format!(", azimuth so far {a:.4}° ± {s:.0}″"))
                    .unwrap_or_default()
            );
        }
    }

    /// The estimate so far: azimuth (deg) and formal σ (arcsec).
    pub fn estimate(&self) -> Option<(f64, f64)> {
        self.live.estimate()
    }

    /// Clear the bar.
    pub fn finish(self) {
        self.bar.finish_and_clear();
    }
}

/// A progress bar on a terminal; nothing (plain log lines only) otherwise.
pub fn progress_bar(total: u64, phase: &str) -> indicatif::ProgressBar {
    use std::io::IsTerminal;
    if !std::io::stderr().is_terminal() {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(total);
    if let Ok(style) =
        indicatif::ProgressStyle::with_template("{msg:24} [{bar:40}] {percent:>3}% ETA {eta}")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_message(phase.to_string());
    bar
}

/// Who and what, for the record.
#[derive(Debug, Clone, Default)]
pub struct RunContext {
    pub profile_path: PathBuf,
    pub dut_serial: Option<String>,
    pub operator: Option<String>,
    pub station: Option<String>,
    pub non_interactive: bool,
    /// The operator's stop (the CLI's Ctrl-C handler owns it), checked between runs and
    /// handed to each [`Acquirer::record_run`].
    pub stop: StopToken,
}

/// Judge a value against a limit.
pub fn judge(value: f64, limit: &Limit) -> Outcome {
    let v = value.abs();
    if !v.is_finite() || v > limit.max {
        Outcome::Fail
    } else if limit.marginal.is_some_and(|m| v > m) {
        Outcome::Marginal
    } else {
        Outcome::Pass
    }
}

/// Run a procedure into `out` (a new directory) and return its record (also written there
/// as `record.json`, with `report.html`).
pub fn run_procedure(
    profile: &Profile,
    acquirer: &mut dyn Acquirer,
    ctx: &RunContext,
    out: &Path,
) -> Result<TestRecord, ProcedureError> {
    if out.exists()
        && std::fs::read_dir(out)
            .map(|mut d| d.next().is_some())
            .unwrap_or(true)
    {
        return Err(InputError::file(
            out,
            "exists and is not empty; recordings are never overwritten: choose another --out",
        )
        .into());
    }
    if let Some(lat) = acquirer.latitude_deg() {
        if (lat - profile.site.latitude_deg).abs() > 1e-6 {
            return Err(InputError::key(
                &ctx.profile_path,
                "site.latitude_deg",
                format!(
                    "{}° differs from the bench's {lat}° ({}): the profile and the devices must describe one site",
                    profile.site.latitude_deg,
                    acquirer.describe()
                ),
            )
            .into());
        }
    }
    let calibration = match &profile.procedure.calibration_file {
        Some(f) => {
            let base = ctx.profile_path.parent().unwrap_or(Path::new("."));
            Some(crate::calibration::CalibrationFile::read(&base.join(f))?.encoder_error)
        }
        None => None,
    };
    std::fs::create_dir_all(out)
        .map_err(|e| InputError::file(out, format!("cannot create: {e}")))?;
    let mut rec = TestRecord::new(profile, ctx, acquirer.describe());
    // Keep the profile with the record, so a replay judges by the same limits.
    let copy = out.join("profile.toml");
    if std::fs::copy(&ctx.profile_path, &copy).is_ok() {
        rec.profile = copy.display().to_string();
    }
    let result = run_steps(profile, acquirer, ctx, out, calibration.as_ref(), &mut rec);
    if let Err(e) = &result {
        let mut phase = Phase::start("stopped".to_string());
        phase.outcome = if matches!(e, ProcedureError::Aborted(_)) {
            Outcome::Aborted
        } else {
            Outcome::Error
        };
        phase.end_utc = Some(crate::time::utc_now());
        rec.phases.push(phase);
        rec.error = Some(e.to_string());
    }
    rec.finish();
    rec.write(&out.join("record.json"))?;
    std::fs::write(out.join("report.html"), report::render(&rec))
        .map_err(|e| InputError::file(out.join("report.html"), format!("cannot write: {e}")))?;
    Ok(rec)
}

/// The runs and the evaluation; phases go into `rec` as they end.
fn run_steps(
    profile: &Profile,
    acquirer: &mut dyn Acquirer,
    ctx: &RunContext,
    out: &Path,
    calibration: Option<&crate::model::EncoderError>,
    rec: &mut TestRecord,
) -> Result<(), ProcedureError> {
    let reference = profile.site.reference_azimuth_deg;
    let mut runs: Vec<(RunPlan, PathBuf, Solution)> = Vec::new();
    let mut index = 0;
    let stdin = std::io::stdin();
    for (pi, base) in profile.base_angles_deg().iter().enumerate() {
        if let Some(pos) = &profile.positions {
            let prompt = pos.prompt.replace("{angle}", &format!("{base}"));
            if ctx.non_interactive {
                tracing::info!("{prompt} (answered by the profile: --non-interactive)");
            } else {
                eprintln!("{prompt}");
                let mut line = String::new();
                if stdin.lock().read_line(&mut line).map_or(true, |n| n == 0) {
                    return Err(ProcedureError::Aborted(format!(
                        "no answer to the operator prompt at base angle {base}° (stdin closed); use --non-interactive to take answers from the profile"
                    )));
                }
            }
        }
        for ri in 0..profile.runs.count {
            let plan = RunPlan {
                index,
                position_index: pi,
                base_angle_deg: *base,
                direction: profile.runs.directions.direction(ri),
                rate_dps: profile.runs.rate_dps,
                duration_s: profile.runs.duration_s,
                settle_tolerance_dps: profile.runs.settle_tolerance_dps,
                settle_time_s: profile.runs.settle_time_s,
                calibration: calibration.cloned(),
            };
            let dir = out.join(format!("run-{:02}", index + 1));
            let mut phase = Phase::start(format!(
                "run {} ({}, base {}°)",
                index + 1,
                plan.direction.as_str(),
                base
            ));
            tracing::info!(
                "{}: recording {} whole revolution(s) from the zero pulse ({:.1} s at {} °/s; {} s asked)",
                phase.name,
                plan.revolutions(),
                plan.recorded_duration_s(),
                plan.rate_dps,
                plan.duration_s
            );
            if ctx.stop.is_requested() {
                return Err(ProcedureError::Aborted(format!(
                    "stopped by the operator before run {}",
                    index + 1
                )));
            }
            let started = crate::time::utc_now();
            let recorded = acquirer.record_run(&plan, &dir, &ctx.stop);
            stamp_session(&dir, profile, ctx, acquirer.describe(), started, &recorded);
            let mut recording = recorded?;
            let policy = profile.integrity.clone().unwrap_or_default();
            let (events, n_events) = integrity::scan(&dir, &policy)?;
            recording
                .integrity_notes
                .extend(events.iter().map(|e| e.to_string()));
            if n_events > 0 {
                tracing::warn!(
                    "{}: {n_events} integrity event(s), first: {}",
                    phase.name,
                    events[0]
                );
                let over = match policy.on_event {
                    integrity::IntegrityAction::Abort => true,
                    integrity::IntegrityAction::Mark => n_events > policy.max_events,
                };
                if over {
                    rec.runs.push(RunSummary::unsolved(&plan, &dir, &recording));
                    return Err(ProcedureError::Integrity(format!(
                        "run {}: {n_events} event(s) (policy {:?}, at most {}); first: {}",
                        index + 1,
                        policy.on_event,
                        policy.max_events,
                        events[0]
                    )));
                }
            }
            let input = SessionInput::open(&dir)?;
            let opts = SolveOptions {
                method: profile.procedure.method,
                residual_profile: true,
                calibration: calibration.cloned(),
                ..SolveOptions::default()
            };
            let sol = solve(&[input], &opts)?;
            let expected = reference.map(|r| r + base);
            tracing::info!(
                "{}: azimuth {:.4}° ± {:.1}″{}",
                phase.name,
                sol.azimuth_deg,
                sol.azimuth_sigma_arcsec,
                expected
                    .map(|e| format!(" (expected {:.4}°)", crate::model::wrap_deg_0_360(e)))
                    .unwrap_or_default()
            );
            if let Some(lim) = &profile.limits.earth_amplitude_ratio_error {
                let m = Measurement::judged(
                    format!("run {} earth amplitude ratio error", index + 1),
                    sol.earth_amplitude_ratio - 1.0,
                    "1",
                    lim,
                );
                phase.measurements.push(m);
            }
            rec.runs
                .push(RunSummary::new(&plan, &dir, &sol, expected, &recording));
            phase.finish();
            rec.phases.push(phase);
            runs.push((plan, dir, sol));
            index += 1;
        }
    }

    if ctx.stop.is_requested() {
        return Err(ProcedureError::Aborted(
            "stopped by the operator before the evaluation; every run is kept".into(),
        ));
    }
    let mut summary = Phase::start("evaluation".to_string());
    match profile.procedure.kind {
        ProcedureKind::Acceptance => {
            let reference = reference.unwrap_or(0.0);
            let errs: Vec<f64> = runs
                .iter()
                .map(|(p, _, s)| {
                    wrap_deg_pm180(s.azimuth_deg - reference - p.base_angle_deg) * 3600.0
                })
                .collect();
            let n = errs.len() as f64;
            let mean = errs.iter().sum::<f64>() / n;
            if let Some(lim) = &profile.limits.azimuth_error_arcsec {
                summary.measurements.push(Measurement::judged(
                    "mean azimuth − reference".into(),
                    mean,
                    "arcsec",
                    lim,
                ));
            }
            if errs.len() > 1 {
                let sd = (errs.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
                if let Some(lim) = &profile.limits.azimuth_std_arcsec {
                    summary.measurements.push(Measurement::judged(
                        "azimuth standard deviation".into(),
                        sd,
                        "arcsec",
                        lim,
                    ));
                }
            }
            if profile.runs.joint_bidirectional {
                for pair in runs.chunks(2).filter(|c| c.len() == 2) {
                    if pair[0].0.direction == pair[1].0.direction
                        || pair[0].0.position_index != pair[1].0.position_index
                    {
                        continue;
                    }
                    let inputs = [
                        SessionInput::open(&pair[0].1)?,
                        SessionInput::open(&pair[1].1)?,
                    ];
                    let opts = SolveOptions {
                        calibration: calibration.cloned(),
                        ..SolveOptions::default()
                    };
                    let sol = solve(&inputs, &opts)?;
                    let e = wrap_deg_pm180(sol.azimuth_deg - reference - pair[0].0.base_angle_deg)
                        * 3600.0;
                    let name = format!(
                        "runs {}+{} joint CW+CCW azimuth − reference",
                        pair[0].0.index + 1,
                        pair[1].0.index + 1
                    );
                    summary
                        .measurements
                        .push(match &profile.limits.azimuth_error_arcsec {
                            Some(lim) => Measurement::judged(name, e, "arcsec", lim),
                            None => Measurement::info(name, e, "arcsec"),
                        });
                }
            }
        }
        ProcedureKind::TurntableCalibration => {
            let cal_cfg = profile.calibration.as_ref().ok_or_else(|| {
                InputError::key(&ctx.profile_path, "calibration", "missing [calibration]")
            })?;
            let inputs = runs
                .iter()
                .map(|(_, d, _)| SessionInput::open(d))
                .collect::<Result<Vec<_>, _>>()?;
            let cal = calibrate(&inputs, cal_cfg.harmonics, None)?;
            let names = runs
                .iter()
                .map(|(_, d, _)| d.display().to_string())
                .collect();
            let path = out.join("calibration.toml");
            cal.to_file(names, cal_cfg.turntable_id.clone())
                .write_new(&path)?;
            rec.calibration_file = Some(path.display().to_string());
            for (h, s) in cal.encoder_error.harmonics.iter().zip(&cal.sigmas) {
                summary.measurements.push(Measurement::info(
                    format!("encoder k={} sin", h.k),
                    h.sin_arcsec,
                    "arcsec",
                ));
                summary.measurements.push(Measurement::info(
                    format!("encoder k={} cos", h.k),
                    h.cos_arcsec,
                    "arcsec",
                ));
                if h.k == 1 {
                    if let Some(lim) = &profile.limits.first_harmonic_sigma_arcsec {
                        let worst = s.sin_sigma_arcsec.max(s.cos_sigma_arcsec);
                        summary.measurements.push(Measurement::judged(
                            "first-harmonic 1σ".into(),
                            worst,
                            "arcsec",
                            lim,
                        ));
                    }
                }
            }
            rec.calibration = Some(cal.encoder_error);
        }
    }
    summary.finish();
    rec.phases.push(summary);
    Ok(())
}

/// Add the procedure's provenance (profile, devices, operator, DUT, times, outcome) to a
/// recorded session's `session.toml`. A session that cannot be re-read is left as it is: the
/// recording matters more than its label.
fn stamp_session(
    dir: &Path,
    profile: &Profile,
    ctx: &RunContext,
    devices: String,
    started_utc: String,
    result: &Result<RunRecording, ProcedureError>,
) {
    let Ok(mut meta) = SessionMeta::read(dir) else {
        return;
    };
    let run = meta.run.get_or_insert_with(Default::default);
    run.profile = Some(format!(
        "{} ({})",
        profile.procedure.name,
        ctx.profile_path.display()
    ));
    run.devices = Some(devices);
    run.operator = ctx.operator.clone();
    run.dut_serial = ctx.dut_serial.clone();
    run.started_utc = Some(started_utc);
    run.ended_utc = Some(crate::time::utc_now());
    run.outcome = Some(
        match result {
            Ok(_) => "recorded",
            Err(ProcedureError::Aborted(_)) => "aborted",
            Err(_) => "error",
        }
        .into(),
    );
    if let Err(e) = meta.write(&dir.join(crate::session::SESSION_FILE)) {
        tracing::warn!(
            "{}: cannot add the provenance to session.toml: {e}",
            dir.display()
        );
    }
}
