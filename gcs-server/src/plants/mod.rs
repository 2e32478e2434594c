//! PV plants from files and parameters: GeoJSON and KML import, the regular
//! plant generator, and the checks every plant passes before it is stored.
//!
//! Imported rows are WGS84 geometry; a plant version keeps them as core's
//! [`Row`]s in the local NED frame about a reference point (the mean of all
//! row end points, on the ellipsoid at the given altitude), because that is
//! what the planner and the agent work in. A file is read whole and checked
//! whole before anything is stored: the first fault is returned, naming the
//! feature (by index and id) and what is wrong with it. The plane geometry
//! those checks and the footprint's centre line rest on is in `geometry`.

use rowpilot_core::{GeoPoint, LocalFrame, Plant, Row};
use serde::Deserialize;
use serde_json::Value;
use thiserror::Error;

use crate::store::PlantContent;

mod geometry;

use geometry::{distance_to_line, long_axis, self_intersection};

#[derive(Debug, Error, PartialEq)]
pub enum ImportError {
    #[error("not valid JSON: {0}")]
    Json(String),
    #[error("not valid XML: {0}")]
    Xml(String),
    #[error("{0}")]
    Format(String),
    #[error("feature {index}{id}: {what}")]
    Feature {
        index: usize,
        id: String,
        what: String,
    },
    #[error("the file holds no rows (LineString or Polygon features)")]
    Empty,
}

/// Defaults for what a file may leave out.
#[derive(Debug, Clone, Deserialize, Default)]
pub struct ImportOptions {
    /// Width of rows given as centre lines without a `width_m` property.
    pub width_m: Option<f64>,
    /// Panel height of rows without a `panel_height_m` property.
    pub panel_height_m: Option<f64>,
    /// Altitude of the reference point above the ellipsoid; default 0.
    pub origin_alt_m: Option<f64>,
}

/// What an import produced: the plant and notes on what was skipped.
#[derive(Debug, Clone)]
pub struct Imported {
    pub name: Option<String>,
    pub content: PlantContent,
    pub warnings: Vec<String>,
}

/// One row as read from a file, before it is placed in the local frame.
struct RawRow {
    index: usize,
    id: Option<String>,
    geometry: RawGeometry,
    width_m: Option<f64>,
    panel_height_m: Option<f64>,
}

/// What a file gave so far: its rows, and notes on what it held that is
/// not a row.
#[derive(Default)]
struct Reading {
    raws: Vec<RawRow>,
    warnings: Vec<String>,
}

impl Reading {
    fn row(
        &mut self,
        index: usize,
        id: Option<String>,
        geometry: RawGeometry,
        width_m: Option<f64>,
        panel_height_m: Option<f64>,
    ) {
        self.raws.push(RawRow {
            index,
            id,
            geometry,
            width_m,
            panel_height_m,
        });
    }

    /// Notes what the file held that is not a row, and why it was left out.
    fn skip(&mut self, warning: String) {
        self.warnings.push(warning);
    }

    /// The plant the rows make, placed and checked.
    fn finish(self, name: Option<String>, opts: &ImportOptions) -> Result<Imported, ImportError> {
        Ok(Imported {
            name,
            content: build(self.raws, opts)?,
            warnings: self.warnings,
        })
    }
}

/// A fault of the file's feature `index`, named by its id when it has one.
fn feature_fault(index: usize, id: Option<&str>, what: String) -> ImportError {
    ImportError::Feature {
        index,
        id: id_label(id),
        what,
    }
}

/// " (<id>)" after a feature's index in a message, nothing without an id.
fn id_label(id: Option<&str>) -> String {
    id.map(|i| format!(" ({i})")).unwrap_or_default()
}

enum RawGeometry {
    /// (lon, lat) points of a centre line.
    Line(Vec<[f64; 2]>),
    /// The outer ring of a footprint, (lon, lat).
    Polygon(Vec<[f64; 2]>),
}

/// Largest distance of a centre line's inner points from the straight line
/// between its ends: rows are straight, a bent line is a mistake.
const MAX_BEND_M: f64 = 0.5;

