//! What `watch` knows about the vehicle, folded from the messages it hears.

use std::collections::BTreeMap;
use std::time::Duration;

use mavlink::dialects::common::*;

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
    /// NAMED_VALUE_FLOAT by name (references, gains, voltages, estimator health).
    pub named: BTreeMap<String, f32>,
    /// From SYS_STATUS: rig-link drop rate (%) and error count.
    pub drop_rate_pct: f32,
    pub link_errors: u16,
    /// The identification verdict, from NAV_CONTROLLER_OUTPUT `wp_dist`.
    pub identification: Option<Identification>,
    pub last_text: Option<String>,
    pub heartbeats: u64,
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

    /// One status line; `silent` is how long since the vehicle was last heard.
    pub fn line(&self, silent: Duration) -> String {
        let deg = |r: f32| r.to_degrees();
        let n = |k: &str| self.named.get(k).copied().unwrap_or(f32::NAN);
        let lost = if silent > Duration::from_millis(3500) {
            format!(" LINK LOST {:.1}s", silent.as_secs_f32())
        } else {
            String::new()
        };
        let id = self.identification.map_or("-", Identification::name);
        format!(
            "{:<8} theta {:+7.2}° (ref {:+7.2}°) psi {:+7.2}° (ref {:+7.2}°) \
             kpp {:.4} kyy {:.4} id {id:<10} Vp {:+5.2} Vy {:+5.2} trP {:.2e} link drop {:.2}% err {}{}",
            self.state(),
            deg(self.pitch),
            deg(n("THETA_REF")),
            deg(self.yaw),
            deg(n("PSI_REF")),
            n("KPP_HAT"),
            n("KYY_HAT"),
            n("V_PITCH"),
            n("V_YAW"),
            n("EKF_TRP"),
            self.drop_rate_pct,
            self.link_errors,
            lost
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_line_names_the_verdict_from_nav_controller_output() {
        let mut v = VehicleView::default();
        assert!(v.line(Duration::ZERO).contains("id -"));
        for (code, name) in [(1, "identified"), (2, "lost"), (0, "learning")] {
            v.apply(&MavMessage::NAV_CONTROLLER_OUTPUT(
                NAV_CONTROLLER_OUTPUT_DATA {
                    wp_dist: code,
                    ..Default::default()
                },
            ));
            assert!(
                v.line(Duration::ZERO).contains(&format!("id {name}")),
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
}
