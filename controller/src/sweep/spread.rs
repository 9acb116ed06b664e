//! The randomisation of a sweep: `[spread.truth]` (multiplicative factors on the
//! base config's `[rig.truth]`) and `[spread.effects]` (absolute ranges of
//! `[rig.effects]` numbers, probabilities for its switches). Defaults are built in;
//! a spread file replaces only the keys it names.

use aero_sim_device::Effects;
use serde::{Deserialize, Serialize};

/// A uniform range `[lo, hi]`.
pub type Range = [f64; 2];

/// The whole spread file: one `[spread]` table.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Spread {
    pub truth: TruthSpread,
    pub effects: EffectsSpread,
    pub model: ModelSpread,
}

/// `[spread.model]`: which `[rig.truth]` fields the design model knows, i.e. takes
/// as drawn for the plant (measured offline, as a lab measures inertia and damping
/// with a swing test) instead of keeping the base config's value.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelSpread {
    pub known: Vec<String>,
}

/// `[spread.truth]`: for each `[rig.truth]` field, the range of the factor the base
/// value is multiplied by (uniform). `[1, 1]` keeps the base value.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TruthSpread {
    pub i_p: Range,
    pub i_y: Range,
    pub l_cm: Range,
    pub m: Range,
    pub g: Range,
    pub k_pp: Range,
    pub k_yy: Range,
    pub k_yp: Range,
    pub k_py: Range,
    pub d_vp: Range,
    pub d_vy: Range,
}

impl Default for TruthSpread {
    /// The default spread: direct gains and viscous damping ×[0.5, 2], cross gains and
    /// inertias ×[0.8, 1.2], the rest as the base.
    fn default() -> Self {
        TruthSpread {
            i_p: [0.8, 1.2],
            i_y: [0.8, 1.2],
            l_cm: [1.0, 1.0],
            m: [1.0, 1.0],
            g: [1.0, 1.0],
            k_pp: [0.5, 2.0],
            k_yy: [0.5, 2.0],
            k_yp: [0.8, 1.2],
            k_py: [0.8, 1.2],
            d_vp: [0.5, 2.0],
            d_vy: [0.5, 2.0],
        }
    }
}

/// `[spread.effects]`: absolute uniform ranges for `[rig.effects]` numbers and, for
/// its switches, the probability of being on. An absent key keeps the base config's
/// value (the four defaults below are always drawn unless replaced).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EffectsSpread {
    pub motor_lag_s: Option<Range>,
    pub friction_nm: Option<Range>,
    pub angle_noise_std: Option<Range>,
    pub restitution: Option<Range>,
    pub gyro_noise_std: Option<Range>,
    pub quantize: Option<f64>,
    pub pitch_stops: Option<f64>,
    pub gyro: Option<f64>,
}

impl Default for EffectsSpread {
    /// Motor lag [0, 30] ms, Coulomb friction [0, 0.003] N m, angle noise
    /// [0, 0.002] rad, quantization with probability 0.5.
    fn default() -> Self {
        EffectsSpread {
            motor_lag_s: Some([0.0, 0.03]),
            friction_nm: Some([0.0, 0.003]),
            angle_noise_std: Some([0.0, 0.002]),
            restitution: None,
            gyro_noise_std: None,
            quantize: Some(0.5),
            pitch_stops: None,
            gyro: None,
        }
    }
}

/// A spread that cannot be used; the message names the key as written.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct SpreadError(pub String);

impl Spread {
    /// Reads a spread file: a `[spread]` table with `truth` and `effects`; every key
    /// not given keeps its default. Unknown keys are errors naming them.
    pub fn from_toml(text: &str) -> Result<Spread, SpreadError> {
        let mut doc: toml::Table =
            toml::from_str(text).map_err(|e| SpreadError(format!("not valid TOML: {e}")))?;
        if let Some(key) = doc.keys().find(|k| *k != "spread") {
            return Err(SpreadError(format!(
                "unknown key `{key}`: a spread file has only a [spread] table \
                 ([spread.truth], [spread.effects])"
            )));
        }
        let spread: Spread = match doc.remove("spread") {
            Some(v) => v
                .try_into()
                .map_err(|e: toml::de::Error| SpreadError(format!("in [spread]: {e}")))?,
            None => Spread::default(),
        };
        spread.validate()?;
        Ok(spread)
    }

