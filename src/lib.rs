//! northbench: a hardware-in-the-loop test-bench driver for rate-biased ring-laser-gyro (RLG)
//! continuous-rotation north-finders.
//!
//! The pipeline is the same with or without hardware: samples (from the simulator, a mock or a
//! device) → [`session`] directory → [`solve()`] → azimuth. Physics and sign conventions live in
//! [`model`] (and `docs/physics.md`).
//!
//! # The API
//!
//! The entry types are re-exported here; each layer module's own docs list the rest of what it
//! offers. The layers, bottom to top (a module uses only those below it; `.ci/run` checks):
//!
//! | layer | modules |
//! |---|---|
//! | plumbing | [`input`] (user-input errors with file, line, key), [`stop`] (the operator's stop token), `time`, `plot`, `cores` (threads for in-memory work, and jobs such as the sessions of a joint solve a core each), `memory` (large buffers on huge pages) |
//! | physics | [`model`]: constants, conventions, [`Direction`], the encoder error, the bench physics |
//! | interchange | [`session`]: the session directory format, [`SampleSource`] |
//! | producers and solvers | [`simulate`] · [`solve`](mod@solve) (neither uses the other) |
//! | calibration | [`calibration`]: encoder periodic error from CW + CCW runs · [`allan`]: the Allan deviation and noise terms of an RLG · [`characterization`]: DUT files (an RLG's noise terms) |
//! | hardware and figures | [`device`]: adapters, mocks, virtual servers · [`reproduce`]: the paper's figures |
//! | procedures | [`procedure`]: profiles, runs, records, reports |
//! | results and panel | [`results`]: the results database · [`serve`]: the operator panel (a web server on the procedures) |
//! | command line | [`cli`]: one file per subcommand, the exit codes |

#![warn(unreachable_pub)]

pub mod allan;
pub mod calibration;
pub mod characterization;
pub mod cli;
mod cores;
pub mod device;
pub mod input;
mod memory;
pub mod model;
mod plot;
pub mod procedure;
pub mod reproduce;
pub mod results;
pub mod serve;
pub mod session;
pub mod simulate;
pub mod solve;
pub mod stop;
mod time;

pub use calibration::{calibrate, CalibrationFile};
pub use device::file::DeviceFile;
pub use device::{open_devices, BoxError, DeviceError, Devices, ErrorKind, RlgSource, Turntable};
pub use input::InputError;
pub use model::{Direction, EncoderError};
pub use procedure::profile::Profile;
pub use procedure::record::{Outcome, TestRecord};
pub use procedure::{
    acquirer_for_device_file, run_procedure, Acquirer, DeviceAcquirer, ProcedureError, RunContext,
    SimAcquirer,
};
pub use session::{Sample, SampleSource, Session, SessionMeta, SessionWriter};
pub use simulate::{Scenario, Simulator};
pub use solve::{solve, Method, SessionInput, Solution, SolveError, SolveOptions};
pub use stop::StopToken;
