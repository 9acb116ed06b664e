//! The parts of a config the loop is built from. `aero run`'s and `aero sim`'s
//! configs each say where theirs are ([`LoopConfig`]); the pipeline names neither.

use aero_model::control::ControlConfig;
use aero_model::ekf::EkfConfig;
use aero_model::model::Params;
use aero_model::reference::ReferencePair;

use super::safety::SafetyConfig;

/// The design model, the law, the filter, the reference and the safety limits.
#[derive(Clone, Copy, Debug)]
pub struct LoopSpec<'a> {
    pub model: &'a Params,
    pub control: &'a ControlConfig,
    pub ekf: &'a EkfConfig,
    pub reference: &'a ReferencePair,
    pub safety: &'a SafetyConfig,
}

/// A config the loop is built from ([`Core::from_config`](super::core::Core::from_config)).
pub trait LoopConfig {
    fn loop_spec(&self) -> LoopSpec<'_>;
}
