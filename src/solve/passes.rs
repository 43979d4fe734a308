//! One pass over a session: samples through the window, into rows, into a consumer (the
//! whitening accumulator, the residual series, the residual profile). The per-sample step and
//! the row feed the hot loops pull from live here.

use super::decimate::Decimated;
use super::noise_spectrum::ResidualSeries;
use super::preprocess::{Setup, PULSES_UNKNOWN};
#[cfg(target_arch = "x86_64")]
use super::rows::RowStep;
use super::rows::{Layout, ResidualWeights, RowBuilder, RowState, RowsOut};
use super::span::{beyond_window, plain_inside, window, Span};
use super::split::{accumulate_split, residuals_split, ChunkSetup};
use super::whitening::{self, GlsAccumulator, IncrementNoise, NormalEquations, RmsSums};
use super::{NoiseSource, SampleSource, SessionInput, SolveError, MAX_HARMONICS};
use crate::input::InputError;
use crate::model::{EncoderError, ARCSEC_PER_RAD};
use crate::session::Sample;
use nalgebra::DVector;

/// Per-session working state of the GLS solve.
#[derive(Clone)]
pub(super) struct Work {
    pub(super) setup: Setup,
    pub(super) noise: IncrementNoise,
    pub(super) noise_source: NoiseSource,
    /// How an estimated noise level widens the azimuth σ for its own scatter (1 otherwise).
    pub(super) noise_sigma_factor: f64,
    /// Relative 1σ of an estimated walk variance (`None` when not estimated).
    pub(super) walk_relative_sigma: Option<f64>,
    pub(super) span: Span,
    /// Sample-count limit of the window (whole revolutions), if trimming.
    pub(super) angle_limit_deg: Option<f64>,
    /// False when the span was left to the final pass (one session, ARW known, no trimming).
    pub(super) span_known: bool,
    /// The window of the session's slice (held in memory), found once for the split passes
    /// and the spectrum's plan to take ([`Work::find_window`]).
    pub(super) window_rows: Option<FoundWindow>,
}

/// A window found in a session's slice: which slice (its first sample's address and its
/// length), under which limit (its bits), and how many of its samples lie inside.
#[derive(Clone, Copy, Debug)]
pub(super) struct FoundWindow {
    start: usize,
    len: usize,
    limit_bits: u64,
    inside: usize,
}

impl Work {
    /// The window of the session's slice, `samples`, under the limit now set, for
    /// [`window_rows`](Self::window_rows): the split passes then take it
    /// ([`window_of`](Self::window_of)) without a scan each.
    pub(super) fn find_window(&self, samples: &[Sample]) -> FoundWindow {
        let limit_deg = self.angle_limit_deg.unwrap_or(f64::INFINITY);
        FoundWindow {
            start: samples.as_ptr() as usize,
            len: samples.len(),
            limit_bits: limit_deg.to_bits(),
            inside: window(samples, limit_deg).len(),
        }
    }

    /// The samples of a pass's window in the session's slice, `samples`: as found before for
    /// that very slice and limit, else found now.
    pub(super) fn window_of<'a>(&self, samples: &'a [Sample]) -> &'a [Sample] {
        let limit_deg = self.angle_limit_deg.unwrap_or(f64::INFINITY);
        match self.window_rows {
            Some(w)
                if w.start == samples.as_ptr() as usize
                    && w.len == samples.len()
                    && w.limit_bits == limit_deg.to_bits() =>
            {
                &samples[..w.inside]
            }
            _ => window(samples, limit_deg),
        }
    }
}

/// Longest row (columns + 1) `with_row_len!` dispatches: its last arm.
const MAX_ROW_LEN: usize = 29;

// The longest row is the model with the most harmonics, bias and drift.
const _: () = assert!(Layout::with_bias_for_row_len(MAX_ROW_LEN).harmonics == MAX_HARMONICS);
const _: () = assert!(Layout::with_bias_for_row_len(MAX_ROW_LEN).drift);

