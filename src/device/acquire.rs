//! The acquisition loop: spin the table up, wait for the rate, dwell, optionally wait for the
//! zero pulse and record whole revolutions from it ([`AcquireConfig::revolutions`]), record
//! paired samples, and always command stop afterwards — on success, on any device error and on
//! abort.
//!
//! Time is the RLG's sample time, so the `sim` devices can run as fast as possible. In
//! timestamped mode the turntable angle is polled every `poll_every_samples` samples and the
//! poll is stamped with the timestamp of the latest RLG sample received before it: the
//! pairing error is then up to one sample period plus the poll latency, which is why this mode
//! is the weaker one and is flagged in every sample it produces (`AngleSource::Interpolated`).

use super::pairing::{AngleSource, PairedSample, TimestampPairer};
use super::rlg::counter::StreamStats;
use super::{
    BoxError, Direction, ErrorKind, GenericError, RlgSample, RlgSource, SyncMode, Turntable,
};
use std::future::Future;

/// What to record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AcquireConfig {
    /// Rate magnitude, deg/s.
    pub rate_dps: f64,
    pub direction: Direction,
    /// Recording length after the rate is reached, s of sample time; both ends are included,
    /// so a clean 1 kHz stream gives `1000 × duration_s + 1` samples.
    pub duration_s: f64,
    /// The rate counts as reached within this, deg/s.
    pub rate_tolerance_dps: f64,
    /// Stall if not at rate this long after the ramp should have ended, s of sample time.
    pub settle_timeout_s: f64,
    /// Read the turntable status every this many samples while waiting (and, in timestamped
    /// mode, poll the angle every this many samples while recording).
    pub poll_every_samples: u64,
    /// Samples per capture-buffer read (latched mode without an angle in the frame).
    pub capture_block: usize,
    /// Ramp acceleration to set before commanding the rate, deg/s² (`None`: leave the
    /// controller's own setting).
    pub accel_dps2: Option<f64>,
    /// Keep discarding samples this long after the rate is reached, s of sample time.
    pub dwell_s: f64,
    /// `None`: record `duration_s` from the first sample after the dwell. `Some(n)`: after the
    /// dwell, wait for the zero pulse (see [`ZeroPulses`]) and record from the first sample
    /// past it to the first sample past the n-th zero pulse after it: n whole revolutions
    /// (`duration_s` is then unused). n ≥ 1.
    pub revolutions: Option<u64>,
    /// With `revolutions`: give up waiting for the zero pulse after this long, s of sample
    /// time (`DeviceFault`); `None`: 1.5 revolutions at the commanded rate + 2 s. The n
    /// revolutions themselves must be recorded within 1.5 × their nominal time + 2 s.
    pub zero_pulse_timeout_s: Option<f64>,
}

impl AcquireConfig {
    pub fn new(rate_dps: f64, direction: Direction, duration_s: f64) -> Self {
        Self {
            rate_dps,
            direction,
            duration_s,
            rate_tolerance_dps: 0.05,
            settle_timeout_s: 30.0,
            poll_every_samples: 10,
            capture_block: 62,
            accel_dps2: None,
            dwell_s: 0.0,
            revolutions: None,
            zero_pulse_timeout_s: None,
        }
    }

    /// Whole revolutions from the zero pulse: `ceil(duration_s · rate_dps / 360)` of them
    /// ([`revolutions_for`]), i.e. the requested duration rounded up to whole revolutions.
    pub fn whole_revolutions(rate_dps: f64, direction: Direction, duration_s: f64) -> Self {
        let mut c = Self::new(rate_dps, direction, duration_s);
        c.revolutions = Some(revolutions_for(duration_s, rate_dps));
        c
    }
}

/// Whole revolutions covering `duration_s` at `rate_dps`: `ceil(duration_s · rate_dps / 360)`
/// (a product within 1e-9 of a whole number counts as that number); 0 when that is not a
/// positive number (NaN, a zero duration or rate), which the acquisition refuses.
pub fn revolutions_for(duration_s: f64, rate_dps: f64) -> u64 {
    let r = (duration_s * rate_dps.abs() / 360.0 - 1e-9).ceil();
    if r.is_finite() && r >= 1.0 {
        r as u64
    } else {
        0
    }
}

