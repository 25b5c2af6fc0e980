//! Pillow-exact geometric operations on 8-bit RGB (the resize, crop and rotate of
//! official-spec.md §8.3): BICUBIC resize, zero-fill crop and NEAREST rotate, bit-exact.

use image::RgbImage;
use rayon::prelude::*;

/// Pillow's bicubic kernel (`a = -0.5`, support 2).
fn bicubic_filter(x: f64) -> f64 {
    const A: f64 = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * A
    } else {
        0.0
    }
}

/// Fixed-point precision of Pillow's 8-bit resampler (`PRECISION_BITS = 32 - 8 - 2`).
const PRECISION_BITS: u32 = 22;

/// Per output pixel: first input index and fixed-point weights (Pillow `precompute_coeffs`
/// followed by `normalize_coeffs_8bpc`).
fn resample_coeffs(in_size: usize, out_size: usize) -> Vec<(usize, Vec<i32>)> {
    let scale = in_size as f64 / out_size as f64;
    let filterscale = scale.max(1.0);
    let support = 2.0 * filterscale;
    let ss = 1.0 / filterscale;
    (0..out_size)
        .map(|xx| {
            let center = (xx as f64 + 0.5) * scale;
            let xmin = ((center - support + 0.5) as i64).max(0);
            let xmax = ((center + support + 0.5) as i64).min(in_size as i64);
            let weights: Vec<f64> = (xmin..xmax)
                .map(|x| bicubic_filter((x as f64 - center + 0.5) * ss))
                .collect();
            let total: f64 = weights.iter().sum();
            let one = f64::from(1u32 << PRECISION_BITS);
            let fixed = weights
                .iter()
                .map(|&w| {
                    let w = if total != 0.0 { w / total } else { w };
                    if w < 0.0 {
                        (-0.5 + w * one) as i32
                    } else {
                        (0.5 + w * one) as i32
                    }
                })
                .collect();
            (xmin.max(0) as usize, fixed)
        })
        .collect()
}

fn clip8(acc: i64) -> u8 {
    (acc >> PRECISION_BITS).clamp(0, 255) as u8
}

/// Resizes like Pillow `Image.resize((width, height), BICUBIC)` on an RGB image (bit-exact
/// re-implementation of Pillow's `ImagingResample`: horizontal pass, then vertical pass, 8-bit
/// fixed-point intermediates).
pub fn resize_bicubic_pillow(img: &RgbImage, width: u32, height: u32) -> RgbImage {
    let (in_w, in_h) = img.dimensions();
    if (in_w, in_h) == (width, height) || width == 0 || height == 0 || in_w == 0 || in_h == 0 {
        return if (in_w, in_h) == (width, height) {
            img.clone()
        } else {
            RgbImage::new(width, height)
        };
    }
    let src = img.as_raw();
    let (in_w, in_h, out_w, out_h) = (
        in_w as usize,
        in_h as usize,
        width as usize,
        height as usize,
    );
    let half = 1i64 << (PRECISION_BITS - 1);
    // Horizontal pass: in_h x out_w.
    let horizontal = if in_w != out_w {
        let coeffs = resample_coeffs(in_w, out_w);
        let mut tmp = vec![0u8; in_h * out_w * 3];
        tmp.par_chunks_mut(out_w * 3)
            .enumerate()
            .for_each(|(y, row)| {
                let src_row = &src[y * in_w * 3..(y + 1) * in_w * 3];
                for (xx, (xmin, k)) in coeffs.iter().enumerate() {
                    for c in 0..3 {
                        let mut acc = half;
                        for (i, &w) in k.iter().enumerate() {
                            acc += i64::from(src_row[(xmin + i) * 3 + c]) * i64::from(w);
                        }
                        row[xx * 3 + c] = clip8(acc);
                    }
                }
            });
        tmp
    } else {
        src.clone()
    };
    // Vertical pass: out_h x out_w.
    let out = if in_h != out_h {
        let coeffs = resample_coeffs(in_h, out_h);
        let mut out = vec![0u8; out_h * out_w * 3];
        out.par_chunks_mut(out_w * 3)
            .zip(coeffs.par_iter())
            .for_each(|(row, (ymin, k))| {
                for (x, value) in row.iter_mut().enumerate() {
                    let mut acc = half;
                    for (i, &w) in k.iter().enumerate() {
                        acc += i64::from(horizontal[(ymin + i) * out_w * 3 + x]) * i64::from(w);
                    }
                    *value = clip8(acc);
                }
            });
        out
    } else {
        horizontal
    };
    RgbImage::from_raw(width, height, out).unwrap_or_else(|| RgbImage::new(width, height))
}

