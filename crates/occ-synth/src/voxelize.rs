//! Semantic voxel labels and ray-cast visibility masks (Occ3D-nuScenes `labels.npz`,
//! data-formats.md §2.2; SemanticKITTI voxel files, §3.2).
//!
//! - [`voxelize`]: each voxel takes the class of the content that overlaps its cube (exact
//!   box/cylinder/sphere vs. cube tests, highest [`WorldClass::voxel_priority`] wins). The ground
//!   is a thin layer: in each column the voxel whose z range contains the surface height gets
//!   the ground class (driveable_surface, sidewalk, ...); voxels below it stay empty, as in real
//!   Occ3D where the driveable surface is a single layer.
//! - [`lidar_observed_mask`]: voxels traversed by LiDAR rays from the sensor up to and including
//!   the voxel of the return, accumulated over all scans given (3-D DDA, Amanatides & Woo).
//! - [`camera_observed_mask`]: voxels traversed by camera rays (every `pixel_stride`-th pixel of
//!   every camera) through the *label grid* up to and including the first occupied voxel.
//! - [`occ3d_mask_camera`]: Occ3D's `mask_camera` = camera ∧ lidar, so `mask_camera ⊆ mask_lidar`.
//!
//! Arrays are C order `[x][y][z]` (z fastest), [`VoxelGridSpec::linear_index`].

use glam::{DVec2, DVec3, Vec3};
use occ_core::classes::OCC3D_FREE;
use occ_core::{PinholeCamera, Pose, VoxelGridSpec};
use rayon::prelude::*;

use crate::classes::WorldClass;
use crate::raycast::{Primitive, Shape, Snapshot};
use crate::world::World;

/// Camera rays stop after this distance (metres).
const CAMERA_MASK_MAX_DISTANCE_M: f64 = 200.0;
/// Strict-overlap tolerance (metres): touching is not overlapping.
const OVERLAP_EPS: f32 = 1e-4;

/// Labels of the grid at `global_from_grid` at time `t` (`None` = empty / free).
pub fn voxelize(
    world: &World,
    t_secs: f64,
    global_from_grid: &Pose,
    grid: &VoxelGridSpec,
) -> Vec<Option<WorldClass>> {
    world.snapshot(t_secs).voxelize(global_from_grid, grid)
}

/// Occ3D `semantics` (0..16, 17 = free) from world labels.
pub fn occ3d_semantics(labels: &[Option<WorldClass>]) -> Vec<u8> {
    labels
        .iter()
        .map(|l| l.map_or(OCC3D_FREE, WorldClass::occ3d_id))
        .collect()
}

/// SemanticKITTI raw `.label` ids (0 = empty) from world labels.
pub fn kitti_raw_labels(labels: &[Option<WorldClass>]) -> Vec<u16> {
    labels
        .iter()
        .map(|l| l.map_or(0, WorldClass::kitti_raw_id))
        .collect()
}

/// Occ3D `mask_camera`: voxels observed by both the cameras and the LiDAR (0/1).
pub fn occ3d_mask_camera(camera_mask: &[u8], lidar_mask: &[u8]) -> Vec<u8> {
    assert_eq!(
        camera_mask.len(),
        lidar_mask.len(),
        "occ3d_mask_camera: mask sizes differ"
    );
    camera_mask
        .iter()
        .zip(lidar_mask)
        .map(|(&c, &l)| u8::from(c != 0 && l != 0))
        .collect()
}

/// A grid frame as a yaw plus translation (grids are level: z up).
#[derive(Debug, Clone, Copy)]
struct LevelFrame {
    cos: f64,
    sin: f64,
    yaw: f64,
    origin: DVec3,
}

impl LevelFrame {
    fn new(global_from_grid: &Pose) -> Self {
        let up = global_from_grid.transform_vector(DVec3::Z);
        assert!(
            up.z > 0.999,
            "voxelize: the grid frame must be level (z up within 2.5°), got up = {up}"
        );
        let yaw = global_from_grid.yaw_rad();
        Self {
            cos: yaw.cos(),
            sin: yaw.sin(),
            yaw,
            origin: global_from_grid.translation,
        }
    }

    fn global_xy(&self, x: f64, y: f64) -> DVec2 {
        DVec2::new(
            self.origin.x + self.cos * x - self.sin * y,
            self.origin.y + self.sin * x + self.cos * y,
        )
    }

