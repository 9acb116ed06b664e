//! Helpers for the cross-process tests in `tests/tests/`: starting the real
//! binaries, finding free ports, reading their output.

pub mod mav;
pub mod procs;
pub mod pty;
pub use aero_test_support::py;
