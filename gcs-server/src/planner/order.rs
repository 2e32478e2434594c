//! The order the rows are flown in: a given list, or the serpentine from
//! a corner (or the end nearest home).

use super::*;

/// The rows in flight order with their directions.
pub(super) fn order_rows(
    plant: &PlantContent,
    p: &PlanParams,
) -> Result<Vec<MissionRow>, PlanError> {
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

pub(super) fn serpentine(plant: &PlantContent, p: &PlanParams, corner: Corner) -> Vec<MissionRow> {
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
