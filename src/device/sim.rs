//! The `sim` devices: a simulated bench (turntable + encoder + RLG, eq. 1 of docs/physics.md) behind
//! the same [`Turntable`] and [`RlgSource`] traits, with fault injection.
//!
//! The physics is a small internal step ([`BenchPhysics`]): the table ramps to the commanded
//! rate at `max_accel_dps2`; the RLG increment (eq. 1 integrated exactly over each step, the
//! rate linear in α within a step), the ARW, the counter ⌊G/Q⌋ and the encoder reading α + f(α)
//! are the core simulator's ([`crate::model::GyroModel`], [`crate::model::RlgCounter`],
//! [`crate::model::EncoderModel`]), with the bench numbers of [`bench_params`]. Frames go
//! through the real CAN encoding and [`RlgDecoder`], so drops, duplicates, reorders and
//! counter wrap exercise the real code.
//!
//! Fault behaviour (see [`FaultConfig`]):
//! - dropped / duplicated / reordered frames: discarded by the decoder and counted in
//!   [`RlgSource::stats`]; counts across a gap are kept whole (the counter is cumulative);
//! - stall: the table stays at rest; the acquisition loop fails with `DeviceFault` after
//!   `settle_timeout_s` and commands stop;
//! - Modbus exception on a register: every operation touching it fails with `DeviceFault`
//!   naming the register;
//! - disconnect after N s (sim time): every call fails with `Disconnected`; the simulated
//!   controller's watchdog stops the table at that moment;
//! - latency jitter: each turntable call is delayed by U(0, jitter) of wall time and each RLG
//!   timestamp is late by U(0, jitter);
//! - garbage bytes: only on serial links of the virtual hardware (see `virtual_hw`).

use super::file::{DeviceFile, FaultConfig, FrameLayout, SimClock, SimConfig};
use super::rlg::can_frame::{CanFrame, RlgDecoder};
use super::rlg::counter::StreamStats;
use super::{
    BoxError, Direction, ErrorKind, GenericError, Identity, RlgSample, RlgSource, SyncMode,
    Turntable, TurntableLimits, TurntableStatus,
};
use async_trait::async_trait;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use crate::model::{gaussian, BenchParams, EncoderModel, GyroModel, RlgCounter};

/// Fault bit set in `TurntableStatus::faults` by the simulated controller when stalled.
pub const FAULT_STALL: u16 = 0x0001;
/// Status bit (RLG frame) set when the simulated RLG sees the table not at rate.
pub const RLG_STATUS_OK: u8 = 0x01;

/// One step of the simulated bench.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimTick {
    /// Sample number from 0.
    pub seq: u64,
    /// Simulated time at the end of the step, s.
    pub t_s: f64,
    /// True table angle, degrees, unwrapped.
    pub true_angle_deg: f64,
    /// Encoder reading α + f(α), degrees in [0, 360).
    pub encoder_angle_deg: f64,
    /// ⌊G/Q⌋ plus the configured start value (not masked).
    pub counter_total: i64,
    /// True when the encoder crossed its zero during this step.
    pub zero_pulse: bool,
}

/// The bench physics a `[sim]` table describes. Its defaults are [`BenchParams::default`];
/// `tilt_deg` is the sensitive-axis elevation θ; the level error is `axis_lean_*`.
pub fn bench_params(cfg: &SimConfig) -> BenchParams {
    BenchParams {
        latitude_deg: cfg.latitude_deg,
        azimuth_deg: cfg.azimuth_deg,
        sensitive_axis_elevation_deg: cfg.tilt_deg,
        scale_factor_arcsec_per_pulse: cfg.scale_arcsec_per_count,
        angle_random_walk_deg_per_sqrt_h: cfg.arw_deg_per_sqrt_h,
        encoder_error: cfg.encoder.clone(),
        level_tilt_arcsec: cfg.axis_lean_arcsec,
        level_tilt_azimuth_deg: cfg.axis_lean_azimuth_deg,
        ..BenchParams::default()
    }
}

/// The bench physics.
#[derive(Debug, Clone)]
pub struct BenchPhysics {
    gyro: GyroModel,
    encoder: EncoderModel,
    /// 1σ of the ARW increment per step, rad.
    arw_step_rad: f64,
    max_accel_dps2: f64,
    dt_s: f64,
    t_s: f64,
    angle_deg: f64,
    rate_dps: f64,
    target_dps: f64,
    /// Not masked (64 bits): the frame encoding wraps it at the layout's width.
    counter: RlgCounter,
    seq: u64,
    zero_seen: bool,
    stall: bool,
    rng: ChaCha8Rng,
}

