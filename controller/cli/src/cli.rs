//! What the `aero` subcommands do, so that `main.rs` only parses and wires.

use std::fs::File;
use std::io::{BufWriter, IsTerminal, Write};
use std::path::{Path, PathBuf};

use aero_bridge::rig::link::{Link, LinkUri};
use aero_sim_device::DeviceModel;
use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};

use crate::figure;
use aero_bridge::realtime::RealtimeArgs;
use aero_controller::daemon::config::DaemonConfig;
use aero_controller::daemon::realtime;
use aero_controller::daemon::run::{self, RunOptions};
use aero_controller::daemon::{saver, status};
use aero_controller::pipeline::safety::SafetyState;
use aero_controller::record;
use aero_controller::scenario::{self, Case, Metrics};

/// `aero sim`'s flags.
#[derive(clap::Args, Debug)]
pub struct SimArgs {
    /// Which case: 1 = wrong gains, no identification; 2 = identified; 3 = identified + noise.
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=3))]
    pub case: u8,
    /// Simulated duration (s); overrides the preset and the config file.
    #[arg(long, allow_negative_numbers = true)]
    pub duration: Option<f64>,
    /// TOML file applied on top of the case's preset.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Seed of the simulated rig's noise and faults (`rig.device.seed`).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Write DIR/case<N>.csv (a record `aero replay` takes, its sidecar
    /// DIR/case<N>.csv.meta.toml beside it), DIR/case<N>.png and DIR/case<N>.json.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print the metrics as one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// The config file at `path` applied by `overlay` (errors name the file), and
/// the file's text.
pub(crate) fn overlay_file<T, E>(
    path: &Path,
    overlay: impl FnOnce(&str) -> Result<T, E>,
) -> anyhow::Result<(T, String)>
where
    E: std::error::Error + Send + Sync + 'static,
{
    let text = aero_bridge::small_file::read_text(path, aero_bridge::small_file::CONFIG_MAX_BYTES)
        .with_context(|| format!("cannot read config file {}", path.display()))?;
    let cfg = overlay(&text).with_context(|| format!("in config file {}", path.display()))?;
    Ok((cfg, text))
}

