//! The daemon's tunables as MAVLink parameters: stable names (≤ 16 characters)
//! and indices, REAL32 values, ranges, and how a set is applied to the config.

use aero_bridge::mav::ParamDef;

use super::DaemonConfig;
use aero_model::reference::Reference;

/// Whether a parameter may change while the motors are driven.
#[derive(Clone, Copy, PartialEq, Eq)]
enum WhenArmed {
    Allowed,
    /// Limits that guard the rig: widening them mid-flight is not allowed.
    Refused,
}

struct Spec {
    name: &'static str,
    /// The config key it stands for (`table.key`, `table.array[i]`): the one place
    /// that says which setting a parameter is, for validation and for saving.
    key: &'static str,
    min: f32,
    max: f32,
    doc: &'static str,
    armed: WhenArmed,
    /// Whole numbers only (a choice).
    integer: bool,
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
    (integer $($rest:tt)*) => {
        Spec { integer: true, ..spec!($($rest)*) }
    };
    // A number of the config, read and written as it is.
    ($name:literal, $key:literal, $min:expr, $max:expr, $armed:ident, field($($path:tt)+), $doc:literal) => {
        spec!($name, $key, $min, $max, $armed, $doc, |c| c.$($path)+, |c, v| {
            c.$($path)+ = v;
            Ok(())
        })
    };
    // One field of an axis' sine reference (0 amplitude, 1 frequency, 2 offset).
    ($name:literal, $key:literal, $min:expr, $max:expr, $armed:ident, sine($axis:ident, $field:literal), $doc:literal) => {
        spec!(
            $name, $key, $min, $max, $armed, $doc,
            |c| sine_field(&c.reference.$axis, $field),
            |c, v| set_sine_field(&mut c.reference.$axis, stringify!($axis), $field, v)
        )
    };
    ($name:literal, $key:literal, $min:expr, $max:expr, $armed:ident, $doc:literal, |$c:ident| $get:expr, |$m:ident, $v:ident| $set:expr) => {
        Spec {
            name: $name,
            key: $key,
            min: $min,
            max: $max,
            doc: $doc,
            armed: WhenArmed::$armed,
            integer: false,
            get: |$c: &DaemonConfig| $get,
            set: |$m: &mut DaemonConfig, $v: f64| $set,
        }
    };
}

