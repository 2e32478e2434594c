//! Where a sample is: its plant, camera and pose, drawn until the view is
//! a usable positive (a target row wide enough) or a clean negative (no
//! panel or shadow in view), and the rows of its truth.

use std::f64::consts::PI;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rowpilot_core::{CameraModel, Plant};

use super::look::finish;
use super::Scene;
use crate::camera::{footprint, row_truths, Pose, RowTruth};
use crate::world::{convex_overlap, Look, Sun, World};

fn rng_for(seed: u64, index: u64) -> ChaCha8Rng {
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    key[8..16].copy_from_slice(&index.to_le_bytes());
    key[16..].copy_from_slice(b"rowpilot-testset");
    ChaCha8Rng::from_seed(key)
}

pub(super) fn uni(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    rng.random_range(lo..hi)
}

pub(super) fn unif(rng: &mut ChaCha8Rng, lo: f32, hi: f32) -> f32 {
    rng.random_range(lo..hi)
}

/// Draw the scene of sample `index` of set `seed`, without rendering it.
pub fn scene(seed: u64, index: u64) -> Scene {
    let mut rng = rng_for(seed, index);
    let negative = rng.random_bool(0.15);
    const SIZES: [((u32, u32), u32); 5] = [
        ((320, 240), 2),
        ((640, 480), 5),
        ((800, 600), 2),
        ((1024, 768), 1),
        ((1280, 960), 1),
    ];
    let total: u32 = SIZES.iter().map(|s| s.1).sum();
    let mut pick = rng.random_range(0..total);
    let (w, h) = SIZES
        .iter()
        .find(|s| {
            let hit = pick < s.1;
            pick = pick.saturating_sub(s.1);
            hit
        })
        .expect("weights cover the range")
        .0;
    let hfov = uni(&mut rng, 40.0, 75.0);
    let cam = CameraModel::from_hfov(w, h, hfov).expect("hfov range is valid");
    for _ in 0..1000 {
        if let Some(s) = try_scene(&mut rng, index, negative, &cam) {
            return s;
        }
    }
    unreachable!("no acceptable pose in 1000 plants: the distribution is broken")
}

fn try_scene(rng: &mut ChaCha8Rng, index: u64, negative: bool, cam: &CameraModel) -> Option<Scene> {
    let (wf, hf) = (cam.width as f64, cam.height as f64);
    let width = uni(rng, 1.5, 4.5);
    let pitch = width * uni(rng, 1.8, 3.0);
    let panel_h = uni(rng, 0.8, 2.0);
    let heading = uni(rng, 0.0, 360.0);
    let n_rows = rng.random_range(4..=24usize);
    let length = uni(rng, 40.0, 160.0);
    let plant = Plant::regular([0.0, 0.0], heading, n_rows, length, pitch, width, panel_h);
    let hd = heading.to_radians();
    let (along, right) = ([hd.cos(), hd.sin()], [-hd.sin(), hd.cos()]);

    // Altitude from the number of rows across the view, then lowered if
    // the rows would come out narrower than the detector can be asked for.
    let rows_across = uni(rng, 1.0, 5.0);
    let f = cam.focal_px;
    let mut above_panels = rows_across * pitch * f / wf;
    above_panels = above_panels.min(width * f / 13.0);
    let altitude = above_panels + panel_h;
    let fp_w = above_panels * wf / f;
    let fp_h = above_panels * hf / f;

    let yaw_rel = if rng.random_bool(0.9) {
        uni(rng, -30.0, 30.0)
    } else {
        uni(rng, -60.0, 60.0)
    };
    let reverse = if rng.random_bool(0.5) { 180.0 } else { 0.0 };
    let yaw = (heading + yaw_rel + reverse).to_radians();
    let sun = Sun {
        azimuth_rad: uni(rng, 0.0, 2.0 * PI),
        elevation_rad: uni(rng, 25.0, 70.0).to_radians(),
        shadow_gain: unif(rng, 0.35, 0.6),
    };
    let near_end = !negative && rng.random_bool(0.2);

    for _ in 0..30 {
        let roll = uni(rng, -6.0, 6.0).to_radians();
        let pitch_att = uni(rng, -6.0, 6.0).to_radians();
        let (a, c) = if negative {
            // Beside the plant, or beyond its ends, clear of it and of its
            // shadows.
            let diag = fp_w.hypot(fp_h);
            let clear = diag * uni(rng, 0.7, 2.0) + width + 6.0;
            let span = (n_rows - 1) as f64 * pitch;
            match rng.random_range(0..4) {
                0 => (uni(rng, -0.2, 1.2) * length, -clear),
                1 => (uni(rng, -0.2, 1.2) * length, span + clear),
                2 => (-clear, uni(rng, -0.2, 1.2) * span),
                _ => (length + clear, uni(rng, -0.2, 1.2) * span),
            }
        } else {
            let target = rng.random_range(0..n_rows) as f64;
            let lateral = target * pitch + uni(rng, -0.5, 0.5) * pitch;
            let a = if near_end {
                let inward = uni(rng, -0.05, 0.4) * fp_h;
                if rng.random_bool(0.5) {
                    inward
                } else {
                    length - inward
                }
            } else if length > 2.0 * fp_h {
                uni(rng, fp_h, length - fp_h)
            } else {
                length / 2.0
            };
            (a, lateral)
        };
        let n = a * along[0] + c * right[0];
        let e = a * along[1] + c * right[1];
        let pose = Pose {
            position_ned: Vector3::new(n, e, -altitude),
            roll,
            pitch: pitch_att,
            yaw,
        };
        let truths = row_truths(&plant, cam, &pose);
        let (rows, target, ambiguous) = select(&truths, wf, hf);
        if negative {
            let Some(view) = footprint(cam, &pose, -panel_h) else {
                continue;
            };
            let ground = footprint(cam, &pose, 0.0)?;
            let s = sun.towards_sun(panel_h);
            let clear = World::new(plant.clone(), Look::default())
                .expect("regular plants are valid")
                .frames()
                .iter()
                .all(|fr| {
                    !convex_overlap(&view, &fr.corners([0.0, 0.0]), 0.5)
                        && !convex_overlap(&ground, &fr.corners([-s[0], -s[1]]), 0.5)
                });
            if !clear || truths.iter().any(|(_, t)| t.visible_len_px > 0.0) {
                continue;
            }
        } else {
            match target {
                Some(t) if rows[t].width_px >= 12.0 => {}
                _ => continue,
            }
            if near_end && !rows[target?].end_in_view {
                continue;
            }
        }
        let centre = [n, e];
        let ctx = Ctx {
            centre,
            heading_rad: hd,
            fp: fp_w.max(fp_h),
            negative,
            near_end: near_end.then(|| {
                // The end in view: the one nearer the camera.
                if a < length / 2.0 {
                    ([0.0, 0.0], -1.0)
                } else {
                    ([length * along[0], length * along[1]], 1.0)
                }
            }),
            along,
            right,
            span: (n_rows - 1) as f64 * pitch,
        };
        return Some(finish(
            rng,
            index,
            cam,
            plant,
            pose,
            sun,
            &ctx,
            rows,
            target,
            ambiguous,
            SceneNumbers {
                altitude,
                yaw_rel,
                width,
                pitch,
                panel_h,
                n_rows,
            },
        ));
    }
    None
}

