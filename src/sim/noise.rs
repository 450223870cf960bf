//! Deterministic procedural noise for the simulator: integer hashing, 2D value noise with a
//! quintic fade, and fractal sums (fBm). Pure functions of their inputs and a seed, so the reef
//! looks the same from every camera and every run.

/// A 64-bit avalanche hash (splitmix64's finaliser).
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Hash of a seed and several integers.
#[inline]
pub fn hash(seed: u64, parts: &[u64]) -> u64 {
    parts
        .iter()
        .fold(mix64(seed ^ 0x9e37_79b9_7f4a_7c15), |h, &p| {
            mix64(h ^ p.wrapping_add(0x9e37_79b9_7f4a_7c15))
        })
}

/// A lattice value in [-1, 1).
#[inline]
fn lattice(seed: u64, ix: i64, iy: i64) -> f32 {
    let h = mix64(seed ^ mix64((ix as u64).wrapping_mul(0x8cb9_2ba7_2f3d_8dd7) ^ (iy as u64)));
    (h >> 40) as f32 / (1u64 << 23) as f32 - 1.0
}

#[inline]
fn fade(t: f32) -> f32 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

/// 2D value noise in [-1, 1] with unit lattice spacing; C2 continuous.
#[inline]
pub fn value_noise(seed: u64, x: f64, y: f64) -> f32 {
    let (fx, fy) = (x.floor(), y.floor());
    let (ix, iy) = (fx as i64, fy as i64);
    let (tx, ty) = (fade((x - fx) as f32), fade((y - fy) as f32));
    let v00 = lattice(seed, ix, iy);
    let v10 = lattice(seed, ix + 1, iy);
    let v01 = lattice(seed, ix, iy + 1);
    let v11 = lattice(seed, ix + 1, iy + 1);
    let a = v00 + (v10 - v00) * tx;
    let b = v01 + (v11 - v01) * tx;
    a + (b - a) * ty
}

/// Fractal sum of `octaves` value-noise layers, the first with feature size `scale_m`, each
/// next one half as large and `gain` times as strong; normalised to about [-1, 1].
pub fn fbm(seed: u64, x: f64, y: f64, scale_m: f64, octaves: u32, gain: f32) -> f32 {
    let (mut sum, mut norm, mut amp, mut freq) = (0.0_f32, 0.0_f32, 1.0_f32, 1.0 / scale_m);
    for o in 0..octaves {
        let s = seed.wrapping_add(u64::from(o).wrapping_mul(0x2545_f491_4f6c_dd1d));
        // A per-octave offset avoids lattice alignment between octaves.
        sum += amp
            * value_noise(
                s,
                x * freq + 17.3 * f64::from(o),
                y * freq - 9.1 * f64::from(o),
            );
        norm += amp;
        amp *= gain;
        freq *= 2.0;
    }
    sum / norm
}

/// A uniform number in [0, 1) from a hash.
#[inline]
pub fn unit(h: u64) -> f64 {
    (h >> 11) as f64 / (1u64 << 53) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn value_noise_is_bounded_continuous_and_seeded() {
        let mut max_jump = 0.0_f32;
        for i in 0..2000 {
            let x = i as f64 * 0.0137;
            let v = value_noise(7, x, 0.3 * x);
            assert!((-1.0..=1.0).contains(&v));
            let w = value_noise(7, x + 1e-4, 0.3 * x);
            max_jump = max_jump.max((v - w).abs());
        }
        assert!(max_jump < 1e-2, "jump {max_jump}");
        assert_ne!(value_noise(1, 0.5, 0.5), value_noise(2, 0.5, 0.5));
        assert_eq!(value_noise(3, 2.25, -4.5), value_noise(3, 2.25, -4.5));
        // Lattice points are the hashed values exactly.
        assert_eq!(value_noise(3, 2.0, -4.0), lattice(3, 2, -4));
    }
}
