//! `aero replay RECORD`: the record run through the pipeline again
//! (`aero_controller::replay`), its verdict printed, its estimates written.

use std::path::{Path, PathBuf};

use aero_controller::record::{self, RowIn};
use aero_controller::replay::{self, AxisCheck, Mode, Outcome, Replayed};
use anyhow::Context;
use serde::Serialize;

use crate::figure::{self, Panel, Series};

/// `aero replay`'s flags.
#[derive(clap::Args)]
pub struct ReplayArgs {
    /// A record of `aero run --record FILE.csv` or `aero sim --out DIR` (DIR/caseN.csv),
    /// its sidecar FILE.csv.meta.toml beside it.
    pub record: PathBuf,
    /// A config laid over the record's own (e.g. other `[ekf] r_diag`): the filter
    /// then runs open loop on the recorded commands, its estimates set beside the
    /// recorded ones.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Write DIR/replay.csv (recorded and replayed estimates side by side) and
    /// DIR/replay.png.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print the verdict as one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// A line of DIR/replay.csv: each estimate as recorded, then as replayed.
#[derive(Serialize)]
struct Line {
    sample: u64,
    t: f64,
    theta: f64,
    psi: f64,
    theta_hat: f64,
    theta_hat_replay: f64,
    theta_dot_hat: f64,
    theta_dot_hat_replay: f64,
    psi_hat: f64,
    psi_hat_replay: f64,
    psi_dot_hat: f64,
    psi_dot_hat_replay: f64,
    kpp_hat: f64,
    kpp_hat_replay: f64,
    kyy_hat: f64,
    kyy_hat_replay: f64,
    kpy_hat: f64,
    kpy_hat_replay: f64,
    kyp_hat: f64,
    kyp_hat_replay: f64,
    vp: f64,
    vp_replay: f64,
    vy: f64,
    vy_replay: f64,
    nis: f64,
    nis_replay: f64,
    innovation_theta_replay: f64,
    innovation_psi_replay: f64,
}

fn line(row: &RowIn, r: &Replayed) -> Line {
    let (o, p) = (&row.out, &r.row);
    Line {
        sample: row.sample,
        t: o.t,
        theta: o.theta,
        psi: o.psi,
        theta_hat: o.theta_hat,
        theta_hat_replay: p.x_hat[0],
        theta_dot_hat: o.theta_dot_hat,
        theta_dot_hat_replay: p.x_hat[1],
        psi_hat: o.psi_hat,
        psi_hat_replay: p.x_hat[2],
        psi_dot_hat: o.psi_dot_hat,
        psi_dot_hat_replay: p.x_hat[3],
        kpp_hat: o.kpp_hat,
        kpp_hat_replay: p.kpp_hat,
        kyy_hat: o.kyy_hat,
        kyy_hat_replay: p.kyy_hat,
        kpy_hat: o.kpy_hat,
        kpy_hat_replay: p.kpy_hat,
        kyp_hat: o.kyp_hat,
        kyp_hat_replay: p.kyp_hat,
        vp: o.vp,
        vp_replay: p.vp,
        vy: o.vy,
        vy_replay: p.vy,
        nis: o.nis,
        nis_replay: p.nis,
        innovation_theta_replay: p.innovation[0],
        innovation_psi_replay: p.innovation[1],
    }
}

/// Points for the figure: every 10th sample of each overlaid pair.
#[derive(Default)]
struct Traces {
    pairs: [[Vec<(f64, f64)>; 2]; 4],
}

impl Traces {
    fn add(&mut self, row: &RowIn, r: &Replayed) {
        if !row.sample.is_multiple_of(10) {
            return;
        }
        let t = row.out.t;
        let vals = [
            (row.out.theta_hat, r.row.x_hat[0]),
            (row.out.psi_hat, r.row.x_hat[2]),
            (row.out.kpp_hat, r.row.kpp_hat),
            (row.out.kyy_hat, r.row.kyy_hat),
        ];
        for (pair, (rec, rep)) in self.pairs.iter_mut().zip(vals) {
            pair[0].push((t, rec));
            pair[1].push((t, rep));
        }
    }

