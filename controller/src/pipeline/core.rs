//! One sensor sample in, one voltage command out: the daemon's per-sample work,
//! free of I/O so it can be tested and measured on its own.
//!
//! Order: counts → rad with the device's resolution → EKF update →
//! FL law → saturate → safety → command; after the command is on the wire, the
//! EKF is propagated over the device's measured period with the voltage the rig applies
//! in it: the command sent `command_delay_samples` samples ago (see [`LinkTiming`]).
//! A gap of lost samples is predicted across in nominal steps with the voltage the
//! device held; a gap longer than the sample timeout is never predicted across (it is a
//! failsafe anyway): the state estimate restarts at the measurement.

use aero_bridge::rig::proto::{
    DeviceInfo, Fault as DeviceFault, FaultCode, Message, PROTOCOL_VERSION, SensorSample, Status,
    VoltageCommand,
};
use nalgebra::Vector2;

use super::safety::{ArmCheck, Fault, Safety, SafetyState, Transition};
use super::session::Session;
pub use super::session::{Anomaly, SEQ_JUMP_SAMPLES, Skip};
use super::spec::LoopConfig;
use aero_model::control::ControlConfig;
use aero_model::ekf::{EkfConfig, EkfFault, Innovation};
use aero_model::fl_ekf::FlEkf;
use aero_model::model::{Input, Params};
use aero_model::monitor::IdState;
use aero_model::reference::{ReferencePair, Setpoint};

/// Samples after arming during which a watchdog bit still set from before is
/// forgiven: the device clears it only once our first enabling command arrives.
const WATCHDOG_GRACE_SAMPLES: u32 = 5;

/// Samples of a session after which a loop told to arm itself does (`aero run --arm`,
/// `aero sim`): the same moment on every path, so that their runs agree.
pub const AUTO_ARM_AFTER_SAMPLES: u64 = 1;

/// The most samples of command delay [`LinkTiming`] can describe.
pub const MAX_COMMAND_DELAY_SAMPLES: usize = 4;

/// How the link's timing looks to the estimator.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinkTiming {
    /// A gap between two samples longer than this (device time, s) is not predicted
    /// across.
    pub sample_timeout_s: f64,
    /// Samples between a command's answer and the period it is applied in: 0 in
    /// lockstep (the device steps with our command), 1 with a free-running device
    /// or the SPI bus (the command is latched at the next period boundary).
    pub command_delay_samples: usize,
}

impl Default for LinkTiming {
    /// Lockstep, with the daemon's default 20 ms sample timeout.
    fn default() -> Self {
        Self {
            sample_timeout_s: 0.02,
            command_delay_samples: 0,
        }
    }
}

/// What one sample produced.
#[derive(Clone, Debug)]
pub struct SampleOutput {
    /// The command to send (0 V and disabled unless armed).
    pub command: VoltageCommand,
    pub transition: Option<Transition>,
    pub row: LoopRow,
    /// Something odd about this sample's numbering or clock, for the log.
    pub anomaly: Option<Anomaly>,
    /// The estimator went bad on this sample and was started afresh, and this
    /// reset begins an occurrence (see [`RESET_OCCURRENCE_SAMPLES`]): say it, once
    /// ([`Core::last_estimator_reset`] has why). A flag rather than the reason: every
    /// sample's output is moved, and it is rare.
    pub estimator_reset: bool,
}

/// The estimator could no longer be trusted (non-finite or diverged) and was reset
/// to its initial state and covariance, the configured initial gains, and the
/// measurement of the sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EstimatorReset {
    /// Why.
    pub fault: EkfFault,
    /// The sample it happened at (the count of samples processed).
    pub at_sample: u64,
}

impl std::fmt::Display for EstimatorReset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: the estimator was reset to its initial state and gains (the gains \
             learnt so far are lost)",
            self.fault
        )
    }
}

/// Resets fewer than this many samples after the last one are the same occurrence
/// (a burst of absurd samples can spoil a fresh filter again and again): said once.
pub const RESET_OCCURRENCE_SAMPLES: u64 = 1000;

/// One sample's numbers, for the recorder, the status line and MAVLink.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LoopRow {
    /// Device time since the first sample of this session (s).
    pub t: f64,
    pub seq: u32,
    /// Measured `[θ, ψ]` (rad).
    pub y: [f64; 2],
    /// Estimated `[θ, θ̇, ψ, ψ̇]`.
    pub x_hat: [f64; 4],
    pub kpp_hat: f64,
    pub kyy_hat: f64,
    /// Cross-gain estimates (the model's when `ekf.identify` is not "all").
    pub kpy_hat: f64,
    pub kyp_hat: f64,
    /// The identification monitor's verdict.
    pub id_state: IdState,
    /// Voltages sent (V).
    pub vp: f64,
    pub vy: f64,
    pub theta_ref: f64,
    pub psi_ref: f64,
    /// Trace of the EKF covariance: its health at a glance.
    pub trace_p: f64,
    pub nis: f64,
    /// This sample's innovation `[θ, ψ]` (rad) and its variance per axis (rad²).
    pub innovation: [f64; 2],
    pub innovation_var: [f64; 2],
    pub state: Option<SafetyState>,
    pub status_bits: u8,
    /// The law's voltage hit its limit.
    pub saturated: bool,
    /// The decoupling matrix was near-singular and regularised.
    pub regularised: bool,
}

