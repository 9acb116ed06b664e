//! `aero rig check` and `aero rig stop`: bring-up and shutdown helpers for a real rig,
//! without the controller.
//!
//! On SPI they drive the panel with the port's own session ([`PanelDriver`], in this
//! thread: no port thread): `check` resets the encoders, checks the module IDs and
//! prints angles (unwrapped from 24 bits, signed, as `aero run` sees them), tachometers,
//! currents and status live; `stop` is one amplifiers-off transaction. On our protocol `check`
//! prints the device info, angles, status and gyro, and `stop` sends 0 V with the
//! motors disabled. On every link `check --pulse` drives pitch, then yaw, through the
//! same axis→motor mapping as `aero run`, and [`crate::pulse`] judges from the angles
//! whether each moved, which way, and whether the mapping or a sign is wrong.

use std::io::{BufRead, IsTerminal, Write};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use aero_bridge::rig::link::clock::{Clock, Monotonic};
use aero_bridge::rig::link::spi::session::{Event, HeldCommand};
use aero_bridge::rig::link::spi::{self, config::PortConfig, driver::PanelDriver};
use aero_bridge::rig::link::{Link, LinkOptions, LinkUri, PortReport};
use aero_bridge::rig::proto::{
    DeviceInfo, FaultCode, Hello, Message, SensorSample, VoltageCommand,
};
use aero_bridge::rig::quanser::{CurrentEncoding, ModuleStatus, QuanserConfig, current};
use anyhow::{Context, bail};
use clap::{Args, Subcommand};

use aero_controller::daemon::config::DaemonConfig;

use crate::pulse::{self, Mapping, PulseResult, Verdict};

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
    /// 0 V command on our protocol, on a HIL card its watchdog cleared and 0 V,
    /// amplifiers off and a red LED written. For `ExecStopPost=` after `aero run`.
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
    /// Then drive pitch, then yaw, and judge from the angles whether each moved, which
    /// way, and whether the motor→axis mapping and signs are right (every link).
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

fn daemon_config(path: Option<&PathBuf>) -> anyhow::Result<DaemonConfig> {
    let Some(p) = path else {
        return Ok(DaemonConfig::default());
    };
    let text = aero_bridge::small_file::read_text(p, aero_bridge::small_file::CONFIG_MAX_BYTES)
        .with_context(|| format!("cannot read {}", p.display()))?;
    DaemonConfig::default()
        .overlay_toml(&text)
        .with_context(|| format!("in config file {}", p.display()))
}

fn quanser_config(path: Option<&PathBuf>) -> anyhow::Result<QuanserConfig> {
    Ok(daemon_config(path)?.link.quanser)
}

/// `[link.quanser]` and `link.max_current_a` from `--config`, the limit checked against
/// the panel's sense as `aero run` checks it.
fn panel_config(path: Option<&PathBuf>) -> anyhow::Result<(QuanserConfig, Option<f64>)> {
    let link = daemon_config(path)?.link;
    if let Some(limit) = link.max_current_a {
        current::check_limit_for(limit, link.quanser.current_encoding).map_err(|e| {
            anyhow::anyhow!("{e}").context(format!(
                "in config file {}",
                path.map_or_else(String::new, |p| p.display().to_string())
            ))
        })?;
    }
    Ok((link.quanser, link.max_current_a))
}

fn parse_link(link: &str) -> anyhow::Result<LinkUri> {
    link.parse::<LinkUri>()
        .with_context(|| format!("--link {link:?}"))
}

/// A rig that `check` reads and `--pulse` drives, whatever the link: each step holds
/// `volts` (`[pitch, yaw]`; `None`: amplifiers off, motors disabled) until the next
/// and returns when the angles were read (s, on the rig's clock where it has one)
/// and the angles `[pitch, yaw]` in encoder counts.
trait Bench {
    fn step(&mut self, volts: Option<[f64; 2]>) -> anyhow::Result<pulse::Reading>;
    fn counts_per_rev(&self) -> [u32; 2];
    /// The last reading, for the live print.
    fn line(&self) -> String;
    /// What to change when a pulse's verdict is not [`Verdict::Ok`].
    fn fix(&self, r: &PulseResult) -> String;
    /// What to change when the motors are swapped.
    fn swap_fix(&self) -> String;
    /// What the readings taken with the amplifiers off tell, said after them.
    fn at_rest(&self) -> Option<String> {
        None
    }
}

