//! The AVX2 and AVX-512 builds of the lane kernel agree to the bit.

use super::*;
use crate::solve::preprocess::Setup;
use crate::solve::rows::Layout;
use crate::solve::whitening::IncrementNoise;

/// The AVX2 and AVX-512 builds of the kernel are the same arithmetic: the same sums to
/// the bit, with and without the coupling columns, and the steps they take stop at the
/// same non-plain sample.
#[test]
fn both_builds_agree_to_the_bit() {
    use std::arch::is_x86_feature_detected as has;
    if !(has!("avx2") && has!("fma") && has!("avx512f") && has!("avx512vl")) {
        eprintln!("no AVX-512 here: nothing to compare");
        return;
    }
    let mut sc = crate::simulate::Scenario::default();
    sc.sampling.duration_s = 8.0;
    sc.rlg.axis_azimuth_offset_deg = 3.0;
    let mut samples: Vec<crate::session::Sample> = crate::simulate::Simulator::new(&sc)
        .map(|s| s.sample())
        .collect();
    // A jump in lane 2's chunk: the kernel stops before it.
    let chunk = samples.len() / 4;
    let jump_at = 2 * chunk + 1500;
    for s in &mut samples[jump_at..] {
        s.angle_deg += 0.5;
    }
    let layout = Layout::with_bias_for_row_len(5);
    let builder = RowBuilder::new(Setup::from_meta(&sc.session_meta()), layout, None);
    // Random walk enough for the coupling columns to die away (below 1e-150) within
    // some 700 steps, well before the jump.
    let noise = IncrementNoise {
        arw_var_rad2_per_s: 1e-10,
        diff_var_rad2: 4.3e-13,
    };
    // Each lane primed with its chunk's first sample and first row.
    let mut states = [builder.state; 4];
    let mut accs: [GlsAccumulator<5, 8>; 4] = std::array::from_fn(|l| {
        if l == 0 {
            GlsAccumulator::new(noise, true)
        } else {
            GlsAccumulator::new_chunk_after(noise, true)
        }
    });
    for l in 0..4 {
        let mut row = [0.0; 8];
        for s in &samples[l * chunk..l * chunk + 2] {
            if let Some(dt) = builder.push_with::<5, 8>(&mut states[l], s, &mut row) {
                accs[l].push::<false>(&row, dt);
            }
        }
    }
    let steps = chunk - 2;
    let run = |avx512: bool| {
        let mut st = states;
        let mut ac = accs.clone();
        let lanes: [Lane<'_, 5, 8>; 4] = {
            let mut it = st.iter_mut().zip(ac.iter_mut()).enumerate();
            std::array::from_fn(|_| {
                let (l, (state, acc)) = it.next().unwrap();
                Lane {
                    state,
                    acc,
                    samples: &samples[l * chunk + 2..],
                }
            })
        };
        let mut lanes = lanes;
        // SAFETY: the features were checked above.
        let kernel = |lanes: &mut [Lane<'_, 5, 8>; 4], from: usize, coupled: bool| unsafe {
            let n = steps - from;
            match (avx512, coupled) {
                (true, true) => advance_avx512::<5, 8, true>(&builder, lanes, from, n),
                (true, false) => advance_avx512::<5, 8, false>(&builder, lanes, from, n),
                (false, true) => advance_avx2::<5, 8, true>(&builder, lanes, from, n),
                (false, false) => advance_avx2::<5, 8, false>(&builder, lanes, from, n),
            }
        };
        // With the coupling columns until they die away (lane 0 has none), then without.
        let first = kernel(&mut lanes, 0, true);
        let rest = kernel(&mut lanes, first.steps, false);
        let counts = std::array::from_fn(|l| first.counts[l] + rest.counts[l]);
        let done = Advanced {
            steps: first.steps + rest.steps,
            counts,
        };
        (done, first.steps, st, ac)
    };
    let (da, coupled_a, sa, aa) = run(false);
    let (db, coupled_b, sb, ab) = run(true);
    assert_eq!((da, coupled_a), (db, coupled_b));
    assert_eq!(da.steps, jump_at - (2 * chunk + 2));
    assert!(
        coupled_a < da.steps,
        "{coupled_a} of {} steps coupled",
        da.steps
    );
    for l in 0..4 {
        assert_eq!(sa[l].prev_half, sb[l].prev_half);
        assert_eq!(aa[l].wtw, ab[l].wtw);
        assert_eq!(aa[l].utu, ab[l].utu);
        assert_eq!(aa[l].cross_front, ab[l].cross_front);
        assert_eq!(aa[l].n, ab[l].n);
    }
    assert!(aa[1].wtw[0][0] > 0.0 && aa[1].cross_front[0] != 0.0);
}
