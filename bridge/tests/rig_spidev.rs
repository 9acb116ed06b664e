//! The `spi:` bus on a real Linux spidev node. This machine has no SPI controller, so
//! both tests are ignored by default; on a board (docs/testing.md, "spidev"):
//!
//! ```sh
//! # MISO jumpered to MOSI on the board's header, no panel connected:
//! AERO_SPIDEV=/dev/spidev0.0 cargo test -p aero-bridge --test rig_spidev loopback -- --ignored
//! # the Aero's interface panel on the header, amplifier powered, beam free to move:
//! AERO_SPIDEV=/dev/spidev0.0 cargo test -p aero-bridge --test rig_spidev panel -- --ignored
//! ```
#![cfg(target_os = "linux")]

use std::path::PathBuf;
use std::time::Duration;

use aero_bridge::rig::link::spi::SpiBus;
use aero_bridge::rig::link::spi::spidev_bus::SpidevBus;
use aero_bridge::rig::quanser::{Leds, Miso, Mosi, QuanserConfig, TRANSACTION_LEN};

fn node() -> PathBuf {
    std::env::var_os("AERO_SPIDEV")
        .unwrap_or_else(|| "/dev/spidev0.0".into())
        .into()
}

fn open_with_gap(gap_us: u16) -> SpidevBus {
    let path = node();
    SpidevBus::open(&path, QuanserConfig::default().spi_hz, gap_us)
        .unwrap_or_else(|e| panic!("open {} (set AERO_SPIDEV): {e}", path.display()))
}

fn open() -> SpidevBus {
    open_with_gap(0)
}

/// The bus itself, mode and full duplex: with MISO wired to MOSI every byte comes back.
#[test]
#[ignore = "needs a spidev node with MISO jumpered to MOSI (AERO_SPIDEV=/dev/spidevB.C)"]
fn loopback_returns_every_byte() {
    let mut out = [0u8; TRANSACTION_LEN];
    for (i, b) in out.iter_mut().enumerate() {
        *b = (i as u8).wrapping_mul(37) ^ 0xA5;
    }
    // Back to back, and one segment a byte with gaps (`link.quanser.byte_gap_us`).
    for gap_us in [0, 10] {
        let mut bus = open_with_gap(gap_us);
        let mut back = [0u8; TRANSACTION_LEN];
        bus.transfer(&out, &mut back, Duration::from_millis(10))
            .expect("transfer");
        assert_eq!(
            back, out,
            "gap {gap_us} µs: MISO is not MOSI: check the jumper and the mode"
        );
    }
}

/// The first Aero's panel answers with its module IDs, no module error, and takes the
/// amplifiers-off transaction (the LEDs go blue).
#[test]
#[ignore = "needs a Quanser Aero panel on a spidev node (AERO_SPIDEV=/dev/spidevB.C)"]
fn panel_answers_with_its_module_ids() {
    let q = QuanserConfig::default();
    let mut bus = open();
    let off = Mosi::off(Leds::BLUE).encode();
    let mut miso = [0u8; TRANSACTION_LEN];
    // The first answer may predate this host; the second is the panel's to this one.
    for _ in 0..2 {
        bus.transfer(&off, &mut miso, Duration::from_millis(10))
            .expect("transfer");
    }
    let m = Miso::decode(&miso);
    m.check_ids(q.base_id, q.core_id)
        .unwrap_or_else(|e| panic!("{e} (an AERO 2, or another layout?)"));
    assert_eq!(m.status, 0, "module status 0x{:02x}", m.status);
    bus.final_transfer(&off, &mut miso, Duration::from_millis(10))
        .expect("the amplifiers-off transaction");
}
