//! The daemon's tunables as MAVLink parameters: stable names (≤ 16 characters)
//! and indices, REAL32 values, ranges, and how a set is applied to the config.

use aero_bridge::mav::ParamDef;

use super::config::DaemonConfig;
use crate::reference::Reference;

/// Whether a parameter may change while the motors are driven.
#[derive(Clone, Copy, PartialEq, Eq)]
enum WhenArmed {
    Allowed,
    /// Limits that guard the rig: widening them mid-flight is not allowed.
    Refused,
}

struct Spec {
    name: &'static str,
    min: f32,
    max: f32,
    doc: &'static str,
    armed: WhenArmed,
    get: fn(&DaemonConfig) -> f64,
    set: fn(&mut DaemonConfig, f64) -> Result<(), String>,
}

fn sine_field(r: &Reference, field: usize) -> f64 {
    match *r {
        Reference::Sine {
            amplitude,
            frequency_hz,
            offset,
            ..
        } => [amplitude, frequency_hz, offset][field],
        _ => 0.0,
    }
}

fn set_sine_field(r: &mut Reference, axis: &str, field: usize, v: f64) -> Result<(), String> {
    match r {
        Reference::Sine {
            amplitude,
            frequency_hz,
            offset,
            ..
        } => {
            *[amplitude, frequency_hz, offset][field] = v;
            Ok(())
        }
        _ => Err(format!(
            "{axis} reference is not a sine: change it in the config file"
        )),
    }
}

macro_rules! spec {
    ($name:literal, $min:expr, $max:expr, $armed:ident, $doc:literal, |$c:ident| $get:expr, |$m:ident, $v:ident| $set:expr) => {
        Spec {
            name: $name,
            min: $min,
            max: $max,
            doc: $doc,
            armed: WhenArmed::$armed,
            get: |$c: &DaemonConfig| $get,
            set: |$m: &mut DaemonConfig, $v: f64| $set,
        }
    };
}

/// Order is the parameter index: append only, never reorder.
const SPECS: &[Spec] = &[
    spec!(
        "CTL_K1",
        0.0,
        100.0,
        Allowed,
        "pitch rate-error gain k1 (eq. 19)",
        |c| c.controller.k1,
        |c, v| {
            c.controller.k1 = v;
            Ok(())
        }
    ),
    spec!(
        "CTL_K2",
        0.0,
        1000.0,
        Allowed,
        "pitch position-error gain k2 (eq. 19)",
        |c| c.controller.k2,
        |c, v| {
            c.controller.k2 = v;
            Ok(())
        }
    ),
    spec!(
        "CTL_K3",
        0.0,
        100.0,
        Allowed,
        "yaw rate-error gain k3 (eq. 20)",
        |c| c.controller.k3,
        |c, v| {
            c.controller.k3 = v;
            Ok(())
        }
    ),
    spec!(
        "CTL_K4",
        0.0,
        1000.0,
        Allowed,
        "yaw position-error gain k4 (eq. 20)",
        |c| c.controller.k4,
        |c, v| {
            c.controller.k4 = v;
            Ok(())
        }
    ),
    spec!(
        "CTL_VMAX",
        0.1,
        24.0,
        Refused,
        "voltage saturation (V)",
        |c| c.controller.v_max,
        |c, v| {
            c.controller.v_max = v;
            Ok(())
        }
    ),
    spec!(
        "EKF_IDENT",
        0.0,
        1.0,
        Allowed,
        "identify k_pp, k_yy online (1) or freeze them (0)",
        |c| f64::from(c.ekf.identify.index().min(1)),
        |c, v| {
            c.ekf.identify = if v >= 0.5 {
                crate::ekf::Identify::Direct
            } else {
                crate::ekf::Identify::None
            };
            Ok(())
        }
    ),
    spec!(
        "EKF_Q_TH",
        0.0,
        1e9,
        Allowed,
        "process noise on theta, per sample",
        |c| c.ekf.q_diag[0],
        |c, v| {
            c.ekf.q_diag[0] = v;
            Ok(())
        }
    ),
    spec!(
        "EKF_Q_THD",
        0.0,
        1e9,
        Allowed,
        "process noise on theta rate, per sample",
        |c| c.ekf.q_diag[1],
        |c, v| {
            c.ekf.q_diag[1] = v;
            Ok(())
        }
    ),
    spec!(
        "EKF_Q_PSI",
        0.0,
        1e9,
        Allowed,
        "process noise on psi, per sample",
        |c| c.ekf.q_diag[2],
        |c, v| {
            c.ekf.q_diag[2] = v;
            Ok(())
        }
    ),
    spec!(
        "EKF_Q_PSID",
        0.0,
        1e9,
        Allowed,
        "process noise on psi rate, per sample",
        |c| c.ekf.q_diag[3],
        |c, v| {
            c.ekf.q_diag[3] = v;
            Ok(())
        }
    ),
    spec!(
        "EKF_Q_KPP",
        0.0,
        1e9,
        Allowed,
        "process noise on k_pp, per sample",
        |c| c.ekf.q_diag[4],
        |c, v| {
            c.ekf.q_diag[4] = v;
            Ok(())
        }
    ),
    spec!(
        "EKF_Q_KYY",
        0.0,
        1e9,
        Allowed,
        "process noise on k_yy, per sample",
        |c| c.ekf.q_diag[5],
        |c, v| {
            c.ekf.q_diag[5] = v;
            Ok(())
        }
    ),
    spec!(
        "EKF_R_TH",
        1e-9,
        1e12,
        Allowed,
        "measurement noise on theta, per sample",
        |c| c.ekf.r_diag[0],
        |c, v| {
            c.ekf.r_diag[0] = v;
            Ok(())
        }
    ),
    spec!(
        "EKF_R_PSI",
        1e-9,
        1e12,
        Allowed,
        "measurement noise on psi, per sample",
        |c| c.ekf.r_diag[1],
        |c, v| {
            c.ekf.r_diag[1] = v;
            Ok(())
        }
    ),
    spec!(
        "SAFE_PITCH_DEG",
        1.0,
        90.0,
        Refused,
        "pitch envelope (deg)",
        |c| c.safety.pitch_envelope_deg,
        |c, v| {
            c.safety.pitch_envelope_deg = v;
            Ok(())
        }
    ),
    spec!(
        "SAFE_TMO_MS",
        1.0,
        10000.0,
        Refused,
        "sensor-sample timeout (ms)",
        |c| c.link.sample_timeout_ms,
        |c, v| {
            c.link.sample_timeout_ms = v;
            Ok(())
        }
    ),
    spec!(
        "REF_P_AMP",
        -1.6,
        1.6,
        Allowed,
        "pitch sine amplitude (rad)",
        |c| sine_field(&c.reference.pitch, 0),
        |c, v| set_sine_field(&mut c.reference.pitch, "pitch", 0, v)
    ),
    spec!(
        "REF_P_FREQ",
        0.0,
        50.0,
        Allowed,
        "pitch sine frequency (Hz)",
        |c| sine_field(&c.reference.pitch, 1),
        |c, v| set_sine_field(&mut c.reference.pitch, "pitch", 1, v)
    ),
    spec!(
        "REF_P_OFS",
        -1.6,
        1.6,
        Allowed,
        "pitch sine offset (rad)",
        |c| sine_field(&c.reference.pitch, 2),
        |c, v| set_sine_field(&mut c.reference.pitch, "pitch", 2, v)
    ),
    spec!(
        "REF_Y_AMP",
        -100.0,
        100.0,
        Allowed,
        "yaw sine amplitude (rad)",
        |c| sine_field(&c.reference.yaw, 0),
        |c, v| set_sine_field(&mut c.reference.yaw, "yaw", 0, v)
    ),
    spec!(
        "REF_Y_FREQ",
        0.0,
        50.0,
        Allowed,
        "yaw sine frequency (Hz)",
        |c| sine_field(&c.reference.yaw, 1),
        |c, v| set_sine_field(&mut c.reference.yaw, "yaw", 1, v)
    ),
    spec!(
        "REF_Y_OFS",
        -100.0,
        100.0,
        Allowed,
        "yaw sine offset (rad)",
        |c| sine_field(&c.reference.yaw, 2),
        |c, v| set_sine_field(&mut c.reference.yaw, "yaw", 2, v)
    ),
];

