//! `aero rig check` and `aero rig stop`: bring-up and shutdown helpers for a real rig,
//! without the controller.
//!
//! On SPI they speak the panel's transaction directly (no port thread, no session):
//! `check` resets the encoders, prints module IDs, angles, tachometers, currents and
//! status live, and with `--pulse` drives each motor in turn to show which axis it
//! moves and which way; `stop` is one amplifiers-off transaction. On our protocol
//! `check` prints the device info, angles, status and gyro, and `stop` sends 0 V with
//! the motors disabled.

use std::io::{BufRead, IsTerminal, Write};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use aero_bridge::rig::link::spi::{self, Frame, SpiBus};
use aero_bridge::rig::link::{Link, LinkUri};
use aero_bridge::rig::proto::{Hello, Message, VoltageCommand};
use aero_bridge::rig::quanser::{Leds, Miso, Mosi, QuanserConfig, motor_word};
use anyhow::{Context, bail};
use clap::{Args, Subcommand};

use aero_controller::daemon::config::DaemonConfig;

#[derive(Args, Debug)]
pub struct RigArgs {
    #[command(subcommand)]
    pub command: RigCommand,
}

#[derive(Subcommand, Debug)]
pub enum RigCommand {
    /// Print what the link carries, live: on SPI module IDs, angles, tachometers,
    /// currents, status; on our protocol device info, angles, status, gyro.
    Check(CheckArgs),
    /// Switch the amplifiers off: one amplifiers-off transaction on SPI, a disabled
    /// 0 V command on our protocol. For `ExecStopPost=` after `aero run`.
    Stop(StopArgs),
}

#[derive(Args, Debug)]
pub struct CheckArgs {
    /// The rig, as for `aero run --link`.
    #[arg(long)]
    pub link: String,
    /// A config file whose `[link.quanser]` describes the panel (default: first Aero).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// How long to print (s).
    #[arg(long, default_value_t = 3.0)]
    pub duration: f64,
    /// Then drive each motor in turn and report which angle moved which way (SPI).
    #[arg(long)]
    pub pulse: bool,
    /// Pulse voltage (V).
    #[arg(
        long,
        default_value_t = 2.0,
        requires = "pulse",
        allow_negative_numbers = true
    )]
    pub volts: f64,
    /// Pulse length (s).
    #[arg(long, default_value_t = 0.3, requires = "pulse")]
    pub seconds: f64,
    /// Do not ask before driving the motors.
    #[arg(long, requires = "pulse")]
    pub yes: bool,
}

#[derive(Args, Debug)]
pub struct StopArgs {
    /// The rig, as for `aero run --link`.
    #[arg(long)]
    pub link: String,
    /// A config file whose `[link.quanser]` describes the panel (default: first Aero).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

pub fn rig(args: RigArgs) -> anyhow::Result<()> {
    match args.command {
        RigCommand::Check(a) => check(a),
        RigCommand::Stop(a) => stop(a),
    }
}

fn quanser_config(path: Option<&PathBuf>) -> anyhow::Result<QuanserConfig> {
    let Some(p) = path else {
        return Ok(QuanserConfig::default());
    };
    let text =
        std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
    let cfg = DaemonConfig::default()
        .overlay_toml(&text)
        .with_context(|| format!("in config file {}", p.display()))?;
    Ok(cfg.link.quanser)
}

fn parse_link(link: &str) -> anyhow::Result<LinkUri> {
    link.parse::<LinkUri>()
        .with_context(|| format!("--link {link:?}"))
}

/// The panel's bus with a guard: whatever ends the command, its last transaction
/// switches both amplifiers off.
struct Panel {
    bus: Box<dyn SpiBus>,
    cfg: QuanserConfig,
}

const TIMEOUT: Duration = Duration::from_millis(100);

impl Panel {
    fn open(uri: &LinkUri, cfg: QuanserConfig) -> anyhow::Result<Panel> {
        let port_cfg = spi::port::PortConfig {
            quanser: cfg,
            ..Default::default()
        };
        let bus = spi::open_bus(uri, &port_cfg)?.context("not an SPI link")?;
        Ok(Panel { bus, cfg })
    }

    fn exchange(&mut self, mosi: &Mosi) -> anyhow::Result<Miso> {
        let mut miso: Frame = [0; spi::TRANSACTION_LEN];
        self.bus
            .transfer(&mosi.encode(), &mut miso, TIMEOUT)
            .context("SPI transaction")?;
        Ok(Miso::decode(&miso))
    }

