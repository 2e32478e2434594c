//! The PV-row mission planner: pure and deterministic (same plant and
//! parameters, same plan, to the bit), so it is tested without a server.
//!
//! From a plant version and the operator's parameters it produces one core
//! [`Mission`] per sortie (what the agent flies, sent on Zenoh), the same
//! path as MAVLink mission items (what QGroundControl and the autopilot
//! read), and the statistics the operator decides on. docs/gcs.md gives
//! the maths; in short:
//!
//! - GSD = h * pitch / f with pitch = sensor width / image width (square
//!   pixels), so h = GSD * f / pitch; the camera looks down with image-up
//!   along the flight direction, so the footprint across the row is
//!   `width_px * GSD` and along it `height_px * GSD`.
//! - The widest row plus `margin_m` on each side must fit across the
//!   footprint, else the plan is refused with the height that would fit.
//! - With a front overlap `o` and a capture interval `t`, ground speed is
//!   capped at `along * (1 - o) / t`.
//! - Serpentine: rows are sorted across their mean direction and flown
//!   alternately forward and back, starting at the chosen corner.
//! - A battery budget closes a sortie before the row that would make its
//!   estimated flight time exceed the budget less the reserve.
//! - Several vehicles share the rows in runs of neighbours of about equal
//!   length, each run with its own sorties.
//!
//! Here the parameters, the plan and its checks; the flight order in
//! `order.rs`, the time, length and mission items of a sortie in
//! `cost.rs`, the plant's rows beside a sortie in `beside.rs`.

use rowpilot_core::{
    CameraConfig, CameraModel, EndAction, GeoPoint, LocalFrame, Mission, MissionRow, Row,
};
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};
use thiserror::Error;

use crate::interchange::{
    ItemList, MissionItem, FRAME_GLOBAL_RELATIVE_ALT, FRAME_MISSION, MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_WAYPOINT,
};
use crate::store::PlantContent;

mod beside;
mod cost;
mod order;
#[cfg(test)]
mod tests;

use beside::RowGrid;
use cost::{dist, Ctx, Partial};
use order::order_rows;

#[derive(Debug, Error, PartialEq)]
pub enum PlanError {
    /// A parameter is out of range or inconsistent; names it.
    #[error("{field}: {what}")]
    Param { field: String, what: String },
    /// The parameters are fine but the plant cannot be flown with them.
    #[error("{0}")]
    Impossible(String),
}

fn param(field: &str, what: impl Into<String>) -> PlanError {
    PlanError::Param {
        field: field.into(),
        what: what.into(),
    }
}

/// The camera, as a datasheet gives it.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CameraParams {
    /// Sensor width, millimetres (the side along the image's x axis).
    pub sensor_width_mm: f64,
    pub focal_mm: f64,
    pub width_px: u32,
    pub height_px: u32,
}

/// Where a serpentine starts.
#[derive(
    Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Default, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Corner {
    /// The row end nearest the home position.
    #[default]
    NearestHome,
    NorthWest,
    NorthEast,
    SouthWest,
    SouthEast,
}

/// One row of an explicit order: its id, or its id and direction.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, schemars::JsonSchema)]
#[serde(untagged)]
pub enum RowRef {
    Id(String),
    Directed {
        id: String,
        #[serde(default)]
        reverse: bool,
    },
}

/// Row order.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, schemars::JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Order {
    Serpentine {
        #[serde(default)]
        start_corner: Corner,
    },
    /// Exactly these rows, in this order (start -> end unless `reverse`).
    List { rows: Vec<RowRef> },
}

