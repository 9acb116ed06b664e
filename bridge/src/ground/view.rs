//! What `watch` knows about the vehicle, folded from the messages it hears.

use std::collections::BTreeMap;
use std::time::Duration;

use mavlink::dialects::common::*;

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
        // Angles in degrees, as `aero run`'s status line shows them.
        let deg = |v: Option<f32>, width: usize, digits: usize| match v {
            Some(r) => format!("{:+width$.digits$}°", r.to_degrees()),
            None => format!("{:>width$} ", "-"),
        };
        let num = |v: Option<f32>, f: &dyn Fn(f32) -> String| v.map_or("-".to_owned(), f);
        let attitude = |v: f32| self.has_attitude.then_some(v);
        let mut f = vec![Field::same(0, format!("{:<8}", self.state()))];
        if self.two_vehicles {
            f.push(Field::new(1, "TWO VEHICLES ON THIS ID", "2 VEHICLES"));
        }
        if silent > Duration::from_millis(3500) {
            f.push(Field::new(
                1,
                format!("LINK LOST {:.1}s", silent.as_secs_f32()),
                format!("LOST {:.0}s", silent.as_secs_f32()),
            ));
        }
        f.push(Field::new(
            2,
            format!(
                "θ {} (ref {})",
                deg(attitude(self.pitch), 7, 2),
                deg(n("THETA_REF"), 7, 2)
            ),
            format!(
                "θ{}/{}",
                deg(attitude(self.pitch), 6, 1),
                deg(n("THETA_REF"), 6, 1)
            ),
        ));
        f.push(Field::new(
            3,
            format!(
                "ψ {} (ref {})",
                deg(attitude(self.yaw), 7, 2),
                deg(n("PSI_REF"), 7, 2)
            ),
            format!(
                "ψ{}/{}",
                deg(attitude(self.yaw), 6, 1),
                deg(n("PSI_REF"), 6, 1)
            ),
        ));
        let id = self.identification.map_or("-", Identification::name);
        f.push(Field::new(4, format!("id {id:<10}"), format!("{id:<10}")));
        let volts = |v: Option<f32>| num(v, &|x| format!("{x:+5.2}"));
        f.push(Field::new(
            5,
            format!("V {} {}", volts(n("V_PITCH")), volts(n("V_YAW"))),
            format!("V{}/{}", volts(n("V_PITCH")), volts(n("V_YAW"))),
        ));
        let gain = |v: Option<f32>| num(v, &|x| format!("{x:.4}"));
        f.push(Field::new(
            6,
            format!("kpp {} kyy {}", gain(n("KPP_HAT")), gain(n("KYY_HAT"))),
            format!("k {}/{}", gain(n("KPP_HAT")), gain(n("KYY_HAT"))),
        ));
        f.push(Field::new(
            7,
            format!(
                "link drop {:.2}% err {}",
                self.drop_rate_pct, self.link_errors
            ),
            format!("drop {:.1}% err {}", self.drop_rate_pct, self.link_errors),
        ));
        f.push(Field::same(
            8,
            format!("trP {}", num(n("EKF_TRP"), &|x| format!("{x:.2e}"))),
        ));
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