/// Call `$f::<M, P, _>(args)` with the const `M` = `$m` (row length: columns + 1, at most
/// [`MAX_ROW_LEN`]) and `P` the row padded to whole 4-lane vectors.
macro_rules! with_row_len {
    ($m:expr, $f:ident ( $($arg:expr),* )) => {
        match $m {
            4 => $f::<4, 4, _>($($arg),*), 5 => $f::<5, 8, _>($($arg),*),
            6 => $f::<6, 8, _>($($arg),*), 7 => $f::<7, 8, _>($($arg),*),
            8 => $f::<8, 8, _>($($arg),*), 9 => $f::<9, 12, _>($($arg),*),
            10 => $f::<10, 12, _>($($arg),*), 11 => $f::<11, 12, _>($($arg),*),
            12 => $f::<12, 12, _>($($arg),*), 13 => $f::<13, 16, _>($($arg),*),
            14 => $f::<14, 16, _>($($arg),*), 15 => $f::<15, 16, _>($($arg),*),
            16 => $f::<16, 16, _>($($arg),*), 17 => $f::<17, 20, _>($($arg),*),
            18 => $f::<18, 20, _>($($arg),*), 19 => $f::<19, 20, _>($($arg),*),
            20 => $f::<20, 20, _>($($arg),*), 21 => $f::<21, 24, _>($($arg),*),
            22 => $f::<22, 24, _>($($arg),*), 23 => $f::<23, 24, _>($($arg),*),
            24 => $f::<24, 24, _>($($arg),*), 25 => $f::<25, 28, _>($($arg),*),
            26 => $f::<26, 28, _>($($arg),*), 27 => $f::<27, 28, _>($($arg),*),
            28 => $f::<28, 28, _>($($arg),*), 29 => $f::<29, 32, _>($($arg),*),
            other => Err(SolveError::UnsupportedModel { columns: other - 1 }),
        }
    };
}

