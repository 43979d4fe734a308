//! `northbench allan`: the overlapping Allan deviation of the RLG's residual rate of one or
//! more sessions of one gyro, and the fit of its noise terms.

use super::exit::ExitStatus;
use super::CliError;
use crate::allan::{analyze, session_residual, AllanReport};
use crate::calibration::read_encoder_error;
use crate::solve::{scan_outliers, SessionInput};
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct AllanArgs {
    /// Session directories of one RLG (static or rotating, one sample period); their terms
    /// are pooled into one curve.
    #[arg(required = true)]
    pub sessions: Vec<PathBuf>,
    /// Encoder calibration file to compensate before forming the residual (an uncompensated
    /// encoder error shows in the curve at the table's period and its harmonics).
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Also write `allan.csv`, `allan.svg` and `allan.json` into this folder (created).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Use a session with gross outliers instead of refusing it (exit 2), as `solve` does: a
    /// bad row's interval is bridged at the model's rate, each line warned about.
    #[arg(long)]
    pub repair_outliers: bool,
}

pub(super) fn allan_cmd(a: AllanArgs) -> Result<ExitStatus, CliError> {
    let calibration = a
        .calibration
        .as_deref()
        .map(read_encoder_error)
        .transpose()?;
    let started = std::time::Instant::now();
    let mut residuals = Vec::with_capacity(a.sessions.len());
    for dir in &a.sessions {
        let input = SessionInput::open(dir)?;
        // Gross outliers, as `solve` scans them: one wrong row is a spike in the curve.
        let scan = scan_outliers(&input)?;
        for n in scan.notes() {
            tracing::warn!("{n}");
        }
        if scan.refuses() && !a.repair_outliers {
            if let Some(refusal) = scan.refusal() {
                return Err(refusal.into());
            }
        }
        for n in scan.repair_notes() {
            tracing::warn!("{n}");
        }
        let input = scan.repair(input)?;
        let r = session_residual(&input.name, &input.meta, &input.source, calibration.clone())
            .map_err(crate::allan::AllanError::from)?;
        if r.static_table {
            tracing::info!(
                "{}: the table turned {:.2} revolutions: the Earth term and the bias are taken out as one constant",
                input.name,
                r.revolutions
            );
        }
        if r.gap_points > 0 {
            tracing::warn!(
                "{}: {} sampling points without a sample or with unknown pulses (dropped frames, repaired rows) bridged: a gap's pulses spread evenly over it",
                input.name,
                r.gap_points
            );
        }
        residuals.push((input.name, r));
    }
    let report = analyze(&residuals)?;
    tracing::debug!(
        "read, residual and curve: {:.1} ms",
        started.elapsed().as_secs_f64() * 1e3
    );
    if report.fit.is_none() {
        tracing::warn!("the curve has too few points for a noise-term fit");
    }
    let json = serde_json::to_string_pretty(&report).map_err(|e| CliError::Io(e.to_string()))?;
    if let Some(dir) = &a.out {
        write_outputs(dir, &report, &json)?;
    }
    if a.json {
        println!("{json}");
    } else {
        print!("{}", format_report(&report));
    }
    Ok(ExitStatus::Ok)
}

fn write_outputs(dir: &std::path::Path, report: &AllanReport, json: &str) -> Result<(), CliError> {
    let io =
        |what: &str, e: std::io::Error| CliError::Io(format!("{}: {what}: {e}", dir.display()));
    std::fs::create_dir_all(dir).map_err(|e| io("cannot create the folder", e))?;
    let names: Vec<&str> = report.sessions.iter().map(|s| s.name.as_str()).collect();
    let svg = report
        .to_svg(&format!("Allan deviation: {}", names.join(", ")))
        .map_err(CliError::Io)?;
    for (file, text) in [
        ("allan.csv", report.to_csv()),
        ("allan.svg", svg),
        ("allan.json", format!("{json}\n")),
    ] {
        std::fs::write(dir.join(file), text).map_err(|e| io(file, e))?;
    }
    Ok(())
}

/// The curve and the terms, for a terminal.
fn format_report(r: &AllanReport) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    for ss in &r.sessions {
        let _ = writeln!(
            s,
            "session  {} ({} increments, {:.1} s, {:.2} rev{})",
            ss.name,
            ss.increments,
            ss.duration_s,
            ss.revolutions,
            if ss.static_table { ", static" } else { "" }
        );
    }
    let _ = writeln!(
        s,
        "{:>12} {:>12} {:>25} {:>10}",
        "tau (s)", "adev (°/h)", "68 % interval (°/h)", "terms"
    );
    for i in 0..r.tau_s.len() {
        let _ = writeln!(
            s,
            "{:>12.4} {:>12.4e} {:>12.4e}..{:<11.4e} {:>10}",
            r.tau_s[i],
            r.adev_deg_per_h[i],
            r.adev_low_deg_per_h[i],
            r.adev_high_deg_per_h[i],
            r.terms[i]
        );
    }
    match &r.fit {
        None => {
            let _ = writeln!(s, "fit      too few points");
        }
        Some(f) => {
            let t = &f.terms;
            let line = |s: &mut String, name: &str, v: Option<f64>, sd: Option<f64>, unit: &str| {
                let _ = match (v, sd) {
                    (Some(v), Some(sd)) => writeln!(s, "{name:<28} {v:.6} ± {sd:.6} {unit}"),
                    _ => writeln!(s, "{name:<28} not resolved by the data"),
                };
            };
            line(
                &mut s,
                "quantization Q",
                t.quantization_arcsec,
                t.quantization_sigma_arcsec,
                "″",
            );
            line(
                &mut s,
                "angle random walk N",
                t.arw_deg_per_sqrt_h,
                t.arw_sigma_deg_per_sqrt_h,
                "°/√h",
            );
            line(
                &mut s,
                "bias instability B",
                t.bias_instability_deg_per_h,
                t.bias_instability_sigma_deg_per_h,
                "°/h",
            );
            line(
                &mut s,
                "rate random walk K",
                t.rate_random_walk_deg_per_h_per_sqrt_h,
                t.rate_random_walk_sigma_deg_per_h_per_sqrt_h,
                "°/h/√h",
            );
            line(
                &mut s,
                "rate ramp R",
                t.rate_ramp_deg_per_h2,
                t.rate_ramp_sigma_deg_per_h2,
                "°/h²",
            );
            let _ = writeln!(
                s,
                "{:<28} {:.1} % per point beyond the intervals",
                "model error",
                100.0 * f.model_error
            );
        }
    }
    s
}
