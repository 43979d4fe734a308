//! DUT characterization files (`dut.toml`): what a gyro characterization measured of one RLG,
//! for the solves of its acceptance runs to use. An acceptance profile names one
//! (`procedure.dut_file`); its ARW then replaces the estimate (noise source
//! "characterized"), and the record keeps a copy.
//!
//! ```toml
//! [dut]
//! serial = "SN-1042"
//! characterized_utc = "2026-12-10T09:00:00Z"   # optional
//! session = "records/char-1042/run-01"         # optional: the data it came from
//! [noise]
//! arw_deg_per_sqrt_h = 0.00031                 # angle random walk N
//! arw_sigma_deg_per_sqrt_h = 0.00001           # optional: its 1σ
//! bias_instability_deg_per_h = 0.0005          # optional, each with an optional _sigma twin
//! ```

use crate::input::{check_range, read_toml_checked, InputError};
use crate::session::CharacterizationMeta;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A DUT characterization file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DutFile {
    pub dut: DutIdentity,
    pub noise: DutNoise,
}

/// Which unit, when, from what.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DutIdentity {
    /// Serial number of the RLG (or of the north-finder it is built into).
    pub serial: String,
    /// When it was characterized (UTC, RFC 3339 or a date).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub characterized_utc: Option<String>,
    /// The session or record the values came from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub session: Option<String>,
    /// Free text.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

/// The noise terms, in the units of their names; each optional one with an optional 1σ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DutNoise {
    /// Angle random walk N, °/√h.
    pub arw_deg_per_sqrt_h: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arw_sigma_deg_per_sqrt_h: Option<f64>,
    /// Bias instability B (the Allan-deviation floor ÷ 0.664), °/h.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bias_instability_deg_per_h: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bias_instability_sigma_deg_per_h: Option<f64>,
    /// Rate random walk K, °/h/√h.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate_random_walk_deg_per_h_per_sqrt_h: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate_random_walk_sigma_deg_per_h_per_sqrt_h: Option<f64>,
    /// Angle quantization Q (the IEEE 952 coefficient: σ(τ) = √3·Q/τ; a counter of pulse
    /// weight q alone gives q/√12), arcsec.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quantization_arcsec: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quantization_sigma_arcsec: Option<f64>,
}

impl DutFile {
    /// Read and check a DUT file: errors name the file, the line and the key.
    pub fn read(path: &Path) -> Result<Self, InputError> {
        read_toml_checked(path, |f: &DutFile| f.validate(path))
    }

    fn validate(&self, path: &Path) -> Result<(), InputError> {
        if self.dut.serial.trim().is_empty() {
            return Err(InputError::key(path, "dut.serial", "is empty"));
        }
        let n = &self.noise;
        check_range(
            path,
            "noise.arw_deg_per_sqrt_h",
            n.arw_deg_per_sqrt_h,
            1e-7,
            10.0,
            "deg/sqrt(h)",
        )?;
        if let Some(s) = n.arw_sigma_deg_per_sqrt_h {
            check_range(
                path,
                "noise.arw_sigma_deg_per_sqrt_h",
                s,
                0.0,
                n.arw_deg_per_sqrt_h,
                "deg/sqrt(h)",
            )?;
        }
        let others = [
            (
                "noise.bias_instability_deg_per_h",
                n.bias_instability_deg_per_h,
                100.0,
                "deg/h",
            ),
            (
                "noise.bias_instability_sigma_deg_per_h",
                n.bias_instability_sigma_deg_per_h,
                100.0,
                "deg/h",
            ),
            (
                "noise.rate_random_walk_deg_per_h_per_sqrt_h",
                n.rate_random_walk_deg_per_h_per_sqrt_h,
                100.0,
                "deg/h/sqrt(h)",
            ),
            (
                "noise.rate_random_walk_sigma_deg_per_h_per_sqrt_h",
                n.rate_random_walk_sigma_deg_per_h_per_sqrt_h,
                100.0,
                "deg/h/sqrt(h)",
            ),
            (
                "noise.quantization_arcsec",
                n.quantization_arcsec,
                3600.0,
                "arcsec",
            ),
            (
                "noise.quantization_sigma_arcsec",
                n.quantization_sigma_arcsec,
                3600.0,
                "arcsec",
            ),
        ];
        for (key, value, max, unit) in others {
            if let Some(v) = value {
                check_range(path, key, v, 0.0, max, unit)?;
            }
        }
        Ok(())
    }

