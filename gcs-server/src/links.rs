//! What the station hears from each vehicle, and how much it lets one
//! vehicle make it do.
//!
//! It owns, per vehicle: what arrived and what was lost on the way
//! (telemetry and events are numbered by the agent, so a gap in their
//! sequence is a message lost, as a ground station counts MAVLink's
//! sequence byte), the telemetry rate over the last seconds and its worst
//! gap, the messages refused as malformed, and a rate budget per topic. A
//! vehicle that floods (a fault, or a peer that is not what it claims) has
//! what exceeds its budget dropped before it is decoded, stored or sent to
//! browsers, so the others' telemetry and events go on as before; the
//! station counts what it dropped and says so in its log, once per burst
//! rather than once per message. `GET /api/vehicles/links` serves the
//! counts.

use std::collections::{HashMap, VecDeque};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use rowpilot_core::protocol::Topic;
use serde::Serialize;

/// How many messages a second one vehicle may send on a topic, and in one
/// burst. Telemetry is 10 Hz of vehicle time (50 Hz of wall time for a SITL
/// at 5x); events come in bursts at a mission's start and end.
#[derive(Debug, Clone)]
pub struct Budget {
    pub telemetry_hz: f64,
    pub events_hz: f64,
    /// Detections, progress, proposals and overlay frames, each.
    pub other_hz: f64,
    /// Seconds of each rate a vehicle may send at once.
    pub burst_s: f64,
    /// Most vehicles tracked; a message from one more is dropped (with
    /// Zenoh access control off, any peer can claim any id).
    pub vehicles: usize,
}

impl Default for Budget {
    fn default() -> Self {
        Self {
            telemetry_hz: 200.0,
            events_hz: 100.0,
            other_hz: 200.0,
            burst_s: 5.0,
            vehicles: 1024,
        }
    }
}

/// The window of the telemetry rate, seconds.
const RATE_WINDOW: Duration = Duration::from_secs(5);

/// A jump in a sequence larger than this is a new start, not messages
/// lost: an agent that restarted, or a peer sending absurd numbers (which
/// would otherwise report trillions lost).
const MAX_GAP: u64 = 100_000;

/// How often a vehicle's drops and refusals are told in the log at most.
const TELL_EVERY: Duration = Duration::from_secs(10);

/// Arrivals and losses of a numbered topic.
#[derive(Debug, Clone, Copy, Default, Serialize, schemars::JsonSchema)]
pub struct Sequence {
    /// Messages received (numbered or not).
    pub received: u64,
    /// Messages missing between those received (gaps in their numbers).
    pub lost: u64,
    /// Times the numbers started again (the agent restarted).
    pub restarts: u64,
    #[serde(skip)]
    last: u64,
}

impl Sequence {
    fn on(&mut self, seq: u64) {
        self.received += 1;
        if seq == 0 {
            return;
        }
        if seq <= self.last || (self.last > 0 && seq - self.last > MAX_GAP) {
            self.restarts += 1;
        } else if self.last > 0 {
            self.lost += seq - self.last - 1;
        }
        self.last = seq;
    }
}

/// One vehicle's link as the station hears it.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct LinkStats {
    pub vehicle: String,
    pub telemetry: Sequence,
    pub events: Sequence,
    /// Telemetry messages a second over the last 5 s.
    pub telemetry_hz: f64,
    /// The longest time between two telemetry messages, seconds.
    pub worst_gap_s: f64,
    /// Seconds since anything was heard from it.
    pub heard_s_ago: Option<f64>,
    /// Messages refused as malformed (not this protocol's payload).
    pub refused: u64,
    /// Messages dropped over its rate budget, unread.
    pub over_budget: u64,
    /// Payload bytes received from it (read or dropped).
    pub bytes: u64,
}

/// A token bucket: `rate` a second, at most `burst` at once.
#[derive(Debug, Clone)]
struct Bucket {
    tokens: f64,
    at: Instant,
}

