//! The plant's rows beside a sortie that it does not fly: found through a
//! grid of the rows' mid-points, so planning stays linear in the rows.

use super::*;

/// Rows of the plant a sortie does not fly are named beside it within this
/// distance of its rows' bounding box, metres: four pitches of a usual
/// plant, as many as the vision side weighs on each side of a row.
pub(super) const BESIDE_MARGIN_M: f64 = 30.0;

/// Most rows named beside a sortie: a mission message, and a stored plan
/// of hundreds of sorties, stay small.
pub(super) const MAX_BESIDE_ROWS: usize = 64;

/// The plant's rows by the [`BESIDE_MARGIN_M`] cell their mid-point lies
/// in: a sortie's rows beside it are then found among the cells around its
/// own, so that planning stays linear in the plant's rows however many
/// sorties it makes.
pub(super) struct RowGrid<'a> {
    pub(super) rows: &'a [Row],
    pub(super) cells: HashMap<(i64, i64), Vec<usize>>,
}

impl<'a> RowGrid<'a> {
    pub(super) fn new(rows: &'a [Row]) -> Self {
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
    pub(super) fn of(&self, group: &[MissionRow]) -> (Vec<Row>, bool) {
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

pub(super) fn mid(r: &Row) -> [f64; 2] {
    [(r.start[0] + r.end[0]) / 2.0, (r.start[1] + r.end[1]) / 2.0]
}

pub(super) fn cell_of(p: [f64; 2]) -> (i64, i64) {
    let c = |v: f64| (v / BESIDE_MARGIN_M).floor() as i64;
    (c(p[0]), c(p[1]))
}
