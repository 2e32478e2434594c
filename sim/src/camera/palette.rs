//! Thermal false-colour palettes as small piecewise-linear colour ramps,
//! the way thermal cameras ship them.

/// A palette maps a normalised level in [0, 1] (cold to hot) to RGB.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Palette {
    Ironbow,
    Rainbow,
    WhiteHot,
    BlackHot,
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

impl Palette {
    /// Colour (0..255) of level `x`, clamped into [0, 1].
    pub fn colour(self, x: f32) -> [f32; 3] {
        let x = x.clamp(0.0, 1.0);
        match self {
            Palette::WhiteHot => [255.0 * x; 3],
            Palette::BlackHot => [255.0 * (1.0 - x); 3],
            Palette::Ironbow => ramp(IRONBOW, x),
            Palette::Rainbow => ramp(RAINBOW, x),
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
