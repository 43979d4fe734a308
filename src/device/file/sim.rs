//! `[sim]` and `[faults]`: the physics and fault injection of the simulated bench.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum SimClock {
    /// Samples are produced as fast as they are consumed; time is simulated.
    #[default]
    AsFastAsPossible,
    /// Samples are paced by the wall clock at `sample_rate_hz`.
    RealTime,
}

/// Physics of the simulated bench (eq. 1 of docs/physics.md), with an encoder error of harmonics.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    pub clock: SimClock,
    /// Latitude L, degrees.
    pub latitude_deg: f64,
    /// Sensitive-axis elevation θ of the RLG above the turntable plane, degrees (the name
    /// notwithstanding, not a level error: the simulated table is level).
    pub tilt_deg: f64,
    /// Azimuth φ of the turntable zero reference from true north, degrees.
    pub azimuth_deg: f64,
    /// Lean of the table axis from the vertical (a level error), arcsec (0: level).
    pub axis_lean_arcsec: f64,
    /// Direction the axis leans towards, degrees from true north in the α sense.
    pub axis_lean_azimuth_deg: f64,
    /// RLG pulse weight Q, arcsec per count.
    pub scale_arcsec_per_count: f64,
    /// Angle random walk, deg/√h (0 = noise-free).
    pub arw_deg_per_sqrt_h: f64,
    pub seed: u64,
    pub initial_angle_deg: f64,
    /// Raw counter value at t = 0 (set near the wrap to exercise it).
    pub counter_start_raw: u64,
    /// Encoder error f(α) (core `model::EncoderError`): `[sim.encoder]` with `a0_arcsec` and
    /// `harmonics = [{ k, sin_arcsec, cos_arcsec }, …]`.
    pub encoder: crate::model::EncoderError,
    /// Identification string the simulated controller reports.
    pub identity: String,
}

/// The bench's numbers default to the core's `model::BenchParams::default()` (what
/// `device::sim::bench_params` converts back to), so `[sim]` and a simulate scenario agree.
impl Default for SimConfig {
    fn default() -> Self {
        let b = crate::model::BenchParams::default();
        SimConfig {
            clock: SimClock::AsFastAsPossible,
            latitude_deg: b.latitude_deg,
            tilt_deg: b.sensitive_axis_elevation_deg,
            azimuth_deg: b.azimuth_deg,
            axis_lean_arcsec: b.level_tilt_arcsec,
            axis_lean_azimuth_deg: b.level_tilt_azimuth_deg,
            scale_arcsec_per_count: b.scale_factor_arcsec_per_pulse,
            arw_deg_per_sqrt_h: b.angle_random_walk_deg_per_sqrt_h,
            seed: crate::model::DEFAULT_SEED,
            initial_angle_deg: 0.0,
            counter_start_raw: 0,
            encoder: b.encoder_error,
            identity: "northbench virtual turntable v1".into(),
        }
    }
}

/// Faults injected by the simulated bench (0 / absent = off). "Every n" counts RLG frames.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct FaultConfig {
    pub drop_every_n: u64,
    pub duplicate_every_n: u64,
    /// Swap frame n with frame n+1 every n frames.
    pub reorder_every_n: u64,
    /// The table never reaches the commanded rate (it stays at rest).
    pub stall: bool,
    /// The Modbus server answers requests touching this register with a device-failure
    /// exception (the sim turntable fails likewise).
    pub modbus_exception_register: Option<String>,
    /// The devices stop answering (connections closed) this long after start, s.
    pub disconnect_after_s: Option<f64>,
    /// `northbench virtual`, Modbus TCP only: from this long after start (s) on, connections
    /// opened before then get no answer any more (a stuck link: requests time out) while new
    /// connections are served as usual.
    pub unresponsive_after_s: Option<f64>,
    /// A garbage line is written on the serial links every n lines.
    pub garbage_every_n: u64,
    /// Each response/frame is delayed by a uniform random 0..jitter_max_s, s.
    pub jitter_max_s: f64,
    /// The inclinometer's reading drifts by this much per second of bench time, arcsec/s
    /// (along the encoder's x: a bench settling during the run).
    pub inclinometer_drift_arcsec_per_s: f64,
}
