//! `[turntable]`: which adapter drives the table, its limits and timeouts, and the Modbus
//! register map or serial command templates (with the serial line's framing), or the
//! turntable log a `replay` table answers from.

use crate::device::TurntableLimits;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum TurntableKind {
    Sim,
    ModbusTcp,
    ModbusRtu,
    Serial,
    /// Answers from a recorded turntable log (`[turntable.replay]`), nothing moves.
    Replay,
}

impl TurntableKind {
    pub fn as_str(self) -> &'static str {
        match self {
            TurntableKind::Sim => "sim",
            TurntableKind::ModbusTcp => "modbus-tcp",
            TurntableKind::ModbusRtu => "modbus-rtu",
            TurntableKind::Serial => "serial",
            TurntableKind::Replay => "replay",
        }
    }
}

fn default_request_timeout_s() -> f64 {
    0.5
}
fn default_reconnect_attempts() -> u32 {
    3
}
fn default_reconnect_backoff_s() -> f64 {
    0.2
}
fn default_rate_tolerance_dps() -> f64 {
    0.05
}
fn default_settle_timeout_s() -> f64 {
    30.0
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TurntableConfig {
    pub kind: TurntableKind,
    /// Largest rate magnitude the table may be commanded to, deg/s.
    pub max_rate_dps: f64,
    /// Largest angular acceleration, deg/s².
    pub max_accel_dps2: f64,
    /// Every request is abandoned after this long, s.
    #[serde(default = "default_request_timeout_s")]
    pub request_timeout_s: f64,
    /// Reconnect attempts after a lost link before giving up (`Disconnected`).
    #[serde(default = "default_reconnect_attempts")]
    pub reconnect_attempts: u32,
    /// Wait before the first reconnect attempt, doubled for each further one, s.
    #[serde(default = "default_reconnect_backoff_s")]
    pub reconnect_backoff_s: f64,
    /// The commanded rate counts as reached within this, deg/s.
    #[serde(default = "default_rate_tolerance_dps")]
    pub rate_tolerance_dps: f64,
    /// If the rate is not reached this long after the ramp should have ended: stall, s.
    #[serde(default = "default_settle_timeout_s")]
    pub settle_timeout_s: f64,
    pub modbus: Option<ModbusConfig>,
    pub serial: Option<SerialTurntableConfig>,
    /// `replay` kind: the turntable log to answer from.
    pub replay: Option<ReplayTurntableConfig>,
}

/// `[turntable.replay]`: a turntable log (`turntable.log` of a recorded session, one answer a
/// line) that a `replay` table answers from, in order.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayTurntableConfig {
    /// The log; a relative path is relative to the device file's directory.
    pub path: std::path::PathBuf,
}

/// Parity of a serial line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Parity {
    None,
    Even,
    Odd,
}

impl Parity {
    pub fn as_str(self) -> &'static str {
        match self {
            Parity::None => "none",
            Parity::Even => "even",
            Parity::Odd => "odd",
        }
    }
}

/// How a serial line frames a character: data bits, parity, stop bits (`8E1`, `8N1`, `7E1`…).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SerialFraming {
    pub data_bits: u8,
    pub parity: Parity,
    pub stop_bits: u8,
}

impl std::fmt::Display for SerialFraming {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let p = match self.parity {
            Parity::None => 'N',
            Parity::Even => 'E',
            Parity::Odd => 'O',
        };
        write!(f, "{}{p}{}", self.data_bits, self.stop_bits)
    }
}

impl TurntableConfig {
    pub fn limits(&self) -> TurntableLimits {
        TurntableLimits {
            max_rate_dps: self.max_rate_dps,
            max_accel_dps2: self.max_accel_dps2,
        }
    }
}

