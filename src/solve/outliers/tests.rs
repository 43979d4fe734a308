//! Tests of the outlier scan and its repair: false alarms over clean simulated sessions at the
//! paper's noise, injected faults found at their lines, the repaired solve against the clean
//! one, the repaired stream and the left-out increment in the GLS passes.

use super::*;
use crate::model::{Direction, EncoderError};
use crate::session::Sample;
use crate::simulate::{Scenario, Simulator};
use crate::solve::noise::prior_diff_var;
use crate::solve::passes::{accumulate_rows, RowPass, Work};
use crate::solve::rows::Layout;
use crate::solve::span::Span;
use crate::solve::tests::Streamed;
use crate::solve::whitening::{GlsAccumulator, IncrementNoise, NormalEquations};
use crate::solve::{solve, Method, NoiseSource, SolveOptions};
use rand::{Rng, SeedableRng};
use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};

/// The paper's ARW (°/√h), the shipped simulated bench's (docs/physics.md, Noise).
const PAPER_ARW: f64 = 0.0003;

/// The shipped bench at the paper's noise, the ARW stated in the session.
fn bench(seed: u64, duration_s: f64) -> Scenario {
    let mut sc = Scenario::default();
    sc.rlg.angle_random_walk_deg_per_sqrt_h = PAPER_ARW;
    sc.rlg.declare_arw_in_session = true;
    sc.sampling.duration_s = duration_s;
    sc.sampling.seed = seed;
    sc
}

fn samples(sc: &Scenario) -> Vec<Sample> {
    Simulator::new(sc).map(|s| s.sample()).collect()
}

fn input<S>(sc: &Scenario, source: S) -> SessionInput<S> {
    SessionInput {
        name: "s".into(),
        meta: sc.session_meta(),
        source,
    }
}

fn scan(sc: &Scenario, s: &[Sample]) -> OutlierScan {
    scan_outliers(&input(sc, s.to_vec())).unwrap()
}

/// (line, kind) of every refused finding.
fn found(scan: &OutlierScan) -> Vec<(usize, FindingKind)> {
    scan.findings.iter().map(|f| (f.line, f.kind)).collect()
}

/// Azimuth (deg) and σ (arcsec), GLS.
fn azimuth<S: SampleSource>(input: &SessionInput<S>) -> (f64, f64) {
    let sol = solve(std::slice::from_ref(input), &SolveOptions::default()).unwrap();
    (sol.azimuth_deg, sol.azimuth_sigma_arcsec)
}

fn arcsec_between(a_deg: f64, b_deg: f64) -> f64 {
    crate::model::wrap_deg_pm180(a_deg - b_deg) * 3600.0
}

/// A varied clean bench for seed `seed`: either direction, 5–20 °/s (two of them near a
/// whole and a half pulse per sample, where the residuals sit on a lattice), encoder noise,
/// the eq. 12 encoder error, bias, bias instability, rate ripple, 1 kHz or 100 Hz, the ARW
/// stated or not.
fn varied(seed: u64, duration_s: f64) -> Scenario {
    let mut sc = bench(seed, duration_s);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    sc.turntable.direction = if seed.is_multiple_of(2) {
        Direction::Cw
    } else {
        Direction::Ccw
    };
    sc.turntable.rate_dps = match seed % 20 {
        7 => 10.097, // 39.00 pulses per sample
        13 => 9.967, // 38.50
        _ => rng.random_range(5.0..20.0),
    };
    if seed.is_multiple_of(3) {
        sc.encoder.noise_arcsec = 0.3;
    }
    if seed.is_multiple_of(4) {
        sc.encoder.error = EncoderError::paper_eq12();
    }
    sc.rlg.bias_deg_per_h = rng.random_range(-1.0..1.0);
    if seed.is_multiple_of(6) {
        sc.rlg.bias_instability_deg_per_h = 0.01;
    }
    if seed.is_multiple_of(5) {
        sc.turntable.rate_ripple_dps = 0.05;
    }
    if seed % 10 == 9 {
        sc.sampling.period_s = 0.01;
    }
    sc.rlg.declare_arw_in_session = !seed.is_multiple_of(7);
    sc
}

