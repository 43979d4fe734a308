//! Running a procedure: the runs a profile plans, their solves, the measurements judged
//! against the limits, the record and the report.

use super::journal::{rows_on_disk, write_new_hashed, RecordJournal, SessionStamp};
use super::profile::{Limit, ProcedureKind, Profile};
use super::record::{
    run_dir_name, sha256_hex, Measurement, Outcome, Phase, RunSummary, TestRecord,
    APPLIED_CALIBRATION_COPY, APPLIED_DUT_COPY, PROFILE_COPY, WRITTEN_CALIBRATION,
};
use super::{integrity, Acquirer, ProcedureError, RunPlan};
use crate::calibration::{calibrate, CalibrationFile};
use crate::characterization::DutFile;
use crate::input::InputError;
use crate::model::wrap_deg_pm180;
use crate::session::SessionSamples;
use crate::session::{write_atomically, WriteError};
use crate::solve::{solve, solve_checked, Checked, Repaired, SessionInput, Solution, SolveOptions};
use crate::stop::StopToken;
use std::io::BufRead;
use std::path::{Path, PathBuf};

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
    /// The record as it stands, shared with whoever may close it from outside (the CLI's
    /// emergency stop); a fresh one by default.
    pub journal: RecordJournal,
    /// The operator panel that watches the runs and answers the prompts; none from the CLI
    /// (the terminal and stdin).
    pub console: super::ConsoleLink,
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
/// as `record.json`, with `report.html`, a copy of the profile and of the calibration it
/// applies).
///
/// Bad input found before anything is recorded (an `--out` that is not empty, a latitude
/// other than the bench's, an unreadable profile or calibration file) is an error without a
/// record. Once the record directory exists, whatever ends the procedure is in the record
/// (ABORTED or ERROR, with every run started); only a record that cannot be written at all is
/// an error ([`ProcedureError::Recording`] naming `record.json`).
pub fn run_procedure(
    profile: &Profile,
    acquirer: &mut dyn Acquirer,
    ctx: &RunContext,
    out: &Path,
) -> Result<TestRecord, ProcedureError> {
    run_procedure_applying(profile, acquirer, ctx, out, AppliedFiles::default())
}

/// The files a procedure applies read from elsewhere than the profile's directory: a replay
/// applies the copies its record holds.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct AppliedFiles<'a> {
    /// In place of `procedure.calibration_file`.
    pub(crate) calibration: Option<&'a Path>,
    /// In place of `procedure.dut_file`.
    pub(crate) dut: Option<&'a Path>,
}

