//! The Quanser panel session on a scripted bus and clock (`spi::script`): every
//! transaction the host clocks is scripted (the MOSI it must send, the MISO answered,
//! how long it takes) and checked at the end; time moves only when the host sleeps to
//! a deadline or a transaction takes it. No thread, no real time: what the port's
//! thread does each tick, tick by tick.

use std::time::Duration;

use aero_bridge::rig::link::spi::config::PortConfig;
use aero_bridge::rig::link::spi::counters::SpiReport;
use aero_bridge::rig::link::spi::driver::PanelDriver;
use aero_bridge::rig::link::spi::script::{Exchange, Script, ScriptedClock};
use aero_bridge::rig::link::spi::session::{
    Event, FAULT_DEADLINES, FAULT_MODULE_ID, FAULT_MODULE_STATUS, HeldCommand,
};
use aero_bridge::rig::link::spi::{BusError, TRANSACTION_LEN};
use aero_bridge::rig::proto::{Fault, FaultCode, SensorSample, Status};
use aero_bridge::rig::quanser::{
    CurrentEncoding, Leds, Miso, Mosi, QuanserConfig, i24, motor_volts,
};

const OFF: Mosi = Mosi::off(Leds::BLUE);
const RED: Mosi = Mosi::off(Leds::RED);

/// A panel at rest: its currents read 0 A (offset binary, 8190).
fn panel() -> Miso {
    Miso {
        base_id: 772,
        core_id: 775,
        currents: [8190; 2],
        ..Miso::default()
    }
}

/// The port at 1 kHz (the times below are worked out at 1 ms a tick).
fn at_1khz() -> PortConfig {
    PortConfig {
        rate_hz: 1000.0,
        ..PortConfig::default()
    }
}

/// The offset-binary reading of `amps` (Quanser's formula, inverted).
fn raw(amps: f64) -> u16 {
    CurrentEncoding::Offset.raw(amps)
}

/// A driver on a script whose first transaction (amplifiers off) is done.
struct Rig {
    script: Script,
    driver: PanelDriver<ScriptedClock>,
    held: HeldCommand,
}

impl Rig {
    fn new(cfg: PortConfig) -> Rig {
        let script = Script::new();
        script.expect(Exchange::answer(OFF, panel()));
        let mut driver = PanelDriver::new(script.bus(), cfg, script.clock());
        assert_eq!(driver.start().unwrap(), Some(panel()));
        Rig {
            script,
            driver,
            held: HeldCommand::default(),
        }
    }

    /// One tick, scripted as `e`: the events it gave.
    fn tick(&mut self, e: Exchange) -> Vec<Event> {
        self.script.expect(e);
        let held = self.held;
        self.driver.tick(|| held).unwrap();
        std::iter::from_fn(|| self.driver.poll_event()).collect()
    }

    fn hello(&mut self) {
        self.driver.session().hello();
    }

    /// The daemon's next command: `Some([pitch, yaw])` mV enabled, `None` disabled.
    fn command(&mut self, mv: Option<[i16; 2]>) {
        let [pitch_mv, yaw_mv] = mv.unwrap_or_default();
        self.held = HeldCommand {
            count: self.held.count + 1,
            pitch_mv,
            yaw_mv,
            enable: mv.is_some(),
        };
    }

    fn report(&self) -> SpiReport {
        SpiReport {
            counters: self.driver.counters().snapshot(),
            realtime: None,
        }
    }

    /// Dropped: its last transaction must be amplifiers off; the script is then done.
    fn finish(self) -> Script {
        let Rig { script, driver, .. } = self;
        script.expect(Exchange::answer(OFF, panel()));
        drop(driver);
        script.done();
        script
    }
}

fn sample(events: &[Event]) -> (SensorSample, [f64; 2]) {
    match events.iter().find_map(|e| match e {
        Event::Sample(s, c) => Some((*s, *c)),
        _ => None,
    }) {
        Some(s) => s,
        None => panic!("no sample in {events:?}"),
    }
}

fn faults(events: &[Event]) -> Vec<(Fault, Option<String>)> {
    events
        .iter()
        .filter_map(|e| match e {
            Event::Fault(f, why) => Some((*f, why.clone())),
            _ => None,
        })
        .collect()
}

