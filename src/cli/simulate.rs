//! `northbench simulate`: write a session directory from the simulator.

use super::exit::ExitStatus;
use super::CliError;
use crate::calibration::read_encoder_error;
use crate::model::Direction;
use crate::simulate::{Scenario, Simulator};
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct SimulateArgs {
    /// Session directory to create (must not already hold a session).
    #[arg(long)]
    pub out: PathBuf,
    /// Scenario file (TOML); flags below override its values.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// True azimuth φ of the turntable zero reference, degrees.
    #[arg(long, allow_hyphen_values = true)]
    pub azimuth_deg: Option<f64>,
    /// Latitude, degrees.
    #[arg(long, allow_hyphen_values = true)]
    pub latitude_deg: Option<f64>,
    /// Recorded duration, s.
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Table rate magnitude, °/s.
    #[arg(long)]
    pub rate_dps: Option<f64>,
    /// Direction: cw (encoder angle increasing) or ccw.
    #[arg(long, value_parser = parse_direction)]
    pub direction: Option<Direction>,
    /// Random seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Encoder periodic error from a calibration file (its `[encoder_error]` table).
    #[arg(long)]
    pub encoder_error: Option<PathBuf>,
}

pub(super) fn simulate(a: SimulateArgs) -> Result<ExitStatus, CliError> {
    let mut sc = match &a.scenario {
        Some(p) => Scenario::read(p)?,
        None => Scenario::default(),
    };
    if let Some(v) = a.azimuth_deg {
        sc.site.azimuth_deg = v;
    }
    if let Some(v) = a.latitude_deg {
        sc.site.latitude_deg = v;
    }
    if let Some(v) = a.duration_s {
        sc.sampling.duration_s = v;
    }
    if let Some(v) = a.rate_dps {
        sc.turntable.rate_dps = v;
    }
    if let Some(d) = a.direction {
        sc.turntable.direction = d;
    }
    if let Some(v) = a.seed {
        sc.sampling.seed = v;
    }
    if let Some(p) = &a.encoder_error {
        sc.encoder.error = read_encoder_error(p)?;
    }
    let origin = a
        .scenario
        .clone()
        .unwrap_or_else(|| PathBuf::from("the command line"));
    sc.validate(&origin)?;
    let n = Simulator::new(&sc).write_session(&a.out)?;
    tracing::info!(
        "wrote {} samples ({} s at {} °/s {}) to {}",
        n,
        sc.sampling.duration_s,
        sc.turntable.rate_dps,
        sc.turntable.direction.as_str(),
        a.out.display()
    );
    println!("{}", a.out.display());
    Ok(ExitStatus::Ok)
}

/// `--direction`: `cw` or `ccw`.
fn parse_direction(s: &str) -> Result<Direction, String> {
    Direction::parse(s).ok_or_else(|| format!("`{s}` is not a direction: cw or ccw"))
}
