//! `aero identify`: the design model fitted to a record (`aero run --record`,
//! `aero sim --out`), written where `aero run`/`aero sim --config` read it.

use std::path::{Path, PathBuf};

use aero_model::identify::{self, Fit, Model, Options, Parameter, Record};
use aero_model::model::Params;
use anyhow::{Context, bail};
use serde::Serialize;

/// `aero identify`'s flags.
#[derive(clap::Args, Debug)]
pub struct IdentifyArgs {
    /// The record: a CSV with the columns t, theta, psi, vp, vy (by header name).
    pub record: PathBuf,
    /// What to fit, comma-separated: k_pp, k_yy, k_py, k_yp, d_vp, d_vy, l_cm, f_p,
    /// f_y, motor_lag_s, friction_epsilon, or all; the rest is held at the initial
    /// model's value.
    #[arg(long, default_value = "all")]
    pub fit: String,
    /// A config whose `[model]` is the initial model and holds the inertias i_p, i_y
    /// (and m, g) the fit takes as given; its `[ekf] friction_epsilon` and
    /// `friction_torque`, `[controller] motor_lag_s` start the friction and lag.
    /// Without it, Table 1.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Write the fitted model as a config `aero run`/`aero sim --config` take.
    #[arg(long, value_name = "MODEL.toml")]
    pub out: Option<PathBuf>,
    /// Length of a shooting segment (s).
    #[arg(long, default_value_t = Options::default().segment_s)]
    pub segment_s: f64,
    /// Print the fit as one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// The columns read, by header name.
const COLUMNS: [&str; 5] = ["t", "theta", "psi", "vp", "vy"];

/// The most each column can be on a rig: the pitch past half a turn, a volt
/// past what the rig protocol carries (`rig::proto::MAX_MILLIVOLTS`), is not a
/// measurement (the yaw may wind up, and time only needs to increase).
const LIMITS: [Option<f64>; 5] = [
    None,
    Some(std::f64::consts::PI),
    None,
    Some(aero_bridge::rig::proto::messages::MAX_MILLIVOLTS as f64 / 1000.0),
    Some(aero_bridge::rig::proto::messages::MAX_MILLIVOLTS as f64 / 1000.0),
];
const UNITS: [&str; 5] = ["s", "rad", "rad", "V", "V"];

/// The record's five columns.
struct Columns {
    values: [Vec<f64>; 5],
}

/// Reads `COLUMNS` from the CSV at `path`; errors name the line and the column.
fn read_record(path: &Path) -> anyhow::Result<Columns> {
    let file = aero_bridge::small_file::open_lines(path)
        .with_context(|| format!("cannot read record {}", path.display()))?;
    let mut reader = csv::ReaderBuilder::new().from_reader(file);
    let headers = reader
        .headers()
        .with_context(|| format!("{}: cannot read the header line", path.display()))?
        .clone();
    let mut index = [0usize; 5];
    for (slot, name) in index.iter_mut().zip(COLUMNS) {
        let at: Vec<usize> = headers
            .iter()
            .enumerate()
            .filter(|(_, h)| h.trim() == name)
            .map(|(i, _)| i + 1)
            .collect();
        if at.len() > 1 {
            bail!(
                "{}, line 1: column `{name}` appears {} times (fields {}): which one is the \
                 record's is not known",
                path.display(),
                at.len(),
                at.iter()
                    .map(ToString::to_string)
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        *slot = headers
            .iter()
            .position(|h| h.trim() == name)
            .ok_or_else(|| {
                anyhow::anyhow!(
                    "{}, line 1: no column `{name}` in the header (it needs {})",
                    path.display(),
                    COLUMNS.join(", ")
                )
            })?;
    }
    let mut values: [Vec<f64>; 5] = Default::default();
    let mut row = csv::StringRecord::new();
    loop {
        match reader.read_record(&mut row) {
            Ok(false) => break,
            Ok(true) => {}
            Err(e) => {
                let line = e.position().map_or(0, |p| p.line());
                bail!("{}, line {line}: {}", path.display(), csv_problem(&e));
            }
        }
        let line = row.position().map_or(0, |p| p.line());
        for (c, &i) in index.iter().enumerate() {
            let field = row.get(i).unwrap_or("");
            let v: f64 = field.trim().parse().map_err(|_| {
                anyhow::anyhow!(
                    "{}, line {line}, column `{}` (field {}): `{field}` is not a number",
                    path.display(),
                    COLUMNS[c],
                    i + 1
                )
            })?;
            if !v.is_finite() {
                bail!(
                    "{}, line {line}, column `{}` (field {}): {v} is not finite",
                    path.display(),
                    COLUMNS[c],
                    i + 1
                );
            }
            if let Some(max) = LIMITS[c]
                && v.abs() > max
            {
                bail!(
                    "{}, line {line}, column `{}` (field {}): {} is beyond ±{} {}: not a \
                     rig's record",
                    path.display(),
                    COLUMNS[c],
                    i + 1,
                    aero_model::show::num(v),
                    max,
                    UNITS[c]
                );
            }
            values[c].push(v);
        }
    }
    if values[0].is_empty() {
        bail!("{}: the record has no samples", path.display());
    }
    Ok(Columns { values })
}

/// A CSV error without the position the caller already names.
fn csv_problem(e: &csv::Error) -> String {
    match e.kind() {
        csv::ErrorKind::UnequalLengths {
            expected_len, len, ..
        } => format!("{len} fields where the header has {expected_len} (a cut or garbled line)"),
        csv::ErrorKind::Utf8 { .. } => "not UTF-8 text".into(),
        _ => e.to_string(),
    }
}

/// The initial model from `--config` (only the tables the fit uses are read).
fn initial_model(path: Option<&Path>) -> anyhow::Result<Model> {
    let mut model = Model::default();
    let Some(path) = path else {
        return Ok(model);
    };
    let text = aero_bridge::small_file::read_text(path, aero_bridge::small_file::CONFIG_MAX_BYTES)
        .with_context(|| format!("cannot read config file {}", path.display()))?;
    let doc: toml::Table = toml::from_str(&text).map_err(|e| {
        anyhow::anyhow!(
            "in config file {}: {}",
            path.display(),
            aero_sim_device::overlay::toml_error(&e)
        )
    })?;
    let ctx = || format!("in config file {}", path.display());
    if let Some(m) = doc.get("model") {
        model.params = Params::deserialize(m.clone())
            .map_err(|e| anyhow::anyhow!("[model]: {}", e.message().trim()))
            .with_context(ctx)?;
        model
            .params
            .validate()
            .map_err(|e| anyhow::anyhow!("model.{e}"))
            .with_context(ctx)?;
    }
    let float = |table: &str, key: &str| -> anyhow::Result<Option<f64>> {
        let Some(v) = doc.get(table).and_then(|t| t.get(key)) else {
            return Ok(None);
        };
        v.as_float()
            .or_else(|| v.as_integer().map(|i| i as f64))
            .map(Some)
            .ok_or_else(|| anyhow::anyhow!("{table}.{key} = {v} is not a number"))
            .with_context(ctx)
    };
    if let Some(e) = float("ekf", "friction_epsilon")? {
        model.friction_epsilon = e;
    }
    if let Some(tau) = float("controller", "motor_lag_s")? {
        model.motor_lag_s = tau;
    }
    if let Some(v) = doc.get("ekf").and_then(|t| t.get("friction_torque")) {
        model.friction = <[f64; 2]>::deserialize(v.clone())
            .map_err(|e| anyhow::anyhow!("ekf.friction_torque: {}", e.message().trim()))
            .with_context(ctx)?;
    }
    Ok(model)
}

use serde::Deserialize;

/// `aero identify --json`: the fit and where it came from.
#[derive(Serialize)]
struct Report<'a> {
    record: String,
    samples: usize,
    duration_s: f64,
    #[serde(flatten)]
    fit: &'a Fit,
    /// Each fitted parameter over its axis' inertia.
    ratios: Vec<(Parameter, f64)>,
    warnings: &'a [String],
    out: Option<String>,
}

pub fn identify(args: IdentifyArgs) -> anyhow::Result<()> {
    let fit_list = Parameter::parse_list(&args.fit).map_err(anyhow::Error::msg)?;
    anyhow::ensure!(
        args.segment_s.is_finite() && args.segment_s > 0.0,
        "--segment-s {} must be > 0",
        args.segment_s
    );
    let initial = initial_model(args.config.as_deref())?;
    let cols = read_record(&args.record)?;
    let [t, theta, psi, vp, vy] = &cols.values;
    let record = Record {
        t,
        theta,
        psi,
        vp,
        vy,
    };
    let opts = Options {
        fit: fit_list,
        segment_s: args.segment_s,
        ..Options::default()
    };
    let fit = identify::identify(&record, &initial, &opts).map_err(|e| match e {
        // Sample i is on line i + 2 (after the header).
        identify::IdentifyError::Sample { index, what } => {
            anyhow::anyhow!("{}, line {}: {what}", args.record.display(), index + 2)
        }
        other => anyhow::anyhow!("cannot identify {}: {other}", args.record.display()),
    })?;

    let mut warnings = Vec::new();
    if !fit.converged {
        warnings.push(format!(
            "the solver did not converge ({}): the values are its last",
            fit.termination
        ));
    }
    for c in &fit.correlated {
        warnings.push(format!(
            "{} and {} are correlated ({:+.3}): the record hardly tells them apart; \
             excite more, or fit one and hold the other (--fit)",
            c.a.name(),
            c.b.name(),
            c.correlation
        ));
    }
    let mut model = fit.model;
    for (i, f) in model.friction.iter_mut().enumerate() {
        if *f < 0.0 {
            warnings.push(format!(
                "{} fitted {:.3e} N m < 0 (not a friction): written as 0",
                ["f_p", "f_y"][i],
                *f
            ));
            *f = 0.0;
        }
    }
    if model.motor_lag_s > aero_model::control::MAX_MOTOR_LAG_S {
        warnings.push(format!(
            "motor_lag_s fitted {} s, beyond what controller.motor_lag_s takes",
            model.motor_lag_s
        ));
    }
    if let Some(out) = &args.out {
        std::fs::write(out, model_toml(&model, &args.record, &fit))
            .with_context(|| format!("cannot write {}", out.display()))?;
    }

    let duration = t.last().unwrap_or(&0.0) - t.first().unwrap_or(&0.0);
    if args.json {
        let report = Report {
            record: args.record.display().to_string(),
            samples: t.len(),
            duration_s: duration,
            fit: &fit,
            ratios: fit
                .estimates
                .iter()
                .map(|e| (e.parameter, fit.model.ratio(e.parameter)))
                .collect(),
            warnings: &warnings,
            out: args.out.as_ref().map(|p| p.display().to_string()),
        };
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", table(&args.record, t.len(), duration, &fit));
        for w in &warnings {
            println!("warning: {w}");
        }
        if let Some(out) = &args.out {
            println!("wrote {}", out.display());
        }
    }
    Ok(())
}

fn table(record: &Path, samples: usize, duration: f64, fit: &Fit) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{}: {samples} samples over {duration:.1} s, {} segments, {} residuals",
        record.display(),
        fit.segments,
        fit.residuals
    );
    let _ = writeln!(
        s,
        "{:<16} {:>13} {:>12} {:>8} {:>13} {:>11}  key",
        "parameter", "fitted", "± std err", "± %", "initial", "/ inertia"
    );
    for e in &fit.estimates {
        let p = e.parameter;
        let pct = if e.value != 0.0 {
            100.0 * e.std_error / e.value.abs()
        } else {
            f64::INFINITY
        };
        let _ = writeln!(
            s,
            "{:<16} {:>13.6e} {:>12.2e} {:>7.2}% {:>13.6e} {:>11.4e}  {} ({})",
            p.name(),
            e.value,
            e.std_error,
            pct,
            e.initial,
            fit.model.ratio(p),
            p.key(),
            p.unit()
        );
    }
    let _ = writeln!(
        s,
        "NRMSE: pitch {:.3} %, yaw {:.3} % (RMS residual {:.2e} rad, {:.2e} rad)",
        100.0 * fit.nrmse[0],
        100.0 * fit.nrmse[1],
        fit.rms_residual_rad[0],
        fit.rms_residual_rad[1]
    );
    let _ = writeln!(
        s,
        "solver: {} after {} evaluations",
        fit.termination, fit.evaluations
    );
    s
}

