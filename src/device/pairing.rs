//! Pairing RLG samples with the encoder angle at the same instant.
//!
//! - Latched: the angle comes with the sample (in its CAN frame) or from the turntable's
//!   capture buffer indexed by the sample number. Exact.
//! - Timestamped (the weaker fallback, flagged in every [`PairedSample`]): polled angles are
//!   unwrapped and linearly interpolated at the sample timestamps.

use super::{RlgSample, SyncMode};
use std::collections::VecDeque;

/// Where a paired angle came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AngleSource {
    /// Latched in the RLG frame.
    Frame,
    /// Latched by the turntable controller, read from its capture buffer.
    CaptureBuffer,
    /// Interpolated between polled angles (weaker).
    Interpolated,
}

impl AngleSource {
    pub fn sync_mode(self) -> SyncMode {
        match self {
            AngleSource::Frame | AngleSource::CaptureBuffer => SyncMode::Latched,
            AngleSource::Interpolated => SyncMode::Timestamped,
        }
    }
}

/// An RLG sample with its encoder angle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairedSample {
    pub seq: u64,
    /// Sample time, s.
    pub t_s: f64,
    /// Wrap-corrected RLG counts since the previous sample.
    pub counts: i64,
    /// Encoder angle at the sample instant, degrees in [0, 360).
    pub angle_deg: f64,
    pub source: AngleSource,
    pub status: u8,
}

impl PairedSample {
    pub fn latched(s: &RlgSample, angle_deg: f64, source: AngleSource) -> Self {
        PairedSample {
            seq: s.seq,
            t_s: s.timestamp_s,
            counts: s.counts,
            angle_deg: super::wrap_deg(angle_deg),
            source,
            status: s.status,
        }
    }
}

/// Convert paired samples to the core session format: angles unwrapped (continuous across
/// 360°), counts of the first row set to 0 as the session format specifies.
/// Converts paired samples to session rows block by block (the same rows as
/// [`to_session_samples`] on the whole run).
#[derive(Debug, Default)]
pub struct SessionRows {
    prev_angle_deg: Option<f64>,
}

impl SessionRows {
    pub fn convert(&mut self, samples: &[PairedSample]) -> Vec<crate::session::Sample> {
        let mut out = Vec::with_capacity(samples.len());
        for s in samples {
            let angle_deg = match self.prev_angle_deg {
                None => s.angle_deg,
                Some(p) => {
                    let d = (s.angle_deg - p).rem_euclid(360.0);
                    p + if d > 180.0 { d - 360.0 } else { d }
                }
            };
            out.push(crate::session::Sample {
                t_s: s.t_s,
                angle_deg,
                counts: if self.prev_angle_deg.is_none() {
                    0
                } else {
                    s.counts
                },
            });
            self.prev_angle_deg = Some(angle_deg);
        }
        out
    }
}

pub fn to_session_samples(samples: &[PairedSample]) -> Vec<crate::session::Sample> {
    let mut out = Vec::with_capacity(samples.len());
    let mut prev: Option<f64> = None;
    for s in samples {
        let angle_deg = match prev {
            None => s.angle_deg,
            Some(p) => {
                let d = (s.angle_deg - p).rem_euclid(360.0);
                p + if d > 180.0 { d - 360.0 } else { d }
            }
        };
        out.push(crate::session::Sample {
            t_s: s.t_s,
            angle_deg,
            counts: if prev.is_none() { 0 } else { s.counts },
        });
        prev = Some(angle_deg);
    }
    out
}

/// Interpolates polled angles at RLG timestamps; samples wait until a poll at or after their
/// timestamp has arrived, so none is dropped while polls keep coming.
#[derive(Debug, Default)]
pub struct TimestampPairer {
    /// (t_s, unwrapped angle_deg), increasing in t.
    polls: VecDeque<(f64, f64)>,
    pending: VecDeque<RlgSample>,
    /// Samples older than the first poll (cannot be interpolated), discarded.
    pub discarded_before_first_poll: u64,
}

impl TimestampPairer {
    pub fn new() -> Self {
        Self::default()
    }

