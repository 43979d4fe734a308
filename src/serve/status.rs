//! What `GET /api/runs/{id}` answers (and each Server-Sent Event carries): where a run stands,
//! built from what the procedure reported and the record its journal holds. Angles in
//! degrees, azimuth errors and σ in arcsec, times in seconds.

use super::bench::PanelRun;
use crate::model::wrap_deg_pm180;
use crate::procedure::record::{Outcome, RunEnd};
use serde::Serialize;
use std::time::Instant;

/// A run's state.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RunStatus {
    pub id: u64,
    /// The profile's file name and `[procedure] name`.
    pub profile: String,
    pub profile_name: String,
    pub dut_serial: Option<String>,
    pub operator: Option<String>,
    /// `running`, `waiting_for_operator` or `finished`.
    pub state: &'static str,
    /// `RUNNING` until finished; then the record's `PASS`, `FAIL`, `ABORTED` or `ERROR`.
    pub outcome: Outcome,
    pub progress: Progress,
    /// The run recording now, with its live estimate; null between runs.
    pub live: Option<Live>,
    /// Every run started, as the record has it.
    pub runs: Vec<RunResult>,
    /// The judged measurements (the evaluation's), once there are.
    pub measurements: Vec<MeasurementResult>,
    /// The prompt waiting for the operator.
    pub prompt: Option<Prompt>,
    /// Why the procedure ended early (ABORTED or ERROR).
    pub error: Option<String>,
    /// The record folder.
    pub record_dir: String,
    /// The report's address once written; its id in the results database once indexed.
    pub report: Option<String>,
    pub record_id: Option<i64>,
    /// Why the finished record is not in the results database (the folder is complete and
    /// listed for `history import`).
    pub not_indexed: Option<String>,
    /// What an emergency stop did, table by table.
    pub emergency_stop: Option<Vec<crate::procedure::emergency::TableStop>>,
    /// The procedure's thread still holds the devices (a new run is refused until not).
    pub devices_busy: bool,
}

/// How far the procedure is.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Progress {
    /// The phase now (`run 2 (ccw, base 0°)`, `evaluation`), or null before the first.
    pub phase: Option<String>,
    pub runs_total: usize,
    pub runs_done: usize,
    /// 0…1 over the whole procedure (runs done plus the part of the current run recorded).
    pub fraction: f64,
    pub elapsed_s: f64,
    /// Recording time left at the rate the current run records (each later run's start-up not
    /// included); null until there is a rate.
    pub eta_s: Option<f64>,
}

/// The run recording now.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Live {
    /// 1-based.
    pub run: usize,
    pub direction: &'static str,
    pub base_angle_deg: f64,
    pub samples: u64,
    pub expected_samples: u64,
    pub azimuth_deg: Option<f64>,
    pub sigma_arcsec: Option<f64>,
    /// Reference + base angle, when the profile has a reference.
    pub expected_azimuth_deg: Option<f64>,
    /// The profile's `azimuth_error_arcsec` limit and marginal band.
    pub limit_arcsec: Option<f64>,
    pub marginal_arcsec: Option<f64>,
    /// The estimates so far: `[fraction of the run, azimuth − expected (or − the latest
    /// estimate, without a reference) arcsec, σ arcsec]`.
    pub series: Vec<[f64; 3]>,
}

/// A run as the record has it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RunResult {
    pub run: usize,
    pub direction: String,
    pub base_angle_deg: f64,
    /// `running`, `recorded`, `aborted`, `error`, `emergency-stop`.
    pub ended: &'static str,
    pub end_reason: Option<String>,
    pub samples: u64,
    pub azimuth_deg: Option<f64>,
    pub sigma_arcsec: Option<f64>,
    pub error_arcsec: Option<f64>,
}

/// A judged measurement.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct MeasurementResult {
    pub phase: String,
    pub name: String,
    pub value: f64,
    pub unit: String,
    pub outcome: Outcome,
}

/// A prompt waiting for the operator: answer with `POST /api/runs/{id}/answer
/// {"prompt_id": id}`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Prompt {
    pub id: u64,
    pub text: String,
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

