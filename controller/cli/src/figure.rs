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

/// One panel: a title, a y-axis label with its unit, and its lines.
pub struct Panel<'a> {
    pub title: String,
    pub y_label: &'a str,
    pub series: Vec<Series<'a>>,
}

pub(crate) const BLUE_: RGBColor = RGBColor(31, 119, 180);
pub(crate) const ORANGE_: RGBColor = RGBColor(255, 127, 14);
pub(crate) const GREEN_: RGBColor = RGBColor(44, 160, 44);
pub(crate) const RED_: RGBColor = RGBColor(214, 39, 40);
pub(crate) const GREY_: RGBColor = RGBColor(150, 150, 150);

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
    ((x.0, x.1.max(x.0 + 1e-9)), (y.0 - pad, y.1 + pad))
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    panel: &Panel,
) -> Result<(), FigureError>
where
    DB::ErrorType: 'static,
{
    let ((x0, x1), (y0, y1)) = bounds(panel);
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(80)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc(panel.y_label)
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 17))
        .y_label_formatter(&|v| format_tick(*v))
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
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(draw_err)?;
    Ok(())
}

fn format_tick(v: f64) -> String {
    let a = v.abs();
    if a < 1e-12 {
        "0".into()
    } else if !(1e-3..1e4).contains(&a) {
        format!("{v:.2e}")
    } else {
        format!("{v:.4}")
    }
}

/// At most this many points a line: a 60 s run at 1 kHz has 60 000 samples, more
/// than a panel has pixels. Every k-th sample keeps the noise visible.
const MAX_POINTS: usize = 4000;

fn decimated(rows: &[Row], f: impl Fn(&Row) -> f64) -> Vec<(f64, f64)> {
    let step = rows.len().div_ceil(MAX_POINTS).max(1);
    rows.iter().step_by(step).map(|r| (r.t, f(r))).collect()
}

/// The paper's eight panels for one closed-loop run.
pub fn draw_case(
    path: &Path,
    title: &str,
    rows: &[Row],
    kpp_true: f64,
    kyy_true: f64,
) -> Result<(), FigureError> {
    let s = |label, color, f: &dyn Fn(&Row) -> f64| Series {
        label,
        color,
        points: decimated(rows, f),
    };
    let noisy = rows.iter().any(|r| (r.y[0] - r.x[0]).abs() > 1e-12);
    let panels = vec![
        Panel {
            title: "(a) Estimated states".into(),
            y_label: "rad, rad/s",
            series: vec![
                s("θ̂ (rad)", BLUE_, &|r| r.x_hat[0]),
                s("dθ̂/dt (rad/s)", ORANGE_, &|r| r.x_hat[1]),
                s("ψ̂ (rad)", GREEN_, &|r| r.x_hat[2]),
                s("dψ̂/dt (rad/s)", RED_, &|r| r.x_hat[3]),
            ],
        },
        Panel {
            title: "(b) Actuator gains".into(),
            y_label: "N m/V",
            series: vec![
                s("k̂pp", BLUE_, &|r| r.kpp_hat),
                s("k̂yy", ORANGE_, &|r| r.kyy_hat),
                s("kpp true", GREEN_, &|_| kpp_true),
                s("kyy true", RED_, &|_| kyy_true),
            ],
        },
        Panel {
            title: "(c) Pitch tracking".into(),
            y_label: "θ (rad)",
            series: vec![
                s("θ ref", GREY_, &|r| r.theta_ref),
                s("θ", BLUE_, &|r| r.x[0]),
            ],
        },
        Panel {
            title: "(d) Yaw tracking".into(),
            y_label: "ψ (rad)",
            series: vec![
                s("ψ ref", GREY_, &|r| r.psi_ref),
                s("ψ", BLUE_, &|r| r.x[2]),
            ],
        },
        Panel {
            title: "(e) Pitch control voltage".into(),
            y_label: "Vp (V)",
            series: vec![s("Vp", BLUE_, &|r| r.vp)],
        },
        Panel {
            title: "(f) Yaw control voltage".into(),
            y_label: "Vy (V)",
            series: vec![s("Vy", BLUE_, &|r| r.vy)],
        },
        Panel {
            title: if noisy {
                "(g) Noisy pitch measurement and estimated x1".into()
            } else {
                "(g) Pitch x1: true and estimated".into()
            },
            y_label: "θ (rad)",
            series: if noisy {
                vec![
                    s("measured θ", GREY_, &|r| r.y[0]),
                    s("x̂1", BLUE_, &|r| r.x_hat[0]),
                ]
            } else {
                vec![
                    s("true θ", GREY_, &|r| r.x[0]),
                    s("x̂1", BLUE_, &|r| r.x_hat[0]),
                ]
            },
        },
        Panel {
            title: "(h) Pitch rate x2: true and estimated".into(),
            y_label: "dθ/dt (rad/s)",
            series: vec![
                s("true dθ/dt", GREY_, &|r| r.x[1]),
                s("x̂2", BLUE_, &|r| r.x_hat[1]),
            ],
        },
    ];
    draw_panels(path, title, &panels, 2)
}