/// `aero sim`: runs a case, prints its metrics, optionally writes CSV and PNG.
pub fn sim(args: SimArgs) -> anyhow::Result<()> {
    let case = Case::from_number(args.case)
        .ok_or_else(|| anyhow::anyhow!("--case {} is not 1, 2 or 3", args.case))?;
    let mut cfg = case.preset();
    if let Some(path) = &args.config {
        (cfg, _) = overlay_file(path, |text| cfg.overlay_toml(text))?;
    }
    if let Some(d) = args.duration {
        // The flag's own name in the error, not the config key it sets.
        anyhow::ensure!(
            d.is_finite() && d > 0.0 && d <= scenario::MAX_DURATION_S,
            "--duration {d} is out of range (0, {}] s",
            scenario::MAX_DURATION_S
        );
        cfg.duration_s = d;
    }
    if let Some(s) = args.seed {
        cfg.rig.device.seed = s;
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
    bar.set_message(case.number().to_string());
    let progress = |f: f64| bar.set_position((f * 1000.0) as u64);

    let metrics = if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create output directory {}", dir.display()))?;
        let n = case.number();
        let csv = dir.join(format!("case{n}.csv"));
        let meta = record::meta_path(&csv);
        for p in [&csv, &meta] {
            if p.exists() {
                tracing::warn!("replacing the earlier {}", p.display());
            }
        }
        // Rows stream to the CSV; the figure keeps every k-th (all of them up to
        // FIGURE_ROWS, more than a panel has pixels), so a long run is not held.
        let mut out = SimOut {
            csv: scenario::CsvRows::new(BufWriter::new(
                File::create(&csv).with_context(|| format!("cannot create {}", csv.display()))?,
            )),
            failed: None,
            every: cfg.samples().div_ceil(FIGURE_ROWS).max(1),
            seen: 0,
            rows: Vec::with_capacity(cfg.samples().min(FIGURE_ROWS) + 1),
            events: Vec::new(),
        };
        let metrics = scenario::observe(&cfg, Some(case), &mut out, progress)?;
        bar.finish_and_clear();
        if let Some(e) = out.failed {
            return Err(e).with_context(|| format!("cannot write {}", csv.display()));
        }
        out.csv
            .finish()
            .with_context(|| format!("cannot write {}", csv.display()))?;
        // The sidecar that makes the CSV a record `aero replay` takes.
        let mut text = record::opening_text(
            &record::Header::new(Some(scenario::ARMS), Some(cfg.duration_s)),
            record::MadeBy::Sim,
            &cfg,
        )?;
        for e in &out.events {
            text.push_str(&record::event_text(e)?);
        }
        text.push_str(&record::end_text(&record::End {
            rows: out.seen as u64,
            rows_dropped: 0,
            error: None,
        })?);
        std::fs::write(&meta, text).with_context(|| format!("cannot write {}", meta.display()))?;
        let rows = out.rows;
        let png = dir.join(format!("case{n}.png"));
        figure::draw_case(
            &png,
            &case_title(case),
            &rows,
            &figure::CaseTruth {
                kpp: cfg.rig.truth.k_pp,
                kyy: cfg.rig.truth.k_yy,
                angle_noise_std: cfg.rig.effects.angle_noise_std,
                settle_s: metrics.gain_settle_s,
            },
        )
        .with_context(|| format!("cannot draw {}", png.display()))?;
        // The metrics `--json` prints, beside the rows they came from.
        let json = dir.join(format!("case{n}.json"));
        std::fs::write(&json, serde_json::to_string_pretty(&metrics)? + "\n")
            .with_context(|| format!("cannot write {}", json.display()))?;
        metrics
    } else {
        let m = scenario::run(&cfg, Some(case), |_| {}, progress)?;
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

/// Rows `aero sim --out` keeps for its figure: a 100 s run at 1 kHz whole.
const FIGURE_ROWS: usize = 100_000;

/// What `aero sim --out` keeps as the run goes: the CSV, the figure's rows and
/// the sidecar's events.
struct SimOut<W: Write> {
    csv: scenario::CsvRows<W>,
    failed: Option<csv::Error>,
    every: usize,
    seen: usize,
    rows: Vec<scenario::Row>,
    events: Vec<record::Event>,
}

impl<W: Write> scenario::Observer for SimOut<W> {
    fn step(&mut self, s: &scenario::Step) {
        if self.seen.is_multiple_of(self.every) {
            self.rows.push(*s.row);
        }
        self.seen += 1;
        if self.failed.is_none()
            && let Err(e) = self.csv.write(s)
        {
            self.failed = Some(e);
        }
    }

    fn event(&mut self, e: record::Event) {
        self.events.push(e);
    }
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
         gains within 2 % from: {settle}; saturated samples: {sat}; all finite: {fin}; \
         ends {state}\n",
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
        state = m.final_state,
    )
}

/// `aero run`'s flags; they override the config file.
#[derive(clap::Args, Debug)]
pub struct RunArgs {
    /// The rig: `sim` (built in), `serial:/dev/ttyUSB0?baud=921600`, `can:can0`, `udp:HOST:PORT`,
    /// `spi:/dev/spidev0.0` (a Quanser Aero's panel), `spi-sim:PATH`.
    #[arg(long)]
    pub link: Option<String>,
    /// A MAVLink endpoint (repeatable): `udpout:HOST:PORT`, `udpin:HOST:PORT`,
    /// `udpbcast:HOST:PORT`, `tcpin:HOST:PORT`, `tcpout:HOST:PORT`, `serial:PORT:BAUD`.
    /// Default `udpout:127.0.0.1:14550` (QGC's port); the shared endpoint is extra (--shared).
    #[arg(long = "mavlink", value_name = "CONN")]
    pub mavlink: Vec<String>,
    /// Turn MAVLink off (the shared endpoint too).
    #[arg(long, conflicts_with = "mavlink")]
    pub no_mavlink: bool,
    /// The shared TCP server `aero ground`, MAVProxy and scripts use together
    /// (mavlink.shared, default 127.0.0.1:5760); `off` for none. Served besides --mavlink.
    #[arg(long, value_name = "IP:PORT")]
    pub shared: Option<String>,
    /// Forget the parameters saved by earlier runs without --config (removes
    /// $XDG_CONFIG_HOME/aero/params.toml) and start from the defaults.
    #[arg(long, conflicts_with = "config")]
    pub reset_params: bool,
    /// TOML file with any tunable (see docs/daemon.md); parameter saves go back to it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Arm once the link is up. Implied on the built-in simulated rig; a real rig
    /// never arms by itself without it.
    #[arg(long)]
    pub arm: bool,
    /// Reference as TOML for the `[reference]` table, e.g.
    /// 'pitch = { shape = "sine", amplitude = 0.1, frequency_hz = 0.2 }'.
    #[arg(long, value_name = "TOML")]
    pub reference: Option<String>,
    /// Stop after this much device time (s).
    #[arg(long, allow_negative_numbers = true)]
    pub duration: Option<f64>,
    /// Exit with an error if no rig has answered after S seconds (link.connect_timeout_s;
    /// default: keep trying, e.g. for a USB adapter plugged in later).
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub link_timeout: Option<f64>,
    /// Write the per-sample log to this file: CSV (with a sidecar FILE.csv.meta.toml),
    /// or MCAP when the name ends in .mcap (the live topics, every sample, the sidecar
    /// as metadata).
    #[arg(long, value_name = "FILE.csv|FILE.mcap")]
    pub record: Option<PathBuf>,
    /// Serve the live topics (loop, identification, safety, link) to Foxglove or
    /// PlotJuggler over the Foxglove WebSocket protocol, read-only, at IP:PORT
    /// (default 127.0.0.1:8765; port 0 picks a free one). Layout: contrib/foxglove/aero.json.
    #[arg(
        long,
        value_name = "IP:PORT",
        num_args = 0..=1,
        default_missing_value = aero_controller::daemon::foxglove::DEFAULT_ADDR,
        value_parser = parse_foxglove_addr
    )]
    pub foxglove: Option<std::net::SocketAddr>,
    /// 32-byte MAVLink signing key file (raw or 64 hex digits).
    #[arg(long, value_name = "FILE")]
    pub signing_key: Option<PathBuf>,
    /// MAVLink signing passphrase file, as QGroundControl and MAVProxy take it
    /// (key = SHA-256 of the text, one trailing newline stripped).
    #[arg(long, value_name = "FILE", conflicts_with = "signing_key")]
    pub signing_passphrase_file: Option<PathBuf>,
    /// Bring signing stamps stored ahead of this host's clock (by more than the
    /// signing window) back to it, for this start: the recovery when every ground
    /// station is locked out (docs/mavlink.md, "Signing"). Set the clock right first.
    #[arg(long)]
    pub signing_resync: bool,
    /// Write all MAVLink traffic to this tlog (so not with --no-mavlink: there is none).
    #[arg(long, value_name = "FILE.tlog", conflicts_with = "no_mavlink")]
    pub tlog: Option<PathBuf>,
    /// MAVLink system id (1-250, default 1): give each vehicle ground stations can
    /// hear its own.
    #[arg(long)]
    pub sysid: Option<u8>,
    /// JSON on stdout: one line per event as it happens (`{"event":"device",…}`,
    /// `{"event":"transition",…}`), then the exit summary as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// No live status line, even on a terminal.
    #[arg(long)]
    pub quiet: bool,
    #[command(flatten)]
    pub realtime: RealtimeArgs,
    /// Do not save accepted parameter changes (to the --config file, or without it
    /// to $XDG_CONFIG_HOME/aero/params.toml).
    #[arg(long)]
    pub no_save: bool,
    /// Tests only: die as KIND (`abort`, `segv`, `trap`, `sys`) after N samples, to
    /// check the last word to the rig (`rig::link::last_word`).
    #[arg(long, hide = true, value_name = "KIND@N", value_parser = parse_test_die)]
    pub test_die: Option<(u64, fn())>,
}

