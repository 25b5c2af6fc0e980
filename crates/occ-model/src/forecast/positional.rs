//! mmdet `SinePositionalEncoding(num_feats, normalize=True, temperature=10000, scale=2*pi,
//! eps=1e-6, offset=0)` on an all-valid mask, flattened to row-major tokens.
//!
//! Spec: official-spec.md §3.2.

use burn::prelude::*;

/// Temperature of the sine encoding.
const TEMPERATURE: f32 = 10_000.0;
/// Normalisation epsilon (`y / (H + eps)`).
const EPS: f32 = 1e-6;

/// Sine positional encoding for an `h x w` map.
///
/// # Shapes
/// - output: `[h * w, 2 * num_feats]`; token `i * w + j`; channels `0..num_feats` encode the row
///   (y), `num_feats..` the column (x); within each part channel `2m` is `sin`, `2m + 1` is `cos`.
pub fn sine_positional_encoding(
    h: usize,
    w: usize,
    num_feats: usize,
    device: &Device,
) -> Tensor<2> {
    assert!(
        num_feats.is_multiple_of(2),
        "sine_positional_encoding: num_feats must be even (got {num_feats})"
    );
    let two_pi = 2.0 * std::f32::consts::PI;
    let dim_t: Vec<f32> = (0..num_feats)
        .map(|k| TEMPERATURE.powf(2.0 * (k / 2) as f32 / num_feats as f32))
        .collect();
    let encode = |a: f32, out: &mut Vec<f32>| {
        for (k, d) in dim_t.iter().enumerate() {
            let p = a / d;
            out.push(if k % 2 == 0 { p.sin() } else { p.cos() });
        }
    };
    let mut data = Vec::with_capacity(h * w * 2 * num_feats);
    for i in 0..h {
        let y = (i + 1) as f32 / (h as f32 + EPS) * two_pi;
        for j in 0..w {
            let x = (j + 1) as f32 / (w as f32 + EPS) * two_pi;
            encode(y, &mut data);
            encode(x, &mut data);
        }
    }
    Tensor::from_data(TensorData::new(data, [h * w, 2 * num_feats]), device)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_token_matches_hand_computation() {
        let d = Device::flex();
        let pos = sine_positional_encoding(2, 4, 4, &d);
        assert_eq!(pos.dims(), [8, 8]);
        let v: Vec<f32> = pos.into_data().try_into_vec().expect("f32");
        // token (0, 0): y = 1/2 * 2pi = pi, x = 1/4 * 2pi = pi/2; dim_t = [1, 1, 100, 100].
        let pi = std::f32::consts::PI;
        let expected = [pi.sin(), pi.cos(), (pi / 100.0).sin(), (pi / 100.0).cos()];
        for (a, b) in v[0..4].iter().zip(expected) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
        let xe = pi / 2.0;
        assert!((v[4] - xe.sin()).abs() < 1e-5 && (v[5] - xe.cos()).abs() < 1e-5);
    }
}