    /// Every range finite with `lo ≤ hi`; truth factors positive; effect ranges
    /// inside what `[rig.effects]` accepts (its own validator); probabilities in [0, 1].
    pub fn validate(&self) -> Result<(), SpreadError> {
        for (key, [lo, hi]) in self.truth.fields() {
            check_order(&format!("spread.truth.{key}"), lo, hi)?;
            if lo <= 0.0 {
                return Err(SpreadError(format!(
                    "spread.truth.{key} = [{lo}, {hi}]: factors must be positive \
                     (they multiply the base value)"
                )));
            }
        }
        let names = self.truth.fields().map(|(name, _)| name);
        if let Some(k) = self
            .model
            .known
            .iter()
            .find(|k| !names.contains(&k.as_str()))
        {
            return Err(SpreadError(format!(
                "spread.model.known has `{k}`, which is not a [rig.truth] field ({})",
                names.join(", ")
            )));
        }
        let e = &self.effects;
        type Set = fn(&mut Effects, f64);
        let ranges: [(&str, Option<Range>, Set); 5] = [
            ("motor_lag_s", e.motor_lag_s, |x, v| x.motor_lag_s = v),
            ("friction_nm", e.friction_nm, |x, v| x.friction_nm = v),
            ("angle_noise_std", e.angle_noise_std, |x, v| {
                x.angle_noise_std = v
            }),
            ("restitution", e.restitution, |x, v| x.restitution = v),
            ("gyro_noise_std", e.gyro_noise_std, |x, v| {
                x.gyro_noise_std = v
            }),
        ];
        for (key, range, set) in ranges {
            let Some([lo, hi]) = range else { continue };
            let name = format!("spread.effects.{key}");
            check_order(&name, lo, hi)?;
            for v in [lo, hi] {
                let mut fx = Effects::default();
                set(&mut fx, v);
                fx.validate()
                    .map_err(|err| SpreadError(format!("{name} = [{lo}, {hi}]: {err}")))?;
            }
        }
        for (key, p) in [
            ("quantize", e.quantize),
            ("pitch_stops", e.pitch_stops),
            ("gyro", e.gyro),
        ] {
            if let Some(p) = p
                && !(0.0..=1.0).contains(&p)
            {
                return Err(SpreadError(format!(
                    "spread.effects.{key} = {p}: a probability must be in [0, 1]"
                )));
            }
        }
        Ok(())
    }
}

impl TruthSpread {
    /// `(name, range)` of every field, in `[rig.truth]`'s order.
    pub fn fields(&self) -> [(&'static str, Range); 11] {
        [
            ("i_p", self.i_p),
            ("i_y", self.i_y),
            ("l_cm", self.l_cm),
            ("m", self.m),
            ("g", self.g),
            ("k_pp", self.k_pp),
            ("k_yy", self.k_yy),
            ("k_yp", self.k_yp),
            ("k_py", self.k_py),
            ("d_vp", self.d_vp),
            ("d_vy", self.d_vy),
        ]
    }
}

fn check_order(name: &str, lo: f64, hi: f64) -> Result<(), SpreadError> {
    if !(lo.is_finite() && hi.is_finite()) {
        return Err(SpreadError(format!(
            "{name} = [{lo}, {hi}]: both ends must be finite numbers"
        )));
    }
    if lo > hi {
        return Err(SpreadError(format!(
            "{name} = [{lo}, {hi}]: the low end exceeds the high end"
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(text: &str) -> String {
        Spread::from_toml(text).unwrap_err().to_string()
    }

    #[test]
    fn defaults_are_the_issues_and_a_file_replaces_only_its_keys() {
        let d = Spread::from_toml("").unwrap();
        assert_eq!(d, Spread::default());
        assert_eq!(d.truth.k_pp, [0.5, 2.0]);
        assert_eq!(d.truth.i_p, [0.8, 1.2]);
        assert_eq!(d.effects.friction_nm, Some([0.0, 0.003]));
        assert_eq!(d.effects.quantize, Some(0.5));
        let s = Spread::from_toml(
            "[spread.truth]\nk_pp = [1.0, 1.0]\n[spread.effects]\nquantize = 1.0\n",
        )
        .unwrap();
        assert_eq!(s.truth.k_pp, [1.0, 1.0]);
        assert_eq!(s.truth.k_yy, [0.5, 2.0]);
        assert_eq!(s.effects.quantize, Some(1.0));
        assert_eq!(s.effects.motor_lag_s, Some([0.0, 0.03]));
    }

    #[test]
    fn errors_name_the_key() {
        assert!(err("[spread.truth]\nkpp = [1.0, 2.0]\n").contains("kpp"));
        assert!(err("[spread.effects]\nfriction = [0.0, 1.0]\n").contains("friction"));
        assert!(err("[spreads]\n").contains("spreads"));
        let e = err("[spread.truth]\nk_yy = [2.0, 1.0]\n");
        assert!(
            e.contains("spread.truth.k_yy") && e.contains("low end"),
            "{e}"
        );
        let e = err("[spread.truth]\ni_p = [0.0, 1.0]\n");
        assert!(
            e.contains("spread.truth.i_p") && e.contains("positive"),
            "{e}"
        );
        let e = err("[spread.truth]\nd_vp = [1.0, inf]\n");
        assert!(
            e.contains("spread.truth.d_vp") && e.contains("finite"),
            "{e}"
        );
        let e = err("[spread.effects]\nmotor_lag_s = [-0.01, 0.02]\n");
        assert!(
            e.contains("spread.effects.motor_lag_s") && e.contains("out of range"),
            "{e}"
        );
        let e = err("[spread.effects]\nquantize = 1.5\n");
        assert!(e.contains("spread.effects.quantize"), "{e}");
        let e = err("[spread.effects]\nangle_noise_std = [0.0, 2.0]\n");
        assert!(e.contains("spread.effects.angle_noise_std"), "{e}");
    }
}
