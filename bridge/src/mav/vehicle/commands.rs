//! Commands (COMMAND_LONG and COMMAND_INT alike): every one gets exactly one
//! COMMAND_ACK, and one we do not do gets `MAV_RESULT_UNSUPPORTED` and nothing
//! else (ground stations probe many on connect; a text for each would be noise).

use mavlink::Message;
use mavlink::dialects::common::*;
use tokio::time::Instant;

use super::{MakeRequest, Pending, Vehicle};
use crate::mav::Request;
use crate::mav::requests::Requester;
use crate::mav::streams::{self, IntervalChange, Stream};

/// What arm refusals start with: QGroundControl groups and rate-limits these.
pub(super) const PREARM: &str = "PreArm";

/// A message id carried in a command's float parameter: a whole number in the
/// 24-bit id space that the common dialect defines. `Err` says why not (the
/// command is then DENIED: supported, with an invalid parameter).
pub(super) fn message_id(p: f32) -> Result<u32, String> {
    if !p.is_finite() || p < 0.0 || p.fract() != 0.0 || p >= 16_777_216.0 {
        return Err(format!("message id {p} is not a message id"));
    }
    let id = p as u32;
    if MavMessage::default_message_from_id(id).is_none() {
        return Err(format!("message id {id} is not in the common dialect"));
    }
    Ok(id)
}

/// A command as both COMMAND_LONG and COMMAND_INT carry it. COMMAND_INT's x/y are
/// integers (scaled positions); none of the commands we do use them.
pub(super) struct Command {
    pub(super) command: MavCmd,
    pub(super) params: [f32; 7],
}

impl From<&COMMAND_LONG_DATA> for Command {
    fn from(d: &COMMAND_LONG_DATA) -> Self {
        Self {
            command: d.command,
            params: [
                d.param1, d.param2, d.param3, d.param4, d.param5, d.param6, d.param7,
            ],
        }
    }
}

impl From<&COMMAND_INT_DATA> for Command {
    fn from(d: &COMMAND_INT_DATA) -> Self {
        Self {
            command: d.command,
            params: [
                d.param1, d.param2, d.param3, d.param4, d.x as f32, d.y as f32, d.z,
            ],
        }
    }
}

