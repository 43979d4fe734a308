//! Device files: TOML describing which adapter drives the turntable and the RLG, and how.
//!
//! Every table denies unknown keys; units are in the key names. Any error (TOML syntax, a wrong
//! or missing key, a number out of its range, an impossible frame layout, a missing register,
//! a replay log that cannot be read) is an [`InputError`] with the file path, the line and the
//! key, raised when the file is loaded, so every command refuses it before anything opens or
//! moves. See `devices/*.toml` for commented examples.
//!
//! One file per section: [`turntable`] (`[turntable]`, its Modbus map, serial templates and
//! line framing, `[turntable.replay]`), [`rlg`] (`[rlg]`, `[rlg.replay]`), [`frame`]
//! (`[rlg.frame]`), [`sim`] (`[sim]`, `[faults]`), [`instrument`] (`[instrument]`),
//! [`inclinometer`] (`[inclinometer]`);
//! [`validate`] has the ranges and cross-checks; this file loads and parses the whole and
//! checks the replay logs it names.

pub mod frame;
pub mod inclinometer;
pub mod instrument;
pub mod rlg;
pub mod sim;
#[cfg(test)]
mod tests;
pub mod turntable;
pub mod validate;

pub use frame::{AngleField, CounterField, Endian, FrameLayout, SequenceField, StatusField};
pub use inclinometer::{
    InclinometerConfig, InclinometerKind, InclinometerModbusConfig, InclinometerRegisters,
    InclinometerSerialConfig, YAxis,
};
pub use instrument::InstrumentConfig;
pub use rlg::{ReplayRlgConfig, RlgConfig, RlgKind, SlcanConfig, SocketcanConfig};
pub use sim::{FaultConfig, SimClock, SimConfig};
pub use turntable::{
    Checksum, CommandTemplate, ModbusConfig, Parity, RegisterConfig, RegisterTable, RegisterType,
    ReplayTurntableConfig, SerialCommands, SerialFraming, SerialTurntableConfig, TurntableConfig,
    TurntableKind, WordOrder, KNOWN_REGISTERS, REQUIRED_REGISTERS,
};

use crate::input::{read_text, InputError};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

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
    /// A two-axis inclinometer on the base, read before and after each run (optional).
    pub inclinometer: Option<InclinometerConfig>,
}

impl DeviceFile {
    /// Read and validate a device file, and check the replay logs it names (readable, every
    /// line well formed, the RLG's frames there).
    pub fn load(path: &Path) -> Result<DeviceFile, InputError> {
        let text = read_text(path)?;
        let file = Self::parse(&text, path)?;
        file.check_replay_logs(path)
            .map_err(|e| e.located_in(&text))?;
        Ok(file)
    }

    /// Parse and validate device-file text; `path` names the file in messages and anchors
    /// relative replay paths (they are relative to its directory). A semantic problem is
    /// reported at the line where the TOML defines its key (or the closest enclosing key that
    /// is there).
    pub fn parse(text: &str, path: &Path) -> Result<DeviceFile, InputError> {
        if text.trim().is_empty() {
            return Err(InputError::file(path, "the file is empty"));
        }
        let mut file: DeviceFile =
            toml::from_str(text).map_err(|e| InputError::from_toml(path, text, &e))?;
        file.validate(path).map_err(|e| e.located_in(text))?;
        let base = path.parent().unwrap_or(Path::new(""));
        let resolve = |p: &mut PathBuf| {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        };
        if let Some(r) = file.rlg.replay.as_mut() {
            resolve(&mut r.path);
        }
        if let Some(r) = file.turntable.replay.as_mut() {
            resolve(&mut r.path);
        }
        Ok(file)
    }

    /// Semantic checks (ranges with units, what each kind needs, cross-checks): the first
    /// problem, naming `path` and the dotted key (no line: see [`InputError::located_in`]).
    pub fn validate(&self, path: &Path) -> Result<(), InputError> {
        validate::validate(self, path)
    }

    /// The logs a `replay` turntable or RLG reads, checked line by line: a log that cannot be
    /// read is reported at the device file's `path` key, a bad line at the log's line.
    pub fn check_replay_logs(&self, path: &Path) -> Result<(), InputError> {
        if let (Some(r), Some(layout)) = (&self.rlg.replay, &self.rlg.frame) {
            let scan = crate::device::replay::candump::scan_candump_file(&r.path)
                .map_err(|e| e.into_input_error(path, "rlg.replay.path"))?;
            if scan.frames == 0 {
                return Err(InputError::key(
                    path,
                    "rlg.replay.path",
                    format!("the candump log {} has no CAN frames", r.path.display()),
                ));
            }
            if scan.matching(layout) == 0 {
                return Err(InputError::key(
                    path,
                    "rlg.frame.can_id",
                    format!(
                        "none of the {} frames of {} has the RLG's identifier {:#X} ({}); the log's identifiers: {}",
                        scan.frames,
                        r.path.display(),
                        layout.can_id,
                        if layout.extended { "extended" } else { "standard" },
                        scan.ids_summary()
                    ),
                ));
            }
        }
        if let Some(r) = &self.turntable.replay {
            crate::device::replay::turntable::check_turntable_log(&r.path)
                .map_err(|e| e.into_input_error(path, "turntable.replay.path"))?;
        }
        Ok(())
    }
}
