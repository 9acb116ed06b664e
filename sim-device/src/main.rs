//! `aero-sim-device`: the simulated rig as a process, on a serial port, a new pty, UDP
//! or CAN. Only parsing and wiring; the device is `aero_sim_device::device`.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use aero_bridge::realtime::{self, RealtimeArgs};
use aero_bridge::rig::link::{DEFAULT_BAUD, Link, LinkUri};
use aero_sim_device::effects::{DEFAULT_COULOMB_NM, DEFAULT_MOTOR_TAU_S};
use aero_sim_device::{RigConfig, serve, spi_panel};
use anyhow::{Context, Result, bail};
use clap::Parser;

/// A simulated AERO-style pitch/yaw rig that speaks the rig protocol.
///
/// The first line on stdout is where the host connects: the pty's path with --pty, the
/// `udp:HOST:PORT` actually bound for UDP, the link as given otherwise. On SIGINT or
/// SIGTERM it prints a one-line summary and exits 0.
#[derive(Parser, Debug)]
#[command(name = "aero-sim-device", version)]
struct Cli {
    /// Where to serve: serial:PATH[?baud=N], udp:BIND_HOST:PORT (port 0 picks one), can:IFACE.
    #[arg(long, value_name = "URI", conflicts_with_all = ["pty", "spi_sim"])]
    link: Option<String>,
    /// Serve a Quanser Aero SPI panel (not the rig protocol) on a SOCK_SEQPACKET socket
    /// at PATH, for `aero run --link spi-sim:PATH`. No command watchdog unless
    /// --watchdog-ms is given; on exit prints a JSON line with the last motor words.
    #[arg(long, value_name = "PATH", conflicts_with = "pty")]
    spi_sim: Option<PathBuf>,
    /// The SPI panel's facts as a `[link.quanser]`-style TOML table (module IDs,
    /// resolutions, wiring); first-Aero defaults.
    #[arg(long, value_name = "FILE.toml", requires = "spi_sim")]
    spi_config: Option<PathBuf>,
    /// With --spi-sim: from this rig time (s) on, MISO floats (every byte 0xFF).
    #[arg(long, value_name = "S", requires = "spi_sim")]
    spi_float_at: Option<f64>,
    /// With --spi-sim: --delay-ms applies from this rig time (s) on, not from the start.
    #[arg(long, value_name = "S", requires = "spi_sim")]
    spi_slow_at: Option<f64>,
    /// With --spi-sim: run the panel's thread at this SCHED_FIFO priority (1–99), so
    /// a loaded machine does not make it answer late; 0 = normal scheduling.
    #[arg(long, value_name = "PRIO", default_value_t = 0, requires = "spi_sim")]
    spi_realtime: u8,
    /// Serve a board behind Quanser's HIL library (for the stand-in `libaero_hil_standin.so`
    /// as AERO_HIL_LIBRARY, with AERO_HIL_BOARD=PATH) on a Unix stream socket at PATH.
    /// Prints each output change and the watchdog's expiry as JSON lines, and a summary
    /// line on exit.
    #[arg(long, value_name = "PATH", conflicts_with_all = ["pty", "spi_sim", "link"])]
    hil_board: Option<PathBuf>,
    /// With --hil-board: a card type the board accepts (repeatable) [default
    /// quanser_aero2_usb and quanser_aero_usb].
    #[arg(long, value_name = "TYPE", requires = "hil_board")]
    hil_card_type: Vec<String>,
    /// With --hil-board: motor 1 drives pitch (a board wired the other way round).
    #[arg(long, requires = "hil_board")]
    hil_swap_motors: bool,
    /// Create a pseudo-terminal, print its path, serve on it (the default without --link).
    #[arg(long)]
    pty: bool,
    /// The `[rig]` table of this TOML file (`[rig.truth]`, `[rig.effects]`,
    /// `[rig.faults]`, `[rig.device]`; other tables are the host's and are ignored).
    /// Flags override the file.
    #[arg(long, value_name = "FILE.toml")]
    config: Option<PathBuf>,
    /// Advance one period per command instead of running on a clock.
    #[arg(long)]
    lockstep: bool,
    /// Print the exit summary as one JSON object (the last line on stdout).
    #[arg(long)]
    json: bool,
    /// Sample rate (Hz) [default 1000].
    #[arg(long, value_name = "HZ")]
    rate: Option<f64>,
    /// Command watchdog (ms) [default 50].
    #[arg(long, value_name = "MS")]
    watchdog_ms: Option<u64>,
    /// Seed of the sensor noise and the fault injection [default 0].
    #[arg(long, value_name = "N")]
    seed: Option<u64>,
    /// Device id reported in DeviceInfo.
    #[arg(long, value_name = "N")]
    device_id: Option<u32>,

