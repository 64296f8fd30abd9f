//! SVG and PNG figures with plotters, text drawn from an embedded font
//! (DejaVu Sans, `assets/fonts/`) so no system font library is needed.

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

use crate::simulation::FlightRecord;
use rssi_core::geometry::{Point3, RegionOfInterest};
use rssi_core::session::ELLIPSE_PROBABILITY;

const FONT: &str = "sans-serif";
const FIGURE_PX: (u32, u32) = (1000, 700);
const TRAJECTORY_PX: (u32, u32) = (900, 900);

fn register_embedded_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid TrueType font shipped with the crate; a failure
        // would only leave text undrawn in PNGs, so it is not fatal.
        let _ = register_font(
            FONT,
            FontStyle::Normal,
            include_bytes!("../../assets/fonts/DejaVuSans.ttf"),
        );
    });
}

fn palette(i: usize) -> RGBColor {
    const COLOURS: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(23, 190, 207),
    ];
    COLOURS[i % COLOURS.len()]
}

type Series<'a> = &'a [(String, Vec<(f64, f64)>)];

fn draw_lines<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: Series<'_>,
    bound: Option<(&str, &[(f64, f64)])>,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("plot: {e:?}");
    root.fill(&WHITE).map_err(err)?;
    let all = series
        .iter()
        .flat_map(|(_, p)| p.iter())
        .chain(bound.iter().flat_map(|(_, p)| p.iter()))
        .filter(|(_, y)| y.is_finite() && *y > 0.0);
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for (x, y) in all {
        x0 = x0.min(*x);
        x1 = x1.max(*x);
        y0 = y0.min(*y);
        y1 = y1.max(*y);
    }
    if !x0.is_finite() {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.1, 1.0);
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    let (y0, y1) = ((y0 * 0.7).max(1e-3), (y1 * 1.4).max(y0 * 2.0));
    let mut chart = ChartBuilder::on(&root)
        .caption(title, (FONT, 22))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, (y0..y1).log_scale())
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .label_style((FONT, 14))
        .draw()
        .map_err(err)?;
    for (i, (name, points)) in series.iter().enumerate() {
        let colour = palette(i);
        let pts: Vec<(f64, f64)> = points
            .iter()
            .copied()
            .filter(|(_, y)| y.is_finite() && *y > 0.0)
            .collect();
        chart
            .draw_series(LineSeries::new(pts.clone(), colour.stroke_width(2)))
            .map_err(err)?
            .label(name.as_str())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
        chart
            .draw_series(pts.iter().map(|p| Circle::new(*p, 3, colour.filled())))
            .map_err(err)?;
    }
    if let Some((name, points)) = bound {
        let pts: Vec<(f64, f64)> = points
            .iter()
            .copied()
            .filter(|(_, y)| y.is_finite() && *y > 0.0)
            .collect();
        chart
            .draw_series(DashedLineSeries::new(pts, 8, 5, BLACK.stroke_width(2)))
            .map_err(err)?
            .label(name)
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FONT, 13))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

/// A log-scale line chart written as `<stem>.svg` and `<stem>.png`.
pub fn line_chart(
    stem: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: Series<'_>,
    bound: Option<(&str, &[(f64, f64)])>,
) -> anyhow::Result<Vec<PathBuf>> {
    register_embedded_font();
    let svg = stem.with_extension("svg");
    let png = stem.with_extension("png");
    draw_lines(
        SVGBackend::new(&svg, FIGURE_PX).into_drawing_area(),
        title,
        x_label,
        y_label,
        series,
        bound,
    )?;
    draw_lines(
        BitMapBackend::new(&png, FIGURE_PX).into_drawing_area(),
        title,
        x_label,
        y_label,
        series,
        bound,
    )?;
    Ok(vec![svg, png])
}

/// Colour of an RSSI between `lo` and `hi` (blue weak → red strong).
fn rssi_colour(rssi: f64, lo: f64, hi: f64) -> RGBColor {
    let t = if hi > lo {
        ((rssi - lo) / (hi - lo)).clamp(0.0, 1.0)
    } else {
        0.5
    };
    RGBColor(
        (255.0 * t) as u8,
        (60.0 + 80.0 * (1.0 - (2.0 * t - 1.0).abs())) as u8,
        (255.0 * (1.0 - t)) as u8,
    )
}

