//! Every config in `contrib/` (the README's recipes name them) loads as an
//! `aero run` config, so a renamed key cannot leave a recipe broken.

use aero_controller::daemon::config::DaemonConfig;

#[test]
fn every_contrib_config_loads_and_validates() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../contrib");
    let mut seen = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap();
        let cfg = DaemonConfig::default()
            .overlay_toml(&text)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        cfg.validate()
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        seen += 1;
    }
    assert!(seen >= 3, "spi-sim, hil-sim and identify at least: {seen}");
}
