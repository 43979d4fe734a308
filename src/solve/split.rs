//! An in-memory accumulate pass split into chunks: two threads, four chunks a thread side by
//! side in vector lanes ([`lanes`]) where the model is plain, merged exactly
//! ([`merge_chain`]).

use super::decimate::decimated_slice;
use super::lanes;
use super::noise_spectrum::ResidualSeries;
use super::passes::{accumulate_rows, RowPass, Step, Work};
use super::rows::{Layout, ResidualWeights, RowBuilder};
use super::span::Span;
use super::whitening::{
    self, merge_chain, GlsAccumulator, IncrementNoise, NormalEquations, RmsSums,
};
use super::SolveError;
use crate::cores::{joined, two_threads};
use crate::memory::vec_on_huge_pages;
use crate::model::EncoderError;
use crate::session::Sample;
use nalgebra::DVector;

/// In-memory passes at least this long are split into chunks (threads, vector lanes).
const SPLIT_MIN_SAMPLES: usize = 50_000;

/// Consecutive steps the lanes may fail to take (each then goes row by row) before a thread
/// leaves the rest of its chunks to the block loops.
const LANE_MISSES: u32 = 16;

/// One chunk of a split pass: the rows from sample `start` to sample `end`, which the next
/// chunk (if `followed`) shares as its first.
struct Chunk<const M: usize, const P: usize> {
    pass: RowPass<M, P>,
    acc: GlsAccumulator<M, P>,
    start: usize,
    end: usize,
    /// The next sample to take.
    next: usize,
    followed: bool,
}

/// What every chunk of an accumulate pass is built with.
pub(super) struct ChunkSetup<'a> {
    pub(super) work: &'a Work,
    pub(super) layout: &'a Layout,
    pub(super) compensation: Option<&'a EncoderError>,
    pub(super) noise: IncrementNoise,
    /// What is summed for the residual RMS (a sum against given parameters: not in the
    /// lanes).
    pub(super) rms: RmsSums<'a>,
}

impl<const M: usize, const P: usize> Chunk<M, P> {
    /// A chunk of `samples`, already cut to the pass's window.
    fn new(samples: &[Sample], setup: &ChunkSetup<'_>, start: usize, end: usize) -> Self {
        let pass = chunk_pass::<M, P>(samples, setup.work, setup.layout, setup.compensation);
        let acc = setup.rms.accumulator(setup.noise, start > 0);
        Chunk {
            pass,
            acc,
            start,
            end,
            next: start,
            followed: end + 1 < samples.len(),
        }
    }

    /// The last sample of the chunk's ordinary rows (a followed chunk's last row is special).
    fn last_plain(&self) -> usize {
        self.end - self.followed as usize
    }

    /// Take samples `next..to` one at a time.
    fn step_to(&mut self, samples: &[Sample], to: usize) {
        let mut row = [0.0; P];
        for s in &samples[self.next..to] {
            // (No cut: the window was applied before the split.)
            if let Step::Row(dt) = self.pass.step_one(s, &mut row) {
                self.acc.push::<false>(&row, dt);
            }
        }
        self.next = self.next.max(to);
    }

    /// The rest of the chunk: its ordinary rows by the block loops, then the shared last row.
    fn finish(&mut self, samples: &[Sample]) -> Result<(), SolveError> {
        let to = self.last_plain() + 1;
        let rest = samples[self.next.min(to)..to].iter().map(|s| Ok(*s));
        accumulate_rows(&mut self.pass, rest, &mut self.acc)?;
        self.next = to;
        if self.followed {
            let mut row = [0.0; P];
            if let Step::Row(dt) = self.pass.step_one(&samples[self.end], &mut row) {
                self.acc.push_last_of_chunk(&row, dt);
            }
            self.next = self.end + 1;
        }
        Ok(())
    }
}

