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
/// Rows of the plant a sortie does not fly are named beside it within this
/// distance of its rows' bounding box, metres: four pitches of a usual
/// plant, as many as the vision side weighs on each side of a row.
const BESIDE_MARGIN_M: f64 = 30.0;

/// Most rows named beside a sortie: a mission message, and a stored plan
/// of hundreds of sorties, stay small.
const MAX_BESIDE_ROWS: usize = 64;

/// The plant's rows by the [`BESIDE_MARGIN_M`] cell their mid-point lies
/// in: a sortie's rows beside it are then found among the cells around its
/// own, so that planning stays linear in the plant's rows however many
/// sorties it makes.
struct RowGrid<'a> {
    rows: &'a [Row],
    cells: HashMap<(i64, i64), Vec<usize>>,
}

impl<'a> RowGrid<'a> {
    fn new(rows: &'a [Row]) -> Self {
        let mut cells: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
        for (i, r) in rows.iter().enumerate() {
            cells.entry(cell_of(mid(r))).or_default().push(i);
        }
        Self { rows, cells }
    }

    /// The plant's rows within [`BESIDE_MARGIN_M`] of `group`'s bounding
    /// box that it does not fly, nearest first, and whether they are all
    /// of them (none cut at [`MAX_BESIDE_ROWS`]): then the sortie with them
    /// is the plant's whole pattern around its rows.
    fn of(&self, group: &[MissionRow]) -> (Vec<Row>, bool) {
        let flown: HashSet<&str> = group.iter().map(|r| r.row.id.as_str()).collect();
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in group.iter().flat_map(|r| [r.row.start, r.row.end]) {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let outside = |p: [f64; 2]| {
            let d = |k: usize| (lo[k] - p[k]).max(p[k] - hi[k]).max(0.0);
            d(0).hypot(d(1))
        };
        let m = BESIDE_MARGIN_M;
        let (c0, c1) = (
            cell_of([lo[0] - m, lo[1] - m]),
            cell_of([hi[0] + m, hi[1] + m]),
        );
        let mut near: Vec<(f64, &Row)> = Vec::new();
        let mut take = |ids: &[usize]| {
            for &i in ids {
                let r = &self.rows[i];
                let d = outside(mid(r));
                if d <= m && !flown.contains(r.id.as_str()) {
                    near.push((d, r));
                }
            }
        };
        // The cells around the sortie, or every occupied cell when those
        // are fewer (a sortie whose rows lie far apart).
        let span = (c1.0 - c0.0 + 1).saturating_mul(c1.1 - c0.1 + 1);
        if span > self.cells.len() as i64 {
            for ids in self.cells.values() {
                take(ids);
            }
        } else {
            for cn in c0.0..=c1.0 {
                for ce in c0.1..=c1.1 {
                    if let Some(ids) = self.cells.get(&(cn, ce)) {
                        take(ids);
                    }
                }
            }
        }
        near.sort_by(|a, b| a.0.total_cmp(&b.0).then_with(|| a.1.id.cmp(&b.1.id)));
        let complete = near.len() <= MAX_BESIDE_ROWS;
        near.truncate(MAX_BESIDE_ROWS);
        (near.into_iter().map(|(_, r)| r.clone()).collect(), complete)
    }
}

fn mid(r: &Row) -> [f64; 2] {
    [(r.start[0] + r.end[0]) / 2.0, (r.start[1] + r.end[1]) / 2.0]
}

fn cell_of(p: [f64; 2]) -> (i64, i64) {
    let c = |v: f64| (v / BESIDE_MARGIN_M).floor() as i64;
    (c(p[0]), c(p[1]))
}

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

/// A sortie's cost so far: horizontal length and time up to the end of
/// its last row's run-out, where that is, and the row's height.
struct Partial {
    len: f64,
    t: f64,
    exit: [f64; 2],
    alt: f64,
}

struct Ctx<'a> {
    p: &'a PlanParams,
    speed: f64,
    height: f64,
    transit: f64,
    home_ne: [f64; 2],
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (b[0] - a[0]).hypot(b[1] - a[1])
}

