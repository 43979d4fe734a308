//! Acquirers over device files. Until the device layer lands, only the embedded simulator
//! (no --devices) can run procedures.

use super::{Acquirer, ProcedureError};
use crate::error::InputError;
use std::path::Path;

/// The acquirer a device file describes.
pub fn acquirer_for(path: &Path) -> Result<Box<dyn Acquirer>, ProcedureError> {
    Err(InputError::file(
        path,
        "procedures over device files are not wired yet; run without --devices to use the embedded simulator",
    )
    .into())
}
