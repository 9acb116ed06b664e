//! The live one-line status `aero run` shows on a terminal, fed by the same
//! snapshots as MAVLink (so printing can never slow the loop).

use std::io::Write;
use std::time::Duration;

use aero_bridge::ground::fields::{self, LoopView, rank};
use aero_bridge::ground::fit::{CLEAR_LINE, DEFAULT_COLUMNS, Field, columns, fit};
use aero_bridge::mav::{Telemetry, VehicleState};
use tokio::sync::watch;

/// The status line for a terminal `columns` wide ([`fit`]: what matters most is
/// kept when it is narrow). `realtime` is the scheduling tag (`RT 50`, `no RT`,
/// or empty when not asked for). Angles in degrees, as `aero ground watch` shows.
pub fn format_status(t: &Telemetry, realtime: &str, columns: usize) -> String {
    fit(&fields(t, realtime), columns)
}

fn fields(t: &Telemetry, realtime: &str) -> Vec<Field> {
    let state = match t.state {
        VehicleState::Disarmed => "DISARMED",
        VehicleState::Armed => "ARMED   ",
        VehicleState::Failsafe => "FAILSAFE",
    };
    let mut f = vec![fields::state(state)];
    // The angles after it are the last known: say so beside the state.
    if t.stale {
        f.push(Field::new(rank::ALERT, "NO SAMPLES", "NO SMPL"));
    }
    f.extend(
        LoopView {
            t_s: Some(t.t_s),
            theta: Some(t.theta),
            theta_ref: Some(t.theta_ref),
            psi: Some(t.psi),
            psi_ref: Some(t.psi_ref),
            k_pp: Some(t.kpp_hat),
            k_yy: Some(t.kyy_hat),
            verdict: t.identification,
            volts: [Some(t.vp), Some(t.vy)],
        }
        .fields(),
    );
    // Only where there is something to show: lost samples (on SPI, missed deadlines
    // and unanswered transactions) and the currents of links that carry them.
    if t.link.drops > 0 {
        f.push(Field::same(rank::COUNTS, format!("lost {}", t.link.drops)));
    }
    // Amperes, the SPI panel's or a HIL board's.
    if let Some([p, y]) = t.motor_current_a.or(t.board.map(|b| b.motor_current_a)) {
        f.push(Field::new(
            rank::DETAIL,
            format!("I {p:+.2}/{y:+.2} A"),
            format!("I{p:+.1}/{y:+.1}"),
        ));
    }
    if let Some(b) = t.board {
        // The tachometers' rates: the estimates' check at a glance.
        let [rp, ry] = b.axis_rate_rad_s;
        f.push(Field::new(
            rank::DETAIL,
            format!("ω {rp:+.2}/{ry:+.2} rad/s"),
            format!("ω{rp:+.1}/{ry:+.1}"),
        ));
    }
    f.push(Field::new(
        rank::P99,
        format!("p99 {:.1} µs", t.loop_p99_us),
        format!("p99 {:.0}µs", t.loop_p99_us),
    ));
    if !realtime.is_empty() {
        f.push(Field::same(rank::DETAIL, realtime));
    }
    f
}

/// The width of the terminal on stderr, read at every redraw (a resize is followed).
fn stderr_columns() -> usize {
    use std::os::fd::AsRawFd;
    columns(std::io::stderr().as_raw_fd()).unwrap_or(DEFAULT_COLUMNS)
}

/// What the line shows that must be redrawn at once when it changes.
fn shown_state(t: &Telemetry) -> (VehicleState, bool) {
    (t.state, t.stale)
}

/// Redraws the status line in place five times a second, and at once on a resize
/// or a change of the safety state (or of samples stopping or coming back), until
/// aborted.
pub async fn status_line(mut rx: watch::Receiver<Telemetry>, realtime: String) {
    use tokio::signal::unix::{SignalKind, signal};
    let mut tick = tokio::time::interval(Duration::from_millis(200));
    let mut resized = signal(SignalKind::window_change()).ok();
    let mut drawn = None;
    loop {
        let resize = async {
            match resized.as_mut() {
                Some(r) => {
                    r.recv().await;
                }
                None => std::future::pending().await,
            }
        };
        let state_changed = async {
            loop {
                if rx.changed().await.is_err() {
                    // The daemon is gone: the tick alone redraws.
                    std::future::pending::<()>().await;
                }
                if Some(shown_state(&rx.borrow())) != drawn {
                    return;
                }
            }
        };
        tokio::select! {
            _ = tick.tick() => {}
            _ = resize => {}
            _ = state_changed => {}
        }
        let t = *rx.borrow_and_update();
        drawn = Some(shown_state(&t));
        let line = format_status(&t, &realtime, stderr_columns());
        let mut err = std::io::stderr().lock();
        let _ = write!(err, "{CLEAR_LINE}{line}");
        let _ = err.flush();
    }
}