impl Vehicle {
    pub(super) fn on_command(&mut self, from: Requester, d: &Command) {
        use MavCmd::*;
        use MavResult::*;
        let cmd = d.command;
        let [param1, param2, ..] = d.params;
        match cmd {
            MAV_CMD_COMPONENT_ARM_DISARM => {
                let (make, what): (MakeRequest<()>, _) = if param1 == 1.0 {
                    (Box::new(|reply| Request::Arm { reply }), PREARM)
                } else if param1 == 0.0 {
                    (Box::new(|reply| Request::Disarm { reply }), "Disarm")
                } else {
                    self.reject(
                        "ARM_DISARM",
                        &format!("ARM_DISARM param1={param1} invalid: 1 arms, 0 disarms"),
                    );
                    return self.ack(from, cmd, MAV_RESULT_DENIED);
                };
                self.forward_command(from, cmd, what, make);
            }
            MAV_CMD_PREFLIGHT_STORAGE => {
                if param1 == 1.0 {
                    let make: MakeRequest<()> = Box::new(|reply| Request::SaveParams { reply });
                    self.forward_command(from, cmd, "Saving parameters", make);
                } else {
                    // Reading back or resetting to defaults: not done, and the ack says so.
                    self.ack(from, cmd, MAV_RESULT_UNSUPPORTED);
                }
            }
            MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = match message_id(param1) {
                    Ok(id) => id,
                    Err(why) => return self.deny(from, cmd, "SET_MESSAGE_INTERVAL", &why),
                };
                match self.sched_of(from).set_interval(id, param2, Instant::now()) {
                    IntervalChange::Done => self.ack(from, cmd, MAV_RESULT_ACCEPTED),
                    IntervalChange::Unknown => self.ack(from, cmd, MAV_RESULT_UNSUPPORTED),
                    IntervalChange::Refused(why) => {
                        self.reject(
                            "SET_MESSAGE_INTERVAL",
                            &format!("SET_MESSAGE_INTERVAL {id} refused: {why}"),
                        );
                        self.ack(from, cmd, MAV_RESULT_DENIED);
                    }
                }
            }
            // Deprecated, but still sent by older ground stations.
            #[allow(deprecated)]
            MAV_CMD_GET_MESSAGE_INTERVAL => match message_id(param1) {
                Ok(id) => {
                    self.ack(from, cmd, MAV_RESULT_ACCEPTED);
                    self.send_message_interval(from, id);
                }
                Err(why) => self.deny(from, cmd, "GET_MESSAGE_INTERVAL", &why),
            },
            MAV_CMD_REQUEST_MESSAGE => self.on_request_message(from, cmd, param1, param2),
            #[allow(deprecated)]
            MAV_CMD_REQUEST_PROTOCOL_VERSION => {
                self.ack(from, cmd, MAV_RESULT_ACCEPTED);
                self.send(&streams::protocol_version());
            }
            #[allow(deprecated)]
            MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                self.ack(from, cmd, MAV_RESULT_ACCEPTED);
                self.send(&streams::autopilot_version(self.uid));
            }
            _ => {
                crate::mav::counters::inc(&self.counters.commands_unsupported);
                self.ack(from, cmd, MAV_RESULT_UNSUPPORTED);
            }
        }
    }

    /// DENIED, with the reason said once per quiet period.
    fn deny(&mut self, from: Requester, cmd: MavCmd, what: &str, why: &str) {
        self.reject(what, &format!("{what} refused: {why}"));
        self.ack(from, cmd, MavResult::MAV_RESULT_DENIED);
    }

    fn forward_command(
        &mut self,
        from: Requester,
        command: MavCmd,
        what: &'static str,
        make: MakeRequest<()>,
    ) {
        let pending = Pending::Command {
            to: from,
            command,
            what,
        };
        if let Err(why) = self.forward(make, pending, |()| None) {
            self.reject(what, &format!("{what}: {why}"));
            self.ack(from, command, MavResult::MAV_RESULT_DENIED);
        }
    }

    fn send_message_interval(&mut self, from: Requester, id: u32) {
        let interval_us = self.sched_of(from).interval_us(id);
        self.send(&MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
            interval_us,
            message_id: id.min(u32::from(u16::MAX)) as u16,
        }));
    }

    /// `MAV_CMD_REQUEST_MESSAGE`: param1 the message id, param2 its first argument.
    fn on_request_message(&mut self, from: Requester, cmd: MavCmd, param1: f32, param2: f32) {
        use MavResult::*;
        let id = match message_id(param1) {
            Ok(id) => id,
            Err(why) => return self.deny(from, cmd, "REQUEST_MESSAGE", &why),
        };
        let t = *self.telemetry.borrow();
        match id {
            streams::AUTOPILOT_VERSION_ID => {
                self.ack(from, cmd, MAV_RESULT_ACCEPTED);
                self.send(&streams::autopilot_version(self.uid));
            }
            streams::PROTOCOL_VERSION_ID => {
                self.ack(from, cmd, MAV_RESULT_ACCEPTED);
                self.send(&streams::protocol_version());
            }
            streams::MESSAGE_INTERVAL_ID => {
                // param2 is the message whose interval is asked.
                match message_id(param2) {
                    Ok(asked) => {
                        self.ack(from, cmd, MAV_RESULT_ACCEPTED);
                        self.send_message_interval(from, asked);
                    }
                    Err(why) => self.deny(from, cmd, "REQUEST_MESSAGE", &why),
                }
            }
            streams::PARAM_VALUE_ID => {
                let i = param2;
                if i >= 0.0 && (i as usize) < self.params.len() {
                    self.ack(from, cmd, MAV_RESULT_ACCEPTED);
                    self.send_param(i as usize);
                } else {
                    self.ack(from, cmd, MAV_RESULT_DENIED);
                }
            }
            streams::AVAILABLE_MODES_ID => {
                // param2: mode index, 0 for all.
                let index = param2 as u8;
                if index == 0 {
                    self.ack(from, cmd, MAV_RESULT_ACCEPTED);
                    let mut i = 1;
                    while let Some(m) = streams::available_mode(i) {
                        self.send(&m);
                        i += 1;
                    }
                } else if let Some(m) = streams::available_mode(index) {
                    self.ack(from, cmd, MAV_RESULT_ACCEPTED);
                    self.send(&m);
                } else {
                    self.ack(from, cmd, MAV_RESULT_DENIED);
                }
            }
            streams::CURRENT_MODE_ID => {
                self.ack(from, cmd, MAV_RESULT_ACCEPTED);
                self.send(&streams::current_mode());
            }
            _ => match Stream::from_msg_id(id) {
                Some(s) => {
                    self.ack(from, cmd, MAV_RESULT_ACCEPTED);
                    self.send_stream(s, &t, None);
                }
                None => {
                    crate::mav::counters::inc(&self.counters.commands_unsupported);
                    self.ack(from, cmd, MAV_RESULT_UNSUPPORTED);
                }
            },
        }
    }
}