/// The panel driven by the port's session, one transaction a tick; the driver's guard
/// makes the last transaction switch both amplifiers off, whatever ends the command.
struct Panel {
    driver: PanelDriver<Monotonic>,
    held: HeldCommand,
    last: Option<SensorSample>,
    /// The panel has no clock: readings are timed by the host, at the transaction.
    opened_ns: i64,
    /// The raw current sense of both motors in each answer with the amplifiers off.
    at_rest: Vec<[u16; 2]>,
}

/// An answer's wait (a simulated panel only: spidev always answers at once); generous,
/// for a loaded machine.
const TIMEOUT: Duration = Duration::from_secs(1);
/// Transactions per second (the panel has no clock of its own). Deadlines do not
/// matter to a check that closes no loop: its readings carry the host's time.
const SPI_RATE_HZ: f64 = 200.0;

impl Panel {
    fn open(
        uri: &LinkUri,
        cfg: QuanserConfig,
        max_current_a: Option<f64>,
    ) -> anyhow::Result<Panel> {
        let port_cfg = PortConfig {
            quanser: cfg,
            rate_hz: SPI_RATE_HZ,
            max_missed_deadlines: u32::MAX,
            realtime_priority: 0,
            max_current_a,
        };
        let bus = spi::open_bus(uri, &cfg)?.context("not an SPI link")?;
        let mut clock = Monotonic;
        let opened_ns = clock.now_ns();
        let driver = PanelDriver::new(bus, port_cfg, clock).with_answer_timeout(TIMEOUT);
        Ok(Panel {
            driver,
            held: HeldCommand::default(),
            last: None,
            opened_ns,
            at_rest: Vec::new(),
        })
    }

    /// Ticks until the session has a sample (the pulse's volts, if any, held);
    /// a fault during a pulse ends it unjudged.
    fn next_sample(&mut self, pulse: bool) -> anyhow::Result<SensorSample> {
        let give_up = Instant::now() + TIMEOUT * 2;
        loop {
            anyhow::ensure!(
                Instant::now() < give_up,
                "the panel stopped answering (no sample for {:?})",
                TIMEOUT * 2
            );
            let held = self.held;
            self.driver.tick(|| held).context("SPI transaction")?;
            let mut sample = None;
            while let Some(event) = self.driver.poll_event() {
                match event {
                    Event::Sample(s, _) => sample = Some(s),
                    Event::Fault(f, why) => {
                        let why = why
                            .unwrap_or_else(|| aero_bridge::rig::link::fault_names::describe(&f));
                        if pulse {
                            bail!(
                                "the panel session stopped the pulse ({why}), so it is not \
                                 judged; amplifiers off"
                            );
                        }
                        println!("fault: {why}");
                    }
                    Event::Info(_) | Event::HandshakeRefused(_) => {}
                }
            }
            if let Some(s) = sample {
                return Ok(s);
            }
        }
    }
}

impl Bench for Panel {
    fn step(&mut self, volts: Option<[f64; 2]>) -> anyhow::Result<pulse::Reading> {
        let [p, y] = volts.unwrap_or_default();
        // The daemon's own conversion to the command the port holds.
        let cmd = VoltageCommand::from_volts(0, 0, p, y, volts.is_some());
        self.held = HeldCommand {
            count: self.held.count + 1,
            pitch_mv: cmd.pitch_mv,
            yaw_mv: cmd.yaw_mv,
            enable: cmd.enable,
        };
        let s = self.next_sample(volts.is_some())?;
        self.last = Some(s);
        if volts.is_none() {
            self.at_rest.push(self.driver.last_answer().currents);
        }
        let started = self
            .driver
            .last_times()
            .map_or(self.opened_ns, |t| t.started_ns);
        let t = (started - self.opened_ns) as f64 * 1e-9;
        Ok((t, [f64::from(s.pitch_counts), f64::from(s.yaw_counts)]))
    }

    fn counts_per_rev(&self) -> [u32; 2] {
        let q = &self.driver.session_config().quanser;
        [q.pitch_cpr, q.yaw_cpr]
    }

