//! One mission item: what makes it valid, its conversion to the local
//! frame ([`NavItem`]), and the float MISSION_ITEM form some ground stations
//! speak. Also the item a ground station would upload, for the tests and
//! tools that fly the SITL's missions.

use mavlink::dialects::ardupilotmega::{
    MavCmd, MavFrame, MavMissionResult, MISSION_ITEM_DATA, MISSION_ITEM_INT_DATA,
};
use rowpilot_core::{GeoPoint, LocalFrame};

use super::{Altitude, ItemError, NavCommand, NavItem, DEFAULT_ACCEPTANCE_M};

/// A navigation item at (north, east) metres of `frame`, `alt_m` above
/// home, as a ground station uploads it: MISSION_ITEM_INT in
/// GLOBAL_RELATIVE_ALT with degE7 coordinates, no yaw (NaN param 4),
/// autocontinue, to system 1 component 1, the first item current. What the
/// tests and tools that fly the SITL's missions upload.
pub fn global_item(
    frame: &LocalFrame,
    seq: u16,
    command: MavCmd,
    ne: [f64; 2],
    alt_m: f32,
) -> MISSION_ITEM_INT_DATA {
    let g = frame.to_geo([ne[0], ne[1], 0.0]);
    MISSION_ITEM_INT_DATA {
        seq,
        command,
        x: (g.lat_deg * 1e7).round() as i32,
        y: (g.lon_deg * 1e7).round() as i32,
        z: alt_m,
        param4: f32::NAN,
        frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
        target_system: 1,
        target_component: 1,
        current: u8::from(seq == 0),
        autocontinue: 1,
        ..Default::default()
    }
}

/// Validates one item and converts it.
pub fn validate(frame: &LocalFrame, item: &MISSION_ITEM_INT_DATA) -> Result<NavItem, ItemError> {
    use MavFrame::{
        MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_INT, MAV_FRAME_GLOBAL_RELATIVE_ALT,
        MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    };
    let seq = item.seq;
    let err = |result, text: String| ItemError {
        result,
        text: format!("Mission item {seq}: {text}"),
    };
    let command = match item.command {
        MavCmd::MAV_CMD_NAV_WAYPOINT => NavCommand::Waypoint,
        MavCmd::MAV_CMD_NAV_TAKEOFF => NavCommand::Takeoff,
        MavCmd::MAV_CMD_NAV_LAND => NavCommand::Land,
        MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => NavCommand::ReturnToLaunch,
        other => {
            return Err(err(
                MavMissionResult::MAV_MISSION_UNSUPPORTED,
                format!("command {other:?} not supported"),
            ))
        }
    };
    let yaw_rad = item
        .param4
        .is_finite()
        .then(|| (item.param4 as f64).to_radians());
    let acceptance_m = if item.param2.is_finite() && item.param2 > 0.0 {
        item.param2 as f64
    } else {
        DEFAULT_ACCEPTANCE_M
    };
    let hold_s = if command == NavCommand::Waypoint && item.param1.is_finite() {
        (item.param1 as f64).max(0.0)
    } else {
        0.0
    };
    let mut nav = NavItem {
        seq,
        command,
        north_east_m: None,
        altitude: None,
        acceptance_m,
        hold_s,
        yaw_rad,
    };
    if command == NavCommand::ReturnToLaunch {
        return Ok(nav);
    }
    let relative = match item.frame {
        MAV_FRAME_GLOBAL | MAV_FRAME_GLOBAL_INT => false,
        MAV_FRAME_GLOBAL_RELATIVE_ALT | MAV_FRAME_GLOBAL_RELATIVE_ALT_INT => true,
        other => {
            return Err(err(
                MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME,
                format!("frame {other:?} not supported"),
            ))
        }
    };
    // Latitude and longitude, or "none given" (i32::MAX).
    let deg = |v: i32| {
        if v == i32::MAX {
            f64::NAN
        } else {
            v as f64 * 1e-7
        }
    };
    let (lat, lon) = (deg(item.x), deg(item.y));
    let position_optional = matches!(command, NavCommand::Takeoff | NavCommand::Land);
    if lat.is_nan() && lon.is_nan() && position_optional {
        // Flown where the vehicle is.
    } else {
        if !(lat.is_finite() && (-90.0..=90.0).contains(&lat)) {
            return Err(err(
                MavMissionResult::MAV_MISSION_INVALID,
                format!("invalid param5 (x, latitude) {lat}"),
            ));
        }
        if !(lon.is_finite() && (-180.0..=180.0).contains(&lon)) {
            return Err(err(
                MavMissionResult::MAV_MISSION_INVALID,
                format!("invalid param6 (y, longitude) {lon}"),
            ));
        }
        let origin = frame.origin();
        let p = GeoPoint {
            lat_deg: lat,
            lon_deg: lon,
            alt_m: origin.alt_m,
        };
        let [n, e, _] = frame.to_ned(&p);
        if !(n.is_finite() && e.is_finite()) || n.hypot(e) > 100_000.0 {
            return Err(err(
                MavMissionResult::MAV_MISSION_INVALID,
                format!("param5/param6 ({lat}, {lon}) over 100 km from the origin"),
            ));
        }
        nav.north_east_m = Some([n, e]);
    }
    if command != NavCommand::Land {
        let z = item.z as f64;
        if !z.is_finite() {
            return Err(err(
                MavMissionResult::MAV_MISSION_INVALID,
                format!("invalid param7 (z, altitude) {z}"),
            ));
        }
        nav.altitude = Some(if relative {
            Altitude::AboveHome(z)
        } else {
            Altitude::Amsl(z)
        });
    }
    Ok(nav)
}

/// A float MISSION_ITEM as MISSION_ITEM_INT: degrees to degE7, NaN (no
/// position) to `i32::MAX`.
pub(super) fn item_int_of_float(it: &MISSION_ITEM_DATA) -> MISSION_ITEM_INT_DATA {
    MISSION_ITEM_INT_DATA {
        param1: it.param1,
        param2: it.param2,
        param3: it.param3,
        param4: it.param4,
        x: deg_e7_or_none(it.x),
        y: deg_e7_or_none(it.y),
        z: it.z,
        seq: it.seq,
        command: it.command,
        target_system: it.target_system,
        target_component: it.target_component,
        frame: it.frame,
        current: it.current,
        autocontinue: it.autocontinue,
    }
}

pub(super) fn item_float_of_int(it: &MISSION_ITEM_INT_DATA) -> MISSION_ITEM_DATA {
    MISSION_ITEM_DATA {
        param1: it.param1,
        param2: it.param2,
        param3: it.param3,
        param4: it.param4,
        x: deg_of_e7(it.x),
        y: deg_of_e7(it.y),
        z: it.z,
        seq: it.seq,
        command: it.command,
        target_system: it.target_system,
        target_component: it.target_component,
        frame: it.frame,
        current: it.current,
        autocontinue: it.autocontinue,
    }
}

fn deg_e7_or_none(deg: f32) -> i32 {
    let e7 = (deg as f64 * 1e7).round();
    if e7.is_finite() && e7.abs() < i32::MAX as f64 {
        e7 as i32
    } else {
        i32::MAX
    }
}

fn deg_of_e7(e7: i32) -> f32 {
    if e7 == i32::MAX {
        f32::NAN
    } else {
        (e7 as f64 * 1e-7) as f32
    }
}