    /// Pitch actuator gain (N m/V).
    #[arg(long, value_name = "X")]
    k_pp: Option<f64>,
    /// Yaw actuator gain (N m/V).
    #[arg(long, value_name = "X")]
    k_yy: Option<f64>,
    /// Yaw torque from pitch voltage (N m/V).
    #[arg(long, value_name = "X")]
    k_yp: Option<f64>,
    /// Pitch torque from yaw voltage (N m/V).
    #[arg(long, value_name = "X")]
    k_py: Option<f64>,
    /// Pitch inertia (kg m²).
    #[arg(long, value_name = "X")]
    i_p: Option<f64>,
    /// Yaw inertia (kg m²).
    #[arg(long, value_name = "X")]
    i_y: Option<f64>,
    /// Pitch viscous friction (N m s/rad).
    #[arg(long, value_name = "X")]
    d_vp: Option<f64>,
    /// Yaw viscous friction (N m s/rad).
    #[arg(long, value_name = "X")]
    d_vy: Option<f64>,
    /// Body mass (kg).
    #[arg(long, value_name = "X")]
    mass: Option<f64>,
    /// Pivot to centre of mass (m).
    #[arg(long, value_name = "X")]
    l_cm: Option<f64>,

    /// First-order motor lag; optional time constant in s (default J·Rm/(kt·km) ≈ 19 ms).
    #[arg(long, value_name = "TAU_S", num_args = 0..=1, default_missing_value = "nan")]
    motor_lag: Option<f64>,
    /// Coulomb friction on both axes; optional torque in N m (default 0.0015).
    #[arg(long, value_name = "NM", num_args = 0..=1, default_missing_value = "nan")]
    friction: Option<f64>,
    /// Mechanical pitch stops at ±60°.
    #[arg(long)]
    stops: bool,
    /// Fraction of the impact speed the beam bounces back from a stop with (0–1).
    #[arg(long, value_name = "E")]
    restitution: Option<f64>,
    /// Report angles at the encoders' resolution instead of finely.
    #[arg(long)]
    quantize: bool,
    /// Pitch encoder counts per revolution (with --quantize) [default 2880].
    #[arg(long, value_name = "N")]
    pitch_cpr: Option<u32>,
    /// Yaw encoder counts per revolution (with --quantize) [default 4096].
    #[arg(long, value_name = "N")]
    yaw_cpr: Option<u32>,
    /// A body gyro with bias and noise.
    #[arg(long)]
    gyro: bool,
    /// Gyro noise standard deviation (rad/s).
    #[arg(long, value_name = "STD")]
    gyro_noise: Option<f64>,
    /// Gaussian noise on both angles, standard deviation (rad).
    #[arg(long, value_name = "STD")]
    angle_noise: Option<f64>,

    /// Fraction of received frames to drop.
    #[arg(long, value_name = "F")]
    drop_rx: Option<f64>,
    /// Fraction of frames to send that are dropped.
    #[arg(long, value_name = "F")]
    drop_tx: Option<f64>,
    /// Fraction of frames corrupted (one bit flipped), each way.
    #[arg(long, value_name = "F")]
    corrupt: Option<f64>,
    /// Extra delay of every frame sent (ms).
    #[arg(long, value_name = "MS")]
    delay_ms: Option<f64>,
    /// Stop sending at this device time (s).
    #[arg(long, value_name = "S")]
    stall_at: Option<f64>,
    /// Length of the stall (s) [default 1].
    #[arg(long, value_name = "S")]
    stall_for: Option<f64>,
    /// Reboot at this device time (s): sequence numbers, clock, session and encoder zero reset.
    #[arg(long, value_name = "S")]
    reboot_at: Option<f64>,