/// `--test-die KIND@N`.
fn parse_test_die(s: &str) -> Result<(u64, fn()), String> {
    fn segv() {
        // SAFETY: none; a write through a null pointer, as a bug would.
        unsafe { std::ptr::null_mut::<u8>().write_volatile(1) }
    }
    fn trap() {
        // SAFETY: raise is always safe to call.
        unsafe {
            libc::raise(libc::SIGTRAP);
        }
    }
    fn sys() {
        // SAFETY: raise is always safe to call.
        unsafe {
            libc::raise(libc::SIGSYS);
        }
    }
    let (kind, n) = s
        .split_once('@')
        .ok_or_else(|| format!("`{s}`: KIND@N, e.g. abort@2000"))?;
    let n = n
        .parse::<u64>()
        .map_err(|e| format!("`{n}`: not a number of samples ({e})"))?;
    let die: fn() = match kind {
        "abort" => || std::process::abort(),
        "segv" => segv,
        "trap" => trap,
        "sys" => sys,
        other => return Err(format!("`{other}`: abort, segv, trap or sys")),
    };
    Ok((n, die))
}

/// `--foxglove`'s address: an IP and a port (no host name: what it binds is what it says).
fn parse_foxglove_addr(s: &str) -> Result<std::net::SocketAddr, String> {
    s.parse().map_err(|_| {
        format!(
            "'{s}' is not IP:PORT; give e.g. 127.0.0.1:8765 (this host only), \
             0.0.0.0:8765 (every interface) or 127.0.0.1:0 (any free port)"
        )
    })
}