    fn grid_point(&self, p: DVec3) -> DVec3 {
        let d = p - self.origin;
        DVec3::new(
            self.cos * d.x + self.sin * d.y,
            -self.sin * d.x + self.cos * d.y,
            d.z,
        )
    }
}

/// A primitive in grid coordinates with its voxel index ranges.
#[derive(Debug, Clone, Copy)]
struct GridPrim {
    shape: Shape,
    center: Vec3,
    cos: f32,
    sin: f32,
    class: WorldClass,
    i_range: (usize, usize),
    j_range: (usize, usize),
}

impl Snapshot<'_> {
    /// Labels of the grid at `global_from_grid` (see the module docs).
    pub fn voxelize(
        &self,
        global_from_grid: &Pose,
        grid: &VoxelGridSpec,
    ) -> Vec<Option<WorldClass>> {
        let frame = LevelFrame::new(global_from_grid);
        let [_, ny, nz] = grid.dims;
        let vs = grid.voxel_size_m;
        let lower = grid.lower_m;
        let upper = grid.upper_m();
        // World rectangle covered by the grid.
        let corners = [
            frame.global_xy(lower[0], lower[1]),
            frame.global_xy(upper[0], lower[1]),
            frame.global_xy(lower[0], upper[1]),
            frame.global_xy(upper[0], upper[1]),
        ];
        let lo = corners
            .iter()
            .fold(DVec2::splat(f64::MAX), |a, c| a.min(*c));
        let hi = corners
            .iter()
            .fold(DVec2::splat(f64::MIN), |a, c| a.max(*c));
        let prims = self.primitives_in_rect(lo.as_vec2(), hi.as_vec2());
        let grid_prims: Vec<GridPrim> = prims
            .iter()
            .filter_map(|p| to_grid_prim(p, &frame, grid))
            .collect();

        let mut labels = vec![None; grid.num_voxels()];
        let slice_len = ny * nz;
        labels
            .par_chunks_mut(slice_len)
            .enumerate()
            .for_each(|(i, slice)| {
                let x = lower[0] + (i as f64 + 0.5) * vs;
                // Ground layer.
                for j in 0..ny {
                    let y = lower[1] + (j as f64 + 0.5) * vs;
                    let g = frame.global_xy(x, y);
                    let zone = self.network.sample(g, false).zone;
                    let z_grid = zone.height_m() - frame.origin.z;
                    let k = ((z_grid - lower[2]) / vs).floor();
                    if k >= 0.0 && (k as usize) < nz {
                        slice[j * nz + k as usize] = Some(zone.class());
                    }
                }
                // Objects.
                let half = (vs / 2.0) as f32;
                let xc = x as f32;
                for p in &grid_prims {
                    if i < p.i_range.0 || i > p.i_range.1 {
                        continue;
                    }
                    for j in p.j_range.0..=p.j_range.1 {
                        let yc = (lower[1] + (j as f64 + 0.5) * vs) as f32;
                        let Some((z_lo, z_hi)) = column_overlap(p, xc, yc, half) else {
                            continue;
                        };
                        let k0 = ((f64::from(z_lo) - lower[2]) / vs).floor().max(0.0) as usize;
                        let k1 = ((f64::from(z_hi) - lower[2]) / vs).ceil() as i64 - 1;
                        if k1 < 0 {
                            continue;
                        }
                        let k1 = (k1 as usize).min(nz - 1);
                        for k in k0..=k1 {
                            let cell = &mut slice[j * nz + k];
                            let replace = match cell {
                                None => true,
                                Some(old) => p.class.voxel_priority() > old.voxel_priority(),
                            };
                            if replace {
                                *cell = Some(p.class);
                            }
                        }
                    }
                }
            });
        labels
    }
}

fn to_grid_prim(p: &Primitive, frame: &LevelFrame, grid: &VoxelGridSpec) -> Option<GridPrim> {
    let c = frame.grid_point(p.center.as_dvec3()).as_vec3();
    let yaw = f64::from(p.sin_yaw.atan2(p.cos_yaw)) - frame.yaw;
    let (sin, cos) = (yaw.sin() as f32, yaw.cos() as f32);
    let h = p.shape.local_half_extents();
    let ext = match p.shape {
        Shape::Box { .. } => Vec3::new(
            (cos * h.x).abs() + (sin * h.y).abs(),
            (sin * h.x).abs() + (cos * h.y).abs(),
            h.z,
        ),
        _ => h,
    };
    let vs = grid.voxel_size_m;
    let range = |a: usize| -> Option<(usize, usize)> {
        let lo = ((f64::from(c[a] - ext[a]) - grid.lower_m[a]) / vs).floor();
        let hi = ((f64::from(c[a] + ext[a]) - grid.lower_m[a]) / vs).floor();
        if hi < 0.0 || lo >= grid.dims[a] as f64 {
            return None;
        }
        Some((lo.max(0.0) as usize, (hi as usize).min(grid.dims[a] - 1)))
    };
    let i_range = range(0)?;
    let j_range = range(1)?;
    range(2)?;
    Some(GridPrim {
        shape: p.shape,
        center: c,
        cos,
        sin,
        class: p.class,
        i_range,
        j_range,
    })
}

