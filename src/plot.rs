//! SVG line charts (plotters' SVG backend: no system fonts, no -dev packages).

use plotters::prelude::*;

/// One named series of (x, y) points.
pub(crate) struct Series {
    pub(crate) name: String,
    pub(crate) points: Vec<(f64, f64)>,
    /// Draw markers instead of a line.
    pub(crate) markers: bool,
    /// 1σ of each point's y (markers only; empty: no error bars), drawn as ±σ bars.
    pub(crate) sigma: Vec<f64>,
}

impl Series {
    pub(crate) fn line(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Series {
            name: name.into(),
            points,
            markers: false,
            sigma: Vec::new(),
        }
    }

    pub(crate) fn markers(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Series {
            name: name.into(),
            points,
            markers: true,
            sigma: Vec::new(),
        }
    }

    /// Markers with ±1σ error bars (`sigma[i]` for `points[i]`; a non-finite σ draws none).
    pub(crate) fn markers_with_sigma(
        name: impl Into<String>,
        points: Vec<(f64, f64)>,
        sigma: Vec<f64>,
    ) -> Self {
        Series {
            sigma,
            ..Series::markers(name, points)
        }
    }

    /// The y extent of a point with its bar.
    fn y_extent(&self, i: usize) -> (f64, f64) {
        let y = self.points[i].1;
        match self.sigma.get(i) {
            Some(s) if s.is_finite() => (y - s.abs(), y + s.abs()),
            _ => (y, y),
        }
    }
}

const COLOURS: [RGBColor; 6] = [
    RGBColor(0x1f, 0x77, 0xb4),
    RGBColor(0xd6, 0x27, 0x28),
    RGBColor(0x2c, 0xa0, 0x2c),
    RGBColor(0xff, 0x7f, 0x0e),
    RGBColor(0x94, 0x67, 0xbd),
    RGBColor(0x8c, 0x56, 0x4b),
];

/// Draw each series (markers or a line, the points `keep` accepts) with its legend entry, in
/// the palette's colours from `first_colour` on.
fn draw_series<'a, DB, X, Y>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<X, Y>>,
    series: &[Series],
    first_colour: usize,
    keep: impl Fn(f64, f64) -> bool,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>>
where
    DB: DrawingBackend + 'a,
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    for (i, s) in series.iter().enumerate() {
        let colour = COLOURS[(first_colour + i) % COLOURS.len()];
        let pts = s.points.iter().copied().filter(|&(x, y)| keep(x, y));
        let anno = if s.markers {
            let bars = s
                .points
                .iter()
                .zip(&s.sigma)
                .filter(|&(&(x, y), &sd)| keep(x, y) && sd.is_finite())
                .map(|(&(x, y), &sd)| {
                    PathElement::new(vec![(x, y - sd.abs()), (x, y + sd.abs())], colour)
                });
            chart.draw_series(bars)?;
            chart.draw_series(pts.map(|p| Circle::new(p, 3, colour.filled())))?
        } else {
            chart.draw_series(LineSeries::new(pts, colour.stroke_width(2)))?
        };
        anno.label(s.name.clone()).legend(move |(x, y)| {
            PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
        });
    }
    Ok(())
}

/// Render a chart to an SVG string.
pub(crate) fn line_chart_svg(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<String, String> {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for s in series {
        for (i, &(x, y)) in s.points.iter().enumerate() {
            if x.is_finite() && y.is_finite() {
                let (lo, hi) = s.y_extent(i);
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(lo);
                y1 = y1.max(hi);
            }
        }
    }
    if x0 > x1 {
        return Err(format!("{title}: nothing to plot"));
    }
    if x1 - x0 < 1e-12 {
        x1 = x0 + 1.0;
    }
    let pad = ((y1 - y0).abs() * 0.08).max(1e-12);
    let (y0, y1) = (y0 - pad, y1 + pad);
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, (760, 440)).into_drawing_area();
        let e = |e: DrawingAreaErrorKind<_>| format!("{title}: {e}");
        root.fill(&WHITE).map_err(e)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(64)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .draw()
            .map_err(e)?;
        draw_series(&mut chart, series, 0, |x, y| x.is_finite() && y.is_finite()).map_err(e)?;
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(e)?;
        root.present().map_err(e)?;
    }
    Ok(out)
}