/// What one message from the rig came to (see [`Core::on_message`]).
#[derive(Clone, Debug)]
pub enum Handled {
    /// A sample was processed: send `command`, then call [`Core::after_send`].
    Sample(SampleOutput),
    /// The device asked again for the answer to its last sample (ours was lost):
    /// send this again; the estimate does not step.
    Resend(VoltageCommand),
    /// A sample that was not acted on, and why.
    Skipped(Skip),
    /// A handshake: the device's description, and the fault if it means a reboot.
    Info {
        info: DeviceInfo,
        transition: Option<Transition>,
    },
    /// A handshake from a device that speaks another protocol version: not taken
    /// (its samples cannot be read), the rig failed safe if it was driven, and why,
    /// naming both versions. A shell on a real link stops on it.
    Incompatible {
        why: String,
        transition: Option<Transition>,
    },
    /// A fault message: the transition it caused, or why it was benign.
    Fault(Result<Option<Transition>, String>),
    /// Nothing for the loop (heartbeats, messages only a device takes).
    Ignored,
}

/// Seconds of `us` microseconds, correctly rounded (no accumulated error).
fn us_to_s(us: u64) -> f64 {
    us as f64 / 1e6
}

#[derive(Clone, Debug)]
pub struct Core {
    fl: FlEkf,
    reference: ReferencePair,
    envelope_rad: f64,
    safety: Safety,
    session: Session,
    /// Seconds the EKF has been propagated since the last sample.
    predicted_s: f64,
    /// The last measured sample period (s).
    period_s: f64,
    /// The voltage sent with the last command (what the device holds).
    last_u: Input,
    /// The voltages of the last commands, newest first: `applied[d]` is what the
    /// rig applies over the period after the latest sample with `d` of delay.
    applied: [Input; MAX_COMMAND_DELAY_SAMPLES + 1],
    timing: LinkTiming,
    cmd_seq: u32,
    last_command: Option<VoltageCommand>,
    /// Device time (µs), summed from the samples' timestamps in integers: a long
    /// run's times carry no accumulated round-off.
    device_time_us: u64,
    /// Device time at which the current arming began: the reference starts there.
    armed_at_us: u64,
    armed_samples: u32,
    last_theta: f64,
    samples: u64,
    /// Arm once, on the [`AUTO_ARM_AFTER_SAMPLES`]th sample of a session, saying
    /// this as the reason.
    auto_arm: Option<&'static str>,
    /// Stop once this much device time is covered (s).
    duration_s: Option<f64>,
    /// Estimator resets: every one, and the occurrences said.
    resets: u64,
    reset_occurrences: u64,
    last_reset: Option<EstimatorReset>,
}

/// What happened once a sample's command was on the wire ([`Core::on_sent`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Sent {
    /// Arming by itself ([`Core::arm_when_streaming`]) took this transition.
    pub armed: Option<Transition>,
    /// Arming by itself was refused, and why.
    pub refused: Option<String>,
    /// The run has covered the duration of [`Core::stop_after`]: stop.
    pub done: bool,
}

impl Core {
    /// The loop `cfg` describes: the one way `aero run` and `aero sim` start it.
    pub fn from_config(cfg: &impl LoopConfig) -> Self {
        let spec = cfg.loop_spec();
        Self::new(
            *spec.model,
            *spec.control,
            *spec.ekf,
            spec.reference.clone(),
            spec.safety.pitch_envelope_deg,
        )
    }

    pub fn new(
        model: Params,
        control: ControlConfig,
        ekf: EkfConfig,
        reference: ReferencePair,
        pitch_envelope_deg: f64,
    ) -> Self {
        Self {
            fl: FlEkf::new(model, control, ekf),
            reference,
            envelope_rad: pitch_envelope_deg.to_radians(),
            safety: Safety::default(),
            session: Session::default(),
            predicted_s: 0.0,
            period_s: 1e-3,
            last_u: Input::zeros(),
            applied: [Input::zeros(); MAX_COMMAND_DELAY_SAMPLES + 1],
            timing: LinkTiming::default(),
            cmd_seq: 0,
            last_command: None,
            device_time_us: 0,
            armed_at_us: 0,
            armed_samples: 0,
            last_theta: 0.0,
            samples: 0,
            auto_arm: None,
            duration_s: None,
            resets: 0,
            reset_occurrences: 0,
            last_reset: None,
        }
    }

    /// Arms once, after the first [`AUTO_ARM_AFTER_SAMPLES`] samples of a session
    /// (in [`Core::on_sent`]), giving `source` as the reason.
    pub fn arm_when_streaming(&mut self, source: &'static str) {
        self.auto_arm = Some(source);
    }

    /// Ends the run once `duration_s` of device time is covered ([`Sent::done`]).
    pub fn stop_after(&mut self, duration_s: Option<f64>) {
        self.duration_s = duration_s;
    }

    pub fn state(&self) -> SafetyState {
        self.safety.state()
    }

    pub fn safety(&self) -> &Safety {
        &self.safety
    }

    pub fn fl(&self) -> &FlEkf {
        &self.fl
    }

    pub fn device_info(&self) -> Option<&DeviceInfo> {
        self.session.info()
    }

    pub fn samples(&self) -> u64 {
        self.samples
    }

    pub fn device_time_s(&self) -> f64 {
        us_to_s(self.device_time_us)
    }

    /// Estimator resets so far: `(occurrences, resets)` (see [`EstimatorReset`]).
    pub fn estimator_resets(&self) -> (u64, u64) {
        (self.reset_occurrences, self.resets)
    }

    /// The last estimator reset, if there was one.
    pub fn last_estimator_reset(&self) -> Option<EstimatorReset> {
        self.last_reset
    }

