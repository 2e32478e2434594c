//! How a sample looks: its modality and file format, the panels', ground's
//! and thermal colours, glare, distractors and camera effects, and the
//! labels they give (polarity, distractor kinds).

use std::f64::consts::PI;

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rowpilot_core::{CameraModel, Plant};

use super::geometry::{uni, unif, Ctx, SceneNumbers};
use super::{FrameTruth, SampleMeta, Scene};
use crate::camera::{Modality, Palette, Pose, PostFx, RowTruth, ThermalOutput};
use crate::world::{
    Distractor, Ellipse, Glare, GroundLine, GroundLook, Look, PanelLook, Rgb, Sun, ThermalLook,
    ValueNoise, World,
};

#[allow(clippy::too_many_arguments)]
pub(super) fn finish(
    rng: &mut ChaCha8Rng,
    index: u64,
    cam: &CameraModel,
    plant: Plant,
    pose: Pose,
    sun: Sun,
    ctx: &Ctx,
    rows: Vec<RowTruth>,
    target: Option<usize>,
    ambiguous: bool,
    k: SceneNumbers,
) -> Scene {
    let u = rng.random::<f64>();
    let (modality, name) = if u < 0.55 {
        (Modality::Rgb, "rgb")
    } else if u < 0.72 {
        (
            Modality::Thermal(ThermalOutput::Palette(Palette::Ironbow)),
            "thermal-ironbow",
        )
    } else if u < 0.80 {
        (
            Modality::Thermal(ThermalOutput::Gray8 { black_hot: false }),
            "thermal-gray8",
        )
    } else if u < 0.87 {
        (
            Modality::Thermal(ThermalOutput::Gray8 { black_hot: true }),
            "thermal-gray8-blackhot",
        )
    } else {
        (Modality::Thermal(ThermalOutput::Raw16), "thermal-raw16")
    };
    let file_format = match modality {
        Modality::Rgb if rng.random_bool(0.2) => "jpeg",
        Modality::Thermal(ThermalOutput::Raw16) if rng.random_bool(0.25) => "tiff16",
        Modality::Thermal(ThermalOutput::Raw16) => "png16",
        _ => "png",
    };

    let panels = draw_panels(rng);
    let ground = draw_ground(rng);
    let thermal = draw_thermal(rng);
    let mut glare = Vec::new();
    if modality == Modality::Rgb && !ctx.negative && rng.random_bool(0.5) {
        for _ in 0..rng.random_range(1..=3) {
            glare.push(Glare {
                shape: Ellipse {
                    axes: GroundLine::new(near(rng, ctx, 0.4), uni(rng, 0.0, PI)),
                    semi_m: [uni(rng, 0.6, 3.0), uni(rng, 0.3, 1.5)],
                },
                peak: unif(rng, 40.0, 170.0),
            });
        }
    }
    let distractors = draw_distractors(rng, ctx);

    let polarity_bright = match modality {
        Modality::Rgb => rgb_rows_bright(&panels, &ground),
        Modality::Thermal(out) => {
            let hot = thermal.panel_c > thermal.ground_c;
            let hot_bright = match out {
                ThermalOutput::Palette(p) => p.hot_is_bright(),
                ThermalOutput::Gray8 { black_hot } => !black_hot,
                ThermalOutput::Raw16 => true,
            };
            hot == hot_bright
        }
    };
    let mut kinds: Vec<String> = distractors.iter().map(|d| d.kind().to_string()).collect();
    if !glare.is_empty() {
        kinds.push("glare".into());
    }
    kinds.sort();
    kinds.dedup();

    let post = PostFx {
        gradient_amp: unif(rng, 0.0, 0.3),
        gradient_dir_rad: unif(rng, 0.0, std::f32::consts::TAU),
        vignetting: unif(rng, 0.0, 0.3),
        blur_sigma: unif(rng, 0.4, 1.2),
        noise_sigma: unif(rng, 1.0, 6.0),
        noise_seed: rng.random(),
    };
    let look = Look {
        seed: rng.random(),
        panels,
        ground,
        sun,
        glare,
        distractors,
        thermal,
    };
    let row_end_in_view = target.is_some_and(|t| rows[t].end_in_view);
    let meta = SampleMeta {
        altitude_m: k.altitude,
        hfov_deg: cam.hfov_deg(),
        roll_deg: pose.roll.to_degrees(),
        pitch_deg: pose.pitch.to_degrees(),
        yaw_rel_row_deg: rowpilot_core::midline::normalise_angle_deg(k.yaw_rel),
        modality: name.into(),
        file_format: file_format.into(),
        jpeg_quality: 90,
        blur_sigma: post.blur_sigma as f64,
        noise_sigma: post.noise_sigma as f64,
        gradient_amp: post.gradient_amp as f64,
        vignetting: post.vignetting as f64,
        rows_in_plant: k.n_rows,
        row_width_m: k.width,
        row_pitch_m: k.pitch,
        panel_height_m: k.panel_h,
        sun_elevation_deg: sun.elevation_rad.to_degrees(),
        row_end_in_view,
        polarity: if polarity_bright {
            "bright-rows"
        } else {
            "dark-rows"
        }
        .into(),
        distractors: kinds,
    };
    let mut scene = Scene {
        world: World::new(plant, look).expect("regular plants are valid"),
        camera: *cam,
        pose,
        modality,
        post,
        truth: FrameTruth {
            index,
            width: cam.width,
            height: cam.height,
            rows,
            target,
            ambiguous,
            meta,
        },
    };
    realism(rng, &mut scene);
    scene
}

