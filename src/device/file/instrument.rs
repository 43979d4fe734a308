//! `[instrument]`: the instrument and site a recorded session is written with.

use serde::{Deserialize, Serialize};

/// What a session needs to know about the instrument and the site.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct InstrumentConfig {
    pub latitude_deg: f64,
    /// RLG scale factor Q, arcsec per pulse.
    pub scale_factor_arcsec_per_pulse: f64,
    /// Sensitive-axis elevation θ above the table plane, degrees.
    pub sensitive_axis_elevation_deg: f64,
    /// Surveyed azimuth of the turntable zero reference, degrees, if known.
    pub reference_azimuth_deg: Option<f64>,
    /// Datasheet angle random walk, °/√h (absent: the solver estimates it).
    pub angle_random_walk_deg_per_sqrt_h: Option<f64>,
}

impl InstrumentConfig {
    /// Where this instrument statement differs from what the simulated bench `sim` simulates
    /// (one line per key, e.g. for `northbench virtual`, whose sessions are recorded with the
    /// `[instrument]` values): empty when they agree to 1e-9.
    pub fn differences_from_sim(&self, sim: &super::SimConfig) -> Vec<String> {
        let mut out = Vec::new();
        let mut cmp = |key: &str, stated: f64, simulated: f64| {
            if (stated - simulated).abs() > 1e-9 * simulated.abs().max(1.0) {
                out.push(format!(
                    "[instrument] {key} = {stated} but the simulated bench has {simulated}"
                ));
            }
        };
        cmp("latitude_deg", self.latitude_deg, sim.latitude_deg);
        cmp(
            "scale_factor_arcsec_per_pulse",
            self.scale_factor_arcsec_per_pulse,
            sim.scale_arcsec_per_count,
        );
        cmp(
            "sensitive_axis_elevation_deg",
            self.sensitive_axis_elevation_deg,
            sim.tilt_deg,
        );
        if let Some(r) = self.reference_azimuth_deg {
            cmp("reference_azimuth_deg", r, sim.azimuth_deg);
        }
        out
    }
}