/// What one pass over a session computes.
pub(super) enum PassKind<'a> {
    /// Whitened normal equations, and what `rms` says for the residual RMS.
    Accumulate {
        noise: IncrementNoise,
        rms: RmsSums<'a>,
    },
    /// Residual statistics against parameters `x`, of the session decimated by `every`
    /// (1: every row; [`Decimated::every`]).
    Residuals { x: &'a DVector<f64>, every: usize },
    /// Mean residual against table angle, in `bins` bins over a revolution.
    Profile { x: &'a DVector<f64>, bins: usize },
}

pub(super) enum PassOutput {
    Equations(NormalEquations),
    Residuals(ResidualSeries),
    Profile(Vec<(f64, f64)>),
}

/// One pass over a session with a layout: preprocess, build rows, accumulate.
pub(super) fn run_pass<S: SampleSource>(
    input: &SessionInput<S>,
    work: &Work,
    layout: &Layout,
    compensation: Option<&EncoderError>,
    kind: PassKind<'_>,
) -> Result<(PassOutput, Span), SolveError> {
    let started = std::time::Instant::now();
    let name = match kind {
        PassKind::Accumulate { .. } => "accumulate",
        PassKind::Residuals { .. } => "residuals",
        PassKind::Profile { .. } => "profile",
    };
    let out = with_row_len!(
        layout.columns() + 1,
        run_pass_m(input, work, layout, compensation, kind)
    );
    tracing::debug!(
        session = input.name,
        columns = layout.columns(),
        "{name} pass: {:.1} ms",
        started.elapsed().as_secs_f64() * 1e3
    );
    out
}

fn run_pass_m<const M: usize, const P: usize, S: SampleSource>(
    input: &SessionInput<S>,
    work: &Work,
    layout: &Layout,
    compensation: Option<&EncoderError>,
    kind: PassKind<'_>,
) -> Result<(PassOutput, Span), SolveError> {
    let mut pass = RowPass::<M, P>::new(work, layout, compensation);
    let out = match kind {
        PassKind::Accumulate { noise, rms } => {
            let in_memory = input.source.as_slice();
            if let Some(samples) = in_memory {
                let setup = ChunkSetup {
                    work,
                    layout,
                    compensation,
                    noise,
                    rms,
                };
                if let Some(r) = accumulate_split::<M, P>(samples, &setup) {
                    let split = r?;
                    tracing::debug!(
                        chunks = split.chunks,
                        rows_in_lanes = 4 * split.lane_steps,
                        rows = split.equations.rows,
                        "pass split"
                    );
                    return Ok((PassOutput::Equations(split.equations), split.span));
                }
            }
            let mut acc = rms.accumulator::<M, P>(noise, false);
            match in_memory {
                // Not split (a short pass, or a job with one core): over the slice itself, not
                // through the source's layers (a scanning tee, a repair) sample by sample.
                Some(samples) => {
                    accumulate_rows(&mut pass, SampleSource::pass(&samples)?, &mut acc)?
                }
                None => accumulate_rows(&mut pass, input.source.pass()?, &mut acc)?,
            }
            PassOutput::Equations(acc.equations())
        }
        PassKind::Residuals { x, every } => {
            let in_memory = input.source.as_slice();
            if let Some(samples) = in_memory {
                let split = residuals_split::<M, P>(samples, work, layout, compensation, x, every);
                if let Some(r) = split {
                    let (series, span) = r?;
                    return Ok((PassOutput::Residuals(series), span));
                }
            }
            // A series in memory tells how many residuals it gives (its window's at most).
            let mut stats = match in_memory {
                Some(samples) => ResidualSeries::with_capacity(samples.len() / every.max(1) + 1),
                None => ResidualSeries::new(),
            };
            let weights = ResidualWeights::<P>::new::<M>(x.as_slice());
            let push = |rows: &[[f64; P]], dts: &[f64]| stats.push_rows(rows, dts);
            match Decimated::every(&input.source, every, work.angle_limit_deg) {
                Some(decimated) => pass.run_residuals(&decimated, &weights, push)?,
                None => match in_memory {
                    Some(samples) => pass.run_residuals(&samples, &weights, push)?,
                    None => pass.run_residuals(&input.source, &weights, push)?,
                },
            }
            PassOutput::Residuals(stats)
        }
        PassKind::Profile { x, bins } => {
            // The cumulative residual is the gyro angle the model leaves unexplained; an encoder
            // error f puts −sinθ·(f(α) − f(α₀)) there, so −R/sinθ shows f against angle.
            let mut sum = vec![0.0; bins];
            let mut n = vec![0u64; bins];
            let mut cumulative = 0.0;
            let weights = ResidualWeights::<P>::new::<M>(x.as_slice());
            pass.run(&input.source, |v, _, angle_deg| {
                cumulative += weights.residual(v);
                let b = ((crate::model::wrap_deg_0_360(angle_deg) / 360.0 * bins as f64) as usize)
                    .min(bins - 1);
                sum[b] += cumulative;
                n[b] += 1;
            })?;
            let width = 360.0 / bins as f64;
            let scale = -ARCSEC_PER_RAD / work.setup.sin_theta;
            let means: Vec<(f64, f64)> = (0..bins)
                .filter(|&b| n[b] > 0)
                .map(|b| ((b as f64 + 0.5) * width, sum[b] / n[b] as f64 * scale))
                .collect();
            let mean = means.iter().map(|p| p.1).sum::<f64>() / means.len().max(1) as f64;
            PassOutput::Profile(means.into_iter().map(|(a, r)| (a, r - mean)).collect())
        }
    };
    Ok((out, pass.span))
}

/// The per-pass state of row building, with the loop generic over what consumes the rows.
pub(super) struct RowPass<const M: usize, const P: usize> {
    pub(super) rows: RowBuilder,
    pub(super) span: Span,
    pub(super) limit_deg: f64,
    /// Angle of the session's first sample (the window is measured from it), once seen.
    pub(super) first_angle_deg: Option<f64>,
    /// The pass reached the end of the window (and stopped there).
    cut: bool,
}

impl<const M: usize, const P: usize> RowPass<M, P> {
    pub(super) fn new(work: &Work, layout: &Layout, compensation: Option<&EncoderError>) -> Self {
        RowPass {
            rows: RowBuilder::new(work.setup.clone(), *layout, compensation.cloned()),
            span: Span::default(),
            limit_deg: work.angle_limit_deg.unwrap_or(f64::INFINITY),
            first_angle_deg: None,
            cut: false,
        }
    }

    #[inline(always)]
    pub(super) fn run<S: SampleSource>(
        &mut self,
        source: &S,
        f: impl FnMut(&[f64; P], f64, f64),
    ) -> Result<(), SolveError> {
        self.run_iter(source.pass()?, &mut FnSink(f))
    }

    /// One sample through the pass ([`step`]).
    #[inline(always)]
    pub(super) fn step_one(&mut self, s: &Sample, row: &mut [f64; P]) -> Step {
        let mut state = self.rows.state;
        let r = step::<M, P>(
            &self.rows,
            &mut state,
            &mut self.span,
            &mut self.first_angle_deg,
            self.limit_deg,
            s,
            row,
        );
        self.rows.state = state;
        r
    }

    /// Feed samples until the window ends, a block of rows at a time (four or eight at a time
    /// in vector lanes where the case allows, [`Feed::fill_m_avx2`], [`Feed::fill_m_avx512`]);
    /// `f(rows, dts)` for every block, each row's first value its residual against `weights`
    /// (rad) and `dts` the rows' intervals (s). For the residual passes: the rows
    /// [`run`](Self::run) gives, built as the accumulate passes build theirs.
    #[inline(always)]
    pub(super) fn run_residuals<S: SampleSource>(
        &mut self,
        source: &S,
        weights: &ResidualWeights<P>,
        f: impl FnMut(&[[f64; P]], &[f64]),
    ) -> Result<(), SolveError> {
        self.run_residuals_of(source.pass()?, weights, f)
    }

    /// [`run_residuals`](Self::run_residuals) over the samples `samples` yields.
    #[inline(always)]
    pub(super) fn run_residuals_of<I: Iterator<Item = Result<Sample, InputError>>>(
        &mut self,
        samples: I,
        weights: &ResidualWeights<P>,
        mut f: impl FnMut(&[[f64; P]], &[f64]),
    ) -> Result<(), SolveError> {
        let mut feed = Feed::new(self, samples);
        // The padding after M stays zero: rows only ever write their first M values.
        let mut block = [[0.0; P]; whitening::ROW_BLOCK];
        let mut dts_s = [0.0; whitening::ROW_BLOCK];
        #[cfg(target_arch = "x86_64")]
        let (vector, wide) = {
            let cpu = super::cpu::vectors();
            (cpu.avx2(), cpu.avx512())
        };
        loop {
            // Each row's residual in its first value.
            let by_rows =
                |feed: &mut Feed<I>, block: &mut [[f64; P]; whitening::ROW_BLOCK], dts| {
                    let k = feed.fill_m::<M, P>(block, dts);
                    for row in &mut block[..k] {
                        row[0] = weights.residual(row);
                    }
                    k
                };
            #[cfg(target_arch = "x86_64")]
            let k = if wide {
                // SAFETY: the CPU has AVX2, FMA, AVX-512F and AVX-512VL (checked above).
                unsafe {
                    feed.fill_m_avx512::<M, P>(&mut block, &mut dts_s, RowsOut::Residuals(weights))
                }
            } else if vector {
                // SAFETY: the CPU has AVX2 and FMA (checked above).
                unsafe {
                    feed.fill_m_avx2::<M, P>(&mut block, &mut dts_s, RowsOut::Residuals(weights))
                }
            } else {
                by_rows(&mut feed, &mut block, &mut dts_s)
            };
            #[cfg(not(target_arch = "x86_64"))]
            let k = by_rows(&mut feed, &mut block, &mut dts_s);
            f(&block[..k], &dts_s[..k]);
            // A sample with unknown pulses ends a block; a residual pass has no chain to
            // restart and goes on after it.
            if k == 0 && !std::mem::take(&mut feed.broke) {
                break;
            }
        }
        feed.finish(self)
    }

    /// Feed samples until the window ends; `sink.row(row, dt, angle)` for every row.
    #[inline(always)]
    fn run_iter<I: Iterator<Item = Result<Sample, InputError>>>(
        &mut self,
        samples: I,
        sink: &mut impl RowSink<P>,
    ) -> Result<(), SolveError> {
        let mut feed = Feed::new(self, samples);
        let mut row = [0.0; P];
        while let Some((dt, angle_deg)) = feed.next_row_m::<M, P>(&mut row) {
            sink.row(&row, dt, angle_deg);
        }
        feed.finish(self)
    }
}

/// A pass's samples turned into rows, one at a time: the solver's hot loop pulls from it. It
/// works on copies of the pass's builder and span (put back by [`Feed::finish`]) so that,
/// owned by the loop's function, they can live in registers.
pub(super) struct Feed<I> {
    /// The builder's configuration; its own `state` is stale while the feed runs.
    rows: RowBuilder,
    /// The builder's state, apart from it so a row by row pull borrows it without a copy
    /// (a few hundred bytes: a copy in and out per row was 8 % of a residual pass).
    state: RowState,
    pub(super) span: Span,
    first_angle_deg: Option<f64>,
    limit_deg: f64,
    cut: bool,
    /// The samples ran out.
    ended: bool,
    /// A sample with unknown pulses ended the chain of increments: the block before it is
    /// handed on, and the accumulator starts a new chain ([`accumulate_rows`]).
    broke: bool,
    /// Samples pulled past a break, to be pulled again (last first): at most a vector step's
    /// group less one.
    held: [Sample; 7],
    held_len: usize,
    failed: Option<InputError>,
    samples: I,
}

impl<I: Iterator<Item = Result<Sample, InputError>>> Feed<I> {
    pub(super) fn new<const M: usize, const P: usize>(pass: &RowPass<M, P>, samples: I) -> Self {
        Feed {
            rows: pass.rows.clone(),
            state: pass.rows.state,
            span: pass.span,
            first_angle_deg: pass.first_angle_deg,
            limit_deg: pass.limit_deg,
            cut: false,
            ended: false,
            broke: false,
            held: [Sample {
                t_s: 0.0,
                angle_deg: 0.0,
                counts: 0,
            }; 7],
            held_len: 0,
            failed: None,
            samples,
        }
    }

    /// Put the state back into the pass; the first bad sample, if any, as the error.
    fn finish<const M: usize, const P: usize>(
        self,
        pass: &mut RowPass<M, P>,
    ) -> Result<(), SolveError> {
        pass.rows = self.rows;
        pass.rows.state = self.state;
        pass.span = self.span;
        pass.first_angle_deg = self.first_angle_deg;
        pass.cut |= self.cut;
        match self.failed {
            Some(e) => Err(e.into()),
            None => Ok(()),
        }
    }

    /// The pass's next sample; `None` at the end or at a bad sample (kept as the error).
    #[inline(always)]
    fn pull(&mut self) -> Option<Sample> {
        if self.held_len > 0 {
            self.held_len -= 1;
            return Some(self.held[self.held_len]);
        }
        if self.ended {
            return None;
        }
        match self.samples.next() {
            Some(Ok(s)) => Some(s),
            Some(Err(e)) => {
                self.failed = Some(e);
                None
            }
            None => {
                self.ended = true;
                None
            }
        }
    }

    /// Up to a block of rows (see [`whitening::RowFeed::fill`]), with the builder's state and the
    /// span held in locals (registers) for the block.
    #[inline(always)]
    pub(super) fn fill_m<const M: usize, const P: usize>(
        &mut self,
        rows: &mut [[f64; P]; whitening::ROW_BLOCK],
        dts_s: &mut [f64; whitening::ROW_BLOCK],
    ) -> usize {
        if self.cut || self.broke || self.failed.is_some() || (self.ended && self.held_len == 0) {
            return 0;
        }
        let mut state = self.state;
        let mut span = self.span;
        let mut first_angle_deg = self.first_angle_deg;
        let limit_deg = self.limit_deg;
        let mut k = 0;
        while k < whitening::ROW_BLOCK {
            let Some(s) = self.pull() else { break };
            match step::<M, P>(
                &self.rows,
                &mut state,
                &mut span,
                &mut first_angle_deg,
                limit_deg,
                &s,
                &mut rows[k],
            ) {
                Step::Row(dt) => {
                    dts_s[k] = dt;
                    k += 1;
                }
                Step::NoRow => {}
                Step::Break => {
                    self.broke = true;
                    break;
                }
                Step::Cut => {
                    self.cut = true;
                    break;
                }
            }
        }
        self.state = state;
        self.span = span;
        self.first_angle_deg = first_angle_deg;
        k
    }

    /// [`fill_m`](Self::fill_m), four rows at a time in AVX2 vectors where the case is plain
    /// ([`fill_m_lanes`](Self::fill_m_lanes)).
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(super) unsafe fn fill_m_avx2<const M: usize, const P: usize>(
        &mut self,
        rows: &mut [[f64; P]; whitening::ROW_BLOCK],
        dts_s: &mut [f64; whitening::ROW_BLOCK],
        out: RowsOut<'_, f64, P>,
    ) -> usize {
        use std::arch::x86_64::__m256d;
        // SAFETY: compiled with AVX2 and FMA (the caller vouches for the CPU).
        unsafe { self.fill_m_lanes::<__m256d, M, P>(rows, dts_s, out) }
    }

    /// [`fill_m`](Self::fill_m), eight rows at a time in AVX-512 vectors where the case is
    /// plain ([`fill_m_lanes`](Self::fill_m_lanes)).
    ///
    /// # Safety
    /// The CPU must have AVX2, FMA, AVX-512F and AVX-512VL.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,avx512f,avx512vl")]
    #[inline]
    pub(super) unsafe fn fill_m_avx512<const M: usize, const P: usize>(
        &mut self,
        rows: &mut [[f64; P]; whitening::ROW_BLOCK],
        dts_s: &mut [f64; whitening::ROW_BLOCK],
        out: RowsOut<'_, f64, P>,
    ) -> usize {
        use std::arch::x86_64::__m512d;
        // SAFETY: compiled with the features `__m512d` needs (the caller vouches for the CPU).
        unsafe { self.fill_m_lanes::<__m512d, M, P>(rows, dts_s, out) }
    }

    /// [`fill_m`](Self::fill_m), `L` = `V::LANES` rows at a time in vector lanes where the
    /// case is plain ([`RowStep`]), row by row otherwise; the rows made into
    /// what `out` says (its sum of squares added to).
    ///
    /// # Safety
    /// The CPU features `V` needs; inlined into a function compiled with them.
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn fill_m_lanes<V: RowStep, const M: usize, const P: usize>(
        &mut self,
        rows: &mut [[f64; P]; whitening::ROW_BLOCK],
        dts_s: &mut [f64; whitening::ROW_BLOCK],
        mut out: RowsOut<'_, f64, P>,
    ) -> usize {
        if self.cut || self.broke || self.failed.is_some() || (self.ended && self.held_len == 0) {
            return 0;
        }
        let mut state = self.state;
        let mut span = self.span;
        let mut first_angle_deg = self.first_angle_deg;
        let limit_deg = self.limit_deg;
        let mut k = 0;
        let lanes = V::LANES;
        // The vector steps' squares, in lanes (summed into `out`'s at the end).
        // SAFETY: the caller vouches for the features `V` needs.
        let mut squares = unsafe { V::zero() };
        // `L` samples at a time: each gives at most one row, so the block never overflows.
        'block: while k + lanes <= whitening::ROW_BLOCK {
            // Up to `L` samples; whatever stops the pass ends the block after them.
            let mut group = [Sample {
                t_s: 0.0,
                angle_deg: 0.0,
                counts: 0,
            }; 8];
            let mut got = 0;
            let mut stop = false;
            while got < lanes {
                match self.pull() {
                    Some(s) => {
                        group[got] = s;
                        got += 1;
                    }
                    None => {
                        stop = true;
                        break;
                    }
                }
            }
            if got == lanes {
                if let Some(a0) = first_angle_deg {
                    let inside = group[..lanes]
                        .iter()
                        .all(|s| plain_inside(a0, limit_deg, s));
                    // SAFETY: the caller vouches for the features `V` needs.
                    if inside
                        && unsafe {
                            V::step::<M, P>(
                                &self.rows,
                                &mut state,
                                &group[..lanes],
                                &mut rows[k..k + lanes],
                                &mut dts_s[k..k + lanes],
                                match &out {
                                    RowsOut::Rows => RowsOut::Rows,
                                    RowsOut::Residuals(w) => RowsOut::Residuals(w),
                                    RowsOut::RowsAndSquares(w, _) => {
                                        RowsOut::RowsAndSquares(w, &mut squares)
                                    }
                                },
                            )
                        }
                    {
                        for s in &group[..lanes] {
                            span.push(s);
                        }
                        k += lanes;
                        continue 'block;
                    }
                }
            }
            // Row by row.
            for (j, s) in group[..got].iter().enumerate() {
                match step::<M, P>(
                    &self.rows,
                    &mut state,
                    &mut span,
                    &mut first_angle_deg,
                    limit_deg,
                    s,
                    &mut rows[k],
                ) {
                    Step::Row(dt) => {
                        match &mut out {
                            RowsOut::Rows => {}
                            RowsOut::Residuals(w) => rows[k][0] = w.residual(&rows[k]),
                            RowsOut::RowsAndSquares(w, sum) => {
                                **sum += w.residual(&rows[k]).powi(2)
                            }
                        }
                        dts_s[k] = dt;
                        k += 1;
                    }
                    Step::NoRow => {}
                    Step::Break => {
                        // The chain ends here; the samples after it start the next one.
                        for (h, later) in group[j + 1..got].iter().rev().enumerate() {
                            self.held[h] = *later;
                        }
                        self.held_len = got - j - 1;
                        self.broke = true;
                        break 'block;
                    }
                    Step::Cut => {
                        self.cut = true;
                        break 'block;
                    }
                }
            }
            if stop {
                break;
            }
        }
        if let RowsOut::RowsAndSquares(_, sum) = out {
            let mut each = [0.0; 8];
            // SAFETY: as above.
            unsafe { squares.store(&mut each) };
            *sum += each[..lanes].iter().sum::<f64>();
        }
        self.state = state;
        self.span = span;
        self.first_angle_deg = first_angle_deg;
        k
    }

    /// The next row of a pass whose rows are `M` long (padded to `P`).
    #[inline(always)]
    fn next_row_m<const M: usize, const P: usize>(
        &mut self,
        row: &mut [f64; P],
    ) -> Option<(f64, f64)> {
        if self.cut || self.failed.is_some() || (self.ended && self.held_len == 0) {
            return None;
        }
        loop {
            let s = self.pull()?;
            let r = step::<M, P>(
                &self.rows,
                &mut self.state,
                &mut self.span,
                &mut self.first_angle_deg,
                self.limit_deg,
                &s,
                row,
            );
            match r {
                Step::Row(dt) => return Some((dt, s.angle_deg)),
                // Residual passes have no chain to restart.
                Step::NoRow | Step::Break => {}
                Step::Cut => {
                    self.cut = true;
                    return None;
                }
            }
        }
    }
}

