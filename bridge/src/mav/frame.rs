//! Encoding outgoing frames (sequence, signing) and decoding incoming ones.

use std::sync::Arc;

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader, Message};

use super::signing::{Refusal, Signer};

/// Turns messages into MAVLink 2 frames from one sysid/compid with one sequence
/// counter, signed when a key is set. Encoding once and fanning the same bytes out to
/// every endpoint keeps sequence numbers and signature timestamps consistent.
pub(crate) struct Encoder {
    sysid: u8,
    compid: u8,
    sequence: u8,
}

impl Encoder {
    pub(crate) fn new(sysid: u8, compid: u8) -> Self {
        Self {
            sysid,
            compid,
            sequence: 0,
        }
    }

    /// One frame, signed by `signer` when there is one.
    pub(crate) fn encode(&mut self, msg: &MavMessage, signer: Option<&mut Signer>) -> Arc<[u8]> {
        Arc::from(self.encode_raw(msg, signer).raw_bytes())
    }

    /// [`Self::encode`] with the payload changed by `patch` before the CRC and
    /// the signature: for a COMMAND_ACK naming a command the dialect's enum does
    /// not have (the crate's types cannot carry it).
    pub(crate) fn encode_patched(
        &mut self,
        msg: &MavMessage,
        patch: impl FnOnce(&mut [u8]),
        signer: Option<&mut Signer>,
    ) -> Arc<[u8]> {
        Arc::from(
            self.encode_with(msg, Some(Box::new(patch)), signer)
                .raw_bytes(),
        )
    }

    /// [`Self::encode`], as the `mavlink` crate's connections take it.
    pub(crate) fn encode_raw(
        &mut self,
        msg: &MavMessage,
        signer: Option<&mut Signer>,
    ) -> MAVLinkV2MessageRaw {
        self.encode_with(msg, None, signer)
    }

    #[allow(clippy::type_complexity)]
    fn encode_with(
        &mut self,
        msg: &MavMessage,
        patch: Option<Box<dyn FnOnce(&mut [u8]) + '_>>,
        signer: Option<&mut Signer>,
    ) -> MAVLinkV2MessageRaw {
        let header = MavHeader {
            system_id: u32::from(self.sysid),
            component_id: self.compid,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        let mut raw = MAVLinkV2MessageRaw::new();
        match &signer {
            Some(_) => raw.serialize_message_for_signing(header, msg),
            None => raw.serialize_message(header, msg),
        }
        if let Some(patch) = patch {
            // Header 10 bytes (our sysid fits in 8 bits), then the payload, then CRC.
            let len = usize::from(raw.payload_length());
            let bytes = raw.as_mut_slice();
            patch(&mut bytes[10..10 + len]);
            let crc = mavlink::calculate_crc(
                &bytes[1..10 + len],
                MavMessage::extra_crc(msg.message_id()),
            );
            bytes[10 + len..12 + len].copy_from_slice(&crc.to_le_bytes());
        }
        if let Some(s) = signer {
            s.sign(&mut raw);
        }
        raw
    }
}

/// How an incoming frame stands with respect to signing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Signature {
    Unsigned,
    Valid,
    Invalid(Refusal),
}

pub(crate) fn raw_bytes(raw: &MAVLinkMessageRaw) -> &[u8] {
    match raw {
        MAVLinkMessageRaw::V1(m) => m.raw_bytes(),
        MAVLinkMessageRaw::V2(m) => m.raw_bytes(),
    }
}

pub(crate) fn signature(raw: &MAVLinkMessageRaw, signer: Option<&mut Signer>) -> Signature {
    let MAVLinkMessageRaw::V2(v2) = raw else {
        return Signature::Unsigned;
    };
    if v2.incompatibility_flags() & mavlink::consts::v2::IFLAG_SIGNED == 0 {
        return Signature::Unsigned;
    }
    match signer {
        Some(s) => match s.check(v2) {
            Ok(()) => Signature::Valid,
            Err(why) => Signature::Invalid(why),
        },
        // Without a key of our own we cannot check; treat as unsigned traffic.
        None => Signature::Unsigned,
    }
}

/// What still needs an answer in a frame the dialect's types cannot hold (a
/// value outside one of its enums): commands and parameter sets.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Unparsed {
    /// COMMAND_LONG or COMMAND_INT (`int`) with `command`; `known` when only
    /// another field (COMMAND_INT's frame) was out of the dialect.
    Command {
        int: bool,
        command: u16,
        known: bool,
        target_system: u8,
        target_component: u8,
    },
    /// PARAM_SET with a `param_type` outside MAV_PARAM_TYPE.
    ParamSet {
        name: [u8; 16],
        param_type: u8,
        target_system: u8,
        target_component: u8,
    },
}

