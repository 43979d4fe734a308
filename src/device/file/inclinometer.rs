//! `[inclinometer]`: a two-axis inclinometer on the turntable's base, read before and after
//! every run for the lean of the table axis (the session's `[tilt]`, source `"inclinometer"`).
//!
//! Convention: the inclinometer sits on the base (the part that carries the encoder's read
//! head), not on the turning platter. A reading `(x, y)` in arcsec means the axis leans by
//! `√(x² + y²)` towards the inclinometer's `+x` axis rotated by `atan2(y, x)` towards `+y`;
//! its `+x` axis points towards encoder angle `x_axis_toward_encoder_deg` and `+y` 90° from it,
//! in the α (CW seen from above, encoder-increasing) sense or against it as `y_axis` says (a
//! sensor's axes seen from above are often the mirror of the α sense).

use super::turntable::{default_baud, default_stop_bits, CommandTemplate, Parity, RegisterConfig};
use super::turntable::{RegisterType, SerialFraming};
use serde::{Deserialize, Serialize};

/// How the inclinometer is reached.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum InclinometerKind {
    /// The simulated bench's lean (`[sim] level_tilt_*`), read in the mounting's frame.
    Sim,
    ModbusTcp,
    ModbusRtu,
    /// An ASCII query/response protocol on a serial line.
    Serial,
}

impl InclinometerKind {
    pub fn as_str(self) -> &'static str {
        match self {
            InclinometerKind::Sim => "sim",
            InclinometerKind::ModbusTcp => "modbus-tcp",
            InclinometerKind::ModbusRtu => "modbus-rtu",
            InclinometerKind::Serial => "serial",
        }
    }
}

/// Which way the inclinometer's `+y` axis lies from its `+x` axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum YAxis {
    /// 90° from `+x` in the α sense (CW seen from above).
    Alpha,
    /// 90° from `+x` against the α sense (CCW seen from above).
    AgainstAlpha,
}

/// The `[inclinometer]` table.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct InclinometerConfig {
    pub kind: InclinometerKind,
    /// Encoder angle (deg, α sense from the encoder zero) its `+x` axis points towards.
    pub x_axis_toward_encoder_deg: f64,
    /// Where its `+y` axis lies: `"alpha"` or `"against-alpha"` (no default: a mirror-image
    /// mounting would compensate the y part of the lean with the wrong sign).
    pub y_axis: YAxis,
    /// Most the lean may change between the readings before and after a run, arcsec; a
    /// larger change (the bench settled or was knocked during the run) is an integrity event.
    pub max_change_arcsec: f64,
    /// Readings averaged into one measurement (default 5).
    #[serde(default = "default_readings")]
    pub readings: u32,
    /// A request unanswered this long fails, s (default 1).
    #[serde(default = "default_timeout_s")]
    pub request_timeout_s: f64,
    pub modbus: Option<InclinometerModbusConfig>,
    pub serial: Option<InclinometerSerialConfig>,
}

fn default_readings() -> u32 {
    5
}
fn default_timeout_s() -> f64 {
    1.0
}

/// `[inclinometer.modbus]`: its own link (not the turntable's) and its registers.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct InclinometerModbusConfig {
    /// `host:port` for `modbus-tcp`.
    pub address: Option<String>,
    /// Serial device for `modbus-rtu`.
    pub path: Option<String>,
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// `modbus-rtu`: parity (default `"even"`, the Modbus serial-line default).
    #[serde(default = "even")]
    pub parity: Parity,
    #[serde(default = "default_stop_bits")]
    pub stop_bits: u8,
    /// `modbus-rtu`: 8 is the only value RTU allows.
    #[serde(default = "eight")]
    pub data_bits: u8,
    #[serde(default = "one_u8")]
    pub slave_id: u8,
    pub registers: InclinometerRegisters,
}

fn even() -> Parity {
    Parity::Even
}
fn none() -> Parity {
    Parity::None
}
fn eight() -> u8 {
    8
}
fn one_u8() -> u8 {
    1
}

