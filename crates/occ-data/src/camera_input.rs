//! Camera inputs of a window, as BEVDet's `PrepareImageInputs` builds them
//! (official-spec.md §8.3, §1.3), and the LiDAR depth targets of
//! `GenerateForecastOccDepthTargets` (official-spec.md §4.3).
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

use std::io::{Read as _, Seek as _};
use std::path::Path;

use image::{ImageFormat, RgbImage};
use occ_core::Pose;
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::nuscenes::{CAMS_FORECASTOCC, LIDAR_TOP, NuScenes, SampleData, read_lidar_points};
use crate::window::Window;
use crate::{OccDataError, Result};

/// Number of cameras (model order [`CAMS_FORECASTOCC`]).
pub const NUM_CAMS: usize = CAMS_FORECASTOCC.len();

/// Depth range kept in the depth targets (metres): `1.0 <= z < 45.0` (grid_config `depth`).
pub const DEPTH_RANGE_M: (f32, f32) = (1.0, 45.0);

// ------------------------------------------------------------------------------------------
// Decoding
//
// Every image goes through the same checks, on every path that reads one (window inputs,
// KITTI inputs, `inspect`):
// - the extension and the content (magic bytes) must name the same format, so a PNG saved as
//   `.jpg` is an error naming both rather than a silent success;
// - a JPEG must be structurally complete: the decoder (zune-jpeg in non-strict mode) pads a
//   truncated scan with grey and reports success, so the marker structure is walked here
//   ([`check_jpeg_structure`]): every segment length fits the file, the entropy-coded data
//   end in a marker, and the EOI marker `0xFFD9` is present, followed by padding
//   (`0x00`/`0xFF`) at most. PNG truncation is already an error of the `png` decoder;
// - where the record says how large the image is (nuScenes `sample_data.width/height`, the
//   size its intrinsics are for), a different header size is an error before decoding, not a
//   silent resize ([`decode_image_sized`]).

/// The formats whose magic bytes [`image::guess_format`] needs at most.
const FORMAT_SNIFF_BYTES: usize = 64;

/// The format both the extension and the content of `path` name (content without any known
/// magic is taken as a corrupt file of the extension's format, for the decoder to report).
///
/// # Errors
/// [`OccDataError::Invalid`] naming the file, the extension and the detected content.
fn check_image_format(path: &Path, head: &[u8]) -> Result<ImageFormat> {
    let ext = path
        .extension()
        .map_or_else(String::new, |e| e.to_string_lossy().into_owned());
    let detected = image::guess_format(head).ok();
    let by_ext = ImageFormat::from_extension(&ext);
    let name =
        |f: Option<ImageFormat>| f.map_or("unrecognised content".to_string(), |f| format!("{f:?}"));
    match (by_ext, detected) {
        (Some(e), Some(d)) if e == d => Ok(d),
        // No known magic at all: a corrupt file of the extension's format, which its decoder
        // (or the JPEG structure check) reports as such.
        (Some(e), None) => Ok(e),
        (Some(e), d) => Err(OccDataError::invalid(
            path,
            format!(
                "image extension .{ext} says {e:?} but the content is {}",
                name(d)
            ),
        )),
        (None, d) => Err(OccDataError::invalid(
            path,
            format!(
                "extension {:?} is not an image extension (content: {})",
                ext,
                name(d)
            ),
        )),
    }
}

/// Walks the marker structure of a JPEG (ITU T.81 Annex B): SOI, segments whose declared
/// lengths fit the data, entropy-coded scan data ending in a marker, and EOI followed by
/// padding only. Returns why the data are incomplete or malformed.
pub fn check_jpeg_structure(bytes: &[u8]) -> std::result::Result<(), String> {
    let truncated = |at: usize| {
        format!(
            "truncated: the data end at byte {at} before the EOI marker (0xFFD9) (file size {})",
            bytes.len()
        )
    };
    if !bytes.starts_with(&[0xFF, 0xD8]) {
        return Err("no SOI marker (0xFFD8) at the start".to_string());
    }
    let mut i = 2usize;
    loop {
        match bytes.get(i) {
            None => return Err(truncated(i)),
            Some(0xFF) => {}
            Some(b) => return Err(format!("byte {i} is {b:#04x} where a marker was expected")),
        }
        let start = i;
        while bytes.get(i) == Some(&0xFF) {
            i += 1; // fill bytes
        }
        let Some(&marker) = bytes.get(i) else {
            return Err(truncated(i));
        };
        i += 1;
        match marker {
            0xD9 => {
                let rest = &bytes[i..];
                return if rest.iter().all(|&b| b == 0x00 || b == 0xFF) {
                    Ok(())
                } else {
                    Err(format!(
                        "{} bytes of data follow the EOI marker at byte {start}",
                        rest.len()
                    ))
                };
            }
            0xD0..=0xD7 | 0x01 => {} // RSTn, TEM: no length
            0x00 | 0xD8 => {
                return Err(format!(
                    "unexpected marker 0xFF{marker:02X} at byte {start}"
                ));
            }
            _ => {
                let Some(&[hi, lo]) = bytes.get(i..i + 2) else {
                    return Err(truncated(bytes.len()));
                };
                let len = usize::from(u16::from_be_bytes([hi, lo]));
                if len < 2 {
                    return Err(format!(
                        "segment 0xFF{marker:02X} at byte {start} has length {len}"
                    ));
                }
                if i + len > bytes.len() {
                    return Err(format!(
                        "truncated: segment 0xFF{marker:02X} at byte {start} declares {len} \
                         bytes but the data end at byte {}",
                        bytes.len()
                    ));
                }
                i += len;
                if marker == 0xDA {
                    // Entropy-coded data: 0xFF is followed by 0x00 (stuffing), RSTn or fill
                    // inside the scan; any other marker ends it.
                    loop {
                        let Some(ff) = bytes[i..].iter().position(|&b| b == 0xFF) else {
                            return Err(truncated(bytes.len()));
                        };
                        let j = i + ff;
                        match bytes.get(j + 1) {
                            None => return Err(truncated(bytes.len())),
                            Some(0x00 | 0xD0..=0xD7) => i = j + 2,
                            Some(0xFF) => i = j + 1,
                            Some(_) => {
                                i = j;
                                break;
                            }
                        }
                    }
                }
            }
        }
    }
}

