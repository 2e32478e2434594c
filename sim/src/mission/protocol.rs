//! The mission transfers, message by message: the stored mission, the
//! upload or download in progress with its timeouts, and what each message
//! is answered with (see the `mission` module documentation for the
//! protocol).

use mavlink::dialects::ardupilotmega::{
    MavMessage, MavMissionResult, MavSeverity, MISSION_COUNT_DATA, MISSION_CURRENT_DATA,
    MISSION_ITEM_INT_DATA,
};
use rowpilot_core::LocalFrame;

use super::item::{item_float_of_int, item_int_of_float, validate};
use super::reply::{ack, request, send, text};
use super::{
    NavItem, Outgoing, Peer, DOWNLOAD_TIMEOUT_S, MAX_ITEMS, MAX_RETRIES, MISSION_TYPE_ALL,
    MISSION_TYPE_MISSION, RETRY_TIMEOUT_S,
};

/// A lost final ACK is repeated for a last item resent within this time.
const ACK_REPEAT_WINDOW_S: f64 = 5.0;

enum Transfer {
    Idle,
    Upload {
        peer: Peer,
        count: u16,
        items: Vec<MISSION_ITEM_INT_DATA>,
        nav: Vec<NavItem>,
        requested_s: f64,
        retries: u32,
        /// The peer sends float MISSION_ITEMs: ask with MISSION_REQUEST.
        float: bool,
    },
    Download {
        peer: Peer,
        last_s: f64,
    },
}

/// The stored mission and the transfer in progress. See the module
/// documentation.
pub struct MissionProtocol {
    frame: LocalFrame,
    items: Vec<MISSION_ITEM_INT_DATA>,
    nav: Vec<NavItem>,
    transfer: Transfer,
    /// Peer and time of the last completed upload, to repeat a lost ACK.
    completed: Option<(Peer, f64)>,
    current: u16,
    /// A new current item the autopilot has not seen yet (new mission,
    /// MISSION_SET_CURRENT, clear).
    jump: Option<u16>,
    retry_timeout_s: f64,
    max_retries: u32,
}

impl std::fmt::Debug for MissionProtocol {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MissionProtocol")
            .field("items", &self.nav.len())
            .field("current", &self.current)
            .finish_non_exhaustive()
    }
}

impl Clone for MissionProtocol {
    /// The stored mission is cloned; a transfer in progress is not.
    fn clone(&self) -> Self {
        Self {
            frame: self.frame,
            items: self.items.clone(),
            nav: self.nav.clone(),
            transfer: Transfer::Idle,
            completed: None,
            current: self.current,
            jump: self.jump,
            retry_timeout_s: self.retry_timeout_s,
            max_retries: self.max_retries,
        }
    }
}

impl MissionProtocol {
    /// No mission, PX4's timeouts; coordinates converted in `frame`.
    pub fn new(frame: LocalFrame) -> Self {
        Self {
            frame,
            items: Vec::new(),
            nav: Vec::new(),
            transfer: Transfer::Idle,
            completed: None,
            current: 0,
            jump: None,
            retry_timeout_s: RETRY_TIMEOUT_S,
            max_retries: MAX_RETRIES,
        }
    }

    /// The stored mission, validated and converted.
    pub fn nav_items(&self) -> &[NavItem] {
        &self.nav
    }

    /// The stored mission as it was uploaded (MISSION_ITEM_INT form).
    pub fn items(&self) -> &[MISSION_ITEM_INT_DATA] {
        &self.items
    }

    pub fn is_empty(&self) -> bool {
        self.nav.is_empty()
    }

    /// The current item (MISSION_CURRENT's `seq`).
    pub fn current(&self) -> u16 {
        self.current
    }

    /// Sets the current item as the autopilot advances (no jump recorded).
    pub fn set_current(&mut self, seq: u16) {
        self.current = seq;
    }

    /// The current item set from outside since the last call: a new
    /// mission (0), a clear (0) or MISSION_SET_CURRENT.
    pub fn take_jump(&mut self) -> Option<u16> {
        self.jump.take()
    }

    /// Whether an upload is in progress.
    pub fn uploading(&self) -> bool {
        matches!(self.transfer, Transfer::Upload { .. })
    }

