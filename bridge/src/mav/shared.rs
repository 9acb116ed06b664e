//! When the shared endpoint's port is taken: find out by whom, and warn when it is
//! a vehicle with our system id (ground stations would mix the two).

use std::net::SocketAddr;
use std::time::Duration;

use mavlink::AsyncMavlinkReader;
use mavlink::dialects::common::{MavMessage, MavType};
use tokio::net::TcpStream;

/// How long to listen for the holder's heartbeat (they come at 1 Hz).
const LISTEN: Duration = Duration::from_secs(3);

/// The system id of the vehicle serving `addr`, from its first heartbeat.
pub(crate) async fn holder_sysid(addr: SocketAddr) -> Option<u8> {
    let look = async {
        let s = TcpStream::connect(addr).await.ok()?;
        let mut r = AsyncMavlinkReader::new(s);
        loop {
            let raw = r.read_any_raw_message::<MavMessage>().await.ok()?;
            if let Some((h, MavMessage::HEARTBEAT(hb))) = super::frame::decode(&raw)
                && hb.mavtype != MavType::MAV_TYPE_GCS
            {
                return Some(h.system_id.min(255) as u8);
            }
        }
    };
    tokio::time::timeout(LISTEN, look).await.ok().flatten()
}

/// Says what the taken port means for this vehicle (system `sysid`).
pub(crate) async fn who_holds(addr: SocketAddr, sysid: u8) {
    match holder_sysid(addr).await {
        Some(other) if other == sysid => tracing::warn!(
            "another vehicle with system id {sysid} already serves the shared endpoint \
             tcp:{addr}: ground stations that hear both will mix them; give this one \
             another id (--sysid, mavlink.sysid)"
        ),
        Some(other) => tracing::info!(
            "the shared endpoint tcp:{addr} is served by system {other}; this vehicle \
             (system {sysid}) is not on it (mavlink.shared sets another address)"
        ),
        None => tracing::info!(
            "the shared endpoint tcp:{addr} is in use by another program; this vehicle \
             is not on it (mavlink.shared sets another address)"
        ),
    }
}
