//! Figures with `plotters`: the eight panels (a)–(h) of the paper's Figs. 3–5,
//! and a generic stack of time-series panels (used for tlog plots).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::FontStyle;

use aero_controller::scenario::Row;

/// Why a figure could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    #[error(
        "no TrueType font found for figure text: set AERO_FONT to a .ttf file \
         (Debian: apt-get install fonts-dejavu-core)"
    )]
    NoFont,
    #[error("font {0} could not be read or parsed")]
    BadFont(PathBuf),
    #[error("drawing failed: {0}")]
    Draw(String),
    #[error("nothing to plot")]
    Empty,
    /// The cause is the source (said once, after this).
    #[error("cannot write {}", .path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// Whether the PNG can be written, asked before drawing: plotters would say it
/// only once drawn, in its image crate's debug form.
pub(crate) fn check_writable(path: &Path) -> Result<(), FigureError> {
    std::fs::File::create(path)
        .map(drop)
        .map_err(|source| FigureError::Write {
            path: path.to_owned(),
            source,
        })
}

pub(crate) fn draw_err<E: std::fmt::Display>(e: E) -> FigureError {
    FigureError::Draw(e.to_string())
}

const FONT_DIRS: &[&str] = &[
    "/usr/share/fonts",
    "/usr/local/share/fonts",
    "/Library/Fonts",
];
const PREFERRED: &[&str] = &["DejaVuSans.ttf", "LiberationSans-Regular.ttf", "Arial.ttf"];

fn find_font() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("AERO_FONT") {
        return Some(PathBuf::from(p));
    }
    let mut any = None;
    let mut stack: Vec<PathBuf> = FONT_DIRS.iter().map(PathBuf::from).collect();
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
            } else if let Some(name) = path.file_name().and_then(|n| n.to_str()) {
                if PREFERRED.contains(&name) {
                    return Some(path);
                }
                if any.is_none() && name.ends_with(".ttf") {
                    any = Some(path);
                }
            }
        }
    }
    any
}

/// plotters' pure-Rust text backend needs a font registered once per process.
pub(crate) fn ensure_font() -> Result<(), FigureError> {
    static FONT: OnceLock<Result<(), PathBuf>> = OnceLock::new();
    let result = FONT.get_or_init(|| {
        let Some(path) = find_font() else {
            return Err(PathBuf::new());
        };
        let bytes = std::fs::read(&path).map_err(|_| path.clone())?;
        // Registered fonts live for the whole process.
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| path.clone())?;
        Ok(())
    });
    match result {
        Ok(()) => Ok(()),
        Err(p) if p.as_os_str().is_empty() => Err(FigureError::NoFont),
        Err(p) => Err(FigureError::BadFont(p.clone())),
    }
}

/// One line of a panel.
pub struct Series<'a> {
    pub label: &'a str,
    pub color: RGBColor,
    pub points: Vec<(f64, f64)>,
}

/// One panel: a title, a y-axis label with its unit, and its lines, drawn in
/// order (so what is listed last is on top: references and truth first).
pub struct Panel<'a> {
    pub title: String,
    pub y_label: &'a str,
    pub series: Vec<Series<'a>>,
    /// A log-scale y axis with a tolerance band and a marked time (relative errors).
    pub log: Option<LogAxis>,
}

/// A log-scale y axis: the tolerance drawn as a line, and when it was met for good.
pub struct LogAxis {
    pub band: f64,
    pub band_label: String,
    /// `(t, label)` of a vertical mark (the settle time).
    pub mark: Option<(f64, String)>,
}

pub(crate) const BLUE_: RGBColor = RGBColor(31, 119, 180);
pub(crate) const ORANGE_: RGBColor = RGBColor(255, 127, 14);
pub(crate) const GREEN_: RGBColor = RGBColor(44, 160, 44);
pub(crate) const RED_: RGBColor = RGBColor(214, 39, 40);
pub(crate) const GREY_: RGBColor = RGBColor(150, 150, 150);
pub(crate) const BLACK_: RGBColor = RGBColor(60, 60, 60);

