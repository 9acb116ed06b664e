//! The stream rates a vehicle accepts, from a config or a ground station's
//! `MAV_CMD_SET_MESSAGE_INTERVAL` alike: the one place both read them.

/// Fastest stream rate accepted (config or `MAV_CMD_SET_MESSAGE_INTERVAL`).
pub const MAX_RATE_HZ: f32 = 200.0;

/// Slowest stream rate accepted; 0 turns a stream off. Below it a period no longer
/// fits a `Duration` sensibly (1e-30 Hz would overflow it).
pub const MIN_RATE_HZ: f32 = 0.01;

/// Whether `hz` is a stream rate the vehicle takes: 0 (off) or in
/// [[`MIN_RATE_HZ`], [`MAX_RATE_HZ`]].
pub fn rate_ok(hz: f32) -> bool {
    hz == 0.0 || (MIN_RATE_HZ..=MAX_RATE_HZ).contains(&hz)
}

/// QGroundControl declares the link lost after 3.5 s without a HEARTBEAT; one a
/// second leaves room for two lost in a row.
pub const MAX_HEARTBEAT_INTERVAL_S: f32 = 1.0;
