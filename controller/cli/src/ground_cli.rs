//! `aero ground …`: a small ground station for `aero run` (or any MAVLink 2
//! vehicle that speaks the common dialect). The protocol work is in
//! [`aero_bridge::ground`]; this module parses flags, prints the vehicle's answers
//! and turns refusals and silence into a non-zero exit.

use std::collections::BTreeMap;
use std::f64::consts::PI;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Duration;

use aero_bridge::ground::{self, GroundConfig, GroundError, ParamEntry};
use aero_bridge::mav;
use aero_bridge::mav::mavlink::dialects::common::{MavMessage, MavType};
use aero_bridge::mav::tlog::TlogReader;
use anyhow::{Context, bail};
use plotters::style::RGBColor;

use crate::figure::{self, Panel, Series};

/// `aero ground`'s flags. The connection flags are global so they may follow the
/// subcommand (`aero ground params --connect udpin:0.0.0.0:14551`).
#[derive(clap::Args, Debug)]
pub struct GroundArgs {
    #[command(subcommand)]
    pub command: GroundCommand,
    /// Where to hear the vehicle. Default: the shared endpoint of an `aero run` on
    /// this machine (`tcpout:127.0.0.1:5760`, which any number of `aero ground`
    /// commands, MAVProxy and scripts use at once) when it answers, else
    /// `udpin:0.0.0.0:14550` (hear a vehicle that sends to QGC's port; one listener
    /// at a time). Also `udpout:HOST:PORT` (the vehicle listens with
    /// `--mavlink udpin:…`), `tcpout:HOST:PORT`, `serial:PORT:BAUD`.
    #[arg(long, global = true, value_name = "CONN")]
    pub connect: Option<String>,
    /// Give up after this many seconds without the answer (first heartbeat included).
    #[arg(long, global = true, value_name = "S", default_value_t = 10.0)]
    pub timeout: f64,
    /// Sign with this 32-byte key (raw or 64 hex digits), as the vehicle's `--signing-key`;
    /// the signing timestamp is kept in FILE.timestamp.
    #[arg(long, global = true, value_name = "FILE")]
    pub signing_key: Option<PathBuf>,
    /// Sign with the key of this passphrase file (SHA-256 of its text, one trailing
    /// newline stripped), as the vehicle's `--signing-passphrase-file` and QGC; the
    /// signing timestamp is kept in FILE.timestamp (each minute and at exit).
    #[arg(
        long,
        global = true,
        value_name = "FILE",
        conflicts_with = "signing_key"
    )]
    pub signing_passphrase_file: Option<PathBuf>,
    /// Bring signing stamps stored ahead of this host's clock (by more than the
    /// signing window) back to it: the recovery when the vehicle refuses our frames
    /// as stamped ahead (docs/mavlink.md, "Signing"). Set the clock right first.
    #[arg(long, global = true)]
    pub signing_resync: bool,
    /// Talk to this system id only (default: the first vehicle heard).
    #[arg(long, global = true, value_name = "SYSID")]
    pub target: Option<u8>,
    /// Print the answer as one JSON object on stdout (errors still go to stderr).
    #[arg(long, global = true)]
    pub json: bool,
}

