//! The Quanser Aero transactions of `docs/quanser.md`, checked byte for byte (the bytes
//! live only in the document), plus round trips over every field and the 24-bit edges.

mod doc_vectors;

use aero_bridge::rig::quanser::{Leds, Miso, Mosi, TRANSACTION_LEN, i24, motor_volts, motor_word};
use doc_vectors::doc_vectors;
use proptest::prelude::*;

const DOC: &str = include_str!("../../docs/quanser.md");
const VPC: f64 = 15.0 / 625.0;

fn panel() -> Miso {
    Miso {
        base_id: 772,
        pitch: -123,
        yaw: 4097,
        tach_pitch: -2,
        tach_yaw: 300,
        base_unused: 0,
        core_id: 775,
        currents: [291, 69],
        tach_motors: [1000, -1000],
        status: 0,
        motor_encoders: [i24::MAX, i24::MIN],
        accel: [1, -1, 16384],
        gyro: [-300, 2, 0x1234],
        reserved: [0; 5],
    }
}

fn mosi_vectors() -> Vec<(&'static str, Mosi)> {
    vec![
        ("reset", Mosi::reset()),
        (
            "drive",
            Mosi::normal(Leds::GREEN, [motor_word(12.0, VPC), motor_word(-2.4, VPC)]),
        ),
        ("off", Mosi::off(Leds::RED)),
    ]
}

/// `quanser NAME DIRECTION: BYTES` lines of the document.
fn quanser_vectors(direction: &str) -> Vec<(String, Vec<u8>)> {
    doc_vectors(DOC, "quanser", direction)
        .into_iter()
        .map(|(name, bytes)| {
            let bytes = bytes
                .split_whitespace()
                .map(|b| u8::from_str_radix(b, 16).unwrap_or_else(|_| panic!("bad byte {b:?}")))
                .collect();
            (name, bytes)
        })
        .collect()
}

fn hex(b: &[u8]) -> String {
    b.iter()
        .map(|x| format!("{x:02x}"))
        .collect::<Vec<_>>()
        .join(" ")
}

#[test]
fn mosi_vectors_match_the_doc() {
    let doc = quanser_vectors("mosi");
    assert_eq!(doc.len(), mosi_vectors().len(), "one MOSI vector each");
    for (name, mosi) in mosi_vectors() {
        let (_, bytes) = doc.iter().find(|(n, _)| n == name).expect(name);
        assert_eq!(bytes.len(), TRANSACTION_LEN, "vector {name}");
        assert_eq!(hex(&mosi.encode()), hex(bytes), "vector {name}");
        assert_eq!(
            Mosi::decode(bytes.as_slice().try_into().unwrap()),
            mosi,
            "{name}"
        );
    }
    assert_eq!(motor_volts(0x81F4, VPC), Some(12.0));
    assert_eq!(motor_volts(0xFF9C, VPC), Some(-2.4));
}

#[test]
fn miso_vector_matches_the_doc() {
    let doc = quanser_vectors("miso");
    assert_eq!(doc.len(), 1);
    let (name, bytes) = &doc[0];
    assert_eq!(name, "panel");
    assert_eq!(hex(&panel().encode()), hex(bytes));
    assert_eq!(Miso::parse(bytes, 772, 775), Ok(panel()));
}

fn any_miso() -> impl Strategy<Value = Miso> {
    let c24 = || i24::MIN..=i24::MAX;
    (
        (
            any::<u16>(),
            c24(),
            c24(),
            c24(),
            c24(),
            any::<u8>(),
            any::<u16>(),
        ),
        (
            any::<[u16; 2]>(),
            [c24(), c24()],
            any::<u8>(),
            [c24(), c24()],
        ),
        (any::<[i16; 3]>(), any::<[i16; 3]>(), any::<[u8; 5]>()),
    )
        .prop_map(
            |((bid, p, y, tp, ty, u, cid), (cur, tm, st, me), (a, g, r))| Miso {
                base_id: bid,
                pitch: p,
                yaw: y,
                tach_pitch: tp,
                tach_yaw: ty,
                base_unused: u,
                core_id: cid,
                currents: cur,
                tach_motors: tm,
                status: st,
                motor_encoders: me,
                accel: a,
                gyro: g,
                reserved: r,
            },
        )
}

proptest! {
    #[test]
    fn miso_round_trips(m in any_miso()) {
        prop_assert_eq!(Miso::decode(&m.encode()), m);
    }

    #[test]
    fn any_bytes_decode_and_re_encode(bytes in any::<[u8; TRANSACTION_LEN]>()) {
        prop_assert_eq!(Miso::decode(&bytes).encode(), bytes);
    }

    #[test]
    fn mosi_round_trips(
        masks in any::<[u8; 2]>(),
        leds in any::<[u16; 3]>(),
        presets in [i24::MIN..=i24::MAX, i24::MIN..=i24::MAX, i24::MIN..=i24::MAX, i24::MIN..=i24::MAX],
        motors in any::<[u16; 2]>(),
    ) {
        let m = Mosi {
            base_mode: 1,
            base_mask: masks[0],
            leds: Leds { red: leds[0], green: leds[1], blue: leds[2] },
            presets,
            core_mode: 1,
            core_mask: masks[1],
            motors,
        };
        prop_assert_eq!(Mosi::decode(&m.encode()), m);
    }

    #[test]
    fn counts_wrap_like_a_24_bit_counter(v in any::<i32>(), step in -1000i32..=1000) {
        let w = i24::wrap(v);
        prop_assert!((i24::MIN..=i24::MAX).contains(&w));
        prop_assert_eq!(i24::read(i24::write(v)), w);
        prop_assert_eq!(i24::delta(w, i24::wrap(w.wrapping_add(step))), step);
    }

    #[test]
    fn motor_words_round_to_the_nearest_count(v in -30.0f64..30.0) {
        let word = motor_word(v, VPC);
        let back = motor_volts(word, VPC).unwrap();
        prop_assert!((back - v.clamp(-24.0, 24.0)).abs() <= VPC / 2.0 + 1e-12, "{v} → {word:#06x} → {back}");
    }
}

#[test]
fn every_24_bit_edge() {
    for (v, bytes) in [
        (i24::MIN, [0x80, 0, 0]),
        (i24::MAX, [0x7f, 0xff, 0xff]),
        (-1, [0xff, 0xff, 0xff]),
        (0, [0, 0, 0]),
        (i24::MAX + 1, [0x80, 0, 0]),
        (i24::MIN - 1, [0x7f, 0xff, 0xff]),
    ] {
        assert_eq!(i24::write(v), bytes, "{v}");
    }
    let m = Miso {
        pitch: i24::MIN,
        yaw: i24::MAX,
        ..panel()
    };
    let d = Miso::decode(&m.encode());
    assert_eq!((d.pitch, d.yaw), (i24::MIN, i24::MAX));
    // A counter at 2^23 - 1 that counts one more reads -2^23: one step, not a jump.
    assert_eq!(i24::delta(i24::MAX, i24::MIN), 1);
}