impl Ctx<'_> {
    /// Where a row's run-in starts and its run-out ends, (north, east).
    fn ends(&self, r: &MissionRow) -> ([f64; 2], [f64; 2]) {
        let c = r.course_rad();
        let u = [c.cos(), c.sin()];
        let (a, b) = (r.entry(), r.exit());
        (
            [a[0] - u[0] * self.p.run_in_m, a[1] - u[1] * self.p.run_in_m],
            [
                b[0] + u[0] * self.p.run_out_m,
                b[1] + u[1] * self.p.run_out_m,
            ],
        )
    }

    /// Height of a row's line above home (flat ground: home and the plant's
    /// reference point on the same level).
    fn row_alt(&self, r: &MissionRow) -> f64 {
        self.height + r.row.panel_height_m
    }

    /// (horizontal length m, flight time s) of a sortie over `rows`.
    fn stats(&self, rows: &[MissionRow], end: EndAction) -> (f64, f64) {
        let first = self.begin(&rows[0]);
        let all = rows[1..].iter().fold(first, |c, r| self.extend(&c, r));
        self.close(&all, end)
    }

    /// The cost of a sortie whose first row is `first`: take-off, transit
    /// to its run-in, descent, the row.
    fn begin(&self, first: &MissionRow) -> Partial {
        let p = self.p;
        let (a0, _) = self.ends(first);
        let len = dist(self.home_ne, a0);
        let t = self.transit / p.climb_rate_m_s
            + len / p.transit_speed_m_s
            + (self.transit - self.row_alt(first)).abs() / p.descent_rate_m_s;
        self.with_row(len, t, first)
    }

    /// `c` followed by the hop and turn to row `r`, and `r`.
    fn extend(&self, c: &Partial, r: &MissionRow) -> Partial {
        let hop = dist(c.exit, self.ends(r).0);
        self.with_row(
            c.len + hop,
            c.t + (hop / self.speed + self.p.turn_time_s),
            r,
        )
    }

    fn with_row(&self, len: f64, t: f64, r: &MissionRow) -> Partial {
        let (a, b) = self.ends(r);
        let l = dist(a, b);
        Partial {
            len: len + l,
            t: t + l / self.speed,
            exit: b,
            alt: self.row_alt(r),
        }
    }

    /// (length, time) of the sortie `c` ended by `end`.
    fn close(&self, c: &Partial, end: EndAction) -> (f64, f64) {
        let p = self.p;
        let (mut len, mut t) = (c.len, c.t);
        match end {
            EndAction::Rtl => {
                let back = dist(c.exit, self.home_ne);
                len += back;
                t += (self.transit - c.alt).max(0.0) / p.climb_rate_m_s
                    + back / p.transit_speed_m_s
                    + self.transit.max(c.alt) / p.descent_rate_m_s;
            }
            EndAction::Land => t += c.alt / p.descent_rate_m_s,
        }
        (len, t)
    }

    /// The sortie as MAVLink mission items, altitudes relative to home.
    fn items(
        &self,
        frame: &LocalFrame,
        home: GeoPoint,
        rows: &[MissionRow],
        end: EndAction,
    ) -> ItemList {
        let geo = |ne: [f64; 2]| {
            let g = frame.to_geo([ne[0], ne[1], 0.0]);
            (g.lat_deg, g.lon_deg)
        };
        let wp = |ne: [f64; 2], alt: f64, yaw_deg: f64| {
            let (lat, lon) = geo(ne);
            MissionItem::at(
                MAV_CMD_NAV_WAYPOINT,
                FRAME_GLOBAL_RELATIVE_ALT,
                [Some(0.0), Some(0.0), Some(0.0), Some(yaw_deg)],
                lat,
                lon,
                alt,
            )
        };
        let mut items = vec![MissionItem::at(
            MAV_CMD_NAV_TAKEOFF,
            FRAME_GLOBAL_RELATIVE_ALT,
            [Some(0.0), Some(0.0), Some(0.0), None],
            home.lat_deg,
            home.lon_deg,
            self.transit,
        )];
        for (i, r) in rows.iter().enumerate() {
            let yaw = r.course_rad().to_degrees().rem_euclid(360.0);
            let (a, b) = self.ends(r);
            let alt = self.row_alt(r);
            if i == 0 && (self.transit - alt).abs() > 0.01 {
                // Arrive above the run-in at the transit height, then descend.
                items.push(wp(a, self.transit, yaw));
            }
            items.push(wp(a, alt, yaw));
            items.push(wp(b, alt, yaw));
        }
        match end {
            EndAction::Rtl => items.push(MissionItem {
                command: MAV_CMD_NAV_RETURN_TO_LAUNCH,
                frame: FRAME_MISSION,
                params: [Some(0.0); 7],
                auto_continue: true,
            }),
            EndAction::Land => {
                let (_, b) = self.ends(&rows[rows.len() - 1]);
                let (lat, lon) = geo(b);
                items.push(MissionItem::at(
                    MAV_CMD_NAV_LAND,
                    FRAME_GLOBAL_RELATIVE_ALT,
                    [Some(0.0), Some(0.0), Some(0.0), None],
                    lat,
                    lon,
                    0.0,
                ));
            }
        }
        ItemList {
            home: [home.lat_deg, home.lon_deg, home.alt_m],
            items,
            cruise_speed_m_s: Some(self.p.transit_speed_m_s),
            hover_speed_m_s: Some(self.speed),
        }
    }
}