/// 200 clean sessions of 100 s (20 M rows) at the paper's noise: no finding, no gap, and the
/// largest residual stays far below the threshold.
#[test]
fn clean_sessions_raise_no_false_alarm() {
    let mut worst: (f64, u64) = (0.0, 0);
    for seed in 0..200 {
        let sc = varied(seed, 100.0);
        let s = scan_outliers(&input(&sc, sc.clone())).unwrap();
        assert_eq!(s.findings_total, 0, "seed {seed}: {:?}", s.findings);
        assert_eq!(s.gaps_total, 0, "seed {seed}: {:?}", s.gaps);
        assert_eq!(s.jittery_blocks, 0, "seed {seed}");
        assert!(s.notes().is_empty(), "seed {seed}: {:?}", s.notes());
        if s.largest_residual_sigma > worst.0 {
            worst = (s.largest_residual_sigma, seed);
        }
    }
    // Near-Gaussian noise (encoder noise) reaches about 4.5σ over 10⁵ rows; 8σ is then
    // 10⁻¹⁵ per row.
    eprintln!("largest clean residual: {:.2}σ (seed {})", worst.0, worst.1);
    assert!(worst.0 < 0.75 * OUTLIER_THRESHOLD_SIGMA, "{worst:?}");
}

/// The faults of the issue, and the harmless gap, in one 120-s session: each found at its
/// line with its kind; the plain solve is far off; the repaired one is the clean one's to a
/// fraction of its σ.
#[test]
fn injected_faults_are_found_at_their_lines_and_repaired() {
    let sc = bench(11, 120.0);
    let clean = samples(&sc);
    let mut s = clean.clone();
    // Value faults first (indices do not move), then the rows taken out, last first.
    s[30_000].counts = 3; // cut from 39 (or 38) to 3
    s[50_000].counts *= 2; // doubled
    s[60_000].angle_deg += 0.01; // an angle glitch: 36″
    s[70_000].t_s += 0.0003; // a time glitch: 0.3 periods
    for x in &mut s[80_000..] {
        x.t_s += 0.0005; // the clock jumps by half a period
    }
    s.remove(100_000); // a row deleted: its pulses gone with it
    let lost = s.remove(90_000); // a frame lost: the counter is cumulative, the next row has its pulses
    s[90_000].counts += lost.counts;
    let sc_scan = scan(&sc, &s);
    // Line = index + 2; after the two removals, the row after the deleted one (index 100_001
    // before) is at index 99_999.
    assert_eq!(
        found(&sc_scan),
        vec![
            (30_002, FindingKind::CountOutlier),
            (50_002, FindingKind::CountOutlier),
            (60_002, FindingKind::SampleGlitch),
            (70_002, FindingKind::SampleGlitch),
            (80_002, FindingKind::TimeStep),
            (100_001, FindingKind::CountOutlier),
        ],
        "{:#?}",
        sc_scan.findings
    );
    assert_eq!(sc_scan.findings_total, 6);
    assert!(
        sc_scan.findings[5]
            .detail
            .contains("after a step of 2 periods"),
        "{}",
        sc_scan.findings[5]
    );
    assert_eq!(sc_scan.gaps_total, 1);
    assert_eq!(sc_scan.gaps[0].line, 90_002);
    assert!(sc_scan.refuses());
    let e = sc_scan.refusal().unwrap().to_string();
    assert!(e.contains("samples.csv:30002: key `counts`"), "{e}");
    assert!(e.contains("line 100001 count-outlier"), "{e}");

    let (az_clean, sigma) = azimuth(&input(&sc, clean));
    let bad = input(&sc, s);
    let (az_bad, _) = azimuth(&bad);
    let (az_fixed, sigma_fixed) = azimuth(&sc_scan.repair(bad).unwrap());
    let off = arcsec_between(az_bad, az_clean);
    let err = arcsec_between(az_fixed, az_clean);
    eprintln!("σ {sigma:.1}″: faulty {off:+.1}″, repaired {err:+.2}″ (σ {sigma_fixed:.1}″)");
    assert!(
        off.abs() > 3.0 * sigma,
        "the faults must matter: {off}″, σ {sigma}″"
    );
    assert!(err.abs() < 0.25 * sigma, "{err}″, σ {sigma}″");
    assert!(
        (sigma_fixed / sigma - 1.0).abs() < 0.05,
        "{sigma_fixed} vs {sigma}"
    );
}