    #[command(flatten)]
    realtime: RealtimeArgs,
}

/// The flag that sets a `[rig]` key, for error messages.
fn flag_of(key: &str) -> Option<&'static str> {
    Some(match key {
        "device.rate_hz" => "rate",
        "device.watchdog_ms" => "watchdog-ms",
        "truth.k_pp" => "k-pp",
        "truth.k_yy" => "k-yy",
        "truth.k_yp" => "k-yp",
        "truth.k_py" => "k-py",
        "truth.i_p" => "i-p",
        "truth.i_y" => "i-y",
        "truth.d_vp" => "d-vp",
        "truth.d_vy" => "d-vy",
        "truth.m" => "mass",
        "truth.l_cm" => "l-cm",
        "effects.motor_lag_s" => "motor-lag",
        "effects.friction_nm" => "friction",
        "effects.restitution" => "restitution",
        "effects.pitch_cpr" => "pitch-cpr",
        "effects.yaw_cpr" => "yaw-cpr",
        "effects.gyro_noise_std" => "gyro-noise",
        "effects.angle_noise_std" => "angle-noise",
        "faults.drop_rx" => "drop-rx",
        "faults.drop_tx" => "drop-tx",
        "faults.corrupt" => "corrupt",
        "faults.delay_ms" => "delay-ms",
        "faults.stall_at_s" => "stall-at",
        "faults.stall_for_s" => "stall-for",
        "faults.reboot_at_s" => "reboot-at",
        _ => return None,
    })
}

/// `*field = v` when the flag was given.
fn set<T>(field: &mut T, flag: Option<T>) {
    if let Some(v) = flag {
        *field = v;
    }
}

impl Cli {
    /// The file's `[rig]`, then the flags that were given; one validation at the end.
    fn config(&self) -> Result<RigConfig> {
        let mut cfg = match &self.config {
            Some(path) => {
                let text = aero_bridge::small_file::read_text(
                    path,
                    aero_bridge::small_file::CONFIG_MAX_BYTES,
                )
                .with_context(|| format!("cannot read config file {}", path.display()))?;
                RigConfig::from_document(&text)
                    .with_context(|| format!("bad config file {}", path.display()))?
            }
            None => RigConfig::default(),
        };
        let t = &mut cfg.truth;
        set(&mut t.k_pp, self.k_pp);
        set(&mut t.k_yy, self.k_yy);
        set(&mut t.k_yp, self.k_yp);
        set(&mut t.k_py, self.k_py);
        set(&mut t.i_p, self.i_p);
        set(&mut t.i_y, self.i_y);
        set(&mut t.d_vp, self.d_vp);
        set(&mut t.d_vy, self.d_vy);
        set(&mut t.m, self.mass);
        set(&mut t.l_cm, self.l_cm);
        // A bare `--motor-lag` / `--friction` arrives as NaN: "on, with the default".
        let or_default = |v: f64, d: f64| if v.is_nan() { d } else { v };
        let e = &mut cfg.effects;
        set(
            &mut e.motor_lag_s,
            self.motor_lag.map(|v| or_default(v, DEFAULT_MOTOR_TAU_S)),
        );
        set(
            &mut e.friction_nm,
            self.friction.map(|v| or_default(v, DEFAULT_COULOMB_NM)),
        );
        e.pitch_stops |= self.stops;
        set(&mut e.restitution, self.restitution);
        e.quantize |= self.quantize;
        if self.pitch_cpr.is_some() {
            e.pitch_cpr = self.pitch_cpr;
        }
        if self.yaw_cpr.is_some() {
            e.yaw_cpr = self.yaw_cpr;
        }
        e.gyro |= self.gyro;
        set(&mut e.gyro_noise_std, self.gyro_noise);
        set(&mut e.angle_noise_std, self.angle_noise);
        let f = &mut cfg.faults;
        set(&mut f.drop_rx, self.drop_rx);
        set(&mut f.drop_tx, self.drop_tx);
        set(&mut f.corrupt, self.corrupt);
        set(&mut f.delay_ms, self.delay_ms);
        if self.stall_at.is_some() {
            f.stall_at_s = self.stall_at;
        }
        set(&mut f.stall_for_s, self.stall_for);
        if self.reboot_at.is_some() {
            f.reboot_at_s = self.reboot_at;
        }
        let d = &mut cfg.device;
        d.lockstep |= self.lockstep;
        set(&mut d.rate_hz, self.rate);
        set(&mut d.watchdog_ms, self.watchdog_ms);
        set(&mut d.seed, self.seed);
        set(&mut d.device_id, self.device_id);
        cfg.validate().map_err(|e| match flag_of(&e.key) {
            Some(flag) => anyhow::anyhow!("{e} (--{flag})"),
            None => e.into(),
        })?;
        Ok(cfg)
    }
}