/// What one sample did to a pass.
pub(super) enum Step {
    /// It gave a row of this interval (s).
    Row(f64),
    /// It was counted but gave no row (the pass's first sample).
    NoRow,
    /// Its pulses are unknown ([`PULSES_UNKNOWN`]): no row, and the next row starts a new chain
    /// of increments, sharing no sample with the rows before.
    Break,
    /// It lies beyond the window: the pass ends before it.
    Cut,
}

/// One sample through a pass: the window check (angles from the pass's first sample), the span,
/// the row. A sample whose pulses are unknown ([`PULSES_UNKNOWN`], a repaired count outlier)
/// gives no row and starts the next increment, the drift column keeping its time origin.
#[inline(always)]
fn step<const M: usize, const P: usize>(
    rows: &RowBuilder,
    state: &mut RowState,
    span: &mut Span,
    first_angle_deg: &mut Option<f64>,
    limit_deg: f64,
    s: &Sample,
    row: &mut [f64; P],
) -> Step {
    let a0 = *first_angle_deg.get_or_insert(s.angle_deg);
    if beyond_window(a0, limit_deg, s) {
        return Step::Cut;
    }
    span.push(s);
    if s.counts == PULSES_UNKNOWN {
        let (started, t_ref_s) = (state.started, state.t_ref_s);
        state.started = false;
        let _ = rows.push_with::<M, P>(state, s, row);
        if started {
            state.t_ref_s = t_ref_s;
        }
        return Step::Break;
    }
    match rows.push_with::<M, P>(state, s, row) {
        Some(dt) => Step::Row(dt),
        None => Step::NoRow,
    }
}