/// Over seeds, one fault of each kind at a random row: found at exactly its line, and the
/// repaired azimuth within a fraction of σ of the clean session's.
#[test]
fn random_faults_are_found_and_repaired_over_seeds() {
    let mut worst = 0.0f64;
    for seed in 0..24u64 {
        let sc = bench(100 + seed, 60.0);
        let clean = samples(&sc);
        let (az_clean, sigma) = azimuth(&input(&sc, clean.clone()));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let at = rng.random_range(1..clean.len() - 1);
        let mut s = clean.clone();
        let (line, kind) = match seed % 4 {
            0 => {
                s[at].counts = 3;
                (at + 2, FindingKind::CountOutlier)
            }
            1 => {
                s[at].counts *= 2;
                (at + 2, FindingKind::CountOutlier)
            }
            2 => {
                s[at].angle_deg += 0.01;
                (at + 2, FindingKind::SampleGlitch)
            }
            _ => {
                s.remove(at);
                (at + 2, FindingKind::CountOutlier)
            }
        };
        let r = scan(&sc, &s);
        assert_eq!(found(&r), vec![(line, kind)], "seed {seed}, row {at}");
        let (az, _) = azimuth(&r.repair(input(&sc, s)).unwrap());
        let err = arcsec_between(az, az_clean) / sigma;
        worst = worst.max(err.abs());
        eprintln!("seed {seed} {kind} at {at}: repaired − clean = {err:+.4}σ");
    }
    assert!(worst < 0.25, "{worst}σ");
}

/// The repaired stream: a dropped sample's pulses go into the next; a left-out increment's
/// sample comes with its pulses unknown; samples with no increment left are dropped.
#[test]
fn repaired_stream_carries_drops_and_marks_left_out_increments() {
    let s: Vec<Sample> = (0..8)
        .map(|i| Sample {
            t_s: i as f64,
            angle_deg: i as f64,
            counts: if i == 0 { 0 } else { 10 + i },
        })
        .collect();
    let scan = OutlierScan {
        session: "s".into(),
        samples_file: "s/samples.csv".into(),
        rows: 8,
        findings: Vec::new(),
        findings_total: 4,
        gaps: Vec::new(),
        gaps_total: 0,
        sigma_pulses: 0.4,
        largest_residual_sigma: 0.0,
        blocks: 1,
        jittery_blocks: 0,
        max_jitter_s: 0.0,
        repairs: drop_isolated(
            vec![
                (1, Repair::Exclude),
                (3, Repair::Drop),
                (5, Repair::Exclude),
                (6, Repair::Exclude),
            ],
            8,
        ),
    };
    let r = scan.repair(input(&Scenario::default(), s)).unwrap();
    let out: Vec<(f64, i64)> = r
        .source
        .pass()
        .unwrap()
        .map(|x| {
            let x = x.unwrap();
            (x.t_s, x.counts)
        })
        .collect();
    assert_eq!(
        out,
        vec![
            // 0 dropped: its only increment is left out.
            (1.0, PULSES_UNKNOWN),
            (2.0, 12),
            (4.0, 13 + 14),
            // 5 dropped: between two left-out increments.
            (6.0, PULSES_UNKNOWN),
            (7.0, 17),
        ]
    );
    // Every pass is the same.
    assert_eq!(r.source.pass().unwrap().count(), 5);
}

/// The noise of a bench as the GLS uses it.
fn noise_of(sc: &Scenario) -> IncrementNoise {
    let meta = sc.session_meta();
    IncrementNoise {
        arw_var_rad2_per_s: crate::model::arw_rad_per_sqrt_s(PAPER_ARW).powi(2),
        diff_var_rad2: prior_diff_var(&meta, &crate::solve::preprocess::Setup::from_meta(&meta)),
    }
}

