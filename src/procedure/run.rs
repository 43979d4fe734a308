//! Running a procedure: the runs a profile plans, their solves, the measurements judged
//! against the limits, the record and the report.

use super::profile::{Limit, ProcedureKind, Profile};
use super::record::{Measurement, Outcome, Phase, RunSummary, TestRecord};
use super::report;
use super::{integrity, Acquirer, ProcedureError, RunPlan, RunRecording};
use crate::calibration::calibrate;
use crate::input::InputError;
use crate::model::wrap_deg_pm180;
use crate::session::SessionMeta;
use crate::solve::{solve, solve_checked, Checked, SessionInput, Solution, SolveOptions};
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
    // Each run's session as solved (gross outliers repaired), for the joint solves.
    let mut inputs = Vec::new();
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
            let opts = SolveOptions {
                method: profile.procedure.method,
                residual_profile: true,
                calibration: calibration.cloned(),
                ..SolveOptions::default()
            };
            // Gross outliers (the solve layer's scan, in the solve's first pass; one wrong row
            // moves the azimuth by hundreds of arcsec): under "abort" the run stops like an
            // integrity event; under "mark" it is solved repaired, the record naming them.
            let mark = policy.on_event == integrity::IntegrityAction::Mark;
            let sol = match solve_checked(vec![SessionInput::open(&dir)?], &opts, mark)? {
                Checked::Refused { refusal, .. } => {
                    rec.runs.push(RunSummary::unsolved(&plan, &dir, &recording));
                    return Err(ProcedureError::Integrity(format!(
                        "run {}: {refusal}",
                        index + 1
                    )));
                }
                Checked::Solved {
                    solution,
                    scans,
                    inputs: solved,
                } => {
                    let notes = scans.iter().flat_map(|s| s.repair_notes());
                    recording.integrity_notes.extend(notes);
                    inputs.extend(solved);
                    solution
                }
            };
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
