//! Gross outliers in a session: a row whose pulses are far beyond the noise of the
//! per-sample model, and a time step that is not a whole number of sampling periods. One such
//! row moves the azimuth by hundreds of arcsec: a count error is a step in the cumulative gyro
//! angle, which the fit takes for Earth rate. [`scan_outliers`] finds them in one streaming
//! pass; [`OutlierScan::repair`] leaves them out of a solve; [`solve_checked`]
//! (`outliers/checked.rs`) scans in the solve's own first pass and refuses or repairs.
//!
//! **The residual.** Per row i (the increment from sample i−1 to i), in pulses:
//! `r_i = counts_i − [(α_i − α_{i−1}) sinθ + ω_ie sinL sinθ Δt_i] / Q`, what the table motion
//! (≈ 38.6 pulses per 1 ms at 10 °/s, θ = 30°, Q = 0.466″) does not explain. What is left is
//! the horizontal Earth term and the gyro bias (hundredths of a pulse per ms, slow: a level per
//! block takes them out) and the noise: counter quantization (±1 pulse), encoder noise, ARW.
//!
//! **The scale.** In blocks of [`BLOCK_ROWS`] rows: σ is the larger of 1.4826 × the median
//! absolute deviation of r from its median (robust: the outliers do not inflate it) and the
//! quantization prior `√(2q + N²T)/Q` (q = Q²/12 plus the encoder terms of the session, N its
//! ARW, T the period). The prior is needed because the pulses are whole: at a steady rate the
//! residuals sit on a lattice of two values, where the MAD can be 0. The level is the mean of
//! the rows within K·σ of the median (the median itself sits on the lattice, up to half a
//! pulse from the mean). A row is beyond the noise when
//! `|r − level·Δt/T| > K·σ + 2·(A/Q)·|Δt − T|`, with K =
//! [`OUTLIER_THRESHOLD_SIGMA`] and A the expected Earth-rate amplitude (an interval longer
//! than a period carries Earth term the level does not hold).
//!
//! **Time.** A step `Δt = m·T + d` (m whole) is off the grid when m = 0 or |d| > τ,
//! `τ = max(K·σ_t, 1 µs + 10⁻⁴·T)`, σ_t = 1.4826 × the block's median |d| (1 µs: the recorder's
//! time stamps are whole microseconds; 10⁻⁴: a clock off by 100 ppm). Where σ_t is
//! [`JITTER_LIMIT_PERIODS`] of a period or more (receive times of a host, not a sample clock),
//! τ would reach half a period and the grid test could not tell a step from jitter: it is off
//! for that block, and a note says so; the pulses are still checked.
//!
//! **Kinds** ([`FindingKind`]) and what [`OutlierScan::repair`] does with them:
//! * `sample-glitch`: rows i and i+1 both beyond, and the merged increment (i−1 → i+1) on the
//!   grid and within the noise: sample i's angle or time is off, or its pulses were split
//!   wrongly with the next sample's. The row is dropped and its pulses are carried into the
//!   next one, so the cumulative count and angle stay right.
//! * `count-outlier`: one row's pulses beyond the noise: a count cut or doubled, a row deleted
//!   from the file (its step is 2 periods, its pulses one period's). The lost pulses cannot be
//!   restored, so no carry can make the cumulative count right: the increment is left out of
//!   the fit and the next one starts from this sample ([`PULSES_UNKNOWN`]).
//! * `time-step`: a step off the grid on its own; its increment is left out likewise.
//! * `gap`: a step of m ≥ 2 whole periods whose pulses cover it (frames lost on the way; the
//!   counter is cumulative). Reported, not refused: the solver bridges it as one longer
//!   increment.
//!
//! A sample left with no increment on either side (the first or last one next to a left-out
//! increment, or one between two) is dropped. Memory: one block and the outliers. A block's
//! rows are held and judged column by column (`outliers/block.rs`).

use super::noise::{prior_diff_var, GivenArw};
use super::preprocess::{Setup, PULSES_UNKNOWN};
use super::{SampleSource, SessionInput, SolveError};
use crate::cores::{joined, two_threads};
use crate::input::InputError;
use crate::session::{Sample, SessionMeta, SAMPLES_FILE};
use block::{Held, Limits, Scale, COUNT_BAD, GAP, TIME_BAD};
use serde::Serialize;
use std::fmt;
use std::path::PathBuf;