/// Accumulate a thread's chunks: four side by side in vector lanes where [`lanes`] can take
/// them, each after the other otherwise.
/// Returns the steps taken in lanes (four rows each).
fn run_chunks<const M: usize, const P: usize>(
    samples: &[Sample],
    chunks: &mut [Chunk<M, P>],
) -> Result<u64, SolveError> {
    let mut lane_steps = 0;
    // The first sample and the first row (the chunk's shared one) row by row (a one-row
    // chunk's row is its special last one: `finish` takes it).
    for c in chunks.iter_mut() {
        c.step_to(samples, (c.start + 2).min(c.last_plain() + 1));
    }
    if let Ok(four) = <&mut [Chunk<M, P>; 4]>::try_from(&mut *chunks) {
        let config = four[0].pass.rows.clone();
        // Steps in a row the lanes could not take; past a few, the data are not plain here
        // (say, every step too large) and the block loops in `finish` take the rest.
        let mut misses = 0;
        while misses <= LANE_MISSES {
            let steps = four
                .iter()
                .map(|c| (c.last_plain() + 1).saturating_sub(c.next))
                .min()
                .unwrap_or(0);
            if steps == 0 {
                break;
            }
            let done = lanes::advance::<M, P>(
                &config,
                four.each_mut().map(|c| lanes::Lane {
                    state: &mut c.pass.rows.state,
                    acc: &mut c.acc,
                    samples: &samples[c.next..],
                }),
                steps,
            );
            lane_steps += done.steps as u64;
            misses = if done.steps == 0 { misses + 1 } else { 0 };
            for (c, counts) in four.iter_mut().zip(done.counts) {
                if done.steps > 0 {
                    let last = &samples[c.next + done.steps - 1];
                    c.pass.span.extend(last, done.steps as u64, counts);
                }
                c.next += done.steps;
            }
            if done.steps == steps {
                break;
            }
            // A step the lanes do not take: one row by row in every chunk, then on.
            for c in four.iter_mut() {
                c.step_to(samples, c.next + 1);
            }
        }
    }
    for c in chunks.iter_mut() {
        c.finish(samples)?;
    }
    Ok(lane_steps)
}

/// What a split pass gives.
pub(super) struct Split {
    pub(super) equations: NormalEquations,
    pub(super) span: Span,
    /// Chunks, and the steps taken in vector lanes (four rows each).
    pub(super) chunks: usize,
    pub(super) lane_steps: u64,
}

/// An accumulate pass over in-memory samples in chunks, merged exactly ([`merge_chain`]): the
/// same equations as one pass, to rounding. Two threads (or one) of four chunks each in
/// vector lanes where the model is plain, of one chunk each otherwise; `None` where the pass
/// is not worth splitting.
pub(super) fn accumulate_split<const M: usize, const P: usize>(
    samples: &[Sample],
    setup: &ChunkSetup<'_>,
) -> Option<Result<Split, SolveError>> {
    let (work, noise) = (setup.work, setup.noise);
    // The window first, so the chunks need no check of their own.
    let samples = work.window_of(samples);
    if samples.len() < SPLIT_MIN_SAMPLES {
        return None;
    }
    let threads = if two_threads() { 2 } else { 1 };
    let probe = RowBuilder::new(
        work.setup.clone(),
        *setup.layout,
        setup.compensation.cloned(),
    );
    // Chunk bounds (sample indices) for k chunks of equal rows.
    let rows = samples.len() - 1;
    let bounds_for = |k: usize| -> Vec<usize> {
        (0..=k)
            .map(|i| if i == k { rows } else { i * (rows / k) })
            .collect()
    };
    // Four chunks a thread, in vector lanes, where the model is plain and every middle chunk
    // has enough random walk to be whitened apart (see `merge_chain`; a gap in time can make
    // some chunks far shorter than the rest).
    let lane_bounds = bounds_for(4 * threads);
    let shortest_middle_s = lane_bounds[1..]
        .windows(2)
        .take(4 * threads - 2)
        .map(|b| samples[b[1]].t_s - samples[b[0]].t_s)
        .fold(f64::INFINITY, f64::min);
    let walk = noise.arw_var_rad2_per_s * shortest_middle_s;
    let lanes_fit = walk >= whitening::MIDDLE_CHUNK_MIN_WALK * noise.diff_var_rad2;
    let rss_against = matches!(setup.rms, RmsSums::Against(_));
    let in_lanes = lanes_fit && !rss_against && lanes::usable::<M>(&probe);
    let (per_thread, bounds) = if in_lanes {
        (4, lane_bounds)
    } else {
        (1, bounds_for(threads))
    };
    let k = threads * per_thread;
    if k < 2 {
        return None;
    }
    let mut chunks: Vec<Chunk<M, P>> = bounds
        .windows(2)
        .map(|b| Chunk::new(samples, setup, b[0], b[1]))
        .collect();
    let result = std::thread::scope(|scope| {
        let (mine, theirs) = chunks.split_at_mut(per_thread);
        let other = (!theirs.is_empty()).then(|| scope.spawn(|| run_chunks(samples, theirs)));
        let a = run_chunks(samples, mine);
        let b = other.map_or(Ok(0), joined);
        Ok::<_, SolveError>(a? + b?)
    });
    let lane_steps = match result {
        Ok(n) => n,
        Err(e) => return Some(Err(e)),
    };
    let accs: Vec<&GlsAccumulator<M, P>> = chunks.iter().map(|c| &c.acc).collect();
    let eq = merge_chain(&accs);
    let span = chunks[1..].iter().fold(chunks[0].pass.span, |span, c| {
        Span::joined(&span, &c.pass.span, &samples[c.start])
    });
    Some(Ok(Split {
        equations: eq,
        span,
        chunks: k,
        lane_steps,
    }))
}