/// The fields of an unparsable COMMAND_LONG, COMMAND_INT or PARAM_SET.
pub(crate) fn unparsed(raw: &MAVLinkMessageRaw) -> Option<Unparsed> {
    // MAVLink 2 drops trailing zero bytes: put them back.
    let mut p = [0u8; 64];
    let n = raw.payload().len().min(64);
    p[..n].copy_from_slice(&raw.payload()[..n]);
    match raw.message_id() {
        COMMAND_LONG_ID | COMMAND_INT_ID => {
            let int = raw.message_id() == COMMAND_INT_ID;
            let command = u16::from_le_bytes([p[28], p[29]]);
            // COMMAND_INT also holds a frame enum (byte 32): with it cleared, does
            // the command parse?
            let known = int && {
                let mut q = p;
                q[32] = 0;
                MavMessage::parse(raw.version(), COMMAND_INT_ID, &q[..35]).is_ok()
            };
            Some(Unparsed::Command {
                int,
                command,
                known,
                target_system: p[30],
                target_component: p[31],
            })
        }
        PARAM_SET_ID => {
            let mut name = [0u8; 16];
            name.copy_from_slice(&p[6..22]);
            Some(Unparsed::ParamSet {
                name,
                param_type: p[22],
                target_system: p[4],
                target_component: p[5],
            })
        }
        _ => None,
    }
}

const COMMAND_INT_ID: u32 = 75;
const COMMAND_LONG_ID: u32 = 76;
const PARAM_SET_ID: u32 = 23;

pub(crate) fn decode(raw: &MAVLinkMessageRaw) -> Option<(MavHeader, MavMessage)> {
    let header = MavHeader {
        system_id: raw.system_id(),
        component_id: raw.component_id(),
        sequence: raw.sequence(),
    };
    MavMessage::parse(raw.version(), raw.message_id(), raw.payload())
        .ok()
        .map(|m| (header, m))
}

/// Splits one datagram into its valid frames; returns how many bytes were not part of one.
pub(crate) fn split_datagram(buf: &[u8], mut each: impl FnMut(MAVLinkMessageRaw)) -> usize {
    let mut reader = mavlink::MavlinkReader::new(buf);
    let mut used = 0usize;
    while let Ok(raw) = reader.read_any_raw_message::<MavMessage>() {
        used += raw_bytes(&raw).len();
        each(raw);
    }
    buf.len().saturating_sub(used)
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::HEARTBEAT_DATA;

    #[test]
    fn signed_frames_verify_only_with_the_same_key() {
        let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        let mut enc = Encoder::new(1, 1);
        let mut ours = Signer::new([1; 32], None).unwrap();
        let bytes = enc.encode(&msg, Some(&mut ours));
        let mut frames = Vec::new();
        assert_eq!(split_datagram(&bytes, |f| frames.push(f)), 0);
        assert_eq!(frames.len(), 1);
        let mut good = Signer::new([1; 32], None).unwrap();
        let mut bad = Signer::new([2; 32], None).unwrap();
        assert_eq!(
            signature(&frames[0], Some(&mut bad)),
            Signature::Invalid(Refusal::Signature)
        );
        assert_eq!(signature(&frames[0], Some(&mut good)), Signature::Valid);
        // Replaying the same frame must fail: its timestamp is not newer.
        assert_eq!(
            signature(&frames[0], Some(&mut good)),
            Signature::Invalid(Refusal::Replay)
        );
        assert!(
            matches!(decode(&frames[0]), Some((h, MavMessage::HEARTBEAT(_))) if h.system_id == 1)
        );
    }

    #[test]
    fn garbage_around_frames_is_counted() {
        let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        let mut enc = Encoder::new(3, 1);
        let frame = enc.encode(&msg, None);
        let mut buf = vec![0x55u8; 7];
        buf.extend_from_slice(&frame);
        buf.extend_from_slice(&[0xFD, 0x09, 0, 0]);
        let mut n = 0;
        let garbage = split_datagram(&buf, |_| n += 1);
        assert_eq!(n, 1);
        assert_eq!(garbage, 11);
        let mut none = 0;
        assert_eq!(split_datagram(&[1, 2, 3], |_| none += 1), 3);
        assert_eq!(none, 0);
    }
}
