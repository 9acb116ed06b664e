//! The paper's complete architecture (Section 3.5, Fig. 2) for one sample:
//! EKF update with the measured angles → FL law with the estimated state and
//! gains → (after the voltage is applied) EKF prediction with that voltage.
//!
//! Shared by the offline scenarios and the real-time daemon so that both run the
//! very same per-sample code.

use nalgebra::Vector2;

use crate::control::{ControlConfig, ControlOutput, feedback_linearization_at};
use crate::ekf::{Ekf, EkfConfig, Innovation};
use crate::model::{Input, Params};
use crate::monitor::{IdMonitor, IdState};
use crate::reference::Setpoint;

#[derive(Clone, Debug)]
pub struct FlEkf {
    pub ekf: Ekf,
    pub control: ControlConfig,
    /// Whether the gain estimates can be trusted yet.
    pub monitor: IdMonitor,
    /// The voltage the motors deliver, through `control.motor_lag_s` (the lag's
    /// state; the command itself when there is no lag).
    delivered: [f64; 2],
    /// The previous sample's reference acceleration while armed (for its jerk).
    prev_acc: Option<Vector2<f64>>,
    /// `[τ, dt, e^(−dt/τ), τ/dt·(1 − e^(−dt/τ))]` of the last step: almost always the
    /// nominal period, so the exponential is not taken per sample.
    lag_step: [f64; 4],
}

/// The outcome of [`FlEkf::correct_and_control`].
#[derive(Clone, Copy, Debug)]
pub struct StepOutput {
    pub control: ControlOutput,
    pub innovation: Innovation,
}

impl FlEkf {
    /// `model` is the controller's design model; its `k_pp`, `k_yy` are the
    /// initial guesses the EKF starts from.
    pub fn new(model: Params, control: ControlConfig, ekf: EkfConfig) -> Self {
        Self {
            ekf: Ekf::new(model, ekf),
            control,
            monitor: IdMonitor::default(),
            delivered: [0.0; 2],
            prev_acc: None,
            lag_step: [0.0; 4],
        }
    }

    /// Starts the estimate afresh (the filter's `x0`, `P₀` and the design model's
    /// gains, see [`Ekf::reset`]), and with it what was built on it: the
    /// identification monitor's verdict and the motor lag's state. The way back from
    /// a filter that can no longer be trusted (non-finite or diverged).
    pub fn reset(&mut self) {
        self.ekf.reset();
        self.monitor = IdMonitor::default();
        self.delivered = [0.0; 2];
        self.prev_acc = None;
        self.lag_step = [0.0; 4];
    }

    /// Folds in the measurement `y = [θ, ψ]` and returns the voltages for `r`.
    pub fn correct_and_control(&mut self, y: &Vector2<f64>, r: &Setpoint) -> StepOutput {
        let innovation = self.ekf.update(y);
        self.monitor.observe([y[0], y[1]], [r.pos[0], r.pos[1]]);
        let x = self.ekf.state();
        let params = self.ekf.params();
        // With identified friction the law cancels it like the rest of the drift.
        let extra = self
            .ekf
            .friction_model()
            .map_or([0.0; 2], |f| f.torques(&x));
        let led = self.lead(r);
        let trig = self.ekf.sin_cos_theta();
        let control = feedback_linearization_at(&params, extra, &self.control, &x, trig, &led);
        StepOutput {
            control,
            innovation,
        }
    }

    /// The reference the law aims at: with a motor lag τ the torque arrives about τ
    /// late, so the feedforward acceleration is the reference's τ ahead (first order,
    /// the jerk from the reference's own samples while armed). Position and rate stay:
    /// the feedback compares them with the estimate of now, and advancing one but
    /// not the other would inject `k τ ẋ` of error. Without lag, `r` itself.
    fn lead(&mut self, r: &Setpoint) -> Setpoint {
        let tau = self.control.motor_lag_s;
        if tau <= 0.0 {
            return *r;
        }
        let prev = if self.ekf.learning() {
            self.prev_acc.replace(r.acc)
        } else {
            self.prev_acc = None;
            None
        };
        let dt = self.ekf.nominal_period();
        let jerk = prev.map_or(Vector2::zeros(), |p| (r.acc - p) / dt);
        Setpoint {
            acc: r.acc + jerk * tau,
            ..*r
        }
    }

    /// Propagates the estimate over `dt` with the voltage that was really applied
    /// (which is 0 V when the safety layer overrides the law).
    /// With `control.motor_lag_s` the filter is given the mean of the voltage the
    /// motors deliver over the step (the lag's exact solution for a held command).
    pub fn predict(&mut self, applied: &Input, dt: f64) {
        let tau = self.control.motor_lag_s;
        if tau > 0.0 && dt.is_finite() && dt > 0.0 {
            if self.lag_step[..2] != [tau, dt] {
                let decay = (-dt / tau).exp();
                self.lag_step = [tau, dt, decay, tau / dt * (1.0 - decay)];
            }
            let [_, _, decay, mean_weight] = self.lag_step;
            let start = self.delivered;
            let mean = Input::new(
                applied[0] + (start[0] - applied[0]) * mean_weight,
                applied[1] + (start[1] - applied[1]) * mean_weight,
            );
            self.delivered = std::array::from_fn(|i| applied[i] + (start[i] - applied[i]) * decay);
            self.ekf.predict(&mean, dt);
        } else {
            self.delivered = [applied[0], applied[1]];
            self.ekf.predict(applied, dt);
        }
        if self.ekf.learning() {
            let g = self.ekf.all_gains();
            self.monitor.step(
                dt,
                [applied[0], applied[1]],
                [g.k_pp, g.k_yy, g.k_py, g.k_yp],
                self.ekf.config().identify.gain_count(),
            );
        }
    }

    /// The identification monitor's verdict.
    pub fn id_state(&self) -> IdState {
        self.monitor.state()
    }
}