/// Draws `panels` in a grid of `cols` columns into a PNG at `path`.
pub fn draw_panels(
    path: &Path,
    title: &str,
    panels: &[Panel],
    cols: usize,
) -> Result<(), FigureError> {
    ensure_font()?;
    if panels.is_empty()
        || panels
            .iter()
            .all(|p| p.series.iter().all(|s| s.points.is_empty()))
    {
        return Err(FigureError::Empty);
    }
    check_writable(path)?;
    let rows = panels.len().div_ceil(cols);
    let size = (800 * cols as u32, 420 * rows as u32 + 60);
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    let root = root.titled(title, ("sans-serif", 30)).map_err(draw_err)?;
    let areas = root.split_evenly((rows, cols));
    for (panel, area) in panels.iter().zip(areas.iter()) {
        draw_panel(area, panel)?;
    }
    root.present().map_err(draw_err)?;
    Ok(())
}

fn bounds(panel: &Panel) -> ((f64, f64), (f64, f64)) {
    let mut x = (f64::INFINITY, f64::NEG_INFINITY);
    let mut y = (f64::INFINITY, f64::NEG_INFINITY);
    for (px, py) in panel.series.iter().flat_map(|s| s.points.iter()) {
        if px.is_finite() && py.is_finite() {
            x = (x.0.min(*px), x.1.max(*px));
            y = (y.0.min(*py), y.1.max(*py));
        }
    }
    if !x.0.is_finite() {
        return ((0.0, 1.0), (-1.0, 1.0));
    }
    let span = (y.1 - y.0).max(1e-9 * y.1.abs().max(1.0)).max(1e-12);
    let pad = 0.06 * span;
    // A run of 60 s ends at 59.999 s: end the axis at 60 so its last tick shows.
    let end = if x.1.ceil() - x.1 < 0.01 * (x.1 - x.0) {
        x.1.ceil()
    } else {
        x.1
    };
    ((x.0, end.max(x.0 + 1e-9)), (y.0 - pad, y.1 + pad))
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    panel: &Panel,
) -> Result<(), FigureError>
where
    DB::ErrorType: 'static,
{
    if let Some(log) = &panel.log {
        return draw_log_panel(area, panel, log);
    }
    let ((x0, x1), (y0, y1)) = bounds(panel);
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(80)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(draw_err)?;
    // Ticks with as many decimals as their spacing needs (0.0125, 0.0130, …
    // rather than 0.0137 on every tick; 12.5 rather than 12.5000).
    let y_decimals = decimals_for((y1 - y0) / 10.0);
    let x_decimals = decimals_for((x1 - x0) / 10.0);
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc(panel.y_label)
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 17))
        .y_label_formatter(&|v| format_tick(*v, y_decimals))
        .x_label_formatter(&|v| format_tick(*v, x_decimals))
        .draw()
        .map_err(draw_err)?;
    for s in &panel.series {
        let color = s.color;
        chart
            .draw_series(LineSeries::new(
                s.points.iter().copied(),
                color.stroke_width(2),
            ))
            .map_err(draw_err)?
            .label(s.label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(3))
            });
    }
    legend(&mut chart)
}

fn legend<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
) -> Result<(), FigureError>
where
    DB::ErrorType: 'static,
{
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(draw_err)
}