    /// Handles one mission message from `from`, with its `mission_type`
    /// (0 where the message has none), at sim time `now_s`. Anything that
    /// is not a mission message is ignored.
    pub fn handle(
        &mut self,
        from: Peer,
        msg: &MavMessage,
        mission_type: u8,
        now_s: f64,
    ) -> Vec<Outgoing> {
        let mut out = Vec::new();
        let is_mission = mission_type == MISSION_TYPE_MISSION;
        match msg {
            MavMessage::MISSION_COUNT(c) => {
                if !is_mission {
                    out.push(ack(
                        from,
                        MavMissionResult::MAV_MISSION_UNSUPPORTED,
                        mission_type,
                    ));
                } else {
                    self.on_count(from, c.count, now_s, &mut out);
                }
            }
            MavMessage::MISSION_ITEM_INT(it) if is_mission => {
                self.on_item(from, it.clone(), false, now_s, &mut out);
            }
            MavMessage::MISSION_ITEM(it) if is_mission => {
                self.on_item(from, item_int_of_float(it), true, now_s, &mut out);
            }
            MavMessage::MISSION_REQUEST_LIST(_) => {
                if !is_mission {
                    out.push(ack(
                        from,
                        MavMissionResult::MAV_MISSION_UNSUPPORTED,
                        mission_type,
                    ));
                } else if self.busy_with_other(from) {
                    out.push(ack(from, MavMissionResult::MAV_MISSION_DENIED, 0));
                } else {
                    self.transfer = Transfer::Download {
                        peer: from,
                        last_s: now_s,
                    };
                    out.push(send(
                        from,
                        MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                            count: self.items.len() as u16,
                            target_system: from.system_id,
                            target_component: from.component_id,
                        }),
                    ));
                }
            }
            MavMessage::MISSION_REQUEST_INT(r) if is_mission => {
                self.on_request(from, r.seq, false, now_s, &mut out);
            }
            MavMessage::MISSION_REQUEST(r) if is_mission => {
                self.on_request(from, r.seq, true, now_s, &mut out);
            }
            // The peer ends a download, or cancels its upload.
            MavMessage::MISSION_ACK(_) if is_mission && self.transfer_peer() == Some(from) => {
                self.transfer = Transfer::Idle;
            }
            MavMessage::MISSION_CLEAR_ALL(_) => {
                if !(is_mission || mission_type == MISSION_TYPE_ALL) {
                    out.push(ack(
                        from,
                        MavMissionResult::MAV_MISSION_UNSUPPORTED,
                        mission_type,
                    ));
                } else if self.busy_with_other(from) {
                    out.push(ack(
                        from,
                        MavMissionResult::MAV_MISSION_DENIED,
                        mission_type,
                    ));
                } else {
                    self.clear();
                    out.push(ack(
                        from,
                        MavMissionResult::MAV_MISSION_ACCEPTED,
                        mission_type,
                    ));
                }
            }
            MavMessage::MISSION_SET_CURRENT(s) => {
                if (s.seq as usize) < self.nav.len() {
                    self.current = s.seq;
                    self.jump = Some(s.seq);
                } else {
                    out.push(text(
                        from,
                        MavSeverity::MAV_SEVERITY_ERROR,
                        format!("Mission: no item {} to set current", s.seq),
                    ));
                }
                out.push(send(
                    from,
                    MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA { seq: self.current }),
                ));
            }
            _ => {}
        }
        out
    }

    /// Runs the timeouts at sim time `now_s`: re-requests an overdue item,
    /// cancels an upload out of retries, ends a silent download.
    pub fn poll(&mut self, now_s: f64) -> Vec<Outgoing> {
        let mut out = Vec::new();
        match &mut self.transfer {
            Transfer::Upload {
                peer,
                items,
                requested_s,
                retries,
                float,
                ..
            } => {
                if now_s - *requested_s + 1e-9 < self.retry_timeout_s {
                    return out;
                }
                let peer = *peer;
                if *retries >= self.max_retries {
                    let seq = items.len();
                    self.transfer = Transfer::Idle;
                    out.push(text(
                        peer,
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        format!("Mission upload timed out at item {seq}: old mission kept"),
                    ));
                    out.push(ack(
                        peer,
                        MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                        0,
                    ));
                } else {
                    *retries += 1;
                    *requested_s = now_s;
                    out.push(request(peer, items.len() as u16, *float));
                }
            }
            Transfer::Download { last_s, .. } => {
                if now_s - *last_s > DOWNLOAD_TIMEOUT_S {
                    self.transfer = Transfer::Idle;
                }
            }
            Transfer::Idle => {}
        }
        out
    }

    /// The peer of the transfer in progress, if any.
    fn transfer_peer(&self) -> Option<Peer> {
        match &self.transfer {
            Transfer::Upload { peer, .. } | Transfer::Download { peer, .. } => Some(*peer),
            Transfer::Idle => None,
        }
    }

    fn busy_with_other(&self, from: Peer) -> bool {
        self.transfer_peer().is_some_and(|peer| peer != from)
    }

    /// No mission and no transfer; the autopilot is told to start over.
    fn clear(&mut self) {
        self.transfer = Transfer::Idle;
        self.items.clear();
        self.nav.clear();
        self.current = 0;
        self.jump = Some(0);
    }

    fn on_count(&mut self, from: Peer, count: u16, now_s: f64, out: &mut Vec<Outgoing>) {
        if self.busy_with_other(from) {
            out.push(ack(from, MavMissionResult::MAV_MISSION_DENIED, 0));
            return;
        }
        self.completed = None;
        if count > MAX_ITEMS {
            self.transfer = Transfer::Idle;
            out.push(text(
                from,
                MavSeverity::MAV_SEVERITY_ERROR,
                format!("Mission: {count} items, at most {MAX_ITEMS}"),
            ));
            out.push(ack(from, MavMissionResult::MAV_MISSION_NO_SPACE, 0));
            return;
        }
        if count == 0 {
            // An empty upload clears the mission, as in PX4.
            self.clear();
            out.push(ack(from, MavMissionResult::MAV_MISSION_ACCEPTED, 0));
            return;
        }
        // A repeated COUNT from the same peer restarts its upload.
        self.transfer = Transfer::Upload {
            peer: from,
            count,
            items: Vec::with_capacity(count as usize),
            nav: Vec::with_capacity(count as usize),
            requested_s: now_s,
            retries: 0,
            float: false,
        };
        out.push(request(from, 0, false));
    }

    fn on_item(
        &mut self,
        from: Peer,
        item: MISSION_ITEM_INT_DATA,
        is_float: bool,
        now_s: f64,
        out: &mut Vec<Outgoing>,
    ) {
        let Transfer::Upload {
            peer,
            count,
            items,
            nav,
            requested_s,
            retries,
            float,
        } = &mut self.transfer
        else {
            // The final ACK was lost: the peer resends its last item.
            if let Some((peer, at)) = self.completed {
                let last = self.items.len().checked_sub(1);
                if peer == from
                    && now_s - at < ACK_REPEAT_WINDOW_S
                    && last == Some(item.seq as usize)
                {
                    out.push(ack(from, MavMissionResult::MAV_MISSION_ACCEPTED, 0));
                }
            }
            return;
        };
        if *peer != from {
            return;
        }
        *float = is_float;
        let expected = items.len() as u16;
        if item.seq != expected {
            // Out of sequence: ignored, the expected item asked for again.
            out.push(request(from, expected, *float));
            return;
        }
        match validate(&self.frame, &item) {
            Ok(n) => {
                items.push(item);
                nav.push(n);
                *retries = 0;
                *requested_s = now_s;
            }
            Err(e) => {
                self.transfer = Transfer::Idle;
                out.push(text(from, MavSeverity::MAV_SEVERITY_CRITICAL, e.text));
                out.push(ack(from, e.result, 0));
                return;
            }
        }
        if items.len() < *count as usize {
            out.push(request(from, items.len() as u16, *float));
            return;
        }
        let Transfer::Upload { items, nav, .. } =
            std::mem::replace(&mut self.transfer, Transfer::Idle)
        else {
            unreachable!("in an upload")
        };
        self.items = items;
        self.nav = nav;
        self.current = 0;
        self.jump = Some(0);
        self.completed = Some((from, now_s));
        out.push(ack(from, MavMissionResult::MAV_MISSION_ACCEPTED, 0));
    }

    fn on_request(
        &mut self,
        from: Peer,
        seq: u16,
        is_float: bool,
        now_s: f64,
        out: &mut Vec<Outgoing>,
    ) {
        match &mut self.transfer {
            Transfer::Download { peer, last_s } if *peer == from => *last_s = now_s,
            // A request with no REQUEST_LIST first is served too (PX4 does).
            Transfer::Idle => {
                self.transfer = Transfer::Download {
                    peer: from,
                    last_s: now_s,
                }
            }
            _ => {
                out.push(ack(from, MavMissionResult::MAV_MISSION_DENIED, 0));
                return;
            }
        }
        let Some(item) = self.items.get(seq as usize) else {
            out.push(ack(from, MavMissionResult::MAV_MISSION_INVALID_SEQUENCE, 0));
            return;
        };
        let mut item = item.clone();
        item.target_system = from.system_id;
        item.target_component = from.component_id;
        item.current = u8::from(seq == self.current);
        let msg = if is_float {
            MavMessage::MISSION_ITEM(item_float_of_int(&item))
        } else {
            MavMessage::MISSION_ITEM_INT(item)
        };
        out.push(send(from, msg));
    }
}

