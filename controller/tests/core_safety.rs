//! The safety invariant of the per-sample pipeline, over any sequence of events
//! (public API only, no I/O): samples with any counts, timestamps, sequence
//! numbers and status bits; handshakes; timeouts, link losses and device faults;
//! arm and disarm requests; parameter changes through the daemon's own table.
//!
//! - no command is non-zero (or enabled) unless the state is ARMED;
//! - |V| ≤ `controller.v_max` in force, always;
//! - a sample whose pitch is beyond the envelope is answered with 0 V, disabled;
//! - nothing panics.

use aero_bridge::rig::proto::{DeviceInfo, PROTOCOL_VERSION, SensorSample, Status, VoltageCommand};
use aero_controller::daemon::config::DaemonConfig;
use aero_controller::daemon::params;
use aero_controller::pipeline::core::Core;
use aero_controller::pipeline::safety::SafetyState;
use proptest::prelude::*;

#[derive(Clone, Debug)]
enum Op {
    Info {
        pitch_cpr: u32,
        yaw_cpr: u32,
        rate_hz: u16,
    },
    Sample {
        seq: SeqStep,
        ts: TsStep,
        pitch_counts: i32,
        yaw_counts: i32,
        status: u8,
        after_send: bool,
    },
    Timeout(f64),
    LinkLost,
    DeviceFault,
    Arm(bool),
    Disarm,
    /// Parameter index (mod the table's length) and where in its range (or outside).
    SetParam(usize, f32),
}

#[derive(Clone, Copy, Debug)]
enum SeqStep {
    Next,
    Same,
    Ahead(u32),
    Any(u32),
}

#[derive(Clone, Copy, Debug)]
enum TsStep {
    Nominal,
    Ahead(u32),
    Any(u32),
}

fn op() -> impl Strategy<Value = Op> {
    let seq = prop_oneof![
        8 => Just(SeqStep::Next),
        1 => Just(SeqStep::Same),
        1 => (2u32..5000).prop_map(SeqStep::Ahead),
        1 => any::<u32>().prop_map(SeqStep::Any),
    ];
    let ts = prop_oneof![
        8 => Just(TsStep::Nominal),
        1 => (0u32..2_000_000).prop_map(TsStep::Ahead),
        1 => any::<u32>().prop_map(TsStep::Any),
    ];
    let counts = prop_oneof![8 => -700i32..700, 1 => any::<i32>()];
    let status = prop_oneof![6 => Just(0u8), 1 => any::<u8>()];
    prop_oneof![
        1 => (prop_oneof![Just(2880u32), 1u32..100_000], prop_oneof![Just(4096u32), 1u32..100_000],
              prop_oneof![Just(1000u16), 1u16..=u16::MAX])
            .prop_map(|(pitch_cpr, yaw_cpr, rate_hz)| Op::Info { pitch_cpr, yaw_cpr, rate_hz }),
        30 => (seq, ts, counts.clone(), counts, status, prop::bool::weighted(0.9))
            .prop_map(|(seq, ts, pitch_counts, yaw_counts, status, after_send)| Op::Sample {
                seq, ts, pitch_counts, yaw_counts, status, after_send,
            }),
        1 => (0.0f64..1e4).prop_map(Op::Timeout),
        1 => Just(Op::LinkLost),
        1 => Just(Op::DeviceFault),
        3 => any::<bool>().prop_map(Op::Arm),
        1 => Just(Op::Disarm),
        2 => (any::<usize>(), -0.5f32..1.5).prop_map(|(i, f)| Op::SetParam(i, f)),
    ]
}

/// The state of the loop as the invariant sees it.
struct Harness {
    core: Core,
    cfg: DaemonConfig,
    info: Option<DeviceInfo>,
    seq: u32,
    ts: u32,
    defs: Vec<aero_bridge::mav::ParamDef>,
}

fn is_zero(c: &VoltageCommand) -> bool {
    !c.enable && c.pitch_mv == 0 && c.yaw_mv == 0
}

impl Harness {
    fn new() -> Self {
        let cfg = DaemonConfig::default();
        let core = Core::new(
            cfg.model,
            cfg.controller,
            cfg.ekf,
            cfg.reference.clone(),
            cfg.safety.pitch_envelope_deg,
        );
        let defs = params::param_defs(&cfg);
        Harness {
            core,
            cfg,
            info: None,
            seq: 0,
            ts: 0,
            defs,
        }
    }

