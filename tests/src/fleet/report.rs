//! The lines `sitl-bench --fleet` prints: one a vehicle from its probe's
//! scores and the station's link counters, and the fleet's summary.

use std::collections::HashMap;

use rowpilot_core::protocol::VehicleId;
use rowpilot_sim::cli::RunReport;
use serde::Serialize;
use serde_json::Value;

use super::probe::Watch;
use super::{FleetOptions, TELEMETRY_HZ};

/// One vehicle's line of `sitl-bench --fleet`.
#[derive(Debug, Clone, Serialize)]
pub struct FleetVehicle {
    pub vehicle: String,
    pub camera: bool,
    pub killed: bool,
    pub rows_planned: usize,
    pub rows_flown: usize,
    /// It reached its return (or landing) after its rows.
    pub finished: bool,
    pub xtrack_rms_m: f64,
    pub xtrack_p95_m: f64,
    pub neighbour_rows: usize,
    /// What the station received from it, by sequence number.
    pub telemetry_sent: u64,
    pub telemetry_received: u64,
    pub telemetry_lost: u64,
    /// Received over sent.
    pub telemetry_delivered: f64,
    /// The station's telemetry rate from it (over its last 5 s), lowest
    /// and highest of the readings taken while it flew, and the rate its
    /// agent sent at (10 Hz of vehicle time at the SITL's real speed).
    pub telemetry_hz_min: f64,
    pub telemetry_hz_max: f64,
    pub telemetry_hz_sent: f64,
    pub worst_gap_s: f64,
    pub events_received: u64,
    pub events_lost: u64,
    pub over_budget: u64,
    pub bytes: u64,
}

/// The summary line of `sitl-bench --fleet`.
#[derive(Debug, Clone, Serialize)]
pub struct FleetSummary {
    pub summary: bool,
    pub vehicles: usize,
    pub with_camera: usize,
    pub speed: f64,
    /// Vehicles not killed that flew all their rows and returned.
    pub finished: usize,
    pub wall_s: f64,
    /// Where the router and the station ran.
    pub processes: bool,
    /// CPU seconds of the station and the router over the flight, and the
    /// station's as a percent of one core per vehicle (processes only).
    pub station_cpu_s: Option<f64>,
    pub router_cpu_s: Option<f64>,
    pub station_cpu_pct_per_vehicle: Option<f64>,
    /// Payload bytes a second the station received from the vehicles.
    pub station_bytes_per_s: f64,
    /// The lowest telemetry delivery and the worst gap of the vehicles
    /// not killed; events lost by them.
    pub worst_delivered: f64,
    pub worst_gap_s: f64,
    pub events_lost: u64,
    /// Zenoh arrival at the station to the end of the WebSocket send to the
    /// browser client, over every JSON message.
    pub fanout_p50_ms: f64,
    pub fanout_p99_ms: f64,
    pub fanout_max_ms: f64,
    /// What the flooding stand-in sent, and the station dropped of it.
    pub flood_sent: u64,
    pub flood_dropped: u64,
    /// The SITLs' real-time factors (lowest), a sign of a saturated CPU.
    pub min_real_time_factor: Option<f64>,
}

/// What was read as the flight ended, for its report.
pub(super) struct Readings {
    /// `GET /api/vehicles/links` and `GET /api/live/stats`.
    pub links: Value,
    pub live: Value,
    /// Each vehicle's SITL report, in the order of the fleet's ids (an
    /// error for one killed).
    pub reports: Vec<anyhow::Result<RunReport>>,
    pub wall_s: f64,
    /// CPU seconds of the station and the router over the flight
    /// (processes only).
    pub station_cpu_s: Option<f64>,
    pub router_cpu_s: Option<f64>,
    /// What the flooding stand-in sent.
    pub flood_sent: u64,
}

