//! A self-contained HTML report (inline SVG, no external assets) of a test record.

use super::record::{Outcome, TestRecord};
use crate::plot::{line_chart_svg, Series};
use std::fmt::Write as _;

/// Text escaped for HTML (element text and double-quoted attributes).
pub(crate) fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn badge(o: Outcome) -> String {
    let (txt, colour) = match o {
        Outcome::Pass => ("PASS", "#2c7a2c"),
        Outcome::Marginal => ("MARGINAL", "#b07800"),
        Outcome::Fail => ("FAIL", "#b02020"),
        Outcome::Aborted => ("ABORTED", "#555"),
        Outcome::Error => ("ERROR", "#555"),
        Outcome::Info => ("INFO", "#336"),
        Outcome::Running => ("RUNNING", "#336"),
    };
    format!("<span style=\"color:#fff;background:{colour};padding:1px 6px;border-radius:3px\">{txt}</span>")
}

/// Render the report.
pub fn render(rec: &TestRecord) -> String {
    let mut h = String::new();
    let _ = write!(
        h,
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>northbench: {}</title>\
         <style>body{{font-family:sans-serif;margin:2em;max-width:64em}}table{{border-collapse:collapse}}\
         td,th{{border:1px solid #ccc;padding:3px 8px;text-align:left}}</style></head><body>",
        esc(&rec.profile_name)
    );
    let _ = write!(
        h,
        "<h1>{} {}</h1>",
        esc(&rec.profile_name),
        badge(rec.outcome)
    );
    let _ = write!(h, "<table>");
    for (k, v) in [
        ("DUT", rec.dut_serial.clone().unwrap_or_else(|| "—".into())),
        (
            "operator",
            rec.operator.clone().unwrap_or_else(|| "—".into()),
        ),
        ("station", rec.station.clone()),
        ("devices", rec.devices.clone()),
        (
            "profile",
            format!("{} (sha256 {})", rec.profile, rec.profile_sha256),
        ),
        (
            "calibration applied",
            match (&rec.calibration_file, &rec.calibration_sha256) {
                (Some(f), Some(h)) => format!("{f} (sha256 {h})"),
                _ => "none".into(),
            },
        ),
        (
            "DUT characterization",
            match (&rec.dut_file, &rec.dut_sha256) {
                (Some(f), Some(h)) => format!("{f} (sha256 {h}): its ARW in every solve"),
                _ => "none".into(),
            },
        ),
        ("software", format!("northbench {}", rec.software_version)),
        (
            "start / end (UTC)",
            format!(
                "{} / {}",
                rec.start_utc,
                rec.end_utc.clone().unwrap_or_default()
            ),
        ),
    ] {
        let _ = write!(h, "<tr><th>{}</th><td>{}</td></tr>", esc(k), esc(&v));
    }
    let _ = write!(h, "</table>");
    if let Some(e) = &rec.error {
        let _ = write!(h, "<p><b>{}</b>: {}</p>", rec.outcome, esc(e));
    }
    let _ = write!(h, "<h2>Runs</h2><table><tr><th>run</th><th>session</th><th>direction</th><th>rate °/s</th><th>base °</th><th>ended</th><th>samples</th><th>azimuth °</th><th>σ ″</th><th>error ″</th><th>Earth-rate ratio</th><th>ARW °/√h (source)</th><th>tilt</th><th>sync</th><th>complete</th></tr>");
    let num = |v: f64, digits: usize| {
        if v.is_finite() {
            format!("{v:.digits$}")
        } else {
            "—".into()
        }
    };
    for r in &rec.runs {
        let _ = write!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            r.run,
            esc(&r.session),
            esc(&r.direction),
            r.rate_dps,
            r.base_angle_deg,
            r.ended.as_str(),
            r.samples,
            num(r.azimuth_deg, 4),
            num(r.azimuth_sigma_arcsec, 1),
            r.error_arcsec.map_or("—".into(), |e| format!("{e:+.1}")),
            num(r.earth_amplitude_ratio, 4),
            match (r.arw_deg_per_sqrt_h, &r.noise_source) {
                (Some(n), Some(src)) => format!("{n:.5} ({})", esc(src)),
                _ => "—".into(),
            },
            esc(&tilt_cell(r)),
            esc(r.sync_mode.as_deref().unwrap_or("—")),
            if r.complete { "yes" } else { "NO" }
        );
    }
    let _ = write!(h, "</table>");
    // Azimuth error per run against the limits.
    let errs: Vec<(f64, f64)> = rec
        .runs
        .iter()
        .enumerate()
        .filter_map(|(i, r)| r.error_arcsec.map(|e| ((i + 1) as f64, e)))
        .collect();
    if !errs.is_empty() {
        let mut series = vec![Series::markers("azimuth − reference (″)", errs.clone())];
        let limit = rec
            .phases
            .iter()
            .flat_map(|p| &p.measurements)
            .find(|m| m.name == "mean azimuth − reference")
            .and_then(|m| m.limit);
        let x1 = errs.len() as f64 + 0.5;
        if let Some(l) = limit {
            series.push(Series::line(
                "+limit (on the mean)",
                vec![(0.5, l.max), (x1, l.max)],
            ));
            series.push(Series::line(
                "−limit (on the mean)",
                vec![(0.5, -l.max), (x1, -l.max)],
            ));
            if let Some(m) = l.marginal {
                series.push(Series::line(
                    "±marginal (on the mean)",
                    vec![(0.5, m), (x1, m)],
                ));
                series.push(Series::line("", vec![(0.5, -m), (x1, -m)]));
            }
        }
        if let Ok(svg) = line_chart_svg(
            "Azimuth per run against the reference",
            "run",
            "azimuth − reference (arcsec)",
            &series,
        ) {
            h.push_str("<h2>Azimuth against the reference</h2>");
            h.push_str(&svg);
        }
    }
    let profiles: Vec<Series> = rec
        .runs
        .iter()
        .enumerate()
        .filter(|(_, r)| !r.residual_profile.is_empty())
        .map(|(i, r)| {
            Series::line(
                format!("run {} ({})", i + 1, r.direction),
                r.residual_profile.clone(),
            )
        })
        .collect();
    if !profiles.is_empty() {
        if let Ok(svg) = line_chart_svg(
            "Residual angle against table angle (as encoder error)",
            "table angle (deg)",
            "−(cumulative residual)/sinθ (arcsec)",
            &profiles,
        ) {
            h.push_str("<h2>Residuals against angle</h2><p>The gyro angle the fit leaves unexplained, scaled as an encoder error: a curve that repeats from run to run is the encoder's periodic error (less its first harmonic, which the fit takes into the Earth term); a flat band is noise.</p>");
            h.push_str(&svg);
        }
    }
    if let Some(cal) = &rec.calibration {
        let pts: Vec<(f64, f64)> = (0..=360)
            .map(|d| (d as f64, cal.error_arcsec((d as f64).to_radians())))
            .collect();
        if let Ok(svg) = line_chart_svg(
            "Calibrated encoder periodic error (cf. the paper's Fig. 3)",
            "table angle (deg)",
            "f(α) (arcsec)",
            &[Series::line("calibration", pts)],
        ) {
            h.push_str("<h2>Calibration curve</h2>");
            h.push_str(&svg);
        }
    }
    if let Some(allan) = &rec.allan {
        if let Ok(svg) = allan.to_svg("Allan deviation of the residual rate") {
            h.push_str("<h2>Allan deviation</h2><p>How the gyro's residual rate averages down with the averaging time τ: slope −1 is the counter's quantization Q, −½ the angle random walk N (read N as σ at τ = 1 h, in °/h), a flat floor the bias instability B (at 0.664·B), +½ rate random walk K. The band is each point's 68 % interval; the straight lines are the fitted terms.</p>");
            h.push_str(&svg);
        }
        if let Some(f) = &allan.fit {
            let t = &f.terms;
            let row = |name: &str, v: Option<f64>, s: Option<f64>, unit: &str| match (v, s) {
                (Some(v), Some(s)) => format!(
                    "<tr><td>{}</td><td>{v:.6} ± {s:.6}</td><td>{}</td></tr>",
                    esc(name),
                    esc(unit)
                ),
                _ => format!(
                    "<tr><td>{}</td><td>not resolved by the data</td><td>{}</td></tr>",
                    esc(name),
                    esc(unit)
                ),
            };
            h.push_str("<table><tr><th>term</th><th>value ± 1σ</th><th>unit</th></tr>");
            h.push_str(&row(
                "quantization Q",
                t.quantization_arcsec,
                t.quantization_sigma_arcsec,
                "″",
            ));
            h.push_str(&row(
                "angle random walk N",
                t.arw_deg_per_sqrt_h,
                t.arw_sigma_deg_per_sqrt_h,
                "°/√h",
            ));
            h.push_str(&row(
                "bias instability B",
                t.bias_instability_deg_per_h,
                t.bias_instability_sigma_deg_per_h,
                "°/h",
            ));
            h.push_str(&row(
                "rate random walk K",
                t.rate_random_walk_deg_per_h_per_sqrt_h,
                t.rate_random_walk_sigma_deg_per_h_per_sqrt_h,
                "°/h/√h",
            ));
            h.push_str(&row(
                "rate ramp R",
                t.rate_ramp_deg_per_h2,
                t.rate_ramp_sigma_deg_per_h2,
                "°/h²",
            ));
            h.push_str("</table>");
        }
        if let Some(f) = &rec.written_dut_file {
            h.push_str(&format!(
                "<p>DUT characterization file written: <code>{}</code> (SHA-256 {}).</p>",
                esc(f),
                esc(rec.written_dut_sha256.as_deref().unwrap_or(""))
            ));
        }
    }
    h.push_str("<h2>Measurements</h2><table><tr><th>phase</th><th>measurement</th><th>value</th><th>unit</th><th>limit |x| ≤</th><th>marginal</th><th>outcome</th></tr>");
    for p in &rec.phases {
        for m in &p.measurements {
            let _ = write!(
                h,
                "<tr><td>{}</td><td>{}</td><td>{:.6}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                esc(&p.name),
                esc(&m.name),
                m.value,
                esc(&m.unit),
                m.limit.map_or("—".into(), |l| l.max.to_string()),
                m.limit.and_then(|l| l.marginal).map_or("—".into(), |v| v.to_string()),
                badge(m.outcome)
            );
        }
    }
    h.push_str("</table>");
    let warnings: Vec<&String> = rec
        .runs
        .iter()
        .flat_map(|r| {
            r.end_reason
                .iter()
                .chain(&r.warnings)
                .chain(&r.integrity_notes)
        })
        .collect();
    if !warnings.is_empty() {
        h.push_str("<h2>Notes</h2><ul>");
        for w in warnings {
            let _ = write!(h, "<li>{}</li>", esc(w));
        }
        h.push_str("</ul>");
    }
    h.push_str("</body></html>\n");
    h
}

/// The run's tilt, and how far the inclinometer's lean moved during the run (when it has one).
fn tilt_cell(r: &super::record::RunSummary) -> String {
    let tilt = r.tilt.as_deref().unwrap_or("—");
    match &r.inclinometer {
        None => tilt.to_string(),
        Some(i) => match i.change_arcsec {
            Some(c) => format!(
                "{tilt}; inclinometer moved {c:.2}″ during the run (limit {}″)",
                i.max_change_arcsec
            ),
            None => format!("{tilt}; no inclinometer reading after the run"),
        },
    }
}
