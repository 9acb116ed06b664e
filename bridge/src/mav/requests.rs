//! What the vehicle side asks of the daemon.

use tokio::sync::oneshot;

/// A request from a ground station that only the daemon can decide.
///
/// The daemon drains these between two samples (`try_recv`, never awaiting), applies
/// them there — so a change never lands mid-sample — and answers through `reply`.
/// An `Err` carries a short human reason; it goes to the ground station as STATUSTEXT.
/// If the daemon drops `reply` or takes longer than
/// [`VehicleConfig::request_timeout`](super::VehicleConfig::request_timeout), the
/// ground station is told the request failed.
#[derive(Debug)]
pub enum Request {
    /// Set parameter `name` (already known to exist and within its range) to `value`.
    /// Answer the value actually applied (it may be rounded or clamped).
    SetParam {
        name: String,
        value: f32,
        reply: oneshot::Sender<Result<f32, String>>,
    },
    /// Arm. Refuse when the rig link is unhealthy or the state is out of envelope.
    Arm {
        reply: oneshot::Sender<Result<(), String>>,
    },
    /// Disarm (cut the voltages).
    Disarm {
        reply: oneshot::Sender<Result<(), String>>,
    },
    /// Save the current parameters to the config file.
    SaveParams {
        reply: oneshot::Sender<Result<(), String>>,
    },
}

/// Who asked, so the answer can be addressed.
#[derive(Debug, Clone, Copy)]
pub(super) struct Requester {
    pub(super) sysid: u8,
    pub(super) compid: u8,
    /// The endpoint it came in on (stream intervals are per endpoint profile).
    pub(super) endpoint: usize,
}