/// The rows in flight order with their directions.
fn order_rows(plant: &PlantContent, p: &PlanParams) -> Result<Vec<MissionRow>, PlanError> {
    if plant.rows.is_empty() {
        return Err(PlanError::Impossible(
            "the plant version has no rows".into(),
        ));
    }
    match &p.order {
        Order::List { rows } => {
            if rows.is_empty() {
                return Err(param("order.rows", "must name at least one row"));
            }
            let by_id: std::collections::HashMap<&str, &Row> =
                plant.rows.iter().map(|r| (r.id.as_str(), r)).collect();
            let mut listed = std::collections::HashSet::with_capacity(rows.len());
            let mut out: Vec<MissionRow> = Vec::with_capacity(rows.len());
            for (i, r) in rows.iter().enumerate() {
                let (id, reverse) = match r {
                    RowRef::Id(id) => (id, false),
                    RowRef::Directed { id, reverse } => (id, *reverse),
                };
                let row = by_id.get(id.as_str()).ok_or_else(|| {
                    param(
                        &format!("order.rows[{i}]"),
                        format!("no row {id:?} in this plant version"),
                    )
                })?;
                if !listed.insert(id.as_str()) {
                    return Err(param(
                        &format!("order.rows[{i}]"),
                        format!("row {id:?} is listed twice"),
                    ));
                }
                out.push(MissionRow {
                    row: (*row).clone(),
                    reverse,
                });
            }
            Ok(out)
        }
        Order::Serpentine { start_corner } => Ok(serpentine(plant, p, *start_corner)),
    }
}