    /// Sets the link's timing (default: lockstep, 20 ms timeout). The delay is
    /// capped at [`MAX_COMMAND_DELAY_SAMPLES`].
    pub fn set_link_timing(&mut self, timing: LinkTiming) {
        self.timing = LinkTiming {
            command_delay_samples: timing.command_delay_samples.min(MAX_COMMAND_DELAY_SAMPLES),
            ..timing
        };
    }

    pub fn link_timing(&self) -> LinkTiming {
        self.timing
    }

    /// Changes the reference between two samples (it restarts at t = 0 when armed).
    pub fn set_reference(&mut self, reference: ReferencePair) {
        self.reference = reference;
    }

    pub fn reference(&self) -> &ReferencePair {
        &self.reference
    }

    /// Applies retuned controller and filter settings between two samples.
    pub fn retune(&mut self, control: ControlConfig, ekf: EkfConfig) {
        self.fl.control = control;
        self.fl.ekf.retune(ekf);
    }

    pub fn set_envelope_deg(&mut self, deg: f64) {
        self.envelope_rad = deg.to_radians();
    }

    /// The pitch envelope the safety checks use (°).
    pub fn envelope_deg(&self) -> f64 {
        self.envelope_rad.to_degrees()
    }

    /// A DeviceInfo arrived: a new session. A second one while samples were
    /// flowing means the device rebooted.
    pub fn on_device_info(&mut self, info: DeviceInfo) -> Option<Transition> {
        let rebooted = self.session.on_device_info(info);
        self.period_s = info.sample_period_s();
        self.fl.ekf.set_nominal_period(self.period_s);
        self.new_session();
        if rebooted {
            self.safety.fault(Fault::DeviceReboot)
        } else {
            None
        }
    }

    /// Where this session's encoder zero stands in the first session's frame (rad).
    pub fn encoder_zero_rad(&self) -> [f64; 2] {
        self.session.encoder_zero_rad()
    }

    /// What a new session voids of the loop's own state: the voltages the device
    /// held and the answer it had.
    fn new_session(&mut self) {
        self.predicted_s = 0.0;
        self.last_u = Input::zeros();
        self.applied = [Input::zeros(); MAX_COMMAND_DELAY_SAMPLES + 1];
        self.last_command = None;
    }

    /// Processes one sample, or says why it was skipped.
    pub fn on_sample(&mut self, s: &SensorSample) -> Result<SampleOutput, Skip> {
        let ekf = &self.fl.ekf;
        let arrival = self.session.on_sample(s, self.last_command.is_some(), || {
            let x = ekf.state();
            [x[0], x[2]]
        })?;
        let info = arrival.info;
        let anomaly = arrival.anomaly;
        let mut transition = None;
        if arrival.restarted {
            transition = self.safety.fault(Fault::DeviceReboot);
            self.new_session();
        }
        if let Some(elapsed) = arrival.elapsed {
            let dt = elapsed.s;
            if dt > self.timing.sample_timeout_s {
                // Too long to predict across: the estimate restarts at this
                // measurement, and a controlled rig fails safe.
                self.session.restart_estimate();
                if self.safety.motors_enabled() {
                    transition =
                        transition.or(self.safety.fault(Fault::SampleTimeout { ms: dt * 1e3 }));
                }
            } else if dt > self.predicted_s + 1e-9 {
                // Lost samples: the device held the last voltage meanwhile
                // (split into nominal steps by the filter).
                self.fl.predict(&self.last_u, dt - self.predicted_s);
            }
            self.period_s = dt / f64::from(elapsed.periods);
            self.device_time_us += elapsed.us;
        }
        self.samples += 1;

        let zero_rad = self.session.encoder_zero_rad();
        let raw_pitch = info.pitch_rad(s.pitch_counts);
        let y = Vector2::new(
            raw_pitch + zero_rad[0],
            info.yaw_rad(s.yaw_counts) + zero_rad[1],
        );
        // The envelope holds in both frames, the carried one and the device's own:
        // a frame carried wrongly (a long power cycle) must not hide a breach.
        self.last_theta = if raw_pitch.abs() > y[0].abs() {
            raw_pitch
        } else {
            y[0]
        };
        if self.session.take_estimate_restart() {
            self.fl.ekf.restart_state([y[0], 0.0, y[1], 0.0]);
        }
        let armed = self.safety.motors_enabled();
        let r = if armed {
            self.reference
                .eval(us_to_s(self.device_time_us - self.armed_at_us))
        } else {
            // Disarmed: hold the reference's start so arming begins smoothly.
            self.reference.eval(0.0)
        };
        // Learn the gains only while the motors are driven: at 0 V they are
        // unobservable and would wander.
        self.fl.ekf.set_learning(armed);
        let out = self.fl.correct_and_control(&y, &r);
        // A filter that went bad (in this update or the prediction before it) never
        // recovers by itself: NaN stays NaN, and every arm would be refused. A
        // controlled rig fails safe on it (the law's voltage from such a state is
        // 0 V anyway); then the filter starts afresh at this measurement, so the rig
        // can be armed again. It follows from the samples alone: replay repeats it.
        let estimator_reset = match self.fl.ekf.health() {
            Ok(()) => false,
            Err(e) => {
                if self.safety.motors_enabled() {
                    transition = transition.or(self.safety.fault(Fault::Estimator(e.to_string())));
                }
                self.fl.reset();
                self.fl.ekf.restart_state([y[0], 0.0, y[1], 0.0]);
                self.fl.ekf.set_learning(self.safety.motors_enabled());
                self.resets += 1;
                let new_occurrence = self
                    .last_reset
                    .is_none_or(|last| self.samples - last.at_sample >= RESET_OCCURRENCE_SAMPLES);
                self.last_reset = Some(EstimatorReset {
                    fault: e,
                    at_sample: self.samples,
                });
                self.reset_occurrences += u64::from(new_occurrence);
                new_occurrence
            }
        };

        if armed {
            self.armed_samples = self.armed_samples.saturating_add(1);
        }
        if let Some(fault) = self.check(s.status, self.last_theta) {
            transition = transition.or(self.safety.fault(fault));
        }
        let u = if self.safety.motors_enabled() {
            out.control.u
        } else {
            Input::zeros()
        };
        self.cmd_seq = self.cmd_seq.wrapping_add(1);
        let command = VoltageCommand::from_volts(
            self.cmd_seq,
            s.seq,
            u[0],
            u[1],
            self.safety.motors_enabled(),
        );
        // The device applies the millivolts we send, not our f64s.
        let (vp, vy) = command.volts();
        self.last_u = if command.enable {
            Input::new(vp, vy)
        } else {
            Input::zeros()
        };
        self.applied.copy_within(0..MAX_COMMAND_DELAY_SAMPLES, 1);
        self.applied[0] = self.last_u;
        self.last_command = Some(command);
        Ok(SampleOutput {
            command,
            transition,
            anomaly,
            estimator_reset,
            row: LoopRow {
                saturated: out.control.saturated,
                regularised: out.control.regularised,
                ..self.row(s, &y, &r, &out.innovation)
            },
        })
    }