/// Whether panels come out brighter than the ground in an RGB frame.
fn rgb_rows_bright(panels: &PanelLook, ground: &GroundLook) -> bool {
    let luma = |c: Rgb| 0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2];
    let frame_frac = (2.0 * panels.frame_width_m / panels.module_along_m) as f32;
    let panel = luma(panels.cell_rgb) * (1.0 - frame_frac) + luma(panels.frame_rgb) * frame_frac;
    let soil = 0.5 * (luma(ground.colours[0]) + luma(ground.colours[1]));
    panel > soil
}

/// What real cameras add to the scene drawn above: the palette the pilot
/// chose, JPEG files at the camera's quality, blue-violet polycrystalline
/// panels. Drawn last, from the sample's own stream, so that everything
/// drawn before is the same whatever is added here.
fn realism(rng: &mut ChaCha8Rng, s: &mut Scene) {
    let meta = &mut s.truth.meta;
    match s.modality {
        Modality::Thermal(ThermalOutput::Palette(_)) => {
            // Ironbow is the most common default; the others as chosen.
            const PICK: [Palette; 5] = [
                Palette::Ironbow,
                Palette::Rainbow,
                Palette::Plasma,
                Palette::Inferno,
                Palette::Magma,
            ];
            let p = if rng.random_bool(0.4) {
                Palette::Ironbow
            } else {
                PICK[rng.random_range(1..PICK.len())]
            };
            s.modality = Modality::Thermal(ThermalOutput::Palette(p));
            meta.modality = format!("thermal-{}", p.name());
            // Thermal cameras save pseudo-colour frames as JPEG.
            if rng.random_bool(0.6) {
                meta.file_format = "jpeg".into();
                meta.jpeg_quality = rng.random_range(75..=95);
            }
        }
        Modality::Rgb => {
            if meta.file_format == "jpeg" {
                meta.jpeg_quality = rng.random_range(70..=95);
            }
            if rng.random_bool(0.3) {
                // Polycrystalline cells: blue-violet, lighter than mono.
                let panels = &mut s.world.look.panels;
                panels.cell_rgb = [
                    unif(rng, 45.0, 75.0),
                    unif(rng, 50.0, 80.0),
                    unif(rng, 110.0, 160.0),
                ];
                let look = &s.world.look;
                meta.polarity = if rgb_rows_bright(&look.panels, &look.ground) {
                    "bright-rows"
                } else {
                    "dark-rows"
                }
                .into();
            }
        }
        _ => {}
    }
}

/// A point near the view centre, within `frac` of the footprint.
fn near(rng: &mut ChaCha8Rng, ctx: &Ctx, frac: f64) -> [f64; 2] {
    [
        ctx.centre[0] + uni(rng, -frac, frac) * ctx.fp,
        ctx.centre[1] + uni(rng, -frac, frac) * ctx.fp,
    ]
}

