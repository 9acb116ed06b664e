//! Any sequence of ground-station messages into the vehicle's inbound handler —
//! parameter requests and sets, commands (arm, save, message intervals, requests),
//! COMMAND_INT, and raw bytes — with the daemon answering, refusing, dropping or
//! ignoring each request as the input says: no panic, the vehicle stops cleanly,
//! and every PARAM_SET it passes to the daemon names a parameter of its table with
//! a finite value inside that parameter's range.
#![no_main]

use aero_bridge::mav::mavlink::dialects::common::*;
use aero_bridge::mav::mavlink::types::CharArray;
use aero_bridge::mav::mavlink::{self, MavHeader};
use aero_bridge::mav::{
    self, MavVehicle, ParamDef, Request, Severity, StatusText, Telemetry, VehicleConfig,
};
use libfuzzer_sys::fuzz_target;

/// The input, read a little at a time; zeros once it runs out.
struct Bytes<'a>(&'a [u8]);

impl Bytes<'_> {
    fn u8(&mut self) -> u8 {
        let Some((&b, rest)) = self.0.split_first() else {
            return 0;
        };
        self.0 = rest;
        b
    }
    fn f32(&mut self) -> f32 {
        // Mostly small integers and edge values, which is where the handler branches.
        match self.u8() % 4 {
            0 => f32::from(self.u8()) - 8.0,
            1 => [f32::NAN, f32::INFINITY, -f32::INFINITY, 1e30, -1.0, 0.5]
                [usize::from(self.u8() % 6)],
            _ => f32::from_le_bytes([self.u8(), self.u8(), self.u8(), self.u8()]),
        }
    }
    fn name(&mut self) -> String {
        match self.u8() % 4 {
            0 => "GAIN_A".into(),
            1 => "GAIN_B".into(),
            2 => "FLAG".into(),
            _ => (0..self.u8() % 20)
                .map(|_| char::from(self.u8() % 96 + 32))
                .collect(),
        }
    }
    fn target(&mut self) -> u8 {
        [1, 0, 7][usize::from(self.u8() % 3)]
    }
}

// Deprecated ones too: ground stations still send them, and the vehicle answers them.
#[allow(deprecated)]
const COMMANDS: [MavCmd; 7] = [
    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
    MavCmd::MAV_CMD_PREFLIGHT_STORAGE,
    MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
    MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL,
    MavCmd::MAV_CMD_REQUEST_MESSAGE,
    MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    MavCmd::MAV_CMD_NAV_TAKEOFF,
];

fn message(b: &mut Bytes) -> MavMessage {
    match b.u8() % 6 {
        0 => MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: b.target(),
            target_component: b.target(),
        }),
        1 => MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: i16::from(b.u8() as i8),
            target_system: b.target(),
            target_component: b.target(),
            param_id: CharArray::from(b.name().as_str()),
        }),
        2 | 3 => MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: b.f32(),
            target_system: b.target(),
            target_component: b.target(),
            param_id: CharArray::from(b.name().as_str()),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }),
        4 => MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: b.f32(),
            param2: b.f32(),
            param3: b.f32(),
            param4: b.f32(),
            param5: b.f32(),
            param6: b.f32(),
            param7: b.f32(),
            command: COMMANDS[usize::from(b.u8()) % COMMANDS.len()],
            target_system: b.target(),
            target_component: b.target(),
            confirmation: b.u8(),
        }),
        _ => MavMessage::COMMAND_INT(COMMAND_INT_DATA {
            command: COMMANDS[usize::from(b.u8()) % COMMANDS.len()],
            target_system: b.target(),
            target_component: b.target(),
            ..COMMAND_INT_DATA::default()
        }),
    }
}

fn defs() -> Vec<ParamDef> {
    vec![
        ParamDef::new("GAIN_A", 1.0, 0.0, 10.0, "a gain"),
        ParamDef::new("GAIN_B", -2.0, -5.0, 5.0, "another"),
        ParamDef::new("FLAG", 0.0, 0.0, 1.0, "a switch"),
    ]
}

async fn one(data: &[u8]) {
    let mut b = Bytes(data);
    let signed = b.u8() % 4 == 0;
    let cfg = VehicleConfig {
        endpoints: vec!["udpin:127.0.0.1:0".into()],
        signing_key: signed.then_some([7u8; 32]),
        // No periodic streams but the heartbeat (it may not be off): the handler is
        // what is under test, and streams cost time.
        rates: mav::StreamRates {
            heartbeat_hz: 1.0,
            attitude_hz: 0.0,
            named_values_hz: 0.0,
            sys_status_hz: 0.0,
            system_time_hz: 0.0,
            current_mode_hz: 0.0,
        },
        request_timeout: std::time::Duration::from_millis(5),
        ..VehicleConfig::default()
    };
    let defs = defs();
    let vehicle = MavVehicle::bind(cfg, defs.clone()).await.expect("binds");
    let inject = vehicle.injector().expect("endpoints are open");
    let (mut daemon, links) = mav::channels(Telemetry::default());
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(vehicle.run(links, async {
        let _ = stopped.await;
    }));
    let mut ignored = Vec::new();
    let mut seq = 0u8;
    while !b.0.is_empty() {
        let mut datagram = Vec::new();
        if b.u8() % 8 == 0 {
            // Raw bytes: a frame's worth of whatever follows.
            let n = usize::from(b.u8() % 64).min(b.0.len());
            datagram.extend_from_slice(&b.0[..n]);
            b.0 = &b.0[n..];
        } else {
            let header = MavHeader {
                system_id: 255,
                component_id: 190,
                sequence: seq,
            };
            seq = seq.wrapping_add(1);
            mavlink::write_v2_msg(&mut datagram, header, &message(&mut b)).expect("encodes");
        }
        inject.datagram(&datagram);
        if b.u8() % 16 == 0 {
            let _ = daemon.status.try_send(StatusText::new(
                Severity::Info,
                "x".repeat(usize::from(b.u8())),
            ));
        }
        for _ in 0..4 {
            tokio::task::yield_now().await;
        }
        while let Ok(req) = daemon.requests.try_recv() {
            let answer = b.u8() % 4;
            match req {
                Request::SetParam { name, value, reply } => {
                    let def = defs.iter().find(|d| d.name == name);
                    let def =
                        def.unwrap_or_else(|| panic!("PARAM_SET of unknown {name:?} passed on"));
                    assert!(
                        value.is_finite() && value >= def.min && value <= def.max,
                        "{name} = {value} passed on outside [{}, {}]",
                        def.min,
                        def.max
                    );
                    match answer {
                        0 => drop(reply.send(Ok(value))),
                        1 => drop(reply.send(Ok(def.min))),
                        2 => drop(reply.send(Err("refused".into()))),
                        _ => ignored.push(Request::SetParam { name, value, reply }),
                    }
                }
                Request::Arm { reply }
                | Request::Disarm { reply }
                | Request::SaveParams { reply } => match answer {
                    0 => drop(reply.send(Ok(()))),
                    1 => drop(reply.send(Err("refused".into()))),
                    2 => drop(reply),
                    _ => ignored.push(Request::Arm { reply }),
                },
            }
        }
    }
    // Unanswered requests time out inside the vehicle (time is paused: instantly).
    tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    drop(ignored);
    let _ = stop.send(());
    task.await.expect("vehicle task").expect("vehicle ran");
}

thread_local! {
    static RT: tokio::runtime::Runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .start_paused(true)
        .build()
        .expect("runtime");
}

fuzz_target!(|data: &[u8]| {
    RT.with(|rt| rt.block_on(one(data)));
});
