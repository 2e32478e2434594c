//! The set-point the agent streams: [`PositionTarget`] (position, yaw and
//! velocity feed-forward in the autopilot's local NED), its type mask, and
//! [`Link::send_position_target`].

use super::*;

/// Type-mask bits of SET_POSITION_TARGET_LOCAL_NED; each set bit means
/// "ignore this field".
pub mod type_mask {
    pub const X: u16 = 1;
    pub const Y: u16 = 2;
    pub const Z: u16 = 4;
    pub const VX: u16 = 8;
    pub const VY: u16 = 16;
    pub const VZ: u16 = 32;
    pub const AX: u16 = 64;
    pub const AY: u16 = 128;
    pub const AZ: u16 = 256;
    pub const YAW: u16 = 1024;
    pub const YAW_RATE: u16 = 2048;
    /// Position + yaw: 0b0000_1001_1111_1000 = 2552. PX4 OFFBOARD and
    /// ArduPilot Copter GUIDED both fly the yaw given here.
    pub const POSITION_YAW: u16 = VX | VY | VZ | AX | AY | AZ | YAW_RATE;
    /// Position only: 0b1101_1111_1000 = 3576 (the autopilot keeps its own
    /// yaw rule; ArduPilot then turns to its default heading).
    pub const POSITION: u16 = POSITION_YAW | YAW;
    /// Position, velocity feed-forward and yaw: 0b1001_1100_0000 = 2496.
    pub const POSITION_VELOCITY_YAW: u16 = AX | AY | AZ | YAW_RATE;
}

/// A local NED set-point for Offboard / GUIDED.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PositionTarget {
    /// Position in the autopilot's local NED frame [m].
    pub ned: [f64; 3],
    /// Heading from North, clockwise [rad]; `None` keeps the current one.
    pub yaw_rad: Option<f64>,
    /// Velocity feed-forward NED [m/s]: the autopilot adds it to what its
    /// position loop asks, so a moving set-point is flown at its speed
    /// rather than chased.
    pub velocity_ned: Option<[f64; 3]>,
}

impl PositionTarget {
    /// The type mask of this set-point; the same for PX4 and ArduPilot,
    /// which both honour position, velocity and yaw in
    /// SET_POSITION_TARGET_LOCAL_NED.
    pub fn type_mask(&self) -> u16 {
        use type_mask as m;
        let mut mask = m::POSITION_YAW;
        if self.velocity_ned.is_some() {
            mask &= !(m::VX | m::VY | m::VZ);
        }
        if self.yaw_rad.is_none() {
            mask |= m::YAW;
        }
        mask
    }
}

impl Link {
    /// Sends one SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED,
    /// stamped with the latest vehicle time): position and yaw, and the
    /// velocity feed-forward when given. PX4 and ArduPilot Copter take the
    /// same message and mask; a yaw sent any other way (CONDITION_YAW)
    /// would be overridden by the next set-point on ArduPilot.
    pub fn send_position_target(&self, t: &PositionTarget) -> Result<(), LinkError> {
        let finite = t.ned.iter().all(|v| v.is_finite())
            && t.yaw_rad.is_none_or(f64::is_finite)
            && t.velocity_ned
                .is_none_or(|v| v.iter().all(|x| x.is_finite()));
        if !finite {
            return Err(LinkError::InvalidArgument {
                name: "position target",
                problem: format!("not finite: {t:?}"),
            });
        }
        let (time_ms, (sys, comp)) = {
            let st = lock(&self.inner.state);
            let time_ms = st
                .view
                .time_boot_s
                .map_or(0, |s| (s * 1000.0).round() as u32);
            (time_ms, target_of(&st)?)
        };
        let v = t.velocity_ned.unwrap_or([0.0; 3]);
        let msg = MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: time_ms,
            x: t.ned[0] as f32,
            y: t.ned[1] as f32,
            z: t.ned[2] as f32,
            vx: v[0] as f32,
            vy: v[1] as f32,
            vz: v[2] as f32,
            yaw: t.yaw_rad.unwrap_or(0.0) as f32,
            type_mask: PositionTargetTypemask::from_bits_truncate(t.type_mask()),
            target_system: sys,
            target_component: comp,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            ..Default::default()
        });
        self.send("SET_POSITION_TARGET_LOCAL_NED", &msg)
    }
}
