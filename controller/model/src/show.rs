//! Numbers in messages: a value as it would be typed, never 300 digits.

use core::fmt;

/// `v` for an error or a log line: plain when it reads well (`2.5`, `-0.001`),
/// in exponent form when it is huge or tiny (`1e308`, `-3.5e-9`), so a bad value
/// quoted back is as short as the one written.
pub fn num(v: f64) -> impl fmt::Display {
    Num(v)
}

struct Num(f64);

impl fmt::Display for Num {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let a = self.0.abs();
        if a.is_finite() && a != 0.0 && !(1e-4..1e15).contains(&a) {
            write!(f, "{:e}", self.0)
        } else {
            write!(f, "{}", self.0)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::num;

    #[test]
    fn huge_and_tiny_values_are_short_and_plain_ones_plain() {
        assert_eq!(num(1e308).to_string(), "1e308");
        assert_eq!(num(-1e308).to_string(), "-1e308");
        assert_eq!(num(-3.5e-9).to_string(), "-3.5e-9");
        assert_eq!(num(2.5).to_string(), "2.5");
        assert_eq!(num(0.0).to_string(), "0");
        assert_eq!(num(123456.0).to_string(), "123456");
        assert_eq!(num(f64::NAN).to_string(), "NaN");
        assert_eq!(num(f64::INFINITY).to_string(), "inf");
    }
}
