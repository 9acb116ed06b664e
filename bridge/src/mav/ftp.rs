//! MAVLink FTP refused at once.
//!
//! MAVProxy (with its default modules) and QGC try FTP for the parameter file first
//! and fall back to the parameter protocol only after their FTP retries time out
//! (seconds). A NAK with `ERR_UnknownCommand`, addressed to the asker and carrying
//! its sequence number + 1 as the protocol requires, ends that on the first try.

use mavlink::dialects::common::{FILE_TRANSFER_PROTOCOL_DATA, MavMessage};

use super::requests::Requester;

/// Payload offsets of the FTP header (MAVLink FTP specification).
const SEQ: usize = 0;
const SESSION: usize = 2;
const OPCODE: usize = 3;
const SIZE: usize = 4;
const REQ_OPCODE: usize = 5;
const DATA: usize = 12;

const OP_NAK: u8 = 129;
const ERR_UNKNOWN_COMMAND: u8 = 7;

/// The NAK for request `req`, or `None` when `req` is itself a reply (ACK/NAK),
/// which must not be answered (two vehicles would ping-pong).
pub(crate) fn nak(req: &FILE_TRANSFER_PROTOCOL_DATA, to: Requester) -> Option<MavMessage> {
    let p = &req.payload;
    let opcode = p[OPCODE];
    if opcode >= 128 {
        return None;
    }
    let seq = u16::from_le_bytes([p[SEQ], p[SEQ + 1]]).wrapping_add(1);
    let mut payload = [0u8; 251];
    payload[SEQ..SEQ + 2].copy_from_slice(&seq.to_le_bytes());
    payload[SESSION] = p[SESSION];
    payload[OPCODE] = OP_NAK;
    payload[SIZE] = 1;
    payload[REQ_OPCODE] = opcode;
    payload[DATA] = ERR_UNKNOWN_COMMAND;
    Some(MavMessage::FILE_TRANSFER_PROTOCOL(
        FILE_TRANSFER_PROTOCOL_DATA {
            target_network: 0,
            target_system: to.sysid,
            target_component: to.compid,
            payload,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn naks_requests_with_the_next_sequence_and_ignores_replies() {
        let mut payload = [0u8; 251];
        payload[SEQ..SEQ + 2].copy_from_slice(&0x01ffu16.to_le_bytes());
        payload[SESSION] = 3;
        payload[OPCODE] = 4; // OpenFileRO
        let req = FILE_TRANSFER_PROTOCOL_DATA {
            target_network: 0,
            target_system: 1,
            target_component: 1,
            payload,
        };
        let to = Requester {
            sysid: 255,
            compid: 190,
            endpoint: 0,
        };
        let Some(MavMessage::FILE_TRANSFER_PROTOCOL(r)) = nak(&req, to) else {
            panic!("no NAK")
        };
        assert_eq!(u16::from_le_bytes([r.payload[0], r.payload[1]]), 0x0200);
        assert_eq!(
            (r.payload[SESSION], r.payload[OPCODE], r.payload[SIZE]),
            (3, OP_NAK, 1)
        );
        assert_eq!(
            (r.payload[REQ_OPCODE], r.payload[DATA]),
            (4, ERR_UNKNOWN_COMMAND)
        );
        assert_eq!((r.target_system, r.target_component), (255, 190));
        let mut reply = req.clone();
        reply.payload[OPCODE] = OP_NAK;
        assert!(nak(&reply, to).is_none());
    }
}