/// [`run_procedure`], applying the calibration and DUT files `applied` names (when the
/// profile applies them) instead of the profile's, resolved against the profile's directory.
pub(crate) fn run_procedure_applying(
    profile: &Profile,
    acquirer: &mut dyn Acquirer,
    ctx: &RunContext,
    out: &Path,
    applied: AppliedFiles<'_>,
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
    if profile.procedure.kind == ProcedureKind::GyroCharacterization
        && ctx
            .dut_serial
            .as_deref()
            .is_none_or(|s| s.trim().is_empty())
    {
        return Err(InputError::key(
            &ctx.profile_path,
            "procedure.kind",
            "a gyro characterization writes the DUT file of one RLG: give its serial with --dut",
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
    // What the record keeps a copy of is read before anything is written.
    let profile_bytes = std::fs::read(&ctx.profile_path)
        .map_err(|e| InputError::file(&ctx.profile_path, format!("cannot read: {e}")))?;
    let profile_dir = ctx.profile_path.parent().unwrap_or(Path::new("."));
    let calibration_source = profile.procedure.calibration_file.as_ref().map(|f| {
        applied
            .calibration
            .map(Path::to_owned)
            .unwrap_or_else(|| profile_dir.join(f))
    });
    let calibration_bytes = match &calibration_source {
        Some(src) => {
            CalibrationFile::read(src)?;
            Some(
                std::fs::read(src)
                    .map_err(|e| InputError::file(src, format!("cannot read: {e}")))?,
            )
        }
        None => None,
    };
    let dut_source = profile.procedure.dut_file.as_ref().map(|f| {
        applied
            .dut
            .map(Path::to_owned)
            .unwrap_or_else(|| profile_dir.join(f))
    });
    let dut_bytes = match &dut_source {
        Some(src) => {
            let dut = DutFile::read(src)?;
            let bytes = std::fs::read(src)
                .map_err(|e| InputError::file(src, format!("cannot read: {e}")))?;
            if let Some(serial) = &ctx.dut_serial {
                if *serial != dut.dut.serial {
                    return Err(InputError::key(
                        src,
                        "dut.serial",
                        format!(
                            "\"{}\", but the DUT under test is \"{serial}\" (--dut): the profile names another unit's characterization",
                            dut.dut.serial
                        ),
                    )
                    .located_in(&String::from_utf8_lossy(&bytes))
                    .into());
                }
            }
            Some(bytes)
        }
        None => None,
    };
    std::fs::create_dir_all(out).map_err(|e| WriteError::new(out, e))?;
    // The record keeps the profile and the calibration it applies, so that it replays from
    // itself alone; the procedure runs on the copies.
    let profile_copy = out.join(PROFILE_COPY);
    write_atomically(&profile_copy, &profile_bytes)
        .map_err(|e| WriteError::new(&profile_copy, e))?;
    if Profile::read(&profile_copy)? != *profile {
        return Err(InputError::file(
            &ctx.profile_path,
            "changed while the procedure started (its copy in the record differs from the profile read): start again",
        )
        .into());
    }
    let calibration = match &calibration_bytes {
        Some(bytes) => {
            let copy = out.join(APPLIED_CALIBRATION_COPY);
            write_atomically(&copy, bytes).map_err(|e| WriteError::new(&copy, e))?;
            Some(CalibrationFile::read(&copy)?.encoder_error)
        }
        None => None,
    };
    let dut = match &dut_bytes {
        Some(bytes) => {
            let copy = out.join(APPLIED_DUT_COPY);
            write_atomically(&copy, bytes).map_err(|e| WriteError::new(&copy, e))?;
            Some(DutFile::read(&copy)?)
        }
        None => None,
    };
    let mut rec = TestRecord::new(profile, ctx, acquirer.describe());
    rec.profile_sha256 = sha256_hex(&profile_bytes);
    if let Some(bytes) = &calibration_bytes {
        rec.calibration_file = Some(APPLIED_CALIBRATION_COPY.into());
        rec.calibration_sha256 = Some(sha256_hex(bytes));
    }
    if let (Some(bytes), Some(dut)) = (&dut_bytes, &dut) {
        rec.dut_file = Some(APPLIED_DUT_COPY.into());
        rec.dut_sha256 = Some(sha256_hex(bytes));
        // The unit the characterization names, when the operator did not say.
        rec.dut_serial.get_or_insert_with(|| dut.dut.serial.clone());
    }
    let profile_label = format!(
        "{} ({})",
        profile.procedure.name,
        ctx.profile_path.display()
    );
    let stamp = SessionStamp {
        profile_label,
        // Named by the copy in the record: `../applied-dut.toml` from a run's session.
        characterization: dut
            .as_ref()
            .map(|d| d.session_meta(&format!("../{APPLIED_DUT_COPY}"))),
        tilt: profile.tilt.as_ref().map(|t| t.session_meta()),
    };
    // A record that cannot be written stops the procedure before the table moves.
    ctx.journal.begin(out, &rec, stamp.clone())?;
    let steps = Steps {
        profile,
        ctx,
        out,
        calibration: calibration.as_ref(),
        stamp: &stamp,
    };
    let result = steps.run(acquirer, &mut rec);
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
    if let Err(w) = ctx.journal.finish(&rec) {
        // The record is lost: say what ended the procedure before the write error.
        if let Some(e) = &rec.error {
            tracing::error!("the procedure ended {}: {e}", rec.outcome);
        }
        return Err(w);
    }
    // An emergency stop held the record (its stop is what ended the procedure): the record is
    // the one it closes, which the procedure's own view does not know.
    if let Some(closed) = ctx.journal.settled(EMERGENCY_SETTLE) {
        return Ok(closed);
    }
    Ok(rec)
}

/// Longest a procedure that ends under an emergency stop waits for it to close the record:
/// the tables' stops, then the record's wait, and a margin.
const EMERGENCY_SETTLE: std::time::Duration = crate::stop::EMERGENCY_STOP_BUDGET
    .saturating_add(super::journal::RECORD_WAIT)
    .saturating_add(std::time::Duration::from_secs(2));

/// What every step of a procedure needs.
struct Steps<'a> {
    profile: &'a Profile,
    ctx: &'a RunContext,
    out: &'a Path,
    calibration: Option<&'a crate::model::EncoderError>,
    stamp: &'a SessionStamp,
}

impl Steps<'_> {
    /// The runs and the evaluation; runs and phases go into `rec` as they start and end, and
    /// the journal writes it out at each step.
    fn run(&self, acquirer: &mut dyn Acquirer, rec: &mut TestRecord) -> Result<(), ProcedureError> {
        let (profile, ctx, out, calibration) = (self.profile, self.ctx, self.out, self.calibration);
        let reference = profile.site.reference_azimuth_deg;
        let mut runs: Vec<(RunPlan, PathBuf, Solution)> = Vec::new();
        // Each run's session as solved (gross outliers repaired), for the joint solves.
        let mut inputs = Vec::new();
        let mut index = 0;
        let stdin = std::io::stdin();
        for (pi, base) in profile.base_angles_deg().iter().enumerate() {
            if let Some(pos) = &profile.positions {
                let prompt = pos.prompt.replace("{angle}", &format!("{base}"));
                if ctx.non_interactive {
                    tracing::info!("{prompt} (answered by the profile: --non-interactive)");
                } else if let Some(answer) = ctx.console.ask(&prompt, &ctx.stop) {
                    answer.map_err(ProcedureError::Aborted)?;
                    tracing::info!("{prompt} (answered on the operator panel)");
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
                    console: ctx.console.clone(),
                };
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
                let (dir, sol, solved) = self.record_and_solve(acquirer, &plan, &mut phase, rec)?;
                inputs.extend(solved);
                phase.finish();
                rec.phases.push(phase);
                ctx.journal.update(rec)?;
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
                    let sd =
                        (errs.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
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
                    for (pair, inputs) in runs.chunks(2).zip(inputs.chunks(2)) {
                        if pair.len() != 2
                            || pair[0].0.direction == pair[1].0.direction
                            || pair[0].0.position_index != pair[1].0.position_index
                        {
                            continue;
                        }
                        let opts = SolveOptions {
                            calibration: calibration.cloned(),
                            ..SolveOptions::default()
                        };
                        let sol = solve(inputs, &opts)?;
                        let e =
                            wrap_deg_pm180(sol.azimuth_deg - reference - pair[0].0.base_angle_deg)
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
                let cal = calibrate(&inputs, cal_cfg.harmonics, None)?;
                // The sessions it names are relative to the calibration file's directory.
                let names = (0..runs.len()).map(run_dir_name).collect();
                let file = cal.to_file(names, cal_cfg.turntable_id.clone());
                let hash = write_new_hashed(&out.join(WRITTEN_CALIBRATION), |p| file.write_new(p))?;
                rec.written_calibration_file = Some(WRITTEN_CALIBRATION.into());
                rec.written_calibration_sha256 = Some(hash);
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
            ProcedureKind::GyroCharacterization => {
                super::characterize::evaluate(
                    profile,
                    &inputs,
                    calibration,
                    out,
                    rec,
                    &mut summary,
                )?;
            }
        }
        summary.finish();
        rec.phases.push(summary);
        Ok(())
    }
}

/// The ARW a run's session gives on its own (°/√h): solved as if neither a DUT file nor the
/// session stated one; NaN when the solve falls back to none (too few samples).
fn estimated_arw(dir: &Path, opts: &SolveOptions) -> Result<f64, ProcedureError> {
    let mut input = SessionInput::open(dir)?;
    input.meta.characterization = None;
    input.meta.rlg.angle_random_walk_deg_per_sqrt_h = None;
    let sol = solve(&[input], opts)?;
    Ok(sol
        .sessions
        .first()
        .filter(|s| s.noise.source == crate::solve::NoiseSource::Estimated)
        .map_or(f64::NAN, |s| s.noise.arw_deg_per_sqrt_h))
}

/// A run's session as solved: gross outliers repaired (none for a clean one).
type SolvedInput = SessionInput<Repaired<SessionSamples>>;

impl Steps<'_> {
    /// Record run `plan` into `run-NN/` (listed in `rec` from its start, with how it ended),
    /// stamp its session, scan it and solve it; the Earth-rate measurement goes into `phase`.
    fn record_and_solve(
        &self,
        acquirer: &mut dyn Acquirer,
        plan: &RunPlan,
        phase: &mut Phase,
        rec: &mut TestRecord,
    ) -> Result<(PathBuf, Solution, Vec<SolvedInput>), ProcedureError> {
        let (profile, ctx) = (self.profile, self.ctx);
        let dir = self.out.join(run_dir_name(plan.index));
        let i = rec.runs.len();
        rec.runs
            .push(RunSummary::running(plan, crate::time::utc_now()));
        ctx.journal.update(rec)?;
        let mut recording = match acquirer.record_run(plan, &dir, &ctx.stop) {
            Ok(r) => r,
            Err(e) => {
                // Listed with what it left on disk; the first error is the one reported, a
                // later failed write only logged.
                rec.runs[i].interrupted(&e, rows_on_disk(&dir));
                if let Err(w) = ctx.journal.stamp(&dir, rec, &rec.runs[i]) {
                    tracing::warn!("{w}");
                }
                if let Err(w) = ctx.journal.update(rec) {
                    tracing::warn!("{w}");
                }
                return Err(e);
            }
        };
        let policy = profile.integrity.clone().unwrap_or_default();
        let scanned = integrity::scan(&dir, &policy);
        let stream_notes = recording.stream_events.clone();
        recording.integrity_notes.extend(stream_notes);
        if let Ok((events, _)) = &scanned {
            recording
                .integrity_notes
                .extend(events.iter().map(|e| e.to_string()));
        }
        rec.runs[i].recorded(&recording);
        ctx.journal.stamp(&dir, rec, &rec.runs[i])?;
        let (mut events, mut n_events) = scanned?;
        for e in &recording.stream_events {
            n_events += 1;
            events.insert(0, integrity::IntegrityEvent::stream(e));
        }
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
                rec.runs[i]
                    .warnings
                    .push("not solved: the run failed the integrity policy".into());
                rec.runs[i].complete = false;
                return Err(ProcedureError::Integrity(format!(
                    "run {}: {n_events} event(s) (policy {:?}, at most {}); first: {}",
                    plan.index + 1,
                    policy.on_event,
                    policy.max_events,
                    events[0]
                )));
            }
        }
        let opts = SolveOptions {
            method: profile.procedure.method,
            residual_profile: true,
            calibration: self.calibration.cloned(),
            ..SolveOptions::default()
        };
        // Gross outliers (the solve layer's scan, in the solve's first pass; one wrong row
        // moves the azimuth by hundreds of arcsec): under "abort" the run stops like an
        // integrity event; under "mark" it is solved repaired, the record naming them.
        let repair = policy.on_event == integrity::IntegrityAction::Mark;
        let checked = SessionInput::open(&dir)
            .map_err(ProcedureError::from)
            .and_then(|input| {
                solve_checked(vec![input], &opts, repair).map_err(ProcedureError::from)
            });
        let (sol, solved) = match checked {
            Ok(Checked::Solved {
                solution,
                scans,
                inputs,
            }) => {
                let notes = scans.iter().flat_map(|s| s.repair_notes());
                rec.runs[i].integrity_notes.extend(notes);
                (solution, inputs)
            }
            Ok(Checked::Refused { refusal, .. }) => {
                rec.runs[i]
                    .warnings
                    .push("not solved: gross outliers (integrity policy \"abort\")".into());
                rec.runs[i].complete = false;
                return Err(ProcedureError::Integrity(format!(
                    "run {}: {refusal}",
                    plan.index + 1
                )));
            }
            Err(e) => {
                rec.runs[i].warnings.push(format!("not solved: {e}"));
                rec.runs[i].complete = false;
                return Err(e);
            }
        };
        let expected = profile
            .site
            .reference_azimuth_deg
            .map(|r| r + plan.base_angle_deg);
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
            phase.measurements.push(Measurement::judged(
                format!("run {} earth amplitude ratio error", plan.index + 1),
                sol.earth_amplitude_ratio - 1.0,
                "1",
                lim,
            ));
        }
        if let (Some(lim), Some(dut)) = (
            &profile.limits.arw_vs_dut_ratio_error,
            &self.stamp.characterization,
        ) {
            let estimated = estimated_arw(&dir, &opts).unwrap_or_else(|e| {
                rec.runs[i]
                    .warnings
                    .push(format!("the ARW could not be estimated from the run: {e}"));
                f64::NAN
            });
            tracing::info!(
                "{}: ARW estimated from the run {estimated:.6} °/√h, the DUT file's {:.6}",
                phase.name,
                dut.arw_deg_per_sqrt_h
            );
            phase.measurements.push(Measurement::judged(
                format!("run {} estimated ARW / DUT file's − 1", plan.index + 1),
                estimated / dut.arw_deg_per_sqrt_h - 1.0,
                "1",
                lim,
            ));
        }
        rec.runs[i].solved(&sol, expected);
        Ok((dir, sol, solved))
    }
}
