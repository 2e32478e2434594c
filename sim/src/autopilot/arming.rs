//! Arming and disarming (with their checks), take-off, and the land
//! detector that disarms a landed vehicle, as PX4's commander does.

use super::*;

impl Autopilot {
    pub(super) fn arm(&mut self, sitl: &Sitl, force: bool) -> MavResult {
        if self.armed {
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        if !force && !self.gnss_ok(sitl) {
            self.say(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Arming denied: no valid GNSS fix yet".into(),
            );
            // PX4's commander answers a refused arming transition so.
            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
        }
        if !force && self.mode == FlightMode::Offboard && !self.offboard_stream_ok(sitl.time_s()) {
            self.say(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Arming denied: no offboard set-points".into(),
            );
            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
        }
        let est = sitl.estimate();
        let now = sitl.time_s();
        self.armed = true;
        self.ever_armed = true;
        self.armed_at_s = now;
        self.flown_since_arming = false;
        if self.landed {
            self.home_ned_m = est.position_ned_m;
        }
        // A mission starts (again) from where the vehicle is now.
        self.exec.started = false;
        self.say(MavSeverity::MAV_SEVERITY_INFO, "Armed".into());
        MavResult::MAV_RESULT_ACCEPTED
    }

    pub(super) fn disarm(&mut self, _sitl: &Sitl, force: bool) -> MavResult {
        if !self.armed {
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        if !self.landed && !force {
            self.say(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Disarming denied: not landed".into(),
            );
            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
        }
        self.armed = false;
        self.mission_after_disarm();
        self.say(MavSeverity::MAV_SEVERITY_INFO, "Disarmed".into());
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// AUTO.TAKEOFF to `rel_alt_m` above home (MIS_TAKEOFF_ALT when `None`
    /// or below 1 m, as an AMSL altitude under home would be).
    pub(super) fn takeoff(
        &mut self,
        sitl: &Sitl,
        rel_alt_m: Option<f64>,
        yaw_rad: Option<f64>,
    ) -> MavResult {
        if !self.armed {
            self.say(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Takeoff denied: disarmed".into(),
            );
            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
        }
        let alt = match rel_alt_m {
            Some(a) if a >= 1.0 => a,
            Some(_) => {
                self.say(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "Takeoff altitude below home: using MIS_TAKEOFF_ALT".into(),
                );
                self.p("MIS_TAKEOFF_ALT")
            }
            None => self.p("MIS_TAKEOFF_ALT"),
        };
        let est = sitl.estimate();
        let target_z = (self.home_ned_m.z - alt).min(est.position_ned_m.z);
        self.takeoff_ned_m = Vector3::new(est.position_ned_m.x, est.position_ned_m.y, target_z);
        self.hold_yaw_rad = yaw_rad.unwrap_or_else(|| est.attitude.euler_angles().2);
        self.mode = FlightMode::Takeoff;
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// PX4's land detector, with the height above ground a range finder
    /// would give (the Sitl's ground is z = 0): landed after
    /// [`LAND_DETECT_S`] still on the ground, airborne once above
    /// [`AIRBORNE_HEIGHT_M`]. The hysteresis matters: at minimum thrust the
    /// controller's integrators (which the Sitl does not let us reset) can
    /// lift the thrust to about the weight, and the ground contact flickers.
    pub(super) fn land_detector(&mut self, sitl: &Sitl, now: f64) {
        let s = sitl.state();
        let height = -s.position_ned_m.z;
        let still = s.velocity_ned_mps.norm() < LAND_MAX_SPEED_MPS;
        if height < LAND_HEIGHT_M && still {
            let since = *self.ground_since_s.get_or_insert(now);
            if !self.landed && now - since + TIME_EPS_S >= LAND_DETECT_S {
                self.landed = true;
                self.landed_at_s = now;
                self.say(MavSeverity::MAV_SEVERITY_INFO, "Landing detected".into());
            }
        } else {
            self.ground_since_s = None;
        }
        if self.landed && height > AIRBORNE_HEIGHT_M {
            self.landed = false;
            if self.armed {
                self.flown_since_arming = true;
            }
        }
    }

    pub(super) fn auto_disarm(&mut self, now: f64) {
        if !(self.armed && self.landed) {
            return;
        }
        let since = self.landed_at_s.max(self.armed_at_s);
        let (limit, why) = if self.flown_since_arming {
            (self.p("COM_DISARM_LAND"), "landed")
        } else {
            (self.p("COM_DISARM_PRFLT"), "no takeoff")
        };
        if limit > 0.0 && now - since + TIME_EPS_S >= limit {
            self.armed = false;
            self.mission_after_disarm();
            self.say(
                MavSeverity::MAV_SEVERITY_INFO,
                format!("Disarmed by auto disarm ({why})"),
            );
        }
    }
}
