//! Property tests of the rig codec: round trips of every message (serial and CAN), and
//! robustness of the serial decoder and the CAN reassembler against garbage, truncation
//! and bit flips.

use aero_bridge::rig::proto::{
    CanConfig, CanFrame, CanReassembler, DeviceInfo, Fault, FaultCode, FrameDecoder, Gyro,
    Heartbeat, Hello, Message, SensorSample, Status, VoltageCommand, encode_frame,
    messages::MAX_MILLIVOLTS,
};
use proptest::prelude::*;

fn arb_status() -> impl Strategy<Value = Status> {
    any::<u8>().prop_map(Status::from_byte)
}

fn arb_message() -> impl Strategy<Value = Message> {
    let mv = -MAX_MILLIVOLTS..=MAX_MILLIVOLTS;
    prop_oneof![
        any::<u8>().prop_map(|version| Message::Hello(Hello { version })),
        (
            any::<u8>(),
            1..=u32::MAX,
            1..=u32::MAX,
            1..=u16::MAX,
            any::<u32>(),
            any::<bool>()
        )
            .prop_map(|(version, p, y, rate, id, has_gyro)| {
                Message::Info(DeviceInfo {
                    version,
                    pitch_counts_per_rev: p,
                    yaw_counts_per_rev: y,
                    sample_rate_hz: rate,
                    device_id: id,
                    has_gyro,
                })
            }),
        (
            any::<(u32, u32, i32, i32)>(),
            proptest::option::of(any::<(i16, i16, i16)>()),
            arb_status()
        )
            .prop_map(|((seq, t, p, y), gyro, status)| {
                Message::Sample(SensorSample {
                    seq,
                    timestamp_us: t,
                    pitch_counts: p,
                    yaw_counts: y,
                    gyro: gyro.map(|(x, y, z)| Gyro { x, y, z }),
                    status,
                })
            }),
        (any::<(u32, u32, bool)>(), mv.clone(), mv).prop_map(|((seq, answers, enable), p, y)| {
            Message::Command(VoltageCommand {
                seq,
                answers,
                pitch_mv: p,
                yaw_mv: y,
                enable,
            })
        }),
        (any::<(u32, u8, u16)>(), arb_status()).prop_map(|((uptime_ms, trips, rx), status)| {
            Message::Heartbeat(Heartbeat {
                uptime_ms,
                status,
                watchdog_trips: trips,
                rx_errors: rx,
            })
        }),
        any::<(u16, u32)>().prop_map(|(code, detail)| Message::Fault(Fault {
            code: FaultCode(code),
            detail
        })),
    ]
}

/// A piece of a byte stream: an intact frame or one of the ways a line goes wrong.
#[derive(Debug, Clone)]
enum Piece {
    Good(Message),
    Garbage(Vec<u8>),
    /// The frame of the message cut after `cut` bytes (a sender reset mid-frame).
    Truncated(Message, usize),
    /// The frame of the message with one bit flipped.
    Flipped(Message, usize, u8),
}

fn arb_piece() -> impl Strategy<Value = Piece> {
    prop_oneof![
        3 => arb_message().prop_map(Piece::Good),
        1 => proptest::collection::vec(any::<u8>(), 0..80).prop_map(Piece::Garbage),
        1 => (arb_message(), any::<usize>()).prop_map(|(m, c)| Piece::Truncated(m, c)),
        1 => (arb_message(), any::<usize>(), 0..8u8).prop_map(|(m, i, b)| Piece::Flipped(m, i, b)),
    ]
}

fn frame_bytes(msg: &Message) -> Vec<u8> {
    encode_frame(msg).unwrap().as_bytes().to_vec()
}

fn decode_all(bytes: &[u8], chunk: usize) -> Vec<Message> {
    let mut decoder = FrameDecoder::new();
    bytes
        .chunks(chunk.max(1))
        .flat_map(|c| decoder.decode(c).filter_map(Result::ok).collect::<Vec<_>>())
        .collect()
}

/// Whether `needle` occurs in `hay` in order (other items may come between).
fn is_subsequence(needle: &[Message], hay: &[Message]) -> bool {
    let mut it = hay.iter();
    needle.iter().all(|n| it.any(|h| h == n))
}