/// The parameter list the vehicle side serves, with the config's current values.
pub fn param_defs(cfg: &DaemonConfig) -> Vec<ParamDef> {
    SPECS
        .iter()
        .map(|s| ParamDef::new(s.name, (s.get)(cfg) as f32, s.min, s.max, s.doc))
        .collect()
}

/// Applies `name = value` to a copy of `cfg`; the result is validated as a whole
/// so that a set can never leave the config inconsistent. Returns the new config
/// and the value now in force.
pub fn apply(
    cfg: &DaemonConfig,
    name: &str,
    value: f32,
    armed: bool,
) -> Result<(DaemonConfig, f32), String> {
    let spec = SPECS
        .iter()
        .find(|s| s.name == name)
        .ok_or_else(|| format!("unknown parameter {name}"))?;
    if !value.is_finite() || value < spec.min || value > spec.max {
        return Err(format!(
            "{name} = {value} is out of range [{}, {}]",
            spec.min, spec.max
        ));
    }
    if armed && spec.armed == WhenArmed::Refused {
        return Err(format!("{name} cannot change while armed: disarm first"));
    }
    let mut next = cfg.clone();
    (spec.set)(&mut next, f64::from(value))?;
    next.validate()
        .map_err(|e| format!("{name} rejected: {e}"))?;
    let applied = (spec.get)(&next) as f32;
    Ok((next, applied))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_fit_mavlink_and_are_unique() {
        let defs = param_defs(&DaemonConfig::default());
        assert_eq!(defs.len(), SPECS.len());
        for (i, d) in defs.iter().enumerate() {
            assert!(d.name.len() <= 16, "{}", d.name);
            assert!(
                defs[..i].iter().all(|o| o.name != d.name),
                "{} twice",
                d.name
            );
            assert!(
                d.value >= d.min && d.value <= d.max,
                "{} default out of range",
                d.name
            );
        }
    }

    #[test]
    fn apply_sets_checks_range_and_armed_rules() {
        let cfg = DaemonConfig::default();
        let (next, v) = apply(&cfg, "CTL_K2", 9.5, true).unwrap();
        assert_eq!((next.controller.k2, v), (9.5, 9.5));
        let err = apply(&cfg, "CTL_K2", 5000.0, false).unwrap_err();
        assert!(err.contains("out of range"), "{err}");
        let err = apply(&cfg, "SAFE_PITCH_DEG", 80.0, true).unwrap_err();
        assert!(err.contains("armed"), "{err}");
        assert!(apply(&cfg, "SAFE_PITCH_DEG", 80.0, false).is_ok());
        let (next, _) = apply(&cfg, "REF_P_AMP", 0.2, false).unwrap();
        assert!(
            matches!(next.reference.pitch, Reference::Sine { amplitude, .. } if amplitude == 0.2_f32 as f64)
        );
        let err = apply(&cfg, "NOPE", 1.0, false).unwrap_err();
        assert!(err.contains("unknown"), "{err}");
    }
}
