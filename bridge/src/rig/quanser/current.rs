//! The motor current sense of the first Aero's panel, and the one current limit both rig
//! ports check.
//!
//! Quanser's Aero Core Library for the first Aero's Arduino panel ("tested in a rev C
//! Aero") reads the Core Node's current sense as offset binary:
//! `I [A] = 3.3 / (4 · 4095) · (raw / 2 − 4095)`, so 0 A is raw 8190 and one count is
//! ≈ 0.1 mA. The same formula is in Quanser's QUBE-Servo 2 library, so it may have been
//! carried over: [`CurrentEncoding::Magnitude`] (the same scale from 0, no sign) is the
//! other reading a panel could give, and [`CurrentEncoding::judge`] tells them apart from
//! a reading at rest. Pure `core` arithmetic: the codec's `no_std` build has it too.

use core::fmt;

/// Amperes per unit of `raw / 2` (Quanser's 3.3 / (4 · 4095)).
pub const AMPS_PER_HALF_COUNT: f64 = 3.3 / (4.0 * 4095.0);
/// The raw reading of 0 A in offset binary (2 · 4095).
pub const OFFSET_ZERO_RAW: u16 = 8190;
/// How far from its reading of 0 A a motor at rest may read and still be judged that
/// encoding (raw counts, ≈ 50 mA): wide against a sense's offset error and noise,
/// narrow against the 8190 counts between the two readings of 0 A.
pub const JUDGE_TOLERANCE_RAW: u16 = 500;
/// The configuration key of the current limit (SPI and HIL alike).
pub const MAX_CURRENT_KEY: &str = "link.max_current_a";

/// How the panel's 16-bit current sense encodes a motor's current.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[cfg_attr(
    feature = "std",
    derive(serde::Serialize, serde::Deserialize),
    serde(rename_all = "lowercase")
)]
pub enum CurrentEncoding {
    /// Offset binary, Quanser's formula: raw 8190 is 0 A, signed.
    #[default]
    Offset,
    /// A magnitude from 0 on the same scale: raw 0 is 0 A, no sign.
    Magnitude,
}

impl CurrentEncoding {
    /// The name as `link.quanser.current_encoding` takes it.
    pub const fn name(self) -> &'static str {
        match self {
            CurrentEncoding::Offset => "offset",
            CurrentEncoding::Magnitude => "magnitude",
        }
    }

    /// The raw reading of 0 A.
    pub const fn zero_raw(self) -> u16 {
        match self {
            CurrentEncoding::Offset => OFFSET_ZERO_RAW,
            CurrentEncoding::Magnitude => 0,
        }
    }

    /// A raw reading in amperes.
    pub fn amperes(self, raw: u16) -> f64 {
        AMPS_PER_HALF_COUNT * (f64::from(raw) / 2.0 - f64::from(self.zero_raw() / 2))
    }

    /// The raw reading of `amps`, to the nearest count and clamped to what 16 bits hold
    /// (what a simulated panel sends; a magnitude drops the sign).
    pub fn raw(self, amps: f64) -> u16 {
        let amps = match self {
            CurrentEncoding::Offset => amps,
            CurrentEncoding::Magnitude => amps.abs(),
        };
        let raw = 2.0 * amps / AMPS_PER_HALF_COUNT + f64::from(self.zero_raw());
        // `core` has no `f64::round`; `as` saturates (and takes NaN to 0).
        (raw + 0.5).clamp(0.0, f64::from(u16::MAX)) as u16
    }

    /// The largest |I| the sense reports in every direction it can see (A): offset
    /// binary bottoms out at raw 0 (−0.825 A), so a larger current the other way reads
    /// as −0.825 A; a magnitude reaches raw 65535.
    pub fn reach_a(self) -> f64 {
        match self {
            CurrentEncoding::Offset => self.amperes(0).abs(),
            CurrentEncoding::Magnitude => self.amperes(u16::MAX),
        }
    }

    /// The encoding a reading at rest (amplifiers off, both motors) shows: within
    /// [`JUDGE_TOLERANCE_RAW`] of one encoding's 0 A on both motors, else `None`.
    pub fn judge(at_rest: [u16; 2]) -> Option<CurrentEncoding> {
        [CurrentEncoding::Offset, CurrentEncoding::Magnitude]
            .into_iter()
            .find(|e| {
                at_rest
                    .iter()
                    .all(|&r| r.abs_diff(e.zero_raw()) <= JUDGE_TOLERANCE_RAW)
            })
    }
}

