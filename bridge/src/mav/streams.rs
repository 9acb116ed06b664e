//! The periodic streams and the messages they carry.

use std::time::Duration;

use mavlink::dialects::common::*;
use mavlink::types::CharArray;
use tokio::time::Instant;

use super::config::StreamRates;
pub use super::rates::{MAX_HEARTBEAT_INTERVAL_S, MAX_RATE_HZ, MIN_RATE_HZ, rate_ok};
use super::telemetry::{Telemetry, VehicleState};

/// MAVLink message ids of the streams, in [`Stream`] order.
pub(crate) const HEARTBEAT_ID: u32 = 0;
pub(crate) const SYS_STATUS_ID: u32 = 1;
pub(crate) const SYSTEM_TIME_ID: u32 = 2;
pub(crate) const PARAM_VALUE_ID: u32 = 22;
pub(crate) const ATTITUDE_ID: u32 = 30;
pub(crate) const NAV_CONTROLLER_OUTPUT_ID: u32 = 62;
pub(crate) const AUTOPILOT_VERSION_ID: u32 = 148;
pub(crate) const MESSAGE_INTERVAL_ID: u32 = 244;
pub(crate) const NAMED_VALUE_FLOAT_ID: u32 = 251;
pub(crate) const PROTOCOL_VERSION_ID: u32 = 300;
pub(crate) const AVAILABLE_MODES_ID: u32 = 435;
pub(crate) const CURRENT_MODE_ID: u32 = 436;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Stream {
    Heartbeat,
    Attitude,
    /// The NAMED_VALUE_FLOAT group and the one chartable NAV_CONTROLLER_OUTPUT.
    NamedValues,
    SysStatus,
    SystemTime,
    CurrentMode,
}

const N: usize = 6;
const ALL: [Stream; N] = [
    Stream::Heartbeat,
    Stream::Attitude,
    Stream::NamedValues,
    Stream::SysStatus,
    Stream::SystemTime,
    Stream::CurrentMode,
];

impl Stream {
    pub(crate) fn from_msg_id(id: u32) -> Option<Self> {
        match id {
            HEARTBEAT_ID => Some(Self::Heartbeat),
            ATTITUDE_ID => Some(Self::Attitude),
            NAMED_VALUE_FLOAT_ID | NAV_CONTROLLER_OUTPUT_ID => Some(Self::NamedValues),
            SYS_STATUS_ID => Some(Self::SysStatus),
            SYSTEM_TIME_ID => Some(Self::SystemTime),
            CURRENT_MODE_ID => Some(Self::CurrentMode),
            _ => None,
        }
    }
}

/// A stream's period; `None` when it is off (or its rate is not one [`rate_ok`] takes:
/// never a panic, whatever reached here).
fn period(hz: f32) -> Option<Duration> {
    (hz > 0.0 && rate_ok(hz)).then(|| Duration::from_secs_f32(1.0 / hz))
}

/// When each stream is next due. Deadlines advance by whole periods so the mean rate
/// holds, but never fall more than one period behind (no bursts after a stall).
pub(crate) struct Scheduler {
    defaults: [Option<Duration>; N],
    periods: [Option<Duration>; N],
    due: [Instant; N],
}

/// Outcome of a SET_MESSAGE_INTERVAL request.
#[derive(Debug, PartialEq)]
pub(crate) enum IntervalChange {
    Done,
    Unknown,
    Refused(String),
}

impl Scheduler {
    pub(crate) fn new(rates: &StreamRates, now: Instant) -> Self {
        let defaults = [
            period(rates.heartbeat_hz),
            period(rates.attitude_hz),
            period(rates.named_values_hz),
            period(rates.sys_status_hz),
            period(rates.system_time_hz),
            period(rates.current_mode_hz),
        ];
        Self {
            defaults,
            periods: defaults,
            due: [now; N],
        }
    }

    pub(crate) fn next_due(&self) -> Option<Instant> {
        (0..N)
            .filter(|&i| self.periods[i].is_some())
            .map(|i| self.due[i])
            .min()
    }

