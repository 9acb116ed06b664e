//! The safety state machine: `Disarmed` (0 V, estimator running) → `Armed`
//! (controlling) → `Failsafe` (0 V until an explicit re-arm).
//!
//! Pure logic, no I/O: the loop feeds it events and applies what it says.

use std::fmt;

use serde::{Deserialize, Serialize};

/// `[safety]`: the limits the state machine enforces.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyConfig {
    /// |θ| beyond this → Failsafe (deg). The AERO's stops are at ±60°.
    pub pitch_envelope_deg: f64,
}

impl SafetyConfig {
    /// The envelope's range (deg): beyond the AERO's ±60° stops is allowed for other
    /// rigs, but not past vertical.
    pub const ENVELOPE_RANGE_DEG: [f64; 2] = [1.0, 90.0];
    /// A pitch reference must stay this far inside the envelope (deg): tracking
    /// overshoots a little, and a reference at the edge fails safe at once.
    pub const REFERENCE_MARGIN_DEG: f64 = 5.0;
    /// The fastest either axis' reference may ask to move (rad/s, one turn a
    /// second): well beyond what identification or tracking needs, well short of
    /// a rig spun up by a typo in an amplitude.
    pub const MAX_REFERENCE_RATE_RAD_S: f64 = std::f64::consts::TAU;

    /// Refuses a reference the rig cannot follow safely: pitch beyond the
    /// envelope less [`Self::REFERENCE_MARGIN_DEG`], or either axis faster than
    /// [`Self::MAX_REFERENCE_RATE_RAD_S`]. From a config and from the ground
    /// alike (a `PARAM_SET` is checked by the same rule).
    pub fn check_reference(&self, r: &aero_model::reference::ReferencePair) -> Result<(), String> {
        let limit = (self.pitch_envelope_deg - Self::REFERENCE_MARGIN_DEG).max(0.0);
        let peak = r.pitch.peak().to_degrees();
        if peak.is_nan() || peak > limit {
            return Err(format!(
                "reference.pitch reaches {peak:.1} deg, beyond the pitch envelope less its \
                 {} deg margin ({limit} deg; safety.pitch_envelope_deg = {}): the rig would \
                 fail safe",
                Self::REFERENCE_MARGIN_DEG,
                self.pitch_envelope_deg
            ));
        }
        for (axis, reference) in [("pitch", &r.pitch), ("yaw", &r.yaw)] {
            let rate = reference.peak_rate();
            if rate.is_nan() || rate > Self::MAX_REFERENCE_RATE_RAD_S {
                return Err(format!(
                    "reference.{axis} moves at up to {rate:.3} rad/s, faster than the {:.3} \
                     rad/s a reference may ask (amplitude x 2 pi x frequency, or the step \
                     over its rise time)",
                    Self::MAX_REFERENCE_RATE_RAD_S
                ));
            }
        }
        Ok(())
    }

    pub fn validate(&self) -> Result<(), String> {
        let [lo, hi] = Self::ENVELOPE_RANGE_DEG;
        let v = self.pitch_envelope_deg;
        if v.is_finite() && (lo..=hi).contains(&v) {
            Ok(())
        } else {
            Err(format!(
                "safety.pitch_envelope_deg = {v} is out of range [{lo}, {hi}] deg"
            ))
        }
    }
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            pitch_envelope_deg: 60.0,
        }
    }
}

/// The daemon's safety state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SafetyState {
    Disarmed,
    Armed,
    Failsafe,
}

impl fmt::Display for SafetyState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            SafetyState::Disarmed => "DISARMED",
            SafetyState::Armed => "ARMED",
            SafetyState::Failsafe => "FAILSAFE",
        })
    }
}

/// Why the daemon went to Failsafe.
#[derive(Clone, Debug, PartialEq)]
pub enum Fault {
    /// No sensor sample for longer than the timeout.
    SampleTimeout { ms: f64 },
    /// The link failed or closed.
    LinkLost(String),
    /// Pitch outside the envelope.
    PitchEnvelope { theta_deg: f64, limit_deg: f64 },
    /// The estimator can no longer be trusted.
    Estimator(String),
    /// The device reports a fault (status bit or a fault message).
    Device(String),
    /// The device's watchdog cut the motors while we were controlling.
    DeviceWatchdog,
    /// The device restarted (its sequence numbers began again).
    DeviceReboot,
}

impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Fault::SampleTimeout { ms } => write!(f, "no sensor sample for {ms:.1} ms"),
            Fault::LinkLost(why) => write!(f, "rig link lost: {why}"),
            Fault::PitchEnvelope {
                theta_deg,
                limit_deg,
            } => write!(
                f,
                "pitch {theta_deg:.1} deg outside the ±{limit_deg:.1} deg envelope"
            ),
            Fault::Estimator(why) => write!(f, "estimator fault: {why}"),
            Fault::Device(why) => write!(f, "device fault: {why}"),
            Fault::DeviceWatchdog => f.write_str("device watchdog cut the motors"),
            Fault::DeviceReboot => f.write_str("device rebooted"),
        }
    }
}

