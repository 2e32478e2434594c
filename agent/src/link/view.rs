//! What the agent knows about the vehicle from its telemetry: the latest
//! value of each stream the link decodes ([`VehicleView`]), and a short
//! history of ATTITUDE by vehicle time ([`AttitudeHistory`]) so that an
//! image can be paired with the attitude at the instant it was taken, not
//! the one that happens to be latest when it is processed.
//!
//! All times here are vehicle boot time in seconds (`time_boot_ms`), so
//! that the guidance loop runs the same at any simulation speed; only
//! [`Heartbeat::received`] is wall clock, because link loss is a wall-clock
//! matter.

use std::collections::VecDeque;
use std::time::Instant;

use mavlink::dialects::ardupilotmega::{MavLandedState, MavState, MavType};
use rowpilot_core::angle::wrap_pi;

use super::mode::{AutopilotKind, FlightMode};
use super::streams::Streams;

/// The autopilot's latest HEARTBEAT, decoded.
#[derive(Debug, Clone, PartialEq)]
pub struct Heartbeat {
    /// The firmware, from HEARTBEAT.autopilot.
    pub kind: AutopilotKind,
    /// The flight mode, decoded for `kind`.
    pub mode: FlightMode,
    /// MAV_MODE_FLAG_SAFETY_ARMED.
    pub armed: bool,
    pub system_status: MavState,
    pub mav_type: MavType,
    /// The raw fields, for what [`FlightMode`] does not name.
    pub base_mode: u8,
    pub custom_mode: u32,
    /// Who sent it.
    pub system_id: u8,
    pub component_id: u8,
    /// When it arrived (wall clock: link loss is judged on it).
    pub received: Instant,
}

/// ATTITUDE at one instant of vehicle time.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Attitude {
    /// Vehicle boot time [s].
    pub time_s: f64,
    pub roll_rad: f64,
    pub pitch_rad: f64,
    /// From North, clockwise, in (-pi, pi].
    pub yaw_rad: f64,
    /// Body rates (roll, pitch, yaw) [rad/s].
    pub rates_radps: [f64; 3],
}

/// LOCAL_POSITION_NED.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LocalPosition {
    pub time_s: f64,
    /// Position in the autopilot's local NED frame [m].
    pub ned: [f64; 3],
    /// Velocity NED [m/s].
    pub vel: [f64; 3],
}

/// GLOBAL_POSITION_INT.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GlobalPosition {
    pub time_s: f64,
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Above mean sea level [m].
    pub alt_m: f64,
    /// Above home [m].
    pub relative_alt_m: f64,
    /// Heading from North, clockwise [deg]; `None` when the autopilot does
    /// not know it (UINT16_MAX on the wire).
    pub heading_deg: Option<f64>,
}

/// HOME_POSITION.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Home {
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// AMSL [m].
    pub alt_m: f64,
    /// Home in the local NED frame [m].
    pub ned: [f64; 3],
}

/// A downward DISTANCE_SENSOR reading within the sensor's range.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Rangefinder {
    pub time_s: f64,
    pub distance_m: f64,
}

/// The battery, from SYS_STATUS or BATTERY_STATUS (whichever came last).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Battery {
    /// `None` when the autopilot does not report it.
    pub voltage_v: Option<f64>,
    /// 0..100, `None` when unknown.
    pub remaining_pct: Option<f64>,
    pub current_a: Option<f64>,
}

/// GPS_RAW_INT.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Gps {
    /// GPS_FIX_TYPE (3 = 3D fix).
    pub fix_type: u8,
    pub satellites: u8,
}

/// One STATUSTEXT.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StatusText {
    /// MAV_SEVERITY (0 emergency .. 7 debug).
    pub severity: u8,
    pub text: String,
}

/// How many STATUSTEXTs the view keeps (oldest dropped first).
pub const STATUS_TEXTS_KEPT: usize = 32;

/// Counters of the receive side.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkStats {
    /// Messages decoded, from anyone.
    pub received: u64,
    /// Frames that failed to parse (bad CRC, unknown id, bad enum value),
    /// skipped.
    pub parse_errors: u64,
    /// Receive errors of the transport other than timeouts.
    pub io_errors: u64,
}

