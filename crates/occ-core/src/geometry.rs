//! Rigid transforms and pinhole cameras in the nuScenes conventions (data-formats.md §1.4).
//!
//! Naming follows `<target>_from_<source>`: `ego_from_sensor * point_in_sensor = point_in_ego`.
//! Quaternions on disk are `[w, x, y, z]` (pyquaternion); [`glam::DQuat`] stores `(x, y, z, w)`,
//! so every conversion goes through [`Pose::from_nuscenes`] / [`Pose::to_nuscenes`].
//! Frames: ego x forward, y left, z up; cameras x right, y down, z forward (OpenCV).
//!
//! The `check_*` functions are the load-time sanity checks every reader applies to geometry
//! taken from a file (nuScenes `calibrated_sensor`/`ego_pose`, KITTI `calib.txt`/`poses.txt`),
//! so that a zero quaternion or a singular intrinsic matrix is an error naming the record, not
//! a NaN far downstream. They return a [`GeometryError`] that says what is wrong; the caller
//! adds the file, record and field.

use glam::{DMat3, DMat4, DQuat, DVec3};
use serde::{Deserialize, Serialize};

/// A rigid transform `target_from_source`: `p_target = rotation * p_source + translation`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Unit quaternion rotating source axes into target axes.
    pub rotation: DQuat,
    /// Origin of the source frame expressed in the target frame (metres).
    pub translation: DVec3,
}

impl Default for Pose {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Pose {
    /// The identity transform.
    pub const IDENTITY: Pose = Pose {
        rotation: DQuat::IDENTITY,
        translation: DVec3::ZERO,
    };

    /// Builds a pose from a rotation and a translation.
    pub fn new(rotation: DQuat, translation: DVec3) -> Self {
        Self {
            rotation,
            translation,
        }
    }

    /// Builds a pose from nuScenes fields: `rotation` is `[w, x, y, z]`, `translation` in metres.
    /// The quaternion is normalised (nuScenes stores values with ~1e-9 drift).
    pub fn from_nuscenes(rotation_wxyz: [f64; 4], translation: [f64; 3]) -> Self {
        let [w, x, y, z] = rotation_wxyz;
        Self {
            rotation: DQuat::from_xyzw(x, y, z, w).normalize(),
            translation: DVec3::from_array(translation),
        }
    }

    /// The nuScenes representation: (`[w, x, y, z]`, `[x, y, z]`).
    pub fn to_nuscenes(&self) -> ([f64; 4], [f64; 3]) {
        let q = self.rotation;
        ([q.w, q.x, q.y, q.z], self.translation.to_array())
    }

    /// A pose with a yaw (rotation about +z, radians) and a translation.
    pub fn from_yaw(yaw_rad: f64, translation: DVec3) -> Self {
        Self {
            rotation: DQuat::from_rotation_z(yaw_rad),
            translation,
        }
    }

    /// Builds a pose from a 4x4 homogeneous matrix whose upper-left block is a rotation.
    pub fn from_matrix(m: &DMat4) -> Self {
        let r = DMat3::from_mat4(*m);
        Self {
            rotation: DQuat::from_mat3(&r).normalize(),
            translation: m.w_axis.truncate(),
        }
    }

    /// The 4x4 homogeneous matrix `[R | t; 0 0 0 1]` (column-major glam storage).
    pub fn matrix(&self) -> DMat4 {
        DMat4::from_rotation_translation(self.rotation, self.translation)
    }

    /// The 4x4 matrix as rows, the layout of nuScenes/PyTorch dumps.
    pub fn matrix_rows(&self) -> [[f64; 4]; 4] {
        mat4_rows(&self.matrix())
    }

    /// `source_from_target`.
    pub fn inverse(&self) -> Self {
        let rotation = self.rotation.inverse();
        Self {
            rotation,
            translation: -(rotation * self.translation),
        }
    }

    /// Maps a point from the source frame into the target frame.
    pub fn transform_point(&self, point: DVec3) -> DVec3 {
        self.rotation * point + self.translation
    }

