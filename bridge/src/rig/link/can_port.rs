//! Our messages over CAN: the identifiers and multi-frame layout of `docs/protocol.md`.

use crate::rig::proto::can::ID_SPAN;
use crate::rig::proto::{CanConfig, CanFrame, CanReassembler, EncodeError, Message};

use super::counters::{Counter, LinkStats};
use super::port::{FramedPort, Framing};

/// Our messages over any transport of CAN frames.
pub(crate) type CanPort<T> = FramedPort<T, CanFraming>;

/// A port over `transport` with the identifiers of `config`.
pub(crate) fn can_port<T>(transport: T, config: CanConfig) -> CanPort<T>
where
    T: super::Transport<Unit = CanFrame> + std::fmt::Debug,
{
    FramedPort::new(
        transport,
        CanFraming {
            reassembler: CanReassembler::new(config),
            frame: CanFrame::default(),
            pending: false,
        },
    )
}

/// Frames to messages and back: the reassembler, and the frame last received.
#[derive(Debug)]
pub(crate) struct CanFraming {
    reassembler: CanReassembler,
    frame: CanFrame,
    /// `frame` was received and not yet fed to the reassembler.
    pending: bool,
}

impl Framing<CanFrame> for CanFraming {
    fn encode(&mut self, msg: &Message, out: &mut Vec<CanFrame>) -> Result<(), EncodeError> {
        let frames = self.reassembler.config().encode(msg)?;
        out.clear();
        out.extend_from_slice(frames.as_slice());
        Ok(())
    }

    fn unit_len(unit: &CanFrame) -> usize {
        unit.data().len()
    }

    fn rx_unit(&mut self) -> &mut CanFrame {
        &mut self.frame
    }

    fn received(&mut self, _: &LinkStats) {
        self.pending = true;
    }

    fn next_message(&mut self, stats: &LinkStats) -> Option<Message> {
        if !std::mem::replace(&mut self.pending, false) {
            return None;
        }
        let base = self.reassembler.config().base_id();
        let id = self.frame.id();
        if !(base..base + ID_SPAN).contains(&id) {
            // Not ours: other traffic on the bus.
            return None;
        }
        stats.bump(Counter::frames_in);
        stats.add(Counter::bytes_in, self.frame.data().len() as u64);
        let before = self.reassembler.incomplete_groups();
        let outcome = self.reassembler.push(id, self.frame.data());
        let dropped = self.reassembler.incomplete_groups().wrapping_sub(before);
        stats.add(Counter::can_incomplete, u64::from(dropped));
        match outcome {
            Ok(msg) => msg,
            Err(_) => {
                stats.bump(Counter::malformed);
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use tokio::sync::mpsc;

    use super::*;
    use crate::rig::link::port::RigPort;
    use crate::rig::link::{LinkError, Transport, TransportKind};
    use crate::rig::proto::{DeviceInfo, VoltageCommand};

    /// CAN frames over channels: a bus in memory (no vcan needed).
    #[derive(Debug)]
    struct Bus {
        tx: mpsc::UnboundedSender<CanFrame>,
        rx: mpsc::UnboundedReceiver<CanFrame>,
    }

    impl Transport for Bus {
        type Unit = CanFrame;

        async fn recv(&mut self, unit: &mut CanFrame) -> Result<(), LinkError> {
            *unit = self.rx.recv().await.ok_or(LinkError::Closed)?;
            Ok(())
        }

        async fn send(&mut self, unit: &mut CanFrame) -> Result<(), LinkError> {
            self.tx.send(*unit).map_err(|_| LinkError::Closed)
        }

        fn kind(&self) -> TransportKind {
            TransportKind::Can
        }
    }

    #[tokio::test]
    async fn messages_of_several_frames_cross_and_foreign_frames_are_skipped() {
        let (a_tx, b_rx) = mpsc::unbounded_channel();
        let (b_tx, a_rx) = mpsc::unbounded_channel();
        let config = CanConfig::default();
        let mut host = can_port(Bus { tx: a_tx, rx: a_rx }, config);
        let mut device = can_port(
            Bus {
                tx: b_tx.clone(),
                rx: b_rx,
            },
            config,
        );
        // Other traffic on the bus, outside our identifiers.
        let foreign = config.base_id().wrapping_add(ID_SPAN + 5) & 0x7ff;
        b_tx.send(CanFrame::new(foreign, &[1, 2, 3]).unwrap())
            .unwrap();
        let sent = [
            Message::Info(DeviceInfo {
                device_id: 42,
                ..DeviceInfo::default()
            }),
            Message::Command(VoltageCommand::from_volts(3, 2, -4.5, 0.75, true)),
        ];
        for m in sent {
            RigPort::send(&mut device, m).await.unwrap();
        }
        for m in sent {
            assert_eq!(RigPort::recv(&mut host).await.unwrap().msg, m);
        }
        let (h, d) = (host.stats().snapshot(), device.stats().snapshot());
        assert_eq!((d.messages_out, h.messages_in), (2, 2));
        assert_eq!(d.frames_out, h.frames_in, "the foreign frame is not ours");
        assert!(
            d.frames_out > 2,
            "a sample with gyro takes more than one frame"
        );
        assert_eq!(d.bytes_out, h.bytes_in);
        assert_eq!(h.malformed + h.can_incomplete, 0);
    }
}
