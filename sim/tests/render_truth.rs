//! The renderer and the truth against geometry worked out independently:
//! a straight-down camera over one row, the sign of yaw, roll and an
//! arbitrary attitude against a hand-written pinhole projection.

use nalgebra::{Matrix3, Vector3};
use rowpilot_core::{CameraModel, MidLine, Plant};
use rowpilot_sim::camera::{render, row_truth, Modality, Pose, PostFx, RowTruth};
use rowpilot_sim::world::{GroundLook, Look, World};

const GROUND: f32 = 130.0;

/// One row, 100 m long and 3 m wide, heading `heading_deg`, centred on the
/// origin, panels 1.5 m up, on a flat gray ground, dark frames, no glare,
/// sun overhead (the shadow hides under the row).
fn one_row(heading_deg: f64) -> World {
    let h = heading_deg.to_radians();
    let start = [-50.0 * h.cos(), -50.0 * h.sin()];
    let plant = Plant::regular(start, heading_deg, 1, 100.0, 10.0, 3.0, 1.5);
    let mut look = Look {
        ground: GroundLook::flat([GROUND; 3]),
        ..Look::default()
    };
    look.panels.frame_rgb = [30.0, 30.0, 34.0];
    World::new(plant, look).unwrap()
}

fn cam() -> CameraModel {
    CameraModel::from_hfov(640, 480, 60.0).unwrap()
}

fn luma(img: &image::RgbImage, x: u32, y: u32) -> f64 {
    let p = img.get_pixel(x, y).0;
    0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64
}

/// The dark band along image row `y`: (centre, width) in pixels, from the
/// per-pixel panel coverage (0 on ground, 1 on panels), so anti-aliased
/// edge pixels count by their fraction.
fn band(img: &image::RgbImage, y: u32) -> (f64, f64) {
    let w = img.width();
    let dark: Vec<f64> = (0..w).map(|x| luma(img, x, y)).collect();
    let mut inside: Vec<f64> = dark.iter().copied().filter(|l| *l < 80.0).collect();
    inside.sort_by(f64::total_cmp);
    let panel = inside[inside.len() / 2];
    let ground = GROUND as f64;
    let (mut sum, mut moment) = (0.0, 0.0);
    for (x, l) in dark.iter().enumerate() {
        let c = ((ground - l) / (ground - panel)).clamp(0.0, 1.0);
        sum += c;
        moment += c * (x as f64 + 0.5);
    }
    (moment / sum, sum)
}

fn rgb(world: &World, pose: &Pose) -> image::RgbImage {
    render(world, &cam(), pose, Modality::Rgb, &PostFx::none()).to_rgb8()
}

#[test]
fn nadir_band_matches_truth() {
    let world = one_row(0.0);
    // 1.3 m east of the row's centre line, 25 m above the panels.
    let pose = Pose::level(0.0, 1.3, 26.5, 0.0);
    let t = row_truth(&world.plant.rows[0], &cam(), &pose).unwrap();
    assert!(t.midline.angle_deg.abs() < 1e-9);
    let f = cam().focal_px;
    assert!((t.midline.x_px - (320.0 - 1.3 * f / 25.0)).abs() < 1e-9);
    assert!((t.width_px - 3.0 * f / 25.0).abs() < 1e-9);
    let img = rgb(&world, &pose);
    let (centre, width) = band(&img, 240);
    assert!(
        (centre - t.midline.x_px).abs() < 1.0,
        "centre {centre} vs {t:?}"
    );
    assert!((width - t.width_px).abs() < 1.0, "width {width} vs {t:?}");
}

#[test]
fn yawing_clockwise_turns_the_row_anticlockwise() {
    let world = one_row(30.0);
    // Vehicle heading 40 deg, row heading 30 deg: yaw +10 relative.
    let pose = Pose::level(0.0, 0.0, 26.5, 40f64.to_radians());
    let t = row_truth(&world.plant.rows[0], &cam(), &pose).unwrap();
    assert!((t.midline.angle_deg + 10.0).abs() < 1e-9, "{t:?}");
    // In the image: the band's top is left of its bottom.
    let img = rgb(&world, &pose);
    let (top, _) = band(&img, 120);
    let (bottom, _) = band(&img, 360);
    assert!(top < bottom - 10.0, "top {top}, bottom {bottom}");
    let measured = MidLine::through((top, 120.5), (bottom, 360.5), 480.0).unwrap();
    assert!((measured.angle_deg + 10.0).abs() < 0.5, "{measured:?}");
    assert!((t.midline.x_at(120.5, 480.0) - top).abs() < 1.0);
    assert!((t.midline.x_at(360.5, 480.0) - bottom).abs() < 1.0);
}

#[test]
fn rolling_right_moves_the_ground_right_in_the_image() {
    // Roll phi tilts the optical axis to the left of the vehicle, so a point
    // straight below is seen phi to the right of the axis:
    // x = cx + f tan(phi); the row's edges at +-alpha around it.
    let world = one_row(0.0);
    let phi = 5f64.to_radians();
    let depth = 25.0;
    let pose = Pose {
        roll: phi,
        ..Pose::level(0.0, 0.0, depth + 1.5, 0.0)
    };
    let c = cam();
    let t = row_truth(&world.plant.rows[0], &c, &pose).unwrap();
    let f = c.focal_px;
    assert!(
        (t.midline.x_px - (320.0 + f * phi.tan())).abs() < 1e-9,
        "{t:?}"
    );
    assert!(t.midline.angle_deg.abs() < 1e-9);
    let alpha = (1.5f64 / depth).atan();
    let width = f * ((phi + alpha).tan() - (phi - alpha).tan());
    assert!((t.width_px - width).abs() < 1e-9);
    let (centre, w) = band(&rgb(&world, &pose), 240);
    assert!(
        centre > 320.0 + 30.0,
        "band at {centre} should be right of centre"
    );
    assert!((centre - t.midline.x_px).abs() < 1.0 && (w - t.width_px).abs() < 1.0);
}

