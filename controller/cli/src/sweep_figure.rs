//! `sweep.png`: histograms of the final gain error and of the settle time, and the
//! final error against the identifiable gain over the initial guess, failed runs marked. Gathered
//! one run at a time ([`SweepFigure`]), in memory that does not grow with the runs.

use std::collections::BTreeSet;
use std::path::Path;

use plotters::prelude::*;

use crate::figure::{BLUE_, FigureError, GREY_, ORANGE_, RED_, draw_err, ensure_font};
use aero_controller::sweep::RunResult;

/// Errors are drawn on a log axis between these (relative); smaller ones are
/// clamped to the lower end.
const ERR_RANGE: (f64, f64) = (1e-5, 2.0);
const ERR_BINS: usize = 30;

/// Panel (c)'s axes: identifiable gain over the model's initial guess, and the
/// relative error.
const RATIO_RANGE: (f64, f64) = (0.3, 3.0);
/// Panel (c)'s ticks along the ratio (a log axis has few powers of ten to show).
const RATIO_TICKS: [f64; 6] = [0.3, 0.5, 1.0, 1.5, 2.0, 3.0];
/// The one name of panel (c)'s ratio, in its title and on its axis.
const RATIO_NAME: &str = "identifiable gain / initial guess";
/// Panel (c)'s points are kept on a grid this fine per axis (log), so that the
/// figure's memory does not grow with the run count; at about 400 pixels a panel,
/// a cell is under a pixel.
const GRID: f64 = 2048.0;

/// A grid cell of panel (c): log-scaled position along both axes.
type Cell = (u16, u16);

fn log_cell(v: f64, (lo, hi): (f64, f64)) -> u16 {
    let f = (v.clamp(lo, hi).log10() - lo.log10()) / (hi.log10() - lo.log10());
    (f * (GRID - 1.0)).round() as u16
}

fn cell_value(c: u16, (lo, hi): (f64, f64)) -> f64 {
    10f64.powf(lo.log10() + f64::from(c) / (GRID - 1.0) * (hi.log10() - lo.log10()))
}

/// What `sweep.png` shows, gathered one run at a time: the histograms' counts and
/// panel (c)'s occupied grid cells, never the runs themselves.
#[derive(Clone, Debug)]
pub struct SweepFigure {
    duration_s: f64,
    errors: [u64; ERR_BINS],
    /// One-second (or shorter) bins of the settle time, then "never".
    settle: Vec<u64>,
    kpp: BTreeSet<Cell>,
    kyy: BTreeSet<Cell>,
    /// Failed runs by their `k_pp` ratio cell.
    failed: BTreeSet<u16>,
    failed_runs: u64,
    runs: u64,
    /// Runs whose final error lies outside [`ERR_RANGE`], drawn at its edge.
    pinned_errors: u64,
    /// Points of panel (c) outside its axes, drawn at their edge.
    pinned_points: u64,
}

fn outside(v: f64, (lo, hi): (f64, f64)) -> bool {
    !(lo..=hi).contains(&v)
}

impl SweepFigure {
    pub fn new(duration_s: f64) -> SweepFigure {
        let bins = settle_bins(duration_s);
        SweepFigure {
            duration_s,
            errors: [0; ERR_BINS],
            settle: vec![0; bins + 1],
            kpp: BTreeSet::new(),
            kyy: BTreeSet::new(),
            failed: BTreeSet::new(),
            failed_runs: 0,
            runs: 0,
            pinned_errors: 0,
            pinned_points: 0,
        }
    }

    pub fn add(&mut self, r: &RunResult) {
        self.runs += 1;
        if r.failed() {
            self.failed_runs += 1;
            self.failed.insert(log_cell(r.kpp_ratio, RATIO_RANGE));
            return;
        }
        let (l0, l1) = (ERR_RANGE.0.log10(), ERR_RANGE.1.log10());
        let width = (l1 - l0) / ERR_BINS as f64;
        self.pinned_errors += u64::from(outside(r.gain_error, ERR_RANGE));
        let b = ((clamp_err(r.gain_error).log10() - l0) / width) as usize;
        self.errors[b.min(ERR_BINS - 1)] += 1;
        let bins = self.settle.len() - 1;
        let bin = self.duration_s / bins as f64;
        match r.settle_s {
            Some(t) => self.settle[((t / bin) as usize).min(bins - 1)] += 1,
            None => self.settle[bins] += 1,
        }
        let mut point = |ratio: f64, err: f64| {
            self.pinned_points +=
                u64::from(outside(ratio, RATIO_RANGE) || outside(err.abs(), ERR_RANGE));
            (
                log_cell(ratio, RATIO_RANGE),
                log_cell(clamp_err(err.abs()), ERR_RANGE),
            )
        };
        let kpp = point(r.kpp_ratio, r.kpp_final / r.kpp_ident - 1.0);
        let kyy = point(r.kyy_ratio, r.kyy_final / r.kyy_ident - 1.0);
        self.kpp.insert(kpp);
        self.kyy.insert(kyy);
    }
}

fn settle_bins(duration_s: f64) -> usize {
    (duration_s.ceil().max(1.0) as usize).min(MAX_SETTLE_BINS)
}