impl Default for Order {
    fn default() -> Self {
        Order::Serpentine {
            start_corner: Corner::NearestHome,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Battery {
    /// Flight time of a full battery, seconds.
    pub flight_time_s: f64,
    /// Fraction kept in reserve (not planned on).
    #[serde(default = "default_reserve")]
    pub reserve_fraction: f64,
}

fn default_reserve() -> f64 {
    0.2
}

/// The operator's planning parameters (`POST /api/missions` and `/api/plan`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PlanParams {
    pub camera: CameraParams,
    /// Target ground sample distance on the panels, centimetres per pixel;
    /// give this or `height_m`.
    #[serde(default)]
    pub gsd_cm: Option<f64>,
    /// Flight height above the panel surface, metres.
    #[serde(default)]
    pub height_m: Option<f64>,
    /// Free ground on each side of the widest row that must still be in the
    /// image (GNSS and map error), metres.
    #[serde(default = "default_margin")]
    pub margin_m: f64,
    /// Ground speed along the rows, m/s (capped by overlap and interval).
    #[serde(default)]
    pub speed_m_s: Option<f64>,
    /// Fraction of an image that the next one overlaps, in [0, 0.95].
    #[serde(default)]
    pub front_overlap: Option<f64>,
    /// Time between two captures, seconds.
    #[serde(default)]
    pub capture_interval_s: Option<f64>,
    #[serde(default = "default_run_in")]
    pub run_in_m: f64,
    #[serde(default = "default_run_out")]
    pub run_out_m: f64,
    /// Height above home of take-off, transit and return; default the row
    /// height.
    #[serde(default)]
    pub transit_height_m: Option<f64>,
    #[serde(default = "default_transit_speed")]
    pub transit_speed_m_s: f64,
    #[serde(default = "default_climb")]
    pub climb_rate_m_s: f64,
    #[serde(default = "default_descent")]
    pub descent_rate_m_s: f64,
    /// Time to turn and settle between two rows, seconds.
    #[serde(default = "default_turn")]
    pub turn_time_s: f64,
    #[serde(default)]
    pub end_action: EndAction,
    #[serde(default)]
    pub order: Order,
    /// Take-off and landing point; default the plant's reference point.
    #[serde(default)]
    pub home: Option<GeoPoint>,
    #[serde(default)]
    pub battery: Option<Battery>,
    /// Vehicles that fly the plant at once (default 1, at most
    /// [`MAX_VEHICLES`]): the rows, in flight order, are cut into that
    /// many runs of neighbouring rows of about equal length, one run per
    /// vehicle, each run split into sorties by the battery.
    #[serde(default)]
    pub vehicles: Option<usize>,
}

/// Most vehicles one plan splits a plant between.
pub const MAX_VEHICLES: usize = 64;

fn default_margin() -> f64 {
    1.0
}
fn default_run_in() -> f64 {
    10.0
}
fn default_run_out() -> f64 {
    5.0
}
fn default_transit_speed() -> f64 {
    8.0
}
fn default_climb() -> f64 {
    2.5
}
fn default_descent() -> f64 {
    1.5
}
fn default_turn() -> f64 {
    4.0
}
/// Highest altitude above home of any item of a mission, metres (the
/// open category's 120 m).
pub const MAX_ALTITUDE_M: f64 = 120.0;

/// Row speed when none is given, m/s: what the vision loop follows well.
pub const DEFAULT_SPEED_M_S: f64 = 3.0;

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, schemars::JsonSchema)]
pub struct SortieStats {
    pub rows: usize,
    pub row_ids: Vec<String>,
    /// Horizontal path length, home to home (or to the landing point), m.
    pub length_m: f64,
    /// Estimated flight time, seconds.
    pub flight_time_s: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, schemars::JsonSchema)]
pub struct Sortie {
    /// Which of the plan's vehicles flies it, 1-based (1 when one vehicle
    /// flies the whole plan).
    #[serde(default = "first_vehicle")]
    pub vehicle: usize,
    pub mission: Mission,
    pub items: ItemList,
    pub stats: SortieStats,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, schemars::JsonSchema)]
