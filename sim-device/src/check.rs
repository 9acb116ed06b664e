//! A `[rig]` setting's check: the error that names the key as written, and the range
//! test every table of the schema uses. A leaf, so that the tables (`effects`,
//! `faults`) and the schema that gathers them (`config`) all build on it.

/// A setting that cannot be used: the key (relative to `[rig]`, e.g. `device.rate_hz`)
/// and what it must be.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("rig.{key} = {value} {reason}")]
pub struct RigConfigError {
    /// The key under `[rig]`, e.g. `truth.k_pp`.
    pub key: String,
    /// The offending value as written.
    pub value: String,
    pub reason: String,
}

impl RigConfigError {
    pub(crate) fn new(
        key: impl Into<String>,
        value: impl ToString,
        reason: impl Into<String>,
    ) -> Self {
        RigConfigError {
            key: key.into(),
            value: value.to_string(),
            reason: reason.into(),
        }
    }
}

/// `Ok` when `v` is finite and within `[lo, hi]`.
pub(crate) fn check_range(
    key: &'static str,
    v: f64,
    lo: f64,
    hi: f64,
    unit: &str,
) -> Result<(), RigConfigError> {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(RigConfigError::new(
            key,
            v,
            format!("is out of range [{lo}, {hi}]{unit}"),
        ))
    }
}