    /// Streams due at `now`, with their deadlines moved on.
    pub(crate) fn take_due(&mut self, now: Instant) -> impl Iterator<Item = Stream> + use<> {
        let mut out = Vec::with_capacity(N);
        for (i, s) in ALL.iter().enumerate() {
            if let Some(p) = self.periods[i]
                && self.due[i] <= now
            {
                self.due[i] += p;
                if self.due[i] < now {
                    self.due[i] = now + p;
                }
                out.push(*s);
            }
        }
        out.into_iter()
    }

    /// Interval in µs as MESSAGE_INTERVAL reports it: -1 disabled, 0 unknown id.
    pub(crate) fn interval_us(&self, msg_id: u32) -> i32 {
        match Stream::from_msg_id(msg_id) {
            Some(s) => self.periods[s as usize].map_or(-1, |p| p.as_micros() as i32),
            None => 0,
        }
    }

    /// `MAV_CMD_SET_MESSAGE_INTERVAL`: `interval_us` -1 disables, 0 restores the default.
    pub(crate) fn set_interval(
        &mut self,
        msg_id: u32,
        interval_us: f32,
        now: Instant,
    ) -> IntervalChange {
        let Some(s) = Stream::from_msg_id(msg_id) else {
            return IntervalChange::Unknown;
        };
        let i = s as usize;
        let min_us = 1e6 / MAX_RATE_HZ;
        let new = if interval_us == -1.0 {
            if s == Stream::Heartbeat {
                return IntervalChange::Refused("HEARTBEAT cannot be disabled".into());
            }
            None
        } else if interval_us == 0.0 {
            self.defaults[i]
        } else if s == Stream::Heartbeat && interval_us > MAX_HEARTBEAT_INTERVAL_S * 1e6 {
            return IntervalChange::Refused(format!(
                "HEARTBEAT interval {interval_us} us over {} us: ground stations would lose the link",
                MAX_HEARTBEAT_INTERVAL_S * 1e6
            ));
        } else if interval_us.is_finite() && interval_us >= min_us && interval_us <= 60e6 {
            Some(Duration::from_micros(interval_us as u64))
        } else {
            return IntervalChange::Refused(format!(
                "interval {interval_us} us outside {min_us}..60000000"
            ));
        };
        if s == Stream::Heartbeat && new.is_none() {
            return IntervalChange::Refused("HEARTBEAT cannot be disabled".into());
        }
        self.periods[i] = new;
        self.due[i] = now;
        IntervalChange::Done
    }
}

pub(crate) fn time_boot_ms(t: &Telemetry) -> u32 {
    if t.t_s.is_finite() && t.t_s > 0.0 {
        (t.t_s * 1000.0).min(u32::MAX as f64) as u32
    } else {
        0
    }
}

pub(crate) fn heartbeat(t: &Telemetry) -> MavMessage {
    let (armed, status) = match t.state {
        VehicleState::Disarmed => (false, MavState::MAV_STATE_STANDBY),
        VehicleState::Armed => (true, MavState::MAV_STATE_ACTIVE),
        VehicleState::Failsafe => (false, MavState::MAV_STATE_CRITICAL),
    };
    let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if armed {
        base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: TRACK_MODE,
        mavtype: MavType::MAV_TYPE_GENERIC,
        autopilot: MavAutopilot::MAV_AUTOPILOT_GENERIC,
        base_mode,
        system_status: status,
        mavlink_version: 3,
    })
}

fn wrap_pi(a: f32) -> f32 {
    if !a.is_finite() {
        return a;
    }
    let two_pi = std::f32::consts::TAU;
    let w = (a + std::f32::consts::PI).rem_euclid(two_pi) - std::f32::consts::PI;
    if w < -std::f32::consts::PI {
        w + two_pi
    } else {
        w
    }
}

pub(crate) fn attitude(t: &Telemetry) -> MavMessage {
    MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms: time_boot_ms(t),
        roll: 0.0,
        pitch: t.theta,
        yaw: wrap_pi(t.psi),
        rollspeed: 0.0,
        pitchspeed: t.theta_dot,
        yawspeed: t.psi_dot,
    })
}

/// The one mode (`custom_mode`): track the configured references. Armed or not and
/// failsafe are the HEARTBEAT's armed bit and `system_status`, not modes.
pub(crate) const TRACK_MODE: u32 = 0;
const TRACK_MODE_NAME: &str = "Track";