impl BenchPhysics {
    pub fn new(cfg: &SimConfig, max_accel_dps2: f64, sample_rate_hz: f64, stall: bool) -> Self {
        let params = bench_params(cfg);
        let gyro = GyroModel::new(&params);
        let dt_s = 1.0 / sample_rate_hz;
        Self {
            gyro,
            encoder: EncoderModel::new(&params),
            arw_step_rad: gyro.arw_step_rad(dt_s),
            max_accel_dps2,
            dt_s,
            t_s: 0.0,
            angle_deg: cfg.initial_angle_deg,
            rate_dps: 0.0,
            target_dps: 0.0,
            counter: RlgCounter::new(
                params.scale_factor_arcsec_per_pulse,
                64,
                0.0,
                cfg.counter_start_raw,
            ),
            seq: 0,
            zero_seen: false,
            stall,
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
        }
    }

    /// Encoder error f(α), arcsec.
    pub fn encoder_error_arcsec(&self, angle_rad: f64) -> f64 {
        self.encoder.error().error_arcsec(angle_rad)
    }

    /// The encoder reading α + f(α) for a true angle, degrees, unwrapped.
    fn read_encoder_deg(&self, true_deg: f64) -> f64 {
        self.encoder
            .read_noise_free_rad(true_deg.to_radians())
            .to_degrees()
    }

    /// The encoder reading α + f(α) now, degrees in [0, 360).
    pub fn encoder_angle_deg(&self) -> f64 {
        super::wrap_deg(self.read_encoder_deg(self.angle_deg))
    }

    pub fn t_s(&self) -> f64 {
        self.t_s
    }

    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// Set the ramp acceleration, deg/s².
    pub fn set_accel(&mut self, accel_dps2: f64) {
        self.max_accel_dps2 = accel_dps2;
    }

    pub fn accel_dps2(&self) -> f64 {
        self.max_accel_dps2
    }

    /// Set the signed target rate (positive = CW).
    pub fn set_target(&mut self, rate_dps: f64) {
        self.target_dps = rate_dps;
    }

    pub fn target_dps(&self) -> f64 {
        self.target_dps
    }

    pub fn status(&self) -> TurntableStatus {
        TurntableStatus {
            rate_dps: self.rate_dps,
            angle_deg: self.encoder_angle_deg(),
            zero_pulse_seen: self.zero_seen,
            faults: if self.stall && self.target_dps != 0.0 {
                FAULT_STALL
            } else {
                0
            },
        }
    }

    /// Advance one sample period.
    pub fn step(&mut self) -> SimTick {
        let dt = self.dt_s;
        let r0 = self.rate_dps;
        let r1 = if self.stall {
            0.0
        } else {
            let dv = self.max_accel_dps2 * dt;
            r0 + (self.target_dps - r0).clamp(-dv, dv)
        };
        let a0 = self.angle_deg;
        let da = 0.5 * (r0 + r1) * dt;
        let a1 = a0 + da;
        let dg = self
            .gyro
            .increment_rad(a0.to_radians(), a1.to_radians(), dt)
            + gaussian(self.arw_step_rad, &mut self.rng);
        self.counter.advance(dg);
        let e0 = self.read_encoder_deg(a0);
        let e1 = self.read_encoder_deg(a1);
        let zero_pulse = (e0 / 360.0).floor() != (e1 / 360.0).floor();
        self.zero_seen |= zero_pulse;
        self.rate_dps = r1;
        self.angle_deg = a1;
        self.t_s += dt;
        let counter_total = self.counter.raw() as i64;
        let tick = SimTick {
            seq: self.seq,
            t_s: self.t_s,
            true_angle_deg: a1,
            encoder_angle_deg: super::wrap_deg(e1),
            counter_total,
            zero_pulse,
        };
        self.seq += 1;
        tick
    }

    /// Whether the table runs at its target within `tol_dps`.
    pub fn at_rate(&self, tol_dps: f64) -> bool {
        (self.rate_dps - self.target_dps).abs() <= tol_dps
    }
}

