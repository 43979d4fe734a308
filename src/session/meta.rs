//! `session.toml`: the session's metadata, its tables and their range checks.

use super::{write_atomically, SESSION_FILE};
use crate::input::{check_latitude, check_range, read_toml_checked, InputError};
use crate::model::{EncoderError, Mount, Site};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The largest table-axis lean a session may state, arcsec (1°): beyond it the bench is not
/// set up, whatever the model can take.
pub const MAX_TILT_ARCSEC: f64 = 3600.0;

/// `session.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionMeta {
    pub site: SiteMeta,
    pub rlg: RlgMeta,
    pub sampling: SamplingMeta,
    /// Optional: what is known about the encoder.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub encoder: Option<EncoderMeta>,
    /// Optional: how the session came about.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run: Option<RunMeta>,
    /// Optional: the measured lean of the table axis. Absent: tilt not compensated.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tilt: Option<TiltMeta>,
    /// Optional: the DUT's noise from its characterization file. When present its ARW is
    /// used in place of `rlg.angle_random_walk_deg_per_sqrt_h` (noise source "characterized").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub characterization: Option<CharacterizationMeta>,
}

/// `[tilt]`: the table axis leans by τ towards encoder angle β (counted in the α sense from
/// the encoder zero); `x = τ·cos β`, `y = τ·sin β`, arcsec.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TiltMeta {
    /// Lean towards the encoder zero, arcsec.
    pub x_arcsec: f64,
    /// Lean towards encoder angle 90° (α sense), arcsec.
    pub y_arcsec: f64,
    /// Who measured it.
    pub source: TiltSource,
    /// Optional: when it was measured (UTC, RFC 3339 or a date).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub measured_utc: Option<String>,
}

impl TiltMeta {
    /// The lean τ, arcsec.
    pub fn magnitude_arcsec(&self) -> f64 {
        self.x_arcsec.hypot(self.y_arcsec)
    }

    /// The same lean of the floor seen after the base (and with it the encoder zero) is turned
    /// by `base_deg` in the α sense: towards encoder angle β − base.
    pub fn turned_with_base(&self, base_deg: f64) -> TiltMeta {
        let (s, c) = base_deg.to_radians().sin_cos();
        TiltMeta {
            x_arcsec: self.x_arcsec * c + self.y_arcsec * s,
            y_arcsec: -self.x_arcsec * s + self.y_arcsec * c,
            ..self.clone()
        }
    }
}

/// Range checks of a lean `(x, y)` stated under `table` (`"tilt"`) of `path`: each component
/// and the whole lean within [`MAX_TILT_ARCSEC`].
pub fn check_tilt(
    path: &Path,
    table: &str,
    x_arcsec: f64,
    y_arcsec: f64,
) -> Result<(), InputError> {
    for (key, v) in [("x_arcsec", x_arcsec), ("y_arcsec", y_arcsec)] {
        check_range(
            path,
            &format!("{table}.{key}"),
            v,
            -MAX_TILT_ARCSEC,
            MAX_TILT_ARCSEC,
            "arcsec",
        )?;
    }
    let lean = x_arcsec.hypot(y_arcsec);
    if lean > MAX_TILT_ARCSEC {
        return Err(InputError::key(
            path,
            table,
            format!("a lean of {lean:.1}″ is more than {MAX_TILT_ARCSEC}″: level the bench first"),
        ));
    }
    Ok(())
}

/// Where a `[tilt]` came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TiltSource {
    /// Measured with a level and written into the profile (or by hand).
    Level,
    /// Read from the bench's two-axis inclinometer.
    Inclinometer,
    /// The simulator's truth.
    Simulator,
}

impl TiltSource {
    pub fn as_str(self) -> &'static str {
        match self {
            TiltSource::Level => "level",
            TiltSource::Inclinometer => "inclinometer",
            TiltSource::Simulator => "simulator",
        }
    }
}