fn draw_trajectory<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    roi: &RegionOfInterest,
    record: &FlightRecord,
    source: &Point3,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("plot: {e:?}");
    root.fill(&WHITE).map_err(err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, (FONT, 20))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(roi.x_min_m..roi.x_max_m, roi.y_min_m..roi.y_max_m)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("east (m)")
        .y_desc("north (m)")
        .label_style((FONT, 13))
        .draw()
        .map_err(err)?;
    let samples: Vec<_> = record.legs.iter().flatten().collect();
    let lo = samples
        .iter()
        .map(|s| s.rssi_dbm)
        .fold(f64::INFINITY, f64::min);
    let hi = samples
        .iter()
        .map(|s| s.rssi_dbm)
        .fold(f64::NEG_INFINITY, f64::max);
    let path: Vec<(f64, f64)> = samples
        .iter()
        .map(|s| (s.position.x_m, s.position.y_m))
        .collect();
    chart
        .draw_series(LineSeries::new(
            path,
            RGBColor(120, 120, 120).stroke_width(1),
        ))
        .map_err(err)?
        .label("legs flown")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RGBColor(120, 120, 120)));
    chart
        .draw_series(samples.iter().map(|s| {
            Circle::new(
                (s.position.x_m, s.position.y_m),
                3,
                rssi_colour(s.rssi_dbm, lo, hi).filled(),
            )
        }))
        .map_err(err)?
        .label(format!("samples ({lo:.0} … {hi:.0} dBm, blue → red)"))
        .legend(|(x, y)| Circle::new((x + 10, y), 3, RED.filled()));
    chart
        .draw_series(record.outcomes.iter().map(|o| {
            Cross::new(
                (o.leg.estimate.x_m, o.leg.estimate.y_m),
                4,
                RGBColor(148, 103, 189),
            )
        }))
        .map_err(err)?
        .label("per-leg estimates")
        .legend(|(x, y)| Cross::new((x + 10, y), 4, RGBColor(148, 103, 189)));
    let est_path: Vec<(f64, f64)> = record
        .outcomes
        .iter()
        .map(|o| (o.estimate.x_m, o.estimate.y_m))
        .collect();
    chart
        .draw_series(LineSeries::new(
            est_path,
            RGBColor(44, 160, 44).stroke_width(2),
        ))
        .map_err(err)?
        .label("session estimate after each leg")
        .legend(|(x, y)| {
            PathElement::new(
                vec![(x, y), (x + 20, y)],
                RGBColor(44, 160, 44).stroke_width(2),
            )
        });
    chart
        .draw_series(std::iter::once(TriangleMarker::new(
            (source.x_m, source.y_m),
            9,
            BLACK.filled(),
        )))
        .map_err(err)?
        .label("true source")
        .legend(|(x, y)| TriangleMarker::new((x + 10, y), 6, BLACK.filled()));
    if let Some(last) = record.outcomes.last()
        && let Some(e) = last.error_ellipse
    {
        let (s, c) = e.orientation_deg.to_radians().sin_cos();
        let ring: Vec<(f64, f64)> = (0..=90)
            .map(|k| {
                let t = std::f64::consts::TAU * k as f64 / 90.0;
                let (u, v) = (e.semi_major_m * t.cos(), e.semi_minor_m * t.sin());
                (
                    last.estimate.x_m + c * u - s * v,
                    last.estimate.y_m + s * u + c * v,
                )
            })
            .collect();
        chart
            .draw_series(LineSeries::new(ring, RGBColor(214, 39, 40).stroke_width(2)))
            .map_err(err)?
            .label(format!(
                "final {:.0} % ellipse",
                100.0 * ELLIPSE_PROBABILITY
            ))
            .legend(|(x, y)| {
                PathElement::new(
                    vec![(x, y), (x + 20, y)],
                    RGBColor(214, 39, 40).stroke_width(2),
                )
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FONT, 13))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

/// The flight of one UAV written as `<stem>.svg` and `<stem>.png`.
pub fn trajectory(
    stem: &Path,
    title: &str,
    roi: &RegionOfInterest,
    record: &FlightRecord,
    source: &Point3,
) -> anyhow::Result<Vec<PathBuf>> {
    register_embedded_font();
    let svg = stem.with_extension("svg");
    let png = stem.with_extension("png");
    draw_trajectory(
        SVGBackend::new(&svg, TRAJECTORY_PX).into_drawing_area(),
        title,
        roi,
        record,
        source,
    )?;
    draw_trajectory(
        BitMapBackend::new(&png, TRAJECTORY_PX).into_drawing_area(),
        title,
        roi,
        record,
        source,
    )?;
    Ok(vec![svg, png])
}