/// Deepest element nesting read from a KML file. Google Earth writes some
/// ten levels (kml, Document, Folders, Placemark, Polygon, ...); the XML
/// parser recurses once per level, so a file nested thousands deep would
/// overflow its stack and end the process.
pub const MAX_XML_DEPTH: usize = 100;
/// Most corners of a row footprint: a PV row's outline has a handful; the
/// self-intersection check is quadratic in them.
pub const MAX_POLYGON_CORNERS: usize = 1000;
/// Most rows in one plant version.
pub const MAX_ROWS: usize = 50_000;
/// Highest panel surface above the ground, metres (trackers and
/// agrivoltaic plants stand a few metres high; roofs are not flown).
pub const MAX_PANEL_HEIGHT_M: f64 = 30.0;
/// Farthest a row end may lie from the plant's reference point, metres.
pub const MAX_PLANT_RADIUS_M: f64 = 20_000.0;
/// The reference point's altitude range, metres (the Dead Sea shore to the
/// highest plateaus, with the geoid's undulation).
pub const ALT_RANGE_M: std::ops::RangeInclusive<f64> = -600.0..=9000.0;
/// Longest row id, characters.
pub const MAX_ROW_ID: usize = 100;

/// Reads GeoJSON or KML, told apart by its first non-blank character.
pub fn import_any(text: &str, opts: &ImportOptions) -> Result<Imported, ImportError> {
    match text.trim_start().chars().next() {
        Some('{') => import_geojson(text, opts),
        Some('<') => import_kml(text, opts),
        _ => Err(ImportError::Format(
            "neither GeoJSON (starts with '{') nor KML (starts with '<')".into(),
        )),
    }
}

pub fn import_geojson(text: &str, opts: &ImportOptions) -> Result<Imported, ImportError> {
    let v: Value = serde_json::from_str(text).map_err(|e| ImportError::Json(e.to_string()))?;
    let features: Vec<Value> = match v.get("type").and_then(Value::as_str) {
        Some("FeatureCollection") => v
            .get("features")
            .and_then(Value::as_array)
            .cloned()
            .ok_or_else(|| ImportError::Format("FeatureCollection has no features array".into()))?,
        Some("Feature") => vec![v.clone()],
        Some(t) => {
            return Err(ImportError::Format(format!(
                "GeoJSON type {t:?}: expected FeatureCollection or Feature"
            )))
        }
        None => return Err(ImportError::Format("GeoJSON has no \"type\"".into())),
    };
    let name = v.get("name").and_then(Value::as_str).map(str::to_string);
    let mut read = Reading::default();
    for (index, f) in features.iter().enumerate() {
        let props = f.get("properties").cloned().unwrap_or(Value::Null);
        let id = ["id", "name"]
            .iter()
            .find_map(|k| match props.get(*k) {
                Some(Value::String(s)) if !s.trim().is_empty() => Some(s.trim().to_string()),
                Some(Value::Number(n)) => Some(n.to_string()),
                _ => None,
            })
            .or_else(|| match f.get("id") {
                Some(Value::String(s)) => Some(s.clone()),
                Some(Value::Number(n)) => Some(n.to_string()),
                _ => None,
            });
        let bad = |what: String| feature_fault(index, id.as_deref(), what);
        let number = |key: &str| -> Result<Option<f64>, ImportError> {
            match props.get(key) {
                None | Some(Value::Null) => Ok(None),
                Some(Value::Number(n)) => Ok(n.as_f64()),
                Some(other) => Err(bad(format!(
                    "properties.{key} must be a number, got {other}"
                ))),
            }
        };
        let width_m = number("width_m")?;
        let panel_height_m = number("panel_height_m")?;
        let geom = f
            .get("geometry")
            .filter(|g| !g.is_null())
            .ok_or_else(|| bad("has no geometry".into()))?;
        let gtype = geom.get("type").and_then(Value::as_str).unwrap_or("");
        let coords = geom.get("coordinates");
        let geometry = match gtype {
            "LineString" => RawGeometry::Line(positions(coords, "coordinates").map_err(bad)?),
            "Polygon" => {
                let rings = coords
                    .and_then(Value::as_array)
                    .filter(|r| !r.is_empty())
                    .ok_or_else(|| bad("Polygon has no coordinates".into()))?;
                if rings.len() > 1 {
                    return Err(bad("Polygon with holes is not a row footprint".into()));
                }
                RawGeometry::Polygon(positions(Some(&rings[0]), "coordinates[0]").map_err(bad)?)
            }
            "Point" | "MultiPoint" => {
                read.skip(format!("feature {index}: {gtype} skipped (not a row)"));
                continue;
            }
            "" => return Err(bad("geometry has no type".into())),
            other => {
                return Err(bad(format!(
                    "geometry {other} is not supported: give each row as a LineString or a Polygon"
                )))
            }
        };
        read.row(index, id, geometry, width_m, panel_height_m);
    }
    read.finish(name, opts)
}