    fn row(&self, s: &SensorSample, y: &Vector2<f64>, r: &Setpoint, inn: &Innovation) -> LoopRow {
        let x_hat = self.fl.ekf.state();
        let g = self.fl.ekf.all_gains();
        LoopRow {
            t: self.device_time_s(),
            seq: s.seq,
            y: [y[0], y[1]],
            x_hat: [x_hat[0], x_hat[1], x_hat[2], x_hat[3]],
            kpp_hat: g.k_pp,
            kyy_hat: g.k_yy,
            kpy_hat: g.k_py,
            kyp_hat: g.k_yp,
            id_state: self.fl.id_state(),
            vp: self.last_u[0],
            vy: self.last_u[1],
            theta_ref: r.pos[0],
            psi_ref: r.pos[1],
            trace_p: self.fl.ekf.trace_p(),
            nis: inn.nis,
            innovation: inn.residual.into(),
            innovation_var: inn.variance.into(),
            state: Some(self.safety.state()),
            status_bits: s.status.bits(),
            saturated: false,
            regularised: false,
        }
    }

    fn check(&self, status: Status, theta: f64) -> Option<Fault> {
        if theta.abs() > self.envelope_rad {
            return Some(Fault::PitchEnvelope {
                theta_deg: theta.to_degrees(),
                limit_deg: self.envelope_rad.to_degrees(),
            });
        }
        if let Err(e) = self.fl.ekf.health() {
            return Some(Fault::Estimator(e.to_string()));
        }
        if status.contains(Status::FAULT) {
            return Some(Fault::Device("fault bit set in the sensor sample".into()));
        }
        if self.safety.motors_enabled()
            && self.armed_samples > WATCHDOG_GRACE_SAMPLES
            && status.contains(Status::WATCHDOG_TRIPPED)
        {
            return Some(Fault::DeviceWatchdog);
        }
        None
    }

    /// Takes `command` as what answered the last sample instead of the one
    /// [`Core::on_sample`] made: the filter then predicts with the voltage the
    /// rig was really sent. For replaying a record with another configuration,
    /// open loop (the rig's motion is the record's).
    pub fn use_command(&mut self, command: VoltageCommand) {
        let (vp, vy) = command.volts();
        self.last_u = if command.enable {
            Input::new(vp, vy)
        } else {
            Input::zeros()
        };
        self.applied[0] = self.last_u;
        self.last_command = Some(command);
    }

    /// The command that answered the last sample (to repeat for a duplicate).
    pub fn last_command(&self) -> Option<VoltageCommand> {
        self.last_command
    }

    /// Call once a sample's command is on the wire (not after a resend): propagates
    /// the estimate, off the turnaround path, then arms if it was asked to
    /// ([`Core::arm_when_streaming`]) and says whether the run is done
    /// ([`Core::stop_after`]). `link_healthy` is the shell's knowledge that samples
    /// arrive in time. The one rule both loops follow after sending.
    pub fn on_sent(&mut self, link_healthy: bool) -> Sent {
        self.after_send();
        let mut sent = Sent {
            done: self.duration_s.is_some_and(|d| self.ran_for(d)),
            ..Sent::default()
        };
        if let Some(source) = self.auto_arm
            && !sent.done
            && self.session.samples() >= AUTO_ARM_AFTER_SAMPLES
        {
            self.auto_arm = None;
            match self.arm(link_healthy, source) {
                Ok(t) => sent.armed = t,
                Err(why) => sent.refused = Some(why),
            }
        }
        sent
    }

    /// Propagates the estimate over the last measured period with the voltage the
    /// rig applies in it (the command sent `command_delay_samples` ago).
    pub fn after_send(&mut self) {
        let u = self.applied[self.timing.command_delay_samples];
        self.fl.predict(&u, self.period_s);
        self.predicted_s = self.period_s;
    }