/// Zero pulses seen in the latched encoder angle: the encoder reading (referenced to its
/// index, in [0, 360)) passing 0° in the direction of rotation between two samples. This is
/// what every adapter delivers at the sample instant (in the RLG frame or the capture buffer;
/// interpolated in timestamped mode); the status flag `zero_pulse_seen` only says the index
/// was seen once since power-up and cannot time a revolution. The angle is unwrapped and a
/// pulse counted when it first enters a new turn, so jitter back and forth across 0° counts
/// once.
#[derive(Debug, Clone)]
pub struct ZeroPulses {
    sign: f64,
    last_wrapped: Option<f64>,
    /// Unwrapped angle × sign, deg (increasing in the direction of rotation).
    travel_deg: f64,
    start_deg: f64,
    turn: i64,
}

impl ZeroPulses {
    pub fn new(direction: Direction) -> Self {
        Self {
            sign: direction.sign(),
            last_wrapped: None,
            travel_deg: 0.0,
            start_deg: 0.0,
            turn: 0,
        }
    }

    /// Add the next sample's angle (deg, any wrap); true when a zero pulse fell in the interval
    /// since the previous one.
    pub fn push(&mut self, angle_deg: f64) -> bool {
        let a = super::wrap_deg(angle_deg);
        let Some(p) = self.last_wrapped.replace(a) else {
            self.travel_deg = self.sign * a;
            self.start_deg = self.travel_deg;
            self.turn = (self.travel_deg / 360.0).floor() as i64;
            return false;
        };
        self.travel_deg += self.sign * crate::model::wrap_deg_pm180(a - p);
        let turn = (self.travel_deg / 360.0).floor() as i64;
        if turn > self.turn {
            self.turn = turn;
            true
        } else {
            false
        }
    }

    /// Angle turned in the direction of rotation since the first sample, deg.
    pub fn travel_deg(&self) -> f64 {
        self.travel_deg - self.start_deg
    }
}

/// What was recorded.
#[derive(Debug, Clone)]
pub struct Acquisition {
    /// The recorded samples [`acquire`] returns. From [`acquire_streaming`]: only those not
    /// handed to the sink (none after a clean end): the sink has the others.
    pub samples: Vec<PairedSample>,
    /// Samples handed to the sink ([`acquire_streaming`]; 0 from [`acquire`]).
    pub handed: u64,
    pub stats: StreamStats,
    /// `Latched` or `Timestamped` (the weaker mode, flagged).
    pub sync: SyncMode,
}

/// The acquisition failed; the table was commanded to stop (`stop_error` says if that failed
/// too, e.g. because the link is gone).
#[derive(Debug, thiserror::Error)]
#[error("{error}{}", stop_error.as_ref().map(|e| format!(" (and stop failed: {e})")).unwrap_or_default())]
pub struct AcquireError {
    pub error: BoxError,
    pub stop_error: Option<BoxError>,
    /// Samples recorded before the failure: from [`acquire`] all of them; from
    /// [`acquire_streaming`] only those not yet handed to the sink successfully (at most
    /// about one [`SINK_BLOCK`]; a block the sink refused stays here).
    pub partial: Vec<PairedSample>,
    /// Samples handed to the sink before the failure ([`acquire_streaming`]).
    pub handed: u64,
}

impl super::DeviceError for AcquireError {
    fn kind(&self) -> ErrorKind {
        self.error.kind()
    }
}

/// Run one acquisition and collect every sample in memory (fine for seconds or minutes; a
/// long run should stream through [`acquire_streaming`]). `abort` resolving (e.g. Ctrl-C) ends
/// it with an `Other` error. The table is commanded to stop in every case.
pub async fn acquire(
    tt: &mut dyn Turntable,
    rlg: &mut dyn RlgSource,
    cfg: &AcquireConfig,
    abort: impl Future<Output = ()>,
) -> Result<Acquisition, AcquireError> {
    let mut all: Vec<PairedSample> = Vec::new();
    let r = acquire_streaming(tt, rlg, cfg, abort, &mut |block| {
        all.extend_from_slice(block);
        Ok(())
    })
    .await;
    match r {
        Ok(mut a) => {
            all.append(&mut a.samples);
            a.samples = all;
            a.handed = 0;
            Ok(a)
        }
        Err(mut e) => {
            all.append(&mut e.partial);
            e.partial = all;
            e.handed = 0;
            Err(e)
        }
    }
}

/// Samples handed to the sink of [`acquire_streaming`] at a time (1 s at 1 kHz).
pub const SINK_BLOCK: usize = 1000;

