//! SemanticKITTI `calib.txt`, `poses.txt` and `times.txt` (data-formats.md §3.5).
//!
//! - `calib.txt`: lines `P0:` .. `P3:` and `Tr:`, each with 12 row-major floats of a 3x4 matrix.
//!   Readers split on the first `:` and stop at the first empty line; other keys are ignored.
//!   Written as `%.12e`, like the real files.
//! - `poses.txt`: one line per frame, 12 floats = camera-0 pose of frame i in the camera-0 frame
//!   of frame 0. The velodyne pose is `inv(Tr) · P_i · Tr`.
//! - `times.txt`: one `%e` float per line, seconds since the sequence start.
//!
//! Parse errors are [`OccDataError::Parse`] with the 1-based line number and the file. Values
//! are sanity-checked as they are parsed: NaN/inf is rejected everywhere; the `3x3` blocks of
//! `P0..P3` must be pinhole intrinsics ([`occ_core::geometry::check_intrinsics`]); `Tr` and
//! every pose must be rigid (a rotation block and a translation within
//! [`occ_core::geometry::MAX_TRANSLATION_M`]).

use std::fmt::Write as _;
use std::path::Path;

use glam::{DMat3, DMat4, DVec3, DVec4};
use occ_core::geometry::{GeometryError, check_intrinsics, check_rotation, check_translation};

use crate::atomic::write_atomic;
use crate::{OccDataError, Result};

/// A row-major 3x4 matrix as stored in the text files.
pub type Mat3x4 = [f64; 12];

/// The projection matrices and the velodyne -> camera-0 transform of one sequence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KittiCalib {
    /// `P0`..`P3`: rectified 3x4 projections of cameras 0..3 (row-major). `P2` is the left
    /// colour camera (`image_2`).
    pub p: [Mat3x4; 4],
    /// `Tr`: velodyne -> rectified camera-0, 3x4 row-major.
    pub tr: Mat3x4,
}

/// Pads a row-major 3x4 matrix to a 4x4 transform with last row `[0 0 0 1]`.
pub fn mat4_from_3x4(m: &Mat3x4) -> DMat4 {
    DMat4::from_cols(
        DVec4::new(m[0], m[4], m[8], 0.0),
        DVec4::new(m[1], m[5], m[9], 0.0),
        DVec4::new(m[2], m[6], m[10], 0.0),
        DVec4::new(m[3], m[7], m[11], 1.0),
    )
}

/// The top three rows of a 4x4 transform, row-major.
pub fn mat3x4_from_mat4(m: &DMat4) -> Mat3x4 {
    let mut out = [0.0; 12];
    for r in 0..3 {
        let row = m.row(r);
        out[r * 4..r * 4 + 4].copy_from_slice(&row.to_array());
    }
    out
}

/// Formats like C's `%.{precision}e` (`7.188560000000e+02`: signed, at least two exponent
/// digits).
pub fn format_c_exp(value: f64, precision: usize) -> String {
    if value.is_nan() {
        return "nan".to_string();
    }
    if value.is_infinite() {
        return if value > 0.0 { "inf" } else { "-inf" }.to_string();
    }
    let s = format!("{value:.precision$e}");
    match s.split_once('e') {
        Some((mantissa, exp)) => {
            let (sign, digits) = match exp.strip_prefix('-') {
                Some(d) => ('-', d),
                None => ('+', exp),
            };
            format!("{mantissa}e{sign}{digits:0>2}")
        }
        None => s,
    }
}

/// The rotation block and translation column of a row-major 3x4 `[R | t]`.
fn check_rigid_3x4(m: &Mat3x4) -> std::result::Result<(), GeometryError> {
    check_rotation(&[0, 1, 2].map(|r| [m[r * 4], m[r * 4 + 1], m[r * 4 + 2]]))?;
    check_translation([m[3], m[7], m[11]])
}

