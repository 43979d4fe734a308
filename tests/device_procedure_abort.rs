//! The procedure's operator stop during a device run: the run ends as Aborted, the table is
//! commanded to stop, the samples so far are kept.
mod common;
use northbench::procedure::acquirer_for_device_file;

#[test]
fn operator_stop_aborts_the_run_and_keeps_the_samples() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(common::devices_dir().join("sim.toml"))
        .unwrap()
        .replace("clock = \"as-fast-as-possible\"", "clock = \"real-time\"")
        .replace("max_accel_dps2 = 10.0", "max_accel_dps2 = 20.0")
        // Turning CCW from 20°, the table reaches its zero pulse (where recording starts)
        // about 2.3 s in.
        .replace("[sim]\n", "[sim]\ninitial_angle_deg = 20.0\n");
    let devices = dir.path().join("devices.toml");
    std::fs::write(&devices, &text).unwrap();
    let mut acq = acquirer_for_device_file(&devices).unwrap();
    let plan = northbench::procedure::RunPlan {
        index: 0,
        position_index: 0,
        base_angle_deg: 0.0,
        direction: northbench::device::Direction::Ccw,
        rate_dps: 10.0,
        duration_s: 36.0,
        settle_tolerance_dps: 0.01,
        settle_time_s: 0.0,
        calibration: None,
        console: Default::default(),
    };
    let stop = northbench::stop::StopToken::new();
    let operator = stop.clone();
    let stopper = std::thread::spawn(move || {
        std::thread::sleep(std::time::Duration::from_millis(4000));
        operator.request();
    });
    let out = dir.path().join("run-01");
    let t0 = std::time::Instant::now();
    let e = acq.record_run(&plan, &out, &stop).err().unwrap();
    stopper.join().unwrap();
    assert!(
        t0.elapsed() < std::time::Duration::from_secs(10),
        "{:?}",
        t0.elapsed()
    );
    assert!(
        matches!(e, northbench::procedure::ProcedureError::Aborted(_)),
        "{e}"
    );
    assert!(e.to_string().contains("commanded to stop"), "{e}");
    let meta = northbench::session::SessionMeta::read(&out).unwrap();
    assert_eq!(meta.run.unwrap().complete, Some(false));
    let rows = std::fs::read_to_string(out.join("samples.csv")).unwrap_or_default();
    let rows = rows.lines().count() as u64 - 1;
    assert!(rows > 100, "samples kept: {rows}");
    // The message counts what is on disk: the blocks streamed plus the unhanded tail.
    let kept: u64 = e
        .to_string()
        .split("its ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no sample count in {e}"));
    assert_eq!(kept, rows, "{e}");
}
