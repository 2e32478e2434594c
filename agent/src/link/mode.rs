//! Which autopilot is on the other end and how its flight modes are
//! spelt on the wire. PX4 packs (main mode, sub mode) into HEARTBEAT's
//! `custom_mode` (main in byte 2, sub in byte 3); ArduPilot Copter puts its
//! mode number there. The rest of the agent speaks [`FlightMode`] and never
//! sees either encoding.

/// The autopilot firmware, from HEARTBEAT.autopilot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum AutopilotKind {
    /// MAV_AUTOPILOT_PX4 (12).
    Px4,
    /// MAV_AUTOPILOT_ARDUPILOTMEGA (3); modes as ArduPilot Copter's.
    ArduPilot,
    /// Any other MAV_AUTOPILOT value.
    Other(u8),
}

impl AutopilotKind {
    /// The kind of a HEARTBEAT.autopilot value.
    pub fn from_mav_autopilot(autopilot: u8) -> Self {
        match autopilot {
            MAV_AUTOPILOT_PX4 => AutopilotKind::Px4,
            MAV_AUTOPILOT_ARDUPILOTMEGA => AutopilotKind::ArduPilot,
            other => AutopilotKind::Other(other),
        }
    }
}

/// MAV_AUTOPILOT values the link tells apart.
pub const MAV_AUTOPILOT_ARDUPILOTMEGA: u8 = 3;
pub const MAV_AUTOPILOT_PX4: u8 = 12;

/// MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: `custom_mode` is meaningful.
pub const MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: u8 = 1;
/// MAV_MODE_FLAG_SAFETY_ARMED.
pub const MAV_MODE_FLAG_SAFETY_ARMED: u8 = 128;

/// PX4's main modes (`px4_custom_mode.h`).
mod px4_main {
    pub const MANUAL: u8 = 1;
    pub const ALTCTL: u8 = 2;
    pub const POSCTL: u8 = 3;
    pub const AUTO: u8 = 4;
    pub const OFFBOARD: u8 = 6;
    pub const STABILIZED: u8 = 7;
}

/// PX4's AUTO sub modes.
mod px4_auto {
    pub const TAKEOFF: u8 = 2;
    pub const LOITER: u8 = 3;
    pub const MISSION: u8 = 4;
    pub const RTL: u8 = 5;
    pub const LAND: u8 = 6;
}

/// ArduPilot Copter's mode numbers (`mode.h`).
mod copter {
    pub const STABILIZE: u32 = 0;
    pub const ALT_HOLD: u32 = 2;
    pub const AUTO: u32 = 3;
    pub const GUIDED: u32 = 4;
    pub const LOITER: u32 = 5;
    pub const RTL: u32 = 6;
    pub const LAND: u32 = 9;
    pub const POSHOLD: u32 = 16;
}

/// A flight mode in the agent's terms; each autopilot has its own number
/// for it, or none.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FlightMode {
    /// PX4 MANUAL (ArduPilot Copter has none).
    Manual,
    /// PX4 STABILIZED, ArduPilot STABILIZE.
    Stabilized,
    /// PX4 ALTCTL, ArduPilot ALT_HOLD.
    Altitude,
    /// PX4 POSCTL, ArduPilot POSHOLD.
    Position,
    /// PX4 OFFBOARD, ArduPilot GUIDED: the agent's set-points fly.
    Offboard,
    /// PX4 AUTO.LOITER, ArduPilot LOITER.
    Hold,
    /// PX4 AUTO.MISSION, ArduPilot AUTO.
    Mission,
    /// PX4 AUTO.TAKEOFF (ArduPilot takes off in GUIDED with NAV_TAKEOFF).
    Takeoff,
    /// PX4 AUTO.LAND, ArduPilot LAND.
    Land,
    /// PX4 AUTO.RTL, ArduPilot RTL.
    Rtl,
    /// A mode this enum does not name: the HEARTBEAT's `custom_mode`.
    Other(u32),
}

fn px4_custom(main: u8, sub: u8) -> u32 {
    ((main as u32) << 16) | ((sub as u32) << 24)
}

