//! No module cycles in the bridge: every module's children build only on one another in
//! one order (`rig::link` among them: the ports on the transports, the counters and the
//! faults, never back; `mav`: the vehicle on its streams, requests and config). See
//! `aero_test_support::modules` for what counts.

use std::path::Path;

use aero_test_support::modules::Graph;

#[test]
fn no_module_cycles_in_the_bridge() {
    let g = Graph::scan(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"));
    let cycles = g.cycles();
    assert!(cycles.is_empty(), "module cycles:\n{}", cycles.join("\n"));
    // The scan sees the uses it should (an empty graph has no cycles either).
    let link = g.edges_under(&["rig", "link"]);
    for edge in [
        "stream_port -> port",
        "spi -> thread_port",
        "thread_port -> port",
    ] {
        assert!(link.contains(&edge.to_owned()), "{edge} not in {link:?}");
    }
}
