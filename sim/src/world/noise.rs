//! Seeded, allocation-free value noise and integer hashing for the world's
//! procedural textures.
//!
//! Everything here is a pure function of (seed, position), so a pixel's
//! colour never depends on the order in which pixels are rendered: the
//! renderer can split the image across threads and still produce the same
//! bytes.

/// A 64-bit integer mixer (SplitMix64 finaliser): cheap and good enough that
/// neighbouring lattice points look unrelated.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// `x.floor()` without a libm call (the default x86-64 target has no
/// SSE4.1 rounding instruction, and floor is in every shading hot path).
/// Exact for |x| < 2^52.
#[inline(always)]
pub fn floor(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t > x {
        t - 1.0
    } else {
        t
    }
}

/// Hash of a seed and a few integer coordinates, uniform in [0, 1).
#[inline]
pub fn hash_unit(seed: u64, a: i64, b: i64, c: i64) -> f64 {
    // Odd multipliers spread each coordinate over all bits; one mixing
    // round then decorrelates neighbours (this is the hot path of ground
    // shading, so a second round is not worth its cost).
    let h = mix64(
        seed.wrapping_mul(0xd6e8_feb8_6659_fd93)
            ^ (a as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
            ^ (b as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f)
            ^ (c as u64).wrapping_mul(0x1656_67b1_9e37_79f9),
    );
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Multi-octave value noise on the plane, in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValueNoise {
    pub seed: u64,
    /// Size of the coarsest lattice cell, metres.
    pub scale_m: f64,
    pub octaves: u32,
}

impl ValueNoise {
    pub fn new(seed: u64, scale_m: f64, octaves: u32) -> Self {
        Self {
            seed,
            scale_m,
            octaves: octaves.max(1),
        }
    }

    /// Noise at (north, east) metres: octaves of halving size and amplitude,
    /// normalised back into [0, 1].
    #[inline]
    pub fn at(&self, n: f64, e: f64) -> f64 {
        let (mut x, mut y) = (n / self.scale_m, e / self.scale_m);
        let (mut amp, mut sum, mut norm) = (1.0, 0.0, 0.0);
        for o in 0..self.octaves {
            sum += amp * lattice(self.seed.wrapping_add(o as u64 * 0x632b_e59b), x, y);
            norm += amp;
            amp *= 0.5;
            // An irrational-ish offset per octave hides the lattice alignment.
            x = x * 2.0 + 17.31;
            y = y * 2.0 - 5.77;
        }
        sum / norm
    }
}

/// One octave: bilinear interpolation of hashed lattice values with a
/// smoothstep fade, so the texture has no visible grid creases.
#[inline]
fn lattice(seed: u64, x: f64, y: f64) -> f64 {
    let (fx, fy) = (floor(x), floor(y));
    let (ix, iy) = (fx as i64, fy as i64);
    let (tx, ty) = (x - fx, y - fy);
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let s = (seed ^ (seed >> 32)) as u32;
    let v00 = lattice_value(s, ix, iy);
    let v10 = lattice_value(s, ix + 1, iy);
    let v01 = lattice_value(s, ix, iy + 1);
    let v11 = lattice_value(s, ix + 1, iy + 1);
    let a = v00 + (v10 - v00) * sx;
    let b = v01 + (v11 - v01) * sx;
    a + (b - a) * sy
}

/// Lattice value in [0, 1]: a 32-bit multiply-xorshift hash, a few times
/// cheaper than `hash_unit` and plenty for texture (four per octave per
/// pixel is the ground's main cost).
#[inline(always)]
fn lattice_value(seed: u32, ix: i64, iy: i64) -> f64 {
    let mut h = seed
        ^ (ix as u32).wrapping_mul(0x27d4_eb2d)
        ^ (iy as u32).wrapping_mul(0x1656_67b1).rotate_left(13);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2c1b_3c6d);
    h ^= h >> 12;
    h = h.wrapping_mul(0x297a_2d39);
    h ^= h >> 15;
    h as f64 * (1.0 / 4_294_967_296.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_bounded_seeded_and_continuous() {
        let n = ValueNoise::new(42, 3.0, 4);
        let m = ValueNoise::new(43, 3.0, 4);
        let mut differs = false;
        for i in 0..500 {
            let (x, y) = (i as f64 * 0.37 - 80.0, i as f64 * -0.21 + 11.0);
            let v = n.at(x, y);
            assert!((0.0..=1.0).contains(&v));
            assert_eq!(v, n.at(x, y));
            // A millimetre away the value barely moves: no seams.
            assert!((v - n.at(x + 1e-3, y)).abs() < 0.01);
            differs |= (v - m.at(x, y)).abs() > 1e-6;
        }
        assert!(differs);
    }

    #[test]
    fn fast_floor_matches_floor() {
        for x in [
            -2.5,
            -2.0,
            -1e-9,
            0.0,
            1e-9,
            0.999,
            1.0,
            7.5,
            -1e6 - 0.5,
            3e9 + 0.25,
        ] {
            assert_eq!(floor(x), f64::floor(x), "{x}");
        }
    }
}
