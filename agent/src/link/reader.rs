//! The reader thread: receives every message, hands COMMAND_ACKs and
//! mission messages to whoever waits for them, and decodes the telemetry
//! into the shared [`super::VehicleView`], a vehicle time going back being a
//! reboot.

use super::*;

pub(super) fn read_loop(inner: &Inner, mission_tx: SyncSender<MavMessage>) {
    while !inner.stop.load(Ordering::Relaxed) {
        let got = if inner.blocking_recv {
            inner.conn.recv()
        } else {
            inner.conn.try_recv()
        };
        match got {
            Ok((header, msg)) => handle(inner, header, msg, &mission_tx),
            Err(MessageReadError::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(MessageReadError::Io(_)) => {
                // ICMP port unreachable from an earlier send, a serial
                // hiccup: count it, and do not spin on a dead port.
                lock(&inner.state).view.stats.io_errors += 1;
                std::thread::sleep(Duration::from_millis(10));
            }
            Err(_) => lock(&inner.state).view.stats.parse_errors += 1,
        }
    }
}

/// Whether `msg` is part of the mission protocol (routed to the transfer).
#[allow(deprecated)]
pub(super) fn is_mission_message(msg: &MavMessage) -> bool {
    matches!(
        msg,
        MavMessage::MISSION_COUNT(_)
            | MavMessage::MISSION_ITEM_INT(_)
            | MavMessage::MISSION_REQUEST_INT(_)
            | MavMessage::MISSION_REQUEST(_)
            | MavMessage::MISSION_ACK(_)
    )
}

pub(super) fn handle(
    inner: &Inner,
    header: MavHeader,
    msg: MavMessage,
    mission_tx: &SyncSender<MavMessage>,
) {
    let (sys, comp) = (header.system_id as u8, header.component_id);
    let mut st = lock(&inner.state);
    st.view.stats.received += 1;
    if let MavMessage::HEARTBEAT(hb) = &msg {
        // Only an autopilot's HEARTBEAT: not a GCS's, a camera's or ours.
        let from_autopilot = hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID
            && st.target_system.is_none_or(|t| t == sys)
            && st.target_component.is_none_or(|c| c == comp);
        if !from_autopilot {
            return;
        }
        st.target_system = Some(sys);
        st.target_component = Some(comp);
    }
    // Everything else only from the autopilot we talk to.
    if st.target_system != Some(sys) || st.target_component.is_some_and(|c| c != comp) {
        return;
    }
    if is_mission_message(&msg) {
        let to_us = msg
            .target_system_id()
            .zip(msg.target_component_id())
            .is_none_or(|(s, c)| {
                (s == 0 || s == inner.cfg.system_id) && (c == 0 || c == inner.cfg.component_id)
            });
        if to_us {
            // Full: nobody is transferring; drop rather than block telemetry.
            let _ = mission_tx.try_send(msg);
        }
    } else {
        st.view.streams.seen(msg.message_id(), Instant::now());
        update(&mut st, msg);
    }
    st.seq += 1;
    drop(st);
    inner.changed.notify_all();
}

pub(super) fn ms(t: u32) -> f64 {
    t as f64 / 1000.0
}

/// Folds one telemetry message into the state.
pub(super) fn update(st: &mut State, msg: MavMessage) {
    let v = &mut st.view;
    let mut time_ms = None;
    match msg {
        MavMessage::HEARTBEAT(hb) => {
            let kind = AutopilotKind::from_mav_autopilot(hb.autopilot as u8);
            let base = hb.base_mode.bits();
            v.heartbeat = Some(Heartbeat {
                kind,
                mode: FlightMode::decode(kind, base, hb.custom_mode),
                armed: base & mode::MAV_MODE_FLAG_SAFETY_ARMED != 0,
                system_status: hb.system_status,
                mav_type: hb.mavtype,
                base_mode: base,
                custom_mode: hb.custom_mode,
                system_id: st.target_system.unwrap_or(0),
                component_id: st.target_component.unwrap_or(0),
                received: Instant::now(),
            });
        }
        MavMessage::ATTITUDE(a) => {
            time_ms = Some(a.time_boot_ms);
            let att = Attitude {
                time_s: ms(a.time_boot_ms),
                roll_rad: a.roll as f64,
                pitch_rad: a.pitch as f64,
                yaw_rad: a.yaw as f64,
                rates_radps: [a.rollspeed as f64, a.pitchspeed as f64, a.yawspeed as f64],
            };
            v.attitude = Some(att);
            st.attitude.push(att);
        }
        MavMessage::LOCAL_POSITION_NED(p) => {
            time_ms = Some(p.time_boot_ms);
            v.local_position = Some(LocalPosition {
                time_s: ms(p.time_boot_ms),
                ned: [p.x as f64, p.y as f64, p.z as f64],
                vel: [p.vx as f64, p.vy as f64, p.vz as f64],
            });
        }
        MavMessage::GLOBAL_POSITION_INT(g) => {
            time_ms = Some(g.time_boot_ms);
            v.global_position = Some(GlobalPosition {
                time_s: ms(g.time_boot_ms),
                lat_deg: g.lat as f64 * 1e-7,
                lon_deg: g.lon as f64 * 1e-7,
                alt_m: g.alt as f64 / 1000.0,
                relative_alt_m: g.relative_alt as f64 / 1000.0,
                heading_deg: (g.hdg != u16::MAX).then(|| g.hdg as f64 / 100.0),
            });
        }
        MavMessage::HOME_POSITION(h) => {
            v.home = Some(Home {
                lat_deg: h.latitude as f64 * 1e-7,
                lon_deg: h.longitude as f64 * 1e-7,
                alt_m: h.altitude as f64 / 1000.0,
                ned: [h.x as f64, h.y as f64, h.z as f64],
            });
        }
        // Only the downward rangefinder gives height above the panels.
        MavMessage::DISTANCE_SENSOR(d)
            if d.orientation == MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270 =>
        {
            time_ms = Some(d.time_boot_ms);
            let in_range =
                d.current_distance >= d.min_distance && d.current_distance <= d.max_distance;
            v.distance_sensor = in_range.then(|| Rangefinder {
                time_s: ms(d.time_boot_ms),
                distance_m: d.current_distance as f64 / 100.0,
            });
        }
        MavMessage::SYS_STATUS(s) => {
            // PX4 reports its pre-arm checks as this sensor bit (what MAVSDK's
            // health.is_armable reads); an autopilot without it says nothing.
            let prearm = MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK;
            v.prearm_ok = s
                .onboard_control_sensors_present
                .contains(prearm)
                .then(|| s.onboard_control_sensors_health.contains(prearm));
            v.battery = Some(Battery {
                voltage_v: (s.voltage_battery != u16::MAX)
                    .then(|| s.voltage_battery as f64 / 1000.0),
                remaining_pct: (s.battery_remaining >= 0).then_some(s.battery_remaining as f64),
                current_a: (s.current_battery >= 0).then(|| s.current_battery as f64 / 100.0),
            });
        }
        MavMessage::BATTERY_STATUS(b) if b.id == 0 => {
            let cells: Vec<f64> = b
                .voltages
                .iter()
                .filter(|&&mv| mv != u16::MAX)
                .map(|&mv| mv as f64 / 1000.0)
                .collect();
            v.battery = Some(Battery {
                voltage_v: (!cells.is_empty()).then(|| cells.iter().sum()),
                remaining_pct: (b.battery_remaining >= 0).then_some(b.battery_remaining as f64),
                current_a: (b.current_battery >= 0).then(|| b.current_battery as f64 / 100.0),
            });
        }
        MavMessage::GPS_RAW_INT(g) => {
            v.gps = Some(Gps {
                fix_type: g.fix_type as u8,
                satellites: g.satellites_visible,
            });
        }
        MavMessage::EXTENDED_SYS_STATE(e) => v.landed_state = Some(e.landed_state),
        MavMessage::STATUSTEXT(s) => v.push_status_text(StatusText {
            severity: s.severity as u8,
            text: s
                .text
                .to_str()
                .unwrap_or("")
                .trim_end_matches('\0')
                .to_string(),
        }),
        MavMessage::MISSION_CURRENT(m) => v.mission_current = Some(m.seq),
        MavMessage::MISSION_ITEM_REACHED(m) => v.mission_reached = Some(m.seq),
        MavMessage::COMMAND_ACK(a) => {
            st.acks_received += 1;
            let n = st.acks_received;
            if st.acks.len() == ACKS_KEPT {
                st.acks.pop_front();
            }
            st.acks.push_back((n, a));
        }
        _ => {}
    }
    if let Some(t) = time_ms {
        let t = ms(t);
        if st
            .view
            .time_boot_s
            .is_some_and(|last| t < last - REBOOT_BACKSTEP_S)
        {
            rebooted(st);
        }
        st.view.time_boot_s = Some(t);
    }
}

/// The autopilot's clock went back: it rebooted. What belonged to the old
/// boot (home, positions, the EKF origin they are in, the pre-arm state)
/// is dropped, every stream is asked for again, and the boot is counted so
/// that the runner can tell.
pub(super) fn rebooted(st: &mut State) {
    let v = &mut st.view;
    v.boots += 1;
    v.home = None;
    v.local_position = None;
    v.global_position = None;
    v.distance_sensor = None;
    v.prearm_ok = None;
    v.landed_state = None;
    v.mission_current = None;
    v.mission_reached = None;
    v.streams.forget_answers();
    st.attitude = AttitudeHistory::new();
}
