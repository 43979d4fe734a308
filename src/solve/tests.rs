//! Unit tests of the passes: row feeds, split passes against one pass, residual sums, the
//! live estimate and the noise estimate. Fixtures come from the simulator.

use super::passes::{accumulate_rows, Feed, RowPass, Work};
use super::preprocess::Setup;
use super::rows::{Layout, RowsOut};
use super::span::Span;
use super::split::{accumulate_split, ChunkSetup, Split};
use super::whitening::{
    self, solve_normal, GlsAccumulator, IncrementNoise, NormalEquations, RmsSums,
};
use super::{solve, LiveEstimate, NoiseSource, SampleSource, SessionInput, SolveOptions};
use crate::model::{EncoderError, Harmonic};
use crate::session::Sample;

/// All rows of a pass, through the portable `fill` (`lanes` 1) or the four-lane (4) or
/// eight-lane (8) one.
fn rows_of<const M: usize, const P: usize>(
    work: &Work,
    samples: &[Sample],
    compensation: Option<&EncoderError>,
    lanes: usize,
) -> (Vec<[f64; P]>, Vec<f64>, Span) {
    let layout = Layout::with_bias_for_row_len(M);
    let pass = RowPass::<M, P>::new(work, &layout, compensation);
    let mut feed = Feed::new(&pass, samples.iter().map(|s| Ok(*s)));
    let (mut rows, mut dts) = (vec![], vec![]);
    let mut block = [[0.0; P]; whitening::ROW_BLOCK];
    let mut block_dts = [0.0; whitening::ROW_BLOCK];
    loop {
        let k = match lanes {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the caller checked the CPU.
            4 => unsafe { feed.fill_m_avx2::<M, P>(&mut block, &mut block_dts, RowsOut::Rows) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            8 => unsafe { feed.fill_m_avx512::<M, P>(&mut block, &mut block_dts, RowsOut::Rows) },
            1 => feed.fill_m::<M, P>(&mut block, &mut block_dts),
            other => panic!("no {other}-lane feed here"),
        };
        if k == 0 {
            break;
        }
        rows.extend_from_slice(&block[..k]);
        dts.extend_from_slice(&block_dts[..k]);
    }
    (rows, dts, feed.span)
}

/// The four-lane and eight-lane row builders give the row-by-row builder's rows to rounding,
/// with and without drift, mount offset and a calibration's compensation, over re-anchoring
/// points and a trimmed window.
#[cfg(target_arch = "x86_64")]
#[test]
fn vector_rows_match_row_by_row() {
    use std::arch::is_x86_feature_detected as has;
    if !(has!("avx2") && has!("fma")) {
        eprintln!("no AVX2 + FMA here: nothing to compare");
        return;
    }
    let widths: &[usize] = if has!("avx512f") && has!("avx512vl") {
        &[4, 8]
    } else {
        eprintln!("no AVX-512 here: the four-lane builder only");
        &[4]
    };
    fn compare<const M: usize, const P: usize>(
        work: &Work,
        samples: &[Sample],
        compensation: Option<&EncoderError>,
        lanes: usize,
    ) {
        let (ra, da, sa) = rows_of::<M, P>(work, samples, compensation, 1);
        let (rb, db, sb) = rows_of::<M, P>(work, samples, compensation, lanes);
        assert_eq!(ra.len(), rb.len(), "M = {M}, {lanes} lanes");
        assert_eq!((sa.n, sa.counts, sa.t_last), (sb.n, sb.counts, sb.t_last));
        // A compensated angle is α′ − f/(1 + f′) rounded: the two builders' f differ in the
        // last bits (one takes e^{iα′} from sin_cos, the other carries it on), which may move
        // α by an ulp; a row's columns move by at most that (their slopes in α are ≤ 1).
        let alpha_ulps = match compensation {
            Some(_) => {
                let most = samples.iter().map(|s| s.angle_deg.to_radians().abs());
                4.0 * f64::EPSILON * most.fold(0.0, f64::max)
            }
            None => 0.0,
        };
        // A harmonic column is a difference of two e^{ikα} of magnitude 1, times sinθ/″: its
        // rounding is that of the phasors, not of the (small) difference. The two builders
        // carry e^{iα/2} by different Taylor steps for up to 4096 samples before it is taken
        // exactly again (≤ 2 ulps a step, k-fold in e^{ikα}).
        let layout = Layout::with_bias_for_row_len(M);
        let harmonic_ulps = work.setup.sin_theta.abs()
            * crate::model::RAD_PER_ARCSEC
            * 4096.0
            * 2.0
            * layout.harmonics as f64
            * f64::EPSILON;
        for j in 0..M {
            let scale = ra.iter().map(|r| r[j].abs()).fold(0.0, f64::max);
            let ulps = if (2..2 + 2 * layout.harmonics).contains(&j) {
                harmonic_ulps
            } else {
                0.0
            };
            for (i, (a, b)) in ra.iter().zip(&rb).enumerate() {
                assert!(
                    (a[j] - b[j]).abs() <= 1e-12 * scale + alpha_ulps + ulps,
                    "M = {M}, {lanes} lanes, row {i}, column {j}: {} vs {}",
                    a[j],
                    b[j]
                );
            }
        }
        assert!(da.iter().zip(&db).all(|(a, b)| (a - b).abs() <= 1e-15));
    }
    for (psi_deg, limit_deg) in [(0.0, None), (7.5, None), (0.0, Some(100.0))] {
        let mut sc = crate::simulate::Scenario::default();
        sc.sampling.duration_s = 12.0;
        sc.rlg.axis_azimuth_offset_deg = psi_deg;
        let samples = simulated(&sc);
        let work = Work {
            setup: Setup::from_meta(&sc.session_meta()),
            noise: IncrementNoise {
                arw_var_rad2_per_s: 0.0,
                diff_var_rad2: 1.0,
            },
            noise_source: NoiseSource::Stated,
            noise_sigma_factor: 1.0,
            walk_relative_sigma: None,
            span: Span::default(),
            angle_limit_deg: limit_deg,
            span_known: true,
            window_rows: None,
        };
        let eq12 = EncoderError::paper_eq12();
        for (compensation, &lanes) in [None, Some(&eq12)]
            .into_iter()
            .flat_map(|c| widths.iter().map(move |w| (c, w)))
        {
            compare::<5, 8>(&work, &samples, compensation, lanes);
            compare::<4, 4>(&work, &samples, compensation, lanes);
            // Eight harmonics (a joint fit's rows), with and without drift.
            compare::<20, 20>(&work, &samples, compensation, lanes);
            compare::<21, 24>(&work, &samples, compensation, lanes);
        }
    }
}

/// A calibrated pass takes the vector steps (the comparison above is not of the row-by-row
/// builder with itself): four, and eight, compensated samples after a first one are taken at
/// once, with and without harmonic columns.
#[cfg(target_arch = "x86_64")]
#[test]
fn vector_steps_take_compensated_samples() {
    use std::arch::is_x86_feature_detected as has;
    if !(has!("avx2") && has!("fma")) {
        eprintln!("no AVX2 + FMA here: nothing to check");
        return;
    }
    let wide = has!("avx512f") && has!("avx512vl");
    let sc = crate::simulate::Scenario::default();
    let samples: Vec<Sample> = crate::simulate::Simulator::new(&sc)
        .take(9)
        .map(|s| s.sample())
        .collect();
    let four: [Sample; 4] = samples[1..5].try_into().unwrap();
    let eight: [Sample; 8] = samples[1..9].try_into().unwrap();
    fn check<const M: usize, const P: usize>(
        sc: &crate::simulate::Scenario,
        samples: &[Sample],
        four: &[Sample; 4],
        eight: &[Sample; 8],
        wide: bool,
    ) {
        let layout = Layout::with_bias_for_row_len(M);
        let setup = Setup::from_meta(&sc.session_meta());
        let mut b = super::rows::RowBuilder::new(setup, layout, Some(EncoderError::paper_eq12()));
        assert!(b.push::<M, P>(&samples[0], &mut [0.0; P]).is_none());
        let (mut rows, mut dts) = ([[0.0; P]; 8], [0.0; 8]);
        let mut st = b.state;
        // SAFETY: the CPU was checked by the caller.
        let taken =
            unsafe { b.push4_avx2::<M, P>(&mut st, four, &mut rows, &mut dts, RowsOut::Rows) };
        assert!(
            taken,
            "M = {M}: the four-lane step refused a compensated pass"
        );
        if wide {
            let mut st = b.state;
            // SAFETY: as above.
            let taken = unsafe {
                b.push8_avx512::<M, P>(&mut st, eight, &mut rows, &mut dts, RowsOut::Rows)
            };
            assert!(
                taken,
                "M = {M}: the eight-lane step refused a compensated pass"
            );
        }
    }
    check::<5, 8>(&sc, &samples, &four, &eight, wide);
    // And a joint fit's rows: eight harmonics, compensated.
    check::<20, 20>(&sc, &samples, &four, &eight, wide);
}

/// The final pass's residual squares against given parameters, summed by the feed from the
/// builder's columns as the rows are built (`RowsOut::RowsAndSquares`), are the squares of the
/// rows' own residuals, row by row: over vector steps (of the widest the CPU has), steps the
/// vector builder refuses (re-anchoring), a left-out increment (a sample with unknown pulses)
/// and the rows taken one by one around it; eight harmonics, compensated, and without.
#[test]
fn squares_summed_by_the_feed_are_the_rows_own() {
    fn check<const M: usize, const P: usize>(
        work: &Work,
        samples: &[Sample],
        compensation: Option<&EncoderError>,
    ) {
        let layout = Layout::with_bias_for_row_len(M);
        // Parameters of every column's size: the Earth terms (rad/s), harmonics (arcsec),
        // bias (rad/s), drift.
        let x: Vec<f64> = (0..M - 1)
            .map(|j| match j {
                0 | 1 => 3e-5 * (j as f64 + 1.0),
                _ if j == M - 2 => 2e-6,
                _ => 0.3 - 0.05 * j as f64,
            })
            .collect();
        let weights = super::rows::ResidualWeights::<P>::new::<M>(&x);
        let (mut want, mut rows) = (0.0, 0u64);
        let mut pass = RowPass::<M, P>::new(work, &layout, compensation);
        pass.run(&samples.to_vec(), |v, _, _| {
            want += weights.residual(v).powi(2);
            rows += 1;
        })
        .unwrap();
        let mut pass = RowPass::<M, P>::new(work, &layout, compensation);
        let mut acc = GlsAccumulator::<M, P>::new(work.noise, false).with_rss_against(&x);
        accumulate_rows(&mut pass, samples.iter().map(|s| Ok(*s)), &mut acc).unwrap();
        let eq = acc.equations();
        assert_eq!(eq.rows, rows, "M = {M}");
        let got = eq.rss_against.expect("the squares were asked for");
        assert!(
            want > 0.0 && (got / want - 1.0).abs() < 1e-9,
            "M = {M}: squares {got} summed by the feed, {want} row by row"
        );
    }
    let mut sc = crate::simulate::Scenario::default();
    sc.sampling.duration_s = 12.0;
    let mut samples = simulated(&sc);
    samples[5003].counts = super::PULSES_UNKNOWN;
    let work = test_work(
        &sc,
        IncrementNoise {
            arw_var_rad2_per_s: 1e-13,
            diff_var_rad2: 1e-11,
        },
        None,
    );
    let eq12 = EncoderError::paper_eq12();
    for compensation in [None, Some(&eq12)] {
        check::<5, 8>(&work, &samples, compensation);
        check::<21, 24>(&work, &samples, compensation);
    }
}

/// The samples of a simulated run.
pub(super) fn simulated(sc: &crate::simulate::Scenario) -> Vec<Sample> {
    crate::simulate::Simulator::new(sc)
        .map(|s| s.sample())
        .collect()
}

/// Samples streamed as from disk: no slice to read, so every pass goes sample by sample.
pub(super) struct Streamed(pub(super) Vec<Sample>);

impl SampleSource for Streamed {
    type Iter<'a> = crate::session::SliceIter<'a>;
    fn pass(&self) -> Result<Self::Iter<'_>, crate::input::InputError> {
        self.0.pass()
    }
}