/// A row is a gross outlier beyond this many σ of the per-sample residual (and a time step
/// off the grid beyond this many σ of the time-stamp jitter). Clean simulated sessions at the
/// paper's noise stay below 4.5σ (200 of 100 s, with encoder noise); the faults of the issue
/// (a count cut from 39 to 3 or doubled, a row deleted) lie at 80–100σ.
pub const OUTLIER_THRESHOLD_SIGMA: f64 = 8.0;

/// Rows per block: the level and σ are the block's (the Earth term moves 10° of phase over a
/// block at 10 °/s and 1 kHz).
pub const BLOCK_ROWS: usize = 1024;

/// A last block shorter than this takes the previous block's level and scales.
const MIN_BLOCK_ROWS: usize = 64;

/// σ of a normal distribution per median absolute deviation.
const MAD_TO_SIGMA: f64 = 1.4826;

/// Time-stamp jitter (σ_t, in periods) from which a block's steps are not checked against the
/// period.
pub const JITTER_LIMIT_PERIODS: f64 = 1.0 / 16.0;

/// Findings and gaps listed (the counts are exact).
const MAX_LISTED: usize = 1000;

/// Most outliers a session may have and still be repaired.
pub const MAX_REPAIRS: usize = 10_000;

/// Flagged rows kept for classification (two a glitch); beyond them only counted.
const FLAGS_KEPT: usize = 2 * MAX_REPAIRS + 2;

/// What kind of finding.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum FindingKind {
    /// One row's pulses far beyond the noise; its increment is left out when repairing.
    CountOutlier,
    /// One sample's angle, time or pulse split off, seen in its row and the next; the row is
    /// dropped and its pulses carried into the next when repairing.
    SampleGlitch,
    /// A time step that is not a whole number of periods; its increment is left out when
    /// repairing.
    TimeStep,
    /// Whole periods missing, the pulses covering them: bridged, not refused.
    Gap,
}

impl FindingKind {
    pub fn as_str(self) -> &'static str {
        match self {
            FindingKind::CountOutlier => "count-outlier",
            FindingKind::SampleGlitch => "sample-glitch",
            FindingKind::TimeStep => "time-step",
            FindingKind::Gap => "gap",
        }
    }

    /// The samples.csv column an error names.
    fn column(self) -> &'static str {
        match self {
            FindingKind::CountOutlier => "counts",
            FindingKind::SampleGlitch => "angle_deg",
            FindingKind::TimeStep | FindingKind::Gap => "t_s",
        }
    }

    /// What [`OutlierScan::repair`] does with a finding of this kind.
    pub fn repair(self) -> &'static str {
        match self {
            FindingKind::CountOutlier | FindingKind::TimeStep => {
                "its increment is left out of the fit (the next one starts from this row)"
            }
            FindingKind::SampleGlitch => "the row is dropped, its pulses carried into the next row",
            FindingKind::Gap => "bridged as one longer increment",
        }
    }
}

impl fmt::Display for FindingKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One finding, at a line of samples.csv (1-based, the header is line 1).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Finding {
    pub line: usize,
    /// Time of that row, s.
    pub t_s: f64,
    pub kind: FindingKind,
    pub detail: String,
}

impl fmt::Display for Finding {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}:{} (t = {} s): {}: {}",
            SAMPLES_FILE, self.line, self.t_s, self.kind, self.detail
        )
    }
}

/// What the repair does at one sample (by its 0-based index in the samples).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Repair {
    /// Not passed on; its pulses go into the next sample passed on.
    Drop,
    /// Passed on with its pulses unknown: its increment is left out.
    Exclude,
}

/// The result of [`scan_outliers`].
#[derive(Debug, Clone)]
pub struct OutlierScan {
    /// The session's name (its directory for a session on disk).
    pub session: String,
    /// Its samples file, for messages.
    pub samples_file: PathBuf,
    /// Data rows scanned.
    pub rows: u64,
    /// Refused findings (every kind but gaps), in line order, the first 1000.
    pub findings: Vec<Finding>,
    /// How many refused findings there are.
    pub findings_total: usize,
    /// Gaps, the first 1000, and how many.
    pub gaps: Vec<Finding>,
    pub gaps_total: usize,
    /// The session's σ of the per-sample residual (pulses): the median over blocks.
    pub sigma_pulses: f64,
    /// The largest |residual − level| among the rows within the noise, in σ of their block:
    /// the margin to [`OUTLIER_THRESHOLD_SIGMA`].
    pub largest_residual_sigma: f64,
    /// Blocks scanned, and those whose time stamps jitter too much for the grid test (with the
    /// largest σ_t seen there, s).
    pub blocks: usize,
    pub jittery_blocks: usize,
    pub max_jitter_s: f64,
    /// Repairs by sample index, sorted; complete unless there are more than [`MAX_REPAIRS`].
    repairs: Vec<(u64, Repair)>,
}

