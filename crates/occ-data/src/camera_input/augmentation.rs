//! BEVDet image augmentation (official-spec.md §8.3): the test-time and seeded train-time
//! resize/crop/flip/rotate of one camera, its `post_rot` / `post_tran`, and its application.

use image::RgbImage;
use rand::{Rng, RngExt};

use super::pillow::{crop_zero_fill, resize_bicubic_pillow, rotate_pil_nearest};

/// Image augmentation hyper-parameters (BEVDet `data_config`). Defaults are ForecastOcc's.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageAugConfig {
    /// Network input size `(height, width)` in pixels (official `input_size` (256, 704)).
    pub final_dim: (u32, u32),
    /// Train: range of the offset added to the base scale `final_w / src_w` (official
    /// `resize` (−0.06, 0.11)).
    pub resize_lim: (f64, f64),
    /// Test: offset added to the base scale (official `resize_test` 0.0).
    pub resize_test: f64,
    /// Range of the fraction of the resized height cut below the crop (official `crop_h`
    /// (0.0, 0.0) = crop the bottom rows); train draws from it, test uses its mean.
    pub bot_pct_lim: (f64, f64),
    /// Train rotation range in degrees (official `rot` (−5.4, 5.4)).
    pub rot_lim: (f64, f64),
    /// Train: flip horizontally with probability 0.5 (official `flip` true).
    pub flip: bool,
}

impl Default for ImageAugConfig {
    fn default() -> Self {
        Self {
            final_dim: (256, 704),
            resize_lim: (-0.06, 0.11),
            resize_test: 0.0,
            bot_pct_lim: (0.0, 0.0),
            rot_lim: (-5.4, 5.4),
            flip: true,
        }
    }
}

/// One camera's augmentation (BEVDet `sample_augmentation` output), shared by all temporal
/// frames of that camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageAug {
    /// Scale factor `r` used in `post_rot` (the resized size is truncated from `src * r`).
    pub resize: f64,
    /// Resized size `(width, height)` = `(int(src_w·r), int(src_h·r))`.
    pub resize_dims: (u32, u32),
    /// Crop box `(x0, y0, x1, y1)` in resized pixels (may leave the image; zero fill).
    pub crop: (i64, i64, i64, i64),
    /// Horizontal flip after the crop.
    pub flip: bool,
    /// Counter-clockwise rotation (degrees) about the crop centre, last.
    pub rotate_deg: f64,
}

/// numpy's `uniform(lo, hi)` = `lo + (hi − lo)·U[0, 1)`; defined for `lo == hi` too.
fn uniform<R: Rng + ?Sized>(rng: &mut R, (lo, hi): (f64, f64)) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

impl ImageAugConfig {
    fn resized(&self, src_w: u32, src_h: u32, offset: f64) -> (f64, u32, u32) {
        let resize = f64::from(self.final_dim.1) / f64::from(src_w) + offset;
        let new_w = (f64::from(src_w) * resize) as u32;
        let new_h = (f64::from(src_h) * resize) as u32;
        (resize, new_w, new_h)
    }

    fn crop_box(&self, x0: i64, y0: i64) -> (i64, i64, i64, i64) {
        let (fh, fw) = (i64::from(self.final_dim.0), i64::from(self.final_dim.1));
        (x0, y0, x0 + fw, y0 + fh)
    }

    /// The deterministic test-time augmentation of a `src_w x src_h` image: scale
    /// `final_w/src_w + resize_test`, crop `int((1 − mean(bot_pct_lim))·new_h) − final_h` from
    /// the top and `int(max(0, new_w − final_w)/2)` from the left, no flip, no rotation.
    /// For nuScenes defaults: r = 0.44, 704x396, crop (0, 140, 704, 396).
    pub fn test_aug(&self, src_w: u32, src_h: u32) -> ImageAug {
        let (resize, new_w, new_h) = self.resized(src_w, src_h, self.resize_test);
        let bot = (self.bot_pct_lim.0 + self.bot_pct_lim.1) / 2.0;
        let crop_h = ((1.0 - bot) * f64::from(new_h)) as i64 - i64::from(self.final_dim.0);
        let crop_w = ((i64::from(new_w) - i64::from(self.final_dim.1)).max(0) as f64 / 2.0) as i64;
        ImageAug {
            resize,
            resize_dims: (new_w, new_h),
            crop: self.crop_box(crop_w, crop_h),
            flip: false,
            rotate_deg: 0.0,
        }
    }