/// An [`OccDataError::Image`] for a JPEG that fails [`check_jpeg_structure`].
fn jpeg_error(path: &Path, reason: String) -> OccDataError {
    OccDataError::Image {
        path: path.to_path_buf(),
        source: image::ImageError::Decoding(image::error::DecodingError::new(
            image::error::ImageFormatHint::Exact(ImageFormat::Jpeg),
            reason,
        )),
    }
}

fn decode_checked(path: &Path, expected: Option<((u32, u32), &str)>) -> Result<RgbImage> {
    let bytes = std::fs::read(path).map_err(|e| OccDataError::io(path, e))?;
    let format = check_image_format(path, &bytes[..bytes.len().min(FORMAT_SNIFF_BYTES)])?;
    if format == ImageFormat::Jpeg {
        check_jpeg_structure(&bytes).map_err(|reason| jpeg_error(path, reason))?;
    }
    let image_err = |source| OccDataError::Image {
        path: path.to_path_buf(),
        source,
    };
    let decoder = image::ImageReader::with_format(std::io::Cursor::new(&bytes), format)
        .into_decoder()
        .map_err(image_err)?;
    if let Some((want, record)) = expected {
        check_size(
            path,
            image::ImageDecoder::dimensions(&decoder),
            want,
            record,
        )?;
    }
    let img = image::DynamicImage::from_decoder(decoder).map_err(image_err)?;
    Ok(img.into_rgb8())
}

/// Fails unless an image of size `got` is the `want` that `record` says.
fn check_size(path: &Path, got: (u32, u32), want: (u32, u32), record: &str) -> Result<()> {
    if want.0 == 0 || want.1 == 0 {
        // A camera record without a size (the augmentation would divide by it).
        return Err(OccDataError::invalid(
            path,
            format!("{record} gives no image size ({}x{})", want.0, want.1),
        ));
    }
    if got == want {
        return Ok(());
    }
    Err(OccDataError::invalid(
        path,
        format!(
            "image is {}x{} pixels but {record} says {}x{} (the size its intrinsics are for)",
            got.0, got.1, want.0, want.1
        ),
    ))
}

/// Decodes an image file to 8-bit RGB, after the checks of this section: extension and content
/// agree, and a JPEG is complete.
///
/// # Errors
/// [`OccDataError::Io`] when the file cannot be read; [`OccDataError::Invalid`] naming the
/// file when its extension and content disagree; [`OccDataError::Image`] naming the file when
/// it is truncated or does not decode.
pub fn decode_image(path: &Path) -> Result<RgbImage> {
    decode_checked(path, None)
}

/// [`decode_image`] for an image whose size is known: its header must say `width x height`
/// (checked before the pixels are decoded). `record` names where that size comes from in the
/// error (e.g. `sample_data "4f…"`).
///
/// # Errors
/// As [`decode_image`], and [`OccDataError::Invalid`] naming the file, both sizes and `record`
/// for another size.
pub fn decode_image_sized(path: &Path, size: (u32, u32), record: &str) -> Result<RgbImage> {
    decode_checked(path, Some((size, record)))
}

/// Width and height of an image file from its header (no pixel decoding), after checking that
/// its extension and content agree.
///
/// # Errors
/// [`OccDataError::Io`] / [`OccDataError::Invalid`] / [`OccDataError::Image`] naming the file.
pub fn image_dimensions(path: &Path) -> Result<(u32, u32)> {
    let io = |e| OccDataError::io(path, e);
    let mut file = std::io::BufReader::new(std::fs::File::open(path).map_err(io)?);
    let mut head = Vec::with_capacity(FORMAT_SNIFF_BYTES);
    (&mut file)
        .take(FORMAT_SNIFF_BYTES as u64)
        .read_to_end(&mut head)
        .map_err(io)?;
    let format = check_image_format(path, &head)?;
    file.seek(std::io::SeekFrom::Start(0)).map_err(io)?;
    image::ImageReader::with_format(file, format)
        .into_dimensions()
        .map_err(|source| OccDataError::Image {
            path: path.to_path_buf(),
            source,
        })
}

// ------------------------------------------------------------------------------------------
// Pillow-exact geometric operations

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

// ------------------------------------------------------------------------------------------
// Augmentation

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

// ------------------------------------------------------------------------------------------
// Normalisation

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

// ------------------------------------------------------------------------------------------
// Window assembly

/// Which frames of a [`Window`] to load.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameSelection {
    /// `[t, t−1, t−2, t−3]` (inference, 4 frames).
    Test,
    /// `[t, t−1, t−2, t−3, +1 s, +2 s, +3 s]` (training, 7 frames).
    Train,
}

/// How augmentations are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AugMode {
    /// [`ImageAugConfig::test_aug`] for every camera.
    Test,
    /// [`ImageAugConfig::train_aug`] per camera (in model camera order) from
    /// `ChaCha8Rng::seed_from_u64(seed)`.
    Train {
        /// RNG seed for this window.
        seed: u64,
    },
}