/// A pass's working state for a simulated run, with the noise and window given.
pub(super) fn test_work(
    sc: &crate::simulate::Scenario,
    noise: IncrementNoise,
    angle_limit_deg: Option<f64>,
) -> Work {
    Work {
        setup: Setup::from_meta(&sc.session_meta()),
        noise,
        noise_source: NoiseSource::Stated,
        noise_sigma_factor: 1.0,
        walk_relative_sigma: None,
        span: Span::default(),
        angle_limit_deg,
        span_known: true,
        window_rows: None,
    }
}

/// A pass split into chunks (in vector lanes where it can) gives the one-pass equations
/// to rounding and the same span: with and without drift, mount offset, either direction,
/// over steps the lanes do not take, with a trimmed window, and without random walk (two
/// chunks, no lanes).
#[test]
fn split_pass_matches_one_pass() {
    struct Case {
        name: &'static str,
        drift: bool,
        psi_deg: f64,
        ccw: bool,
        /// Random walk σ² (rad²/s).
        arw: f64,
        glitches: bool,
        limit_deg: Option<f64>,
        /// Sampling period (s), run length (s), rate (°/s).
        period_s: f64,
        duration_s: f64,
        rate_dps: f64,
        /// The rows compensated by the paper's eq. 12 encoder error.
        calibrated: bool,
    }
    let base = Case {
        name: "plain",
        drift: true,
        psi_deg: 0.0,
        ccw: false,
        arw: 2.0e-12,
        glitches: false,
        limit_deg: None,
        period_s: 0.001,
        duration_s: 90.0,
        rate_dps: 10.0,
        calibrated: false,
    };
    let cases = [
        Case { ..base },
        Case {
            name: "no drift, offset, ccw",
            drift: false,
            psi_deg: 7.5,
            ccw: true,
            ..base
        },
        Case {
            name: "glitches",
            glitches: true,
            ..base
        },
        Case {
            name: "window",
            limit_deg: Some(600.0),
            ..base
        },
        Case {
            name: "no random walk",
            arw: 0.0,
            ..base
        },
        // σ²T/q ≈ 0.02 over a chunk of 11 s: just above the floor for lanes.
        Case {
            name: "little random walk",
            arw: 8.0e-16,
            ..base
        },
        // A calibration applied: the lanes compensate as the row builder does.
        Case {
            name: "calibrated",
            calibrated: true,
            ..base
        },
        Case {
            name: "calibrated, glitches, offset, ccw",
            calibrated: true,
            glitches: true,
            psi_deg: -20.0,
            ccw: true,
            ..base
        },
        // 30 °/s at 100 Hz: every step too large for the lanes; the block loops take over.
        Case {
            name: "steps too large",
            period_s: 0.01,
            duration_s: 600.0,
            rate_dps: 30.0,
            ..base
        },
    ];
    for case in cases {
        let mut sc = crate::simulate::Scenario::default();
        sc.sampling.duration_s = case.duration_s;
        sc.sampling.period_s = case.period_s;
        sc.turntable.rate_dps = case.rate_dps;
        sc.rlg.axis_azimuth_offset_deg = case.psi_deg;
        if case.ccw {
            sc.turntable.direction = crate::simulate::Direction::Ccw;
        }
        let mut samples = simulated(&sc);
        if case.glitches {
            // A jump the lanes leave to the row-by-row builder, and an outsize count.
            let sign = if case.ccw { -1.0 } else { 1.0 };
            for s in &mut samples[30_001..] {
                s.angle_deg += 0.5 * sign;
            }
            samples[61_234].counts += 1 << 26;
        }
        let noise = IncrementNoise {
            arw_var_rad2_per_s: case.arw,
            diff_var_rad2: 4.3e-13,
        };
        let work = test_work(&sc, noise, case.limit_deg);
        let layout = Layout {
            harmonics: 0,
            bias: true,
            drift: case.drift,
        };
        let calibration = case.calibrated.then(EncoderError::paper_eq12);
        compare_split(
            case.name,
            &samples,
            &work,
            &layout,
            calibration.as_ref(),
            !case.glitches,
            (case.period_s == 0.001).then_some(case.arw > 0.0),
        );
    }
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(10))]

    /// The same for random runs: rate, direction, mount offset, drift column, noise level
    /// given to the solver, jumps, outsize counts and a gap in time anywhere, a window or
    /// none.
    #[test]
    fn split_pass_matches_one_pass_for_random_runs(
        samples_n in 57_000usize..66_000,
        rate_dps in 3.0f64..30.0,
        ccw: bool,
        psi_deg in -180.0f64..180.0,
        drift: bool,
        log_arw in -16.0f64..-10.0,
        jumps in proptest::collection::vec((0.0f64..1.0, 0.05f64..2.0), 0..3),
        outsize in proptest::collection::vec(0.0f64..1.0, 0..2),
        gap in proptest::option::of((0.0f64..1.0, 0.01f64..100.0)),
        window_fraction in proptest::option::of(0.93f64..1.0),
    ) {
        let mut sc = crate::simulate::Scenario::default();
        sc.sampling.duration_s = (samples_n - 1) as f64 * sc.sampling.period_s;
        sc.turntable.rate_dps = rate_dps;
        sc.rlg.axis_azimuth_offset_deg = psi_deg;
        sc.rlg.angle_random_walk_deg_per_sqrt_h = 0.003;
        if ccw {
            sc.turntable.direction = crate::simulate::Direction::Ccw;
        }
        let mut samples = simulated(&sc);
        let n = samples.len();
        let sign = if ccw { -1.0 } else { 1.0 };
        for &(at, deg) in &jumps {
            for s in &mut samples[1 + (at * (n - 2) as f64) as usize..] {
                s.angle_deg += sign * deg;
            }
        }
        for &at in &outsize {
            samples[1 + (at * (n - 2) as f64) as usize].counts += 1 << 25;
        }
        if let Some((at, gap_s)) = gap {
            for s in &mut samples[1 + (at * (n - 2) as f64) as usize..] {
                s.t_s += gap_s;
            }
        }
        let span_deg = (samples[n - 1].angle_deg - samples[0].angle_deg).abs();
        let noise = IncrementNoise {
            arw_var_rad2_per_s: 10f64.powf(log_arw),
            diff_var_rad2: 4.3e-13,
        };
        let work = test_work(&sc, noise, window_fraction.map(|f| f * span_deg));
        let layout = Layout { harmonics: 0, bias: true, drift };
        // Lanes where a chunk of an eighth has walk enough (a window makes it shorter:
        // no claim then).
        let chunk_s = (samples[n - 1].t_s - samples[0].t_s) / 8.0;
        let enough = noise.arw_var_rad2_per_s * chunk_s
            >= whitening::MIDDLE_CHUNK_MIN_WALK * noise.diff_var_rad2;
        let expect = (window_fraction.is_none() && gap.is_none() && enough).then_some(true);
        let clean = jumps.is_empty() && outsize.is_empty();
        compare_split("random run", &samples, &work, &layout, None, clean, expect);
    }
}