/// The `K = P[0:3, 0:3]` block of a row-major 3x4 projection.
fn check_projection(m: &Mat3x4) -> std::result::Result<(), GeometryError> {
    check_intrinsics(&[0, 1, 2].map(|r| [m[r * 4], m[r * 4 + 1], m[r * 4 + 2]]))
}

/// Parses whitespace-separated floats, demanding exactly `N`.
fn parse_floats<const N: usize>(text: &str, line: usize, path: &Path) -> Result<[f64; N]> {
    let err = |reason: String| OccDataError::Parse {
        line,
        reason,
        path: path.to_path_buf(),
    };
    let mut out = [0.0; N];
    let mut count = 0;
    for token in text.split_whitespace() {
        let v: f64 = token
            .parse()
            .map_err(|_| err(format!("{token:?} is not a number")))?;
        if !v.is_finite() {
            // Rust (like C's strtod) parses "nan" and "inf"; no real file holds them.
            return Err(err(format!(
                "value {} is {token:?}, not a finite number",
                count + 1
            )));
        }
        if count < N {
            out[count] = v;
        }
        count += 1;
    }
    if count != N {
        return Err(err(format!("expected {N} numbers, found {count}")));
    }
    Ok(out)
}

impl KittiCalib {
    /// The calibration keys, in file order.
    pub const KEYS: [&'static str; 5] = ["P0", "P1", "P2", "P3", "Tr"];

    /// Reads a `calib.txt`.
    pub fn read(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| OccDataError::io(path, e))?;
        Self::parse(&text, path)
    }

    /// Parses `calib.txt` text; `path` names the file in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let mut found: [Option<Mat3x4>; 5] = [None; 5];
        for (i, line) in text.lines().enumerate() {
            let line_no = i + 1;
            if line.trim().is_empty() {
                break;
            }
            let Some((key, values)) = line.split_once(':') else {
                return Err(OccDataError::Parse {
                    line: line_no,
                    reason: "no ':' after the key".to_string(),
                    path: path.to_path_buf(),
                });
            };
            let Some(slot) = Self::KEYS.iter().position(|k| *k == key.trim()) else {
                continue;
            };
            if found[slot].is_some() {
                return Err(OccDataError::Parse {
                    line: line_no,
                    reason: format!("duplicate key {:?}", key.trim()),
                    path: path.to_path_buf(),
                });
            }
            let m = parse_floats::<12>(values, line_no, path)?;
            let checked = if slot == 4 {
                check_rigid_3x4(&m).map_err(|e| format!("Tr {e}"))
            } else {
                check_projection(&m)
                    .map_err(|e| format!("the 3x3 block of {} {e}", Self::KEYS[slot]))
            };
            checked.map_err(|reason| OccDataError::Parse {
                line: line_no,
                reason,
                path: path.to_path_buf(),
            })?;
            found[slot] = Some(m);
        }
        let mut mats = [[0.0; 12]; 5];
        for (slot, m) in found.iter().enumerate() {
            mats[slot] = m.ok_or_else(|| {
                OccDataError::invalid(path, format!("calib has no {:?} line", Self::KEYS[slot]))
            })?;
        }
        Ok(Self {
            p: [mats[0], mats[1], mats[2], mats[3]],
            tr: mats[4],
        })
    }

    /// The file text: five lines `KEY: v0 .. v11` in `%.12e`, each ending with `\n`.
    pub fn to_text(&self) -> String {
        let mut out = String::new();
        let mats = [&self.p[0], &self.p[1], &self.p[2], &self.p[3], &self.tr];
        for (key, m) in Self::KEYS.iter().zip(mats) {
            let values: Vec<String> = m.iter().map(|&v| format_c_exp(v, 12)).collect();
            let _ = writeln!(out, "{key}: {}", values.join(" "));
        }
        out
    }

    /// Writes `calib.txt` atomically.
    pub fn write(&self, path: impl AsRef<Path>) -> Result<()> {
        write_atomic(path.as_ref(), self.to_text().as_bytes())
    }

    /// `Tr` padded to 4x4: velodyne -> camera 0.
    pub fn cam0_from_velo(&self) -> DMat4 {
        mat4_from_3x4(&self.tr)
    }

    /// The 3x3 intrinsics of camera `index` (`P[index][0:3, 0:3]`, dropping the baseline
    /// column, as MonoScene/VoxFormer do), row-major. `None` for index > 3.
    pub fn intrinsics(&self, index: usize) -> Option<[[f64; 3]; 3]> {
        let p = self.p.get(index)?;
        Some([[p[0], p[1], p[2]], [p[4], p[5], p[6]], [p[8], p[9], p[10]]])
    }

    /// The rectified camera `index` (0..=3) in the velodyne frame, exactly: `P_i = K [I | t_i]`
    /// puts camera `i` at `-t_i` in camera-0 coordinates (`t_i = K⁻¹ · P_i[:, 3]`, e.g. the
    /// ~6 cm baseline of `image_2`), so `velo_from_cam_i = inv(Tr) · [I | -t_i]` (as OccFormer,
    /// which subtracts P2's 4th column; MonoScene/VoxFormer drop it). `None` for index > 3
    /// or a singular `K`.
    pub fn velo_from_cam(&self, index: usize) -> Option<DMat4> {
        let p = self.p.get(index)?;
        let k = DMat3::from_cols_array(&[p[0], p[4], p[8], p[1], p[5], p[9], p[2], p[6], p[10]]);
        if k.determinant().abs() < 1e-12 {
            return None;
        }
        let t = k.inverse() * DVec3::new(p[3], p[7], p[11]);
        let cam0_from_cam = DMat4::from_translation(-t);
        Some(self.cam0_from_velo().inverse() * cam0_from_cam)
    }

    /// Converts camera-0 poses (poses.txt) to velodyne poses: `inv(Tr) · P_i · Tr`.
    pub fn velodyne_poses(&self, cam0_poses: &[DMat4]) -> Vec<DMat4> {
        let tr = self.cam0_from_velo();
        let tr_inv = tr.inverse();
        cam0_poses.iter().map(|p| tr_inv * *p * tr).collect()
    }
}