/// Bars of panel (b) at most (a day-long run gets bins longer than a second).
const MAX_SETTLE_BINS: usize = 600;

fn clamp_err(e: f64) -> f64 {
    e.clamp(ERR_RANGE.0, ERR_RANGE.1 * 0.999)
}

/// A count's tick: whole numbers only (a histogram has no half runs).
fn count_label(v: &f64) -> String {
    if v.fract() == 0.0 {
        format!("{v:.0}")
    } else {
        String::new()
    }
}

/// What a panel says of values drawn at its axis' edge, if any are.
fn pinned_note(n: u64, what: &str) -> Option<String> {
    let plural = if n == 1 { "" } else { "s" };
    (n > 0).then(|| format!("{n} {what}{plural} off the axis, drawn at its edge"))
}

pub fn draw_sweep(path: &Path, title: &str, fig: &SweepFigure) -> Result<(), FigureError> {
    ensure_font()?;
    if fig.runs == 0 {
        return Err(FigureError::Empty);
    }
    crate::figure::check_writable(path)?;
    let root = BitMapBackend::new(path, (1500, 460)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    let root = root.titled(title, ("sans-serif", 24)).map_err(draw_err)?;
    let areas = root.split_evenly((1, 3));

    // (a) final gain error, log-spaced bins.
    let (l0, l1) = (ERR_RANGE.0.log10(), ERR_RANGE.1.log10());
    let width = (l1 - l0) / ERR_BINS as f64;
    let counts = &fig.errors;
    let top = (*counts.iter().max().unwrap_or(&1)).max(1) as f64 * 1.1;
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
        .y_label_formatter(&count_label)
        .draw()
        .map_err(draw_err)?;
    chart
        .draw_series(counts.iter().enumerate().map(|(i, c)| {
            let x0 = 10f64.powf(l0 + i as f64 * width);
            let x1 = 10f64.powf(l0 + (i + 1) as f64 * width);
            Rectangle::new([(x0, 0.0), (x1, *c as f64)], BLUE_.filled())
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
    if let Some(note) = pinned_note(fig.pinned_errors, "run") {
        chart
            .draw_series([Text::new(
                note,
                (ERR_RANGE.0 * 1.3, top * 0.95),
                ("sans-serif", 13),
            )])
            .map_err(draw_err)?;
    }

    // (b) settle time, 1 s bins (longer past 600 s), "never" as the last (red) bar.
    let duration_s = fig.duration_s;
    let settle = &fig.settle;
    let bins = settle.len() - 1;
    let bin = duration_s / bins as f64;
    let top = (*settle.iter().max().unwrap_or(&1)).max(1) as f64 * 1.1;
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
        .y_label_formatter(&count_label)
        .draw()
        .map_err(draw_err)?;
    chart
        .draw_series(settle.iter().enumerate().map(|(i, c)| {
            let (x0, color) = if i < bins {
                (i as f64 * bin, BLUE_)
            } else {
                (duration_s + bin, RED_)
            };
            Rectangle::new([(x0, 0.0), (x0 + bin, *c as f64)], color.filled())
        }))
        .map_err(draw_err)?;

    // (c) final error per direct gain against its identifiable/guess ratio.
    let mut chart = ChartBuilder::on(&areas[2])
        .caption(
            format!("(c) error by ratio ({} failed: red ×)", fig.failed_runs),
            ("sans-serif", 18),
        )
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(
            (RATIO_RANGE.0..RATIO_RANGE.1)
                .log_scale()
                .with_key_points(RATIO_TICKS.to_vec()),
            (ERR_RANGE.0..ERR_RANGE.1).log_scale(),
        )
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .light_line_style(WHITE)
        .x_desc(format!("{RATIO_NAME} (log)"))
        .y_desc("relative error (log)")
        .label_style(("sans-serif", 13))
        .x_label_formatter(&|v| format!("{v}"))
        .y_label_formatter(&|v| format!("{:.0e}", v))
        .draw()
        .map_err(draw_err)?;
    for (label, color, cells) in [("k_pp", BLUE_, &fig.kpp), ("k_yy", ORANGE_, &fig.kyy)] {
        chart
            .draw_series(cells.iter().map(|&(x, e)| {
                let at = (cell_value(x, RATIO_RANGE), cell_value(e, ERR_RANGE));
                Circle::new(at, 2, color.filled())
            }))
            .map_err(draw_err)?
            .label(label)
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, color.filled()));
    }
    chart
        .draw_series(fig.failed.iter().map(|&x| {
            let at = (cell_value(x, RATIO_RANGE), ERR_RANGE.1 * 0.7);
            Cross::new(at, 5, RED_.stroke_width(2))
        }))
        .map_err(draw_err)?;
    chart
        .draw_series(LineSeries::new(
            [(RATIO_RANGE.0, band), (RATIO_RANGE.1, band)],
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
    if let Some(note) = pinned_note(fig.pinned_points, "point") {
        chart
            .draw_series([Text::new(
                note,
                (RATIO_RANGE.0 * 1.05, ERR_RANGE.1 * 0.6),
                ("sans-serif", 13),
            )])
            .map_err(draw_err)?;
    }
    root.present().map_err(draw_err)?;
    Ok(())
}