/// Applies frame faults (drop / duplicate / reorder) to a frame sequence.
#[derive(Debug, Clone, Default)]
pub struct FrameFaults {
    drop_every_n: u64,
    duplicate_every_n: u64,
    reorder_every_n: u64,
    n: u64,
    held: Option<CanFrame>,
}

impl FrameFaults {
    pub fn new(f: &FaultConfig) -> Self {
        Self {
            drop_every_n: f.drop_every_n,
            duplicate_every_n: f.duplicate_every_n,
            reorder_every_n: f.reorder_every_n,
            n: 0,
            held: None,
        }
    }

    /// The frames to send in place of `f` (0, 1 or 2 of them; a held frame is released after
    /// its successor).
    pub fn apply(&mut self, f: CanFrame, out: &mut Vec<CanFrame>) {
        self.n += 1;
        let hit = |every: u64, n: u64| every > 0 && n.is_multiple_of(every);
        if hit(self.drop_every_n, self.n) {
            return;
        }
        if self.held.is_none() && hit(self.reorder_every_n, self.n) {
            self.held = Some(f);
            return;
        }
        out.push(f);
        if hit(self.duplicate_every_n, self.n) {
            out.push(f);
        }
        if let Some(h) = self.held.take() {
            out.push(h);
        }
    }
}

/// Capture-buffer length of the simulated controller (samples).
pub const CAPTURE_LEN: usize = 16_384;

/// Shared state of one simulated bench: the physics and the controller's capture buffer.
#[derive(Debug)]
pub struct BenchState {
    pub physics: BenchPhysics,
    /// (seq, encoder angle) of the last [`CAPTURE_LEN`] samples.
    pub capture: VecDeque<(u64, f64)>,
    /// Set once the simulated link has dropped (disconnect fault).
    pub disconnected: bool,
    /// Number of stop commands received (for tests and logs).
    pub stop_commands: u64,
}

/// A handle on a simulated bench shared by the sim turntable, the sim RLG and the virtual
/// hardware servers.
#[derive(Debug, Clone)]
pub struct SimBench {
    inner: Arc<Mutex<BenchState>>,
    pub faults: FaultConfig,
    pub limits: TurntableLimits,
    pub sample_rate_hz: f64,
    pub clock: SimClock,
    pub identity: String,
    pub rate_tolerance_dps: f64,
    /// The lean of the table axis in the encoder frame, arcsec: `(τ cos β, τ sin β)`,
    /// β = lean azimuth − φ (what an inclinometer on the base sees, before any drift).
    pub lean_encoder_arcsec: (f64, f64),
}

impl SimBench {
    pub fn new(file: &DeviceFile) -> Self {
        let limits = file.turntable.limits();
        let physics = BenchPhysics::new(
            &file.sim,
            limits.max_accel_dps2,
            file.rlg.sample_rate_hz,
            file.faults.stall,
        );
        Self {
            inner: Arc::new(Mutex::new(BenchState {
                physics,
                capture: VecDeque::with_capacity(CAPTURE_LEN),
                disconnected: false,
                stop_commands: 0,
            })),
            faults: file.faults.clone(),
            limits,
            sample_rate_hz: file.rlg.sample_rate_hz,
            clock: file.sim.clock,
            identity: file.sim.identity.clone(),
            rate_tolerance_dps: file.turntable.rate_tolerance_dps,
            lean_encoder_arcsec: {
                let beta = (file.sim.axis_lean_azimuth_deg - file.sim.azimuth_deg).to_radians();
                let tau = file.sim.axis_lean_arcsec;
                (tau * beta.cos(), tau * beta.sin())
            },
        }
    }

    /// What an inclinometer on the base reads now (encoder frame, arcsec): the lean plus the
    /// injected drift (`faults.inclinometer_drift_arcsec_per_s` × bench time, along x).
    pub fn inclinometer_lean_arcsec(&self) -> (f64, f64) {
        let t = self.lock().physics.t_s();
        let (x, y) = self.lean_encoder_arcsec;
        (x + self.faults.inclinometer_drift_arcsec_per_s * t, y)
    }

    /// Lock the state (a poisoned lock is recovered: the state is plain data).
    pub fn lock(&self) -> MutexGuard<'_, BenchState> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Advance one sample, record the capture buffer, apply the disconnect fault (by sim time).
    pub fn step(&self) -> SimTick {
        let mut st = self.lock();
        let tick = st.physics.step();
        if st.capture.len() == CAPTURE_LEN {
            st.capture.pop_front();
        }
        st.capture.push_back((tick.seq, tick.encoder_angle_deg));
        if let Some(d) = self.faults.disconnect_after_s {
            if tick.t_s >= d && !st.disconnected {
                st.disconnected = true;
                // The controller's watchdog stops the table when the link is lost.
                st.physics.set_target(0.0);
            }
        }
        tick
    }