/// Modbus link and register map.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ModbusConfig {
    /// `host:port` for `modbus-tcp`.
    pub address: Option<String>,
    /// Serial device for `modbus-rtu`.
    pub path: Option<String>,
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// `modbus-rtu`: parity of the line (default `"even"`: 8E1, the Modbus serial-line
    /// specification's default, which a controller out of the box is set to).
    #[serde(default = "default_modbus_parity")]
    pub parity: Parity,
    /// `modbus-rtu`: stop bits, 1 or 2 (default 1).
    #[serde(default = "default_stop_bits")]
    pub stop_bits: u8,
    /// `modbus-rtu`: data bits; RTU frames carry 8-bit bytes, so 8 (the default) is the only
    /// value accepted.
    #[serde(default = "default_data_bits")]
    pub data_bits: u8,
    #[serde(default = "default_slave_id")]
    pub slave_id: u8,
    /// Bit of the `status` register that is set once the zero pulse has been seen.
    #[serde(default)]
    pub zero_pulse_bit: u8,
    /// Register map, by name. Required: `run`, `rate_setpoint`, `rate`, `angle`, `status`.
    /// Optional: `faults`, `identity`, `accel_setpoint` (deg/s², written by
    /// `set_acceleration`), `capture_select` + `capture_data`.
    pub registers: BTreeMap<String, RegisterConfig>,
}

impl ModbusConfig {
    /// The serial framing of a `modbus-rtu` line.
    pub fn framing(&self) -> SerialFraming {
        SerialFraming {
            data_bits: self.data_bits,
            parity: self.parity,
            stop_bits: self.stop_bits,
        }
    }
}

/// Default serial baud rate (Modbus RTU, serial turntable, SLCAN), bit/s.
pub(super) fn default_baud() -> u32 {
    115_200
}
fn default_modbus_parity() -> Parity {
    Parity::Even
}
fn default_serial_parity() -> Parity {
    Parity::None
}
pub(super) fn default_stop_bits() -> u8 {
    1
}
fn default_data_bits() -> u8 {
    8
}
fn default_slave_id() -> u8 {
    1
}

/// Names of the registers the Modbus adapter needs.
pub const REQUIRED_REGISTERS: [&str; 5] = ["run", "rate_setpoint", "rate", "angle", "status"];
/// Names of the registers the Modbus adapter can use.
pub const KNOWN_REGISTERS: [&str; 10] = [
    "run",
    "rate_setpoint",
    "accel_setpoint",
    "rate",
    "angle",
    "status",
    "faults",
    "identity",
    "capture_select",
    "capture_data",
];

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum RegisterType {
    U16,
    I16,
    U32,
    I32,
    F32,
    /// ASCII, two characters a register, high byte first; `count` registers.
    String,
}