impl AugMode {
    /// The augmentation of one image `width x height`: [`ImageAugConfig::test_aug`], or the
    /// first draw of [`ImageAugConfig::train_aug`] from `ChaCha8Rng::seed_from_u64(seed)` (the
    /// draw the first camera of a nuScenes window gets). For one-camera datasets (KITTI).
    pub fn choose(self, config: &ImageAugConfig, width: u32, height: u32) -> ImageAug {
        match self {
            AugMode::Test => config.test_aug(width, height),
            AugMode::Train { seed } => {
                config.train_aug(width, height, &mut ChaCha8Rng::seed_from_u64(seed))
            }
        }
    }
}

/// Camera-input settings.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CameraInputConfig {
    /// Augmentation hyper-parameters.
    pub aug: ImageAugConfig,
    /// Normalisation.
    pub norm: Normalization,
}

/// The official `img_inputs` of one window (without `bda`, which is the identity).
///
/// Layouts (official-spec.md §1.3), `N` = 6 cameras in [`CAMS_FORECASTOCC`] order, `F` frames
/// in window order ([`Window::frames`]):
/// - `imgs`: **camera-major** `[N·F, 3, h, w]`, image `cam·F + frame`;
/// - `sensor2egos`, `ego2globals`, `intrins`, `post_rots`, `post_trans`: **frame-major**,
///   entry `frame·N + cam`. Matrices are row-major f32.
#[derive(Debug, Clone, PartialEq)]
pub struct WindowInputs {
    /// Number of frames `F` (4 test, 7 train).
    pub num_frames: usize,
    /// Network input height `h`.
    pub height: usize,
    /// Network input width `w`.
    pub width: usize,
    /// Normalised images, camera-major `[N·F, 3, h, w]`.
    pub imgs: Vec<f32>,
    /// `ego_from_camera` of each camera at each frame (its own calibration), frame-major.
    pub sensor2egos: Vec<[[f32; 4]; 4]>,
    /// `global_from_ego` at each camera file's timestamp, frame-major.
    pub ego2globals: Vec<[[f32; 4]; 4]>,
    /// Raw intrinsics of the current frame, copied to every frame, frame-major.
    pub intrins: Vec<[[f32; 3]; 3]>,
    /// Augmentation `post_rot` per camera, copied to every frame, frame-major.
    pub post_rots: Vec<[[f32; 3]; 3]>,
    /// Augmentation `post_tran` per camera, copied to every frame, frame-major.
    pub post_trans: Vec<[f32; 3]>,
    /// The augmentation of each camera (model order).
    pub augs: [ImageAug; NUM_CAMS],
}

impl WindowInputs {
    /// Index of `(frame, cam)` in the frame-major geometry vectors.
    pub fn geometry_index(&self, frame: usize, cam: usize) -> usize {
        frame * NUM_CAMS + cam
    }

    /// The normalised image of `(cam, frame)`, `[3, h, w]`.
    ///
    /// # Panics
    /// If `cam >= 6` or `frame >= num_frames` (programmer error).
    pub fn image(&self, cam: usize, frame: usize) -> &[f32] {
        let size = 3 * self.height * self.width;
        let start = (cam * self.num_frames + frame) * size;
        &self.imgs[start..start + size]
    }
}

fn pose_rows_f32(pose: &Pose) -> [[f32; 4]; 4] {
    pose.matrix_rows().map(|row| row.map(|v| v as f32))
}