#[test]
fn handshake_unwraps_latches_a_fault_drives_and_ends_off() {
    let q = QuanserConfig {
        pitch_motor: 1,
        yaw_sign: -1,
        ..QuanserConfig::default()
    };
    let mut rig = Rig::new(PortConfig {
        quanser: q,
        ..at_1khz()
    });
    // Nothing before a hello.
    assert!(rig.tick(Exchange::answer(OFF, panel())).is_empty());
    rig.hello();
    let events = rig.tick(Exchange::answer(Mosi::reset(), panel()));
    let [Event::Info(info)] = &events[..] else {
        panic!("{events:?}")
    };
    assert_eq!(
        (
            info.pitch_counts_per_rev,
            info.yaw_counts_per_rev,
            info.sample_rate_hz,
            info.device_id
        ),
        (2048, 4096, 1000, (772 << 16) | 775)
    );
    // From 0 after the reset to 2^23 - 1 on yaw in one period: an encoder fault. The
    // sample still comes (its counts flipped by yaw_sign), marked faulted.
    let events = rig.tick(Exchange::answer(
        OFF,
        Miso {
            pitch: 5,
            yaw: i24::MAX,
            ..panel()
        },
    ));
    let f = faults(&events);
    assert_eq!(f.len(), 1, "{events:?}");
    assert_eq!(
        f[0].0,
        Fault {
            code: FaultCode::ENCODER,
            detail: 1
        }
    );
    assert!(f[0].1.as_ref().unwrap().contains("yaw encoder stepped"));
    let (s, _) = sample(&events);
    assert_eq!((s.seq, s.pitch_counts, s.yaw_counts), (1, 5, -i24::MAX));
    assert!(s.status.contains(Status::FAULT));
    // MAX → MIN + 2 is three counts on, across the wrap; the LEDs say the fault.
    let (s, _) = sample(&rig.tick(Exchange::answer(
        RED,
        Miso {
            pitch: 5,
            yaw: i24::MIN + 2,
            ..panel()
        },
    )));
    assert_eq!((s.seq, s.yaw_counts), (2, -(i24::MAX + 3)));
    // An enabled command does not clear the fault: only a disabled one newer than it.
    rig.command(Some([2400, 1200]));
    let s = sample(&rig.tick(Exchange::any(panel()))).0;
    assert!(s.status.contains(Status::FAULT));
    assert_eq!(rig.script.sent().last(), Some(&RED));
    rig.command(None);
    let s = sample(&rig.tick(Exchange::answer(RED, panel()))).0;
    assert!(!s.status.contains(Status::FAULT));
    // Then the command goes out, each axis on its motor with its sign, LEDs green.
    rig.command(Some([2400, 1200]));
    let drive = Mosi::normal(Leds::GREEN, q.motor_words([2.4, 1.2]));
    assert_eq!(motor_volts(drive.motors[1], q.volts_per_count), Some(2.4));
    assert_eq!(motor_volts(drive.motors[0], q.volts_per_count), Some(-1.2));
    let s = sample(&rig.tick(Exchange::answer(drive, panel()))).0;
    assert!(s.status.contains(Status::MOTORS_ENABLED));
    assert_eq!(s.timestamp_us, s.seq * 1000);
    let script = rig.finish();
    let sent = script.sent();
    assert_eq!(sent.iter().filter(|m| **m == Mosi::reset()).count(), 1);
}

#[test]
fn currents_ride_by_axis_in_amperes_and_the_report_keeps_their_largest() {
    let mut rig = Rig::new(PortConfig {
        quanser: QuanserConfig {
            pitch_motor: 1,
            ..QuanserConfig::default()
        },
        ..at_1khz()
    });
    rig.hello();
    rig.tick(Exchange::answer(Mosi::reset(), panel()));
    // Offset binary: 8190 is 0 A, below it a negative current. Motor 1 drives pitch:
    // its current is the pitch current.
    let (_, currents) = sample(&rig.tick(Exchange::answer(
        OFF,
        Miso {
            currents: [raw(0.05), 3226],
            ..panel()
        },
    )));
    assert!(
        (currents[0] + 0.5).abs() < 1e-4 && (currents[1] - 0.05).abs() < 1e-4,
        "{currents:?}"
    );
    let (_, at_rest) = sample(&rig.tick(Exchange::answer(OFF, panel())));
    assert_eq!(at_rest, [0.0, 0.0], "8190 is 0 A");
    let report = rig.report();
    let c = report.counters;
    // |I|, in µA (to the sense's 0.1 mA): the negative pitch current is the largest.
    let ua = |a: f64| (a * 1e6) as u64;
    assert!(
        c.max_pitch_current_ua.abs_diff(ua(0.5)) < 100
            && c.max_yaw_current_ua.abs_diff(ua(0.05)) < 100,
        "{c:?}"
    );
    assert_eq!((c.transactions, c.good, c.faults), (4, 3, 0));
    let text = report.to_string();
    assert!(
        text.starts_with("4 transactions (3 good, 0 unanswered), 0 missed deadlines, ")
            && text.ends_with("largest current pitch 0.500 A yaw 0.050 A"),
        "{text}"
    );
    let twice = report.clone() + report.clone();
    assert_eq!(twice.counters.transactions, 8);
    assert_eq!(twice.counters.max_pitch_current_ua, c.max_pitch_current_ua);
    let link = rig.driver.link_stats().snapshot();
    assert_eq!((link.frames_out, link.frames_in), (4, 4));
    assert_eq!(link.bytes_in, 4 * TRANSACTION_LEN as u64);
    rig.finish();
}