/// Builds the daemon's config from the file and the flags (flags win).
pub fn run_config(args: &RunArgs) -> anyhow::Result<DaemonConfig> {
    let mut cfg = DaemonConfig::default();
    // Whether the user chose a reference (else an SPI rig gets one it can identify from).
    let mut reference_given = args.reference.is_some();
    if let Some(p) = &args.config {
        let text;
        (cfg, text) = overlay_file(p, |text| cfg.overlay_toml(text))?;
        reference_given |=
            toml::from_str::<toml::Table>(&text).is_ok_and(|t| t.contains_key("reference"));
    } else if let Some(p) = saver::default_params_file() {
        if args.reset_params {
            match std::fs::remove_file(&p) {
                Ok(()) => tracing::info!("--reset-params: removed {}", p.display()),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => anyhow::bail!("--reset-params: cannot remove {}: {e}", p.display()),
            }
        }
        // Parameters saved by an earlier run without --config.
        let (next, changed) = saver::load_saved(&cfg, &p).map_err(anyhow::Error::msg)?;
        if !changed.is_empty() {
            tracing::info!(
                "loaded saved parameters from {} (--reset-params starts from the defaults): {}",
                p.display(),
                changed.join(", ")
            );
        }
        cfg = next;
    }
    let mut overlay = toml::Table::new();
    let mut link = toml::Table::new();
    if let Some(uri) = &args.link {
        link.insert("uri".into(), toml::Value::String(uri.clone()));
    }
    if let Some(s) = args.link_timeout {
        link.insert("connect_timeout_s".into(), toml::Value::Float(s));
    }
    if !link.is_empty() {
        overlay.insert("link".into(), toml::Value::Table(link));
    }
    if let Some(r) = &args.reference {
        let table: toml::Table = toml::from_str(r).context("--reference is not TOML")?;
        overlay.insert("reference".into(), toml::Value::Table(table));
    }
    let mut mav = toml::Table::new();
    if args.no_mavlink {
        mav.insert("endpoints".into(), toml::Value::Array(vec![]));
    } else if !args.mavlink.is_empty() {
        mav.insert(
            "endpoints".into(),
            toml::Value::Array(
                args.mavlink
                    .iter()
                    .cloned()
                    .map(toml::Value::String)
                    .collect(),
            ),
        );
    }
    if let Some(k) = &args.signing_key {
        mav.insert(
            "signing_key_file".into(),
            toml::Value::String(k.display().to_string()),
        );
    }
    if let Some(k) = &args.signing_passphrase_file {
        mav.insert(
            "signing_passphrase_file".into(),
            toml::Value::String(k.display().to_string()),
        );
    }
    if let Some(t) = &args.tlog {
        mav.insert("tlog".into(), toml::Value::String(t.display().to_string()));
    }
    if let Some(a) = &args.shared {
        let a = if a == "off" { "" } else { a.as_str() };
        mav.insert("shared".into(), toml::Value::String(a.to_owned()));
    }
    if let Some(id) = args.sysid {
        mav.insert("sysid".into(), toml::Value::Integer(i64::from(id)));
    }
    if !mav.is_empty() {
        overlay.insert("mavlink".into(), toml::Value::Table(mav));
    }
    if !overlay.is_empty() {
        cfg = cfg
            .overlay_toml(&toml::to_string(&overlay)?)
            .context("in the command-line flags")?;
    }
    if let Some(a) = args.shared.as_deref().filter(|a| *a != "off")
        && cfg.mavlink.endpoints.is_empty()
    {
        anyhow::bail!(
            "--shared {a} with MAVLink off (mavlink.endpoints = [] or --no-mavlink): the \
             shared endpoint is served besides the others, not alone; give an endpoint \
             (--mavlink CONN) or drop --shared"
        );
    }
    let spi = matches!(
        cfg.link.uri.parse(),
        Ok(LinkUri::Spi { .. } | LinkUri::SpiSim { .. } | LinkUri::Hil { .. })
    );
    if spi && !reference_given {
        cfg.reference = aero_controller::daemon::config::spi_default_reference();
    }
    if let Some(d) = args.duration {
        anyhow::ensure!(
            d.is_finite() && d > 0.0,
            "--duration {d} must be a positive number of seconds"
        );
    }
    Ok(cfg)
}