/// [`acquire`], handing the recorded samples to `sink` as they come, in blocks of
/// [`SINK_BLOCK`] and once more at the end, so a recorder can write them out while the run
/// goes on. Memory stays bounded whatever the run's length: a sample handed to the sink is not
/// kept. A sink error ends the acquisition (the table is stopped).
pub async fn acquire_streaming(
    tt: &mut dyn Turntable,
    rlg: &mut dyn RlgSource,
    cfg: &AcquireConfig,
    abort: impl Future<Output = ()>,
    sink: &mut dyn FnMut(&[PairedSample]) -> Result<(), BoxError>,
) -> Result<Acquisition, AcquireError> {
    let mut partial = Vec::new();
    let mut handed = 0u64;
    let res = {
        let run = run(tt, rlg, cfg, &mut partial, &mut handed, sink);
        tokio::pin!(run);
        tokio::pin!(abort);
        tokio::select! {
            r = &mut run => r,
            () = &mut abort => Err(GenericError::new(ErrorKind::Other, "acquisition aborted").into()),
        }
    };
    let stop = tt.stop().await;
    match res {
        Ok(mut a) => match stop {
            Ok(()) => {
                a.stats = rlg.stats();
                Ok(a)
            }
            Err(e) => Err(AcquireError {
                error: e,
                stop_error: None,
                partial: a.samples,
                handed: a.handed,
            }),
        },
        Err(error) => Err(AcquireError {
            error,
            stop_error: stop.err(),
            partial,
            handed,
        }),
    }
}

async fn next(rlg: &mut dyn RlgSource) -> Result<RlgSample, BoxError> {
    rlg.next_sample()
        .await?
        .ok_or_else(|| GenericError::new(ErrorKind::Disconnected, "RLG stream ended").into())
}

