//! The signing check against frames with any signature, timestamp, link id and
//! ids, under a clock that jumps, stops and goes back, across clean restarts and
//! kills (restarts from the last periodic save): no panic; no frame with another
//! key or a damaged signature accepted; no accepted timestamp more than the
//! window ahead of the vehicle's now; and on every stream, every accepted
//! timestamp newer than every one accepted before on it, in this run or any
//! earlier one — so no frame is ever accepted twice, whatever the crash.
#![no_main]

use std::collections::HashMap;
use std::sync::atomic::Ordering;

use aero_bridge::mav::mavlink::dialects::common::{HEARTBEAT_DATA, MavMessage};
use aero_bridge::mav::mavlink::{MAVLinkV2MessageRaw, MavHeader};
use aero_bridge::mav::signing::{
    CLOCK_FLOOR, FUTURE_WINDOW, ManualClock, STORE_EVERY, Signer, SignerOptions, TICKS_PER_S,
};
use libfuzzer_sys::fuzz_target;

const KEY: [u8; 32] = [0x11; 32];
const OTHER: [u8; 32] = [0x22; 32];
const WINDOW: u64 = FUTURE_WINDOW.as_secs() * TICKS_PER_S;
const SAVE: u64 = STORE_EVERY.as_secs() * TICKS_PER_S;

/// The input, read a little at a time; zeros once it runs out.
struct Bytes<'a>(&'a [u8]);

impl Bytes<'_> {
    fn u8(&mut self) -> u8 {
        let Some((&b, rest)) = self.0.split_first() else {
            return 0;
        };
        self.0 = rest;
        b
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes([self.u8(), self.u8()])
    }
    fn u48(&mut self) -> u64 {
        (0..6).fold(0, |a, i| a | (u64::from(self.u8()) << (8 * i)))
    }
    /// A tick offset: mostly around the window and the save interval.
    fn delta(&mut self) -> u64 {
        match self.u8() % 4 {
            0 => u64::from(self.u8()),
            1 => WINDOW - 2 + u64::from(self.u8() % 4),
            2 => SAVE + WINDOW - 2 + u64::from(self.u8() % 4),
            _ => u64::from(self.u16()) * TICKS_PER_S / 100,
        }
    }
}

fn frame(key: &[u8; 32], t: u64, link: u8, sysid: u8, compid: u8) -> MAVLinkV2MessageRaw {
    let mut raw = MAVLinkV2MessageRaw::new();
    let header = MavHeader {
        system_id: u32::from(sysid),
        component_id: compid,
        sequence: 0,
    };
    raw.serialize_message_for_signing(header, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
    raw.signature_timestamp_bytes_mut()
        .copy_from_slice(&t.to_le_bytes()[..6]);
    *raw.signature_link_id_mut() = link;
    let mut sig = [0u8; 6];
    raw.calculate_signature(key, &mut sig);
    raw.signature_value_mut().copy_from_slice(&sig);
    raw
}

fn start(clock: &ManualClock, text: &str) -> Signer {
    let opts = SignerOptions {
        link_id: 0,
        resync: false,
        clock: Box::new(clock.clone()),
    };
    Signer::from_store_text(KEY, opts, text).expect("our own store text parses")
}

fuzz_target!(|data: &[u8]| {
    let mut b = Bytes(data);
    let clock = ManualClock::default();
    // A plausible clock, an unset one, or one just at the floor.
    let wall = match b.u8() % 3 {
        0 => CLOCK_FLOOR + b.u48() % (20 * 365 * 86_400 * TICKS_PER_S),
        1 => b.u48() % CLOCK_FLOOR,
        _ => CLOCK_FLOOR,
    };
    clock.wall.store(wall, Ordering::Relaxed);
    let mut v = start(&clock, "");
    // The store as a kill would leave it: the last periodic save.
    let mut on_disk = v.save_text(false);
    // Per stream (link, sysid, compid), the newest timestamp ever accepted.
    let mut newest: HashMap<(u8, u8, u8), u64> = HashMap::new();
    let mut signed_last = 0u64;
    while !b.0.is_empty() {
        match b.u8() % 8 {
            0 => {
                let d = b.delta();
                clock.elapsed.fetch_add(d, Ordering::Relaxed);
                if b.u8() % 2 == 0 {
                    clock.wall.fetch_add(d, Ordering::Relaxed);
                }
            }
            1 => {
                // The wall clock jumps: anywhere, or unset.
                let w = match b.u8() % 3 {
                    0 => 0,
                    1 => clock.wall.load(Ordering::Relaxed).saturating_sub(b.delta()),
                    _ => clock.wall.load(Ordering::Relaxed) + b.delta(),
                };
                clock.wall.store(w, Ordering::Relaxed);
            }
            2 => on_disk = v.save_text(false),
            3 => {
                // Clean exit and restart.
                on_disk = v.save_text(true);
                clock.elapsed.store(0, Ordering::Relaxed);
                v = start(&clock, &on_disk);
                on_disk = v.save_text(false);
            }
            4 => {
                // kill -9 and restart from the last periodic save.
                clock.elapsed.store(0, Ordering::Relaxed);
                v = start(&clock, &on_disk);
                on_disk = v.save_text(false);
                signed_last = 0;
            }
            5 => {
                let mut raw = MAVLinkV2MessageRaw::new();
                raw.serialize_message_for_signing(
                    MavHeader::default(),
                    &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
                );
                v.sign(&mut raw);
                let t = raw.signature_timestamp();
                assert!(t > signed_last || signed_last == 0, "our stamp went back");
                signed_last = t;
            }
            _ => {
                let now = v.now();
                let t = match b.u8() % 4 {
                    0 => b.u48(),
                    1 => now.saturating_sub(b.delta()),
                    _ => now + b.delta(),
                } & 0xFFFF_FFFF_FFFF;
                let flags = b.u8();
                let key = if flags & 1 == 0 { &KEY } else { &OTHER };
                let (link, sysid, compid) = (b.u8() % 4, b.u8() % 4, b.u8() % 3);
                let mut raw = frame(key, t, link, sysid, compid);
                let damaged = flags & 2 != 0;
                if damaged {
                    raw.signature_value_mut()[usize::from(flags >> 5) % 6] ^= 1 << (flags % 8);
                }
                if v.check(&raw).is_ok() {
                    assert!(key == &KEY && !damaged, "a forged frame was accepted");
                    assert!(t <= v.now() + WINDOW, "accepted {t}, now {}", v.now());
                    let last = newest.entry((link, sysid, compid)).or_insert(0);
                    assert!(t > *last || *last == 0, "replay accepted: {t} after {last}");
                    *last = t;
                }
            }
        }
        if v.save_due() {
            on_disk = v.save_text(false);
        }
    }
});