impl fmt::Display for CurrentEncoding {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A `link.max_current_a` the port cannot hold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LimitError {
    /// Not a positive number of amperes.
    NotPositive(f64),
    /// At or beyond what the sense reports in one direction: a larger current that way
    /// would read as the sense's end and never trip.
    BeyondReach {
        /// The limit (A).
        limit: f64,
        /// The encoding configured.
        encoding: CurrentEncoding,
    },
}

impl fmt::Display for LimitError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            LimitError::NotPositive(a) => write!(
                f,
                "{MAX_CURRENT_KEY} = {a} must be above 0 A (leave it out for no limit)"
            ),
            LimitError::BeyondReach { limit, encoding } => write!(
                f,
                "{MAX_CURRENT_KEY} = {limit} A is beyond what the panel's current sense \
                 reads ({encoding} encoding: at most {:.3} A, a larger current reads as \
                 that and would never trip): set it below {:.3} A",
                encoding.reach_a(),
                encoding.reach_a()
            ),
        }
    }
}

/// Checks a current limit (A) on its own: finite and above 0.
pub fn check_limit(limit: f64) -> Result<(), LimitError> {
    if limit.is_finite() && limit > 0.0 {
        Ok(())
    } else {
        Err(LimitError::NotPositive(limit))
    }
}

/// Checks a current limit (A) for the panel's sense: valid, and below what the sense
/// reports in every direction.
pub fn check_limit_for(limit: f64, encoding: CurrentEncoding) -> Result<(), LimitError> {
    check_limit(limit)?;
    if limit >= encoding.reach_a() {
        return Err(LimitError::BeyondReach { limit, encoding });
    }
    Ok(())
}

/// Why a sample's motor currents fail safe.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CurrentFault {
    /// A current that is not a number: the sense or its reading is broken.
    NonFinite {
        /// The axis its motor drives (0 pitch, 1 yaw).
        axis: usize,
        /// That motor's number.
        motor: usize,
        /// The reading.
        value: f64,
    },
    /// |I| above the limit, either direction.
    Over {
        /// The axis its motor drives (0 pitch, 1 yaw).
        axis: usize,
        /// That motor's number.
        motor: usize,
        /// The current (A, signed).
        amps: f64,
        /// The limit (A).
        limit: f64,
    },
}

impl CurrentFault {
    /// |I| in mA, for a fault's `detail` (0 for a non-finite reading).
    pub fn milliamps(&self) -> u32 {
        match *self {
            CurrentFault::NonFinite { .. } => 0,
            CurrentFault::Over { amps, .. } => (amps.abs() * 1000.0 + 0.5) as u32,
        }
    }
}

const AXES: [&str; 2] = ["pitch", "yaw"];

impl fmt::Display for CurrentFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            CurrentFault::NonFinite { axis, motor, value } => write!(
                f,
                "motor {motor} ({}) current reads {value}: not a number of amperes, so no \
                 limit can be checked",
                AXES[axis]
            ),
            CurrentFault::Over {
                axis,
                motor,
                amps,
                limit,
            } => write!(
                f,
                "motor {motor} ({}) current {amps:+.3} A, beyond {MAX_CURRENT_KEY} = {limit} A",
                AXES[axis]
            ),
        }
    }
}

