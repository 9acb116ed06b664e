//! Everything of aero that crosses a wire, and no control maths.
//!
//! - [`rig`]: the rig wire protocol ([`rig::proto`], `no_std`) and the links that carry it.
//! - `mav`: the vehicle side of MAVLink 2 (needs `std`).
//! - `ground`: the ground-station side used by `aero ground` (needs `std`).
//! - `realtime`: `SCHED_FIFO`, locked memory and pinning for a loop's thread (needs `std`).
#![cfg_attr(not(feature = "std"), no_std)]

#[cfg(feature = "std")]
pub mod ground;
#[cfg(feature = "std")]
pub mod mav;
#[cfg(feature = "std")]
pub mod realtime;
pub mod rig;
#[cfg(feature = "std")]
pub mod small_file;