#[derive(clap::Subcommand, Debug)]
pub enum GroundCommand {
    /// Live view: state, attitude, references, gains, voltages, link health.
    Watch {
        /// Seconds between status lines.
        #[arg(long, value_name = "S", default_value_t = 0.5)]
        every: f64,
        /// Stop after this many seconds (default: until Ctrl-C).
        #[arg(long, value_name = "S")]
        duration: Option<f64>,
    },
    /// List every parameter with its index and value.
    Params,
    /// Read one parameter.
    Get {
        /// The parameter's name, e.g. CTL_K2 (`aero ground params` lists them).
        name: String,
    },
    /// Set one parameter; fails if the vehicle keeps another value.
    Set {
        /// The parameter's name, e.g. REF_P_AMP.
        name: String,
        /// The new value, in the parameter's unit (docs/mavlink.md, "Parameters").
        #[arg(allow_negative_numbers = true)]
        value: f32,
    },
    /// Arm (the vehicle may refuse: rig link unhealthy, pitch outside the envelope).
    Arm,
    /// Disarm.
    Disarm,
    /// Save the vehicle's parameters to its config file (MAV_CMD_PREFLIGHT_STORAGE).
    Save,
    /// Record everything the vehicle sends into a tlog.
    Record {
        #[arg(value_name = "FILE.tlog")]
        file: PathBuf,
        /// Seconds to record (default: until Ctrl-C).
        #[arg(long, value_name = "S")]
        duration: Option<f64>,
    },
    /// Draw a tlog: attitude vs reference, estimated gains, voltages (offline: the
    /// connection and signing flags do not apply).
    Plot {
        /// A tlog from `aero ground record`, `aero run --tlog`, MAVProxy or QGC.
        #[arg(value_name = "FILE.tlog")]
        file: PathBuf,
        /// The PNG to write.
        #[arg(short = 'o', long = "out", value_name = "FILE.png")]
        out: PathBuf,
    },
}

fn seconds(what: &str, s: f64) -> anyhow::Result<Duration> {
    anyhow::ensure!(
        s.is_finite() && s > 0.0 && s < 1e9,
        "{what} {s} must be a positive number of seconds"
    );
    Ok(Duration::from_secs_f64(s))
}

fn config(args: &GroundArgs) -> anyhow::Result<GroundConfig> {
    // The timestamps go beside the key or passphrase file, as the vehicle keeps them.
    let (signing_key, signing_store) = match (&args.signing_key, &args.signing_passphrase_file) {
        (Some(p), _) => (
            Some(mav::load_signing_key(p)?),
            Some(mav::signing::store_path(p)),
        ),
        (None, Some(p)) => (
            Some(mav::signing::load_passphrase(p)?),
            Some(mav::signing::store_path(p)),
        ),
        (None, None) => (None, None),
    };
    let connect = args.connect.clone().unwrap_or_else(default_connect);
    // The vehicle's grammar (and its hints for `udp:` and the rig link's serial
    // form) before the `mavlink` crate's, whose errors say only "unsupported".
    // Handed on in the crate's spelling: `tcp:` (MAVProxy's and pymavlink's) is
    // `tcpout:`, which is all the crate knows.
    let connect = match mav::Endpoint::parse(&connect) {
        Ok(mav::Endpoint::TcpOut(addr)) => format!("tcpout:{addr}"),
        Ok(_) => connect,
        Err(mav::MavError::BadEndpoint { endpoint, reason }) => {
            bail!("--connect {endpoint}: {reason}")
        }
        Err(other) => return Err(other.into()),
    };
    Ok(GroundConfig {
        connect,
        timeout: seconds("--timeout", args.timeout)?,
        target_system: args.target,
        signing_key,
        signing_store,
        signing_resync: args.signing_resync,
        ..GroundConfig::default()
    })
}

/// The shared endpoint when a local `aero run` serves it, else QGC's UDP port.
fn default_connect() -> String {
    let shared = std::net::SocketAddr::from(([127, 0, 0, 1], mav::SHARED_PORT));
    // A refused connect answers at once on loopback; the timeout is for a
    // firewall that drops instead.
    match std::net::TcpStream::connect_timeout(&shared, Duration::from_millis(300)) {
        Ok(_) => format!("tcpout:{shared}"),
        Err(_) => GroundConfig::default().connect,
    }
}

