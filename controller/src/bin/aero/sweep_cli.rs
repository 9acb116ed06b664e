//! `aero sweep`: the flags, the progress bar, Ctrl-C, and the output files. The
//! runs, draws and statistics are `aero_controller::sweep`.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};

use crate::sweep_figure;
use aero_controller::sweep::{self, Plan, RunResult, Spread, Summary};

/// `aero sweep`'s flags.
#[derive(clap::Args, Debug)]
pub struct SweepArgs {
    /// Number of runs.
    #[arg(long, default_value_t = 1000)]
    pub runs: usize,
    /// Simulated time of each run (s); overrides the config file.
    #[arg(long, allow_negative_numbers = true)]
    pub duration: Option<f64>,
    /// The base run: any `aero sim` config (TOML), applied on top of the sweep's
    /// default base (a lab identification run from the design model's gains, 30 s;
    /// docs/tuning.md).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The randomisation: a `[spread.truth]` / `[spread.effects]` TOML file (keys it
    /// does not name keep the built-in defaults, see docs/tuning.md).
    #[arg(long)]
    pub spread: Option<PathBuf>,
    /// Seed of the whole sweep; run i's seed is derived from it and i.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Worker threads (default: one per core).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Write DIR/runs.csv, DIR/summary.json and DIR/sweep.png.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print the summary as one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Print run N's full config as TOML (replay it with `aero sim --case 2
    /// --config FILE`) and exit without running.
    #[arg(long, value_name = "N")]
    pub print_run: Option<u64>,
}

fn read(path: &Path, what: &str) -> anyhow::Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("cannot read {what} {}", path.display()))
}

/// The plan from the flags.
fn plan(args: &SweepArgs) -> anyhow::Result<Plan> {
    let mut base = sweep::default_base();
    if let Some(path) = &args.config {
        base = base
            .overlay_toml(&read(path, "config file")?)
            .with_context(|| format!("in config file {}", path.display()))?;
    }
    if let Some(d) = args.duration {
        base.duration_s = d;
    }
    base.validate().context("the base run")?;
    let spread = match &args.spread {
        Some(path) => Spread::from_toml(&read(path, "spread file")?)
            .with_context(|| format!("in spread file {}", path.display()))?,
        None => Spread::default(),
    };
    anyhow::ensure!(args.runs > 0, "--runs 0: nothing to run");
    Ok(Plan {
        base,
        spread,
        runs: args.runs,
        seed: args.seed,
    })
}

/// Sets the returned flag on the first Ctrl-C (SIGINT); runs in flight finish.
fn cancel_on_ctrl_c() -> anyhow::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_io()
        .build()?;
    // Installed here, before any run starts, so that an early Ctrl-C is not fatal.
    let ctrl_c = rt.block_on(async {
        tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())
    })?;
    let set = flag.clone();
    std::thread::Builder::new()
        .name("aero-sweep-ctrl-c".into())
        .spawn(move || {
            let mut ctrl_c = ctrl_c;
            rt.block_on(ctrl_c.recv());
            set.store(true, Ordering::Relaxed);
            eprintln!("\naero sweep: Ctrl-C, finishing the runs in flight");
        })?;
    Ok(flag)
}