/// Checks a sample's currents `[pitch motor, yaw motor]` (A), whose motors are
/// `motor_of_axis`: a non-finite current is a fault with or without a limit; with one,
/// so is |I| above it.
pub fn check_currents(
    currents: [f64; 2],
    motor_of_axis: [usize; 2],
    limit: Option<f64>,
) -> Result<(), CurrentFault> {
    for (axis, &value) in currents.iter().enumerate() {
        let motor = motor_of_axis[axis];
        if !value.is_finite() {
            return Err(CurrentFault::NonFinite { axis, motor, value });
        }
        if let Some(limit) = limit
            && value.abs() > limit
        {
            return Err(CurrentFault::Over {
                axis,
                motor,
                amps: value,
                limit,
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offset_binary_is_quanser_s_formula() {
        let e = CurrentEncoding::Offset;
        assert_eq!(e.amperes(8190), 0.0);
        // One count ≈ 0.1 mA; the ends of the 16 bits.
        assert!((e.amperes(8191) - 1.007e-4).abs() < 1e-7);
        assert!((e.amperes(0) + 0.825).abs() < 1e-12);
        assert!((e.amperes(u16::MAX) - 5.7766).abs() < 1e-4);
        // 8190 + 2 · 0.5 A / (3.3 / 16380) = 8190 + 4963.6.
        assert_eq!(e.raw(0.5), 13154);
        assert_eq!(e.raw(-0.5), 3226);
        assert_eq!(e.raw(-3.0), 0, "clamped at the sense's bottom");
        assert_eq!(e.raw(0.0), 8190);
        for raw in [0, 1, 3226, 8190, 8191, 13154, u16::MAX] {
            assert_eq!(e.raw(e.amperes(raw)), raw);
        }
        assert!((e.reach_a() - 0.825).abs() < 1e-12);
    }

    #[test]
    fn a_magnitude_is_the_same_scale_from_zero_without_a_sign() {
        let m = CurrentEncoding::Magnitude;
        assert_eq!(m.amperes(0), 0.0);
        assert_eq!(m.raw(-0.5), m.raw(0.5));
        assert!((m.amperes(m.raw(0.5)) - 0.5).abs() < 1e-4);
        assert!(m.reach_a() > 6.0);
    }

    #[test]
    fn the_reading_at_rest_tells_the_encodings_apart() {
        use CurrentEncoding::*;
        assert_eq!(CurrentEncoding::judge([8190, 8190]), Some(Offset));
        assert_eq!(CurrentEncoding::judge([8100, 8600]), Some(Offset));
        assert_eq!(CurrentEncoding::judge([0, 12]), Some(Magnitude));
        assert_eq!(
            CurrentEncoding::judge([8190, 3]),
            None,
            "the motors disagree"
        );
        assert_eq!(CurrentEncoding::judge([4000, 4000]), None);
    }

    #[test]
    fn either_direction_beyond_the_limit_is_a_fault_naming_the_motor() {
        let limit = Some(0.8);
        assert_eq!(check_currents([0.79, -0.79], [0, 1], limit), Ok(()));
        assert_eq!(check_currents([5.0, -5.0], [0, 1], None), Ok(()));
        let over = check_currents([0.1, -0.81], [1, 0], limit).unwrap_err();
        assert_eq!(
            over.to_string(),
            "motor 0 (yaw) current -0.810 A, beyond link.max_current_a = 0.8 A"
        );
        assert_eq!(over.milliamps(), 810);
        let up = check_currents([0.9, 0.0], [0, 1], limit).unwrap_err();
        assert!(
            up.to_string()
                .starts_with("motor 0 (pitch) current +0.900 A")
        );
        // Not a number is a fault, limit or none.
        for l in [limit, None] {
            let e = check_currents([0.0, f64::NAN], [0, 1], l).unwrap_err();
            assert!(matches!(e, CurrentFault::NonFinite { motor: 1, .. }), "{e}");
            assert!(e.to_string().contains("motor 1 (yaw) current reads NaN"));
        }
    }

    #[test]
    fn a_limit_the_sense_cannot_see_is_refused() {
        let off = CurrentEncoding::Offset;
        assert_eq!(check_limit_for(0.8, off), Ok(()));
        let e = check_limit_for(1.0, off).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("link.max_current_a = 1 A is beyond what the panel's current sense reads (offset encoding: at most 0.825 A"),
            "{e}"
        );
        assert_eq!(check_limit_for(1.0, CurrentEncoding::Magnitude), Ok(()));
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(
                matches!(check_limit(bad), Err(LimitError::NotPositive(_))),
                "{bad}"
            );
        }
        assert!(
            check_limit(-1.0)
                .unwrap_err()
                .to_string()
                .starts_with("link.max_current_a = -1 must be above 0 A")
        );
    }
}
