//! northbench: a hardware-in-the-loop test-bench driver for rate-biased ring-laser-gyro (RLG)
//! continuous-rotation north-finders.
//!
//! The pipeline is the same with or without hardware: samples (from the simulator, a mock or a
//! device) → [`session`] directory → [`solve`] → azimuth. Physics and sign conventions live in
//! [`model`].

pub mod calibration;
pub mod cli;
pub mod device;
pub mod error;
pub mod model;
pub mod plot;
pub mod procedure;
pub mod reproduce;
pub mod session;
pub mod simulate;
pub mod solve;
pub mod stop;
pub mod time;
