//! [`open_devices`]: the adapters a device file names, as [`Devices`] (nothing is opened until
//! `connect`; a `replay` device reads its log here).

use super::file;
use super::inclinometer::{self, Inclinometer};
use super::rlg::{slcan, RlgSource};
use super::turntable::{modbus, serial, Turntable};
use super::{replay, sim, BoxError, ErrorKind, GenericError};
use std::fmt;

/// The adapters a device file selects, ready to connect.
pub struct Devices {
    pub turntable: Box<dyn Turntable>,
    pub rlg: Box<dyn RlgSource>,
    /// The inclinometer on the base, when the device file has one.
    pub inclinometer: Option<Box<dyn Inclinometer>>,
    /// The simulated bench, when any device is `sim`.
    pub bench: Option<sim::SimBench>,
}

impl std::fmt::Debug for Devices {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Devices").finish_non_exhaustive()
    }
}

/// Create the adapters named in a device file (nothing is opened until `connect`).
pub fn open_devices(file: &file::DeviceFile) -> Result<Devices, BoxError> {
    use file::{InclinometerKind, RlgKind, TurntableKind};
    let needs_bench = file.turntable.kind == TurntableKind::Sim
        || file.rlg.kind == RlgKind::Sim
        || file
            .inclinometer
            .as_ref()
            .is_some_and(|i| i.kind == InclinometerKind::Sim);
    let bench = needs_bench.then(|| sim::SimBench::new(file));
    let turntable: Box<dyn Turntable> = match file.turntable.kind {
        TurntableKind::Sim => match &bench {
            Some(b) => Box::new(sim::SimTurntable::new(b.clone())),
            None => return Err(GenericError::new(ErrorKind::Other, "no sim bench").into()),
        },
        TurntableKind::ModbusTcp | TurntableKind::ModbusRtu => {
            Box::new(modbus::ModbusTurntable::from_config(&file.turntable)?)
        }
        TurntableKind::Serial => Box::new(serial::SerialTurntable::from_config(&file.turntable)?),
        TurntableKind::Replay => {
            let r = file.turntable.replay.as_ref().ok_or_else(|| {
                GenericError::new(ErrorKind::Configuration, "missing [turntable.replay]")
            })?;
            Box::new(replay::ReplayTurntable::from_file(
                &r.path,
                &file.turntable,
            )?)
        }
    };
    let rlg: Box<dyn RlgSource> = match file.rlg.kind {
        RlgKind::Sim => match &bench {
            Some(b) => Box::new(sim::SimRlg::new(
                b.clone(),
                file.rlg
                    .frame
                    .clone()
                    .unwrap_or_else(file::FrameLayout::default_virtual),
                file.rlg.sync,
            )),
            None => return Err(GenericError::new(ErrorKind::Other, "no sim bench").into()),
        },
        RlgKind::Slcan => Box::new(slcan::SlcanRlg::from_config(&file.rlg)?),
        RlgKind::Replay => {
            let (Some(r), Some(layout)) = (&file.rlg.replay, &file.rlg.frame) else {
                return Err(GenericError::new(
                    ErrorKind::Configuration,
                    "rlg.kind = \"replay\" needs [rlg.replay] and [rlg.frame]",
                )
                .into());
            };
            Box::new(replay::ReplayRlg::from_file(
                &r.path,
                layout.clone(),
                1.0 / file.rlg.sample_rate_hz,
                file.rlg.sync,
                r.pace,
            )?)
        }
        #[cfg(target_os = "linux")]
        RlgKind::Socketcan => {
            Box::new(super::rlg::socketcan::SocketcanRlg::from_config(&file.rlg)?)
        }
        #[cfg(not(target_os = "linux"))]
        RlgKind::Socketcan => {
            return Err(
                GenericError::new(ErrorKind::Configuration, "SocketCAN is Linux-only").into(),
            )
        }
    };
    let inclinometer: Option<Box<dyn Inclinometer>> = match &file.inclinometer {
        None => None,
        Some(i) => Some(match i.kind {
            InclinometerKind::Sim => match &bench {
                Some(b) => Box::new(inclinometer::sim::SimInclinometer::new(
                    b.clone(),
                    inclinometer::Mounting::of(i),
                )),
                None => return Err(GenericError::new(ErrorKind::Other, "no sim bench").into()),
            },
            InclinometerKind::ModbusTcp | InclinometerKind::ModbusRtu => {
                Box::new(inclinometer::modbus::ModbusInclinometer::from_config(i)?)
            }
            InclinometerKind::Serial => {
                Box::new(inclinometer::serial::SerialInclinometer::from_config(i)?)
            }
        }),
    };
    Ok(Devices {
        turntable,
        rlg,
        inclinometer,
        bench,
    })
}
