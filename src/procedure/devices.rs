//! Acquirers over device files: the device layer's acquisition behind the procedure's
//! [`Acquirer`] trait.

use super::{Acquirer, ProcedureError};
use std::path::Path;

/// The acquirer a device file describes (sim, Modbus, serial, SocketCAN, SLCAN…).
pub fn acquirer_for(path: &Path) -> Result<Box<dyn Acquirer>, ProcedureError> {
    crate::device::procedure::acquirer_for_device_file(path)
}