fn serpentine(plant: &PlantContent, p: &PlanParams, corner: Corner) -> Vec<MissionRow> {
    // Mean axis of the rows: average of doubled headings, so that a row
    // drawn end -> start counts the same as one drawn start -> end.
    let (s, c) = plant.rows.iter().fold((0.0, 0.0), |(s, c), r| {
        let h = 2.0 * r.heading_rad();
        (s + h.sin(), c + h.cos())
    });
    let theta = s.atan2(c) / 2.0;
    let u = [theta.cos(), theta.sin()];
    let v = [-u[1], u[0]];
    let dot = |a: [f64; 2], b: [f64; 2]| a[0] * b[0] + a[1] * b[1];
    let centre = |r: &Row| [(r.start[0] + r.end[0]) / 2.0, (r.start[1] + r.end[1]) / 2.0];
    let mut sorted: Vec<&Row> = plant.rows.iter().collect();
    sorted.sort_by(|a, b| {
        dot(centre(a), v)
            .total_cmp(&dot(centre(b), v))
            .then_with(|| a.id.cmp(&b.id))
    });
    let n = sorted.len() as f64;
    let mid = plant.rows.iter().fold([0.0, 0.0], |m, r| {
        let c = centre(r);
        [m[0] + c[0] / n, m[1] + c[1] / n]
    });
    let build = |ascending: bool, first_forward: bool| -> Vec<MissionRow> {
        let order: Vec<&Row> = if ascending {
            sorted.clone()
        } else {
            sorted.iter().rev().copied().collect()
        };
        order
            .into_iter()
            .enumerate()
            .map(|(k, r)| {
                let along_u = (k % 2 == 0) == first_forward;
                let drawn_along_u = dot([r.end[0] - r.start[0], r.end[1] - r.start[1]], u) >= 0.0;
                MissionRow {
                    row: r.clone(),
                    reverse: along_u != drawn_along_u,
                }
            })
            .collect()
    };
    let home = p.home.unwrap_or(plant.origin);
    let home_ne = LocalFrame::new(plant.origin)
        .map(|f| {
            let h = f.to_ned(&home);
            [h[0], h[1]]
        })
        .unwrap_or([0.0, 0.0]);
    let score = |rows: &[MissionRow]| -> f64 {
        let e = rows[0].entry();
        match corner {
            Corner::NearestHome => -dist(e, home_ne),
            Corner::NorthWest => (e[0] - mid[0]) - (e[1] - mid[1]),
            Corner::NorthEast => (e[0] - mid[0]) + (e[1] - mid[1]),
            Corner::SouthWest => -(e[0] - mid[0]) - (e[1] - mid[1]),
            Corner::SouthEast => -(e[0] - mid[0]) + (e[1] - mid[1]),
        }
    };
    let mut best: Option<(f64, Vec<MissionRow>)> = None;
    for (asc, fwd) in [(true, true), (true, false), (false, true), (false, false)] {
        let rows = build(asc, fwd);
        let s = score(&rows);
        // Strictly better only (1 mm): ties keep the first candidate, so the
        // plan does not flip on float noise.
        if best.as_ref().is_none_or(|(b, _)| s > b + 1e-3) {
            best = Some((s, rows));
        }
    }
    best.expect("four candidates").1
}

#[cfg(test)]
mod tests {
    use super::*;
    use rowpilot_core::Plant;

    /// A 1-inch-type camera: 13.2 mm wide, 8.8 mm focal, 5472 x 3648 px
    /// (2.41 um pixels): the footprint is 1.5 h across and h along.
    fn params() -> PlanParams {
        serde_json::from_value(serde_json::json!({
            "camera": {"sensor_width_mm": 13.2, "focal_mm": 8.8, "width_px": 5472, "height_px": 3648},
            "height_m": 12.0,
        }))
        .unwrap()
    }

    /// Four rows heading north, 6 m apart eastwards, 100 m long, 2 m wide.
    fn plant() -> PlantContent {
        PlantContent {
            origin: GeoPoint::new(45.0, 9.0, 100.0).unwrap(),
            rows: Plant::regular([0.0, 0.0], 0.0, 4, 100.0, 6.0, 2.0, 1.0).rows,
        }
    }

    #[test]
    fn gsd_and_altitude_give_each_other() {
        let pc = plant();
        let mut p = params();
        let a = plan(&pc, &p, "m").unwrap().stats;
        let gsd_per_m = 13.2e-3 / 5472.0 / 8.8e-3;
        assert!((a.gsd_cm - 12.0 * gsd_per_m * 100.0).abs() < 1e-12);
        assert!((a.footprint_across_m - 12.0 * gsd_per_m * 5472.0).abs() < 1e-9);
        assert!((a.footprint_across_m - 18.0).abs() < 1e-9); // 12 * 13.2 / 8.8
        assert!((a.footprint_along_m - 12.0).abs() < 1e-9);
        p.height_m = None;
        p.gsd_cm = Some(a.gsd_cm);
        let b = plan(&pc, &p, "m").unwrap().stats;
        assert!((b.height_m - 12.0).abs() < 1e-9, "{}", b.height_m);
        p.height_m = Some(12.0);
        let e = plan(&pc, &p, "m").unwrap_err();
        assert!(e.to_string().starts_with("gsd_cm: give exactly one"), "{e}");
    }