#[cfg(test)]
mod tests {
    use mavlink::dialects::ardupilotmega::{MavCmd, MavFrame, MISSION_REQUEST_INT_DATA};
    use rowpilot_core::GeoPoint;

    use super::*;
    use crate::mission::{global_item, Altitude, NavCommand, DEFAULT_ACCEPTANCE_M, MAX_RETRIES};

    const GCS: Peer = Peer {
        system_id: 255,
        component_id: 190,
        link: 1,
    };

    fn frame() -> LocalFrame {
        LocalFrame::new(GeoPoint::new(45.4642, 9.19, 120.0).unwrap()).unwrap()
    }

    /// The item at (north, east) metres, `alt` above home.
    fn item(seq: u16, command: MavCmd, ne: [f64; 2], alt: f32) -> MISSION_ITEM_INT_DATA {
        global_item(&frame(), seq, command, ne, alt)
    }

    fn plan() -> Vec<MISSION_ITEM_INT_DATA> {
        vec![
            item(0, MavCmd::MAV_CMD_NAV_TAKEOFF, [0.0, 0.0], 10.0),
            item(1, MavCmd::MAV_CMD_NAV_WAYPOINT, [20.0, 0.0], 10.0),
            item(2, MavCmd::MAV_CMD_NAV_WAYPOINT, [20.0, 10.0], 10.0),
            item(3, MavCmd::MAV_CMD_NAV_LAND, [20.0, 10.0], 0.0),
        ]
    }

