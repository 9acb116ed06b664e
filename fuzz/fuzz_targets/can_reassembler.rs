//! Any sequence of CAN frames into the reassembler: it must not panic, and a whole
//! message's frames after them must be delivered.
#![no_main]

use aero_bridge::rig::proto::{
    CanConfig, CanReassembler, Heartbeat, Message, SensorSample, Status,
};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let config = CanConfig::default();
    let mut reassembler = CanReassembler::new(config);
    // Each record: id low byte, id high bits + length, then up to 8 data bytes.
    let mut rest = data;
    while let [lo, hi_len, tail @ ..] = rest {
        let id = u16::from(*lo) | (u16::from(hi_len & 0x07) << 8);
        let len = usize::from(hi_len >> 4).min(8).min(tail.len());
        let (payload, next) = tail.split_at(len);
        let _ = reassembler.push(id, payload);
        rest = next;
    }
    for msg in [
        Message::Sample(SensorSample {
            seq: 77,
            timestamp_us: 1,
            pitch_counts: 2,
            yaw_counts: 3,
            gyro: None,
            status: Status::empty(),
        }),
        Message::Heartbeat(Heartbeat::default()),
    ] {
        let frames = config.encode(&msg).unwrap();
        let got = frames
            .as_slice()
            .iter()
            .filter_map(|f| reassembler.push_frame(f).ok().flatten())
            .last();
        assert_eq!(got, Some(msg));
    }
});
