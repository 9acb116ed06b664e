//! Helpers shared by aero-bridge's own tests, aero-cli's and `aero-tests` (which
//! aero-bridge cannot depend on): std and serde_json only.

pub mod cli;
pub mod py;
