//! The loop's verdicts in the MAVLink side's terms.

use aero_bridge::mav::Identification;
use aero_model::monitor::IdState;

/// The identification verdict as MAVLink carries it (its `wp_dist` code and name).
pub fn identification(state: IdState) -> Identification {
    match state {
        IdState::Learning => Identification::Learning,
        IdState::Identified => Identification::Identified,
        IdState::Lost => Identification::Lost,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_loop_names_are_the_wire_names() {
        for state in [IdState::Learning, IdState::Identified, IdState::Lost] {
            let json = serde_json::to_string(&state).unwrap();
            assert_eq!(json, format!("\"{}\"", state.name()));
            let wire = identification(state);
            assert_eq!(wire.name(), state.name());
            assert_eq!(
                Identification::from_code(u16::from(wire.code())),
                Some(wire)
            );
        }
        assert_eq!(Identification::from_code(3), None);
    }
}
