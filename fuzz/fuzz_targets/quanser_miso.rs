//! Any bytes as a Quanser Aero MISO transaction: parsing must not panic, a whole
//! transaction decodes to fields that re-encode to the same bytes, and the module-ID
//! check accepts exactly the configured IDs.
#![no_main]

use aero_bridge::rig::quanser::{Miso, MisoError, TRANSACTION_LEN};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    match Miso::parse(data, 772, 775) {
        Ok(m) => {
            assert_eq!((m.base_id, m.core_id), (772, 775));
            assert_eq!(m.encode().as_slice(), data);
        }
        Err(MisoError::Length { got }) => assert_ne!(got, TRANSACTION_LEN),
        Err(MisoError::Floating { read, .. }) => assert!(read == 0 || read == 0xFFFF),
        Err(MisoError::WrongId { read, expected, .. }) => assert_ne!(read, expected),
    }
    if let Ok(bytes) = <&[u8; TRANSACTION_LEN]>::try_from(data) {
        assert_eq!(&Miso::decode(bytes).encode(), bytes);
    }
});
