//! The filter's settings (`[ekf]`): what it identifies, its noise and its bounds.

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// The rate at which the configured `Q` and `R` are per-sample values (Hz).
pub const PAPER_RATE_HZ: f64 = 1000.0;

/// A prediction over a longer interval is split into steps of at most the
/// nominal period; this caps the number of steps (a gap that long is a failsafe
/// anyway, see `daemon::core`).
pub(super) const MAX_SPLIT_STEPS: usize = 10_000;

/// The most states the filter can have: 4 + 4 gains + 2 friction torques.
pub const MAX_STATES: usize = 10;

/// The filter's storage: a state vector and its covariance at the largest layout (a
/// smaller layout uses the leading block), shared by the filter and its kernels.
pub(super) type Mat = [[f64; MAX_STATES]; MAX_STATES];
pub(super) type Vect = [f64; MAX_STATES];

/// Which thrust gains the filter identifies online.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Identify {
    /// None: the model's gains are used as they are (the paper's Case 1).
    None,
    /// The direct gains `k_pp`, `k_yy` (the paper's Cases 2–3).
    #[default]
    Direct,
    /// All four: `k_pp`, `k_yy`, `k_py`, `k_yp`.
    All,
}

impl Identify {
    pub const NAMES: [&'static str; 3] = ["none", "direct", "all"];

    pub fn name(self) -> &'static str {
        Self::NAMES[self.index() as usize]
    }

    /// 0, 1, 2 for none, direct, all (the MAVLink parameter's values).
    pub fn index(self) -> u8 {
        match self {
            Identify::None => 0,
            Identify::Direct => 1,
            Identify::All => 2,
        }
    }

    pub fn from_index(i: u8) -> Option<Identify> {
        match i {
            0 => Some(Identify::None),
            1 => Some(Identify::Direct),
            2 => Some(Identify::All),
            _ => None,
        }
    }

    /// How many gains are states of the filter.
    pub fn gain_count(self) -> usize {
        match self {
            Identify::None => 0,
            Identify::Direct => 2,
            Identify::All => 4,
        }
    }
}

impl std::str::FromStr for Identify {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(Identify::None),
            "direct" => Ok(Identify::Direct),
            "all" => Ok(Identify::All),
            other => Err(format!(
                "ekf.identify = {other:?} is not one of \"none\", \"direct\", \"all\""
            )),
        }
    }
}

impl Serialize for Identify {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for Identify {
    /// `"none" | "direct" | "all"`; the old booleans still read as none/direct.
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Repr {
            Bool(bool),
            Name(String),
        }
        match Repr::deserialize(d)? {
            Repr::Bool(false) => Ok(Identify::None),
            Repr::Bool(true) => Ok(Identify::Direct),
            Repr::Name(s) => s.parse().map_err(serde::de::Error::custom),
        }
    }
}

/// Filter settings; every field can come from TOML.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EkfConfig {
    /// Which gains to identify online: `"none"` (Case 1), `"direct"` (k_pp, k_yy;
    /// Cases 2–3) or `"all"` (also the cross gains k_py, k_yp).
    pub identify: Identify,
    /// Per-axis Coulomb friction torques `[f_p, f_y]` as identified parameters.
    pub friction: bool,
    /// The Coulomb friction torques `[f_p, f_y]` (N m) of the filter's and the law's
    /// model (`−f tanh(ω/ε)`, `friction_epsilon`): with `friction = true` where the
    /// estimates start, without it a known friction held as it is (what `aero
    /// identify` fitted); `[0, 0]` with `friction = false` is the paper's model.
    pub friction_torque: [f64; 2],
    /// Diagonal of the process noise covariance `Q` for `[θ, θ̇, ψ, ψ̇, k_pp, k_yy]`,
    /// per sample at 1 kHz.
    pub q_diag: [f64; 6],
    /// `Q` for the cross gains `[k_py, k_yp]` (identify = "all"), per sample at 1 kHz.
    pub q_cross: [f64; 2],
    /// `Q` for the friction torques `[f_p, f_y]`, per sample at 1 kHz.
    pub q_friction: [f64; 2],
    /// Diagonal of the measurement noise covariance `R` (θ, ψ), per sample at 1 kHz.
    pub r_diag: [f64; 2],
    /// Diagonal of the initial covariance `P₀` (not given by the paper).
    pub p0_diag: [f64; 6],
    /// `P₀` for the cross gains.
    pub p0_cross: [f64; 2],
    /// `P₀` for the friction torques.
    pub p0_friction: [f64; 2],
    /// Initial state estimate `[θ, θ̇, ψ, ψ̇]`; the initial gains are the model's.
    pub x0: [f64; 4],
    /// Physical range the `k_pp` estimate is kept in (N m/V).
    pub k_pp_range: [f64; 2],
    /// Physical range the `k_yy` estimate is kept in (N m/V).
    pub k_yy_range: [f64; 2],
    /// Range of the `k_py` estimate (N m/V).
    pub k_py_range: [f64; 2],
    /// Range of the `k_yp` estimate (N m/V).
    pub k_yp_range: [f64; 2],
    /// Range of each friction torque estimate (N m).
    pub friction_range: [f64; 2],
    /// Width of the smooth sign `tanh(ω/ε)` of the friction model (rad/s).
    pub friction_epsilon: f64,
    /// The estimates keep `k_pp k_yy − k_py k_yp ≥ min_det_fraction · k_pp k_yy`,
    /// so that `det B` can never change sign.
    pub min_det_fraction: f64,
    /// Above this trace of `P` the filter is declared diverged.
    pub max_trace: f64,
}