/// `PIL.Image.crop((x0, y0, x0 + width, y0 + height))`: pixels outside the source are 0.
pub fn crop_zero_fill(img: &RgbImage, x0: i64, y0: i64, width: u32, height: u32) -> RgbImage {
    let (in_w, in_h) = (i64::from(img.width()), i64::from(img.height()));
    RgbImage::from_fn(width, height, |x, y| {
        let (sx, sy) = (x0 + i64::from(x), y0 + i64::from(y));
        if sx >= 0 && sy >= 0 && sx < in_w && sy < in_h {
            *img.get_pixel(sx as u32, sy as u32)
        } else {
            image::Rgb([0, 0, 0])
        }
    })
}

/// Python's `round(x, 15)`, closely enough for rotation-matrix entries.
fn round15(x: f64) -> f64 {
    (x * 1e15).round() / 1e15
}

/// `PIL.Image.rotate(angle_deg)` with the default NEAREST filter, `expand=False`: a
/// counter-clockwise rotation (as displayed) about `(w/2, h/2)`, zero fill. Reproduces Pillow's
/// inverse-affine matrix (entries rounded to 15 decimals), pixel-centre sampling and
/// incremental coordinate stepping; angles that are multiples of 90° use exact transposes as
/// Pillow does.
pub fn rotate_pil_nearest(img: &RgbImage, angle_deg: f64) -> RgbImage {
    let angle = angle_deg.rem_euclid(360.0);
    if angle == 0.0 {
        return img.clone();
    }
    if angle == 180.0 {
        return image::imageops::rotate180(img);
    }
    if angle == 90.0 && img.width() == img.height() {
        return image::imageops::rotate270(img); // PIL ROTATE_90 is counter-clockwise
    }
    if angle == 270.0 && img.width() == img.height() {
        return image::imageops::rotate90(img);
    }
    let (w, h) = img.dimensions();
    let (cx, cy) = (f64::from(w) / 2.0, f64::from(h) / 2.0);
    let theta = -angle.to_radians();
    let (a, b) = (round15(theta.cos()), round15(theta.sin()));
    let (d, e) = (round15(-theta.sin()), round15(theta.cos()));
    let c = a * -cx + b * -cy + cx;
    let f = d * -cx + e * -cy + cy;
    let coord = |v: f64| if v < 0.0 { -1 } else { v as i64 };
    let mut out = RgbImage::new(w, h);
    let mut xo = c + b * 0.5 + a * 0.5;
    let mut yo = f + e * 0.5 + d * 0.5;
    for y in 0..h {
        let (mut xx, mut yy) = (xo, yo);
        for x in 0..w {
            let (xin, yin) = (coord(xx), coord(yy));
            if xin >= 0 && yin >= 0 && xin < i64::from(w) && yin < i64::from(h) {
                out.put_pixel(x, y, *img.get_pixel(xin as u32, yin as u32));
            }
            xx += a;
            yy += d;
        }
        xo += b;
        yo += e;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera_input::tests::pattern;

    fn checksum(img: &RgbImage) -> u32 {
        img.as_raw().iter().enumerate().fold(0u32, |acc, (i, &b)| {
            acc.wrapping_add((i as u32 + 1).wrapping_mul(u32::from(b)))
        })
    }

    #[test]
    fn pillow_bicubic_resize_is_bit_exact() {
        // Values printed by tools/pillow_parity_fixture.py with Pillow 13.0.0.
        let src = pattern(23, 17);
        let down = resize_bicubic_pillow(&src, 10, 7);
        assert_eq!(
            &down.as_raw()[..12],
            &[93, 125, 135, 134, 114, 137, 132, 127, 120, 100, 124, 138]
        );
        assert_eq!(checksum(&down), 2809142);
        assert_eq!(checksum(&resize_bicubic_pillow(&src, 31, 20)), 219393260);
        assert_eq!(checksum(&resize_bicubic_pillow(&src, 23, 9)), 24490735);
        let big = pattern(1600, 900);
        assert_eq!(checksum(&resize_bicubic_pillow(&big, 704, 396)), 2785189590);
    }

    #[test]
    fn pillow_rotate_and_crop_are_bit_exact() {
        let src = pattern(23, 17);
        assert_eq!(checksum(&rotate_pil_nearest(&src, 5.4)), 83467320);
        assert_eq!(checksum(&rotate_pil_nearest(&src, -3.7)), 85831707);
        assert_eq!(checksum(&crop_zero_fill(&src, -3, 2, 23, 28)), 59817017);
        assert_eq!(rotate_pil_nearest(&src, 0.0), src);
    }
}
