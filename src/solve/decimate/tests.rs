//! Tests of the decimation for the noise fit: the pulses and window kept, left-out increments
//! passed on, the same model fitted.

use super::*;
use crate::solve::passes::{accumulate_rows, RowPass, Work};
use crate::solve::rows::Layout;
use crate::solve::tests::{simulated, test_work, Streamed};
use crate::solve::whitening::{solve_normal, GlsAccumulator, IncrementNoise};

/// The working state of a pass over `samples`: their span, the window given.
fn work(sc: &crate::simulate::Scenario, samples: &[Sample], angle_limit_deg: Option<f64>) -> Work {
    let noise = IncrementNoise {
        arw_var_rad2_per_s: 0.0,
        diff_var_rad2: 1e-12,
    };
    let mut work = test_work(sc, noise, angle_limit_deg);
    samples.iter().for_each(|s| work.span.push(s));
    work
}

fn pass_of<S: SampleSource>(source: &S) -> Vec<Sample> {
    source.pass().unwrap().map(|s| s.unwrap()).collect()
}

/// Every `G`-th sample of the window and its last, the pulses summed between them, none
/// lost; a short session is left alone.
#[test]
fn groups_keep_every_pulse_and_the_window_ends() {
    let mut sc = crate::simulate::Scenario::default();
    sc.sampling.duration_s = 400.0;
    let samples = simulated(&sc);
    // 11 revolutions of the 11.1 recorded.
    let limit_deg = 360.0 * 11.0;
    let w = work(&sc, &samples, Some(limit_deg));
    let a0 = samples[0].angle_deg;
    let window: Vec<Sample> = samples
        .iter()
        .take_while(|s| (s.angle_deg - a0).abs() <= limit_deg)
        .copied()
        .collect();
    assert!(window.len() < samples.len());
    let kept = pass_of(
        &Decimated::new(&samples, &w.span, w.angle_limit_deg).expect("long enough to decimate"),
    );
    assert_eq!(kept[0], window[0]);
    let (last, window_last) = (kept[kept.len() - 1], window[window.len() - 1]);
    assert_eq!(
        (last.t_s, last.angle_deg),
        (window_last.t_s, window_last.angle_deg)
    );
    assert_eq!(kept[1].t_s, window[MOST_PER_GROUP].t_s);
    let pulses = |s: &[Sample]| s[1..].iter().map(|s| s.counts).sum::<i64>();
    assert_eq!(pulses(&kept), pulses(&window));
    assert_eq!(kept.len(), (window.len() - 1).div_ceil(MOST_PER_GROUP) + 1);

    sc.sampling.duration_s = 30.0;
    let short = simulated(&sc);
    assert!(Decimated::new(&short, &work(&sc, &short, None).span, None).is_none());
}

/// A left-out increment ends the group before it and is passed on: the pulses on either side
/// are kept and the unknown one stays unknown.
#[test]
fn a_left_out_increment_ends_its_group() {
    let mut sc = crate::simulate::Scenario::default();
    sc.sampling.duration_s = 300.0;
    let mut samples = simulated(&sc);
    let w = work(&sc, &samples, None);
    let cut = 1000 * MOST_PER_GROUP + 5;
    let lost = samples[cut].counts;
    samples[cut].counts = PULSES_UNKNOWN;
    let kept = pass_of(&Decimated::new(&samples, &w.span, w.angle_limit_deg).unwrap());
    let at = kept
        .iter()
        .position(|s| s.counts == PULSES_UNKNOWN)
        .unwrap();
    assert_eq!(kept[at].t_s, samples[cut].t_s);
    assert_eq!(kept[at - 1].t_s, samples[cut - 1].t_s);
    assert_eq!(kept[at + 1].t_s, samples[cut + MOST_PER_GROUP].t_s);
    let known = |s: &[Sample]| {
        s[1..]
            .iter()
            .filter(|s| s.counts != PULSES_UNKNOWN)
            .map(|s| s.counts)
            .sum::<i64>()
    };
    assert_eq!(known(&kept), known(&samples));
    assert!(lost > 0);
}