    /// One message from the rig, whatever it is: the per-message rule every loop
    /// follows (`aero run` on a wire, `aero sim` in process).
    pub fn on_message(&mut self, msg: &Message) -> Handled {
        match msg {
            Message::Sample(s) => match self.on_sample(s) {
                Ok(out) => Handled::Sample(out),
                Err(Skip::Duplicate) => match self.last_command {
                    Some(c) => Handled::Resend(c),
                    None => Handled::Skipped(Skip::Duplicate),
                },
                Err(skip) => Handled::Skipped(skip),
            },
            Message::Info(info) if info.version != PROTOCOL_VERSION => {
                let why = format!(
                    "the rig speaks protocol v{}, this host v{PROTOCOL_VERSION}: update the \
                     one that is older (docs/protocol.md)",
                    info.version
                );
                self.session.forget_device();
                let transition = self.safety.fault(Fault::Device(why.clone()));
                Handled::Incompatible { why, transition }
            }
            Message::Info(info) => Handled::Info {
                info: *info,
                transition: self.on_device_info(*info),
            },
            Message::Fault(f) => Handled::Fault(self.on_fault_message(f)),
            Message::Hello(_) | Message::Command(_) | Message::Heartbeat(_) => Handled::Ignored,
        }
    }

    /// No sample for `ms`.
    pub fn on_sample_timeout(&mut self, ms: f64) -> Option<Transition> {
        self.safety.fault(Fault::SampleTimeout { ms })
    }

    pub fn on_link_lost(&mut self, why: String) -> Option<Transition> {
        self.safety.fault(Fault::LinkLost(why))
    }

    /// A fault message from the device.
    pub fn on_device_fault(&mut self, why: String) -> Option<Transition> {
        self.safety.fault(Fault::Device(why))
    }

    /// A `Fault` message from the device: `Ok` with the transition it caused, or
    /// `Err` with a description when it is benign — a watchdog trip while not armed
    /// (nothing was being commanded, so there is nothing to fail safe from).
    pub fn on_fault_message(&mut self, f: &DeviceFault) -> Result<Option<Transition>, String> {
        let what = aero_bridge::rig::link::fault_names::describe(f);
        if f.code == FaultCode::WATCHDOG && self.state() != SafetyState::Armed {
            Err(format!("device watchdog while not armed ({what})"))
        } else {
            Ok(self.on_device_fault(what))
        }
    }

    /// Whether the run has covered `duration_s` of device time (to within half a
    /// period, so that summed timestamps' round-off cannot add a sample): the one rule
    /// `aero run --duration` and `aero sim` stop by.
    fn ran_for(&self, duration_s: f64) -> bool {
        self.device_time_s() + 0.5 * self.period_s >= duration_s
    }

    /// `link_healthy` is the shell's knowledge that samples arrive in time.
    pub fn arm(&mut self, link_healthy: bool, source: &str) -> Result<Option<Transition>, String> {
        let check = ArmCheck {
            link_healthy: link_healthy && self.session.streaming(),
            in_envelope: self.last_theta.abs() <= self.envelope_rad,
            estimator_ok: self.fl.ekf.health().is_ok(),
            device_ok: true,
        };
        let t = self.safety.arm(check, source)?;
        if t.is_some() {
            self.armed_at_us = self.device_time_us;
            self.armed_samples = 0;
        }
        Ok(t)
    }

    pub fn disarm(&mut self, source: &str) -> Option<Transition> {
        self.safety.disarm(source)
    }

