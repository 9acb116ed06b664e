//! The rig's physical parameters: one struct for the controller's design model
//! (`[model]`) and the simulated rig's truth (`[rig.truth]`).

use serde::{Deserialize, Serialize};

/// Physical parameters; defaults are the paper's Table 1 (adapted there from Quanser's
/// AERO documentation). Every field can be set from TOML; missing fields keep Table 1.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Params {
    /// Pitch moment of inertia `I_p` (kg m²).
    pub i_p: f64,
    /// Yaw moment of inertia `I_y` (kg m²).
    pub i_y: f64,
    /// Pivot to centre of mass `l_cm` (m).
    pub l_cm: f64,
    /// Mass `m` (kg).
    pub m: f64,
    /// Gravity `g` (m/s²).
    pub g: f64,
    /// Direct pitch thrust gain `k_pp` (N m/V).
    pub k_pp: f64,
    /// Direct yaw thrust gain `k_yy` (N m/V).
    pub k_yy: f64,
    /// Cross gain, yaw torque per pitch volt `k_yp` (N m/V).
    pub k_yp: f64,
    /// Cross gain, pitch torque per yaw volt `k_py` (N m/V).
    pub k_py: f64,
    /// Pitch viscous damping `D_vp` (N m s/rad).
    pub d_vp: f64,
    /// Yaw viscous damping `D_vy` (N m s/rad).
    pub d_vy: f64,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            i_p: 0.0219,
            i_y: 0.0219,
            l_cm: 0.00242,
            m: 1.15,
            g: 9.81,
            k_pp: 0.01144,
            k_yy: 0.01144,
            k_yp: 0.00950,
            k_py: 0.00980,
            d_vp: 0.0072,
            d_vy: 0.0085,
        }
    }
}

/// A parameter set that cannot describe a rig.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{name} = {value} {why}")]
pub struct ParamError {
    pub name: &'static str,
    pub value: f64,
    pub why: &'static str,
}

impl Params {
    /// Rejects values that make the model meaningless (non-finite, non-positive
    /// inertia or mass, negative damping). Gains may be of either sign: a rotor
    /// wired backwards is a real rig.
    pub fn validate(&self) -> Result<(), ParamError> {
        let positive = [("i_p", self.i_p), ("i_y", self.i_y)];
        let non_negative = [
            ("m", self.m),
            ("l_cm", self.l_cm),
            ("g", self.g),
            ("d_vp", self.d_vp),
            ("d_vy", self.d_vy),
        ];
        let finite = [
            ("k_pp", self.k_pp),
            ("k_yy", self.k_yy),
            ("k_yp", self.k_yp),
            ("k_py", self.k_py),
        ];
        for (name, value) in positive.into_iter().chain(non_negative).chain(finite) {
            if !value.is_finite() {
                return Err(ParamError {
                    name,
                    value,
                    why: "must be finite",
                });
            }
        }
        for (name, value) in positive {
            if value <= 0.0 {
                return Err(ParamError {
                    name,
                    value,
                    why: "must be > 0",
                });
            }
        }
        for (name, value) in non_negative {
            if value < 0.0 {
                return Err(ParamError {
                    name,
                    value,
                    why: "must be >= 0",
                });
            }
        }
        Ok(())
    }

    /// The field called `name` (its TOML key), for tables that pick parameters by
    /// name (`spread.model.known`); `None` for a name that is not a field.
    pub fn field_mut(&mut self, name: &str) -> Option<&mut f64> {
        Some(match name {
            "i_p" => &mut self.i_p,
            "i_y" => &mut self.i_y,
            "l_cm" => &mut self.l_cm,
            "m" => &mut self.m,
            "g" => &mut self.g,
            "k_pp" => &mut self.k_pp,
            "k_yy" => &mut self.k_yy,
            "k_yp" => &mut self.k_yp,
            "k_py" => &mut self.k_py,
            "d_vp" => &mut self.d_vp,
            "d_vy" => &mut self.d_vy,
            _ => return None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_toml_key_names_its_field() {
        let keys = toml::Table::try_from(Params::default()).unwrap();
        assert_eq!(keys.len(), 11);
        for key in keys.keys() {
            let mut p = Params::default();
            *p.field_mut(key)
                .unwrap_or_else(|| panic!("no field for `{key}`")) = 42.0;
            let after = toml::Table::try_from(p).unwrap();
            for (k, v) in &after {
                let changed = v.as_float() != keys[k].as_float();
                assert_eq!(changed, k == key, "setting `{key}` changed `{k}`");
            }
        }
        assert!(Params::default().field_mut("k_p").is_none());
    }
}