impl RegisterType {
    /// Registers one value takes.
    pub fn words(self) -> u16 {
        match self {
            RegisterType::U16 | RegisterType::I16 | RegisterType::String => 1,
            RegisterType::U32 | RegisterType::I32 | RegisterType::F32 => 2,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum WordOrder {
    /// High word at the lower address.
    #[default]
    Big,
    Little,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum RegisterTable {
    #[default]
    Holding,
    Input,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RegisterConfig {
    pub address: u16,
    #[serde(rename = "type")]
    pub ty: RegisterType,
    /// Physical value = raw × scale (deg, deg/s; 1 for flags).
    #[serde(default = "one")]
    pub scale: f64,
    #[serde(default)]
    pub word_order: WordOrder,
    #[serde(default)]
    pub table: RegisterTable,
    /// Number of values (registers for `string`; angles for `capture_data`).
    #[serde(default = "one_u16")]
    pub count: u16,
}

fn one() -> f64 {
    1.0
}
fn one_u16() -> u16 {
    1
}

impl RegisterConfig {
    /// Registers this entry spans.
    pub fn span_words(&self) -> u32 {
        u32::from(self.ty.words()) * u32::from(self.count)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Checksum {
    #[default]
    None,
    /// XOR of all bytes of the message, two upper-case hex digits after `checksum_separator`.
    Xor8,
    /// Sum modulo 256 of all bytes of the message, likewise.
    Sum8,
}

/// Serial ASCII turntable protocol.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SerialTurntableConfig {
    pub path: String,
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// Parity of the line (default `"none"`: 8N1, the usual setting of ASCII controllers).
    #[serde(default = "default_serial_parity")]
    pub parity: Parity,
    /// Stop bits, 1 or 2 (default 1).
    #[serde(default = "default_stop_bits")]
    pub stop_bits: u8,
    /// Data bits, 7 or 8 (default 8).
    #[serde(default = "default_data_bits")]
    pub data_bits: u8,
    /// Appended to each command and ends each response.
    #[serde(default = "default_terminator")]
    pub terminator: String,
    #[serde(default)]
    pub checksum: Checksum,
    #[serde(default = "default_checksum_separator")]
    pub checksum_separator: String,
    /// A response starting with this is a device error (the rest is its message).
    #[serde(default = "default_error_prefix")]
    pub error_prefix: String,
    pub commands: SerialCommands,
}

impl SerialTurntableConfig {
    /// The serial framing of the line.
    pub fn framing(&self) -> SerialFraming {
        SerialFraming {
            data_bits: self.data_bits,
            parity: self.parity,
            stop_bits: self.stop_bits,
        }
    }
}

fn default_terminator() -> String {
    "\r\n".into()
}
fn default_checksum_separator() -> String {
    "*".into()
}
fn default_error_prefix() -> String {
    "ERR".into()
}

/// Command/response templates. In `send`, `{rate_dps}` (optionally `{rate_dps:.N}`) and
/// `{dir}` (`CW`/`CCW`) are substituted. In `expect`, `{name}` captures a field: `id`,
/// `rate_dps`, `angle_deg`, `zero_pulse` (0/1), `faults`; `{_}` captures and ignores.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SerialCommands {
    pub identify: CommandTemplate,
    pub set_rate: CommandTemplate,
    pub stop: CommandTemplate,
    pub status: CommandTemplate,
    /// Optional: set the ramp acceleration, `{accel_dps2}` (or `{accel_dps2:.N}`) in `send`.
    pub set_accel: Option<CommandTemplate>,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CommandTemplate {
    pub send: String,
    pub expect: String,
}

/// The `[turntable.modbus.registers]` checks: returns (dotted key, message) of the first problem.
pub(super) fn validate_registers(m: &ModbusConfig) -> Result<(), (String, String)> {
    for name in REQUIRED_REGISTERS {
        if !m.registers.contains_key(name) {
            return Err((
                "turntable.modbus.registers".into(),
                format!(
                    "missing register `{name}` (required: {})",
                    REQUIRED_REGISTERS.join(", ")
                ),
            ));
        }
    }
    for (name, reg) in &m.registers {
        let key = format!("turntable.modbus.registers.{name}");
        if !KNOWN_REGISTERS.contains(&name.as_str()) {
            return Err((
                key,
                format!(
                    "unknown register name (known: {})",
                    KNOWN_REGISTERS.join(", ")
                ),
            ));
        }
        if reg.count == 0 {
            return Err((key, "count must be ≥ 1".into()));
        }
        if !(reg.scale.is_finite() && reg.scale != 0.0) {
            return Err((key, "scale must be a finite non-zero number".into()));
        }
        if u32::from(reg.address) + reg.span_words() > 0x1_0000 {
            return Err((key, "register block runs past address 65535".into()));
        }
        let writable = matches!(
            name.as_str(),
            "run" | "rate_setpoint" | "accel_setpoint" | "capture_select"
        );
        if writable && reg.table != RegisterTable::Holding {
            return Err((
                key,
                "a register the adapter writes must be in the holding table".into(),
            ));
        }
        if name == "capture_data" && reg.span_words() > 125 {
            return Err((
                key,
                format!(
                    "capture_data spans {} registers; a Modbus read takes at most 125",
                    reg.span_words()
                ),
            ));
        }
        if name == "identity" && reg.ty != RegisterType::String {
            return Err((key, "identity must have type = \"string\"".into()));
        }
        if name != "identity" && reg.ty == RegisterType::String {
            return Err((key, "only `identity` may be a string".into()));
        }
        if name != "capture_data" && name != "identity" && reg.count != 1 {
            return Err((key, "count must be 1 for this register".into()));
        }
    }
    if m.registers.contains_key("capture_data") != m.registers.contains_key("capture_select") {
        return Err((
            "turntable.modbus.registers".into(),
            "capture_select and capture_data go together".into(),
        ));
    }
    // Overlaps within each table.
    let regs: Vec<(&String, &RegisterConfig)> = m.registers.iter().collect();
    for i in 0..regs.len() {
        for j in i + 1..regs.len() {
            let (an, a) = regs[i];
            let (bn, b) = regs[j];
            if a.table != b.table {
                continue;
            }
            let (a0, a1) = (u32::from(a.address), u32::from(a.address) + a.span_words());
            let (b0, b1) = (u32::from(b.address), u32::from(b.address) + b.span_words());
            if a0 < b1 && b0 < a1 {
                return Err((
                    format!("turntable.modbus.registers.{bn}"),
                    format!("registers {b0}..{b1} overlap `{an}` ({a0}..{a1})"),
                ));
            }
        }
    }
    Ok(())
}
