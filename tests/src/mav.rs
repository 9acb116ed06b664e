//! Helpers for driving `aero run` with real MAVLink clients.