    /// Maps a direction (no translation) from the source frame into the target frame.
    pub fn transform_vector(&self, vector: DVec3) -> DVec3 {
        self.rotation * vector
    }

    /// Rotation about +z (radians) of this pose's x axis, in the target frame.
    pub fn yaw_rad(&self) -> f64 {
        let x = self.rotation * DVec3::X;
        x.y.atan2(x.x)
    }
}

/// A 4x4 matrix from its rows (the layout of nuScenes/PyTorch dumps and of the model's camera
/// geometry).
pub fn mat4_from_rows(rows: &[[f64; 4]; 4]) -> DMat4 {
    DMat4::from_cols_array_2d(rows).transpose()
}

/// The rows of a 4x4 matrix ([`mat4_from_rows`]'s inverse).
pub fn mat4_rows(m: &DMat4) -> [[f64; 4]; 4] {
    m.transpose().to_cols_array_2d()
}

/// `torch.inverse` of a float64 4x4 ([`crate::lu::lu_inverse`]): what the official code uses
/// for every transform it inverts (official-spec.md §1.5).
pub fn torch_inverse(m: &DMat4) -> DMat4 {
    mat4_from_rows(&crate::lu::lu_inverse(&mat4_rows(m)))
}

impl std::ops::Mul for Pose {
    type Output = Pose;
    /// Composition: `(a_from_b * b_from_c) = a_from_c`.
    fn mul(self, rhs: Pose) -> Pose {
        Pose {
            rotation: (self.rotation * rhs.rotation).normalize(),
            translation: self.rotation * rhs.translation + self.translation,
        }
    }
}

/// An undistorted pinhole camera (nuScenes `camera_intrinsic`, KITTI `P2[0:3, 0:3]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PinholeCamera {
    /// Focal length along image x (pixels).
    pub fx: f64,
    /// Focal length along image y (pixels).
    pub fy: f64,
    /// Principal point x (pixels).
    pub cx: f64,
    /// Principal point y (pixels).
    pub cy: f64,
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
}

/// A point projected into an image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// Column (pixels, continuous; pixel `i` covers `[i, i+1)`).
    pub u: f64,
    /// Row (pixels, continuous).
    pub v: f64,
    /// Depth along the optical axis (metres).
    pub depth_m: f64,
}

impl PinholeCamera {
    /// Builds a camera from a row-major 3x3 intrinsic matrix `[[fx,0,cx],[0,fy,cy],[0,0,1]]`.
    pub fn from_matrix(k: &[[f64; 3]; 3], width: u32, height: u32) -> Self {
        Self {
            fx: k[0][0],
            fy: k[1][1],
            cx: k[0][2],
            cy: k[1][2],
            width,
            height,
        }
    }

    /// The row-major intrinsic matrix.
    pub fn matrix(&self) -> [[f64; 3]; 3] {
        [
            [self.fx, 0.0, self.cx],
            [0.0, self.fy, self.cy],
            [0.0, 0.0, 1.0],
        ]
    }

    /// The same camera looking at an image resized by `scale` (both axes).
    pub fn scaled(&self, scale: f64) -> Self {
        Self {
            fx: self.fx * scale,
            fy: self.fy * scale,
            cx: self.cx * scale,
            cy: self.cy * scale,
            width: (f64::from(self.width) * scale).round() as u32,
            height: (f64::from(self.height) * scale).round() as u32,
        }
    }

    /// Projects a point in the camera frame. `None` when the point is not in front of the
    /// camera (`depth <= min_depth_m`). The result may lie outside the image.
    pub fn project(&self, point_in_cam: DVec3, min_depth_m: f64) -> Option<Projection> {
        if point_in_cam.z <= min_depth_m {
            return None;
        }
        Some(Projection {
            u: self.fx * point_in_cam.x / point_in_cam.z + self.cx,
            v: self.fy * point_in_cam.y / point_in_cam.z + self.cy,
            depth_m: point_in_cam.z,
        })
    }

