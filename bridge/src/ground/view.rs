//! What `watch` knows about the vehicle, folded from the messages it hears.

use std::collections::BTreeMap;
use std::time::Duration;

use mavlink::dialects::common::*;

use super::fields::{self, LoopView, rank};
use super::fit::{Field, fit};
use crate::mav::Identification;

/// The latest of everything the vehicle streams.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct VehicleView {
    pub armed: bool,
    /// `system_status` of the last HEARTBEAT (`MAV_STATE_*` as a number).
    pub system_status: Option<u8>,
    /// θ̂, ψ̂ and their rates from ATTITUDE (rad, rad/s).
    pub pitch: f32,
    pub yaw: f32,
    pub pitch_rate: f32,
    pub yaw_rate: f32,
    /// Whether an ATTITUDE has been heard (before it, the angles above are 0).
    pub has_attitude: bool,
    /// The vehicle's clock from ATTITUDE (ms since it started).
    pub time_boot_ms: Option<u32>,
    /// NAMED_VALUE_FLOAT by name (references, gains, voltages, estimator health).
    pub named: BTreeMap<String, f32>,
    /// From SYS_STATUS: rig-link drop rate (%) and error count.
    pub drop_rate_pct: f32,
    pub link_errors: u16,
    /// The identification verdict, from NAV_CONTROLLER_OUTPUT `wp_dist`.
    pub identification: Option<Identification>,
    pub last_text: Option<String>,
    pub heartbeats: u64,
    /// Two vehicles were heard on this system id (their frames interleave).
    pub two_vehicles: bool,
}

impl VehicleView {
    pub fn apply(&mut self, m: &MavMessage) {
        match m {
            MavMessage::HEARTBEAT(h) => {
                self.armed = h
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                self.system_status = Some(h.system_status as u8);
                self.heartbeats += 1;
            }
            MavMessage::ATTITUDE(a) => {
                self.pitch = a.pitch;
                self.yaw = a.yaw;
                self.pitch_rate = a.pitchspeed;
                self.yaw_rate = a.yawspeed;
                self.has_attitude = true;
                self.time_boot_ms = Some(a.time_boot_ms);
            }
            MavMessage::NAMED_VALUE_FLOAT(n) => {
                let b: &[u8; 10] = &n.name;
                let end = b.iter().position(|&c| c == 0).unwrap_or(10);
                self.named
                    .insert(String::from_utf8_lossy(&b[..end]).into_owned(), n.value);
            }
            MavMessage::NAV_CONTROLLER_OUTPUT(n) => {
                self.identification = Identification::from_code(n.wp_dist);
            }
            MavMessage::SYS_STATUS(s) => {
                self.drop_rate_pct = f32::from(s.drop_rate_comm) / 100.0;
                self.link_errors = s.errors_comm;
            }
            MavMessage::STATUSTEXT(t) => {
                let b: &[u8; 50] = &t.text;
                let end = b.iter().position(|&c| c == 0).unwrap_or(50);
                self.last_text = Some(String::from_utf8_lossy(&b[..end]).into_owned());
            }
            _ => {}
        }
    }

