//! Encoder calibration files, and calibration of the encoder's periodic error from RLG
//! reference runs (the paper's ref. 11).
//!
//! The RLG angle `G/sinθ`, less the Earth term, is the true table angle; the encoder reads
//! `α + f(α)`. In increment form (what the solver fits) the encoder error appears in every
//! preprocessed increment as `−sinθ·Δf`, scaled by the *table* motion, while the Earth term is
//! scaled by time. Over whole revolutions in both directions the first harmonic of f separates
//! from the Earth rate (the Earth term does not change sign with the direction; `Δf` does),
//! and every harmonic k ≥ 1 is estimated by generalized least squares with the same
//! quantization + ARW noise model as the north-finding solver. A0 is not observable from
//! increments: it is written as 0 and the file says so.

use crate::input::{read_toml_checked, InputError};
use crate::model::{EncoderError, Harmonic};
use crate::solve::{self, SampleSource, SessionInput, Solution, SolveError, SolveOptions};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Default number of harmonics a calibration estimates.
pub const DEFAULT_HARMONICS: usize = crate::solve::DEFAULT_HARMONICS;

/// A calibration file: the encoder error model and optional metadata.
///
/// ```toml
/// [encoder_error]          # f(α) in arcsec, measured minus true (paper eq. 12)
/// a0_arcsec = 2.0549
/// harmonics = [
///   { k = 1, sin_arcsec = -2.2607, cos_arcsec = -0.8042 },
/// ]
/// [metadata]               # optional
/// turntable_id = "TT-0042"
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationFile {
    pub encoder_error: EncoderError,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub metadata: Option<CalibrationMetadata>,
}

/// What a calibration file may say about itself.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationMetadata {
    /// Which turntable (serial number or asset tag).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub turntable_id: Option<String>,
    /// When (UTC, RFC 3339 or a date).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub date: Option<String>,
    /// How: `"rlg-reference"` (northbench calibrate), `"paper"`, `"autocollimator"`, …
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub method: Option<String>,
    /// Session directories used.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sessions: Vec<String>,
    /// 1σ of each coefficient, arcsec.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub harmonic_sigmas: Vec<HarmonicSigma>,
    /// RMS of the fit residuals, arcsec per sample.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residual_rms_arcsec: Option<f64>,
    /// False when a0_arcsec was not measured (RLG calibrations cannot observe it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub a0_observable: Option<bool>,
    /// Free text.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
    /// northbench version that wrote the file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub software_version: Option<String>,
}

/// 1σ uncertainties of one harmonic, arcsec.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HarmonicSigma {
    pub k: u32,
    pub sin_sigma_arcsec: f64,
    pub cos_sigma_arcsec: f64,
}

/// Read the encoder error model of a calibration file.
pub fn read_encoder_error(path: &Path) -> Result<EncoderError, InputError> {
    Ok(CalibrationFile::read(path)?.encoder_error)
}

impl CalibrationFile {
    /// Read and validate a calibration file; errors name the file, line and key.
    pub fn read(path: &Path) -> Result<Self, InputError> {
        read_toml_checked(path, |f: &CalibrationFile| {
            f.encoder_error
                .validate()
                .map_err(|m| InputError::key(path, "encoder_error", m))
        })
    }

    /// Write as TOML with a comment header (refuses to overwrite an existing file).
    pub fn write_new(&self, path: &Path) -> Result<(), InputError> {
        crate::input::write_new_toml(
            path,
            &[
                "Encoder periodic error f(α), arcsec, measured minus true: α′ = α + f(α).",
                "f(α) = a0 + Σ_k (sin_arcsec·sin kα + cos_arcsec·cos kα). Written by northbench.",
            ],
            self,
        )
    }
}

/// The outcome of a calibration.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Calibration {
    /// The estimated encoder error (a0 = 0: not observable).
    pub encoder_error: EncoderError,
    pub sigmas: Vec<HarmonicSigma>,
    /// The joint solution it came from (azimuth, biases, residuals).
    pub solution: Solution,
}

