//! Thermal false-colour palettes as small piecewise-linear colour ramps,
//! the way thermal cameras ship them: ironbow and rainbow (FLIR, DJI),
//! the perceptual ramps (plasma, inferno, magma, from matplotlib's
//! published tables, every 1/8), white-hot and black-hot.

/// A palette maps a normalised level in [0, 1] (cold to hot) to RGB.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Palette {
    Ironbow,
    Rainbow,
    Plasma,
    Inferno,
    Magma,
    WhiteHot,
    BlackHot,
}

impl Palette {
    pub const ALL: [Palette; 7] = [
        Palette::Ironbow,
        Palette::Rainbow,
        Palette::Plasma,
        Palette::Inferno,
        Palette::Magma,
        Palette::WhiteHot,
        Palette::BlackHot,
    ];

    /// The name used in sample metadata and on command lines.
    pub fn name(self) -> &'static str {
        match self {
            Palette::Ironbow => "ironbow",
            Palette::Rainbow => "rainbow",
            Palette::Plasma => "plasma",
            Palette::Inferno => "inferno",
            Palette::Magma => "magma",
            Palette::WhiteHot => "white-hot",
            Palette::BlackHot => "black-hot",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == name)
    }
}

const IRONBOW: &[(f32, [f32; 3])] = &[
    (0.00, [0.0, 0.0, 10.0]),
    (0.15, [40.0, 0.0, 100.0]),
    (0.35, [135.0, 0.0, 155.0]),
    (0.55, [215.0, 55.0, 60.0]),
    (0.75, [250.0, 145.0, 0.0]),
    (0.90, [255.0, 215.0, 50.0]),
    (1.00, [255.0, 255.0, 240.0]),
];

const RAINBOW: &[(f32, [f32; 3])] = &[
    (0.0, [0.0, 0.0, 130.0]),
    (0.2, [0.0, 60.0, 255.0]),
    (0.4, [0.0, 220.0, 220.0]),
    (0.6, [60.0, 230.0, 0.0]),
    (0.8, [255.0, 200.0, 0.0]),
    (1.0, [255.0, 0.0, 0.0]),
];

const PLASMA: &[(f32, [f32; 3])] = &[
    (0.0, [13.0, 8.0, 135.0]),
    (0.125, [75.0, 3.0, 161.0]),
    (0.25, [126.0, 3.0, 168.0]),
    (0.375, [168.0, 34.0, 150.0]),
    (0.5, [204.0, 71.0, 120.0]),
    (0.625, [230.0, 108.0, 92.0]),
    (0.75, [248.0, 149.0, 64.0]),
    (0.875, [253.0, 195.0, 40.0]),
    (1.0, [240.0, 249.0, 33.0]),
];

const INFERNO: &[(f32, [f32; 3])] = &[
    (0.0, [0.0, 0.0, 4.0]),
    (0.125, [31.0, 12.0, 72.0]),
    (0.25, [85.0, 15.0, 109.0]),
    (0.375, [136.0, 34.0, 106.0]),
    (0.5, [186.0, 54.0, 85.0]),
    (0.625, [227.0, 89.0, 51.0]),
    (0.75, [249.0, 140.0, 10.0]),
    (0.875, [249.0, 201.0, 50.0]),
    (1.0, [252.0, 255.0, 164.0]),
];

const MAGMA: &[(f32, [f32; 3])] = &[
    (0.0, [0.0, 0.0, 4.0]),
    (0.125, [28.0, 16.0, 68.0]),
    (0.25, [79.0, 18.0, 123.0]),
    (0.375, [129.0, 37.0, 129.0]),
    (0.5, [181.0, 54.0, 122.0]),
    (0.625, [229.0, 80.0, 100.0]),
    (0.75, [251.0, 135.0, 97.0]),
    (0.875, [254.0, 194.0, 135.0]),
    (1.0, [252.0, 253.0, 191.0]),
];

impl Palette {
    /// Colour (0..255) of level `x`, clamped into [0, 1].
    pub fn colour(self, x: f32) -> [f32; 3] {
        let x = x.clamp(0.0, 1.0);
        match self {
            Palette::WhiteHot => [255.0 * x; 3],
            Palette::BlackHot => [255.0 * (1.0 - x); 3],
            Palette::Ironbow => ramp(IRONBOW, x),
            Palette::Rainbow => ramp(RAINBOW, x),
            Palette::Plasma => ramp(PLASMA, x),
            Palette::Inferno => ramp(INFERNO, x),
            Palette::Magma => ramp(MAGMA, x),
        }
    }

    /// Whether brighter means hotter (what "polarity" refers to).
    pub fn hot_is_bright(self) -> bool {
        !matches!(self, Palette::BlackHot)
    }
}

fn ramp(stops: &[(f32, [f32; 3])], x: f32) -> [f32; 3] {
    for w in stops.windows(2) {
        let ((a, ca), (b, cb)) = (w[0], w[1]);
        if x <= b {
            let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
            return [
                ca[0] + (cb[0] - ca[0]) * t,
                ca[1] + (cb[1] - ca[1]) * t,
                ca[2] + (cb[2] - ca[2]) * t,
            ];
        }
    }
    stops[stops.len() - 1].1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ironbow_brightens_with_temperature() {
        let luma = |c: [f32; 3]| 0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2];
        let mut last = -1.0;
        for i in 0..=50 {
            let l = luma(Palette::Ironbow.colour(i as f32 / 50.0));
            assert!(l >= last - 1e-3, "ironbow luma must not fall");
            last = l;
        }
        assert_eq!(Palette::BlackHot.colour(1.0), [0.0; 3]);
        assert_eq!(Palette::Rainbow.colour(2.0), [255.0, 0.0, 0.0]);
    }
}