impl FlightMode {
    /// `(base_mode, custom_mode)` for MAV_CMD_DO_SET_MODE / HEARTBEAT on
    /// `kind`, `None` when that autopilot has no such mode (or the kind is
    /// unknown, whose numbers we cannot guess). `Other(n)` passes `n`
    /// through.
    pub fn encode(self, kind: AutopilotKind) -> Option<(u8, u32)> {
        use FlightMode as F;
        let custom = match kind {
            AutopilotKind::Px4 => match self {
                F::Manual => px4_custom(px4_main::MANUAL, 0),
                F::Stabilized => px4_custom(px4_main::STABILIZED, 0),
                F::Altitude => px4_custom(px4_main::ALTCTL, 0),
                F::Position => px4_custom(px4_main::POSCTL, 0),
                F::Offboard => px4_custom(px4_main::OFFBOARD, 0),
                F::Hold => px4_custom(px4_main::AUTO, px4_auto::LOITER),
                F::Mission => px4_custom(px4_main::AUTO, px4_auto::MISSION),
                F::Takeoff => px4_custom(px4_main::AUTO, px4_auto::TAKEOFF),
                F::Land => px4_custom(px4_main::AUTO, px4_auto::LAND),
                F::Rtl => px4_custom(px4_main::AUTO, px4_auto::RTL),
                F::Other(n) => n,
            },
            AutopilotKind::ArduPilot => match self {
                F::Manual | F::Takeoff => return None,
                F::Stabilized => copter::STABILIZE,
                F::Altitude => copter::ALT_HOLD,
                F::Position => copter::POSHOLD,
                F::Offboard => copter::GUIDED,
                F::Hold => copter::LOITER,
                F::Mission => copter::AUTO,
                F::Land => copter::LAND,
                F::Rtl => copter::RTL,
                F::Other(n) => n,
            },
            AutopilotKind::Other(_) => return None,
        };
        Some((MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom))
    }

    /// The mode a HEARTBEAT of `kind` reports. Without the custom-mode
    /// flag the autopilot is not using custom modes: `Other(custom_mode)`.
    pub fn decode(kind: AutopilotKind, base_mode: u8, custom_mode: u32) -> FlightMode {
        use FlightMode as F;
        if base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED == 0 {
            return F::Other(custom_mode);
        }
        match kind {
            AutopilotKind::Px4 => {
                let (main, sub) = ((custom_mode >> 16) as u8, (custom_mode >> 24) as u8);
                match (main, sub) {
                    (px4_main::MANUAL, _) => F::Manual,
                    (px4_main::STABILIZED, _) => F::Stabilized,
                    (px4_main::ALTCTL, _) => F::Altitude,
                    (px4_main::POSCTL, _) => F::Position,
                    (px4_main::OFFBOARD, _) => F::Offboard,
                    (px4_main::AUTO, px4_auto::LOITER) => F::Hold,
                    (px4_main::AUTO, px4_auto::MISSION) => F::Mission,
                    (px4_main::AUTO, px4_auto::TAKEOFF) => F::Takeoff,
                    (px4_main::AUTO, px4_auto::LAND) => F::Land,
                    (px4_main::AUTO, px4_auto::RTL) => F::Rtl,
                    _ => F::Other(custom_mode),
                }
            }
            AutopilotKind::ArduPilot => match custom_mode {
                copter::STABILIZE => F::Stabilized,
                copter::ALT_HOLD => F::Altitude,
                copter::POSHOLD => F::Position,
                copter::GUIDED => F::Offboard,
                copter::LOITER => F::Hold,
                copter::AUTO => F::Mission,
                copter::LAND => F::Land,
                copter::RTL => F::Rtl,
                n => F::Other(n),
            },
            AutopilotKind::Other(_) => F::Other(custom_mode),
        }
    }