/// Check that the split pass of `samples` gives the one-pass equations, solution, span
/// and (for `clean` data) residual RMS; `expect_lanes`: whether the lanes must have taken
/// it. Data with outliers (jumps, outsize counts) are not `clean`: the outliers pull the
/// solution off, and rounding grows with it.
fn compare_split(
    name: &str,
    samples: &[Sample],
    work: &Work,
    layout: &Layout,
    compensation: Option<&EncoderError>,
    clean: bool,
    expect_lanes: Option<bool>,
) {
    // Outliers pull the solution far off, and rounding scales with it.
    let (tol, rel) = if clean { (1e-6, 0.0) } else { (1e-4, 1e-8) };
    fn both<const M: usize, const P: usize>(
        samples: &[Sample],
        work: &Work,
        layout: &Layout,
        compensation: Option<&EncoderError>,
        noise: IncrementNoise,
    ) -> (NormalEquations, Span, Split) {
        let mut pass = RowPass::<M, P>::new(work, layout, compensation);
        let mut acc = GlsAccumulator::<M, P>::new(noise, true);
        accumulate_rows(&mut pass, samples.iter().map(|s| Ok(*s)), &mut acc).unwrap();
        let setup = ChunkSetup {
            work,
            layout,
            compensation,
            noise,
            rms: RmsSums::Equations,
        };
        let split = accumulate_split::<M, P>(samples, &setup)
            .expect("long enough to split")
            .unwrap();
        (acc.equations(), pass.span, split)
    }
    let (one, span, split) = if layout.drift {
        both::<5, 8>(samples, work, layout, compensation, work.noise)
    } else {
        both::<4, 4>(samples, work, layout, compensation, work.noise)
    };
    let rows = one.rows;
    assert_eq!(split.equations.rows, rows, "{name}");
    assert_eq!(
        (span.n, span.counts, span.t_first, span.t_last),
        (
            split.span.n,
            split.span.counts,
            split.span.t_first,
            split.span.t_last
        ),
        "{name}"
    );
    assert_eq!(span.angle_last_deg, split.span.angle_last_deg, "{name}");
    // The lanes took (nearly) every row where they could.
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        if let Some(true) = expect_lanes {
            assert!(split.chunks >= 4, "{name}: {} chunks", split.chunks);
            assert!(
                4 * split.lane_steps + 64 >= rows,
                "{name}: {} lane steps for {rows} rows",
                split.lane_steps
            );
        } else if let Some(false) = expect_lanes {
            assert!(split.chunks <= 2, "{name}: {} chunks", split.chunks);
        }
    }
    let p = one.n.nrows();
    for i in 0..p {
        for j in 0..p {
            let scale = (one.n[(i, i)] * one.n[(j, j)]).sqrt();
            let d = (one.n[(i, j)] - split.equations.n[(i, j)]).abs();
            assert!(
                d <= 1e-9 * scale,
                "{name}: N[{i},{j}] {} vs {}",
                one.n[(i, j)],
                split.equations.n[(i, j)]
            );
        }
    }
    let (x1, cov) = solve_normal(&one.n, &one.b).unwrap();
    let (x2, _) = solve_normal(&split.equations.n, &split.equations.b).unwrap();
    for i in 0..p {
        let sigma = cov[(i, i)].sqrt();
        assert!(
            (x1[i] - x2[i]).abs() <= tol * sigma + rel * x1[i].abs(),
            "{name}: x[{i}] {} vs {} (σ {sigma})",
            x1[i],
            x2[i]
        );
    }
    // The residual sums are over every row in both.
    let (r1, r2) = (one.unweighted_rss(&x1), split.equations.unweighted_rss(&x2));
    assert!((r1 / r2 - 1.0).abs() < 1e-6, "{name}: RSS {r1} vs {r2}");
}

