//! `sweep.png`: histograms of the final gain error and of the settle time, and the
//! final error against the truth/model gain ratio, failed runs marked.

use std::path::Path;

use plotters::prelude::*;

use crate::figure::{BLUE_, FigureError, GREY_, ORANGE_, RED_, draw_err, ensure_font};
use aero_controller::sweep::RunResult;

/// Errors are drawn on a log axis between these (relative); smaller ones are
/// clamped to the lower end.
const ERR_RANGE: (f64, f64) = (1e-5, 2.0);
const ERR_BINS: usize = 30;

/// A run's point in panel (c): (gain ratio, relative error) of one axis.
type PointOf = fn(&RunResult) -> (f64, f64);

pub fn draw_sweep(
    path: &Path,
    title: &str,
    results: &[RunResult],
    duration_s: f64,
) -> Result<(), FigureError> {
    ensure_font()?;
    if results.is_empty() {
        return Err(FigureError::Empty);
    }
    let root = BitMapBackend::new(path, (1500, 460)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    let root = root.titled(title, ("sans-serif", 24)).map_err(draw_err)?;
    let areas = root.split_evenly((1, 3));
    let ok: Vec<&RunResult> = results.iter().filter(|r| !r.failed()).collect();
    let failed: Vec<&RunResult> = results.iter().filter(|r| r.failed()).collect();

    // (a) final gain error, log-spaced bins.
    let clamp = |e: f64| e.clamp(ERR_RANGE.0, ERR_RANGE.1 * 0.999);
    let (l0, l1) = (ERR_RANGE.0.log10(), ERR_RANGE.1.log10());
    let width = (l1 - l0) / ERR_BINS as f64;
    let mut counts = [0u32; ERR_BINS];
    for r in &ok {
        let b = ((clamp(r.gain_error).log10() - l0) / width) as usize;
        counts[b.min(ERR_BINS - 1)] += 1;
    }
    let top = f64::from(*counts.iter().max().unwrap_or(&1)).max(1.0) * 1.1;
    let mut chart = ChartBuilder::on(&areas[0])
        .caption("(a) final worst gain error", ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d((ERR_RANGE.0..ERR_RANGE.1).log_scale(), 0.0..top)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .light_line_style(WHITE)
        .x_desc("relative error (log)")
        .y_desc("runs")
        .label_style(("sans-serif", 13))
        .x_label_formatter(&|v| format!("{:.0e}", v))
        .draw()
        .map_err(draw_err)?;
    chart
        .draw_series(counts.iter().enumerate().map(|(i, c)| {
            let x0 = 10f64.powf(l0 + i as f64 * width);
            let x1 = 10f64.powf(l0 + (i + 1) as f64 * width);
            Rectangle::new([(x0, 0.0), (x1, f64::from(*c))], BLUE_.filled())
        }))
        .map_err(draw_err)?;
    let band = aero_controller::sweep::stats::PRECISION_TOLERANCE;
    chart
        .draw_series(LineSeries::new(
            [(band, 0.0), (band, top)],
            RED_.stroke_width(2),
        ))
        .map_err(draw_err)?
        .label("2 %")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED_.stroke_width(2)));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .draw()
        .map_err(draw_err)?;

    // (b) settle time, 1 s bins, "never" as the last (red) bar.
    let bins = duration_s.ceil().max(1.0) as usize;
    let bin = duration_s / bins as f64;
    let mut settle = vec![0u32; bins + 1];
    for r in &ok {
        match r.settle_s {
            Some(t) => settle[((t / bin) as usize).min(bins - 1)] += 1,
            None => settle[bins] += 1,
        }
    }
    let top = f64::from(*settle.iter().max().unwrap_or(&1)).max(1.0) * 1.1;
    let x_end = duration_s + 2.0 * bin;
    let mut chart = ChartBuilder::on(&areas[1])
        .caption(
            format!(
                "(b) gains within 2 % from (last bar: never, {})",
                settle[bins]
            ),
            ("sans-serif", 18),
        )
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..x_end, 0.0..top)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .light_line_style(WHITE)
        .x_desc("settle time (s)")
        .y_desc("runs")
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(draw_err)?;
    chart
        .draw_series(settle.iter().enumerate().map(|(i, c)| {
            let (x0, color) = if i < bins {
                (i as f64 * bin, BLUE_)
            } else {
                (duration_s + bin, RED_)
            };
            Rectangle::new([(x0, 0.0), (x0 + bin, f64::from(*c))], color.filled())
        }))
        .map_err(draw_err)?;

    // (c) final error per direct gain against its truth/model ratio.
    let mut chart = ChartBuilder::on(&areas[2])
        .caption(
            format!(
                "(c) final error vs truth/model ({} failed: red ×)",
                failed.len()
            ),
            ("sans-serif", 18),
        )
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(
            (0.3f64..3.0).log_scale(),
            (ERR_RANGE.0..ERR_RANGE.1).log_scale(),
        )
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .light_line_style(WHITE)
        .x_desc("identifiable gain / model gain (log)")
        .y_desc("relative error (log)")
        .label_style(("sans-serif", 13))
        .y_label_formatter(&|v| format!("{:.0e}", v))
        .draw()
        .map_err(draw_err)?;
    let series: [(&str, RGBColor, PointOf); 2] = [
        ("k_pp", BLUE_, |r| {
            (r.kpp_ratio, r.kpp_final / r.kpp_ident - 1.0)
        }),
        ("k_yy", ORANGE_, |r| {
            (r.kyy_ratio, r.kyy_final / r.kyy_ident - 1.0)
        }),
    ];
    for (label, color, f) in series {
        chart
            .draw_series(ok.iter().map(|r| {
                let (x, e) = f(r);
                Circle::new((x, clamp(e.abs())), 2, color.filled())
            }))
            .map_err(draw_err)?
            .label(label)
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, color.filled()));
    }
    chart
        .draw_series(
            failed
                .iter()
                .map(|r| Cross::new((r.kpp_ratio, ERR_RANGE.1 * 0.7), 5, RED_.stroke_width(2))),
        )
        .map_err(draw_err)?;
    chart
        .draw_series(LineSeries::new(
            [(0.3, band), (3.0, band)],
            GREY_.stroke_width(1),
        ))
        .map_err(draw_err)?;
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .position(SeriesLabelPosition::LowerRight)
        .draw()
        .map_err(draw_err)?;
    root.present().map_err(draw_err)?;
    Ok(())
}