/// The value of a PARAM_SET: REAL32 as sent; an integer type cast to a float
/// (`PARAM_ENCODE_C_CAST`, which AUTOPILOT_VERSION announces) when the float is a
/// whole number within ±2²⁴, else its bytes read as that integer (bytewise
/// encoding, which some clients send whatever we announce). The two agree on
/// every value our integer parameters take.
pub(super) fn param_value(v: f32, t: MavParamType) -> f32 {
    use MavParamType::*;
    let cast = v.is_finite() && v.fract() == 0.0 && v.abs() <= 16_777_216.0;
    if cast {
        return v;
    }
    let b = v.to_le_bytes();
    match t {
        MAV_PARAM_TYPE_UINT8 => f32::from(b[0]),
        MAV_PARAM_TYPE_INT8 => f32::from(b[0] as i8),
        MAV_PARAM_TYPE_UINT16 => f32::from(u16::from_le_bytes([b[0], b[1]])),
        MAV_PARAM_TYPE_INT16 => f32::from(i16::from_le_bytes([b[0], b[1]])),
        MAV_PARAM_TYPE_UINT32 => u32::from_le_bytes(b) as f32,
        MAV_PARAM_TYPE_INT32 => i32::from_le_bytes(b) as f32,
        _ => v,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn message_ids_must_be_whole_and_in_the_dialect() {
        assert_eq!(message_id(30.0), Ok(30));
        assert_eq!(message_id(0.0), Ok(0));
        for bad in [f32::NAN, -1.0, 30.5, f32::INFINITY, 1e9, 60_000.0] {
            assert!(message_id(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn integer_params_read_cast_or_bytewise() {
        use MavParamType::*;
        // Bytewise INT32 2: the bits of a denormal, not 2.8e-45.
        let bytewise = f32::from_le_bytes(2i32.to_le_bytes());
        assert_eq!(param_value(bytewise, MAV_PARAM_TYPE_INT32), 2.0);
        assert_eq!(param_value(2.0, MAV_PARAM_TYPE_INT32), 2.0);
        let minus_one = f32::from_le_bytes((-1i32).to_le_bytes());
        assert_eq!(param_value(minus_one, MAV_PARAM_TYPE_INT32), -1.0);
        assert_eq!(
            param_value(f32::from_le_bytes([7, 0, 0, 0]), MAV_PARAM_TYPE_UINT8),
            7.0
        );
        // REAL32 is taken as sent, however small.
        assert_eq!(param_value(bytewise, MAV_PARAM_TYPE_REAL32), bytewise);
        assert_eq!(param_value(0.25, MAV_PARAM_TYPE_REAL32), 0.25);
    }
}