/// (lon, lat) positions of a GeoJSON coordinate array.
fn positions(coords: Option<&Value>, what: &str) -> Result<Vec<[f64; 2]>, String> {
    let arr = coords
        .and_then(Value::as_array)
        .ok_or_else(|| format!("missing {what}"))?;
    arr.iter()
        .enumerate()
        .map(|(i, p)| {
            let p = p
                .as_array()
                .filter(|p| p.len() >= 2)
                .ok_or_else(|| format!("{what}[{i}] is not a [lon, lat] position"))?;
            let lon = p[0]
                .as_f64()
                .ok_or_else(|| format!("{what}[{i}][0] is not a number"))?;
            let lat = p[1]
                .as_f64()
                .ok_or_else(|| format!("{what}[{i}][1] is not a number"))?;
            check_lon_lat(lon, lat).map_err(|e| format!("{what}[{i}]: {e}"))?;
            Ok([lon, lat])
        })
        .collect()
}

fn check_lon_lat(lon: f64, lat: f64) -> Result<(), String> {
    if !(lon.is_finite() && (-180.0..=180.0).contains(&lon)) {
        return Err(format!("longitude {lon} is out of range [-180, 180]"));
    }
    if !(lat.is_finite() && (-90.0..=90.0).contains(&lat)) {
        return Err(format!("latitude {lat} is out of range [-90, 90]"));
    }
    Ok(())
}

/// KML as Google Earth writes it: Placemarks (at any depth of Document and
/// Folder) with a LineString or a Polygon; `ExtendedData/Data` named
/// `width_m` or `panel_height_m` give those values.
pub fn import_kml(text: &str, opts: &ImportOptions) -> Result<Imported, ImportError> {
    check_nesting(text)?;
    let doc = roxmltree::Document::parse(text).map_err(|e| ImportError::Xml(e.to_string()))?;
    if doc.root_element().tag_name().name() != "kml" {
        return Err(ImportError::Format(format!(
            "root element is <{}>, expected <kml>",
            doc.root_element().tag_name().name()
        )));
    }
    let name = doc
        .descendants()
        .find(|n| n.tag_name().name() == "Document")
        .and_then(|d| child(d, "name"))
        .and_then(|n| n.text())
        .map(|s| s.trim().to_string());
    let mut read = Reading::default();
    let placemarks = doc
        .descendants()
        .filter(|n| n.is_element() && n.tag_name().name() == "Placemark");
    for (index, pm) in placemarks.enumerate() {
        let id = child(pm, "name")
            .and_then(|n| n.text())
            .map(|s| s.trim().to_string())
            .filter(|s| !s.is_empty());
        let bad = |what: String| feature_fault(index, id.as_deref(), what);
        let data = |key: &str| -> Result<Option<f64>, ImportError> {
            let node = pm
                .descendants()
                .find(|n| n.tag_name().name() == "Data" && n.attribute("name") == Some(key));
            let Some(node) = node else { return Ok(None) };
            let text = child(node, "value").and_then(|v| v.text()).unwrap_or("");
            text.trim()
                .parse::<f64>()
                .map(Some)
                .map_err(|_| bad(format!("ExtendedData {key} is not a number: {text:?}")))
        };
        let width_m = data("width_m")?;
        let panel_height_m = data("panel_height_m")?;
        let find = |name: &str| pm.descendants().find(|n| n.tag_name().name() == name);
        let coords_of = |n: roxmltree::Node<'_, '_>| -> Result<Vec<[f64; 2]>, ImportError> {
            let c = n
                .descendants()
                .find(|c| c.tag_name().name() == "coordinates")
                .and_then(|c| c.text())
                .ok_or_else(|| bad("missing <coordinates>".into()))?;
            kml_coordinates(c).map_err(bad)
        };
        let geometry = if let Some(ls) = find("LineString") {
            RawGeometry::Line(coords_of(ls)?)
        } else if let Some(poly) = find("Polygon") {
            if find("innerBoundaryIs").is_some() {
                return Err(bad("Polygon with holes is not a row footprint".into()));
            }
            let outer = poly
                .descendants()
                .find(|n| n.tag_name().name() == "outerBoundaryIs")
                .ok_or_else(|| bad("Polygon has no <outerBoundaryIs>".into()))?;
            RawGeometry::Polygon(coords_of(outer)?)
        } else {
            read.skip(format!(
                "placemark {index}{}: no LineString or Polygon, skipped",
                id_label(id.as_deref())
            ));
            continue;
        };
        read.row(index, id, geometry, width_m, panel_height_m);
    }
    read.finish(name, opts)
}

