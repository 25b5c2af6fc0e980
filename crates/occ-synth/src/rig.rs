//! Sensor rigs: the nuScenes rig (6 cameras + LIDAR_TOP; data-formats.md §1.2, §1.4) and the
//! KITTI odometry rig (image_2 + velodyne, calib.txt of sequence 00; §3.5-3.6).
//!
//! nuScenes: CAM_FRONT intrinsics/extrinsics and LIDAR_TOP extrinsics are the real values
//! quoted in data-formats.md §1.2. The other five cameras use nuScenes-like values (a typical
//! n015 calibration: yaws ≈ ±55°, ±110°, 180°; CAM_BACK with its wide fx ≈ 809) built as a yaw
//! about ego z times the OpenCV camera base rotation; they are plausible, not a real vehicle's.
//! All poses are `ego_from_sensor` (sensor -> ego, the calibrated_sensor convention).
//!
//! KITTI: `P0..P3` and `Tr` (velodyne -> rectified camera 0) are sequence 00's calib.txt. The
//! velodyne is 1.73 m above the ground; the synthetic world's ego frame for KITTI is the ground
//! point below the velodyne, axes = velodyne axes (x forward, y left, z up).

use glam::{DMat3, DMat4, DQuat, DVec3, DVec4};
use occ_core::{PinholeCamera, Pose};

use crate::noise::{mix64, unit_f32};

/// nuScenes full image size.
pub const NUSCENES_IMAGE_SIZE: [u32; 2] = [1600, 900];

/// A camera of a rig.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSensor {
    /// Channel name (e.g. `CAM_FRONT`).
    pub channel: String,
    /// Sensor -> ego (OpenCV camera axes).
    pub ego_from_cam: Pose,
    /// Intrinsics and image size.
    pub intrinsics: PinholeCamera,
}

/// A LiDAR of a rig.
#[derive(Debug, Clone, PartialEq)]
pub struct LidarSensor {
    /// Channel name (e.g. `LIDAR_TOP`).
    pub channel: String,
    /// Sensor -> ego.
    pub ego_from_lidar: Pose,
}

/// The nuScenes sensor rig.
#[derive(Debug, Clone, PartialEq)]
pub struct NuScenesRig {
    /// The six cameras in [`occ_data::nuscenes::CAMS_MMDET3D`] order (the mmdet3d / Occ3D converter order,
    /// data-formats.md §1.1).
    pub cameras: Vec<CameraSensor>,
    /// LIDAR_TOP.
    pub lidar: LidarSensor,
}

/// The rotation `ego_from_cam` of an OpenCV camera whose optical axis has yaw `yaw_rad` in the
/// ego frame (image right = ego -y and image down = ego -z at yaw 0).
pub fn camera_rotation_from_yaw(yaw_rad: f64) -> DQuat {
    let base = DMat3::from_cols(
        DVec3::new(0.0, -1.0, 0.0),
        DVec3::new(0.0, 0.0, -1.0),
        DVec3::X,
    );
    (DQuat::from_rotation_z(yaw_rad) * DQuat::from_mat3(&base)).normalize()
}

/// `cam` looking at an image resized to `width` x `height` (independent x/y scales; the
/// principal point follows the pixel-edge convention `c' = c * new / old`).
pub fn resize_intrinsics(cam: &PinholeCamera, width: u32, height: u32) -> PinholeCamera {
    assert!(
        width > 0 && height > 0,
        "resize_intrinsics: empty image {width}x{height}"
    );
    let sx = f64::from(width) / f64::from(cam.width);
    let sy = f64::from(height) / f64::from(cam.height);
    PinholeCamera {
        fx: cam.fx * sx,
        fy: cam.fy * sy,
        cx: cam.cx * sx,
        cy: cam.cy * sy,
        width,
        height,
    }
}

