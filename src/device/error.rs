//! Device errors: a generic [`ErrorKind`] every adapter error maps to (embedded-hal style), the
//! type-erased [`BoxError`] the traits return, and [`GenericError`] for non-adapter code.

use std::fmt;

/// What kind of failure a device error is, so generic code (the acquisition loop, `check`)
/// can react without knowing the adapter (embedded-hal style).
#[non_exhaustive]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ErrorKind {
    /// No answer within the configured time.
    Timeout,
    /// The link is gone (socket closed, serial port vanished, reconnect attempts exhausted).
    Disconnected,
    /// The peer answered something that does not follow the protocol.
    Protocol,
    /// The device answered and reported a fault (Modbus exception, fault bits, stall).
    DeviceFault,
    /// The device file or the request is inconsistent with what the device supports.
    Configuration,
    /// A command was refused because it exceeds the device file's limits.
    LimitExceeded,
    /// Anything else.
    Other,
}

impl fmt::Display for ErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = match self {
            ErrorKind::Timeout => "timeout",
            ErrorKind::Disconnected => "disconnected",
            ErrorKind::Protocol => "protocol error",
            ErrorKind::DeviceFault => "device fault",
            ErrorKind::Configuration => "configuration error",
            ErrorKind::LimitExceeded => "limit exceeded",
            ErrorKind::Other => "error",
        };
        f.write_str(s)
    }
}

/// Implemented by every adapter's own error type.
pub trait DeviceError: std::error::Error + Send + Sync + 'static {
    /// The generic kind of this error.
    fn kind(&self) -> ErrorKind;
}

/// A type-erased device error, as returned through the object-safe traits.
pub type BoxError = Box<dyn DeviceError>;

impl<E: DeviceError> From<E> for BoxError {
    fn from(e: E) -> Self {
        Box::new(e)
    }
}

/// A plain device error for code that is not a protocol adapter (the acquisition loop, the
/// pairing, the mocks): a kind and a message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{kind}: {message}")]
pub struct GenericError {
    pub kind: ErrorKind,
    pub message: String,
}

impl GenericError {
    pub fn new(kind: ErrorKind, message: impl Into<String>) -> Self {
        Self {
            kind,
            message: message.into(),
        }
    }
}

impl DeviceError for GenericError {
    fn kind(&self) -> ErrorKind {
        self.kind
    }
}