    /// The autopilot's own name of the mode ("OFFBOARD", "AUTO.LOITER",
    /// "GUIDED", ...), for logs and the operator.
    pub fn name(self, kind: AutopilotKind) -> String {
        use FlightMode as F;
        let s = match (kind, self) {
            (_, F::Other(n)) => return format!("custom mode {n:#x}"),
            (AutopilotKind::ArduPilot, F::Manual) => "MANUAL (none on Copter)",
            (AutopilotKind::ArduPilot, F::Takeoff) => "TAKEOFF (GUIDED on Copter)",
            (AutopilotKind::ArduPilot, F::Stabilized) => "STABILIZE",
            (AutopilotKind::ArduPilot, F::Altitude) => "ALT_HOLD",
            (AutopilotKind::ArduPilot, F::Position) => "POSHOLD",
            (AutopilotKind::ArduPilot, F::Offboard) => "GUIDED",
            (AutopilotKind::ArduPilot, F::Hold) => "LOITER",
            (AutopilotKind::ArduPilot, F::Mission) => "AUTO",
            (AutopilotKind::ArduPilot, F::Land) => "LAND",
            (AutopilotKind::ArduPilot, F::Rtl) => "RTL",
            // PX4's names, also used for an unknown autopilot.
            (_, F::Manual) => "MANUAL",
            (_, F::Stabilized) => "STABILIZED",
            (_, F::Altitude) => "ALTCTL",
            (_, F::Position) => "POSCTL",
            (_, F::Offboard) => "OFFBOARD",
            (_, F::Hold) => "AUTO.LOITER",
            (_, F::Mission) => "AUTO.MISSION",
            (_, F::Takeoff) => "AUTO.TAKEOFF",
            (_, F::Land) => "AUTO.LAND",
            (_, F::Rtl) => "AUTO.RTL",
        };
        s.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use AutopilotKind::{ArduPilot, Px4};

    #[test]
    fn px4_custom_modes_are_main_in_byte_2_and_sub_in_byte_3() {
        let c = |m: FlightMode| m.encode(Px4).unwrap();
        assert_eq!(c(FlightMode::Offboard), (1, 0x0006_0000));
        assert_eq!(c(FlightMode::Hold), (1, 0x0304_0000));
        assert_eq!(c(FlightMode::Mission), (1, 0x0404_0000));
        assert_eq!(c(FlightMode::Rtl), (1, 0x0504_0000));
        assert_eq!(c(FlightMode::Land), (1, 0x0604_0000));
        assert_eq!(c(FlightMode::Takeoff), (1, 0x0204_0000));
        assert_eq!(c(FlightMode::Position), (1, 0x0003_0000));
    }

    #[test]
    fn ardupilot_modes_are_copter_numbers() {
        let c = |m: FlightMode| m.encode(ArduPilot).map(|e| e.1);
        assert_eq!(c(FlightMode::Offboard), Some(4));
        assert_eq!(c(FlightMode::Mission), Some(3));
        assert_eq!(c(FlightMode::Rtl), Some(6));
        assert_eq!(c(FlightMode::Land), Some(9));
        assert_eq!(c(FlightMode::Hold), Some(5));
        assert_eq!(c(FlightMode::Altitude), Some(2));
        assert_eq!(c(FlightMode::Position), Some(16));
        assert_eq!(c(FlightMode::Stabilized), Some(0));
        assert_eq!(c(FlightMode::Takeoff), None);
        assert_eq!(FlightMode::Offboard.encode(AutopilotKind::Other(8)), None);
    }

    #[test]
    fn decode_inverts_encode_and_keeps_unknown_numbers() {
        use FlightMode as F;
        let all = [
            F::Manual,
            F::Stabilized,
            F::Altitude,
            F::Position,
            F::Offboard,
            F::Hold,
            F::Mission,
            F::Takeoff,
            F::Land,
            F::Rtl,
        ];
        for kind in [Px4, ArduPilot] {
            for m in all {
                if let Some((base, custom)) = m.encode(kind) {
                    assert_eq!(F::decode(kind, base, custom), m, "{kind:?} {m:?}");
                }
            }
        }
        assert_eq!(F::decode(ArduPilot, 1, 17), F::Other(17));
        assert_eq!(F::decode(Px4, 1, 0x0104_0000), F::Other(0x0104_0000));
        // No custom-mode flag: the number means nothing to us.
        assert_eq!(F::decode(ArduPilot, 0, 4), F::Other(4));
    }

    #[test]
    fn names_are_the_autopilots_own() {
        assert_eq!(FlightMode::Offboard.name(Px4), "OFFBOARD");
        assert_eq!(FlightMode::Hold.name(Px4), "AUTO.LOITER");
        assert_eq!(FlightMode::Offboard.name(ArduPilot), "GUIDED");
        assert_eq!(FlightMode::Mission.name(ArduPilot), "AUTO");
        assert_eq!(AutopilotKind::from_mav_autopilot(12), Px4);
        assert_eq!(AutopilotKind::from_mav_autopilot(3), ArduPilot);
        assert_eq!(
            AutopilotKind::from_mav_autopilot(0),
            AutopilotKind::Other(0)
        );
    }
}
