//! Helpers shared by aero-bridge's own tests and `aero-tests` (which aero-bridge cannot
//! depend on): std and serde_json only. `modules` finds module cycles in a crate.

pub mod modules;
pub mod py;
