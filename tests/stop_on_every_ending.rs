//! Whatever ends a device run — success, a device error, the operator's stop, a panic in
//! processing — the table is commanded to stop, and once more when the acquirer goes. Checked
//! call by call with the turntable's expectation mock, on the simulated RLG.
mod common;
use northbench::device::expect::{Call, Expect, ExpectTurntable};
use northbench::device::file::DeviceFile;
use northbench::device::{open_devices, Direction, ErrorKind, TurntableStatus};
use northbench::procedure::{Acquirer, DeviceAcquirer, ProcedureError, RunPlan};
use northbench::stop::StopToken;
use std::panic::{catch_unwind, AssertUnwindSafe};

const RATE_DPS: f64 = 10.0;

fn plan() -> RunPlan {
    RunPlan {
        index: 0,
        position_index: 0,
        base_angle_deg: 0.0,
        direction: Direction::Cw,
        rate_dps: RATE_DPS,
        duration_s: 36.0,
        settle_tolerance_dps: 0.01,
        settle_time_s: 0.0,
        calibration: None,
        console: Default::default(),
    }
}

fn at_rate() -> TurntableStatus {
    TurntableStatus {
        rate_dps: RATE_DPS,
        zero_pulse_seen: true,
        ..TurntableStatus::default()
    }
}

/// A device acquirer on the simulated RLG of `devices/sim.toml` (clock as given), with the
/// mock as its turntable. The simulated table is spun directly: the mock only answers.
fn acquirer(mock: &ExpectTurntable, clock: &str) -> (DeviceAcquirer, tempfile::TempDir) {
    let path = common::devices_dir().join("sim.toml");
    let text = std::fs::read_to_string(&path).unwrap().replace(
        "clock = \"as-fast-as-possible\"",
        &format!("clock = \"{clock}\""),
    );
    let file = DeviceFile::parse(&text, &path).unwrap();
    let mut devices = open_devices(&file).unwrap();
    devices.bench.as_ref().unwrap().command(RATE_DPS);
    devices.turntable = Box::new(mock.clone());
    let acq = DeviceAcquirer::with_devices(file, &path, devices).unwrap();
    (acq, tempfile::tempdir().unwrap())
}

/// The calls every ending shares up to the point of failure, then the two stops.
fn spin_up_then_stops(status: TurntableStatus) -> Vec<Expect> {
    vec![
        Expect::connect(),
        Expect::command_rate(RATE_DPS, Direction::Cw),
        Expect::status(status),
        Expect::stop(),
        Expect::stop(), // the acquirer's Drop
    ]
}

fn assert_device_error(e: &ProcedureError, expected: ErrorKind) {
    assert!(
        matches!(e, ProcedureError::Device { kind, .. } if *kind == expected),
        "{e}"
    );
}

fn finish(acq: DeviceAcquirer, mut mock: ExpectTurntable) {
    drop(acq);
    let calls = mock.calls();
    assert_eq!(calls.last(), Some(&Call::Stop), "{calls:?}");
    mock.done();
}

#[test]
fn success_commands_stop() {
    let mock = ExpectTurntable::new(spin_up_then_stops(at_rate()));
    let (mut acq, dir) = acquirer(&mock, "as-fast-as-possible");
    let rec = acq
        .record_run(&plan(), &dir.path().join("run-01"), &StopToken::new())
        .unwrap();
    assert!(rec.samples > 30_000, "{}", rec.samples);
    finish(acq, mock);
}

#[test]
fn a_device_fault_commands_stop() {
    let faulted = TurntableStatus {
        faults: 0x0004,
        ..at_rate()
    };
    let mock = ExpectTurntable::new(spin_up_then_stops(faulted));
    let (mut acq, dir) = acquirer(&mock, "as-fast-as-possible");
    let e = acq
        .record_run(&plan(), &dir.path().join("run-01"), &StopToken::new())
        .unwrap_err();
    assert_device_error(&e, ErrorKind::DeviceFault);
    finish(acq, mock);
}

#[test]
fn a_refused_rate_command_still_commands_stop() {
    let mock = ExpectTurntable::new([
        Expect::connect(),
        Expect::command_rate(RATE_DPS, Direction::Cw).with_error(ErrorKind::Timeout),
        Expect::stop(),
        Expect::stop(),
    ]);
    let (mut acq, dir) = acquirer(&mock, "as-fast-as-possible");
    let e = acq
        .record_run(&plan(), &dir.path().join("run-01"), &StopToken::new())
        .unwrap_err();
    assert_device_error(&e, ErrorKind::Timeout);
    finish(acq, mock);
}

#[test]
fn the_operator_stop_commands_stop() {
    let mock = ExpectTurntable::new(spin_up_then_stops(at_rate()));
    let (mut acq, dir) = acquirer(&mock, "real-time");
    let stop = StopToken::new();
    let operator = stop.clone();
    // The first recorded block (1 s) is where the operator presses Ctrl-C.
    acq.on_block(move |_| {
        operator.request();
    });
    let e = acq
        .record_run(&plan(), &dir.path().join("run-01"), &stop)
        .unwrap_err();
    assert!(matches!(e, ProcedureError::Aborted(_)), "{e}");
    finish(acq, mock);
}

#[test]
fn a_panic_in_processing_commands_stop() {
    let mock = ExpectTurntable::new(spin_up_then_stops(at_rate()));
    let (mut acq, dir) = acquirer(&mock, "as-fast-as-possible");
    acq.on_block(|_| panic!("a bug in processing"));
    let out = dir.path().join("run-01");
    let r = catch_unwind(AssertUnwindSafe(|| {
        acq.record_run(&plan(), &out, &StopToken::new())
    }));
    assert!(r.is_err(), "the panic propagates");
    // Stopped before the panic went on: the acquirer is still alive here.
    assert_eq!(mock.calls().last(), Some(&Call::Stop));
    finish(acq, mock);
}
