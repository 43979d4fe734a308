//! The angle random walk estimated from the residual spectrum near the table frequency.
//!
//! A fit's increment residuals have the spectrum `S(f) = w + q·g(f)`, `g = 2 − 2cos(2πfΔt)`:
//! `w` (rad²) the walk over one row, white in increments; `q` (rad²) the differenced white term
//! (quantization, encoder reading). The azimuth comes from the residual near the table
//! frequency `f_t` (bin `R` of the record's periodogram, `R` the revolutions), so what makes its
//! σ honest is `S` there. The walk is therefore estimated from the periodogram bins around `R`
//! (`R/3` to `3R`, at least [`MIN_BINS`] of them), not from the whole record:
//!
//! - **Not a Gaussian likelihood over all frequencies.** The counter's quantization error is
//!   deterministic: a pattern of spectral lines, not `q·g`. An exact likelihood (REML) over the
//!   whole record took the lines for walk (σ > 1° on a noise-free 72-s run at L = 0) or the
//!   pattern's shortfall against `q·g` for the walk's absence (ARW 20–25 % low).
//! - **A median, not a mean.** The bins' `P_j / S_j` are exponential with mean 1 where the
//!   model holds; `w` solves `median_j P_j/(w + q_r·g_j) = E[median of M exponentials]`. Lines
//!   (encoder harmonics, the counter's pattern) fill a few bins and do not move the median;
//!   the bins at the fitted harmonics `k·R ± 1` (`k ≤` [`EXCLUDED_HARMONICS`]) are left out.
//! - **Only the random part of q (`q_r`) is subtracted** there: the quantization patterns have
//!   almost no power near `f_t` (6 % of `q·g` on a noise-free 10-min run). Where they do (10 Hz
//!   sampling), the band stops where their `q·g` passes a quarter of the walk. The fit's walk
//!   is then `ŵ − q_det·g(R)`, so that the model's spectrum at the table bin is the measured one.
//! - **A Hann taper**: untapered, the counter's error at the record's two ends lays a flat
//!   floor under every bin (noise-free 10-min runs came out at 0.00009 °/√h).
//!
//! The estimate's own scatter (`var ŵ/ŵ² ≈ 3.12/Σa_j²`, `a_j` the walk's share of bin `j`, the
//! taper's 1.5 bins counted as one) is carried into the azimuth σ as a Student-t widening:
//! `ν = Σa_j²/1.56` degrees of freedom, the σ times `√(1 + a_R·2/(ν − 2))`
//! ([`SpectralNoise::sigma_factor`]).
//!
//! **Long records** are held at most [`MAX_RESIDUALS`] rows: beyond it consecutive residuals
//! are summed in pairs (the walk over the pair, the quantization errors at its two ends, the
//! same model), which gives up only frequencies far above `f_t`. A session's own noise fit
//! takes such a series from the session decimated to that stride ([`held_stride`]): a row
//! over two periods is the two rows' sum (its regressors are the interval averages, exact
//! for a steady turn), for half the rows to build. The periodogram is taken over
//! the longest prefix the FFT takes fast (all but at most 2 % of the residuals,
//! [`fast_length`]), with `R` scaled to it: a length with a large prime factor made the
//! transform five times slower.

use super::periodogram::{fast_length, periodogram};
use super::whitening::IncrementNoise;

/// Most residuals held (4 MB); a longer record is summed in pairs, then fours… (module doc).
pub(super) const MAX_RESIDUALS: usize = 1 << 19;
/// Fewest periodogram bins the walk is estimated from.
pub(super) const MIN_BINS: usize = 24;
/// The band around the table frequency's bin `R`: `R/BAND` to `R·BAND`.
const BAND: f64 = 3.0;
/// Harmonics `k·R` (`k = 1..=`) whose bins are left out: the fitted Earth term at `k = 1` and
/// encoder-harmonic lines above it.
pub(super) const EXCLUDED_HARMONICS: usize = 8;
/// Fewest residual rows to estimate from.
const MIN_ROWS: usize = 4 * MIN_BINS;

/// Rows per residual a series of `rows` rows is held at (a power of two: the pairs, fours…
/// that keep it under [`MAX_RESIDUALS`]).
pub(super) fn held_stride(rows: u64) -> usize {
    let mut stride = 1u64;
    while rows / stride >= MAX_RESIDUALS as u64 {
        stride *= 2;
    }
    stride as usize
}