/// Refuses XML nested deeper than [`MAX_XML_DEPTH`] before the (recursive)
/// tree parser sees it; quick-xml reads events in a loop, so any depth is
/// safe to measure.
fn check_nesting(text: &str) -> Result<(), ImportError> {
    use quick_xml::events::Event;
    let mut reader = quick_xml::Reader::from_str(text);
    let mut depth = 0usize;
    loop {
        match reader.read_event() {
            Ok(Event::Start(_)) => {
                depth += 1;
                if depth > MAX_XML_DEPTH {
                    return Err(ImportError::Xml(format!(
                        "elements are nested more than {MAX_XML_DEPTH} deep (at byte {}): \
                         not a plant's KML",
                        reader.buffer_position()
                    )));
                }
            }
            Ok(Event::End(_)) => depth = depth.saturating_sub(1),
            Ok(Event::Eof) => return Ok(()),
            Ok(_) => {}
            Err(e) => {
                return Err(ImportError::Xml(format!(
                    "{e} (at byte {})",
                    reader.error_position()
                )))
            }
        }
    }
}

fn child<'a, 'i>(n: roxmltree::Node<'a, 'i>, name: &str) -> Option<roxmltree::Node<'a, 'i>> {
    n.children()
        .find(|c| c.is_element() && c.tag_name().name() == name)
}

/// KML `lon,lat[,alt]` tuples separated by white space.
fn kml_coordinates(text: &str) -> Result<Vec<[f64; 2]>, String> {
    text.split_whitespace()
        .enumerate()
        .map(|(i, t)| {
            let mut it = t.split(',');
            let mut num = |what: &str| -> Result<f64, String> {
                let s = it
                    .next()
                    .ok_or_else(|| format!("coordinate {i} ({t:?}) has no {what}"))?;
                s.parse::<f64>()
                    .map_err(|_| format!("coordinate {i}: {what} {s:?} is not a number"))
            };
            let lon = num("longitude")?;
            let lat = num("latitude")?;
            check_lon_lat(lon, lat).map_err(|e| format!("coordinate {i}: {e}"))?;
            Ok([lon, lat])
        })
        .collect()
}