/// A [`Feed`] for rows of a fixed length `M`, for an accumulator; with `squares`, the rows'
/// residuals against those weights squared and summed as the rows are built.
struct FeedM<const M: usize, const P: usize, I> {
    feed: Feed<I>,
    squares: Option<(ResidualWeights<P>, f64)>,
}

impl<const M: usize, const P: usize, I> FeedM<M, P, I> {
    /// The feed, and what the vector feeds make of its rows.
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    fn split(&mut self) -> (&mut Feed<I>, RowsOut<'_, f64, P>) {
        let out = match &mut self.squares {
            Some((w, sum)) => RowsOut::RowsAndSquares(w, sum),
            None => RowsOut::Rows,
        };
        (&mut self.feed, out)
    }

    /// Add the squares of `rows`' residuals (rows built one by one).
    #[inline(always)]
    fn add_squares(&mut self, rows: &[[f64; P]]) {
        if let Some((w, sum)) = &mut self.squares {
            for row in rows {
                *sum += w.residual(row).powi(2);
            }
        }
    }
}

impl<const M: usize, const P: usize, I: Iterator<Item = Result<Sample, InputError>>>
    whitening::RowFeed<P> for FeedM<M, P, I>
{
    #[inline(always)]
    fn next_row(&mut self, row: &mut [f64; P]) -> Option<(f64, f64)> {
        let next = self.feed.next_row_m::<M, P>(row);
        if next.is_some() {
            self.add_squares(std::slice::from_ref(row));
        }
        next
    }

    /// Out of line: one call per block, and the summing loop around it keeps its registers.
    #[inline(never)]
    fn fill(
        &mut self,
        rows: &mut [[f64; P]; whitening::ROW_BLOCK],
        dts_s: &mut [f64; whitening::ROW_BLOCK],
    ) -> usize {
        let k = self.feed.fill_m::<M, P>(rows, dts_s);
        self.add_squares(&rows[..k]);
        k
    }
}

