//! What the Modbus adapter says when the link is wrong, over real sockets and a real pty: a
//! controller that was never reachable is "cannot connect" (not "lost after N reconnects"),
//! bytes that make no Modbus reply are a garbled answer (Protocol), not "no answer", and the
//! RTU line gets the framing the device file asks for.
mod common;
use common::bounded;
use northbench::device::file::DeviceFile;
use northbench::device::turntable::modbus::ModbusTurntable;
use northbench::device::{ErrorKind, Turntable};
use std::io::{Read, Write};
use std::net::TcpListener;
use std::time::Duration;

/// The virtual Modbus TCP device file aimed at `port`, with short timeouts.
fn tcp_file(port: u16) -> DeviceFile {
    common::load_edited("virtual-modbus-tcp.toml", |t| {
        t.replace("127.0.0.1:15020", &format!("127.0.0.1:{port}"))
            .replace("request_timeout_s = 2.0", "request_timeout_s = 1.0")
            .replace("reconnect_attempts = 3", "reconnect_attempts = 2")
            .replace("reconnect_backoff_s = 0.1", "reconnect_backoff_s = 0.01")
    })
}

/// A fake controller: accepts connections and answers every request with `reply` (or
/// nothing, when empty), keeping the connection open.
fn fake_controller(reply: &'static [u8]) -> u16 {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = l.local_addr().unwrap().port();
    std::thread::spawn(move || {
        for s in l.incoming() {
            let Ok(mut s) = s else { return };
            std::thread::spawn(move || {
                let mut buf = [0u8; 260];
                while let Ok(n) = s.read(&mut buf) {
                    if n == 0 {
                        return;
                    }
                    if !reply.is_empty() && s.write_all(reply).is_err() {
                        return;
                    }
                }
            });
        }
    });
    port
}

async fn status_error(port: u16) -> (ErrorKind, String) {
    let f = tcp_file(port);
    let mut t = ModbusTurntable::from_config(&f.turntable).unwrap();
    let e = bounded(t.status()).await.unwrap_err();
    (e.kind(), e.to_string())
}

#[tokio::test]
async fn a_controller_never_reached_is_cannot_connect() {
    let port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let (kind, msg) = status_error(port).await;
    assert_eq!(kind, ErrorKind::Disconnected, "{msg}");
    assert!(
        msg.contains(&format!(
            "cannot connect to tcp://127.0.0.1:{port} (2 attempt(s))"
        )),
        "{msg}"
    );
    assert!(!msg.contains("lost"), "{msg}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_is_a_garbled_answer_not_no_answer() {
    // Under load: the garbage must still be told from silence within the request timeout.
    let _hogs = common::cpu_hog::CpuHog::start();
    // Not Modbus at all: read as a header, it promises 12080 bytes more that never come; the
    // request times out, but bytes did come.
    let (kind, msg) = status_error(fake_controller(b"HTTP/1.1 400 Bad Request\r\n\r\n")).await;
    assert_eq!(kind, ErrorKind::Protocol, "{msg}");
    assert!(msg.contains("garbled answer"), "{msg}");
    assert!(msg.contains("28 byte(s)"), "{msg}");
    assert!(
        msg.contains("(first: 48 54 54 50"),
        "the bytes received: {msg}"
    );
    assert!(!msg.contains("no answer"), "{msg}");

    // A header the codec refuses outright (length 0).
    let (kind, msg) = status_error(fake_controller(&[0, 1, 0, 0, 0, 0, 1])).await;
    assert_eq!(kind, ErrorKind::Protocol, "{msg}");
    assert!(msg.contains("garbled answer"), "{msg}");
    assert!(msg.contains("Invalid data length"), "{msg}");

    // Silence is still no answer.
    let (kind, msg) = status_error(fake_controller(b"")).await;
    assert_eq!(kind, ErrorKind::Timeout, "{msg}");
    assert!(msg.contains("no answer within"), "{msg}");
}

#[tokio::test]
async fn the_rtu_line_gets_the_framing_of_the_device_file() {
    // A pty keeps the stop and data bits it is set to (Linux ptys clear PARENB whatever is
    // asked, so parity is checked where it is mapped: device::turntable::serial's tests).
    use tokio_serial::{DataBits, SerialPort, SerialStream, StopBits};
    let (_master, slave) = SerialStream::pair().unwrap();
    let pty = slave.name().unwrap();
    let default_file = common::load_edited("modbus-turntable.toml", |t| {
        t.replace("/dev/ttyUSB0", &pty)
            .replace("parity = \"even\"", "")
            .replace("stop_bits = 1\n", "")
    });
    let m = default_file.turntable.modbus.as_ref().unwrap();
    assert_eq!(m.framing().to_string(), "8E1", "the default");
    let two = common::load_edited("modbus-turntable.toml", |t| {
        t.replace("/dev/ttyUSB0", &pty)
            .replace("parity = \"even\"", "parity = \"none\"")
            .replace("stop_bits = 1", "stop_bits = 2")
    });
    assert_eq!(
        two.turntable.modbus.as_ref().unwrap().framing().to_string(),
        "8N2"
    );
    for (file, stop) in [(&two, StopBits::Two), (&default_file, StopBits::One)] {
        let mut t = ModbusTurntable::from_config(&file.turntable).unwrap();
        bounded(t.connect()).await.unwrap();
        assert_eq!(slave.stop_bits().unwrap(), stop);
        assert_eq!(slave.data_bits().unwrap(), DataBits::Eight);
        drop(t);
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}
