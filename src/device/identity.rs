//! [`Identity`]: what a device (turntable or RLG) says it is.

/// What a device says it is.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Identity {
    /// Adapter kind, e.g. `modbus-tcp`, `slcan`, `sim`.
    pub adapter: String,
    /// Where it is reached: address, port path, interface, or `embedded`.
    pub endpoint: String,
    /// The device's own identification (model/firmware/serial), as far as the protocol has one.
    pub description: String,
}
