//! The `history --html` page: one self-contained HTML file (inline CSS and SVG, no script, no
//! network) with the records selected and two trend plots — the mean azimuth error of each
//! DUT over time against its limit, and each turntable's first harmonic (sin and cos
//! coefficients) over time with 1σ bars.

use super::store::{CalibrationPoint, HistoryRecord};
use crate::plot::{line_chart_svg, Series};
use crate::procedure::report::esc;
use crate::time::parse_utc;
use std::collections::BTreeMap;

/// The azimuth-error limit drawn on the DUT plot: ±`max_arcsec` (and ±marginal), from the
/// profile named.
#[derive(Debug, Clone, PartialEq)]
pub struct AzimuthLimit {
    pub max_arcsec: f64,
    pub marginal_arcsec: Option<f64>,
    pub profile: String,
}

/// The page, titled by `selection` (the filters in words).
pub fn history_html(
    selection: &str,
    records: &[HistoryRecord],
    limit: Option<&AzimuthLimit>,
    calibrations: &[CalibrationPoint],
) -> String {
    let mut times: Vec<i64> = records
        .iter()
        .filter_map(|r| parse_utc(&r.start_utc))
        .collect();
    times.extend(
        calibrations
            .iter()
            .filter_map(|c| c.date_utc.as_deref().and_then(parse_utc)),
    );
    let t0 = times.iter().copied().min().unwrap_or(0);
    let day0 = crate::time::format_utc(t0.max(0) as u64)[..10].to_owned();
    let days = |t: i64| (t - t0) as f64 / 86400.0;
    let x_label = format!("days since {day0} (UTC)");

    let dut_plot = dut_plot(records, limit, &days, &x_label);
    let (turntable_plot, undated) = turntable_plot(calibrations, &days, &x_label);

    let mut html = String::from(concat!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">",
        "<title>northbench history</title><style>",
        "body{font-family:sans-serif;margin:2em;color:#222}",
        "table{border-collapse:collapse;font-size:90%}",
        "td,th{border:1px solid #bbb;padding:3px 8px;text-align:left}",
        ".PASS{color:#1a7f1a;font-weight:bold}.FAIL,.ERROR{color:#c00;font-weight:bold}",
        ".ABORTED{color:#b60;font-weight:bold}figure{margin:1em 0}",
        "</style></head><body>\n"
    ));
    html.push_str(&format!(
        "<h1>northbench history</h1>\n<p id=\"selection\">{} — {} record(s), {} calibration(s)</p>\n",
        esc(selection),
        records.len(),
        calibrations.len()
    ));
    html.push_str("<h2>Azimuth error per DUT</h2>\n");
    html.push_str(&figure("dut-trend", dut_plot));
    html.push_str("<h2>Turntable first harmonic</h2>\n");
    html.push_str(&figure("turntable-trend", turntable_plot));
    if !undated.is_empty() {
        html.push_str(&format!(
            "<p>Not plotted (their date is not a UTC date or time): {}</p>\n",
            esc(&undated.join(", "))
        ));
    }
    html.push_str("<h2>Records</h2>\n<table id=\"records\"><tr><th>id</th><th>start (UTC)</th><th>DUT</th><th>profile</th><th>outcome</th><th>mean error (″)</th><th>turntable</th><th>report</th></tr>\n");
    for r in records {
        html.push_str(&format!(
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td class=\"{}\">{}</td><td>{}</td><td>{}</td><td><a href=\"{}/report.html\">report</a></td></tr>\n",
            r.id,
            esc(&r.start_utc),
            esc(r.dut_serial.as_deref().unwrap_or("-")),
            esc(&r.profile),
            esc(&r.outcome),
            esc(&r.outcome),
            r.mean_azimuth_error_arcsec.map_or("-".into(), |e| format!("{e:+.2}")),
            esc(r.turntable_id.as_deref().unwrap_or("-")),
            esc(&file_url(&r.path)),
        ));
    }
    html.push_str("</table>\n</body></html>\n");
    html
}