/// Plan the spectrum of the residuals of `rows` rows taken at [`held_stride`] ahead of them
/// ([`periodogram::plan_ahead`](super::periodogram::plan_ahead)).
/// `rows` are the session's, `in_window` those of the pass's window (its whole revolutions):
/// the stride is the session's, the series the window's.
pub(super) fn plan_ahead(rows: u64, in_window: u64) {
    super::periodogram::plan_ahead(in_window.div_ceil(held_stride(rows) as u64) as usize);
}

/// A fit's increment residuals (rad), in order, summed in pairs whenever they pass
/// [`MAX_RESIDUALS`].
#[derive(Debug, Default)]
pub(super) struct ResidualSeries {
    r: Vec<f64>,
    /// Rows per held residual.
    stride: usize,
    pending: f64,
    fill: usize,
    rows: u64,
    dt_sum_s: f64,
}

impl ResidualSeries {
    pub(super) fn new() -> Self {
        ResidualSeries {
            stride: 1,
            ..Default::default()
        }
    }

    /// An empty series with room for `rows` residuals (up to [`MAX_RESIDUALS`]), on huge
    /// pages where the system has them: a fresh process's pages are faulted in one by one
    /// otherwise, 4 KiB at a time as the series grows (a few ms for a 10-min session).
    pub(super) fn with_capacity(rows: usize) -> Self {
        ResidualSeries {
            r: crate::memory::vec_on_huge_pages(rows.min(MAX_RESIDUALS)),
            stride: 1,
            ..Default::default()
        }
    }

    /// The series of a pass's every residual `r` (rad, in order) over `dt_sum_s` (s) in all:
    /// the one a pass pushing every row gives (to the rounding of sums of four and more),
    /// built without a row-by-row push.
    pub(super) fn from_rows(r: Vec<f64>, dt_sum_s: f64) -> Self {
        let rows = r.len() as u64;
        let mut series = ResidualSeries {
            r,
            stride: 1,
            rows,
            dt_sum_s,
            ..Default::default()
        };
        while series.r.len() >= MAX_RESIDUALS {
            series.halve();
        }
        series
    }

    /// Each row's residual (its first value, rad) over its interval (`dts_s`, s), in order:
    /// every `stride` of them summed into one value of the series, which is halved (pairs
    /// summed, the stride doubled) when it reaches [`MAX_RESIDUALS`]. The running sums are
    /// held in locals for the block (pushed a row a call, they went through memory).
    pub(super) fn push_rows<const P: usize>(&mut self, rows: &[[f64; P]], dts_s: &[f64]) {
        let (mut dt_sum_s, mut pending, mut fill) = (self.dt_sum_s, self.pending, self.fill);
        for (row, &dt) in rows.iter().zip(dts_s) {
            self.rows += 1;
            dt_sum_s += dt;
            pending += row[0];
            fill += 1;
            if fill == self.stride {
                self.r.push(pending);
                pending = 0.0;
                fill = 0;
                if self.r.len() >= MAX_RESIDUALS {
                    (self.pending, self.fill) = (pending, fill);
                    self.halve();
                    (pending, fill) = (self.pending, self.fill);
                }
            }
        }
        (self.dt_sum_s, self.pending, self.fill) = (dt_sum_s, pending, fill);
    }

    /// One row's residual `r` (rad) over its interval `dt` (s).
    #[cfg(test)]
    pub(super) fn push(&mut self, r: f64, dt: f64) {
        self.push_rows(&[[r]], &[dt]);
    }

    fn halve(&mut self) {
        let pairs = self.r.len() / 2;
        for i in 0..pairs {
            self.r[i] = self.r[2 * i] + self.r[2 * i + 1];
        }
        // An odd last residual waits for its partner in `pending`.
        if self.r.len() % 2 == 1 {
            self.pending += self.r[self.r.len() - 1];
            self.fill += self.stride;
        }
        self.r.truncate(pairs);
        self.stride *= 2;
    }
}

/// The differenced white term a session's metadata implies, rad².
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct WhiteTerm {
    /// All of it: counter quantization `Q²/12`, encoder resolution and reading noise.
    pub(super) q_rad2: f64,
    /// Its random part (the encoder's reading noise); the quantizations are deterministic.
    pub(super) random_rad2: f64,
}

