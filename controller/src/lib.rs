//! The maths of aero (model, control, EKF, references, scenarios) and the daemon.
