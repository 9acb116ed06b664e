//! Stream-rate profiles, one per endpoint: `full` for a ground station on a fast
//! link, `radio` for a 57600-baud telemetry radio.
//!
//! # The radio budget (57600 baud, 8N1: 5760 B/s)
//!
//! Frame sizes are MAVLink 2 with every payload byte present (12 bytes of header
//! and CRC) plus the 13-byte signature. `radio_streams_fit_a_57600_baud_link_signed`
//! below encodes each stream and checks the sum.
//!
//! | stream                           | signed frame | radio rate | B/s  |
//! |----------------------------------|--------------|------------|------|
//! | HEARTBEAT                        | 34 B         | 1 Hz       | 34   |
//! | ATTITUDE                         | 53 B         | 10 Hz      | 530  |
//! | NAV_CONTROLLER_OUTPUT + 8 × NAMED_VALUE_FLOAT | 51 + 8 × 43 B | 2 Hz | 790 |
//! | SYS_STATUS                       | 68 B         | 1 Hz       | 68   |
//! | SYSTEM_TIME                      | 37 B         | 1 Hz       | 37   |
//! | CURRENT_MODE                     | 34 B         | 0.5 Hz     | 17   |
//! | total (measured by the test)     |              |            | 1419 B/s (25 %) |
//!
//! The rest is for replies: a full parameter list is ≈ 50 B a parameter, so the
//! whole table arrives in well under QGC's 3 s parameter timeout, and a
//! COMMAND_ACK is never behind more than a few stream frames (replies go first,
//! see `lanes`). The `full` profile's defaults need 6572 B/s signed: more
//! than such a radio carries.

use super::{Endpoint, StreamRates};
use crate::mav::lanes::RADIO_MAX_BAUD;

/// A set of stream rates for one endpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Profile {
    /// The configured rates (`[mavlink]` in the daemon's config).
    Full,
    /// [`RADIO_RATES`], each no faster than the configured rate.
    Radio,
}

/// The names a config may give, in [`Profile`] order.
pub const PROFILE_NAMES: [&str; 2] = ["full", "radio"];

/// The `radio` profile: fits a 57600-baud link signed, with room for replies
/// (the budget is in this module's documentation).
pub const RADIO_RATES: StreamRates = StreamRates {
    heartbeat_hz: 1.0,
    attitude_hz: 10.0,
    named_values_hz: 2.0,
    sys_status_hz: 1.0,
    system_time_hz: 1.0,
    current_mode_hz: 0.5,
};