impl RunStatus {
    /// Where `run` stands now.
    pub fn of(run: &PanelRun) -> Self {
        let rec = run.record();
        let state = run.status_word();
        let g = run.state();
        let runs: Vec<RunResult> = rec
            .iter()
            .flat_map(|r| &r.runs)
            .map(|r| RunResult {
                run: r.run,
                direction: r.direction.clone(),
                base_angle_deg: r.base_angle_deg,
                ended: r.ended.as_str(),
                end_reason: r.end_reason.clone(),
                samples: r.samples,
                azimuth_deg: finite(r.azimuth_deg),
                sigma_arcsec: finite(r.azimuth_sigma_arcsec),
                error_arcsec: r.error_arcsec,
            })
            .collect();
        let measurements = rec
            .iter()
            .flat_map(|r| &r.phases)
            .flat_map(|p| p.measurements.iter().map(move |m| (p, m)))
            .filter(|(_, m)| m.outcome != Outcome::Info)
            .map(|(p, m)| MeasurementResult {
                phase: p.name.clone(),
                name: m.name.clone(),
                value: m.value,
                unit: m.unit.clone(),
                outcome: m.outcome,
            })
            .collect();
        let runs_done = rec.as_ref().map_or(0, |r| {
            r.runs.iter().filter(|x| x.ended != RunEnd::Running).count()
        });
        let recording = g.live.as_ref().filter(|l| {
            state != "finished" && runs.get(l.run_index).is_some_and(|r| r.ended == "running")
        });
        let part = recording.map_or(0.0, |l| {
            (l.samples as f64 / l.expected_samples.max(1) as f64).min(1.0)
        });
        let fraction = if state == "finished" {
            1.0
        } else {
            ((runs_done as f64 + part) / run.runs_total.max(1) as f64).min(1.0)
        };
        let elapsed_s = g
            .ended
            .as_ref()
            .map_or_else(Instant::now, |e| e.at)
            .duration_since(run.started)
            .as_secs_f64();
        // Recording time left at the rate this run records (the start-up of each run to come,
        // table to rate and the zero pulse, is not in it).
        let eta_s = recording.zip(g.rate_origin).and_then(|(l, (t0, s0))| {
            let dt = t0.elapsed().as_secs_f64();
            let rate = (l.samples.saturating_sub(s0)) as f64 / dt;
            let runs_after = run.runs_total.saturating_sub(runs_done + 1) as u64;
            let left =
                l.expected_samples.saturating_sub(l.samples) + runs_after * l.expected_samples;
            (dt > 0.5 && rate > 0.0).then(|| left as f64 / rate)
        });
        let limit = run.profile.limits.azimuth_error_arcsec.as_ref();
        let live = recording.map(|l| {
            let expected = run
                .profile
                .site
                .reference_azimuth_deg
                .map(|r| (r + l.base_angle_deg).rem_euclid(360.0));
            let centre = expected.or(l.estimate.map(|e| e.0));
            Live {
                run: l.run_index + 1,
                direction: l.direction.as_str(),
                base_angle_deg: l.base_angle_deg,
                samples: l.samples,
                expected_samples: l.expected_samples,
                azimuth_deg: l.estimate.map(|e| e.0),
                sigma_arcsec: l.estimate.map(|e| e.1),
                expected_azimuth_deg: expected,
                limit_arcsec: limit.map(|l| l.max),
                marginal_arcsec: limit.and_then(|l| l.marginal),
                series: g
                    .series
                    .iter()
                    .map(|&[f, az, s]| {
                        [
                            f,
                            centre.map_or(0.0, |c| wrap_deg_pm180(az - c) * 3600.0),
                            s,
                        ]
                    })
                    .collect(),
            }
        });
        let ended = g.ended.clone();
        let outcome = match (&ended, &rec) {
            (None, _) => Outcome::Running,
            (Some(_), Some(r)) if r.outcome != Outcome::Running => r.outcome,
            (Some(e), _) => e.outcome,
        };
        let error = match (&ended, &rec) {
            (Some(_), Some(r)) if r.error.is_some() => r.error.clone(),
            (Some(e), _) => e.error.clone(),
            (None, _) => None,
        };
        let report_written = run
            .out
            .join(crate::procedure::record::REPORT_FILE)
            .is_file();
        RunStatus {
            id: run.id,
            profile: run.profile_file.clone(),
            profile_name: run.profile.procedure.name.clone(),
            dut_serial: rec
                .as_ref()
                .and_then(|r| r.dut_serial.clone())
                .or(run.dut_serial.clone()),
            operator: run.operator.clone(),
            state,
            outcome,
            progress: Progress {
                phase: recording
                    .map(|l| {
                        format!(
                            "run {} ({}, base {}°)",
                            l.run_index + 1,
                            l.direction.as_str(),
                            l.base_angle_deg
                        )
                    })
                    .or_else(|| {
                        let r = rec.as_ref()?;
                        match r.runs.last().filter(|x| x.ended == RunEnd::Running) {
                            Some(x) => Some(format!(
                                "run {} ({}, base {}°): starting (table to rate, zero pulse)",
                                x.run, x.direction, x.base_angle_deg
                            )),
                            None => r.phases.last().map(|p| p.name.clone()),
                        }
                    }),
                runs_total: run.runs_total,
                runs_done,
                fraction,
                elapsed_s,
                eta_s,
            },
            live,
            runs,
            measurements,
            prompt: g.prompt.as_ref().map(|(id, text)| Prompt {
                id: *id,
                text: text.clone(),
            }),
            error,
            record_dir: run.out.display().to_string(),
            report: (ended.is_some() && report_written)
                .then(|| format!("/api/runs/{}/report", run.id)),
            record_id: ended.as_ref().and_then(|e| e.record_id),
            not_indexed: ended.and_then(|e| e.not_indexed),
            emergency_stop: g.emergency.clone(),
            devices_busy: !run.procedure_ended(),
        }
    }
}