/// Opens the device's end; returns it and what the host should connect to.
async fn open(cli: &Cli) -> Result<(Link, String)> {
    let Some(link) = &cli.link else {
        return Ok(Link::pty()?);
    };
    let uri: LinkUri = link
        .parse()
        .with_context(|| format!("bad --link `{link}`"))?;
    Ok(match uri {
        LinkUri::Serial { path, baud } => {
            let wire = Link::open_serial(&path, baud)?;
            let shown = if baud == DEFAULT_BAUD {
                format!("serial:{path}")
            } else {
                format!("serial:{path}?baud={baud}")
            };
            (wire, shown)
        }
        LinkUri::Udp { .. } => {
            let wire = Link::serve(&uri).await?;
            let bound = wire
                .local_addr()
                .map_or_else(|| uri.to_string(), |a| format!("udp:{a}"));
            (wire, bound)
        }
        LinkUri::Can { .. } => {
            let shown = uri.to_string();
            (Link::serve(&uri).await?, shown)
        }
        LinkUri::Sim => bail!(
            "--link sim is the rig inside `aero run`'s own process; this binary serves \
             serial:, udp: or can: (or --pty)"
        ),
        LinkUri::Spi { .. } | LinkUri::SpiSim { .. } => bail!(
            "--link {uri}: an SPI panel is served with --spi-sim PATH (and the host \
             connects with spi-sim:PATH)"
        ),
        LinkUri::Hil { .. } => bail!(
            "--link {uri}: a HIL board is served with --hil-board PATH (and the host loads \
             the stand-in library with AERO_HIL_BOARD=PATH)"
        ),
    })
}

async fn shutdown_signal() {
    use tokio::signal::unix::{SignalKind, signal};
    match signal(SignalKind::terminate()) {
        Ok(mut term) => {
            tokio::select! {
                _ = term.recv() => {}
                _ = tokio::signal::ctrl_c() => {}
            }
        }
        Err(e) => {
            tracing::warn!("cannot watch SIGTERM ({e}); only SIGINT stops the device");
            let _ = tokio::signal::ctrl_c().await;
        }
    }
}

/// `--spi-sim PATH`: the panel on its own thread until SIGINT/SIGTERM.
async fn run_spi(cli: &Cli, path: &std::path::Path) -> Result<()> {
    use std::time::Duration;
    let cfg = cli.config()?;
    let quanser = match &cli.spi_config {
        Some(file) => {
            let text =
                aero_bridge::small_file::read_text(file, aero_bridge::small_file::CONFIG_MAX_BYTES)
                    .with_context(|| format!("cannot read {}", file.display()))?;
            let q: aero_bridge::rig::quanser::QuanserConfig =
                toml::from_str(&text).with_context(|| format!("bad {}", file.display()))?;
            q.validate()
                .with_context(|| format!("bad {}", file.display()))?;
            q
        }
        None => Default::default(),
    };
    let f = &cfg.faults;
    let panel = spi_panel::PanelConfig {
        quanser,
        truth: cfg.truth,
        effects: cfg.effects,
        lockstep: cfg.device.lockstep,
        rate_hz: cfg.device.rate_hz,
        // Like the real panel: no watchdog unless asked for on the command line.
        watchdog: cli.watchdog_ms.map(Duration::from_millis),
        seed: cfg.device.seed,
        stall_at: f.stall_at_s,
        stall_for: Duration::from_secs_f64(f.stall_for_s),
        reply_delay: Duration::from_secs_f64(f.delay_ms / 1e3),
        slow_at: cli.spi_slow_at,
        float_at: cli.spi_float_at,
    };
    if path.exists() {
        bail!(
            "--spi-sim {}: the path exists (remove it first)",
            path.display()
        );
    }
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (p, s) = (path.to_owned(), stop.clone());
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let prio = cli.spi_realtime;
    let thread = std::thread::spawn(move || {
        if prio > 0 {
            let rt = aero_bridge::realtime::RealtimeConfig {
                enabled: true,
                priority: i32::from(prio),
                ..Default::default()
            };
            match aero_bridge::realtime::apply(&rt) {
                Ok(report) => report.log(),
                Err(e) => tracing::warn!("SPI panel thread: {e}"),
            }
        }
        spi_panel::serve(&p, panel, s, move || {
            let _ = ready_tx.send(());
        })
    });
    if ready_rx.recv().is_ok() {
        let mut out = std::io::stdout().lock();
        writeln!(out, "spi-sim:{}", path.display())?;
        out.flush()?;
        drop(out);
        shutdown_signal().await;
    }
    stop.store(true, std::sync::atomic::Ordering::Release);
    let summary = thread
        .join()
        .map_err(|_| anyhow::anyhow!("the SPI panel thread panicked"))?
        .with_context(|| format!("--spi-sim {}", path.display()))?;
    let _ = std::fs::remove_file(path);
    println!(
        "aero-sim-device: spi panel {}",
        serde_json::to_string(&summary)?
    );
    Ok(())
}