/// A pass's row builder for the chunk of `samples` (the window, applied already) that starts
/// at one of them: the pass's angle and time origins, no limit of its own.
fn chunk_pass<const M: usize, const P: usize>(
    samples: &[Sample],
    work: &Work,
    layout: &Layout,
    compensation: Option<&EncoderError>,
) -> RowPass<M, P> {
    let mut pass = RowPass::<M, P>::new(work, layout, compensation);
    pass.first_angle_deg = Some(samples[0].angle_deg);
    pass.rows.set_time_origin(samples[0].t_s);
    pass.limit_deg = f64::INFINITY;
    pass
}

/// The residual series against `x` of in-memory samples decimated by `every` (1: every
/// row), in two halves on two threads, each writing its residuals into its part of one
/// buffer (on huge pages), in order: the series is the one pass's, to the rounding of the
/// second half's first phasor. `None` where the pass is not worth splitting.
pub(super) fn residuals_split<const M: usize, const P: usize>(
    samples: &[Sample],
    work: &Work,
    layout: &Layout,
    compensation: Option<&EncoderError>,
    x: &DVector<f64>,
    every: usize,
) -> Option<Result<(ResidualSeries, Span), SolveError>> {
    let samples = work.window_of(samples);
    if samples.len() < SPLIT_MIN_SAMPLES || !two_threads() {
        return None;
    }
    let weights = ResidualWeights::<P>::new::<M>(x.as_slice());
    // Halves sharing their middle sample (the second's first, to start its builder), the
    // middle at a group's end so that the second half's groups are the pass's. Each writes
    // into its part of the buffer, sized for the rows a half gives without a left-out
    // increment (a sample with unknown pulses ends a group early: should a half give more,
    // the pass is not split), and the second's are moved up to the first's after.
    let every = every.max(1);
    let middle = samples.len() / 2 / every * every;
    let rows_of = |samples_in: usize| (samples_in - 1).div_ceil(every);
    let (first_slots, second_slots) = (rows_of(middle + 1), rows_of(samples.len() - middle));
    let mut all: Vec<f64> = vec_on_huge_pages(first_slots + second_slots);
    all.resize(first_slots + second_slots, 0.0);
    let (first_part, second_part) = all.split_at_mut(first_slots);
    // The pass's origins are the window's first sample's, in both halves.
    let half = |part: &[Sample], out: &mut [f64]| {
        let mut pass = chunk_pass::<M, P>(samples, work, layout, compensation);
        let (mut n, mut dt_sum_s) = (0, 0.0);
        let push = |rows: &[[f64; P]], dts: &[f64]| {
            for (row, &dt) in rows.iter().zip(dts) {
                if let Some(slot) = out.get_mut(n) {
                    *slot = row[0];
                }
                n += 1;
                dt_sum_s += dt;
            }
        };
        if every > 1 {
            pass.run_residuals_of(decimated_slice(part, every), &weights, push)?;
        } else {
            pass.run_residuals(&part, &weights, push)?;
        }
        Ok::<_, SolveError>((n, dt_sum_s, pass.span))
    };
    let halves = std::thread::scope(|scope| {
        let second = scope.spawn(|| half(&samples[middle..], second_part));
        let first = half(&samples[..=middle], first_part);
        (first, joined(second))
    });
    let ((first_rows, first_dt_s, first_span), (second_rows, second_dt_s, second_span)) =
        match halves {
            (Ok(a), Ok(b)) => (a, b),
            (Err(e), _) | (_, Err(e)) => return Some(Err(e)),
        };
    if first_rows > first_slots || second_rows > second_slots {
        return None;
    }
    all.copy_within(first_slots..first_slots + second_rows, first_rows);
    all.truncate(first_rows + second_rows);
    Some(Ok((
        ResidualSeries::from_rows(all, first_dt_s + second_dt_s),
        Span::joined(&first_span, &second_span, &samples[middle]),
    )))
}
