//! SocketCAN transport (Linux). Host and device sides are the same: both sit on the bus.

use socketcan::id::{CAN_EFF_FLAG, CAN_RTR_FLAG};
use socketcan::{CanFilter, EmbeddedFrame, Id, SocketOptions, StandardId};

use crate::rig::proto::{CanConfig, CanReassembler, Message};

use super::LinkError;
use super::counters::{Counter, LinkStats};

pub(crate) struct Can {
    socket: socketcan::tokio::CanSocket,
    reassembler: CanReassembler,
}

impl std::fmt::Debug for Can {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Can")
            .field("reassembler", &self.reassembler)
            .finish_non_exhaustive()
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
        Ok(Can {
            socket,
            reassembler: CanReassembler::new(config),
        })
    }

    pub(crate) async fn send(&mut self, msg: &Message, stats: &LinkStats) -> Result<(), LinkError> {
        let frames = self.reassembler.config().encode(msg)?;
        for frame in &frames {
            // `CanConfig` keeps ids within 11 bits and frames within 8 bytes, so neither
            // conversion fails; a failure would be a bug, reported rather than panicked on.
            let out = StandardId::new(frame.id())
                .and_then(|id| socketcan::CanFrame::new(id, frame.data()))
                .ok_or_else(|| std::io::Error::other("CAN frame out of range"))?;
            self.socket.write_frame(out).await?;
            stats.bump(Counter::frames_out);
            stats.add(Counter::bytes_out, frame.data().len() as u64);
        }
        Ok(())
    }

    pub(crate) async fn recv(&mut self, stats: &LinkStats) -> Result<Message, LinkError> {
        let base = self.reassembler.config().base_id();
        loop {
            // `read_frame` waits for readiness and reads one whole frame: cancel-safe.
            let frame = self.socket.read_frame().await?;
            let socketcan::CanFrame::Data(frame) = frame else {
                continue;
            };
            let Id::Standard(id) = frame.id() else {
                continue;
            };
            let id = id.as_raw();
            if !(base..base + crate::rig::proto::can::ID_SPAN).contains(&id) {
                continue;
            }
            stats.bump(Counter::frames_in);
            stats.add(Counter::bytes_in, frame.data().len() as u64);
            let before = self.reassembler.incomplete_groups();
            let outcome = self.reassembler.push(id, frame.data());
            let dropped = self.reassembler.incomplete_groups().wrapping_sub(before);
            stats.add(Counter::can_incomplete, u64::from(dropped));
            match outcome {
                Ok(Some(msg)) => return Ok(msg),
                Ok(None) => {}
                Err(_) => stats.bump(Counter::malformed),
            }
        }
    }
}
