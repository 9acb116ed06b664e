//! No module cycles in the controller library: every module's children build only on
//! one another in one order (the top level: the pipeline, the record, the scenario, the
//! daemon and the drivers, as docs/architecture.md lists them). See
//! `aero_test_support::modules` for what counts.

use std::path::Path;

use aero_test_support::modules::Graph;

#[test]
fn no_module_cycles_in_the_controller() {
    let g = Graph::scan(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"));
    let cycles = g.cycles();
    assert!(cycles.is_empty(), "module cycles:\n{}", cycles.join("\n"));
    // The scan sees the uses it should (an empty graph has no cycles either).
    let top = g.edges_under(&[]);
    for edge in [
        "daemon -> pipeline",
        "scenario -> pipeline",
        "sweep -> scenario",
    ] {
        assert!(top.contains(&edge.to_owned()), "{edge} not in {top:?}");
    }
    // The daemon drives a rig, not the offline runs: it builds on neither.
    for edge in ["daemon -> scenario", "daemon -> sweep"] {
        assert!(
            !top.contains(&edge.to_owned()),
            "{edge} is a layering break"
        );
    }
}
