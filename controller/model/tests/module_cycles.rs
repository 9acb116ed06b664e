//! No module cycles in the paper's maths: the parameters and the model below the law
//! and the filter, those below the closed loop and the monitor. See
//! `aero_test_support::modules` for what counts.

use std::path::Path;

use aero_test_support::modules::Graph;

#[test]
fn no_module_cycles_in_the_model() {
    let g = Graph::scan(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"));
    let cycles = g.cycles();
    assert!(cycles.is_empty(), "module cycles:\n{}", cycles.join("\n"));
    // The scan sees the uses it should (an empty graph has no cycles either).
    let top = g.edges_under(&[]);
    for edge in ["control -> model", "ekf -> model", "fl_ekf -> ekf"] {
        assert!(top.contains(&edge.to_owned()), "{edge} not in {top:?}");
    }
}