fn equations(sc: &Scenario, s: &[Sample], t_origin: Option<f64>) -> NormalEquations {
    let work = Work {
        setup: crate::solve::preprocess::Setup::from_meta(&sc.session_meta()),
        noise: noise_of(sc),
        noise_source: NoiseSource::Stated,
        noise_sigma_factor: 1.0,
        walk_relative_sigma: None,
        span: Span::default(),
        angle_limit_deg: None,
        span_known: true,
        window_rows: None,
    };
    let layout = Layout {
        harmonics: 0,
        bias: true,
        drift: true,
    };
    let mut pass = RowPass::<5, 8>::new(&work, &layout, None);
    if let Some(t) = t_origin {
        pass.rows.set_time_origin(t);
    }
    let mut acc = GlsAccumulator::<5, 8>::new(work.noise, true);
    accumulate_rows(&mut pass, s.iter().map(|x| Ok(*x)), &mut acc).unwrap();
    acc.equations()
}

/// A left-out increment makes two independent chains: the normal equations of the pass with
/// one sample's pulses unknown are those of the two parts accumulated apart (the second with
/// the first's drift time origin), to rounding, wherever the break falls in the row blocks
/// and the vector steps' groups (4 or 8 samples).
#[test]
fn a_left_out_increment_splits_the_gls_into_two_exact_chains() {
    let sc = bench(5, 5.0);
    let clean = samples(&sc);
    for at in [1, 2, 127, 128, 129, 130, 131, 2_500, clean.len() - 2] {
        let mut s = clean.clone();
        s[at].counts = PULSES_UNKNOWN;
        let joined = equations(&sc, &s, None);
        let a = equations(&sc, &clean[..at], None);
        let b = equations(&sc, &clean[at..], Some(clean[0].t_s));
        assert_eq!(joined.rows, a.rows + b.rows, "break at {at}");
        let n = &a.n + &b.n;
        let rhs = &a.b + &b.b;
        let scale = n.amax();
        assert!(
            (&joined.n - &n).amax() < 1e-9 * scale,
            "break at {at}: {} vs {}",
            joined.n,
            n
        );
        assert!(
            (&joined.b - &rhs).amax() < 1e-9 * rhs.amax().max(1e-300),
            "break at {at}"
        );
        assert!((joined.uyy - a.uyy - b.uyy).abs() < 1e-9 * joined.uyy);
    }
}

/// Time stamps with receive jitter (uniform over 0.9 period): no sample clock to check the
/// steps against, so no time finding and a note; a cut count is still found at its line.
#[test]
fn jittered_time_stamps_turn_the_grid_test_off_but_not_the_pulse_test() {
    let sc = bench(3, 20.0);
    let mut s = samples(&sc);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    for x in &mut s {
        x.t_s += rng.random_range(0.0..0.0009);
    }
    let r = scan(&sc, &s);
    assert_eq!(r.findings_total, 0, "{:?}", r.findings);
    assert_eq!(r.jittery_blocks, r.blocks);
    assert!(r.notes()[0].contains("not checked against sampling.period_s"));
    s[7_000].counts = 3;
    assert_eq!(
        found(&scan(&sc, &s)),
        vec![(7_002, FindingKind::CountOutlier)]
    );
}

/// A step that is a whole number of periods with the pulses covering it is a gap, not a
/// fault, at any length; the paper method solves a repaired session too.
#[test]
fn long_gaps_are_gaps_and_the_paper_method_takes_a_repair() {
    let sc = bench(8, 30.0);
    let clean = samples(&sc);
    let mut s = clean.clone();
    // 2 s lost (a reconnect): the counter kept counting.
    let lost: i64 = s.drain(10_000..12_000).map(|x| x.counts).sum();
    s[10_000].counts += lost;
    let r = scan(&sc, &s);
    assert_eq!(r.findings_total, 0, "{:?}", r.findings);
    assert_eq!(r.gaps_total, 1);
    assert!(r.gaps[0].detail.contains("2001 periods"), "{}", r.gaps[0]);
    assert!(r.notes()[0].contains("1 gap(s)"), "{:?}", r.notes());

    // The paper's plain least squares leans on every increment (their quantization errors
    // cancel in sums only when none is missing), so a left-out one still costs it; far less
    // than the cut count.
    let paper = SolveOptions {
        method: Method::Paper,
        ..SolveOptions::default()
    };
    let mut s = clean.clone();
    s[20_000].counts = 3;
    let r = scan(&sc, &s);
    let clean_sol = solve(&[input(&sc, clean)], &paper).unwrap();
    let bad = input(&sc, s);
    let bad_sol = solve(std::slice::from_ref(&bad), &paper).unwrap();
    let fixed = solve(&[r.repair(bad).unwrap()], &paper).unwrap();
    let err = arcsec_between(fixed.azimuth_deg, clean_sol.azimuth_deg);
    let off = arcsec_between(bad_sol.azimuth_deg, clean_sol.azimuth_deg);
    eprintln!("paper method: faulty {off:+.1}″, repaired {err:+.1}″");
    assert!(err.abs() < off.abs() / 20.0, "{err}″ vs {off}″");
    assert_eq!(
        fixed.sessions[0].samples_used,
        clean_sol.sessions[0].samples_used
    );
}

