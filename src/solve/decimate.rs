//! A session decimated for the noise-estimation fits (a session's own first fit, and the joint
//! fit with harmonics of a solve of both directions): every `G`-th sample of
//! the pass's window and its last, each carrying the pulses counted since the one kept before
//! it; a source ([`Decimated`]) that does it on each pass, held in memory or streamed alike.
//!
//! The model is linear in the increments: an increment over `G` sampling periods is the sum
//! of the `G` it spans, its regressors are theirs summed (the Earth term's interval average,
//! the harmonics' and the bias' telescoping differences), and its noise is the walk over `G`
//! periods plus the quantization at its two ends (`e_end − e_start`: the same differenced
//! white term, tridiagonal as before). So the GLS of the decimated samples is an exact GLS of
//! the same model with the same noise, on fewer, longer increments: it loses only what the
//! increments inside a group add about slow terms (its parameters scatter more, within a few
//! times their σ), for a sixteenth of the rows and of the time. The noise fit only needs
//! parameters good enough to take the Earth term and the encoder harmonics out of the
//! residuals; what it leaves sits at the table rate and its harmonics, the bins the spectrum
//! leaves out. The final fit uses every sample.

use super::preprocess::PULSES_UNKNOWN;
use super::span::{beyond_window, plain_inside, Span};
use super::SampleSource;
use crate::input::InputError;
use crate::session::Sample;

/// Most samples a group spans.
const MOST_PER_GROUP: usize = 16;

/// Fewest increments a decimated session keeps (a shorter one is used as it is).
const LEAST_KEPT_ROWS: u64 = 16_384;

/// Most table angle a decimated increment spans, degrees (0.16° at 10 °/s and 1 kHz): its
/// regressors stay those of a near-uniform turn, and its rows are built by the Taylor step
/// (a half step under `SMALL_HALF_STEP_RAD`, 0.23°) instead of a `sin_cos` or three per row.
const MOST_STEP_DEG: f64 = 0.2;
const _: () = assert!(
    MOST_STEP_DEG / 2.0 * std::f64::consts::PI / 180.0 < crate::model::phasor::SMALL_HALF_STEP_RAD
);

/// Samples per group for a session of this span (1: not worth decimating).
fn per_group(span: &Span) -> usize {
    let rows = span.n.saturating_sub(1);
    let step_deg = (span.angle_last_deg - span.angle_first_deg).abs() / rows.max(1) as f64;
    let by_angle = if step_deg > 0.0 {
        (MOST_STEP_DEG / step_deg).min(MOST_PER_GROUP as f64) as usize
    } else {
        1
    };
    ((rows / LEAST_KEPT_ROWS) as usize).min(by_angle)
}

/// A session's samples decimated on every pass: the window of `work` (its whole-revolution
/// limit) at every `G`-th sample and its last. An increment left out (a repair's
/// [`PULSES_UNKNOWN`]) ends the group before it and is passed on as it is.
pub(super) struct Decimated<'a, S> {
    inner: &'a S,
    every: usize,
    limit_deg: f64,
}

impl<'a, S: SampleSource> Decimated<'a, S> {
    /// A session of `span` for a noise fit over the window of `limit_deg` (whole
    /// revolutions, if trimming); `None` when a group would be a single sample (a short
    /// session, or a slow table).
    pub(super) fn new(inner: &'a S, span: &Span, limit_deg: Option<f64>) -> Option<Self> {
        Self::every(inner, per_group(span), limit_deg)
    }

    /// Groups of `every` samples (`None` below 2): a residual series held at that stride
    /// ([`held_stride`](super::noise_spectrum::held_stride)) taken from the decimated
    /// session, its rows the sums of those the series would sum.
    pub(super) fn every(inner: &'a S, every: usize, limit_deg: Option<f64>) -> Option<Self> {
        (every >= 2).then(|| Decimated {
            inner,
            every,
            limit_deg: limit_deg.unwrap_or(f64::INFINITY),
        })
    }
}

/// Samples in memory decimated by `every` as a [`Decimated`] pass takes them, with no window
/// (the slice is one already): for a pass split into parts, each starting at a group's end.
pub(super) fn decimated_slice(
    samples: &[Sample],
    every: usize,
) -> DecimatedPass<'_, std::iter::Empty<Result<Sample, InputError>>> {
    DecimatedPass::of_slice(samples, every, f64::INFINITY)
}

impl<S: SampleSource> SampleSource for Decimated<'_, S> {
    type Iter<'b>
        = DecimatedPass<'b, S::Iter<'b>>
    where
        Self: 'b;

    fn pass(&self) -> Result<Self::Iter<'_>, InputError> {
        // Samples in memory are read from their slice (a pass of the source may carry each
        // through its own layers).
        Ok(match self.inner.as_slice() {
            Some(slice) => DecimatedPass::of_slice(slice, self.every, self.limit_deg),
            None => DecimatedPass::Each(DecimatedIter::new(
                Either::Pass(self.inner.pass()?),
                self.every,
                self.limit_deg,
            )),
        })
    }
}

/// A [`Decimated`] pass: whole groups of a slice at a time while no increment of a group is
/// left out and no sample of it lies beyond the window, sample by sample from the first group
/// that has either (and from a stream); the same samples either way. Each group is checked as
/// its pulses are summed, so the slice is read once, not scanned for either beforehand.
pub(super) enum DecimatedPass<'a, I> {
    Groups {
        first: Option<Sample>,
        /// The samples after the first, up to the window's end or past it.
        rest: &'a [Sample],
        every: usize,
        /// The angle of the pass's first sample and the window's limit from it, degrees.
        first_angle_deg: f64,
        limit_deg: f64,
    },
    Each(DecimatedIter<Either<'a, I>>),
}