/// The residual RSS is the sum over every row, exactly, through the split pass: near a
/// pulse resonance (72.0 and 38.5 pulses a sample: the quantization residual is a few rare
/// one-pulse jumps, or alternates) and across a gap in time (one row of a minute). A
/// subsample of rows gets these wrong (by 7 % at 72.0 pulses a sample with every 8th row).
#[test]
fn residual_rss_is_the_sum_over_every_row() {
    for (rate_dps, gap_s) in [(18.64, 0.0), (9.967, 0.0), (10.0, 60.0)] {
        let mut sc = crate::simulate::Scenario::default();
        sc.sampling.duration_s = 90.0;
        sc.turntable.rate_dps = rate_dps;
        let mut samples = simulated(&sc);
        for s in &mut samples[20_003..] {
            s.t_s += gap_s;
        }
        let noise = IncrementNoise {
            arw_var_rad2_per_s: 2e-12,
            diff_var_rad2: 4.3e-13,
        };
        let work = test_work(&sc, noise, None);
        let layout = Layout::with_bias_for_row_len(4);
        let setup = ChunkSetup {
            work: &work,
            layout: &layout,
            compensation: None,
            noise,
            rms: RmsSums::Equations,
        };
        let split = accumulate_split::<4, 4>(&samples, &setup).unwrap().unwrap();
        let eq = split.equations;
        let (x, _) = solve_normal(&eq.n, &eq.b).unwrap();
        let mut direct = 0.0;
        let mut pass = RowPass::<4, 4>::new(&work, &layout, None);
        pass.run(&samples, |v, _, _| {
            let r = v[3] - v[0] * x[0] - v[1] * x[1] - v[2] * x[2];
            direct += r * r;
        })
        .unwrap();
        let rss = eq.unweighted_rss(&x);
        assert!(
            (rss / direct - 1.0).abs() < 1e-6,
            "{rate_dps} °/s, gap {gap_s} s: RSS {rss} from the sums, {direct} row by row"
        );
    }
}