impl InclinometerModbusConfig {
    pub fn framing(&self) -> SerialFraming {
        SerialFraming {
            data_bits: self.data_bits,
            parity: self.parity,
            stop_bits: self.stop_bits,
        }
    }
}

/// The inclinometer's registers; `scale` makes arcsec (raw × scale).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct InclinometerRegisters {
    pub x_arcsec: RegisterConfig,
    pub y_arcsec: RegisterConfig,
    /// Optional `type = "string"` identification.
    pub identity: Option<RegisterConfig>,
}

impl InclinometerRegisters {
    /// `(name, register)` of each register in the map.
    pub fn named(&self) -> Vec<(&'static str, &RegisterConfig)> {
        let mut v = vec![("x_arcsec", &self.x_arcsec), ("y_arcsec", &self.y_arcsec)];
        if let Some(i) = &self.identity {
            v.push(("identity", i));
        }
        v
    }
}

/// `[inclinometer.serial]`: an ASCII query/response protocol.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct InclinometerSerialConfig {
    pub path: String,
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// Parity (default `"none"`: 8N1).
    #[serde(default = "none")]
    pub parity: Parity,
    #[serde(default = "default_stop_bits")]
    pub stop_bits: u8,
    /// 7 or 8 (default 8).
    #[serde(default = "eight")]
    pub data_bits: u8,
    /// Appended to each query and ends each response (default `"\r\n"`).
    #[serde(default = "crlf")]
    pub terminator: String,
    /// The query: `expect` captures `{x_arcsec}` and `{y_arcsec}`, or `{x_deg}` and
    /// `{y_deg}`; `{_}` captures and ignores.
    pub read: CommandTemplate,
    /// Optional identification query: `expect` captures `{id}`.
    pub identify: Option<CommandTemplate>,
}

fn crlf() -> String {
    "\r\n".into()
}

impl InclinometerSerialConfig {
    pub fn framing(&self) -> SerialFraming {
        SerialFraming {
            data_bits: self.data_bits,
            parity: self.parity,
            stop_bits: self.stop_bits,
        }
    }
}

/// The `[inclinometer.modbus.registers]` checks: (dotted key, message) of the first problem.
pub(super) fn validate_registers(r: &InclinometerRegisters) -> Result<(), (String, String)> {
    let named = r.named();
    for &(name, reg) in &named {
        let key = format!("inclinometer.modbus.registers.{name}");
        let is_string = reg.ty == RegisterType::String;
        if (name == "identity") != is_string {
            return Err((
                key,
                if is_string {
                    "only `identity` may be a string".into()
                } else {
                    "identity must have type = \"string\"".into()
                },
            ));
        }
        if reg.count == 0 || (!is_string && reg.count != 1) {
            return Err((
                key,
                "count must be 1 for this register (≥ 1 for identity)".into(),
            ));
        }
        if !(1e-12..=1e12).contains(&reg.scale.abs()) {
            return Err((
                key,
                "|scale| must be in [1e-12, 1e12] (arcsec = raw × scale)".into(),
            ));
        }
        if u32::from(reg.address) + reg.span_words() > 0x1_0000 {
            return Err((key, "register block runs past address 65535".into()));
        }
        if reg.span_words() > 125 {
            return Err((key, "a Modbus read takes at most 125 registers".into()));
        }
    }
    for (i, &(an, a)) in named.iter().enumerate() {
        for &(bn, b) in &named[i + 1..] {
            let (a0, a1) = (u32::from(a.address), u32::from(a.address) + a.span_words());
            let (b0, b1) = (u32::from(b.address), u32::from(b.address) + b.span_words());
            if a.table == b.table && a0 < b1 && b0 < a1 {
                return Err((
                    format!("inclinometer.modbus.registers.{bn}"),
                    format!("registers {b0}..{b1} overlap `{an}` ({a0}..{a1})"),
                ));
            }
        }
    }
    Ok(())
}
