//! Where Quanser's SDK is installed, compiles a small C probe against its `hil.h` and
//! compares the sizes and enum values the HIL port declares (`rig::link::hil::ffi`,
//! `OverflowMode::code`). Ignored by default: the SDK cannot be installed on CI. Run it
//! on a machine with the `quanser-sdk` package and a C compiler:
//! `cargo test -p aero-bridge --test hil_header -- --ignored`.

use std::path::Path;
use std::process::Command;

use aero_bridge::rig::link::hil::OverflowMode;
use aero_bridge::rig::link::hil::ffi;

/// The probe: one `name value` line per fact.
const PROBE: &str = r#"
#include <stdio.h>
#include "hil.h"
#include "quanser_errors.h"
int main(void) {
    printf("sizeof_t_boolean %d\n", (int) sizeof(t_boolean));
    printf("sizeof_t_error %d\n", (int) sizeof(t_error));
    printf("sizeof_t_clock %d\n", (int) sizeof(t_clock));
    printf("sizeof_t_digital_state %d\n", (int) sizeof(t_digital_state));
    printf("sizeof_t_buffer_overflow_mode %d\n", (int) sizeof(t_buffer_overflow_mode));
    printf("sizeof_t_uint32 %d\n", (int) sizeof(t_uint32));
    printf("HARDWARE_CLOCK_0 %d\n", (int) HARDWARE_CLOCK_0);
    printf("DIGITAL_STATE_LOW %d\n", (int) DIGITAL_STATE_LOW);
    printf("BUFFER_MODE_ERROR_ON_OVERFLOW %d\n", (int) BUFFER_MODE_ERROR_ON_OVERFLOW);
    printf("BUFFER_MODE_OVERWRITE_ON_OVERFLOW %d\n", (int) BUFFER_MODE_OVERWRITE_ON_OVERFLOW);
    printf("BUFFER_MODE_DISCARD_ON_OVERFLOW %d\n", (int) BUFFER_MODE_DISCARD_ON_OVERFLOW);
    printf("BUFFER_MODE_WAIT_ON_OVERFLOW %d\n", (int) BUFFER_MODE_WAIT_ON_OVERFLOW);
    printf("BUFFER_MODE_SYNCHRONIZE %d\n", (int) BUFFER_MODE_SYNCHRONIZE);
    printf("PROPERTY_STRING_PRODUCT_NAME %d\n", (int) PROPERTY_STRING_PRODUCT_NAME);
    printf("PROPERTY_STRING_SERIAL_NUMBER %d\n", (int) PROPERTY_STRING_SERIAL_NUMBER);
    printf("PROPERTY_STRING_FIRMWARE_VERSION %d\n", (int) PROPERTY_STRING_FIRMWARE_VERSION);
    printf("QERR_BOARD_ALREADY_OPEN %d\n", (int) QERR_BOARD_ALREADY_OPEN);
    return 0;
}
"#;

#[test]
#[ignore = "needs Quanser's SDK (hil.h) and a C compiler"]
fn the_declared_types_match_the_installed_header() {
    let include = ["/usr/include/quanser", "/opt/quanser/include"]
        .into_iter()
        .find(|d| Path::new(d).join("hil.h").exists())
        .expect("no hil.h under /usr/include/quanser or /opt/quanser/include");
    let dir = std::env::temp_dir().join(format!("aero-hil-probe-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (src, exe) = (dir.join("probe.c"), dir.join("probe"));
    std::fs::write(&src, PROBE).unwrap();
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    let built = Command::new(&cc)
        .arg(format!("-I{include}"))
        .arg(&src)
        .arg("-o")
        .arg(&exe)
        .output()
        .expect("a C compiler");
    assert!(
        built.status.success(),
        "{}",
        String::from_utf8_lossy(&built.stderr)
    );
    let out = Command::new(&exe).output().unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    let value = |name: &str| -> i64 {
        text.lines()
            .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.parse().ok())
            .unwrap_or_else(|| panic!("{name} missing from\n{text}"))
    };
    let size = |name: &str| value(&format!("sizeof_{name}")) as usize;
    assert_eq!(size("t_boolean"), size_of::<ffi::TBoolean>());
    assert_eq!(size("t_error"), size_of::<ffi::TError>());
    assert_eq!(size("t_clock"), size_of::<ffi::TClock>());
    assert_eq!(size("t_digital_state"), size_of::<ffi::TDigitalState>());
    assert_eq!(
        size("t_buffer_overflow_mode"),
        size_of::<ffi::TBufferOverflowMode>()
    );
    assert_eq!(size("t_uint32"), size_of::<u32>());
    assert_eq!(value("HARDWARE_CLOCK_0"), i64::from(ffi::HARDWARE_CLOCK_0));
    assert_eq!(
        value("DIGITAL_STATE_LOW"),
        i64::from(ffi::DIGITAL_STATE_LOW)
    );
    for (name, mode) in [
        ("BUFFER_MODE_ERROR_ON_OVERFLOW", OverflowMode::Error),
        ("BUFFER_MODE_OVERWRITE_ON_OVERFLOW", OverflowMode::Overwrite),
        ("BUFFER_MODE_DISCARD_ON_OVERFLOW", OverflowMode::Discard),
        ("BUFFER_MODE_WAIT_ON_OVERFLOW", OverflowMode::Wait),
        ("BUFFER_MODE_SYNCHRONIZE", OverflowMode::Synchronize),
    ] {
        assert_eq!(value(name), i64::from(mode.code()), "{name}");
    }
    for (name, v) in [
        (
            "PROPERTY_STRING_PRODUCT_NAME",
            ffi::PROPERTY_STRING_PRODUCT_NAME,
        ),
        (
            "PROPERTY_STRING_SERIAL_NUMBER",
            ffi::PROPERTY_STRING_SERIAL_NUMBER,
        ),
        (
            "PROPERTY_STRING_FIRMWARE_VERSION",
            ffi::PROPERTY_STRING_FIRMWARE_VERSION,
        ),
        (
            "QERR_BOARD_ALREADY_OPEN",
            aero_bridge::rig::link::hil::session::QERR_BOARD_ALREADY_OPEN,
        ),
    ] {
        assert_eq!(value(name), i64::from(v), "{name}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
