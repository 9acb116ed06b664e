//! The live one-line status `aero run` shows on a terminal, fed by the same
//! snapshots as MAVLink (so printing can never slow the loop).

use std::io::Write;
use std::time::Duration;

use aero_bridge::mav::{Telemetry, VehicleState};
use tokio::sync::watch;

/// `realtime` is the scheduling tag (`RT 50`, `no RT`, or empty when not asked for).
pub fn format_status(t: &Telemetry, realtime: &str) -> String {
    let state = match t.state {
        VehicleState::Disarmed => "DISARMED",
        VehicleState::Armed => "ARMED   ",
        VehicleState::Failsafe => "FAILSAFE",
    };
    let sep = if realtime.is_empty() { "" } else { " " };
    // The identification verdict ("id lost" apart from "lost N" samples), padded
    // to its longest form so the line holds still.
    let id = t
        .identification
        .map_or(String::new(), |i| format!("id {}", i.name()));
    let mut line = format!(
        "{state}{sep}{realtime} t {:7.1}s  θ {:+7.4} (ref {:+7.4})  ψ {:+7.4} (ref {:+7.4}) rad  k̂pp {:.5} k̂yy {:.5} {id:<13}  V {:+6.2} {:+6.2}  p99 {:.1} µs",
        t.t_s,
        t.theta,
        t.theta_ref,
        t.psi,
        t.psi_ref,
        t.kpp_hat,
        t.kyy_hat,
        t.vp,
        t.vy,
        t.loop_p99_us
    );
    // Only where there is something to show: lost samples (on SPI, missed deadlines
    // and unanswered transactions) and the currents of links that carry them.
    if t.link.drops > 0 {
        line.push_str(&format!("  lost {}", t.link.drops));
    }
    if let Some([p, y]) = t.motor_current_raw {
        line.push_str(&format!("  I {p}/{y}"));
    }
    line
}

/// Redraws the status line five times a second until aborted.
pub async fn status_line(mut rx: watch::Receiver<Telemetry>, realtime: String) {
    let mut tick = tokio::time::interval(Duration::from_millis(200));
    loop {
        tick.tick().await;
        let t = *rx.borrow_and_update();
        let mut err = std::io::stderr().lock();
        let _ = write!(err, "\r\x1b[2K{}", format_status(&t, &realtime));
        let _ = err.flush();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use aero_bridge::mav::{Identification, RigLinkHealth};

    #[test]
    fn the_line_shows_the_identification_verdict() {
        let mut t = Telemetry::default();
        assert!(!format_status(&t, "").contains("lost"));
        t.identification = Some(Identification::Lost);
        assert!(format_status(&t, "RT 50").contains(" lost "));
        t.identification = Some(Identification::Identified);
        assert!(format_status(&t, "").contains(" identified "));
    }

    #[test]
    fn lost_samples_and_currents_show_only_where_there_are_some() {
        let plain = format_status(&Telemetry::default(), "");
        assert!(!plain.contains("lost") && !plain.contains(" I "), "{plain}");
        let spi = Telemetry {
            link: RigLinkHealth {
                drops: 3,
                ..RigLinkHealth::default()
            },
            motor_current_raw: Some([120, 45]),
            ..Telemetry::default()
        };
        let line = format_status(&spi, "RT 40");
        assert!(line.ends_with("  lost 3  I 120/45"), "{line}");
    }
}