    fn state(&self) -> &'static str {
        match (self.armed, self.system_status) {
            (_, None) => "NO HEARTBEAT",
            (_, Some(5)) | (_, Some(6)) => "FAILSAFE",
            (true, _) => "ARMED",
            (false, _) => "DISARMED",
        }
    }

    /// One status line that fits `columns` ([`fit`]); `silent` is how long since
    /// the vehicle was last heard. A value not heard yet shows as `-`.
    pub fn line(&self, silent: Duration, columns: usize) -> String {
        fit(&self.fields(silent), columns)
    }

    fn fields(&self, silent: Duration) -> Vec<Field> {
        let n = |k: &str| self.named.get(k).copied();
        let attitude = |v: f32| self.has_attitude.then_some(v);
        let mut f = vec![fields::state(self.state())];
        if self.two_vehicles {
            f.push(Field::new(
                rank::ALERT,
                "TWO VEHICLES ON THIS ID",
                "2 VEHICLES",
            ));
        }
        if silent > Duration::from_millis(3500) {
            f.push(Field::new(
                rank::ALERT,
                format!("LINK LOST {:.1}s", silent.as_secs_f32()),
                format!("LOST {:.0}s", silent.as_secs_f32()),
            ));
        }
        f.extend(
            LoopView {
                t_s: self.time_boot_ms.map(|ms| f64::from(ms) / 1000.0),
                theta: attitude(self.pitch),
                theta_ref: n("THETA_REF"),
                psi: attitude(self.yaw),
                psi_ref: n("PSI_REF"),
                k_pp: n("KPP_HAT"),
                k_yy: n("KYY_HAT"),
                verdict: self.identification,
                volts: [n("V_PITCH"), n("V_YAW")],
            }
            .fields(),
        );
        // Link counters at 0 are detail; a drop or an error is worth a column.
        let troubled = self.drop_rate_pct > 0.0 || self.link_errors > 0;
        f.push(Field::new(
            if troubled { rank::COUNTS } else { rank::DETAIL },
            format!(
                "link drop {:.2}% err {}",
                self.drop_rate_pct, self.link_errors
            ),
            format!("drop {:.1}% err {}", self.drop_rate_pct, self.link_errors),
        ));
        let trp = n("EKF_TRP").map_or_else(|| "-".to_owned(), |x| format!("{x:.2e}"));
        f.push(Field::same(rank::DETAIL, format!("trP {trp}")));
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::types::CharArray;

    #[test]
    fn the_line_names_the_verdict_from_nav_controller_output() {
        let mut v = VehicleView::default();
        assert!(v.line(Duration::ZERO, 200).contains("id -"));
        for (code, name) in [(1, "identified"), (2, "lost"), (0, "learning")] {
            v.apply(&MavMessage::NAV_CONTROLLER_OUTPUT(
                NAV_CONTROLLER_OUTPUT_DATA {
                    wp_dist: code,
                    ..Default::default()
                },
            ));
            assert!(
                v.line(Duration::ZERO, 200).contains(&format!("id {name}")),
                "{code}"
            );
        }
        v.apply(&MavMessage::NAV_CONTROLLER_OUTPUT(
            NAV_CONTROLLER_OUTPUT_DATA {
                wp_dist: 9,
                ..Default::default()
            },
        ));
        assert_eq!(v.identification, None);
    }

    #[test]
    fn from_60_columns_the_gains_and_verdict_are_on_the_line() {
        let mut v = VehicleView::default();
        v.apply(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
            system_status: MavState::MAV_STATE_ACTIVE,
            ..Default::default()
        }));
        v.apply(&MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: 42_000,
            pitch: 0.1,
            yaw: -0.3,
            ..Default::default()
        }));
        for (name, value) in [
            ("THETA_REF", 0.1),
            ("PSI_REF", -0.3),
            ("KPP_HAT", 0.0125),
            ("KYY_HAT", 0.0148),
            ("V_PITCH", 1.25),
            ("V_YAW", -0.5),
            ("EKF_TRP", 1e-3),
        ] {
            v.apply(&MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                name: CharArray::from(name),
                value,
                ..Default::default()
            }));
        }
        v.apply(&MavMessage::NAV_CONTROLLER_OUTPUT(
            NAV_CONTROLLER_OUTPUT_DATA {
                wp_dist: Identification::Identified.code().into(),
                ..Default::default()
            },
        ));
        for cols in 40..=200 {
            let line = v.line(Duration::ZERO, cols);
            assert!(super::super::fit::width(&line) < cols, "{cols}: {line}");
            assert!(line.starts_with("ARMED "), "{cols}: {line}");
            if cols < 60 {
                continue;
            }
            for want in ["θ", "+5.7", "ψ", "-17.", "0.0125", "0.0148", "identified"] {
                assert!(line.contains(want), "{cols}: no {want:?} in {line}");
            }
            let time = line.contains("42s") || line.contains("42.0s");
            let volts = line.contains("V+1.2/-0.5") || line.contains("V  +1.25  -0.50");
            assert!(
                !time || volts,
                "{cols}: the time kept over the voltages: {line}"
            );
        }
        // A lost link is said first, and the gains stay at 60.
        let lost = v.line(Duration::from_secs(5), 60);
        assert!(
            lost.contains("LOST 5s") && lost.contains("0.0125"),
            "{lost}"
        );
    }
}