    fn line(&self) -> String {
        let q = &self.driver.session_config().quanser;
        let m = self.driver.last_answer();
        let (pitch, yaw) = self.last.map_or((0, 0), |s| (s.pitch_counts, s.yaw_counts));
        let deg = |c: i32, cpr: u32| f64::from(c) * 360.0 / f64::from(cpr);
        let amps = m.currents.map(|raw| q.current_encoding.amperes(raw));
        format!(
            "ids {}/{}  pitch {:+8.2}°  yaw {:+8.2}°  tach {}/{}  current motor 0/1 \
             {:+.3}/{:+.3} A (raw {}/{})  status {}",
            m.base_id,
            m.core_id,
            deg(pitch, q.pitch_cpr),
            deg(yaw, q.yaw_cpr),
            m.tach_pitch,
            m.tach_yaw,
            amps[0],
            amps[1],
            m.currents[0],
            m.currents[1],
            ModuleStatus(m.status)
        )
    }

    fn at_rest(&self) -> Option<String> {
        let q = &self.driver.session_config().quanser;
        encoding_at_rest(&self.at_rest, q.current_encoding)
    }

    fn fix(&self, r: &PulseResult) -> String {
        let axis = pulse::AXES[r.driven];
        match r.verdict {
            Verdict::Ok => String::new(),
            Verdict::OtherAxis => format!(
                "{axis} did not move, {} did: motor {} drives {}",
                pulse::AXES[1 - r.driven],
                self.driver.session_config().quanser.motor_of_axis()[r.driven],
                pulse::AXES[1 - r.driven]
            ),
            // `{axis}_sign` flips the motor and the encoder together, so it cannot
            // fix a direct response of the wrong sign.
            Verdict::Reversed => format!(
                "{axis} moves against the voltage: its motor's polarity or its encoder's \
                 direction is reversed (link.quanser.{axis}_sign flips both together, so \
                 it cannot fix this): check the motor leads"
            ),
            Verdict::NoMotion => "nothing moved: check the amplifier supply, the motor \
                                  cables and --volts"
                .to_string(),
        }
    }

    fn swap_fix(&self) -> String {
        format!(
            "set link.quanser.pitch_motor = {}",
            1 - self.driver.session_config().quanser.pitch_motor
        )
    }
}

/// Our protocol: a session (Hello, DeviceInfo), one command answering each sample.
/// Its guard sends 0 V with the motors disabled, whatever ends the command.
struct Device {
    rt: tokio::runtime::Runtime,
    link: Link,
    info: DeviceInfo,
    last: Option<SensorSample>,
    /// Device time (s), unwrapped from the samples' 32-bit µs stamps.
    time_s: f64,
    /// On a `hil:` link, `link.hil.pitch_motor` (the host maps the motors there).
    hil_pitch_motor: Option<u8>,
}

/// How long `check` waits for a device's first answer or next sample.
const PROTOCOL_WAIT: Duration = Duration::from_secs(2);

impl Device {
    fn open(uri: &LinkUri, opts: &LinkOptions) -> anyhow::Result<Device> {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        let hil_pitch_motor = match uri {
            LinkUri::Hil { card_type, .. } => {
                Some(opts.hil_port(uri, card_type)?.settings.axes.pitch_motor)
            }
            LinkUri::Serial { .. }
            | LinkUri::Udp { .. }
            | LinkUri::Can { .. }
            | LinkUri::Spi { .. }
            | LinkUri::SpiSim { .. }
            | LinkUri::Sim => None,
        };
        let (link, info) = rt.block_on(async {
            let mut link = Link::connect(uri, opts).await?;
            link.send(&Message::Hello(Hello::default())).await?;
            let deadline = tokio::time::Instant::now() + PROTOCOL_WAIT;
            loop {
                let msg = tokio::time::timeout_at(deadline, link.recv())
                    .await
                    .map_err(|_| anyhow::anyhow!("no answer from the rig on {uri}"))??;
                if let Message::Info(i) = msg {
                    break anyhow::Ok((link, i));
                }
            }
        })?;
        println!(
            "device {} protocol v{}: {}/{} counts/rev, {} Hz, gyro {}",
            info.device_id,
            info.version,
            info.pitch_counts_per_rev,
            info.yaw_counts_per_rev,
            info.sample_rate_hz,
            if info.has_gyro { "yes" } else { "no" }
        );
        if let PortReport::Hil(r) = link.report() {
            let b = &r.board;
            println!(
                "board {} (serial {}, firmware {}) via {}; watchdog {}{}; voltage limit \
                 ±{} V (aero2.py's; QUARC's Aero 2 models allow ±24 V)",
                b.product,
                b.serial,
                b.firmware,
                b.library,
                if b.watchdog { "armed" } else { "not supported" },
                if b.watchdog && !b.led_expiry {
                    " (without the LED)"
                } else {
                    ""
                },
                aero_bridge::rig::link::hil::session::MAX_VOLTS,
            );
            if b.cleared_at_open {
                println!(
                    "the board's watchdog had expired — the last run did not stop cleanly; cleared"
                );
            }
        }
        Ok(Device {
            rt,
            link,
            info,
            last: None,
            time_s: 0.0,
            hil_pitch_motor,
        })
    }

