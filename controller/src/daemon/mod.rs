//! The real-time daemon behind `aero run`.

pub mod config;
pub mod core;
pub mod latency;
pub mod safety;
