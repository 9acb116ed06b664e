//! A device that reboots mid-motion zeroes its encoders where the beam stands. The
//! daemon's `Core` keeps its own angle frame across the reboot, so that the gains it
//! goes on learning after the operator re-arms are not biased by a shifted pitch
//! (the chaos run of docs/testing.md found `k̂_pp` 13–29 % off without it).
//!
//! The loop here is `aero sim`'s (the device model in lockstep), with an operator
//! who re-arms whenever the daemon is not armed.

use aero_bridge::rig::proto::{Hello, Message};
use aero_controller::pipeline::core::{Core, Handled};
use aero_controller::pipeline::safety::SafetyState;
use aero_controller::scenario::ScenarioConfig;
use aero_sim_device::device_model::DeviceModel;

struct Run {
    kpp: f64,
    kyy: f64,
    truth: f64,
    /// Largest |measured θ − true θ| over the last 10 s.
    frame_error: f64,
    reboots_seen: u32,
}

fn run(reboot_at_s: Option<f64>) -> Run {
    let mut cfg = ScenarioConfig::default();
    cfg.rig.faults.reboot_at_s = reboot_at_s;
    let duration = 60.0;
    let mut dev = DeviceModel::new(cfg.rig).unwrap();
    let mut core = Core::new(
        cfg.model,
        cfg.controller,
        cfg.ekf,
        cfg.reference.clone(),
        cfg.safety.pitch_envelope_deg,
    );
    let mut inbox = Vec::new();
    dev.exchange(Message::Hello(Hello::default()), &mut inbox);
    let mut frame_error: f64 = 0.0;
    let mut reboots_seen = 0;
    let mut not_armed_for = 0u32;
    let mut silent = 0;
    loop {
        let mut answer = None;
        for msg in inbox.drain(..) {
            match core.on_message(&msg) {
                Handled::Sample(out) => {
                    if out.transition.is_some_and(|t| t.reason.contains("reboot")) {
                        reboots_seen += 1;
                    }
                    let truth = dev.plant().rig.state.q[0];
                    if core.device_time_s() > duration - 10.0 {
                        frame_error = frame_error.max((out.row.y[0] - truth).abs());
                    }
                    answer = Some(out.command);
                }
                Handled::Info {
                    transition: Some(t),
                    ..
                } if t.reason.contains("reboot") => reboots_seen += 1,
                Handled::Resend(c) => answer = Some(c),
                _ => {}
            }
        }
        let Some(command) = answer else {
            silent += 1;
            assert!(silent < 5, "the device stopped answering");
            // A rebooted device streams again after a new handshake.
            dev.exchange(Message::Hello(Hello::default()), &mut inbox);
            continue;
        };
        silent = 0;
        dev.exchange(Message::Command(command), &mut inbox);
        core.after_send();
        if core.device_time_s() >= duration {
            break;
        }
        // The operator: re-arms a moment after the daemon stopped being armed.
        if core.state() == SafetyState::Armed {
            not_armed_for = 0;
        } else {
            not_armed_for += 1;
            if not_armed_for > 200 {
                core.arm(true, "operator").expect("arms");
            }
        }
    }
    let (kpp, kyy) = core.fl().ekf.gains();
    Run {
        kpp,
        kyy,
        truth: cfg.rig.truth.k_pp,
        frame_error,
        reboots_seen,
    }
}

#[test]
fn gains_stay_right_after_a_reboot_mid_motion() {
    let r = run(Some(25.0));
    assert_eq!(r.reboots_seen, 1, "the reboot was not seen as one");
    let err = |k: f64| (k / r.truth - 1.0).abs();
    assert!(
        err(r.kpp) < 0.01 && err(r.kyy) < 0.01,
        "k̂_pp {:.3} %, k̂_yy {:.3} % off the truth after the reboot",
        100.0 * err(r.kpp),
        100.0 * err(r.kyy)
    );
    // The measured pitch is in the first session's frame again: the true angle.
    assert!(
        r.frame_error < 2e-3,
        "pitch frame off by {:.2e} rad",
        r.frame_error
    );
}

#[test]
fn without_a_reboot_the_frame_is_the_encoders() {
    let r = run(None);
    assert_eq!(r.reboots_seen, 0);
    assert!(r.frame_error < 1e-3, "{:.2e}", r.frame_error);
    assert!((r.kpp / r.truth - 1.0).abs() < 1e-3);
}
