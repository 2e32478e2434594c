//! The telemetry the agent asks the autopilot for, and what it answered.
//!
//! An autopilot does not stream everything on every channel by itself:
//! ArduPilot sends nothing but HEARTBEAT on a fresh channel until a peer
//! asks, and PX4's onboard instance streams a fixed set at fixed rates.
//! So the link asks, with MAV_CMD_SET_MESSAGE_INTERVAL, for each message of
//! [`NEEDED`] at the rate the agent needs it, and HOME_POSITION at once
//! with MAV_CMD_REQUEST_MESSAGE (ArduPilot sends it only when home changes).
//! It asks again after the autopilot rebooted, and for any message that
//! stops arriving. What the autopilot answered for each ([`StreamStatus`])
//! is kept in the view, so that the agent can say what it waits for.

use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::MavResult;

/// One message the agent wants, and how often.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamRequest {
    pub id: u32,
    pub name: &'static str,
    /// Vehicle-time rate asked for [Hz].
    pub rate_hz: f64,
    /// The agent cannot fly without it.
    pub required: bool,
}

const fn req(id: u32, name: &'static str, rate_hz: f64, required: bool) -> StreamRequest {
    StreamRequest {
        id,
        name,
        rate_hz,
        required,
    }
}

/// What the agent asks for. ATTITUDE at 50 Hz: the vision pairs each frame
/// with the attitude at its exposure, interpolated; LOCAL_POSITION_NED at
/// 30 Hz: the control loop ticks on it at the 20 Hz set-point rate.
pub const NEEDED: [StreamRequest; 9] = [
    req(30, "ATTITUDE", 50.0, true),
    req(32, "LOCAL_POSITION_NED", 30.0, true),
    req(33, "GLOBAL_POSITION_INT", 10.0, true),
    req(242, "HOME_POSITION", 0.5, true),
    req(1, "SYS_STATUS", 2.0, false),
    req(24, "GPS_RAW_INT", 2.0, false),
    req(245, "EXTENDED_SYS_STATE", 2.0, false),
    req(147, "BATTERY_STATUS", 1.0, false),
    req(132, "DISTANCE_SENSOR", 20.0, false),
];

/// The id of HOME_POSITION, also asked for once with REQUEST_MESSAGE.
pub const HOME_POSITION_ID: u32 = 242;

/// A message that has not arrived for this many of its periods (and at
/// least [`STALE_MIN`]) is asked for again.
const STALE_PERIODS: f64 = 5.0;
const STALE_MIN: Duration = Duration::from_secs(3);
/// How long after asking before a message that has not come is stale: the
/// autopilot may take a moment to start a stream.
const ANSWER_GRACE: Duration = Duration::from_secs(3);
/// An optional message (a rangefinder the vehicle may not have) is asked
/// for at most this many times per boot.
const OPTIONAL_TRIES: u32 = 2;

/// What the autopilot said to one request.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Answer {
    /// Not asked yet (no autopilot heard, or just rebooted).
    NotAsked,
    Accepted,
    /// A final COMMAND_ACK other than ACCEPTED (UNSUPPORTED, DENIED, ...).
    Refused(MavResult),
    /// No COMMAND_ACK after every retry.
    Unanswered,
}

/// One message of [`NEEDED`] on this link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamStatus {
    pub request: StreamRequest,
    pub answer: Answer,
    /// When it was last asked for (wall clock).
    pub asked: Option<Instant>,
    /// When it last arrived (wall clock).
    pub last_seen: Option<Instant>,
    /// Times it was asked for since the autopilot booted.
    pub requests: u32,
}

impl StreamStatus {
    /// Whether it arrived recently enough for its rate.
    pub fn flowing(&self, now: Instant) -> bool {
        let period = Duration::from_secs_f64(STALE_PERIODS / self.request.rate_hz);
        self.last_seen
            .is_some_and(|t| now.duration_since(t) <= period.max(STALE_MIN))
    }

