//! A panic anywhere in the process ends with both amplifiers off: the SPI port's panic
//! hook stops its thread, whose last transaction switches them off. Its own test binary,
//! because the hook stops every port in the process. Real threads on real time: the
//! hook waits for another thread, which a script cannot stand in for. The one wait has
//! a patient limit (10 s) that only turns a hang into a failure.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use aero_bridge::rig::link::spi::port::{PortConfig, QuanserPort};
use aero_bridge::rig::link::spi::{BusResult, Frame, SpiBus};
use aero_bridge::rig::proto::{Hello, Message, VoltageCommand};
use aero_bridge::rig::quanser::{Miso, Mosi};

const PATIENCE: Duration = Duration::from_secs(10);
const PLANTED: &str = "a bug in the controller";

/// A slow panel: a transaction takes 20 ms, and is logged as it ends. Without the
/// hook's wait, the panic would be over before the last transaction is.
struct Panel(Arc<Mutex<Vec<Mosi>>>);

impl SpiBus for Panel {
    fn transfer(&mut self, mosi: &Frame, miso: &mut Frame, _: Duration) -> BusResult {
        std::thread::sleep(Duration::from_millis(20));
        self.0.lock().unwrap().push(Mosi::decode(mosi));
        *miso = Miso {
            base_id: 772,
            core_id: 775,
            ..Miso::default()
        }
        .encode();
        Ok(())
    }
}

#[test]
fn a_panic_elsewhere_switches_the_amplifiers_off() {
    // The planted panic is not printed: printing it (and a backtrace) takes long
    // enough to hide a hook that does not wait for the port. Others still are.
    let print = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if info.payload().downcast_ref::<&str>() != Some(&PLANTED) {
            print(info);
        }
    }));
    let log = Arc::new(Mutex::new(Vec::new()));
    let cfg = PortConfig {
        rate_hz: 200.0,
        max_missed_deadlines: u32::MAX,
        ..PortConfig::default()
    };
    let port = QuanserPort::start(Box::new(Panel(log.clone())), cfg).unwrap();
    port.send(&Message::Hello(Hello::default())).unwrap();
    let driving = || {
        log.lock()
            .unwrap()
            .last()
            .is_some_and(|m| !m.amplifiers_off())
    };
    let start = Instant::now();
    while !driving() {
        assert!(
            start.elapsed() < PATIENCE,
            "the port did not drive the motors within {PATIENCE:?}"
        );
        port.send(&Message::Command(VoltageCommand::from_volts(
            1, 0, 3.0, 3.0, true,
        )))
        .unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    let r = std::thread::spawn(|| std::panic::panic_any(PLANTED)).join();
    assert!(r.is_err());
    // The hook has waited for the port's last transaction.
    assert!(!driving(), "the motors are still driven after a panic");
    assert!(
        port.send(&Message::Hello(Hello::default())).is_err(),
        "the port stopped"
    );
}