/// Relative errors on a log axis: the band as a dashed line, the settle time as a
/// vertical line, values below the axis floor drawn at it.
fn draw_log_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    panel: &Panel,
    log: &LogAxis,
) -> Result<(), FigureError>
where
    DB::ErrorType: 'static,
{
    let ((x0, x1), _) = bounds(panel);
    let positive = panel
        .series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.1))
        .filter(|v| v.is_finite() && *v > 0.0);
    let hi = positive
        .clone()
        .fold(log.band, f64::max)
        .max(log.band * 10.0);
    let lo = positive
        .fold(log.band, f64::min)
        .max(hi * 1e-6)
        .min(log.band / 10.0);
    let (lo, hi) = (
        10f64.powf(lo.log10().floor()),
        10f64.powf(hi.log10().ceil()),
    );
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(80)
        .build_cartesian_2d(x0..x1, (lo..hi).log_scale())
        .map_err(draw_err)?;
    let x_decimals = decimals_for((x1 - x0) / 10.0);
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc(panel.y_label)
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 17))
        .y_label_formatter(&|v| format_percent(*v))
        .x_label_formatter(&|v| format_tick(*v, x_decimals))
        .draw()
        .map_err(draw_err)?;
    let band = log.band;
    chart
        .draw_series(DashedLineSeries::new(
            [(x0, band), (x1, band)],
            8,
            6,
            RED_.stroke_width(2),
        ))
        .map_err(draw_err)?
        .label(log.band_label.as_str())
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED_.stroke_width(2)));
    for s in &panel.series {
        let color = s.color;
        chart
            .draw_series(LineSeries::new(
                s.points.iter().map(|&(t, v)| (t, v.clamp(lo, hi))),
                color.stroke_width(2),
            ))
            .map_err(draw_err)?
            .label(s.label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(3))
            });
    }
    // Over the lines: the settle time must not hide under them.
    if let Some((t, label)) = &log.mark {
        let t = *t;
        chart
            .draw_series(LineSeries::new([(t, lo), (t, hi)], BLACK.stroke_width(3)))
            .map_err(draw_err)?
            .label(label.as_str())
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(3)));
    }
    legend(&mut chart)
}

/// Decimals that tell ticks `step` apart (0 for steps of 1 or more).
fn decimals_for(step: f64) -> usize {
    if !(step.is_finite() && step > 0.0) {
        return 2;
    }
    (-step.log10().floor()).clamp(0.0, 8.0) as usize
}

fn format_tick(v: f64, decimals: usize) -> String {
    let a = v.abs();
    if a < 1e-12 {
        "0".into()
    } else if a >= 1e5 {
        format!("{v:.2e}")
    } else {
        format!("{v:.decimals$}")
    }
}

/// A log-axis tick as a percentage: 100 %, 10 %, 1 %, 0.1 %, 0.01 %.
fn format_percent(v: f64) -> String {
    let p = 100.0 * v;
    let d = decimals_for(p);
    format!("{p:.d$} %")
}

/// At most this many points a line: a 60 s run at 1 kHz has 60 000 samples, more
/// than a panel has pixels. Every k-th sample keeps the noise visible.
const MAX_POINTS: usize = 4000;

fn decimated(rows: &[Row], f: impl Fn(&Row) -> f64) -> Vec<(f64, f64)> {
    let step = rows.len().div_ceil(MAX_POINTS).max(1);
    rows.iter().step_by(step).map(|r| (r.out.t, f(r))).collect()
}

/// What a case figure needs besides the rows.
pub struct CaseTruth {
    pub kpp: f64,
    pub kyy: f64,
    /// Standard deviation of the angle noise (rad): 0 for the noise-free cases.
    pub angle_noise_std: f64,
    /// When both gains were within the tolerance for good (`Metrics::gain_settle_s`).
    pub settle_s: Option<f64>,
}