    /// Whether a projection falls inside the image.
    pub fn contains(&self, p: &Projection) -> bool {
        p.u >= 0.0 && p.v >= 0.0 && p.u < f64::from(self.width) && p.v < f64::from(self.height)
    }

    /// The (unnormalised, z = 1) ray direction through pixel coordinates `(u, v)` in the camera
    /// frame.
    pub fn ray_in_cam(&self, u: f64, v: f64) -> DVec3 {
        DVec3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }
}

/// Largest `|‖q‖ − 1|` accepted for a quaternion read from a file (real nuScenes values are
/// unit to ~1e-9; [`Pose::from_nuscenes`] normalises the rest).
pub const UNIT_QUATERNION_TOLERANCE: f64 = 1e-3;

/// Largest `|R·Rᵀ − I|` entry (and `|det R − 1|`) accepted for a rotation matrix read from a
/// file (KITTI prints 6-12 significant digits).
pub const ROTATION_TOLERANCE: f64 = 1e-3;

/// Largest translation norm accepted from a file, in metres: far beyond any map (nuScenes
/// global coordinates stay below ~3 km), small enough that `1e300` or an uninitialised value
/// is caught.
pub const MAX_TRANSLATION_M: f64 = 1e6;

/// What is wrong with a quaternion, translation, rotation or intrinsic matrix read from a file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GeometryError {
    /// Element `index` (row-major for matrices) is NaN or infinite.
    NonFinite {
        /// Position of the first bad element.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// A quaternion whose norm is not 1 within [`UNIT_QUATERNION_TOLERANCE`].
    NotUnitQuaternion {
        /// Its norm.
        norm: f64,
    },
    /// A translation longer than [`MAX_TRANSLATION_M`].
    TranslationTooLarge {
        /// Its norm (metres).
        norm: f64,
    },
    /// A 3x3 block that is not a rotation within [`ROTATION_TOLERANCE`].
    NotRotation {
        /// Largest `|R·Rᵀ − I|` entry.
        deviation: f64,
        /// Its determinant.
        det: f64,
    },
    /// An intrinsic matrix that is not `[[fx, s, cx], [0, fy, cy], [0, 0, 1]]` with
    /// `fx, fy > 0`.
    BadIntrinsics {
        /// What is wrong.
        reason: &'static str,
    },
}

impl std::fmt::Display for GeometryError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::NonFinite { index, value } => {
                write!(f, "element {index} is {value}, not a finite number")
            }
            Self::NotUnitQuaternion { norm } => write!(
                f,
                "is not a unit quaternion (norm {}, tolerance {UNIT_QUATERNION_TOLERANCE})",
                Num(*norm)
            ),
            Self::TranslationTooLarge { norm } => write!(
                f,
                "is {} m from the origin, more than the {} m accepted",
                Num(*norm),
                Num(MAX_TRANSLATION_M)
            ),
            Self::NotRotation { deviation, det } => write!(
                f,
                "is not a rotation matrix (|R·Rᵀ − I| up to {}, det {}, tolerance \
                 {ROTATION_TOLERANCE})",
                Num(*deviation),
                Num(*det)
            ),
            Self::BadIntrinsics { reason } => {
                write!(f, "is not a pinhole intrinsic matrix: {reason}")
            }
        }
    }
}

impl std::error::Error for GeometryError {}

/// A number for messages: in exponent form when very large or very small (`1e300`, not 301
/// digits), as written otherwise.
struct Num(f64);

impl std::fmt::Display for Num {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let v = self.0;
        if v.is_finite() && v != 0.0 && !(1e-4..1e7).contains(&v.abs()) {
            write!(f, "{v:e}")
        } else {
            write!(f, "{v}")
        }
    }
}

/// The Euclidean norm of finite `values` without overflow or underflow of the squares (scaled by
/// the largest magnitude), so a `1e300` entry gives `1e300`, not infinity.
fn norm(values: &[f64]) -> f64 {
    let scale = values.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if scale == 0.0 {
        return 0.0;
    }
    scale
        * values
            .iter()
            .map(|v| (v / scale).powi(2))
            .sum::<f64>()
            .sqrt()
}

