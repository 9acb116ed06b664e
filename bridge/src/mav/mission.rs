//! The mission protocol answered as "this vehicle has no mission".
//!
//! QGroundControl asks for the mission (and fence, rally) list on every connect
//! without checking capabilities, and waits 1.5 s per try for seven tries when
//! nothing answers. An empty list of the asked type ends that at once; uploads and
//! clears are refused with `MAV_MISSION_UNSUPPORTED`.

use mavlink::dialects::common::*;

use super::requests::Requester;

/// The answer to a mission message addressed to us, if it needs one.
pub(crate) fn answer(msg: &MavMessage, to: Requester) -> Option<MavMessage> {
    let ack = |mission_type| {
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: to.sysid,
            target_component: to.compid,
            mavtype: MavMissionResult::MAV_MISSION_UNSUPPORTED,
            mission_type,
            opaque_id: 0,
        })
    };
    match msg {
        MavMessage::MISSION_REQUEST_LIST(d) => {
            Some(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                count: 0,
                target_system: to.sysid,
                target_component: to.compid,
                mission_type: d.mission_type,
                opaque_id: 0,
            }))
        }
        MavMessage::MISSION_COUNT(d) => Some(ack(d.mission_type)),
        MavMessage::MISSION_CLEAR_ALL(d) => Some(ack(d.mission_type)),
        // An item asked of an empty list (a client that ignored the count of 0).
        MavMessage::MISSION_REQUEST_INT(d) => Some(ack(d.mission_type)),
        #[allow(deprecated)]
        MavMessage::MISSION_REQUEST(d) => Some(ack(d.mission_type)),
        _ => None,
    }
}

/// Target of a mission message, to check it is addressed to us.
pub(crate) fn target(msg: &MavMessage) -> Option<(u8, u8)> {
    match msg {
        MavMessage::MISSION_REQUEST_LIST(d) => Some((d.target_system, d.target_component)),
        MavMessage::MISSION_COUNT(d) => Some((d.target_system, d.target_component)),
        MavMessage::MISSION_CLEAR_ALL(d) => Some((d.target_system, d.target_component)),
        MavMessage::MISSION_REQUEST_INT(d) => Some((d.target_system, d.target_component)),
        #[allow(deprecated)]
        MavMessage::MISSION_REQUEST(d) => Some((d.target_system, d.target_component)),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GCS: Requester = Requester {
        sysid: 255,
        compid: 190,
        endpoint: 0,
    };

    #[test]
    fn list_is_empty_of_the_asked_type_and_uploads_are_unsupported() {
        let ask = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_FENCE,
        });
        let Some(MavMessage::MISSION_COUNT(c)) = answer(&ask, GCS) else {
            panic!("no MISSION_COUNT")
        };
        assert_eq!(c.count, 0);
        assert_eq!(c.mission_type, MavMissionType::MAV_MISSION_TYPE_FENCE);
        assert_eq!((c.target_system, c.target_component), (255, 190));

        let upload = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: 3,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            opaque_id: 0,
        });
        let Some(MavMessage::MISSION_ACK(a)) = answer(&upload, GCS) else {
            panic!("no MISSION_ACK")
        };
        assert_eq!(a.mavtype, MavMissionResult::MAV_MISSION_UNSUPPORTED);
        let clear = MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_RALLY,
        });
        let Some(MavMessage::MISSION_ACK(a)) = answer(&clear, GCS) else {
            panic!("no MISSION_ACK")
        };
        assert_eq!(a.mission_type, MavMissionType::MAV_MISSION_TYPE_RALLY);
        assert!(answer(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()), GCS).is_none());
    }
}
