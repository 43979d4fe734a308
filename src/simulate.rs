//! Deterministic simulator of the bench: turntable, encoder and RLG.
//!
//! Per sample interval `(t_{i−1}, t_i]` (paper eqs. 1–4, sign conventions of [`crate::model`]):
//! * the true table angle α(t) ([`Trajectory`]): acceleration from rest, settle, then constant
//!   rate with an optional sinusoidal rate ripple; `cw` means the encoder angle increases;
//! * the gyro angle increment ΔG ([`crate::model::GyroModel`], shared with the `sim` device)
//!   plus a Gauss–Markov bias instability and the ARW;
//! * the RLG counter `⌊G/Q⌋` from a random sub-pulse start phase, wrapped at the counter width
//!   ([`crate::model::RlgCounter`]);
//! * the encoder reading `α′ = α + f(α) + noise`, rounded to its resolution
//!   ([`crate::model::EncoderModel`]).
//!
//! Only the part after acceleration and settling is recorded; its first sample is `t = 0`.

use crate::input::{check_latitude, check_range, read_toml_checked, InputError};
use crate::model::phasor::HalfAngle;
use crate::model::{
    gaussian, BenchParams, EncoderError, EncoderModel, GyroModel, RlgCounter, DEFAULT_SEED, S_PER_H,
};
use crate::session::{
    EncoderMeta, RlgMeta, RunMeta, Sample, SamplingMeta, SessionMeta, SessionWriter, SiteMeta,
    TiltMeta, TiltSource,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;
use std::path::Path;

pub use crate::model::Direction;

/// A simulation scenario (TOML). Every key has the documented default (the paper's setup at
/// its test site, noise-free), so a scenario file lists only what it changes.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scenario {
    pub site: ScenarioSite,
    pub rlg: ScenarioRlg,
    pub turntable: ScenarioTurntable,
    pub encoder: ScenarioEncoder,
    pub sampling: ScenarioSampling,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScenarioSite {
    /// Latitude L, degrees (28.2).
    pub latitude_deg: f64,
    /// True azimuth φ of the turntable zero reference, degrees (226.540, the paper's site).
    pub azimuth_deg: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScenarioRlg {
    /// Scale factor Q, arcsec/pulse (0.466).
    pub scale_factor_arcsec_per_pulse: f64,
    /// Sensitive-axis elevation θ, degrees (30).
    pub sensitive_axis_elevation_deg: f64,
    /// Encoder angle ψ of the axis' horizontal projection, degrees (0).
    pub axis_azimuth_offset_deg: f64,
    /// Counter width, bits (32).
    pub counter_width_bits: u32,
    /// Constant gyro bias, °/h (0).
    pub bias_deg_per_h: f64,
    /// Angle random walk N, °/√h (0).
    pub angle_random_walk_deg_per_sqrt_h: f64,
    /// Bias instability (first-order Gauss–Markov), 1σ, °/h (0).
    pub bias_instability_deg_per_h: f64,
    /// Correlation time of the bias instability, s (100).
    pub bias_instability_correlation_s: f64,
    /// Rate random walk K, °/h/√h (0): the bias wanders as a random walk, its Allan
    /// deviation K·√(τ/3).
    pub rate_random_walk_deg_per_h_per_sqrt_h: f64,
    /// Scale-factor error, ppm (0): the true Q differs from the nominal one.
    pub scale_factor_error_ppm: f64,
    /// Write the ARW into session.toml so the solver uses it rather than estimating (false).
    pub declare_arw_in_session: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScenarioTurntable {
    /// Commanded rate magnitude, °/s (10).
    pub rate_dps: f64,
    /// `"cw"` (encoder angle increasing) or `"ccw"` ("cw").
    pub direction: Direction,
    /// Acceleration from rest, °/s² (20).
    pub acceleration_dps2: f64,
    /// Settling time at rate before recording, s (1).
    pub settle_s: f64,
    /// Rate ripple amplitude, °/s (0).
    pub rate_ripple_dps: f64,
    /// Rate ripple frequency, Hz (1).
    pub rate_ripple_hz: f64,
    /// Axis tilt from the vertical (level error), arcsec (0).
    pub tilt_arcsec: f64,
    /// Direction the axis tilts towards, degrees from north in the α sense (0).
    pub tilt_azimuth_deg: f64,
    /// Write the tilt into session.toml as `[tilt]` (in the encoder frame, source
    /// "simulator") so the solver compensates it (true); false leaves it unmeasured.
    pub declare_tilt_in_session: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScenarioEncoder {
    /// Resolution (one count), arcsec (0: continuous).
    pub resolution_arcsec: f64,
    /// White reading noise, 1σ, arcsec (0).
    pub noise_arcsec: f64,
    /// Periodic error f(α), arcsec, measured minus true (none).
    pub error: EncoderError,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScenarioSampling {
    /// Sample period Δt, s (0.001).
    pub period_s: f64,
    /// Recorded duration, s (600).
    pub duration_s: f64,
    /// Random seed (1). The same scenario and seed give the same session, bit for bit.
    pub seed: u64,
}

// The bench's numbers default to `BenchParams::default()`, the one set shared with the `sim`
// device; only what the device bench lacks is defaulted here.

impl Default for ScenarioSite {
    fn default() -> Self {
        let b = BenchParams::default();
        ScenarioSite {
            latitude_deg: b.latitude_deg,
            azimuth_deg: b.azimuth_deg,
        }
    }
}

impl Default for ScenarioRlg {
    fn default() -> Self {
        let b = BenchParams::default();
        ScenarioRlg {
            scale_factor_arcsec_per_pulse: b.scale_factor_arcsec_per_pulse,
            sensitive_axis_elevation_deg: b.sensitive_axis_elevation_deg,
            axis_azimuth_offset_deg: b.axis_azimuth_offset_deg,
            counter_width_bits: 32,
            bias_deg_per_h: b.bias_deg_per_h,
            angle_random_walk_deg_per_sqrt_h: b.angle_random_walk_deg_per_sqrt_h,
            bias_instability_deg_per_h: 0.0,
            bias_instability_correlation_s: 100.0,
            rate_random_walk_deg_per_h_per_sqrt_h: 0.0,
            scale_factor_error_ppm: b.scale_factor_error_ppm,
            declare_arw_in_session: false,
        }
    }
}

impl Default for ScenarioTurntable {
    fn default() -> Self {
        ScenarioTurntable {
            rate_dps: 10.0,
            direction: Direction::Cw,
            acceleration_dps2: 20.0,
            settle_s: 1.0,
            rate_ripple_dps: 0.0,
            rate_ripple_hz: 1.0,
            tilt_arcsec: BenchParams::default().level_tilt_arcsec,
            tilt_azimuth_deg: BenchParams::default().level_tilt_azimuth_deg,
            declare_tilt_in_session: true,
        }
    }
}

impl Default for ScenarioEncoder {
    fn default() -> Self {
        let b = BenchParams::default();
        ScenarioEncoder {
            resolution_arcsec: b.encoder_resolution_arcsec,
            noise_arcsec: b.encoder_noise_arcsec,
            error: b.encoder_error,
        }
    }
}

impl Default for ScenarioSampling {
    fn default() -> Self {
        ScenarioSampling {
            period_s: 0.001,
            duration_s: 600.0,
            seed: DEFAULT_SEED,
        }
    }
}

impl Scenario {
    /// Read a scenario file; errors name the file, line and key.
    pub fn read(path: &Path) -> Result<Self, InputError> {
        read_toml_checked(path, |s: &Scenario| s.validate(path))
    }

    /// Range checks (`origin` names the file or flag the values came from).
    pub fn validate(&self, origin: &Path) -> Result<(), InputError> {
        let p = origin;
        check_latitude(p, "site.latitude_deg", self.site.latitude_deg)?;
        check_range(
            p,
            "site.azimuth_deg",
            self.site.azimuth_deg,
            -360.0,
            720.0,
            "deg",
        )?;
        let r = &self.rlg;
        check_range(
            p,
            "rlg.scale_factor_arcsec_per_pulse",
            r.scale_factor_arcsec_per_pulse,
            1e-6,
            1e3,
            "arcsec/pulse",
        )?;
        check_range(
            p,
            "rlg.sensitive_axis_elevation_deg",
            r.sensitive_axis_elevation_deg,
            1.0,
            89.0,
            "deg",
        )?;
        check_range(
            p,
            "rlg.axis_azimuth_offset_deg",
            r.axis_azimuth_offset_deg,
            -360.0,
            360.0,
            "deg",
        )?;
        check_range(
            p,
            "rlg.counter_width_bits",
            r.counter_width_bits as f64,
            8.0,
            64.0,
            "bits",
        )?;
        check_range(
            p,
            "rlg.bias_deg_per_h",
            r.bias_deg_per_h,
            -1e4,
            1e4,
            "deg/h",
        )?;
        check_range(
            p,
            "rlg.angle_random_walk_deg_per_sqrt_h",
            r.angle_random_walk_deg_per_sqrt_h,
            0.0,
            10.0,
            "deg/sqrt(h)",
        )?;
        check_range(
            p,
            "rlg.bias_instability_deg_per_h",
            r.bias_instability_deg_per_h,
            0.0,
            1e3,
            "deg/h",
        )?;
        check_range(
            p,
            "rlg.bias_instability_correlation_s",
            r.bias_instability_correlation_s,
            1e-3,
            1e7,
            "s",
        )?;
        check_range(
            p,
            "rlg.rate_random_walk_deg_per_h_per_sqrt_h",
            r.rate_random_walk_deg_per_h_per_sqrt_h,
            0.0,
            100.0,
            "deg/h/sqrt(h)",
        )?;
        check_range(
            p,
            "rlg.scale_factor_error_ppm",
            r.scale_factor_error_ppm,
            -1e5,
            1e5,
            "ppm",
        )?;
        let t = &self.turntable;
        check_range(p, "turntable.rate_dps", t.rate_dps, 1e-3, 3600.0, "deg/s")?;
        check_range(
            p,
            "turntable.acceleration_dps2",
            t.acceleration_dps2,
            1e-3,
            1e5,
            "deg/s^2",
        )?;
        check_range(p, "turntable.settle_s", t.settle_s, 0.0, 3600.0, "s")?;
        check_range(
            p,
            "turntable.rate_ripple_dps",
            t.rate_ripple_dps,
            0.0,
            t.rate_dps * 0.5,
            "deg/s (at most half the rate)",
        )?;
        check_range(
            p,
            "turntable.rate_ripple_hz",
            t.rate_ripple_hz,
            0.0,
            1e3,
            "Hz",
        )?;
        check_range(
            p,
            "turntable.tilt_arcsec",
            t.tilt_arcsec,
            0.0,
            // A lean the session is told of is held to the session's limit.
            if t.declare_tilt_in_session {
                crate::session::MAX_TILT_ARCSEC
            } else {
                36000.0
            },
            "arcsec",
        )?;
        check_range(
            p,
            "turntable.tilt_azimuth_deg",
            t.tilt_azimuth_deg,
            -360.0,
            360.0,
            "deg",
        )?;
        let e = &self.encoder;
        check_range(
            p,
            "encoder.resolution_arcsec",
            e.resolution_arcsec,
            0.0,
            3600.0,
            "arcsec",
        )?;
        check_range(
            p,
            "encoder.noise_arcsec",
            e.noise_arcsec,
            0.0,
            3600.0,
            "arcsec",
        )?;
        e.error
            .validate()
            .map_err(|m| InputError::key(p, "encoder.error", m))?;
        let s = &self.sampling;
        check_range(p, "sampling.period_s", s.period_s, 1e-5, 10.0, "s")?;
        check_range(
            p,
            "sampling.duration_s",
            s.duration_s,
            s.period_s * 2.0,
            30.0 * 86400.0,
            "s",
        )?;
        let per_sample_deg = t.rate_dps * s.period_s;
        if per_sample_deg >= 90.0 {
            return Err(InputError::key(
                p,
                "sampling.period_s",
                format!("the table turns {per_sample_deg}° per sample; it must be well under 90°"),
            ));
        }
        Ok(())
    }

    /// The bench physics this scenario describes (the turntable's motion and the bias
    /// instability stay with the [`Simulator`]).
    pub fn bench_params(&self) -> BenchParams {
        BenchParams {
            latitude_deg: self.site.latitude_deg,
            azimuth_deg: self.site.azimuth_deg,
            sensitive_axis_elevation_deg: self.rlg.sensitive_axis_elevation_deg,
            axis_azimuth_offset_deg: self.rlg.axis_azimuth_offset_deg,
            scale_factor_arcsec_per_pulse: self.rlg.scale_factor_arcsec_per_pulse,
            scale_factor_error_ppm: self.rlg.scale_factor_error_ppm,
            bias_deg_per_h: self.rlg.bias_deg_per_h,
            angle_random_walk_deg_per_sqrt_h: self.rlg.angle_random_walk_deg_per_sqrt_h,
            level_tilt_arcsec: self.turntable.tilt_arcsec,
            level_tilt_azimuth_deg: self.turntable.tilt_azimuth_deg,
            encoder_error: self.encoder.error.clone(),
            encoder_resolution_arcsec: self.encoder.resolution_arcsec,
            encoder_noise_arcsec: self.encoder.noise_arcsec,
        }
    }

    /// Number of recorded samples (rows of samples.csv).
    pub fn sample_count(&self) -> usize {
        (self.sampling.duration_s / self.sampling.period_s).round() as usize + 1
    }

    /// The `session.toml` a simulated session gets: the minimal contract plus the truth.
    pub fn session_meta(&self) -> SessionMeta {
        SessionMeta {
            site: SiteMeta {
                latitude_deg: self.site.latitude_deg,
                reference_azimuth_deg: Some(self.site.azimuth_deg),
            },
            rlg: RlgMeta {
                scale_factor_arcsec_per_pulse: self.rlg.scale_factor_arcsec_per_pulse,
                sensitive_axis_elevation_deg: self.rlg.sensitive_axis_elevation_deg,
                axis_azimuth_offset_deg: Some(self.rlg.axis_azimuth_offset_deg),
                counter_width_bits: Some(self.rlg.counter_width_bits),
                angle_random_walk_deg_per_sqrt_h: self
                    .rlg
                    .declare_arw_in_session
                    .then_some(self.rlg.angle_random_walk_deg_per_sqrt_h),
            },
            sampling: SamplingMeta {
                period_s: self.sampling.period_s,
            },
            encoder: Some(EncoderMeta {
                resolution_arcsec: Some(self.encoder.resolution_arcsec),
                noise_arcsec: Some(self.encoder.noise_arcsec),
                simulated_error: (!self.encoder.error.is_zero())
                    .then(|| self.encoder.error.clone()),
            }),
            run: Some(RunMeta {
                source: Some("simulate".into()),
                rate_dps: Some(self.turntable.rate_dps),
                direction: Some(self.turntable.direction.as_str().into()),
                seed: Some(self.sampling.seed),
                complete: Some(true),
                software_version: Some(env!("CARGO_PKG_VERSION").into()),
                ..RunMeta::default()
            }),
            tilt: self.declared_tilt(),
            characterization: None,
        }
    }

    /// The `[tilt]` of the session: the lean towards `tilt_azimuth_deg` (from north) is
    /// towards encoder angle `tilt_azimuth_deg − φ`.
    fn declared_tilt(&self) -> Option<TiltMeta> {
        let t = &self.turntable;
        if !t.declare_tilt_in_session || t.tilt_arcsec == 0.0 {
            return None;
        }
        let beta = (t.tilt_azimuth_deg - self.site.azimuth_deg).to_radians();
        Some(TiltMeta {
            x_arcsec: t.tilt_arcsec * beta.cos(),
            y_arcsec: t.tilt_arcsec * beta.sin(),
            source: TiltSource::Simulator,
            measured_utc: None,
        })
    }
}

/// One simulated sample, with the truth alongside what the bench would see.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimSample {
    /// Time since the start of recording, s.
    pub t_s: f64,
    /// True table angle α, degrees (unwrapped).
    pub true_angle_deg: f64,
    /// Encoder reading α′, degrees (unwrapped, quantized).
    pub encoder_angle_deg: f64,
    /// Pulses counted since the previous sample (0 on the first).
    pub counts: i64,
    /// The raw hardware counter, wrapped to the counter width.
    pub counter_raw: u64,
    /// The zero pulse (true angle crossing a multiple of 360°) fell in this sample interval.
    pub zero_pulse: bool,
    /// True table rate at this instant, °/s (signed).
    pub rate_dps: f64,
}

impl SimSample {
    /// What `samples.csv` holds.
    pub fn sample(&self) -> Sample {
        Sample {
            t_s: self.t_s,
            angle_deg: self.encoder_angle_deg,
            counts: self.counts,
        }
    }
}

/// Trajectory of the true table angle: accelerate from rest at α = 0, reach the rate, settle,
/// then hold the rate with ripple.
#[derive(Debug, Clone, Copy)]
pub struct Trajectory {
    sign: f64,
    rate_rad_s: f64,
    accel_rad_s2: f64,
    accel_time_s: f64,
    ripple_rad_s: f64,
    ripple_omega: f64,
    /// Absolute time (from rest) at which recording starts.
    pub record_start_s: f64,
}

impl Trajectory {
    pub fn new(t: &ScenarioTurntable) -> Self {
        let rate = t.rate_dps.to_radians();
        let accel = t.acceleration_dps2.to_radians();
        let accel_time = rate / accel;
        Trajectory {
            sign: t.direction.sign(),
            rate_rad_s: rate,
            accel_rad_s2: accel,
            accel_time_s: accel_time,
            ripple_rad_s: t.rate_ripple_dps.to_radians(),
            ripple_omega: TAU * t.rate_ripple_hz,
            record_start_s: accel_time + t.settle_s,
        }
    }

    /// True angle α (rad) and rate (rad/s) at absolute time `t` (s from rest).
    pub fn at(&self, t: f64) -> (f64, f64) {
        if t <= self.accel_time_s {
            let a = 0.5 * self.accel_rad_s2 * t * t;
            return (self.sign * a, self.sign * self.accel_rad_s2 * t);
        }
        let tc = t - self.accel_time_s;
        let a0 = 0.5 * self.accel_rad_s2 * self.accel_time_s * self.accel_time_s;
        let mut a = a0 + self.rate_rad_s * tc;
        let mut w = self.rate_rad_s;
        if self.ripple_rad_s > 0.0 && self.ripple_omega > 0.0 {
            // Ripple starts at zero phase when the rate is reached: ∫R sin(Ωr t) = R(1−cos)/Ωr.
            let (s, c) = (self.ripple_omega * tc).sin_cos();
            a += self.ripple_rad_s * (1.0 - c) / self.ripple_omega;
            w += self.ripple_rad_s * s;
        }
        (self.sign * a, self.sign * w)
    }
}

/// Streams the recorded samples of a scenario.
pub struct Simulator {
    scenario: Scenario,
    traj: Trajectory,
    rng: ChaCha8Rng,
    counter: RlgCounter,
    n_total: usize,
    i: usize,
    dt: f64,
    // Physics (shared with the `sim` device).
    gyro: GyroModel,
    encoder: EncoderModel,
    arw_step_rad: f64,
    // Bias instability (first-order Gauss–Markov), rad/s.
    gm_state_rad_s: f64,
    gm_decay: f64,
    gm_drive: f64,
    // Rate random walk: the wandering bias (rad/s) and its step per sample (rad/s).
    rrw_state_rad_s: f64,
    rrw_step_rad_s: f64,
    // State at the previous sample.
    prev_abs_t: f64,
    prev_alpha: f64,
    /// Whole turns in `prev_alpha`, `⌊α/2π⌋`: the zero pulse is its change.
    prev_turn: f64,
    /// `e^{iα/2}` of the true angle, carried from sample to sample: the Earth term's mid
    /// angle and the encoder error's `e^{iα}` without a sine and cosine each per sample.
    half: HalfAngle,
}

impl Simulator {
    /// Prepare a run; spins the table up through acceleration and settling (not recorded).
    pub fn new(scenario: &Scenario) -> Self {
        let sc = scenario.clone();
        let mut rng = ChaCha8Rng::seed_from_u64(sc.sampling.seed);
        let params = sc.bench_params();
        let gyro = GyroModel::new(&params);
        let dt = sc.sampling.period_s;
        let tau = sc.rlg.bias_instability_correlation_s;
        let gm_decay = (-dt / tau).exp();
        let gm_sigma = sc.rlg.bias_instability_deg_per_h.to_radians() / S_PER_H;
        let gm_state = gm_sigma * rng.sample::<f64, _>(StandardNormal);
        let counter = RlgCounter::new(
            sc.rlg.scale_factor_arcsec_per_pulse,
            sc.rlg.counter_width_bits,
            rng.random::<f64>(),
            rng.random::<u64>(),
        );
        let traj = Trajectory::new(&sc.turntable);
        let mut sim = Simulator {
            n_total: sc.sample_count(),
            traj,
            rng,
            counter,
            i: 0,
            dt,
            gyro,
            encoder: EncoderModel::new(&params),
            arw_step_rad: gyro.arw_step_rad(dt),
            gm_state_rad_s: gm_state,
            gm_decay,
            gm_drive: gm_sigma * (1.0 - gm_decay * gm_decay).sqrt(),
            rrw_state_rad_s: 0.0,
            rrw_step_rad_s: sc.rlg.rate_random_walk_deg_per_h_per_sqrt_h.to_radians()
                / S_PER_H.powf(1.5)
                * dt.sqrt(),
            prev_abs_t: 0.0,
            prev_alpha: 0.0,
            prev_turn: 0.0,
            half: HalfAngle::new(),
            scenario: sc,
        };
        sim.spin_up();
        sim
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// [`Simulator::new`], then keep turning (unrecorded) after the settling until the zero
    /// pulse (the true angle crossing a multiple of 360°): the first recorded sample is the
    /// first one past it, within one sample's travel, so a duration of whole revolutions
    /// records whole revolutions from the zero reference. `None` if no zero pulse comes within
    /// 1.5 revolutions at the scenario's rate (a rate too small for the sample period).
    pub fn new_at_zero_pulse(scenario: &Scenario) -> Option<Self> {
        let mut sim = Self::new(scenario);
        let per_rev = 360.0 / (scenario.turntable.rate_dps * sim.dt);
        let max_steps = (1.5 * per_rev).ceil();
        if !(max_steps.is_finite() && max_steps < 1e10) {
            return None;
        }
        let start = sim.prev_abs_t;
        for k in 1..=max_steps as u64 {
            let t = start + k as f64 * sim.dt;
            if sim.step_to(t).3 {
                sim.traj.record_start_s = t;
                return Some(sim);
            }
        }
        None
    }

    /// Run the unrecorded acceleration and settling, in steps of one sample period.
    fn spin_up(&mut self) {
        let start = self.traj.record_start_s;
        let steps = (start / self.dt).ceil() as usize;
        let first_step = start - steps as f64 * self.dt;
        // Begin slightly before rest so the recorded samples fall on t = k·Δt exactly.
        self.prev_abs_t = first_step.min(0.0);
        self.prev_alpha = self.traj.at(self.prev_abs_t.max(0.0)).0;
        self.prev_turn = (self.prev_alpha / TAU).floor();
        for k in 1..=steps {
            let t = first_step + k as f64 * self.dt;
            self.step_to(t);
        }
    }

    /// Advance the physics to absolute time `t`; returns (α, rate, counts, zero pulse).
    #[inline]
    fn step_to(&mut self, t: f64) -> (f64, f64, i64, bool) {
        let (alpha, rate) = self.traj.at(t.max(0.0));
        let dt = t - self.prev_abs_t;
        let mid = self.half.mid(self.prev_alpha, alpha);
        let mut dg = self
            .gyro
            .increment_from_mid_rad(self.prev_alpha, alpha, dt, mid);
        if self.gm_drive > 0.0 {
            dg += self.gm_state_rad_s * dt;
            self.gm_state_rad_s = self.gm_decay * self.gm_state_rad_s
                + self.gm_drive * self.rng.sample::<f64, _>(StandardNormal);
        }
        if self.rrw_step_rad_s > 0.0 {
            dg += self.rrw_state_rad_s * dt;
            self.rrw_state_rad_s += gaussian(self.rrw_step_rad_s, &mut self.rng);
        }
        dg += gaussian(self.arw_step_rad, &mut self.rng);
        let counts = self.counter.advance(dg);
        let turn = (alpha / TAU).floor();
        let zero_pulse = turn != self.prev_turn;
        self.prev_turn = turn;
        self.prev_abs_t = t;
        self.prev_alpha = alpha;
        (alpha, rate, counts, zero_pulse)
    }

    /// Write the whole run as a session directory; returns the number of samples.
    pub fn write_session(self, dir: &Path) -> Result<usize, InputError> {
        let mut meta = self.scenario.session_meta();
        // Marked complete only once every sample is written.
        if let Some(run) = meta.run.as_mut() {
            run.complete = Some(false);
        }
        let mut w = SessionWriter::create(dir, &meta)?;
        let mut n = 0;
        for s in self {
            w.push(&s.sample())
                .map_err(|e| InputError::file(dir, format!("cannot write samples: {e}")))?;
            n += 1;
        }
        if let Some(run) = meta.run.as_mut() {
            run.complete = Some(true);
        }
        w.finish(Some(&meta))
            .map_err(|e| InputError::file(dir, format!("cannot finish the session: {e}")))?;
        Ok(n)
    }
}

impl Iterator for Simulator {
    type Item = SimSample;

    fn next(&mut self) -> Option<SimSample> {
        if self.i >= self.n_total {
            return None;
        }
        let t_rec = self.i as f64 * self.dt;
        let (alpha, rate, counts, zero_pulse) = if self.i == 0 {
            let (a, w) = self.traj.at(self.traj.record_start_s);
            (a, w, 0, false)
        } else {
            self.step_to(self.traj.record_start_s + t_rec)
        };
        self.i += 1;
        // After a step, the carried phasor is at α; the first sample's is taken exactly.
        let enc = match self.half.end() {
            Some(e1) if self.i > 1 => self.encoder.read_with_unit_rad(alpha, e1, &mut self.rng),
            _ => self.encoder.read_rad(alpha, &mut self.rng),
        };
        Some(SimSample {
            t_s: t_rec,
            true_angle_deg: alpha.to_degrees(),
            encoder_angle_deg: enc.to_degrees(),
            counts,
            counter_raw: self.counter.raw(),
            zero_pulse,
            rate_dps: rate.to_degrees(),
        })
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let left = self.n_total - self.i;
        (left, Some(left))
    }
}

/// A scenario is a sample source that regenerates its samples on every pass, bit for bit:
/// solvers can stream a day-long simulated session without holding it in memory or on disk.
impl crate::session::SampleSource for Scenario {
    type Iter<'a> = std::iter::Map<Simulator, fn(SimSample) -> Result<Sample, InputError>>;
    fn pass(&self) -> Result<Self::Iter<'_>, InputError> {
        fn to_sample(s: SimSample) -> Result<Sample, InputError> {
            Ok(s.sample())
        }
        Ok(Simulator::new(self).map(to_sample as fn(SimSample) -> _))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::counter::wrap_delta;
    use crate::model::{EARTH_RATE_RAD_PER_S, RAD_PER_ARCSEC};

    fn quiet(duration_s: f64) -> Scenario {
        let mut s = Scenario::default();
        s.sampling.duration_s = duration_s;
        s
    }

    #[test]
    fn deterministic_for_a_seed() {
        let mut s = quiet(2.0);
        s.rlg.angle_random_walk_deg_per_sqrt_h = 0.01;
        let a: Vec<_> = Simulator::new(&s).collect();
        let b: Vec<_> = Simulator::new(&s).collect();
        assert_eq!(a, b);
        s.sampling.seed = 2;
        let c: Vec<_> = Simulator::new(&s).collect();
        assert_ne!(a, c);
    }

    #[test]
    fn rate_and_counts_follow_the_table() {
        let s = quiet(10.0);
        let v: Vec<_> = Simulator::new(&s).collect();
        assert_eq!(v.len(), 10_001);
        assert_eq!(v[0].counts, 0);
        // Eq. (2): G = Δα sinθ + ω sinL sinθ T + (ω cosL cosθ / Ω)[sin(α1+φ) − sin(α0+φ)].
        let total: i64 = v.iter().map(|s| s.counts).sum();
        let (a0, a1) = (
            v[0].true_angle_deg.to_radians(),
            v[10_000].true_angle_deg.to_radians(),
        );
        let (lat, th, phi) = (
            28.2f64.to_radians(),
            30f64.to_radians(),
            226.54f64.to_radians(),
        );
        let w = EARTH_RATE_RAD_PER_S;
        let g = (a1 - a0) * th.sin()
            + w * lat.sin() * th.sin() * 10.0
            + w * lat.cos() * th.cos() / 10f64.to_radians() * ((a1 + phi).sin() - (a0 + phi).sin());
        let expected = g / (0.466 * RAD_PER_ARCSEC);
        assert!(
            (total as f64 - expected).abs() <= 1.0,
            "{total} vs {expected}"
        );
        let span = v.last().unwrap().true_angle_deg - v[0].true_angle_deg;
        assert!((span - 100.0).abs() < 1e-9);
        assert!(v.iter().all(|x| (x.rate_dps - 10.0).abs() < 1e-12));
    }

    #[test]
    fn ccw_turns_the_angle_down_and_the_counts_negative() {
        let mut s = quiet(1.0);
        s.turntable.direction = Direction::Ccw;
        let v: Vec<_> = Simulator::new(&s).collect();
        assert!(v
            .windows(2)
            .all(|w| w[1].encoder_angle_deg < w[0].encoder_angle_deg));
        assert!(v[1..].iter().all(|x| x.counts < 0));
    }

    #[test]
    fn raw_counter_wraps_and_deltas_recover_counts() {
        let mut s = quiet(5.0);
        s.rlg.counter_width_bits = 16;
        let v: Vec<_> = Simulator::new(&s).collect();
        assert!(v.iter().all(|x| x.counter_raw < 1 << 16));
        let wrapped = v.windows(2).any(|w| w[1].counter_raw < w[0].counter_raw);
        assert!(
            wrapped,
            "5 s at 38.6 pulses/ms (193 k pulses) must wrap a 16-bit counter"
        );
        for w in v.windows(2) {
            assert_eq!(
                wrap_delta(w[0].counter_raw, w[1].counter_raw, 16),
                w[1].counts
            );
        }
    }

    #[test]
    fn one_zero_pulse_per_revolution() {
        let s = quiet(72.0); // two revolutions at 10°/s
        let pulses = Simulator::new(&s).filter(|x| x.zero_pulse).count();
        assert_eq!(pulses, 2);
    }

    #[test]
    fn recording_can_start_at_the_zero_pulse() {
        for dir in [Direction::Cw, Direction::Ccw] {
            let mut s = quiet(36.0);
            s.turntable.direction = dir;
            let v: Vec<_> = Simulator::new_at_zero_pulse(&s).unwrap().collect();
            let step = 10.0 * s.sampling.period_s;
            let (a0, a1) = (v[0].true_angle_deg, v.last().unwrap().true_angle_deg);
            // Just past a multiple of 360° in the direction of rotation, within one sample.
            let past = (dir.sign() * a0).rem_euclid(360.0);
            assert!(past <= step + 1e-9, "{dir:?}: first angle {a0}");
            assert!(
                a0.abs() > 300.0,
                "{dir:?}: the zero pulse after the settling: {a0}"
            );
            // 36 s at 10 °/s: one revolution.
            assert!(
                ((a1 - a0).abs() - 360.0).abs() < 1e-9,
                "{dir:?}: {a0} → {a1}"
            );
            // Only the end pulse falls inside the recording.
            assert_eq!(v.iter().filter(|x| x.zero_pulse).count(), 1, "{dir:?}");
        }
    }

    #[test]
    fn encoder_reads_true_plus_error() {
        let mut s = quiet(3.0);
        s.encoder.error = EncoderError::paper_eq12();
        for x in Simulator::new(&s) {
            let f = s.encoder.error.error_arcsec(x.true_angle_deg.to_radians());
            let got = (x.encoder_angle_deg - x.true_angle_deg) * 3600.0;
            assert!((got - f).abs() < 1e-6, "{got} vs {f}");
        }
    }

    #[test]
    fn ripple_is_seen_by_both_gyro_and_encoder() {
        let mut s = quiet(2.0);
        s.turntable.rate_ripple_dps = 1.0;
        s.turntable.rate_ripple_hz = 2.0;
        let v: Vec<_> = Simulator::new(&s).collect();
        let rates: Vec<f64> = v.iter().map(|x| x.rate_dps).collect();
        let max = rates.iter().cloned().fold(f64::MIN, f64::max);
        let min = rates.iter().cloned().fold(f64::MAX, f64::min);
        assert!(max > 10.9 && min < 9.1, "{min}..{max}");
        // Counts track the encoder increments (·sinθ/Q) within a pulse plus the Earth term.
        for w in v.windows(2).skip(1) {
            let d_enc_arcsec = (w[1].encoder_angle_deg - w[0].encoder_angle_deg) * 3600.0;
            let pulses = d_enc_arcsec * 0.5 / 0.466;
            assert!((w[1].counts as f64 - pulses).abs() < 1.5);
        }
    }

    #[test]
    fn scenario_files_reject_unknown_keys_with_line() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("sc.toml");
        std::fs::write(&p, "[turntable]\nrate_dps = 10.0\nspeed = 3\n").unwrap();
        let e = Scenario::read(&p).unwrap_err();
        assert_eq!(e.line, Some(3), "{e}");
        assert_eq!(e.key.as_deref(), Some("speed"));
        std::fs::write(&p, "[turntable]\nrate_dps = -1.0\n").unwrap();
        let e = Scenario::read(&p).unwrap_err();
        assert_eq!(e.key.as_deref(), Some("turntable.rate_dps"), "{e}");
        std::fs::write(&p, "[encoder.error]\na0_arcsec = 1.0\nharmonics = [{ k = 1, sin_arcsec = 1.0, cos_arcsec = 0.0 }]\n").unwrap();
        let sc = Scenario::read(&p).unwrap();
        assert_eq!(sc.encoder.error.harmonics.len(), 1);
    }
}