/// The live estimate, fed the whole run, is the final solve (same noise, same model).
#[test]
fn live_estimate_converges_to_the_solve() {
    let mut sc = crate::simulate::Scenario::default();
    sc.sampling.duration_s = 72.0;
    sc.rlg.angle_random_walk_deg_per_sqrt_h = 0.003;
    sc.rlg.declare_arw_in_session = true;
    let samples = simulated(&sc);
    let mut live = LiveEstimate::new(&sc.session_meta(), None);
    assert!(live.estimate().is_none());
    for s in &samples {
        live.push(s);
    }
    let (az, sigma) = live.estimate().unwrap();
    let input = SessionInput {
        name: "x".into(),
        meta: sc.session_meta(),
        source: samples,
    };
    let sol = solve(&[input], &SolveOptions::default()).unwrap();
    assert!(
        (az - sol.azimuth_deg).abs() < 1e-9,
        "{az} vs {}",
        sol.azimuth_deg
    );
    assert!((sigma / sol.azimuth_sigma_arcsec - 1.0).abs() < 1e-6);
}

/// A session's `[characterization]` wins over its own ARW statement: the same fit as stated,
/// the source "characterized", and the σ widened by the characterization's own uncertainty
/// (σ_N/N = 0.1: ν = 50, ×√(1 + 2/48)).
#[test]
fn a_characterized_arw_is_used_and_its_uncertainty_widens_the_sigma() {
    let mut sc = crate::simulate::Scenario::default();
    sc.sampling.duration_s = 72.0;
    sc.rlg.angle_random_walk_deg_per_sqrt_h = 0.0003;
    sc.rlg.declare_arw_in_session = true;
    let samples = simulated(&sc);
    let stated = SessionInput {
        name: "stated".into(),
        meta: sc.session_meta(),
        source: samples.clone(),
    };
    let mut meta = sc.session_meta();
    meta.rlg.angle_random_walk_deg_per_sqrt_h = Some(0.1); // a datasheet's, overruled
    meta.characterization = Some(crate::session::CharacterizationMeta {
        arw_deg_per_sqrt_h: 0.0003,
        arw_sigma_deg_per_sqrt_h: Some(0.00003),
        dut_serial: "SN-1".into(),
        characterized_utc: None,
        file: "dut.toml".into(),
    });
    let characterized = SessionInput {
        name: "characterized".into(),
        meta,
        source: samples,
    };
    let a = solve(&[stated], &SolveOptions::default()).unwrap();
    let b = solve(&[characterized], &SolveOptions::default()).unwrap();
    assert_eq!(a.sessions[0].noise.source, NoiseSource::Stated);
    assert_eq!(b.sessions[0].noise.source, NoiseSource::Characterized);
    assert_eq!(a.azimuth_deg.to_bits(), b.azimuth_deg.to_bits());
    let factor = (1.0f64 + 2.0 / 48.0).sqrt();
    let ratio = b.azimuth_sigma_arcsec / a.azimuth_sigma_arcsec;
    assert!(
        (ratio - factor).abs() < 1e-9,
        "σ ratio {ratio}, expected {factor}"
    );
    let s = b.sessions[0].noise.arw_sigma_deg_per_sqrt_h.unwrap();
    assert!((s - 0.00003).abs() < 1e-12, "{s}");
}