/// AVAILABLE_MODES for mode `index` (1-based; 0 is "all", answered by the caller).
pub(crate) fn available_mode(index: u8) -> Option<MavMessage> {
    (index == 1).then(|| {
        MavMessage::AVAILABLE_MODES(AVAILABLE_MODES_DATA {
            custom_mode: TRACK_MODE,
            properties: MavModeProperty::MAV_MODE_PROPERTY_NOT_USER_SELECTABLE,
            number_modes: 1,
            mode_index: 1,
            standard_mode: MavStandardMode::MAV_STANDARD_MODE_NON_STANDARD,
            mode_name: CharArray::from(TRACK_MODE_NAME),
        })
    })
}

/// The mode `t` is in (there is one; armed and failsafe are not modes).
pub(crate) fn custom_mode(_t: &Telemetry) -> u32 {
    TRACK_MODE
}

pub(crate) fn current_mode() -> MavMessage {
    MavMessage::CURRENT_MODE(CURRENT_MODE_DATA {
        custom_mode: TRACK_MODE,
        intended_custom_mode: TRACK_MODE,
        standard_mode: MavStandardMode::MAV_STANDARD_MODE_NON_STANDARD,
    })
}

/// MAVLink 2 only, as the version handshake says: signing needs it. Deprecated in
/// the spec, but QGC 4.x asks for it first and drops to MAVLink 1 without an answer.
#[allow(deprecated)]
pub(crate) fn protocol_version() -> MavMessage {
    MavMessage::PROTOCOL_VERSION(PROTOCOL_VERSION_DATA {
        version: 200,
        min_version: 200,
        max_version: 200,
        spec_version_hash: [0; 8],
        library_version_hash: [0; 8],
    })
}

pub(crate) fn system_time(t: &Telemetry) -> MavMessage {
    let unix_us = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros().min(u128::from(u64::MAX)) as u64);
    MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
        time_unix_usec: unix_us,
        time_boot_ms: time_boot_ms(t),
    })
}

/// References, gains, voltages and the identification verdict in one message, so
/// that QGC's MAVLink Inspector (which keys by message id) can chart them
/// together; the mapping is in `docs/mavlink.md`.
pub(crate) fn tracking(t: &Telemetry) -> MavMessage {
    let centivolts = |v: f32| (v * 100.0).round().clamp(-32768.0, 32767.0) as i16;
    MavMessage::NAV_CONTROLLER_OUTPUT(NAV_CONTROLLER_OUTPUT_DATA {
        nav_roll: t.psi_ref,
        nav_pitch: t.theta_ref,
        alt_error: t.kpp_hat,
        aspd_error: t.kyy_hat,
        xtrack_error: t.ekf_trace_p,
        nav_bearing: centivolts(t.vp),
        target_bearing: centivolts(t.vy),
        // The verdict's code; 0 (learning) when the daemon reports none.
        wp_dist: t.identification.map_or(0, |i| u16::from(i.code())),
    })
}

/// The NAMED_VALUE_FLOAT names (≤ 10 chars), documented in `docs/mavlink.md`.
pub const NAMED_VALUES: [&str; 8] = [
    "THETA_REF",
    "PSI_REF",
    "KPP_HAT",
    "KYY_HAT",
    "V_PITCH",
    "V_YAW",
    "EKF_TRP",
    "LOOP_P99",
];

pub(crate) fn named_values(t: &Telemetry) -> [MavMessage; 8] {
    let values = [
        t.theta_ref,
        t.psi_ref,
        t.kpp_hat,
        t.kyy_hat,
        t.vp,
        t.vy,
        t.ekf_trace_p,
        t.loop_p99_us,
    ];
    named(t, NAMED_VALUES, values)
}

/// NAMED_VALUE_FLOATs of `values` under `names`, stamped with `t`'s time.
fn named<const N: usize>(t: &Telemetry, names: [&str; N], values: [f32; N]) -> [MavMessage; N] {
    let ms = time_boot_ms(t);
    std::array::from_fn(|i| {
        MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
            time_boot_ms: ms,
            value: values[i],
            name: CharArray::from(names[i]),
        })
    })
}

