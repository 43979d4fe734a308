//! `northbench solve`: the azimuth of one session, or of several jointly.

use super::exit::ExitStatus;
use super::CliError;
use crate::calibration::read_encoder_error;
use crate::input::InputError;
use crate::solve::{self, Method, SessionInput, SolveOptions};
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct SolveArgs {
    /// Session directories. Several are solved jointly (one setup; both directions let the
    /// encoder's first harmonic be estimated with the azimuth).
    #[arg(required = true)]
    pub sessions: Vec<PathBuf>,
    /// Estimator.
    #[arg(long, value_enum, default_value_t = Method::Gls)]
    pub method: Method,
    /// Encoder calibration file to compensate before solving.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Use only whole revolutions of each session (the default for a joint solve over both
    /// directions).
    #[arg(long, conflicts_with = "all_samples")]
    pub whole_revolutions: bool,
    /// Use every sample, even in a joint solve over both directions.
    #[arg(long)]
    pub all_samples: bool,
    /// Do not fit a gyro drift (bias only).
    #[arg(long)]
    pub no_drift: bool,
    /// Encoder harmonics 1..=K to estimate jointly (default: 8 with both directions, else 0).
    #[arg(long)]
    pub harmonics: Option<usize>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// Solve a session with gross outliers instead of refusing it (exit 2): a row whose pulses
    /// are far beyond the noise, or a time step off the sampling period, has its increment
    /// left out; a sample whose angle or time is off is dropped and its pulses carried into
    /// the next row. Warns naming every line.
    #[arg(long)]
    pub repair_outliers: bool,
}

pub(super) fn solve_cmd(a: SolveArgs) -> Result<ExitStatus, CliError> {
    if a.method == Method::Paper {
        let conflicts = [
            ("--harmonics", a.harmonics.is_some()),
            ("--no-drift", a.no_drift),
            ("--all-samples", a.all_samples),
        ];
        if let Some((flag, _)) = conflicts.iter().find(|(_, set)| *set) {
            return Err(InputError::file(
                flag,
                "has no meaning with --method paper (the paper's fit has no harmonic, bias or drift terms)",
            )
            .into());
        }
    }
    let calibration = a
        .calibration
        .as_deref()
        .map(read_encoder_error)
        .transpose()?;
    let opts = SolveOptions {
        method: a.method,
        whole_revolutions: match (a.whole_revolutions, a.all_samples) {
            (true, _) => Some(true),
            (_, true) => Some(false),
            _ => None,
        },
        drift: !a.no_drift,
        calibration,
        harmonics: a.harmonics,
        residual_profile: false,
    };
    let inputs = SessionInput::open_all(&a.sessions)?;
    // Gross outliers, scanned in the solve's first pass: refused, or repaired when asked.
    let started = std::time::Instant::now();
    let checked = solve::solve_checked(inputs, &opts, a.repair_outliers)?;
    tracing::debug!(
        "scan and solve: {:.1} ms",
        started.elapsed().as_secs_f64() * 1e3
    );
    let sol = match checked {
        solve::Checked::Refused { scans, refusal } => {
            for n in scans.iter().flat_map(|s| s.notes()) {
                tracing::warn!("{n}");
            }
            return Err(refusal.into());
        }
        solve::Checked::Solved {
            mut solution,
            scans,
            ..
        } => {
            // What the scan found (gaps, repairs) first, then the solver's own warnings.
            let mut notes: Vec<String> = scans.iter().flat_map(|s| s.notes()).collect();
            notes.extend(scans.iter().flat_map(|s| s.repair_notes()));
            notes.append(&mut solution.warnings);
            solution.warnings = notes;
            solution
        }
    };
    for w in &sol.warnings {
        tracing::warn!("{w}");
    }
    if a.json {
        let text = serde_json::to_string_pretty(&sol).map_err(|e| CliError::Io(e.to_string()))?;
        println!("{text}");
    } else {
        print!("{}", format_solution(&sol));
    }
    Ok(ExitStatus::Ok)
}

/// A technician-readable summary.
pub fn format_solution(sol: &solve::Solution) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "azimuth      {:.4}° ± {:.1}″ (1σ, {:?})",
        sol.azimuth_deg, sol.azimuth_sigma_arcsec, sol.method
    );
    if let (Some(r), Some(e)) = (sol.reference_azimuth_deg, sol.error_vs_reference_arcsec) {
        let _ = writeln!(s, "reference    {r:.4}°  (azimuth − reference: {e:+.1}″)");
    }
    let _ = writeln!(
        s,
        "earth rate   {:.4e} rad/s fitted, {:.4e} expected (ratio {:.4})",
        sol.earth_amplitude_rad_per_s,
        sol.expected_earth_amplitude_rad_per_s,
        sol.earth_amplitude_ratio
    );
    let _ = writeln!(s, "tilt         {}", sol.tilt.summary());
    for h in &sol.encoder_harmonics {
        let _ = writeln!(
            s,
            "encoder k={}  sin {:+.4}″ ± {:.4}, cos {:+.4}″ ± {:.4}",
            h.k, h.sin_arcsec, h.sin_sigma_arcsec, h.cos_arcsec, h.cos_sigma_arcsec
        );
    }
    for ss in &sol.sessions {
        let _ = writeln!(
            s,
            "session      {} ({}, {} of {} samples, {:.1} s, {:.2} rev){}",
            ss.name,
            ss.direction,
            ss.samples_used,
            ss.samples_total,
            ss.duration_s,
            ss.revolutions,
            if ss.complete { "" } else { " INCOMPLETE" }
        );
        if let Some(b) = ss.gyro_bias_deg_per_h {
            let _ = writeln!(s, "  gyro bias  {b:+.5} °/h");
        }
        let _ = writeln!(
            s,
            "  residual   {:.4}″ rms per sample; noise: ARW {:.5} °/√h, quantization {:.4}″ ({})",
            ss.residual_rms_arcsec,
            ss.noise.arw_deg_per_sqrt_h,
            ss.noise.quantization_sigma_arcsec,
            ss.noise.source
        );
    }
    s
}