impl Default for EkfConfig {
    fn default() -> Self {
        Self {
            identify: Identify::Direct,
            friction: false,
            friction_torque: [0.0; 2],
            q_diag: [1.0; 6],
            q_cross: [1.0; 2],
            q_friction: [1.0; 2],
            r_diag: [4.0e6; 2],
            p0_diag: [1.0; 6],
            p0_cross: [1.0; 2],
            p0_friction: [1.0; 2],
            x0: [0.0; 4],
            k_pp_range: [0.001, 0.5],
            k_yy_range: [0.001, 0.5],
            k_py_range: [0.001, 0.5],
            k_yp_range: [0.001, 0.5],
            friction_range: [0.0, 0.05],
            friction_epsilon: 0.01,
            min_det_fraction: 0.1,
            max_trace: 1.0e9,
        }
    }
}

impl EkfConfig {
    /// Checks every field's range; the message names the key and the range.
    pub fn validate(&self) -> Result<(), String> {
        let non_negative = [
            ("q_diag", &self.q_diag[..]),
            ("q_cross", &self.q_cross[..]),
            ("q_friction", &self.q_friction[..]),
            ("p0_diag", &self.p0_diag[..]),
            ("p0_cross", &self.p0_cross[..]),
            ("p0_friction", &self.p0_friction[..]),
        ];
        for (name, values) in non_negative {
            for (i, q) in values.iter().enumerate() {
                if !(q.is_finite() && *q >= 0.0) {
                    return Err(format!("ekf.{name}[{i}] = {q} is out of range [0, inf)"));
                }
            }
        }
        for (i, r) in self.r_diag.iter().enumerate() {
            if !(r.is_finite() && *r > 0.0) {
                return Err(format!("ekf.r_diag[{i}] = {r} is out of range (0, inf)"));
            }
        }
        if let Some(v) = self.x0.iter().find(|v| !v.is_finite()) {
            return Err(format!("ekf.x0 has {v}: every entry must be finite"));
        }
        for (name, [lo, hi]) in [
            ("k_pp_range", self.k_pp_range),
            ("k_yy_range", self.k_yy_range),
            ("k_py_range", self.k_py_range),
            ("k_yp_range", self.k_yp_range),
            ("friction_range", self.friction_range),
        ] {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(format!(
                    "ekf.{name} = [{lo}, {hi}] must be finite with min < max"
                ));
            }
        }
        if !(self.k_pp_range[0] > 0.0 && self.k_yy_range[0] > 0.0) {
            return Err(format!(
                "ekf.k_pp_range = {:?}, ekf.k_yy_range = {:?}: the direct gains must stay > 0 \
                 (a rotor wired backwards is fixed in the wiring or the model's sign, not here)",
                self.k_pp_range, self.k_yy_range
            ));
        }
        let [lo, hi] = self.friction_range;
        for (i, f) in self.friction_torque.iter().enumerate() {
            if !(f.is_finite() && (lo..=hi).contains(f)) {
                return Err(format!(
                    "ekf.friction_torque[{i}] = {f} is out of ekf.friction_range [{lo}, {hi}] N m"
                ));
            }
        }
        if !(self.friction_epsilon.is_finite() && self.friction_epsilon > 0.0) {
            return Err(format!(
                "ekf.friction_epsilon = {} is out of range (0, inf) rad/s",
                self.friction_epsilon
            ));
        }
        if !(self.min_det_fraction.is_finite() && (0.0..1.0).contains(&self.min_det_fraction)) {
            return Err(format!(
                "ekf.min_det_fraction = {} is out of range [0, 1)",
                self.min_det_fraction
            ));
        }
        if !(self.max_trace.is_finite() && self.max_trace > 0.0) {
            return Err(format!(
                "ekf.max_trace = {} is out of range (0, inf)",
                self.max_trace
            ));
        }
        // A filter that starts diverged would be reset at every sample and fail safe at
        // every arm (the pipeline resets a diverged filter to P0).
        let p0_trace = self.p0_trace();
        if p0_trace >= self.max_trace {
            return Err(format!(
                "ekf.p0_diag, p0_cross, p0_friction give an initial covariance of trace \
                 {p0_trace:e}, not below ekf.max_trace = {:e}: the filter would start \
                 diverged; lower the one or raise the other",
                self.max_trace
            ));
        }
        Ok(())
    }

    /// The trace of the initial covariance, over the states this config has.
    pub fn p0_trace(&self) -> f64 {
        let mut t: f64 = self.p0_diag.iter().sum();
        if self.identify == Identify::All {
            t += self.p0_cross.iter().sum::<f64>();
        }
        if self.friction {
            t += self.p0_friction.iter().sum::<f64>();
        }
        t
    }
}