/// The named value sent instead of every sample-derived message (ATTITUDE,
/// NAV_CONTROLLER_OUTPUT, [`NAMED_VALUES`], currents, SCALED_IMU) while no sample
/// comes ([`Telemetry::stale`]): value 1, stamped with the daemon's time.
pub const STALE_VALUE: &str = "STALE";

pub(crate) fn stale_value(t: &Telemetry) -> MavMessage {
    let [m] = named(t, [STALE_VALUE], [1.0]);
    m
}

/// The named values sent beside [`NAMED_VALUES`] on links that carry motor currents
/// (A, pitch motor then yaw motor): the SPI panel's; a HIL board's among
/// [`BOARD_VALUES`].
pub const CURRENT_VALUES: [&str; 2] = ["I_PITCH_A", "I_YAW_A"];

pub(crate) fn motor_currents(t: &Telemetry) -> Option<[MavMessage; 2]> {
    let amps = t.motor_current_a?;
    Some(named(t, CURRENT_VALUES, amps.map(|a| a as f32)))
}

/// The named values sent beside [`NAMED_VALUES`] on a HIL board: motor currents
/// (A) and the tachometers' axis rates (rad/s), pitch then yaw.
pub const BOARD_VALUES: [&str; 4] = [CURRENT_VALUES[0], CURRENT_VALUES[1], "RATE_P", "RATE_Y"];

pub(crate) fn board_values(t: &Telemetry) -> Option<[MavMessage; 4]> {
    let b = t.board?;
    let [ip, iy] = b.motor_current_a;
    let [rp, ry] = b.axis_rate_rad_s;
    Some(named(t, BOARD_VALUES, [ip, iy, rp, ry].map(|v| v as f32)))
}

/// The board's gyro as SCALED_IMU (mrad/s, the board's axes; no accelerometer or
/// magnetometer: zeros, as the message allows), on a HIL board only.
pub(crate) fn scaled_imu(t: &Telemetry) -> Option<MavMessage> {
    let b = t.board?;
    let mrad = |w: f64| {
        (w * 1000.0)
            .round()
            .clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
    };
    let [x, y, z] = b.gyro_rad_s;
    Some(MavMessage::SCALED_IMU(SCALED_IMU_DATA {
        time_boot_ms: time_boot_ms(t),
        xgyro: mrad(x),
        ygyro: mrad(y),
        zgyro: mrad(z),
        ..SCALED_IMU_DATA::default()
    }))
}

/// Rig-link counters at the previous SYS_STATUS, to turn totals into a drop rate.
#[derive(Default)]
pub(crate) struct LinkRate {
    last: super::telemetry::RigLinkHealth,
}

fn sat16(x: u64) -> u16 {
    x.min(u64::from(u16::MAX)) as u16
}

impl LinkRate {
    pub(crate) fn sys_status(&mut self, t: &Telemetry, garbage_datagrams: u64) -> MavMessage {
        let l = &t.link;
        let d_in = l.frames_in.saturating_sub(self.last.frames_in);
        let d_bad =
            l.errors().saturating_sub(self.last.errors()) + l.drops.saturating_sub(self.last.drops);
        self.last = *l;
        let expected = d_in + d_bad;
        // drop_rate_comm is in centi-percent: lost or corrupted / expected since last time.
        let drop_rate = (d_bad * 10_000)
            .checked_div(expected)
            .map_or(0, |r| r.min(10_000) as u16);
        let load = if t.loop_period_us > 0.0 && t.loop_p99_us.is_finite() {
            ((t.loop_p99_us / t.loop_period_us) * 1000.0).clamp(0.0, 1000.0) as u16
        } else {
            0
        };
        // Spelled out: the generated bitflags' Default is their first flag, not empty.
        // No sensor is present; those absent are reported healthy, as PX4 does, so
        // that clients do not read "not healthy" as a failure (MAVProxy announces
        // "fence breach" for a clear GEOFENCE health bit).
        let none = MavSysStatusSensor::empty();
        let none_ext = MavSysStatusSensorExtended::empty();
        MavMessage::SYS_STATUS(SYS_STATUS_DATA {
            onboard_control_sensors_present: none,
            onboard_control_sensors_enabled: none,
            onboard_control_sensors_health: MavSysStatusSensor::all(),
            onboard_control_sensors_present_extended: none_ext,
            onboard_control_sensors_enabled_extended: none_ext,
            onboard_control_sensors_health_extended: MavSysStatusSensorExtended::all(),
            load,
            voltage_battery: u16::MAX,
            current_battery: -1,
            battery_remaining: -1,
            drop_rate_comm: drop_rate,
            errors_comm: sat16(l.errors()),
            errors_count1: sat16(l.crc_errors),
            errors_count2: sat16(l.framing_errors),
            errors_count3: sat16(l.drops),
            errors_count4: sat16(garbage_datagrams),
        })
    }
}

