//! Interop with Modbus implementations this project did not write: our client adapter against
//! a pymodbus server, our virtual turntable server against a pymodbus client and against
//! tokio-modbus's own client.
mod common;
use common::{bounded, load_edited, peer, require_pymodbus, start_virtual};
use northbench::device::turntable::modbus::{ModbusError, ModbusTurntable};
use northbench::device::{Direction, ErrorKind, Turntable};
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

struct Peer {
    child: std::process::Child,
    lines: mpsc::Receiver<String>,
}

impl Drop for Peer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn spawn_peer(script: &str, args: &[&str]) -> Peer {
    let mut child = Command::new("python3")
        .arg(peer(script))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("python3 runs");
    let out = child.stdout.take().unwrap();
    let (tx, lines) = mpsc::channel();
    std::thread::spawn(move || {
        for l in BufReader::new(out).lines().map_while(Result::ok) {
            if tx.send(l).is_err() {
                return;
            }
        }
    });
    Peer { child, lines }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn our_modbus_client_against_a_pymodbus_server() {
    require_pymodbus();
    let mut p = spawn_peer("modbus_server.py", &["--seconds", "30"]);
    let port_line = p
        .lines
        .recv_timeout(Duration::from_secs(20))
        .expect("peer prints its port");
    let port: u16 = port_line
        .strip_prefix("PORT ")
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    let addr = format!("127.0.0.1:{port}");
    let f = load_edited("virtual-modbus-tcp.toml", |t| {
        t.replace("127.0.0.1:15020", &addr)
    });
    let mut tt = ModbusTurntable::from_config(&f.turntable).unwrap();
    let id = bounded(tt.identify()).await.unwrap();
    assert_eq!(id.description, "pymodbus turntable peer");
    // Refused before sending.
    assert_eq!(
        bounded(tt.command_rate(20.5, Direction::Cw))
            .await
            .unwrap_err()
            .kind(),
        ErrorKind::LimitExceeded
    );
    bounded(tt.command_rate(5.0, Direction::Ccw)).await.unwrap();
    let st = bounded(tt.status()).await.unwrap();
    assert!((st.rate_dps + 5.0).abs() < 1e-9, "{st:?}");
    assert!(st.zero_pulse_seen);
    assert_eq!(st.faults, 0);
    tokio::time::sleep(Duration::from_millis(200)).await;
    let st2 = bounded(tt.status()).await.unwrap();
    let moved = (st.angle_deg - st2.angle_deg).rem_euclid(360.0);
    assert!(
        moved > 0.5 && moved < 5.0,
        "angle moved {moved} deg CCW in ~0.2 s at 5 deg/s"
    );
    bounded(tt.stop()).await.unwrap();

    // A register the peer does not have: its exception is reported with our register name.
    let mut f2 = f.turntable.clone();
    f2.modbus
        .as_mut()
        .unwrap()
        .registers
        .get_mut("faults")
        .unwrap()
        .address = 300;
    let mut tt2 = ModbusTurntable::from_config(&f2).unwrap();
    let e = bounded(tt2.status()).await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::DeviceFault);
    match e.downcast_ref::<ModbusError>() {
        Some(ModbusError::Exception { register, code, .. }) => {
            assert_eq!(register, "faults");
            assert_eq!(*code, tokio_modbus::ExceptionCode::IllegalDataAddress);
        }
        other => panic!("not a Modbus exception: {other:?} ({e})"),
    }