/// The config `--out` writes: `[model]` whole, the lag and the known friction.
fn model_toml(model: &Model, record: &Path, fit: &Fit) -> String {
    #[derive(Serialize)]
    struct Controller {
        motor_lag_s: f64,
    }
    #[derive(Serialize)]
    struct Ekf {
        friction_torque: [f64; 2],
        friction_epsilon: f64,
    }
    #[derive(Serialize)]
    struct Doc {
        model: Params,
        controller: Controller,
        ekf: Ekf,
    }
    let doc = Doc {
        model: model.params,
        controller: Controller {
            motor_lag_s: model.motor_lag_s.min(aero_model::control::MAX_MOTOR_LAG_S),
        },
        ekf: Ekf {
            friction_torque: model.friction,
            friction_epsilon: model.friction_epsilon,
        },
    };
    let fitted: Vec<_> = fit.estimates.iter().map(|e| e.parameter.name()).collect();
    format!(
        "# The design model fitted by `aero identify` to {} (fitted: {}; NRMSE pitch \
         {:.3} %, yaw {:.3} %).\n# i_p, i_y, m, g are as given, not fitted. \
         ekf.friction_torque is a known friction: the filter and the law use it as it is.\n{}",
        record.file_name().map_or_else(
            || record.display().to_string(),
            |f| f.to_string_lossy().into()
        ),
        fitted.join(", "),
        100.0 * fit.nrmse[0],
        100.0 * fit.nrmse[1],
        toml::to_string(&doc).expect("a model always serialises")
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(name: &str, text: &str) -> anyhow::Result<Columns> {
        let p = std::env::temp_dir().join(format!("aero-id-{name}-{}.csv", std::process::id()));
        std::fs::write(&p, text).unwrap();
        let r = read_record(&p);
        std::fs::remove_file(&p).ok();
        r
    }

    #[test]
    fn two_theta_columns_or_a_volt_no_rig_gives_are_refused_by_name() {
        let ok = record(
            "ok",
            "t,theta,psi,vp,vy\n0,0.1,0,1.5,-2\n0.001,0.1,0,1.5,-2\n",
        )
        .unwrap();
        assert_eq!(ok.values[3], [1.5, 1.5]);
        let err = record("two", "t,theta,psi,vp,vy,theta\n0,0.1,0,1,1,9\n")
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("column `theta` appears 2 times (fields 2, 6)"),
            "{err}"
        );
        let err = record("huge", "t,theta,psi,vp,vy\n0,0.1,0,1e308,0\n")
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("column `vp` (field 4): 1e308 is beyond ±24 V"),
            "{err}"
        );
        assert!(err.len() < 200, "{err}");
        let err = record("pitch", "t,theta,psi,vp,vy\n0,7,0,0,0\n")
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("`theta`"), "{err}");
    }
}