    fn step(&mut self, op: &Op) -> Result<(), TestCaseError> {
        match *op {
            Op::Info {
                pitch_cpr,
                yaw_cpr,
                rate_hz,
            } => {
                let info = DeviceInfo {
                    version: PROTOCOL_VERSION,
                    pitch_counts_per_rev: pitch_cpr,
                    yaw_counts_per_rev: yaw_cpr,
                    sample_rate_hz: rate_hz,
                    device_id: 1,
                    has_gyro: false,
                };
                self.info = Some(info);
                self.core.on_device_info(info);
            }
            Op::Sample {
                seq,
                ts,
                pitch_counts,
                yaw_counts,
                status,
                after_send,
            } => {
                self.seq = match seq {
                    SeqStep::Next => self.seq.wrapping_add(1),
                    SeqStep::Same => self.seq,
                    SeqStep::Ahead(n) => self.seq.wrapping_add(n),
                    SeqStep::Any(s) => s,
                };
                let period_us = self
                    .info
                    .map_or(1000, |i| (1e6 / f64::from(i.sample_rate_hz)) as u32);
                self.ts = match ts {
                    TsStep::Nominal => self.ts.wrapping_add(period_us),
                    TsStep::Ahead(d) => self.ts.wrapping_add(d),
                    TsStep::Any(t) => t,
                };
                let s = SensorSample {
                    seq: self.seq,
                    timestamp_us: self.ts,
                    pitch_counts,
                    yaw_counts,
                    gyro: None,
                    status: Status::from_byte(status),
                };
                if let Ok(out) = self.core.on_sample(&s) {
                    let c = out.command;
                    let state = self.core.state();
                    prop_assert!(
                        state == SafetyState::Armed || is_zero(&c),
                        "non-zero command {c:?} in {state:?}"
                    );
                    let (vp, vy) = c.volts();
                    // One millivolt of rounding in the wire format.
                    let v_max = self.cfg.controller.v_max + 1e-3;
                    prop_assert!(
                        vp.abs() <= v_max && vy.abs() <= v_max,
                        "|V| = ({vp}, {vy}) beyond v_max {v_max}"
                    );
                    let theta = self
                        .info
                        .expect("a sample was used")
                        .pitch_rad(pitch_counts);
                    if theta.abs() > self.cfg.safety.pitch_envelope_deg.to_radians() {
                        prop_assert!(
                            is_zero(&c),
                            "pitch {:.1}° beyond the envelope answered with {c:?}",
                            theta.to_degrees()
                        );
                        prop_assert_ne!(state, SafetyState::Armed);
                    }
                    if after_send {
                        self.core.after_send();
                    }
                }
            }
            Op::Timeout(ms) => {
                self.core.on_sample_timeout(ms);
            }
            Op::LinkLost => {
                self.core.on_link_lost("test".into());
            }
            Op::DeviceFault => {
                self.core.on_device_fault("test".into());
            }
            Op::Arm(link_ok) => {
                let _ = self.core.arm(link_ok, "test");
            }
            Op::Disarm => {
                self.core.disarm("test");
            }
            Op::SetParam(i, f) => {
                // As the daemon applies a ground station's PARAM_SET.
                let d = &self.defs[i % self.defs.len()];
                let value = d.min + (d.max - d.min) * f;
                let armed = self.core.state() == SafetyState::Armed;
                if let Ok((next, _)) = params::apply(&self.cfg, &d.name, value, armed) {
                    self.core.retune(next.controller, next.ekf);
                    self.core.set_envelope_deg(next.safety.pitch_envelope_deg);
                    if next.reference != self.cfg.reference {
                        self.core.set_reference(next.reference.clone());
                    }
                    self.cfg = next;
                }
            }
        }
        let stop = self.core.clone().stop_command();
        prop_assert!(is_zero(&stop), "stop command {stop:?}");
        Ok(())
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn no_voltage_outside_armed_and_within_limits(ops in prop::collection::vec(op(), 1..400)) {
        let mut h = Harness::new();
        for op in &ops {
            h.step(op)?;
        }
    }

    /// The same, from a rig that has shaken hands and been armed, so that most
    /// sequences spend their time where the motors are driven.
    #[test]
    fn armed_runs_keep_the_invariant(ops in prop::collection::vec(op(), 1..400)) {
        let mut h = Harness::new();
        h.step(&Op::Info { pitch_cpr: 2880, yaw_cpr: 4096, rate_hz: 1000 })?;
        for _ in 0..3 {
            h.step(&Op::Sample {
                seq: SeqStep::Next, ts: TsStep::Nominal, pitch_counts: 0, yaw_counts: 0,
                status: 0, after_send: true,
            })?;
        }
        h.step(&Op::Arm(true))?;
        prop_assert_eq!(h.core.state(), SafetyState::Armed);
        for op in &ops {
            h.step(op)?;
        }
    }
}
