//! The live one-line status `aero run` shows on a terminal, fed by the same
//! snapshots as MAVLink (so printing can never slow the loop).

use std::io::Write;
use std::time::Duration;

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
    let deg = |r: f32| r.to_degrees();
    let mut f = vec![Field::same(0, state)];
    // The angles after it are the last known: say so beside the state.
    if t.stale {
        f.push(Field::new(0, "NO SAMPLES", "NO SMPL"));
    }
    if !realtime.is_empty() {
        f.push(Field::same(10, realtime));
    }
    f.push(Field::new(
        4,
        format!("t {:7.1}s", t.t_s),
        format!("{:.0}s", t.t_s),
    ));
    f.push(Field::new(
        1,
        format!("θ {:+7.2}° (ref {:+7.2}°)", deg(t.theta), deg(t.theta_ref)),
        format!("θ{:+6.1}/{:+6.1}", deg(t.theta), deg(t.theta_ref)),
    ));
    f.push(Field::new(
        2,
        format!("ψ {:+7.2}° (ref {:+7.2}°)", deg(t.psi), deg(t.psi_ref)),
        format!("ψ{:+6.1}/{:+6.1}", deg(t.psi), deg(t.psi_ref)),
    ));
    // The identification verdict ("id lost" apart from "lost N" samples), padded
    // to its longest form so the line holds still.
    if let Some(i) = t.identification {
        f.push(Field::new(
            3,
            format!("id {:<10}", i.name()),
            format!("{:<10}", i.name()),
        ));
    }
    f.push(Field::new(
        5,
        format!("V {:+6.2} {:+6.2}", t.vp, t.vy),
        format!("V{:+.1}/{:+.1}", t.vp, t.vy),
    ));
    // Only where there is something to show: lost samples (on SPI, missed deadlines
    // and unanswered transactions) and the currents of links that carry them.
    if t.link.drops > 0 {
        f.push(Field::same(6, format!("lost {}", t.link.drops)));
    }
    f.push(Field::new(
        7,
        format!("k̂pp {:.5} k̂yy {:.5}", t.kpp_hat, t.kyy_hat),
        format!("k {:.4}/{:.4}", t.kpp_hat, t.kyy_hat),
    ));
    // Amperes, the SPI panel's or a HIL board's.
    if let Some([p, y]) = t.motor_current_a.or(t.board.map(|b| b.motor_current_a)) {
        f.push(Field::new(
            8,
            format!("I {p:+.2}/{y:+.2} A"),
            format!("I{p:+.1}/{y:+.1}"),
        ));
    }
    if let Some(b) = t.board {
        // The tachometers' rates: the estimates' check at a glance, dropped first.
        let [rp, ry] = b.axis_rate_rad_s;
        f.push(Field::new(
            10,
            format!("ω {rp:+.2}/{ry:+.2} rad/s"),
            format!("ω{rp:+.1}/{ry:+.1}"),
        ));
    }
    f.push(Field::new(
        9,
        format!("p99 {:.1} µs", t.loop_p99_us),
        format!("p99 {:.0}µs", t.loop_p99_us),
    ));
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
    /// `--no-save` without `--config`: the defaults, nothing written.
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
        ParamSource::Defaults => "parameters the defaults (--no-save: nothing is written)".into(),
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

    #[test]
    fn every_width_from_60_fits_and_keeps_the_state_and_angles() {
        let t = Telemetry {
            identification: Some(Identification::Identified),
            motor_current_a: Some([0.12, -0.45]),
            ..Telemetry::default()
        };
        for cols in 60..=200 {
            let line = format_status(&t, "RT 50", cols);
            assert!(
                aero_bridge::ground::fit::width(&line) < cols,
                "{cols}: {line}"
            );
            assert!(line.starts_with("ARMED") || line.starts_with("DISARMED"));
            assert!(line.contains('θ') && line.contains('ψ'), "{cols}: {line}");
        }
        assert!(format_status(&t, "RT 50", 80).contains("identified"));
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
        assert!(line.contains("  lost 3  k̂pp"), "{line}");
        assert!(line.contains("  I +0.12/-0.45 A  p99"), "{line}");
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