/// A joint solve that estimates the noise reports each session's residual RMS from the final
/// pass's residuals against the noise fit's parameters (a dot product a row; that pass then
/// sums no unweighted Gram matrix): the RMS that the final fit's own unweighted sums give. The
/// reference solves the same sessions with those noise levels stated, so its final pass sums
/// them. Streamed (no slice: the row-by-row kernels, not the split pass), the same RMS.
#[test]
fn noise_fit_rms_is_the_final_fits() {
    let mut sessions = Vec::new();
    for (direction, seed) in [
        (crate::simulate::Direction::Cw, 11),
        (crate::simulate::Direction::Ccw, 12),
    ] {
        let mut sc = crate::simulate::Scenario::default();
        sc.sampling.duration_s = 300.0;
        sc.sampling.seed = seed;
        sc.turntable.direction = direction;
        sc.rlg.angle_random_walk_deg_per_sqrt_h = 0.0035;
        sc.rlg.declare_arw_in_session = false;
        sc.encoder.error = EncoderError {
            a0_arcsec: 0.0,
            harmonics: vec![Harmonic {
                k: 1,
                sin_arcsec: 1.0,
                cos_arcsec: -0.5,
            }],
        };
        sessions.push((sc.session_meta(), simulated(&sc)));
    }
    let inputs = |stated: Option<&[f64]>| -> Vec<SessionInput<Vec<Sample>>> {
        sessions
            .iter()
            .enumerate()
            .map(|(i, (meta, samples))| {
                let mut meta = meta.clone();
                meta.rlg.angle_random_walk_deg_per_sqrt_h = stated.map(|arw| arw[i]);
                SessionInput {
                    name: format!("s{i}"),
                    meta,
                    source: samples.clone(),
                }
            })
            .collect()
    };
    let estimated = solve(&inputs(None), &SolveOptions::default()).unwrap();
    let arw: Vec<f64> = estimated
        .sessions
        .iter()
        .map(|s| {
            assert_eq!(s.noise.source, NoiseSource::Estimated);
            s.noise.arw_deg_per_sqrt_h
        })
        .collect();
    let stated = solve(&inputs(Some(&arw)), &SolveOptions::default()).unwrap();
    let streamed: Vec<SessionInput<Streamed>> = inputs(None)
        .into_iter()
        .map(|i| SessionInput {
            name: i.name,
            meta: i.meta,
            source: Streamed(i.source),
        })
        .collect();
    let streamed = solve(&streamed, &SolveOptions::default()).unwrap();
    for (e, s) in estimated.sessions.iter().zip(&streamed.sessions) {
        let (a, b) = (e.residual_rms_arcsec, s.residual_rms_arcsec);
        assert!(
            (a / b - 1.0).abs() < 1e-9,
            "{}: RMS {a}, streamed {b}",
            e.name
        );
    }
    for (e, s) in estimated.sessions.iter().zip(&stated.sessions) {
        assert_eq!(s.noise.source, NoiseSource::Stated);
        let (a, b) = (e.residual_rms_arcsec, s.residual_rms_arcsec);
        eprintln!("{}: RMS {a} against {b} ({:.1e})", e.name, a / b - 1.0);
        assert!(
            a > 0.1 && (a / b - 1.0).abs() < 1e-6,
            "{}: RMS {a} against {b}",
            e.name
        );
    }
}

