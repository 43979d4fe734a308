//! Tilt against the physics: the simulator leans the table axis in its own frame (a rotation
//! of the level Earth-rate vector, from north), the solve reads `[tilt]` in the encoder frame.

use super::{combined_tilt, Untilt};
use crate::model::{wrap_deg_pm180, Direction};
use crate::session::{Sample, TiltSource};
use crate::simulate::{Scenario, Simulator};
use crate::solve::{solve, SessionInput, SolveError, SolveOptions};

const TILT_ARCSEC: f64 = 60.0;

/// A noise-free (quantization-only) run of 17 revolutions at 1 kHz (the paper's: its error
/// is ~0.2″), leaning 60″ towards `tilt_from_north_deg`.
fn scenario(tilt_from_north_deg: f64, direction: Direction, declared: bool) -> Scenario {
    let mut sc = Scenario::default();
    sc.sampling.duration_s = 612.0;
    sc.turntable.direction = direction;
    sc.turntable.tilt_arcsec = TILT_ARCSEC;
    sc.turntable.tilt_azimuth_deg = tilt_from_north_deg;
    sc.turntable.declare_tilt_in_session = declared;
    sc
}

fn input(sc: &Scenario, name: &str) -> SessionInput<Vec<Sample>> {
    SessionInput {
        name: name.into(),
        meta: sc.session_meta(),
        source: Simulator::new(sc).map(|s| s.sample()).collect(),
    }
}

fn error_arcsec(inputs: &[SessionInput<Vec<Sample>>]) -> (f64, crate::solve::Solution) {
    let sol = solve(inputs, &SolveOptions::default()).expect("solves");
    let truth = inputs[0].meta.site.reference_azimuth_deg.unwrap();
    (wrap_deg_pm180(sol.azimuth_deg - truth) * 3600.0, sol)
}

/// Uncompensated, a lean towards g (from north) moves the azimuth by τ·tanL·sin g, in both
/// directions; with `[tilt]` stated the error is within 1″ for every direction of the lean.
#[test]
fn a_stated_tilt_is_compensated_in_any_direction_and_both_senses() {
    let tan_l = 28.2_f64.to_radians().tan();
    for k in 0..8 {
        let g = 22.5 + 45.0 * k as f64;
        for direction in [Direction::Cw, Direction::Ccw] {
            let (raw, sol) = error_arcsec(&[input(&scenario(g, direction, false), "raw")]);
            let expected = TILT_ARCSEC * tan_l * g.to_radians().sin();
            assert!(
                (raw - expected).abs() < 1.0,
                "uncompensated, towards {g}° {direction:?}: {raw:.2}″, τ·tanL·sin g = {expected:.2}″"
            );
            assert!(!sol.tilt.compensated);
            assert_eq!(sol.tilt.summary(), "not compensated");

            let (err, sol) = error_arcsec(&[input(&scenario(g, direction, true), "tilted")]);
            eprintln!(
                "towards {g}° {direction:?}: {raw:+.2}″ uncompensated, {err:+.3}″ compensated"
            );
            assert!(
                err.abs() < 1.0,
                "compensated, towards {g}° {direction:?}: {err:.2}″ (uncompensated {raw:.2}″)"
            );
            assert!(sol.tilt.compensated);
            assert_eq!(sol.tilt.source, Some(TiltSource::Simulator));
            let shift = sol.tilt.azimuth_shift_arcsec.unwrap();
            assert!(
                (shift + expected).abs() < 0.5,
                "the reported shift {shift:.2}″ undoes τ·tanL·sin g = {expected:.2}″"
            );
        }
    }
}

/// A joint CW + CCW solve does not remove tilt (it is the same in both senses), and
/// compensates it when both sessions state it; a session without `[tilt]` beside one with
/// it is refused by name.
#[test]
fn joint_solves_compensate_tilt_and_refuse_a_session_without_it() {
    let g = 90.0;
    let (raw, _) = error_arcsec(&[
        input(&scenario(g, Direction::Cw, false), "cw"),
        input(&scenario(g, Direction::Ccw, false), "ccw"),
    ]);
    assert!(raw > 30.0, "a joint solve leaves the tilt in: {raw:.2}″");
    let (err, sol) = error_arcsec(&[
        input(&scenario(g, Direction::Cw, true), "cw"),
        input(&scenario(g, Direction::Ccw, true), "ccw"),
    ]);
    assert!(err.abs() < 1.0, "joint, compensated: {err:.2}″");
    assert!(sol.tilt.compensated);
    let mixed = solve(
        &[
            input(&scenario(g, Direction::Cw, true), "cw"),
            input(&scenario(g, Direction::Ccw, false), "ccw-unlevelled"),
        ],
        &SolveOptions::default(),
    );
    match mixed {
        Err(SolveError::MixedTilt { session }) => assert_eq!(session, "ccw-unlevelled"),
        other => panic!("expected MixedTilt, got {other:?}"),
    }
}

/// The map is the identity for a level table, and to first order subtracts
/// `cosθ ω_ie sinL τ (cos β, −sin β)` from the Earth columns.
#[test]
fn the_untilt_map_is_identity_when_level_and_first_order_otherwise() {
    let mut meta = Scenario::default().session_meta();
    let level = crate::session::TiltMeta {
        x_arcsec: 0.0,
        y_arcsec: 0.0,
        source: TiltSource::Level,
        measured_utc: None,
    };
    let x = nalgebra::DVector::from_vec(vec![1e-5, -2e-5, 3.0]);
    let cov = nalgebra::DMatrix::<f64>::identity(3, 3);
    let (xl, cl) = Untilt::new(&level, &meta).unwrap().apply(&x, &cov);
    assert_eq!(xl, x);
    assert_eq!(cl, cov);

    let beta = 30f64.to_radians();
    let tau = 100.0 * crate::model::RAD_PER_ARCSEC;
    let tilt = crate::session::TiltMeta {
        x_arcsec: 100.0 * beta.cos(),
        y_arcsec: 100.0 * beta.sin(),
        ..level
    };
    let (xl, _) = Untilt::new(&tilt, &meta).unwrap().apply(&x, &cov);
    let k = 30f64.to_radians().cos()
        * crate::model::EARTH_RATE_RAD_PER_S
        * 28.2f64.to_radians().sin()
        * tau;
    // e_T = e_L − k (cos β, sin β) / cosθ…, so X_level = X + k (cos β, −sin β).
    assert!((xl[0] - (x[0] + k * beta.cos())).abs() < 1e-3 * k);
    assert!((xl[1] - (x[1] - k * beta.sin())).abs() < 1e-3 * k);
    assert_eq!(xl[2], 3.0);

    // Sessions' tilts combine by weight; one without is named.
    meta.tilt = Some(tilt.clone());
    let mut other = meta.clone();
    other.tilt.as_mut().unwrap().x_arcsec += 10.0;
    let combined = combined_tilt([("a", &meta, 1.0), ("b", &other, 3.0)].into_iter())
        .unwrap()
        .unwrap();
    assert!((combined.x_arcsec - (tilt.x_arcsec + 7.5)).abs() < 1e-12);
    let mut none = meta.clone();
    none.tilt = None;
    assert_eq!(
        combined_tilt([("a", &meta, 1.0), ("b", &none, 1.0)].into_iter()),
        Err("b".to_string())
    );
    assert_eq!(combined_tilt([("b", &none, 1.0)].into_iter()), Ok(None));
}
