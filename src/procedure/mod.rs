//! Procedures: what a technician runs. A profile says which runs to record and which limits
//! to hold; an [`Acquirer`] records each run into a session directory; the runs are solved,
//! the measurements judged against the limits, and a JSON test record plus a self-contained
//! HTML report are written next to the sessions.
//!
//! Map: [`profile`] the profile schema · `acquirer` the [`Acquirer`] trait and the run plan ·
//! `sim_acquirer`, `replay_acquirer`, `device_acquirer` its three implementations (the
//! embedded simulator, a recorded procedure, a device file) · `run` [`run_procedure`] · `characterize` a gyro characterization's evaluation ·
//! `progress` the progress bar and live estimate · [`console`] the operator panel's link (progress out, prompts in) · [`integrity`] the session checks ·
//! [`record`] `record.json` (its format, read back for a replay) · [`journal`] the record
//! while the procedure runs (written at every step, closed by the emergency stop) ·
//! [`emergency`] the emergency stop (every table's own stop path, then the record) ·
//! [`report`] `report.html`.

mod acquirer;
mod characterize;
pub mod console;
mod device_acquirer;
pub mod emergency;
pub mod integrity;
pub mod journal;
pub mod profile;
mod progress;
pub mod record;
mod replay_acquirer;
pub mod report;
mod run;
mod sim_acquirer;

pub use acquirer::{
    Acquirer, InclinometerReadings, LeanSample, ProcedureError, RunPlan, RunRecording,
};
pub use console::{Console, ConsoleLink, RunLive};
pub use device_acquirer::{
    acquirer_for_device_file, device_session_meta, BlockObserver, DeviceAcquirer, RAW_CAN_LOG,
    TURNTABLE_LOG,
};
pub use journal::RecordJournal;
pub use progress::{progress_bar, RunProgress};
pub use replay_acquirer::{replay_procedure, ReplayAcquirer};
pub use run::{judge, run_procedure, RunContext};
pub use sim_acquirer::SimAcquirer;