    #[test]
    fn a_row_wider_than_the_footprint_is_refused_with_the_height_that_fits() {
        let pc = plant();
        let mut p = params();
        // Footprint across = 1.5 h; 2 m row + 2 x 1 m margin = 4 m -> 2.67 m.
        p.height_m = Some(2.0);
        let e = plan(&pc, &p, "m").unwrap_err().to_string();
        assert!(e.contains("needs 4.00 m across"), "{e}");
        assert!(e.contains("footprint is 3.00 m across"), "{e}");
        assert!(e.contains("at least 2.7 m above the panels"), "{e}");
        p.height_m = Some(2.7);
        plan(&pc, &p, "m").unwrap();
    }

    #[test]
    fn speed_is_capped_by_front_overlap_and_interval() {
        let mut p = params();
        // Along-track footprint 12 m; 80 % overlap -> 2.4 m per image; one
        // image every 2 s -> 1.2 m/s.
        p.speed_m_s = Some(5.0);
        p.front_overlap = Some(0.8);
        p.capture_interval_s = Some(2.0);
        let r = plan(&plant(), &p, "m").unwrap();
        assert!((r.stats.speed_m_s - 1.2).abs() < 1e-9);
        assert_eq!(
            r.stats.speed_cap_m_s.map(|c| (c * 1e9).round()),
            Some(1.2e9)
        );
        assert!(r.notes[0].contains("capped"), "{:?}", r.notes);
        p.speed_m_s = Some(1.0);
        assert_eq!(plan(&plant(), &p, "m").unwrap().stats.speed_m_s, 1.0);
        p.capture_interval_s = None;
        let e = plan(&plant(), &p, "m").unwrap_err();
        assert!(e.to_string().starts_with("capture_interval_s"), "{e}");
    }

    #[test]
    fn serpentine_starts_at_the_chosen_corner_and_alternates() {
        let pc = plant();
        let mut p = params();
        // Rows R1..R4 from west (east = 0) to east (east = 18), south ends at
        // north = 0.
        let ids = |r: &Plan| -> Vec<(String, bool)> {
            r.sorties[0]
                .mission
                .rows
                .iter()
                .map(|m| (m.row.id.clone(), m.reverse))
                .collect()
        };
        p.order = Order::Serpentine {
            start_corner: Corner::SouthWest,
        };
        let r = plan(&pc, &p, "m").unwrap();
        let west_first: Vec<String> = ids(&r).into_iter().map(|x| x.0).collect();
        assert_eq!(west_first, ["R1", "R2", "R3", "R4"]);
        let first = &r.sorties[0].mission.rows[0];
        assert!(
            first.entry()[0] < 1.0 && first.entry()[1] < 1.0,
            "{:?}",
            first.entry()
        );
        let m = &r.sorties[0].mission.rows;
        for w in m.windows(2) {
            // Alternate directions: courses differ by 180 degrees.
            let d = (w[0].course_rad() - w[1].course_rad()).abs().to_degrees();
            assert!((d - 180.0).abs() < 1e-6, "{d}");
            // Adjacent rows: 6 m apart.
            assert!((dist(w[0].exit(), w[1].entry()) - 6.0).abs() < 1e-6);
        }
        p.order = Order::Serpentine {
            start_corner: Corner::NorthEast,
        };
        let r2 = plan(&pc, &p, "m").unwrap();
        let e = r2.sorties[0].mission.rows[0].entry();
        assert!(
            (e[0] - 100.0).abs() < 1e-6 && (e[1] - 18.0).abs() < 1e-6,
            "{e:?}"
        );
        let east_first: Vec<String> = ids(&r2).into_iter().map(|x| x.0).collect();
        assert_eq!(east_first, ["R4", "R3", "R2", "R1"]);
        // Deterministic: the same input gives the same plan.
        assert_eq!(plan(&pc, &p, "m").unwrap(), r2);
    }