/// The paper's eight panels for one closed-loop run, and a ninth: the gains'
/// relative error on a log scale with the 2 % band and the settle time.
pub fn draw_case(
    path: &Path,
    title: &str,
    rows: &[Row],
    truth: &CaseTruth,
) -> Result<(), FigureError> {
    let s = |label, color, f: &dyn Fn(&Row) -> f64| Series {
        label,
        color,
        points: decimated(rows, f),
    };
    let (kpp, kyy) = (truth.kpp, truth.kyy);
    let rel = |est: f64, k: f64| (est - k).abs() / k.abs().max(1e-12);
    let noisy = truth.angle_noise_std > 0.0;
    let tol = aero_controller::scenario::GAIN_SETTLE_TOLERANCE;
    // One notation throughout: θ, dθ/dt, ψ, dψ/dt, and "estimate" for the EKF's
    // (a combining hat lands beside the letter in the figure's font).
    let panels = vec![
        Panel {
            title: "(a) Estimated states".into(),
            y_label: "rad, rad/s",
            series: vec![
                s("θ estimate (rad)", BLUE_, &|r| r.out.x_hat[0]),
                s("dθ/dt estimate (rad/s)", ORANGE_, &|r| r.out.x_hat[1]),
                s("ψ estimate (rad)", GREEN_, &|r| r.out.x_hat[2]),
                s("dψ/dt estimate (rad/s)", RED_, &|r| r.out.x_hat[3]),
            ],
            log: None,
        },
        Panel {
            title: "(b) Actuator gains: estimates over truth".into(),
            y_label: "N m/V",
            series: vec![
                s("kpp true", GREY_, &|_| kpp),
                s("kyy true", BLACK_, &|_| kyy),
                s("kpp estimate", BLUE_, &|r| r.out.kpp_hat),
                s("kyy estimate", ORANGE_, &|r| r.out.kyy_hat),
            ],
            log: None,
        },
        Panel {
            title: "(c) Pitch tracking".into(),
            y_label: "θ (rad)",
            series: vec![
                s("θ ref", GREY_, &|r| r.out.theta_ref),
                s("θ", BLUE_, &|r| r.x[0]),
            ],
            log: None,
        },
        Panel {
            title: "(d) Yaw tracking".into(),
            y_label: "ψ (rad)",
            series: vec![
                s("ψ ref", GREY_, &|r| r.out.psi_ref),
                s("ψ", BLUE_, &|r| r.x[2]),
            ],
            log: None,
        },
        Panel {
            title: "(e) Pitch control voltage".into(),
            y_label: "Vp (V)",
            series: vec![s("Vp", BLUE_, &|r| r.out.vp)],
            log: None,
        },
        Panel {
            title: "(f) Yaw control voltage".into(),
            y_label: "Vy (V)",
            series: vec![s("Vy", BLUE_, &|r| r.out.vy)],
            log: None,
        },
        Panel {
            title: if noisy {
                "(g) Pitch: noisy measurement and estimate".into()
            } else {
                "(g) Pitch: true and estimated".into()
            },
            y_label: "θ (rad)",
            series: if noisy {
                vec![
                    s("θ measured", GREY_, &|r| r.out.y[0]),
                    s("θ estimate", BLUE_, &|r| r.out.x_hat[0]),
                ]
            } else {
                vec![
                    s("θ true", GREY_, &|r| r.x[0]),
                    s("θ estimate", BLUE_, &|r| r.out.x_hat[0]),
                ]
            },
            log: None,
        },
        Panel {
            title: "(h) Pitch rate: true and estimated".into(),
            y_label: "dθ/dt (rad/s)",
            series: vec![
                s("dθ/dt true", GREY_, &|r| r.x[1]),
                s("dθ/dt estimate", BLUE_, &|r| r.out.x_hat[1]),
            ],
            log: None,
        },
        Panel {
            title: match truth.settle_s {
                Some(_) => "(i) Gain estimates: relative error".into(),
                None => format!(
                    "(i) Gain estimates: relative error (not within {:.0} % by the end)",
                    100.0 * tol
                ),
            },
            y_label: "|k estimate − k| / k",
            series: vec![
                s("kpp", BLUE_, &|r| rel(r.out.kpp_hat, kpp)),
                s("kyy", ORANGE_, &|r| rel(r.out.kyy_hat, kyy)),
            ],
            log: Some(LogAxis {
                band: tol,
                band_label: format!("{:.0} % band", 100.0 * tol),
                mark: truth
                    .settle_s
                    .map(|t| (t, format!("within {:.0} % from {t:.1} s", 100.0 * tol))),
            }),
        },
    ];
    draw_panels(path, title, &panels, 2)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_of_a_narrow_range_read_apart() {
        // A gain that settled: the axis spans a ten-thousandth.
        let (y0, y1) = (0.013_70, 0.013_80);
        let step = (y1 - y0) / 10.0;
        let d = decimals_for(step);
        let labels: Vec<String> = (0..=10)
            .map(|i| format_tick(y0 + step * f64::from(i), d))
            .collect();
        let mut distinct = labels.clone();
        distinct.dedup();
        assert_eq!(distinct.len(), labels.len(), "{labels:?}");
        // Angles in degrees get no more digits than they need.
        assert_eq!(format_tick(1.5, decimals_for(0.5)), "1.5");
        assert_eq!(format_tick(20.0, decimals_for(2.0)), "20");
        assert_eq!(format_percent(0.01), "1 %");
        assert_eq!(format_percent(0.001), "0.1 %");
    }
}
