//! The paper's complete architecture (Section 3.5, Fig. 2) for one sample:
//! EKF update with the measured angles → FL law with the estimated state and
//! gains → (after the voltage is applied) EKF prediction with that voltage.
//!
//! Shared by the offline scenarios and the real-time daemon so that both run the
//! very same per-sample code.

use nalgebra::Vector2;

use crate::control::{ControlConfig, ControlOutput, feedback_linearization_with};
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
        }
    }

    /// Folds in the measurement `y = [θ, ψ]` and returns the voltages for `r`.
    pub fn correct_and_control(&mut self, y: &Vector2<f64>, r: &Setpoint) -> StepOutput {
        let innovation = self.ekf.update(y);
        self.monitor.observe([y[0], y[1]], [r.pos[0], r.pos[1]]);
        let x = self.ekf.state();
        let params = self.ekf.params();
        // With identified friction the law cancels it like the rest of the drift.
        let extra = match self.ekf.friction_model() {
            Some(f) => {
                let [tp, ty] = f.torques(&x);
                Vector2::new(tp / params.pitch_inertia(), ty / params.yaw_inertia(x[0]))
            }
            None => Vector2::zeros(),
        };
        let control = feedback_linearization_with(&params, &extra, &self.control, &x, r);
        StepOutput {
            control,
            innovation,
        }
    }

    /// Propagates the estimate over `dt` with the voltage that was really applied
    /// (which is 0 V when the safety layer overrides the law).
    pub fn predict(&mut self, applied: &Input, dt: f64) {
        self.ekf.predict(applied, dt);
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