    /// Angles of samples `first..first+count` from the capture buffer, if all are there.
    pub fn capture(&self, first: u64, count: usize) -> Option<Vec<f64>> {
        let st = self.lock();
        let (s0, _) = *st.capture.front()?;
        let start = first.checked_sub(s0)? as usize;
        if start + count > st.capture.len() {
            return None;
        }
        Some(
            st.capture
                .iter()
                .skip(start)
                .take(count)
                .map(|&(_, a)| a)
                .collect(),
        )
    }

    pub fn is_disconnected(&self) -> bool {
        self.lock().disconnected
    }

    /// Signed target rate, deg/s.
    pub fn target_dps(&self) -> f64 {
        self.lock().physics.target_dps()
    }

    pub fn stop_commands(&self) -> u64 {
        self.lock().stop_commands
    }

    /// Command a signed rate (limits are checked by the caller).
    pub fn command(&self, signed_rate_dps: f64) {
        let mut st = self.lock();
        st.physics.set_target(signed_rate_dps);
        if signed_rate_dps == 0.0 {
            st.stop_commands += 1;
        }
    }

    pub fn status(&self) -> TurntableStatus {
        self.lock().physics.status()
    }

    /// Set the ramp acceleration (limits are checked by the caller), deg/s².
    pub fn set_accel(&self, accel_dps2: f64) {
        self.lock().physics.set_accel(accel_dps2);
    }

    /// The ramp acceleration in use, deg/s².
    pub fn accel_dps2(&self) -> f64 {
        self.lock().physics.accel_dps2()
    }

    /// Random jitter delay per the fault config.
    pub fn jitter(&self, rng: &mut ChaCha8Rng) -> Duration {
        if self.faults.jitter_max_s > 0.0 {
            Duration::from_secs_f64(rng.random_range(0.0..self.faults.jitter_max_s))
        } else {
            Duration::ZERO
        }
    }

    /// Whether an operation touching `register` hits the injected Modbus exception.
    pub fn exception_on(&self, registers: &[&str]) -> Option<String> {
        self.faults
            .modbus_exception_register
            .as_ref()
            .filter(|r| registers.contains(&r.as_str()))
            .cloned()
    }
}

/// The simulated turntable.
#[derive(Debug)]
pub struct SimTurntable {
    bench: SimBench,
    rng: ChaCha8Rng,
}

impl SimTurntable {
    pub fn new(bench: SimBench) -> Self {
        Self {
            bench,
            rng: ChaCha8Rng::seed_from_u64(0x5EED),
        }
    }

    async fn gate(&mut self, registers: &[&str]) -> Result<(), BoxError> {
        let d = self.bench.jitter(&mut self.rng);
        if !d.is_zero() {
            tokio::time::sleep(d).await;
        }
        if self.bench.is_disconnected() {
            return Err(GenericError::new(
                ErrorKind::Disconnected,
                "sim turntable: link lost (injected disconnect)",
            )
            .into());
        }
        if let Some(r) = self.bench.exception_on(registers) {
            return Err(GenericError::new(
                ErrorKind::DeviceFault,
                format!("sim turntable: Modbus exception ServerDeviceFailure on register `{r}` (injected)"),
            )
            .into());
        }
        Ok(())
    }
}

#[async_trait]
impl Turntable for SimTurntable {
    async fn connect(&mut self) -> Result<(), BoxError> {
        self.gate(&[]).await
    }

    async fn identify(&mut self) -> Result<Identity, BoxError> {
        self.gate(&["identity"]).await?;
        Ok(Identity {
            adapter: "sim".into(),
            endpoint: "embedded".into(),
            description: self.bench.identity.clone(),
        })
    }

    async fn command_rate(&mut self, rate_dps: f64, direction: Direction) -> Result<(), BoxError> {
        self.bench.limits.check_rate(rate_dps)?;
        self.gate(&["rate_setpoint", "run"]).await?;
        self.bench.command(rate_dps * direction.sign());
        Ok(())
    }