    fn draw(self, path: &Path, title: &str) -> anyhow::Result<()> {
        let names = [
            ("θ̂ (rad)", "rad"),
            ("ψ̂ (rad)", "rad"),
            ("k̂_pp (N m/V)", "N m/V"),
            ("k̂_yy (N m/V)", "N m/V"),
        ];
        let panels: Vec<Panel> = self
            .pairs
            .into_iter()
            .zip(names)
            .map(|([rec, rep], (name, unit))| Panel {
                title: name.to_owned(),
                y_label: unit,
                series: vec![
                    Series {
                        label: "recorded",
                        color: figure::GREY_,
                        points: rec,
                    },
                    Series {
                        label: "replayed",
                        color: figure::BLUE_,
                        points: rep,
                    },
                ],
                log: None,
            })
            .collect();
        figure::draw_panels(path, title, &panels, 2)
            .with_context(|| format!("cannot draw {}", path.display()))
    }
}

/// What `--json` prints.
#[derive(Serialize)]
struct Verdict<'a> {
    record: String,
    mode: &'static str,
    /// As recorded: whether every estimate and command matched bit for bit.
    identical: Option<bool>,
    other_build: bool,
    #[serde(flatten)]
    outcome: &'a Outcome,
}

fn axis_line(name: &str, a: &AxisCheck) -> String {
    format!(
        "  {name:<5} innovation RMS {:.3e} rad, mean NIS {:.3} (95 % bounds {:.3}–{:.3}: {})",
        a.rms,
        a.mean_nis,
        a.bounds[0],
        a.bounds[1],
        a.verdict()
    )
}

pub fn replay(args: ReplayArgs) -> anyhow::Result<()> {
    let (meta, rows) = replay::open(&args.record)?;
    let other_build = meta.record.aero_version != env!("CARGO_PKG_VERSION")
        || meta.record.build != record::build_id();
    if other_build {
        tracing::warn!(
            "the record came from another build (aero {} build {}; this is aero {} build {}): \
             a difference may be the software's, not the data's",
            meta.record.aero_version,
            meta.record.build,
            env!("CARGO_PKG_VERSION"),
            record::build_id()
        );
    }
    if meta.end.is_none() {
        tracing::warn!(
            "the record has no [end]: the run did not finish cleanly; replaying the rows it has"
        );
    }
    let (cfg, mode) = match &args.config {
        Some(p) => (
            crate::cli::overlay_file(p, |t| meta.config.overlay_toml(t))?.0,
            Mode::OpenLoop,
        ),
        None => (meta.config.clone(), Mode::AsRecorded),
    };
    let mut out = match &args.out {
        Some(dir) => {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
            let p = dir.join("replay.csv");
            Some(
                csv::Writer::from_path(&p)
                    .with_context(|| format!("cannot create {}", p.display()))?,
            )
        }
        None => None,
    };
    let mut traces = Traces::default();
    let outcome = replay::replay(&meta, &cfg, rows, mode, |row, r| {
        if let Some(w) = out.as_mut() {
            w.serialize(line(row, r))
                .map_err(|e| replay::ReplayError(format!("replay.csv: {e}")))?;
            traces.add(row, r);
        }
        Ok(())
    })?;
    if let (Some(mut w), Some(dir)) = (out, &args.out) {
        w.flush().context("replay.csv")?;
        let title = match mode {
            Mode::AsRecorded => "Replay as recorded".to_owned(),
            Mode::OpenLoop => "Replay with another config (open loop)".to_owned(),
        };
        traces.draw(&dir.join("replay.png"), &title)?;
    }
    let identical = (mode == Mode::AsRecorded).then(|| outcome.first_difference.is_none());
    if args.json {
        let v = Verdict {
            record: args.record.display().to_string(),
            mode: match mode {
                Mode::AsRecorded => "as_recorded",
                Mode::OpenLoop => "open_loop",
            },
            identical,
            other_build,
            outcome: &outcome,
        };
        println!("{}", serde_json::to_string(&v)?);
    } else {
        println!(
            "replayed {} samples and {} events of {}",
            outcome.samples,
            outcome.events,
            args.record.display()
        );
        match (mode, &outcome.first_difference) {
            (Mode::AsRecorded, None) => {
                println!("  every estimate and command equals the recorded one, bit for bit")
            }
            (Mode::AsRecorded, Some(d)) => println!("  differs from the record first at {d}"),
            (Mode::OpenLoop, _) => println!("  open loop on the recorded commands"),
        }
        println!("{}", axis_line("pitch", &outcome.pitch));
        println!("{}", axis_line("yaw", &outcome.yaw));
    }
    if let Some(d) = &outcome.first_difference {
        anyhow::bail!("the replay differs from the record first at {d}");
    }
    Ok(())
}