    fn send(&mut self, cmd: VoltageCommand) -> anyhow::Result<()> {
        let link = &mut self.link;
        self.rt.block_on(link.send(&Message::Command(cmd)))?;
        Ok(())
    }
}

impl Bench for Device {
    fn step(&mut self, volts: Option<[f64; 2]>) -> anyhow::Result<pulse::Reading> {
        let link = &mut self.link;
        let s = self.rt.block_on(async {
            // The newest sample: a check slower than the device must not work through
            // a backlog (its readings would lag its commands by the queue).
            let mut newest = None;
            let mut fault = None;
            loop {
                let wait = if newest.is_some() {
                    Duration::ZERO
                } else {
                    PROTOCOL_WAIT
                };
                match tokio::time::timeout(wait, link.recv()).await {
                    Err(_) => match newest {
                        Some(s) => break Ok((s, fault)),
                        None => anyhow::bail!("the rig stopped sending samples"),
                    },
                    Ok(Ok(Message::Sample(s))) => newest = Some(s),
                    Ok(Ok(Message::Fault(f))) => {
                        println!(
                            "fault: {}",
                            aero_bridge::rig::link::fault_names::describe(&f)
                        );
                        fault = Some(f);
                    }
                    Ok(Ok(_)) => {}
                    Ok(Err(e)) => break Err(e.into()),
                }
            }
        })?;
        let (s, fault) = s;
        // A pulse the device cut short moves the beam by less, and by another shape,
        // than the volts say: judging it could name a wrong mapping.
        if let (Some(_), Some(f)) = (volts, fault) {
            let why = if f.code == FaultCode::WATCHDOG {
                format!(
                    "its watchdog tripped (no command for {} ms): this check fell behind \
                     the device",
                    f.detail
                )
            } else {
                aero_bridge::rig::link::fault_names::describe(&f)
            };
            anyhow::bail!(
                "the device stopped the pulse ({why}), so it is not judged; amplifiers off. \
                 Run the check again; on a busy machine, give the device a longer watchdog \
                 (aero-sim-device --watchdog-ms, [rig.device] watchdog_ms; a rig's own in \
                 its firmware)"
            );
        }
        if let Some(prev) = self.last {
            self.time_s += f64::from(s.timestamp_us.wrapping_sub(prev.timestamp_us)) * 1e-6;
        }
        self.last = Some(s);
        let [p, y] = volts.unwrap_or_default();
        // Answering every sample keeps the device's watchdog quiet.
        self.send(VoltageCommand::from_volts(
            s.seq,
            s.seq,
            p,
            y,
            volts.is_some(),
        ))?;
        Ok((
            self.time_s,
            [f64::from(s.pitch_counts), f64::from(s.yaw_counts)],
        ))
    }

    fn counts_per_rev(&self) -> [u32; 2] {
        [self.info.pitch_counts_per_rev, self.info.yaw_counts_per_rev]
    }

    fn line(&self) -> String {
        let Some(s) = self.last else {
            return "no sample yet".into();
        };
        let gyro = s.gyro.map_or("none".to_string(), |g| {
            let [x, y, z] = g.rad_per_s();
            format!("{x:+.3} {y:+.3} {z:+.3} rad/s")
        });
        format!(
            "pitch {:+8.2}°  yaw {:+8.2}°  status {}  gyro {gyro}",
            self.info.pitch_rad(s.pitch_counts).to_degrees(),
            self.info.yaw_rad(s.yaw_counts).to_degrees(),
            status_text(s.status)
        )
    }

