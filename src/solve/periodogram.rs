//! The Hann-tapered periodogram of a residual series, on both cores for a long one.
//!
//! `P_j = |DFT(h·r)_j|² / Σh²` for `j = 0..=n/2`, `h_i = sin²(π(i + ½)/n)`. A long even-length
//! series is split into its even and odd samples, each half's real FFT (length `n/2`) taken
//! on its own thread, and the two joined by the radix-2 step `X_j = E_j + e^{−2πij/n}·O_j`, half
//! the bins on each thread (one after the other on a thread that has one core, a job beside
//! another: the same bins, and half the twiddles to plan). Planning the halves' FFT takes its
//! twiddle factors, a `sin_cos` each: for the 300 000 residuals of a 10-min session, 4 ms
//! cold, more than the transform; it is planned once, on one thread while the other tapers.

use crate::cores::{joined, two_threads};
use crate::memory::vec_on_huge_pages;
use realfft::num_complex::Complex;
use realfft::{RealFftPlanner, RealToComplex};
use std::f64::consts::{PI, TAU};
use std::sync::{Arc, Mutex};

/// Series shorter than this are transformed whole on one thread.
const SPLIT_MIN: usize = 1 << 14;

/// A phasor turned step by step is set exactly every this many steps (it drifts by rounding
/// only in between).
const ANCHOR: usize = 1024;

/// `|DFT(h·r)_j|² / Σh²` for `j = 0..=n/2`, `h` a Hann taper: white increments of variance `v`
/// have `E = v` in every bin. The taper takes the record's ends to 0: untapered, the counter's
/// quantization at the two ends (`e_n − e_0`, up to a pulse) puts a flat floor under every bin
/// (noise-free 10-min runs: an ARW of 0.00009 °/√h, none there), and its steep rise to high
/// frequency leaks down through the rectangular window's sidelobes. `None` for an empty
/// series.
pub(super) fn periodogram(r: &[f64]) -> Option<Vec<f64>> {
    let n = r.len();
    if n == 0 {
        return None;
    }
    if n % 2 == 1 || n < SPLIT_MIN {
        let (mut tapered, norm) = tapered(r, 0, 1);
        let spectrum = real_dft(&mut tapered)?;
        return Some(spectrum.iter().map(|c| c.norm_sqr() / norm).collect());
    }
    // Split even on one thread (a job beside another): half-length transforms plan half the
    // twiddles, and the bins are the same as on two.
    let both = two_threads();
    // One buffer for the tapered halves and then their spectra, advised onto huge pages: on a
    // virtual machine the first touch of every 4-KiB page is dear, and five separate buffers
    // (1 650 faults for a 10-min session) cost as much as the transforms. The power is written
    // over the tapered halves once they are transformed.
    let m = n / 2;
    let bins = m / 2 + 1;
    let mut buffer: Vec<f64> = vec_on_huge_pages(n + 4 * bins);
    buffer.resize(n + 4 * bins, 0.0);
    let (halves, spectra) = buffer.split_at_mut(n);
    let (even, odd) = halves.split_at_mut(m);
    let (even_spectrum, odd_spectrum) = spectra.split_at_mut(2 * bins);
    // One thread plans the halves' FFT (a few ms cold: a sin_cos per twiddle) while the other
    // tapers both; then a half's transform each.
    let (fft, norm) = std::thread::scope(|scope| {
        let planning = both.then(|| scope.spawn(|| plan(m)));
        let norm = taper_into(r, 0, 2, even) + taper_into(r, 1, 2, odd);
        (planning.map_or_else(|| plan(m), joined), norm)
    });
    let fft = &*fft;
    let mut odd_transform = move || transform_into(fft, odd, as_complex(odd_spectrum));
    let transformed = std::thread::scope(|scope| {
        if both {
            let odd_done = scope.spawn(odd_transform);
            let even_done = transform_into(fft, even, as_complex(even_spectrum));
            even_done.and(joined(odd_done))
        } else {
            transform_into(fft, even, as_complex(even_spectrum)).and(odd_transform())
        }
    });
    transformed?;
    // The radix-2 join, its lower and upper bins on a thread each.
    let (power, spectra) = buffer.split_at_mut(n);
    let (e, o) = spectra.split_at_mut(2 * bins);
    let (e, o) = (&*as_complex(e), &*as_complex(o));
    let (lower, upper) = power[..=m].split_at_mut(m / 2 + 1);
    std::thread::scope(|scope| {
        if both {
            scope.spawn(|| join_halves(e, o, n, norm, m / 2 + 1, upper));
        } else {
            join_halves(e, o, n, norm, m / 2 + 1, upper);
        }
        join_halves(e, o, n, norm, 0, lower);
    });
    buffer.truncate(m + 1);
    Some(buffer)
}

/// `x` (f64 pairs) as the complex numbers they hold.
fn as_complex(x: &mut [f64]) -> &mut [Complex<f64>] {
    // SAFETY: `Complex<f64>` is `#[repr(C)]` `{ re: f64, im: f64 }`: two f64 and their
    // alignment; the slice covers `x.len() / 2` of them inside `x`, borrowed as `x` is.
    unsafe { std::slice::from_raw_parts_mut(x.as_mut_ptr().cast(), x.len() / 2) }
}