fn can_messages(frames: &[CanFrame], reassembler: &mut CanReassembler) -> Vec<Message> {
    frames
        .iter()
        .filter_map(|f| reassembler.push_frame(f).ok().flatten())
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn serial_round_trip(msg in arb_message(), chunk in 1usize..40) {
        prop_assert_eq!(decode_all(&frame_bytes(&msg), chunk), vec![msg]);
    }

    #[test]
    fn payload_round_trip(msg in arb_message()) {
        let mut buf = [0u8; 64];
        let n = msg.encode_payload(&mut buf).unwrap();
        prop_assert_eq!(n, msg.payload_len());
        prop_assert_eq!(Message::decode_payload(&buf[..n]), Ok(msg));
    }

    #[test]
    fn can_round_trip(msg in arb_message(), base in 0u32..0x80) {
        let config = CanConfig::new(base * 0x10).unwrap();
        let frames = config.encode(&msg).unwrap();
        prop_assert!(frames.as_slice().iter().all(|f| f.data().len() <= 8));
        let mut r = CanReassembler::new(config);
        prop_assert_eq!(can_messages(frames.as_slice(), &mut r), vec![msg]);
        prop_assert_eq!(r.incomplete_groups(), 0);
    }

    #[test]
    fn no_intact_frame_is_lost_among_bad_ones(
        pieces in proptest::collection::vec(arb_piece(), 1..40),
        chunk in 1usize..64,
    ) {
        let mut stream = Vec::new();
        let mut good = Vec::new();
        for piece in &pieces {
            match piece {
                Piece::Good(m) => {
                    stream.extend(frame_bytes(m));
                    good.push(*m);
                }
                Piece::Garbage(g) => stream.extend(g),
                Piece::Truncated(m, cut) => {
                    let f = frame_bytes(m);
                    stream.extend(&f[..cut % f.len()]);
                }
                Piece::Flipped(m, i, bit) => {
                    let mut f = frame_bytes(m);
                    let i = i % f.len();
                    f[i] ^= 1 << bit;
                    stream.extend(f);
                }
            }
        }
        let got = decode_all(&stream, chunk);
        prop_assert!(is_subsequence(&good, &got), "good {:?}\ngot {:?}", good, got);
    }

    #[test]
    fn a_flipped_bit_never_yields_a_message(msg in arb_message(), i in any::<usize>(), bit in 0..8u8) {
        let mut f = frame_bytes(&msg);
        let i = i % f.len();
        f[i] ^= 1 << bit;
        let got = decode_all(&f, f.len());
        // Flipping a delimiter leaves the frame intact (only its boundary changed) and a
        // flipped zero inside the frame cuts it; any other flip the CRC catches.
        prop_assert!(got.is_empty() || got == vec![msg], "got {:?}", got);
    }

    #[test]
    fn serial_decoder_survives_anything(bytes in proptest::collection::vec(any::<u8>(), 0..2048), chunk in 1usize..300) {
        let mut decoder = FrameDecoder::new();
        for c in bytes.chunks(chunk) {
            // Whatever comes out is a typed outcome; a message must re-encode.
            for m in decoder.decode(c).flatten() {
                prop_assert!(encode_frame(&m).is_ok());
            }
        }
        // After any input, one delimiter and a good frame are decoded.
        let hello = Message::Hello(Hello::default());
        let mut tail = vec![0];
        tail.extend(frame_bytes(&hello));
        prop_assert_eq!(decoder.decode(&tail).filter_map(Result::ok).last(), Some(hello));
    }

    #[test]
    fn can_reassembler_survives_anything(
        frames in proptest::collection::vec((0u16..0x800, proptest::collection::vec(any::<u8>(), 0..=8)), 0..300),
        msg in arb_message(),
    ) {
        let config = CanConfig::default();
        let mut r = CanReassembler::new(config);
        for (id, data) in &frames {
            let _ = r.push(*id, data);
        }
        // Whatever came before, a whole message's frames are delivered.
        let good = config.encode(&msg).unwrap();
        prop_assert_eq!(can_messages(good.as_slice(), &mut r), vec![msg]);
    }

    #[test]
    fn lost_can_frames_cost_only_their_message(
        msgs in proptest::collection::vec(arb_message(), 1..30),
        drops in proptest::collection::vec(any::<bool>(), 90),
    ) {
        // As a real device and host send them: consecutive sequence numbers, and one
        // device's DeviceInfo is the same every time (its halves carry no tag).
        let msgs: Vec<Message> = msgs
            .into_iter()
            .enumerate()
            .map(|(i, m)| match m {
                Message::Sample(s) => Message::Sample(SensorSample { seq: i as u32, ..s }),
                Message::Command(c) => Message::Command(VoltageCommand { seq: i as u32, ..c }),
                Message::Info(_) => Message::Info(DeviceInfo::default()),
                other => other,
            })
            .collect();
        let config = CanConfig::default();
        let mut frames = Vec::new();
        let mut intact = Vec::new();
        let mut k = 0;
        for m in &msgs {
            let mut all = true;
            for f in config.encode(m).unwrap().as_slice() {
                if drops[k % drops.len()] && k % 3 == 0 {
                    all = false;
                } else {
                    frames.push(*f);
                }
                k += 1;
            }
            if all {
                intact.push(*m);
            }
        }
        let mut r = CanReassembler::new(config);
        let got = can_messages(&frames, &mut r);
        prop_assert!(is_subsequence(&intact, &got), "intact {:?}\ngot {:?}", intact, got);
        // Nothing is made up: every delivered message was sent.
        prop_assert!(got.iter().all(|g| msgs.contains(g)));
    }
}