    /// The DUT file of a characterization: `serial`, when, the record it came from, and the
    /// fitted terms (`None` when the fit did not resolve N, which a DUT file must carry).
    pub fn from_terms(
        serial: &str,
        characterized_utc: &str,
        session: &str,
        t: &crate::allan::NoiseTerms,
    ) -> Option<Self> {
        Some(DutFile {
            dut: DutIdentity {
                serial: serial.to_owned(),
                characterized_utc: Some(characterized_utc.to_owned()),
                session: Some(session.to_owned()),
                note: Some("written by northbench (gyro characterization)".into()),
            },
            noise: DutNoise {
                arw_deg_per_sqrt_h: t.arw_deg_per_sqrt_h?,
                arw_sigma_deg_per_sqrt_h: t.arw_sigma_deg_per_sqrt_h,
                bias_instability_deg_per_h: t.bias_instability_deg_per_h,
                bias_instability_sigma_deg_per_h: t.bias_instability_sigma_deg_per_h,
                rate_random_walk_deg_per_h_per_sqrt_h: t.rate_random_walk_deg_per_h_per_sqrt_h,
                rate_random_walk_sigma_deg_per_h_per_sqrt_h: t
                    .rate_random_walk_sigma_deg_per_h_per_sqrt_h,
                quantization_arcsec: t.quantization_arcsec,
                quantization_sigma_arcsec: t.quantization_sigma_arcsec,
            },
        })
    }

    /// Write as TOML with a comment header (refuses to overwrite an existing file); the
    /// file reads back with [`DutFile::read`].
    pub fn write_new(&self, path: &Path) -> Result<(), InputError> {
        crate::input::write_new_toml(
            path,
            &[
                "DUT characterization: the noise terms of one RLG from the Allan deviation of its",
                "residual rate (IEEE 952). Units in the key names; each _sigma is a 1σ. A term the",
                "data did not resolve is left out. An acceptance profile names this file as",
                "procedure.dut_file; its solves then use this ARW. Written by northbench.",
            ],
            self,
        )
    }

    /// What a session recorded with this DUT carries (`[characterization]`); `file` names the
    /// copy the record holds.
    pub fn session_meta(&self, file: &str) -> CharacterizationMeta {
        CharacterizationMeta {
            arw_deg_per_sqrt_h: self.noise.arw_deg_per_sqrt_h,
            arw_sigma_deg_per_sqrt_h: self.noise.arw_sigma_deg_per_sqrt_h,
            dut_serial: self.dut.serial.clone(),
            characterized_utc: self.dut.characterized_utc.clone(),
            file: file.to_owned(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(text: &str) -> (tempfile::TempDir, std::path::PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("dut.toml");
        std::fs::write(&p, text).unwrap();
        (dir, p)
    }

    const GOOD: &str = "[dut]\nserial = \"SN-1042\"\n[noise]\narw_deg_per_sqrt_h = 0.0003\narw_sigma_deg_per_sqrt_h = 0.00001\n";

    #[test]
    fn a_dut_file_reads_and_becomes_the_sessions_characterization() {
        let (_d, p) = write(GOOD);
        let f = DutFile::read(&p).unwrap();
        let m = f.session_meta("applied-dut.toml");
        assert_eq!(m.arw_deg_per_sqrt_h, 0.0003);
        assert_eq!(m.arw_sigma_deg_per_sqrt_h, Some(0.00001));
        assert_eq!(m.dut_serial, "SN-1042");
        assert_eq!(m.file, "applied-dut.toml");
    }

    /// A characterization's terms make a file that reads back the same; an unresolved N
    /// makes none.
    #[test]
    fn a_written_dut_file_reads_back() {
        let terms = crate::allan::NoiseTerms {
            arw_deg_per_sqrt_h: Some(0.0031),
            arw_sigma_deg_per_sqrt_h: Some(0.0002),
            quantization_arcsec: Some(0.1345),
            quantization_sigma_arcsec: Some(0.004),
            ..Default::default()
        };
        let f = DutFile::from_terms("SN-7", "2026-12-17T10:00:00Z", "records/char-7", &terms)
            .expect("N resolved");
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("dut.toml");
        f.write_new(&p).unwrap();
        assert_eq!(DutFile::read(&p).unwrap(), f);
        assert!(f.write_new(&p).is_err(), "never overwrites");
        let none = crate::allan::NoiseTerms::default();
        assert!(DutFile::from_terms("SN-7", "t", "s", &none).is_none());
    }

    #[test]
    fn the_shipped_example_reads() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("calibrations/dut-example.toml");
        let f = DutFile::read(&p).unwrap();
        assert_eq!(f.dut.serial, "SN-EXAMPLE");
        assert_eq!(f.noise.arw_deg_per_sqrt_h, 0.0003);
    }

    #[test]
    fn bad_dut_files_name_the_line_and_key() {
        for (text, line, key) in [
            (
                GOOD.replace("0.0003\n", "-1.0\n"),
                4,
                "noise.arw_deg_per_sqrt_h",
            ),
            (
                GOOD.replace("0.00001", "0.01"),
                5,
                "noise.arw_sigma_deg_per_sqrt_h",
            ),
            (GOOD.replace("SN-1042", " "), 2, "dut.serial"),
            (format!("{GOOD}arw_typo = 1.0\n"), 6, "arw_typo"),
        ] {
            let (_d, p) = write(&text);
            let e = DutFile::read(&p).unwrap_err();
            assert_eq!(e.line, Some(line), "{e}");
            assert_eq!(e.key.as_deref(), Some(key), "{e}");
        }
    }
}