/// Places the rows in the local frame and checks them.
fn build(raws: Vec<RawRow>, opts: &ImportOptions) -> Result<PlantContent, ImportError> {
    if raws.is_empty() {
        return Err(ImportError::Empty);
    }
    let all: Vec<[f64; 2]> = raws
        .iter()
        .flat_map(|r| match &r.geometry {
            RawGeometry::Line(p) | RawGeometry::Polygon(p) => p.iter().copied(),
        })
        .collect();
    let n = all.len().max(1) as f64;
    let (lon, lat) = all
        .iter()
        .fold((0.0, 0.0), |(a, b), p| (a + p[0] / n, b + p[1] / n));
    let origin = GeoPoint::new(lat, lon, opts.origin_alt_m.unwrap_or(0.0))
        .map_err(|e| ImportError::Format(format!("origin: {e}")))?;
    let frame = LocalFrame::new(origin).map_err(|e| ImportError::Format(e.to_string()))?;
    let ne = |p: &[f64; 2]| {
        let g = GeoPoint {
            lat_deg: p[1],
            lon_deg: p[0],
            alt_m: origin.alt_m,
        };
        let [n, e, _] = frame.to_ned(&g);
        [n, e]
    };
    let mut rows = Vec::new();
    for (k, r) in raws.into_iter().enumerate() {
        let bad = |what: String| feature_fault(r.index, r.id.as_deref(), what);
        let (start, end, width) = match &r.geometry {
            RawGeometry::Line(pts) => {
                if pts.len() < 2 {
                    return Err(bad("a LineString needs at least two positions".into()));
                }
                let local: Vec<[f64; 2]> = pts.iter().map(ne).collect();
                let (a, b) = (local[0], local[local.len() - 1]);
                for (i, p) in local.iter().enumerate() {
                    let d = distance_to_line(*p, a, b);
                    if d > MAX_BEND_M {
                        return Err(bad(format!(
                            "position {i} is {d:.2} m off the straight line between the ends: \
                             a row's centre line must be straight"
                        )));
                    }
                }
                let width = r.width_m.or(opts.width_m).ok_or_else(|| {
                    bad("a centre line needs properties.width_m (or a default width_m)".into())
                })?;
                (a, b, width)
            }
            RawGeometry::Polygon(pts) => {
                let mut local: Vec<[f64; 2]> = pts.iter().map(ne).collect();
                if local.len() >= 2 && local.first() == local.last() {
                    local.pop();
                }
                if local.len() < 3 {
                    return Err(bad("a Polygon needs at least three corners".into()));
                }
                if local.len() > MAX_POLYGON_CORNERS {
                    return Err(bad(format!(
                        "the polygon has {} corners, more than the {MAX_POLYGON_CORNERS} a row \
                         footprint may have",
                        local.len()
                    )));
                }
                if let Some((i, j)) = self_intersection(&local) {
                    return Err(bad(format!(
                        "the polygon is self-intersecting (edges {i} and {j} cross)"
                    )));
                }
                let (a, b, w) = long_axis(&local);
                (a, b, r.width_m.unwrap_or(w))
            }
        };
        rows.push(Row {
            id: r.id.clone().unwrap_or_else(|| format!("R{}", k + 1)),
            start,
            end,
            width_m: width,
            panel_height_m: r.panel_height_m.or(opts.panel_height_m).unwrap_or(0.0),
        });
    }
    let content = PlantContent { origin, rows };
    check(&content)?;
    Ok(content)
}

/// The checks of every stored plant: core's row checks, unique ids, and
/// bounds on every number that reaches a mission (a panel height of 1e9 m
/// would put waypoints in orbit).
pub fn check(content: &PlantContent) -> Result<(), ImportError> {
    content
        .origin
        .validate()
        .map_err(|e| ImportError::Format(format!("origin: {e}")))?;
    let alt = content.origin.alt_m;
    if !ALT_RANGE_M.contains(&alt) {
        return Err(ImportError::Format(format!(
            "origin: altitude {} m is outside [{}, {}] m",
            short(alt),
            ALT_RANGE_M.start(),
            ALT_RANGE_M.end()
        )));
    }
    if content.rows.is_empty() {
        return Err(ImportError::Empty);
    }
    if content.rows.len() > MAX_ROWS {
        return Err(ImportError::Format(format!(
            "rows: {} rows, more than the {MAX_ROWS} a plant version may hold",
            content.rows.len()
        )));
    }
    let plant = Plant {
        rows: content.rows.clone(),
    };
    if let Err(rowpilot_core::PlantError::BadRow { row, what }) = plant.validate() {
        return Err(ImportError::Feature {
            index: row,
            id: format!(" ({})", content.rows[row].id),
            what: if what == "start and end coincide" {
                "zero-length row: start and end coincide".into()
            } else {
                what
            },
        });
    }
    let mut seen = std::collections::HashMap::with_capacity(content.rows.len());
    for (i, r) in content.rows.iter().enumerate() {
        let bad = |what: String| ImportError::Feature {
            index: i,
            id: format!(" ({})", r.id),
            what,
        };
        if r.id.trim().is_empty() || r.id.chars().count() > MAX_ROW_ID {
            return Err(bad(format!(
                "a row id must be 1 to {MAX_ROW_ID} characters"
            )));
        }
        if r.width_m > 100.0 {
            return Err(bad(format!(
                "width_m {} is over 100 m: not a PV row",
                r.width_m
            )));
        }
        if r.panel_height_m > MAX_PANEL_HEIGHT_M {
            return Err(bad(format!(
                "panel_height_m {} is over {MAX_PANEL_HEIGHT_M} m: not a PV row's panel surface",
                short(r.panel_height_m)
            )));
        }
        let far = [r.start, r.end]
            .iter()
            .map(|p| p[0].hypot(p[1]))
            .fold(0.0, f64::max);
        if far > MAX_PLANT_RADIUS_M {
            return Err(bad(format!(
                "an end lies {far:.0} m from the plant's reference point, over \
                 {MAX_PLANT_RADIUS_M} m"
            )));
        }
        if let Some(j) = seen.insert(r.id.as_str(), i) {
            return Err(bad(format!("duplicate row id (also feature {j})")));
        }
    }
    Ok(())
}