/// A source that counts its passes (and is streamed, as from disk).
struct Counted {
    samples: Vec<Sample>,
    passes: AtomicUsize,
}

impl SampleSource for Counted {
    type Iter<'a> = crate::session::SliceIter<'a>;
    fn pass(&self) -> Result<Self::Iter<'_>, InputError> {
        self.passes.fetch_add(1, Relaxed);
        self.samples.pass()
    }
}

fn counted(sc: &Scenario, samples: Vec<Sample>) -> SessionInput<Counted> {
    input(
        sc,
        Counted {
            samples,
            passes: AtomicUsize::new(0),
        },
    )
}

/// `solve_checked` scans in the solve's first pass: a clean session is read no more often
/// than by the plain solve, and gets the scan a pass of its own gives; with an outlier the
/// first solution is dropped: refused, or solved again repaired.
#[test]
fn the_checked_solve_scans_in_its_first_pass() {
    let sc = bench(9, 30.0);
    let clean = samples(&sc);
    let plain = counted(&sc, clean.clone());
    let want = solve(std::slice::from_ref(&plain), &SolveOptions::default()).unwrap();
    let passes = plain.source.passes.load(Relaxed);
    let alone = scan_outliers(&plain).unwrap();
    let Checked::Solved {
        solution,
        scans,
        inputs,
    } = solve_checked(
        vec![counted(&sc, clean.clone())],
        &SolveOptions::default(),
        false,
    )
    .unwrap()
    else {
        panic!("a clean session is solved");
    };
    assert_eq!(inputs[0].source.inner.passes.load(Relaxed), passes);
    assert_eq!(solution.azimuth_deg, want.azimuth_deg);
    assert_eq!(scans[0].findings_total, 0);
    assert_eq!(scans[0].rows, alone.rows);
    assert_eq!(scans[0].sigma_pulses, alone.sigma_pulses);
    assert_eq!(
        scans[0].largest_residual_sigma,
        alone.largest_residual_sigma
    );

    let mut bad = clean;
    bad[12_345].counts = 3;
    match solve_checked(
        vec![counted(&sc, bad.clone())],
        &SolveOptions::default(),
        false,
    )
    .unwrap()
    {
        Checked::Refused { scans, refusal } => {
            assert_eq!(found(&scans[0]), vec![(12_347, FindingKind::CountOutlier)]);
            assert!(
                refusal.to_string().contains("samples.csv:12347"),
                "{refusal}"
            );
        }
        Checked::Solved { .. } => panic!("refused without repair"),
    }
    let Checked::Solved {
        solution, inputs, ..
    } = solve_checked(
        vec![counted(&sc, bad.clone())],
        &SolveOptions::default(),
        true,
    )
    .unwrap()
    else {
        panic!("repaired when asked");
    };
    assert_eq!(inputs[0].source.inner.passes.load(Relaxed), 2 * passes);
    let repaired = scan(&sc, &bad).repair(input(&sc, bad)).unwrap();
    assert_eq!(solution.azimuth_deg, azimuth(&repaired).0);
}