#[cfg(target_arch = "x86_64")]
impl<const M: usize, const P: usize, I: Iterator<Item = Result<Sample, InputError>>>
    whitening::RowFeedAvx2<P> for FeedM<M, P, I>
{
    #[target_feature(enable = "avx2,fma")]
    #[inline(never)]
    unsafe fn fill_avx2(
        &mut self,
        rows: &mut [[f64; P]; whitening::ROW_BLOCK],
        dts_s: &mut [f64; whitening::ROW_BLOCK],
    ) -> usize {
        let (feed, out) = self.split();
        feed.fill_m_avx2::<M, P>(rows, dts_s, out)
    }

    #[target_feature(enable = "avx2,fma,avx512f,avx512vl")]
    #[inline(never)]
    unsafe fn fill_avx512(
        &mut self,
        rows: &mut [[f64; P]; whitening::ROW_BLOCK],
        dts_s: &mut [f64; whitening::ROW_BLOCK],
    ) -> usize {
        let (feed, out) = self.split();
        feed.fill_m_avx512::<M, P>(rows, dts_s, out)
    }
}

/// What a pass does with each row `v` (interval `dt_s`, table angle at its end).
trait RowSink<const P: usize> {
    fn row(&mut self, v: &[f64; P], dt_s: f64, angle_deg: f64);
}