/// Loads the camera inputs of a window (official-spec.md §8.3): per camera the augmentation
/// is chosen from the current frame's image size and applied to all of that camera's frames.
///
/// # Errors
/// [`OccDataError::Io`]/[`OccDataError::Image`] naming an unreadable or truncated image,
/// [`OccDataError::Invalid`] for an image whose extension and content disagree, an image whose
/// size is not its `sample_data` record's (or not the current frame's), a missing camera
/// keyframe or a crop of zero size.
pub fn load_window_inputs(
    nusc: &NuScenes,
    window: &Window,
    frames: FrameSelection,
    mode: AugMode,
    config: &CameraInputConfig,
) -> Result<WindowInputs> {
    let all = window.frames();
    let frame_tokens: &[&str] = match frames {
        FrameSelection::Test => &all[..4],
        FrameSelection::Train => &all,
    };
    let num_frames = frame_tokens.len();
    // sample_data record of every (frame, cam).
    let mut sds: Vec<&SampleData> = Vec::with_capacity(num_frames * NUM_CAMS);
    for token in frame_tokens {
        for cam in CAMS_FORECASTOCC {
            sds.push(nusc.keyframe(token, cam)?);
        }
    }
    let sd_tokens: Vec<&str> = sds.iter().map(|sd| sd.token.as_str()).collect();
    let record = |sd: &SampleData| format!("sample_data {:?}", sd.token);
    // Augmentations from the current images' sizes, drawn camera by camera.
    let mut rng = match mode {
        AugMode::Test => None,
        AugMode::Train { seed } => Some(ChaCha8Rng::seed_from_u64(seed)),
    };
    let mut augs = Vec::with_capacity(NUM_CAMS);
    for sd in &sds[..NUM_CAMS] {
        let path = nusc.file_path(&sd.token)?;
        let (w, h) = image_dimensions(&path)?;
        // The intrinsics are for the record's size: another size is an error, not a resize.
        check_size(&path, (w, h), (sd.width, sd.height), &record(sd))?;
        let aug = match rng.as_mut() {
            None => config.aug.test_aug(w, h),
            Some(rng) => config.aug.train_aug(w, h, rng),
        };
        augs.push(aug);
    }
    let augs: [ImageAug; NUM_CAMS] = augs
        .try_into()
        .map_err(|_| OccDataError::invalid(nusc.dataroot(), "expected 6 camera augmentations"))?;
    let (out_w, out_h) = augs[0].output_dims();
    if out_w == 0 || out_h == 0 {
        return Err(OccDataError::invalid(
            nusc.dataroot(),
            "camera input crop has zero size",
        ));
    }
    // Images, camera-major.
    let jobs: Vec<(usize, usize)> = (0..NUM_CAMS)
        .flat_map(|cam| (0..num_frames).map(move |f| (cam, f)))
        .collect();
    let images = jobs
        .par_iter()
        .map(|&(cam, f)| {
            let (sd, current) = (sds[f * NUM_CAMS + cam], sds[cam]);
            let path = nusc.file_path(&sd.token)?;
            if (sd.width, sd.height) != (current.width, current.height) {
                // The augmentation (resize, crop, post_rot) was chosen for the current size.
                return Err(OccDataError::invalid(
                    &path,
                    format!(
                        "{} of {} is {}x{} but the current frame's {} is {}x{}",
                        record(sd),
                        CAMS_FORECASTOCC[cam],
                        sd.width,
                        sd.height,
                        record(current),
                        current.width,
                        current.height
                    ),
                ));
            }
            let img = decode_image_sized(&path, (sd.width, sd.height), &record(sd))?;
            Ok(config.norm.apply(&augs[cam].apply(&img)))
        })
        .collect::<Result<Vec<_>>>()?;
    let imgs = images.concat();
    // Geometry, frame-major.
    let mut sensor2egos = Vec::with_capacity(sd_tokens.len());
    let mut ego2globals = Vec::with_capacity(sd_tokens.len());
    for &sd in &sd_tokens {
        sensor2egos.push(pose_rows_f32(&nusc.ego_from_sensor(sd)?));
        ego2globals.push(pose_rows_f32(&nusc.global_from_ego(sd)?));
    }
    let mut intrins_cur = Vec::with_capacity(NUM_CAMS);
    for &sd in &sd_tokens[..NUM_CAMS] {
        intrins_cur.push(nusc.camera(sd)?.matrix().map(|row| row.map(|v| v as f32)));
    }
    let post: Vec<_> = augs.iter().map(ImageAug::post_rot_tran).collect();
    let intrins = intrins_cur.repeat(num_frames);
    let post_rots = post
        .iter()
        .map(|p| p.0)
        .collect::<Vec<_>>()
        .repeat(num_frames);
    let post_trans = post
        .iter()
        .map(|p| p.1)
        .collect::<Vec<_>>()
        .repeat(num_frames);
    Ok(WindowInputs {
        num_frames,
        height: out_h as usize,
        width: out_w as usize,
        imgs,
        sensor2egos,
        ego2globals,
        intrins,
        post_rots,
        post_trans,
        augs,
    })
}

// ------------------------------------------------------------------------------------------
// Depth targets

/// Projects LiDAR points into one augmented camera image and keeps the nearest point per pixel
/// (BEVDet `points2depthmap`, downsample 1): `p = lidar2img · x` (f32), `(u, v) = p_xy / p_z`,
/// `[u', v', z] = post_rot · [u, v, z] + post_tran`, pixel = round-half-to-even `(u', v')`,
/// kept if `0 <= u' < width`, `0 <= v' < height`, `1.0 <= z < 45.0`. Empty pixels are 0.
/// Returns `[height, width]` row-major.
///
/// `lidar2img` is `K · camera_from_lidar` as the top 3 rows of a 4x4 (row-major).
pub fn depth_map(
    points: &[[f32; 5]],
    lidar2img: &[[f32; 4]; 3],
    post_rot: &[[f32; 3]; 3],
    post_tran: &[f32; 3],
    height: usize,
    width: usize,
) -> Vec<f32> {
    let mut depth = vec![0f32; height * width];
    let m = lidar2img;
    for p in points {
        let cam: [f32; 3] =
            [0, 1, 2].map(|r| m[r][0] * p[0] + m[r][1] * p[1] + m[r][2] * p[2] + m[r][3]);
        let img = [cam[0] / cam[2], cam[1] / cam[2], cam[2]];
        let aug: [f32; 3] = [0, 1, 2].map(|r| {
            post_rot[r][0] * img[0]
                + post_rot[r][1] * img[1]
                + post_rot[r][2] * img[2]
                + post_tran[r]
        });
        let (u, v, z) = (aug[0].round_ties_even(), aug[1].round_ties_even(), aug[2]);
        // Negated comparisons also drop NaNs (points at z = 0).
        if !(u >= 0.0 && u < width as f32 && v >= 0.0 && v < height as f32) {
            continue;
        }
        if !(z >= DEPTH_RANGE_M.0 && z < DEPTH_RANGE_M.1) {
            continue;
        }
        let cell = &mut depth[v as usize * width + u as usize];
        if *cell == 0.0 || z < *cell {
            *cell = z;
        }
    }
    depth
}

/// `K · camera_from_lidar` for one camera file and one lidar file (official-spec.md §4.3:
/// lidar -> lidar-ego -> global -> camera-ego -> camera), composed in f64.
pub fn lidar2img(
    nusc: &NuScenes,
    lidar_sd: &str,
    camera_sd: &str,
    intrin: &[[f32; 3]; 3],
) -> Result<[[f32; 4]; 3]> {
    let global_from_lidar = nusc.global_from_ego(lidar_sd)? * nusc.ego_from_sensor(lidar_sd)?;
    let global_from_cam = nusc.global_from_ego(camera_sd)? * nusc.ego_from_sensor(camera_sd)?;
    let cam_from_lidar = (global_from_cam.inverse() * global_from_lidar).matrix_rows();
    let k = intrin.map(|row| row.map(f64::from));
    Ok([0, 1, 2].map(|r| {
        [0, 1, 2, 3].map(|c| (0..3).map(|i| k[r][i] * cam_from_lidar[i][c]).sum::<f64>() as f32)
    }))
}