/// Rz(yaw) Ry(pitch) Rx(roll), written out.
fn body_to_ned(roll: f64, pitch: f64, yaw: f64) -> Matrix3<f64> {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    let rz = Matrix3::new(cy, -sy, 0.0, sy, cy, 0.0, 0.0, 0.0, 1.0);
    let ry = Matrix3::new(cp, 0.0, sp, 0.0, 1.0, 0.0, -sp, 0.0, cp);
    let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, cr, -sr, 0.0, sr, cr);
    rz * ry * rx
}

/// Pinhole projection with the mounting spelled out: image x = body right,
/// image y = body backwards, depth = body down.
fn project(p: Vector3<f64>, pose: &Pose, c: &CameraModel) -> (f64, f64) {
    let b = body_to_ned(pose.roll, pose.pitch, pose.yaw).transpose() * (p - pose.position_ned);
    (
        c.cx + c.focal_px * b.y / b.z,
        c.cy + c.focal_px * -b.x / b.z,
    )
}

#[test]
fn truth_matches_an_independent_projection_at_any_attitude() {
    let c = CameraModel::from_hfov(800, 600, 70.0).unwrap();
    let world = one_row(-35.0);
    let row = &world.plant.rows[0];
    let cases = [
        (4.0, -3.0, 20.0, 1.5, -2.0),
        (-6.0, 5.0, -50.0, -3.0, 1.0),
        (2.5, 6.0, 60.0, 0.0, -4.0),
        (-1.0, -6.0, -5.0, 6.0, 3.0),
    ];
    for (roll, pitch, yaw_rel, north, east) in cases {
        let pose = Pose {
            position_ned: Vector3::new(north, east, -30.0),
            roll: f64::to_radians(roll),
            pitch: f64::to_radians(pitch),
            yaw: f64::to_radians(-35.0 + yaw_rel),
        };
        let t: RowTruth = row_truth(row, &c, &pose).unwrap();
        let on_line = |s: f64| {
            let h = row.heading_rad();
            Vector3::new(s * h.cos(), s * h.sin(), -1.5)
        };
        let expected = MidLine::through(
            project(on_line(-5.0), &pose, &c),
            project(on_line(5.0), &pose, &c),
            600.0,
        )
        .unwrap();
        assert!(
            (t.midline.x_px - expected.x_px).abs() < 1e-6,
            "{t:?} vs {expected:?}"
        );
        assert!((t.midline.angle_deg - expected.angle_deg).abs() < 1e-6);
        let d = expected.distance_to(400.0, 300.0, 600.0);
        assert!((t.centre_distance_px - d).abs() < 1e-6);
    }
}

#[test]
fn thermal_outputs_have_their_pixel_formats() {
    use rowpilot_sim::camera::{Palette, ThermalOutput};
    let world = one_row(0.0);
    let pose = Pose::level(0.0, 0.0, 30.0, 0.0);
    let small = CameraModel::from_hfov(160, 120, 60.0).unwrap();
    let img = |o| render(&world, &small, &pose, Modality::Thermal(o), &PostFx::none());
    let raw = img(ThermalOutput::Raw16).to_luma16();
    // Panels at 45 C over a 28 C ground: kelvin x 100 counts.
    let centre = raw.get_pixel(80, 60).0[0] as f64 / 100.0 - 273.15;
    let side = raw.get_pixel(5, 60).0[0] as f64 / 100.0 - 273.15;
    assert!(
        (centre - 45.0).abs() < 2.5 && (side - 28.0).abs() < 4.0,
        "{centre} {side}"
    );
    let wh = img(ThermalOutput::Gray8 { black_hot: false }).to_luma8();
    let bh = img(ThermalOutput::Gray8 { black_hot: true }).to_luma8();
    assert!(wh.get_pixel(80, 60).0[0] > wh.get_pixel(5, 60).0[0]);
    assert!(bh.get_pixel(80, 60).0[0] < bh.get_pixel(5, 60).0[0]);
    assert!(matches!(
        img(ThermalOutput::Palette(Palette::Ironbow)),
        image::DynamicImage::ImageRgb8(_)
    ));
}

#[test]
fn render_time_of_a_vga_frame() {
    let set = rowpilot_sim::testset::scene(3, 0);
    let world = &set.world;
    let c = CameraModel::from_hfov(640, 480, 60.0).unwrap();
    let post = PostFx {
        blur_sigma: 1.0,
        noise_sigma: 3.0,
        gradient_amp: 0.2,
        vignetting: 0.2,
        ..PostFx::none()
    };
    render(world, &c, &set.pose, Modality::Rgb, &post);
    let t0 = std::time::Instant::now();
    let n = 5;
    for _ in 0..n {
        render(world, &c, &set.pose, Modality::Rgb, &post);
    }
    let ms = t0.elapsed().as_secs_f64() * 1000.0 / n as f64;
    eprintln!("640x480 RGB frame: {ms:.1} ms");
    // Generous: shared CI machines; the target is well under 100 ms.
    assert!(ms < 1000.0);
}
