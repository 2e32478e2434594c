//! OFFBOARD: the set-point stream from the companion computer, its rate
//! check (PX4 accepts the mode only with a stream of at least 2 Hz) and
//! its loss failsafe (Hold after `COM_OF_LOSS_T`).

use super::*;

/// An offboard set-point as SET_POSITION_TARGET_LOCAL_NED gives it, with
/// `type_mask` already applied: an ignored field is `None`. Accelerations
/// are not represented (PX4 ignores them in position/velocity control).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct OffboardTarget {
    /// Position per NED axis [m].
    pub position_ned_m: [Option<f64>; 3],
    /// Velocity per NED axis [m/s].
    pub velocity_ned_mps: [Option<f64>; 3],
    /// Heading [rad], from North clockwise.
    pub yaw_rad: Option<f64>,
    /// Heading rate [rad/s], used when `yaw_rad` is ignored.
    pub yaw_rate_radps: Option<f64>,
}

impl OffboardTarget {
    /// Go to `position_ned_m`, velocities and yaw ignored.
    pub fn position(position_ned_m: Vector3<f64>) -> Self {
        Self {
            position_ned_m: [
                Some(position_ned_m.x),
                Some(position_ned_m.y),
                Some(position_ned_m.z),
            ],
            ..Default::default()
        }
    }
}

impl Autopilot {
    /// Offboard set-points received in the last [`OFFBOARD_RATE_WINDOW_S`].
    pub fn offboard_rate_hz(&self, now_s: f64) -> f64 {
        let n = self
            .offboard_times_s
            .iter()
            .filter(|&&t| t > now_s - OFFBOARD_RATE_WINDOW_S + TIME_EPS_S)
            .count();
        n as f64 / OFFBOARD_RATE_WINDOW_S
    }

    /// Sim time of the last offboard set-point.
    pub fn offboard_last_s(&self) -> Option<f64> {
        self.offboard_last_s
    }

    /// Records one SET_POSITION_TARGET_LOCAL_NED (in MAV_FRAME_LOCAL_NED)
    /// received at the Sitl's time. It counts towards the stream rate in
    /// any mode and is flown in OFFBOARD.
    pub fn offboard_setpoint(&mut self, sitl: &Sitl, target: OffboardTarget) {
        let now = sitl.time_s();
        self.offboard_times_s.push_back(now);
        self.prune_offboard(now);
        self.offboard_last_s = Some(now);
        if target.yaw_rad.is_some() || target.yaw_rate_radps.is_none() {
            self.offboard_yaw_rad = None;
        }
        self.offboard_target = Some(target);
    }

    /// The offboard target as a controller set-point: an axis with a
    /// position flies to it; an axis with only a velocity tracks the current
    /// estimate with the velocity as feed-forward (so the position term is
    /// zero and the velocity is flown); an axis with neither stays where
    /// OFFBOARD was entered.
    pub(super) fn offboard_control(&mut self, sitl: &Sitl, fallback: Setpoint) -> Setpoint {
        let Some(t) = self.offboard_target else {
            return fallback;
        };
        let est = sitl.estimate();
        let mut pos = Vector3::zeros();
        let mut vel = Vector3::zeros();
        for k in 0..3 {
            pos[k] = match (t.position_ned_m[k], t.velocity_ned_mps[k]) {
                (Some(p), _) => p,
                (None, Some(_)) => est.position_ned_m[k],
                (None, None) => self.offboard_anchor_ned_m[k],
            };
            vel[k] = t.velocity_ned_mps[k].unwrap_or(0.0);
        }
        let yaw = match (t.yaw_rad, t.yaw_rate_radps) {
            (Some(y), _) => Some(y),
            (None, Some(rate)) => {
                let y = self
                    .offboard_yaw_rad
                    .get_or_insert_with(|| est.attitude.euler_angles().2);
                *y = wrap_pi(*y + rate * sitl.controller().dt_s());
                Some(*y)
            }
            (None, None) => None,
        };
        Setpoint {
            position_ned_m: Some(pos),
            velocity_ned_mps: Some(vel),
            yaw_rad: yaw,
        }
    }

    pub(super) fn offboard_stream_ok(&self, now: f64) -> bool {
        self.offboard_rate_hz(now) > OFFBOARD_MIN_RATE_HZ
            && self
                .offboard_last_s
                .is_some_and(|t| now - t <= self.p("COM_OF_LOSS_T"))
    }

    pub(super) fn prune_offboard(&mut self, now: f64) {
        while self
            .offboard_times_s
            .front()
            .is_some_and(|&t| t <= now - OFFBOARD_RATE_WINDOW_S + TIME_EPS_S)
        {
            self.offboard_times_s.pop_front();
        }
    }
}
