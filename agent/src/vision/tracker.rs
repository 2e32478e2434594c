//! Keeping the same row across frames. The stateless detector picks the row
//! nearest the image centre; when the vehicle drifts half a row pitch that
//! choice would jump to the neighbour row, and guidance would steer onto it.
//! [`RowTracker`] instead follows the row it locked on while it stays
//! plausible (near where it was, same direction, same width), and re-locks on
//! the nearest row only after it has been lost for a few frames. While a row
//! is being flown, guidance knows better which row in view is the planned
//! one and the tracker only [`follows`](RowTracker::follow) its choice.

use super::{Detection, RowInView};
use rowpilot_core::MidLine;

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    /// Largest jump of the mid-line between frames, as a fraction of the
    /// row's width.
    pub gate_width_frac: f32,
    /// Largest change of direction between frames, degrees.
    pub max_turn_deg: f32,
    /// Allowed ratio of widths between frames.
    pub max_width_ratio: f32,
    /// Frames without the tracked row before re-locking on the nearest.
    pub max_missed: u32,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            gate_width_frac: 0.6,
            max_turn_deg: 10.0,
            max_width_ratio: 1.5,
            max_missed: 5,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Locked {
    midline: MidLine,
    width_px: f32,
}

#[derive(Debug, Default)]
pub struct RowTracker {
    cfg: TrackerConfig,
    locked: Option<Locked>,
    missed: u32,
}

impl RowTracker {
    pub fn new(cfg: TrackerConfig) -> Self {
        Self {
            cfg,
            locked: None,
            missed: 0,
        }
    }

    /// Frames since the tracked row was last seen.
    pub fn missed(&self) -> u32 {
        self.missed
    }

    pub fn is_locked(&self) -> bool {
        self.locked.is_some()
    }

    pub fn reset(&mut self) {
        self.locked = None;
        self.missed = 0;
    }

    /// The index in `d.rows` of the tracked row in this frame, if seen.
    pub fn update(&mut self, d: &Detection) -> Option<usize> {
        if let Some(l) = self.locked {
            let plausible = |r: &RowInView| {
                let dx = (r.midline.x_px - l.midline.x_px).abs() as f32;
                let turn = rowpilot_core::midline::normalise_angle_deg(
                    r.midline.angle_deg - l.midline.angle_deg,
                )
                .abs() as f32;
                let ratio = (r.width_px / l.width_px).max(l.width_px / r.width_px);
                dx <= (self.cfg.gate_width_frac * l.width_px).max(3.0)
                    && turn <= self.cfg.max_turn_deg
                    && ratio <= self.cfg.max_width_ratio
            };
            let best = d
                .rows
                .iter()
                .enumerate()
                .filter(|(_, r)| plausible(r))
                .min_by(|a, b| {
                    let da = (a.1.midline.x_px - l.midline.x_px).abs();
                    let db = (b.1.midline.x_px - l.midline.x_px).abs();
                    da.total_cmp(&db)
                })
                .map(|(i, _)| i);
            if let Some(i) = best {
                self.lock(&d.rows[i]);
                return Some(i);
            }
            self.missed += 1;
            if self.missed <= self.cfg.max_missed {
                return None;
            }
            self.locked = None;
        }
        let i = d.target?;
        self.lock(&d.rows[i]);
        Some(i)
    }

    /// Lock on `r`, chosen by someone who knows better where the row is
    /// (guidance's [`ExpectedRow`](crate::guidance::ExpectedRow)), so that
    /// when that choice is not available the tracker goes on from it.
    pub fn follow(&mut self, r: &RowInView) {
        self.lock(r);
    }

    fn lock(&mut self, r: &RowInView) {
        self.locked = Some(Locked {
            midline: r.midline,
            width_px: r.width_px,
        });
        self.missed = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Detector, DetectorConfig};
    use super::*;
    use image::{GrayImage, Luma};

    /// Two bright rows 200 px apart, shifted by `shift` px.
    /// Two bright rows 200 px apart, shifted by `shift` px, with dark
    /// module frames across them every 40 px.
    fn two_rows(shift: f32) -> GrayImage {
        GrayImage::from_fn(640, 480, |x, y| {
            let x = x as f32 + 0.5 - shift;
            let inside = (x - 220.0).abs() < 40.0 || (x - 420.0).abs() < 40.0;
            let frame = y % 40 < 2;
            Luma([match (inside, frame) {
                (true, false) => 190,
                (true, true) => 110,
                _ => 60,
            }])
        })
    }

    #[test]
    fn keeps_the_row_when_the_neighbour_comes_nearer_the_centre() {
        let mut det = Detector::new(DetectorConfig::default()).unwrap();
        let mut tr = RowTracker::new(TrackerConfig::default());
        // Start: the row at 220 + 60 = 280 is nearest the centre (320).
        let d = det.detect_gray(&two_rows(60.0));
        let i = tr.update(d).unwrap();
        assert!((d.rows[i].midline.x_px - 280.0).abs() < 1.0);
        // Drift left by 10 px per frame until the other row is nearer.
        let mut x = 280.0;
        for k in 1..10 {
            let shift = 60.0 - 10.0 * k as f32;
            let d = det.detect_gray(&two_rows(shift));
            let i = tr.update(d).expect("tracked");
            x = d.rows[i].midline.x_px;
            assert!((x - (220.0 + shift as f64)).abs() < 1.0, "frame {k}: {x}");
        }
        // The stateless choice has moved to the other row by now.
        let d = det.detect_gray(&two_rows(-30.0));
        assert!((d.target_row().unwrap().midline.x_px - 390.0).abs() < 1.0);
        assert!(x < 200.0);
    }

    #[test]
    fn relocks_after_the_row_is_lost() {
        let mut det = Detector::new(DetectorConfig::default()).unwrap();
        let mut tr = RowTracker::new(TrackerConfig {
            max_missed: 2,
            ..Default::default()
        });
        tr.update(det.detect_gray(&two_rows(60.0))).unwrap();
        let blank = GrayImage::from_pixel(640, 480, Luma([60]));
        assert!(tr.update(det.detect_gray(&blank)).is_none());
        assert!(tr.update(det.detect_gray(&blank)).is_none());
        assert_eq!(tr.missed(), 2);
        // Rows at 350 and 550, none within the gate of the old 280: after
        // max_missed frames, lock on the one nearest the centre.
        let d = det.detect_gray(&two_rows(130.0));
        let i = tr.update(d).unwrap();
        assert!((d.rows[i].midline.x_px - 350.0).abs() < 1.0);
        assert_eq!(tr.missed(), 0);
    }
}