/// Fails on the first NaN or infinite value.
///
/// # Errors
/// [`GeometryError::NonFinite`] naming its position.
pub fn check_finite(values: &[f64]) -> Result<(), GeometryError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(index) => Err(GeometryError::NonFinite {
            index,
            value: values[index],
        }),
    }
}

/// A `[w, x, y, z]` quaternion from a file: finite and of norm 1 within
/// [`UNIT_QUATERNION_TOLERANCE`] (so `[0, 0, 0, 0]` is rejected rather than normalised to NaN).
///
/// # Errors
/// [`GeometryError::NonFinite`] or [`GeometryError::NotUnitQuaternion`].
pub fn check_unit_quaternion(wxyz: [f64; 4]) -> Result<(), GeometryError> {
    check_finite(&wxyz)?;
    let norm = norm(&wxyz);
    if (norm - 1.0).abs() > UNIT_QUATERNION_TOLERANCE {
        return Err(GeometryError::NotUnitQuaternion { norm });
    }
    Ok(())
}

/// A translation from a file: finite and within [`MAX_TRANSLATION_M`] of the origin.
///
/// # Errors
/// [`GeometryError::NonFinite`] or [`GeometryError::TranslationTooLarge`].
pub fn check_translation(t: [f64; 3]) -> Result<(), GeometryError> {
    check_finite(&t)?;
    let norm = norm(&t);
    if norm > MAX_TRANSLATION_M {
        return Err(GeometryError::TranslationTooLarge { norm });
    }
    Ok(())
}

/// A row-major 3x3 rotation from a file: finite, `R·Rᵀ = I` and `det R = 1` within
/// [`ROTATION_TOLERANCE`].
///
/// # Errors
/// [`GeometryError::NonFinite`] or [`GeometryError::NotRotation`].
pub fn check_rotation(r: &[[f64; 3]; 3]) -> Result<(), GeometryError> {
    check_finite(r.as_flattened())?;
    let m = DMat3::from_cols_array_2d(r).transpose();
    let det = m.determinant();
    let rrt = m * m.transpose();
    let deviation = (0..3)
        .flat_map(|c| (0..3).map(move |row| (c, row)))
        .map(|(c, row)| {
            let want = if c == row { 1.0 } else { 0.0 };
            (rrt.col(c)[row] - want).abs()
        })
        .fold(0.0, f64::max);
    if deviation > ROTATION_TOLERANCE || (det - 1.0).abs() > ROTATION_TOLERANCE {
        return Err(GeometryError::NotRotation { deviation, det });
    }
    Ok(())
}