/// `uid` is 0 (unknown) or a real device id: ground stations key caches by it.
pub(crate) fn autopilot_version(uid: u64) -> MavMessage {
    let v = |s: &str| s.parse::<u32>().unwrap_or(0);
    let sw = (v(env!("CARGO_PKG_VERSION_MAJOR")) << 24)
        | (v(env!("CARGO_PKG_VERSION_MINOR")) << 16)
        | (v(env!("CARGO_PKG_VERSION_PATCH")) << 8)
        | 0xFF; // FIRMWARE_VERSION_TYPE_OFFICIAL
    MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
        capabilities: MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
        uid,
        flight_sw_version: sw,
        ..Default::default()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_period_never_panics_whatever_the_rate() {
        for hz in [
            1e-30,
            0.005,
            -1.0,
            f32::NAN,
            f32::INFINITY,
            f32::MIN_POSITIVE,
            0.0,
            500.0,
        ] {
            assert_eq!(period(hz), None, "{hz}");
        }
        let near = |p: Option<Duration>, s: f64| {
            p.is_some_and(|p| (p.as_secs_f64() / s - 1.0).abs() < 1e-6)
        };
        assert!(near(period(MIN_RATE_HZ), 100.0) && near(period(MAX_RATE_HZ), 0.005));
        assert!(rate_ok(0.0) && rate_ok(MIN_RATE_HZ) && rate_ok(MAX_RATE_HZ));
        assert!(!rate_ok(f32::NAN) && !rate_ok(0.005) && !rate_ok(201.0));
    }

    #[test]
    fn heartbeat_reflects_state() {
        let mut t = Telemetry::default();
        let MavMessage::HEARTBEAT(h) = heartbeat(&t) else {
            panic!()
        };
        assert!(
            !h.base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
        );
        assert_eq!(h.system_status, MavState::MAV_STATE_STANDBY);
        t.state = VehicleState::Armed;
        let MavMessage::HEARTBEAT(h) = heartbeat(&t) else {
            panic!()
        };
        assert_eq!(h.base_mode.bits() & 128, 128);
        assert_eq!(h.system_status, MavState::MAV_STATE_ACTIVE);
        t.state = VehicleState::Failsafe;
        let MavMessage::HEARTBEAT(h) = heartbeat(&t) else {
            panic!()
        };
        assert_eq!(h.base_mode.bits() & 128, 0);
        assert_eq!(h.system_status, MavState::MAV_STATE_CRITICAL);
    }

    #[test]
    fn names_fit_ten_chars_and_yaw_wraps() {
        assert!(NAMED_VALUES.iter().all(|n| n.len() <= 10));
        assert!(
            (wrap_pi(3.0 * std::f32::consts::PI) - std::f32::consts::PI).abs() < 1e-5
                || (wrap_pi(3.0 * std::f32::consts::PI) + std::f32::consts::PI).abs() < 1e-5
        );
        assert!((wrap_pi(0.5) - 0.5).abs() < 1e-6);
        assert!((wrap_pi(-0.5 - std::f32::consts::TAU) + 0.5).abs() < 1e-5);
    }

    fn names_and_values(msgs: &[MavMessage]) -> Vec<(String, f32)> {
        msgs.iter()
            .map(|m| match m {
                MavMessage::NAMED_VALUE_FLOAT(v) => (v.name.to_str().unwrap().to_string(), v.value),
                other => panic!("{other:?}"),
            })
            .collect()
    }

    #[test]
    fn motor_currents_are_sent_only_where_the_link_carries_them() {
        assert!(motor_currents(&Telemetry::default()).is_none());
        let t = Telemetry {
            motor_current_a: Some([0.125, -0.5]),
            ..Telemetry::default()
        };
        let got = names_and_values(&motor_currents(&t).unwrap());
        assert_eq!(
            got,
            [
                ("I_PITCH_A".to_string(), 0.125),
                ("I_YAW_A".to_string(), -0.5)
            ]
        );
    }

    #[test]
    fn a_boards_currents_rates_and_gyro_are_sent_only_where_there_is_a_board() {
        assert!(board_values(&Telemetry::default()).is_none());
        assert!(scaled_imu(&Telemetry::default()).is_none());
        let t = Telemetry {
            board: Some(crate::rig::link::BoardReadings {
                motor_current_a: [0.25, -0.5],
                axis_rate_rad_s: [1.5, -2.0],
                gyro_rad_s: [0.1, -0.2, 40.0],
            }),
            ..Telemetry::default()
        };
        let got = names_and_values(&board_values(&t).unwrap());
        let want: Vec<(String, f32)> = BOARD_VALUES
            .iter()
            .map(|n| n.to_string())
            .zip([0.25, -0.5, 1.5, -2.0])
            .collect();
        assert_eq!(got, want);
        let Some(MavMessage::SCALED_IMU(imu)) = scaled_imu(&t) else {
            panic!("no SCALED_IMU");
        };
        // mrad/s; 40 rad/s is past an i16 of mrad/s and is held at its end.
        assert_eq!((imu.xgyro, imu.ygyro, imu.zgyro), (100, -200, i16::MAX));
    }

    #[test]
    fn absent_sensors_are_healthy() {
        let MavMessage::SYS_STATUS(s) = LinkRate::default().sys_status(&Telemetry::default(), 0)
        else {
            panic!()
        };
        assert!(s.onboard_control_sensors_present.is_empty());
        assert!(
            s.onboard_control_sensors_health
                .contains(MavSysStatusSensor::MAV_SYS_STATUS_GEOFENCE)
        );
    }

    #[test]
    fn drop_rate_is_from_deltas() {
        let mut r = LinkRate::default();
        let mut t = Telemetry::default();
        t.link.frames_in = 900;
        t.link.drops = 100;
        let MavMessage::SYS_STATUS(s) = r.sys_status(&t, 0) else {
            panic!()
        };
        assert_eq!(s.drop_rate_comm, 1000);
        t.link.frames_in = 1900;
        let MavMessage::SYS_STATUS(s) = r.sys_status(&t, 0) else {
            panic!()
        };
        assert_eq!(s.drop_rate_comm, 0);
        assert_eq!(s.errors_count3, 100);
    }

    #[test]
    fn intervals() {
        let now = Instant::now();
        let mut s = Scheduler::new(&StreamRates::default(), now);
        assert_eq!(s.interval_us(ATTITUDE_ID), 20_000);
        assert_eq!(
            s.set_interval(ATTITUDE_ID, 100_000.0, now),
            IntervalChange::Done
        );
        assert_eq!(s.interval_us(ATTITUDE_ID), 100_000);
        assert_eq!(s.set_interval(ATTITUDE_ID, -1.0, now), IntervalChange::Done);
        assert_eq!(s.interval_us(ATTITUDE_ID), -1);
        assert_eq!(s.set_interval(ATTITUDE_ID, 0.0, now), IntervalChange::Done);
        assert_eq!(s.interval_us(ATTITUDE_ID), 20_000);
        assert!(matches!(
            s.set_interval(HEARTBEAT_ID, -1.0, now),
            IntervalChange::Refused(_)
        ));
        assert!(matches!(
            s.set_interval(ATTITUDE_ID, 10.0, now),
            IntervalChange::Refused(_)
        ));
        assert_eq!(s.set_interval(77, 1000.0, now), IntervalChange::Unknown);
        assert_eq!(
            s.set_interval(HEARTBEAT_ID, 500_000.0, now),
            IntervalChange::Done
        );
        assert!(matches!(
            s.set_interval(HEARTBEAT_ID, 3_000_000.0, now),
            IntervalChange::Refused(_)
        ));
        assert_eq!(s.interval_us(HEARTBEAT_ID), 500_000);
    }
}