/// The latest of everything the link decodes. `None`: not received yet.
#[derive(Debug, Clone, Default)]
pub struct VehicleView {
    pub heartbeat: Option<Heartbeat>,
    /// Latest `time_boot_ms` seen in any message [s] (vehicle time).
    pub time_boot_s: Option<f64>,
    pub attitude: Option<Attitude>,
    pub local_position: Option<LocalPosition>,
    pub global_position: Option<GlobalPosition>,
    pub home: Option<Home>,
    /// Only while a downward (PITCH_270) DISTANCE_SENSOR reads in range;
    /// an out-of-range reading clears it.
    pub distance_sensor: Option<Rangefinder>,
    pub battery: Option<Battery>,
    pub gps: Option<Gps>,
    /// The last [`STATUS_TEXTS_KEPT`] STATUSTEXTs, oldest first.
    pub status_texts: VecDeque<StatusText>,
    /// The autopilot's pre-arm checks (SYS_STATUS PREARM_CHECK health),
    /// `None` when it does not report them.
    pub prearm_ok: Option<bool>,
    /// STATUSTEXTs received in all, so a reader can tell which are new.
    pub status_texts_total: u64,
    /// From EXTENDED_SYS_STATE, when the autopilot sends it.
    pub landed_state: Option<MavLandedState>,
    /// MISSION_CURRENT.seq.
    pub mission_current: Option<u16>,
    /// The last MISSION_ITEM_REACHED.seq.
    pub mission_reached: Option<u16>,
    /// Reboots of the autopilot seen (its vehicle time went back) since
    /// the link opened.
    pub boots: u64,
    /// What was asked of the autopilot's streams and what it answered.
    pub streams: Streams,
    pub stats: LinkStats,
}

impl VehicleView {
    pub(crate) fn push_status_text(&mut self, st: StatusText) {
        if self.status_texts.len() == STATUS_TEXTS_KEPT {
            self.status_texts.pop_front();
        }
        self.status_texts.push_back(st);
        self.status_texts_total += 1;
    }
}

/// How far back [`AttitudeHistory`] keeps samples [s of vehicle time].
pub const ATTITUDE_HISTORY_S: f64 = 2.0;
/// How far outside the samples, or from the nearest one across a gap,
/// [`AttitudeHistory::at`] still answers [s].
pub const ATTITUDE_NEAREST_S: f64 = 0.1;
/// Two samples further apart than this are not interpolated between (a
/// stream gap): only the nearest within [`ATTITUDE_NEAREST_S`] answers.
pub const ATTITUDE_MAX_GAP_S: f64 = 0.5;
/// A hard cap on samples, whatever the rate.
const ATTITUDE_MAX_SAMPLES: usize = 1024;

/// The last [`ATTITUDE_HISTORY_S`] of ATTITUDE, ordered by vehicle time.
#[derive(Debug, Clone, Default)]
pub struct AttitudeHistory {
    samples: VecDeque<Attitude>,
}