    /// Items compared through Debug: param4 is NaN, and NaN != NaN.
    fn dbg_of(items: &[MISSION_ITEM_INT_DATA]) -> String {
        format!("{items:?}")
    }

    fn count(n: u16) -> MavMessage {
        MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: n,
            target_system: 1,
            target_component: 1,
        })
    }

    fn requested(out: &[Outgoing]) -> Vec<u16> {
        out.iter()
            .filter_map(|o| match &o.msg {
                MavMessage::MISSION_REQUEST_INT(r) => Some(r.seq),
                _ => None,
            })
            .collect()
    }

    fn acked(out: &[Outgoing]) -> Option<MavMissionResult> {
        out.iter().find_map(|o| match &o.msg {
            MavMessage::MISSION_ACK(a) => Some(a.mavtype),
            _ => None,
        })
    }

    fn texts(out: &[Outgoing]) -> Vec<String> {
        out.iter()
            .filter_map(|o| match &o.msg {
                MavMessage::STATUSTEXT(s) => Some(s.text.to_str().unwrap_or("").to_string()),
                _ => None,
            })
            .collect()
    }

    /// Uploads `items` answering every request at once; returns the ACK.
    fn upload(
        m: &mut MissionProtocol,
        items: &[MISSION_ITEM_INT_DATA],
        t: f64,
    ) -> MavMissionResult {
        let mut out = m.handle(GCS, &count(items.len() as u16), 0, t);
        loop {
            if let Some(a) = acked(&out) {
                return a;
            }
            let seq = requested(&out)[0];
            assert!(out.iter().all(|o| o.to == GCS));
            out = m.handle(
                GCS,
                &MavMessage::MISSION_ITEM_INT(items[seq as usize].clone()),
                0,
                t,
            );
        }
    }

    #[test]
    fn upload_of_four_items_is_requested_in_order_and_accepted() {
        let mut m = MissionProtocol::new(frame());
        let items = plan();
        let mut out = m.handle(GCS, &count(4), 0, 0.0);
        let mut asked = Vec::new();
        for (k, it) in items.iter().enumerate() {
            let r = requested(&out);
            assert_eq!(r, vec![k as u16]);
            asked.push(r[0]);
            let MavMessage::MISSION_REQUEST_INT(req) = &out[0].msg else {
                unreachable!()
            };
            assert_eq!((req.target_system, req.target_component), (255, 190));
            assert!(acked(&out).is_none());
            out = m.handle(
                GCS,
                &MavMessage::MISSION_ITEM_INT(it.clone()),
                0,
                0.01 * k as f64,
            );
        }
        assert_eq!(acked(&out), Some(MavMissionResult::MAV_MISSION_ACCEPTED));
        assert_eq!(asked, [0, 1, 2, 3]);
        assert_eq!(m.nav_items().len(), 4);
        assert_eq!(m.take_jump(), Some(0));
        let n = m.nav_items();
        assert_eq!(n[0].command, NavCommand::Takeoff);
        assert_eq!(n[3].command, NavCommand::Land);
        assert_eq!(n[3].altitude, None);
        let [north, east] = n[2].north_east_m.unwrap();
        assert!((north - 20.0).abs() < 0.02 && (east - 10.0).abs() < 0.02);
        assert_eq!(n[1].altitude, Some(Altitude::AboveHome(10.0)));
        assert_eq!(n[1].acceptance_m, DEFAULT_ACCEPTANCE_M);
        // The last item again (its ACK was lost): the ACK again.
        let out = m.handle(GCS, &MavMessage::MISSION_ITEM_INT(items[3].clone()), 0, 0.1);
        assert_eq!(acked(&out), Some(MavMissionResult::MAV_MISSION_ACCEPTED));
    }

    #[test]
    fn a_dropped_item_is_requested_again_after_the_timeout_and_out_of_sequence_is_ignored() {
        let mut m = MissionProtocol::new(frame());
        let items = plan();
        m.handle(GCS, &count(4), 0, 0.0);
        m.handle(GCS, &MavMessage::MISSION_ITEM_INT(items[0].clone()), 0, 0.0);
        // Item 1 is lost. Nothing before the timeout ...
        assert!(m.poll(0.2).is_empty());
        // ... then item 1 asked for again.
        let out = m.poll(0.25);
        assert_eq!(requested(&out), vec![1]);
        assert!(m.poll(0.3).is_empty(), "not before the next timeout");
        // An out-of-sequence item is not stored: item 1 is asked for.
        let out = m.handle(GCS, &MavMessage::MISSION_ITEM_INT(items[2].clone()), 0, 0.3);
        assert_eq!(requested(&out), vec![1]);
        assert!(acked(&out).is_none());
        // Another peer's item is ignored.
        let other = Peer {
            system_id: 7,
            ..GCS
        };
        assert!(m
            .handle(
                other,
                &MavMessage::MISSION_ITEM_INT(items[1].clone()),
                0,
                0.3
            )
            .is_empty());
        for it in &items[1..] {
            m.handle(GCS, &MavMessage::MISSION_ITEM_INT(it.clone()), 0, 0.4);
        }
        assert_eq!(dbg_of(m.items()), dbg_of(&items));
    }

    #[test]
    fn five_retries_then_an_error_ack_and_the_old_mission_kept() {
        let mut m = MissionProtocol::new(frame());
        let old = plan()[..2].to_vec();
        assert_eq!(
            upload(&mut m, &old, 0.0),
            MavMissionResult::MAV_MISSION_ACCEPTED
        );
        m.take_jump();
        let new = plan();
        m.handle(GCS, &count(4), 0, 10.0);
        m.handle(GCS, &MavMessage::MISSION_ITEM_INT(new[0].clone()), 0, 10.0);
        let mut t = 10.0;
        let mut retries = 0;
        let end = loop {
            t += 0.01;
            let out = m.poll(t);
            if let Some(a) = acked(&out) {
                assert!(texts(&out)[0].contains("timed out"), "{:?}", texts(&out));
                break (a, t);
            }
            let r = requested(&out);
            if !r.is_empty() {
                assert_eq!(r, vec![1]);
                retries += 1;
            }
            assert!(t < 20.0);
        };
        assert_eq!(retries, MAX_RETRIES);
        assert_eq!(end.0, MavMissionResult::MAV_MISSION_OPERATION_CANCELLED);
        // 250 ms per item, 6 waits: 1.5 s in all.
        assert!(
            (end.1 - 10.0 - 1.5).abs() < 0.011,
            "cancelled after {}",
            end.1 - 10.0
        );
        assert!(!m.uploading());
        assert_eq!(dbg_of(m.items()), dbg_of(&old));
        assert_eq!(m.take_jump(), None);
        assert!(m.poll(t + 1.0).is_empty());
    }

    #[test]
    fn unsupported_command_frame_type_and_invalid_coordinates_are_refused() {
        let mut m = MissionProtocol::new(frame());
        let good = plan();
        assert_eq!(
            upload(&mut m, &good, 0.0),
            MavMissionResult::MAV_MISSION_ACCEPTED
        );
        let mut bad = plan();
        bad[2].command = MavCmd::MAV_CMD_NAV_LOITER_UNLIM;
        m.handle(GCS, &count(4), 0, 1.0);
        let mut out = Vec::new();
        for it in &bad[..3] {
            out = m.handle(GCS, &MavMessage::MISSION_ITEM_INT(it.clone()), 0, 1.0);
        }
        assert_eq!(acked(&out), Some(MavMissionResult::MAV_MISSION_UNSUPPORTED));
        assert!(texts(&out)[0].contains("item 2"));
        assert!(!m.uploading());
        assert_eq!(dbg_of(m.items()), dbg_of(&good), "old mission kept");

        let mut local = plan();
        local[1].frame = MavFrame::MAV_FRAME_LOCAL_NED;
        assert_eq!(
            upload(&mut m, &local, 2.0),
            MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME
        );
        let mut out_of_range = plan();
        out_of_range[1].x = 95 * 10_000_000;
        assert_eq!(
            upload(&mut m, &out_of_range, 3.0),
            MavMissionResult::MAV_MISSION_INVALID
        );
        // A float item with a NaN altitude names param7.
        let mut nan = plan()[1].clone();
        nan.z = f32::NAN;
        let e = validate(&frame(), &nan).unwrap_err();
        assert_eq!(e.result, MavMissionResult::MAV_MISSION_INVALID);
        assert!(e.text.contains("param7"), "{}", e.text);
        let mut f = item_float_of_int(&plan()[1]);
        f.x = f32::NAN;
        let e = validate(&frame(), &item_int_of_float(&f)).unwrap_err();
        assert!(e.text.contains("param5"), "{}", e.text);
        // A takeoff without a position is flown where the vehicle is.
        let mut tk = item_float_of_int(&plan()[0]);
        (tk.x, tk.y) = (f32::NAN, f32::NAN);
        let n = validate(&frame(), &item_int_of_float(&tk)).unwrap();
        assert_eq!(n.north_east_m, None);
        assert_eq!(dbg_of(m.items()), dbg_of(&good), "old mission kept");

        // Fence and rally plans are not stored.
        let out = m.handle(GCS, &count(3), 1, 4.0);
        assert_eq!(acked(&out), Some(MavMissionResult::MAV_MISSION_UNSUPPORTED));
        assert_eq!(out[0].mission_type, 1);
        assert!(!m.uploading());
    }

    #[test]
    fn download_returns_what_was_uploaded_and_clear_all_clears() {
        let mut m = MissionProtocol::new(frame());
        let items = plan();
        upload(&mut m, &items, 0.0);
        let list = MavMessage::MISSION_REQUEST_LIST(Default::default());
        let out = m.handle(GCS, &list, 0, 1.0);
        let MavMessage::MISSION_COUNT(c) = &out[0].msg else {
            panic!("{out:?}")
        };
        assert_eq!(c.count, 4);
        assert_eq!((c.target_system, c.target_component), (255, 190));
        let mut got = Vec::new();
        for seq in 0..c.count {
            let req = MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq,
                target_system: 1,
                target_component: 1,
            });
            let out = m.handle(GCS, &req, 0, 1.0);
            let MavMessage::MISSION_ITEM_INT(it) = out[0].msg.clone() else {
                panic!("{out:?}")
            };
            got.push(it);
        }
        for (g, u) in got.iter().zip(&items) {
            assert_eq!(
                (g.seq, g.command, g.frame, g.x, g.y, g.z.to_bits()),
                (u.seq, u.command, u.frame, u.x, u.y, u.z.to_bits())
            );
            assert_eq!(g.target_system, 255);
        }
        assert_eq!(got[0].current, 1);
        let req = MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq: 9,
            ..Default::default()
        });
        assert_eq!(
            acked(&m.handle(GCS, &req, 0, 1.0)),
            Some(MavMissionResult::MAV_MISSION_INVALID_SEQUENCE)
        );
        m.handle(GCS, &MavMessage::MISSION_ACK(Default::default()), 0, 1.1);
        assert!(matches!(m.transfer, Transfer::Idle));

        let out = m.handle(
            GCS,
            &MavMessage::MISSION_CLEAR_ALL(Default::default()),
            0,
            2.0,
        );
        assert_eq!(acked(&out), Some(MavMissionResult::MAV_MISSION_ACCEPTED));
        assert!(m.is_empty());
        let out = m.handle(GCS, &list, 0, 3.0);
        let MavMessage::MISSION_COUNT(c) = &out[0].msg else {
            panic!()
        };
        assert_eq!(c.count, 0);
    }
}