#[test]
fn a_magnitude_sense_reads_from_zero() {
    let mut rig = Rig::new(PortConfig {
        quanser: QuanserConfig {
            current_encoding: CurrentEncoding::Magnitude,
            ..QuanserConfig::default()
        },
        max_current_a: Some(0.8),
        ..at_1khz()
    });
    rig.hello();
    let rest = Miso {
        currents: [0, 0],
        ..panel()
    };
    rig.tick(Exchange::answer(Mosi::reset(), rest));
    let events = rig.tick(Exchange::answer(OFF, rest));
    assert!(faults(&events).is_empty(), "0 is 0 A: {events:?}");
    assert_eq!(sample(&events).1, [0.0, 0.0]);
    rig.finish();
}

#[test]
fn a_wrong_panel_gets_no_device_info_and_nothing_after_the_fault() {
    let wrong = Miso {
        core_id: 1234,
        ..panel()
    };
    let mut rig = Rig::new(at_1khz());
    rig.hello();
    let events = rig.tick(Exchange::answer(Mosi::reset(), wrong));
    let why = "expected module IDs 772 (Base Node) and 775 (Core Node), read 772 and 1234";
    match &events[..] {
        [Event::Fault(f, Some(log)), Event::HandshakeRefused(refused)] => {
            assert_eq!(
                *f,
                Fault {
                    code: FAULT_MODULE_ID,
                    detail: (1 << 16) | 1234
                }
            );
            assert!(log.starts_with(why) && refused.starts_with(why), "{log}");
        }
        _ => panic!("{events:?}"),
    }
    // The daemon tries to drive: twenty transactions, all amplifiers off, not one
    // event (the fault is said once; there is no session to sample).
    rig.command(Some([5000, 5000]));
    for _ in 0..20 {
        let events = rig.tick(Exchange::answer(RED, wrong));
        assert!(events.is_empty(), "{events:?}");
    }
    assert_eq!(rig.report().counters.wrong_ids, 21);
    // Asked again, it is refused again (the reset again: none took).
    rig.hello();
    let events = rig.tick(Exchange::answer(Mosi::reset(), wrong));
    assert!(
        matches!(&events[..], [Event::HandshakeRefused(_)]),
        "{events:?}"
    );
    let script = rig.finish();
    assert!(script.sent().iter().all(Mosi::amplifiers_off));
    assert_eq!(script.clocked(), 24);
}

#[test]
fn a_floating_bus_is_a_fault_not_a_sample() {
    let mut rig = Rig::new(at_1khz());
    rig.hello();
    rig.tick(Exchange::answer(Mosi::reset(), panel()));
    let events = rig.tick(Exchange::bytes(OFF, [0xFF; TRANSACTION_LEN]));
    let f = faults(&events);
    assert_eq!(events.len(), 1, "no sample: {events:?}");
    assert_eq!(f[0].0.code, FAULT_MODULE_ID);
    assert!(
        f[0].1.as_ref().unwrap().contains("nothing drives MISO"),
        "{f:?}"
    );
    // The panel back: samples again, still marked faulted until a disabled command.
    let s = sample(&rig.tick(Exchange::answer(RED, panel()))).0;
    assert!(s.status.contains(Status::FAULT));
    assert_eq!(rig.report().counters.floating, 1);
    rig.finish();
}