impl NuScenesRig {
    /// The rig at full resolution (1600 x 900).
    pub fn nuscenes() -> Self {
        let [w, h] = NUSCENES_IMAGE_SIZE;
        let k = |fx: f64, cx: f64, cy: f64| PinholeCamera {
            fx,
            fy: fx,
            cx,
            cy,
            width: w,
            height: h,
        };
        let front = CameraSensor {
            channel: "CAM_FRONT".into(),
            ego_from_cam: Pose::from_nuscenes(
                [
                    0.4998015430569128,
                    -0.5030316162024876,
                    0.4997798114386805,
                    -0.49737083824542755,
                ],
                [1.70079118954, 0.0159456324149, 1.51095763913],
            ),
            intrinsics: k(1266.417203046554, 816.2670197447984, 491.50706579294757),
        };
        let synth = |channel: &str, yaw_deg: f64, t: [f64; 3], cam: PinholeCamera| CameraSensor {
            channel: channel.into(),
            ego_from_cam: Pose::new(
                camera_rotation_from_yaw(yaw_deg.to_radians()),
                DVec3::from_array(t),
            ),
            intrinsics: cam,
        };
        let cameras = vec![
            front,
            synth(
                "CAM_FRONT_RIGHT",
                -55.0,
                [1.5508, -0.4934, 1.4957],
                k(1260.85, 807.97, 495.33),
            ),
            synth(
                "CAM_FRONT_LEFT",
                55.0,
                [1.5239, 0.4946, 1.5093],
                k(1272.60, 826.62, 479.75),
            ),
            synth(
                "CAM_BACK",
                180.0,
                [0.0283, 0.0035, 1.5791],
                k(809.22, 829.22, 481.78),
            ),
            synth(
                "CAM_BACK_LEFT",
                110.0,
                [1.0357, 0.4848, 1.5910],
                k(1256.74, 792.11, 492.78),
            ),
            synth(
                "CAM_BACK_RIGHT",
                -110.0,
                [1.0149, -0.4806, 1.5624],
                k(1259.51, 807.25, 501.20),
            ),
        ];
        let lidar = LidarSensor {
            channel: "LIDAR_TOP".into(),
            ego_from_lidar: Pose::from_nuscenes(
                [
                    0.7077955119163518,
                    -0.006492242056004365,
                    0.010646214713995808,
                    -0.7063073142877817,
                ],
                [0.943713, 0.0, 1.84023],
            ),
        };
        Self { cameras, lidar }
    }

    /// The same rig with every camera's intrinsics scaled to `width` x `height` images.
    pub fn with_image_size(mut self, width: u32, height: u32) -> Self {
        for c in &mut self.cameras {
            c.intrinsics = resize_intrinsics(&c.intrinsics, width, height);
        }
        self
    }

    /// The same rig as one car's calibration has it: each camera mounted off its nominal pose
    /// by a rotation about each of its own axes, uniform in `±max_deg`, and a translation of
    /// up to 1 cm per axis, all derived from `seed` (real calibrations differ from the
    /// drawing by about a degree, which gives the cameras pitch and roll).
    pub fn with_mounting_deviations(mut self, seed: u64, max_deg: f64) -> Self {
        let uniform = |k: u64| f64::from(unit_f32(mix64(seed ^ mix64(k)))) * 2.0 - 1.0;
        for (i, c) in self.cameras.iter_mut().enumerate() {
            let k = 8 * i as u64;
            let r = max_deg.to_radians();
            let off = DQuat::from_euler(
                glam::EulerRot::XYZ,
                r * uniform(k),
                r * uniform(k + 1),
                r * uniform(k + 2),
            );
            c.ego_from_cam.rotation = (c.ego_from_cam.rotation * off).normalize();
            c.ego_from_cam.translation +=
                0.01 * DVec3::new(uniform(k + 3), uniform(k + 4), uniform(k + 5));
        }
        self
    }

    /// The camera of `channel`, if any.
    pub fn camera(&self, channel: &str) -> Option<&CameraSensor> {
        self.cameras.iter().find(|c| c.channel == channel)
    }

    /// `(global_from_cam, intrinsics)` of every camera for an ego at `global_from_ego`.
    pub fn global_from_cameras(&self, global_from_ego: &Pose) -> Vec<(Pose, PinholeCamera)> {
        self.cameras
            .iter()
            .map(|c| (*global_from_ego * c.ego_from_cam, c.intrinsics))
            .collect()
    }
}