impl OutlierScan {
    /// True when the session has findings a plain solve must refuse.
    pub fn refuses(&self) -> bool {
        self.findings_total > 0
    }

    /// The error a solve that does not repair gives: every finding listed (the first 10),
    /// the first one's line and column as the error's. `None` when nothing is refused.
    pub fn refusal(&self) -> Option<SolveError> {
        let first = self.findings.first()?;
        const SHOWN: usize = 10;
        let mut msg = format!(
            "{} gross outlier(s) beyond {}σ of the per-sample residual (σ = {:.2} pulses): ",
            self.findings_total, OUTLIER_THRESHOLD_SIGMA, self.sigma_pulses
        );
        let listed: Vec<String> = self
            .findings
            .iter()
            .take(SHOWN)
            .map(|f| format!("line {} {}: {}", f.line, f.kind, f.detail))
            .collect();
        msg.push_str(&listed.join("; "));
        if self.findings_total > SHOWN {
            msg.push_str(&format!("; and {} more", self.findings_total - SHOWN));
        }
        msg.push_str(
            ". One such row moves the azimuth by hundreds of arcsec; `northbench solve --repair-outliers` leaves them out",
        );
        Some(
            InputError::at(
                &self.samples_file,
                first.line,
                Some(first.kind.column()),
                msg,
            )
            .into(),
        )
    }

    /// Notes on what is not refused: gaps, time stamps too jittery for the grid test.
    pub fn notes(&self) -> Vec<String> {
        let mut notes = Vec::new();
        if let Some(g) = self.gaps.first() {
            let mut s = format!(
                "{}: {} gap(s) in time (whole periods missing, the pulses covering them; bridged), the first: {g}",
                self.session, self.gaps_total
            );
            if self.gaps_total as u64 > self.rows / 2 {
                s.push_str("; most steps are gaps: is sampling.period_s right?");
            }
            notes.push(s);
        }
        if self.jittery_blocks > 0 {
            notes.push(format!(
                "{}: time stamps jitter (σ up to {:.3e} s, over {:.3} of a period) in {} of {} blocks of {} rows: their steps were not checked against sampling.period_s (the pulses were)",
                self.session,
                self.max_jitter_s,
                JITTER_LIMIT_PERIODS,
                self.jittery_blocks,
                self.blocks,
                BLOCK_ROWS
            ));
        }
        notes
    }

    /// One line per refused finding with what [`repair`](Self::repair) does about it (the
    /// first 1000, then how many more).
    pub fn repair_notes(&self) -> Vec<String> {
        let mut notes: Vec<String> = self
            .findings
            .iter()
            .map(|f| format!("{}: {f}; repaired: {}", self.session, f.kind.repair()))
            .collect();
        if self.findings_total > self.findings.len() {
            notes.push(format!(
                "{}: and {} more outlier(s) repaired",
                self.session,
                self.findings_total - self.findings.len()
            ));
        }
        notes
    }

    /// The session with its outliers repaired (see the module doc); the samples are read
    /// afresh and repaired on every pass. Refused when there are more than [`MAX_REPAIRS`].
    pub fn repair<S>(
        &self,
        input: SessionInput<S>,
    ) -> Result<SessionInput<Repaired<S>>, SolveError> {
        if self.findings_total > MAX_REPAIRS {
            return Err(InputError::file(
                &self.samples_file,
                format!(
                    "{} gross outliers (beyond {}σ, σ = {:.2} pulses), more than the {MAX_REPAIRS} a repair may leave out: the session is not usable (the first: {})",
                    self.findings_total,
                    OUTLIER_THRESHOLD_SIGMA,
                    self.sigma_pulses,
                    self.findings.first().map(|f| f.to_string()).unwrap_or_default()
                ),
            )
            .into());
        }
        Ok(SessionInput {
            name: input.name,
            meta: input.meta,
            source: Repaired {
                inner: input.source,
                repairs: self.repairs.clone(),
            },
        })
    }
}

