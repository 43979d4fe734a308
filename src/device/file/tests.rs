//! Device-file loading and validation: every kind of bad value is refused with the file, the
//! line and the key.

use super::*;
use proptest::prelude::*;

pub(crate) const SLCAN_FILE: &str = r#"
[turntable]
kind = "sim"
max_rate_dps = 20.0
max_accel_dps2 = 5.0

[rlg]
kind = "slcan"
sync = "latched"

[rlg.slcan]
path = "/tmp/x"

[rlg.frame]
can_id = 0x101
counter = { offset_byte = 0, width_bytes = 2, wrap_bits = 16 }
sequence = { offset_byte = 2, width_bytes = 1 }
latched_angle = { offset_byte = 4, width_bytes = 4, scale_deg_per_lsb = 8.381903171539307e-8 }
"#;

fn parse(s: &str) -> Result<DeviceFile, InputError> {
    DeviceFile::parse(s, Path::new("dev.toml"))
}

#[test]
fn parses_valid() {
    let f = parse(SLCAN_FILE).unwrap();
    assert_eq!(f.rlg.kind, RlgKind::Slcan);
    assert_eq!(f.rlg.frame.unwrap().counter_bits(), 16);
}

#[test]
fn unknown_key_reports_file_line_key() {
    let s = SLCAN_FILE.replace(
        "max_accel_dps2 = 5.0",
        "max_accel_dps2 = 5.0\nmax_speed = 3",
    );
    let e = parse(&s).unwrap_err();
    assert_eq!(e.line, Some(6));
    assert_eq!(e.key.as_deref(), Some("max_speed"));
    let msg = e.to_string();
    assert!(msg.starts_with("dev.toml:6:"), "{msg}");
    assert!(msg.contains("unknown field"), "{msg}");
}

#[test]
fn field_beyond_eight_bytes() {
    let s = SLCAN_FILE.replace(
        "offset_byte = 4, width_bytes = 4",
        "offset_byte = 6, width_bytes = 4",
    );
    let e = parse(&s).unwrap_err();
    assert_eq!(e.key.as_deref(), Some("rlg.frame.latched_angle"));
    assert_eq!(e.line, Some(18));
    assert!(
        e.message.contains("beyond the 8 data bytes"),
        "{}",
        e.message
    );
}

#[test]
fn overlapping_fields() {
    let s = SLCAN_FILE.replace(
        "sequence = { offset_byte = 2",
        "sequence = { offset_byte = 1",
    );
    let e = parse(&s).unwrap_err();
    assert_eq!(e.key.as_deref(), Some("rlg.frame.sequence"));
    assert_eq!(e.line, Some(17));
    assert!(e.message.contains("overlap"), "{}", e.message);
}

#[test]
fn missing_register() {
    let s = r#"
[turntable]
kind = "modbus-tcp"
max_rate_dps = 20.0
max_accel_dps2 = 5.0
[turntable.modbus]
address = "127.0.0.1:1502"
[turntable.modbus.registers]
run = { address = 0, type = "u16" }
rate_setpoint = { address = 2, type = "i32", scale = 0.001 }
rate = { address = 10, type = "i32", scale = 0.001, table = "input" }
angle = { address = 12, type = "u32", scale = 0.0001, table = "input" }
[rlg]
kind = "sim"
sync = "timestamped"
"#;
    let e = parse(s).unwrap_err();
    assert_eq!(e.key.as_deref(), Some("turntable.modbus.registers"));
    assert_eq!(e.line, Some(8));
    assert!(
        e.message.contains("missing register `status`"),
        "{}",
        e.message
    );
}

#[test]
fn standard_id_too_large() {
    let s = SLCAN_FILE.replace("can_id = 0x101", "can_id = 0x800");
    let e = parse(&s).unwrap_err();
    assert_eq!(e.key.as_deref(), Some("rlg.frame.can_id"));
    assert_eq!(e.line, Some(15));
}

#[test]
fn wrong_type_has_line() {
    let s = SLCAN_FILE.replace("max_rate_dps = 20.0", "max_rate_dps = \"fast\"");
    let e = parse(&s).unwrap_err();
    assert_eq!(e.line, Some(4));
    assert_eq!(e.key.as_deref(), Some("max_rate_dps"));
}

proptest! {
    #[test]
    fn arbitrary_text_never_panics(s in "\\PC{0,400}") {
        let _ = parse(&s);
    }

    #[test]
    fn mutated_file_never_panics(pos in 0usize..600, junk in "[\\[\\]={}\"0-9a-z_. \n,#-]{0,12}") {
        let mut s = SLCAN_FILE.to_string();
        let p = pos.min(s.len());
        let p = (0..=p).rev().find(|&i| s.is_char_boundary(i)).unwrap_or(0);
        s.insert_str(p, &junk);
        if let Err(e) = parse(&s) {
            prop_assert!(e.key.as_deref() != Some(""));
        }
    }
}