/// Adds what a user needs to act on a failure: which link, and for silence, the
/// usual reasons.
fn explain(e: GroundError, cfg: &GroundConfig) -> anyhow::Error {
    match e {
        GroundError::Timeout(d) => anyhow::anyhow!(
            "no answer from the vehicle on {} within {:.1} s (is `aero run` publishing here? \
             with signing, do both sides use the same key?)",
            cfg.connect,
            d.as_secs_f64()
        ),
        GroundError::Rejected(why) if cfg.signing_key.is_none() && why.contains("unsigned") => {
            anyhow::anyhow!(
                "the vehicle refused: {why}: it requires signed commands; sign with its key \
                 (--signing-key FILE or --signing-passphrase-file FILE)"
            )
        }
        GroundError::Rejected(why) => anyhow::anyhow!("the vehicle refused: {why}"),
        GroundError::Connect { connect, source }
            if source.kind() == std::io::ErrorKind::AddrInUse =>
        {
            anyhow::anyhow!(
                "cannot listen on {connect}: the port is in use (another program, perhaps \
                 another `aero ground`, listens there). Ground stations share an `aero run` on this machine through \
                 its shared endpoint (--connect tcpout:127.0.0.1:{}, the default when it \
                 answers), or take another port (--connect udpin:0.0.0.0:14551 with \
                 `aero run --mavlink udpout:127.0.0.1:14551`)",
                mav::SHARED_PORT
            )
        }
        e @ GroundError::Connect { .. } => anyhow::Error::new(e),
        other => anyhow::Error::new(other).context(format!("on {}", cfg.connect)),
    }
}

/// An f32 in JSON with its own shortest digits (`1.7`, not the `1.7000000476837158`
/// of the f64 it widens to); a value that is not finite is `null`.
fn f32_json(x: f32) -> serde_json::Value {
    x.to_string()
        .parse::<f64>()
        .ok()
        .and_then(serde_json::Number::from_f64)
        .map_or(serde_json::Value::Null, serde_json::Value::Number)
}

fn print_json(v: serde_json::Value) {
    println!("{v}");
}

/// `aero ground …`.
pub fn ground(args: GroundArgs) -> anyhow::Result<()> {
    if let GroundCommand::Plot { file, out } = &args.command {
        return plot(file, out, args.target, args.json);
    }
    let cfg = config(&args)?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(online(&args, &cfg))
}

