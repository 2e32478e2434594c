//! Drawing a detection over its frame: the edges of every row in view, the
//! target row's edges and mid-line, and the image centre. The agent streams
//! these frames to the ground station; `rowpilot-agent detect --overlay`
//! writes them for inspection.

use super::Detection;
use image::{Rgb, RgbImage};
use imageproc::drawing::{draw_cross_mut, draw_line_segment_mut};
use rowpilot_core::MidLine;

const TARGET_EDGE: Rgb<u8> = Rgb([0, 255, 0]);
const OTHER_EDGE: Rgb<u8> = Rgb([255, 200, 0]);
const MID_LINE: Rgb<u8> = Rgb([255, 0, 255]);
const CENTRE: Rgb<u8> = Rgb([0, 200, 255]);

/// Draw `d` onto `img` (the frame it was detected in).
pub fn draw_detection(img: &mut RgbImage, d: &Detection) {
    let h = img.height() as f64;
    for (i, r) in d.rows.iter().enumerate() {
        let colour = if Some(i) == d.target {
            TARGET_EDGE
        } else {
            OTHER_EDGE
        };
        for m in [r.left_midline, r.right_midline].into_iter().flatten() {
            draw_midline(img, &m, h, colour, 1);
        }
        if Some(i) == d.target {
            draw_midline(img, &r.midline, h, MID_LINE, 2);
        }
    }
    let (cx, cy) = (img.width() as i32 / 2, img.height() as i32 / 2);
    for d in -1..=1 {
        draw_cross_mut(img, CENTRE, cx + d, cy);
        draw_cross_mut(img, CENTRE, cx, cy + d);
    }
}

fn draw_midline(img: &mut RgbImage, m: &MidLine, h: f64, colour: Rgb<u8>, half_width: i32) {
    let (x0, x1) = (m.x_at(0.0, h), m.x_at(h, h));
    for k in -half_width..=half_width {
        let k = k as f64;
        draw_line_segment_mut(
            img,
            ((x0 + k) as f32, 0.0),
            ((x1 + k) as f32, h as f32),
            colour,
        );
    }
}
