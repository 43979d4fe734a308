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

/// Every numeric key of a device file spelled out, so each has a line of its own.
const FULL_FILE: &str = r#"# every key
[turntable]
kind = "modbus-rtu"
max_rate_dps = 20.0
max_accel_dps2 = 5.0
request_timeout_s = 0.5
reconnect_attempts = 3
reconnect_backoff_s = 0.2
rate_tolerance_dps = 0.05
settle_timeout_s = 30.0

[turntable.modbus]
path = "/dev/ttyUSB0"
baud = 19200
parity = "even"
stop_bits = 1
data_bits = 8
slave_id = 17
zero_pulse_bit = 3

[turntable.modbus.registers]
run = { address = 0, type = "u16" }
rate_setpoint = { address = 2, type = "i32", scale = 0.0001 }
rate = { address = 0, type = "i32", scale = 0.0001, table = "input" }
angle = { address = 2, type = "u32", scale = 0.0000001, table = "input" }
status = { address = 4, type = "u16", table = "input" }

[rlg]
kind = "slcan"
sync = "latched"
sample_rate_hz = 1000.0
receive_timeout_s = 0.5

[rlg.slcan]
path = "/dev/ttyACM0"
baud = 115200
bitrate_code = 6

[rlg.frame]
can_id = 0x101
counter = { offset_byte = 0, width_bytes = 2, wrap_bits = 16 }
sequence = { offset_byte = 2, width_bytes = 1 }
latched_angle = { offset_byte = 4, width_bytes = 4, scale_deg_per_lsb = 8.381903171539307e-8 }

[sim]
latitude_deg = 28.2
tilt_deg = 30.0
azimuth_deg = 226.54
scale_arcsec_per_count = 0.466
arw_deg_per_sqrt_h = 0.0003
initial_angle_deg = 0.0

[faults]
jitter_max_s = 0.0
drop_every_n = 0

[instrument]
latitude_deg = 28.2
scale_factor_arcsec_per_pulse = 0.466
sensitive_axis_elevation_deg = 30.0
reference_azimuth_deg = 226.54
angle_random_walk_deg_per_sqrt_h = 0.0003
"#;

/// 1-based line of the first line of `text` that starts with `prefix`.
fn line_of(text: &str, prefix: &str) -> usize {
    text.lines()
        .position(|l| l.starts_with(prefix))
        .unwrap_or_else(|| panic!("no line starts with {prefix:?}"))
        + 1
}

/// Replace the line starting with `line_prefix` in FULL_FILE by `new_line`; the file must be
/// refused at that line, with `key`, and a message containing each of `says`.
fn refused(line_prefix: &str, new_line: &str, key: &str, says: &[&str]) {
    let line = line_of(FULL_FILE, line_prefix);
    let text: String = FULL_FILE
        .lines()
        .enumerate()
        .map(|(i, l)| if i + 1 == line { new_line } else { l })
        .collect::<Vec<_>>()
        .join("\n");
    let e = DeviceFile::parse(&text, Path::new("bench.toml"))
        .expect_err(&format!("`{new_line}` should be refused"));
    assert_eq!(e.file, Path::new("bench.toml"), "{e}");
    assert_eq!(e.line, Some(line), "`{new_line}`: {e}");
    assert_eq!(e.key.as_deref(), Some(key), "`{new_line}`: {e}");
    let shown = e.to_string();
    assert!(
        shown.starts_with(&format!("bench.toml:{line}: key `{key}`: ")),
        "{shown}"
    );
    for s in says {
        assert!(
            shown.contains(s),
            "`{new_line}`: {shown:?} should say {s:?}"
        );
    }
    assert!(shown.len() < 400, "a short message: {shown}");
}

#[test]
fn the_full_file_is_valid() {
    let f = DeviceFile::parse(FULL_FILE, Path::new("bench.toml")).unwrap();
    let m = f.turntable.modbus.unwrap();
    assert_eq!(m.framing().to_string(), "8E1");
    assert_eq!(m.slave_id, 17);
}