/// Rows kept in the truth, the target among them, and ambiguity.
fn select(truths: &[(usize, RowTruth)], w: f64, h: f64) -> (Vec<RowTruth>, Option<usize>, bool) {
    let rows: Vec<RowTruth> = truths
        .iter()
        .filter(|(_, t)| t.visible_len_px >= 0.2 * h)
        .map(|(_, t)| t.clone())
        .collect();
    let mut eligible: Vec<usize> = (0..rows.len())
        .filter(|&i| rows[i].visible_len_px >= 0.4 * h)
        .collect();
    eligible.sort_by(|&a, &b| {
        rows[a]
            .centre_distance_px
            .total_cmp(&rows[b].centre_distance_px)
    });
    let target = eligible.first().copied();
    let ambiguous = eligible.len() >= 2
        && rows[eligible[1]].centre_distance_px - rows[eligible[0]].centre_distance_px < 0.02 * w;
    (rows, target, ambiguous)
}

/// Where the view is, for placing distractors and glare in it.
pub(super) struct Ctx {
    pub(super) centre: [f64; 2],
    pub(super) heading_rad: f64,
    pub(super) fp: f64,
    pub(super) negative: bool,
    /// The row end in view and the outward sense along the rows.
    pub(super) near_end: Option<([f64; 2], f64)>,
    pub(super) along: [f64; 2],
    pub(super) right: [f64; 2],
    pub(super) span: f64,
}

pub(super) struct SceneNumbers {
    pub(super) altitude: f64,
    pub(super) yaw_rel: f64,
    pub(super) width: f64,
    pub(super) pitch: f64,
    pub(super) panel_h: f64,
    pub(super) n_rows: usize,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_are_independent_per_index() {
        let a = scene(7, 3);
        let b = scene(7, 3);
        assert_eq!(a.truth, b.truth);
        assert_ne!(scene(7, 4).truth, a.truth);
        assert_ne!(scene(8, 3).truth, a.truth);
    }

    #[test]
    fn targets_are_eligible_and_nearest() {
        for i in 0..60 {
            let t = scene(11, i).truth;
            let h = t.height as f64;
            assert!(t.rows.iter().all(|r| r.visible_len_px >= 0.2 * h));
            if let Some(k) = t.target {
                let d = t.rows[k].centre_distance_px;
                assert!(t.rows[k].visible_len_px >= 0.4 * h);
                assert!(t.rows[k].width_px >= 12.0);
                for r in t.rows.iter().filter(|r| r.visible_len_px >= 0.4 * h) {
                    assert!(r.centre_distance_px >= d);
                }
            } else {
                assert!(t.rows.is_empty());
            }
        }
    }
}