/// LiDAR depth targets of one keyframe for all cameras, `[N, h, w]` (camera order
/// [`CAMS_FORECASTOCC`]), using the keyframe's LIDAR_TOP file and camera poses and the
/// intrinsics / post transforms of `inputs` (frame 0; the official code copies them to all
/// frames). For the futures of a window pass the future sample token (official-spec.md §4.3).
///
/// # Errors
/// A missing keyframe, an unreadable or wrongly sized `.pcd.bin`.
///
/// # Panics
/// If `inputs` holds fewer than 6 geometry entries (only possible for a hand-built value).
pub fn depth_targets(
    nusc: &NuScenes,
    sample_token: &str,
    inputs: &WindowInputs,
) -> Result<Vec<f32>> {
    let lidar = nusc.keyframe(sample_token, LIDAR_TOP)?;
    let points = read_lidar_points(nusc.file_path(&lidar.token)?)?;
    let mut out = Vec::with_capacity(NUM_CAMS * inputs.height * inputs.width);
    for (cam, channel) in CAMS_FORECASTOCC.iter().enumerate() {
        let camera = nusc.keyframe(sample_token, channel)?;
        let i = inputs.geometry_index(0, cam);
        let m = lidar2img(nusc, &lidar.token, &camera.token, &inputs.intrins[i])?;
        out.extend(depth_map(
            &points,
            &m,
            &inputs.post_rots[i],
            &inputs.post_trans[i],
            inputs.height,
            inputs.width,
        ));
    }
    Ok(out)
}

/// Depth targets of a training window: `[current, +1 s, +2 s, +3 s]`, each `[N, h, w]`.
///
/// # Errors
/// As [`depth_targets`].
pub fn window_depth_targets(
    nusc: &NuScenes,
    window: &Window,
    inputs: &WindowInputs,
) -> Result<[Vec<f32>; 4]> {
    let [f1, f2, f3] = &window.future;
    let tokens = [window.current.as_str(), f1, f2, f3];
    let maps = tokens
        .par_iter()
        .map(|t| depth_targets(nusc, t, inputs))
        .collect::<Result<Vec<_>>>()?;
    maps.try_into()
        .map_err(|_| OccDataError::invalid(nusc.dataroot(), "expected 4 depth maps"))
}

#[cfg(test)]
mod tests {
    use glam::DVec3;

    use super::*;
    use crate::nuscenes::testdata::{K_FRONT, SceneSpec, tiny_tables};
    use crate::nuscenes::{NuScenesTables, write_lidar_points};
    use crate::window::{Window, build_windows};

    /// See tools/pillow_parity_fixture.py.
    fn pattern(w: u32, h: u32) -> RgbImage {
        RgbImage::from_fn(w, h, |x, y| {
            image::Rgb([0, 1, 2].map(|c| ((x * 37 + y * 91 + c * 53 + (x * y) % 7) % 256) as u8))
        })
    }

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