/// Order is the parameter index: append only, never reorder. Each: name, config
/// key, range, whether it may change armed, what it is, and its doc.
#[rustfmt::skip]
const SPECS: &[Spec] = &[
    spec!("CTL_K1", "controller.k1", 0.0, 100.0, Allowed, field(controller.k1),
        "pitch rate-error gain k1 (eq. 19)"),
    spec!("CTL_K2", "controller.k2", 0.0, 1000.0, Allowed, field(controller.k2),
        "pitch position-error gain k2 (eq. 19)"),
    spec!("CTL_K3", "controller.k3", 0.0, 100.0, Allowed, field(controller.k3),
        "yaw rate-error gain k3 (eq. 20)"),
    spec!("CTL_K4", "controller.k4", 0.0, 1000.0, Allowed, field(controller.k4),
        "yaw position-error gain k4 (eq. 20)"),
    spec!("CTL_VMAX", "controller.v_max", 0.1, 24.0, Refused, field(controller.v_max),
        "voltage saturation (V)"),
    spec!(integer
        "EKF_IDENT",
        "ekf.identify",
        0.0,
        2.0,
        Allowed,
        "what the EKF identifies online: 0 none (gains frozen), 1 direct gains, 2 all four",
        |c| f64::from(c.ekf.identify.index()),
        |c, v| {
            c.ekf.identify = aero_model::ekf::Identify::from_index(v as u8)
                .filter(|_| v.fract() == 0.0)
                .ok_or_else(|| format!("EKF_IDENT = {v}: 0 none, 1 direct, 2 all"))?;
            Ok(())
        }
    ),
    spec!("EKF_Q_TH", "ekf.q_diag[0]", 0.0, 1e9, Allowed, field(ekf.q_diag[0]),
        "process noise on theta, per sample"),
    spec!("EKF_Q_THD", "ekf.q_diag[1]", 0.0, 1e9, Allowed, field(ekf.q_diag[1]),
        "process noise on theta rate, per sample"),
    spec!("EKF_Q_PSI", "ekf.q_diag[2]", 0.0, 1e9, Allowed, field(ekf.q_diag[2]),
        "process noise on psi, per sample"),
    spec!("EKF_Q_PSID", "ekf.q_diag[3]", 0.0, 1e9, Allowed, field(ekf.q_diag[3]),
        "process noise on psi rate, per sample"),
    spec!("EKF_Q_KPP", "ekf.q_diag[4]", 0.0, 1e9, Allowed, field(ekf.q_diag[4]),
        "process noise on k_pp, per sample"),
    spec!("EKF_Q_KYY", "ekf.q_diag[5]", 0.0, 1e9, Allowed, field(ekf.q_diag[5]),
        "process noise on k_yy, per sample"),
    spec!("EKF_R_TH", "ekf.r_diag[0]", 1e-9, 1e12, Allowed, field(ekf.r_diag[0]),
        "measurement noise on theta, per sample"),
    spec!("EKF_R_PSI", "ekf.r_diag[1]", 1e-9, 1e12, Allowed, field(ekf.r_diag[1]),
        "measurement noise on psi, per sample"),
    spec!("SAFE_PITCH_DEG", "safety.pitch_envelope_deg", 1.0, 90.0, Refused, field(safety.pitch_envelope_deg),
        "pitch envelope (deg)"),
    spec!("SAFE_TMO_MS", "link.sample_timeout_ms", 1.0, 10000.0, Refused, field(link.sample_timeout_ms),
        "sensor-sample timeout (ms)"),
    spec!("REF_P_AMP", "reference.pitch.amplitude", -1.6, 1.6, Allowed, sine(pitch, 0),
        "pitch sine amplitude (rad)"),
    spec!("REF_P_FREQ", "reference.pitch.frequency_hz", 0.0, 50.0, Allowed, sine(pitch, 1),
        "pitch sine frequency (Hz)"),
    spec!("REF_P_OFS", "reference.pitch.offset", -1.6, 1.6, Allowed, sine(pitch, 2),
        "pitch sine offset (rad)"),
    spec!("REF_Y_AMP", "reference.yaw.amplitude", -100.0, 100.0, Allowed, sine(yaw, 0),
        "yaw sine amplitude (rad)"),
    spec!("REF_Y_FREQ", "reference.yaw.frequency_hz", 0.0, 50.0, Allowed, sine(yaw, 1),
        "yaw sine frequency (Hz)"),
    spec!("REF_Y_OFS", "reference.yaw.offset", -100.0, 100.0, Allowed, sine(yaw, 2),
        "yaw sine offset (rad)"),
];

/// The parameter list the vehicle side serves, with the config's current values.
pub fn param_defs(cfg: &DaemonConfig) -> Vec<ParamDef> {
    SPECS
        .iter()
        .map(|s| {
            let d = ParamDef::new(s.name, (s.get)(cfg) as f32, s.min, s.max, s.doc);
            if s.integer { d.integer() } else { d }
        })
        .collect()
}

/// Checks every setting that is a parameter against the parameter's range: the
/// one range for both (a config the MAVLink side would refuse is refused here,
/// naming the key).
pub fn validate_config(cfg: &DaemonConfig) -> Result<(), String> {
    for s in SPECS {
        let v = (s.get)(cfg);
        let (lo, hi) = (f64::from(s.min), f64::from(s.max));
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            // The bounds as written (f32), not widened (-1.6, not -1.600000023841858).
            return Err(format!(
                "{} = {v} is out of range [{}, {}] (MAVLink parameter {})",
                s.key, s.min, s.max, s.name
            ));
        }
        if s.integer && v.fract() != 0.0 {
            return Err(format!(
                "{} = {v} must be a whole number (MAVLink parameter {})",
                s.key, s.name
            ));
        }
    }
    Ok(())
}