#[test]
fn tiny_and_huge_rates_are_refused_in_exponent_form() {
    refused(
        "sample_rate_hz",
        "sample_rate_hz = 1e-308",
        "rlg.sample_rate_hz",
        &["1e-308 Hz is outside the allowed range [1, 100000] Hz"],
    );
    refused(
        "sample_rate_hz",
        "sample_rate_hz = 1e308",
        "rlg.sample_rate_hz",
        &["1e308 Hz"],
    );
    refused(
        "max_rate_dps",
        "max_rate_dps = 1e300",
        "turntable.max_rate_dps",
        &["1e300 deg/s", "[0.001, 3600]"],
    );
}

#[test]
fn non_finite_values_are_refused() {
    refused(
        "azimuth_deg",
        "azimuth_deg = inf",
        "sim.azimuth_deg",
        &["inf is not a finite number", "[-360, 720] deg"],
    );
    refused(
        "latitude_deg = 28.2",
        "latitude_deg = nan",
        "sim.latitude_deg",
        &["NaN is not a finite number", "[-89, 89] deg"],
    );
    refused(
        "request_timeout_s",
        "request_timeout_s = -inf",
        "turntable.request_timeout_s",
        &["-inf is not a finite number", "s"],
    );
}

#[test]
fn serial_line_settings_out_of_range_are_refused() {
    refused(
        "baud = 19200",
        "baud = 0",
        "turntable.modbus.baud",
        &["0 bit/s is outside the allowed range [300, 4000000] bit/s"],
    );
    refused(
        "baud = 115200",
        "baud = 10000000",
        "rlg.slcan.baud",
        &["10000000 bit/s"],
    );
    refused(
        "bitrate_code",
        "bitrate_code = 9",
        "rlg.slcan.bitrate_code",
        &["Lawicel codes are 0..=8"],
    );
    refused(
        "stop_bits",
        "stop_bits = 3",
        "turntable.modbus.stop_bits",
        &["must be 1 or 2"],
    );
    refused(
        "data_bits",
        "data_bits = 7",
        "turntable.modbus.data_bits",
        &["8 is the only value"],
    );
    refused(
        "slave_id",
        "slave_id = 0",
        "turntable.modbus.slave_id",
        &["1..=247"],
    );
    refused(
        "zero_pulse_bit",
        "zero_pulse_bit = 16",
        "turntable.modbus.zero_pulse_bit",
        &["bits 0..=15"],
    );
}

#[test]
fn an_unknown_parity_names_its_line() {
    let line = line_of(FULL_FILE, "parity");
    let text = FULL_FILE.replace("parity = \"even\"", "parity = \"mark\"");
    let e = DeviceFile::parse(&text, Path::new("bench.toml")).unwrap_err();
    assert_eq!(e.line, Some(line), "{e}");
    assert_eq!(e.key.as_deref(), Some("parity"), "{e}");
}

#[test]
fn timeouts_and_tolerances_out_of_range_are_refused() {
    refused(
        "receive_timeout_s",
        "receive_timeout_s = 0.0015",
        "rlg.receive_timeout_s",
        &["shorter than two sample periods at 1000 Hz (0.002 s)"],
    );
    refused(
        "reconnect_backoff_s",
        "reconnect_backoff_s = -0.1",
        "turntable.reconnect_backoff_s",
        &["-0.1 s"],
    );
    refused(
        "reconnect_attempts",
        "reconnect_attempts = 1000",
        "turntable.reconnect_attempts",
        &["[0, 100] attempts"],
    );
    refused(
        "rate_tolerance_dps",
        "rate_tolerance_dps = 50.0",
        "turntable.rate_tolerance_dps",
        &["at most max_rate_dps"],
    );
    refused(
        "settle_timeout_s",
        "settle_timeout_s = 0.0",
        "turntable.settle_timeout_s",
        &["[0.1, 3600] s"],
    );
}