/// `--hil-board PATH`: the board on its own threads until SIGINT/SIGTERM.
async fn run_hil(cli: &Cli, path: &std::path::Path) -> Result<()> {
    use aero_sim_device::hil_board;
    let cfg = cli.config()?;
    if path.exists() {
        bail!(
            "--hil-board {}: the path exists (remove it first)",
            path.display()
        );
    }
    let card_types = if cli.hil_card_type.is_empty() {
        vec!["quanser_aero2_usb".into(), "quanser_aero_usb".into()]
    } else {
        cli.hil_card_type.clone()
    };
    let board = hil_board::BoardConfig {
        truth: cfg.truth,
        effects: cfg.effects,
        counts_per_rev: cfg.effects.counts_per_rev([2880, 4096]),
        card_types,
        swap_motors: cli.hil_swap_motors,
        lockstep: cfg.device.lockstep,
        seed: cfg.device.seed,
    };
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (p, s) = (path.to_owned(), stop.clone());
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let thread = std::thread::spawn(move || {
        hil_board::serve(&p, board, s, move || {
            let _ = ready_tx.send(());
        })
    });
    if ready_rx.recv().is_ok() {
        let mut out = std::io::stdout().lock();
        writeln!(out, "hil-board:{}", path.display())?;
        out.flush()?;
        drop(out);
        shutdown_signal().await;
    }
    stop.store(true, std::sync::atomic::Ordering::Release);
    let summary = thread
        .join()
        .map_err(|_| anyhow::anyhow!("the HIL board thread panicked"))?
        .with_context(|| format!("--hil-board {}", path.display()))?;
    let _ = std::fs::remove_file(path);
    println!(
        "{}",
        serde_json::json!({"hil": "summary", "summary": summary})
    );
    Ok(())
}

async fn run(cli: Cli) -> Result<()> {
    if let Some(path) = cli.spi_sim.clone() {
        return run_spi(&cli, &path).await;
    }
    if let Some(path) = cli.hil_board.clone() {
        return run_hil(&cli, &path).await;
    }
    let cfg = cli.config()?;
    let (wire, connect_to) = open(&cli).await?;
    {
        let mut out = std::io::stdout().lock();
        writeln!(out, "{connect_to}")?;
        out.flush()?;
    }
    let summary = serve(cfg, wire, shutdown_signal()).await?;
    if cli.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        println!("aero-sim-device: {summary}");
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // Colours only for a person at a terminal: a log file gets plain text.
    tracing_subscriber::fmt()
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    // One thread runs the device (its clock, the link, the physics), so that
    // --realtime makes exactly that thread SCHED_FIFO.
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("aero-sim-device: cannot start the runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    match realtime::apply(&cli.realtime.config()) {
        Ok(r) => r.log(),
        Err(e) => {
            eprintln!("aero-sim-device: error: {e}");
            return ExitCode::FAILURE;
        }
    }
    match runtime.block_on(run(cli)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("aero-sim-device: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
