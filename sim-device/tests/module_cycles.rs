//! No module cycles in the simulated rig: the schema's tables and their check below
//! the schema, the physics below the effects and sensors, the device model below its
//! wire shells. See `aero_test_support::modules` for what counts.

use std::path::Path;

use aero_test_support::modules::Graph;

#[test]
fn no_module_cycles_in_the_sim_device() {
    let g = Graph::scan(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"));
    let cycles = g.cycles();
    assert!(cycles.is_empty(), "module cycles:\n{}", cycles.join("\n"));
    // The scan sees the uses it should (an empty graph has no cycles either).
    let top = g.edges_under(&[]);
    for edge in [
        "config -> effects",
        "effects -> check",
        "device_model -> sensors",
    ] {
        assert!(top.contains(&edge.to_owned()), "{edge} not in {top:?}");
    }
}
