//! Any bytes, in chunks of any size, into the serial frame decoder: it must not panic,
//! every message it yields must re-encode, and a good frame after the input must decode.
#![no_main]

use aero_bridge::rig::proto::{FrameDecoder, Hello, Message, encode_frame};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&chunk, bytes)) = data.split_first() else {
        return;
    };
    let mut decoder = FrameDecoder::new();
    for part in bytes.chunks(usize::from(chunk).max(1)) {
        for outcome in decoder.decode(part) {
            if let Ok(msg) = outcome {
                assert!(
                    encode_frame(&msg).is_ok(),
                    "decoded a message that cannot be sent"
                );
            }
        }
    }
    let hello = Message::Hello(Hello::default());
    let frame = encode_frame(&hello).unwrap();
    assert_eq!(
        decoder
            .decode(frame.as_bytes())
            .filter_map(Result::ok)
            .last(),
        Some(hello)
    );
});