    /// The command that stops the motors (shutdown, link loss).
    pub fn stop_command(&mut self) -> VoltageCommand {
        self.cmd_seq = self.cmd_seq.wrapping_add(1);
        self.last_u = Input::zeros();
        self.applied[0] = Input::zeros();
        VoltageCommand::from_volts(
            self.cmd_seq,
            self.session.last_seq().unwrap_or(0),
            0.0,
            0.0,
            false,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::session::tests::info;

    fn core() -> Core {
        Core::new(
            Params::default(),
            ControlConfig::default(),
            EkfConfig::default(),
            ReferencePair::default(),
            60.0,
        )
    }

    fn sample(seq: u32, pitch_counts: i32, status: Status) -> SensorSample {
        SensorSample {
            seq,
            timestamp_us: seq * 1000,
            pitch_counts,
            yaw_counts: 0,
            gyro: None,
            status,
        }
    }

    #[test]
    fn the_sessions_anomalies_reach_the_samples_output() {
        // Which numbers and clocks are anomalies: session.rs's tests.
        let mut c = core();
        c.on_device_info(info());
        let mut run = |seq: u32, timestamp_us: u32| {
            let s = SensorSample {
                timestamp_us,
                ..sample(seq, 0, Status::empty())
            };
            c.on_sample(&s).unwrap().anomaly
        };
        assert_eq!(run(0, 0), None);
        assert_eq!(run(1_000_002, 1000), Some(Anomaly::SeqJump(1_000_002)));
        assert_eq!(
            run(1_000_003, 1000),
            Some(Anomaly::TimestampStalled { delta_us: 0 })
        );
    }

    #[test]
    fn a_device_of_another_protocol_version_is_not_taken() {
        for version in [0, PROTOCOL_VERSION + 1, 255] {
            let mut c = core();
            let handled = c.on_message(&Message::Info(DeviceInfo { version, ..info() }));
            let Handled::Incompatible { why, .. } = handled else {
                panic!("v{version} taken: {handled:?}");
            };
            assert!(
                why.contains(&format!(
                    "protocol v{version}, this host v{PROTOCOL_VERSION}"
                )),
                "{why}"
            );
            assert!(c.device_info().is_none());
            assert!(c.arm(true, "test").is_err(), "v{version} armed");
        }
        // A taken rig that answers again in another version fails safe.
        let mut c = core();
        c.on_device_info(info());
        c.on_sample(&sample(0, 0, Status::empty())).unwrap();
        c.arm(true, "test").unwrap();
        c.on_sample(&sample(1, 0, Status::empty())).unwrap();
        let handled = c.on_message(&Message::Info(DeviceInfo {
            version: 2,
            ..info()
        }));
        assert!(matches!(
            handled,
            Handled::Incompatible {
                transition: Some(_),
                ..
            }
        ));
        assert_eq!(c.state(), SafetyState::Failsafe);
    }

    /// A glitching encoder: 0.3 s of absurd encoder counts, then 7 s of sane ones.
    fn extreme_then_sane(c: &mut Core) -> Vec<Handled> {
        let mut seen = Vec::new();
        c.on_message(&Message::Info(info()));
        for seq in 0..7300u32 {
            let counts = match seq {
                0..300 if seq % 2 == 0 => i32::MIN,
                0..300 => i32::MAX,
                _ => 0,
            };
            let s = SensorSample {
                yaw_counts: counts,
                ..sample(seq, counts, Status::empty())
            };
            seen.push(c.on_message(&Message::Sample(s)));
            c.on_sent(true);
        }
        seen
    }

    #[test]
    fn extreme_counts_leave_the_estimator_healthy_after_sane_samples_and_the_rig_armable() {
        let mut c = core();
        let said: Vec<u64> = extreme_then_sane(&mut c)
            .into_iter()
            .enumerate()
            .filter_map(|(i, h)| match h {
                Handled::Sample(out) if out.estimator_reset => Some(i as u64),
                _ => None,
            })
            .collect();
        let (occurrences, resets) = c.estimator_resets();
        assert_eq!(said.len(), 1, "said once: {said:?}");
        assert!(said[0] < 300, "among the absurd samples: {said:?}");
        let last = c.last_estimator_reset().unwrap();
        // A filter restarted at an absurd angle can diverge again once the sane
        // samples come: the same occurrence.
        assert!(last.at_sample < 300 + RESET_OCCURRENCE_SAMPLES, "{last:?}");
        // It diverges on its way to NaN: caught there, or at NaN.
        assert!(last.to_string().starts_with("EKF"), "{last}");
        assert_eq!(occurrences, 1);
        assert!(resets >= 1);
        assert!(
            c.fl().ekf.health().is_ok(),
            "{:?}: {:?}",
            c.fl().ekf.health(),
            c.fl().ekf.augmented_state()
        );
        c.arm(true, "test").unwrap().unwrap();
        assert_eq!(c.state(), SafetyState::Armed);
    }

    #[test]
    fn an_armed_rig_whose_estimator_diverges_fails_safe_once_and_can_be_armed_again() {
        // A divergence limit the covariance's growth reaches every few samples.
        let ekf = EkfConfig {
            max_trace: 100.0,
            ..EkfConfig::default()
        };
        let mut c = Core::new(
            Params::default(),
            ControlConfig::default(),
            ekf,
            ReferencePair::default(),
            60.0,
        );
        c.on_device_info(info());
        c.on_sample(&sample(0, 0, Status::empty())).unwrap();
        c.after_send();
        c.arm(true, "test").unwrap().unwrap();
        let (mut said, mut transitions) = (Vec::new(), Vec::new());
        for seq in 1..200 {
            let out = c.on_sample(&sample(seq, 0, Status::empty())).unwrap();
            // A prediction may spoil it again: the next sample mends that.
            assert!(c.fl().ekf.health().is_ok(), "healthy after every sample");
            c.after_send();
            if out.estimator_reset {
                assert!(!out.command.enable && out.command.pitch_mv == 0);
                said.push(c.last_estimator_reset().unwrap());
            }
            transitions.extend(out.transition);
        }
        assert_eq!(transitions.len(), 1, "{transitions:?}");
        assert_eq!(transitions[0].to, SafetyState::Failsafe);
        assert!(
            transitions[0].reason.contains("estimator fault")
                && transitions[0].reason.contains("trace"),
            "{}",
            transitions[0].reason
        );
        assert_eq!(said.len(), 1, "{said:?}");
        let (occurrences, resets) = c.estimator_resets();
        assert_eq!(occurrences, 1);
        assert!(resets > 1, "it diverged again and again: {resets}");
        c.arm(true, "test").unwrap().unwrap();
    }

    #[test]
    fn disarmed_sends_zero_and_arming_needs_samples() {
        let mut c = core();
        assert_eq!(
            c.on_sample(&sample(0, 0, Status::empty())).unwrap_err(),
            Skip::NoDeviceInfo
        );
        assert!(c.arm(true, "test").is_err(), "no handshake yet");
        c.on_device_info(info());
        let out = c.on_sample(&sample(0, 10, Status::empty())).unwrap();
        assert!(!out.command.enable);
        assert_eq!((out.command.pitch_mv, out.command.yaw_mv), (0, 0));
        assert_eq!(out.command.answers, 0);
        assert!((out.row.y[0] - 10.0 * std::f64::consts::TAU / 2880.0).abs() < 1e-15);
        c.after_send();
        assert!(c.arm(false, "test").is_err(), "link not healthy");
        c.arm(true, "test").unwrap().unwrap();
        let out = c.on_sample(&sample(1, 10, Status::empty())).unwrap();
        assert!(out.command.enable);
        assert_eq!(out.command.answers, 1);
        assert_ne!((out.command.pitch_mv, out.command.yaw_mv), (0, 0));
    }

    #[test]
    fn envelope_breach_and_device_fault_go_to_failsafe_with_zero_volts() {
        let mut c = core();
        c.on_device_info(info());
        c.on_sample(&sample(0, 0, Status::empty())).unwrap();
        c.after_send();
        c.arm(true, "test").unwrap();
        // 61° of 2880 counts/rev.
        let out = c.on_sample(&sample(1, 488, Status::empty())).unwrap();
        let t = out.transition.expect("a transition");
        assert_eq!(t.to, SafetyState::Failsafe);
        assert!(t.reason.contains("envelope"), "{}", t.reason);
        assert!(!out.command.enable && out.command.pitch_mv == 0);

        let mut c = core();
        c.on_device_info(info());
        let out = c.on_sample(&sample(0, 0, Status::FAULT)).unwrap();
        assert_eq!(out.transition.unwrap().to, SafetyState::Failsafe);
    }

    #[test]
    fn stale_samples_are_skipped_and_reboots_detected() {
        let mut c = core();
        c.on_device_info(info());
        for seq in 0..200 {
            c.on_sample(&sample(seq, 0, Status::empty())).unwrap();
            c.after_send();
        }
        assert_eq!(
            c.on_sample(&sample(150, 0, Status::empty())).unwrap_err(),
            Skip::Stale
        );
        c.arm(true, "test").unwrap();
        let out = c.on_sample(&sample(0, 0, Status::empty())).unwrap();
        let t = out.transition.unwrap();
        assert!(t.reason.contains("rebooted"), "{}", t.reason);
        assert!((c.device_time_s() - 0.199).abs() < 1e-9);
    }

    /// 200 samples at 100 counts of pitch, then `then`: the frame it leaves and the
    /// filter's `[θ̂, ψ̂]` before it.
    fn zero_after(then: impl FnOnce(&mut Core)) -> (Core, [f64; 2], [f64; 2]) {
        let mut c = core();
        c.on_device_info(info());
        for seq in 0..200 {
            c.on_sample(&sample(seq, 100, Status::empty())).unwrap();
            c.after_send();
        }
        let x = c.fl().ekf.state();
        then(&mut c);
        let zero = c.encoder_zero_rad();
        (c, zero, [x[0], x[2]])
    }

    #[test]
    fn a_reboot_keeps_the_angle_frame_and_a_reconnect_or_another_rig_does_not_move_it() {
        // A new handshake, then sequence numbers from 0: the device booted again, with
        // its zero where the filter had the beam.
        let (mut c, zero, before) = zero_after(|c| {
            c.on_device_info(info());
            c.on_sample(&sample(0, 0, Status::empty())).unwrap();
        });
        assert!(before[0] > 0.1);
        assert_eq!(zero, before);
        let out = c.on_sample(&sample(1, 3, Status::empty())).unwrap();
        assert_eq!(out.row.y[0], zero[0] + info().pitch_rad(3));
        c.after_send();
        // The envelope (60°) holds in the carried frame: 50° read is 62° there.
        c.arm(true, "test").unwrap();
        let out = c.on_sample(&sample(2, 400, Status::empty())).unwrap();
        let t = out.transition.expect("a breach");
        assert!(t.reason.contains("envelope"), "{}", t.reason);
        // The same without a handshake (a restart seen in the stream).
        let (_, zero, before) = zero_after(|c| {
            c.on_sample(&sample(0, 0, Status::empty())).unwrap();
        });
        assert_eq!(zero, before);
        // A host that only reconnected: the numbers go on, the encoders too.
        let (_, zero, _) = zero_after(|c| {
            c.on_device_info(info());
            c.on_sample(&sample(210, 100, Status::empty())).unwrap();
        });
        assert_eq!(zero, [0.0; 2]);
        // Another rig: its own zero.
        let (_, zero, _) = zero_after(|c| {
            c.on_device_info(DeviceInfo {
                device_id: info().device_id + 1,
                ..info()
            });
            c.on_sample(&sample(0, 0, Status::empty())).unwrap();
        });
        assert_eq!(zero, [0.0; 2]);
    }

    #[test]
    fn watchdog_bit_faults_only_after_the_grace() {
        let mut c = core();
        c.on_device_info(info());
        c.on_sample(&sample(0, 0, Status::WATCHDOG_TRIPPED))
            .unwrap();
        c.after_send();
        c.arm(true, "test").unwrap();
        for seq in 1..=WATCHDOG_GRACE_SAMPLES {
            let out = c
                .on_sample(&sample(seq, 0, Status::WATCHDOG_TRIPPED))
                .unwrap();
            assert!(out.transition.is_none());
            c.after_send();
        }
        let out = c
            .on_sample(&sample(
                WATCHDOG_GRACE_SAMPLES + 1,
                0,
                Status::WATCHDOG_TRIPPED,
            ))
            .unwrap();
        assert_eq!(out.transition.unwrap().to, SafetyState::Failsafe);
    }

    #[test]
    fn lost_samples_propagate_the_filter_over_the_gap() {
        // Two cores see the same motion; one misses nine samples. Both must end
        // with the same device time and a similar estimate.
        let mut full = core();
        let mut gappy = core();
        for c in [&mut full, &mut gappy] {
            c.on_device_info(info());
        }
        for seq in 0..=20 {
            let s = sample(seq, seq as i32, Status::empty());
            full.on_sample(&s).unwrap();
            full.after_send();
            if !(5..15).contains(&seq) {
                gappy.on_sample(&s).unwrap();
                gappy.after_send();
            }
        }
        assert!((full.device_time_s() - gappy.device_time_s()).abs() < 1e-12);
        let (a, b) = (full.fl().ekf.state(), gappy.fl().ekf.state());
        assert!((a[0] - b[0]).abs() < 1e-3, "{a} vs {b}");
    }

    fn armed_core(timing: LinkTiming) -> Core {
        let mut c = core();
        c.set_link_timing(timing);
        c.on_device_info(info());
        c.on_sample(&sample(0, 0, Status::empty())).unwrap();
        c.after_send();
        c.arm(true, "test").unwrap().unwrap();
        c
    }

    #[test]
    fn a_gap_longer_than_the_timeout_is_never_predicted_across() {
        let mut c = armed_core(LinkTiming::default());
        for seq in 1..50 {
            c.on_sample(&sample(seq, 3 * seq as i32, Status::empty()))
                .unwrap();
            c.after_send();
        }
        // One sample 0.5 s ahead (CRC-valid, timestamps consistent).
        let out = c.on_sample(&sample(549, 40, Status::empty())).unwrap();
        let t = out.transition.expect("a failsafe");
        assert_eq!(t.to, SafetyState::Failsafe);
        assert!(
            t.reason.contains("no sensor sample for 500.0 ms"),
            "{}",
            t.reason
        );
        assert!(!out.command.enable);
        // The estimate restarted at the measurement instead of 0.5 s of prediction.
        let x = c.fl().ekf.state();
        assert_eq!(x[0], info().pitch_rad(40));
        assert_eq!(x[1], 0.0);
        assert!(c.fl().ekf.health().is_ok());
        // Disarmed, the same gap restarts the estimate without a transition.
        let mut c = core();
        c.on_device_info(info());
        c.on_sample(&sample(0, 0, Status::empty())).unwrap();
        c.after_send();
        let out = c.on_sample(&sample(30, 9, Status::empty())).unwrap();
        assert!(out.transition.is_none());
        assert_eq!(c.fl().ekf.state()[0], info().pitch_rad(9));
    }

    #[test]
    fn a_gap_within_the_timeout_is_predicted_in_nominal_steps() {
        let mut c = armed_core(LinkTiming::default());
        let mut reference = c.fl().ekf.clone();
        reference.set_learning(true);
        let held = c.on_sample(&sample(1, 5, Status::empty())).unwrap();
        reference.update(&Vector2::new(info().pitch_rad(5), 0.0));
        c.after_send();
        let (vp, vy) = held.command.volts();
        // Ten samples lost: 11 ms from sample 1 to sample 12, at the held voltage.
        c.on_sample(&sample(12, 5, Status::empty())).unwrap();
        reference.predict(&Input::new(vp, vy), 11e-3);
        reference.update(&Vector2::new(info().pitch_rad(5), 0.0));
        let (a, b) = (c.fl().ekf.augmented_state(), reference.augmented_state());
        // The core predicted 1 ms then 10 ms; the reference 11 ms at once: both
        // in 1 ms steps, so they agree to round-off.
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() <= 1e-9 * (1e-6 + y.abs()), "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn the_prediction_uses_the_voltage_the_rig_applies_after_the_delay() {
        for delay in [0, 1] {
            let mut c = armed_core(LinkTiming {
                command_delay_samples: delay,
                ..LinkTiming::default()
            });
            let mut sent = vec![Input::zeros()];
            for seq in 1..6 {
                let out = c.on_sample(&sample(seq, 7, Status::empty())).unwrap();
                let (vp, vy) = out.command.volts();
                assert!(vp != 0.0, "armed, the law drives the rig");
                sent.push(Input::new(vp, vy));
                let mut expected = c.fl().ekf.clone();
                expected.predict(&sent[sent.len() - 1 - delay], 1e-3);
                c.after_send();
                assert_eq!(
                    c.fl().ekf.augmented_state(),
                    expected.augmented_state(),
                    "delay {delay}, sample {seq}"
                );
            }
        }
    }

    #[test]
    fn link_config_delay_is_none_on_the_built_in_rig_and_one_elsewhere() {
        use crate::daemon::config::DaemonConfig;
        let cfg = DaemonConfig::default();
        // The built-in rig steps in lockstep with our commands.
        assert_eq!(cfg.link.timing().command_delay_samples, 0);
        assert_eq!(cfg.link.timing().sample_timeout_s, 0.02);
        for uri in [
            "serial:/dev/ttyUSB0",
            "udp:127.0.0.1:9000",
            "spi-sim:/tmp/panel",
        ] {
            let cfg = cfg
                .overlay_toml(&format!("[link]\nuri = \"{uri}\"\n"))
                .unwrap();
            assert_eq!(cfg.link.timing().command_delay_samples, 1, "{uri}");
        }
        let cfg = cfg
            .overlay_toml("[link]\nuri = \"udp:127.0.0.1:9000\"\ncommand_delay_samples = 0\n")
            .unwrap();
        assert_eq!(cfg.link.timing().command_delay_samples, 0);
        let err = cfg.overlay_error("[link]\ncommand_delay_samples = 9\n");
        assert!(
            err.contains("link.command_delay_samples") && err.contains("[0, 4]"),
            "{err}"
        );
    }
}