    /// Add a polled angle at `t_s`. Polls must come in time order; an older one is ignored.
    pub fn push_poll(&mut self, t_s: f64, angle_deg: f64) {
        let a = match self.polls.back() {
            Some(&(lt, _)) if t_s < lt || !t_s.is_finite() => return,
            Some(&(_, la)) => {
                // Unwrap to the nearest turn of the previous angle.
                let d = (angle_deg - la).rem_euclid(360.0);
                la + if d > 180.0 { d - 360.0 } else { d }
            }
            None => angle_deg,
        };
        self.polls.push_back((t_s, a));
    }

    pub fn push_sample(&mut self, s: RlgSample) {
        self.pending.push_back(s);
    }

    /// Emit every pending sample whose timestamp is covered by polls.
    pub fn drain(&mut self, out: &mut Vec<PairedSample>) {
        while let Some(s) = self.pending.front().copied() {
            let t = s.timestamp_s;
            let Some(&(t0, _)) = self.polls.front() else {
                return;
            };
            if t < t0 {
                self.pending.pop_front();
                self.discarded_before_first_poll += 1;
                continue;
            }
            let Some(&(tl, al)) = self.polls.back() else {
                return;
            };
            if t > tl {
                return;
            }
            // Drop polls no longer needed (keep the one at or before t).
            while self.polls.len() >= 2 && self.polls[1].0 <= t {
                self.polls.pop_front();
            }
            let (ta, aa) = self.polls[0];
            let angle = match self.polls.get(1) {
                Some(&(tb, ab)) if tb > ta => aa + (ab - aa) * (t - ta) / (tb - ta),
                _ if t == tl => al,
                _ => aa,
            };
            self.pending.pop_front();
            out.push(PairedSample {
                seq: s.seq,
                t_s: t,
                counts: s.counts,
                angle_deg: super::wrap_deg(angle),
                source: AngleSource::Interpolated,
                status: s.status,
            });
        }
    }

    pub fn pending(&self) -> usize {
        self.pending.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sample(seq: u64, t: f64) -> RlgSample {
        RlgSample {
            seq,
            timestamp_s: t,
            counter_raw: 0,
            counts: 1,
            latched_angle_deg: None,
            status: 0,
        }
    }

    #[test]
    fn interpolates_across_wrap() {
        let mut p = TimestampPairer::new();
        p.push_poll(0.0, 359.0);
        p.push_poll(1.0, 1.0);
        p.push_sample(sample(0, 0.5));
        p.push_sample(sample(1, 1.5));
        let mut out = Vec::new();
        p.drain(&mut out);
        assert_eq!(out.len(), 1);
        assert!((out[0].angle_deg - 0.0).abs() < 1e-9 || (out[0].angle_deg - 360.0).abs() < 1e-9);
        assert_eq!(p.pending(), 1);
        p.push_poll(2.0, 3.0);
        p.drain(&mut out);
        assert!((out[1].angle_deg - 2.0).abs() < 1e-9);
    }

    #[test]
    fn session_samples_are_unwrapped() {
        let mk = |seq: u64, a: f64| PairedSample {
            seq,
            t_s: seq as f64,
            counts: 5,
            angle_deg: a,
            source: AngleSource::Frame,
            status: 0,
        };
        let s = to_session_samples(&[mk(0, 359.5), mk(1, 0.5), mk(2, 1.5)]);
        assert_eq!(s[0].counts, 0);
        assert_eq!(s[1].counts, 5);
        assert!((s[2].angle_deg - 361.5).abs() < 1e-9);
    }

    proptest! {
        /// For a constant-rate table, interpolation of polls reproduces the angle; no sample
        /// after the first poll is lost.
        #[test]
        fn constant_rate_exact(rate in -30.0f64..30.0, a0 in 0.0f64..360.0, n in 1usize..500, every in 1usize..20) {
            let mut p = TimestampPairer::new();
            let mut out = Vec::new();
            let dt = 0.001;
            for i in 0..=n {
                let t = i as f64 * dt;
                if i % every == 0 || i == n {
                    p.push_poll(t, (a0 + rate * t).rem_euclid(360.0));
                }
                p.push_sample(sample(i as u64, t));
                p.drain(&mut out);
            }
            prop_assert_eq!(out.len(), n + 1);
            for s in &out {
                let want = (a0 + rate * s.t_s).rem_euclid(360.0);
                let d = (s.angle_deg - want).abs();
                prop_assert!(d.min(360.0 - d) < 1e-6, "{} vs {}", s.angle_deg, want);
            }
        }
    }
}