/// A shaded band between two curves: `(x, low, high)` points.
pub(crate) struct Band {
    pub(crate) name: String,
    pub(crate) points: Vec<(f64, f64, f64)>,
}

/// Render a chart with logarithmic axes (both), with shaded bands under the series, to an
/// SVG string. Non-positive values are left out.
pub(crate) fn log_log_chart_svg(
    title: &str,
    x_label: &str,
    y_label: &str,
    bands: &[Band],
    series: &[Series],
) -> Result<String, String> {
    let ok = |v: f64| v.is_finite() && v > 0.0;
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    let mut take = |x: f64, y: f64| {
        if ok(x) && ok(y) {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    };
    for b in bands {
        for &(x, lo, hi) in &b.points {
            take(x, lo);
            take(x, hi);
        }
    }
    for s in series {
        for &(x, y) in &s.points {
            take(x, y);
        }
    }
    if x0 > x1 {
        return Err(format!("{title}: nothing to plot"));
    }
    let (x0, x1) = (x0 / 1.3, x1 * 1.3);
    let (y0, y1) = (y0 / 1.5, y1 * 1.5);
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, (760, 520)).into_drawing_area();
        let e = |e: DrawingAreaErrorKind<_>| format!("{title}: {e}");
        root.fill(&WHITE).map_err(e)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(72)
            .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .x_label_formatter(&|v| format!("{v:.0e}"))
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .draw()
            .map_err(e)?;
        for (i, b) in bands.iter().enumerate() {
            let colour = COLOURS[i % COLOURS.len()];
            let pts: Vec<_> = b
                .points
                .iter()
                .copied()
                .filter(|&(x, lo, hi)| ok(x) && ok(lo) && ok(hi))
                .collect();
            let outline: Vec<(f64, f64)> = pts
                .iter()
                .map(|&(x, lo, _)| (x, lo))
                .chain(pts.iter().rev().map(|&(x, _, hi)| (x, hi)))
                .collect();
            chart
                .draw_series(std::iter::once(Polygon::new(outline, colour.mix(0.18))))
                .map_err(e)?
                .label(b.name.clone())
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 18, y + 5)], colour.mix(0.3).filled())
                });
        }
        draw_series(&mut chart, series, bands.len(), |x, y| ok(x) && ok(y)).map_err(e)?;
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(e)?;
        root.present().map_err(e)?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_series_and_labels() {
        let s = line_chart_svg(
            "t",
            "x (deg)",
            "y (arcsec)",
            &[
                Series::line("a", vec![(0.0, 0.0), (1.0, 1.0)]),
                Series::markers("b", vec![(0.5, 0.2)]),
            ],
        )
        .unwrap();
        assert!(s.starts_with("<svg"));
        assert!(
            s.contains("x (deg)") && s.contains("\na\n") && s.contains("\nb\n"),
            "{s}"
        );
        assert!(line_chart_svg("empty", "x", "y", &[]).is_err());
    }

    #[test]
    fn log_log_charts_draw_bands_and_leave_out_non_positive_values() {
        let s = log_log_chart_svg(
            "allan",
            "tau (s)",
            "sigma (deg/h)",
            &[Band {
                name: "band".into(),
                points: vec![(0.01, 1.0, 2.0), (1.0, 0.1, 0.2), (10.0, -1.0, 0.1)],
            }],
            &[Series::line(
                "curve",
                vec![(0.01, 1.4), (1.0, 0.14), (0.0, 5.0)],
            )],
        )
        .unwrap();
        assert!(
            s.contains("<polygon") && s.contains("\ncurve\n") && s.contains("tau (s)"),
            "{s}"
        );
        assert!(log_log_chart_svg(
            "none",
            "x",
            "y",
            &[],
            &[Series::line("z", vec![(0.0, 1.0)])]
        )
        .is_err());
    }
}
