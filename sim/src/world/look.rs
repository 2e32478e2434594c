//! How the plant and its surroundings look: panel, ground, sun, glare,
//! distractor and thermal parameters. Plain data, drawn by the test set (or
//! written by hand in tests); the shading that uses it lives in `world`.

use super::noise::ValueNoise;

/// Linear 0..255 RGB, before any camera processing.
pub type Rgb = [f32; 3];

#[derive(Debug, Clone, PartialEq)]
pub struct PanelLook {
    /// Module size along the row, metres; across is derived per row so that
    /// a whole number of modules fills its width.
    pub module_along_m: f64,
    /// Nominal module size across the row, metres.
    pub module_across_m: f64,
    pub frame_width_m: f64,
    pub cell_m: f64,
    pub cell_line_m: f64,
    /// Added to the cell colour on the faint lines between cells.
    pub cell_line_rgb: Rgb,
    pub cell_rgb: Rgb,
    /// Relative brightness spread between modules (0.05 = +-5 %).
    pub module_variation: f32,
    pub frame_rgb: Rgb,
}

impl Default for PanelLook {
    fn default() -> Self {
        Self {
            module_along_m: 1.0,
            module_across_m: 2.0,
            frame_width_m: 0.035,
            cell_m: 0.16,
            cell_line_m: 0.012,
            cell_line_rgb: [14.0, 14.0, 18.0],
            cell_rgb: [28.0, 38.0, 82.0],
            module_variation: 0.06,
            frame_rgb: [175.0, 178.0, 182.0],
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct GroundLook {
    /// Three soil covers (e.g. grass, dry grass, gravel) blended by patches.
    pub colours: [Rgb; 3],
    /// Large patches blending colours[0] into colours[1].
    pub patches: ValueNoise,
    /// Sparser patches of colours[2].
    pub spots: ValueNoise,
    /// Fine texture modulating brightness.
    pub detail: ValueNoise,
    /// Relative brightness swing of the fine texture (0 = flat colour).
    pub detail_gain: f32,
}

impl Default for GroundLook {
    fn default() -> Self {
        Self {
            colours: [
                [78.0, 104.0, 48.0],
                [138.0, 128.0, 82.0],
                [150.0, 146.0, 136.0],
            ],
            patches: ValueNoise::new(1, 9.0, 3),
            spots: ValueNoise::new(2, 5.0, 2),
            detail: ValueNoise::new(3, 0.6, 3),
            detail_gain: 0.35,
        }
    }
}

impl GroundLook {
    /// A single flat colour: for tests that need an unambiguous background.
    pub fn flat(rgb: Rgb) -> Self {
        Self {
            colours: [rgb; 3],
            detail_gain: 0.0,
            ..Self::default()
        }
    }
}

/// The sun, for shadows. Azimuth from North clockwise, elevation above the
/// horizon, radians.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sun {
    pub azimuth_rad: f64,
    pub elevation_rad: f64,
    /// Brightness left in shadow (sky light), 0..1.
    pub shadow_gain: f32,
}

impl Sun {
    /// Horizontal displacement from a ground point towards the sun that
    /// reaches the height `h` of a panel above it, metres (north, east).
    pub fn towards_sun(&self, h: f64) -> [f64; 2] {
        let d = h / self.elevation_rad.tan().max(1e-3);
        [self.azimuth_rad.cos() * d, self.azimuth_rad.sin() * d]
    }
}

impl Default for Sun {
    fn default() -> Self {
        Self {
            azimuth_rad: 0.0,
            elevation_rad: std::f64::consts::FRAC_PI_2,
            shadow_gain: 0.5,
        }
    }
}

/// A straight line on the ground: a point and a unit direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundLine {
    pub through: [f64; 2],
    pub dir: [f64; 2],
}

impl GroundLine {
    pub fn new(through: [f64; 2], heading_rad: f64) -> Self {
        Self {
            through,
            dir: [heading_rad.cos(), heading_rad.sin()],
        }
    }

