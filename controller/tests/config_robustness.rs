//! Any config text gets an answer — a config or an error naming the problem —
//! never a panic, and a config that is accepted is one the code can run.

use aero_controller::daemon::config::DaemonConfig;
use aero_controller::scenario::{self, Case};
use proptest::prelude::*;

const SCENARIO_KEYS: &[&str] = &[
    "duration_s",
    "rate_hz",
    "seed",
    "truth.k_pp",
    "rig.truth.k_pp",
    "rig.truth.i_p",
    "rig.device.rate_hz",
    "rig.device.seed",
    "rig.effects.motor_lag_s",
    "rig.effects.friction_nm",
    "rig.effects.quantize",
    "rig.effects.pitch_cpr",
    "rig.effects.angle_noise_std",
    "rig.faults.drop_rx",
    "rig.faults.corrupt",
    "rig.faults.reboot_at_s",
    "model.k_yy",
    "model.m",
    "controller.k1",
    "controller.v_max",
    "controller.min_conditioning",
    "controller.motor_lag_s",
    "ekf.identify",
    "ekf.q_diag",
    "ekf.r_diag",
    "ekf.k_pp_range",
    "ekf.max_trace",
    "noise.angle_std_rad",
    "safety.pitch_envelope_deg",
    "initial_state",
    "reference.pitch.shape",
    "reference.pitch.amplitude",
    "reference.yaw.frequency_hz",
    "reference.yaw.rise_s",
    "bogus",
];

const DAEMON_KEYS: &[&str] = &[
    "link.uri",
    "link.sample_timeout_ms",
    "link.reconnect_backoff_ms",
    "safety.pitch_envelope_deg",
    "sim.rate_hz",
    "rig.device.rate_hz",
    "rig.device.watchdog_ms",
    "rig.truth.k_pp",
    "rig.faults.delay_ms",
    "rig.effects.gyro",
    "mavlink.sysid",
    "mavlink.endpoints",
    "mavlink.attitude_hz",
    "mavlink.named_values_hz",
    "link.connect_timeout_s",
    "controller.k4",
    "ekf.p0_diag",
    "reference.pitch.shape",
    "nope.nope",
];

const VALUES: &[&str] = &[
    "0",
    "-1",
    "1e308",
    "-1e308",
    "1e-30",
    "nan",
    "inf",
    "-inf",
    "0.5",
    "24.0",
    "100000",
    "true",
    "\"sine\"",
    "\"smooth_square\"",
    "\"udp:127.0.0.1:0\"",
    "\"serial:\"",
    "\"\"",
    "[]",
    "[1.0]",
    "[0, 0]",
    "[1.0, 2.0]",
    "[1e9, -1e9, 0, 0, 0, 0]",
    "18446744073709551615",
    "{ a = 1 }",
    "\"x\"",
];

fn doc(pairs: &[(String, String)]) -> String {
    // Dotted keys are TOML: `truth.k_pp = 1` sets [truth] k_pp.
    pairs.iter().map(|(k, v)| format!("{k} = {v}\n")).collect()
}

fn pairs(keys: &'static [&'static str]) -> impl Strategy<Value = Vec<(String, String)>> {
    proptest::collection::vec(
        (
            proptest::sample::select(keys),
            proptest::sample::select(VALUES),
        )
            .prop_map(|(k, v)| (k.to_string(), v.to_string())),
        1..4,
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn scenario_config_never_panics(p in pairs(SCENARIO_KEYS)) {
        let text = doc(&p);
        match Case::Identified.preset().overlay_toml(&text) {
            Ok(mut cfg) => {
                // Accepted means runnable: a short run must not panic or produce NaN.
                cfg.duration_s = cfg.duration_s.min(0.05);
                cfg.rig.device.rate_hz = cfg.rig.device.rate_hz.min(2000.0);
                let m = scenario::run(&cfg, None, |_| {}, |_| {}).expect("validated");
                prop_assert!(m.max_abs_vp <= cfg.controller.v_max + 1e-9, "{text}");
            }
            Err(e) => prop_assert!(!e.to_string().is_empty()),
        }
    }

    #[test]
    fn daemon_config_never_panics(p in pairs(DAEMON_KEYS)) {
        let text = doc(&p);
        match DaemonConfig::default().overlay_toml(&text) {
            // Accepted means usable: the vehicle turns each stream rate into a period.
            Ok(cfg) => {
                for hz in [cfg.mavlink.attitude_hz, cfg.mavlink.named_values_hz] {
                    prop_assert!(
                        hz == 0.0 || std::time::Duration::try_from_secs_f32(1.0 / hz as f32).is_ok(),
                        "{text}"
                    );
                }
            }
            Err(e) => prop_assert!(!e.to_string().is_empty()),
        }
    }

    #[test]
    fn text_that_is_not_toml_is_an_error_saying_where(text in ".{0,200}") {
        if toml::from_str::<toml::Table>(&text).is_err() {
            for err in [
                DaemonConfig::default().overlay_toml(&text).unwrap_err().to_string(),
                Case::FixedWrongGains.preset().overlay_toml(&text).unwrap_err().to_string(),
            ] {
                prop_assert!(err.contains("line"), "{text:?}: {err}");
            }
        }
    }
}
