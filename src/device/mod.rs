//! Device layer: the turntable, the RLG and the base's inclinometer behind object-safe async traits, their adapters
//! (Modbus TCP/RTU, serial ASCII, SocketCAN, SLCAN), the `sim` and `replay` mocks, and the
//! virtual hardware that serves simulated devices over real protocols.
//!
//! Conventions used throughout this module:
//! - angles in degrees (`_deg`), rates in degrees per second (`_dps`), times in seconds (`_s`);
//! - [`Direction::Cw`] makes the turntable angle *increase*, [`Direction::Ccw`] decrease;
//! - an RLG sample's `counts` is the wrap-corrected change of the up/down counter since the
//!   previous *accepted* sample (so a dropped frame loses resolution, never counts).
//!
//! # Map of the folder
//!
//! A device file goes in at the top, paired samples come out at the bottom:
//!
//! | file / folder | what it holds |
//! |---|---|
//! | [`file`](mod@file)`/` | the device-file schema, one file per TOML section; `file/mod.rs` loads, parses and validates |
//! | [`open`] | [`open_devices`]: the adapters a device file names, as [`Devices`] |
//! | [`error`] | [`ErrorKind`], [`DeviceError`], [`BoxError`], [`GenericError`] |
//! | [`identity`] | [`Identity`] |
//! | [`turntable`]`/` | the [`Turntable`] trait; `modbus.rs` (+ `modbus_map.rs` register codec, `modbus_stop.rs` emergency stop), `serial.rs` (+ `serial_template.rs`) |
//! | [`inclinometer`]`/` | the [`Inclinometer`] trait (the base's two-axis lean, read before and after each run); `modbus.rs`, `serial.rs`, `sim.rs` |
//! | [`rlg`]`/` | the [`RlgSource`] trait; `can_frame.rs` + `counter.rs` decode frames for every transport; `slcan.rs`; `socketcan.rs` (Linux) |
//! | [`sim`] | the `sim` mock: a simulated bench behind both traits, with fault injection |
//! | [`expect`] | the expectation mock of a turntable: scripted calls, `done()` |
//! | [`replay`]`/` | recording (candump log, turntable log) and the `replay` mocks |
//! | [`virtual_hw`]`/` | the sim served over real protocols, mirroring the adapters: `modbus.rs`, `serial.rs`, `slcan.rs` |
//! | [`pairing`] | RLG samples + encoder angles → paired samples |
//! | [`acquire`] | the acquisition loop (always stops the table) |
//! | [`check`] | what `northbench check` runs |
//!
//! Fault behaviour is listed in [`sim`] and `devices/README.md`.

pub mod acquire;
pub mod awake_timeout;
pub mod check;
pub mod error;
pub mod expect;
pub mod file;
pub mod identity;
pub mod inclinometer;
pub mod open;
pub mod pairing;
pub mod replay;
pub mod rlg;
pub mod sim;
pub mod turntable;
pub mod virtual_hw;

pub use error::{BoxError, DeviceError, ErrorKind, GenericError};
pub use identity::Identity;
pub use inclinometer::{Inclinometer, LeanReading, TiltMeasurement};
pub use open::{open_devices, Devices};
pub use rlg::{RlgSample, RlgSource, SyncMode};
pub use turntable::{EmergencyStopPath, Turntable, TurntableLimits, TurntableStatus};

pub use crate::model::Direction;

/// Normalise an angle to [0, 360) degrees (the core's [`crate::model::wrap_deg_0_360`]).
pub use crate::model::wrap_deg_0_360 as wrap_deg;