/// A number as a person reads it: 1e300, not three hundred digits.
pub fn short(v: f64) -> String {
    if v.is_finite() && v.abs() >= 1e7 {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// Parameters of a regular plant (`POST /api/plants`).
#[derive(Debug, Clone, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RegularParams {
    pub name: String,
    /// The first row's start, and the plant's reference point.
    pub origin: GeoPoint,
    /// Row direction, degrees from North, clockwise.
    pub heading_deg: f64,
    pub rows: usize,
    pub length_m: f64,
    /// Centre-to-centre spacing; later rows lie to the right of the first.
    pub pitch_m: f64,
    pub width_m: f64,
    #[serde(default)]
    pub panel_height_m: f64,
}

pub fn regular(p: &RegularParams) -> Result<PlantContent, ImportError> {
    let field = |name: &str, what: String| ImportError::Format(format!("{name}: {what}"));
    if p.name.trim().is_empty() {
        return Err(field("name", "must not be empty".into()));
    }
    if !(1..=2000).contains(&p.rows) {
        return Err(field("rows", format!("must be 1..=2000, got {}", p.rows)));
    }
    for (name, v) in [
        ("length_m", p.length_m),
        ("pitch_m", p.pitch_m),
        ("width_m", p.width_m),
    ] {
        if !(v.is_finite() && v > 0.0 && v <= 10_000.0) {
            return Err(field(name, format!("must be in (0, 10000], got {v}")));
        }
    }
    if p.width_m >= p.pitch_m {
        return Err(field(
            "width_m",
            format!(
                "{} m is not less than pitch_m {} m: rows would overlap",
                p.width_m, p.pitch_m
            ),
        ));
    }
    if !p.heading_deg.is_finite() {
        return Err(field("heading_deg", "must be finite".into()));
    }
    if !(p.panel_height_m.is_finite() && (0.0..=MAX_PANEL_HEIGHT_M).contains(&p.panel_height_m)) {
        return Err(field(
            "panel_height_m",
            format!(
                "must be in [0, {MAX_PANEL_HEIGHT_M}] m, got {}",
                short(p.panel_height_m)
            ),
        ));
    }
    p.origin
        .validate()
        .map_err(|e| field("origin", e.to_string()))?;
    let plant = Plant::regular(
        [0.0, 0.0],
        p.heading_deg,
        p.rows,
        p.length_m,
        p.pitch_m,
        p.width_m,
        p.panel_height_m,
    );
    let content = PlantContent {
        origin: p.origin,
        rows: plant.rows,
    };
    check(&content)?;
    Ok(content)
}

/// A row's ends in WGS84 (for exports and the browser).
pub fn row_geo(origin: GeoPoint, row: &Row) -> Option<[GeoPoint; 2]> {
    let f = LocalFrame::new(origin).ok()?;
    let g = |p: [f64; 2]| f.to_geo([p[0], p[1], 0.0]);
    Some([g(row.start), g(row.end)])
}

/// A plant version as GeoJSON (rows as centre lines with their properties).
pub fn to_geojson(content: &PlantContent) -> Value {
    let features: Vec<Value> = content
        .rows
        .iter()
        .filter_map(|r| {
            let [a, b] = row_geo(content.origin, r)?;
            Some(serde_json::json!({
                "type": "Feature",
                "properties": {"id": r.id, "width_m": r.width_m, "panel_height_m": r.panel_height_m},
                "geometry": {"type": "LineString",
                             "coordinates": [[a.lon_deg, a.lat_deg], [b.lon_deg, b.lat_deg]]},
            }))
        })
        .collect();
    serde_json::json!({"type": "FeatureCollection", "features": features})
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A rectangle 40 m x 2 m, long axis north-east, at about (45, 9).
    fn footprint_feature(id: &str, north_offset_m: f64) -> Value {
        let origin = GeoPoint::new(45.0, 9.0, 0.0).unwrap();
        let f = LocalFrame::new(origin).unwrap();
        let h = 45f64.to_radians();
        let (u, v) = ([h.cos(), h.sin()], [-h.sin(), h.cos()]);
        let corners: Vec<Value> = [
            (0.0, -1.0),
            (40.0, -1.0),
            (40.0, 1.0),
            (0.0, 1.0),
            (0.0, -1.0),
        ]
        .iter()
        .map(|(a, b)| {
            let g = f.to_geo([
                north_offset_m + a * u[0] + b * v[0],
                a * u[1] + b * v[1],
                0.0,
            ]);
            serde_json::json!([g.lon_deg, g.lat_deg])
        })
        .collect();
        serde_json::json!({"type": "Feature", "properties": {"id": id, "panel_height_m": 1.5},
                           "geometry": {"type": "Polygon", "coordinates": [corners]}})
    }

    #[test]
    fn polygon_footprints_become_centre_lines() {
        let fc = serde_json::json!({"type": "FeatureCollection", "features": [
            footprint_feature("A", 0.0), footprint_feature("B", 10.0)]});
        let imp = import_geojson(&fc.to_string(), &ImportOptions::default()).unwrap();
        let rows = &imp.content.rows;
        assert_eq!(rows.len(), 2);
        for r in rows {
            assert!((r.length_m() - 40.0).abs() < 0.01, "{}", r.length_m());
            assert!((r.width_m - 2.0).abs() < 0.01, "{}", r.width_m);
            let hd = r.heading_rad().to_degrees().rem_euclid(180.0);
            assert!((hd - 45.0).abs() < 0.05, "{hd}");
            assert_eq!(r.panel_height_m, 1.5);
        }
        assert_eq!(rows[0].id, "A");
    }

    #[test]
    fn line_strings_need_a_width() {
        let fc = r#"{"type":"FeatureCollection","features":[
            {"type":"Feature","properties":{"id":"R1","width_m":3},
             "geometry":{"type":"LineString","coordinates":[[9.0,45.0],[9.0,45.001]]}},
            {"type":"Feature","properties":{"id":"R2"},
             "geometry":{"type":"LineString","coordinates":[[9.0001,45.0],[9.0001,45.001]]}}]}"#;
        let e = import_geojson(fc, &ImportOptions::default()).unwrap_err();
        assert_eq!(
            e.to_string(),
            "feature 1 (R2): a centre line needs properties.width_m (or a default width_m)"
        );
        let opts = ImportOptions {
            width_m: Some(2.5),
            ..Default::default()
        };
        let imp = import_geojson(fc, &opts).unwrap();
        assert_eq!(imp.content.rows[1].width_m, 2.5);
        assert!((imp.content.rows[0].length_m() - 111.1).abs() < 0.2);
    }

    #[test]
    fn bad_geojson_names_the_feature_and_the_fault() {
        let cases = [
            ("{nope", "not valid JSON"),
            ("nope", "neither GeoJSON"),
            (r#"{"type":"Topology"}"#, "Topology"),
            (
                r#"{"type":"Feature","properties":{"id":"X","width_m":2},"geometry":{"type":"LineString"}}"#,
                "feature 0 (X): missing coordinates",
            ),
            (
                r#"{"type":"Feature","properties":{"width_m":2},"geometry":{"type":"LineString","coordinates":[[9,95],[9,45]]}}"#,
                "latitude 95 is out of range",
            ),
            (
                r#"{"type":"Feature","properties":{"width_m":2},"geometry":{"type":"LineString","coordinates":[[9,45],[9,45]]}}"#,
                "zero-length row",
            ),
            (
                r#"{"type":"Feature","properties":{},"geometry":{"type":"Polygon","coordinates":[[[9,45],[9.001,45.001],[9.001,45],[9,45.001],[9,45]]]}}"#,
                "self-intersecting",
            ),
            (
                r#"{"type":"Feature","properties":{"width_m":"2"},"geometry":{"type":"LineString","coordinates":[[9,45],[9,45.1]]}}"#,
                "properties.width_m must be a number",
            ),
            (
                r#"{"type":"FeatureCollection","features":[{"type":"Feature","geometry":{"type":"Point","coordinates":[9,45]}}]}"#,
                "no rows",
            ),
            (
                r#"{"type":"Feature","properties":{"width_m":2},"geometry":{"type":"LineString","coordinates":[[9,45],[9.001,45.0005],[9,45.001]]}}"#,
                "must be straight",
            ),
        ];
        for (text, want) in cases {
            let e = import_any(text, &ImportOptions::default())
                .unwrap_err()
                .to_string();
            assert!(e.contains(want), "{text}: {e}");
        }
    }

    #[test]
    fn duplicate_ids_are_refused() {
        let fc = r#"{"type":"FeatureCollection","features":[
            {"type":"Feature","properties":{"id":"R1","width_m":3},
             "geometry":{"type":"LineString","coordinates":[[9.0,45.0],[9.0,45.001]]}},
            {"type":"Feature","properties":{"id":"R1","width_m":3},
             "geometry":{"type":"LineString","coordinates":[[9.0001,45.0],[9.0001,45.001]]}}]}"#;
        let e = import_geojson(fc, &ImportOptions::default()).unwrap_err();
        assert!(e.to_string().contains("duplicate row id"), "{e}");
    }

    const KML: &str = r#"<?xml version="1.0" encoding="UTF-8"?>