pub struct PlanStats {
    /// Flight height above the panels, metres.
    pub height_m: f64,
    pub gsd_cm: f64,
    /// Ground footprint across and along the flight direction, metres.
    pub footprint_across_m: f64,
    pub footprint_along_m: f64,
    pub speed_m_s: f64,
    /// The cap from overlap and capture interval, when both were given.
    pub speed_cap_m_s: Option<f64>,
    pub transit_height_m: f64,
    pub rows: usize,
    pub length_m: f64,
    pub flight_time_s: f64,
    pub sorties: usize,
    pub rows_per_sortie: Vec<usize>,
    /// Vehicles the rows are split between.
    #[serde(default = "first_vehicle")]
    pub vehicles: usize,
}

fn first_vehicle() -> usize {
    1
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, schemars::JsonSchema)]
pub struct Plan {
    pub stats: PlanStats,
    pub sorties: Vec<Sortie>,
    /// What the planner changed or assumed (speed capped, ...).
    pub notes: Vec<String>,
}

/// Plans `plant` with `p`; the missions are named `{mission_id}` (one
/// sortie) or `{mission_id}-s1`, `-s2`, ...
pub fn plan(plant: &PlantContent, p: &PlanParams, mission_id: &str) -> Result<Plan, PlanError> {
    let mut notes = Vec::new();
    let c = &p.camera;
    if !(c.sensor_width_mm.is_finite() && c.sensor_width_mm > 0.0 && c.sensor_width_mm < 100.0) {
        return Err(param(
            "camera.sensor_width_mm",
            format!("must be in (0, 100) mm, got {}", c.sensor_width_mm),
        ));
    }
    let pitch_um = c.sensor_width_mm * 1000.0 / c.width_px.max(1) as f64;
    let cam = CameraModel::from_config(&CameraConfig {
        width: c.width_px,
        height: c.height_px,
        focal_px: None,
        focal_mm: Some(c.focal_mm),
        hfov_deg: None,
        pixel_pitch_um: pitch_um,
        principal_px: None,
        k1: 0.0,
        k2: 0.0,
    })
    .map_err(|e| param("camera", e.to_string()))?;
    let gsd_per_m = cam.gsd_m(1.0);
    let height = match (p.gsd_cm, p.height_m) {
        (Some(g), None) => {
            if !(g.is_finite() && g > 0.0) {
                return Err(param("gsd_cm", format!("must be positive, got {g}")));
            }
            g / 100.0 / gsd_per_m
        }
        (None, Some(h)) => {
            if !(h.is_finite() && h > 0.0) {
                return Err(param("height_m", format!("must be positive, got {h}")));
            }
            h
        }
        _ => {
            return Err(param(
                "gsd_cm",
                "give exactly one of gsd_cm and height_m (one gives the other)",
            ))
        }
    };
    if height > MAX_ALTITUDE_M {
        return Err(param(
            "height_m",
            format!(
                "{height:.1} m above the panels is over the {MAX_ALTITUDE_M} m limit of \
                 open-category flight"
            ),
        ));
    }
    let gsd = cam.gsd_m(height);
    let (across, along) = cam.footprint_m(height);
    if !(p.margin_m.is_finite() && p.margin_m >= 0.0) {
        return Err(param(
            "margin_m",
            format!("must be zero or positive, got {}", p.margin_m),
        ));
    }

    let rows = order_rows(plant, p)?;
    // The footprint check, on the widest row flown.
    let widest = rows
        .iter()
        .max_by(|a, b| a.row.width_m.total_cmp(&b.row.width_m))
        .expect("order_rows returns at least one row");
    let need = widest.row.width_m + 2.0 * p.margin_m;
    if need > across {
        let h_need = need / c.width_px as f64 / gsd_per_m;
        return Err(PlanError::Impossible(format!(
            "row {} is {} m wide: with {} m margin on each side it needs {need:.2} m across the \
             image, but at {height:.1} m the footprint is {across:.2} m across; fly at least \
             {h_need:.1} m above the panels (GSD {:.2} cm) or reduce margin_m",
            widest.row.id,
            widest.row.width_m,
            p.margin_m,
            h_need * gsd_per_m * 100.0
        )));
    }

    // Speed: requested (or default), capped by overlap and interval.
    let mut speed = p.speed_m_s.unwrap_or(DEFAULT_SPEED_M_S);
    if !(speed.is_finite() && speed > 0.0 && speed <= 25.0) {
        return Err(param(
            "speed_m_s",
            format!("must be in (0, 25], got {speed}"),
        ));
    }
    let cap = match (p.front_overlap, p.capture_interval_s) {
        (Some(o), Some(t)) => {
            if !(o.is_finite() && (0.0..=0.95).contains(&o)) {
                return Err(param(
                    "front_overlap",
                    format!("must be in [0, 0.95], got {o}"),
                ));
            }
            if !(t.is_finite() && t > 0.0) {
                return Err(param(
                    "capture_interval_s",
                    format!("must be positive, got {t}"),
                ));
            }
            Some(along * (1.0 - o) / t)
        }
        (None, None) => None,
        (Some(_), None) => {
            return Err(param(
                "capture_interval_s",
                "front_overlap needs capture_interval_s to cap the speed",
            ))
        }
        (None, Some(_)) => {
            return Err(param(
                "front_overlap",
                "capture_interval_s needs front_overlap to cap the speed",
            ))
        }
    };
    if let Some(cap) = cap {
        if speed > cap {
            notes.push(format!(
                "speed {speed} m/s capped to {cap:.2} m/s by {:.0}% front overlap at one \
                 capture every {} s",
                p.front_overlap.unwrap_or(0.0) * 100.0,
                p.capture_interval_s.unwrap_or(0.0)
            ));
            speed = cap;
        }
    }
    for (field, v) in [
        ("transit_speed_m_s", p.transit_speed_m_s),
        ("climb_rate_m_s", p.climb_rate_m_s),
        ("descent_rate_m_s", p.descent_rate_m_s),
    ] {
        if !(v.is_finite() && v > 0.0 && v <= 25.0) {
            return Err(param(field, format!("must be in (0, 25], got {v}")));
        }
    }
    if !(p.turn_time_s.is_finite() && p.turn_time_s >= 0.0) {
        return Err(param("turn_time_s", "must be zero or positive"));
    }

    let home = p.home.unwrap_or(plant.origin);
    home.validate().map_err(|e| param("home", e.to_string()))?;
    if !crate::plants::ALT_RANGE_M.contains(&home.alt_m) {
        return Err(param(
            "home",
            format!("altitude {} m is outside [-600, 9000] m", home.alt_m),
        ));
    }
    let frame = LocalFrame::new(plant.origin).map_err(|e| param("origin", e.to_string()))?;
    let h_ned = frame.to_ned(&home);
    let home_ne = [h_ned[0], h_ned[1]];
    let away = home_ne[0].hypot(home_ne[1]);
    if away > crate::plants::MAX_PLANT_RADIUS_M {
        return Err(param(
            "home",
            format!(
                "home is {:.1} km from the plant: take off within {} km",
                away / 1000.0,
                crate::plants::MAX_PLANT_RADIUS_M / 1000.0
            ),
        ));
    }

    let mut template = Mission {
        id: mission_id.to_string(),
        origin: plant.origin,
        rows,
        height_m: height,
        speed_m_s: speed,
        run_in_m: p.run_in_m,
        run_out_m: p.run_out_m,
        transit_height_m: p.transit_height_m,
        end_action: p.end_action,
        rows_complete: false,
        other_rows: Vec::new(),
    };
    template
        .validate()
        .map_err(|e| param(&field_of(&e), e.to_string()))?;
    let transit = template.transit_height();
    // The mission's real altitudes, not only the height it reports: every
    // item (take-off, transit, each row's line) within the limit.
    if transit > MAX_ALTITUDE_M {
        return Err(param(
            if p.transit_height_m.is_some() {
                "transit_height_m"
            } else {
                "height_m"
            },
            format!(
                "the transit height {transit:.1} m above home is over the {MAX_ALTITUDE_M} m \
                 limit of open-category flight"
            ),
        ));
    }
    if let Some(r) = template
        .rows
        .iter()
        .find(|r| height + r.row.panel_height_m > MAX_ALTITUDE_M)
    {
        return Err(param(
            "height_m",
            format!(
                "row {} would be flown {:.1} m above home ({height:.1} m above its {} m panels): \
                 over the {MAX_ALTITUDE_M} m limit of open-category flight",
                r.row.id,
                height + r.row.panel_height_m,
                r.row.panel_height_m
            ),
        ));
    }
    // Each sortie gets its own rows; the template keeps none, so that
    // filling many sorties does not copy the whole plant into each.
    let rows = std::mem::take(&mut template.rows);
    let ctx = Ctx {
        p,
        speed,
        height,
        transit,
        home_ne,
    };

    // Sorties: greedy on the battery budget, in flight order; the cost of
    // a sortie is extended row by row (linear in rows, however many
    // sorties).
    let budget = match &p.battery {
        Some(b) => {
            if !(b.flight_time_s.is_finite() && b.flight_time_s > 0.0) {
                return Err(param("battery.flight_time_s", "must be positive"));
            }
            if !(b.reserve_fraction.is_finite() && (0.0..0.9).contains(&b.reserve_fraction)) {
                return Err(param("battery.reserve_fraction", "must be in [0, 0.9)"));
            }
            Some(b.flight_time_s * (1.0 - b.reserve_fraction))
        }
        None => None,
    };
    let too_long = |r: &MissionRow, t: f64| {
        PlanError::Impossible(format!(
            "row {} alone needs {t:.0} s of flight, more than the battery budget of {:.0} s \
             (flight time less reserve)",
            r.row.id,
            budget.unwrap_or(0.0)
        ))
    };
    let vehicles = p.vehicles.unwrap_or(1);
    if !(1..=MAX_VEHICLES).contains(&vehicles) {
        return Err(param(
            "vehicles",
            format!("must be 1 to {MAX_VEHICLES}, got {vehicles}"),
        ));
    }
    if vehicles > rows.len() {
        return Err(param(
            "vehicles",
            format!(
                "{vehicles} vehicles for {} rows: each vehicle needs at least one row",
                rows.len()
            ),
        ));
    }
    // (vehicle, rows) of each sortie, in flight order.
    let mut groups: Vec<(usize, Vec<MissionRow>)> = Vec::new();
    for (v, run) in split_between(rows, vehicles, p).into_iter().enumerate() {
        let mut current: Vec<MissionRow> = Vec::new();
        let mut cost: Option<Partial> = None;
        for r in run {
            let next = match &cost {
                Some(c) => ctx.extend(c, &r),
                None => ctx.begin(&r),
            };
            let fits = |c: &Partial| budget.is_none_or(|b| ctx.close(c, EndAction::Rtl).1 <= b);
            if fits(&next) {
                current.push(r);
                cost = Some(next);
                continue;
            }
            let alone = ctx.begin(&r);
            if current.is_empty() || !fits(&alone) {
                return Err(too_long(&r, ctx.close(&alone, EndAction::Rtl).1));
            }
            groups.push((v + 1, std::mem::replace(&mut current, vec![r])));
            cost = Some(alone);
        }
        groups.push((v + 1, current));
    }
    if vehicles > 1 {
        notes.push(format!(
            "{vehicles} vehicles share the home point and the transit height {transit:.1} m: \
             stagger their take-offs, or give each its own home or transit height"
        ));
    }

    let n = groups.len();
    let beside = RowGrid::new(&plant.rows);
    let mut sorties = Vec::with_capacity(n);
    let vehicle_of: Vec<usize> = groups.iter().map(|(v, _)| *v).collect();
    for (k, (vehicle, group)) in groups.into_iter().enumerate() {
        // Only each vehicle's last sortie may end elsewhere than home.
        let last = vehicle_of.get(k + 1) != Some(&vehicle);
        let end = if last { p.end_action } else { EndAction::Rtl };
        let (length_m, flight_time_s) = ctx.stats(&group, end);
        let items = ctx.items(&frame, home, &group, end);
        let row_ids = group.iter().map(|r| r.row.id.clone()).collect();
        // The plant's rows beside the sortie's that it does not fly: with
        // them the vision side knows the plant's whole pattern around
        // every row flown, its edges included.
        let (other_rows, complete) = beside.of(&group);
        let mission = Mission {
            id: sortie_id(mission_id, k, n),
            rows_complete: complete,
            other_rows,
            rows: group,
            end_action: end,
            ..template.clone()
        };
        sorties.push(Sortie {
            vehicle,
            stats: SortieStats {
                rows: mission.rows.len(),
                row_ids,
                length_m,
                flight_time_s,
            },
            mission,
            items,
        });
    }
    let stats = PlanStats {
        height_m: height,
        gsd_cm: gsd * 100.0,
        footprint_across_m: across,
        footprint_along_m: along,
        speed_m_s: speed,
        speed_cap_m_s: cap,
        transit_height_m: transit,
        rows: sorties.iter().map(|s| s.stats.rows).sum(),
        length_m: sorties.iter().map(|s| s.stats.length_m).sum(),
        flight_time_s: sorties.iter().map(|s| s.stats.flight_time_s).sum(),
        sorties: sorties.len(),
        rows_per_sortie: sorties.iter().map(|s| s.stats.rows).collect(),
        vehicles,
    };
    Ok(Plan {
        stats,
        sorties,
        notes,
    })
}

