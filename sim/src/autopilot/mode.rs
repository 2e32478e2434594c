//! The flight modes the SITL implements, in PX4's encoding
//! (`px4_custom_mode`: main mode and AUTO sub mode) and names.

use super::*;

/// The flight modes the SITL implements, with PX4's names in the docs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FlightMode {
    /// MANUAL (no sticks here: holds position).
    Manual,
    /// POSCTL (no sticks here: holds position).
    Posctl,
    /// AUTO.LOITER, shown as "Hold".
    Hold,
    /// AUTO.TAKEOFF.
    Takeoff,
    /// AUTO.LAND.
    Land,
    /// AUTO.RTL.
    Rtl,
    /// OFFBOARD.
    Offboard,
    /// AUTO.MISSION.
    Mission,
}

impl FlightMode {
    /// PX4's (main mode, sub mode).
    pub fn px4_main_sub(self) -> (u8, u8) {
        match self {
            FlightMode::Manual => (px4_main::MANUAL, 0),
            FlightMode::Posctl => (px4_main::POSCTL, 0),
            FlightMode::Hold => (px4_main::AUTO, px4_auto::LOITER),
            FlightMode::Takeoff => (px4_main::AUTO, px4_auto::TAKEOFF),
            FlightMode::Land => (px4_main::AUTO, px4_auto::LAND),
            FlightMode::Rtl => (px4_main::AUTO, px4_auto::RTL),
            FlightMode::Offboard => (px4_main::OFFBOARD, 0),
            FlightMode::Mission => (px4_main::AUTO, px4_auto::MISSION),
        }
    }

    /// HEARTBEAT `custom_mode`: PX4's `px4_custom_mode` union, main mode in
    /// byte 2 and sub mode in byte 3.
    pub fn custom_mode(self) -> u32 {
        let (main, sub) = self.px4_main_sub();
        ((main as u32) << 16) | ((sub as u32) << 24)
    }

    /// The mode of a HEARTBEAT `custom_mode`, if the SITL implements it.
    pub fn from_custom_mode(custom_mode: u32) -> Option<Self> {
        Self::from_px4((custom_mode >> 16) as u8, (custom_mode >> 24) as u8)
    }

    /// The mode of PX4's (main, sub), if the SITL implements it.
    pub fn from_px4(main: u8, sub: u8) -> Option<Self> {
        match (main, sub) {
            (px4_main::MANUAL, _) => Some(FlightMode::Manual),
            (px4_main::POSCTL, 0) => Some(FlightMode::Posctl),
            (px4_main::AUTO, px4_auto::LOITER) => Some(FlightMode::Hold),
            (px4_main::AUTO, px4_auto::TAKEOFF) => Some(FlightMode::Takeoff),
            (px4_main::AUTO, px4_auto::LAND) => Some(FlightMode::Land),
            (px4_main::AUTO, px4_auto::RTL) => Some(FlightMode::Rtl),
            (px4_main::AUTO, px4_auto::MISSION) => Some(FlightMode::Mission),
            (px4_main::OFFBOARD, _) => Some(FlightMode::Offboard),
            _ => None,
        }
    }

    /// HEARTBEAT `base_mode` flags of this mode, as PX4's commander sets
    /// them (the armed flag is added by the caller).
    pub fn base_mode(self) -> MavModeFlag {
        let guided = MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | match self {
                FlightMode::Manual => MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,
                FlightMode::Posctl => MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | guided,
                _ => MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED | guided,
            }
    }

    /// PX4's user-facing name.
    pub fn name(self) -> &'static str {
        match self {
            FlightMode::Manual => "Manual",
            FlightMode::Posctl => "Position",
            FlightMode::Hold => "Hold",
            FlightMode::Takeoff => "Takeoff",
            FlightMode::Land => "Land",
            FlightMode::Rtl => "Return",
            FlightMode::Offboard => "Offboard",
            FlightMode::Mission => "Mission",
        }
    }
}
