//! Serial ASCII turntable and SLCAN RLG against their virtual devices on in-process ptys,
//! `check`, and the serial-link faults.
mod common;
use common::{bounded, load_edited, start_virtual};
use northbench::device::acquire::AcquireConfig;
use northbench::device::check::check_devices;
use northbench::device::turntable::serial::SerialTurntable;
use northbench::device::{open_devices, Direction, ErrorKind, Turntable};
use std::time::Duration;

fn fast(t: String) -> String {
    t.replace("max_accel_dps2 = 10.0", "max_accel_dps2 = 100.0")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn check_passes_against_the_virtual_serial_slcan_bench() {
    let f = common::load("virtual-serial-slcan.toml");
    let (hw, client) = start_virtual(&f).await;
    let lines = bounded(check_devices(&client, 1.0)).await;
    for l in &lines {
        println!("{l}");
    }
    assert_eq!(lines.len(), 2);
    assert!(lines.iter().all(|l| l.pass), "{lines:?}");
    assert!(lines[0]
        .detail
        .contains("northbench virtual turntable (serial)"));
    assert!(lines[1].detail.contains("SLCAN version 1013"));
    hw.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn acquire_over_serial_ascii_and_slcan() {
    let f = load_edited("virtual-serial-slcan.toml", fast);
    let (hw, client) = start_virtual(&f).await;
    let mut d = open_devices(&client).unwrap();
    let mut cfg = AcquireConfig::new(10.0, Direction::Cw, 0.5);
    cfg.rate_tolerance_dps = 0.01;
    let a = common::acquire_once(&mut d, &cfg).await.unwrap();
    assert!(a.samples.len() >= 450, "{}", a.samples.len());
    for w in a.samples.windows(2) {
        let da = (w[1].angle_deg - w[0].angle_deg + 180.0).rem_euclid(360.0) - 180.0;
        let dn = (w[1].seq - w[0].seq) as f64;
        assert!((da - 0.01 * dn).abs() < 1e-5, "{da} over {dn}");
        assert!((30..=48).contains(&(w[1].counts / (w[1].seq - w[0].seq) as i64)));
    }
    assert_eq!(a.stats.decode_errors, 0);
    assert_eq!(hw.bench.target_dps(), 0.0);
    hw.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_on_the_serial_links_is_skipped_and_counted() {
    let f = load_edited("virtual-serial-slcan.toml", |t| {
        fast(t).replace("[sim]", "[faults]\ngarbage_every_n = 5\n\n[sim]")
    });
    let (hw, client) = start_virtual(&f).await;
    let mut tt = SerialTurntable::from_config(&client.turntable).unwrap();
    for _ in 0..12 {
        bounded(tt.status()).await.unwrap();
    }
    assert!(tt.skipped_lines >= 2, "{}", tt.skipped_lines);
    let mut d = open_devices(&client).unwrap();
    let mut n = 0;
    while n < 300 {
        if bounded(d.rlg.next_sample()).await.unwrap().is_some() {
            n += 1;
        }
    }
    let st = d.rlg.stats();
    assert!(st.decode_errors >= 40, "{st:?}");
    assert_eq!(st.dropped, 0, "garbage lines do not cost frames: {st:?}");
    hw.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serial_turntable_limits_and_device_errors() {
    let f = load_edited("virtual-serial-slcan.toml", |t| {
        t.replace(
            "[sim]",
            "[faults]\nmodbus_exception_register = \"rate_setpoint\"\n\n[sim]",
        )
    });
    let (hw, client) = start_virtual(&f).await;
    let mut tt = SerialTurntable::from_config(&client.turntable).unwrap();
    let e = bounded(tt.command_rate(21.0, Direction::Cw))
        .await
        .unwrap_err();
    assert_eq!(e.kind(), ErrorKind::LimitExceeded);
    let e = bounded(tt.command_rate(5.0, Direction::Cw))
        .await
        .unwrap_err();
    assert_eq!(e.kind(), ErrorKind::DeviceFault, "{e}");
    assert!(e.to_string().contains("device failure"), "{e}");
    bounded(tt.stop()).await.unwrap();
    let id = bounded(tt.identify()).await.unwrap();
    assert_eq!(id.description, "northbench virtual turntable (serial)");
    hw.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn disconnect_on_the_ptys_is_reported() {
    let f = load_edited("virtual-serial-slcan.toml", |t| {
        t.replace("[sim]", "[faults]\ndisconnect_after_s = 0.4\n\n[sim]")
    });
    let (hw, client) = start_virtual(&f).await;
    let mut d = open_devices(&client).unwrap();
    bounded(d.turntable.status()).await.unwrap();
    let mut got = 0;
    let err = loop {
        match bounded(d.rlg.next_sample()).await {
            Ok(Some(_)) => got += 1,
            Ok(None) => panic!("stream ended without error"),
            Err(e) => break e,
        }
        assert!(got < 5000, "no disconnect seen");
    };
    println!("rlg after disconnect: {err} [{}]", err.kind());
    assert!(got > 100, "{got}");
    assert_eq!(err.kind(), ErrorKind::Disconnected, "{err}");
    let e = bounded(d.turntable.status()).await.unwrap_err();
    println!("turntable after disconnect: {e} [{}]", e.kind());
    assert_eq!(e.kind(), ErrorKind::Disconnected, "{e}");
    tokio::time::sleep(Duration::from_millis(10)).await;
    hw.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn check_fails_with_a_reason_when_nothing_is_there() {
    let f = load_edited("virtual-serial-slcan.toml", |t| {
        t.replace("/tmp/northbench-serial-turntable", "/nonexistent/tty-a")
            .replace("/tmp/northbench-slcan-rlg", "/nonexistent/tty-b")
    });
    let lines = bounded(check_devices(&f, 1.0)).await;
    assert_eq!(lines.len(), 2);
    assert!(lines.iter().all(|l| !l.pass));
    assert!(
        lines[0].to_string().starts_with("FAIL turntable: serial:"),
        "{}",
        lines[0]
    );
    assert!(
        lines[0].detail.contains("/nonexistent/tty-a")
            && lines[0].detail.contains("[disconnected]"),
        "{}",
        lines[0]
    );
    assert!(
        lines[1].detail.contains("/nonexistent/tty-b"),
        "{}",
        lines[1]
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn acceleration_over_serial() {
    let f = common::load("virtual-serial-slcan.toml");
    let (hw, client) = start_virtual(&f).await;
    let mut tt = SerialTurntable::from_config(&client.turntable).unwrap();
    bounded(tt.set_acceleration(3.25)).await.unwrap();
    assert_eq!(hw.bench.accel_dps2(), 3.25);
    assert_eq!(
        bounded(tt.set_acceleration(0.0)).await.unwrap_err().kind(),
        ErrorKind::LimitExceeded
    );
    hw.shutdown().await;
}

/// The serial turntable's emergency stop writes the stop command through a duplicate of the
/// adapter's own port (a second open is refused: the port is held exclusively), with the
/// adapter idle as if stuck; the adapter keeps working, and dropping it releases the port.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serial_emergency_stop_writes_on_the_open_port() {
    use northbench::device::EmergencyStopPath;
    let f = load_edited("virtual-serial-slcan.toml", fast);
    let (hw, client) = start_virtual(&f).await;
    let mut tt = SerialTurntable::from_config(&client.turntable).unwrap();
    let EmergencyStopPath::Available { stop, describe } = tt.emergency_stop() else {
        panic!("no emergency stop for the serial turntable");
    };
    assert!(describe.contains("serial"), "{describe}");
    let deadline = || std::time::Instant::now() + Duration::from_secs(1);
    // Before the port is open there is nothing to write to.
    let s2 = stop.clone();
    let e = tokio::task::spawn_blocking(move || s2(deadline()))
        .await
        .unwrap()
        .unwrap_err();
    assert!(e.contains("not open"), "{e}");
    bounded(tt.command_rate(10.0, Direction::Cw)).await.unwrap();
    assert_eq!(hw.bench.target_dps(), 10.0);
    // A second open of the port is refused while the adapter holds it.
    let mut other = SerialTurntable::from_config(&client.turntable).unwrap();
    assert!(bounded(other.status()).await.is_err());
    let s2 = stop.clone();
    tokio::task::spawn_blocking(move || s2(deadline()))
        .await
        .unwrap()
        .unwrap();
    common::wait_stopped(&hw.bench).await;
    // The adapter reads the controller's answers to the blank line (an error here) and to
    // the stop: its next request may fail on them, the one after works.
    let _ = bounded(tt.status()).await;
    bounded(tt.status()).await.unwrap();
    drop(tt);
    let mut again = SerialTurntable::from_config(&client.turntable).unwrap();
    bounded(again.status()).await.unwrap();
    hw.shutdown().await;
}