/// A change of state with its reason, to be logged and published.
#[derive(Clone, Debug, PartialEq)]
pub struct Transition {
    pub from: SafetyState,
    pub to: SafetyState,
    pub reason: String,
}

impl fmt::Display for Transition {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} -> {}: {}", self.from, self.to, self.reason)
    }
}

/// What must hold for arming to be allowed.
#[derive(Clone, Copy, Debug)]
pub struct ArmCheck {
    /// A handshake was done and samples are arriving within the timeout.
    pub link_healthy: bool,
    /// The last measured pitch is inside the envelope.
    pub in_envelope: bool,
    /// The estimator is healthy.
    pub estimator_ok: bool,
    /// The device reports no fault.
    pub device_ok: bool,
}

#[derive(Clone, Debug)]
pub struct Safety {
    state: SafetyState,
    last_fault: Option<Fault>,
}

impl Default for Safety {
    fn default() -> Self {
        Self {
            state: SafetyState::Disarmed,
            last_fault: None,
        }
    }
}

impl Safety {
    pub fn state(&self) -> SafetyState {
        self.state
    }

    pub fn last_fault(&self) -> Option<&Fault> {
        self.last_fault.as_ref()
    }

    /// Motors may be driven only when armed.
    pub fn motors_enabled(&self) -> bool {
        self.state == SafetyState::Armed
    }

    /// An arm request (from the CLI, MAVLink or a re-arm after Failsafe).
    pub fn arm(&mut self, check: ArmCheck, source: &str) -> Result<Option<Transition>, String> {
        if self.state == SafetyState::Armed {
            return Ok(None);
        }
        let refuse = [
            (!check.link_healthy, "rig link is not healthy"),
            (!check.in_envelope, "pitch is outside the envelope"),
            (!check.estimator_ok, "estimator is not healthy"),
            (!check.device_ok, "device reports a fault"),
        ];
        if let Some((_, why)) = refuse.iter().find(|(bad, _)| *bad) {
            return Err(format!("arm refused: {why}"));
        }
        Ok(Some(
            self.go(SafetyState::Armed, format!("armed by {source}")),
        ))
    }

    /// A disarm request: always granted; from Failsafe it acknowledges the fault.
    pub fn disarm(&mut self, source: &str) -> Option<Transition> {
        if self.state == SafetyState::Disarmed {
            return None;
        }
        Some(self.go(SafetyState::Disarmed, format!("disarmed by {source}")))
    }

    /// A fault: Failsafe from any state (once; a repeated fault while in Failsafe
    /// is not a new transition).
    pub fn fault(&mut self, fault: Fault) -> Option<Transition> {
        if self.state == SafetyState::Failsafe {
            return None;
        }
        let reason = fault.to_string();
        self.last_fault = Some(fault);
        Some(self.go(SafetyState::Failsafe, reason))
    }

    fn go(&mut self, to: SafetyState, reason: String) -> Transition {
        let from = self.state;
        self.state = to;
        Transition { from, to, reason }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OK: ArmCheck = ArmCheck {
        link_healthy: true,
        in_envelope: true,
        estimator_ok: true,
        device_ok: true,
    };

    #[test]
    fn arm_fault_rearm_cycle() {
        let mut s = Safety::default();
        assert!(!s.motors_enabled());
        let t = s.arm(OK, "test").unwrap().unwrap();
        assert_eq!((t.from, t.to), (SafetyState::Disarmed, SafetyState::Armed));
        assert!(s.motors_enabled());
        let t = s.fault(Fault::SampleTimeout { ms: 21.0 }).unwrap();
        assert_eq!(t.to, SafetyState::Failsafe);
        assert!(t.reason.contains("21.0 ms"), "{}", t.reason);
        assert!(!s.motors_enabled());
        // A second fault in Failsafe is not a new transition.
        assert!(s.fault(Fault::DeviceReboot).is_none());
        assert_eq!(s.last_fault(), Some(&Fault::SampleTimeout { ms: 21.0 }));
        // Only an explicit arm leaves Failsafe for Armed.
        let t = s.arm(OK, "operator").unwrap().unwrap();
        assert_eq!((t.from, t.to), (SafetyState::Failsafe, SafetyState::Armed));
    }

    #[test]
    fn arm_is_refused_with_the_reason() {
        let mut s = Safety::default();
        let err = s
            .arm(
                ArmCheck {
                    link_healthy: false,
                    ..OK
                },
                "gcs",
            )
            .unwrap_err();
        assert!(err.contains("link"), "{err}");
        let err = s
            .arm(
                ArmCheck {
                    in_envelope: false,
                    ..OK
                },
                "gcs",
            )
            .unwrap_err();
        assert!(err.contains("envelope"), "{err}");
        assert_eq!(s.state(), SafetyState::Disarmed);
    }

    #[test]
    fn faults_while_disarmed_still_latch_failsafe() {
        let mut s = Safety::default();
        s.fault(Fault::DeviceWatchdog).unwrap();
        assert_eq!(s.state(), SafetyState::Failsafe);
        let t = s.disarm("operator").unwrap();
        assert_eq!(t.to, SafetyState::Disarmed);
        assert!(s.disarm("operator").is_none());
    }
}
