//! Runs start at the zero pulse and record whole revolutions: through the acquisition loop
//! (latched and timestamped), through a device-file procedure run, and on the embedded
//! simulator. No zero pulse in time is a clear `DeviceFault` with the table stopped.
mod common;
use northbench::device::acquire::AcquireConfig;
use northbench::device::file::DeviceFile;
use northbench::device::pairing::to_session_samples;
use northbench::device::{open_devices, Direction, ErrorKind};
use northbench::procedure::{Acquirer, RunPlan, SimAcquirer};
use std::path::Path;

/// One sample's travel at 10 °/s and 1 kHz, deg, plus the encoder error's slope over it.
const STEP_DEG: f64 = 0.0101;
/// The simulator's zero pulse is the true angle's; its encoder reads f(0) = 0.64″ off there.
const SIM_ZERO_DEG: f64 = 0.0005;

fn sim_file(sync: &str) -> DeviceFile {
    let text = std::fs::read_to_string(common::devices_dir().join("sim.toml"))
        .unwrap()
        .replace("sync = \"latched\"", &format!("sync = \"{sync}\""));
    DeviceFile::parse(&text, Path::new("sim.toml")).unwrap()
}

/// How far past the zero (in the direction of rotation) an angle in [0, 360) is, deg.
fn past_zero(angle_deg: f64, dir: Direction) -> f64 {
    (dir.sign() * angle_deg).rem_euclid(360.0)
}

#[tokio::test]
async fn acquisition_starts_at_the_zero_pulse_and_records_whole_revolutions() {
    for (sync, tol) in [("latched", STEP_DEG), ("timestamped", 1.5 * STEP_DEG)] {
        for dir in [Direction::Cw, Direction::Ccw] {
            let f = sim_file(sync);
            let mut d = open_devices(&f).unwrap();
            // 40 s at 10 °/s: rounded up to 2 revolutions.
            let mut c = AcquireConfig::whole_revolutions(10.0, dir, 40.0);
            assert_eq!(c.revolutions, Some(2));
            c.rate_tolerance_dps = 0.01;
            c.dwell_s = 1.0;
            let a = common::acquire_once(&mut d, &c).await.unwrap();
            let first = a.samples[0].angle_deg;
            assert!(
                past_zero(first, dir) <= tol,
                "{sync} {dir:?}: first angle {first}° is not at the zero pulse"
            );
            let rows = to_session_samples(&a.samples);
            let span = (rows.last().unwrap().angle_deg - rows[0].angle_deg) * dir.sign();
            assert!(
                (span - 720.0).abs() <= tol,
                "{sync} {dir:?}: spans {span}°, not 2 revolutions"
            );
            // 72 s at 1 kHz, ± one sample at each end.
            assert!(
                (a.samples.len() as i64 - 72_001).abs() <= 2,
                "{sync} {dir:?}: {} samples",
                a.samples.len()
            );
            let bench = d.bench.unwrap();
            assert_eq!(bench.target_dps(), 0.0, "table commanded to stop");
        }
    }
}

#[tokio::test]
async fn no_zero_pulse_in_time_is_a_device_fault_and_the_table_stops() {
    let f = sim_file("latched");
    let mut d = open_devices(&f).unwrap();
    let mut c = AcquireConfig::whole_revolutions(10.0, Direction::Cw, 36.0);
    c.rate_tolerance_dps = 0.01;
    // The table starts at 0° and needs ≈ 34 s after settling to reach the next zero pulse.
    c.zero_pulse_timeout_s = Some(2.0);
    let e = common::acquire_once(&mut d, &c).await.unwrap_err();
    assert_eq!(e.error.kind(), ErrorKind::DeviceFault, "{e}");
    let msg = e.to_string();
    assert!(msg.contains("no zero pulse within 2.0 s"), "{msg}");
    // It says how far the encoder moved meanwhile (20° in 2 s at 10 °/s).
    assert!(msg.contains("moved 20."), "{msg}");
    assert!(
        e.partial.is_empty(),
        "nothing recorded before the zero pulse"
    );
    assert_eq!(
        d.bench.unwrap().target_dps(),
        0.0,
        "table commanded to stop"
    );
}

#[tokio::test]
async fn whole_revolutions_need_a_rate() {
    let f = sim_file("latched");
    let mut d = open_devices(&f).unwrap();
    let c = AcquireConfig::whole_revolutions(0.0, Direction::Cw, 36.0);
    assert_eq!(c.revolutions, Some(0));
    let e = common::acquire_once(&mut d, &c).await.unwrap_err();
    assert_eq!(e.error.kind(), ErrorKind::Configuration, "{e}");
    assert_eq!(
        d.bench.as_ref().unwrap().target_dps(),
        0.0,
        "nothing was commanded"
    );
    // A duration that is not a number gives no revolutions, refused the same way.
    let c = AcquireConfig::whole_revolutions(10.0, Direction::Cw, f64::NAN);
    let e = common::acquire_once(&mut d, &c).await.unwrap_err();
    assert!(e.to_string().contains("n = 0"), "{e}");
    assert_eq!(d.bench.unwrap().target_dps(), 0.0, "nothing was commanded");
}

fn plan(direction: Direction, duration_s: f64) -> RunPlan {
    RunPlan {
        index: 0,
        position_index: 0,
        base_angle_deg: 0.0,
        direction,
        rate_dps: 10.0,
        duration_s,
        settle_tolerance_dps: 0.01,
        settle_time_s: 1.0,
        calibration: None,
        console: Default::default(),
    }
}

/// First and last angle of a recorded session, and its row count.
fn session_ends(dir: &Path) -> (f64, f64, u64) {
    let s = northbench::session::Session::open(dir).unwrap();
    let rows: Vec<_> = s.samples().unwrap().map(|r| r.unwrap()).collect();
    (
        rows[0].angle_deg,
        rows.last().unwrap().angle_deg,
        rows.len() as u64,
    )
}

#[test]
fn procedure_runs_record_whole_revolutions_from_the_zero_pulse() {
    let dir = tempfile::tempdir().unwrap();
    let devices = common::devices_dir().join("sim.toml");
    let mut on_devices = northbench::procedure::acquirer_for_device_file(&devices).unwrap();
    let mut on_sim = SimAcquirer {
        world: SimAcquirer::default_world(),
    };
    let acquirers: [(&str, &mut dyn Acquirer); 2] =
        [("devices", on_devices.as_mut()), ("simulator", &mut on_sim)];
    for (name, acq) in acquirers {
        for (i, dir_) in [Direction::Cw, Direction::Ccw].into_iter().enumerate() {
            // 40 s asked at 10 °/s: 2 whole revolutions (72 s).
            let p = plan(dir_, 40.0);
            assert_eq!((p.revolutions(), p.recorded_duration_s()), (2, 72.0));
            let out = dir.path().join(format!("{name}-{i}"));
            let rec = acq.record_run(&p, &out, &Default::default()).unwrap();
            let (first, last, rows) = session_ends(&out);
            assert_eq!(rows, rec.samples, "{name} {dir_:?}");
            let at_zero = if name == "devices" {
                past_zero(first, dir_) <= STEP_DEG
            } else {
                past_zero(first, dir_) <= STEP_DEG + SIM_ZERO_DEG
                    || 360.0 - past_zero(first, dir_) <= SIM_ZERO_DEG
            };
            assert!(
                at_zero,
                "{name} {dir_:?}: first angle {first}° is not at the zero pulse"
            );
            let span = (last - first) * dir_.sign();
            assert!(
                (span - 720.0).abs() <= STEP_DEG,
                "{name} {dir_:?}: spans {span}°"
            );
        }
    }
}
