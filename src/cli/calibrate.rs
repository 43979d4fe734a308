//! `northbench calibrate`: the encoder's periodic error from CW + CCW runs.

use super::exit::ExitStatus;
use super::CliError;
use crate::calibration::read_encoder_error;
use crate::input::InputError;
use crate::solve::SessionInput;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// Session directories, in both directions (cw and ccw), of one setup.
    #[arg(required = true)]
    pub sessions: Vec<PathBuf>,
    /// Calibration file to write (never overwritten).
    #[arg(long)]
    pub out: PathBuf,
    /// Harmonics 1..=K to estimate.
    #[arg(long, default_value_t = crate::calibration::DEFAULT_HARMONICS)]
    pub harmonics: usize,
    /// An existing calibration to compensate first (the result is the total).
    #[arg(long)]
    pub prior: Option<PathBuf>,
    /// Turntable id to record in the file.
    #[arg(long)]
    pub turntable_id: Option<String>,
    /// Print the harmonics and their uncertainties as JSON.
    #[arg(long)]
    pub json: bool,
    /// Results database the calibration is indexed into (its turntable's drift over time);
    /// default $NORTHBENCH_DB, else records/northbench.sqlite.
    #[arg(long)]
    pub db: Option<String>,
}

pub(super) fn calibrate_cmd(a: CalibrateArgs) -> Result<ExitStatus, CliError> {
    if a.harmonics == 0 {
        return Err(InputError::file("--harmonics", "must be at least 1").into());
    }
    let prior = a.prior.as_deref().map(read_encoder_error).transpose()?;
    if a.out.exists() {
        return Err(InputError::file(
            &a.out,
            "exists already; calibration files are never overwritten",
        )
        .into());
    }
    let inputs = SessionInput::open_all(&a.sessions)?;
    let cal = crate::calibration::calibrate(&inputs, a.harmonics, prior.as_ref())?;
    for w in &cal.solution.warnings {
        tracing::warn!("{w}");
    }
    let names = a.sessions.iter().map(|p| p.display().to_string()).collect();
    cal.to_file(names, a.turntable_id.clone())
        .write_new(&a.out)?;
    super::history::index_calibration_file(a.db.as_deref(), &a.out);
    if a.json {
        let v = serde_json::json!({
            "out": a.out.display().to_string(),
            "a0_arcsec": 0.0,
            "a0_observable": false,
            "harmonics": cal.solution.encoder_harmonics.iter().zip(&cal.encoder_error.harmonics).map(|(est, total)| serde_json::json!({
                "k": total.k,
                "sin_arcsec": total.sin_arcsec,
                "cos_arcsec": total.cos_arcsec,
                "sin_sigma_arcsec": est.sin_sigma_arcsec,
                "cos_sigma_arcsec": est.cos_sigma_arcsec,
            })).collect::<Vec<_>>(),
            "azimuth_deg": cal.solution.azimuth_deg,
            "sessions": cal.solution.sessions,
        });
        println!(
            "{}",
            serde_json::to_string_pretty(&v).map_err(|e| CliError::Io(e.to_string()))?
        );
    } else {
        println!("encoder periodic error, arcsec (measured minus true); A0 is not observable from RLG increments: written as 0");
        for (h, s) in cal.encoder_error.harmonics.iter().zip(&cal.sigmas) {
            println!(
                "  k={:<2} sin {:+.4} ± {:.4}   cos {:+.4} ± {:.4}",
                h.k, h.sin_arcsec, s.sin_sigma_arcsec, h.cos_arcsec, s.cos_sigma_arcsec
            );
        }
        println!("wrote {}", a.out.display());
    }
    Ok(ExitStatus::Ok)
}
