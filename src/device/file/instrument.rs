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
