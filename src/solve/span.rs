//! The extent of a pass over a session: sample count, first and last time and angle, total
//! counts; and the whole-revolution window.

use super::preprocess::PULSES_UNKNOWN;
use crate::model::Direction;
use crate::session::Sample;

/// Counts and extremes of a pass.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Span {
    pub(super) n: u64,
    pub(super) t_first: f64,
    pub(super) t_last: f64,
    pub(super) angle_first_deg: f64,
    pub(super) angle_last_deg: f64,
    /// Sum of counts (pulses) over the span.
    pub(super) counts: i64,
}

impl Span {
    /// `n` more samples after those pushed (at least one), `last` the last of them, `counts`
    /// their sum.
    pub(super) fn extend(&mut self, last: &Sample, n: u64, counts: i64) {
        self.t_last = last.t_s;
        self.angle_last_deg = last.angle_deg;
        self.counts = self.counts.saturating_add(counts);
        self.n += n;
    }

    pub(super) fn push(&mut self, s: &Sample) {
        if self.n == 0 {
            self.t_first = s.t_s;
            self.angle_first_deg = s.angle_deg;
        }
        self.t_last = s.t_s;
        self.angle_last_deg = s.angle_deg;
        if s.counts != PULSES_UNKNOWN {
            self.counts = self.counts.saturating_add(s.counts);
        }
        self.n += 1;
    }

    /// How close the mean pulses per sample x is to a fraction p/q with q ≤ 4: the smallest
    /// |q·x − round(q·x)| and its q. Near 0, the counter's sub-pulse phase comes back to the
    /// same value every q samples and only drifts slowly: the quantization error turns slow and
    /// correlated with the signal instead of white (q = 1: a near-whole number of pulses per
    /// sample; q = 2: a near-half, …).
    pub(super) fn pulse_resonance(&self) -> (f64, u32) {
        let x = self.counts as f64 / (self.n.max(2) - 1) as f64;
        (1..=4u32)
            .map(|q| {
                let y = x * q as f64;
                ((y - y.round()).abs(), q)
            })
            .fold((f64::INFINITY, 1), |a, b| if b.0 < a.0 { b } else { a })
    }

    /// The span of a pass split at `shared`, the sample that ends `first` and starts `second`.
    pub(super) fn joined(first: &Span, second: &Span, shared: &Sample) -> Span {
        if second.n == 0 {
            return *first;
        }
        Span {
            n: first.n + second.n - 1,
            t_first: first.t_first,
            t_last: second.t_last,
            angle_first_deg: first.angle_first_deg,
            angle_last_deg: second.angle_last_deg,
            counts: first
                .counts
                .saturating_add(second.counts)
                .saturating_sub(shared.counts),
        }
    }

    pub(super) fn revolutions(&self) -> f64 {
        (self.angle_last_deg - self.angle_first_deg).abs() / 360.0
    }

    /// `Cw` when the angle rose (or stayed), `Ccw` when it fell.
    pub(super) fn direction(&self) -> Direction {
        Direction::of_change(self.angle_last_deg - self.angle_first_deg)
    }
}

/// True when sample `s` lies beyond a pass's window of `limit_deg` from the angle of its first
/// sample, `first_deg` (the window ends before the first such sample).
#[inline(always)]
pub(super) fn beyond_window(first_deg: f64, limit_deg: f64, s: &Sample) -> bool {
    (s.angle_deg - first_deg).abs() > limit_deg
}

/// The angle window (deg) of the whole revolutions in `revs` revolutions. A run of exactly N
/// revolutions measures N·360° less a little encoder noise: 0.001 rev (0.36°) of slack keeps it
/// at N instead of cutting it to N − 1.
pub(super) fn whole_revolutions_deg(revs: f64) -> f64 {
    (revs + 1e-3).floor() * 360.0 + 0.36
}
