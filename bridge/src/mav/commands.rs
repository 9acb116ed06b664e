//! COMMAND_LONG handling: every command gets exactly one COMMAND_ACK.

use mavlink::dialects::common::*;
use tokio::time::Instant;

use super::Request;
use super::streams::{self, IntervalChange, Stream};
use super::telemetry::Severity;
use super::vehicle::{MakeRequest, Pending, Requester, Vehicle};

impl Vehicle {
    pub(super) fn on_command(&mut self, from: Requester, d: &COMMAND_LONG_DATA) {
        use MavCmd::*;
        use MavResult::*;
        let cmd = d.command;
        match cmd {
            MAV_CMD_COMPONENT_ARM_DISARM => {
                let (make, what): (MakeRequest<()>, _) = if d.param1 == 1.0 {
                    (Box::new(|reply| Request::Arm { reply }), "Arm")
                } else if d.param1 == 0.0 {
                    (Box::new(|reply| Request::Disarm { reply }), "Disarm")
                } else {
                    self.reject(&format!(
                        "ARM_DISARM param1={} invalid: 1 arms, 0 disarms",
                        d.param1
                    ));
                    return self.ack(from, cmd, MAV_RESULT_DENIED);
                };
                self.forward_command(from, cmd, what, make);
            }
            MAV_CMD_PREFLIGHT_STORAGE => {
                if d.param1 == 1.0 {
                    let make: MakeRequest<()> = Box::new(|reply| Request::SaveParams { reply });
                    self.forward_command(from, cmd, "Saving parameters", make);
                } else {
                    self.reject(&format!(
                        "PREFLIGHT_STORAGE param1={} unsupported: only 1 (write) is",
                        d.param1
                    ));
                    self.ack(from, cmd, MAV_RESULT_UNSUPPORTED);
                }
            }
            MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = d.param1 as u32;
                match self.sched.set_interval(id, d.param2, Instant::now()) {
                    IntervalChange::Done => self.ack(from, cmd, MAV_RESULT_ACCEPTED),
                    IntervalChange::Unknown => {
                        self.reject(&format!(
                            "SET_MESSAGE_INTERVAL: message {id} is not streamed"
                        ));
                        self.ack(from, cmd, MAV_RESULT_UNSUPPORTED);
                    }
                    IntervalChange::Refused(why) => {
                        self.reject(&format!("SET_MESSAGE_INTERVAL {id} refused: {why}"));
                        self.ack(from, cmd, MAV_RESULT_DENIED);
                    }
                }
            }
            // Deprecated, but still sent by older ground stations.
            #[allow(deprecated)]
            MAV_CMD_GET_MESSAGE_INTERVAL => {
                let id = d.param1 as u32;
                self.ack(from, cmd, MAV_RESULT_ACCEPTED);
                let interval_us = self.sched.interval_us(id);
                self.send(&MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
                    interval_us,
                    message_id: id.min(u32::from(u16::MAX)) as u16,
                }));
            }
            MAV_CMD_REQUEST_MESSAGE => self.on_request_message(from, d),
            #[allow(deprecated)]
            MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                self.ack(from, cmd, MAV_RESULT_ACCEPTED);
                self.send(&streams::autopilot_version(self.sysid));
            }
            other => {
                // Ground stations probe many commands on connect; a DEBUG line keeps
                // the log honest without raising alarms.
                self.statustext(Severity::Debug, &format!("command {other:?} unsupported"));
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
            self.reject(&format!("{what} denied: {why}"));
            self.ack(from, command, MavResult::MAV_RESULT_DENIED);
        }
    }

    fn on_request_message(&mut self, from: Requester, d: &COMMAND_LONG_DATA) {
        let cmd = d.command;
        let id = d.param1 as u32;
        let t = *self.telemetry.borrow();
        if id == streams::AUTOPILOT_VERSION_ID {
            self.ack(from, cmd, MavResult::MAV_RESULT_ACCEPTED);
            self.send(&streams::autopilot_version(self.sysid));
        } else if id == 22 {
            // PARAM_VALUE, param2 = index.
            let i = d.param2;
            if i >= 0.0 && (i as usize) < self.params.len() {
                self.ack(from, cmd, MavResult::MAV_RESULT_ACCEPTED);
                self.send_param(i as usize);
            } else {
                self.reject(&format!("REQUEST_MESSAGE PARAM_VALUE: no index {i}"));
                self.ack(from, cmd, MavResult::MAV_RESULT_DENIED);
            }
        } else if let Some(s) = Stream::from_msg_id(id) {
            self.ack(from, cmd, MavResult::MAV_RESULT_ACCEPTED);
            self.send_stream(s, &t);
        } else {
            self.statustext(
                Severity::Debug,
                &format!("REQUEST_MESSAGE: message {id} not available"),
            );
            self.ack(from, cmd, MavResult::MAV_RESULT_UNSUPPORTED);
        }
    }
}