/// A setting to write back to a config file: its key and value, and for keys
/// inside a table that must be whole (a reference's `shape` and its fields), that
/// whole table to write instead when the file does not have it yet.
#[derive(Clone, Debug, PartialEq)]
pub struct SaveEntry {
    pub key: &'static str,
    pub value: toml::Value,
    pub table: Option<(&'static str, toml::Value)>,
}

/// The entries for parameters `names` (every parameter when `None`) as `cfg` has
/// them. A parameter that is one element of an array saves the whole array.
pub fn save_entries(cfg: &DaemonConfig, names: Option<&[&str]>) -> Vec<SaveEntry> {
    let whole = toml::Value::try_from(cfg).unwrap_or(toml::Value::Table(toml::Table::new()));
    let at = |key: &str| {
        key.split('.')
            .try_fold(&whole, |v, seg| v.get(seg))
            .cloned()
            .unwrap_or(toml::Value::Table(toml::Table::new()))
    };
    SPECS
        .iter()
        .filter(|s| names.is_none_or(|n| n.contains(&s.name)))
        .map(|s| {
            let key: &'static str = s.key.split('[').next().unwrap_or(s.key);
            let value = if s.name == "EKF_IDENT" {
                toml::Value::String(cfg.ekf.identify.name().into())
            } else {
                at(key)
            };
            let table = key.strip_prefix("reference.").map(|rest| {
                let axis = rest.split('.').next().unwrap_or(rest);
                let tkey = if axis == "pitch" {
                    "reference.pitch"
                } else {
                    "reference.yaw"
                };
                (tkey, at(tkey))
            });
            SaveEntry {
                key,
                value: tidy(value),
                table: table.map(|(k, v)| (k, tidy(v))),
            }
        })
        .collect()
}

/// A value set through a REAL32 parameter is an `f32` widened to `f64`
/// (-0.2 becomes -0.20000000298…); it is saved as the `f32`'s shortest decimal.
fn tidy(v: toml::Value) -> toml::Value {
    match v {
        toml::Value::Float(f) if f64::from(f as f32) == f => {
            toml::Value::Float((f as f32).to_string().parse().unwrap_or(f))
        }
        toml::Value::Array(a) => toml::Value::Array(a.into_iter().map(tidy).collect()),
        toml::Value::Table(t) => {
            toml::Value::Table(t.into_iter().map(|(k, v)| (k, tidy(v))).collect())
        }
        other => other,
    }
}

/// The table's own `&'static` spelling of `name`, if it is a parameter.
pub fn static_name(name: &str) -> Option<&'static str> {
    SPECS.iter().find(|s| s.name == name).map(|s| s.name)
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
    if spec.integer && value.fract() != 0.0 {
        return Err(format!("{name} = {value} must be a whole number"));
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
    use proptest::prelude::*;

    /// A config with every parameter somewhere in its range (`u` in [0, 1] of it)
    /// except one, `stray`, which may land outside on either side.
    fn config_from(u: &[f64], stray: (usize, f64)) -> DaemonConfig {
        let mut cfg = DaemonConfig::default();
        for (i, (s, &u)) in SPECS.iter().zip(u).enumerate() {
            let u = if i == stray.0 { stray.1 } else { u };
            let (lo, hi) = (f64::from(s.min), f64::from(s.max));
            let mut v = lo + u * (hi - lo);
            if s.integer {
                v = v.round();
            }
            // Some sets refuse (a reference that is not a sine, "all" not yet):
            // the config then keeps its value, as a PARAM_SET would.
            let _ = (s.set)(&mut cfg, v);
        }
        cfg
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(1024))]

        /// The one-table property: whatever the config accepts, the MAVLink side
        /// starts with (`controller.k2 = 2000` once passed one and not the other).
        #[test]
        fn accepted_configs_start_the_vehicle_side(
            u in prop::collection::vec(0.0f64..=1.0, SPECS.len()),
            stray in (0..SPECS.len(), -0.5f64..1.5),
            attitude_hz in 0.0f64..600.0,
            named_values_hz in 0.0f64..300.0,
            sysid in any::<u8>(),
            compid in 0u8..3,
        ) {
            let mut cfg = config_from(&u, stray);
            cfg.mavlink.attitude_hz = attitude_hz;
            cfg.mavlink.named_values_hz = named_values_hz;
            cfg.mavlink.sysid = sysid;
            cfg.mavlink.compid = compid;
            if cfg.validate().is_ok() {
                let defs = param_defs(&cfg);
                prop_assert!(aero_bridge::mav::check_params(&defs).is_ok(),
                    "{:?}", aero_bridge::mav::check_params(&defs));
                let v = cfg.mavlink.vehicle_config(None);
                prop_assert!(v.validate().is_ok(), "{:?}", v.validate());
            }
        }
    }

