//! The simulated rig: its physics (the truth the controller is checked against)
//! and, later, a device that speaks the rig protocol over any link.

pub mod physics;

pub use physics::{MAX_VOLTAGE, Rig, RigParams, RigState};
