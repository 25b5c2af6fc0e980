//! Spinning LiDAR by ray casting: one ray per (beam, azimuth step), points in the sensor frame
//! as nuScenes `.pcd.bin` rows `x, y, z, intensity, ring` (data-formats.md §1.5). The
//! nuScenes preset models the 32-beam LIDAR_TOP (HDL-32E-like, +10.67° to -30.67°), the KITTI
//! preset a 64-beam HDL-64E-like velodyne (+2° to -24.33°). The scan is instantaneous (no
//! motion distortion); range noise and intensity jitter are hashes of the ray, never a shared
//! RNG, so scans are deterministic for any thread count.

use glam::{Mat3, Vec3};
use occ_core::Pose;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::classes::WorldClass;
use crate::noise::{hash3, unit_f32};
use crate::raycast::{Snapshot, Surface};
use crate::road::Marking;
use crate::world::World;

/// A spinning LiDAR.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LidarSpec {
    /// Elevation of each beam above the sensor's xy plane (degrees); the ring index of a point
    /// is the index of its beam here.
    pub elevations_deg: Vec<f32>,
    /// Azimuth steps per revolution.
    pub num_azimuth_steps: usize,
    /// Returns closer than this are dropped (metres).
    pub min_range_m: f32,
    /// Maximum range (metres).
    pub max_range_m: f32,
    /// Standard deviation of the range noise (metres).
    pub range_noise_m: f32,
    /// Full-scale intensity (255 for nuScenes, 1 for KITTI remission).
    pub intensity_scale: f32,
}

impl LidarSpec {
    /// nuScenes LIDAR_TOP: 32 beams evenly from -30.67° (ring 0) to +10.67° (ring 31),
    /// 1084 azimuth steps (~0.33°), 70 m, intensity 0..255.
    pub fn nuscenes_lidar_top() -> Self {
        let n = 32;
        let (lo, hi) = (-30.67f32, 10.67f32);
        Self {
            elevations_deg: (0..n)
                .map(|i| lo + (hi - lo) * i as f32 / (n - 1) as f32)
                .collect(),
            num_azimuth_steps: 1084,
            min_range_m: 1.0,
            max_range_m: 70.0,
            range_noise_m: 0.02,
            intensity_scale: 255.0,
        }
    }

    /// KITTI HDL-64E: 64 beams, a lower block of 32 beams 0.5° apart from -24.33° to -8.83° and
    /// an upper block of 32 beams 1/3° apart from -8.33° to +2° (ring 0 = lowest), 2000 azimuth
    /// steps, 100 m, remission 0..1.
    pub fn kitti_hdl64() -> Self {
        let lower = (0..32).map(|i| -24.33f32 + 0.5 * i as f32);
        let upper = (0..32).map(|i| -8.33f32 + (10.33 / 31.0) * i as f32);
        Self {
            elevations_deg: lower.chain(upper).collect(),
            num_azimuth_steps: 2000,
            min_range_m: 2.5,
            max_range_m: 100.0,
            range_noise_m: 0.02,
            intensity_scale: 1.0,
        }
    }

    /// Number of beams.
    pub fn num_beams(&self) -> usize {
        self.elevations_deg.len()
    }

    /// Unit direction of beam `beam` at azimuth step `step` in the sensor frame (azimuth
    /// counter-clockwise from sensor +x).
    pub fn ray_in_sensor(&self, beam: usize, step: usize) -> Vec3 {
        let el = self.elevations_deg[beam].to_radians();
        let az = std::f32::consts::TAU * step as f32 / self.num_azimuth_steps as f32;
        Vec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin())
    }
}

/// Reflectivity of a class (0..1) for the intensity channel.
pub fn reflectivity(class: WorldClass) -> f32 {
    match class {
        WorldClass::DriveableSurface | WorldClass::Parking => 0.08,
        WorldClass::OtherFlat | WorldClass::Sidewalk => 0.2,
        WorldClass::Terrain => 0.25,
        WorldClass::Building => 0.3,
        WorldClass::Fence => 0.25,
        WorldClass::Pole => 0.35,
        WorldClass::TrafficSign => 0.95,
        WorldClass::Vegetation => 0.4,
        WorldClass::Trunk => 0.3,
        WorldClass::Barrier => 0.5,
        WorldClass::TrafficCone => 0.7,
        WorldClass::Car
        | WorldClass::Truck
        | WorldClass::Bus
        | WorldClass::Trailer
        | WorldClass::ConstructionVehicle => 0.35,
        WorldClass::Pedestrian | WorldClass::Bicyclist | WorldClass::Motorcyclist => 0.2,
        WorldClass::Bicycle | WorldClass::Motorcycle => 0.3,
        WorldClass::OtherObject => 0.25,
    }
}

/// Casts one LiDAR scan at time `t` from a sensor at `global_from_lidar`.
pub fn cast_lidar(
    world: &World,
    t_secs: f64,
    global_from_lidar: &Pose,
    spec: &LidarSpec,
) -> Vec<[f32; 5]> {
    world.snapshot(t_secs).cast_lidar(global_from_lidar, spec)
}

