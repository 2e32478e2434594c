//! The MAVLink mission protocol from the ground side: upload
//! (MISSION_COUNT -> MISSION_REQUEST_INT(seq) -> MISSION_ITEM_INT ... ->
//! MISSION_ACK) and download (MISSION_REQUEST_LIST -> MISSION_COUNT ->
//! MISSION_REQUEST_INT(seq) -> MISSION_ITEM_INT ... -> MISSION_ACK).
//!
//! The reader thread routes every mission message from the autopilot to
//! a queue that the one transfer in progress drains, so telemetry keeps
//! flowing during a transfer. Who re-sends on a timeout follows the
//! protocol: the side that is waiting for an answer to its own message.
//! On upload the vehicle re-requests an item it did not get; we re-send
//! MISSION_COUNT when no request comes, and the last item when neither the
//! next request nor the ACK comes. On download we re-send the list request
//! and each item request. The mission type is 0 (mission) throughout: the
//! dialect is built without MAVLink 2 extension fields, and 0 is what an
//! absent `mission_type` means.

use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::{
    MavMessage, MavMissionResult, MISSION_ACK_DATA, MISSION_COUNT_DATA, MISSION_ITEM_INT_DATA,
    MISSION_REQUEST_INT_DATA, MISSION_REQUEST_LIST_DATA,
};

use super::{lock, Link, LinkError, MavCmd, MavFrame};

/// One mission item, as MISSION_ITEM_INT carries it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissionItem {
    /// Position in the mission, 0-based (ArduPilot: 0 is home).
    pub seq: u16,
    pub frame: MavFrame,
    pub command: MavCmd,
    pub current: bool,
    pub autocontinue: bool,
    /// Params 1-4 of the command.
    pub params: [f32; 4],
    /// Latitude [deg * 1e7] or local x [m * 1e4], by `frame`.
    pub x: i32,
    /// Longitude [deg * 1e7] or local y [m * 1e4].
    pub y: i32,
    /// Altitude [m], by `frame`.
    pub z: f32,
}

impl MissionItem {
    fn to_wire(self, target: (u8, u8)) -> MavMessage {
        MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
            param1: self.params[0],
            param2: self.params[1],
            param3: self.params[2],
            param4: self.params[3],
            x: self.x,
            y: self.y,
            z: self.z,
            seq: self.seq,
            command: self.command,
            target_system: target.0,
            target_component: target.1,
            frame: self.frame,
            current: self.current as u8,
            autocontinue: self.autocontinue as u8,
        })
    }

    fn from_wire(m: &MISSION_ITEM_INT_DATA) -> Self {
        MissionItem {
            seq: m.seq,
            frame: m.frame,
            command: m.command,
            current: m.current != 0,
            autocontinue: m.autocontinue != 0,
            params: [m.param1, m.param2, m.param3, m.param4],
            x: m.x,
            y: m.y,
            z: m.z,
        }
    }
}

/// The next mission message before `deadline`; `None` on timeout.
fn next(rx: &Receiver<MavMessage>, deadline: Instant) -> Result<Option<MavMessage>, LinkError> {
    let left = deadline.saturating_duration_since(Instant::now());
    match rx.recv_timeout(left) {
        Ok(m) => Ok(Some(m)),
        Err(RecvTimeoutError::Timeout) => Ok(None),
        Err(RecvTimeoutError::Disconnected) => Err(LinkError::Closed),
    }
}