    fn degrees(&self, m: &Miso) -> [f64; 2] {
        let q = &self.cfg;
        [
            f64::from(m.pitch) * f64::from(q.pitch_sign) * 360.0 / f64::from(q.pitch_cpr),
            f64::from(m.yaw) * f64::from(q.yaw_sign) * 360.0 / f64::from(q.yaw_cpr),
        ]
    }
}

impl Drop for Panel {
    fn drop(&mut self) {
        let _ = self.exchange(&Mosi::off(Leds::BLUE));
    }
}

/// Ctrl-C sets the flag instead of killing the process, so the guard's last
/// transaction still goes out.
fn interrupted() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    let f = flag.clone();
    std::thread::spawn(move || {
        if let Ok(rt) = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
        {
            rt.block_on(async {
                let _ = tokio::signal::ctrl_c().await;
            });
            f.store(true, Ordering::Release);
        }
    });
    flag
}

fn check(a: CheckArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.duration.is_finite() && (0.0..=3600.0).contains(&a.duration),
        "--duration {} must be between 0 and 3600 s",
        a.duration
    );
    let uri = parse_link(&a.link)?;
    match uri {
        LinkUri::Spi { .. } | LinkUri::SpiSim { .. } => {
            check_spi(&uri, quanser_config(a.config.as_ref())?, &a)
        }
        LinkUri::Sim => bail!("`sim` is the rig inside `aero run`; there is nothing to check"),
        _ => {
            if a.pulse {
                bail!(
                    "--pulse drives an SPI panel's motors directly; on our protocol use `aero run`"
                );
            }
            check_protocol(&uri, a.duration)
        }
    }
}

