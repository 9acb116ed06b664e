//! `aero sweep`: the flags, shards and the merge, the progress bar, Ctrl-C, and the
//! output files, written as the runs finish. The runs, draws, shards and statistics
//! are `aero_controller::sweep`.

use std::fs::File;
use std::io::{BufWriter, IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};

use crate::sweep_figure::{self, SweepFigure};
use aero_controller::sweep::part::{self, PART_FILE, RUNS_FILE};
use aero_controller::sweep::{
    self, FromScheduler, PartHeader, Plan, RunResult, Shard, Spread, Summary, SweepId, Tally,
};

/// `aero sweep`'s flags.
#[derive(clap::Args, Debug)]
#[command(args_conflicts_with_subcommands = true)]
pub struct SweepArgs {
    #[command(subcommand)]
    pub command: Option<SweepCommand>,
    /// Number of runs (of the whole sweep, when it is run in shards).
    #[arg(long, default_value_t = 1000)]
    pub runs: u64,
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
    /// Worker threads (default: one per core this process may use; more are
    /// clamped to that).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Run only shard I of N (from 0) and write its part to DIR/part-I-of-N for
    /// `aero sweep merge` (docs/sweep.md). Without it a Slurm array task, a
    /// Kubernetes Indexed Job or a HyperQueue task takes its shard from the
    /// scheduler's variables.
    #[arg(long, value_name = "I/N", value_parser = parse_shard, conflicts_with = "shards")]
    pub shard: Option<Shard>,
    /// The number of shards, where the scheduler does not say it (Kubernetes:
    /// the Job's `completions`; HyperQueue: the array's size).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub shards: Option<u64>,
    /// Write DIR/runs.csv, DIR/summary.json and DIR/sweep.png (a shard: its part,
    /// DIR/part-I-of-N/runs.csv and part.json).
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

#[derive(clap::Subcommand, Debug)]
pub enum SweepCommand {
    /// Merge the parts of a sharded sweep into the whole sweep's runs.csv,
    /// summary.json and sweep.png.
    Merge(MergeArgs),
}

/// `aero sweep merge`'s flags.
#[derive(clap::Args, Debug)]
pub struct MergeArgs {
    /// Parts: directories written by `aero sweep --shard I/N --out DIR` (each
    /// DIR/part-I-of-N), or a DIR holding them.
    #[arg(required = true, value_name = "PART")]
    pub parts: Vec<PathBuf>,
    /// Write DIR/runs.csv, DIR/summary.json and DIR/sweep.png.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Print the summary as one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

fn parse_shard(text: &str) -> Result<Shard, String> {
    Shard::parse(text).map_err(|e| e.to_string())
}

fn read(path: &Path, what: &str) -> anyhow::Result<String> {
    aero_bridge::small_file::read_text(path, aero_bridge::small_file::CONFIG_MAX_BYTES)
        .with_context(|| format!("cannot read {what} {}", path.display()))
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

/// The shard this process runs: `--shard`, else the scheduler's, else none.
fn shard(args: &SweepArgs) -> anyhow::Result<Option<FromScheduler>> {
    if let Some(shard) = args.shard {
        return Ok(Some(FromScheduler {
            shard,
            source: "--shard".into(),
        }));
    }
    let found = sweep::shard::from_env(|name| std::env::var(name).ok(), args.shards)?;
    if found.is_none() && args.shards.is_some() {
        anyhow::bail!(
            "--shards {} but no scheduler's task index is set ({}, {} or {}): \
             pass --shard I/N outside a scheduler",
            args.shards.unwrap_or_default(),
            sweep::shard::SLURM_ARRAY_TASK_ID,
            sweep::shard::JOB_COMPLETION_INDEX,
            sweep::shard::HQ_TASK_ID,
        );
    }
    Ok(found)
}

/// Sets the returned flag on the first Ctrl-C (SIGINT) or SIGTERM (a scheduler's
/// time limit or cancel); runs in flight finish.
fn cancel_on_signal() -> anyhow::Result<Arc<AtomicBool>> {
    use tokio::signal::unix::{SignalKind, signal};
    let flag = Arc::new(AtomicBool::new(false));
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_io()
        .build()?;
    // Installed here, before any run starts, so that an early Ctrl-C is not fatal.
    let (mut int, mut term) = rt.block_on(async {
        Ok::<_, std::io::Error>((
            signal(SignalKind::interrupt())?,
            signal(SignalKind::terminate())?,
        ))
    })?;
    let set = flag.clone();
    std::thread::Builder::new()
        .name("aero-sweep-signal".into())
        .spawn(move || {
            let name = rt.block_on(async {
                tokio::select! {
                    _ = int.recv() => "Ctrl-C",
                    _ = term.recv() => "SIGTERM",
                }
            });
            set.store(true, Ordering::Relaxed);
            eprintln!("\naero sweep: {name}, finishing the runs in flight");
        })?;
    Ok(flag)
}

/// Worker threads: `--jobs`, at most the cores this process may use and the runs.
fn threads(jobs: Option<usize>, runs: u64) -> anyhow::Result<usize> {
    anyhow::ensure!(jobs != Some(0), "--jobs 0: at least one worker is needed");
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let wanted = jobs.unwrap_or(cores);
    let useful = wanted
        .min(cores)
        .min(usize::try_from(runs).unwrap_or(usize::MAX))
        .max(1);
    if let Some(j) = jobs
        && useful < j
    {
        let why = if j > cores {
            format!("the {cores} cores this process may use (more threads only share them)")
        } else {
            format!("the {runs} runs to do")
        };
        tracing::info!("--jobs {j}: {useful} workers, for {why}");
    }
    Ok(useful)
}

/// Where the rows go as the runs finish.
struct Rows {
    csv: Option<(PathBuf, csv::Writer<BufWriter<File>>)>,
}

impl Rows {
    fn create(path: Option<PathBuf>) -> anyhow::Result<Rows> {
        let csv = match path {
            Some(path) => {
                let file = File::create(&path)
                    .with_context(|| format!("cannot create {}", path.display()))?;
                let w = csv::Writer::from_writer(BufWriter::new(file));
                Some((path, w))
            }
            None => None,
        };
        Ok(Rows { csv })
    }

    fn write(&mut self, r: &RunResult) -> Result<(), String> {
        if let Some((path, w)) = &mut self.csv {
            w.serialize(r)
                .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        }
        Ok(())
    }

    fn finish(self) -> anyhow::Result<()> {
        if let Some((path, mut w)) = self.csv {
            w.flush()
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
        Ok(())
    }
}

/// Runs done, rate and time left: a bar on a terminal, else a log line a minute
/// (a scheduler's log).
struct Progress {
    bar: ProgressBar,
    total: u64,
    start: Instant,
    last_line: Instant,
    done: u64,
}

const PROGRESS_LINE_EVERY: Duration = Duration::from_secs(60);

impl Progress {
    fn new(total: u64, quiet: bool) -> Progress {
        let bar = if std::io::stderr().is_terminal() && !quiet {
            ProgressBar::new(total)
        } else {
            ProgressBar::hidden()
        };
        bar.set_style(
            ProgressStyle::with_template(
                "sweep [{bar:40}] {human_pos}/{human_len} runs, {per_sec}, {elapsed}, {eta} left",
            )
            .expect("the template is valid"),
        );
        let now = Instant::now();
        Progress {
            bar,
            total,
            start: now,
            last_line: now,
            done: 0,
        }
    }

    fn inc(&mut self) {
        self.done += 1;
        self.bar.inc(1);
        if self.bar.is_hidden() && self.last_line.elapsed() >= PROGRESS_LINE_EVERY {
            self.last_line = Instant::now();
            let elapsed = self.start.elapsed().as_secs_f64();
            let rate = self.done as f64 / elapsed;
            let left = (self.total - self.done) as f64 / rate;
            tracing::info!(
                "sweep: {}/{} runs, {rate:.1} runs/s, {} left",
                self.done,
                self.total,
                indicatif::HumanDuration(Duration::from_secs_f64(left.min(1e9)))
            );
        }
    }
}

fn create_dir(dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create output directory {}", dir.display()))
}

fn write_json(path: &Path, value: &impl serde::Serialize) -> anyhow::Result<()> {
    let mut f = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    writeln!(f, "{}", serde_json::to_string_pretty(value)?)
        .with_context(|| format!("cannot write {}", path.display()))
}

pub fn sweep(args: SweepArgs) -> anyhow::Result<()> {
    if let Some(SweepCommand::Merge(m)) = args.command {
        return merge(m);
    }
    let plan = plan(&args)?;
    if let Some(i) = args.print_run {
        anyhow::ensure!(
            i < plan.runs,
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
    let shard = shard(&args)?;
    let range = match &shard {
        Some(FromScheduler { shard, source }) => {
            anyhow::ensure!(
                shard.count <= plan.runs,
                "shard {shard} (from {source}): {} shards for {} runs leaves some empty; \
                 use at most {} shards",
                shard.count,
                plan.runs,
                plan.runs
            );
            anyhow::ensure!(
                args.out.is_some(),
                "shard {shard} (from {source}) needs --out DIR: its part is what \
                 `aero sweep merge` reads"
            );
            let r = shard.range(plan.runs);
            tracing::info!(
                "sweep: shard {shard} (runs {} to {} of {}), from {source}",
                r.start,
                r.end - 1,
                plan.runs
            );
            r
        }
        None => 0..plan.runs,
    };
    let todo = range.end - range.start;
    let jobs = threads(args.jobs, todo)?;
    let cancel = cancel_on_signal()?;
    let out = match (&args.out, &shard) {
        (Some(dir), Some(s)) => Some(dir.join(s.shard.dir_name())),
        (Some(dir), None) => Some(dir.clone()),
        (None, _) => None,
    };
    if let Some(dir) = &out {
        create_dir(dir)?;
    }
    let header = |finished: u64, wall_s: f64| {
        shard
            .as_ref()
            .map(|s| PartHeader::new(&plan, s.shard, finished, wall_s))
    };
    if let (Some(dir), Some(h)) = (&out, header(0, 0.0)) {
        // Written first (as holding nothing) so that a part killed outright is
        // still recognised, and rewritten at the end.
        write_json(&dir.join(PART_FILE), &h)?;
    }
    tracing::info!("sweep: {todo} runs on {jobs} threads (Ctrl-C stops after the runs in flight)");

    let mut rows = Rows::create(out.as_ref().map(|d| d.join(RUNS_FILE)))?;
    let mut tally = Tally::default();
    let mut figure =
        (shard.is_none() && out.is_some()).then(|| SweepFigure::new(plan.base.duration_s));
    let mut progress = Progress::new(todo, args.json);
    let start = Instant::now();
    let outcome = sweep::driver::run(&plan, range, jobs, &cancel, |r| {
        rows.write(&r)?;
        tally.add(&r);
        if let Some(f) = &mut figure {
            f.add(&r);
        }
        progress.inc();
        Ok(())
    })?;
    progress.bar.finish_and_clear();
    rows.finish()?;
    let wall_s = start.elapsed().as_secs_f64();
    let summary = tally.summary(outcome.cancelled, wall_s);

    if let Some(dir) = &out {
        match header(outcome.finished, wall_s) {
            Some(h) => write_json(&dir.join(PART_FILE), &h)?,
            None => write_whole(dir, &plan, &summary, figure.as_ref())?,
        }
    }
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        if let Some(s) = &shard {
            println!("shard {} of a sweep of {} runs", s.shard, plan.runs);
        }
        print!("{}", summary_table(&plan, &summary));
    }
    if summary.cancelled > 0 {
        anyhow::bail!(
            "interrupted: {} of {} runs finished, {} cancelled",
            summary.runs,
            todo,
            summary.cancelled
        );
    }
    Ok(())
}

/// summary.json and sweep.png of a whole (or merged) sweep; runs.csv is written.
fn write_whole(
    dir: &Path,
    plan: &Plan,
    summary: &Summary,
    figure: Option<&SweepFigure>,
) -> anyhow::Result<()> {
    write_json(&dir.join("summary.json"), summary)?;
    let Some(figure) = figure.filter(|_| summary.runs > 0) else {
        return Ok(());
    };
    let png = dir.join("sweep.png");
    let title = format!(
        "aero sweep: {} runs of {} s, identify = {}, seed {}",
        summary.runs,
        plan.base.duration_s,
        plan.base.ekf.identify.name(),
        plan.seed
    );
    sweep_figure::draw_sweep(&png, &title, figure)
        .with_context(|| format!("cannot draw {}", png.display()))
}

/// The part directories named by `paths`: a part, its part.json, or a directory
/// of parts.
fn part_dirs(paths: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut dirs = Vec::new();
    for p in paths {
        if p.is_file() && p.file_name().is_some_and(|n| n == PART_FILE) {
            dirs.push(p.parent().unwrap_or(Path::new(".")).to_path_buf());
        } else if p.join(PART_FILE).is_file() {
            dirs.push(p.clone());
        } else if p.is_dir() {
            let mut inner: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("cannot read {}", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|d| d.join(PART_FILE).is_file())
                .collect();
            anyhow::ensure!(
                !inner.is_empty(),
                "{}: not a part of a sweep (no {PART_FILE}) nor a directory of parts",
                p.display()
            );
            inner.sort();
            dirs.extend(inner);
        } else {
            anyhow::bail!("{}: no such part", p.display());
        }
    }
    Ok(dirs)
}

/// `aero sweep merge`: checks the parts, then streams their rows into one runs.csv.
fn merge(args: MergeArgs) -> anyhow::Result<()> {
    let dirs = part_dirs(&args.parts)?;
    let mut parts = Vec::with_capacity(dirs.len());
    for dir in &dirs {
        let path = dir.join(PART_FILE);
        let header: PartHeader = serde_json::from_str(&read(&path, "part header")?)
            .with_context(|| format!("{}: not a part header", path.display()))?;
        parts.push((dir.display().to_string(), header));
    }
    let order = part::check(&parts)?;
    let id: &SweepId = &parts[0].1.sweep;
    let plan = id
        .plan()
        .map_err(|e| anyhow::anyhow!("{}: {e}", parts[0].0))?;
    anyhow::ensure!(
        !args.out.join(PART_FILE).exists(),
        "--out {} is a part: merge into another directory",
        args.out.display()
    );
    create_dir(&args.out)?;
    let out_csv = args.out.join(RUNS_FILE);
    let mut out = csv::Writer::from_writer(BufWriter::new(
        File::create(&out_csv).with_context(|| format!("cannot create {}", out_csv.display()))?,
    ));
    let mut tally = Tally::default();
    let mut figure = SweepFigure::new(plan.base.duration_s);
    let mut header_written: Option<csv::ByteRecord> = None;
    let mut wall_s = 0.0;
    for &i in &order {
        let (name, p) = &parts[i];
        wall_s += p.wall_s;
        let held = p.held();
        if held.is_empty() {
            continue;
        }
        let path = dirs[i].join(RUNS_FILE);
        let mut reader = csv::Reader::from_reader(
            aero_bridge::small_file::open_lines(&path)
                .with_context(|| format!("cannot read {}", path.display()))?,
        );
        let headers = reader
            .byte_headers()
            .with_context(|| format!("cannot read {}", path.display()))?
            .clone();
        match &header_written {
            Some(h) => anyhow::ensure!(
                *h == headers,
                "{}: its columns differ from those of the other parts",
                path.display()
            ),
            None => {
                out.write_byte_record(&headers)
                    .with_context(|| format!("cannot write {}", out_csv.display()))?;
                header_written = Some(headers.clone());
            }
        }
        let mut next = held.start;
        let mut record = csv::ByteRecord::new();
        while reader
            .read_byte_record(&mut record)
            .with_context(|| format!("cannot read {}", path.display()))?
        {
            let r: RunResult = record
                .deserialize(Some(&headers))
                .with_context(|| format!("{}: row of run {next}", path.display()))?;
            anyhow::ensure!(
                r.index == next && next < held.end,
                "{}: a row of run {} where run {next} was due ({name} holds runs {} to {})",
                path.display(),
                r.index,
                held.start,
                held.end - 1
            );
            // The bytes as the shard wrote them: runs.csv is the whole sweep's.
            out.write_byte_record(&record)
                .with_context(|| format!("cannot write {}", out_csv.display()))?;
            tally.add(&r);
            figure.add(&r);
            next += 1;
        }
        anyhow::ensure!(
            next == held.end,
            "{}: ends at run {next}, but {name}'s {PART_FILE} says it holds runs {} to {}",
            path.display(),
            held.start,
            held.end - 1
        );
    }
    out.flush()
        .with_context(|| format!("cannot write {}", out_csv.display()))?;
    let summary = tally.summary(0, wall_s);
    write_whole(&args.out, &plan, &summary, Some(&figure))?;
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        println!(
            "merged {} parts of sweep {} (wall_s: the parts' sum)",
            parts.len(),
            id.fingerprint()
        );
        print!("{}", summary_table(&plan, &summary));
    }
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