/// Scan a session for gross outliers (see the module doc): one pass over its samples (in
/// memory, two halves on two threads, which give the same scan).
pub fn scan_outliers<S: SampleSource>(input: &SessionInput<S>) -> Result<OutlierScan, SolveError> {
    if let Some(samples) = input.source.as_slice() {
        let scanner = scan_slice(Scanner::new(&input.meta), samples);
        return Ok(scanner.finish(&input.name, samples.len() as u64));
    }
    let mut scanner = Scanner::new(&input.meta);
    let mut prev: Option<Sample> = None;
    let mut n = 0u64;
    for s in input.source.pass()? {
        let s = s?;
        if let Some(p) = &prev {
            scanner.push(n, p, &s);
        }
        prev = Some(s);
        n += 1;
    }
    Ok(scanner.finish(&input.name, n))
}

/// In-memory scans at least this long are split between two threads.
const SPLIT_MIN_SAMPLES: usize = 50_000;

/// The scanner `fresh` (no row pushed yet) after every row of `samples`. Long slices are
/// scanned in two halves on two threads, cut at a block boundary with at least one whole
/// block in the later half (so its last, short block has a scale of its own half before it,
/// as in one pass), and merged ([`Scanner::after`]): the same scan.
fn scan_slice(fresh: Scanner, samples: &[Sample]) -> Scanner {
    let scan = |mut scanner: Scanner, from: usize, to: usize| {
        scanner.push_slice(from as u64, &samples[from..=to]);
        scanner
    };
    if samples.len() < 2 {
        return fresh;
    }
    if samples.len() < SPLIT_MIN_SAMPLES || !two_threads() {
        return scan(fresh, 0, samples.len() - 1);
    }
    let rows = samples.len() - 1;
    // Rows 1..=cut (those ending at samples 1..=cut) are the earlier half's.
    let cut = (rows / BLOCK_ROWS / 2) * BLOCK_ROWS;
    let other = fresh.clone();
    std::thread::scope(|scope| {
        let earlier = scope.spawn(|| scan(other, 0, cut));
        let later = scan(fresh, cut, rows);
        later.after(joined(earlier))
    })
}

/// A source with a scan's repairs applied on every pass ([`OutlierScan::repair`]).
pub struct Repaired<S> {
    inner: S,
    repairs: Vec<(u64, Repair)>,
}

impl<S: SampleSource> SampleSource for Repaired<S> {
    type Iter<'a>
        = RepairedIter<'a, S::Iter<'a>>
    where
        Self: 'a;

    fn pass(&self) -> Result<Self::Iter<'_>, InputError> {
        Ok(RepairedIter {
            inner: self.inner.pass()?,
            repairs: &self.repairs,
            next: 0,
            index: 0,
            carry: 0,
        })
    }

    /// The inner slice when nothing is repaired (a clean session); repairs apply per pass.
    fn as_slice(&self) -> Option<&[Sample]> {
        if self.repairs.is_empty() {
            self.inner.as_slice()
        } else {
            None
        }
    }
}

/// One pass of a [`Repaired`] source.
pub struct RepairedIter<'a, I> {
    inner: I,
    repairs: &'a [(u64, Repair)],
    /// The next repair to apply, its index in `repairs`.
    next: usize,
    /// Index of the next sample of `inner`.
    index: u64,
    /// Pulses of dropped samples, for the next sample passed on.
    carry: i64,
}

impl<I: Iterator<Item = Result<Sample, InputError>>> Iterator for RepairedIter<'_, I> {
    type Item = Result<Sample, InputError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            let mut s = match self.inner.next()? {
                Ok(s) => s,
                Err(e) => return Some(Err(e)),
            };
            let i = self.index;
            self.index += 1;
            let repair = match self.repairs.get(self.next) {
                Some(&(at, r)) if at == i => {
                    self.next += 1;
                    Some(r)
                }
                _ => None,
            };
            match repair {
                Some(Repair::Drop) => {
                    self.carry = self.carry.saturating_add(s.counts);
                    continue;
                }
                Some(Repair::Exclude) => {
                    // The carried pulses belong to the increment left out with this one.
                    self.carry = 0;
                    s.counts = PULSES_UNKNOWN;
                }
                None => {
                    s.counts = s.counts.saturating_add(std::mem::take(&mut self.carry));
                }
            }
            return Some(Ok(s));
        }
    }
}

