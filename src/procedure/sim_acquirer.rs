//! The embedded simulator as an [`Acquirer`]: runs as fast as the machine goes.

use super::{Acquirer, ProcedureError, RunPlan, RunProgress, RunRecording};
use crate::device::ErrorKind;
use crate::session::SessionWriter;
use crate::simulate::{Scenario, Simulator};
use crate::stop::StopToken;
use std::path::Path;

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
            ProcedureError::device(
                ErrorKind::DeviceFault,
                format!(
                    "run {}: no zero pulse within 1.5 revolutions at {} °/s",
                    plan.index + 1,
                    plan.rate_dps
                ),
            )
        })?;
        // A failed write ends the run at once, naming the file (exit 3, not bad input).
        let mut w = SessionWriter::create(dir, &meta)?;
        let samples_path = w.samples_path();
        let io = |e: std::io::Error| ProcedureError::Recording {
            path: samples_path.clone(),
            source: e,
        };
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
            if n.is_multiple_of(flush_every) {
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
        w.finish(Some(&meta))?;
        if stopped {
            return Err(ProcedureError::Aborted(format!(
                "stopped by the operator after {:.1} s of run {}; its {n} samples are kept in {} (marked incomplete)",
                n as f64 * sc.sampling.period_s,
                plan.index + 1,
                dir.display()
            )));
        }
        Ok(RunRecording {
            stream_events: Vec::new(),
            inclinometer: None,
            samples: n,
            sync_mode: "latched".into(),
            integrity_notes: Vec::new(),
        })
    }
}