/// The z interval of primitive `p` inside the voxel column centred at `(x, y)` with half width
/// `half`, or `None` when the column does not overlap the primitive.
#[inline]
fn column_overlap(p: &GridPrim, x: f32, y: f32, half: f32) -> Option<(f32, f32)> {
    let d = glam::Vec2::new(p.center.x - x, p.center.y - y);
    match p.shape {
        Shape::Box { half_extents_m: h } => {
            // 2-D separating axes: the square's x, y and the box's u, v.
            let u = glam::Vec2::new(p.cos, p.sin);
            let v = glam::Vec2::new(-p.sin, p.cos);
            let rx = h.x * u.x.abs() + h.y * v.x.abs();
            let ry = h.x * u.y.abs() + h.y * v.y.abs();
            if d.x.abs() >= rx + half - OVERLAP_EPS || d.y.abs() >= ry + half - OVERLAP_EPS {
                return None;
            }
            let su = half * (u.x.abs() + u.y.abs());
            let sv = half * (v.x.abs() + v.y.abs());
            if d.dot(u).abs() >= h.x + su - OVERLAP_EPS || d.dot(v).abs() >= h.y + sv - OVERLAP_EPS
            {
                return None;
            }
            Some((
                p.center.z - h.z + OVERLAP_EPS,
                p.center.z + h.z - OVERLAP_EPS,
            ))
        }
        Shape::Cylinder {
            radius_m,
            half_height_m,
        } => {
            let dx = (d.x.abs() - half).max(0.0);
            let dy = (d.y.abs() - half).max(0.0);
            if dx * dx + dy * dy >= radius_m * radius_m - OVERLAP_EPS {
                return None;
            }
            Some((
                p.center.z - half_height_m + OVERLAP_EPS,
                p.center.z + half_height_m - OVERLAP_EPS,
            ))
        }
        Shape::Sphere { radius_m } => {
            let dx = (d.x.abs() - half).max(0.0);
            let dy = (d.y.abs() - half).max(0.0);
            let r2 = radius_m * radius_m - dx * dx - dy * dy;
            if r2 <= OVERLAP_EPS {
                return None;
            }
            let dz = r2.sqrt();
            Some((p.center.z - dz + OVERLAP_EPS, p.center.z + dz - OVERLAP_EPS))
        }
    }
}

/// Visits the voxels pierced by the segment `origin + t * dir`, `t` in `[0, t_max]`, in order
/// (coordinates in voxel units relative to the grid's lower corner). `visit` gets the linear
/// index and returns `false` to stop.
fn traverse(
    grid: &VoxelGridSpec,
    origin: DVec3,
    dir: DVec3,
    t_max: f64,
    mut visit: impl FnMut(usize) -> bool,
) {
    let dims = grid.dims;
    let mut t0 = 0.0f64;
    let mut t1 = t_max;
    for a in 0..3 {
        let (o, d, n) = (origin[a], dir[a], dims[a] as f64);
        if d.abs() < 1e-12 {
            if o < 0.0 || o >= n {
                return;
            }
        } else {
            let (mut ta, mut tb) = (-o / d, (n - o) / d);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
        }
    }
    if t0 > t1 {
        return;
    }
    let p = origin + dir * t0;
    let mut idx = [0i64; 3];
    let mut step = [0i64; 3];
    let mut t_next = [f64::MAX; 3];
    let mut t_delta = [f64::MAX; 3];
    for a in 0..3 {
        idx[a] = (p[a].floor() as i64).clamp(0, dims[a] as i64 - 1);
        if dir[a] > 1e-12 {
            step[a] = 1;
            t_next[a] = ((idx[a] + 1) as f64 - origin[a]) / dir[a];
            t_delta[a] = 1.0 / dir[a];
        } else if dir[a] < -1e-12 {
            step[a] = -1;
            t_next[a] = (idx[a] as f64 - origin[a]) / dir[a];
            t_delta[a] = -1.0 / dir[a];
        }
    }
    loop {
        let linear = grid.linear_index([idx[0] as usize, idx[1] as usize, idx[2] as usize]);
        if !visit(linear) {
            return;
        }
        let a = if t_next[0] <= t_next[1] && t_next[0] <= t_next[2] {
            0
        } else if t_next[1] <= t_next[2] {
            1
        } else {
            2
        };
        if t_next[a] > t1 {
            return;
        }
        idx[a] += step[a];
        if idx[a] < 0 || idx[a] >= dims[a] as i64 {
            return;
        }
        t_next[a] += t_delta[a];
    }
}

