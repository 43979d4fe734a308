//! The row builder against direct sines and cosines.

use super::*;

fn setup() -> Setup {
    let meta = crate::simulate::Scenario::default().session_meta();
    Setup::from_meta(&meta)
}

/// The phasor recurrence gives the same rows as direct sines and cosines.
#[test]
fn rows_match_direct_evaluation() {
    let layout = Layout {
        harmonics: 3,
        bias: true,
        drift: true,
    };
    let st = setup();
    let mut rb = RowBuilder::new(st.clone(), layout, None);
    let mut out = [0.0; 12];
    let mut prev: Option<Sample> = None;
    for i in 0..20_000 {
        let t = i as f64 * 0.001;
        let s = Sample {
            t_s: t,
            angle_deg: 10.0 * t + 0.3 * (7.0 * t).sin() + 1234.5,
            counts: 77 + (i % 3),
        };
        let got = rb.push::<11, 12>(&s, &mut out);
        if let Some(p) = prev {
            let dt = got.unwrap();
            let (a0, a1) = (p.angle_deg.to_radians(), s.angle_deg.to_radians());
            let half = 0.5 * (a1 - a0);
            let w = dt * half.sin() / half;
            let eta = 0.5 * (a0 + a1) + st.psi_rad;
            assert!((out[0] - w * eta.cos()).abs() < 1e-15);
            assert!((out[1] + w * eta.sin()).abs() < 1e-15);
            for k in 1..=3 {
                let kf = k as f64;
                let sc = -st.sin_theta * crate::model::RAD_PER_ARCSEC;
                let ds = sc * ((kf * a1).sin() - (kf * a0).sin());
                let dc = sc * ((kf * a1).cos() - (kf * a0).cos());
                assert!((out[2 * k] - ds).abs() < 1e-17, "k={k}");
                assert!((out[2 * k + 1] - dc).abs() < 1e-17, "k={k}");
            }
            let y =
                s.counts as f64 * st.q_rad - (a1 - a0) * st.sin_theta - st.vertical_rate_rad_s * dt;
            assert_eq!(out[10], y);
        } else {
            assert!(got.is_none());
        }
        prev = Some(s);
    }
}
