//! The `sim` inclinometer: the simulated bench's lean ([`SimBench::inclinometer_lean_arcsec`],
//! with its injected drift) as an inclinometer mounted as the device file says reads it.

use super::{Inclinometer, LeanReading, Mounting};
use crate::device::sim::SimBench;
use crate::device::{BoxError, Identity};
use async_trait::async_trait;

/// An inclinometer on the simulated bench.
pub struct SimInclinometer {
    bench: SimBench,
    mounting: Mounting,
}

impl SimInclinometer {
    pub fn new(bench: SimBench, mounting: Mounting) -> Self {
        Self { bench, mounting }
    }
}

#[async_trait]
impl Inclinometer for SimInclinometer {
    async fn read(&mut self) -> Result<LeanReading, BoxError> {
        let (x, y) = self.bench.inclinometer_lean_arcsec();
        Ok(self.mounting.reading_of(x, y))
    }

    fn identity(&self) -> Identity {
        Identity {
            adapter: "sim".into(),
            endpoint: "embedded".into(),
            description: "simulated inclinometer".into(),
        }
    }
}