    /// A random train-time augmentation, drawing in the official order: resize offset, bottom
    /// fraction, crop x, flip (only when enabled), rotation.
    pub fn train_aug<R: Rng + ?Sized>(&self, src_w: u32, src_h: u32, rng: &mut R) -> ImageAug {
        let offset = uniform(rng, self.resize_lim);
        let (resize, new_w, new_h) = self.resized(src_w, src_h, offset);
        let bot = uniform(rng, self.bot_pct_lim);
        let crop_h = ((1.0 - bot) * f64::from(new_h)) as i64 - i64::from(self.final_dim.0);
        let max_w = (i64::from(new_w) - i64::from(self.final_dim.1)).max(0) as f64;
        let crop_w = uniform(rng, (0.0, max_w)) as i64;
        let flip = self.flip && rng.random::<bool>();
        let rotate_deg = uniform(rng, self.rot_lim);
        ImageAug {
            resize,
            resize_dims: (new_w, new_h),
            crop: self.crop_box(crop_w, crop_h),
            flip,
            rotate_deg,
        }
    }
}

type Mat2 = [[f32; 2]; 2];

fn mat2_mul(a: &Mat2, b: &Mat2) -> Mat2 {
    [
        [
            a[0][0] * b[0][0] + a[0][1] * b[1][0],
            a[0][0] * b[0][1] + a[0][1] * b[1][1],
        ],
        [
            a[1][0] * b[0][0] + a[1][1] * b[1][0],
            a[1][0] * b[0][1] + a[1][1] * b[1][1],
        ],
    ]
}

fn mat2_vec(a: &Mat2, v: [f32; 2]) -> [f32; 2] {
    [
        a[0][0] * v[0] + a[0][1] * v[1],
        a[1][0] * v[0] + a[1][1] * v[1],
    ]
}

impl ImageAug {
    /// Output size `(width, height)` = crop size.
    pub fn output_dims(&self) -> (u32, u32) {
        let (x0, y0, x1, y1) = self.crop;
        ((x1 - x0).max(0) as u32, (y1 - y0).max(0) as u32)
    }

    /// The official `post_rot` (3x3, row-major) and `post_tran` (3) mapping an original pixel
    /// coordinate `(u, v, d)` to the augmented image: `[u', v'] = R·[u, v] + t`, depth
    /// unchanged (float32, BEVDet `img_transform` order):
    /// `R = r·I`, `t = −(crop_x, crop_y)`; flip: `R = F·R`, `t = F·t + (crop_w, 0)` with
    /// `F = diag(−1, 1)`; rotation: `A = [[cos θ, sin θ], [−sin θ, cos θ]]`,
    /// `b = (crop_w, crop_h)/2`, `R = A·R`, `t = A·t − A·b + b`.
    pub fn post_rot_tran(&self) -> ([[f32; 3]; 3], [f32; 3]) {
        let r = self.resize as f32;
        let (x0, y0, x1, y1) = self.crop;
        let mut rot: Mat2 = [[r, 0.0], [0.0, r]];
        let mut tran = [-(x0 as f32), -(y0 as f32)];
        if self.flip {
            let f: Mat2 = [[-1.0, 0.0], [0.0, 1.0]];
            rot = mat2_mul(&f, &rot);
            let t = mat2_vec(&f, tran);
            tran = [t[0] + (x1 - x0) as f32, t[1]];
        }
        let theta = self.rotate_deg / 180.0 * std::f64::consts::PI;
        let a: Mat2 = [
            [theta.cos() as f32, theta.sin() as f32],
            [-theta.sin() as f32, theta.cos() as f32],
        ];
        let b = [(x1 - x0) as f32 / 2.0, (y1 - y0) as f32 / 2.0];
        let ab = mat2_vec(&a, [-b[0], -b[1]]);
        let b = [ab[0] + b[0], ab[1] + b[1]];
        rot = mat2_mul(&a, &rot);
        let t = mat2_vec(&a, tran);
        tran = [t[0] + b[0], t[1] + b[1]];
        (
            [
                [rot[0][0], rot[0][1], 0.0],
                [rot[1][0], rot[1][1], 0.0],
                [0.0, 0.0, 1.0],
            ],
            [tran[0], tran[1], 0.0],
        )
    }