    // What the peer received: exactly our writes, in the documented encoding.
    drop(p.child.stdin.take());
    let mut writes = Vec::new();
    while let Ok(l) = p.lines.recv_timeout(Duration::from_secs(10)) {
        if l.starts_with("WRITE") {
            writes.push(l);
        }
    }
    // -5 deg/s × 1e4 = -50000 = 0xFFFF3CB0, high word first.
    assert_eq!(
        writes,
        vec![
            "WRITE 2 65535 15536",
            "WRITE 0 1",
            "WRITE 0 0",
            "WRITE 2 0 0"
        ]
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_pymodbus_client_against_our_virtual_turntable() {
    require_pymodbus();
    let f = load_edited("virtual-modbus-tcp.toml", |t| {
        t.replace("max_accel_dps2 = 10.0", "max_accel_dps2 = 100.0")
    });
    let (hw, _client) = start_virtual(&f).await;
    let addr = hw.endpoints.modbus_tcp.unwrap();
    let port = addr.port().to_string();
    let mut p = spawn_peer("modbus_client.py", &["127.0.0.1", &port]);
    let mut out = Vec::new();
    let deadline = std::time::Instant::now() + Duration::from_secs(40);
    while std::time::Instant::now() < deadline {
        match p.lines.recv_timeout(Duration::from_millis(200)) {
            Ok(l) => out.push(l),
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
            Err(mpsc::RecvTimeoutError::Timeout) => {}
        }
    }
    let status = p.child.wait().unwrap();
    let text = out.join("\n");
    assert!(status.success(), "pymodbus client failed:\n{text}");
    assert!(
        text.contains("IDENTITY northbench virtual turntable"),
        "{text}"
    );
    assert!(
        text.contains("UNMAPPED 2") && text.contains("OVER_LIMIT 3"),
        "{text}"
    );
    assert_eq!(out.last().map(String::as_str), Some("OK"));
    assert_eq!(
        hw.bench.target_dps(),
        0.0,
        "the client's run = 0 stopped the table"
    );
    hw.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tokio_modbus_client_against_our_virtual_turntable() {
    use tokio_modbus::client::{Reader, Writer};
    use tokio_modbus::ExceptionCode;
    let f = common::load("virtual-modbus-tcp.toml");
    let (hw, _client) = start_virtual(&f).await;
    let addr = hw.endpoints.modbus_tcp.unwrap();
    let mut ctx = bounded(tokio_modbus::client::tcp::connect_slave(
        addr,
        tokio_modbus::Slave(1),
    ))
    .await
    .unwrap();
    let ident = bounded(ctx.read_input_registers(10, 16))
        .await
        .unwrap()
        .unwrap();
    let bytes: Vec<u8> = ident
        .iter()
        .flat_map(|w| w.to_be_bytes())
        .take_while(|&b| b != 0)
        .collect();
    assert_eq!(
        String::from_utf8(bytes).unwrap(),
        "northbench virtual turntable"
    );
    // 7.5 deg/s CW = 75000 = 0x0001_24F8.
    bounded(ctx.write_multiple_registers(2, &[0x0001, 0x24F8]))
        .await
        .unwrap()
        .unwrap();
    bounded(ctx.write_single_register(0, 1))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(hw.bench.target_dps(), 7.5);
    assert_eq!(
        bounded(ctx.read_holding_registers(2, 2))
            .await
            .unwrap()
            .unwrap(),
        vec![0x0001, 0x24F8]
    );
    assert_eq!(
        bounded(ctx.read_input_registers(0, 126)).await.unwrap(),
        Err(ExceptionCode::IllegalDataValue)
    );
    assert_eq!(
        bounded(ctx.read_input_registers(50, 1)).await.unwrap(),
        Err(ExceptionCode::IllegalDataAddress)
    );
    // Half of a 32-bit register cannot be written.
    assert_eq!(
        bounded(ctx.write_single_register(3, 5)).await.unwrap(),
        Err(ExceptionCode::IllegalDataAddress)
    );
    // Beyond max_rate_dps: refused by the device too.
    assert_eq!(
        bounded(ctx.write_multiple_registers(2, &[0x0004, 0x93E0]))
            .await
            .unwrap(),
        Err(ExceptionCode::IllegalDataValue)
    );
    assert_eq!(hw.bench.target_dps(), 7.5);
    bounded(ctx.write_single_register(0, 0))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(hw.bench.target_dps(), 0.0);
    hw.shutdown().await;
}