pub fn sweep(args: SweepArgs) -> anyhow::Result<()> {
    let plan = plan(&args)?;
    if let Some(i) = args.print_run {
        anyhow::ensure!(
            (i as usize) < plan.runs,
            "--print-run {i}: the sweep has runs 0 to {}",
            plan.runs - 1
        );
        let draw = plan.draw(i)?;
        print!(
            "# aero sweep --seed {} run {i}: replay with `aero sim --case 2 --config FILE`\n{}",
            plan.seed,
            toml::to_string(&draw.cfg)?
        );
        return Ok(());
    }
    let jobs = args.jobs.unwrap_or(0);
    anyhow::ensure!(
        args.jobs != Some(0),
        "--jobs 0: at least one worker is needed"
    );
    let cancel = cancel_on_ctrl_c()?;
    let threads = if jobs == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        jobs
    };
    tracing::info!(
        "sweep: {} runs on {threads} threads (Ctrl-C stops after the runs in flight)",
        plan.runs
    );

    let bar = if std::io::stderr().is_terminal() && !args.json {
        ProgressBar::new(plan.runs as u64)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("sweep [{bar:40}] {pos}/{len} runs, {elapsed} (eta {eta})")
            .expect("the template is valid"),
    );
    let start = Instant::now();
    let outcome = sweep::driver::run(&plan, jobs, &cancel, || bar.inc(1))?;
    bar.finish_and_clear();
    let summary = sweep::summarise(
        &outcome.results,
        outcome.cancelled,
        start.elapsed().as_secs_f64(),
    );

    if let Some(dir) = &args.out {
        write_out(dir, &plan, &outcome.results, &summary)?;
    }
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print!("{}", summary_table(&plan, &summary));
    }
    if summary.cancelled > 0 {
        anyhow::bail!(
            "interrupted: {} of {} runs finished, {} cancelled",
            summary.runs,
            plan.runs,
            summary.cancelled
        );
    }
    Ok(())
}

fn write_out(
    dir: &Path,
    plan: &Plan,
    results: &[RunResult],
    summary: &Summary,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create output directory {}", dir.display()))?;
    let csv = dir.join("runs.csv");
    let mut w =
        csv::Writer::from_path(&csv).with_context(|| format!("cannot create {}", csv.display()))?;
    for r in results {
        w.serialize(r)
            .with_context(|| format!("cannot write {}", csv.display()))?;
    }
    w.flush()
        .with_context(|| format!("cannot write {}", csv.display()))?;
    let json = dir.join("summary.json");
    let mut f = std::fs::File::create(&json)
        .with_context(|| format!("cannot create {}", json.display()))?;
    writeln!(f, "{}", serde_json::to_string_pretty(summary)?)
        .with_context(|| format!("cannot write {}", json.display()))?;
    let png = dir.join("sweep.png");
    let title = format!(
        "aero sweep: {} runs of {} s, identify = {}, seed {}",
        summary.runs,
        plan.base.duration_s,
        plan.base.ekf.identify.name(),
        plan.seed
    );
    sweep_figure::draw_sweep(&png, &title, results, plan.base.duration_s)
        .with_context(|| format!("cannot draw {}", png.display()))?;
    Ok(())
}

fn summary_table(plan: &Plan, s: &Summary) -> String {
    let pct = |v: Option<f64>| v.map_or("-".into(), |v| format!("{:.2} %", 100.0 * v));
    let secs = |v: Option<f64>| v.map_or("never".into(), |v| format!("{v:.1} s"));
    let rad = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.2e} rad"));
    format!(
        "aero sweep: {runs} runs of {dur} s (identify = {id}, seed {seed}), {wall:.1} s wall\n\
         failed {failed} (failsafe {fs}, non-finite {nf}); cancelled {can}\n\
         plants redrawn {rej} (true det B too small to control; redrawn before their run, not runs)\n\
         final worst gain error    p50 {e50}   p95 {e95}   max {emax}\n\
         gains within 2 % from     p50 {s50}   p95 {s95}   max {smax}\n\
         RMS tracking error, p95   pitch {rp}   yaw {ry}\n\
         ending identified {ident}; of those, gains within 2 % {prec} (monitor precision)\n\
         of the runs with gains within 2 %, called identified {rec} (monitor recall)\n",
        runs = s.runs,
        dur = plan.base.duration_s,
        id = plan.base.ekf.identify.name(),
        seed = plan.seed,
        wall = s.wall_s,
        failed = s.failed,
        fs = s.failed_failsafe,
        nf = s.failed_non_finite,
        rej = s.rejected_plants,
        can = s.cancelled,
        e50 = pct(s.gain_error_p50),
        e95 = pct(s.gain_error_p95),
        emax = pct(s.gain_error_max),
        s50 = secs(s.settle_s_p50),
        s95 = secs(s.settle_s_p95),
        smax = secs(s.settle_s_max),
        rp = rad(s.rms_pitch_p95),
        ry = rad(s.rms_yaw_p95),
        ident = s.identified,
        prec = pct(s.monitor_precision),
        rec = pct(s.monitor_recall),
    )
}