impl<'a, I> DecimatedPass<'a, I> {
    fn of_slice(samples: &'a [Sample], every: usize, limit_deg: f64) -> Self {
        let first = samples.first().copied();
        DecimatedPass::Groups {
            first,
            rest: samples.get(1..).unwrap_or(&[]),
            every,
            // (No angle for an empty slice: it has no group to check.)
            first_angle_deg: first.map_or(0.0, |s| s.angle_deg),
            limit_deg,
        }
    }
}

/// A whole group's pulses when every increment of it is known and every sample lies inside
/// the window; `None` otherwise. In four partial sums (integers: the same total in any
/// order), so a group of 16 is four vector adds, not eight of them and eight scalar; the
/// checks are branch-free over the group, as the sums are.
#[inline(always)]
fn plain_group_pulses(g: &[Sample], first_angle_deg: f64, limit_deg: f64) -> Option<i64> {
    let mut quads = g.chunks_exact(4);
    let mut four = [0i64; 4];
    let mut plain = true;
    for q in &mut quads {
        for (sum, s) in four.iter_mut().zip(q) {
            *sum = sum.wrapping_add(s.counts);
            plain &= plain_inside(first_angle_deg, limit_deg, s);
        }
    }
    let mut rest = 0i64;
    for s in quads.remainder() {
        rest = rest.wrapping_add(s.counts);
        plain &= plain_inside(first_angle_deg, limit_deg, s);
    }
    plain.then(|| (four[0] + four[1]) + (four[2] + four[3]) + rest)
}

impl<I: Iterator<Item = Result<Sample, InputError>>> Iterator for DecimatedPass<'_, I> {
    type Item = Result<Sample, InputError>;

    #[inline]
    fn next(&mut self) -> Option<Self::Item> {
        match self {
            DecimatedPass::Groups {
                first,
                rest,
                every,
                first_angle_deg,
                limit_deg,
            } => {
                if let Some(s) = first.take() {
                    return Some(Ok(s));
                }
                if rest.is_empty() {
                    return None;
                }
                let g = &rest[..(*every).min(rest.len())];
                match plain_group_pulses(g, *first_angle_deg, *limit_deg) {
                    // A group's last sample, carrying the group's pulses (the total
                    // DecimatedIter gives).
                    Some(counts) => {
                        *rest = &rest[g.len()..];
                        Some(Ok(Sample {
                            counts,
                            ..g[g.len() - 1]
                        }))
                    }
                    // From this group on, sample by sample: it starts a group, after the
                    // pass's first sample, as the groups before it did.
                    None => {
                        let mut each =
                            DecimatedIter::new(Either::Slice(rest.iter()), *every, *limit_deg);
                        each.first_angle_deg = Some(*first_angle_deg);
                        *self = DecimatedPass::Each(each);
                        self.next()
                    }
                }
            }
            DecimatedPass::Each(each) => each.next(),
        }
    }
}

/// The samples a [`Decimated`] pass reads: a slice, or a pass of its source.
pub(super) enum Either<'a, I> {
    Slice(std::slice::Iter<'a, Sample>),
    Pass(I),
}

impl<I: Iterator<Item = Result<Sample, InputError>>> Iterator for Either<'_, I> {
    type Item = Result<Sample, InputError>;

    #[inline]
    fn next(&mut self) -> Option<Self::Item> {
        match self {
            Either::Slice(s) => s.next().map(|s| Ok(*s)),
            Either::Pass(p) => p.next(),
        }
    }
}

/// One pass of a [`Decimated`] source.
pub(super) struct DecimatedIter<I> {
    inner: I,
    every: usize,
    limit_deg: f64,
    first_angle_deg: Option<f64>,
    /// The latest sample not yet passed on, its pulses those since the last one passed on.
    pending: Option<Sample>,
    in_group: usize,
    /// A sample to pass on after `pending` (an increment left out).
    queued: Option<Sample>,
    done: bool,
}

impl<I> DecimatedIter<I> {
    fn new(inner: I, every: usize, limit_deg: f64) -> Self {
        DecimatedIter {
            inner,
            every,
            limit_deg,
            first_angle_deg: None,
            pending: None,
            in_group: 0,
            queued: None,
            done: false,
        }
    }
}

impl<I: Iterator<Item = Result<Sample, InputError>>> Iterator for DecimatedIter<I> {
    type Item = Result<Sample, InputError>;

    fn next(&mut self) -> Option<Self::Item> {
        if let Some(s) = self.queued.take() {
            return Some(Ok(s));
        }
        loop {
            if self.done {
                return None;
            }
            let s = match self.inner.next() {
                Some(Ok(s)) => s,
                Some(Err(e)) => return Some(Err(e)),
                None => {
                    self.done = true;
                    return self.pending.take().map(Ok);
                }
            };
            let Some(a0) = self.first_angle_deg else {
                self.first_angle_deg = Some(s.angle_deg);
                return Some(Ok(s));
            };
            // The window ends before the first sample beyond the limit (as a pass's does).
            if beyond_window(a0, self.limit_deg, &s) {
                self.done = true;
                return self.pending.take().map(Ok);
            }
            if s.counts == PULSES_UNKNOWN {
                self.in_group = 0;
                return match self.pending.take() {
                    Some(p) => {
                        self.queued = Some(s);
                        Some(Ok(p))
                    }
                    None => Some(Ok(s)),
                };
            }
            let counts = self.pending.map_or(0, |p| p.counts) + s.counts;
            self.in_group += 1;
            if self.in_group == self.every {
                self.in_group = 0;
                self.pending = None;
                return Some(Ok(Sample { counts, ..s }));
            }
            self.pending = Some(Sample { counts, ..s });
        }
    }
}

#[cfg(test)]
mod tests;