/// Splits file text into numbered lines, allowing blank lines only at the end.
fn data_lines<'a>(text: &'a str, path: &Path) -> Result<Vec<(usize, &'a str)>> {
    let lines: Vec<(usize, &str)> = text.lines().enumerate().map(|(i, l)| (i + 1, l)).collect();
    let last = lines
        .iter()
        .rposition(|(_, l)| !l.trim().is_empty())
        .map_or(0, |i| i + 1);
    let lines = &lines[..last];
    if let Some((line, _)) = lines.iter().find(|(_, l)| l.trim().is_empty()) {
        return Err(OccDataError::Parse {
            line: *line,
            reason: "blank line (one line per frame is expected)".to_string(),
            path: path.to_path_buf(),
        });
    }
    Ok(lines.to_vec())
}

/// Reads `poses.txt`: one camera-0 pose (4x4, last row `[0 0 0 1]`) per frame, each checked
/// to be rigid (see the module doc).
pub fn read_poses(path: impl AsRef<Path>) -> Result<Vec<DMat4>> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|e| OccDataError::io(path, e))?;
    parse_poses(&text, path)
}

/// Parses `poses.txt` text; `path` names the file in errors.
pub fn parse_poses(text: &str, path: &Path) -> Result<Vec<DMat4>> {
    data_lines(text, path)?
        .into_iter()
        .map(|(line, l)| {
            let m = parse_floats::<12>(l, line, path)?;
            check_rigid_3x4(&m).map_err(|e| OccDataError::Parse {
                line,
                reason: format!("pose {e}"),
                path: path.to_path_buf(),
            })?;
            Ok(mat4_from_3x4(&m))
        })
        .collect()
}

