//! The Modbus adapter against the virtual turntable over real 127.0.0.1 TCP sockets and a pty
//! (Modbus RTU), and its failure behaviour.
mod common;
use common::{bounded, load_edited, start_virtual};
use northbench::device::acquire::AcquireConfig;
use northbench::device::pairing::AngleSource;
use northbench::device::turntable::modbus::{ModbusError, ModbusTurntable};
use northbench::device::{open_devices, Direction, ErrorKind, Turntable};
use std::time::Duration;

/// The Modbus TCP device file made Modbus RTU on a pty (the virtual bench links the path).
fn rtu_file() -> northbench::device::file::DeviceFile {
    load_edited("virtual-modbus-tcp.toml", |t| {
        fast(&t)
            .replace("kind = \"modbus-tcp\"", "kind = \"modbus-rtu\"")
            .replace(
                "address = \"127.0.0.1:15020\"",
                "path = \"/tmp/northbench-test-rtu-unused\"\nbaud = 115200",
            )
    })
}

fn fast(file: &str) -> String {
    // Faster ramp so real-time tests stay short.
    file.replace("max_accel_dps2 = 10.0", "max_accel_dps2 = 100.0")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn acquire_over_modbus_tcp_and_slcan_and_capture_buffer_matches_frames() {
    let f = load_edited("virtual-modbus-tcp.toml", |t| fast(&t));
    let (hw, client) = start_virtual(&f).await;
    let mut d = open_devices(&client).unwrap();
    let id = bounded(d.turntable.identify()).await.unwrap();
    assert_eq!(id.description, "northbench virtual turntable");
    let mut cfg = AcquireConfig::new(10.0, Direction::Ccw, 0.5);
    cfg.rate_tolerance_dps = 0.01;
    cfg.settle_timeout_s = 5.0;
    let a = common::acquire_once(&mut d, &cfg).await.unwrap();
    assert!(a.samples.len() >= 450, "{} samples", a.samples.len());
    assert!(a.samples.iter().all(|s| s.source == AngleSource::Frame));
    // CCW at 10 °/s: −0.01° per sample (allowing for dropped frames: per seq step).
    for w in a.samples.windows(2) {
        let da = (w[1].angle_deg - w[0].angle_deg + 180.0).rem_euclid(360.0) - 180.0;
        let dn = (w[1].seq - w[0].seq) as f64;
        assert!((da + 0.01 * dn).abs() < 1e-5, "{da} over {dn}");
        assert!(w[1].counts < 0, "CCW gives negative counts");
    }
    assert_eq!(hw.bench.target_dps(), 0.0, "stopped after the run");
    // The capture buffer, read over Modbus by sample number, holds the very angles the RLG
    // frames latched (to the encodings' resolution).
    let last = a.samples[a.samples.len() - 70..].to_vec();
    let angles = bounded(d.turntable.read_capture(last[0].seq, 70))
        .await
        .unwrap();
    for s in &last {
        let a = angles[(s.seq - last[0].seq) as usize];
        let diff = (a - s.angle_deg + 180.0).rem_euclid(360.0) - 180.0;
        assert!(
            diff.abs() < 3e-7,
            "seq {}: capture {a} vs frame {}",
            s.seq,
            s.angle_deg
        );
    }
    hw.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn latched_pairing_from_the_capture_buffer_when_frames_carry_no_angle() {
    let f = load_edited("virtual-modbus-tcp.toml", |t| {
        fast(&t).replace(
            "latched_angle = { offset_byte = 4, width_bytes = 4, endian = \"little\", scale_deg_per_lsb = 8.381903171539307e-8 }",
            "",
        )
    });
    assert!(f.rlg.frame.as_ref().unwrap().latched_angle.is_none());
    let (hw, client) = start_virtual(&f).await;
    let mut d = open_devices(&client).unwrap();
    let mut cfg = AcquireConfig::new(10.0, Direction::Cw, 0.5);
    cfg.rate_tolerance_dps = 0.01;
    let a = common::acquire_once(&mut d, &cfg).await.unwrap();
    assert!(a.samples.len() >= 450, "{}", a.samples.len());
    assert!(a
        .samples
        .iter()
        .all(|s| s.source == AngleSource::CaptureBuffer));
    for w in a.samples.windows(2) {
        let da = (w[1].angle_deg - w[0].angle_deg + 180.0).rem_euclid(360.0) - 180.0;
        let dn = (w[1].seq - w[0].seq) as f64;
        assert!((da - 0.01 * dn).abs() < 1e-5, "{da} over {dn}");
    }
    hw.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn modbus_exception_is_reported_with_the_register_name() {
    let f = load_edited("virtual-modbus-tcp.toml", |t| {
        t.replace(
            "[sim]",
            "[faults]\nmodbus_exception_register = \"rate_setpoint\"\n\n[sim]",
        )
    });
    let (hw, client) = start_virtual(&f).await;
    let mut tt = ModbusTurntable::from_config(&client.turntable).unwrap();
    let e = bounded(tt.command_rate(5.0, Direction::Cw))
        .await
        .unwrap_err();
    assert_eq!(e.kind(), ErrorKind::DeviceFault);
    match e.downcast_ref::<ModbusError>() {
        Some(ModbusError::Exception { register, code, .. }) => {
            assert_eq!(register, "rate_setpoint");
            assert_eq!(*code, tokio_modbus::ExceptionCode::ServerDeviceFailure);
        }
        other => panic!("not a Modbus exception: {other:?} ({e})"),
    }
    // Other registers still work.
    bounded(tt.status()).await.unwrap();
    hw.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn disconnect_gives_disconnected_after_bounded_reconnects() {
    let f = load_edited("virtual-modbus-tcp.toml", |t| {
        t.replace("[sim]", "[faults]\ndisconnect_after_s = 0.3\n\n[sim]")
    });
    let (hw, client) = start_virtual(&f).await;
    let mut tt = ModbusTurntable::from_config(&client.turntable).unwrap();
    bounded(tt.status()).await.unwrap();
    tokio::time::sleep(Duration::from_millis(600)).await;
    let t0 = std::time::Instant::now();
    let e = bounded(tt.status()).await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Disconnected, "{e}");
    // 3 attempts, backoff 0.1 s doubling: well under 3 s.
    assert!(t0.elapsed() < Duration::from_secs(3), "{:?}", t0.elapsed());
    hw.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn silent_server_times_out_and_over_limit_sends_nothing() {
    use tokio::io::AsyncReadExt;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let received = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let r2 = received.clone();
    let server = tokio::spawn(async move {
        loop {
            let Ok((mut s, _)) = listener.accept().await else {
                return;
            };
            let r3 = r2.clone();
            tokio::spawn(async move {
                let mut buf = [0u8; 256];
                while let Ok(n) = s.read(&mut buf).await {
                    if n == 0 {
                        break;
                    }
                    r3.fetch_add(n, std::sync::atomic::Ordering::SeqCst);
                }
            });
        }
    });
    // A 0.5 s request timeout: the silent server must be given up on after it, not hang.
    let f = load_edited("virtual-modbus-tcp.toml", |t| {
        t.replace("127.0.0.1:15020", &addr.to_string())
            .replace("request_timeout_s = 2.0", "request_timeout_s = 0.5")
    });
    assert_eq!(f.turntable.request_timeout_s, 0.5);
    let mut tt = ModbusTurntable::from_config(&f.turntable).unwrap();
    let e = bounded(tt.command_rate(25.0, Direction::Cw))
        .await
        .unwrap_err();
    assert_eq!(e.kind(), ErrorKind::LimitExceeded);
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert_eq!(
        received.load(std::sync::atomic::Ordering::SeqCst),
        0,
        "nothing sent for a refused rate"
    );
    let t0 = std::time::Instant::now();
    let e = bounded(tt.status()).await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Timeout, "{e}");
    assert!(e.to_string().contains("`rate`"), "{e}");
    assert!(t0.elapsed() < Duration::from_secs(5), "{:?}", t0.elapsed());
    server.abort();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn modbus_rtu_over_a_pty() {
    let f = rtu_file();
    let (hw, client) = start_virtual(&f).await;
    let mut tt = ModbusTurntable::from_config(&client.turntable).unwrap();
    let id = bounded(tt.identify()).await.unwrap();
    assert_eq!(id.adapter, "modbus-rtu");
    assert_eq!(id.description, "northbench virtual turntable");
    bounded(tt.command_rate(4.0, Direction::Ccw)).await.unwrap();
    assert_eq!(hw.bench.target_dps(), -4.0);
    let mut rate = 0.0;
    for _ in 0..100 {
        rate = bounded(tt.status()).await.unwrap().rate_dps;
        if (rate + 4.0).abs() < 1e-3 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!((rate + 4.0).abs() < 1e-3, "{rate}");
    bounded(tt.stop()).await.unwrap();
    assert_eq!(hw.bench.target_dps(), 0.0);
    drop(tt);
    // A request to another slave id gets no answer: timeout, not a wrong answer.
    let mut other = client.turntable.clone();
    other.modbus.as_mut().unwrap().slave_id = 9;
    other.request_timeout_s = 0.2;
    let mut tt9 = ModbusTurntable::from_config(&other).unwrap();
    let e = bounded(tt9.status()).await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Timeout, "{e}");
    hw.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn acceleration_over_modbus() {
    let f = common::load("virtual-modbus-tcp.toml");
    let (hw, client) = start_virtual(&f).await;
    let mut tt = ModbusTurntable::from_config(&client.turntable).unwrap();
    bounded(tt.set_acceleration(2.5)).await.unwrap();
    assert_eq!(hw.bench.accel_dps2(), 2.5);
    assert_eq!(
        bounded(tt.set_acceleration(10.01))
            .await
            .unwrap_err()
            .kind(),
        ErrorKind::LimitExceeded
    );
    assert_eq!(hw.bench.accel_dps2(), 2.5);
    let mut no_accel = client.turntable.clone();
    no_accel
        .modbus
        .as_mut()
        .unwrap()
        .registers
        .remove("accel_setpoint");
    let mut tt2 = ModbusTurntable::from_config(&no_accel).unwrap();
    assert_eq!(
        bounded(tt2.set_acceleration(1.0)).await.unwrap_err().kind(),
        ErrorKind::Configuration
    );
    hw.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reconnects_when_the_server_comes_back() {
    use northbench::device::virtual_hw::{VirtualHardware, VirtualOptions};
    let f = common::load("virtual-modbus-tcp.toml");
    let (hw, client) = start_virtual(&f).await;
    let addr = hw.endpoints.modbus_tcp.unwrap();
    let mut tt = ModbusTurntable::from_config(&client.turntable).unwrap();
    bounded(tt.command_rate(3.0, Direction::Cw)).await.unwrap();
    hw.shutdown().await;
    // The controller restarts on the same port while the link is down.
    let opts = VirtualOptions {
        tcp_bind_override: Some(addr),
        ..VirtualOptions::default()
    };
    let hw2 = VirtualHardware::start(&f, &opts).await.unwrap();
    let st = bounded(tt.status()).await.unwrap();
    assert_eq!(st.faults, 0);
    bounded(tt.command_rate(2.0, Direction::Ccw)).await.unwrap();
    assert_eq!(
        hw2.bench.target_dps(),
        -2.0,
        "commands reach the restarted controller"
    );
    hw2.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stalled_virtual_table_fails_the_acquisition_and_is_stopped() {
    let f = load_edited("virtual-modbus-tcp.toml", |t| {
        t.replace("[sim]", "[faults]\nstall = true\n\n[sim]")
    });
    let (hw, client) = start_virtual(&f).await;
    let mut d = open_devices(&client).unwrap();
    let mut cfg = AcquireConfig::new(10.0, Direction::Cw, 0.5);
    cfg.settle_timeout_s = 1.0;
    let e = common::acquire_once(&mut d, &cfg).await.unwrap_err();
    assert_eq!(e.error.kind(), ErrorKind::DeviceFault, "{e}");
    assert!(e.stop_error.is_none(), "{e}");
    assert_eq!(hw.bench.target_dps(), 0.0, "commanded to stop over Modbus");
    assert!(hw.bench.stop_commands() >= 1);
    hw.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn check_reads_the_capture_buffer_when_frames_carry_no_angle() {
    use northbench::device::check::check_devices;
    let no_angle = |t: String| {
        t.replace(
            "latched_angle = { offset_byte = 4, width_bytes = 4, endian = \"little\", scale_deg_per_lsb = 8.381903171539307e-8 }",
            "",
        )
    };
    let f = load_edited("virtual-modbus-tcp.toml", no_angle);
    let (hw, client) = start_virtual(&f).await;
    let lines = bounded(check_devices(&client, 1.0)).await;
    assert!(lines.iter().all(|l| l.pass), "{lines:?}");
    assert!(
        lines[1].detail.contains("capture buffer (10 read back)"),
        "{}",
        lines[1]
    );
    hw.shutdown().await;

    let f = load_edited("virtual-modbus-tcp.toml", |t| {
        no_angle(t).replace(
            "[sim]",
            "[faults]\nmodbus_exception_register = \"capture_data\"\n\n[sim]",
        )
    });
    let (hw, client) = start_virtual(&f).await;
    let lines = bounded(check_devices(&client, 1.0)).await;
    assert!(lines[0].pass, "{}", lines[0]);
    assert!(!lines[1].pass, "{}", lines[1]);
    assert!(
        lines[1].detail.contains("capture buffer:") && lines[1].detail.contains("`capture_data`"),
        "{}",
        lines[1]
    );
    hw.shutdown().await;
}

/// Modbus TCP's emergency stop: a fresh blocking connection writes run = 0 and
/// rate_setpoint = 0; an exception on the way is reported with the register's name.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tcp_emergency_stop_uses_a_fresh_connection() {
    use northbench::device::EmergencyStopPath;
    let f = load_edited("virtual-modbus-tcp.toml", |t| fast(&t));
    let (hw, client) = start_virtual(&f).await;
    let mut tt = ModbusTurntable::from_config(&client.turntable).unwrap();
    bounded(tt.command_rate(10.0, Direction::Cw)).await.unwrap();
    assert_eq!(hw.bench.target_dps(), 10.0);
    let EmergencyStopPath::Available { stop, .. } = tt.emergency_stop() else {
        panic!("no emergency stop for Modbus TCP");
    };
    let deadline = std::time::Instant::now() + Duration::from_secs(1);
    tokio::task::spawn_blocking(move || stop(deadline))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(hw.bench.target_dps(), 0.0);
    // The adapter's own connection is untouched.
    bounded(tt.status()).await.unwrap();
    hw.shutdown().await;

    let f = load_edited("virtual-modbus-tcp.toml", |t| {
        t.replace(
            "[sim]",
            "[faults]\nmodbus_exception_register = \"run\"\n\n[sim]",
        )
    });
    let (hw, client) = start_virtual(&f).await;
    let tt = ModbusTurntable::from_config(&client.turntable).unwrap();
    let EmergencyStopPath::Available { stop, .. } = tt.emergency_stop() else {
        panic!("no emergency stop for Modbus TCP");
    };
    let deadline = std::time::Instant::now() + Duration::from_secs(1);
    let e = tokio::task::spawn_blocking(move || stop(deadline))
        .await
        .unwrap()
        .unwrap_err();
    assert!(e.contains("exception 0x04") && e.contains("`run`"), "{e}");
    hw.shutdown().await;
}

/// Modbus RTU's emergency stop writes its frames through a duplicate of the adapter's open
/// port (a second open is refused), with the adapter idle as if stuck.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rtu_emergency_stop_writes_on_the_open_port() {
    use northbench::device::EmergencyStopPath;
    let f = rtu_file();
    let (hw, client) = start_virtual(&f).await;
    let mut tt = ModbusTurntable::from_config(&client.turntable).unwrap();
    let EmergencyStopPath::Available { stop, describe } = tt.emergency_stop() else {
        panic!("no emergency stop for Modbus RTU");
    };
    assert!(describe.contains("modbus-rtu"), "{describe}");
    bounded(tt.command_rate(10.0, Direction::Cw)).await.unwrap();
    assert_eq!(hw.bench.target_dps(), 10.0);
    let mut other = ModbusTurntable::from_config(&client.turntable).unwrap();
    assert!(
        bounded(other.status()).await.is_err(),
        "second open refused"
    );
    let deadline = std::time::Instant::now() + Duration::from_secs(1);
    tokio::task::spawn_blocking(move || stop(deadline))
        .await
        .unwrap()
        .unwrap();
    common::wait_stopped(&hw.bench).await;
    // Dropping the adapter releases the port: it opens again. (The controller's answers to
    // the two emergency frames were never read; each may spoil one request, as a protocol
    // error, never as a refused open.)
    drop(tt);
    let mut again = ModbusTurntable::from_config(&client.turntable).unwrap();
    let mut ok = false;
    for _ in 0..3 {
        match bounded(again.status()).await {
            Ok(_) => {
                ok = true;
                break;
            }
            Err(e) => assert_eq!(e.kind(), ErrorKind::Protocol, "{e}"),
        }
    }
    assert!(ok, "the port did not work again");
    hw.shutdown().await;
}