async fn online(args: &GroundArgs, cfg: &GroundConfig) -> anyhow::Result<()> {
    let json = args.json;
    match &args.command {
        GroundCommand::Params => {
            let list = ground::list_params(cfg)
                .await
                .map_err(|e| explain(e, cfg))?;
            if json {
                let params: serde_json::Map<_, _> = list
                    .iter()
                    .map(|p| (p.name.clone(), f32_json(p.value)))
                    .collect();
                let names: Vec<&str> = list.iter().map(|p| p.name.as_str()).collect();
                print_json(serde_json::json!({
                    "count": list.len(), "params": params, "names_by_index": names,
                }));
            } else {
                print!("{}", params_table(&list));
            }
        }
        GroundCommand::Get { name } => {
            let v = ground::get_param(cfg, name)
                .await
                .map_err(|e| explain(e, cfg))?;
            if json {
                print_json(serde_json::json!({ "name": name, "value": f32_json(v) }));
            } else {
                println!("{name} = {v}");
            }
        }
        GroundCommand::Set { name, value } => {
            let v = ground::set_param(cfg, name, *value)
                .await
                .map_err(|e| explain(e, cfg))?;
            if json {
                print_json(serde_json::json!({ "name": name, "value": f32_json(v) }));
            } else {
                println!("{name} = {v} (applied)");
            }
        }
        GroundCommand::Arm | GroundCommand::Disarm | GroundCommand::Save => {
            let (r, done) = match args.command {
                GroundCommand::Arm => (ground::arm(cfg).await, "armed"),
                GroundCommand::Disarm => (ground::disarm(cfg).await, "disarmed"),
                _ => (ground::save_params(cfg).await, "parameters saved"),
            };
            r.map_err(|e| explain(e, cfg))?;
            if json {
                print_json(serde_json::json!({ "result": "ACCEPTED", "done": done }));
            } else {
                println!("{done}");
            }
        }
        GroundCommand::Record { file, duration } => {
            let d = match duration {
                Some(s) => seconds("--duration", *s)?,
                // A century: "until Ctrl-C".
                None => Duration::from_secs(100 * 365 * 86_400),
            };
            let summary = tokio::select! {
                r = ground::record(cfg, file, d) => Some(r.map_err(|e| explain(e, cfg))?),
                // Dropping the recording closes its buffered writer, which flushes it.
                _ = tokio::signal::ctrl_c() => None,
            };
            if summary.is_some_and(|s| s.closed) {
                eprintln!(
                    "the vehicle closed the connection on {}: recording ends",
                    cfg.connect
                );
            }
            let frames = summary.map(|s| s.frames);
            let bytes = std::fs::metadata(file).map(|m| m.len()).unwrap_or(0);
            if json {
                print_json(serde_json::json!({
                    "file": file.display().to_string(), "frames": frames, "bytes": bytes,
                }));
            } else {
                match frames {
                    Some(n) => {
                        println!("recorded {n} frames ({bytes} bytes) to {}", file.display())
                    }
                    None => println!("recorded {bytes} bytes to {}", file.display()),
                }
            }
        }
        GroundCommand::Watch { every, duration } => {
            let every = seconds("--every", *every)?;
            let duration = duration.map(|s| seconds("--duration", s)).transpose()?;
            let mut out = std::io::stdout();
            // Redrawn in place on a terminal; with --json the lines are a log.
            let in_place = out.is_terminal() && !json;
            let lines = if in_place {
                ground::Lines::InPlace {
                    columns: stdout_columns,
                }
            } else {
                ground::Lines::Plain
            };
            let (view, interrupted) = tokio::select! {
                r = ground::watch(cfg, &mut out, every, duration, lines) => match r {
                    Ok(v) => (Some(v), false),
                    // Over TCP, the end of `aero run` is the end of the watch.
                    Err(GroundError::Closed) => {
                        eprintln!("the vehicle closed the connection on {}", cfg.connect);
                        (None, false)
                    }
                    Err(e) => return Err(explain(e, cfg)),
                },
                _ = tokio::signal::ctrl_c() => (None, true),
            };
            if in_place && interrupted {
                println!();
            }
            if json && let Some(v) = view {
                print_json(serde_json::json!({
                    "armed": v.armed,
                    "system_status": v.system_status,
                    "pitch": f32_json(v.pitch),
                    "yaw": f32_json(v.yaw),
                    "named": v.named.iter().map(|(k, x)| (k.clone(), f32_json(*x))).collect::<serde_json::Map<_, _>>(),
                    "heartbeats": v.heartbeats,
                    "id_state": v.identification.map(|i| i.name()),
                    "last_text": v.last_text,
                }));
            }
        }
        GroundCommand::Plot { .. } => unreachable!("plot runs offline"),
    }
    Ok(())
}

/// The width of the terminal on stdout (read at every update: a resize is followed).
fn stdout_columns() -> usize {
    use std::os::fd::AsRawFd;
    ground::fit::columns(std::io::stdout().as_raw_fd()).unwrap_or(ground::fit::DEFAULT_COLUMNS)
}

fn params_table(list: &[ParamEntry]) -> String {
    let mut s = String::new();
    for p in list {
        s.push_str(&format!("{:>3}  {:<16}  {}\n", p.index, p.name, p.value));
    }
    s
}

/// The time series a tlog plot draws, in seconds since the first record.
#[derive(Default)]
struct Traces {
    pitch: Vec<(f64, f64)>,
    yaw: Vec<(f64, f64)>,
    named: BTreeMap<String, Vec<(f64, f64)>>,
}

/// The system id of the first vehicle (not GCS) heartbeat in the file.
fn first_vehicle(file: &Path) -> anyhow::Result<Option<u8>> {
    let reader =
        TlogReader::open(file).with_context(|| format!("cannot open {}", file.display()))?;
    for rec in reader.map_while(Result::ok) {
        if let MavMessage::HEARTBEAT(hb) = &rec.message
            && hb.mavtype != MavType::MAV_TYPE_GCS
        {
            return Ok(Some(rec.header.system_id.min(255) as u8));
        }
    }
    Ok(None)
}

