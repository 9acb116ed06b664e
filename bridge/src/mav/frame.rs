//! Encoding outgoing frames (sequence, signing) and decoding incoming ones.

use std::sync::Arc;

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader, Message};

use super::signing::Signer;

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

    /// [`Self::encode`], as the `mavlink` crate's connections take it.
    pub(crate) fn encode_raw(
        &mut self,
        msg: &MavMessage,
        signer: Option<&mut Signer>,
    ) -> MAVLinkV2MessageRaw {
        let header = MavHeader {
            system_id: u32::from(self.sysid),
            component_id: self.compid,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        let mut raw = MAVLinkV2MessageRaw::new();
        match signer {
            Some(s) => {
                raw.serialize_message_for_signing(header, msg);
                s.sign(&mut raw);
            }
            None => raw.serialize_message(header, msg),
        }
        raw
    }
}

/// How an incoming frame stands with respect to signing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Signature {
    Unsigned,
    Valid,
    Invalid,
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
        Some(s) => {
            if s.verify(v2) {
                Signature::Valid
            } else {
                Signature::Invalid
            }
        }
        // Without a key of our own we cannot check; treat as unsigned traffic.
        None => Signature::Unsigned,
    }
}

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
        assert_eq!(signature(&frames[0], Some(&mut bad)), Signature::Invalid);
        assert_eq!(signature(&frames[0], Some(&mut good)), Signature::Valid);
        // Replaying the same frame must fail: its timestamp is not newer.
        assert_eq!(signature(&frames[0], Some(&mut good)), Signature::Invalid);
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
