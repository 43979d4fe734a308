//! `northbench reproduce`: the paper's Fig. 2, a Table 1 analogue and a Fig. 3 curve.

use super::exit::ExitStatus;
use super::CliError;
use crate::input::InputError;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct ReproduceArgs {
    /// Directory for the CSV and SVG files (created; existing files are not overwritten).
    #[arg(long)]
    pub out: PathBuf,
    /// Shorter runs and a coarser azimuth grid (seconds instead of a minute).
    #[arg(long)]
    pub quick: bool,
}

pub(super) fn reproduce_cmd(a: ReproduceArgs) -> Result<ExitStatus, CliError> {
    use crate::reproduce::{reproduce, Fidelity};
    let fidelity = if a.quick {
        Fidelity::Quick
    } else {
        Fidelity::Paper
    };
    for name in crate::reproduce::OUTPUTS {
        let p = a.out.join(name);
        if p.exists() {
            return Err(InputError::file(p, "exists already; choose an empty --out").into());
        }
    }
    let rep = reproduce(&a.out, fidelity).map_err(CliError::Io)?;
    println!("Fig. 2 (paper method, L = θ = 30°, 10°/s): peak azimuth error per first-harmonic amplitude");
    for (i, amp) in rep.fig2.amplitudes_arcsec.iter().enumerate() {
        let peak = rep.fig2.peak_deg(i);
        println!(
            "  {amp}″: {peak:.4}° simulated, {:.4}° eq. (11)",
            rep.fig2.analytic_peak_deg[i]
        );
    }
    println!(
        "Table 1 analogue (φ = 226.540°, L = 28.2°, θ = 30°, eq. 12 encoder, ARW 0.0003°/√h):"
    );
    for r in &rep.table1 {
        println!(
            "  {:<38} {:<5} mean {:.4}° (error {:+.4}°), σ {:.1}″ over {} runs",
            r.case, r.method, r.mean_azimuth_deg, r.mean_error_deg, r.std_arcsec, r.runs
        );
    }
    println!(
        "Fig. 3: calibrated encoder curve within {:.4}″ of eq. (12) (A0 excluded)",
        rep.fig3.max_abs_difference_arcsec
    );
    println!(
        "wrote fig2.csv/svg, table1.csv, fig3.csv/svg, reproduction.json to {}",
        a.out.display()
    );
    Ok(ExitStatus::Ok)
}
