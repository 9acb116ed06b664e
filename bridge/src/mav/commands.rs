//! Commands (COMMAND_LONG and COMMAND_INT alike): every one gets exactly one
//! COMMAND_ACK, and one we do not do gets `MAV_RESULT_UNSUPPORTED` and nothing
//! else (ground stations probe many on connect; a text for each would be noise).

use mavlink::dialects::common::*;
use tokio::time::Instant;

use super::Request;
use super::streams::{self, IntervalChange, Stream};
use super::vehicle::{MakeRequest, Pending, Requester, Vehicle};

/// What arm refusals start with: QGroundControl groups and rate-limits these.
pub(super) const PREARM: &str = "PreArm";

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
                let id = param1 as u32;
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
            MAV_CMD_GET_MESSAGE_INTERVAL => {
                self.ack(from, cmd, MAV_RESULT_ACCEPTED);
                self.send_message_interval(from, param1 as u32);
            }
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
                super::counters::inc(&self.counters.commands_unsupported);
                self.ack(from, cmd, MAV_RESULT_UNSUPPORTED);
            }
        }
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
        let id = param1 as u32;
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
                self.ack(from, cmd, MAV_RESULT_ACCEPTED);
                self.send_message_interval(from, param2 as u32);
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
                    super::counters::inc(&self.counters.commands_unsupported);
                    self.ack(from, cmd, MAV_RESULT_UNSUPPORTED);
                }
            },
        }
    }
}