impl Bucket {
    fn take(&mut self, rate: f64, burst: f64, now: Instant) -> bool {
        let dt = now.saturating_duration_since(self.at).as_secs_f64();
        self.tokens = (self.tokens + dt * rate).min(burst);
        self.at = now;
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

#[derive(Debug)]
struct Link {
    telemetry: Sequence,
    events: Sequence,
    arrivals: VecDeque<Instant>,
    last_telemetry: Option<Instant>,
    worst_gap: Duration,
    heard: Option<Instant>,
    refused: u64,
    over_budget: u64,
    bytes: u64,
    buckets: HashMap<Topic, Bucket>,
    /// Drops and refusals not told yet, and when they last were.
    untold: u64,
    told: Option<Instant>,
}

impl Link {
    fn new() -> Self {
        Self {
            telemetry: Sequence::default(),
            events: Sequence::default(),
            arrivals: VecDeque::new(),
            last_telemetry: None,
            worst_gap: Duration::ZERO,
            heard: None,
            refused: 0,
            over_budget: 0,
            bytes: 0,
            buckets: HashMap::new(),
            untold: 0,
            told: None,
        }
    }

    /// Whether to tell the log of a drop or refusal now (the first, then
    /// at most every [`TELL_EVERY`]); the count since the last told.
    fn tell(&mut self, now: Instant) -> Option<u64> {
        self.untold += 1;
        if self
            .told
            .is_some_and(|t| now.saturating_duration_since(t) < TELL_EVERY)
        {
            return None;
        }
        self.told = Some(now);
        Some(std::mem::take(&mut self.untold))
    }
}

/// What to do with a message that arrived.
#[derive(Debug, PartialEq, Eq)]
pub enum Admit {
    /// Read it.
    Read,
    /// Drop it unread; `tell` is `Some(n)` when the log should say that
    /// `n` were dropped since it last did.
    Drop { tell: Option<u64> },
}

/// Every vehicle's link; shared by the bridge's tasks.
#[derive(Debug, Default)]
pub struct Links {
    budget: Budget,
    links: Mutex<HashMap<String, Link>>,
}

impl Links {
    pub fn new(budget: Budget) -> Self {
        Self {
            budget,
            links: Mutex::default(),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<String, Link>> {
        self.links.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A message of `bytes` from `vehicle` on `topic` arrived at `now`:
    /// within its budget, or dropped unread.
    pub fn admit(&self, vehicle: &str, topic: Topic, bytes: usize, now: Instant) -> Admit {
        let mut links = self.lock();
        if !links.contains_key(vehicle) {
            if links.len() >= self.budget.vehicles {
                return Admit::Drop { tell: None };
            }
            links.insert(vehicle.to_string(), Link::new());
        }
        let link = links.get_mut(vehicle).expect("inserted above");
        link.heard = Some(now);
        link.bytes += bytes as u64;
        let rate = match topic {
            Topic::Telemetry => self.budget.telemetry_hz,
            Topic::Event => self.budget.events_hz,
            _ => self.budget.other_hz,
        };
        let burst = (rate * self.budget.burst_s).max(1.0);
        let bucket = link.buckets.entry(topic).or_insert(Bucket {
            tokens: burst,
            at: now,
        });
        if bucket.take(rate, burst, now) {
            return Admit::Read;
        }
        link.over_budget += 1;
        Admit::Drop {
            tell: link.tell(now),
        }
    }

    /// A telemetry message read from `vehicle`, numbered `seq`.
    pub fn telemetry(&self, vehicle: &str, seq: u64, now: Instant) {
        let mut links = self.lock();
        let Some(link) = links.get_mut(vehicle) else {
            return;
        };
        link.telemetry.on(seq);
        if let Some(last) = link.last_telemetry {
            link.worst_gap = link.worst_gap.max(now.saturating_duration_since(last));
        }
        link.last_telemetry = Some(now);
        link.arrivals.push_back(now);
        while link
            .arrivals
            .front()
            .is_some_and(|t| now.saturating_duration_since(*t) > RATE_WINDOW)
        {
            link.arrivals.pop_front();
        }
    }

    /// An event read from `vehicle`, numbered `seq`.
    pub fn event(&self, vehicle: &str, seq: u64) {
        if let Some(link) = self.lock().get_mut(vehicle) {
            link.events.on(seq);
        }
    }

    /// A message from `vehicle` refused as malformed; `Some(n)` when the
    /// log should say that `n` were refused or dropped since it last did.
    pub fn refused(&self, vehicle: &str, now: Instant) -> Option<u64> {
        let mut links = self.lock();
        let link = links.get_mut(vehicle)?;
        link.refused += 1;
        link.tell(now)
    }

    /// Every vehicle's counts at `now`, by vehicle id.
    pub fn stats(&self, now: Instant) -> Vec<LinkStats> {
        let links = self.lock();
        let mut out: Vec<LinkStats> = links
            .iter()
            .map(|(id, l)| {
                let recent = l
                    .arrivals
                    .iter()
                    .filter(|t| now.saturating_duration_since(**t) <= RATE_WINDOW)
                    .count();
                LinkStats {
                    vehicle: id.clone(),
                    telemetry: l.telemetry,
                    events: l.events,
                    telemetry_hz: recent as f64 / RATE_WINDOW.as_secs_f64(),
                    worst_gap_s: l.worst_gap.as_secs_f64(),
                    heard_s_ago: l
                        .heard
                        .map(|h| now.saturating_duration_since(h).as_secs_f64()),
                    refused: l.refused,
                    over_budget: l.over_budget,
                    bytes: l.bytes,
                }
            })
            .collect();
        out.sort_by(|a, b| a.vehicle.cmp(&b.vehicle));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_in_the_numbers_are_lost_and_a_new_start_is_a_restart() {
        let mut s = Sequence::default();
        for n in [1, 2, 3, 5, 6, 10, 1, 2, 0, 0] {
            s.on(n);
        }
        assert_eq!((s.received, s.lost, s.restarts), (10, 4, 1));
        // Absurd numbers are new starts, not trillions lost.
        for n in [u64::MAX, 3, 4, u64::MAX - 1] {
            s.on(n);
        }
        assert_eq!((s.received, s.lost, s.restarts), (14, 4, 4));
    }

    #[test]
    fn a_flooding_vehicle_is_cut_to_its_budget_and_the_others_are_not() {
        let links = Links::new(Budget {
            telemetry_hz: 100.0,
            burst_s: 1.0,
            ..Budget::default()
        });
        let t0 = Instant::now();
        let (mut flood_read, mut calm_read, mut told) = (0, 0, Vec::new());
        // 10 s: the flood at 10 kHz, the calm one at 50 Hz.
        for i in 0..100_000u64 {
            let now = t0 + Duration::from_micros(100 * i);
            match links.admit("flood", Topic::Telemetry, 100, now) {
                Admit::Read => flood_read += 1,
                Admit::Drop { tell: Some(n) } => told.push(n),
                Admit::Drop { tell: None } => {}
            }
            if i % 200 == 0 && links.admit("calm", Topic::Telemetry, 100, now) == Admit::Read {
                calm_read += 1;
                links.telemetry("calm", calm_read, now);
            }
        }
        // The burst (100) then 100 a second.
        assert!((1090..=1110).contains(&flood_read), "{flood_read}");
        assert_eq!(calm_read, 500);
        // Told once at the start, then every 10 s at most: once here.
        assert_eq!(told, [1]);
        let stats = links.stats(t0 + Duration::from_secs(10));
        let calm = stats.iter().find(|s| s.vehicle == "calm").unwrap();
        assert_eq!((calm.telemetry.received, calm.telemetry.lost), (500, 0));
        assert_eq!(calm.over_budget, 0);
        assert!((calm.telemetry_hz - 50.0).abs() < 1.0, "{calm:?}");
        assert!((calm.worst_gap_s - 0.02).abs() < 1e-6, "{calm:?}");
        let flood = stats.iter().find(|s| s.vehicle == "flood").unwrap();
        assert_eq!(flood.over_budget, 100_000 - flood_read);
        assert_eq!(flood.bytes, 100 * 100_000);
    }

    #[test]
    fn vehicles_beyond_the_bound_are_dropped_not_tracked() {
        let links = Links::new(Budget {
            vehicles: 3,
            ..Budget::default()
        });
        let now = Instant::now();
        for i in 0..10 {
            let a = links.admit(&format!("v{i}"), Topic::Event, 10, now);
            assert_eq!(a == Admit::Read, i < 3, "vehicle {i}: {a:?}");
        }
        assert_eq!(links.stats(now).len(), 3);
    }
}
