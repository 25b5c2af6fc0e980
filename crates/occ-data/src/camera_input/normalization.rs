//! Normalisation of an RGB image to the f32 CHW network input, with the official BGR channel
//! quirk (official-spec.md §8.3).

use image::RgbImage;

/// Channel order of the network input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ChannelOrder {
    /// The official behaviour (official-spec.md §8.3): mmcv `imnormalize(to_rgb=True)` is
    /// applied to an image that is already RGB, so the tensor holds **B, G, R** and channel 0
    /// (blue) is normalised with `mean[0]`/`std[0]` (the red statistics), and so on.
    #[default]
    OfficialBgrQuirk,
    /// Channels R, G, B, each with its own statistics.
    Rgb,
}

/// Per-channel normalisation `(x − mean[c]) / std[c]` of tensor channel `c`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Normalization {
    /// Means per tensor channel (official `[123.675, 116.28, 103.53]`).
    pub mean: [f32; 3],
    /// Standard deviations per tensor channel (official `[58.395, 57.12, 57.375]`).
    pub std: [f32; 3],
    /// Which image channel feeds each tensor channel.
    pub channel_order: ChannelOrder,
}

impl Default for Normalization {
    fn default() -> Self {
        Self {
            mean: [123.675, 116.28, 103.53],
            std: [58.395, 57.12, 57.375],
            channel_order: ChannelOrder::OfficialBgrQuirk,
        }
    }
}

impl Normalization {
    /// Normalises an RGB image into f32 CHW (`[3, h, w]`, row-major), computed like mmcv
    /// (`(x − mean)·(1/std)` in f32).
    pub fn apply(&self, img: &RgbImage) -> Vec<f32> {
        let (w, h) = img.dimensions();
        let plane = w as usize * h as usize;
        let mut out = vec![0f32; 3 * plane];
        let raw = img.as_raw();
        for c in 0..3 {
            let src_c = match self.channel_order {
                ChannelOrder::OfficialBgrQuirk => 2 - c,
                ChannelOrder::Rgb => c,
            };
            let mean = self.mean[c];
            let stdinv = (1.0 / f64::from(self.std[c])) as f32;
            for (o, px) in out[c * plane..(c + 1) * plane]
                .iter_mut()
                .zip(raw.chunks_exact(3))
            {
                *o = (f32::from(px[src_c]) - mean) * stdinv;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalisation_channel_orders() {
        let img = RgbImage::from_pixel(2, 1, image::Rgb([200, 100, 50]));
        let norm = Normalization::default();
        let quirk = norm.apply(&img);
        assert_eq!(quirk.len(), 6);
        let expect = [
            (50.0 - 123.675) / 58.395,
            (100.0 - 116.28) / 57.12,
            (200.0 - 103.53) / 57.375,
        ];
        for c in 0..3 {
            assert!(
                (quirk[2 * c] - expect[c]).abs() < 1e-5,
                "channel {c}: {}",
                quirk[2 * c]
            );
        }
        let rgb = Normalization {
            channel_order: ChannelOrder::Rgb,
            ..norm
        }
        .apply(&img);
        let expect = [
            (200.0 - 123.675) / 58.395,
            (100.0 - 116.28) / 57.12,
            (50.0 - 103.53) / 57.375,
        ];
        for c in 0..3 {
            assert!(
                (rgb[2 * c + 1] - expect[c]).abs() < 1e-5,
                "channel {c}: {}",
                rgb[2 * c + 1]
            );
        }
    }
}