impl Profile {
    pub fn name(self) -> &'static str {
        match self {
            Self::Full => PROFILE_NAMES[0],
            Self::Radio => PROFILE_NAMES[1],
        }
    }

    /// Parses a profile name; the error lists the names there are.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "full" => Ok(Self::Full),
            "radio" => Ok(Self::Radio),
            other => Err(format!(
                "unknown profile {other:?} (expected one of {})",
                PROFILE_NAMES.map(|n| format!("{n:?}")).join(", ")
            )),
        }
    }

    /// The profile an endpoint gets when none is given: a serial link at or
    /// below [`RADIO_MAX_BAUD`] is a radio.
    pub fn auto(ep: &Endpoint) -> Self {
        match ep {
            Endpoint::Serial { baud, .. } if *baud <= RADIO_MAX_BAUD => Self::Radio,
            _ => Self::Full,
        }
    }

    /// The stream rates of this profile given the configured ones. A radio never
    /// streams faster than configured (a stream turned off stays off), but its
    /// heartbeat is never slower than 1 Hz.
    pub fn rates(self, configured: &StreamRates) -> StreamRates {
        match self {
            Self::Full => *configured,
            Self::Radio => {
                let r = RADIO_RATES;
                let c = configured;
                StreamRates {
                    heartbeat_hz: c.heartbeat_hz.max(r.heartbeat_hz),
                    attitude_hz: c.attitude_hz.min(r.attitude_hz),
                    named_values_hz: c.named_values_hz.min(r.named_values_hz),
                    sys_status_hz: c.sys_status_hz.min(r.sys_status_hz),
                    system_time_hz: c.system_time_hz.min(r.system_time_hz),
                    current_mode_hz: c.current_mode_hz.min(r.current_mode_hz),
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mav::frame::Encoder;
    use crate::mav::signing::Signer;
    use crate::mav::streams::{self, LinkRate};
    use crate::mav::telemetry::Telemetry;

    /// Every field non-zero, so no payload byte is trimmed: the largest frames.
    fn busy() -> Telemetry {
        let mut t = Telemetry {
            seq: 1,
            t_s: 12.5,
            theta: 0.1,
            theta_dot: 0.2,
            psi: 0.3,
            psi_dot: 0.4,
            theta_ref: 0.5,
            psi_ref: 0.6,
            kpp_hat: 0.7,
            kyy_hat: 0.8,
            vp: 1.5,
            vy: -2.5,
            ekf_trace_p: 3.0,
            loop_p99_us: 40.0,
            loop_period_us: 1000.0,
            ..Telemetry::default()
        };
        t.link.frames_in = 1000;
        t.link.crc_errors = 3;
        t.link.framing_errors = 2;
        t.link.drops = 1;
        t.identification = Some(crate::mav::Identification::Lost);
        t
    }

    /// Bytes a second the streams of `rates` take, signed.
    fn signed_bytes_per_s(rates: &StreamRates) -> f64 {
        let t = busy();
        let mut enc = Encoder::new(1, 1);
        let mut signer = Signer::new([7; 32], None).unwrap();
        let mut len = |m: &mavlink::dialects::common::MavMessage| {
            enc.encode(m, Some(&mut signer)).len() as f64
        };
        let named: f64 = len(&streams::tracking(&t))
            + streams::named_values(&t).iter().map(&mut len).sum::<f64>();
        let sys = len(&LinkRate::default().sys_status(&t, 5));
        f64::from(rates.heartbeat_hz) * len(&streams::heartbeat(&t))
            + f64::from(rates.attitude_hz) * len(&streams::attitude(&t))
            + f64::from(rates.named_values_hz) * named
            + f64::from(rates.sys_status_hz) * sys
            + f64::from(rates.system_time_hz) * len(&streams::system_time(&t))
            + f64::from(rates.current_mode_hz) * len(&streams::current_mode())
    }

    #[test]
    fn radio_streams_fit_a_57600_baud_link_signed() {
        let link = 57_600.0 / 10.0;
        let radio = signed_bytes_per_s(&RADIO_RATES);
        // The documented budget: 1419 B/s, at most a third of the link.
        assert!(radio <= link / 3.0, "radio profile takes {radio} B/s");
        assert!(radio > 1_000.0, "{radio} B/s: the table above is stale");
        let full = signed_bytes_per_s(&StreamRates::default());
        assert!(
            full > link,
            "full needs {full} B/s: a radio is no place for it"
        );
    }

    #[test]
    fn radio_is_automatic_for_slow_serial_and_never_faster_than_configured() {
        let slow = Endpoint::parse("serial:/dev/ttyUSB0:57600").unwrap();
        let fast = Endpoint::parse("serial:/dev/ttyUSB0:921600").unwrap();
        let udp = Endpoint::parse("udpin:127.0.0.1:14550").unwrap();
        assert_eq!(Profile::auto(&slow), Profile::Radio);
        assert_eq!(Profile::auto(&fast), Profile::Full);
        assert_eq!(Profile::auto(&udp), Profile::Full);
        let mut configured = StreamRates {
            attitude_hz: 0.0,
            heartbeat_hz: 2.0,
            ..StreamRates::default()
        };
        configured.named_values_hz = 1.0;
        let r = Profile::Radio.rates(&configured);
        assert_eq!(r.attitude_hz, 0.0, "off stays off");
        assert_eq!(r.named_values_hz, 1.0);
        assert_eq!(r.heartbeat_hz, 2.0);
        assert_eq!(r.sys_status_hz, RADIO_RATES.sys_status_hz);
        assert_eq!(Profile::Full.rates(&configured), configured);
    }

    #[test]
    fn names_parse_and_errors_list_them() {
        for p in [Profile::Full, Profile::Radio] {
            assert_eq!(Profile::parse(p.name()), Ok(p));
        }
        let e = Profile::parse("fast").unwrap_err();
        assert!(e.contains("\"full\"") && e.contains("\"radio\""), "{e}");
    }
}
