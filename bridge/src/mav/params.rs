//! The parameter table served by the MAVLink parameter protocol.

use mavlink::dialects::common::{MavParamType, PARAM_VALUE_DATA};
use mavlink::types::CharArray;

use super::MavError;

/// One tunable, published as a REAL32 parameter.
///
/// The order of the `Vec<ParamDef>` given to the vehicle is the parameter index, so
/// keep it stable across releases: ground stations cache by name and index.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamDef {
    /// At most 16 ASCII characters; conventionally `UPPER_SNAKE`.
    pub name: String,
    /// Current value.
    pub value: f32,
    /// Inclusive range; a PARAM_SET outside it is refused before reaching the daemon.
    pub min: f32,
    pub max: f32,
    /// One line for docs and `aero ground params`.
    pub doc: &'static str,
    /// Only whole numbers in `[min, max]` are accepted (a choice such as `EKF_IDENT`);
    /// still published as REAL32, which every client reads.
    pub integer: bool,
}

impl ParamDef {
    pub fn new(name: impl Into<String>, value: f32, min: f32, max: f32, doc: &'static str) -> Self {
        Self {
            name: name.into(),
            value,
            min,
            max,
            doc,
            integer: false,
        }
    }

    /// Marks the parameter as integer-valued (see the `integer` field).
    pub fn integer(mut self) -> Self {
        self.integer = true;
        self
    }
}

/// Why a PARAM_SET is refused before it reaches the daemon.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum SetCheck {
    Unknown,
    NotFinite,
    OutOfRange { min: f32, max: f32 },
    NotInteger,
}

#[derive(Debug)]
pub(crate) struct ParamTable {
    defs: Vec<ParamDef>,
}

impl ParamTable {
    pub(crate) fn new(defs: Vec<ParamDef>) -> Result<Self, MavError> {
        if defs.len() > usize::from(u16::MAX) {
            return Err(MavError::BadParam(format!(
                "{} parameters, at most 65535",
                defs.len()
            )));
        }
        for (i, d) in defs.iter().enumerate() {
            if d.name.is_empty() || d.name.len() > 16 || !d.name.is_ascii() {
                return Err(MavError::BadParam(format!(
                    "name '{}' must be 1..=16 ASCII characters",
                    d.name
                )));
            }
            if d.name.contains('\0') {
                return Err(MavError::BadParam(format!(
                    "name '{}' contains NUL",
                    d.name
                )));
            }
            if !d.min.is_finite() || !d.max.is_finite() || d.min > d.max || !d.value.is_finite() {
                return Err(MavError::BadParam(format!(
                    "{}: value {} / range [{}, {}] invalid",
                    d.name, d.value, d.min, d.max
                )));
            }
            if d.integer && (d.value.fract() != 0.0 || d.min.fract() != 0.0 || d.max.fract() != 0.0)
            {
                return Err(MavError::BadParam(format!(
                    "{}: integer parameter with value {} / range [{}, {}] not whole",
                    d.name, d.value, d.min, d.max
                )));
            }
            if !(d.min..=d.max).contains(&d.value) {
                return Err(MavError::BadParam(format!(
                    "{}: initial value {} outside [{}, {}]",
                    d.name, d.value, d.min, d.max
                )));
            }
            if defs[..i].iter().any(|o| o.name == d.name) {
                return Err(MavError::BadParam(format!("duplicate name '{}'", d.name)));
            }
        }
        Ok(Self { defs })
    }

    pub(crate) fn len(&self) -> usize {
        self.defs.len()
    }

    pub(crate) fn index_of(&self, name: &str) -> Option<usize> {
        self.defs.iter().position(|d| d.name == name)
    }

    pub(crate) fn get(&self, index: usize) -> Option<&ParamDef> {
        self.defs.get(index)
    }

    /// The name of parameter `index` ("" past the end).
    pub(crate) fn name(&self, index: usize) -> String {
        self.get(index).map(|p| p.name.clone()).unwrap_or_default()
    }

    pub(crate) fn check_set(&self, name: &str, value: f32) -> Result<usize, SetCheck> {
        let i = self.index_of(name).ok_or(SetCheck::Unknown)?;
        let d = &self.defs[i];
        if !value.is_finite() {
            return Err(SetCheck::NotFinite);
        }
        if !(d.min..=d.max).contains(&value) {
            return Err(SetCheck::OutOfRange {
                min: d.min,
                max: d.max,
            });
        }
        if d.integer && value.fract() != 0.0 {
            return Err(SetCheck::NotInteger);
        }
        Ok(i)
    }

    pub(crate) fn set(&mut self, index: usize, value: f32) {
        if let Some(d) = self.defs.get_mut(index) {
            d.value = value;
        }
    }

    pub(crate) fn value_msg(&self, index: usize) -> Option<PARAM_VALUE_DATA> {
        let d = self.defs.get(index)?;
        Some(PARAM_VALUE_DATA {
            param_value: d.value,
            // Both fit: the table is capped at u16::MAX entries in `new`.
            param_count: self.defs.len() as u16,
            param_index: index as u16,
            param_id: CharArray::from(d.name.as_str()),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        })
    }
}

/// A MAVLink `char[16]` parameter id as text (NUL-terminated unless all 16 are used).
pub(crate) fn param_name(id: &CharArray<16>) -> String {
    let bytes: &[u8; 16] = id;
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(16);
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table() -> ParamTable {
        ParamTable::new(vec![
            ParamDef::new("KP_THETA", 2.0, 0.0, 10.0, ""),
            ParamDef::new("A_SIXTEEN_CHARS_", 1.0, -1.0, 1.0, ""),
            ParamDef::new("CHOICE", 0.0, 0.0, 2.0, "").integer(),
        ])
        .unwrap()
    }

    #[test]
    fn checks_sets() {
        let t = table();
        assert_eq!(t.check_set("KP_THETA", 3.0), Ok(0));
        assert_eq!(t.check_set("NOPE", 3.0), Err(SetCheck::Unknown));
        assert_eq!(t.check_set("KP_THETA", f32::NAN), Err(SetCheck::NotFinite));
        assert_eq!(
            t.check_set("KP_THETA", 11.0),
            Err(SetCheck::OutOfRange {
                min: 0.0,
                max: 10.0
            })
        );
        assert_eq!(t.check_set("CHOICE", 2.0), Ok(2));
        assert_eq!(t.check_set("CHOICE", 0.3), Err(SetCheck::NotInteger));
        assert!(matches!(
            t.check_set("CHOICE", 3.0),
            Err(SetCheck::OutOfRange { .. })
        ));
    }

    #[test]
    fn sixteen_char_names_round_trip_without_nul() {
        let t = table();
        let m = t.value_msg(1).unwrap();
        assert_eq!(param_name(&m.param_id), "A_SIXTEEN_CHARS_");
        assert_eq!((m.param_index, m.param_count), (1, 3));
    }

    #[test]
    fn rejects_bad_tables() {
        for defs in [
            vec![ParamDef::new("SEVENTEEN_CHARS_X", 0.0, 0.0, 1.0, "")],
            vec![ParamDef::new("", 0.0, 0.0, 1.0, "")],
            vec![ParamDef::new("A", 2.0, 0.0, 1.0, "")],
            vec![ParamDef::new("A", 0.0, 1.0, 0.0, "")],
            vec![ParamDef::new("A", 0.5, 0.0, 1.0, "").integer()],
            vec![
                ParamDef::new("A", 0.0, 0.0, 1.0, ""),
                ParamDef::new("A", 0.0, 0.0, 1.0, ""),
            ],
        ] {
            assert!(ParamTable::new(defs).is_err());
        }
    }
}