    #[test]
    fn config_keys_out_of_a_parameter_range_are_named() {
        let mut cfg = DaemonConfig::default();
        cfg.controller.k2 = 2000.0;
        let e = cfg.validate().unwrap_err().to_string();
        assert!(e.contains("controller.k2") && e.contains("CTL_K2"), "{e}");
        let e = DaemonConfig::default().overlay_error("[mavlink]\nattitude_hz = 300.0\n");
        assert!(e.contains("mavlink.attitude_hz"), "{e}");
        for (toml, key) in [
            ("[mavlink]\ncompid = 0\n", "mavlink.compid"),
            ("[mavlink]\nsysid = 255\n", "mavlink.sysid"),
        ] {
            let e = DaemonConfig::default().overlay_error(toml);
            assert!(e.contains(key), "{toml}: {e}");
        }
    }

    #[test]
    fn ekf_ident_is_a_whole_number_of_the_set() {
        use aero_model::ekf::Identify;
        let base = DaemonConfig::default();
        assert!(apply(&base, "EKF_IDENT", 0.3, false).is_err());
        for (v, want) in [
            (0.0, Identify::None),
            (1.0, Identify::Direct),
            (2.0, Identify::All),
        ] {
            let (next, got) = apply(&base, "EKF_IDENT", v, false).unwrap();
            assert_eq!((next.ekf.identify, got), (want, v));
        }
    }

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

    #[test]
    fn a_reference_the_rig_cannot_follow_is_refused_from_the_ground_and_from_a_config() {
        let cfg = DaemonConfig::default();
        // 1.6 rad (92 deg) of pitch offset, while armed or not: beyond the envelope.
        for armed in [true, false] {
            let err = apply(&cfg, "REF_P_OFS", 1.6, armed).unwrap_err();
            assert!(err.contains("pitch envelope"), "{err}");
        }
        // With the default 1.8 deg of amplitude: 52 deg of offset is inside the 60 deg
        // envelope less its 5 deg margin, 54 deg is not.
        assert!(apply(&cfg, "REF_P_OFS", 52f32.to_radians(), true).is_ok());
        assert!(apply(&cfg, "REF_P_OFS", 54f32.to_radians(), true).is_err());
        // 100 rad of yaw at the default 0.1 Hz: 63 rad/s.
        let err = apply(&cfg, "REF_Y_AMP", 100.0, true).unwrap_err();
        assert!(err.contains("rad/s"), "{err}");
        assert!(apply(&cfg, "REF_Y_AMP", 1.0, true).is_ok());
        let e = cfg.overlay_error(
            "[reference.pitch]\nshape = \"smooth_step\"\nfrom = 0.0\nto = 1e308\nstart_s = 0.0\nrise_s = 1.0\n",
        );
        assert!(e.contains("reference.pitch reaches"), "{e}");
        // The identification excitation is within both bounds.
        let id = aero_model::reference::ReferencePair::identification();
        assert!(cfg.safety.check_reference(&id).is_ok());
        assert!(id.yaw.peak_rate() > 0.1 && id.yaw.peak_rate() < 2.0 * std::f64::consts::PI);
    }
}