fn jitter(rng: &mut ChaCha8Rng, c: Rgb, rel: f32) -> Rgb {
    let k = unif(rng, 1.0 - rel, 1.0 + rel);
    [
        c[0] * k * unif(rng, 0.95, 1.05),
        c[1] * k * unif(rng, 0.95, 1.05),
        c[2] * k * unif(rng, 0.95, 1.05),
    ]
}

fn draw_panels(rng: &mut ChaCha8Rng) -> PanelLook {
    let cell_rgb = if rng.random_bool(0.6) {
        [
            unif(rng, 20.0, 38.0),
            unif(rng, 30.0, 52.0),
            unif(rng, 65.0, 110.0),
        ]
    } else {
        let g = unif(rng, 14.0, 26.0);
        [g, g + unif(rng, 0.0, 4.0), g + unif(rng, 4.0, 14.0)]
    };
    let frame_rgb = if rng.random_bool(0.7) {
        let g = unif(rng, 150.0, 205.0);
        [g, g + 2.0, g + 5.0]
    } else {
        let g = unif(rng, 22.0, 40.0);
        [g; 3]
    };
    let line = unif(rng, 18.0, 40.0);
    PanelLook {
        module_along_m: uni(rng, 0.98, 1.13),
        module_across_m: uni(rng, 1.65, 2.2),
        frame_width_m: uni(rng, 0.03, 0.04),
        cell_m: uni(rng, 0.155, 0.166),
        cell_line_m: uni(rng, 0.008, 0.015),
        cell_line_rgb: [line, line, line * 1.1],
        cell_rgb,
        module_variation: unif(rng, 0.03, 0.09),
        frame_rgb,
    }
}

fn draw_ground(rng: &mut ChaCha8Rng) -> GroundLook {
    const COVERS: [Rgb; 6] = [
        [78.0, 104.0, 48.0],   // green grass
        [138.0, 128.0, 82.0],  // dry grass
        [112.0, 88.0, 64.0],   // soil
        [152.0, 147.0, 136.0], // gravel
        [72.0, 62.0, 50.0],    // dark soil
        [168.0, 150.0, 110.0], // sand
    ];
    let mut pick = || {
        let c = COVERS[rng.random_range(0..COVERS.len())];
        jitter(rng, c, 0.12)
    };
    let colours = [pick(), pick(), pick()];
    GroundLook {
        colours,
        patches: ValueNoise::new(rng.random(), uni(rng, 5.0, 20.0), 2),
        spots: ValueNoise::new(rng.random(), uni(rng, 2.0, 8.0), 1),
        detail: ValueNoise::new(rng.random(), uni(rng, 0.3, 1.2), 3),
        detail_gain: unif(rng, 0.15, 0.45),
    }
}

fn draw_thermal(rng: &mut ChaCha8Rng) -> ThermalLook {
    // Reverse polarity (panels colder than the ground) happens at dawn,
    // under clouds, or with panels radiating to a clear sky.
    let (panel_c, ground_c) = if rng.random_bool(0.3) {
        let g = unif(rng, 25.0, 40.0);
        (g - unif(rng, 4.0, 10.0), g)
    } else {
        let p = unif(rng, 35.0, 60.0);
        (p, unif(rng, 15.0, (p - 5.0).min(40.0)))
    };
    ThermalLook {
        panel_c,
        module_variation_c: unif(rng, 0.5, 2.0),
        frame_delta_c: unif(rng, -5.0, -1.0),
        hot_cell_prob: if rng.random_bool(0.5) {
            uni(rng, 0.0005, 0.004)
        } else {
            0.0
        },
        hot_cell_delta_c: unif(rng, 5.0, 20.0),
        hot_module_prob: if rng.random_bool(0.3) {
            uni(rng, 0.005, 0.03)
        } else {
            0.0
        },
        hot_module_delta_c: unif(rng, 3.0, 8.0),
        ground_c,
        ground_variation_c: unif(rng, 1.0, 4.0),
        shadow_delta_c: unif(rng, -8.0, -3.0),
    }
}