#[test]
fn physics_out_of_range_is_refused() {
    refused(
        "tilt_deg",
        "tilt_deg = 90.0",
        "sim.tilt_deg",
        &["[1, 89] deg"],
    );
    refused(
        "scale_arcsec_per_count",
        "scale_arcsec_per_count = 0.0",
        "sim.scale_arcsec_per_count",
        &["arcsec/count"],
    );
    refused(
        "arw_deg_per_sqrt_h",
        "arw_deg_per_sqrt_h = -1.0",
        "sim.arw_deg_per_sqrt_h",
        &["deg/sqrt(h)"],
    );
    refused(
        "jitter_max_s",
        "jitter_max_s = 1e9",
        "faults.jitter_max_s",
        &["1000000000 s is outside the allowed range [0, 10] s"],
    );
    refused(
        "drop_every_n",
        "drop_every_n = 1",
        "faults.drop_every_n",
        &["every frame would be dropped"],
    );
    let inst = line_of(FULL_FILE, "[instrument]");
    let lat = inst
        + FULL_FILE
            .lines()
            .skip(inst)
            .position(|l| l.starts_with("latitude_deg"))
            .unwrap()
        + 1;
    let text = FULL_FILE.replace(
        "[instrument]\nlatitude_deg = 28.2",
        "[instrument]\nlatitude_deg = 95.0",
    );
    let e = DeviceFile::parse(&text, Path::new("bench.toml")).unwrap_err();
    assert_eq!(e.key.as_deref(), Some("instrument.latitude_deg"), "{e}");
    assert_eq!(e.line, Some(lat), "{e}");
    refused(
        "sensitive_axis_elevation_deg",
        "sensitive_axis_elevation_deg = 0.0",
        "instrument.sensitive_axis_elevation_deg",
        &["[1, 89] deg"],
    );
}

#[test]
fn frame_and_register_values_out_of_range_are_refused() {
    refused(
        "latched_angle",
        "latched_angle = { offset_byte = 4, width_bytes = 4, scale_deg_per_lsb = 1e300 }",
        "rlg.frame.latched_angle.scale_deg_per_lsb",
        &["1e300 deg/LSB"],
    );
    refused(
        "sequence",
        "sequence = { offset_byte = 200, width_bytes = 1 }",
        "rlg.frame.sequence",
        &["beyond the 8 data bytes"],
    );
    refused(
        "counter",
        "counter = { offset_byte = 0, width_bytes = 9 }",
        "rlg.frame.counter",
        &["must be 1..=8"],
    );
    refused(
        "rate_setpoint",
        "rate_setpoint = { address = 2, type = \"i32\", scale = 1e-300 }",
        "turntable.modbus.registers.rate_setpoint",
        &["1e-300"],
    );
}

#[test]
fn a_modbus_tcp_address_needs_a_port() {
    let text = FULL_FILE
        .replace("kind = \"modbus-rtu\"", "kind = \"modbus-tcp\"")
        .replace("path = \"/dev/ttyUSB0\"", "address = \"controller.local\"");
    let e = DeviceFile::parse(&text, Path::new("bench.toml")).unwrap_err();
    assert_eq!(e.key.as_deref(), Some("turntable.modbus.address"), "{e}");
    assert_eq!(e.line, Some(line_of(&text, "address")), "{e}");
    assert!(e.message.contains("host:port"), "{e}");
}

#[test]
fn a_missing_table_is_reported_at_its_enclosing_table() {
    let text = FULL_FILE.replace("kind = \"slcan\"", "kind = \"replay\"");
    let e = DeviceFile::parse(&text, Path::new("bench.toml")).unwrap_err();
    assert_eq!(e.key.as_deref(), Some("rlg.replay"), "{e}");
    assert_eq!(e.line, Some(line_of(&text, "[rlg]")), "{e}");
}

const REPLAY_FILE: &str = r#"[turntable]
kind = "replay"
max_rate_dps = 20.0
max_accel_dps2 = 10.0

[turntable.replay]
path = "run-01/turntable.log"

[rlg]
kind = "replay"
sync = "latched"

[rlg.replay]
path = "run-01/rlg.candump.log"