    async fn stop(&mut self) -> Result<(), BoxError> {
        self.gate(&["run", "rate_setpoint"]).await?;
        self.bench.command(0.0);
        Ok(())
    }

    async fn set_acceleration(&mut self, accel_dps2: f64) -> Result<(), BoxError> {
        self.bench.limits.check_accel(accel_dps2)?;
        self.gate(&["accel_setpoint"]).await?;
        self.bench.set_accel(accel_dps2);
        Ok(())
    }

    async fn status(&mut self) -> Result<TurntableStatus, BoxError> {
        self.gate(&["rate", "angle", "status"]).await?;
        Ok(self.bench.status())
    }

    async fn read_capture(&mut self, first_seq: u64, count: usize) -> Result<Vec<f64>, BoxError> {
        self.gate(&["capture_select", "capture_data"]).await?;
        self.bench.capture(first_seq, count).ok_or_else(|| {
            GenericError::new(
                ErrorKind::DeviceFault,
                format!("sim turntable: samples {first_seq}..+{count} not in the capture buffer"),
            )
            .into()
        })
    }

    fn limits(&self) -> TurntableLimits {
        self.bench.limits
    }

    /// Commands the shared simulated bench to stop directly (no jitter, no injected faults).
    fn emergency_stop(&self) -> super::EmergencyStopPath {
        let bench = self.bench.clone();
        super::EmergencyStopPath::Available {
            describe: "turntable sim (shared bench)".into(),
            stop: Arc::new(move |_deadline| {
                bench.command(0.0);
                Ok(())
            }),
        }
    }
}

/// The simulated RLG: steps the bench one sample per call (or per real-time tick).
#[derive(Debug)]
pub struct SimRlg {
    bench: SimBench,
    layout: FrameLayout,
    decoder: RlgDecoder,
    faults: FrameFaults,
    queue: VecDeque<(CanFrame, f64)>,
    sync: SyncMode,
    rng: ChaCha8Rng,
    start: Option<tokio::time::Instant>,
    max_samples: Option<u64>,
}

impl SimRlg {
    pub fn new(bench: SimBench, layout: FrameLayout, sync: SyncMode) -> Self {
        let faults = FrameFaults::new(&bench.faults);
        Self {
            decoder: RlgDecoder::new(layout.clone(), 1.0 / bench.sample_rate_hz),
            layout,
            faults,
            bench,
            queue: VecDeque::new(),
            sync,
            rng: ChaCha8Rng::seed_from_u64(0xC0FFEE),
            start: None,
            max_samples: None,
        }
    }

    /// End the stream (`Ok(None)`) after this many simulated samples.
    pub fn with_max_samples(mut self, n: u64) -> Self {
        self.max_samples = Some(n);
        self
    }

    pub fn bench(&self) -> &SimBench {
        &self.bench
    }
}

/// Encode a tick as an RLG CAN frame.
pub fn tick_frame(layout: &FrameLayout, tick: &SimTick, at_rate: bool) -> CanFrame {
    let status = if at_rate { RLG_STATUS_OK } else { 0 };
    layout.encode(
        tick.counter_total as u64,
        tick.seq,
        status,
        tick.encoder_angle_deg,
    )
}

#[async_trait]
impl RlgSource for SimRlg {
    async fn connect(&mut self) -> Result<(), BoxError> {
        if self.start.is_none() {
            self.start = Some(tokio::time::Instant::now());
        }
        Ok(())
    }

    async fn identify(&mut self) -> Result<Identity, BoxError> {
        Ok(Identity {
            adapter: "sim".into(),
            endpoint: "embedded".into(),
            description: format!("simulated RLG, {} Hz", self.bench.sample_rate_hz),
        })
    }