/// The real series `x` through the planned `fft` into `spectrum` (bins `0..=len/2`); `x` is
/// used as scratch.
fn transform_into(
    fft: &dyn RealToComplex<f64>,
    x: &mut [f64],
    spectrum: &mut [Complex<f64>],
) -> Option<()> {
    let mut scratch = vec![Complex::new(0.0, 0.0); fft.get_scratch_len()];
    fft.process_with_scratch(x, spectrum, &mut scratch).ok()
}

/// The DFT of the real series `x` (bins `0..=len/2`), planned for its length; `x` is used as
/// scratch. `None` for an empty series.
fn real_dft(x: &mut [f64]) -> Option<Vec<Complex<f64>>> {
    let fft = plan(x.len());
    let mut spectrum = fft.make_output_vec();
    transform_into(&*fft, x, &mut spectrum)?;
    Some(spectrum)
}

/// Plan, on a thread of its own, the FFT that [`periodogram`] of `n` values (cut to
/// [`fast_length`]) takes when it splits them: the plan is kept ([`plan`]), so the periodogram
/// finds it ready, or waits for it, instead of planning it then while the other core only
/// tapers. For a caller that knows the series' length before the pass that gives it.
pub(super) fn plan_ahead(n: usize) {
    let n = fast_length(n);
    if n % 2 == 1 || n < SPLIT_MIN || !two_threads() {
        return;
    }
    std::thread::spawn(move || drop(plan(n / 2)));
}

/// A planned forward real FFT.
type Plan = Arc<dyn RealToComplex<f64>>;

/// The forward real FFT of length `n`: the last length planned is kept, so the two halves of a
/// split series (the same length) and the next session of a joint solve (the same window)
/// plan it once. One plan only: a long-lived process (the panel) does not collect them.
fn plan(n: usize) -> Plan {
    static LAST: Mutex<Option<(usize, Plan)>> = Mutex::new(None);
    let mut last = LAST.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    match &*last {
        Some((len, fft)) if *len == n => fft.clone(),
        _ => {
            let fft = RealFftPlanner::<f64>::new().plan_fft_forward(n);
            *last = Some((n, fft.clone()));
            fft
        }
    }
}

/// The longest length `≤ n` the FFT takes fast, for a series of `n` values to be transformed:
/// `n` itself below [`SPLIT_MIN`]; above, the largest even `2^a·3^b·5^c·7^d`. A length with a
/// large prime factor goes through Rader's or Bluestein's algorithm: the 288 018 residuals of
/// a 10-min session (2·3²·16 001) took 10 ms a half against 2 ms for 288 000. The even
/// 7-smooth numbers lie within 2 % of each other above `SPLIT_MIN`, so at most 2 % of a series
/// is left out (18 values of those 288 018).
pub(super) fn fast_length(n: usize) -> usize {
    if n < SPLIT_MIN {
        return n;
    }
    let smooth = |mut m: usize| {
        for p in [2, 3, 5, 7] {
            while m.is_multiple_of(p) {
                m /= p;
            }
        }
        m == 1
    };
    (SPLIT_MIN..=n)
        .rev()
        .find(|&m| m % 2 == 0 && smooth(m))
        .unwrap_or(SPLIT_MIN)
}

/// The samples `parity, parity + stride, …` of `r`, tapered by `h_i` (`i` the index in `r`),
/// and their `Σh²`.
fn tapered(r: &[f64], parity: usize, stride: usize) -> (Vec<f64>, f64) {
    let mut out = vec![0.0; r.len().saturating_sub(parity).div_ceil(stride)];
    let norm = taper_into(r, parity, stride, &mut out);
    (out, norm)
}

/// [`tapered`] into `out` (as long as the samples taken); their `Σh²`.
fn taper_into(r: &[f64], parity: usize, stride: usize, out: &mut [f64]) -> f64 {
    let n = r.len();
    let step = PI / n as f64;
    let (sin_turn, cos_turn) = (step * stride as f64).sin_cos();
    let mut norm = 0.0;
    let mut slots = out.iter_mut();
    for (k, block) in r[parity.min(n)..].chunks(ANCHOR * stride).enumerate() {
        let first = parity + k * ANCHOR * stride;
        let (mut s, mut c) = (step * (first as f64 + 0.5)).sin_cos();
        for (&x, slot) in block.iter().step_by(stride).zip(&mut slots) {
            let h = s * s;
            norm += h * h;
            *slot = x * h;
            (s, c) = (s * cos_turn + c * sin_turn, c * cos_turn - s * sin_turn);
        }
    }
    norm
}