fn read_traces(file: &Path, target: Option<u8>) -> anyhow::Result<(Traces, u8)> {
    // Two passes: a recording starts mid-stream, up to a second before the first
    // heartbeat says whose frames are whose, and that second belongs in the plot.
    let vehicle = match target {
        Some(t) => t,
        None => first_vehicle(file)?
            .with_context(|| format!("{}: no vehicle heartbeat in the tlog", file.display()))?,
    };
    let reader =
        TlogReader::open(file).with_context(|| format!("cannot open {}", file.display()))?;
    let mut tr = Traces::default();
    let mut t0 = None;
    // ATTITUDE carries yaw wrapped to ±π; unwrapping keeps a spinning rig a line
    // rather than a saw-tooth next to its (unwrapped) reference.
    let mut last_yaw: Option<(f64, f64)> = None;
    for rec in reader {
        let rec = match rec {
            Ok(r) => r,
            Err(e) => {
                // A recording cut short by Ctrl-C or a kill still has its first part.
                eprintln!("aero ground plot: {e}; plotting what came before");
                break;
            }
        };
        if rec.header.system_id != u32::from(vehicle) {
            continue;
        }
        let t0 = *t0.get_or_insert(rec.timestamp_us);
        let t = rec.timestamp_us.saturating_sub(t0) as f64 * 1e-6;
        match &rec.message {
            MavMessage::ATTITUDE(a) => {
                tr.pitch.push((t, f64::from(a.pitch)));
                let y = f64::from(a.yaw);
                let unwrapped = match last_yaw {
                    None => y,
                    Some((raw, acc)) => acc + wrap(y - raw),
                };
                last_yaw = Some((y, unwrapped));
                tr.yaw.push((t, unwrapped));
            }
            MavMessage::NAMED_VALUE_FLOAT(n) => {
                let b: &[u8; 10] = &n.name;
                let end = b.iter().position(|&c| c == 0).unwrap_or(10);
                let name = String::from_utf8_lossy(&b[..end]).into_owned();
                tr.named
                    .entry(name)
                    .or_default()
                    .push((t, f64::from(n.value)));
            }
            _ => {}
        }
    }
    Ok((tr, vehicle))
}

fn wrap(a: f64) -> f64 {
    (a + PI).rem_euclid(2.0 * PI) - PI
}

const BLUE: RGBColor = RGBColor(31, 119, 180);
const ORANGE: RGBColor = RGBColor(255, 127, 14);
const GREY: RGBColor = RGBColor(110, 110, 110);