/// A closure as a [`RowSink`].
struct FnSink<F>(F);

impl<const P: usize, F: FnMut(&[f64; P], f64, f64)> RowSink<P> for FnSink<F> {
    #[inline(always)]
    fn row(&mut self, v: &[f64; P], dt_s: f64, angle_deg: f64) {
        (self.0)(v, dt_s, angle_deg)
    }
}

/// Accumulate the rows of `samples` (the hot loop), with AVX2 vectors when the CPU has them
/// (and AVX-512's extra registers); at each sample with unknown pulses the whitening starts a
/// new chain ([`restart_chain`]).
#[inline]
pub(super) fn accumulate_rows<const M: usize, const P: usize>(
    pass: &mut RowPass<M, P>,
    samples: impl Iterator<Item = Result<Sample, InputError>>,
    acc: &mut GlsAccumulator<M, P>,
) -> Result<(), SolveError> {
    // The residual squares against a given fit are summed where the rows are built (from the
    // builder's columns), not by the accumulator from the rows read back.
    let squares = acc.rss_weights.take().map(|w| (w, 0.0));
    let mut feed = FeedM::<M, P, _> {
        feed: Feed::new(pass, samples),
        squares,
    };
    let done = loop {
        feed = push_all(acc, feed);
        if !std::mem::take(&mut feed.feed.broke) {
            break feed.feed.finish(pass);
        }
        restart_chain(acc);
    };
    if let Some((w, sum)) = feed.squares {
        acc.rss_weights = Some(w);
        acc.rss += sum;
    }
    done
}