async fn run(
    tt: &mut dyn Turntable,
    rlg: &mut dyn RlgSource,
    cfg: &AcquireConfig,
    out: &mut Vec<PairedSample>,
    handed: &mut u64,
    sink: &mut dyn FnMut(&[PairedSample]) -> Result<(), BoxError>,
) -> Result<Acquisition, BoxError> {
    tt.connect().await?;
    rlg.connect().await?;
    let limits = tt.limits();
    // Check both limits before sending anything.
    limits.check_rate(cfg.rate_dps)?;
    if let Some(a) = cfg.accel_dps2 {
        limits.check_accel(a)?;
        tt.set_acceleration(a).await?;
    }
    if let Some(n) = cfg.revolutions {
        if n == 0 || cfg.rate_dps <= 0.0 {
            return Err(GenericError::new(
                ErrorKind::Configuration,
                format!(
                    "whole revolutions need n ≥ 1 and a rate above 0 (got n = {n}, rate {} deg/s)",
                    cfg.rate_dps
                ),
            )
            .into());
        }
    }
    tt.command_rate(cfg.rate_dps, cfg.direction).await?;
    let target = cfg.rate_dps * cfg.direction.sign();
    let poll = cfg.poll_every_samples.max(1);

    // Wait for the rate, consuming samples (sample time is the clock, so the sim can run as
    // fast as possible).
    let first = next(rlg).await?;
    let accel = cfg.accel_dps2.unwrap_or(limits.max_accel_dps2).max(1e-9);
    let ramp_s = (target.abs() / accel) * 1.5;
    let give_up_s = first.timestamp_s + ramp_s + cfg.settle_timeout_s;
    let mut n: u64 = 0;
    loop {
        let s = next(rlg).await?;
        n += 1;
        if n.is_multiple_of(poll) {
            let st = tt.status().await?;
            if st.faults != 0 {
                return Err(GenericError::new(
                    ErrorKind::DeviceFault,
                    format!(
                        "turntable reports faults {:#06X} while spinning up",
                        st.faults
                    ),
                )
                .into());
            }
            if (st.rate_dps - target).abs() <= cfg.rate_tolerance_dps {
                // Dwell at rate before recording.
                let t_settled = s.timestamp_s;
                while next(rlg).await?.timestamp_s - t_settled < cfg.dwell_s - 1e-9 {}
                break;
            }
            if s.timestamp_s > give_up_s {
                return Err(GenericError::new(
                    ErrorKind::DeviceFault,
                    format!(
                        "turntable stalled: rate {:.4} deg/s {:.1} s after commanding {target:.4} deg/s",
                        st.rate_dps,
                        s.timestamp_s - first.timestamp_s
                    ),
                )
                .into());
            }
        }
    }

    let mode = rlg.sync_mode();
    let mut pairer = TimestampPairer::new();
    let mut capture: Vec<RlgSample> = Vec::new();
    let mut t_start: Option<f64> = None;
    let mut k: u64 = 0;
    let mut last_ts = 0.0;
    let mut fresh: Vec<PairedSample> = Vec::new();
    // Whole revolutions: the zero pulses, and where the recording stands.
    let mut pulses = ZeroPulses::new(cfg.direction);
    let mut counted: Option<u64> = None;
    let rev_s = 360.0 / cfg.rate_dps;
    let wait_s = cfg.zero_pulse_timeout_s.unwrap_or(1.5 * rev_s + 2.0);
    let mut t_recording: Option<f64> = None;
    if cfg.revolutions.is_some() {
        tracing::info!("at rate; waiting for the zero pulse (at most {wait_s:.1} s)");
    }
    loop {
        let s = next(rlg).await?;
        let t0 = *t_start.get_or_insert(s.timestamp_s);
        // Duration: both ends are included (N + 1 samples for N periods, the first one the
        // reference, as in a session); timestamps are rounded to whole ns: allow for rounding
        // in the difference. Revolutions end on the paired angles below.
        let done = cfg.revolutions.is_none() && s.timestamp_s - t0 >= cfg.duration_s - 1e-9;
        last_ts = f64::max(last_ts, s.timestamp_s);
        if let Some(n) = cfg.revolutions {
            match t_recording {
                None if s.timestamp_s - t0 > wait_s => {
                    return Err(GenericError::new(
                        ErrorKind::DeviceFault,
                        format!(
                            "no zero pulse within {wait_s:.1} s at rate (the encoder angle moved {:.1}° in that time)",
                            pulses.travel_deg()
                        ),
                    )
                    .into())
                }
                Some(tr) if s.timestamp_s - tr > 1.5 * n as f64 * rev_s + 2.0 => {
                    return Err(GenericError::new(
                        ErrorKind::DeviceFault,
                        format!(
                            "only {} of {n} revolutions recorded in {:.1} s at a commanded {} deg/s",
                            counted.unwrap_or(0),
                            s.timestamp_s - tr,
                            cfg.rate_dps
                        ),
                    )
                    .into())
                }
                _ => {}
            }
        }
        match (mode, s.latched_angle_deg) {
            (SyncMode::Latched, Some(a)) => {
                fresh.push(PairedSample::latched(&s, a, AngleSource::Frame));
            }
            (SyncMode::Latched, None) => {
                capture.push(s);
                let block = cfg.capture_block.max(1);
                let span = capture
                    .last()
                    .zip(capture.first())
                    .map(|(l, f)| (l.seq - f.seq + 1) as usize)
                    .unwrap_or(0);
                if !capture.is_empty() && (span >= block || done) {
                    let first_seq = capture[0].seq;
                    let angles = tt.read_capture(first_seq, span).await?;
                    for c in capture.drain(..) {
                        let idx = (c.seq - first_seq) as usize;
                        let a = angles.get(idx).copied().ok_or_else(|| {
                            GenericError::new(
                                ErrorKind::Protocol,
                                "capture buffer answer too short",
                            )
                        })?;
                        fresh.push(PairedSample::latched(&c, a, AngleSource::CaptureBuffer));
                    }
                }
            }
            (SyncMode::Timestamped, _) => {
                pairer.push_sample(s);
                if k.is_multiple_of(poll) || done {
                    let st = tt.status().await?;
                    pairer.push_poll(last_ts, st.angle_deg);
                }
                pairer.drain(&mut fresh);
            }
        }
        k += 1;
        let mut finished = done;
        match cfg.revolutions {
            None => out.append(&mut fresh),
            Some(n) => {
                for p in fresh.drain(..) {
                    let pulse = pulses.push(p.angle_deg);
                    match counted {
                        None if pulse => {
                            tracing::info!(
                                "zero pulse at {:.4}°: recording {n} revolution(s)",
                                p.angle_deg
                            );
                            counted = Some(0);
                            t_recording = Some(p.t_s);
                            out.push(p);
                        }
                        None => {}
                        Some(c) => {
                            out.push(p);
                            let c = c + u64::from(pulse);
                            counted = Some(c);
                            if c >= n {
                                finished = true;
                                break;
                            }
                        }
                    }
                }
                fresh.clear();
            }
        }
        if out.len() >= SINK_BLOCK || (finished && !out.is_empty()) {
            // Handed on, not kept: memory stays bounded on a day-long run.
            sink(out)?;
            *handed += out.len() as u64;
            out.clear();
        }
        if finished {
            break;
        }
    }
    Ok(Acquisition {
        handed: *handed,
        samples: std::mem::take(out),
        stats: rlg.stats(),
        sync: mode,
    })
}