/// A host name that does not resolve is a typo, not a rig that is late: an error
/// now rather than retries for ever. (A missing serial device is retried.)
fn check_resolves(uri: &str) -> anyhow::Result<()> {
    use std::net::ToSocketAddrs;
    if let Ok(LinkUri::Udp { host, port }) = uri.parse::<LinkUri>() {
        let found = (host.as_str(), port)
            .to_socket_addrs()
            .with_context(|| format!("link {uri}: cannot resolve host `{host}`"))?;
        anyhow::ensure!(
            found.count() > 0,
            "link {uri}: host `{host}` has no address"
        );
    }
    Ok(())
}

/// The signals that end `aero run` as Ctrl-C does (0 V sent last, the summary, the
/// record complete, pending parameters and the signing store saved): every signal
/// whose default is to terminate and that can be caught — a closed ssh session's
/// SIGHUP, SIGQUIT, SIGUSR1/2, systemd's `LimitCPU` (SIGXCPU), a UPS daemon's
/// SIGPWR, timers (SIGALRM, SIGVTALRM, SIGPROF), SIGIO, SIGSTKFLT and every real-time
/// signal. A closed stdout does the same ([`run::stdout_closed`]). SIGPIPE stays
/// ignored, as Rust sets it, so that a ground client's closed socket is an error on
/// that socket, not a stop; SIGXFSZ is ignored ([`ignore_file_size_signal`]) so that
/// a file over `ulimit -f` is a failed write (EFBIG), handled as a storage fault.
/// SIGABRT, SIGSYS, SIGTRAP and faults cannot end cleanly: their last word to the
/// rig is `aero_bridge::rig::link::last_word`.
fn stop_signals() -> Vec<(i32, String)> {
    let named = [
        (libc::SIGINT, "SIGINT"),
        (libc::SIGTERM, "SIGTERM"),
        (libc::SIGHUP, "SIGHUP"),
        (libc::SIGQUIT, "SIGQUIT"),
        (libc::SIGUSR1, "SIGUSR1"),
        (libc::SIGUSR2, "SIGUSR2"),
        (libc::SIGALRM, "SIGALRM"),
        (libc::SIGXCPU, "SIGXCPU"),
        (libc::SIGPWR, "SIGPWR"),
        (libc::SIGVTALRM, "SIGVTALRM"),
        (libc::SIGPROF, "SIGPROF"),
        (libc::SIGIO, "SIGIO"),
        (libc::SIGSTKFLT, "SIGSTKFLT"),
    ];
    let mut all: Vec<(i32, String)> = named.iter().map(|&(n, s)| (n, s.to_owned())).collect();
    let (min, max) = (libc::SIGRTMIN(), libc::SIGRTMAX());
    all.extend((min..=max).map(|n| (n, format!("SIGRTMIN+{}", n - min))));
    all
}

