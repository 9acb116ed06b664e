//! 24-bit two's-complement counts, most significant byte first, as the panel's
//! encoders and tachometers send them.

/// The smallest 24-bit count, −2²³.
pub const MIN: i32 = -(1 << 23);
/// The largest 24-bit count, 2²³ − 1.
pub const MAX: i32 = (1 << 23) - 1;

/// Three bytes, MSB first, sign-extended to an `i32`.
pub const fn read(b: [u8; 3]) -> i32 {
    // Place the 24 bits at the top of an i32 and shift back: the shift sign-extends.
    (i32::from_be_bytes([b[0], b[1], b[2], 0])) >> 8
}

/// The low 24 bits of `v`, MSB first (a value outside [`MIN`]..=[`MAX`] wraps, as the
/// panel's counters do).
pub const fn write(v: i32) -> [u8; 3] {
    let b = v.to_be_bytes();
    [b[1], b[2], b[3]]
}

/// `v` wrapped into the 24-bit range, as a counter of that width holds it.
pub const fn wrap(v: i32) -> i32 {
    read(write(v))
}

/// The change from `old` to `new` of a 24-bit counter that may have wrapped between
/// them: the shortest way round (so |delta| ≤ 2²³).
pub const fn delta(old: i32, new: i32) -> i32 {
    wrap(new.wrapping_sub(old))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edges() {
        assert_eq!(read([0x7f, 0xff, 0xff]), MAX);
        assert_eq!(read([0x80, 0x00, 0x00]), MIN);
        assert_eq!(read([0xff, 0xff, 0xff]), -1);
        assert_eq!(read([0x00, 0x00, 0x01]), 1);
        assert_eq!(write(MAX), [0x7f, 0xff, 0xff]);
        assert_eq!(write(MIN), [0x80, 0x00, 0x00]);
        assert_eq!(write(-1), [0xff, 0xff, 0xff]);
        assert_eq!(wrap(MAX + 1), MIN);
        assert_eq!(wrap(MIN - 1), MAX);
        assert_eq!(delta(MAX, MIN), 1);
        assert_eq!(delta(MIN, MAX), -1);
        assert_eq!(delta(-5, 7), 12);
        assert_eq!(delta(0, MIN), MIN);
    }
}