/// Point in voxel units (relative to the grid's lower corner).
fn to_voxel_units(grid: &VoxelGridSpec, p_in_grid: DVec3) -> DVec3 {
    (p_in_grid - DVec3::from_array(grid.lower_m)) / grid.voxel_size_m
}

/// One LiDAR scan for [`lidar_observed_mask`].
#[derive(Debug, Clone, Copy)]
pub struct LidarScan<'a> {
    /// Pose of the sensor when the scan was taken.
    pub global_from_lidar: Pose,
    /// Points in the sensor frame, rows `[x, y, z, ...]` (e.g. from [`crate::cast_lidar`]).
    pub points: &'a [[f32; 5]],
}

/// Voxels traversed by the rays of `scans` up to and including the voxel of each return
/// (1 = observed), in the grid at `global_from_grid`.
pub fn lidar_observed_mask(
    grid: &VoxelGridSpec,
    global_from_grid: &Pose,
    scans: &[LidarScan<'_>],
) -> Vec<u8> {
    let grid_from_global = global_from_grid.inverse();
    let mut mask = vec![0u8; grid.num_voxels()];
    for scan in scans {
        let grid_from_lidar = grid_from_global * scan.global_from_lidar;
        let origin = to_voxel_units(grid, grid_from_lidar.translation);
        // Rays in parallel chunks, each producing the voxels it touched; merged in order.
        let touched: Vec<Vec<u32>> = scan
            .points
            .par_chunks(2048)
            .map(|chunk| {
                let mut out = Vec::new();
                for p in chunk {
                    let end = grid_from_lidar.transform_point(DVec3::new(
                        f64::from(p[0]),
                        f64::from(p[1]),
                        f64::from(p[2]),
                    ));
                    let end = to_voxel_units(grid, end);
                    traverse(grid, origin, end - origin, 1.0, |i| {
                        out.push(i as u32);
                        true
                    });
                }
                out
            })
            .collect();
        for list in touched {
            for i in list {
                mask[i as usize] = 1;
            }
        }
    }
    mask
}

/// Voxels seen by camera rays through every `pixel_stride`-th pixel of each camera
/// `(global_from_cam, intrinsics)`: each ray marks the voxels it traverses in the label grid
/// up to and including the first occupied one (1 = observed).
pub fn camera_observed_mask(
    labels: &[Option<WorldClass>],
    grid: &VoxelGridSpec,
    global_from_grid: &Pose,
    cameras: &[(Pose, PinholeCamera)],
    pixel_stride: u32,
) -> Vec<u8> {
    assert_eq!(
        labels.len(),
        grid.num_voxels(),
        "camera_observed_mask: labels do not fit the grid"
    );
    assert!(
        pixel_stride > 0,
        "camera_observed_mask: pixel_stride must be positive"
    );
    let grid_from_global = global_from_grid.inverse();
    let mut mask = vec![0u8; grid.num_voxels()];
    let max_t = CAMERA_MASK_MAX_DISTANCE_M;
    for (global_from_cam, cam) in cameras {
        let grid_from_cam = grid_from_global * *global_from_cam;
        let origin = to_voxel_units(grid, grid_from_cam.translation);
        let rows: Vec<u32> = (0..cam.height).step_by(pixel_stride as usize).collect();
        let touched: Vec<Vec<u32>> = rows
            .par_iter()
            .map(|&v| {
                let mut out = Vec::new();
                for u in (0..cam.width).step_by(pixel_stride as usize) {
                    let ray = cam
                        .ray_in_cam(f64::from(u) + 0.5, f64::from(v) + 0.5)
                        .normalize();
                    // Voxels per metre, so that the ray parameter is in metres.
                    let dir = grid_from_cam.transform_vector(ray) / grid.voxel_size_m;
                    traverse(grid, origin, dir, max_t, |i| {
                        out.push(i as u32);
                        labels[i].is_none()
                    });
                }
                out
            })
            .collect();
        for list in touched {
            for i in list {
                mask[i as usize] = 1;
            }
        }
    }
    mask
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lidar::LidarSpec;
    use crate::raycast::Material;
    use crate::rig::NuScenesRig;
    use crate::world::{Part, WorldConfig};

    #[test]
    fn a_box_of_known_pose_fills_exactly_the_expected_voxels() {
        let mut world = World::generate(&WorldConfig::empty(6));
        let t = 0.0;
        let ego = world.global_from_ego(t);
        // In the ego frame: x in [5.1, 8.3], y in [-0.9, 1.3], z in [0.3, 1.9] (faces mid-voxel).
        let center = DVec3::new(6.7, 0.2, 0.0);
        let part = Part {
            shape: Shape::Box {
                half_extents_m: Vec3::new(1.6, 1.1, 0.8),
            },
            offset_m: Vec3::new(0.0, 0.0, 1.1),
            class: WorldClass::Truck,
            material: Material::Plain,
        };
        world.add_static_object(
            WorldClass::Truck,
            [3.2, 2.2, 1.9],
            vec![part],
            ego.transform_point(center),
            ego.yaw_rad(),
        );
        let grid = VoxelGridSpec::OCC3D;
        let labels = voxelize(&world, t, &ego, &grid);
        let mut count = 0;
        for (n, l) in labels.iter().enumerate() {
            let c = grid.voxel_center(grid.unravel(n));
            let inside_x = c.x > 5.1 - 0.2 && c.x < 8.3 + 0.2;
            let inside_y = c.y > -0.9 - 0.2 && c.y < 1.3 + 0.2;
            let inside_z = c.z > 0.3 - 0.2 && c.z < 1.9 + 0.2;
            let expected = inside_x && inside_y && inside_z;
            assert_eq!(
                *l == Some(WorldClass::Truck),
                expected,
                "voxel {:?} at {c}: {l:?}",
                grid.unravel(n)
            );
            count += usize::from(expected);
        }
        // x: voxels with centres 5.0..8.2 (9), y: -1.0..1.4 (7), z: 0.2..1.8 (5).
        assert_eq!(count, 9 * 7 * 5);
    }

    #[test]
    fn ground_is_a_single_layer_in_the_voxel_containing_the_surface() {
        let world = World::generate(&WorldConfig::empty(7));
        let ego = world.global_from_ego(0.0);
        let grid = VoxelGridSpec::OCC3D;
        let labels = voxelize(&world, 0.0, &ego, &grid);
        let sem = occ3d_semantics(&labels);
        // The ego stands on the road: voxel (100, 100, 2) spans z in [-0.2, 0.2).
        assert_eq!(
            labels[grid.linear_index([100, 100, 2])],
            Some(WorldClass::DriveableSurface)
        );
        let mut per_class = [0usize; 18];
        for (n, &s) in sem.iter().enumerate() {
            per_class[usize::from(s)] += 1;
            let [_, _, k] = grid.unravel(n);
            if s != OCC3D_FREE {
                assert_eq!(k, 2, "ground-only world has class {s} at k = {k}");
            }
        }
        assert_eq!(
            per_class[..11].iter().sum::<usize>() + per_class[15] + per_class[16],
            0
        );
        assert_eq!(
            per_class[11] + per_class[12] + per_class[13] + per_class[14],
            200 * 200
        );
        assert!(
            per_class[11] > 1000 && per_class[13] > 500 && per_class[14] > 500,
            "{per_class:?}"
        );
    }

    #[test]
    fn kitti_grid_in_the_velodyne_frame_has_its_ground_at_k1() {
        let world = World::generate(&WorldConfig::empty(7));
        let rig = crate::rig::KittiRig::sequence_00();
        let global_from_velo = world.global_from_ego(0.0) * rig.ego_from_velo();
        let grid = VoxelGridSpec::KITTI;
        let labels = voxelize(&world, 0.0, &global_from_velo, &grid);
        // The road is 1.73 m below the velodyne: z = -1.73 lies in k = floor(0.27 / 0.2) = 1.
        assert_eq!(
            labels[grid.linear_index([10, 128, 1])],
            Some(WorldClass::DriveableSurface)
        );
        let raw = kitti_raw_labels(&labels);
        assert!(raw.contains(&40) && (raw.contains(&48) || raw.contains(&72)));
        for (n, &r) in raw.iter().enumerate() {
            if r != 0 {
                assert!(
                    grid.unravel(n)[2] <= 2,
                    "ground voxel at {:?}",
                    grid.unravel(n)
                );
            }
        }
    }

    #[test]
    fn masks_are_partial_and_mask_camera_is_inside_mask_lidar() {
        let world = World::generate(&WorldConfig {
            seed: 8,
            ..WorldConfig::default()
        });
        let t = 2.0;
        let ego = world.global_from_ego(t);
        let rig = NuScenesRig::nuscenes().with_image_size(400, 225);
        let grid = VoxelGridSpec::OCC3D;
        let snap = world.snapshot(t);
        let labels = snap.voxelize(&ego, &grid);
        let global_from_lidar = ego * rig.lidar.ego_from_lidar;
        let points = snap.cast_lidar(&global_from_lidar, &LidarSpec::nuscenes_lidar_top());
        let lidar = lidar_observed_mask(
            &grid,
            &ego,
            &[LidarScan {
                global_from_lidar,
                points: &points,
            }],
        );
        let cams = rig.global_from_cameras(&ego);
        let camera = camera_observed_mask(&labels, &grid, &ego, &cams, 4);
        // Labels and masks are identical for another world of the same seed on one thread.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .expect("pool");
        let again = World::generate(&WorldConfig {
            seed: 8,
            ..WorldConfig::default()
        });
        let (labels_1, lidar_1, camera_1) = pool.install(|| {
            let snap = again.snapshot(t);
            let l = snap.voxelize(&ego, &grid);
            let pts = snap.cast_lidar(&global_from_lidar, &LidarSpec::nuscenes_lidar_top());
            let lm = lidar_observed_mask(
                &grid,
                &ego,
                &[LidarScan {
                    global_from_lidar,
                    points: &pts,
                }],
            );
            let cm = camera_observed_mask(&l, &grid, &ego, &cams, 4);
            (l, lm, cm)
        });
        assert!(
            labels == labels_1 && lidar == lidar_1 && camera == camera_1,
            "not deterministic"
        );
        // Moving agents are in the labels: the same grid one second later differs.
        let later = world.snapshot(t + 1.0).voxelize(&ego, &grid);
        assert!(labels.iter().zip(&later).filter(|(a, b)| a != b).count() > 50);
        let mask_camera = occ3d_mask_camera(&camera, &lidar);
        let n = grid.num_voxels();
        let count = |m: &[u8]| m.iter().filter(|&&v| v != 0).count();
        for (name, m) in [
            ("lidar", &lidar),
            ("camera", &camera),
            ("mask_camera", &mask_camera),
        ] {
            let c = count(m);
            assert!(c > n / 50 && c < n * 9 / 10, "{name}: {c} of {n} observed");
        }
        assert!(mask_camera.iter().zip(&lidar).all(|(&c, &l)| c <= l));
        // The voxel of the LiDAR sensor's column right above the ego is observed; voxels below
        // the road are not.
        assert_eq!(lidar[grid.linear_index([100, 100, 0])], 0);
        assert_eq!(camera[grid.linear_index([100, 100, 0])], 0);
        // Some occupied voxels are observed by both, some are hidden.
        let occupied_seen = labels
            .iter()
            .zip(&mask_camera)
            .filter(|(l, m)| l.is_some() && **m != 0)
            .count();
        assert!(
            occupied_seen > 1000,
            "{occupied_seen} occupied voxels visible"
        );
    }

    #[test]
    fn dda_visits_a_straight_line_of_voxels() {
        let grid = VoxelGridSpec {
            lower_m: [0.0, 0.0, 0.0],
            voxel_size_m: 1.0,
            dims: [10, 4, 4],
        };
        let mut seen = Vec::new();
        traverse(
            &grid,
            DVec3::new(0.5, 1.5, 1.5),
            DVec3::new(6.0, 0.0, 0.0),
            1.0,
            |i| {
                seen.push(grid.unravel(i));
                true
            },
        );
        let expected: Vec<[usize; 3]> = (0..=6).map(|x| [x, 1, 1]).collect();
        assert_eq!(seen, expected);
        // A diagonal ray from outside the grid enters it and stops at its far side.
        let mut n = 0;
        traverse(
            &grid,
            DVec3::new(-2.0, 0.5, 0.5),
            DVec3::new(1.0, 0.2, 0.2),
            100.0,
            |_| {
                n += 1;
                true
            },
        );
        assert!(n >= 10, "{n} voxels");
    }
}