fn plot(file: &Path, out: &Path, target: Option<u8>, json: bool) -> anyhow::Result<()> {
    let (tr, vehicle) = read_traces(file, target)?;
    if tr.pitch.is_empty() {
        bail!(
            "{}: no ATTITUDE from system {vehicle}: nothing to plot",
            file.display()
        );
    }
    let deg = |v: &[(f64, f64)]| -> Vec<(f64, f64)> {
        v.iter().map(|&(t, x)| (t, x.to_degrees())).collect()
    };
    let named = |k: &str| tr.named.get(k).cloned().unwrap_or_default();
    // References first, estimates over them (the estimate is what to read).
    let panels = vec![
        Panel {
            title: "pitch: estimate vs reference".into(),
            y_label: "θ (deg)",
            series: vec![
                Series {
                    label: "θ ref (THETA_REF)",
                    color: GREY,
                    points: deg(&named("THETA_REF")),
                },
                Series {
                    label: "θ estimate (ATTITUDE)",
                    color: BLUE,
                    points: deg(&tr.pitch),
                },
            ],
            log: None,
        },
        Panel {
            title: "yaw: estimate vs reference".into(),
            y_label: "ψ (deg)",
            series: vec![
                Series {
                    label: "ψ ref (PSI_REF)",
                    color: GREY,
                    points: deg(&named("PSI_REF")),
                },
                Series {
                    label: "ψ estimate (ATTITUDE)",
                    color: BLUE,
                    points: deg(&tr.yaw),
                },
            ],
            log: None,
        },
        Panel {
            title: "estimated actuator gains (the tlog carries no truth)".into(),
            y_label: "N m/V",
            series: vec![
                Series {
                    label: "kpp estimate (KPP_HAT)",
                    color: BLUE,
                    points: named("KPP_HAT"),
                },
                Series {
                    label: "kyy estimate (KYY_HAT)",
                    color: ORANGE,
                    points: named("KYY_HAT"),
                },
            ],
            log: None,
        },
        Panel {
            title: "motor voltages".into(),
            y_label: "V",
            series: vec![
                Series {
                    label: "Vp (V_PITCH)",
                    color: BLUE,
                    points: named("V_PITCH"),
                },
                Series {
                    label: "Vy (V_YAW)",
                    color: ORANGE,
                    points: named("V_YAW"),
                },
            ],
            log: None,
        },
    ];
    let name = file.file_name().map_or_else(
        || file.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    figure::draw_panels(out, &format!("{name} (system {vehicle})"), &panels, 2)
        .with_context(|| format!("cannot draw {}", out.display()))?;
    let span = tr.pitch.last().map_or(0.0, |p| p.0);
    if json {
        print_json(serde_json::json!({
            "out": out.display().to_string(),
            "attitude_samples": tr.pitch.len(),
            "named_samples": tr.named.values().map(Vec::len).sum::<usize>(),
            "seconds": span,
        }));
    } else {
        println!(
            "wrote {} ({} ATTITUDE samples over {span:.1} s)",
            out.display(),
            tr.pitch.len()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use aero_bridge::mav::mavlink;
    use aero_bridge::mav::mavlink::dialects::common::*;
    use aero_bridge::mav::tlog::TlogWriter;

    fn frame(sysid: u8, seq: u8, msg: &MavMessage) -> Vec<u8> {
        let mut buf = Vec::new();
        let h = mavlink::MavHeader {
            system_id: u32::from(sysid),
            component_id: 1,
            sequence: seq,
        };
        mavlink::write_v2_msg(&mut buf, h, msg).unwrap();
        buf
    }

    #[test]
    fn traces_keep_the_vehicle_only_and_unwrap_yaw() {
        let mut w = TlogWriter::new(Vec::new());
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        let gcs = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GCS,
            ..Default::default()
        });
        w.write(1_000_000, &frame(255, 0, &gcs)).unwrap();
        w.write(2_000_000, &frame(7, 0, &hb)).unwrap();
        for (i, yaw) in [3.0f32, -3.0, -2.5].into_iter().enumerate() {
            let att = MavMessage::ATTITUDE(ATTITUDE_DATA {
                pitch: 0.1,
                yaw,
                ..Default::default()
            });
            w.write(2_500_000 + i as u64 * 100_000, &frame(7, 1 + i as u8, &att))
                .unwrap();
            w.write(2_500_001, &frame(255, 9, &att)).unwrap();
        }
        let dir = std::env::temp_dir().join(format!("aero-plot-unit-{}", std::process::id()));
        std::fs::write(&dir, w.into_inner()).unwrap();
        let (tr, vehicle) = read_traces(&dir, None).unwrap();
        let _ = std::fs::remove_file(&dir);
        assert_eq!(vehicle, 7);
        assert_eq!(
            tr.pitch.len(),
            3,
            "the ground station's frames are not the vehicle's"
        );
        assert!(
            (tr.pitch[0].0 - 0.5).abs() < 1e-9,
            "time from the first vehicle record"
        );
        let y: Vec<f64> = tr.yaw.iter().map(|p| p.1).collect();
        assert!((y[1] - (2.0 * PI - 3.0)).abs() < 1e-5, "{y:?}");
        assert!((y[2] - (2.0 * PI - 2.5)).abs() < 1e-5, "{y:?}");
    }
}