/// The estimate and what it rests on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct SpectralNoise {
    pub(super) noise: IncrementNoise,
    /// Relative 1σ of the estimated walk variance (0 when none was found).
    pub(super) walk_relative_sigma: f64,
    /// Periodogram bins used.
    pub(super) bins: usize,
    /// How much wider the azimuth σ is for the estimate's own scatter (≥ 1).
    pub(super) sigma_factor: f64,
}

/// Estimate the noise from `series`, given the white term the session's metadata implies
/// (`prior.q_rad2`, rad²: counter quantization and encoder terms) and the record's
/// `revolutions`. The white term is raised to the level of the spectrum's upper half when that
/// is higher (an encoder noise the session does not state). `None` when there are too few rows.
pub(super) fn estimate(
    series: &ResidualSeries,
    prior: WhiteTerm,
    revolutions: f64,
) -> Option<SpectralNoise> {
    if series.r.len() < MIN_ROWS || series.rows == 0 {
        return None;
    }
    // The spectrum is taken over the first `fast_length` residuals (all but at most 2 %), whose
    // record holds proportionally fewer revolutions.
    let n = fast_length(series.r.len());
    let r = &series.r[..n];
    let revolutions = revolutions * n as f64 / series.r.len() as f64;
    let mean_dt_s = series.dt_sum_s / series.rows as f64;
    let stride = series.stride as f64;
    let power = periodogram(r)?;
    let half = n / 2;
    let g = |j: usize| 2.0 - 2.0 * (std::f64::consts::TAU * j as f64 / n as f64).cos();

    // The white term: the metadata's, or the spectrum's upper half where that is higher.
    // (g by a rotation from bin to bin: a `cos` per bin of the half was ~0.5 ms.)
    let upper: Vec<f64> = {
        let step = std::f64::consts::TAU / n as f64;
        let (sin_turn, cos_turn) = step.sin_cos();
        let first = half / 2 + 1;
        let (mut s, mut c) = (step * first as f64).sin_cos();
        (first..=half)
            .map(|j| {
                let gj = 2.0 - 2.0 * c;
                (s, c) = (s * cos_turn + c * sin_turn, c * cos_turn - s * sin_turn);
                power[j] / gj
            })
            .collect()
    };
    let q_upper = median(&upper) / median_of_exponentials(upper.len());
    let q = prior.q_rad2.max(q_upper);
    // Near the table frequency only the random part of it is there: the counter's and the
    // encoder's quantization are deterministic patterns with ~no power at low frequency (a
    // noise-free 10-min run: 6 % of q·g there); subtracting all of q·g would take the walk
    // for less than it is (by half at 0.00003 °/√h, by 5× on a 36-s run).
    let q_random = prior.random_rad2 + (q_upper - prior.q_rad2).max(0.0);

    // The band, then narrowed to where the quantization's deterministic part stays under a
    // quarter of the walk (at 10 Hz sampling that part is no longer ~0 at 3R).
    let q_det = q - q_random;
    let mut bins = band_bins(half, revolutions.abs(), |_| true);
    if bins.len() < MIN_BINS {
        return None;
    }
    let mut w = walk_of(&power, &bins, |j| q_random * g(j));
    for _ in 0..3 {
        let narrowed = band_bins(half, revolutions.abs(), |j| {
            q_det * g(j) <= DETERMINISTIC_SHARE * w
        });
        if narrowed == bins {
            break;
        }
        bins = narrowed;
        w = walk_of(&power, &bins, |j| q_random * g(j));
    }
    let pj: Vec<f64> = bins.iter().map(|&j| power[j]).collect();
    let gj: Vec<f64> = bins.iter().map(|&j| q_random * g(j)).collect();

    tracing::debug!(
        w,
        q,
        q_random,
        bins = bins.len(),
        first = bins[0],
        last = bins[bins.len() - 1],
        median_power = median(&pj),
        median_qg = median(&gj),
        n,
        "walk from the residual spectrum"
    );
    // The estimate's scatter and the σ widening it implies (module doc).
    let share = |qg: f64| if w > 0.0 { w / (w + qg) } else { 0.0 };
    let info: f64 = gj.iter().map(|&qg| share(qg).powi(2)).sum();
    let walk_relative_sigma = if w > 0.0 {
        (2.0 * MEDIAN_VARIANCE / info).sqrt()
    } else {
        0.0
    };
    let nu = info / MEDIAN_VARIANCE;
    let g_table = g(revolutions.abs().round().max(1.0) as usize);
    let sigma_factor = student_widening(nu, share(q * g_table));
    // The fit's model `w + q·g` holds all of q, also its deterministic part, which is not
    // there near the table frequency: its walk is what makes the model's spectrum at the table
    // bin the one measured (the σ follows that spectrum).
    let w_fit = (w - q_det * g_table).max(0.0);

    Some(SpectralNoise {
        noise: IncrementNoise {
            arw_var_rad2_per_s: w_fit / stride / mean_dt_s,
            diff_var_rad2: q,
        },
        walk_relative_sigma,
        bins: bins.len(),
        sigma_factor,
    })
}