/// A row beyond the noise or off the grid, before classification.
#[derive(Debug, Clone, Copy)]
struct Flag {
    index: u64,
    t_s: f64,
    dt_s: f64,
    counts: i64,
    /// Residual less the expected level, pulses; and its tolerance.
    dev: f64,
    tol: f64,
    sigma: f64,
    tau: f64,
    grid: bool,
    count_bad: bool,
    time_bad: bool,
}

/// What a row's pulses should be from the table's motion alone: the residual's model.
#[derive(Debug, Clone, Copy)]
struct TableMotion {
    /// 1/Q (pulses per rad): the per-row arithmetic multiplies by it (a division per row was
    /// a third of the scan).
    pulses_per_rad: f64,
    sin_theta: f64,
    vertical_rad_s: f64,
}

impl TableMotion {
    /// The row's residual, pulses (see the module doc), of the increment from `p` to `s`.
    #[inline(always)]
    fn residual(&self, p: &Sample, s: &Sample) -> f64 {
        let dt_s = s.t_s - p.t_s;
        let motion_rad =
            (s.angle_deg - p.angle_deg).to_radians() * self.sin_theta + self.vertical_rad_s * dt_s;
        s.counts as f64 - motion_rad * self.pulses_per_rad
    }
}

/// The scan's state over one pass.
#[derive(Clone)]
struct Scanner {
    motion: TableMotion,
    limits: Limits,
    held: Held,
    prev_scale: Option<Scale>,
    flags: Vec<Flag>,
    /// Flags beyond those kept (not repairable then).
    flags_dropped: usize,
    gaps: Vec<Finding>,
    gaps_total: usize,
    sigmas: Vec<f64>,
    largest_residual_sigma: f64,
    jittery_blocks: usize,
    max_jitter_s: f64,
}

impl Scanner {
    fn new(meta: &SessionMeta) -> Self {
        let setup = Setup::from_meta(meta);
        let period_s = meta.sampling.period_s;
        let arw_var = GivenArw::of(meta).map_or(0.0, |g| g.var_rad2_per_s());
        let var = 2.0 * prior_diff_var(meta, &setup) + arw_var * period_s;
        Scanner {
            motion: TableMotion {
                pulses_per_rad: 1.0 / setup.q_rad,
                sin_theta: setup.sin_theta,
                vertical_rad_s: setup.vertical_rate_rad_s,
            },
            limits: Limits {
                period_s,
                per_period: 1.0 / period_s,
                sigma_prior: var.sqrt() / setup.q_rad,
                tau_min_s: 1e-6 + 1e-4 * period_s,
                earth_pulses_per_s: setup.expected_amplitude_rad_s / setup.q_rad,
            },
            held: Held::new(),
            prev_scale: None,
            flags: Vec::new(),
            flags_dropped: 0,
            gaps: Vec::new(),
            gaps_total: 0,
            sigmas: Vec::new(),
            largest_residual_sigma: 0.0,
            jittery_blocks: 0,
            max_jitter_s: 0.0,
        }
    }

    /// This scan of the rows after `earlier`'s, which ended at a block boundary: the state one
    /// scanner over all the rows would have (the same lists, caps and counts).
    fn after(mut self, earlier: Scanner) -> Scanner {
        debug_assert_eq!(earlier.held.len(), 0);
        let mut flags = earlier.flags;
        let mut flags_dropped = earlier.flags_dropped + self.flags_dropped;
        for f in self.flags {
            if flags.len() < FLAGS_KEPT {
                flags.push(f);
            } else {
                flags_dropped += 1;
            }
        }
        self.flags = flags;
        self.flags_dropped = flags_dropped;
        let mut gaps = earlier.gaps;
        gaps.extend(self.gaps);
        gaps.truncate(MAX_LISTED);
        self.gaps = gaps;
        self.gaps_total += earlier.gaps_total;
        let mut sigmas = earlier.sigmas;
        sigmas.append(&mut self.sigmas);
        self.sigmas = sigmas;
        self.largest_residual_sigma = self
            .largest_residual_sigma
            .max(earlier.largest_residual_sigma);
        self.jittery_blocks += earlier.jittery_blocks;
        self.max_jitter_s = self.max_jitter_s.max(earlier.max_jitter_s);
        self
    }