/// The `poses.txt` text of camera-0 poses (top 3x4 of each, `%.12e`).
pub fn poses_to_text(poses: &[DMat4]) -> String {
    let mut out = String::new();
    for pose in poses {
        let values: Vec<String> = mat3x4_from_mat4(pose)
            .iter()
            .map(|&v| format_c_exp(v, 12))
            .collect();
        let _ = writeln!(out, "{}", values.join(" "));
    }
    out
}

/// Writes `poses.txt` atomically.
pub fn write_poses(path: impl AsRef<Path>, poses: &[DMat4]) -> Result<()> {
    write_atomic(path.as_ref(), poses_to_text(poses).as_bytes())
}

/// Reads `times.txt`: seconds since the sequence start, one per frame.
pub fn read_times(path: impl AsRef<Path>) -> Result<Vec<f64>> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|e| OccDataError::io(path, e))?;
    parse_times(&text, path)
}

/// Parses `times.txt` text; `path` names the file in errors.
pub fn parse_times(text: &str, path: &Path) -> Result<Vec<f64>> {
    data_lines(text, path)?
        .into_iter()
        .map(|(line, l)| parse_floats::<1>(l, line, path).map(|[t]| t))
        .collect()
}

/// Writes `times.txt` (`%e`, one per line) atomically.
pub fn write_times(path: impl AsRef<Path>, times_secs: &[f64]) -> Result<()> {
    let mut out = String::new();
    for &t in times_secs {
        let _ = writeln!(out, "{}", format_c_exp(t, 6));
    }
    write_atomic(path.as_ref(), out.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{DQuat, DVec3};

    /// Sequence 00's P2 and a plausible Tr (data-formats.md §3.5).
    fn calib() -> KittiCalib {
        let p2 = [
            718.856,
            0.0,
            607.1928,
            45.38225,
            0.0,
            718.856,
            185.2157,
            -0.1130887,
            0.0,
            0.0,
            1.0,
            0.003779761,
        ];
        let p0 = [
            718.856, 0.0, 607.1928, 0.0, 0.0, 718.856, 185.2157, 0.0, 0.0, 0.0, 1.0, 0.0,
        ];
        let rot = DMat4::from_cols_array_2d(&[
            [0.0, 0.0, 1.0, 0.0],
            [-1.0, 0.0, 0.0, 0.0],
            [0.0, -1.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ]);
        let tr = DMat4::from_translation(DVec3::new(-0.004, -0.076, -0.27)) * rot;
        KittiCalib {
            p: [p0, p0, p2, p2],
            tr: mat3x4_from_mat4(&tr),
        }
    }

    #[test]
    fn c_exponent_format() {
        assert_eq!(format_c_exp(718.856, 12), "7.188560000000e+02");
        assert_eq!(format_c_exp(0.0, 12), "0.000000000000e+00");
        assert_eq!(format_c_exp(-0.1130887, 12), "-1.130887000000e-01");
        assert_eq!(format_c_exp(1.037359e-1, 6), "1.037359e-01");
        assert_eq!(format_c_exp(1e-100, 2), "1.00e-100");
    }

    #[test]
    fn calib_round_trip_and_text_format() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("calib.txt");
        let c = calib();
        c.write(&path).expect("write");
        let text = std::fs::read_to_string(&path).expect("read");
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 5);
        assert!(
            lines[2].starts_with("P2: 7.188560000000e+02 0.000000000000e+00 6.071928000000e+02")
        );
        assert!(lines[4].starts_with("Tr: "));
        assert!(text.ends_with('\n'));
        assert_eq!(KittiCalib::read(&path).expect("read"), c);
        let k = c.intrinsics(2).expect("P2");
        assert_eq!(k[0][2], 607.1928);
        assert_eq!(c.intrinsics(4), None);
    }

    #[test]
    fn calib_parse_accepts_real_quirks() {
        // Extra keys ignored; parsing stops at an empty line.
        let c = calib();
        let text = format!(
            "{}Tr_imu_velo: 1 2 3\n\ngarbage without colon\n",
            c.to_text()
        );
        assert_eq!(
            KittiCalib::parse(&text, Path::new("calib.txt")).expect("parse"),
            c
        );
    }

    #[test]
    fn calib_errors_name_the_line() {
        let good = calib().to_text();
        let p = Path::new("/seq/00/calib.txt");
        let short = good.replacen("P1: 7.188560000000e+02 ", "P1: ", 1);
        match KittiCalib::parse(&short, p).expect_err("11 values") {
            OccDataError::Parse { line, reason, path } => {
                assert_eq!(line, 2);
                assert!(reason.contains("expected 12 numbers, found 11"), "{reason}");
                assert_eq!(path, p);
            }
            other => panic!("wrong variant {other:?}"),
        }
        let bad = good.replacen("0.000000000000e+00", "zero", 1);
        let err = KittiCalib::parse(&bad, p).expect_err("nan");
        assert!(
            err.to_string()
                .starts_with("line 1: \"zero\" is not a number"),
            "{err}"
        );
        let no_colon = good.replacen("P3:", "P3", 1);
        let err = KittiCalib::parse(&no_colon, p).expect_err("colon");
        assert!(
            matches!(err, OccDataError::Parse { line: 4, .. }),
            "{err:?}"
        );
        let missing: String = good.lines().take(4).map(|l| format!("{l}\n")).collect();
        let err = KittiCalib::parse(&missing, p).expect_err("no Tr");
        assert!(err.to_string().contains("\"Tr\""), "{err}");
        let dup = format!(
            "{}{}",
            good.lines().next().unwrap_or_default(),
            format_args!("\n{good}")
        );
        let err = KittiCalib::parse(&dup, p).expect_err("dup");
        assert!(
            matches!(err, OccDataError::Parse { line: 2, .. }),
            "{err:?}"
        );
    }

    #[test]
    fn poses_round_trip_and_velodyne_conversion() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("poses.txt");
        let poses = vec![
            DMat4::IDENTITY,
            DMat4::from_rotation_translation(
                DQuat::from_rotation_y(0.1),
                DVec3::new(0.5, -0.02, 1.3),
            ),
        ];
        write_poses(&path, &poses).expect("write");
        let back = read_poses(&path).expect("read");
        assert_eq!(back.len(), 2);
        for (a, b) in poses.iter().zip(&back) {
            assert!(a.abs_diff_eq(*b, 1e-12), "{a} vs {b}");
        }
        // Camera 0 moving forward (+z_cam) is the velodyne moving forward (+x_velo).
        let c = calib();
        let fwd = DMat4::from_translation(DVec3::new(0.0, 0.0, 2.0));
        let velo = c.velodyne_poses(&[DMat4::IDENTITY, fwd]);
        assert!(velo[0].abs_diff_eq(DMat4::IDENTITY, 1e-12));
        assert!(velo[1].abs_diff_eq(DMat4::from_translation(DVec3::new(2.0, 0.0, 0.0)), 1e-12));
    }

    #[test]
    fn poses_and_times_errors_name_the_line() {
        let p = Path::new("poses.txt");
        let line = "1 0 0 0 0 1 0 0 0 0 1 0\n";
        let text = format!("{line}{line}1 0 0 0 0 1 0 0 0 0 1\n");
        match parse_poses(&text, p).expect_err("short") {
            OccDataError::Parse { line, .. } => assert_eq!(line, 3),
            other => panic!("wrong variant {other:?}"),
        }
        let text = format!("{line}\n{line}");
        assert!(matches!(
            parse_poses(&text, p),
            Err(OccDataError::Parse { line: 2, .. })
        ));
        assert_eq!(
            parse_poses(&format!("{line}{line}\n\n"), p)
                .expect("trailing")
                .len(),
            2
        );
        let err = parse_times("0.0\n0.1 0.2\n", Path::new("times.txt")).expect_err("two");
        assert!(
            matches!(err, OccDataError::Parse { line: 2, .. }),
            "{err:?}"
        );
    }

    #[test]
    fn times_round_trip() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("times.txt");
        write_times(&path, &[0.0, 0.1037359, 10.5]).expect("write");
        let text = std::fs::read_to_string(&path).expect("read");
        assert_eq!(text, "0.000000e+00\n1.037359e-01\n1.050000e+01\n");
        assert_eq!(read_times(&path).expect("read"), vec![0.0, 0.1037359, 10.5]);
    }

    // See: "nan" and "inf" parse as f64, so a corrupted calib.txt or poses.txt was accepted.
    #[test]
    fn nan_and_inf_in_calib_and_poses_name_the_line() {
        let good = calib().to_text();
        let p = Path::new("/seq/00/calib.txt");
        for bad_value in ["nan", "inf", "-inf", "NaN", "infinity"] {
            let text = good.replacen("6.071928000000e+02", bad_value, 2);
            match KittiCalib::parse(&text, p).expect_err(bad_value) {
                OccDataError::Parse { line, reason, path } => {
                    assert_eq!(line, 1, "{reason}");
                    assert!(reason.contains("not a finite number"), "{reason}");
                    assert_eq!(path, p);
                }
                other => panic!("wrong variant {other:?}"),
            }
        }
        let p = Path::new("/seq/00/poses.txt");
        let line = "1 0 0 0 0 1 0 0 0 0 1 0\n";
        let text = format!("{line}{line}1 0 0 nan 0 1 0 0 0 0 1 0\n");
        let err = parse_poses(&text, p).expect_err("nan pose");
        assert!(
            matches!(&err, OccDataError::Parse { line: 3, path, .. } if path == p),
            "{err:?}"
        );
        assert!(err.to_string().contains("value 4 is \"nan\""), "{err}");
        let err = parse_times("0.0\ninf\n", Path::new("times.txt")).expect_err("inf time");
        assert!(
            matches!(err, OccDataError::Parse { line: 2, .. }),
            "{err:?}"
        );
    }

    #[test]
    fn degenerate_calib_and_poses_name_the_line() {
        let c = calib();
        let p = Path::new("/seq/00/calib.txt");
        // P2 with a zero focal length (a singular K).
        let mut zero_f = c;
        zero_f.p[2][0] = 0.0;
        let err = KittiCalib::parse(&zero_f.to_text(), p).expect_err("singular P2");
        assert!(
            matches!(&err, OccDataError::Parse { line: 3, reason, .. } if reason.contains("P2")),
            "{err:?}"
        );
        // All-zero Tr.
        let mut zero_tr = c;
        zero_tr.tr = [0.0; 12];
        let err = KittiCalib::parse(&zero_tr.to_text(), p).expect_err("zero Tr");
        assert!(
            matches!(&err, OccDataError::Parse { line: 5, reason, .. }
                if reason.contains("Tr is not a rotation")),
            "{err:?}"
        );
        let mut far = c;
        far.tr[3] = 1e300;
        assert!(matches!(
            KittiCalib::parse(&far.to_text(), p),
            Err(OccDataError::Parse { line: 5, .. })
        ));
        // A pose whose rotation block is scaled, and one 1e300 m away.
        let pp = Path::new("poses.txt");
        let ok = "1 0 0 0 0 1 0 0 0 0 1 0\n";
        let text = format!("{ok}2 0 0 0 0 2 0 0 0 0 2 0\n");
        let err = parse_poses(&text, pp).expect_err("scaled");
        assert!(
            matches!(&err, OccDataError::Parse { line: 2, reason, .. }
                if reason.contains("pose is not a rotation")),
            "{err:?}"
        );
        let text = format!("1 0 0 1e300 0 1 0 0 0 0 1 0\n{ok}");
        assert!(matches!(
            parse_poses(&text, pp),
            Err(OccDataError::Parse { line: 1, .. })
        ));
    }
}