/// The scan of samples in memory (two halves on two threads) is the one-pass scan, field for
/// field: findings, gaps and flags near the cut, past the caps (more flags than are kept, more
/// gaps than are listed), and a last block too short for a scale of its own.
#[test]
fn a_split_scan_is_the_one_pass_scan() {
    let sc = bench(21, 90.0);
    let clean = samples(&sc);
    let rows = clean.len() - 1;
    let cut = (rows / BLOCK_ROWS / 2) * BLOCK_ROWS;
    let mut few = clean.clone();
    for at in [cut - 1, cut, cut + 1, cut + 2, 500, rows - 3] {
        few[at].counts = 3;
    }
    few[cut + 700].angle_deg += 0.01;
    // Many faults: count outliers on both sides of the cut beyond the flags kept, and gaps
    // beyond those listed.
    let mut many = clean.clone();
    for i in (100..rows - 100).step_by(3) {
        many[i].counts *= 2;
    }
    let mut gapped: Vec<Sample> = clean.clone();
    let mut i = 10;
    while i + 2 < gapped.len() {
        let lost = gapped.remove(i);
        gapped[i].counts += lost.counts;
        i += 40;
    }
    // Rows in the last block: 30 (< MIN_BLOCK_ROWS).
    let short_tail = clean[..(rows / BLOCK_ROWS) * BLOCK_ROWS + 31].to_vec();
    for (what, s) in [
        ("clean", clean),
        ("few", few),
        ("many", many),
        ("gapped", gapped),
        ("short tail", short_tail),
    ] {
        assert!(s.len() >= SPLIT_MIN_SAMPLES, "{what}: too short to split");
        let split = scan_outliers(&input(&sc, s.clone())).unwrap();
        let one = scan_outliers(&input(&sc, Streamed(s))).unwrap();
        assert_eq!(format!("{split:?}"), format!("{one:?}"), "{what}");
        match what {
            "few" => assert_eq!(one.findings_total, 7, "{what}"),
            "many" => assert!(one.findings_total > FLAGS_KEPT, "{what}"),
            "gapped" => assert!(one.gaps_total > MAX_LISTED, "{what}"),
            _ => {}
        }
    }
}

proptest::proptest! {
    /// The scan's roundings (by integer conversion, and by `trunc` for the AVX2 loops) are
    /// `f64::round`, bit for bit: halves, near-halves, negatives, large and non-finite values.
    #[test]
    fn round_half_away_is_round(
        whole in -1e6f64..1e6,
        frac in proptest::sample::select(vec![0.0, 0.5, -0.5, 0.499_999_999_999_999_9, 0.500_000_000_000_000_1, 0.25, 0.75]),
        any in proptest::num::f64::ANY,
    ) {
        for x in [whole.trunc() + frac, whole, any, -0.0, 4.5e15, -4.5e15 - 0.5, 1e300] {
            proptest::prop_assert_eq!(super::block::round_half_away(x).to_bits(), x.round().to_bits(), "{}", x);
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                use std::arch::x86_64::*;
                let mut got = [0.0f64; 4];
                // SAFETY: the CPU has AVX2 and FMA.
                unsafe { _mm256_storeu_pd(got.as_mut_ptr(), super::block::round_half_away4(_mm256_set1_pd(x))) };
                proptest::prop_assert_eq!(got[0].to_bits(), x.round().to_bits(), "{} (4 lanes)", x);
            }
        }
    }
}

proptest::proptest! {
    /// The scan's median is the element `select_nth_unstable_by(len/2, total_cmp)` picks, bit
    /// for bit: any values (both zeros, infinities, NaNs of either sign), ties, any length.
    #[test]
    fn median_is_total_cmp_selection(
        mut v in proptest::collection::vec(
            proptest::prop_oneof![
                proptest::num::f64::ANY,
                proptest::sample::select(vec![0.0, -0.0, 1.5, -1.5, f64::INFINITY, -f64::NAN]),
            ],
            1..1100,
        ),
    ) {
        let mut by_cmp = v.clone();
        let k = by_cmp.len() / 2;
        let want = *by_cmp.select_nth_unstable_by(k, f64::total_cmp).1;
        let got = super::block::Held::median(&mut v);
        proptest::prop_assert_eq!(got.to_bits(), want.to_bits(), "{} vs {}", got, want);
    }
}
