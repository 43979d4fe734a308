//! Device files: TOML describing which adapter drives the turntable and the RLG, and how.
//!
//! Every table denies unknown keys; units are in the key names. Any error (TOML syntax, a wrong
//! or missing key, an impossible frame layout, a missing register) is an
//! [`InputError`] with the file path, the line and the key. See `devices/*.toml` for commented
//! examples.
//!
//! One file per section: [`turntable`] (`[turntable]`, its Modbus map and serial templates),
//! [`rlg`] (`[rlg]`), [`frame`] (`[rlg.frame]`), [`sim`] (`[sim]`, `[faults]`),
//! [`instrument`] (`[instrument]`); this file loads, parses and validates the whole.

pub mod frame;
pub mod instrument;
pub mod rlg;
pub mod sim;
pub mod turntable;

pub use frame::{AngleField, CounterField, Endian, FrameLayout, SequenceField, StatusField};
pub use instrument::InstrumentConfig;
pub use rlg::{RlgConfig, RlgKind, SlcanConfig, SocketcanConfig};
pub use sim::{FaultConfig, SimClock, SimConfig};
pub use turntable::{
    Checksum, CommandTemplate, ModbusConfig, RegisterConfig, RegisterTable, RegisterType,
    SerialCommands, SerialTurntableConfig, TurntableConfig, TurntableKind, WordOrder,
    KNOWN_REGISTERS, REQUIRED_REGISTERS,
};

use super::SyncMode;
use crate::input::InputError;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The whole device file.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct DeviceFile {
    pub turntable: TurntableConfig,
    pub rlg: RlgConfig,
    /// Physics of the simulated bench (used by `sim` adapters and by `northbench virtual`).
    #[serde(default)]
    pub sim: SimConfig,
    /// Fault injection for the simulated bench.
    #[serde(default)]
    pub faults: FaultConfig,
    /// The instrument and site, for the sessions a recording writes. Optional: when absent,
    /// the `sim` table's values are used (simulated benches only).
    pub instrument: Option<InstrumentConfig>,
}