fn draw_distractors(rng: &mut ChaCha8Rng, ctx: &Ctx) -> Vec<Distractor> {
    let mut out = Vec::new();
    let p = |pos: f64, neg: f64| if ctx.negative { neg } else { pos };
    let road_rgb = |rng: &mut ChaCha8Rng| {
        if rng.random_bool(0.7) {
            jitter(rng, [165.0, 158.0, 145.0], 0.1) // gravel
        } else {
            jitter(rng, [70.0, 70.0, 72.0], 0.15) // asphalt
        }
    };
    // A heading crossing the rows at some angle, or any heading at all.
    let crossing = |rng: &mut ChaCha8Rng| {
        if rng.random_bool(0.5) {
            ctx.heading_rad
                + uni(rng, 20.0, 90.0).to_radians() * if rng.random_bool(0.5) { 1.0 } else { -1.0 }
        } else {
            uni(rng, 0.0, PI)
        }
    };
    if rng.random_bool(p(0.3, 0.6)) {
        let heading = crossing(rng);
        out.push(Distractor::Road {
            line: GroundLine::new(near(rng, ctx, 0.4), heading),
            width_m: uni(rng, 2.5, 6.0),
            rgb: road_rgb(rng),
            temp_delta_c: unif(rng, 2.0, 8.0),
        });
    }
    if let Some((end, sense)) = ctx.near_end {
        if rng.random_bool(0.5) {
            // The service road along the end of the rows.
            let d = uni(rng, 3.0, 8.0) * sense;
            let mid = ctx.span / 2.0;
            let through = [
                end[0] + ctx.along[0] * d + ctx.right[0] * mid,
                end[1] + ctx.along[1] * d + ctx.right[1] * mid,
            ];
            out.push(Distractor::Road {
                line: GroundLine::new(through, ctx.heading_rad + PI / 2.0),
                width_m: uni(rng, 3.0, 5.0),
                rgb: road_rgb(rng),
                temp_delta_c: unif(rng, 2.0, 8.0),
            });
        }
    }
    if rng.random_bool(p(0.15, 0.3)) {
        let heading = crossing(rng);
        out.push(Distractor::Track {
            line: GroundLine::new(near(rng, ctx, 0.4), heading),
            gauge_m: uni(rng, 1.5, 1.9),
            rut_m: uni(rng, 0.25, 0.5),
            rgb: jitter(rng, [118.0, 96.0, 72.0], 0.12),
            temp_delta_c: unif(rng, -1.0, 3.0),
        });
    }
    if rng.random_bool(p(0.2, 0.5)) {
        let heading = crossing(rng);
        let g = unif(rng, 25.0, 55.0);
        out.push(Distractor::Fence {
            line: GroundLine::new(near(rng, ctx, 0.4), heading),
            wire_m: uni(rng, 0.04, 0.09),
            post_m: uni(rng, 0.1, 0.16),
            post_spacing_m: uni(rng, 2.5, 4.0),
            rgb: [g, g, g],
        });
    }
    if rng.random_bool(p(0.15, 0.6)) {
        for _ in 0..rng.random_range(1..=if ctx.negative { 6 } else { 3 }) {
            out.push(Distractor::Blob {
                shape: Ellipse {
                    axes: GroundLine::new(near(rng, ctx, 0.5), uni(rng, 0.0, PI)),
                    semi_m: [uni(rng, 1.0, 4.5), uni(rng, 0.8, 3.0)],
                },
                gain: unif(rng, 0.35, 0.6),
                rgb: None,
                temp_delta_c: unif(rng, -6.0, -2.0),
            });
        }
    }
    if rng.random_bool(p(0.08, 0.3)) {
        for _ in 0..rng.random_range(1..=4) {
            out.push(Distractor::Blob {
                shape: Ellipse {
                    axes: GroundLine::new(near(rng, ctx, 0.5), uni(rng, 0.0, PI)),
                    semi_m: [uni(rng, 0.6, 2.0), uni(rng, 0.5, 1.8)],
                },
                gain: 1.0,
                rgb: Some(jitter(rng, [48.0, 70.0, 34.0], 0.15)),
                temp_delta_c: unif(rng, -4.0, -1.0),
            });
        }
    }
    out
}
