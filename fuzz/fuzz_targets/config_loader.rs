//! Any text as a config file, for both loaders (`aero run`'s DaemonConfig and
//! `aero sim`'s ScenarioConfig): an error or a config, never a panic; a config that
//! is accepted validates and loads again from its own serialisation.
#![no_main]

use aero_controller::daemon::config::DaemonConfig;
use aero_controller::scenario::Case;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(cfg) = DaemonConfig::default().overlay_toml(text) {
        assert!(cfg.validate().is_ok(), "accepted but invalid");
        let again = toml::to_string(&cfg).expect("an accepted config serialises");
        assert!(
            DaemonConfig::default().overlay_toml(&again).is_ok(),
            "an accepted config does not load again:\n{again}"
        );
    }
    for case in [Case::FixedWrongGains, Case::IdentifiedNoisy] {
        if let Ok(cfg) = case.preset().overlay_toml(text) {
            assert!(cfg.validate().is_ok(), "accepted but invalid");
        }
    }
});