/// A session streamed as from disk (no slice in memory), counting its passes.
struct CountedPasses {
    samples: Vec<Sample>,
    passes: std::sync::atomic::AtomicUsize,
}

impl SampleSource for CountedPasses {
    type Iter<'a> = crate::session::SliceIter<'a>;
    fn pass(&self) -> Result<Self::Iter<'_>, crate::input::InputError> {
        self.passes
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        self.samples.pass()
    }
}

/// How often a streamed solve reads each session (what docs/physics.md states): once with
/// the ARW stated; four times when it is estimated (the span, the decimated noise fit, its
/// residuals, the final fit), alone or in a joint CW + CCW solve.
#[test]
fn a_streamed_solve_reads_each_session_so_often() {
    let session = |direction, stated: bool| {
        let mut sc = crate::simulate::Scenario::default();
        sc.sampling.duration_s = 120.0;
        sc.turntable.direction = direction;
        sc.rlg.angle_random_walk_deg_per_sqrt_h = 0.003;
        sc.rlg.declare_arw_in_session = stated;
        SessionInput {
            name: format!("{direction:?}"),
            meta: sc.session_meta(),
            source: CountedPasses {
                samples: simulated(&sc),
                passes: std::sync::atomic::AtomicUsize::new(0),
            },
        }
    };
    use crate::simulate::Direction::{Ccw, Cw};
    let opts = SolveOptions::default();
    let passes = |inputs: &[SessionInput<CountedPasses>]| -> Vec<usize> {
        solve(inputs, &opts).unwrap();
        inputs
            .iter()
            .map(|i| i.source.passes.load(std::sync::atomic::Ordering::Relaxed))
            .collect()
    };
    assert_eq!(passes(&[session(Cw, true)]), [1]);
    assert_eq!(passes(&[session(Cw, false)]), [4]);
    assert_eq!(passes(&[session(Cw, false), session(Ccw, false)]), [4, 4]);
}