/// `rows` (in flight order) cut into `k` runs of neighbouring rows whose
/// lengths (run-in and run-out included) are about equal: a run ends once
/// it has its share of the total. Each run has at least one row (`k` is at
/// most the rows' count).
fn split_between(rows: Vec<MissionRow>, k: usize, p: &PlanParams) -> Vec<Vec<MissionRow>> {
    let cost = |r: &MissionRow| r.row.length_m() + p.run_in_m + p.run_out_m;
    let total: f64 = rows.iter().map(cost).sum();
    let n = rows.len();
    let mut runs: Vec<Vec<MissionRow>> = vec![Vec::new()];
    let mut done = 0.0;
    for (i, r) in rows.into_iter().enumerate() {
        let (left_rows, left_runs) = (n - i, k - runs.len());
        // The next run starts when this one has its share, or when the
        // rows left are only enough for one each of the runs left.
        let has_share = done >= total * runs.len() as f64 / k as f64 - 1e-9;
        let started = !runs.last().expect("at least one run").is_empty();
        if started && left_runs > 0 && (has_share || left_rows == left_runs) {
            runs.push(Vec::new());
        }
        done += cost(&r);
        runs.last_mut().expect("at least one run").push(r);
    }
    runs
}

/// The id of sortie `k` (0-based) of `n`: the mission's own id when it is
/// the only one, else `{id}-s1`, `-s2`, ...
fn sortie_id(mission_id: &str, k: usize, n: usize) -> String {
    if n == 1 {
        mission_id.to_string()
    } else {
        format!("{mission_id}-s{}", k + 1)
    }
}

impl Plan {
    /// Names the plan's missions after stored mission `id` ([`MissionRef`]:
    /// the store's id is known only once the plan is stored; nothing else
    /// depends on it).
    pub fn name_missions(&mut self, id: i64) {
        let n = self.sorties.len();
        for (k, s) in self.sorties.iter_mut().enumerate() {
            s.mission.id = rowpilot_core::MissionRef::sortie_of(id, k, n).to_string();
        }
    }
}

/// `mission.speed_m_s: ...` -> `speed_m_s`.
fn field_of(e: &rowpilot_core::MissionError) -> String {
    let rowpilot_core::MissionError::Field { field, .. } = e;
    field.clone()
}