impl Snapshot<'_> {
    /// One scan from a sensor at `global_from_lidar`: points `[x, y, z, intensity, ring]` in the
    /// sensor frame, ordered by azimuth step then beam; rays without a return give no point.
    pub fn cast_lidar(&self, global_from_lidar: &Pose, spec: &LidarSpec) -> Vec<[f32; 5]> {
        let rot = Mat3::from_quat(global_from_lidar.rotation.as_quat());
        let origin = global_from_lidar.translation.as_vec3();
        let seed = self.texture_seed() ^ 0x11DA_0000 ^ (self.time_secs() * 1000.0).round() as u64;
        let per_step: Vec<Vec<[f32; 5]>> = (0..spec.num_azimuth_steps)
            .into_par_iter()
            .map(|step| {
                let mut out = Vec::with_capacity(spec.num_beams());
                for beam in 0..spec.num_beams() {
                    let dir_s = spec.ray_in_sensor(beam, step);
                    let dir = rot * dir_s;
                    let Some(hit) = self.trace(origin, dir, spec.max_range_m) else {
                        continue;
                    };
                    let h = hash3(seed, step as i64, beam as i64, 0);
                    let gauss = unit_f32(h) + unit_f32(h >> 20) + unit_f32(h >> 40) - 1.5;
                    let range = hit.distance_m + gauss * 2.0 * spec.range_noise_m;
                    if range < spec.min_range_m || range > spec.max_range_m {
                        continue;
                    }
                    let mut refl = reflectivity(hit.class);
                    if let Surface::Ground { sample } = hit.surface
                        && sample.marking != Marking::None
                    {
                        refl = 0.7;
                    }
                    let cos_inc = hit.normal.dot(-dir).abs();
                    let jitter = 0.9 + 0.2 * unit_f32(h.rotate_left(17));
                    let intensity = (refl * (0.25 + 0.75 * cos_inc) * jitter).clamp(0.0, 1.0);
                    let p = dir_s * range;
                    out.push([p.x, p.y, p.z, intensity * spec.intensity_scale, beam as f32]);
                }
                out
            })
            .collect();
        per_step.concat()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::raycast::{Material, Shape};
    use crate::world::{Part, WorldConfig};
    use glam::DVec3;

    #[test]
    fn presets_have_the_documented_beams() {
        let n = LidarSpec::nuscenes_lidar_top();
        assert_eq!(n.num_beams(), 32);
        assert!(
            (n.elevations_deg[0] + 30.67).abs() < 1e-4
                && (n.elevations_deg[31] - 10.67).abs() < 1e-4
        );
        let k = LidarSpec::kitti_hdl64();
        assert_eq!(k.num_beams(), 64);
        assert!(
            (k.elevations_deg[63] - 2.0).abs() < 1e-3,
            "{}",
            k.elevations_deg[63]
        );
        assert!(k.elevations_deg.windows(2).all(|w| w[1] > w[0]));
    }

    #[test]
    fn a_wall_at_known_distance_returns_the_right_range() {
        let mut world = World::generate(&WorldConfig::empty(4));
        let t = 0.0;
        let ego = world.global_from_ego(t);
        // A wall 15 m ahead of the ego, 20 m wide and 6 m high, facing the ego.
        let base = ego.transform_point(DVec3::new(15.25, 0.0, 0.0));
        let part = Part {
            shape: Shape::Box {
                half_extents_m: Vec3::new(0.25, 10.0, 3.0),
            },
            offset_m: Vec3::new(0.0, 0.0, 3.0),
            class: WorldClass::Building,
            material: Material::Facade,
        };
        world.add_static_object(
            WorldClass::Building,
            [0.5, 20.0, 6.0],
            vec![part],
            base,
            ego.yaw_rad(),
        );
        // Sensor 1.8 m above the ego origin, axes = ego axes.
        let ego_from_lidar = Pose::new(glam::DQuat::IDENTITY, DVec3::new(0.0, 0.0, 1.8));
        let global_from_lidar = ego * ego_from_lidar;
        let spec = LidarSpec::nuscenes_lidar_top();
        let points = cast_lidar(&world, t, &global_from_lidar, &spec);
        assert!(points.len() > 10_000, "{} points", points.len());
        // Points straight ahead (|y| < 0.5, above the ground) lie on the wall plane x = 15 m.
        let wall: Vec<_> = points
            .iter()
            .filter(|p| p[1].abs() < 0.5 && p[2] > -1.0 && p[0] > 5.0)
            .collect();
        assert!(wall.len() >= 5, "{} wall points", wall.len());
        for p in wall {
            assert!((p[0] - 15.0).abs() < 0.1, "wall point at x = {}", p[0]);
            assert!((0.0..=255.0).contains(&p[3]));
        }
        // Downward rings hit the road: z ≈ -1.8 (road at z = 0) for nearby points.
        let ground: Vec<_> = points
            .iter()
            .filter(|p| p[4] == 0.0 && p[0] < 0.0)
            .collect();
        assert!(!ground.is_empty());
        for p in ground {
            assert!(
                (p[2] + 1.8).abs() < 0.2 || (p[2] + 1.65).abs() < 0.2,
                "ground z {}",
                p[2]
            );
        }
        // Determinism across thread counts.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .expect("pool");
        let again = pool.install(|| cast_lidar(&world, t, &global_from_lidar, &spec));
        assert_eq!(points, again);
    }
}