/// SIGXFSZ's default kills the process with the motors on; ignored, a write past
/// the file-size limit fails with EFBIG instead, which the recorder and the tlog
/// handle as any storage fault (logged, counted, the run goes on).
fn ignore_file_size_signal() {
    // SAFETY: setting a signal's disposition to SIG_IGN runs no code of ours.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
}

/// How often `aero run --json` looks whether its reader has gone.
const STDOUT_CHECK_EVERY: std::time::Duration = std::time::Duration::from_millis(200);

/// Resolves once stdout is a pipe whose reader has gone (`aero run --json | head -c
/// 10`), found without writing: between event lines a run can be long.
async fn stdout_reader_gone() {
    let mut tick = tokio::time::interval(STDOUT_CHECK_EVERY);
    loop {
        tick.tick().await;
        let mut fd = libc::pollfd {
            fd: libc::STDOUT_FILENO,
            events: 0,
            revents: 0,
        };
        // SAFETY: one valid pollfd, no wait.
        let n = unsafe { libc::poll(&mut fd, 1, 0) };
        if n > 0 && fd.revents & (libc::POLLERR | libc::POLLHUP) != 0 {
            return;
        }
    }
}

/// Resolves at the first of [`stop_signals`] or a closed stdout (with `--json`, also
/// found between lines), saying which.
async fn stop_signal(mut streams: StopSignals, json: bool) {
    let signalled = std::future::poll_fn(|cx| {
        for (s, name) in &mut streams {
            if s.poll_recv(cx).is_ready() {
                return std::task::Poll::Ready(name.clone());
            }
        }
        std::task::Poll::Pending
    });
    let reader_gone = async {
        if json {
            stdout_reader_gone().await
        } else {
            std::future::pending().await
        }
    };
    let why = tokio::select! {
        name = signalled => name,
        () = run::stdout_closed() => "stdout closed".to_owned(),
        () = reader_gone => "stdout closed".to_owned(),
    };
    tracing::info!("{why}: stopping (0 V first)");
}

/// The handlers of [`stop_signals`], each with its name.
type StopSignals = Vec<(tokio::signal::unix::Signal, String)>;

/// Catches [`stop_signals`] from now on (a signal that comes before the run
/// looks is kept), in the context of the runtime that will wait on them: first
/// thing, so that no stop signal finds the default action during start-up.
fn catch_stop_signals() -> StopSignals {
    stop_signals()
        .into_iter()
        .filter_map(|(n, name)| {
            // A signal the runtime cannot take is named, never a panic.
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::from_raw(n)) {
                Ok(s) => Some((s, name)),
                Err(e) => {
                    tracing::warn!("{name} cannot be caught ({e}): it is not a clean stop");
                    None
                }
            }
        })
        .collect()
}

/// `aero run`'s exit status: the one table (docs/daemon.md, "Exit status"), so that
/// a script can tell how a run ended. 2 is the command line's own (a bad flag).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RunExit {
    /// Ended as asked (a stop signal, a closed stdout, `--duration`), not in FAILSAFE.
    Done = 0,
    /// Could not run (a config, the rig, MAVLink), or ran but did not write all it
    /// was asked to (the record, the tlog): the error says which.
    Failed = 1,
    /// Ended as asked, but in FAILSAFE (the rig was lost, stalled or faulted and
    /// nobody disarmed it).
    Failsafe = 3,
}

impl RunExit {
    /// What a run that printed `summary` exits with (a write error is
    /// [`RunExit::Failed`], returned as the error itself).
    pub fn of(summary: &run::RunSummary) -> RunExit {
        if summary.state == SafetyState::Failsafe.to_string() {
            RunExit::Failsafe
        } else {
            RunExit::Done
        }
    }
}

impl From<RunExit> for std::process::ExitCode {
    fn from(e: RunExit) -> Self {
        std::process::ExitCode::from(e as u8)
    }
}