impl DeviceFile {
    /// Read and validate a device file.
    pub fn load(path: &Path) -> Result<DeviceFile, InputError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| InputError::file(path, format!("cannot read: {e}")))?;
        Self::parse(&text, path)
    }

    /// Parse and validate device-file text; `path` is only used in messages. A semantic
    /// problem is reported at the line where the TOML defines its key (or the closest
    /// enclosing key that is there).
    pub fn parse(text: &str, path: &Path) -> Result<DeviceFile, InputError> {
        let file: DeviceFile =
            toml::from_str(text).map_err(|e| InputError::from_toml(path, text, &e))?;
        file.validate().map_err(|(key, message)| InputError {
            file: path.to_path_buf(),
            line: key_line(text, &key),
            key: Some(key),
            message,
        })?;
        Ok(file)
    }

    /// Semantic checks: returns (dotted key, message) of the first problem.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let t = &self.turntable;
        let pos = |key: &str, v: f64| -> Result<(), (String, String)> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err((
                    key.to_string(),
                    format!("must be a positive number, got {v}"),
                ))
            }
        };
        pos("turntable.max_rate_dps", t.max_rate_dps)?;
        pos("turntable.max_accel_dps2", t.max_accel_dps2)?;
        pos("turntable.request_timeout_s", t.request_timeout_s)?;
        pos("turntable.rate_tolerance_dps", t.rate_tolerance_dps)?;
        pos("turntable.settle_timeout_s", t.settle_timeout_s)?;
        if !(t.reconnect_backoff_s.is_finite() && t.reconnect_backoff_s >= 0.0) {
            return Err((
                "turntable.reconnect_backoff_s".into(),
                "must be a non-negative number".into(),
            ));
        }
        match t.kind {
            TurntableKind::Sim => {}
            TurntableKind::ModbusTcp | TurntableKind::ModbusRtu => {
                let Some(m) = &t.modbus else {
                    return Err((
                        "turntable.modbus".into(),
                        format!(
                            "kind = \"{}\" needs a [turntable.modbus] table",
                            t.kind.as_str()
                        ),
                    ));
                };
                if t.kind == TurntableKind::ModbusTcp && m.address.is_none() {
                    return Err((
                        "turntable.modbus.address".into(),
                        "modbus-tcp needs `address = \"host:port\"`".into(),
                    ));
                }
                if t.kind == TurntableKind::ModbusRtu && m.path.is_none() {
                    return Err((
                        "turntable.modbus.path".into(),
                        "modbus-rtu needs `path` (the serial device)".into(),
                    ));
                }
                turntable::validate_registers(m)?;
            }
            TurntableKind::Serial => {
                let Some(s) = &t.serial else {
                    return Err((
                        "turntable.serial".into(),
                        "kind = \"serial\" needs a [turntable.serial] table".into(),
                    ));
                };
                if s.terminator.is_empty() {
                    return Err((
                        "turntable.serial.terminator".into(),
                        "must not be empty".into(),
                    ));
                }
                for (name, tpl) in [
                    ("identify", &s.commands.identify),
                    ("set_rate", &s.commands.set_rate),
                    ("stop", &s.commands.stop),
                    ("status", &s.commands.status),
                ] {
                    crate::device::turntable::serial_template::Template::parse(&tpl.send)
                        .map_err(|m| (format!("turntable.serial.commands.{name}.send"), m))?;
                    crate::device::turntable::serial_template::Template::parse(&tpl.expect)
                        .map_err(|m| (format!("turntable.serial.commands.{name}.expect"), m))?;
                }
            }
        }
        let r = &self.rlg;
        pos("rlg.sample_rate_hz", r.sample_rate_hz)?;
        pos("rlg.receive_timeout_s", r.receive_timeout_s)?;
        match r.kind {
            RlgKind::Sim => {}
            RlgKind::Slcan => {
                if r.slcan.is_none() {
                    return Err((
                        "rlg.slcan".into(),
                        "kind = \"slcan\" needs a [rlg.slcan] table".into(),
                    ));
                }
                if r.frame.is_none() {
                    return Err((
                        "rlg.frame".into(),
                        "kind = \"slcan\" needs a [rlg.frame] layout".into(),
                    ));
                }
            }
            RlgKind::Socketcan => {
                if r.socketcan.is_none() {
                    return Err((
                        "rlg.socketcan".into(),
                        "kind = \"socketcan\" needs a [rlg.socketcan] table".into(),
                    ));
                }
                if r.frame.is_none() {
                    return Err((
                        "rlg.frame".into(),
                        "kind = \"socketcan\" needs a [rlg.frame] layout".into(),
                    ));
                }
            }
        }
        if let Some(f) = &r.frame {
            f.validate()?;
            if r.sync == SyncMode::Latched
                && f.latched_angle.is_none()
                && !self
                    .turntable
                    .modbus
                    .as_ref()
                    .is_some_and(|m| m.registers.contains_key("capture_data"))
            {
                return Err((
                    "rlg.sync".into(),
                    "sync = \"latched\" needs [rlg.frame.latched_angle] or a Modbus capture buffer (capture_select + capture_data)".into(),
                ));
            }
        }
        let s = &self.sim;
        pos("sim.scale_arcsec_per_count", s.scale_arcsec_per_count)?;
        if !(s.arw_deg_per_sqrt_h.is_finite() && s.arw_deg_per_sqrt_h >= 0.0) {
            return Err(("sim.arw_deg_per_sqrt_h".into(), "must be ≥ 0".into()));
        }
        s.encoder
            .validate()
            .map_err(|m| ("sim.encoder".to_string(), m))?;
        if !(self.faults.jitter_max_s.is_finite() && self.faults.jitter_max_s >= 0.0) {
            return Err(("faults.jitter_max_s".into(), "must be ≥ 0".into()));
        }
        if let Some(d) = self.faults.disconnect_after_s {
            if !(d.is_finite() && d >= 0.0) {
                return Err(("faults.disconnect_after_s".into(), "must be ≥ 0".into()));
            }
        }
        if let Some(d) = self.faults.unresponsive_after_s {
            if !(d.is_finite() && d >= 0.0) {
                return Err(("faults.unresponsive_after_s".into(), "must be ≥ 0".into()));
            }
        }
        Ok(())
    }
}

/// 1-based line where the TOML document defines the dotted key `a.b.c` (its header or its
/// `key = …`), from the parser's spans; when the key itself is absent (a defaulted field), the
/// line of its deepest ancestor that is there. `None` if not even the first part is there.
fn key_line(text: &str, dotted: &str) -> Option<usize> {
    let doc = toml::de::DeTable::parse(text).ok()?;
    let mut table = doc.get_ref();
    let mut start = None;
    for part in dotted.split('.') {
        let Some((key, value)) = table.iter().find(|(k, _)| k.get_ref().as_ref() == part) else {
            break;
        };
        start = Some(key.span().start);
        match value.get_ref().as_table() {
            Some(t) => table = t,
            None => break,
        }
    }
    start.map(|s| text[..s.min(text.len())].matches('\n').count() + 1)
}

#[cfg(test)]
mod tests {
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
}
