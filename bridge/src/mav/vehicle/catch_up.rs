//! A sender whose signed frame is under the floor an unclean stop left hears our
//! signed HEARTBEAT, and nothing else. MAVLink stacks (pymavlink, so MAVProxy;
//! QGroundControl) move their signing stamp up to the newest they verify, so
//! their next frame passes; without it a `udpin` endpoint, which serves only
//! admitted peers, would leave a ground station that started below the floor
//! locked out for its whole session.

use std::net::SocketAddr;

use super::Vehicle;
use crate::mav::streams;
use crate::mav::transport::Admission;

impl Vehicle {
    /// Our signed HEARTBEAT to `to` on `endpoint`, at most once per
    /// [`crate::mav::signing::CATCH_UP_EVERY`]; `to` is not made a peer.
    pub(super) fn catch_up(&mut self, endpoint: usize, to: SocketAddr) {
        let Some(Some(admit)) = self.admits.get(endpoint) else {
            return;
        };
        let Some(signer) = self.signer.as_mut() else {
            return;
        };
        if !signer.catch_up_due() {
            return;
        }
        let t = *self.telemetry.borrow();
        let bytes = self.enc.encode(&streams::heartbeat(&t), Some(signer));
        let _ = admit.try_send(Admission::Once(to, bytes));
    }
}
