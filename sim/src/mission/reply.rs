//! The messages the vehicle answers mission messages with, addressed to
//! the peer that asked.

use mavlink::dialects::ardupilotmega::{
    MavMessage, MavMissionResult, MavSeverity, MISSION_ACK_DATA, MISSION_REQUEST_INT_DATA,
    STATUSTEXT_DATA,
};

use super::{Outgoing, Peer};

pub(super) fn send(to: Peer, msg: MavMessage) -> Outgoing {
    Outgoing {
        to,
        msg,
        mission_type: 0,
    }
}

pub(super) fn ack(to: Peer, result: MavMissionResult, mission_type: u8) -> Outgoing {
    Outgoing {
        to,
        msg: MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: to.system_id,
            target_component: to.component_id,
            mavtype: result,
        }),
        mission_type,
    }
}

pub(super) fn request(to: Peer, seq: u16, float: bool) -> Outgoing {
    let msg = if float {
        MavMessage::MISSION_REQUEST(mavlink::dialects::ardupilotmega::MISSION_REQUEST_DATA {
            seq,
            target_system: to.system_id,
            target_component: to.component_id,
        })
    } else {
        MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: to.system_id,
            target_component: to.component_id,
        })
    };
    send(to, msg)
}

pub(super) fn text(to: Peer, severity: MavSeverity, text: String) -> Outgoing {
    // STATUSTEXT holds 50 bytes; cut on a character boundary.
    let mut end = text.len().min(50);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    send(
        to,
        MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: text[..end].into(),
        }),
    )
}
