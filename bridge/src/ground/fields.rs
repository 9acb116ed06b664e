//! The fields `aero run`'s and `aero ground watch`'s status lines share, made in one
//! place so that the two lines read alike and keep the same things at a width: the
//! state, the angles, the identified gains and the verdict first; then the
//! references, the voltages, the time, and the loop's p99 last.

use super::fit::Field;
use crate::mav::Identification;

/// What is dropped first when a line is short: higher ranks go first.
pub mod rank {
    pub const STATE: u8 = 0;
    /// A lost link, two vehicles on one id: what the person must see at once.
    pub const ALERT: u8 = 1;
    pub const ANGLES: u8 = 2;
    pub const GAINS: u8 = 3;
    pub const VERDICT: u8 = 3;
    pub const REFERENCES: u8 = 4;
    /// Samples lost, link errors, where there are some.
    pub const COUNTS: u8 = 5;
    pub const VOLTAGES: u8 = 6;
    pub const TIME: u8 = 7;
    pub const P99: u8 = 8;
    /// The scheduling tag, currents, tachometer rates, counters at 0, trace of P.
    pub const DETAIL: u8 = 9;
}

/// The state (`ARMED`, `FAILSAFE`, …), padded so the line holds still.
pub fn state(name: &str) -> Field {
    Field::same(rank::STATE, format!("{name:<8}"))
}

/// The loop as a status line shows it; `None` is a value not heard yet (`-`).
#[derive(Debug, Clone, Copy, Default)]
pub struct LoopView {
    /// Time since the vehicle started (s).
    pub t_s: Option<f64>,
    /// Estimated angles and their references (rad).
    pub theta: Option<f32>,
    pub theta_ref: Option<f32>,
    pub psi: Option<f32>,
    pub psi_ref: Option<f32>,
    /// The identified gains k̂_pp, k̂_yy.
    pub k_pp: Option<f32>,
    pub k_yy: Option<f32>,
    pub verdict: Option<Identification>,
    /// Applied voltages `[pitch, yaw]`.
    pub volts: [Option<f32>; 2],
}

/// An angle in degrees, right-aligned in `width` columns, or `-`.
fn deg(v: Option<f32>, width: usize, digits: usize, unit: &str) -> String {
    match v {
        Some(r) => format!("{:+width$.digits$}{unit}", r.to_degrees()),
        // As wide as a value: one column for a unit.
        None => format!("{:>width$}{}", "-", if unit.is_empty() { "" } else { " " }),
    }
}

fn num(v: Option<f32>, f: impl Fn(f32) -> String) -> String {
    v.map_or_else(|| "-".to_owned(), f)
}

impl LoopView {
    /// In the order shown: time, θ (its reference as a tail), ψ (likewise), the
    /// gains, the verdict, the voltages.
    pub fn fields(&self) -> Vec<Field> {
        let mut f = Vec::with_capacity(8);
        if let Some(t) = self.t_s {
            f.push(Field::new(
                rank::TIME,
                format!("t {t:7.1}s"),
                format!("{t:.0}s"),
            ));
        }
        // Pitch stays within the stops (±60°), yaw may not: one column more.
        for (sym, angle, reference, w) in [
            ("θ", self.theta, self.theta_ref, 5),
            ("ψ", self.psi, self.psi_ref, 6),
        ] {
            f.push(Field::new(
                rank::ANGLES,
                format!("{sym} {}", deg(angle, 7, 2, "°")),
                format!("{sym}{}", deg(angle, w, 1, "")),
            ));
            f.push(Field::tail(
                rank::REFERENCES,
                format!(" (ref {})", deg(reference, 7, 2, "°")),
                format!("/{}", deg(reference, w, 1, "")),
            ));
        }
        let gain = |v: Option<f32>, digits: usize| num(v, |x| format!("{x:.digits$}"));
        f.push(Field::new(
            rank::GAINS,
            format!("k̂pp {} k̂yy {}", gain(self.k_pp, 5), gain(self.k_yy, 5)),
            format!("k̂ {}/{}", gain(self.k_pp, 4), gain(self.k_yy, 4)),
        ));
        // Padded to the longest name so the line holds still.
        let id = self.verdict.map_or("-", Identification::name);
        f.push(Field::new(
            rank::VERDICT,
            format!("id {id:<10}"),
            format!("{id:<10}"),
        ));
        let [vp, vy] = self.volts;
        let v = |x: Option<f32>, w: usize, d: usize| num(x, |x| format!("{x:+w$.d$}"));
        f.push(Field::new(
            rank::VOLTAGES,
            format!("V {} {}", v(vp, 6, 2), v(vy, 6, 2)),
            format!("V{}/{}", v(vp, 0, 1), v(vy, 0, 1)),
        ));
        f
    }
}