[rlg.frame]
can_id = 0x101
counter = { offset_byte = 0, width_bytes = 2, wrap_bits = 16 }
sequence = { offset_byte = 2, width_bytes = 1 }
latched_angle = { offset_byte = 4, width_bytes = 4, scale_deg_per_lsb = 8.381903171539307e-8 }
"#;

/// A directory with a device file and its replay logs; returns (dir, device file path).
fn replay_dir(candump: &str, turntable: &str) -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("run-01")).unwrap();
    std::fs::write(dir.path().join("run-01/rlg.candump.log"), candump).unwrap();
    std::fs::write(dir.path().join("run-01/turntable.log"), turntable).unwrap();
    let p = dir.path().join("replay.toml");
    std::fs::write(&p, REPLAY_FILE).unwrap();
    (dir, p)
}

const GOOD_CANDUMP: &str = "(1700000000.000000) can0 101#0000000100000000\n\
                            (1700000000.001000) can0 101#0100010100000000\n";
const GOOD_TT_LOG: &str = "status 0.0 0.0 0 0\n";

#[test]
fn replay_paths_are_relative_to_the_device_file() {
    let (dir, p) = replay_dir(GOOD_CANDUMP, GOOD_TT_LOG);
    let f = DeviceFile::load(&p).unwrap();
    assert_eq!(
        f.rlg.replay.unwrap().path,
        dir.path().join("run-01/rlg.candump.log")
    );
    assert_eq!(
        f.turntable.replay.unwrap().path,
        dir.path().join("run-01/turntable.log")
    );
}

#[test]
fn a_missing_log_is_reported_at_the_path_key() {
    let (dir, p) = replay_dir(GOOD_CANDUMP, GOOD_TT_LOG);
    std::fs::remove_file(dir.path().join("run-01/rlg.candump.log")).unwrap();
    let e = DeviceFile::load(&p).unwrap_err();
    assert_eq!(e.file, p);
    assert_eq!(e.key.as_deref(), Some("rlg.replay.path"));
    assert_eq!(e.line, Some(line_of(REPLAY_FILE, "[rlg.replay]") + 1));
    assert!(e.message.contains("cannot read"), "{e}");
    assert!(e.message.contains("rlg.candump.log"), "{e}");
}

#[test]
fn a_bad_log_line_is_reported_at_the_log_line() {
    let bad = format!("{GOOD_CANDUMP}(0.5) can0 101#00\n");
    let (dir, p) = replay_dir(&bad, GOOD_TT_LOG);
    let e = DeviceFile::load(&p).unwrap_err();
    assert_eq!(e.file, dir.path().join("run-01/rlg.candump.log"));
    assert_eq!(e.line, Some(3));
    assert!(e.message.contains("six decimals"), "{e}");

    let (dir, p) = replay_dir(GOOD_CANDUMP, "status 0.0 0.0 0 0\nstatus fast\n");
    let e = DeviceFile::load(&p).unwrap_err();
    assert_eq!(e.file, dir.path().join("run-01/turntable.log"));
    assert_eq!(e.line, Some(2));
}

#[test]
fn a_log_without_the_rlg_identifier_is_refused() {
    let other = "(1700000000.000000) can0 102#0000000100000000\n";
    let (_dir, p) = replay_dir(other, GOOD_TT_LOG);
    let e = DeviceFile::load(&p).unwrap_err();
    assert_eq!(e.key.as_deref(), Some("rlg.frame.can_id"));
    assert_eq!(e.line, Some(line_of(REPLAY_FILE, "can_id")));
    assert!(e.message.contains("0x102 (1 frames)"), "{e}");
}

#[test]
fn a_replayed_rlg_cannot_drive_the_simulated_table() {
    let text = REPLAY_FILE.replacen("kind = \"replay\"", "kind = \"sim\"", 1);
    let e = DeviceFile::parse(&text, Path::new("r.toml")).unwrap_err();
    assert_eq!(e.key.as_deref(), Some("rlg.kind"));
    assert_eq!(e.line, Some(line_of(&text, "kind = \"replay\"")));
    assert!(e.message.contains("turntable.kind = \"replay\""), "{e}");
}