#[test]
fn module_status_bits_are_named_in_the_fault() {
    let mut rig = Rig::new(at_1khz());
    rig.hello();
    rig.tick(Exchange::answer(Mosi::reset(), panel()));
    let events = rig.tick(Exchange::answer(
        OFF,
        Miso {
            status: 0x09,
            ..panel()
        },
    ));
    let f = faults(&events);
    assert_eq!((f[0].0.code, f[0].0.detail), (FAULT_MODULE_STATUS, 9));
    assert_eq!(
        f[0].1.as_deref(),
        Some("Core Node module status 0x09 (amplifier fault, motor 0; stall error, motor 0)")
    );
    assert_eq!(rig.report().counters.status_errors, 1);
    rig.finish();
}

/// The pitch motor's current `amps` past a 0.8 A limit: the fault, its log line.
fn overcurrent(amps: f64) -> (Fault, String) {
    let mut rig = Rig::new(PortConfig {
        max_current_a: Some(0.8),
        ..at_1khz()
    });
    rig.hello();
    rig.tick(Exchange::answer(Mosi::reset(), panel()));
    // At rest (8190, 0 A) and just inside the limit either way: no fault.
    for ok in [0.0, 0.79, -0.79] {
        let events = rig.tick(Exchange::answer(
            OFF,
            Miso {
                currents: [raw(ok), raw(0.0)],
                ..panel()
            },
        ));
        assert!(faults(&events).is_empty(), "{ok} A: {events:?}");
    }
    let events = rig.tick(Exchange::answer(
        OFF,
        Miso {
            currents: [raw(amps), raw(0.0)],
            ..panel()
        },
    ));
    let f = faults(&events);
    assert_eq!(f.len(), 1, "{events:?}");
    let c = rig.report().counters;
    assert_eq!((c.overcurrent, c.faults), (1, 1));
    rig.finish();
    (f[0].0, f[0].1.clone().unwrap())
}

#[test]
fn a_current_beyond_the_limit_either_way_fails_safe_naming_the_motor_and_the_amperes() {
    let (f, why) = overcurrent(0.81);
    assert_eq!((f.code, f.detail), (FaultCode::OVERCURRENT, 810));
    assert_eq!(
        why,
        "motor 0 (pitch) current +0.810 A, beyond link.max_current_a = 0.8 A"
    );
    let (f, why) = overcurrent(-0.81);
    assert_eq!((f.code, f.detail), (FaultCode::OVERCURRENT, 810));
    assert!(why.starts_with("motor 0 (pitch) current -0.810 A"), "{why}");
    // Beyond what the sense reads below zero: it reads its bottom, -0.825 A, still
    // beyond the limit.
    let (_, why) = overcurrent(-3.0);
    assert!(why.starts_with("motor 0 (pitch) current -0.825 A"), "{why}");
}

#[test]
fn an_unanswered_hello_is_asked_again() {
    let mut rig = Rig::new(at_1khz());
    rig.hello();
    assert!(rig.tick(Exchange::silent(Mosi::reset())).is_empty());
    let events = rig.tick(Exchange::answer(Mosi::reset(), panel()));
    assert!(matches!(&events[..], [Event::Info(_)]), "{events:?}");
    let c = rig.report().counters;
    assert_eq!((c.no_answer, c.missed_deadlines), (1, 4));
    rig.finish();
}

#[test]
fn the_first_and_last_transactions_are_off_even_when_unanswered_or_closed() {
    let script = Script::new();
    script.expect(Exchange::silent(OFF));
    let mut driver = PanelDriver::new(script.bus(), at_1khz(), script.clock());
    assert_eq!(driver.start().unwrap(), None);
    driver.session().hello();
    script.expect(Exchange::closed(Mosi::reset()));
    assert!(matches!(
        driver.tick(HeldCommand::default),
        Err(BusError::Closed)
    ));
    script.expect(Exchange::silent(OFF));
    drop(driver);
    script.done();
}

/// `n` transactions that each end `late` after they began.
fn slow(rig: &mut Rig, n: usize, late: Duration) -> Vec<Vec<Event>> {
    (0..n)
        .map(|_| rig.tick(Exchange::any(panel()).taking(late)))
        .collect()
}

