//! A record folder as the rows the database holds: the record, its runs, its measurements
//! and the turntable calibration it wrote. Built from `record.json` (and the calibration
//! files it points to) alone, so an import rebuilds exactly what indexing after the run
//! wrote.

use crate::calibration::CalibrationFile;
use crate::input::InputError;
use crate::procedure::record::{TestRecord, RECORD_FILE};
use std::path::{Path, PathBuf};

/// One record and everything under it.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordRows {
    /// The record folder, absolute.
    pub path: String,
    pub record_format: u32,
    pub station: String,
    pub dut_serial: Option<String>,
    pub operator: Option<String>,
    pub profile_name: String,
    pub profile_sha256: String,
    pub devices: String,
    pub software_version: String,
    pub start_utc: String,
    pub end_utc: Option<String>,
    pub outcome: String,
    pub error: Option<String>,
    /// From the calibration the profile applied, else the one the procedure wrote.
    pub turntable_id: Option<String>,
    pub reference_azimuth_deg: Option<f64>,
    /// Mean over the solved runs of azimuth − reference, arcsec.
    pub mean_azimuth_error_arcsec: Option<f64>,
    pub runs: Vec<RunRow>,
    pub measurements: Vec<MeasurementRow>,
    /// The calibration a turntable-calibration procedure wrote into the folder.
    pub calibration: Option<CalibrationRow>,
}

/// One run of a record.
#[derive(Debug, Clone, PartialEq)]
pub struct RunRow {
    pub run: u32,
    pub session: String,
    pub direction: String,
    pub ended: String,
    pub samples: u64,
    pub revolutions: u64,
    pub azimuth_deg: Option<f64>,
    pub azimuth_sigma_arcsec: Option<f64>,
    pub error_arcsec: Option<f64>,
    pub earth_amplitude_ratio: Option<f64>,
    pub arw_deg_per_sqrt_h: Option<f64>,
    pub noise_source: Option<String>,
    pub complete: bool,
}

/// One measurement of a record, in the record's order.
#[derive(Debug, Clone, PartialEq)]
pub struct MeasurementRow {
    pub seq: u32,
    pub phase: String,
    pub name: String,
    pub value: Option<f64>,
    pub unit: String,
    pub limit_max: Option<f64>,
    pub limit_marginal: Option<f64>,
    pub outcome: String,
}

/// A turntable calibration: its file, turntable and harmonics with σ.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationRow {
    /// The calibration file, absolute.
    pub file: String,
    pub turntable_id: Option<String>,
    pub date_utc: Option<String>,
    pub method: Option<String>,
    pub residual_rms_arcsec: Option<f64>,
    pub harmonics: Vec<HarmonicRow>,
}

/// One harmonic of a calibration, arcsec.
#[derive(Debug, Clone, PartialEq)]
pub struct HarmonicRow {
    pub k: u32,
    pub sin_arcsec: f64,
    pub cos_arcsec: f64,
    pub sin_sigma_arcsec: Option<f64>,
    pub cos_sigma_arcsec: Option<f64>,
}

/// A number, or None when it is not one (NULL in the database).
fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// The absolute form of `dir` (it must exist).
fn absolute(dir: &Path) -> Result<PathBuf, InputError> {
    std::fs::canonicalize(dir).map_err(|e| InputError::file(dir, format!("cannot open: {e}")))
}

impl RecordRows {
    /// Read the record folder `dir` (its `record.json` and the calibration files it names).
    pub fn from_folder(dir: &Path) -> Result<RecordRows, InputError> {
        let dir = absolute(dir)?;
        let rec = TestRecord::read(&dir.join(RECORD_FILE))?;
        let calibration = match &rec.written_calibration_file {
            Some(f) => Some(CalibrationRow::from_file(&dir.join(f))?),
            None => None,
        };
        let applied_turntable = match &rec.calibration_file {
            Some(f) => CalibrationFile::read(&dir.join(f))?
                .metadata
                .and_then(|m| m.turntable_id),
            None => None,
        };
        let turntable_id =
            applied_turntable.or_else(|| calibration.as_ref().and_then(|c| c.turntable_id.clone()));
        Ok(RecordRows::of(&rec, &dir, turntable_id, calibration))
    }