    /// Applies resize -> crop -> flip -> rotate (BEVDet `img_transform_core`).
    pub fn apply(&self, img: &RgbImage) -> RgbImage {
        let resized = resize_bicubic_pillow(img, self.resize_dims.0, self.resize_dims.1);
        let (w, h) = self.output_dims();
        let mut out = crop_zero_fill(&resized, self.crop.0, self.crop.1, w, h);
        if self.flip {
            image::imageops::flip_horizontal_in_place(&mut out);
        }
        rotate_pil_nearest(&out, self.rotate_deg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn official_test_augmentation() {
        let aug = ImageAugConfig::default().test_aug(1600, 900);
        assert!((aug.resize - 0.44).abs() < 1e-12);
        assert_eq!(aug.resize_dims, (704, 396));
        assert_eq!(aug.crop, (0, 140, 704, 396));
        assert!(!aug.flip && aug.rotate_deg == 0.0);
        let (rot, tran) = aug.post_rot_tran();
        assert_eq!(rot, [[0.44, 0.0, 0.0], [0.0, 0.44, 0.0], [0.0, 0.0, 1.0]]);
        assert_eq!(tran, [0.0, -140.0, 0.0]);
    }

    #[test]
    fn train_augmentation_is_seeded_and_in_range() {
        let cfg = ImageAugConfig::default();
        let draw = |seed| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            (0..50)
                .map(|_| cfg.train_aug(1600, 900, &mut rng))
                .collect::<Vec<_>>()
        };
        let augs = draw(3);
        assert_eq!(augs, draw(3));
        assert_ne!(augs, draw(4));
        assert!(augs.iter().any(|a| a.flip) && augs.iter().any(|a| !a.flip));
        for a in &augs {
            assert!(a.resize >= 0.38 && a.resize < 0.55, "{a:?}");
            assert_eq!(
                a.resize_dims,
                ((1600.0 * a.resize) as u32, (900.0 * a.resize) as u32)
            );
            // crop_h range (0, 0): the crop ends at the bottom row.
            assert_eq!(a.crop.3, i64::from(a.resize_dims.1));
            assert_eq!(a.output_dims(), (704, 256));
            assert!(a.crop.0 >= 0 && a.crop.0 <= (i64::from(a.resize_dims.0) - 704).max(0));
            assert!(a.rotate_deg.abs() <= 5.4);
        }
    }

    /// Intensity-weighted centroid (continuous coordinates, pixel centres at +0.5).
    fn bright_centroid(img: &RgbImage) -> (f64, f64) {
        let (mut sx, mut sy, mut sw) = (0.0, 0.0, 0.0);
        for (x, y, p) in img.enumerate_pixels() {
            let w = f64::from(p[0]);
            sx += w * (f64::from(x) + 0.5);
            sy += w * (f64::from(y) + 0.5);
            sw += w;
        }
        assert!(sw > 0.0, "blob left the image");
        (sx / sw, sy / sw)
    }

    #[test]
    fn post_rot_tran_maps_original_pixels_to_augmented_pixels() {
        // A bright 12x12 block centred at (290, 180) on a 400x300 image.
        let (cx, cy) = (290.0, 180.0);
        let src = RgbImage::from_fn(400, 300, |x, y| {
            let inside = (284..296).contains(&x) && (174..186).contains(&y);
            image::Rgb(if inside { [255; 3] } else { [0; 3] })
        });
        let aug = ImageAug {
            resize: 0.5,
            resize_dims: (200, 150),
            crop: (20, 40, 180, 136),
            flip: true,
            rotate_deg: 4.0,
        };
        let out = aug.apply(&src);
        assert_eq!(out.dimensions(), (160, 96));
        let (rot, tran) = aug.post_rot_tran();
        let u = f64::from(rot[0][0]) * cx + f64::from(rot[0][1]) * cy + f64::from(tran[0]);
        let v = f64::from(rot[1][0]) * cx + f64::from(rot[1][1]) * cy + f64::from(tran[1]);
        // By hand: resize (145, 90) -> crop (125, 50) -> flip (35, 50) -> rotate 4° about
        // (80, 48): A·(−45, 2) + (80, 48).
        let t = 4f64.to_radians();
        let (eu, ev) = (
            t.cos() * -45.0 + t.sin() * 2.0 + 80.0,
            -t.sin() * -45.0 + t.cos() * 2.0 + 48.0,
        );
        assert!(
            (u - eu).abs() < 1e-4 && (v - ev).abs() < 1e-4,
            "({u}, {v}) vs ({eu}, {ev})"
        );
        let (mu, mv) = bright_centroid(&out);
        assert!(
            (mu - u).abs() < 0.5 && (mv - v).abs() < 0.5,
            "blob at ({mu}, {mv}), map ({u}, {v})"
        );
        assert_eq!((rot[2], tran[2]), ([0.0, 0.0, 1.0], 0.0));
    }
}
