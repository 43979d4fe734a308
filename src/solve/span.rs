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

    /// The span of `samples` pushed one by one, taken at once: the ends, and the counts
    /// summed exactly (without those left out, [`PULSES_UNKNOWN`]) and saturated at the end
    /// (push saturates each sum: the same but for sums that leave the range and come back).
    pub(super) fn of_slice(samples: &[Sample]) -> Span {
        let (Some(first), Some(last)) = (samples.first(), samples.last()) else {
            return Span::default();
        };
        let counts = sum_known_counts(samples);
        Span {
            n: samples.len() as u64,
            t_first: first.t_s,
            t_last: last.t_s,
            angle_first_deg: first.angle_deg,
            angle_last_deg: last.angle_deg,
            counts: counts.clamp(i64::MIN as i128, i64::MAX as i128) as i64,
        }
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

/// The pulses of `samples`, those left out ([`PULSES_UNKNOWN`]) not among them, summed
/// exactly. Each count is taken as its 64 bits unsigned, `u = hi·2³² + lo`, less 2⁶⁴ where it
/// is negative: the halves and the signs are summed in 64-bit integers that cannot overflow
/// over a chunk, with no 128-bit add per sample, so the loop vectorizes.
fn sum_known_counts(samples: &[Sample]) -> i128 {
    // 2^31 values of at most 2^32 each stay under 2^63.
    const CHUNK: usize = 1 << 31;
    samples
        .chunks(CHUNK)
        .map(|chunk| {
            let (hi, lo, negative) = chunk.iter().fold((0u64, 0u64, 0u64), |(hi, lo, neg), s| {
                let known = if s.counts == PULSES_UNKNOWN {
                    0
                } else {
                    s.counts
                };
                let c = known as u64;
                (hi + (c >> 32), lo + (c & 0xffff_ffff), neg + (c >> 63))
            });
            ((hi as i128) << 32) + lo as i128 - ((negative as i128) << 64)
        })
        .sum()
}

/// True when sample `s` lies beyond a pass's window of `limit_deg` from the angle of its first
/// sample, `first_deg` (the window ends before the first such sample).
#[inline(always)]
pub(super) fn beyond_window(first_deg: f64, limit_deg: f64, s: &Sample) -> bool {
    (s.angle_deg - first_deg).abs() > limit_deg
}

/// True when sample `s` is a plain one inside a pass's window: its increment is known (not
/// [`PULSES_UNKNOWN`]) and it is not [`beyond_window`]. Branch-free, so a group's checks
/// vectorize beside its sums.
#[inline(always)]
pub(super) fn plain_inside(first_deg: f64, limit_deg: f64, s: &Sample) -> bool {
    (s.counts != PULSES_UNKNOWN) & !beyond_window(first_deg, limit_deg, s)
}

/// The samples of a pass's window of `limit_deg` (infinite: no window): up to the first
/// beyond it ([`beyond_window`]).
pub(super) fn window(samples: &[Sample], limit_deg: f64) -> &[Sample] {
    match samples.first() {
        Some(first) if limit_deg.is_finite() => {
            let cut = samples
                .iter()
                .position(|s| beyond_window(first.angle_deg, limit_deg, s))
                .unwrap_or(samples.len());
            &samples[..cut]
        }
        _ => samples,
    }
}

/// The angle window (deg) of the whole revolutions in `revs` revolutions. A run of exactly N
/// revolutions measures N·360° less a little encoder noise: 0.001 rev (0.36°) of slack keeps it
/// at N instead of cutting it to N − 1.
pub(super) fn whole_revolutions_deg(revs: f64) -> f64 {
    (revs + 1e-3).floor() * 360.0 + 0.36
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The halves-and-signs sum is the plain 128-bit sum, at the extremes of the range too.
    #[test]
    fn known_counts_sum_as_128_bit_integers() {
        let values = [
            0,
            1,
            -1,
            38,
            -38,
            i64::MAX,
            i64::MIN + 1,
            PULSES_UNKNOWN,
            1 << 32,
            -(1 << 32),
            (1 << 32) - 1,
            0x1234_5678_9abc_def0,
            -0x1234_5678_9abc_def0,
        ];
        for n in [0, 1, 2, 7, 64, 1000] {
            let samples: Vec<Sample> = (0..n)
                .map(|i: usize| Sample {
                    t_s: i as f64,
                    angle_deg: 0.0,
                    counts: values[(i * 7 + n) % values.len()],
                })
                .collect();
            let plain: i128 = samples
                .iter()
                .filter(|s| s.counts != PULSES_UNKNOWN)
                .map(|s| s.counts as i128)
                .sum();
            assert_eq!(sum_known_counts(&samples), plain, "{n} samples");
        }
    }

    fn fields(s: &Span) -> (u64, f64, f64, f64, f64, i64) {
        let (a, b) = (s.angle_first_deg, s.angle_last_deg);
        (s.n, s.t_first, s.t_last, a, b, s.counts)
    }

    /// A slice's span taken at once is the one pushed sample by sample: the ends, the count
    /// and the pulses, a left-out increment's not among them; an empty slice has none.
    #[test]
    fn a_slice_spans_as_its_samples_pushed() {
        let mut samples: Vec<Sample> = (0..10_001)
            .map(|i| Sample {
                t_s: 0.001 * i as f64,
                angle_deg: 5.0 - 0.01 * i as f64,
                counts: if i == 0 { 0 } else { 38 + (i % 3) as i64 },
            })
            .collect();
        samples[4321].counts = PULSES_UNKNOWN;
        let mut pushed = Span::default();
        samples.iter().for_each(|s| pushed.push(s));
        assert_eq!(fields(&Span::of_slice(&samples)), fields(&pushed));
        assert_eq!(fields(&Span::of_slice(&[])), fields(&Span::default()));
    }
}