    #[test]
    fn corrupt_jpeg_names_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("samples/CAM_FRONT/broken.jpg");
        std::fs::create_dir_all(path.parent().expect("parent")).expect("mkdir");
        std::fs::write(&path, b"\xFF\xD8\xFF\xE0 not really a jpeg").expect("write");
        let err = decode_image(&path).expect_err("corrupt");
        assert!(
            matches!(&err, OccDataError::Image { path: p, .. } if *p == path),
            "{err}"
        );
        assert!(err.to_string().ends_with("broken.jpg"), "{err}");
    }

    /// A 160x90 pattern image encoded as `format`.
    fn encoded(format: ImageFormat) -> Vec<u8> {
        let mut out = Vec::new();
        pattern(160, 90)
            .write_to(&mut std::io::Cursor::new(&mut out), format)
            .expect("encode");
        out
    }

    fn write_file(dir: &Path, name: &str, bytes: &[u8]) -> std::path::PathBuf {
        let path = dir.join(name);
        std::fs::write(&path, bytes).expect("write");
        path
    }

    // See: a truncated JPEG decoded to grey without an error.
    #[test]
    fn truncated_jpeg_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let jpeg = encoded(ImageFormat::Jpeg);
        let whole = write_file(dir.path(), "whole.jpg", &jpeg);
        assert_eq!(decode_image(&whole).expect("whole").dimensions(), (160, 90));
        for keep in [jpeg.len() / 2, jpeg.len() - 2, jpeg.len() - 1] {
            let cut = &jpeg[..keep];
            // The codec alone accepts it: this is what the check is for.
            assert!(
                image::load_from_memory(cut).is_ok(),
                "zune-jpeg pads silently"
            );
            let path = write_file(dir.path(), "cut.jpg", cut);
            let err = decode_image(&path).expect_err("truncated");
            assert!(
                matches!(&err, OccDataError::Image { path: p, .. } if *p == path),
                "{err:?}"
            );
            let chain = crate::error::error_chain(&err);
            assert!(chain.contains("truncated"), "{chain}");
            assert!(chain.contains("cut.jpg"), "{chain}");
            let err = decode_image_sized(&path, (160, 90), "sample_data \"x\"").expect_err("cut");
            assert!(matches!(err, OccDataError::Image { .. }), "{err:?}");
        }
        // Padding after EOI is accepted; data after it is not.
        let mut padded = jpeg.clone();
        padded.extend_from_slice(&[0, 0, 0xFF, 0]);
        let path = write_file(dir.path(), "padded.jpg", &padded);
        assert!(decode_image(&path).is_ok());
        let mut trailing = jpeg.clone();
        trailing.extend_from_slice(b"more data");
        let path = write_file(dir.path(), "trailing.jpg", &trailing);
        let chain = crate::error::error_chain(&decode_image(&path).expect_err("trailing"));
        assert!(
            chain.contains("9 bytes of data follow the EOI marker"),
            "{chain}"
        );
    }

    #[test]
    fn jpeg_structure_walk_reports_why() {
        let jpeg = encoded(ImageFormat::Jpeg);
        assert_eq!(check_jpeg_structure(&jpeg), Ok(()));
        assert!(check_jpeg_structure(b"").is_err());
        assert!(
            check_jpeg_structure(b"\x89PNG")
                .expect_err("png")
                .contains("no SOI")
        );
        // A segment whose length runs past the data.
        let err = check_jpeg_structure(b"\xFF\xD8\xFF\xE0\x00\x10JFIF").expect_err("short");
        assert!(
            err.contains("segment 0xFFE0 at byte 2 declares 16 bytes"),
            "{err}"
        );
        // Scan data without a terminating marker.
        let err = check_jpeg_structure(b"\xFF\xD8\xFF\xDA\x00\x02\x12\xFF\x00\x34")
            .expect_err("open scan");
        assert!(err.starts_with("truncated"), "{err}");
        // Stuffing and restart markers inside the scan, then EOI.
        assert_eq!(
            check_jpeg_structure(b"\xFF\xD8\xFF\xDA\x00\x02\x12\xFF\x00\xFF\xD3\x34\xFF\xD9"),
            Ok(())
        );
        let err = check_jpeg_structure(b"\xFF\xD8\x00\xFF\xD9").expect_err("garbage");
        assert!(err.contains("byte 2 is 0x00"), "{err}");
    }

    #[test]
    fn truncated_png_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let png = encoded(ImageFormat::Png);
        let path = write_file(dir.path(), "000000.png", &png[..png.len() - 20]);
        let err = decode_image(&path).expect_err("truncated");
        assert!(
            matches!(&err, OccDataError::Image { path: p, .. } if *p == path),
            "{err:?}"
        );
    }

    // See: a PNG named .jpg decoded silently (the codec sniffs the content).
    #[test]
    fn extension_and_content_must_agree() {
        let dir = tempfile::tempdir().expect("tempdir");
        let png_as_jpg = write_file(dir.path(), "cam.jpg", &encoded(ImageFormat::Png));
        let jpg_as_png = write_file(dir.path(), "000001.png", &encoded(ImageFormat::Jpeg));
        let jpg_no_ext = write_file(dir.path(), "cam", &encoded(ImageFormat::Jpeg));
        let text_no_ext = write_file(dir.path(), "notes.txt", b"hello, not an image");
        for (path, want) in [
            (
                &png_as_jpg,
                "extension .jpg says Jpeg but the content is Png",
            ),
            (
                &jpg_as_png,
                "extension .png says Png but the content is Jpeg",
            ),
            (
                &jpg_no_ext,
                "extension \"\" is not an image extension (content: Jpeg)",
            ),
            (
                &text_no_ext,
                "\"txt\" is not an image extension (content: unrecognised",
            ),
        ] {
            for err in [
                decode_image(path).expect_err("mismatch"),
                image_dimensions(path).expect_err("mismatch"),
            ] {
                let msg = err.to_string();
                assert!(matches!(err, OccDataError::Invalid { .. }), "{msg}");
                assert!(msg.contains(want), "{msg}");
                assert!(msg.ends_with(&path.display().to_string()), "{msg}");
            }
        }
        // Content with no known magic under .jpg is a corrupt JPEG.
        let text_as_jpg = write_file(dir.path(), "note.jpg", b"hello, not an image");
        let err = decode_image(&text_as_jpg).expect_err("not a jpeg");
        assert!(matches!(err, OccDataError::Image { .. }), "{err:?}");
        assert!(
            crate::error::error_chain(&err).contains("no SOI marker"),
            "{err}"
        );
        // Upper-case and .jpeg extensions are the same format.
        let upper = write_file(dir.path(), "CAM.JPEG", &encoded(ImageFormat::Jpeg));
        assert_eq!(image_dimensions(&upper).expect("jpeg"), (160, 90));
    }

    #[test]
    fn a_known_size_is_checked_before_decoding() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = write_file(dir.path(), "cam.jpg", &encoded(ImageFormat::Jpeg));
        assert!(decode_image_sized(&path, (160, 90), "sample_data \"a\"").is_ok());
        let err = decode_image_sized(&path, (1600, 900), "sample_data \"a\"").expect_err("size");
        let msg = err.to_string();
        assert!(
            msg.starts_with("image is 160x90 pixels but sample_data \"a\" says 1600x900"),
            "{msg}"
        );
        assert!(msg.ends_with("cam.jpg"), "{msg}");
        let err = decode_image_sized(&path, (0, 0), "sample_data \"a\"").expect_err("no size");
        assert!(
            err.to_string().contains("gives no image size (0x0)"),
            "{err}"
        );
    }

    /// A point given in the lidar-ego frame lands in the lidar file in the LIDAR_TOP frame.
    fn lidar_point(tables: &NuScenesTables, p_ego: DVec3) -> [f32; 5] {
        let cs = tables
            .calibrated_sensor
            .iter()
            .find(|c| c.token == "cs_LIDAR_TOP")
            .expect("cs");
        let p = Pose::from_nuscenes(cs.rotation, cs.translation)
            .inverse()
            .transform_point(p_ego);
        [p.x as f32, p.y as f32, p.z as f32, 1.0, 0.0]
    }

    #[test]
    fn a_lidar_point_projects_to_the_expected_depth_pixel() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut tables = tiny_tables(&[SceneSpec {
            name: "scene-0061",
            num_samples: 7,
        }]);
        // The CAM_FRONT file of sample s0_0 is taken 0.2 m further along +x than the lidar.
        let ep = tables
            .ego_pose
            .iter_mut()
            .find(|e| e.token == "sd_CAM_FRONT_0_0")
            .expect("ep");
        ep.translation[0] += 0.2;
        // CAM_FRONT: at (1.5, 0, 1.5) in the ego, looking along ego +x (testdata).
        let near = DVec3::new(20.0, 2.0, 1.0);
        let cam_centre = DVec3::new(1.7, 0.0, 1.5); // in the lidar-ego frame
        let far = cam_centre + 2.0 * (near - cam_centre);
        let too_far = cam_centre + 3.0 * (near - cam_centre); // 54.9 m
        let behind = DVec3::new(-20.0, 2.0, 1.0);
        let points: Vec<_> = [far, near, too_far, behind]
            .map(|p| lidar_point(&tables, p))
            .to_vec();
        let lidar = tables
            .sample_data
            .iter()
            .find(|s| s.token == "sd_LIDAR_TOP_0_0")
            .expect("sd");
        write_lidar_points(dir.path().join(&lidar.filename), &points).expect("pcd");
        let nusc = NuScenes::from_tables(dir.path(), "v1.0-mini", tables).expect("valid");

        let aug = ImageAugConfig::default().test_aug(1600, 900);
        let (rot, tran) = aug.post_rot_tran();
        let k = K_FRONT.map(|r| r.map(|v| v as f32));
        let inputs = WindowInputs {
            num_frames: 1,
            height: 256,
            width: 704,
            imgs: Vec::new(),
            sensor2egos: Vec::new(),
            ego2globals: Vec::new(),
            intrins: vec![k; NUM_CAMS],
            post_rots: vec![rot; NUM_CAMS],
            post_trans: vec![tran; NUM_CAMS],
            augs: [aug; NUM_CAMS],
        };
        let depth = depth_targets(&nusc, "s0_0", &inputs).expect("depth");
        assert_eq!(depth.len(), NUM_CAMS * 256 * 704);

        // By hand, camera frame (x right, y down, z forward): (−2, 0.5, 18.3).
        let (x, y, z) = (-2.0, 0.5, 18.3);
        let u = 0.44 * (K_FRONT[0][0] * x / z + K_FRONT[0][2]);
        let v = 0.44 * (K_FRONT[1][1] * y / z + K_FRONT[1][2]) - 140.0;
        let (u, v) = (u.round() as usize, v.round() as usize); // 298, 91
        let front = &depth[256 * 704..2 * 256 * 704]; // CAM_FRONT is camera 1
        assert!(
            (front[v * 704 + u] - 18.3).abs() < 1e-3,
            "depth {}",
            front[v * 704 + u]
        );
        let hits: Vec<_> = front
            .iter()
            .enumerate()
            .filter(|(_, d)| **d > 0.0)
            .collect();
        assert_eq!(
            hits.len(),
            1,
            "far point shares the pixel, 54.9 m and behind are dropped"
        );
        // The point behind the ego is in front of CAM_BACK, beyond nothing: 21.7 m.
        let back = &depth[4 * 256 * 704..5 * 256 * 704];
        assert_eq!(back.iter().filter(|d| **d > 0.0).count(), 1);
        assert!(
            depth[..256 * 704].iter().all(|d| *d == 0.0),
            "nothing in CAM_FRONT_LEFT"
        );
    }

    #[test]
    fn depth_map_rounds_half_to_even_and_keeps_the_nearest() {
        let identity = [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ];
        let rot = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let tran = [0.0; 3];
        // (u, v) = (x/z, y/z): 2.5 -> 2, 3.5 -> 4; depth 5 then 4 on the same pixel.
        let pts = [
            [12.5, 5.0, 5.0, 0.0, 0.0],
            [10.0, 4.0, 4.0, 0.0, 0.0],
            [14.0, 0.0, 4.0, 0.0, 0.0],
        ];
        let d = depth_map(&pts, &identity, &rot, &tran, 4, 6);
        assert_eq!(d[6 + 2], 4.0);
        assert_eq!(d[4], 4.0); // (3.5, 0) -> u 4
        assert_eq!(d.iter().filter(|v| **v > 0.0).count(), 2);
        let edge = [
            [0.5, 0.5, 1.0, 0.0, 0.0],
            [6.2, 0.0, 1.0, 0.0, 0.0],
            [1.0, 1.0, 0.99, 0.0, 0.0],
        ];
        let d = depth_map(&edge, &identity, &rot, &tran, 4, 6);
        assert_eq!(d[0], 1.0, "0.5 rounds to 0 and z = 1.0 is kept");
        assert_eq!(
            d.iter().filter(|v| **v > 0.0).count(),
            1,
            "u = 6 and z < 1 dropped"
        );
    }

    fn write_jpeg(path: &Path, w: u32, h: u32, rgb: [u8; 3]) {
        std::fs::create_dir_all(path.parent().expect("parent")).expect("mkdir");
        RgbImage::from_pixel(w, h, image::Rgb(rgb))
            .save(path)
            .expect("jpeg");
    }

    #[test]
    fn window_inputs_layout_is_camera_major_images_and_frame_major_geometry() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut tables = tiny_tables(&[SceneSpec {
            name: "scene-0061",
            num_samples: 8,
        }]);
        for sd in tables
            .sample_data
            .iter_mut()
            .filter(|s| s.fileformat == "jpg")
        {
            (sd.width, sd.height) = (160, 90);
        }
        // Camera c, sample i: solid grey level 20·c + 10·i (JPEG keeps flat colours exact
        // to within a level or two).
        for (c, cam) in CAMS_FORECASTOCC.iter().enumerate() {
            for i in 0..8 {
                let sd = tables
                    .sample_data
                    .iter()
                    .find(|s| s.token == format!("sd_{cam}_0_{i}"));
                let level = (20 * c + 10 * i) as u8;
                write_jpeg(
                    &dir.path().join(&sd.expect("sd").filename),
                    160,
                    90,
                    [level; 3],
                );
            }
        }
        let nusc = NuScenes::from_tables(dir.path(), "v1.0-mini", tables).expect("valid");
        let windows = build_windows(&nusc, crate::nuscenes::Split::Train).expect("windows");
        let window: &Window = &windows[1]; // current s0_1, past [s0_0, s0_0, s0_0]
        let config = CameraInputConfig {
            aug: ImageAugConfig {
                final_dim: (32, 64),
                ..ImageAugConfig::default()
            },
            norm: Normalization {
                channel_order: ChannelOrder::Rgb,
                mean: [0.0; 3],
                std: [1.0; 3],
            },
        };
        let inputs =
            load_window_inputs(&nusc, window, FrameSelection::Train, AugMode::Test, &config)
                .expect("inputs");
        assert_eq!(
            (inputs.num_frames, inputs.height, inputs.width),
            (7, 32, 64)
        );
        assert_eq!(inputs.imgs.len(), 6 * 7 * 3 * 32 * 64);
        let sample_of_frame = [1, 0, 0, 0, 3, 5, 7];
        for cam in 0..NUM_CAMS {
            for (f, &i) in sample_of_frame.iter().enumerate() {
                // Centre pixel of channel 0 (test aug keeps the image interior).
                let img = inputs.image(cam, f);
                let centre = img[16 * 64 + 32];
                let level = (20 * cam + 10 * i) as f32;
                assert!(
                    (centre - level).abs() <= 2.0,
                    "cam {cam} frame {f}: {centre} vs {level}"
                );
            }
        }
        for (f, &i) in sample_of_frame.iter().enumerate() {
            for cam in 0..NUM_CAMS {
                let g = inputs.geometry_index(f, cam);
                assert_eq!(g, f * 6 + cam);
                // Ego x = 100 + 2·i (testdata).
                assert!((inputs.ego2globals[g][0][3] - (100.0 + 2.0 * i as f32)).abs() < 1e-4);
                assert_eq!(inputs.intrins[g], K_FRONT.map(|r| r.map(|v| v as f32)));
                assert_eq!(inputs.post_rots[g], inputs.augs[cam].post_rot_tran().0);
            }
        }
        // sensor2ego of CAM_FRONT (camera 1): optical axis (third column) along ego +x.
        let s2e = inputs.sensor2egos[1];
        assert!((s2e[0][2] - 1.0).abs() < 1e-6 && (s2e[0][3] - 1.5).abs() < 1e-6);

        // Seeded train augmentation: reproducible per seed.
        let a = load_window_inputs(
            &nusc,
            window,
            FrameSelection::Test,
            AugMode::Train { seed: 9 },
            &config,
        )
        .expect("train");
        let b = load_window_inputs(
            &nusc,
            window,
            FrameSelection::Test,
            AugMode::Train { seed: 9 },
            &config,
        )
        .expect("train");
        assert_eq!(a.num_frames, 4);
        assert_eq!(a, b);

        // A corrupt image of the window is reported with its path.
        let sd = nusc.keyframe("s0_0", "CAM_BACK").expect("sd");
        let path = nusc.file_path(&sd.token).expect("path");
        std::fs::write(&path, b"\xFF\xD8garbage").expect("corrupt");
        let err = load_window_inputs(&nusc, window, FrameSelection::Test, AugMode::Test, &config)
            .expect_err("corrupt");
        assert!(err.to_string().ends_with(".jpg"), "{err}");
        assert!(
            matches!(&err, OccDataError::Image { path: p, .. } if *p == path),
            "{err}"
        );

        // See: an image of another size than its record was resized silently, with
        // intrinsics meant for the record's size. A past frame (decoded in full) ...
        write_jpeg(&path, 80, 45, [9; 3]);
        let err = load_window_inputs(&nusc, window, FrameSelection::Test, AugMode::Test, &config)
            .expect_err("past frame size");
        let msg = err.to_string();
        assert!(
            msg.contains(&format!(
                "image is 80x45 pixels but sample_data {:?} says 160x90",
                sd.token
            )),
            "{msg}"
        );
        assert!(msg.ends_with(&path.display().to_string()), "{msg}");
        // ... and a current frame (its header decides the augmentation).
        write_jpeg(&path, 160, 90, [9; 3]);
        let current = nusc.keyframe(&window.current, "CAM_FRONT").expect("sd");
        let current_path = nusc.file_path(&current.token).expect("path");
        write_jpeg(&current_path, 320, 180, [9; 3]);
        let err = load_window_inputs(&nusc, window, FrameSelection::Test, AugMode::Test, &config)
            .expect_err("current frame size");
        let msg = err.to_string();
        assert!(
            msg.contains("image is 320x180 pixels but sample_data"),
            "{msg}"
        );
        assert!(msg.ends_with(&current_path.display().to_string()), "{msg}");
        // A PNG saved under the .jpg name is named with both formats.
        RgbImage::new(160, 90)
            .save_with_format(&current_path, ImageFormat::Png)
            .expect("png");
        let err = load_window_inputs(&nusc, window, FrameSelection::Test, AugMode::Test, &config)
            .expect_err("png as jpg");
        assert!(
            err.to_string()
                .contains("extension .jpg says Jpeg but the content is Png"),
            "{err}"
        );
    }
}