    /// Whether it should be asked for (again) now: never asked on this
    /// boot, or asked, accepted and still not flowing after the grace.
    /// A refused one is not asked again until the next boot, nor an
    /// optional one asked [`OPTIONAL_TRIES`] times.
    pub fn due(&self, now: Instant) -> bool {
        if !self.request.required && self.requests >= OPTIONAL_TRIES {
            return false;
        }
        match self.answer {
            Answer::NotAsked => true,
            Answer::Refused(_) => false,
            Answer::Accepted | Answer::Unanswered => {
                !self.flowing(now)
                    && self
                        .asked
                        .is_none_or(|a| now.duration_since(a) > ANSWER_GRACE)
            }
        }
    }
}

/// Every message of [`NEEDED`] on this link.
#[derive(Debug, Clone, PartialEq)]
pub struct Streams {
    pub status: Vec<StreamStatus>,
}

impl Default for Streams {
    fn default() -> Self {
        Self {
            status: NEEDED
                .iter()
                .map(|&request| StreamStatus {
                    request,
                    answer: Answer::NotAsked,
                    asked: None,
                    last_seen: None,
                    requests: 0,
                })
                .collect(),
        }
    }
}

impl Streams {
    /// Notes that message `id` arrived.
    pub fn seen(&mut self, id: u32, now: Instant) {
        if let Some(s) = self.status.iter_mut().find(|s| s.request.id == id) {
            s.last_seen = Some(now);
        }
    }

    /// After a reboot everything is asked for again.
    pub fn forget_answers(&mut self) {
        for s in &mut self.status {
            s.answer = Answer::NotAsked;
            s.asked = None;
            s.requests = 0;
        }
    }

    /// The required messages not arriving, by name: what the agent waits
    /// for.
    pub fn missing(&self, now: Instant) -> Vec<&'static str> {
        (self.status.iter())
            .filter(|s| s.request.required && !s.flowing(now))
            .map(|s| s.request.name)
            .collect()
    }

    /// One line on what was asked and answered, for an event.
    pub fn summary(&self) -> String {
        let part = |s: &StreamStatus| match s.answer {
            Answer::NotAsked => format!("{} not asked", s.request.name),
            Answer::Accepted => format!("{} {} Hz", s.request.name, s.request.rate_hz),
            Answer::Refused(r) => format!("{} refused ({r:?})", s.request.name),
            Answer::Unanswered => format!("{} unanswered", s.request.name),
        };
        self.status.iter().map(part).collect::<Vec<_>>().join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stream_is_asked_again_only_when_it_stops() {
        let t0 = Instant::now();
        let mut s = Streams::default();
        assert!(s.status.iter().all(|x| x.due(t0)));
        let att = &mut s.status[0];
        att.answer = Answer::Accepted;
        att.asked = Some(t0);
        // Within the grace it is not asked again, flowing or not.
        assert!(!att.due(t0 + Duration::from_secs(1)));
        // Asked, accepted, and never came: asked again.
        assert!(att.due(t0 + Duration::from_secs(4)));
        s.seen(30, t0 + Duration::from_secs(4));
        assert!(!s.status[0].due(t0 + Duration::from_secs(5)));
        // Stopped for longer than STALE_MIN (ATTITUDE's 5 periods is 0.1 s).
        assert!(s.status[0].due(t0 + Duration::from_secs(8)));
        // Refused: not asked again on this boot; a reboot forgets it.
        s.status[1].answer = Answer::Refused(MavResult::MAV_RESULT_UNSUPPORTED);
        assert!(!s.status[1].due(t0 + Duration::from_secs(60)));
        s.forget_answers();
        assert!(s.status[1].due(t0 + Duration::from_secs(60)));
        // An optional one that never comes is not asked for ever.
        let range = s.status.iter_mut().find(|x| x.request.id == 132).unwrap();
        range.answer = Answer::Accepted;
        range.requests = 2;
        assert!(!range.due(t0 + Duration::from_secs(60)));
    }

    #[test]
    fn missing_names_only_required_messages_not_flowing() {
        let t0 = Instant::now();
        let mut s = Streams::default();
        for r in NEEDED.iter().filter(|r| r.id != 242) {
            s.seen(r.id, t0);
        }
        assert_eq!(s.missing(t0), vec!["HOME_POSITION"]);
        assert!(s.summary().contains("ATTITUDE not asked"));
    }
}