/// The KITTI odometry rig (sequence 00 calibration).
#[derive(Debug, Clone, PartialEq)]
pub struct KittiRig {
    /// Left colour camera `image_2` (`P2[0:3, 0:3]`, 1241 x 376).
    pub image_2: PinholeCamera,
    /// `P0..P3` rows of calib.txt (3 x 4, row-major).
    pub projections: [[[f64; 4]; 3]; 4],
    /// `Tr` row of calib.txt: velodyne -> rectified camera 0 (3 x 4, row-major).
    pub tr_velo_to_cam0: [[f64; 4]; 3],
    /// Height of the velodyne above the ground (metres).
    pub velodyne_height_m: f64,
}

impl KittiRig {
    /// Sequence 00 (also 01, 02, 13-21): fx = fy = 718.856, image 1241 x 376.
    pub fn sequence_00() -> Self {
        let (f, cx, cy) = (718.856, 607.1928, 185.2157);
        let p = |t: [f64; 3]| {
            [
                [f, 0.0, cx, t[0]],
                [0.0, f, cy, t[1]],
                [0.0, 0.0, 1.0, t[2]],
            ]
        };
        Self {
            image_2: PinholeCamera {
                fx: f,
                fy: f,
                cx,
                cy,
                width: 1241,
                height: 376,
            },
            projections: [
                p([0.0, 0.0, 0.0]),
                p([-386.1448, 0.0, 0.0]),
                p([45.38225, -0.1130887, 0.003779761]),
                p([-337.2877, 2.369057, 0.004915215]),
            ],
            tr_velo_to_cam0: [
                [
                    4.276802385584e-04,
                    -9.999672484946e-01,
                    -8.084491683471e-03,
                    -1.198459927713e-02,
                ],
                [
                    -7.210626507497e-03,
                    8.081198471645e-03,
                    -9.999413164504e-01,
                    -5.403984729748e-02,
                ],
                [
                    9.999738645903e-01,
                    4.859485810390e-04,
                    -7.206933692422e-03,
                    -2.921968648686e-01,
                ],
            ],
            velodyne_height_m: 1.73,
        }
    }

    /// `Tr` padded to 4 x 4 (column-major glam matrix).
    pub fn tr_matrix(&self) -> DMat4 {
        let r = &self.tr_velo_to_cam0;
        DMat4::from_cols(
            DVec4::new(r[0][0], r[1][0], r[2][0], 0.0),
            DVec4::new(r[0][1], r[1][1], r[2][1], 0.0),
            DVec4::new(r[0][2], r[1][2], r[2][2], 0.0),
            DVec4::new(r[0][3], r[1][3], r[2][3], 1.0),
        )
    }

    /// Rectified camera 0 <- velodyne, as a rigid pose (the nearest rotation to `Tr`'s 3 x 3).
    pub fn cam0_from_velo(&self) -> Pose {
        Pose::from_matrix(&self.tr_matrix())
    }

    /// Camera 2 <- camera 0: the translation `K^-1 * P2[:, 3]` of the rectified rig.
    pub fn cam2_from_cam0(&self) -> Pose {
        let p2 = &self.projections[2];
        let (f, cx, cy) = (p2[0][0], p2[0][2], p2[1][2]);
        let tz = p2[2][3];
        let t = DVec3::new((p2[0][3] - cx * tz) / f, (p2[1][3] - cy * tz) / f, tz);
        Pose::new(DQuat::IDENTITY, t)
    }

    /// Velodyne -> ego (ego = ground point below the velodyne, same axes).
    pub fn ego_from_velo(&self) -> Pose {
        Pose::new(
            DQuat::IDENTITY,
            DVec3::new(0.0, 0.0, self.velodyne_height_m),
        )
    }

    /// Camera 0 -> ego.
    pub fn ego_from_cam0(&self) -> Pose {
        self.ego_from_velo() * self.cam0_from_velo().inverse()
    }