#[test]
fn missed_deadlines_in_a_row_fail_safe_and_repeats_are_logged_once() {
    let mut rig = Rig::new(at_1khz());
    // 1.5 ms at 1 kHz: each misses one deadline and skips a tick.
    let late = Duration::from_micros(1500);
    // Not streaming yet: no fault however many.
    rig.command(Some([1000, 0]));
    assert!(slow(&mut rig, 8, late).iter().all(Vec::is_empty));
    rig.hello();
    rig.tick(Exchange::answer(Mosi::reset(), panel()));
    // Four late, one on time: the row starts again. Samples skip the missed ticks.
    let seqs: Vec<u32> = slow(&mut rig, 4, late)
        .iter()
        .map(|e| sample(e).0.seq)
        .collect();
    assert_eq!(seqs, [1, 3, 5, 7]);
    assert!(rig.tick(Exchange::any(panel())).len() == 1);
    let events = slow(&mut rig, 5, late);
    assert!(events[..4].iter().all(|e| faults(e).is_empty()));
    let f = faults(&events[4]);
    assert_eq!(
        f[0].0,
        Fault {
            code: FAULT_DEADLINES,
            detail: 5
        }
    );
    let log = f[0].1.clone().unwrap();
    assert!(
        log.starts_with("5 deadlines missed in a row at 1000 Hz, late or unanswered"),
        "{log}"
    );
    // The sample before the fault was driven; the next transaction is not.
    assert!(sample(&events[4]).0.status.contains(Status::MOTORS_ENABLED));
    rig.tick(Exchange::answer(RED, panel()));
    // Two more episodes with the amplifiers still off: reported to the daemon each
    // time, logged once more (saying so), then not.
    let mut logs = Vec::new();
    for _ in 0..2 {
        let events = slow(&mut rig, 5, late);
        logs.push(faults(&events[4])[0].1.clone());
        rig.tick(Exchange::answer(RED, panel()));
    }
    assert!(
        logs[0]
            .as_ref()
            .is_some_and(|l| l.contains("further repeats are counted")),
        "{logs:?}"
    );
    assert_eq!(logs[1], None);
    // Enabled again (after a disabled command), a new episode is logged in full.
    rig.command(None);
    rig.tick(Exchange::answer(RED, panel()));
    rig.command(Some([1000, 0]));
    let events = slow(&mut rig, 5, late);
    assert_eq!(faults(&events[4])[0].1.as_deref(), Some(log.as_str()));
    let c = rig.report().counters;
    assert_eq!(c.faults, 4);
    assert_eq!(c.missed_deadlines, 8 + 4 + 5 * 4);
    rig.finish();
}

#[test]
fn a_stopped_host_is_not_an_encoder_jump() {
    // 200 Hz, a yaw turning at 10 rad/s (a fifth of the 50 rad/s bound); one
    // transaction takes 200 ms (the host stopped in it), which turns it five times
    // further than one period allows.
    let cfg = PortConfig {
        rate_hz: 200.0,
        max_missed_deadlines: 1000,
        ..at_1khz()
    };
    let q = cfg.quanser;
    let period_s = 1.0 / cfg.rate_hz;
    let counts_per_s = 10.0 * f64::from(q.yaw_cpr) / std::f64::consts::TAU;
    let stall = Duration::from_millis(200);
    let one_period = q.max_step_counts(period_s)[1];
    assert!(counts_per_s * stall.as_secs_f64() > 2.0 * f64::from(one_period));
    let mut rig = Rig::new(cfg);
    rig.hello();
    // The encoders latch as a transaction begins; the reset zeroes them.
    rig.driver.wait();
    let zero = rig.script.now_ns();
    rig.script.expect(Exchange::answer(Mosi::reset(), panel()));
    rig.driver.exchange(HeldCommand::default).unwrap();
    let mut last = None;
    let mut biggest = 0;
    for n in 0..60 {
        rig.driver.wait();
        let yaw = ((rig.script.now_ns() - zero) as f64 * 1e-9 * counts_per_s) as i32;
        let e = Exchange::answer(OFF, Miso { yaw, ..panel() });
        rig.script.expect(if n == 40 { e.taking(stall) } else { e });
        rig.driver.exchange(HeldCommand::default).unwrap();
        let events: Vec<_> = std::iter::from_fn(|| rig.driver.poll_event()).collect();
        assert!(faults(&events).is_empty(), "tick {n}: {events:?}");
        let s = sample(&events).0;
        if let Some(l) = last {
            biggest = biggest.max(s.yaw_counts - l);
        }
        last = Some(s.yaw_counts);
    }
    assert!(biggest > one_period, "the stop made a step of {biggest}");
    let c = rig.report().counters;
    assert_eq!(c.encoder_jumps, 0);
    assert!(c.missed_deadlines >= 40, "{c:?}");
    rig.finish();
}