/// A window found once is the one a pass would scan for, and a slice or limit it was not
/// found for is scanned afresh (the found one would cut a shorter slice out of bounds, and
/// give another slice of the same length the first one's window).
#[test]
fn a_found_window_is_the_scanned_one() {
    let mut sc = crate::simulate::Scenario::default();
    sc.sampling.duration_s = 100.0;
    let samples = simulated(&sc);
    let noise = IncrementNoise {
        arw_var_rad2_per_s: 0.0,
        diff_var_rad2: 1e-12,
    };
    let mut work = test_work(&sc, noise, Some(360.0 * 2.5));
    work.window_rows = Some(work.find_window(&samples));
    let scanned = super::span::window(&samples, 360.0 * 2.5).len();
    assert!(scanned < samples.len());
    assert_eq!(work.window_of(&samples).len(), scanned);
    let shorter = &samples[..scanned / 2];
    assert_eq!(work.window_of(shorter).len(), shorter.len());
    // A copy is another slice of the same length: scanned afresh too (its window is the same).
    let copy = samples.clone();
    assert_eq!(work.window_of(&copy).len(), scanned);
    let mut moved = samples.clone();
    moved[scanned / 2].angle_deg += 1e4;
    assert_eq!(work.window_of(&moved).len(), scanned / 2);
    work.angle_limit_deg = Some(360.0);
    let one_turn = super::span::window(&samples, 360.0).len();
    assert!(one_turn < scanned);
    assert_eq!(work.window_of(&samples).len(), one_turn);
}

/// A session too short for its noise to be estimated (fewer residual rows than the spectrum
/// needs) is solved with no random walk assumed, and says so in its noise source and a
/// warning: alone, and in a joint CW + CCW solve (where the estimate is taken beside the
/// final pass, on each session's core).
#[test]
fn a_session_too_short_to_estimate_its_noise_assumes_none_and_says_so() {
    use crate::simulate::Direction::{Ccw, Cw};
    let session = |direction, seed| {
        let mut sc = crate::simulate::Scenario::default();
        // 81 samples, 1 s apart, over 2.2 revolutions: fewer rows than an estimate needs.
        sc.sampling.period_s = 1.0;
        sc.sampling.duration_s = 80.0;
        sc.sampling.seed = seed;
        sc.turntable.direction = direction;
        sc.rlg.angle_random_walk_deg_per_sqrt_h = 0.003;
        sc.rlg.declare_arw_in_session = false;
        SessionInput {
            name: format!("{direction:?}"),
            meta: sc.session_meta(),
            source: simulated(&sc),
        }
    };
    for inputs in [vec![session(Cw, 1)], vec![session(Cw, 1), session(Ccw, 2)]] {
        let solution = solve(&inputs, &SolveOptions::default()).unwrap();
        assert!(solution.azimuth_deg.is_finite() && solution.azimuth_sigma_arcsec > 0.0);
        assert_eq!(solution.sessions.len(), inputs.len());
        // The joint solve took the joint path: it fitted the encoder's harmonics.
        assert_eq!(solution.encoder_harmonics.is_empty(), inputs.len() == 1);
        for (input, result) in inputs.iter().zip(&solution.sessions) {
            assert_eq!(
                result.noise.source,
                NoiseSource::AssumedNone,
                "{}",
                input.name
            );
            assert_eq!(result.noise.arw_deg_per_sqrt_h, 0.0, "{}", input.name);
            assert_eq!(
                result.noise.arw_sigma_deg_per_sqrt_h, None,
                "{}",
                input.name
            );
        }
        // One warning a session, in session order.
        let too_few: Vec<&String> = solution
            .warnings
            .iter()
            .filter(|w| w.contains("to estimate the random walk"))
            .collect();
        let wanted: Vec<String> = inputs
            .iter()
            .map(|i| {
                format!(
                    "{}: too few samples (81) to estimate the random walk",
                    i.name
                )
            })
            .collect();
        assert_eq!(too_few.len(), wanted.len(), "{:?}", solution.warnings);
        for (got, want) in too_few.iter().zip(&wanted) {
            assert!(got.starts_with(want.as_str()), "{got:?} is not {want:?}");
        }
    }
}