/// Mean azimuth error (arcsec) of each DUT's records against time, and the limit lines.
fn dut_plot(
    records: &[HistoryRecord],
    limit: Option<&AzimuthLimit>,
    days: &dyn Fn(i64) -> f64,
    x_label: &str,
) -> Result<String, String> {
    let mut per_dut: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    for r in records {
        if let (Some(t), Some(e)) = (parse_utc(&r.start_utc), r.mean_azimuth_error_arcsec) {
            let dut = r.dut_serial.clone().unwrap_or_else(|| "(no serial)".into());
            per_dut.entry(dut).or_default().push((days(t), e));
        }
    }
    let (x0, x1) = x_range(per_dut.values().flatten().map(|p| p.0));
    let mut series: Vec<Series> = per_dut
        .into_iter()
        .map(|(dut, pts)| Series::markers(dut, pts))
        .collect();
    if let (Some(l), false) = (limit, series.is_empty()) {
        for (name, v) in [
            ("limit", Some(l.max_arcsec)),
            ("marginal", l.marginal_arcsec),
        ] {
            if let Some(v) = v {
                // The band ±v as one outline (one legend entry).
                let label = format!("{name} ±{v}″ ({})", l.profile);
                series.push(Series::line(
                    label,
                    vec![(x0, v), (x1, v), (x1, -v), (x0, -v)],
                ));
            }
        }
    }
    line_chart_svg(
        "mean azimuth − reference, per DUT",
        x_label,
        "arcsec",
        &series,
    )
}

/// Each turntable's k = 1 sin and cos coefficients (arcsec) with 1σ bars against time; also
/// the calibrations whose date is not a time (not plotted).
fn turntable_plot(
    calibrations: &[CalibrationPoint],
    days: &dyn Fn(i64) -> f64,
    x_label: &str,
) -> (Result<String, String>, Vec<String>) {
    let mut per_table: BTreeMap<String, [PointsWithSigma; 2]> = BTreeMap::new();
    let mut undated = Vec::new();
    for c in calibrations {
        let Some(h) = &c.first_harmonic else { continue };
        let id = c.turntable_id.clone().unwrap_or_else(|| "(no id)".into());
        let Some(t) = c.date_utc.as_deref().and_then(parse_utc) else {
            undated.push(format!(
                "{id} ({})",
                c.date_utc.as_deref().unwrap_or("no date")
            ));
            continue;
        };
        let entry = per_table.entry(id).or_default();
        let x = days(t);
        entry[0].0.push((x, h.sin_arcsec));
        entry[0].1.push(h.sin_sigma_arcsec.unwrap_or(f64::NAN));
        entry[1].0.push((x, h.cos_arcsec));
        entry[1].1.push(h.cos_sigma_arcsec.unwrap_or(f64::NAN));
    }
    let series: Vec<Series> = per_table
        .into_iter()
        .flat_map(|(id, [sin, cos])| {
            [
                Series::markers_with_sigma(format!("{id} k=1 sin (A1)"), sin.0, sin.1),
                Series::markers_with_sigma(format!("{id} k=1 cos (B1)"), cos.0, cos.1),
            ]
        })
        .collect();
    (
        line_chart_svg(
            "first harmonic per turntable, ±1σ",
            x_label,
            "arcsec",
            &series,
        ),
        undated,
    )
}

/// Points and the 1σ of each.
type PointsWithSigma = (Vec<(f64, f64)>, Vec<f64>);

fn x_range(xs: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
        (a.min(x), b.max(x))
    });
    if lo.is_finite() {
        (lo, if hi > lo { hi } else { lo + 1.0 })
    } else {
        (0.0, 1.0)
    }
}

/// The plot, or a line saying there was nothing to plot.
fn figure(id: &str, svg: Result<String, String>) -> String {
    match svg {
        Ok(svg) => format!("<figure id=\"{id}\">{svg}</figure>\n"),
        Err(_) => format!("<p id=\"{id}\">Nothing to plot.</p>\n"),
    }
}

/// A record folder as a link (`file://` and the absolute path, percent-encoded).
fn file_url(path: &str) -> String {
    let mut out = String::from("file://");
    for b in path.bytes() {
        match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'/' | b'-' | b'_' | b'.' | b'~' => {
                out.push(b as char)
            }
            _ => out.push_str(&format!("%{b:02X}")),
        }
    }
    out
}
