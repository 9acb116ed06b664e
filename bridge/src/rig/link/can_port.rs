//! Our messages over CAN: the identifiers and multi-frame layout of `docs/protocol.md`.

use std::net::SocketAddr;

use crate::rig::proto::can::ID_SPAN;
use crate::rig::proto::{CanConfig, CanFrame, CanReassembler, Message};

use super::LinkError;
use super::counters::{Counter, LinkStats};
use super::faults::{Fate, FaultPlan, Faulty};
use super::port::{Accounting, PortFuture, Received, RigPort};
use super::transport::{Transport, TransportKind};

/// Our messages over any transport of CAN frames.
#[derive(Debug)]
pub(crate) struct CanPort<T: Transport<Unit = CanFrame>> {
    transport: Faulty<T>,
    reassembler: CanReassembler,
    frame: CanFrame,
    acct: Accounting,
}

impl<T: Transport<Unit = CanFrame> + std::fmt::Debug> CanPort<T> {
    pub(crate) fn new(transport: T, config: CanConfig) -> Self {
        let acct = Accounting::default();
        CanPort {
            transport: Faulty::new(transport, acct.stats.clone()),
            reassembler: CanReassembler::new(config),
            frame: CanFrame::default(),
            acct,
        }
    }

    async fn send_msg(&mut self, msg: Message) -> Result<(), LinkError> {
        let frames = self.reassembler.config().encode(&msg)?;
        for frame in &frames {
            let mut unit = *frame;
            self.transport.send(&mut unit).await?;
            self.acct.stats.bump(Counter::frames_out);
            self.acct
                .stats
                .add(Counter::bytes_out, frame.data().len() as u64);
        }
        self.acct.stats.bump(Counter::messages_out);
        Ok(())
    }

    async fn recv_msg(&mut self) -> Result<Message, LinkError> {
        let base = self.reassembler.config().base_id();
        loop {
            // The only await; the frame lands in `self.frame` whole or not at all.
            self.transport.recv(&mut self.frame).await?;
            let id = self.frame.id();
            if !(base..base + ID_SPAN).contains(&id) {
                continue;
            }
            let stats = &self.acct.stats;
            stats.bump(Counter::frames_in);
            stats.add(Counter::bytes_in, self.frame.data().len() as u64);
            let before = self.reassembler.incomplete_groups();
            let outcome = self.reassembler.push(id, self.frame.data());
            let dropped = self.reassembler.incomplete_groups().wrapping_sub(before);
            stats.add(Counter::can_incomplete, u64::from(dropped));
            match outcome {
                Ok(Some(msg)) => {
                    self.acct.delivered(&msg);
                    return Ok(msg);
                }
                Ok(None) => {}
                Err(_) => self.acct.stats.bump(Counter::malformed),
            }
        }
    }
}

impl<T: Transport<Unit = CanFrame> + std::fmt::Debug> RigPort for CanPort<T> {
    fn send(&mut self, msg: Message) -> PortFuture<'_, ()> {
        Box::pin(self.send_msg(msg))
    }

    fn recv(&mut self) -> PortFuture<'_, Received> {
        Box::pin(async { self.recv_msg().await.map(Received::from) })
    }

    fn stats(&self) -> &LinkStats {
        &self.acct.stats
    }

    fn transport(&self) -> TransportKind {
        self.transport.kind()
    }

    fn local_addr(&self) -> Option<SocketAddr> {
        None
    }

    fn peer_addr(&self) -> Option<SocketAddr> {
        None
    }

    fn set_faults(&mut self, plan: Option<Box<dyn FaultPlan>>) {
        self.transport.set_plan(plan);
    }

    fn set_next_send(&mut self, fate: Fate) {
        self.transport.set_next_send(fate);
    }
}