    #[test]
    fn a_given_order_is_kept_and_bad_ids_are_named() {
        let mut p = params();
        p.order = serde_json::from_value(serde_json::json!(
            {"kind": "list", "rows": ["R3", {"id": "R1", "reverse": true}]}))
        .unwrap();
        let r = plan(&plant(), &p, "m").unwrap();
        let m = &r.sorties[0].mission.rows;
        assert_eq!((m[0].row.id.as_str(), m[0].reverse), ("R3", false));
        assert_eq!((m[1].row.id.as_str(), m[1].reverse), ("R1", true));
        p.order = Order::List {
            rows: vec![RowRef::Id("R9".into())],
        };
        let e = plan(&plant(), &p, "m").unwrap_err().to_string();
        assert_eq!(e, "order.rows[0]: no row \"R9\" in this plant version");
    }

    #[test]
    fn the_battery_splits_rows_into_sorties() {
        let mut p = params();
        p.speed_m_s = Some(5.0);
        p.transit_height_m = Some(20.0);
        p.order = Order::Serpentine {
            start_corner: Corner::SouthWest,
        };
        let whole = plan(&plant(), &p, "m").unwrap();
        assert_eq!(whole.stats.sorties, 1);
        // A row is 115 m at 5 m/s = 23 s; take-off 8 s, descend 4.67 s,
        // return climb 2.8 s + landing 13.3 s: two rows with a 6 m hop and a
        // 4 s turn take about 85 s; four rows about 146 s.
        let t = whole.stats.flight_time_s;
        assert!(t > 100.0 && t < 200.0, "{t}");
        p.battery = Some(Battery {
            flight_time_s: 110.0,
            reserve_fraction: 0.1,
        });
        let split = plan(&plant(), &p, "m").unwrap();
        assert_eq!(split.stats.rows_per_sortie, vec![2, 2]);
        for s in &split.sorties {
            assert!(s.stats.flight_time_s <= 99.0, "{}", s.stats.flight_time_s);
            assert_eq!(s.mission.end_action, EndAction::Rtl);
            s.mission.validate().unwrap();
        }
        assert_eq!(split.sorties[1].mission.id, "m-s2");
        // Each sortie names the plant's rows it leaves to the other, so the
        // vision side knows the whole pattern around its rows.
        assert!(whole.sorties[0].mission.rows_complete);
        assert!(whole.sorties[0].mission.other_rows.is_empty());
        let whole_plant = plant();
        for (k, s) in split.sorties.iter().enumerate() {
            let m = &s.mission;
            assert!(m.rows_complete, "sortie {k}");
            let mut ids: Vec<&str> = (m.rows.iter().map(|r| r.row.id.as_str()))
                .chain(m.other_rows.iter().map(|r| r.id.as_str()))
                .collect();
            ids.sort();
            let mut all: Vec<&str> = whole_plant.rows.iter().map(|r| r.id.as_str()).collect();
            all.sort();
            assert_eq!(ids, all, "sortie {k}: flown and named are the plant");
        }
        p.battery = Some(Battery {
            flight_time_s: 30.0,
            reserve_fraction: 0.0,
        });
        let e = plan(&plant(), &p, "m").unwrap_err().to_string();
        assert!(e.contains("alone needs"), "{e}");
    }