    async fn next_sample(&mut self) -> Result<Option<RlgSample>, BoxError> {
        self.connect().await?;
        let start = self.start.unwrap_or_else(tokio::time::Instant::now);
        // Bounded: each step yields at least one frame unless dropped; never loop forever.
        for _ in 0..10_000 {
            if let Some((f, t)) = self.queue.pop_front() {
                if let Some(s) = self.decoder.push(&f, t)? {
                    return Ok(Some(s));
                }
                continue;
            }
            if self.bench.is_disconnected() {
                return Err(GenericError::new(
                    ErrorKind::Disconnected,
                    "sim RLG: link lost (injected disconnect)",
                )
                .into());
            }
            let st = self.bench.lock().physics.t_s();
            if self
                .max_samples
                .is_some_and(|m| (st * self.bench.sample_rate_hz).round() as u64 >= m)
            {
                return Ok(None);
            }
            let tick = self.bench.step();
            if self.bench.clock == SimClock::RealTime {
                tokio::time::sleep_until(start + Duration::from_secs_f64(tick.t_s)).await;
            } else if tick.seq % 256 == 255 {
                // As fast as possible, but let timers and other tasks (abort, timeouts) run.
                tokio::task::yield_now().await;
            }
            let at_rate = self
                .bench
                .lock()
                .physics
                .at_rate(self.bench.rate_tolerance_dps);
            let frame = tick_frame(&self.layout, &tick, at_rate);
            let mut out = Vec::with_capacity(2);
            self.faults.apply(frame, &mut out);
            for f in out {
                let late = self.bench.jitter(&mut self.rng).as_secs_f64();
                self.queue.push_back((f, tick.t_s + late));
            }
        }
        Err(GenericError::new(
            ErrorKind::Other,
            "sim RLG: 10000 consecutive frames discarded",
        )
        .into())
    }

    fn stats(&self) -> StreamStats {
        self.decoder.stats()
    }

    fn sync_mode(&self) -> SyncMode {
        self.sync
    }

    fn set_frame_tap(&mut self, tap: super::rlg::can_frame::FrameTap) {
        self.decoder.set_tap(tap);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file() -> DeviceFile {
        DeviceFile::parse(
            "[turntable]\nkind = \"sim\"\nmax_rate_dps = 20.0\nmax_accel_dps2 = 10.0\n[rlg]\nkind = \"sim\"\nsync = \"latched\"\n",
            std::path::Path::new("t.toml"),
        )
        .unwrap()
    }

    #[test]
    fn sim_defaults_are_the_core_bench_and_the_scenario_defaults() {
        let b = bench_params(&SimConfig::default());
        assert_eq!(b, BenchParams::default());
        assert_eq!(b, crate::simulate::Scenario::default().bench_params());
        // The shipped file states the same bench plus the paper's ARW and eq. 12 encoder.
        let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/devices/sim.toml"));
        let shipped = bench_params(&DeviceFile::parse(text, "sim.toml".as_ref()).unwrap().sim);
        assert_eq!(shipped.latitude_deg, b.latitude_deg);
        assert_eq!(
            shipped.sensitive_axis_elevation_deg,
            b.sensitive_axis_elevation_deg
        );
        assert_eq!(shipped.azimuth_deg, b.azimuth_deg);
        assert_eq!(
            shipped.scale_factor_arcsec_per_pulse,
            b.scale_factor_arcsec_per_pulse
        );
        assert_eq!(
            shipped.encoder_error,
            crate::model::EncoderError::paper_eq12()
        );
    }

    #[test]
    fn physics_counts_match_rate_bias() {
        let f = file();
        let mut p = BenchPhysics::new(&f.sim, 1e9, 1000.0, false);
        p.set_target(10.0);
        let a = p.step();
        for _ in 0..9_999 {
            p.step();
        }
        let b = p.step();
        // 10 s at 10°/s with sinθ = 0.5: 50° of RLG angle ≈ 386 266 counts (+ Earth terms).
        let counts = b.counter_total - a.counter_total;
        let expect = 10.0 * 10.0 * 0.5 * 3600.0 / 0.466;
        assert!(
            (counts as f64 - expect).abs() / expect < 1e-3,
            "{counts} vs {expect}"
        );
    }

    #[test]
    fn frame_faults_pattern() {
        let l = FrameLayout::default_virtual();
        let cfg = FaultConfig {
            drop_every_n: 5,
            duplicate_every_n: 3,
            reorder_every_n: 7,
            ..Default::default()
        };
        let mut ff = FrameFaults::new(&cfg);
        let mut out = Vec::new();
        for i in 0..10u64 {
            ff.apply(l.encode(i, i, 0, 0.0), &mut out);
        }
        let seqs: Vec<u8> = out.iter().map(|f| f.data[2]).collect();
        // n=1..10 → seq 0..9: drop n=5 (seq 4) and n=10 (seq 9), dup n=3,6,9 (seq 2,5,8),
        // hold n=7 (seq 6) until after n=8 (seq 7).
        assert_eq!(seqs, vec![0, 1, 2, 2, 3, 5, 5, 7, 6, 8, 8]);
    }
}
