//! SocketCAN transport (Linux): one unit per CAN frame. Host and device sides are the
//! same: both sit on the bus.

use socketcan::id::{CAN_EFF_FLAG, CAN_RTR_FLAG};
use socketcan::{CanFilter, EmbeddedFrame, Id, SocketOptions, StandardId};

use crate::rig::proto::{CanConfig, CanFrame};

use super::LinkError;
use super::transport::{Damage, Transport, TransportKind};

pub(crate) struct Can {
    socket: socketcan::tokio::CanSocket,
}

impl std::fmt::Debug for Can {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Can").finish_non_exhaustive()
    }
}

impl Can {
    pub(crate) fn open(interface: &str, config: CanConfig) -> Result<Self, LinkError> {
        let open_err = |source| LinkError::Open {
            uri: format!("can:{interface}?id=0x{:03x}", config.base_id()),
            source,
        };
        let socket = socketcan::tokio::CanSocket::open(interface).map_err(open_err)?;
        // Let the kernel drop everything but our 16 standard-id data frames; the mask's
        // EFF and RTR bits must match too (both clear).
        let filter = CanFilter::new(
            u32::from(config.base_id()),
            u32::from(CanConfig::FILTER_MASK) | CAN_EFF_FLAG | CAN_RTR_FLAG,
        );
        socket.set_filters(&[filter]).map_err(open_err)?;
        Ok(Can { socket })
    }
}

impl Transport for Can {
    type Unit = CanFrame;

    async fn recv(&mut self, unit: &mut CanFrame) -> Result<(), LinkError> {
        loop {
            // `read_frame` waits for readiness and reads one whole frame: cancel-safe.
            let socketcan::CanFrame::Data(frame) = self.socket.read_frame().await? else {
                continue;
            };
            let Id::Standard(id) = frame.id() else {
                continue;
            };
            if let Some(frame) = CanFrame::new(id.as_raw(), frame.data()) {
                *unit = frame;
                return Ok(());
            }
        }
    }

    async fn send(&mut self, unit: &mut CanFrame) -> Result<(), LinkError> {
        // `CanFrame` keeps ids within 11 bits and data within 8 bytes, so neither
        // conversion fails; a failure would be a bug, reported rather than panicked on.
        let out = StandardId::new(unit.id())
            .and_then(|id| socketcan::CanFrame::new(id, unit.data()))
            .ok_or_else(|| std::io::Error::other("CAN frame out of range"))?;
        self.socket.write_frame(out).await?;
        Ok(())
    }

    fn kind(&self) -> TransportKind {
        TransportKind::Can
    }
}

impl Damage for CanFrame {
    /// The bus's own CRC rejects a damaged frame before anyone reads it: a flipped bit
    /// on CAN is a lost frame.
    fn damage(&mut self, _pick: u32) -> bool {
        false
    }
}