    fn of(
        rec: &TestRecord,
        dir: &Path,
        turntable_id: Option<String>,
        calibration: Option<CalibrationRow>,
    ) -> RecordRows {
        let runs: Vec<RunRow> = rec
            .runs
            .iter()
            .map(|r| RunRow {
                run: r.run as u32,
                session: r.session.clone(),
                direction: r.direction.clone(),
                ended: r.ended.as_str().to_owned(),
                samples: r.samples,
                revolutions: r.revolutions,
                azimuth_deg: finite(r.azimuth_deg),
                azimuth_sigma_arcsec: finite(r.azimuth_sigma_arcsec),
                error_arcsec: r.error_arcsec.and_then(finite),
                earth_amplitude_ratio: finite(r.earth_amplitude_ratio),
                arw_deg_per_sqrt_h: r.arw_deg_per_sqrt_h.and_then(finite),
                noise_source: r.noise_source.clone(),
                complete: r.complete,
            })
            .collect();
        let errors: Vec<f64> = runs.iter().filter_map(|r| r.error_arcsec).collect();
        let mean_azimuth_error_arcsec =
            (!errors.is_empty()).then(|| errors.iter().sum::<f64>() / errors.len() as f64);
        let measurements = rec
            .phases
            .iter()
            .flat_map(|p| p.measurements.iter().map(move |m| (p, m)))
            .enumerate()
            .map(|(i, (p, m))| MeasurementRow {
                seq: i as u32,
                phase: p.name.clone(),
                name: m.name.clone(),
                value: finite(m.value),
                unit: m.unit.clone(),
                limit_max: m.limit.map(|l| l.max),
                limit_marginal: m.limit.and_then(|l| l.marginal),
                outcome: m.outcome.to_string(),
            })
            .collect();
        RecordRows {
            path: dir.display().to_string(),
            record_format: rec.record_format,
            station: rec.station.clone(),
            dut_serial: rec.dut_serial.clone(),
            operator: rec.operator.clone(),
            profile_name: rec.profile_name.clone(),
            profile_sha256: rec.profile_sha256.clone(),
            devices: rec.devices.clone(),
            software_version: rec.software_version.clone(),
            start_utc: rec.start_utc.clone(),
            end_utc: rec.end_utc.clone(),
            outcome: rec.outcome.to_string(),
            error: rec.error.clone(),
            turntable_id,
            reference_azimuth_deg: rec.reference_azimuth_deg.and_then(finite),
            mean_azimuth_error_arcsec,
            runs,
            measurements,
            calibration,
        }
    }
}

impl CalibrationRow {
    /// Read a calibration file (`northbench calibrate`'s, or one a procedure wrote).
    pub fn from_file(path: &Path) -> Result<CalibrationRow, InputError> {
        let file = CalibrationFile::read(path)?;
        let abs = absolute(path)?;
        let meta = file.metadata.unwrap_or_default();
        let harmonics = file
            .encoder_error
            .harmonics
            .iter()
            .map(|h| {
                let s = meta.harmonic_sigmas.iter().find(|s| s.k == h.k);
                HarmonicRow {
                    k: h.k,
                    sin_arcsec: h.sin_arcsec,
                    cos_arcsec: h.cos_arcsec,
                    sin_sigma_arcsec: s.map(|s| s.sin_sigma_arcsec),
                    cos_sigma_arcsec: s.map(|s| s.cos_sigma_arcsec),
                }
            })
            .collect();
        Ok(CalibrationRow {
            file: abs.display().to_string(),
            turntable_id: meta.turntable_id,
            date_utc: meta.date,
            method: meta.method,
            residual_rms_arcsec: meta.residual_rms_arcsec.and_then(finite),
            harmonics,
        })
    }
}