    #[test]
    fn rows_are_split_between_vehicles_in_runs_of_neighbours() {
        // Ten rows of 60 m and two of 150 m: three vehicles get runs of
        // neighbouring rows of about equal length, each with its sorties.
        let mut rows = Plant::regular([0.0, 0.0], 0.0, 12, 60.0, 6.0, 2.0, 1.0).rows;
        for r in rows.iter_mut().skip(10) {
            r.end = [150.0, r.end[1]];
        }
        let plant = PlantContent {
            origin: GeoPoint::new(45.0, 9.0, 100.0).unwrap(),
            rows,
        };
        let mut p = params();
        p.vehicles = Some(3);
        p.end_action = EndAction::Land;
        let split = plan(&plant, &p, "m").unwrap();
        assert_eq!(split.stats.vehicles, 3);
        let mut per_vehicle = [Vec::new(), Vec::new(), Vec::new()];
        for s in &split.sorties {
            per_vehicle[s.vehicle - 1].extend(s.stats.row_ids.iter().cloned());
        }
        let lengths: Vec<f64> = per_vehicle
            .iter()
            .map(|ids| {
                ids.iter()
                    .map(|id| plant.rows.iter().find(|r| &r.id == id).unwrap().length_m() + 15.0)
                    .sum()
            })
            .collect();
        let total: f64 = lengths.iter().sum();
        for (v, l) in lengths.iter().enumerate() {
            // Within one long row of a third each.
            assert!(
                (l - total / 3.0).abs() <= 165.0,
                "vehicle {}: {l} of {total}",
                v + 1
            );
        }
        // Every row flown once, by one vehicle, in runs of neighbours in
        // the flight order.
        let order: Vec<String> = split
            .sorties
            .iter()
            .flat_map(|s| s.stats.row_ids.clone())
            .collect();
        assert_eq!(order.len(), 12);
        let vehicles: Vec<usize> = split.sorties.iter().map(|s| s.vehicle).collect();
        assert!(vehicles.windows(2).all(|w| w[0] <= w[1]), "{vehicles:?}");
        // Each vehicle's last sortie ends as asked, none in between.
        for (k, s) in split.sorties.iter().enumerate() {
            s.mission.validate().unwrap();
            let last = split
                .sorties
                .get(k + 1)
                .is_none_or(|n| n.vehicle != s.vehicle);
            let want = if last {
                EndAction::Land
            } else {
                EndAction::Rtl
            };
            assert_eq!(s.mission.end_action, want, "sortie {k}");
        }
        assert!(split.notes.iter().any(|n| n.contains("3 vehicles share")));
        // One vehicle, the default: the plan as before.
        assert_eq!(plan(&plant, &params(), "m").unwrap().stats.vehicles, 1);
    }

    #[test]
    fn a_bad_vehicle_count_is_refused_by_name() {
        for (n, want) in [
            (0, "must be 1 to 64"),
            (65, "must be 1 to 64"),
            (5, "each vehicle needs"),
        ] {
            let mut p = params();
            p.vehicles = Some(n);
            let e = plan(&plant(), &p, "m").unwrap_err().to_string();
            assert!(e.contains("vehicles") && e.contains(want), "{n}: {e}");
        }
        // A stored plan from before vehicles existed still reads.
        let mut old = serde_json::to_value(plan(&plant(), &params(), "m").unwrap()).unwrap();
        old["stats"].as_object_mut().unwrap().remove("vehicles");
        old["sorties"][0].as_object_mut().unwrap().remove("vehicle");
        let back: Plan = serde_json::from_value(old).unwrap();
        assert_eq!((back.stats.vehicles, back.sorties[0].vehicle), (1, 1));
    }

    #[test]
    fn items_take_off_fly_each_row_along_its_course_and_end_as_asked() {
        let mut p = params();
        p.transit_height_m = Some(25.0);
        p.end_action = EndAction::Land;
        p.order = Order::Serpentine {
            start_corner: Corner::SouthWest,
        };
        let r = plan(&plant(), &p, "m").unwrap();
        let items = &r.sorties[0].items.items;
        let cmds: Vec<u16> = items.iter().map(|i| i.command).collect();
        // take-off, transit above run-in, then 2 per row, then land.
        assert_eq!(cmds.len(), 1 + 1 + 8 + 1);
        assert_eq!(cmds[0], MAV_CMD_NAV_TAKEOFF);
        assert_eq!(*cmds.last().unwrap(), MAV_CMD_NAV_LAND);
        assert_eq!(items[1].params[6], Some(25.0));
        assert_eq!(items[2].params[6], Some(13.0)); // 12 m above 1 m panels
                                                    // First row flown north (yaw 0), second south (180).
        assert_eq!(items[2].params[3], Some(0.0));
        assert_eq!(items[4].params[3], Some(180.0));
        // Run-in: 10 m before the row's south end.
        let f = LocalFrame::new(plant().origin).unwrap();
        let (lat, lon, _) = items[2].position().unwrap();
        let ned = f.to_ned(&GeoPoint::new(lat, lon, 100.0).unwrap());
        assert!(
            (ned[0] + 10.0).abs() < 1e-3 && ned[1].abs() < 1e-3,
            "{ned:?}"
        );
    }
}
