//! Which of the rows in view is the one the loop follows: [`ExpectedRow`],
//! handed to the vision side each frame, and the plant's [`RowPattern`]
//! around the row, which tells a neighbour from the row when the map is off
//! by about half the pitch.

use super::{RowLine, RowSighting};

/// Where the loop expects the row it follows, handed to the vision side so
/// that of the rows in view it follows the planned one, not the one nearest
/// the image centre (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpectedRow {
    pub(super) line: RowLine,
    pub(super) offset_m: f64,
    pub(super) acquired: bool,
    pub(super) min_confidence: f64,
    pub(super) max_heading_offset_rad: f64,
    /// Before acquisition: where the plant's other rows lie from this one
    /// (see [`RowPattern`]), when the mission knows them all.
    pub(super) pattern: Option<RowPattern>,
    /// During the look past the plant's edge ([`EdgeLook::Looking`]): the
    /// pattern is weighed as before acquisition, so that a row beyond the
    /// one taken is chosen over it.
    pub(super) looking: bool,
}

/// Most candidates weighed against the pattern in one frame.
const PATTERN_MAX_CANDIDATES: usize = 16;

/// Where the plant's rows beside a row lie, right of its flight direction
/// positive, metres: the nearest [`RowPattern::CAPACITY`] of them (no
/// allocation, the pattern rides in every [`ExpectedRow`]). A line in view
/// that lies where the pattern has no row (beyond the plant's edge, in a
/// gap) tells that the row followed is not the one assumed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RowPattern {
    offsets_m: [f64; RowPattern::CAPACITY],
    len: usize,
    /// The nearest row's distance, metres.
    pitch_m: f64,
    /// A line this near a row of the pattern is that row (a quarter of the
    /// pitch), metres.
    tolerance_m: f64,
}

impl RowPattern {
    /// Rows kept, the nearest first.
    pub const CAPACITY: usize = 8;

    /// The pattern of `offsets_m` (the other rows' offsets from this one;
    /// the nearest [`Self::CAPACITY`] are kept), matched within a quarter of
    /// the nearest one's distance. `None` without a row beside.
    pub fn new(offsets_m: &[f64]) -> Option<RowPattern> {
        let mut kept = [f64::NAN; Self::CAPACITY];
        let mut len = 0;
        let mut rest: Vec<f64> = offsets_m
            .iter()
            .copied()
            .filter(|o| o.is_finite() && o.abs() > 0.1)
            .collect();
        rest.sort_by(|a, b| a.abs().total_cmp(&b.abs()));
        for o in rest.into_iter().take(Self::CAPACITY) {
            kept[len] = o;
            len += 1;
        }
        let nearest = kept.first().copied().filter(|o| o.is_finite())?;
        Some(RowPattern {
            offsets_m: kept,
            len,
            pitch_m: nearest.abs(),
            tolerance_m: nearest.abs() / 4.0,
        })
    }

    /// The nearest row's distance, metres.
    pub fn pitch_m(&self) -> f64 {
        self.pitch_m
    }

    /// When this row is at the plant's edge, the side past it: -1 left of
    /// the flight direction, +1 right; `None` with rows on both sides.
    pub(super) fn outward(&self) -> Option<f64> {
        let o = &self.offsets_m[..self.len];
        if o.iter().all(|&x| x > 0.0) {
            Some(-1.0)
        } else if o.iter().all(|&x| x < 0.0) {
            Some(1.0)
        } else {
            None
        }
    }

    /// A row of the plant lies `offset_m` from this one (0: this one).
    fn has_row_at(&self, offset_m: f64) -> bool {
        offset_m.abs() <= self.tolerance_m
            || self.offsets_m[..self.len]
                .iter()
                .any(|o| (offset_m - o).abs() <= self.tolerance_m)
    }

    /// Whether a row of the plant beside this one lies nearer `offset_m`
    /// (from this row) than this row does.
    pub(super) fn nearer_row_than_this(&self, offset_m: f64) -> bool {
        self.offsets_m[..self.len]
            .iter()
            .any(|o| (offset_m - o).abs() < offset_m.abs())
    }

    /// Whether the pattern knows what lies `offset_m` from this row: up to
    /// two pitches past its farthest row on that side (past the plant's
    /// edge a row would be seen there; farther, the rows kept may have been
    /// cut at [`Self::CAPACITY`]).
    fn covers(&self, offset_m: f64) -> bool {
        let reach = self.offsets_m[..self.len]
            .iter()
            .filter(|o| o.signum() == offset_m.signum())
            .map(|o| o.abs())
            .fold(0.0f64, f64::max);
        offset_m.abs() <= reach + 2.0 * self.pitch_m
    }
}

impl ExpectedRow {
    /// The expected lateral offset of the row from the row line the loop
    /// flies, right of the flight direction positive, metres.
    pub fn offset_m(&self) -> f64 {
        self.offset_m
    }

    /// The row has been seen since it started: the expectation is the
    /// filtered observation, not the correction carried from earlier rows.
    pub fn acquired(&self) -> bool {
        self.acquired
    }

    /// Of `candidates` (a sighting and its detector confidence each, all
    /// taken with the vehicle at `vehicle_ne`), the index of the one to
    /// follow: of those the loop would not refuse for their confidence or
    /// direction, the one whose offset is nearest the expected. `None` when
    /// none passes.
    ///
    /// Before the row is acquired, with a [`RowPattern`]: of those, the one
    /// the other lines in view contradict least (a line where the plant has
    /// no row, were this one the planned row), then the nearest. With the
    /// map off by about half the pitch the nearest line is as likely the
    /// neighbour as the row; the plant's edge, or a gap, tells them apart
    /// when it is in view.
    pub fn choose(&self, vehicle_ne: [f64; 2], candidates: &[(RowSighting, f64)]) -> Option<usize> {
        let mut offsets = [(usize::MAX, f64::NAN); PATTERN_MAX_CANDIDATES];
        let mut n = 0;
        for (i, (s, conf)) in candidates.iter().enumerate() {
            if n == PATTERN_MAX_CANDIDATES || !(conf.is_finite() && *conf >= self.min_confidence) {
                continue;
            }
            let Ok(m) = self
                .line
                .measure(vehicle_ne, s, self.max_heading_offset_rad)
            else {
                continue;
            };
            if m.offset_m.is_finite() {
                offsets[n] = (i, m.offset_m);
                n += 1;
            }
        }
        let seen = &offsets[..n];
        let weigh = !self.acquired || self.looking;
        let contradictions = |o: f64| match (weigh, self.pattern) {
            (true, Some(p)) => seen
                .iter()
                .filter(|(_, k)| {
                    let rel = k - o;
                    p.covers(rel) && !p.has_row_at(rel)
                })
                .count(),
            _ => 0,
        };
        seen.iter()
            .map(|&(i, o)| (i, contradictions(o), (o - self.offset_m).abs()))
            .min_by(|a, b| a.1.cmp(&b.1).then(a.2.total_cmp(&b.2)))
            .map(|(i, _, _)| i)
    }
}