    /// The row that sample `index` (`s`, after `p`) ends.
    #[inline]
    fn push(&mut self, index: u64, p: &Sample, s: &Sample) {
        let r = self.motion.residual(p, s);
        self.held.push(index, s.t_s, s.t_s - p.t_s, s.counts, r);
        if self.held.len() == BLOCK_ROWS {
            self.judge_block();
        }
    }

    /// The rows of `samples` (the one ending at `samples[i]` is sample `first + i`'s), as
    /// [`push`](Self::push) takes them one by one, held a block's run at a time.
    fn push_slice(&mut self, first: u64, samples: &[Sample]) {
        let mut at = 0;
        while at + 1 < samples.len() {
            let take = (BLOCK_ROWS - self.held.len()).min(samples.len() - 1 - at);
            let motion = self.motion;
            self.held
                .extend(first + at as u64 + 1, &samples[at..=at + take], |p, s| {
                    motion.residual(p, s)
                });
            at += take;
            if self.held.len() == BLOCK_ROWS {
                self.judge_block();
            }
        }
    }

    /// Judge the rows held against their block's scale, then let them go.
    fn judge_block(&mut self) {
        if self.held.len() == 0 {
            return;
        }
        let limits = self.limits;
        let scale = match self.prev_scale {
            Some(prev) if self.held.len() < MIN_BLOCK_ROWS => prev,
            _ => self.held.scale(&limits),
        };
        self.prev_scale = Some(scale);
        self.sigmas.push(scale.sigma);
        if !scale.grid {
            self.jittery_blocks += 1;
            self.max_jitter_s = self.max_jitter_s.max(scale.sigma_t);
        }
        // The largest |dev| of the rows within the noise; over σ here (division is monotonic:
        // the same as the largest of the ratios).
        let (marked, largest_dev) = self.held.mark(&scale, &limits);
        for (i, mark) in marked {
            let held = &self.held;
            let v = held.verdict(i, &scale, &limits);
            let (index, t_s, dt_s, counts) = (
                held.first + i as u64,
                held.t_s[i],
                held.dt_s[i],
                held.counts[i],
            );
            if mark & (COUNT_BAD | TIME_BAD) != 0 {
                if self.flags.len() < FLAGS_KEPT {
                    self.flags.push(Flag {
                        index,
                        t_s,
                        dt_s,
                        counts,
                        dev: v.dev,
                        tol: v.tol,
                        sigma: scale.sigma,
                        tau: scale.tau,
                        grid: scale.grid,
                        count_bad: v.count_bad,
                        time_bad: v.time_bad,
                    });
                } else {
                    self.flags_dropped += 1;
                }
                continue;
            }
            debug_assert_eq!(mark, GAP);
            self.gaps_total += 1;
            if self.gaps.len() < MAX_LISTED {
                let m = v.m;
                self.gaps.push(Finding {
                    line: line_of(index),
                    t_s,
                    kind: FindingKind::Gap,
                    detail: format!(
                        "{dt_s} s since the previous row = {m} periods ({} sample(s) missing); the pulses cover it ({counts} where the table motion and the mean level give {:.1})",
                        m - 1.0,
                        counts as f64 - v.dev
                    ),
                });
            }
        }
        self.largest_residual_sigma = self.largest_residual_sigma.max(largest_dev / scale.sigma);
        self.held.clear();
    }

    fn finish(mut self, name: &str, samples: u64) -> OutlierScan {
        self.judge_block();
        let t = self.limits.period_s;
        let mut findings = Vec::new();
        let mut findings_total = self.flags_dropped;
        let mut repairs: Vec<(u64, Repair)> = Vec::new();
        let mut k = 0;
        while k < self.flags.len() {
            let f = self.flags[k];
            let next = self.flags.get(k + 1).filter(|g| g.index == f.index + 1);
            let (finding, repair, used) = match next {
                Some(g) if merged_fits(&f, g, t) => (glitch(&f, g), Repair::Drop, 2),
                _ if f.count_bad => (count_outlier(&f, t), Repair::Exclude, 1),
                _ => (time_step(&f, t), Repair::Exclude, 1),
            };
            findings_total += 1;
            if findings.len() < MAX_LISTED {
                findings.push(finding);
            }
            repairs.push((f.index, repair));
            k += used;
        }
        let repairs = drop_isolated(repairs, samples);
        let blocks = self.sigmas.len();
        let sigma_pulses = if self.sigmas.is_empty() {
            self.limits.sigma_prior
        } else {
            Held::median(&mut self.sigmas)
        };
        OutlierScan {
            session: name.to_owned(),
            samples_file: PathBuf::from(name).join(SAMPLES_FILE),
            rows: samples,
            findings,
            findings_total,
            gaps: self.gaps,
            gaps_total: self.gaps_total,
            sigma_pulses,
            largest_residual_sigma: self.largest_residual_sigma,
            blocks,
            jittery_blocks: self.jittery_blocks,
            max_jitter_s: self.max_jitter_s,
            repairs,
        }
    }
}