/// [`GlsAccumulator::push_all`] until `feed` ends or breaks, with AVX2 vectors when the CPU
/// has them (and AVX-512's extra registers).
#[inline]
fn push_all<const M: usize, const P: usize, I: Iterator<Item = Result<Sample, InputError>>>(
    acc: &mut GlsAccumulator<M, P>,
    feed: FeedM<M, P, I>,
) -> FeedM<M, P, I> {
    #[cfg(target_arch = "x86_64")]
    {
        use super::cpu::Vectors;
        match super::cpu::vectors() {
            // SAFETY: the CPU has the features the function is compiled for (checked here).
            Vectors::Avx512 => return unsafe { acc.push_all_avx512(feed) },
            // SAFETY: as above.
            Vectors::Avx2 => return unsafe { acc.push_all_avx2(feed) },
            Vectors::Portable => {}
        }
    }
    acc.push_all::<false, _>(feed)
}

/// Start a new chain of increments in `acc` after a left-out one ([`Step::Break`]): the rows
/// before and after share no sample, so their covariance is block diagonal and the exact GLS
/// restarts the factor's recursion (as at a pass's first row) while the sums go on.
fn restart_chain<const M: usize, const P: usize>(acc: &mut GlsAccumulator<M, P>) {
    acc.weights.p1 = 1.0;
    acc.weights.p2 = 0.0;
    acc.weights.gain = 0.0;
}

/// An accumulate pass: the equations and the span.
pub(super) fn accumulate<S: SampleSource>(
    input: &SessionInput<S>,
    work: &Work,
    layout: &Layout,
    compensation: Option<&EncoderError>,
    noise: IncrementNoise,
    rms: RmsSums<'_>,
) -> Result<(NormalEquations, Span), SolveError> {
    let kind = PassKind::Accumulate { noise, rms };
    match run_pass(input, work, layout, compensation, kind)? {
        (PassOutput::Equations(e), span) => Ok((e, span)),
        _ => Err(SolveError::Internal("wrong pass")),
    }
}

/// A residual pass against `x`: the increment residuals, for the noise estimate, of the
/// session decimated by `every` (1: every row).
pub(super) fn residuals<S: SampleSource>(
    input: &SessionInput<S>,
    work: &Work,
    layout: &Layout,
    compensation: Option<&EncoderError>,
    x: &DVector<f64>,
    every: usize,
) -> Result<ResidualSeries, SolveError> {
    let kind = PassKind::Residuals { x, every };
    match run_pass(input, work, layout, compensation, kind)? {
        (PassOutput::Residuals(r), _) => Ok(r),
        _ => Err(SolveError::Internal("wrong pass")),
    }
}
