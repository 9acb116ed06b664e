//! Helpers shared by aero-bridge's own tests, aero-controller's, aero-cli's and
//! `aero-tests` (which aero-bridge cannot depend on): std and serde_json only.
//! `modules` finds module cycles in a crate.

pub mod cli;
pub mod modules;
pub mod py;