<kml xmlns="http://www.opengis.net/kml/2.2"><Document><name>Plant K</name>
<Folder><name>rows</name>
<Placemark><name>Row 1</name>
 <ExtendedData><Data name="width_m"><value>2.2</value></Data></ExtendedData>
 <LineString><tessellate>1</tessellate><coordinates>
  9.0,45.0,0 9.0,45.0005,0
 </coordinates></LineString></Placemark>
<Placemark><name>Row 2</name>
 <Polygon><outerBoundaryIs><LinearRing><coordinates>
  9.0001,45.0,0 9.00012,45.0,0 9.00012,45.0005,0 9.0001,45.0005,0 9.0001,45.0,0
 </coordinates></LinearRing></outerBoundaryIs></Polygon></Placemark>
<Placemark><name>Pin</name><Point><coordinates>9,45,0</coordinates></Point></Placemark>
</Folder></Document></kml>"#;

    #[test]
    fn kml_as_google_earth_writes_it() {
        let imp = import_any(KML, &ImportOptions::default()).unwrap();
        assert_eq!(imp.name.as_deref(), Some("Plant K"));
        let rows = &imp.content.rows;
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].id, "Row 1");
        assert_eq!(rows[0].width_m, 2.2);
        // 0.00002 degrees of longitude at 45 N is 1.58 m.
        assert!(
            (rows[1].width_m - 1.577).abs() < 0.01,
            "{}",
            rows[1].width_m
        );
        assert!(
            (rows[1].length_m() - 55.57).abs() < 0.05,
            "{}",
            rows[1].length_m()
        );
        assert_eq!(imp.warnings.len(), 1);
    }

    #[test]
    fn bad_kml_is_named() {
        let e = import_any("<kml><Placemark>", &ImportOptions::default()).unwrap_err();
        assert!(e.to_string().starts_with("not valid XML"), "{e}");
        let no_coords = "<kml><Placemark><name>A</name><LineString></LineString></Placemark></kml>";
        let e = import_any(no_coords, &ImportOptions::default()).unwrap_err();
        assert_eq!(e.to_string(), "feature 0 (A): missing <coordinates>");
        let bad = "<kml><Placemark><LineString><coordinates>9,x 9,45</coordinates></LineString></Placemark></kml>";
        let e = import_any(bad, &ImportOptions::default()).unwrap_err();
        assert!(
            e.to_string().contains("latitude \"x\" is not a number"),
            "{e}"
        );
        let e = import_any("<gpx/>", &ImportOptions::default()).unwrap_err();
        assert!(e.to_string().contains("expected <kml>"), "{e}");
    }

    #[test]
    fn regular_plants_are_checked() {
        let mut p = RegularParams {
            name: "r".into(),
            origin: GeoPoint::new(45.0, 9.0, 100.0).unwrap(),
            heading_deg: 10.0,
            rows: 4,
            length_m: 60.0,
            pitch_m: 6.0,
            width_m: 2.0,
            panel_height_m: 1.0,
        };
        assert_eq!(regular(&p).unwrap().rows.len(), 4);
        p.width_m = 7.0;
        assert!(regular(&p).unwrap_err().to_string().contains("overlap"));
        p.width_m = 2.0;
        p.rows = 0;
        assert!(regular(&p).unwrap_err().to_string().starts_with("rows:"));
    }
}
