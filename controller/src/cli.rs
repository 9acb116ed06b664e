//! What the `aero` subcommands do, so that `main.rs` only parses and wires.

use std::fs::File;
use std::io::{BufWriter, IsTerminal, Write};
use std::path::PathBuf;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};

use crate::figure;
use crate::scenario::{self, Case, Metrics};

pub struct SimArgs {
    pub case: Case,
    pub duration: Option<f64>,
    /// The config file's path (for messages) and text.
    pub config: Option<(PathBuf, String)>,
    pub seed: Option<u64>,
    pub out: Option<PathBuf>,
    pub json: bool,
}

/// `aero sim`: runs a case, prints its metrics, optionally writes CSV and PNG.
pub fn sim(args: SimArgs) -> anyhow::Result<()> {
    let mut cfg = args.case.preset();
    if let Some((path, text)) = &args.config {
        cfg = cfg
            .overlay_toml(text)
            .with_context(|| format!("in config file {}", path.display()))?;
    }
    if let Some(d) = args.duration {
        cfg.duration_s = d;
    }
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    cfg.validate()?;

    let bar = if std::io::stderr().is_terminal() && !args.json {
        ProgressBar::new(1000)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("case {msg} [{bar:40}] {percent}%")
            .expect("the template is valid"),
    );
    bar.set_message(args.case.number().to_string());
    let progress = |f: f64| bar.set_position((f * 1000.0) as u64);

    let metrics = if let Some(dir) = &args.out {
        let (metrics, rows) = scenario::run_recorded(&cfg, Some(args.case), progress)?;
        bar.finish_and_clear();
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create output directory {}", dir.display()))?;
        let n = args.case.number();
        let csv = dir.join(format!("case{n}.csv"));
        let mut w = BufWriter::new(
            File::create(&csv).with_context(|| format!("cannot create {}", csv.display()))?,
        );
        scenario::write_csv(&rows, &mut w)
            .and_then(|_| w.flush())
            .with_context(|| format!("cannot write {}", csv.display()))?;
        let png = dir.join(format!("case{n}.png"));
        figure::draw_case(
            &png,
            &case_title(args.case),
            &rows,
            cfg.truth.k_pp,
            cfg.truth.k_yy,
        )
        .with_context(|| format!("cannot draw {}", png.display()))?;
        metrics
    } else {
        let m = scenario::run(&cfg, Some(args.case), |_| {}, progress)?;
        bar.finish_and_clear();
        m
    };

    if args.json {
        println!("{}", serde_json::to_string(&metrics)?);
    } else {
        print!("{}", metrics_table(&metrics));
    }
    Ok(())
}

fn case_title(case: Case) -> String {
    match case {
        Case::FixedWrongGains => {
            "Case 1: controller assumes kpp = kyy = 0.099, no identification".into()
        }
        Case::Identified => "Case 2: EKF identifies kpp and kyy online".into(),
        Case::IdentifiedNoisy => {
            "Case 3: EKF identification under 0.01 rad Gaussian measurement noise".into()
        }
    }
}

/// The human-readable summary `aero sim` prints.
pub fn metrics_table(m: &Metrics) -> String {
    let settle = match m.gain_settle_s {
        Some(t) => format!("{t:.2} s"),
        None => "never".into(),
    };
    let pct = |est: f64, truth: f64| 100.0 * (est / truth - 1.0);
    format!(
        "case {case}: {dur} s at {rate} Hz, seed {seed}\n\
         {:<28}{:>14}{:>14}\n\
         {:<28}{:>14.3e}{:>14.3e}\n\
         {:<28}{:>14.6}{:>14.6}\n\
         {:<28}{:>14.6}{:>14.6}\n\
         {:<28}{:>13.2}%{:>13.2}%\n\
         {:<28}{:>14.3}{:>14.3}\n\
         gains within 2 % from: {settle}; saturated samples: {sat}; all finite: {fin}\n",
        "",
        "pitch",
        "yaw",
        "RMS error, 2nd half (rad)",
        m.rms_pitch_rad,
        m.rms_yaw_rad,
        "gain estimate (N m/V)",
        m.kpp_final,
        m.kyy_final,
        "gain true (N m/V)",
        m.kpp_true,
        m.kyy_true,
        "gain error",
        pct(m.kpp_final, m.kpp_true),
        pct(m.kyy_final, m.kyy_true),
        "max |voltage| (V)",
        m.max_abs_vp,
        m.max_abs_vy,
        case = m.case.map_or("-".into(), |c| c.to_string()),
        dur = m.duration_s,
        rate = m.rate_hz,
        seed = m.seed,
        sat = m.saturated_samples,
        fin = m.all_finite,
    )
}
