//! AUTO.MISSION: the stored mission flown item by item with position
//! set-points, as PX4's navigator does (see the module documentation of
//! [`super`]).

use super::*;

impl Autopilot {
    /// MAV_CMD_MISSION_START, as PX4's commander: denied without a
    /// mission, else AUTO.MISSION from item `first` (when given) and arm.
    pub(super) fn mission_start(&mut self, sitl: &Sitl, first: f32) -> MavResult {
        let n = self.mission.nav_items().len();
        if n == 0 {
            self.say(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Mission start denied! No valid mission".into(),
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        if first.is_finite() && first >= 0.0 {
            if first as usize >= n {
                return MavResult::MAV_RESULT_DENIED;
            }
            self.mission.set_current(first as u16);
        } else if self.exec.finished {
            self.mission.set_current(0);
        }
        self.exec.finished = false;
        self.exec.started = false;
        let r = self.set_mode(sitl, FlightMode::Mission);
        if r != MavResult::MAV_RESULT_ACCEPTED {
            return r;
        }
        if !self.armed && self.arm(sitl, false) != MavResult::MAV_RESULT_ACCEPTED {
            self.say(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Mission start denied".into(),
            );
            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
        }
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// After a disarm: a finished mission restarts at item 0, as PX4
    /// resets it once landed and disarmed.
    pub(super) fn mission_after_disarm(&mut self) {
        if self.exec.finished {
            self.mission.set_current(0);
            self.exec.finished = false;
        }
        self.exec.started = false;
    }

    /// Sets up the current mission item from where the vehicle is.
    pub(super) fn begin_item(&mut self, sitl: &Sitl, now: f64) {
        let seq = self.mission.current();
        let Some(item) = self.mission.nav_items().get(seq as usize).copied() else {
            self.finish_mission(sitl, None);
            return;
        };
        self.exec.started = true;
        self.exec.item = Some(item);
        self.outgoing
            .push(MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA { seq }));
        let est = sitl.estimate();
        let here = est.position_ned_m;
        let origin_alt = sitl.scenario().plant.origin.alt_m;
        let goal_xy = item
            .north_east_m
            .map(|[n, e]| Vector2::new(n, e))
            .unwrap_or(here.xy());
        let goal_z = item
            .altitude
            .map(|a| a.down_m(self.home_ned_m.z, origin_alt))
            .unwrap_or(here.z);
        let current_yaw = est.attitude.euler_angles().2;
        let leg = goal_xy - here.xy();
        let towards = if leg.norm() > YAW_TO_WAYPOINT_MIN_M {
            leg.y.atan2(leg.x)
        } else {
            current_yaw
        };
        self.exec.yaw_rad = item.yaw_rad.unwrap_or(towards);
        match item.command {
            NavCommand::Takeoff => {
                // Never down in a takeoff.
                let z = goal_z.min(here.z);
                self.exec.goal_ned_m = Vector3::new(goal_xy.x, goal_xy.y, z);
                self.exec.target_ned_m = Vector3::new(here.x, here.y, z);
                self.exec.phase = MissionPhase::Climb;
                self.exec.yaw_rad = item.yaw_rad.unwrap_or(current_yaw);
            }
            NavCommand::Waypoint => {
                self.exec.goal_ned_m = Vector3::new(goal_xy.x, goal_xy.y, goal_z);
                if self.landed {
                    self.exec.target_ned_m = Vector3::new(here.x, here.y, goal_z.min(here.z));
                    self.exec.phase = MissionPhase::Climb;
                } else {
                    self.exec.target_ned_m = self.exec.goal_ned_m;
                    self.exec.phase = MissionPhase::Cruise;
                }
            }
            NavCommand::Land => {
                self.exec.goal_ned_m = Vector3::new(goal_xy.x, goal_xy.y, here.z);
                self.exec.target_ned_m = self.exec.goal_ned_m;
                self.exec.phase = if leg.norm() > item.acceptance_m && !self.landed {
                    MissionPhase::Cruise
                } else {
                    MissionPhase::Descend
                };
            }
            NavCommand::ReturnToLaunch => {
                self.item_reached(sitl, now, item);
                self.finish_mission(sitl, Some(item));
                if self.set_mode(sitl, FlightMode::Rtl) != MavResult::MAV_RESULT_ACCEPTED {
                    self.capture_hold(sitl);
                    self.mode = FlightMode::Hold;
                }
            }
        }
    }

    /// AUTO.MISSION's progress through the current item.
    pub(super) fn mission_transitions(&mut self, sitl: &Sitl, now: f64) {
        if self.exec.finished {
            return;
        }
        if !self.exec.started {
            self.begin_item(sitl, now);
            if self.mode != FlightMode::Mission || self.exec.finished {
                return;
            }
        }
        let Some(item) = self.exec.item else {
            return;
        };
        let est = sitl.estimate().position_ned_m;
        let target = self.exec.target_ned_m;
        match self.exec.phase {
            MissionPhase::Climb if (est.z - target.z).abs() < TAKEOFF_ACCEPT_M => {
                let goal = self.exec.goal_ned_m;
                let far = (goal.xy() - est.xy()).norm() > item.acceptance_m;
                if item.command == NavCommand::Takeoff && !far {
                    self.exec.target_ned_m = Vector3::new(est.x, est.y, target.z);
                    self.item_reached(sitl, now, item);
                } else {
                    self.exec.target_ned_m = goal;
                    self.exec.phase = MissionPhase::Cruise;
                    if item.yaw_rad.is_none() {
                        let leg = goal.xy() - est.xy();
                        if leg.norm() > YAW_TO_WAYPOINT_MIN_M {
                            self.exec.yaw_rad = leg.y.atan2(leg.x);
                        }
                    }
                }
            }
            MissionPhase::Cruise => {
                let horizontal = (target.xy() - est.xy()).norm();
                let vertical = (target.z - est.z).abs();
                if horizontal < item.acceptance_m && vertical < MISSION_ALT_ACCEPT_M {
                    if item.command == NavCommand::Land {
                        self.exec.phase = MissionPhase::Descend;
                    } else {
                        self.item_reached(sitl, now, item);
                    }
                }
            }
            MissionPhase::Descend if self.landed => self.item_reached(sitl, now, item),
            MissionPhase::Holding { until_s } if now + TIME_EPS_S >= until_s => {
                self.advance_mission(sitl, now, item);
            }
            _ => {}
        }
    }

    pub(super) fn item_reached(&mut self, sitl: &Sitl, now: f64, item: NavItem) {
        self.outgoing.push(MavMessage::MISSION_ITEM_REACHED(
            MISSION_ITEM_REACHED_DATA { seq: item.seq },
        ));
        if item.command == NavCommand::ReturnToLaunch {
            return;
        }
        if item.hold_s > 0.0 {
            self.exec.phase = MissionPhase::Holding {
                until_s: now + item.hold_s,
            };
        } else {
            self.advance_mission(sitl, now, item);
        }
    }

    pub(super) fn advance_mission(&mut self, sitl: &Sitl, now: f64, item: NavItem) {
        let next = item.seq as usize + 1;
        if next < self.mission.nav_items().len() {
            self.mission.set_current(next as u16);
            self.begin_item(sitl, now);
        } else {
            self.finish_mission(sitl, Some(item));
        }
    }

    /// The mission is over: landed after LAND it stays (and disarms); else
    /// Hold where it is, as PX4 loiters at the last waypoint.
    pub(super) fn finish_mission(&mut self, sitl: &Sitl, last: Option<NavItem>) {
        self.exec.finished = true;
        self.exec.started = true;
        match last.map(|i| i.command) {
            Some(NavCommand::Land) => {
                self.exec.phase = MissionPhase::Done;
                self.say(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "Mission finished, landed".into(),
                );
            }
            Some(NavCommand::ReturnToLaunch) => {
                self.exec.phase = MissionPhase::Done;
            }
            _ => {
                self.exec.phase = MissionPhase::Done;
                if self.landed {
                    self.capture_hold(sitl);
                } else {
                    self.hold_ned_m = self.exec.target_ned_m;
                    self.hold_yaw_rad = self.exec.yaw_rad;
                }
                self.mode = FlightMode::Hold;
                self.say(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "Mission finished, loitering: Hold".into(),
                );
            }
        }
    }
}
