//! Device files: TOML describing which adapter drives the turntable and the RLG, and how.
//!
//! Every table denies unknown keys; units are in the key names. Any error (TOML syntax, a wrong
//! or missing key, an impossible frame layout, a missing register) is reported with the file
//! path, the line and the key. See `devices/*.toml` for commented examples.

use super::{DeviceError, ErrorKind, SyncMode, TurntableLimits};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A device-file error: where, which key, what.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}:{}: key `{key}`: {message}", path.display(), line.map(|l| l.to_string()).unwrap_or_else(|| "?".into()))]
pub struct DeviceFileError {
    pub path: PathBuf,
    /// 1-based line, when it could be located.
    pub line: Option<usize>,
    pub key: String,
    pub message: String,
}

impl DeviceError for DeviceFileError {
    fn kind(&self) -> ErrorKind {
        ErrorKind::Configuration
    }
}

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

/// What a session needs to know about the instrument and the site.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct InstrumentConfig {
    pub latitude_deg: f64,
    /// RLG scale factor Q, arcsec per pulse.
    pub scale_factor_arcsec_per_pulse: f64,
    /// Sensitive-axis elevation θ above the table plane, degrees.
    pub sensitive_axis_elevation_deg: f64,
    /// Surveyed azimuth of the turntable zero reference, degrees, if known.
    pub reference_azimuth_deg: Option<f64>,
    /// Datasheet angle random walk, °/√h (absent: the solver estimates it).
    pub angle_random_walk_deg_per_sqrt_h: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum TurntableKind {
    Sim,
    ModbusTcp,
    ModbusRtu,
    Serial,
}