/// Half the relative variance of `ŵ` per unit of `Σa_j²`: `var(ŵ)/ŵ² = 2·MEDIAN_VARIANCE/Σa_j²`.
/// A median of `M` independent exponentials of mean `S` scatters by `var = S²/M`, so by
/// `1/(M ln²2)` relative to its value `S ln 2`; the taper's bins are not independent, its
/// equivalent noise bandwidth [`TAPER_BINS`] counts as one.
const MEDIAN_VARIANCE: f64 = TAPER_BINS / (2.0 * std::f64::consts::LN_2 * std::f64::consts::LN_2);
/// Equivalent noise bandwidth of the Hann taper, bins.
const TAPER_BINS: f64 = 1.5;

/// The walk `w` (rad² per held residual) that solves `median_j P_j/(w + qg(j)) = E[median]`
/// over `bins` of `power`; 0 when the bins hold no more than `qg`.
fn walk_of(power: &[f64], bins: &[usize], qg: impl Fn(usize) -> f64) -> f64 {
    let pj: Vec<f64> = bins.iter().map(|&j| power[j]).collect();
    let gj: Vec<f64> = bins.iter().map(|&j| qg(j)).collect();
    let target = median_of_exponentials(bins.len());
    let ratio_median = |w: f64| -> f64 {
        let v: Vec<f64> = pj.iter().zip(&gj).map(|(p, qg)| p / (w + qg)).collect();
        median(&v)
    };
    if ratio_median(0.0) <= target {
        return 0.0;
    }
    // The median ratio falls as w grows: bracket, then bisect.
    let mut hi = median(&pj).max(f64::MIN_POSITIVE);
    while ratio_median(hi) > target {
        hi *= 2.0;
    }
    let mut lo = 0.0;
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if ratio_median(mid) > target {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo <= 1e-12 * hi {
            break;
        }
    }
    0.5 * (lo + hi)
}

/// Most of the walk the quantization's deterministic part `q_det·g` may reach in a bin used.
const DETERMINISTIC_SHARE: f64 = 0.25;

/// The bins `R/BAND ..= R·BAND` (of `1..=half`) that `keep` accepts, without the fitted
/// harmonics' bins, widened to the [`MIN_BINS`] nearest `R` (in log frequency) when the band
/// holds fewer.
fn band_bins(half: usize, revolutions: f64, keep: impl Fn(usize) -> bool) -> Vec<usize> {
    let r = revolutions.max(1.0);
    let excluded =
        |j: usize| (1..=EXCLUDED_HARMONICS).any(|k| (j as f64 - k as f64 * r).abs() < 1.5);
    // Whole bins j with R/BAND ≤ j ≤ R·BAND.
    let lowest = ((r / BAND).ceil() as usize).max(1);
    let highest = ((r * BAND).floor() as usize).min(half);
    let band: Vec<usize> = (lowest..=highest)
        .filter(|&j| !excluded(j) && keep(j))
        .collect();
    if band.len() >= MIN_BINS {
        return band;
    }
    // The MIN_BINS allowed bins nearest R in log frequency, outward from R (a tie to the
    // lower bin), then in order.
    let distance = |j: usize| (j as f64 / r).ln().abs();
    let mut below = (1..=(r.floor() as usize).min(half))
        .rev()
        .filter(|&j| !excluded(j))
        .peekable();
    let mut above = ((r.floor() as usize).min(half) + 1..=half)
        .filter(|&j| !excluded(j))
        .peekable();
    let mut nearest = Vec::with_capacity(MIN_BINS);
    while nearest.len() < MIN_BINS {
        let next = match (below.peek(), above.peek()) {
            (Some(&b), Some(&a)) if distance(b) <= distance(a) => below.next(),
            (Some(_), Some(_)) => above.next(),
            (Some(_), None) => below.next(),
            (None, Some(_)) => above.next(),
            (None, None) => None,
        };
        match next {
            Some(j) => nearest.push(j),
            None => break,
        }
    }
    nearest.sort_unstable();
    nearest
}