/// A row-major 3x3 camera intrinsic matrix from a file: finite, last row `[0, 0, 1]`, no
/// `K[1][0]` term, and positive focal lengths (so it is invertible; skew is allowed).
///
/// # Errors
/// [`GeometryError::NonFinite`] or [`GeometryError::BadIntrinsics`].
pub fn check_intrinsics(k: &[[f64; 3]; 3]) -> Result<(), GeometryError> {
    check_finite(k.as_flattened())?;
    if k[2] != [0.0, 0.0, 1.0] {
        return Err(GeometryError::BadIntrinsics {
            reason: "the last row is not [0, 0, 1]",
        });
    }
    if k[1][0] != 0.0 {
        return Err(GeometryError::BadIntrinsics {
            reason: "K[1][0] is not 0",
        });
    }
    if !(k[0][0] > 0.0 && k[1][1] > 0.0) {
        return Err(GeometryError::BadIntrinsics {
            reason: "the focal lengths fx = K[0][0] and fy = K[1][1] must be positive \
                     (the matrix is singular or mirrored)",
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const EPS: f64 = 1e-9;

    /// The real CAM_FRONT calibration quoted in data-formats.md §1.2.
    fn cam_front() -> Pose {
        Pose::from_nuscenes(
            [
                0.4998015430569128,
                -0.5030316162024876,
                0.4997798114386805,
                -0.49737083824542755,
            ],
            [1.70079118954, 0.0159456324149, 1.51095763913],
        )
    }

    #[test]
    fn real_cam_front_looks_forward_with_image_down_as_ego_down() {
        let ego_from_cam = cam_front();
        let optical_axis = ego_from_cam.transform_vector(DVec3::Z);
        let image_down = ego_from_cam.transform_vector(DVec3::Y);
        let image_right = ego_from_cam.transform_vector(DVec3::X);
        assert!(optical_axis.x > 0.99, "optical axis {optical_axis}");
        assert!(image_down.z < -0.99, "image down {image_down}");
        assert!(
            image_right.y < -0.99,
            "image right should be ego -y: {image_right}"
        );
    }

    #[test]
    fn inverse_and_composition_round_trip() {
        let a = cam_front();
        let b = Pose::from_yaw(0.7, DVec3::new(10.0, -3.0, 0.0));
        let p = DVec3::new(1.0, 2.0, 3.0);
        let q = (b * a).transform_point(p);
        assert!((q - b.transform_point(a.transform_point(p))).length() < EPS);
        assert!(((a.inverse() * a).transform_point(p) - p).length() < EPS);
        let m = (b * a).matrix();
        assert!((m.transform_point3(p) - q).length() < EPS);
        let back = Pose::from_matrix(&m);
        assert!((back.transform_point(p) - q).length() < EPS);
    }

    #[test]
    fn nuscenes_quaternion_order_round_trips() {
        let (q, t) = cam_front().to_nuscenes();
        assert!((q[0] - 0.4998015430569128).abs() < 1e-6, "w first: {q:?}");
        assert!((t[2] - 1.51095763913).abs() < EPS);
    }

    #[test]
    fn point_ahead_projects_to_principal_point() {
        let k = [
            [1266.417, 0.0, 816.267],
            [0.0, 1266.417, 491.507],
            [0.0, 0.0, 1.0],
        ];
        let cam = PinholeCamera::from_matrix(&k, 1600, 900);
        let ego_from_cam = cam_front();
        // A point 20 m straight ahead along the optical axis.
        let point_in_ego = ego_from_cam.transform_point(DVec3::new(0.0, 0.0, 20.0));
        let point_in_cam = ego_from_cam.inverse().transform_point(point_in_ego);
        let p = cam.project(point_in_cam, 0.0).expect("in front");
        assert!((p.u - 816.267).abs() < 1e-6 && (p.v - 491.507).abs() < 1e-6);
        assert!((p.depth_m - 20.0).abs() < 1e-9);
        // One metre to the camera's right at 10 m depth lands fx/10 pixels right of centre.
        let p = cam
            .project(DVec3::new(1.0, 0.0, 10.0), 0.0)
            .expect("in front");
        assert!((p.u - (816.267 + 126.6417)).abs() < 1e-6);
        assert!(cam.project(DVec3::new(0.0, 0.0, -1.0), 0.0).is_none());
    }

    #[test]
    fn zero_and_non_unit_quaternions_are_rejected() {
        assert!(check_unit_quaternion(cam_front().to_nuscenes().0).is_ok());
        assert!(check_unit_quaternion([1.0, 0.0, 0.0, 1e-4]).is_ok());
        assert_eq!(
            check_unit_quaternion([0.0; 4]),
            Err(GeometryError::NotUnitQuaternion { norm: 0.0 })
        );
        assert!(matches!(
            check_unit_quaternion([0.5, 0.5, 0.5, 0.52]),
            Err(GeometryError::NotUnitQuaternion { .. })
        ));
        let err = check_unit_quaternion([1.0, f64::NAN, 0.0, 0.0]).expect_err("nan");
        assert!(
            matches!(err, GeometryError::NonFinite { index: 1, .. }),
            "{err}"
        );
        assert!(err.to_string().contains("element 1 is NaN"), "{err}");
    }

    #[test]
    fn absurd_translations_are_rejected() {
        assert!(check_translation([1.7, 0.0, 1.5]).is_ok());
        assert!(check_translation([-9.9e5, 0.0, 0.0]).is_ok());
        let err = check_translation([1e300, 0.0, 0.0]).expect_err("far");
        assert!(
            matches!(err, GeometryError::TranslationTooLarge { .. }),
            "{err}"
        );
        assert!(matches!(
            check_translation([0.0, f64::INFINITY, 0.0]),
            Err(GeometryError::NonFinite { index: 1, .. })
        ));
        // 1e200 squared overflows: the norm is scaled, so the message shows the real distance
        let err = check_translation([1e200, 1e200, 0.0]).expect_err("far");
        assert_eq!(
            err,
            GeometryError::TranslationTooLarge {
                norm: 1e200 * 2f64.sqrt()
            }
        );
        assert_eq!(
            check_translation([1e300, 0.0, 0.0])
                .expect_err("far")
                .to_string(),
            "is 1e300 m from the origin, more than the 1000000 m accepted"
        );
        // tiny components do not underflow to a zero norm either
        assert!(check_unit_quaternion([1e-200, 0.0, 0.0, 0.0]).is_err());
        assert!(
            check_unit_quaternion([1e300, 0.0, 0.0, 0.0])
                .expect_err("huge")
                .to_string()
                .contains("norm 1e300,"),
        );
    }

    #[test]
    fn rotations_must_be_orthonormal_with_det_one() {
        let r = cam_front().matrix_rows();
        let r3 = [0, 1, 2].map(|i| [r[i][0], r[i][1], r[i][2]]);
        assert!(check_rotation(&r3).is_ok());
        let identity = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(check_rotation(&identity).is_ok());
        let mirrored = [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(matches!(
            check_rotation(&mirrored),
            Err(GeometryError::NotRotation { .. })
        ));
        let scaled = [[2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(check_rotation(&scaled).is_err());
        assert!(check_rotation(&[[0.0; 3]; 3]).is_err());
    }

    #[test]
    fn zero_singular_and_non_finite_intrinsics_are_rejected() {
        let k = [
            [1266.417, 0.0, 816.267],
            [0.0, 1266.417, 491.507],
            [0.0, 0.0, 1.0],
        ];
        assert!(check_intrinsics(&k).is_ok());
        for bad in [
            [[0.0; 3]; 3],
            [[0.0, 0.0, 816.0], [0.0, 1266.0, 491.0], [0.0, 0.0, 1.0]],
            [[1266.0, 0.0, 816.0], [0.0, -1266.0, 491.0], [0.0, 0.0, 1.0]],
            [[1266.0, 0.0, 816.0], [0.0, 1266.0, 491.0], [0.0, 0.0, 2.0]],
            [[1266.0, 0.0, 816.0], [3.0, 1266.0, 491.0], [0.0, 0.0, 1.0]],
        ] {
            let err = check_intrinsics(&bad).expect_err("bad K");
            assert!(
                matches!(err, GeometryError::BadIntrinsics { .. }),
                "{bad:?}: {err}"
            );
        }
        let mut nan = k;
        nan[0][2] = f64::NAN;
        assert_eq!(
            check_intrinsics(&nan)
                .map_err(|e| matches!(e, GeometryError::NonFinite { index: 2, .. })),
            Err(true)
        );
    }

    #[test]
    fn torch_inverse_undoes_a_pose_and_rows_round_trip() {
        let p = Pose::from_nuscenes([0.9, 0.1, -0.3, 0.2], [4.0, -2.0, 1.5]);
        let m = p.matrix();
        let back = torch_inverse(&m) * m;
        assert!(back.abs_diff_eq(DMat4::IDENTITY, 1e-12), "{back}");
        assert!(torch_inverse(&m).abs_diff_eq(p.inverse().matrix(), 1e-12));
        let rows = mat4_rows(&m);
        assert_eq!(rows[0][3], 4.0, "row-major: translation in the last column");
        assert_eq!(mat4_from_rows(&rows), m);
    }
}