/// The 1-based samples.csv line of sample `index` (the header is line 1).
fn line_of(index: u64) -> usize {
    index as usize + 2
}

/// Whether the increment merged from two flagged neighbours (`f` then `g`) is within the
/// noise and on the grid: then the sample between them is what is off.
fn merged_fits(f: &Flag, g: &Flag, period_s: f64) -> bool {
    let pulses = (f.dev + g.dev).abs() <= f.tol.max(g.tol);
    let dt = f.dt_s + g.dt_s;
    let m = (dt / period_s).round();
    let on_grid =
        !(f.grid || g.grid) || (m >= 1.0 && (dt - m * period_s).abs() <= f.tau.max(g.tau));
    pulses && on_grid
}

fn glitch(f: &Flag, g: &Flag) -> Finding {
    let what = if f.count_bad || g.count_bad {
        format!(
            "its increment ({:+.1} pulses, {:+.0}σ) and the next one ({:+.1}, {:+.0}σ) cancel",
            f.dev,
            f.dev / f.sigma,
            g.dev,
            g.dev / g.sigma
        )
    } else {
        format!(
            "its time step ({} s) and the next one ({} s) are off the period and add up to whole periods",
            f.dt_s, g.dt_s
        )
    };
    Finding {
        line: line_of(f.index),
        t_s: f.t_s,
        kind: FindingKind::SampleGlitch,
        detail: format!("this row's angle, time or pulse split is off: {what}"),
    }
}

fn count_outlier(f: &Flag, period_s: f64) -> Finding {
    let m = (f.dt_s / period_s).round();
    let mut detail = format!(
        "{} pulses where the table motion and the mean level give {:.1} ({:+.1} pulses, {:+.0}σ; σ = {:.2})",
        f.counts,
        f.counts as f64 - f.dev,
        f.dev,
        f.dev / f.sigma,
        f.sigma
    );
    if f.grid && m >= 2.0 && !f.time_bad {
        detail.push_str(&format!(
            " after a step of {m} periods: the pulses of the missing row(s) are not in this one (a row deleted?)"
        ));
    }
    Finding {
        line: line_of(f.index),
        t_s: f.t_s,
        kind: FindingKind::CountOutlier,
        detail,
    }
}

fn time_step(f: &Flag, period_s: f64) -> Finding {
    let periods = f.dt_s / period_s;
    let detail = if periods < 0.5 {
        format!(
            "{} s since the previous row: less than one period ({period_s} s)",
            f.dt_s
        )
    } else {
        format!(
            "{} s since the previous row = {periods:.4} periods, not a whole number (tolerance ±{:.1e} s)",
            f.dt_s, f.tau
        )
    };
    Finding {
        line: line_of(f.index),
        t_s: f.t_s,
        kind: FindingKind::TimeStep,
        detail,
    }
}

/// Drop the samples a repair leaves with no increment on either side: the first or the last
/// next to a left-out increment, and one between two left-out increments.
fn drop_isolated(repairs: Vec<(u64, Repair)>, samples: u64) -> Vec<(u64, Repair)> {
    let excluded = |i: u64| {
        repairs
            .binary_search_by_key(&i, |r| r.0)
            .is_ok_and(|k| repairs[k].1 == Repair::Exclude)
    };
    let mut out: Vec<(u64, Repair)> = Vec::with_capacity(repairs.len() + 2);
    if excluded(1) {
        out.push((0, Repair::Drop));
    }
    for &(i, r) in &repairs {
        let isolated = r == Repair::Exclude && (i + 1 == samples || excluded(i + 1));
        out.push((i, if isolated { Repair::Drop } else { r }));
    }
    out
}

mod block;
mod checked;
#[cfg(test)]
mod tests;

pub use checked::{solve_checked, Checked, Scanning, ScanningIter};