impl TurntableKind {
    pub fn as_str(self) -> &'static str {
        match self {
            TurntableKind::Sim => "sim",
            TurntableKind::ModbusTcp => "modbus-tcp",
            TurntableKind::ModbusRtu => "modbus-rtu",
            TurntableKind::Serial => "serial",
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

fn default_baud() -> u32 {
    115_200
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

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum RlgKind {
    Sim,
    Socketcan,
    Slcan,
}

impl RlgKind {
    pub fn as_str(self) -> &'static str {
        match self {
            RlgKind::Sim => "sim",
            RlgKind::Socketcan => "socketcan",
            RlgKind::Slcan => "slcan",
        }
    }
}

fn default_sample_rate_hz() -> f64 {
    1000.0
}
fn default_receive_timeout_s() -> f64 {
    0.5
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RlgConfig {
    pub kind: RlgKind,
    pub sync: SyncMode,
    /// Nominal RLG sample rate, Hz.
    #[serde(default = "default_sample_rate_hz")]
    pub sample_rate_hz: f64,
    /// `next_sample` fails with `Timeout` after this long without a frame, s.
    #[serde(default = "default_receive_timeout_s")]
    pub receive_timeout_s: f64,
    /// CAN frame layout (required for `socketcan` and `slcan`; `sim` uses it to encode its
    /// frames when given, else [`FrameLayout::default_virtual`]).
    pub frame: Option<FrameLayout>,
    pub slcan: Option<SlcanConfig>,
    pub socketcan: Option<SocketcanConfig>,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SlcanConfig {
    pub path: String,
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// Lawicel `S` bit-rate code: 0=10k … 6=500k, 8=1M.
    #[serde(default = "default_bitrate_code")]
    pub bitrate_code: u8,
}

fn default_bitrate_code() -> u8 {
    6
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SocketcanConfig {
    pub interface: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Endian {
    #[default]
    Little,
    Big,
}

/// Where the RLG fields sit in the 8 data bytes of its CAN frame.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct FrameLayout {
    pub can_id: u32,
    /// 29-bit identifier when true, 11-bit when false.
    #[serde(default)]
    pub extended: bool,
    pub counter: CounterField,
    pub sequence: SequenceField,
    pub status: Option<StatusField>,
    pub latched_angle: Option<AngleField>,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CounterField {
    pub offset_byte: u8,
    pub width_bytes: u8,
    #[serde(default)]
    pub endian: Endian,
    /// Two's-complement field (documentation of the device; deltas are modular either way).
    #[serde(default)]
    pub signed: bool,
    /// The counter wraps at 2^wrap_bits (≤ 8 × width_bytes). Defaults to the field width.
    pub wrap_bits: Option<u32>,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SequenceField {
    pub offset_byte: u8,
    pub width_bytes: u8,
    #[serde(default)]
    pub endian: Endian,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct StatusField {
    pub offset_byte: u8,
    /// Status bits that mean a gyro fault.
    #[serde(default)]
    pub fault_mask: u8,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct AngleField {
    pub offset_byte: u8,
    pub width_bytes: u8,
    #[serde(default)]
    pub endian: Endian,
    /// Degrees per least significant bit (360/2^32 for a full-range u32).
    pub scale_deg_per_lsb: f64,
}

impl FrameLayout {
    /// The layout the virtual hardware and the sim use when none is given: id 0x101,
    /// counter u16 LE at 0 (wrap 16 bits), sequence u8 at 2, status at 3, angle u32 LE at 4.
    pub fn default_virtual() -> Self {
        FrameLayout {
            can_id: 0x101,
            extended: false,
            counter: CounterField {
                offset_byte: 0,
                width_bytes: 2,
                endian: Endian::Little,
                signed: false,
                wrap_bits: Some(16),
            },
            sequence: SequenceField {
                offset_byte: 2,
                width_bytes: 1,
                endian: Endian::Little,
            },
            status: Some(StatusField {
                offset_byte: 3,
                fault_mask: 0xF0,
            }),
            latched_angle: Some(AngleField {
                offset_byte: 4,
                width_bytes: 4,
                endian: Endian::Little,
                scale_deg_per_lsb: 360.0 / 4_294_967_296.0,
            }),
        }
    }

    /// Wrap width of the counter, bits.
    pub fn counter_bits(&self) -> u32 {
        self.counter
            .wrap_bits
            .unwrap_or(u32::from(self.counter.width_bytes) * 8)
    }

    /// Width of the sequence counter, bits.
    pub fn sequence_bits(&self) -> u32 {
        u32::from(self.sequence.width_bytes) * 8
    }

    /// Smallest data length a frame must have.
    pub fn min_len(&self) -> usize {
        let mut end = self.counter.offset_byte as usize + self.counter.width_bytes as usize;
        end = end.max(self.sequence.offset_byte as usize + self.sequence.width_bytes as usize);
        if let Some(s) = &self.status {
            end = end.max(s.offset_byte as usize + 1);
        }
        if let Some(a) = &self.latched_angle {
            end = end.max(a.offset_byte as usize + a.width_bytes as usize);
        }
        end
    }

    /// Check that the layout is possible. Returns (key, message) of the first problem.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let max_id = if self.extended { 0x1FFF_FFFF } else { 0x7FF };
        if self.can_id > max_id {
            return Err((
                "rlg.frame.can_id".into(),
                format!(
                    "CAN id {:#X} does not fit a {} identifier (max {:#X})",
                    self.can_id,
                    if self.extended {
                        "29-bit extended"
                    } else {
                        "11-bit standard"
                    },
                    max_id
                ),
            ));
        }
        let mut fields: Vec<(&str, u8, u8)> = vec![
            (
                "counter",
                self.counter.offset_byte,
                self.counter.width_bytes,
            ),
            (
                "sequence",
                self.sequence.offset_byte,
                self.sequence.width_bytes,
            ),
        ];
        if let Some(s) = &self.status {
            fields.push(("status", s.offset_byte, 1));
        }
        if let Some(a) = &self.latched_angle {
            fields.push(("latched_angle", a.offset_byte, a.width_bytes));
        }
        for &(name, off, w) in &fields {
            let key = format!("rlg.frame.{name}");
            if w == 0 || w > 8 {
                return Err((key, format!("width_bytes = {w}: must be 1..=8")));
            }
            if u32::from(off) + u32::from(w) > 8 {
                return Err((
                    key,
                    format!(
                        "field at offset_byte {off} with width_bytes {w} ends at byte {} beyond the 8 data bytes of a CAN frame",
                        u32::from(off) + u32::from(w)
                    ),
                ));
            }
        }
        for i in 0..fields.len() {
            for j in i + 1..fields.len() {
                let (a, ao, aw) = fields[i];
                let (b, bo, bw) = fields[j];
                if ao < bo + bw && bo < ao + aw {
                    return Err((
                        format!("rlg.frame.{b}"),
                        format!(
                            "bytes {bo}..{} overlap field `{a}` (bytes {ao}..{})",
                            bo + bw,
                            ao + aw
                        ),
                    ));
                }
            }
        }
        if self.sequence.width_bytes > 4 {
            return Err((
                "rlg.frame.sequence".into(),
                "width_bytes must be 1..=4 for a sequence counter".into(),
            ));
        }
        let wb = self.counter_bits();
        if wb < 2 || wb > u32::from(self.counter.width_bytes) * 8 {
            return Err((
                "rlg.frame.counter.wrap_bits".into(),
                format!(
                    "wrap_bits = {wb}: must be 2..={} for a {}-byte field",
                    u32::from(self.counter.width_bytes) * 8,
                    self.counter.width_bytes
                ),
            ));
        }
        if let Some(a) = &self.latched_angle {
            if !(a.scale_deg_per_lsb.is_finite() && a.scale_deg_per_lsb > 0.0) {
                return Err((
                    "rlg.frame.latched_angle.scale_deg_per_lsb".into(),
                    "must be a positive number".into(),
                ));
            }
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum SimClock {
    /// Samples are produced as fast as they are consumed; time is simulated.
    #[default]
    AsFastAsPossible,
    /// Samples are paced by the wall clock at `sample_rate_hz`.
    RealTime,
}

/// Physics of the simulated bench (eq. 1 of DOMAIN.md), with an encoder error of harmonics.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    pub clock: SimClock,
    /// Latitude L, degrees.
    pub latitude_deg: f64,
    /// Sensitive-axis elevation θ of the RLG above the turntable plane, degrees (the name
    /// notwithstanding, not a level error: the simulated table is level).
    pub tilt_deg: f64,
    /// Azimuth φ of the turntable zero reference from true north, degrees.
    pub azimuth_deg: f64,
    /// RLG pulse weight Q, arcsec per count.
    pub scale_arcsec_per_count: f64,
    /// Angle random walk, deg/√h (0 = noise-free).
    pub arw_deg_per_sqrt_h: f64,
    pub seed: u64,
    pub initial_angle_deg: f64,
    /// Raw counter value at t = 0 (set near the wrap to exercise it).
    pub counter_start_raw: u64,
    /// Encoder error f(α) (core `model::EncoderError`): `[sim.encoder]` with `a0_arcsec` and
    /// `harmonics = [{ k, sin_arcsec, cos_arcsec }, …]`.
    pub encoder: crate::model::EncoderError,
    /// Identification string the simulated controller reports.
    pub identity: String,
}

/// The bench's numbers default to the core's `model::BenchParams::default()` (what
/// `device::sim::bench_params` converts back to), so `[sim]` and a simulate scenario agree.
impl Default for SimConfig {
    fn default() -> Self {
        let b = crate::model::BenchParams::default();
        SimConfig {
            clock: SimClock::AsFastAsPossible,
            latitude_deg: b.latitude_deg,
            tilt_deg: b.sensitive_axis_elevation_deg,
            azimuth_deg: b.azimuth_deg,
            scale_arcsec_per_count: b.scale_factor_arcsec_per_pulse,
            arw_deg_per_sqrt_h: b.angle_random_walk_deg_per_sqrt_h,
            seed: crate::model::DEFAULT_SEED,
            initial_angle_deg: 0.0,
            counter_start_raw: 0,
            encoder: b.encoder_error,
            identity: "northbench virtual turntable v1".into(),
        }
    }
}

/// Faults injected by the simulated bench (0 / absent = off). "Every n" counts RLG frames.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct FaultConfig {
    pub drop_every_n: u64,
    pub duplicate_every_n: u64,
    /// Swap frame n with frame n+1 every n frames.
    pub reorder_every_n: u64,
    /// The table never reaches the commanded rate (it stays at rest).
    pub stall: bool,
    /// The Modbus server answers requests touching this register with a device-failure
    /// exception (the sim turntable fails likewise).
    pub modbus_exception_register: Option<String>,
    /// The devices stop answering (connections closed) this long after start, s.
    pub disconnect_after_s: Option<f64>,
    /// `northbench virtual`, Modbus TCP only: from this long after start (s) on, connections
    /// opened before then get no answer any more (a stuck link: requests time out) while new
    /// connections are served as usual.
    pub unresponsive_after_s: Option<f64>,
    /// A garbage line is written on the serial links every n lines.
    pub garbage_every_n: u64,
    /// Each response/frame is delayed by a uniform random 0..jitter_max_s, s.
    pub jitter_max_s: f64,
}

impl DeviceFile {
    /// Read and validate a device file.
    pub fn load(path: &Path) -> Result<DeviceFile, DeviceFileError> {
        let text = std::fs::read_to_string(path).map_err(|e| DeviceFileError {
            path: path.to_path_buf(),
            line: None,
            key: "-".into(),
            message: format!("cannot read: {e}"),
        })?;
        Self::parse(&text, path)
    }

    /// Parse and validate device-file text; `path` is only used in messages.
    pub fn parse(text: &str, path: &Path) -> Result<DeviceFile, DeviceFileError> {
        let file: DeviceFile = toml::from_str(text).map_err(|e| {
            let (line, key) = match e.span() {
                Some(span) => {
                    let line = line_of_offset(text, span.start);
                    (Some(line), key_on_line(text, line, span.start))
                }
                None => (None, "-".into()),
            };
            DeviceFileError {
                path: path.to_path_buf(),
                line,
                key,
                message: e.message().trim().to_string(),
            }
        })?;
        file.validate().map_err(|(key, message)| DeviceFileError {
            path: path.to_path_buf(),
            line: locate_key(text, &key),
            key,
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
                validate_registers(m)?;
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
                    super::serial_template::Template::parse(&tpl.send)
                        .map_err(|m| (format!("turntable.serial.commands.{name}.send"), m))?;
                    super::serial_template::Template::parse(&tpl.expect)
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

fn validate_registers(m: &ModbusConfig) -> Result<(), (String, String)> {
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

/// 1-based line of a byte offset.
fn line_of_offset(text: &str, offset: usize) -> usize {
    let end = offset.min(text.len());
    text.as_bytes()[..end]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

/// The key written on a line (text before `=`, or a table header), for messages.
fn key_on_line(text: &str, line: usize, _offset: usize) -> String {
    let Some(l) = text.lines().nth(line.saturating_sub(1)) else {
        return "-".into();
    };
    let l = l.trim();
    if let Some(h) = l.strip_prefix('[') {
        let h = h.trim_matches(|c| c == '[' || c == ']').trim();
        return if h.is_empty() {
            "-".into()
        } else {
            h.to_string()
        };
    }
    let k: String = match l.split_once('=') {
        Some((k, _)) => k.trim().to_string(),
        None => l.chars().take(40).collect(),
    };
    if k.is_empty() {
        "-".into()
    } else {
        k
    }
}

/// Find the line where a dotted key (`a.b.c`) is defined: either the header `[a.b.c]`, or the
/// line `c = …` inside `[a.b]`, or `b.c = …`/`b = { c = … }` inside `[a]`, etc.
pub fn locate_key(text: &str, dotted: &str) -> Option<usize> {
    let parts: Vec<&str> = dotted.split('.').collect();
    let mut table: Vec<String> = Vec::new();
    let mut best: Option<usize> = None;
    for (i, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.starts_with('[') {
            let h = line.trim_matches(|c| c == '[' || c == ']').trim();
            table = h.split('.').map(|s| s.trim().to_string()).collect();
            if table.len() == parts.len() && table.iter().zip(&parts).all(|(a, b)| a == b) {
                return Some(i + 1);
            }
            if table.len() < parts.len()
                && table.iter().zip(&parts).all(|(a, b)| a == b)
                && best.is_none()
            {
                // Remember the closest enclosing table as a fallback.
                best = Some(i + 1);
            }
            continue;
        }
        if let Some((k, _)) = line.split_once('=') {
            let key: Vec<String> = k.split('.').map(|s| s.trim().to_string()).collect();
            let full: Vec<&str> = table
                .iter()
                .map(|s| s.as_str())
                .chain(key.iter().map(|s| s.as_str()))
                .collect();
            if full.len() <= parts.len()
                && full.iter().zip(&parts).all(|(a, b)| a == b)
                && full.len() > table.len()
            {
                // The key itself, or the inline table holding it.
                return Some(i + 1);
            }
        }
    }
    best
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

    fn parse(s: &str) -> Result<DeviceFile, DeviceFileError> {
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
        assert_eq!(e.key, "max_speed");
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
        assert_eq!(e.key, "rlg.frame.latched_angle");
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
        assert_eq!(e.key, "rlg.frame.sequence");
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
        assert_eq!(e.key, "turntable.modbus.registers");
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
        assert_eq!(e.key, "rlg.frame.can_id");
        assert_eq!(e.line, Some(15));
    }

    #[test]
    fn wrong_type_has_line() {
        let s = SLCAN_FILE.replace("max_rate_dps = 20.0", "max_rate_dps = \"fast\"");
        let e = parse(&s).unwrap_err();
        assert_eq!(e.line, Some(4));
        assert_eq!(e.key, "max_rate_dps");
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
                prop_assert!(!e.key.is_empty());
            }
        }
    }
}