/// Where this run's parameters come from and go, for the start banner.
pub enum ParamSource {
    /// `--config FILE`: read from it, accepted changes saved back to it unless
    /// `--no-save` (`saved` false).
    Config {
        file: std::path::PathBuf,
        saved: bool,
    },
    /// No `--config`: the parameter file of earlier runs (whether it existed).
    Saved {
        file: std::path::PathBuf,
        existed: bool,
    },
    /// `--no-save` without `--config`: what earlier runs saved, else the
    /// defaults; nothing written.
    Defaults,
}

/// The lines `aero run` starts with on a terminal: the rig link, where MAVLink
/// goes, where parameters come from (and how to start from the defaults), Ctrl-C.
pub fn banner(cfg: &super::config::DaemonConfig, params: &ParamSource) -> Vec<String> {
    let link = if cfg.link.uri == "sim" {
        "sim (the built-in simulated rig)".to_owned()
    } else {
        cfg.link.uri.clone()
    };
    let mut lines = vec![format!("rig link   {link}")];
    let endpoints = cfg.mavlink.endpoint_configs().unwrap_or_default();
    if endpoints.is_empty() {
        lines.push("MAVLink    off".to_owned());
    }
    for (i, e) in endpoints.iter().enumerate() {
        let what = aero_bridge::mav::Endpoint::parse(&e.uri)
            .map_or_else(|_| e.uri.clone(), |ep| format!("{ep}: {}", ep.describe()));
        let head = if i == 0 { "MAVLink   " } else { "          " };
        lines.push(format!("{head} {what}"));
    }
    if !endpoints.is_empty()
        && let Ok(Some(a)) = cfg.mavlink.shared_addr()
    {
        lines.push(format!(
            "           tcpin:{a}: shared by `aero ground`, MAVProxy (--master tcp:{a}) and scripts"
        ));
    }
    lines.push(match params {
        ParamSource::Config { file, saved } => format!(
            "parameters {}{}",
            file.display(),
            if *saved {
                " (accepted changes are saved to it)"
            } else {
                " (--no-save: changes are not saved)"
            }
        ),
        ParamSource::Saved {
            file,
            existed: true,
        } => format!(
            "parameters saved by earlier runs, {} (--reset-params starts from the defaults)",
            file.display()
        ),
        ParamSource::Saved { file, .. } => format!(
            "parameters the defaults; accepted changes are saved to {}",
            file.display()
        ),
        // `--no-save` still starts from what earlier runs saved (run_config loads it).
        ParamSource::Defaults => match super::saver::default_params_file().filter(|p| p.exists()) {
            Some(file) => format!(
                "parameters saved by earlier runs, {} (--no-save: changes are not saved; \
                 --reset-params starts from the defaults)",
                file.display()
            ),
            None => "parameters the defaults (--no-save: nothing is written)".into(),
        },
    });
    lines.push("Ctrl-C stops (0 V to the motors, then the summary)".to_owned());
    lines
}

#[cfg(test)]
mod tests {
    use super::*;
    use aero_bridge::mav::{Identification, RigLinkHealth};

    #[test]
    fn the_line_says_when_no_samples_come_and_keeps_it_at_every_width() {
        let t = Telemetry {
            state: VehicleState::Failsafe,
            stale: true,
            ..Telemetry::default()
        };
        assert!(format_status(&t, "", 200).starts_with("FAILSAFE  NO SAMPLES"));
        for cols in 40..=200 {
            let line = format_status(&t, "RT 50", cols);
            assert!(line.contains("NO S"), "{cols}: {line}");
        }
        assert!(!format_status(&Telemetry::default(), "", 200).contains("NO S"));
    }

