//! A device fault in words: the protocol's codes and the ports' own (the SPI
//! panel's and the HIL board's, `0x8000` and above), each with its detail read
//! as its code says.

use super::{hil, spi};
use crate::rig::proto::{Fault, FaultCode};

/// `overcurrent, 2500 mA`; a code nobody here defines keeps its number.
pub fn describe(f: &Fault) -> String {
    let d = f.detail;
    match f.code {
        FaultCode::WATCHDOG => format!("command watchdog tripped ({d} ms without a valid command)"),
        FaultCode::VERSION_MISMATCH => {
            format!("the host's hello named protocol v{d}, which the device does not speak")
        }
        FaultCode::OVERCURRENT => format!("motor overcurrent ({d} mA)"),
        FaultCode::ENCODER => format!(
            "the {} encoder stopped answering or jumped",
            if d == 0 { "pitch" } else { "yaw" }
        ),
        FaultCode::SUPPLY => format!("supply voltage out of range ({d} mV)"),
        FaultCode::INTERNAL => format!("device-internal error (detail {d})"),
        spi::session::FAULT_MODULE_ID => format!(
            "the {} Node's module ID is 0x{:04x}, not the configured one",
            if d >> 16 == 0 { "Base" } else { "Core" },
            d & 0xffff
        ),
        spi::session::FAULT_MODULE_STATUS => format!("the Core Node reports module status {d}"),
        spi::session::FAULT_DEADLINES => format!("{d} SPI deadlines missed in a row"),
        hil::session::FAULT_DEADLINES => format!("{d} board samples late or lost in a row"),
        FaultCode(c) => format!("fault code 0x{c:04x} (detail {d}; docs/protocol.md)"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_code_defined_here_has_words() {
        let f = |code, detail| describe(&Fault { code, detail });
        assert_eq!(
            f(spi::session::FAULT_DEADLINES, 5),
            "5 SPI deadlines missed in a row"
        );
        assert_eq!(
            f(FaultCode::OVERCURRENT, 2500),
            "motor overcurrent (2500 mA)"
        );
        assert_eq!(
            f(spi::session::FAULT_MODULE_ID, (1 << 16) | 0x1234),
            "the Core Node's module ID is 0x1234, not the configured one"
        );
        assert!(f(FaultCode(0x9abc), 7).starts_with("fault code 0x9abc (detail 7"));
        for code in [
            0x0001, 0x0002, 0x0003, 0x0004, 0x0005, 0x0006, 0x8001, 0x8002, 0x8003, 0x8103,
        ] {
            assert!(!f(FaultCode(code), 1).contains("fault code"), "{code:#x}");
        }
    }
}
