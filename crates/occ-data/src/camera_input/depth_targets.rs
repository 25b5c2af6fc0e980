//! LiDAR depth targets of `GenerateForecastOccDepthTargets` (official-spec.md §4.3): points
//! projected into each augmented camera image, nearest point per pixel.

use rayon::prelude::*;

use super::NUM_CAMS;
use super::window_inputs::WindowInputs;
use crate::nuscenes::{CAMS_FORECASTOCC, LIDAR_POINT_DIM, LIDAR_TOP, NuScenes, read_lidar_points};
use crate::window::Window;
use crate::{OccDataError, Result};

/// Depth range kept in the depth targets (metres): `1.0 <= z < 45.0` (grid_config `depth`).
pub const DEPTH_RANGE_M: (f32, f32) = (1.0, 45.0);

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
    depth_map_in_range(
        points,
        lidar2img,
        post_rot,
        post_tran,
        [height, width],
        DEPTH_RANGE_M,
    )
}

/// [`depth_map`] for points of any row width (x, y, z first; KITTI's velodyne rows have 4
/// values, nuScenes' 5), keeping depths in `range` = `[min, max)` metres.
pub fn depth_map_in_range<const N: usize>(
    points: &[[f32; N]],
    lidar2img: &[[f32; 4]; 3],
    post_rot: &[[f32; 3]; 3],
    post_tran: &[f32; 3],
    size: [usize; 2],
    range: (f32, f32),
) -> Vec<f32> {
    nearest_points(points, lidar2img, post_rot, post_tran, size, range)
        .into_iter()
        .map(hit_depth)
        .collect()
}

/// A pixel's depth target from its nearest point: its depth, or 0 (empty) without one.
fn hit_depth(hit: Option<(f32, usize)>) -> f32 {
    hit.map_or(0.0, |(z, _)| z)
}

/// The projection of [`depth_map_in_range`]: per pixel (`[height, width]` row-major) the
/// nearest kept point as `(depth, index into points)`, `None` where no point lands.
pub(crate) fn nearest_points<const N: usize>(
    points: &[[f32; N]],
    lidar2img: &[[f32; 4]; 3],
    post_rot: &[[f32; 3]; 3],
    post_tran: &[f32; 3],
    [height, width]: [usize; 2],
    range: (f32, f32),
) -> Vec<Option<(f32, usize)>> {
    let mut nearest: Vec<Option<(f32, usize)>> = vec![None; height * width];
    let m = lidar2img;
    for (index, p) in points.iter().enumerate() {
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
        if !(z >= range.0 && z < range.1) {
            continue;
        }
        let cell = &mut nearest[v as usize * width + u as usize];
        if cell.is_none_or(|(d, _)| z < d) {
            *cell = Some((z, index));
        }
    }
    nearest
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
    Ok(image_from_sensor(
        &intrin.map(|row| row.map(f64::from)),
        &cam_from_lidar,
    ))
}

/// `K · camera_from_sensor` (rows of a 4x4 rigid transform), the top 3 rows, composed in f64
/// and stored in f32: the `lidar2img` that [`depth_map`] takes.
pub fn image_from_sensor(k: &[[f64; 3]; 3], cam_from_sensor: &[[f64; 4]; 4]) -> [[f32; 4]; 3] {
    [0, 1, 2].map(|r| {
        [0, 1, 2, 3].map(|c| (0..3).map(|i| k[r][i] * cam_from_sensor[i][c]).sum::<f64>() as f32)
    })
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
    for cam in 0..CAMS_FORECASTOCC.len() {
        let hits = camera_nearest_points(nusc, sample_token, &lidar.token, cam, inputs, &points)?;
        out.extend(hits.into_iter().map(hit_depth));
    }
    Ok(out)
}

/// For each pixel of camera `cam`'s (official index, [`CAMS_FORECASTOCC`]) augmented image
/// of `inputs` (frame 0), the nearest of `points` (keyframe `sample_token`'s LIDAR_TOP file
/// `lidar_token`) within [`DEPTH_RANGE_M`] ([`nearest_points`]): the projection that the
/// depth targets and the semantic targets share.
///
/// # Errors
/// A missing camera keyframe or pose.
pub(crate) fn camera_nearest_points(
    nusc: &NuScenes,
    sample_token: &str,
    lidar_token: &str,
    cam: usize,
    inputs: &WindowInputs,
    points: &[[f32; LIDAR_POINT_DIM]],
) -> Result<Vec<Option<(f32, usize)>>> {
    let camera = nusc.keyframe(sample_token, CAMS_FORECASTOCC[cam])?;
    let i = inputs.geometry_index(0, cam);
    let m = lidar2img(nusc, lidar_token, &camera.token, &inputs.intrins[i])?;
    Ok(nearest_points(
        points,
        &m,
        &inputs.post_rots[i],
        &inputs.post_trans[i],
        [inputs.height, inputs.width],
        DEPTH_RANGE_M,
    ))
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
    use occ_core::Pose;

    use super::*;
    use crate::camera_input::ImageAugConfig;
    use crate::nuscenes::testdata::{K_FRONT, SceneSpec, tiny_tables};
    use crate::nuscenes::{NuScenesTables, write_lidar_points};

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
}