/// One line a vehicle and the summary, from the probe's watch of each and
/// what was read as the flight ended.
pub(super) fn report(
    o: &FleetOptions,
    ids: &[VehicleId],
    mut watch: HashMap<String, Watch>,
    r: Readings,
) -> (Vec<FleetVehicle>, FleetSummary) {
    let link = |v: &str| -> Value {
        r.links
            .as_array()
            .and_then(|a| a.iter().find(|l| l["vehicle"] == v).cloned())
            .unwrap_or(Value::Null)
    };
    let u = |v: &Value| v.as_u64().unwrap_or(0);
    let mut lines = Vec::new();
    for (k, id) in ids.iter().enumerate() {
        let w = watch.remove(id.as_str()).expect("watched");
        let l = link(id.as_str());
        let (received, lost) = (u(&l["telemetry"]["received"]), u(&l["telemetry"]["lost"]));
        let rtf = r
            .reports
            .get(k)
            .and_then(|r| r.as_ref().ok())
            .and_then(|r| r.real_time_factor)
            .unwrap_or(o.speed);
        let sc = w.scorer.finish();
        lines.push(FleetVehicle {
            vehicle: id.to_string(),
            camera: k < o.with_camera,
            killed: w.killed,
            rows_planned: w.mission.as_ref().map_or(0, |m| m.rows.len()),
            rows_flown: w.rows_done,
            finished: w.finished,
            xtrack_rms_m: sc.xtrack_rms_m,
            xtrack_p95_m: sc.xtrack_p95_m,
            neighbour_rows: sc.neighbour_rows,
            telemetry_sent: received + lost,
            telemetry_received: received,
            telemetry_lost: lost,
            telemetry_delivered: received as f64 / (received + lost).max(1) as f64,
            telemetry_hz_min: w.rates.iter().copied().fold(f64::NAN, f64::min),
            telemetry_hz_max: w.rates.iter().copied().fold(f64::NAN, f64::max),
            telemetry_hz_sent: TELEMETRY_HZ * rtf,
            worst_gap_s: l["worst_gap_s"].as_f64().unwrap_or(f64::NAN),
            events_received: u(&l["events"]["received"]),
            events_lost: u(&l["events"]["lost"]),
            over_budget: u(&l["over_budget"]),
            bytes: u(&l["bytes"]),
        });
    }
    let calm: Vec<&FleetVehicle> = lines.iter().filter(|l| !l.killed).collect();
    let flood_link = link("flood");
    let bytes: u64 = r
        .links
        .as_array()
        .map(|a| a.iter().map(|l| u(&l["bytes"])).sum())
        .unwrap_or(0);
    let rtf = r
        .reports
        .iter()
        .filter_map(|r| r.as_ref().ok().and_then(|r| r.real_time_factor))
        .fold(None, |m: Option<f64>, x| Some(m.map_or(x, |m| m.min(x))));
    let summary = FleetSummary {
        summary: true,
        vehicles: o.vehicles,
        with_camera: o.with_camera.min(o.vehicles),
        speed: o.speed,
        finished: calm
            .iter()
            .filter(|l| l.finished && l.rows_flown == l.rows_planned)
            .count(),
        wall_s: r.wall_s,
        processes: o.gcs_bin.is_some(),
        station_cpu_s: r.station_cpu_s,
        router_cpu_s: r.router_cpu_s,
        station_cpu_pct_per_vehicle: (r.station_cpu_s)
            .map(|c| 100.0 * c / r.wall_s / o.vehicles as f64),
        station_bytes_per_s: bytes as f64 / r.wall_s,
        worst_delivered: calm
            .iter()
            .map(|l| l.telemetry_delivered)
            .fold(1.0, f64::min),
        worst_gap_s: calm.iter().map(|l| l.worst_gap_s).fold(0.0, f64::max),
        events_lost: calm.iter().map(|l| l.events_lost).sum(),
        fanout_p50_ms: r.live["json"]["p50_ms"].as_f64().unwrap_or(f64::NAN),
        fanout_p99_ms: r.live["json"]["p99_ms"].as_f64().unwrap_or(f64::NAN),
        fanout_max_ms: r.live["json"]["max_ms"].as_f64().unwrap_or(f64::NAN),
        flood_sent: r.flood_sent,
        flood_dropped: u(&flood_link["over_budget"]) + u(&flood_link["refused"]),
        min_real_time_factor: rtf,
    };
    (lines, summary)
}
