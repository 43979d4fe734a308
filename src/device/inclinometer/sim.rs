//! The `sim` inclinometer: the simulated bench's lean ([`SimBench::inclinometer_lean_arcsec`],
//! with its injected drift) as an inclinometer mounted as the device file says reads it.

use super::{from_encoder_frame, Inclinometer, LeanReading};
use crate::device::sim::SimBench;
use crate::device::{BoxError, Identity};
use async_trait::async_trait;

/// An inclinometer on the simulated bench.
pub struct SimInclinometer {
    bench: SimBench,
    x_axis_toward_encoder_deg: f64,
}

impl SimInclinometer {
    pub fn new(bench: SimBench, x_axis_toward_encoder_deg: f64) -> Self {
        Self {
            bench,
            x_axis_toward_encoder_deg,
        }
    }
}

#[async_trait]
impl Inclinometer for SimInclinometer {
    async fn read(&mut self) -> Result<LeanReading, BoxError> {
        let (x, y) = self.bench.inclinometer_lean_arcsec();
        Ok(from_encoder_frame(x, y, self.x_axis_toward_encoder_deg))
    }

    fn identity(&self) -> Identity {
        Identity {
            adapter: "sim".into(),
            endpoint: "embedded".into(),
            description: "simulated inclinometer".into(),
        }
    }
}