fn check_spi(uri: &LinkUri, cfg: QuanserConfig, a: &CheckArgs) -> anyhow::Result<()> {
    let stop = interrupted();
    let mut panel = Panel::open(uri, cfg)?;
    // Reset: the encoders read 0 where the rig rests now.
    panel.exchange(&Mosi::reset())?;
    let first = panel.exchange(&Mosi::off(Leds::BLUE))?;
    match first.check_ids(cfg.base_id, cfg.core_id) {
        Ok(()) => println!(
            "module IDs {} (Base Node) and {} (Core Node): a Quanser Aero as configured",
            first.base_id, first.core_id
        ),
        Err(e) => bail!(
            "expected module IDs {} (Base Node) and {} (Core Node), read {} and {}: {e}",
            cfg.base_id,
            cfg.core_id,
            first.base_id,
            first.core_id
        ),
    }
    let start = Instant::now();
    let mut last_print = None::<Instant>;
    while start.elapsed().as_secs_f64() < a.duration && !stop.load(Ordering::Acquire) {
        let m = panel.exchange(&Mosi::off(Leds::BLUE))?;
        if last_print.is_none_or(|t| t.elapsed() >= Duration::from_millis(200)) {
            last_print = Some(Instant::now());
            let [p, y] = panel.degrees(&m);
            println!(
                "ids {}/{}  pitch {p:+8.2}°  yaw {y:+8.2}°  tach {}/{}  current {}/{}  status 0x{:02x}",
                m.base_id,
                m.core_id,
                m.tach_pitch,
                m.tach_yaw,
                m.currents[0],
                m.currents[1],
                m.status
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    if a.pulse {
        pulse(&mut panel, a, &stop)?;
    }
    Ok(())
}

fn confirm(question: &str) -> anyhow::Result<bool> {
    if !std::io::stdin().is_terminal() {
        bail!("{question}: no terminal to ask on; pass --yes to drive the motors");
    }
    print!("{question} [y/N] ");
    std::io::stdout().flush()?;
    let mut line = String::new();
    std::io::stdin().lock().read_line(&mut line)?;
    Ok(matches!(line.trim(), "y" | "Y" | "yes"))
}

fn pulse(panel: &mut Panel, a: &CheckArgs, stop: &AtomicBool) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.volts.is_finite() && a.volts.abs() <= 24.0,
        "--volts {} must be within ±24 V",
        a.volts
    );
    anyhow::ensure!(
        a.seconds.is_finite() && (0.01..=5.0).contains(&a.seconds),
        "--seconds {} must be between 0.01 and 5 s",
        a.seconds
    );
    if !a.yes
        && !confirm(&format!(
            "drive each motor at {:+} V for {} s in turn (keep clear of the rotors)?",
            a.volts, a.seconds
        ))?
    {
        println!("not driving the motors");
        return Ok(());
    }
    let vpc = panel.cfg.volts_per_count;
    for motor in 0..2 {
        let m = panel.exchange(&Mosi::off(Leds::BLUE))?;
        let before = panel.degrees(&m);
        let mut words = [0u16; 2];
        words[motor] = motor_word(a.volts, vpc);
        let start = Instant::now();
        while start.elapsed().as_secs_f64() < a.seconds && !stop.load(Ordering::Acquire) {
            panel.exchange(&Mosi::normal(Leds::GREEN, words))?;
            std::thread::sleep(Duration::from_millis(5));
        }
        panel.exchange(&Mosi::off(Leds::BLUE))?;
        // Let the beam coast so the motion is seen, amplifiers off.
        std::thread::sleep(Duration::from_millis(200));
        let m = panel.exchange(&Mosi::off(Leds::BLUE))?;
        let after = panel.degrees(&m);
        let moved = [after[0] - before[0], after[1] - before[1]];
        let axis = if moved[0].abs() >= moved[1].abs() {
            0
        } else {
            1
        };
        println!(
            "motor {motor} at {:+} V: pitch {:+.2}°, yaw {:+.2}° → drives {} ({} the sign the controller expects)",
            a.volts,
            moved[0],
            moved[1],
            ["pitch", "yaw"][axis],
            if moved[axis] * a.volts > 0.0 {
                "with"
            } else {
                "against"
            }
        );
        if stop.load(Ordering::Acquire) {
            break;
        }
    }
    println!(
        "amplifiers off. The controller expects motor {} on pitch (link.quanser.pitch_motor) and \
         positive volts to move each axis positive (else flip link.quanser.pitch_sign / yaw_sign).",
        panel.cfg.pitch_motor
    );
    Ok(())
}

fn check_protocol(uri: &LinkUri, duration: f64) -> anyhow::Result<()> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async {
        let mut link = Link::connect(uri).await?;
        link.send(&Message::Hello(Hello::default())).await?;
        let deadline = tokio::time::Instant::now() + Duration::from_secs_f64(duration.max(0.5));
        let mut info = None;
        let mut last_print = None::<Instant>;
        loop {
            let msg = tokio::select! {
                m = link.recv() => m?,
                _ = tokio::time::sleep_until(deadline) => break,
                _ = tokio::signal::ctrl_c() => break,
            };
            match msg {
                Message::Info(i) => {
                    println!(
                        "device {} protocol v{}: {}/{} counts/rev, {} Hz, gyro {}",
                        i.device_id,
                        i.version,
                        i.pitch_counts_per_rev,
                        i.yaw_counts_per_rev,
                        i.sample_rate_hz,
                        if i.has_gyro { "yes" } else { "no" }
                    );
                    info = Some(i);
                }
                Message::Sample(s) => {
                    let Some(i) = info else { continue };
                    // Keep the device's watchdog quiet: motors disabled, 0 V.
                    let _ = link
                        .send(&Message::Command(VoltageCommand::from_volts(
                            s.seq, s.seq, 0.0, 0.0, false,
                        )))
                        .await;
                    if last_print.is_none_or(|t| t.elapsed() >= Duration::from_millis(200)) {
                        last_print = Some(Instant::now());
                        let gyro = s.gyro.map_or("none".to_string(), |g| {
                            let [x, y, z] = g.rad_per_s();
                            format!("{x:+.3} {y:+.3} {z:+.3} rad/s")
                        });
                        println!(
                            "pitch {:+8.2}°  yaw {:+8.2}°  status 0x{:02x}  gyro {gyro}",
                            i.pitch_rad(s.pitch_counts).to_degrees(),
                            i.yaw_rad(s.yaw_counts).to_degrees(),
                            s.status.bits()
                        );
                    }
                }
                Message::Fault(f) => {
                    println!("fault: code 0x{:04x}, detail {}", f.code.0, f.detail)
                }
                _ => {}
            }
        }
        if info.is_none() {
            bail!("no answer from the rig on {uri}");
        }
        Ok(())
    })
}

fn stop(a: StopArgs) -> anyhow::Result<()> {
    let uri = parse_link(&a.link)?;
    match uri {
        LinkUri::Spi { .. } | LinkUri::SpiSim { .. } => {
            let mut panel = Panel::open(&uri, quanser_config(a.config.as_ref())?)?;
            let m = panel.exchange(&Mosi::off(Leds::BLUE))?;
            // The guard sends a second one; the first's answer says who heard it.
            println!(
                "amplifiers off (module IDs read {} and {})",
                m.base_id, m.core_id
            );
            Ok(())
        }
        LinkUri::Sim => bail!("`sim` is the rig inside `aero run`; there is nothing to stop"),
        _ => {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()?;
            rt.block_on(async {
                let mut link = Link::connect(&uri).await?;
                link.send(&Message::Command(VoltageCommand::from_volts(
                    0, 0, 0.0, 0.0, false,
                )))
                .await?;
                println!("sent 0 V with the motors disabled");
                anyhow::Ok(())
            })
        }
    }
}