/// `[characterization]`: the DUT's noise as its characterization file states it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CharacterizationMeta {
    /// Angle random walk N, °/√h.
    pub arw_deg_per_sqrt_h: f64,
    /// Optional: 1σ of N, °/√h; widens the azimuth σ as an estimated ARW's does.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arw_sigma_deg_per_sqrt_h: Option<f64>,
    /// Serial number of the characterized unit.
    pub dut_serial: String,
    /// Optional: when it was characterized (UTC, RFC 3339 or a date).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub characterized_utc: Option<String>,
    /// The characterization file, as the profile names it.
    pub file: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SiteMeta {
    /// Latitude L, degrees, north positive.
    pub latitude_deg: f64,
    /// Optional: the known azimuth φ of the turntable zero reference, degrees (the truth for
    /// simulated sessions; a surveyed value at a bench).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_azimuth_deg: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RlgMeta {
    /// Scale factor Q, arcsec per pulse.
    pub scale_factor_arcsec_per_pulse: f64,
    /// Sensitive-axis elevation θ above the table plane, degrees.
    pub sensitive_axis_elevation_deg: f64,
    /// Optional: encoder angle ψ of the sensitive axis' horizontal projection, degrees (0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub axis_azimuth_offset_deg: Option<f64>,
    /// Optional: width of the hardware up/down counter, bits.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub counter_width_bits: Option<u32>,
    /// Optional: angle random walk N, °/√h. When absent the solver estimates it from the data.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub angle_random_walk_deg_per_sqrt_h: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SamplingMeta {
    /// Nominal sample period Δt, s. The solver uses the actual time stamps.
    pub period_s: f64,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderMeta {
    /// Optional: encoder resolution (one count), arcsec.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resolution_arcsec: Option<f64>,
    /// Optional: white encoder reading noise, 1σ, arcsec.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_arcsec: Option<f64>,
    /// Optional: the encoder periodic error applied (simulated sessions: the truth).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub simulated_error: Option<EncoderError>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunMeta {
    /// Who wrote the session: `"simulate"`, `"run"`, …
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    /// Commanded table rate magnitude, °/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate_dps: Option<f64>,
    /// `"cw"` (encoder angle increasing) or `"ccw"` (decreasing).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub direction: Option<String>,
    /// Simulator seed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// false while recording, or when a recording ended early; absent means complete.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub complete: Option<bool>,
    /// northbench version that wrote the session.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub software_version: Option<String>,
    /// The procedure profile the run belongs to.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub profile: Option<String>,
    /// The devices that recorded it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub devices: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub operator: Option<String>,
    /// Serial number of the unit under test.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dut_serial: Option<String>,
    /// UTC, RFC 3339.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub started_utc: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ended_utc: Option<String>,
    /// `"recorded"`, `"aborted"` or `"error"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outcome: Option<String>,
}

impl SessionMeta {
    /// Read and validate `DIR/session.toml`.
    pub fn read(dir: &Path) -> Result<Self, InputError> {
        let path = dir.join(SESSION_FILE);
        if !path.exists() {
            return Err(InputError::file(
                &path,
                "no session.toml here: is this a session directory?",
            ));
        }
        read_toml_checked(&path, |meta: &SessionMeta| meta.validate(&path))
    }

    /// Range checks that serde cannot do.
    pub fn validate(&self, path: &Path) -> Result<(), InputError> {
        check_latitude(path, "site.latitude_deg", self.site.latitude_deg)?;
        check_range(
            path,
            "rlg.scale_factor_arcsec_per_pulse",
            self.rlg.scale_factor_arcsec_per_pulse,
            1e-6,
            1e3,
            "arcsec/pulse",
        )?;
        check_range(
            path,
            "rlg.sensitive_axis_elevation_deg",
            self.rlg.sensitive_axis_elevation_deg,
            1.0,
            89.0,
            "deg",
        )?;
        check_range(
            path,
            "sampling.period_s",
            self.sampling.period_s,
            1e-6,
            10.0,
            "s",
        )?;
        if let Some(az) = self.site.reference_azimuth_deg {
            check_range(path, "site.reference_azimuth_deg", az, -360.0, 720.0, "deg")?;
        }
        if let Some(off) = self.rlg.axis_azimuth_offset_deg {
            check_range(
                path,
                "rlg.axis_azimuth_offset_deg",
                off,
                -360.0,
                360.0,
                "deg",
            )?;
        }
        if let Some(w) = self.rlg.counter_width_bits {
            check_range(path, "rlg.counter_width_bits", w as f64, 8.0, 64.0, "bits")?;
        }
        if let Some(n) = self.rlg.angle_random_walk_deg_per_sqrt_h {
            check_range(
                path,
                "rlg.angle_random_walk_deg_per_sqrt_h",
                n,
                0.0,
                10.0,
                "deg/sqrt(h)",
            )?;
        }
        if let Some(t) = &self.tilt {
            check_tilt(path, "tilt", t.x_arcsec, t.y_arcsec)?;
        }
        if let Some(c) = &self.characterization {
            check_range(
                path,
                "characterization.arw_deg_per_sqrt_h",
                c.arw_deg_per_sqrt_h,
                1e-7,
                10.0,
                "deg/sqrt(h)",
            )?;
            if let Some(s) = c.arw_sigma_deg_per_sqrt_h {
                check_range(
                    path,
                    "characterization.arw_sigma_deg_per_sqrt_h",
                    s,
                    0.0,
                    c.arw_deg_per_sqrt_h,
                    "deg/sqrt(h)",
                )?;
            }
        }
        if let Some(enc) = &self.encoder {
            for (key, v) in [
                ("encoder.resolution_arcsec", enc.resolution_arcsec),
                ("encoder.noise_arcsec", enc.noise_arcsec),
            ] {
                if let Some(v) = v {
                    check_range(path, key, v, 0.0, 3600.0, "arcsec")?;
                }
            }
            if let Some(e) = &enc.simulated_error {
                e.validate()
                    .map_err(|m| InputError::key(path, "encoder.simulated_error", m))?;
            }
        }
        Ok(())
    }

    pub fn site(&self) -> Site {
        Site {
            latitude_deg: self.site.latitude_deg,
        }
    }

    pub fn mount(&self) -> Mount {
        Mount {
            sensitive_axis_elevation_deg: self.rlg.sensitive_axis_elevation_deg,
            axis_azimuth_offset_deg: self.rlg.axis_azimuth_offset_deg.unwrap_or(0.0),
        }
    }

    /// False when the session says it did not finish recording.
    pub fn is_complete(&self) -> bool {
        self.run.as_ref().and_then(|r| r.complete).unwrap_or(true)
    }

    /// Write to `path` (TOML) atomically ([`write_atomically`]): a crash or a full disk never
    /// leaves a truncated session.toml; a failed write leaves the old one as it was.
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        let text = toml::to_string_pretty(self).map_err(std::io::Error::other)?;
        write_atomically(path, text.as_bytes())
    }
}