    fn fix(&self, r: &PulseResult) -> String {
        let axis = pulse::AXES[r.driven];
        match r.verdict {
            Verdict::Ok => String::new(),
            Verdict::OtherAxis => format!("{axis} did not move, {} did", pulse::AXES[1 - r.driven]),
            Verdict::Reversed => format!(
                "{axis} moves against the voltage: the device must flip its {axis} motor or \
                 encoder sign"
            ),
            Verdict::NoMotion => {
                "nothing moved: check the device's amplifiers and --volts".to_string()
            }
        }
    }

    fn swap_fix(&self) -> String {
        match self.hil_pitch_motor {
            Some(m) => format!("set link.hil.pitch_motor = {}", 1 - m),
            None => "the device must put each axis's voltage on the other motor".to_string(),
        }
    }
}

impl Drop for Device {
    fn drop(&mut self) {
        let _ = self.send(VoltageCommand::from_volts(0, 0, 0.0, 0.0, false));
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
    if a.pulse {
        anyhow::ensure!(
            a.volts.is_finite() && a.volts != 0.0 && a.volts.abs() <= 24.0,
            "--volts {} must be within ±24 V and not 0",
            a.volts
        );
        anyhow::ensure!(
            a.seconds.is_finite() && (0.01..=5.0).contains(&a.seconds),
            "--seconds {} must be between 0.01 and 5 s",
            a.seconds
        );
    }
    let uri = parse_link(&a.link)?;
    let stop = interrupted();
    let mut bench: Box<dyn Bench> = match uri {
        LinkUri::Spi { .. } | LinkUri::SpiSim { .. } => {
            let (q, max_current_a) = panel_config(a.config.as_ref())?;
            Box::new(open_panel(&uri, q, max_current_a)?)
        }
        LinkUri::Sim => bail!("`sim` is the rig inside `aero run`; there is nothing to check"),
        LinkUri::Hil { .. }
        | LinkUri::Serial { .. }
        | LinkUri::Udp { .. }
        | LinkUri::Can { .. } => {
            // `[link]` from --config (on a hil: link, `[link.hil]` for the board --link names).
            Box::new(Device::open(
                &uri,
                &daemon_config(a.config.as_ref())?.link.options(),
            )?)
        }
    };
    let start = Instant::now();
    let mut last_print = None::<Instant>;
    // At least one reading at rest, so that there is something to judge.
    while (last_print.is_none() || start.elapsed().as_secs_f64() < a.duration)
        && !stop.load(Ordering::Acquire)
    {
        bench.step(None)?;
        if last_print.is_none_or(|t| t.elapsed() >= Duration::from_millis(200)) {
            last_print = Some(Instant::now());
            println!("{}", bench.line());
        }
    }
    if let Some(verdict) = bench.at_rest() {
        println!("{verdict}");
    }
    if a.pulse {
        let model = daemon_config(a.config.as_ref())?.model;
        pulse(bench.as_mut(), &a, model, &stop)?;
    }
    Ok(())
}

/// The panel's session started as the daemon starts it: amplifiers off, then the
/// handshake's reset (the encoders read 0 where the rig rests now), its IDs checked.
fn open_panel(
    uri: &LinkUri,
    cfg: QuanserConfig,
    max_current_a: Option<f64>,
) -> anyhow::Result<Panel> {
    let mut panel = Panel::open(uri, cfg, max_current_a)?;
    panel.driver.start().context("SPI transaction")?;
    panel.driver.session().hello();
    let give_up = Instant::now() + TIMEOUT * 2;
    loop {
        anyhow::ensure!(
            Instant::now() < give_up,
            "no answer from the panel on {uri} within {:?}",
            TIMEOUT * 2
        );
        panel
            .driver
            .tick(HeldCommand::default)
            .context("SPI transaction")?;
        while let Some(event) = panel.driver.poll_event() {
            match event {
                Event::Info(_) => {
                    let m = panel.driver.last_answer();
                    println!(
                        "module IDs {} (Base Node) and {} (Core Node): a Quanser Aero as \
                         configured",
                        m.base_id, m.core_id
                    );
                    return Ok(panel);
                }
                Event::HandshakeRefused(why) => bail!("{why}"),
                Event::Fault(..) | Event::Sample(..) => {}
            }
        }
    }
}

/// `[link.hil]` from --config, for the board --link names.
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

/// Still before each pulse (the noise floor and any drift), and off after its
/// stopping half.
const STILL_S: f64 = 0.5;
const COAST_S: f64 = 0.3;

/// Steps `bench` for `seconds` holding `volts`, recording the readings; the time of
/// the first and the last.
fn hold(
    bench: &mut dyn Bench,
    volts: Option<[f64; 2]>,
    seconds: f64,
    out: &mut Vec<pulse::Reading>,
    stop: &AtomicBool,
) -> anyhow::Result<[f64; 2]> {
    let start = Instant::now();
    let first = out.len();
    while start.elapsed().as_secs_f64() < seconds && !stop.load(Ordering::Acquire) {
        out.push(bench.step(volts)?);
    }
    let t = |r: Option<&pulse::Reading>| r.map_or(f64::NAN, |r| r.0);
    Ok([t(out.get(first)), t(out.last())])
}

/// Pulses pitch, then yaw, and judges each and the mapping against `model`'s gains.
fn pulse(
    bench: &mut dyn Bench,
    a: &CheckArgs,
    model: aero_model::model::Params,
    stop: &AtomicBool,
) -> anyhow::Result<()> {
    if !a.yes
        && !confirm(&format!(
            "drive pitch, then yaw, at {:+} V for {} s each, then for as long the other \
             way to stop them (keep clear of the rotors)?",
            a.volts, a.seconds
        ))?
    {
        println!("not driving the motors");
        return Ok(());
    }
    let mut all_ok = true;
    let mut results = Vec::new();
    for axis in 0..2 {
        let mut readings = Vec::new();
        hold(bench, None, STILL_S, &mut readings, stop)?;
        let mut volts = [0.0; 2];
        volts[axis] = a.volts;
        // The first pulse reading is the rig's state as the volts go out: from rest.
        let window = hold(bench, Some(volts), a.seconds, &mut readings, stop)?;
        // The opposite volts as long stop the beam again (a doublet), so the next pulse
        // starts from rest rather than from this one's motion; then off.
        volts[axis] = -a.volts;
        hold(bench, Some(volts), a.seconds, &mut readings, stop)?;
        hold(bench, None, COAST_S, &mut readings, stop)?;
        if stop.load(Ordering::Acquire) {
            break;
        }
        let Some(r) = pulse::judge(&readings, window, axis, a.volts, bench.counts_per_rev()) else {
            bail!("too few readings around the {} pulse", pulse::AXES[axis]);
        };
        all_ok &= r.verdict == Verdict::Ok;
        results.push(r);
        let verdict = match r.verdict {
            Verdict::Ok => format!("OK: {} moves the way the volts say", pulse::AXES[axis]),
            _ => bench.fix(&r),
        };
        let cpr = bench.counts_per_rev();
        println!(
            "{} at {:+} V: pitch {}; yaw {} → {verdict}",
            pulse::AXES[axis],
            a.volts,
            r.motion[0].describe(cpr[0]),
            r.motion[1].describe(cpr[1])
        );
    }
    if let [p, y] = &results[..] {
        let m = &model;
        let verdict = match pulse::mapping([p, y], m.k_pp * m.k_yy - m.k_py * m.k_yp) {
            Mapping::AsConfigured => {
                "as configured (the direct responses are the stronger, as the model says)"
                    .to_string()
            }
            Mapping::Swapped => {
                all_ok = false;
                format!(
                    "the motor→axis mapping is swapped (the cross responses are the \
                     stronger): {}",
                    bench.swap_fix()
                )
            }
            Mapping::Unknown => {
                all_ok = false;
                "cannot tell (direct and cross responses alike, or an axis did not move)"
                    .to_string()
            }
        };
        println!("mapping: {verdict}");
    }
    println!(
        "amplifiers off; {}",
        if all_ok {
            "mapping and signs as the controller expects"
        } else {
            "fix the mapping before arming"
        }
    );
    Ok(())
}

fn stop(a: StopArgs) -> anyhow::Result<()> {
    let uri = parse_link(&a.link)?;
    match &uri {
        LinkUri::Spi { .. } | LinkUri::SpiSim { .. } => {
            let mut panel = Panel::open(&uri, quanser_config(a.config.as_ref())?, None)?;
            // The driver's first transaction is amplifiers off; its guard sends a
            // second. The first's answer says who heard it.
            let m = panel
                .driver
                .start()
                .context("SPI transaction")?
                .context("the panel did not answer the amplifiers-off transaction")?;
            println!(
                "amplifiers off (module IDs read {} and {})",
                m.base_id, m.core_id
            );
            Ok(())
        }
        LinkUri::Sim => bail!("`sim` is the rig inside `aero run`; there is nothing to stop"),
        LinkUri::Hil { card_type, .. } => {
            // Straight on the card, in this thread: open, clear, 0 V / off / red, close.
            let hil = daemon_config(a.config.as_ref())?
                .link
                .options()
                .hil_port(&uri, card_type)?;
            println!("{}", aero_bridge::rig::link::hil::stop::stop_board(&hil)?);
            Ok(())
        }
        LinkUri::Serial { .. } | LinkUri::Udp { .. } | LinkUri::Can { .. } => {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()?;
            rt.block_on(async {
                let opts = daemon_config(a.config.as_ref())?.link.options();
                let mut link = Link::connect(&uri, &opts).await?;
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

/// What the current sense read with the amplifiers off (the median of each motor's
/// readings) says of its encoding, against the configured one; `None` without readings.
fn encoding_at_rest(readings: &[[u16; 2]], configured: CurrentEncoding) -> Option<String> {
    if readings.is_empty() {
        return None;
    }
    let median = |motor: usize| {
        let mut raw: Vec<u16> = readings.iter().map(|r| r[motor]).collect();
        raw.sort_unstable();
        raw[raw.len() / 2]
    };
    let raw = [median(0), median(1)];
    let seen = format!(
        "current sense at rest (amplifiers off): raw {}/{} (motor 0/1)",
        raw[0], raw[1]
    );
    let describe = |e: CurrentEncoding| match e {
        CurrentEncoding::Offset => "≈ 8190: offset binary, 0 A at 8190 (Quanser's formula)",
        CurrentEncoding::Magnitude => "≈ 0: a magnitude from 0",
    };
    Some(match CurrentEncoding::judge(raw) {
        Some(e) if e == configured => format!(
            "{seen} → {}, as link.quanser.current_encoding = \"{e}\" says",
            describe(e)
        ),
        Some(e) => format!(
            "{seen} → {}: set link.quanser.current_encoding = \"{e}\" (configured: \
             \"{configured}\"; until then the currents in amperes and link.max_current_a \
             are wrong)",
            describe(e)
        ),
        None => format!(
            "{seen}: neither ≈ 8190 (offset binary) nor ≈ 0 (a magnitude), so the \
             encoding cannot be told; do not trust the currents in amperes or \
             link.max_current_a until it is known"
        ),
    })
}

/// A status byte with the names of its bits: `0x02 (watchdog tripped)`.
fn status_text(status: aero_bridge::rig::proto::Status) -> String {
    let names: Vec<String> = status
        .iter_names()
        .map(|(n, _)| n.to_lowercase().replace('_', " "))
        .collect();
    if names.is_empty() {
        format!("0x{:02x}", status.bits())
    } else {
        format!("0x{:02x} ({})", status.bits(), names.join(", "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use aero_bridge::rig::proto::Status;

    #[test]
    fn the_current_sense_at_rest_tells_its_encoding() {
        use CurrentEncoding::{Magnitude, Offset};
        assert_eq!(encoding_at_rest(&[], Offset), None);
        let offset = [[8190, 8191], [8189, 8190], [9000, 8190]];
        let said = encoding_at_rest(&offset, Offset).unwrap();
        assert!(
            said.contains("raw 8190/8190")
                && said.contains("offset binary")
                && said.ends_with("as link.quanser.current_encoding = \"offset\" says"),
            "{said}"
        );
        let said = encoding_at_rest(&[[3, 0]], Offset).unwrap();
        assert!(
            said.contains("a magnitude from 0: set link.quanser.current_encoding = \"magnitude\""),
            "{said}"
        );
        let said = encoding_at_rest(&[[4000, 4000]], Magnitude).unwrap();
        assert!(said.contains("cannot be told"), "{said}");
    }

    #[test]
    fn a_status_is_shown_with_the_names_of_its_bits() {
        assert_eq!(
            status_text(Status::WATCHDOG_TRIPPED),
            "0x02 (watchdog tripped)"
        );
        assert_eq!(
            status_text(Status::MOTORS_ENABLED | Status::PITCH_STOP),
            "0x09 (motors enabled, pitch stop)"
        );
        assert_eq!(status_text(Status::empty()), "0x00");
    }
}