/// The decimated fit finds the full one's parameters within its own σ (the larger): a
/// session at the paper's noise with a first encoder harmonic.
#[test]
fn the_decimated_fit_is_the_same_model() {
    let mut sc = crate::simulate::Scenario::default();
    sc.sampling.duration_s = 360.0;
    sc.rlg.angle_random_walk_deg_per_sqrt_h = 0.0035;
    sc.encoder.error.harmonics = vec![crate::model::Harmonic {
        k: 1,
        sin_arcsec: 1.0,
        cos_arcsec: 0.5,
    }];
    let samples = simulated(&sc);
    let mut w = work(&sc, &samples, None);
    // The session's own noise: the ARW and the counter's quantization (Q²/12).
    let arw_rad_per_sqrt_s = (0.0035f64 / 60.0).to_radians();
    w.noise = IncrementNoise {
        arw_var_rad2_per_s: arw_rad_per_sqrt_s * arw_rad_per_sqrt_s,
        diff_var_rad2: w.setup.q_rad * w.setup.q_rad / 12.0,
    };
    let layout = Layout {
        harmonics: 1,
        bias: true,
        drift: true,
    };
    let fit = |s: &[Sample]| {
        let mut pass = RowPass::<7, 8>::new(&w, &layout, None);
        let mut acc = GlsAccumulator::<7, 8>::new(w.noise, false);
        accumulate_rows(&mut pass, s.iter().map(|s| Ok(*s)), &mut acc).unwrap();
        let eq = acc.equations();
        solve_normal(&eq.n, &eq.b).unwrap()
    };
    let kept = pass_of(&Decimated::new(&samples, &w.span, w.angle_limit_deg).unwrap());
    assert!(kept.len() * 10 < samples.len());
    let ((x, _), (xd, cov)) = (fit(&samples), fit(&kept));
    for j in 0..6 {
        let sigma = cov[(j, j)].sqrt();
        assert!(
            (xd[j] - x[j]).abs() < 4.0 * sigma,
            "column {j}: {} against {} ± {sigma}",
            xd[j],
            x[j]
        );
    }
}

/// A slice decimated a whole group at a time gives the samples the sample-by-sample pass of
/// a stream gives, bit for bit: with a window or none, groups of 2 and 16, with a left-out
/// increment (the slice then goes sample by sample from the group that holds it).
#[test]
fn a_slice_decimates_as_a_stream_does() {
    let mut sc = crate::simulate::Scenario::default();
    sc.sampling.duration_s = 100.0;
    let mut samples = simulated(&sc);
    let bits = |v: &[Sample]| -> Vec<(u64, u64, i64)> {
        v.iter()
            .map(|s| (s.t_s.to_bits(), s.angle_deg.to_bits(), s.counts))
            .collect()
    };
    for unknown in [false, true] {
        if unknown {
            samples[5_000].counts = PULSES_UNKNOWN;
        }
        let streamed = Streamed(samples.clone());
        for (every, limit_deg) in [
            (2, None),
            (16, None),
            (16, Some(360.0 * 2.5)),
            (2, Some(1.0)),
        ] {
            let slice = pass_of(&Decimated::every(&samples, every, limit_deg).unwrap());
            let stream = pass_of(&Decimated::every(&streamed, every, limit_deg).unwrap());
            assert!(slice.len() > 1, "{every} {limit_deg:?}");
            assert_eq!(
                bits(&slice),
                bits(&stream),
                "{every} {limit_deg:?} {unknown}"
            );
        }
    }
}

/// The groups at the edges decimate as a stream does too: a left-out increment first after
/// the pass's first sample, last in a group or first in the next; a window that ends where a
/// group starts, one sample into it or one sample before; slices of 0, 1 and 2 samples.
#[test]
fn edge_groups_decimate_as_a_stream_does() {
    let mut sc = crate::simulate::Scenario::default();
    sc.sampling.duration_s = 20.0;
    let clean = simulated(&sc);
    let bits = |v: &[Sample]| -> Vec<(u64, u64, i64)> {
        v.iter()
            .map(|s| (s.t_s.to_bits(), s.angle_deg.to_bits(), s.counts))
            .collect()
    };
    // A group of `every` is samples 1 + g·every ..= (g + 1)·every (the first sample is its own).
    let every = 16;
    let a0 = clean[0].angle_deg;
    // The limit that leaves sample `i` the window's first sample out (the angles rise).
    let first_out = |i: usize| {
        let from = |s: &Sample| (s.angle_deg - a0).abs();
        (from(&clean[i - 1]) + from(&clean[i])) / 2.0
    };
    let mut cases: Vec<(Vec<Sample>, Option<f64>)> = Vec::new();
    for at in [1, every, every + 1] {
        let mut samples = clean.clone();
        samples[at].counts = PULSES_UNKNOWN;
        cases.push((samples, None));
    }
    for at in [1 + 10 * every, 2 + 10 * every, 10 * every] {
        cases.push((clean.clone(), Some(first_out(at))));
    }
    for n in [0, 1, 2] {
        cases.push((clean[..n].to_vec(), None));
    }
    for (samples, limit_deg) in &cases {
        for every in [2, every] {
            let slice = pass_of(&Decimated::every(samples, every, *limit_deg).unwrap());
            let streamed = Streamed(samples.clone());
            let stream = pass_of(&Decimated::every(&streamed, every, *limit_deg).unwrap());
            assert_eq!(
                bits(&slice),
                bits(&stream),
                "{} samples, every {every}, {limit_deg:?}",
                samples.len()
            );
        }
    }
}
