//! Every shipped device file parses; bad files give file, line and key.
mod common;
use northbench::device::file::{DeviceFile, RlgKind, TurntableKind};
use std::io::Write;

#[test]
fn all_shipped_device_files_parse() {
    let mut n = 0;
    for e in std::fs::read_dir(common::devices_dir()).unwrap() {
        let p = e.unwrap().path();
        if p.extension().and_then(|x| x.to_str()) == Some("toml") {
            DeviceFile::load(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            n += 1;
        }
    }
    assert_eq!(
        n, 8,
        "the six device files of issue 4, the replay example and the tilted bench"
    );
    let f = common::load("virtual-modbus-tcp.toml");
    assert_eq!(f.turntable.kind, TurntableKind::ModbusTcp);
    assert_eq!(f.rlg.kind, RlgKind::Slcan);
    let f = common::load("socketcan-rlg.toml");
    assert!(f.rlg.frame.unwrap().extended);
}

#[test]
fn error_names_file_line_and_key() {
    let good =
        std::fs::read_to_string(common::devices_dir().join("virtual-modbus-tcp.toml")).unwrap();
    let bad = good.replace("slave_id = 1", "slave_id = 1\nslave_name = \"x\"");
    let mut tf = tempfile::Builder::new().suffix(".toml").tempfile().unwrap();
    tf.write_all(bad.as_bytes()).unwrap();
    let e = DeviceFile::load(tf.path()).unwrap_err();
    let line = bad
        .lines()
        .position(|l| l.starts_with("slave_name"))
        .unwrap()
        + 1;
    let msg = e.to_string();
    assert!(
        msg.starts_with(&format!("{}:{line}:", tf.path().display())),
        "{msg}"
    );
    assert!(msg.contains("slave_name"), "{msg}");

    // Missing register.
    let bad = good.replace(
        "status         = { address = 4, type = \"u16\", table = \"input\" }\n",
        "",
    );
    let e = DeviceFile::parse(&bad, std::path::Path::new("x.toml")).unwrap_err();
    assert!(e.message.contains("missing register `status`"), "{e}");
    assert_eq!(e.key.as_deref(), Some("turntable.modbus.registers"));

    // Capture block beyond 125 registers.
    let bad = good.replace("count = 62", "count = 63");
    let e = DeviceFile::parse(&bad, std::path::Path::new("x.toml")).unwrap_err();
    assert!(e.message.contains("at most 125"), "{e}");
    assert_eq!(
        e.key.as_deref(),
        Some("turntable.modbus.registers.capture_data")
    );
    assert!(e.line.is_some());
}
