//! Image decoding with the checks every image path shares: extension and content name the same
//! format, a JPEG is structurally complete, and a known size is checked before decoding.

use std::io::{Read as _, Seek as _};
use std::path::Path;

use image::{ImageFormat, RgbImage};

use crate::{OccDataError, Result};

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
    walk_jpeg(bytes).map(|_| ())
}

/// The sample precision and component count of a JPEG's first frame header (SOFn).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct JpegFrame {
    precision: u8,
    components: u8,
}

/// [`check_jpeg_structure`]'s walk, also returning the first frame header met on the way.
fn walk_jpeg(bytes: &[u8]) -> std::result::Result<Option<JpegFrame>, String> {
    let mut frame = None;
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
                    Ok(frame)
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
                // SOF0-SOF15 but DHT (C4), JPG (C8) and DAC (CC): precision, height, width,
                // component count
                if frame.is_none()
                    && matches!(marker, 0xC0..=0xCF)
                    && !matches!(marker, 0xC4 | 0xC8 | 0xCC)
                    && len >= 8
                {
                    frame = Some(JpegFrame {
                        precision: bytes[i + 2],
                        components: bytes[i + 7],
                    });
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

/// Why an image whose colour layout Pillow would not turn into the camera's 8-bit RGB is refused
/// (`tools/parity/image_fixtures.py` lists what Pillow gives for each): 16-bit samples (Pillow
/// keeps only the high bytes of RGB and clips grey at 255), CMYK and 12-bit JPEGs. Grey (with
/// or without alpha), RGBA and palette images are accepted: their RGB conversion is exact and
/// the same as Pillow's `convert('RGB')`.
fn refused_layout(frame: Option<JpegFrame>, colour: image::ColorType) -> Option<String> {
    use image::ColorType as C;
    if let Some(JpegFrame {
        precision,
        components,
    }) = frame
    {
        match (precision, components) {
            (p, _) if p != 8 => {
                return Some(format!(
                    "a {p}-bit JPEG: only 8-bit samples decode as Pillow does; convert it to an \
                     8-bit RGB JPEG"
                ));
            }
            (_, 4) => {
                return Some(
                    "a CMYK JPEG: camera images are RGB, and Pillow's CMYK-to-RGB formula is not \
                     colour-managed; convert it to an RGB JPEG"
                        .into(),
                );
            }
            _ => {}
        }
    }
    match colour {
        C::L8 | C::La8 | C::Rgb8 | C::Rgba8 => None,
        C::L16 | C::La16 | C::Rgb16 | C::Rgba16 => Some(format!(
            "a 16-bit image ({colour:?}): Pillow reads 16-bit RGB by its high bytes and clips \
             16-bit grey at 255, so no 8-bit RGB is the official one; convert it to 8-bit RGB"
        )),
        other => Some(format!(
            "samples of type {other:?}: only 8-bit grey, RGB and RGBA are read"
        )),
    }
}

fn decode_checked(path: &Path, expected: Option<((u32, u32), &str)>) -> Result<RgbImage> {
    let bytes = std::fs::read(path).map_err(|e| OccDataError::io(path, e))?;
    let format = check_image_format(path, &bytes[..bytes.len().min(FORMAT_SNIFF_BYTES)])?;
    let frame = if format == ImageFormat::Jpeg {
        walk_jpeg(&bytes).map_err(|reason| jpeg_error(path, reason))?
    } else {
        None
    };
    let image_err = |source| OccDataError::Image {
        path: path.to_path_buf(),
        source,
    };
    let decoder = image::ImageReader::with_format(std::io::Cursor::new(&bytes), format)
        .into_decoder()
        .map_err(image_err)?;
    let colour = image::ImageDecoder::color_type(&decoder);
    if let Some(reason) = refused_layout(frame, colour) {
        return Err(OccDataError::invalid(path, reason));
    }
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
pub(super) fn check_size(
    path: &Path,
    got: (u32, u32),
    want: (u32, u32),
    record: &str,
) -> Result<()> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera_input::tests::pattern;

    #[test]
    fn a_noisy_jpeg_decodes_as_pillow_does() {
        // tools/parity/jpeg_fixture.py: Pillow 13 (libjpeg-turbo) decodes it to these bytes;
        // zune-jpeg 0.5.15 differed on 27 % of them, enough to move 17 % of the full-size
        // model's voxels with calibrated BatchNorm statistics
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/jpeg/noisy.jpg");
        let img = decode_image(&path).expect("decode");
        assert_eq!(img.dimensions(), (128, 72));
        let raw = img.as_raw();
        assert_eq!(raw[..12], [0, 0, 130, 1, 1, 133, 3, 2, 138, 5, 3, 146]);
        let checksum = raw.iter().enumerate().fold(0u32, |acc, (i, &b)| {
            acc.wrapping_add((i as u32 + 1).wrapping_mul(u32::from(b)))
        });
        assert_eq!(checksum, 3_944_546_850);
    }

    #[test]
    fn odd_images_decode_as_pillow_does_or_are_refused() {
        // tools/parity/image_fixtures.py wrote the files and what Pillow gives for each
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/images");
        let manifest: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join("pillow.json")).expect("pillow.json"))
                .expect("json");
        let files = manifest["files"].as_object().expect("files");
        assert_eq!(files.len(), 11, "{files:?}");
        for (name, want) in files {
            let path = dir.join(name);
            let size = (
                want["size"][0].as_u64().expect("w") as u32,
                want["size"][1].as_u64().expect("h") as u32,
            );
            match want.get("refuse").and_then(|r| r.as_str()) {
                Some(reason) => {
                    let err = decode_image(&path).expect_err(name).to_string();
                    assert!(err.contains(reason) && err.contains(name), "{name}: {err}");
                    // and on the path that knows the size
                    assert!(decode_image_sized(&path, size, "the record").is_err());
                }
                None => {
                    let img = decode_image_sized(&path, size, "the record")
                        .unwrap_or_else(|e| panic!("{name}: {e}"));
                    let raw = img.as_raw();
                    let checksum = raw.iter().enumerate().fold(0u32, |acc, (i, &b)| {
                        acc.wrapping_add((i as u32 + 1).wrapping_mul(u32::from(b)))
                    });
                    let first: Vec<u64> = raw[..6].iter().map(|&b| u64::from(b)).collect();
                    assert_eq!(
                        (u64::from(checksum), first),
                        (
                            want["checksum"].as_u64().expect("checksum"),
                            want["first"]
                                .as_array()
                                .expect("first")
                                .iter()
                                .map(|v| v.as_u64().expect("byte"))
                                .collect::<Vec<_>>()
                        ),
                        "{name} ({}) decodes differently from Pillow",
                        want["pillow_mode"]
                    );
                }
            }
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
}
