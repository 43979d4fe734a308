//! The evaluation of a gyro characterization: the Allan deviation of its runs' residual
//! rates pooled, the noise terms fitted and judged against the profile's limits, the curve
//! (`allan.csv`, `allan.svg`) and the DUT characterization file (`dut.toml`) written into the
//! record folder.

use super::journal::write_new_hashed;
use super::profile::Profile;
use super::record::{Measurement, Phase, TestRecord, WRITTEN_DUT};
use super::ProcedureError;
use crate::allan::{analyze, session_residual, NoiseTerms};
use crate::characterization::DutFile;
use crate::model::EncoderError;
use crate::solve::{SampleSource, SessionInput};
use std::path::{Path, PathBuf};

/// The curve as CSV and the chart, beside the record.
pub(super) const ALLAN_CSV: &str = "allan.csv";
pub(super) const ALLAN_SVG: &str = "allan.svg";

/// A file of the record folder, written as the record's own files are (atomically).
fn write(path: PathBuf, bytes: &[u8]) -> Result<(), ProcedureError> {
    crate::session::write_atomically(&path, bytes)
        .map_err(|e| ProcedureError::Recording { path, source: e })
}

/// Evaluate the runs as their solves read them (`inputs`: gross outliers repaired, in
/// order), compensating `calibration`; the measurements go into `summary`, the curve and the
/// DUT file into `out` and `rec`.
pub(super) fn evaluate<S: SampleSource>(
    profile: &Profile,
    inputs: &[SessionInput<S>],
    calibration: Option<&EncoderError>,
    out: &Path,
    rec: &mut TestRecord,
    summary: &mut Phase,
) -> Result<(), ProcedureError> {
    let mut residuals = Vec::with_capacity(inputs.len());
    for (i, input) in inputs.iter().enumerate() {
        let name = super::record::run_dir_name(i);
        let r = session_residual(&name, &input.meta, &input.source, calibration.cloned())
            .map_err(crate::allan::AllanError::from)?;
        residuals.push((name, r));
    }
    let report = analyze(&residuals)?;
    write(out.join(ALLAN_CSV), report.to_csv().as_bytes())?;
    let svg = report
        .to_svg(&format!("Allan deviation: {}", profile.procedure.name))
        .map_err(|e| ProcedureError::Recording {
            path: out.join(ALLAN_SVG),
            source: std::io::Error::other(e),
        })?;
    write(out.join(ALLAN_SVG), svg.as_bytes())?;
    let terms = report
        .fit
        .as_ref()
        .map(|f| f.terms.clone())
        .unwrap_or_default();
    judge_terms(profile, &terms, summary);
    let serial = rec.dut_serial.clone().unwrap_or_default();
    let folder = out.display().to_string();
    match DutFile::from_terms(&serial, &rec.start_utc, &folder, &terms) {
        Some(dut) => {
            let hash = write_new_hashed(&out.join(WRITTEN_DUT), |p| dut.write_new(p))?;
            rec.written_dut_file = Some(WRITTEN_DUT.into());
            rec.written_dut_sha256 = Some(hash);
        }
        None => tracing::warn!(
            "the Allan curve does not resolve the angle random walk: no {WRITTEN_DUT} written"
        ),
    }
    rec.allan = Some(report);
    Ok(())
}

/// The fitted terms as measurements: N and B judged when the profile limits them (a term the
/// data does not resolve fails its limit), Q, N, B, K listed otherwise.
fn judge_terms(profile: &Profile, t: &NoiseTerms, summary: &mut Phase) {
    let limits = &profile.limits;
    let rows = [
        ("quantization Q", t.quantization_arcsec, "arcsec", None),
        (
            "angle random walk N",
            t.arw_deg_per_sqrt_h,
            "deg/sqrt(h)",
            limits.arw_deg_per_sqrt_h.as_ref(),
        ),
        (
            "bias instability B",
            t.bias_instability_deg_per_h,
            "deg/h",
            limits.bias_instability_deg_per_h.as_ref(),
        ),
        (
            "rate random walk K",
            t.rate_random_walk_deg_per_h_per_sqrt_h,
            "deg/h/sqrt(h)",
            None,
        ),
    ];
    for (name, value, unit, limit) in rows {
        match (value, limit) {
            (v, Some(l)) => summary.measurements.push(Measurement::judged(
                name.into(),
                v.unwrap_or(f64::NAN),
                unit,
                l,
            )),
            (Some(v), None) => summary
                .measurements
                .push(Measurement::info(name.into(), v, unit)),
            (None, None) => {}
        }
    }
}