impl Calibration {
    /// The calibration file to write.
    pub fn to_file(&self, sessions: Vec<String>, turntable_id: Option<String>) -> CalibrationFile {
        let rms = self
            .solution
            .sessions
            .iter()
            .map(|s| s.residual_rms_arcsec)
            .fold(0.0, f64::max);
        CalibrationFile {
            encoder_error: self.encoder_error.clone(),
            metadata: Some(CalibrationMetadata {
                turntable_id,
                date: Some(crate::time::utc_now()),
                method: Some("rlg-reference".into()),
                sessions,
                harmonic_sigmas: self.sigmas.clone(),
                residual_rms_arcsec: Some(rms),
                a0_observable: Some(false),
                note: Some(
                    "a0_arcsec is written as 0: the constant term is not observable from RLG increments (it only shifts the zero reference)".into(),
                ),
                software_version: Some(env!("CARGO_PKG_VERSION").into()),
            }),
        }
    }
}

/// Estimate harmonics 1..=`harmonics` of the encoder error from sessions that include both
/// directions, over whole revolutions. `prior` (an existing calibration) is compensated first
/// and the result is the total (prior + residual).
pub fn calibrate<S: SampleSource>(
    inputs: &[SessionInput<S>],
    harmonics: usize,
    prior: Option<&EncoderError>,
) -> Result<Calibration, SolveError> {
    if harmonics == 0 {
        return Err(SolveError::NoHarmonicsToCalibrate);
    }
    let opts = SolveOptions {
        whole_revolutions: Some(true),
        calibration: prior.cloned(),
        harmonics: Some(harmonics),
        ..SolveOptions::default()
    };
    let solution = solve::solve(inputs, &opts)?;
    let mut total = EncoderError {
        a0_arcsec: 0.0,
        harmonics: solution
            .encoder_harmonics
            .iter()
            .map(|h| Harmonic {
                k: h.k,
                sin_arcsec: h.sin_arcsec,
                cos_arcsec: h.cos_arcsec,
            })
            .collect(),
    };
    if let Some(p) = prior {
        let without_a0 = EncoderError {
            a0_arcsec: 0.0,
            harmonics: p.harmonics.clone(),
        };
        total = solve::add_encoder_errors(&without_a0, &total);
    }
    let sigmas = solution
        .encoder_harmonics
        .iter()
        .map(|h| HarmonicSigma {
            k: h.k,
            sin_sigma_arcsec: h.sin_sigma_arcsec,
            cos_sigma_arcsec: h.cos_sigma_arcsec,
        })
        .collect();
    Ok(Calibration {
        encoder_error: total,
        sigmas,
        solution,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_eq12_file_reads_as_the_paper_turntable() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("calibrations/paper-eq12.toml");
        let f = CalibrationFile::read(&path).unwrap();
        assert_eq!(f.encoder_error, EncoderError::paper_eq12());
    }

    #[test]
    fn bad_files_name_line_and_key() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("cal.toml");
        std::fs::write(&p, "[encoder_error]\na0_arcsec = 1.0\nharmonics = [\n  { k = 1, sin_arcsec = 1.0, cosine_arcsec = 2.0 },\n]\n").unwrap();
        let e = CalibrationFile::read(&p).unwrap_err();
        assert_eq!(e.line, Some(4), "{e}");
        assert_eq!(e.key.as_deref(), Some("cosine_arcsec"), "{e}");
        std::fs::write(&p, "[encoder_error]\nharmonics = [{ k = 2, sin_arcsec = 1.0, cos_arcsec = 0.0 }, { k = 2, sin_arcsec = 1.0, cos_arcsec = 0.0 }]\n").unwrap();
        let e = CalibrationFile::read(&p).unwrap_err();
        assert!(e.to_string().contains("more than once"), "{e}");
        std::fs::write(&p, "[metadata]\nturntable_id = \"x\"\n").unwrap();
        let e = CalibrationFile::read(&p).unwrap_err();
        assert!(e.to_string().contains("encoder_error"), "{e}");
    }

    #[test]
    fn written_files_read_back_and_are_never_overwritten() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("cal.toml");
        let f = CalibrationFile {
            encoder_error: EncoderError::paper_eq12(),
            metadata: Some(CalibrationMetadata {
                turntable_id: Some("TT-1".into()),
                harmonic_sigmas: vec![HarmonicSigma {
                    k: 1,
                    sin_sigma_arcsec: 0.001,
                    cos_sigma_arcsec: 0.002,
                }],
                ..Default::default()
            }),
        };
        f.write_new(&p).unwrap();
        assert_eq!(CalibrationFile::read(&p).unwrap(), f);
        assert!(f.write_new(&p).is_err());
    }
}
