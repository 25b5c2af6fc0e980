//! Camera inputs of a window, as BEVDet's `PrepareImageInputs` builds them
//! (official-spec.md §8.3, §1.3), and the LiDAR depth targets of
//! `GenerateForecastOccDepthTargets` (official-spec.md §4.3), and per-pixel semantic targets
//! from the same projection (an auxiliary signal outside the official recipe).
//!
//! Per camera: decode (JPEG or PNG, checked: see [`decode_image`]) -> resize (Pillow BICUBIC,
//! re-implemented bit-exactly on 8-bit RGB: Pillow's fixed-point two-pass resampler, horizontal
//! first) -> crop (zero fill outside the image, like `PIL.Image.crop`) -> optional horizontal
//! flip -> rotate (PIL `Image.rotate`, NEAREST, about the image centre, zero fill) -> normalise
//! to f32 CHW. The 2D pixel map `p_aug = post_rot · p + post_tran` of that chain is returned as
//! the official 3x3 `post_rot` / 3-vector `post_tran` (float32, same operation order).
//!
//! Known differences from the Python pipeline: JPEG decoding is the `image` crate's (zune-jpeg)
//! rather than libjpeg-turbo, which may differ by ±1 intensity level; the train-time
//! augmentation draws the same quantities in the same order but from ChaCha, not numpy; depth
//! targets compose `lidar -> camera` in f64 (the official code composes float32 matrices
//! through the global frame) and then transform the points in f32 like the official code.

mod augmentation;
mod decode;
mod depth_targets;
mod normalization;
mod pillow;
mod semantic_targets;
mod window_inputs;

pub use augmentation::{ImageAug, ImageAugConfig};
pub use decode::{check_jpeg_structure, decode_image, decode_image_sized, image_dimensions};
pub use depth_targets::{
    DEPTH_RANGE_M, depth_map, depth_map_in_range, depth_targets, image_from_sensor, lidar2img,
    window_depth_targets,
};
pub use normalization::{ChannelOrder, Normalization};
pub use pillow::{crop_zero_fill, resize_bicubic_pillow, rotate_pil_nearest};
pub use semantic_targets::{NO_LABEL, point_class, semantic_targets};
pub use window_inputs::{
    AugMode, CameraInputConfig, FrameSelection, WindowInputs, load_window_inputs,
};

use crate::nuscenes::CAMS_FORECASTOCC;

/// Number of cameras (model order [`CAMS_FORECASTOCC`]).
pub const NUM_CAMS: usize = CAMS_FORECASTOCC.len();

#[cfg(test)]
mod tests {
    use image::RgbImage;

    /// See tools/pillow_parity_fixture.py.
    pub(super) fn pattern(w: u32, h: u32) -> RgbImage {
        RgbImage::from_fn(w, h, |x, y| {
            image::Rgb([0, 1, 2].map(|c| ((x * 37 + y * 91 + c * 53 + (x * y) % 7) % 256) as u8))
        })
    }
}