/// Median of `v` (the mean of the two middle values when `v.len()` is even); 0 when empty.
fn median(v: &[f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    let m = s.len() / 2;
    let (_, hi, _) = s.select_nth_unstable_by(m, f64::total_cmp);
    let hi = *hi;
    if v.len() % 2 == 1 {
        hi
    } else {
        let lo = s[..m].iter().copied().fold(f64::NEG_INFINITY, f64::max);
        0.5 * (lo + hi)
    }
}

/// Expected median of `m` exponential variables of mean 1 (order statistics: the k-th
/// smallest has mean `Σ_{i<k} 1/(m − i)`); → ln 2 for large `m`.
fn median_of_exponentials(m: usize) -> f64 {
    if m == 0 {
        return std::f64::consts::LN_2;
    }
    let order = |k: usize| (0..k).map(|i| 1.0 / (m - i) as f64).sum::<f64>();
    if m % 2 == 1 {
        order(m.div_ceil(2))
    } else {
        0.5 * (order(m / 2) + order(m / 2 + 1))
    }
}

/// How much a walk variance known with `nu` degrees of freedom widens the azimuth σ, `share`
/// being the walk's share of the variance at the table bin: `√(1 + share·2/(ν − 2))`, the
/// Student t's variance ratio (ν held at ≥ 2.5, where that ratio is finite).
pub(super) fn student_widening(nu: f64, share: f64) -> f64 {
    let nu = nu.max(2.5);
    (1.0 + share * 2.0 / (nu - 2.0)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// White walk increments (variance `w`) plus differenced white noise (variance `q`): the
    /// estimate recovers `w` within its stated scatter, and finds none when there is none.
    #[test]
    fn recovers_a_white_walk_beside_differenced_noise() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let q: f64 = 4.26e-13;
        for (w, revolutions) in [
            (7.6e-16f64, 17.0f64),
            (1e-14, 17.0),
            (7.6e-16, 1.0),
            (0.0, 17.0),
        ] {
            let mut errs = Vec::new();
            for _ in 0..12 {
                let mut series = ResidualSeries::new();
                let mut e_prev: f64 = rng.sample(rand_distr::StandardNormal);
                for _ in 0..612_000 {
                    let a: f64 = rng.sample(rand_distr::StandardNormal);
                    let e: f64 = rng.sample(rand_distr::StandardNormal);
                    series.push(a * w.sqrt() + (e - e_prev) * q.sqrt(), 0.001);
                    e_prev = e;
                }
                let white = WhiteTerm {
                    q_rad2: q,
                    random_rad2: q,
                };
                let est = estimate(&series, white, revolutions).unwrap();
                let w_est = est.noise.arw_var_rad2_per_s * 0.001;
                assert!((est.noise.diff_var_rad2 / q - 1.0).abs() < 0.05);
                if w > 0.0 {
                    errs.push((w_est / w - 1.0) / est.walk_relative_sigma);
                } else {
                    // Below the differenced noise at the band's top.
                    let top = 2.0 - 2.0 * (std::f64::consts::TAU * 51.0 / 612_000.0).cos();
                    assert!(w_est < q * top, "{w_est}");
                }
            }
            if w > 0.0 {
                let rms = (errs.iter().map(|z| z * z).sum::<f64>() / errs.len() as f64).sqrt();
                let mean = errs.iter().sum::<f64>() / errs.len() as f64;
                assert!(
                    (0.5..1.6).contains(&rms),
                    "w {w} R {revolutions}: rms z {rms}"
                );
                assert!(mean.abs() < 0.8, "w {w} R {revolutions}: mean z {mean}");
            }
        }
    }

    /// Pair-summing keeps every residual's contribution and halves the count.
    /// The band as first written: every allowed bin filtered, and the fallback by sorting all
    /// of them by distance (stable: a tie to the lower bin).
    fn band_bins_by_sorting(
        half: usize,
        revolutions: f64,
        keep: impl Fn(usize) -> bool,
    ) -> Vec<usize> {
        let r = revolutions.max(1.0);
        let excluded =
            |j: usize| (1..=EXCLUDED_HARMONICS).any(|k| (j as f64 - k as f64 * r).abs() < 1.5);
        let allowed = (1..=half).filter(|&j| !excluded(j));
        let band: Vec<usize> = allowed
            .clone()
            .filter(|&j| (j as f64) >= r / BAND && (j as f64) <= r * BAND && keep(j))
            .collect();
        if band.len() >= MIN_BINS {
            return band;
        }
        let mut all: Vec<usize> = allowed.collect();
        all.sort_by(|a, b| {
            let da = (*a as f64 / r).ln().abs();
            let db = (*b as f64 / r).ln().abs();
            da.total_cmp(&db)
        });
        all.truncate(MIN_BINS);
        all.sort_unstable();
        all
    }

    #[test]
    fn band_bins_are_those_of_the_sorting_definition() {
        for half in [10, 30, 100, 5_000, 150_000] {
            for revolutions in [
                0.3, 1.0, 2.5, 5.0, 16.67, 17.0, 40.0, 333.3, 4_000.0, 200_000.0,
            ] {
                for cut in [usize::MAX, 40, 20, 8, 0] {
                    let keep = |j: usize| j <= cut;
                    assert_eq!(
                        band_bins(half, revolutions, keep),
                        band_bins_by_sorting(half, revolutions, keep),
                        "half {half} R {revolutions} cut {cut}"
                    );
                }
            }
        }
    }

    #[test]
    fn long_series_are_summed_in_pairs() {
        let mut s = ResidualSeries::new();
        let n = MAX_RESIDUALS * 3 + 7;
        for i in 0..n {
            s.push((i % 5) as f64, 0.001);
        }
        let total: f64 = (0..n).map(|i| (i % 5) as f64).sum();
        assert_eq!(s.stride, 4);
        assert!(s.r.len() < MAX_RESIDUALS);
        assert_eq!(s.r.iter().sum::<f64>() + s.pending, total);
        assert_eq!(s.rows, n as u64);
    }

    /// A series built from all its rows at once is the one pushed row by row: the same sums
    /// (exactly, the values being small whole numbers), stride, trailing rows and totals, for
    /// lengths under the limit, just over it, and four times over it and odd.
    #[test]
    fn a_series_from_its_rows_is_the_one_pushed_row_by_row() {
        for n in [1000, MAX_RESIDUALS + 1, MAX_RESIDUALS * 4 + 3] {
            let value = |i: usize| ((i * 7) % 5) as f64 - 2.0;
            let mut pushed = ResidualSeries::new();
            for i in 0..n {
                pushed.push(value(i), 0.5);
            }
            let built = ResidualSeries::from_rows((0..n).map(value).collect(), 0.5 * n as f64);
            assert_eq!(built.r, pushed.r, "n {n}");
            assert_eq!(
                (built.stride, built.fill, built.pending, built.rows),
                (pushed.stride, pushed.fill, pushed.pending, pushed.rows),
                "n {n}"
            );
            assert_eq!(built.dt_sum_s, pushed.dt_sum_s, "n {n}");
        }
    }

    #[test]
    fn median_of_exponentials_matches_its_limit() {
        assert!((median_of_exponentials(1) - 1.0).abs() < 1e-12);
        assert!((median_of_exponentials(2) - 1.0).abs() < 1e-12);
        assert!((median_of_exponentials(100_001) - std::f64::consts::LN_2).abs() < 1e-4);
    }

    #[test]
    fn the_band_leaves_out_the_harmonics() {
        let b = band_bins(300_000, 17.0, |_| true);
        assert!(b.len() >= MIN_BINS);
        assert!(!b.contains(&16) && !b.contains(&18) && !b.contains(&35) && b.contains(&32));
        assert!(b.iter().all(|&j| (6..=51).contains(&j)));
        let short = band_bins(18_000, 1.0, |_| true);
        assert_eq!(short.len(), MIN_BINS);
        assert!(short.iter().all(|&j| j > 9));
    }
}
