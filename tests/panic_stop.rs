//! A panic in processing leaves the table stopped: in the middle of a device run (the table is
//! stopped before the panic propagates, with the acquirer still alive) and when a panic drops
//! the acquirer (its Drop commands stop).
mod common;
use northbench::device::file::DeviceFile;
use northbench::device::Direction;
use northbench::procedure::DeviceAcquirer;
use northbench::procedure::{Acquirer, RunPlan};
use std::panic::{catch_unwind, AssertUnwindSafe};

fn plan() -> RunPlan {
    RunPlan {
        index: 0,
        position_index: 0,
        base_angle_deg: 0.0,
        direction: Direction::Cw,
        rate_dps: 10.0,
        duration_s: 36.0,
        settle_tolerance_dps: 0.01,
        settle_time_s: 1.0,
        calibration: None,
        console: Default::default(),
    }
}

fn acquirer() -> DeviceAcquirer {
    let path = common::devices_dir().join("sim.toml");
    DeviceAcquirer::new(DeviceFile::load(&path).unwrap(), &path).unwrap()
}

#[test]
fn a_panic_in_processing_stops_the_table_before_it_propagates() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run-01");
    let mut acq = acquirer();
    let bench = acq.sim_bench().unwrap().clone();
    let spinning = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let seen = spinning.clone();
    let b2 = bench.clone();
    let mut blocks = 0;
    acq.on_block(move |_| {
        blocks += 1;
        seen.lock().unwrap().push(b2.target_dps());
        if blocks == 3 {
            panic!("processing failed on block 3");
        }
    });
    let r = catch_unwind(AssertUnwindSafe(|| {
        acq.record_run(&plan(), &out, &Default::default())
    }));
    let payload = r.expect_err("the panic propagates");
    let msg = payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .unwrap_or_default();
    assert!(msg.contains("block 3"), "{msg:?}");
    // The table was turning while the blocks came, and is stopped now, the acquirer alive.
    assert_eq!(*spinning.lock().unwrap(), vec![10.0; 3]);
    assert_eq!(bench.target_dps(), 0.0, "table left turning after a panic");
    assert_eq!(bench.stop_commands(), 1);
    // What was written before the panic stays, marked incomplete.
    let meta = northbench::session::SessionMeta::read(&out).unwrap();
    assert_eq!(meta.run.unwrap().complete, Some(false));
    let rows = std::fs::read_to_string(out.join("samples.csv")).unwrap();
    assert!(rows.lines().count() > 2000, "{} rows", rows.lines().count());
    // The acquirer still works afterwards.
    let mut acq2 = acq;
    acq2.on_block(|_| {});
    acq2.record_run(&plan(), &dir.path().join("run-02"), &Default::default())
        .unwrap();
}

#[test]
fn dropping_the_acquirer_in_a_panic_commands_stop() {
    let acq = acquirer();
    let bench = acq.sim_bench().unwrap().clone();
    // As if a run had been cut off with the table turning.
    bench.command(10.0);
    let r = catch_unwind(AssertUnwindSafe(move || {
        let _owned = acq;
        panic!("processing failed");
    }));
    assert!(r.is_err());
    assert_eq!(bench.target_dps(), 0.0, "Drop did not stop the table");
    assert_eq!(bench.stop_commands(), 1);
}