/// `aero run`: the daemon until a signal of [`stop_signals`] or `--duration`.
pub fn run(args: RunArgs) -> anyhow::Result<RunExit> {
    ignore_file_size_signal();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let stop_signals = {
        let _in = rt.enter();
        catch_stop_signals()
    };
    // What cannot end cleanly still says 0 V to the rig where the link allows it.
    aero_bridge::rig::link::last_word::install();
    if let Some(die) = args.test_die {
        let _ = run::DIE_AFTER_SAMPLES.set(die);
    }
    let mut cfg = run_config(&args)?;
    cfg.mavlink.signing_resync = args.signing_resync;
    check_resolves(&cfg.link.uri)?;
    let on_sim = cfg.link.uri == "sim";
    let builtin = if on_sim {
        Some(DeviceModel::in_process(cfg.rig).context("the built-in rig ([rig])")?)
    } else {
        None
    };
    // The control loop gets the main thread's current-thread runtime to itself;
    // MAVLink, the built-in rig and logging run on one auxiliary worker.
    let aux = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .thread_name("aero-aux")
        .build()?;
    // After the auxiliary runtime exists, so that only this (the control) thread
    // becomes real-time; threads it starts later reset to the normal policy.
    let realtime = realtime::apply(&args.realtime.config())?;
    let opts = RunOptions {
        aux: aux.handle().clone(),
        realtime,
        config: cfg,
        params_file: if args.no_save {
            None
        } else {
            args.config.clone().or_else(saver::default_params_file)
        },
        arm: if on_sim {
            Some("the built-in rig")
        } else if args.arm {
            Some("--arm")
        } else {
            None
        },
        duration_s: args.duration,
        record: args.record.clone(),
        status_line: !args.quiet && std::io::stderr().is_terminal(),
        json_events: args.json,
        foxglove: args.foxglove,
    };
    if !args.quiet {
        let source = match (&args.config, &opts.params_file) {
            (Some(p), saved) => status::ParamSource::Config {
                file: p.clone(),
                saved: saved.is_some(),
            },
            (None, Some(p)) => status::ParamSource::Saved {
                file: p.clone(),
                existed: p.exists(),
            },
            (None, None) => status::ParamSource::Defaults,
        };
        // On a terminal as it is; in a log as INFO lines.
        for line in status::banner(&opts.config, &source) {
            if opts.status_line {
                eprintln!("{line}");
            } else {
                tracing::info!("{}", line.split_whitespace().collect::<Vec<_>>().join(" "));
            }
        }
    }
    let json = args.json;
    let summary = rt.block_on(async move {
        let shutdown = stop_signal(stop_signals, json);
        match builtin {
            // The built-in simulated rig: the device model in lockstep in the loop's
            // own thread, paced to the wall clock (`aero_bridge::rig::link::paced`).
            Some(device) => {
                let link = Link::paced(device);
                run::run_on(opts, run::single_link(link), shutdown).await
            }
            None => run::run(opts, shutdown).await,
        }
    });
    aux.shutdown_timeout(std::time::Duration::from_secs(1));
    let summary = summary?;
    if !args.quiet && std::io::stderr().is_terminal() {
        eprintln!();
    }
    let text = if args.json {
        serde_json::to_string(&summary)?
    } else {
        summary.to_string()
    };
    // A closed stdout (`aero run --json | head`) is no reason to lose the summary.
    if writeln!(std::io::stdout().lock(), "{text}").is_err() {
        eprintln!("aero run: stdout is closed; the summary:\n{text}");
    }
    // After the summary: what was asked for was not all written.
    if let Some(e) = &summary.record_error {
        anyhow::bail!("the record file lacks rows: {e}");
    }
    if summary.tlog_write_errors > 0 {
        anyhow::bail!(
            "the tlog lacks {} records: {} writes failed",
            summary.tlog_dropped,
            summary.tlog_write_errors
        );
    }
    Ok(RunExit::of(&summary))
}

/// stderr for log lines. On a terminal each line first clears the current one, so
/// that a log line replaces `aero run`'s live status line instead of running on from
/// it (the status line is redrawn at its next tick).
pub struct LogWriter {
    clear: bool,
    err: std::io::Stderr,
}

impl LogWriter {
    pub fn stderr() -> LogWriter {
        let err = std::io::stderr();
        LogWriter {
            clear: err.is_terminal(),
            err,
        }
    }
}

impl Write for LogWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if std::mem::take(&mut self.clear) {
            self.err.write_all(b"\r\x1b[2K")?;
        }
        self.err.write(buf)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.err.flush()
    }
}