    /// (along, signed across) coordinates of a point, metres.
    #[inline]
    pub fn local(&self, n: f64, e: f64) -> (f64, f64) {
        let (dn, de) = (n - self.through[0], e - self.through[1]);
        (
            dn * self.dir[0] + de * self.dir[1],
            -dn * self.dir[1] + de * self.dir[0],
        )
    }
}

/// An ellipse on the ground or on the panels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ellipse {
    pub axes: GroundLine,
    pub semi_m: [f64; 2],
}

impl Ellipse {
    /// Squared normalised radius: 1 on the boundary.
    #[inline]
    pub fn r2(&self, n: f64, e: f64) -> f64 {
        let (a, c) = self.axes.local(n, e);
        (a / self.semi_m[0]).powi(2) + (c / self.semi_m[1]).powi(2)
    }
}

/// Things on the ground that a row detector may mistake for a row.
#[derive(Debug, Clone, PartialEq)]
pub enum Distractor {
    /// A gravel or asphalt road: a band of its own colour.
    Road {
        line: GroundLine,
        width_m: f64,
        rgb: Rgb,
        temp_delta_c: f32,
    },
    /// A dirt track: two wheel ruts `gauge_m` apart.
    Track {
        line: GroundLine,
        gauge_m: f64,
        rut_m: f64,
        rgb: Rgb,
        temp_delta_c: f32,
    },
    /// A fence: a thin dark line with posts.
    Fence {
        line: GroundLine,
        wire_m: f64,
        post_m: f64,
        post_spacing_m: f64,
        rgb: Rgb,
    },
    /// A tree or bush shadow (gain < 1) or a bush (its own colour when
    /// `rgb` is set), with a ragged edge.
    Blob {
        shape: Ellipse,
        gain: f32,
        rgb: Option<Rgb>,
        temp_delta_c: f32,
    },
}

impl Distractor {
    /// Short name for the test set's metadata.
    pub fn kind(&self) -> &'static str {
        match self {
            Distractor::Road { .. } => "road",
            Distractor::Track { .. } => "track",
            Distractor::Fence { .. } => "fence",
            Distractor::Blob { rgb: Some(_), .. } => "bush",
            Distractor::Blob { .. } => "tree-shadow",
        }
    }
}

/// A specular reflection of the sun on the panels, fixed in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Glare {
    pub shape: Ellipse,
    /// Peak added brightness, 0..255 units.
    pub peak: f32,
}

/// Temperatures, degrees Celsius.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThermalLook {
    pub panel_c: f32,
    pub module_variation_c: f32,
    /// Aluminium frames read colder (low emissivity, they reflect the sky).
    pub frame_delta_c: f32,
    pub hot_cell_prob: f64,
    pub hot_cell_delta_c: f32,
    /// A module with a failed substring (a third of it warmer).
    pub hot_module_prob: f64,
    pub hot_module_delta_c: f32,
    pub ground_c: f32,
    pub ground_variation_c: f32,
    pub shadow_delta_c: f32,
}

impl Default for ThermalLook {
    fn default() -> Self {
        Self {
            panel_c: 45.0,
            module_variation_c: 1.2,
            frame_delta_c: -3.0,
            hot_cell_prob: 0.002,
            hot_cell_delta_c: 10.0,
            hot_module_prob: 0.01,
            hot_module_delta_c: 5.0,
            ground_c: 28.0,
            ground_variation_c: 2.5,
            shadow_delta_c: -5.0,
        }
    }
}

/// Everything about the world's appearance.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Look {
    /// Seeds the per-module and per-cell variations.
    pub seed: u64,
    pub panels: PanelLook,
    pub ground: GroundLook,
    pub sun: Sun,
    pub glare: Vec<Glare>,
    pub distractors: Vec<Distractor>,
    pub thermal: ThermalLook,
}