    /// Camera 2 (image_2) -> ego.
    pub fn ego_from_cam2(&self) -> Pose {
        self.ego_from_cam0() * self.cam2_from_cam0().inverse()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nuscenes_cameras_look_where_their_names_say() {
        let rig = NuScenesRig::nuscenes();
        let names: Vec<&str> = rig.cameras.iter().map(|c| c.channel.as_str()).collect();
        assert_eq!(names, occ_data::nuscenes::CAMS_MMDET3D);
        let expected_yaw = [0.0, -55.0, 55.0, 180.0, 110.0, -110.0f64];
        for (c, yaw) in rig.cameras.iter().zip(expected_yaw) {
            let axis = c.ego_from_cam.transform_vector(DVec3::Z);
            let got = axis.y.atan2(axis.x).to_degrees();
            let diff = (got - yaw + 540.0).rem_euclid(360.0) - 180.0;
            assert!(diff.abs() < 1.5, "{}: optical axis yaw {got}", c.channel);
            let down = c.ego_from_cam.transform_vector(DVec3::Y);
            assert!(down.z < -0.99, "{}: image down is not ego down", c.channel);
            assert_eq!((c.intrinsics.width, c.intrinsics.height), (1600, 900));
        }
        let back = rig.camera("CAM_BACK").expect("CAM_BACK");
        assert!((back.intrinsics.fx - 809.22).abs() < 0.01);
        // LIDAR_TOP: x right, y forward.
        let l = rig.lidar.ego_from_lidar;
        assert!(l.transform_vector(DVec3::Y).x > 0.99 && l.transform_vector(DVec3::X).y < -0.99);
        assert!((l.translation - DVec3::new(0.943713, 0.0, 1.84023)).length() < 1e-12);
    }

    #[test]
    fn resized_intrinsics_scale_both_axes() {
        let rig = NuScenesRig::nuscenes().with_image_size(400, 225);
        let f = &rig.cameras[0].intrinsics;
        assert_eq!((f.width, f.height), (400, 225));
        assert!((f.fx - 1266.417203046554 / 4.0).abs() < 1e-9);
        assert!((f.cy - 491.50706579294757 / 4.0).abs() < 1e-9);
        // A point projects to the same relative image position before and after.
        let full = NuScenesRig::nuscenes().cameras[0].intrinsics;
        let p = DVec3::new(1.0, -0.5, 10.0);
        let a = full.project(p, 0.0).expect("front");
        let b = f.project(p, 0.0).expect("front");
        assert!(
            (a.u / 1600.0 - b.u / 400.0).abs() < 1e-12 && (a.v / 900.0 - b.v / 225.0).abs() < 1e-12
        );
    }

    #[test]
    fn kitti_rig_matches_calib_txt_geometry() {
        let rig = KittiRig::sequence_00();
        assert_eq!((rig.image_2.width, rig.image_2.height), (1241, 376));
        // Camera 0 sits ~0.27 m in front of and ~0.08 m below the velodyne, looking forward.
        let ego_from_cam0 = rig.ego_from_cam0();
        let c0 = ego_from_cam0.translation;
        assert!(
            (c0.x - 0.27).abs() < 0.03 && (c0.z - (1.73 - 0.054)).abs() < 0.01,
            "cam0 at {c0}"
        );
        assert!(ego_from_cam0.transform_vector(DVec3::Z).x > 0.999);
        assert!(ego_from_cam0.transform_vector(DVec3::Y).z < -0.999);
        // Camera 2 is ~6 cm left of camera 0.
        let c2 = rig.ego_from_cam2().translation;
        assert!(
            ((c2 - c0).y - 0.06).abs() < 0.005,
            "cam2 - cam0 = {}",
            c2 - c0
        );
        // P2 = K [I | t]: projecting with the pose reproduces P2's projection of a point.
        let p_cam0 = DVec3::new(1.0, 0.5, 12.0);
        let p2 = &rig.projections[2];
        let h = [0, 1, 2]
            .map(|r| p2[r][0] * p_cam0.x + p2[r][1] * p_cam0.y + p2[r][2] * p_cam0.z + p2[r][3]);
        let via_pose = rig
            .image_2
            .project(rig.cam2_from_cam0().transform_point(p_cam0), 0.0)
            .expect("ahead");
        assert!((h[0] / h[2] - via_pose.u).abs() < 1e-6 && (h[1] / h[2] - via_pose.v).abs() < 1e-6);
        // Tr's translation survives the pose round trip.
        let tr = rig.cam0_from_velo();
        assert!((tr.translation.z - -2.921968648686e-01).abs() < 1e-12);
    }
}