/// The spectrum of a length-`n` series (`n` even) from those of its even samples `e` and odd
/// samples `o` (each real, length `m = n/2`, bins `0..=m/2`), as power over `norm`, into
/// `power`: bins `first..first + power.len()` (of `0..=m`).
fn join_halves(
    e: &[Complex<f64>],
    o: &[Complex<f64>],
    n: usize,
    norm: f64,
    first: usize,
    power: &mut [f64],
) {
    let m = n / 2;
    // A real series' bin m − k is the conjugate of bin k; bin m is bin 0.
    let bin = |s: &[Complex<f64>], k: usize| -> Complex<f64> {
        if k < s.len() {
            s[k]
        } else {
            s[m - k].conj()
        }
    };
    let step = -TAU / n as f64;
    let (sin_turn, cos_turn) = step.sin_cos();
    let mut w = Complex::new(1.0, 0.0);
    for (i, slot) in power.iter_mut().enumerate() {
        let k = first + i;
        if i % ANCHOR == 0 {
            let (s, c) = (step * k as f64).sin_cos();
            w = Complex::new(c, s);
        }
        let x = bin(e, k % m) + w * bin(o, k % m);
        *slot = x.norm_sqr() / norm;
        w = Complex::new(
            w.re * cos_turn - w.im * sin_turn,
            w.re * sin_turn + w.im * cos_turn,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The direct sum the periodogram stands for.
    fn direct(r: &[f64], j: usize) -> f64 {
        let n = r.len();
        let h = |i: usize| (PI * (i as f64 + 0.5) / n as f64).sin().powi(2);
        let norm: f64 = (0..n).map(|i| h(i).powi(2)).sum();
        let (mut re, mut im) = (0.0, 0.0);
        for (i, &x) in r.iter().enumerate() {
            let a = -TAU * ((i * j) % n) as f64 / n as f64;
            re += x * h(i) * a.cos();
            im += x * h(i) * a.sin();
        }
        (re * re + im * im) / norm
    }

    fn series(n: usize) -> Vec<f64> {
        (0..n).map(|i| ((i * 7919) % 101) as f64 - 50.0).collect()
    }

    /// The fast length is the largest even 7-smooth length up to `n` (checked against a
    /// search by factoring), never more than 2 % short; short series are taken whole.
    #[test]
    fn the_fast_length_is_the_longest_smooth_prefix() {
        assert_eq!(fast_length(288_018), 288_000);
        for n in [37, 1500, SPLIT_MIN - 1] {
            assert_eq!(fast_length(n), n);
        }
        let smooth = |m: usize| {
            let mut r = m;
            for p in [2, 3, 5, 7] {
                while r.is_multiple_of(p) {
                    r /= p;
                }
            }
            r == 1 && m.is_multiple_of(2)
        };
        for n in (SPLIT_MIN..1_100_000).step_by(997) {
            let m = fast_length(n);
            assert!(smooth(m) && m <= n, "n {n}: {m}");
            assert!(
                !(m + 1..=n).any(smooth),
                "n {n}: a longer smooth length than {m}"
            );
            assert!(
                m as f64 >= 0.98 * n as f64,
                "n {n}: {m} is more than 2 % short"
            );
        }
    }

    #[test]
    fn the_periodogram_is_the_tapered_dft() {
        for n in [37usize, 64, 1500, 2049] {
            let r = series(n);
            let p = periodogram(&r).unwrap();
            assert_eq!(p.len(), n / 2 + 1);
            for (j, pj) in p.iter().enumerate() {
                let want = direct(&r, j);
                assert!(
                    (pj - want).abs() <= 1e-9 * (1.0 + want),
                    "n {n} j {j}: {pj} vs {want}"
                );
            }
        }
    }

    /// A long series, split on two threads: every bin is the whole transform's (to rounding),
    /// at both ends, the middle, across the anchors and at the halves' own Nyquist bin.
    #[test]
    fn a_split_series_gives_the_whole_transforms_bins() {
        for n in [SPLIT_MIN, 300_000, 2 * 3 * 5 * 7 * 11 * 13 * 17] {
            let r = series(n);
            let p = periodogram(&r).unwrap();
            assert_eq!(p.len(), n / 2 + 1);
            // On one thread (two jobs side by side, a core each): the same bins, bit for bit.
            for alone in crate::cores::each(2, |_| periodogram(&r).unwrap()) {
                assert!(alone == p, "n {n}: the split on one thread differs");
            }
            let (mut whole, norm) = tapered(&r, 0, 1);
            let spectrum = real_dft(&mut whole).unwrap();
            let scale = spectrum
                .iter()
                .map(|c| c.norm_sqr() / norm)
                .fold(0.0, f64::max);
            for (j, c) in spectrum.iter().enumerate() {
                let want = c.norm_sqr() / norm;
                assert!(
                    (p[j] - want).abs() <= 1e-11 * scale,
                    "n {n} j {j}: {} vs {want}",
                    p[j]
                );
            }
            for j in [0, 1, 7, n / 4, n / 4 + 1, n / 2 - 1, n / 2] {
                let want = direct(&r, j);
                assert!((p[j] - want).abs() <= 1e-9 * scale, "n {n} j {j}");
            }
        }
    }
}