impl AttitudeHistory {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a sample. A time going back by more than the history (the
    /// vehicle rebooted) starts the history again; an older sample within
    /// it (reordered) is dropped, since UDP from one sender keeps order
    /// almost always and sorting on each insert is not worth it.
    pub fn push(&mut self, a: Attitude) {
        if let Some(last) = self.samples.back() {
            if a.time_s < last.time_s - ATTITUDE_HISTORY_S {
                self.samples.clear();
            } else if a.time_s <= last.time_s {
                return;
            }
        }
        self.samples.push_back(a);
        while let Some(first) = self.samples.front() {
            if first.time_s < a.time_s - ATTITUDE_HISTORY_S
                || self.samples.len() > ATTITUDE_MAX_SAMPLES
            {
                self.samples.pop_front();
            } else {
                break;
            }
        }
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The attitude at vehicle time `time_s`: linear interpolation between
    /// the samples around it (angles along the shorter way round), the
    /// nearest sample within [`ATTITUDE_NEAREST_S`] beyond either end or
    /// across a gap, `None` when nothing is that near.
    pub fn at(&self, time_s: f64) -> Option<Attitude> {
        let s = &self.samples;
        let near = |a: &Attitude| ((a.time_s - time_s).abs() <= ATTITUDE_NEAREST_S).then_some(*a);
        let first = s.front()?;
        let last = s.back()?;
        if time_s <= first.time_s {
            return near(first);
        }
        if time_s >= last.time_s {
            return near(last);
        }
        // First sample after time_s; 1..len since first < time_s < last.
        let k = s.partition_point(|a| a.time_s <= time_s);
        let (a, b) = (&s[k - 1], &s[k]);
        let span = b.time_s - a.time_s;
        if span > ATTITUDE_MAX_GAP_S {
            let nearest = if time_s - a.time_s <= b.time_s - time_s {
                a
            } else {
                b
            };
            return near(nearest);
        }
        let f = (time_s - a.time_s) / span;
        let ang = |x: f64, y: f64| wrap_pi(x + f * wrap_pi(y - x));
        let lin = |x: f64, y: f64| x + f * (y - x);
        Some(Attitude {
            time_s,
            roll_rad: ang(a.roll_rad, b.roll_rad),
            pitch_rad: ang(a.pitch_rad, b.pitch_rad),
            yaw_rad: ang(a.yaw_rad, b.yaw_rad),
            rates_radps: [
                lin(a.rates_radps[0], b.rates_radps[0]),
                lin(a.rates_radps[1], b.rates_radps[1]),
                lin(a.rates_radps[2], b.rates_radps[2]),
            ],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn att(t: f64, yaw_deg: f64) -> Attitude {
        Attitude {
            time_s: t,
            roll_rad: 0.1,
            pitch_rad: -0.2 * t,
            yaw_rad: wrap_pi(yaw_deg.to_radians()),
            rates_radps: [0.0, 0.0, t],
        }
    }

    #[test]
    fn interpolates_between_samples_and_across_the_yaw_wrap() {
        let mut h = AttitudeHistory::new();
        h.push(att(10.0, 170.0));
        h.push(att(10.1, -170.0));
        let a = h.at(10.025).unwrap();
        // A quarter of the 20 degree step through 180, not the long way.
        assert!((a.yaw_rad.to_degrees() - 175.0).abs() < 1e-9, "{a:?}");
        assert!((a.pitch_rad - (-2.005)).abs() < 1e-9);
        assert!((a.rates_radps[2] - 10.025).abs() < 1e-9);
        let a = h.at(10.075).unwrap();
        assert!((a.yaw_rad.to_degrees() - (-175.0)).abs() < 1e-9, "{a:?}");
    }

    #[test]
    fn ends_answer_the_nearest_within_a_tenth_of_a_second() {
        let mut h = AttitudeHistory::new();
        assert_eq!(h.at(1.0), None);
        h.push(att(1.0, 10.0));
        h.push(att(1.02, 12.0));
        assert_eq!(h.at(0.95).unwrap().time_s, 1.0);
        assert_eq!(h.at(1.1).unwrap().time_s, 1.02);
        assert_eq!(h.at(0.85), None);
        assert_eq!(h.at(1.2), None);
        // A gap is not interpolated across.
        h.push(att(3.0, 50.0));
        assert_eq!(h.at(2.0), None);
        assert_eq!(h.at(2.95).unwrap().time_s, 3.0);
    }

    #[test]
    fn keeps_two_seconds_and_restarts_on_reboot() {
        let mut h = AttitudeHistory::new();
        for k in 0..500 {
            h.push(att(k as f64 * 0.02, 0.0));
        }
        assert!(h.len() <= 101 && h.len() >= 100, "{}", h.len());
        assert_eq!(h.at(5.0), None);
        h.push(att(9.97, 0.0)); // older than the last: dropped
        assert!(h.at(9.98).is_some());
        h.push(att(0.5, 0.0)); // the vehicle rebooted
        assert_eq!(h.len(), 1);
    }
}
