//! Deterministic hash noise for textures and sensor noise. Every random-looking value the
//! renderers use is a pure function of integer coordinates and a seed (splitmix64 finaliser),
//! so output never depends on thread scheduling (no shared RNG in parallel code).

/// The splitmix64 finaliser: a fast, well-mixed 64-bit hash.
#[inline]
pub fn mix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// Hash of a seed and three integer coordinates.
#[inline]
pub fn hash3(seed: u64, i: i64, j: i64, k: i64) -> u64 {
    let h = mix64(seed ^ (i as u64).wrapping_mul(0x8CB9_2BA7_2F3D_8DD7));
    let h = mix64(h ^ (j as u64).wrapping_mul(0x9E6C_63D0_676A_9A99));
    mix64(h ^ (k as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93))
}

/// Maps a hash to `[0, 1)`.
#[inline]
pub fn unit_f32(h: u64) -> f32 {
    (h >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
}

/// Hash of a seed and three integer coordinates mapped to `[0, 1)`.
#[inline]
pub fn cell3(seed: u64, i: i64, j: i64, k: i64) -> f32 {
    unit_f32(hash3(seed, i, j, k))
}

#[inline]
fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

/// Smooth 2-D value noise in `[0, 1)` with unit lattice spacing.
pub fn value_noise2(seed: u64, x: f32, y: f32) -> f32 {
    let (xf, yf) = (x.floor(), y.floor());
    let (i, j) = (xf as i64, yf as i64);
    let (tx, ty) = (smooth(x - xf), smooth(y - yf));
    let a = cell3(seed, i, j, 0);
    let b = cell3(seed, i + 1, j, 0);
    let c = cell3(seed, i, j + 1, 0);
    let d = cell3(seed, i + 1, j + 1, 0);
    let ab = a + (b - a) * tx;
    let cd = c + (d - c) * tx;
    ab + (cd - ab) * ty
}

/// Smooth 3-D value noise in `[0, 1)` with unit lattice spacing.
pub fn value_noise3(seed: u64, x: f32, y: f32, z: f32) -> f32 {
    let (xf, yf, zf) = (x.floor(), y.floor(), z.floor());
    let (i, j, k) = (xf as i64, yf as i64, zf as i64);
    let (tx, ty, tz) = (smooth(x - xf), smooth(y - yf), smooth(z - zf));
    let lerp = |a: f32, b: f32, t: f32| a + (b - a) * t;
    let plane = |k: i64| {
        let a = cell3(seed, i, j, k);
        let b = cell3(seed, i + 1, j, k);
        let c = cell3(seed, i, j + 1, k);
        let d = cell3(seed, i + 1, j + 1, k);
        lerp(lerp(a, b, tx), lerp(c, d, tx), ty)
    };
    lerp(plane(k), plane(k + 1), tz)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_deterministic_bounded_and_varies() {
        let mut min = f32::MAX;
        let mut max = f32::MIN;
        for n in 0..1000 {
            let x = n as f32 * 0.37;
            let v = value_noise2(7, x, -x * 0.5);
            assert_eq!(v, value_noise2(7, x, -x * 0.5));
            let w = value_noise3(7, x, 1.5, -x);
            assert!((0.0..1.0).contains(&v) && (0.0..1.0).contains(&w));
            min = min.min(v);
            max = max.max(v);
        }
        assert!(max - min > 0.5, "noise range {min}..{max}");
        assert_ne!(cell3(1, 2, 3, 4), cell3(2, 2, 3, 4));
    }
}