impl Link {
    /// Replaces the vehicle's mission with `items` (whose `seq` must be
    /// 0, 1, 2, ...). An error MISSION_ACK is
    /// [`LinkError::MissionRejected`] naming the MAV_MISSION_RESULT; the
    /// vehicle then keeps its old mission.
    #[allow(deprecated)] // MISSION_REQUEST: older autopilots still send it.
    pub fn upload_mission(&self, items: &[MissionItem]) -> Result<(), LinkError> {
        const OP: &str = "upload";
        if items.len() > u16::MAX as usize {
            return Err(LinkError::InvalidArgument {
                name: "mission",
                problem: format!("{} items, at most {} fit", items.len(), u16::MAX),
            });
        }
        if let Some((i, it)) = items
            .iter()
            .enumerate()
            .find(|(i, it)| it.seq as usize != *i)
        {
            return Err(LinkError::InvalidArgument {
                name: "mission item seq",
                problem: format!("item {i} has seq {}, expected {i}", it.seq),
            });
        }
        let rx = lock(&self.inner.mission_rx);
        while rx.try_recv().is_ok() {} // answers to an earlier, abandoned transfer
        let target = self.target()?;
        let cfg = &self.inner.cfg;
        let timeout = Duration::from_millis(cfg.mission_timeout_ms);
        let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: items.len() as u16,
            target_system: target.0,
            target_component: target.1,
        });
        self.send("MISSION_COUNT", &count)?;
        // The last item sent, and the highest: progress resets the retries.
        let mut last_sent: Option<u16> = None;
        let mut highest: Option<u16> = None;
        let mut retries_left = cfg.mission_retries;
        let mut deadline = Instant::now() + timeout;
        loop {
            let msg = match next(&rx, deadline)? {
                Some(m) => m,
                None => {
                    if retries_left == 0 {
                        let waiting_for = match last_sent {
                            None => "waiting for the first MISSION_REQUEST".to_string(),
                            Some(s) => format!("waiting for the request after item {s}"),
                        };
                        return Err(LinkError::MissionTimeout {
                            op: OP,
                            waiting_for,
                            attempts: cfg.mission_retries + 1,
                        });
                    }
                    retries_left -= 1;
                    match last_sent {
                        None => self.send("MISSION_COUNT", &count)?,
                        Some(s) => {
                            self.send("MISSION_ITEM_INT", &items[s as usize].to_wire(target))?
                        }
                    }
                    deadline = Instant::now() + timeout;
                    continue;
                }
            };
            let seq = match &msg {
                MavMessage::MISSION_REQUEST_INT(r) => r.seq,
                MavMessage::MISSION_REQUEST(r) => r.seq,
                MavMessage::MISSION_ACK(a) => {
                    if a.mavtype != MavMissionResult::MAV_MISSION_ACCEPTED {
                        return Err(LinkError::MissionRejected {
                            op: OP,
                            result: a.mavtype,
                        });
                    }
                    let all_sent = items.is_empty() || highest == Some((items.len() - 1) as u16);
                    if all_sent {
                        return Ok(());
                    }
                    return Err(LinkError::MissionProtocol {
                        op: OP,
                        problem: format!(
                            "accepted after {} of {} items",
                            highest.map_or(0, |h| h + 1),
                            items.len()
                        ),
                    });
                }
                _ => continue, // e.g. a late MISSION_COUNT of a download
            };
            let Some(item) = items.get(seq as usize) else {
                return Err(LinkError::MissionProtocol {
                    op: OP,
                    problem: format!("the vehicle asked for item {seq} of {}", items.len()),
                });
            };
            self.send("MISSION_ITEM_INT", &item.to_wire(target))?;
            last_sent = Some(seq);
            if highest.is_none_or(|h| seq > h) {
                highest = Some(seq);
                retries_left = cfg.mission_retries;
            }
            deadline = Instant::now() + timeout;
        }
    }

    /// The vehicle's mission, in order.
    pub fn download_mission(&self) -> Result<Vec<MissionItem>, LinkError> {
        const OP: &str = "download";
        let rx = lock(&self.inner.mission_rx);
        while rx.try_recv().is_ok() {}
        let target = self.target()?;
        let cfg = &self.inner.cfg;
        let attempts = cfg.mission_retries + 1;
        let rejected = |m: &MavMessage| match m {
            MavMessage::MISSION_ACK(a) if a.mavtype != MavMissionResult::MAV_MISSION_ACCEPTED => {
                Some(LinkError::MissionRejected {
                    op: OP,
                    result: a.mavtype,
                })
            }
            _ => None,
        };

        let list = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system: target.0,
            target_component: target.1,
        });
        let count = 'count: {
            for _ in 0..attempts {
                self.send("MISSION_REQUEST_LIST", &list)?;
                let deadline = Instant::now() + Duration::from_millis(cfg.mission_timeout_ms);
                while let Some(m) = next(&rx, deadline)? {
                    if let Some(e) = rejected(&m) {
                        return Err(e);
                    }
                    if let MavMessage::MISSION_COUNT(c) = m {
                        break 'count c.count;
                    }
                }
            }
            return Err(LinkError::MissionTimeout {
                op: OP,
                waiting_for: "waiting for MISSION_COUNT".into(),
                attempts,
            });
        };

        let mut items = Vec::with_capacity(count as usize);
        for seq in 0..count {
            let request = MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq,
                target_system: target.0,
                target_component: target.1,
            });
            let item = 'item: {
                for _ in 0..attempts {
                    self.send("MISSION_REQUEST_INT", &request)?;
                    let deadline =
                        Instant::now() + Duration::from_millis(cfg.mission_item_timeout_ms);
                    while let Some(m) = next(&rx, deadline)? {
                        if let Some(e) = rejected(&m) {
                            return Err(e);
                        }
                        match m {
                            MavMessage::MISSION_ITEM_INT(it) if it.seq == seq => {
                                break 'item MissionItem::from_wire(&it)
                            }
                            _ => {} // a duplicate of an earlier item, a second COUNT
                        }
                    }
                }
                return Err(LinkError::MissionTimeout {
                    op: OP,
                    waiting_for: format!("waiting for item {seq} of {count}"),
                    attempts,
                });
            };
            items.push(item);
        }
        // Tell the vehicle the transfer is complete (it stops re-sending).
        self.send(
            "MISSION_ACK",
            &MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                target_system: target.0,
                target_component: target.1,
                mavtype: MavMissionResult::MAV_MISSION_ACCEPTED,
            }),
        )?;
        Ok(items)
    }
}