    #[test]
    fn the_line_shows_the_identification_verdict() {
        let mut t = Telemetry::default();
        assert!(!format_status(&t, "", 200).contains("lost"));
        t.identification = Some(Identification::Lost);
        assert!(format_status(&t, "RT 50", 200).contains(" lost "));
        t.identification = Some(Identification::Identified);
        assert!(format_status(&t, "", 200).contains(" identified "));
    }

    /// A run with every field the built-in rig gives (angles +5.73°, -17.19°).
    fn running() -> Telemetry {
        Telemetry {
            state: VehicleState::Armed,
            t_s: 42.0,
            theta: 0.1,
            theta_ref: 0.1,
            psi: -0.3,
            psi_ref: -0.3,
            kpp_hat: 0.0125,
            kyy_hat: 0.0148,
            vp: 1.25,
            vy: -0.5,
            loop_p99_us: 15.0,
            identification: Some(Identification::Identified),
            motor_current_a: Some([0.12, -0.45]),
            ..Telemetry::default()
        }
    }

    #[test]
    fn from_60_columns_the_gains_and_verdict_are_on_the_line() {
        let t = running();
        for cols in 40..=200 {
            let line = format_status(&t, "RT 50", cols);
            let w = aero_bridge::ground::fit::width(&line);
            assert!(w < cols, "{cols}: {w} columns: {line}");
            assert!(line.starts_with("ARMED "), "{cols}: {line}");
            if cols < 60 {
                continue;
            }
            for want in ["θ", "+5.7", "ψ", "-17.", "0.0125", "0.0148", "identified"] {
                assert!(line.contains(want), "{cols}: no {want:?} in {line}");
            }
            // What goes first: the loop's p99, then the time, then the voltages.
            let p99 = line.contains("p99");
            let time = line.contains("42s") || line.contains("42.0s");
            let volts = line.contains("V+1.2/-0.5") || line.contains("V  +1.25  -0.50");
            assert!(!p99 || time, "{cols}: p99 kept over the time: {line}");
            assert!(
                !time || volts,
                "{cols}: the time kept over the voltages: {line}"
            );
        }
        assert_eq!(
            format_status(&t, "RT 50", 60),
            "ARMED    θ +5.7/ +5.7 ψ -17.2 k̂ 0.0125/0.0148 identified"
        );
        assert_eq!(
            format_status(&t, "RT 50", 80),
            "ARMED    42s θ +5.7/ +5.7 ψ -17.2/ -17.2 k̂ 0.0125/0.0148 identified V+1.2/-0.5"
        );
        let wide = format_status(&t, "RT 50", 200);
        assert!(
            wide.contains("k̂pp 0.01250 k̂yy 0.01480  id identified"),
            "{wide}"
        );
        assert!(wide.ends_with("p99 15.0 µs  RT 50"), "{wide}");
    }

    #[test]
    fn lost_samples_and_currents_show_only_where_there_are_some() {
        let plain = format_status(&Telemetry::default(), "", 200);
        assert!(!plain.contains("lost") && !plain.contains(" I "), "{plain}");
        let spi = Telemetry {
            link: RigLinkHealth {
                drops: 3,
                ..RigLinkHealth::default()
            },
            motor_current_a: Some([0.12, -0.45]),
            ..Telemetry::default()
        };
        let line = format_status(&spi, "RT 40", 200);
        assert!(line.contains("  lost 3  I +0.12/-0.45 A  p99"), "{line}");
    }

    #[test]
    fn a_boards_currents_and_rates_show_and_every_width_still_fits() {
        let hil = Telemetry {
            identification: Some(Identification::Identified),
            board: Some(aero_bridge::rig::link::BoardReadings {
                motor_current_a: [0.25, -1.5],
                axis_rate_rad_s: [0.5, -12.25],
                gyro_rad_s: [0.0; 3],
            }),
            ..Telemetry::default()
        };
        let line = format_status(&hil, "RT 50", 200);
        assert!(line.contains("I +0.25/-1.50 A"), "{line}");
        assert!(line.contains("ω +0.50/-12.25 rad/s"), "{line}");
        for cols in 60..=200 {
            let line = format_status(&hil, "RT 50", cols);
            assert!(
                aero_bridge::ground::fit::width(&line) < cols,
                "{cols}: {line}"
            );
            assert!(line.contains('θ') && line.contains('ψ'), "{cols}: {line}");
        }
    }
}
