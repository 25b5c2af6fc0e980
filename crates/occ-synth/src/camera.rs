//! Camera images by ray casting: one ray per pixel through an undistorted pinhole camera
//! (OpenCV axes: x right, y down, z forward; data-formats.md §1.4), class-dependent base colours,
//! Lambertian shading from the world's sun, deterministic texture noise (lane markings, tiles,
//! facade windows, foliage), distance haze and a sky gradient. Semantics must be read from
//! the pixels, as in real images: nothing but colour leaves the renderer.
//!
//! Rows are rendered in parallel with rayon; each pixel is a pure function of the scene, so
//! the image is identical for any thread count.

use glam::{Mat3, Vec3};
use image::RgbImage;
use occ_core::{PinholeCamera, Pose};
use rayon::prelude::*;

use crate::classes::WorldClass;
use crate::noise::{cell3, mix64, unit_f32, value_noise2, value_noise3};
use crate::raycast::{Hit, Material, Shape, Snapshot, Surface};
use crate::road::{GroundZone, Marking};
use crate::world::World;

/// Rays longer than this see haze / sky (metres).
pub const CAMERA_MAX_DISTANCE_M: f32 = 400.0;
/// Haze: fraction of the horizon colour is `1 - exp(-d / HAZE_DISTANCE_M)`.
const HAZE_DISTANCE_M: f32 = 450.0;
/// Surfaces farther than this from the camera are shaded without shadow rays (metres).
const SHADOW_MAX_DISTANCE_M: f32 = 120.0;
/// Length of shadow rays towards the sun (metres).
const SHADOW_RAY_LENGTH_M: f32 = 80.0;
const SKY_HORIZON: Vec3 = Vec3::new(0.80, 0.85, 0.92);
const SKY_ZENITH: Vec3 = Vec3::new(0.33, 0.52, 0.84);

/// Renders the camera image at time `t` of a camera at `global_from_cam` with intrinsics `cam`.
pub fn render_camera(
    world: &World,
    t_secs: f64,
    global_from_cam: &Pose,
    cam: &PinholeCamera,
) -> RgbImage {
    world.snapshot(t_secs).render_camera(global_from_cam, cam)
}

/// The base colour (sRGB in 0..1) of a class before texture, instance tint and shading.
pub fn class_base_colour(class: WorldClass) -> Vec3 {
    let c = match class {
        WorldClass::DriveableSurface => [0.27, 0.27, 0.29],
        WorldClass::Parking => [0.33, 0.32, 0.35],
        WorldClass::OtherFlat => [0.58, 0.52, 0.42],
        WorldClass::Sidewalk => [0.66, 0.64, 0.60],
        WorldClass::Terrain => [0.38, 0.48, 0.22],
        WorldClass::Building => [0.78, 0.72, 0.62],
        WorldClass::Fence => [0.50, 0.42, 0.30],
        WorldClass::Pole => [0.48, 0.49, 0.52],
        WorldClass::TrafficSign => [0.80, 0.12, 0.12],
        WorldClass::Vegetation => [0.18, 0.42, 0.15],
        WorldClass::Trunk => [0.38, 0.26, 0.15],
        WorldClass::Barrier => [0.85, 0.84, 0.80],
        WorldClass::TrafficCone => [1.0, 0.42, 0.05],
        WorldClass::Car => [0.15, 0.32, 0.75],
        WorldClass::Truck => [0.55, 0.20, 0.62],
        WorldClass::Bus => [0.92, 0.80, 0.12],
        WorldClass::Trailer => [0.30, 0.62, 0.62],
        WorldClass::ConstructionVehicle => [0.95, 0.62, 0.05],
        WorldClass::Pedestrian => [0.80, 0.18, 0.20],
        WorldClass::Bicycle => [0.90, 0.50, 0.72],
        WorldClass::Bicyclist => [0.62, 0.20, 0.55],
        WorldClass::Motorcycle => [0.45, 0.45, 0.10],
        WorldClass::Motorcyclist => [0.32, 0.30, 0.08],
        WorldClass::OtherObject => [0.22, 0.30, 0.22],
    };
    Vec3::from_array(c)
}

const FACADES: [[f32; 3]; 5] = [
    [0.78, 0.72, 0.62],
    [0.62, 0.36, 0.28],
    [0.70, 0.70, 0.72],
    [0.85, 0.82, 0.74],
    [0.55, 0.55, 0.58],
];
const SIGN_PLATES: [[f32; 3]; 3] = [[0.80, 0.12, 0.12], [0.10, 0.30, 0.75], [0.85, 0.85, 0.85]];
const GLASS: Vec3 = Vec3::new(0.10, 0.12, 0.16);

/// Sky colour in direction `dir` (world, unit).
pub fn sky_colour(dir: Vec3) -> Vec3 {
    let t = (dir.z * 2.5).clamp(0.0, 1.0);
    SKY_HORIZON.lerp(SKY_ZENITH, t)
}

impl Snapshot<'_> {
    /// Renders the image of a camera at `global_from_cam` with intrinsics `cam`
    /// (`cam.width` x `cam.height` pixels, one ray through each pixel centre).
    pub fn render_camera(&self, global_from_cam: &Pose, cam: &PinholeCamera) -> RgbImage {
        let (w, h) = (cam.width as usize, cam.height as usize);
        let rot = Mat3::from_quat(global_from_cam.rotation.as_quat());
        let origin = global_from_cam.translation.as_vec3();
        let (fx, fy, cx, cy) = (cam.fx as f32, cam.fy as f32, cam.cx as f32, cam.cy as f32);
        let mut buf = vec![0u8; w * h * 3];
        buf.par_chunks_mut((w * 3).max(1))
            .enumerate()
            .for_each(|(v, row)| {
                let y = (v as f32 + 0.5 - cy) / fy;
                for u in 0..w {
                    let x = (u as f32 + 0.5 - cx) / fx;
                    let dir = (rot * Vec3::new(x, y, 1.0)).normalize();
                    let c = self.shade_ray(origin, dir);
                    let px = &mut row[u * 3..u * 3 + 3];
                    for (p, ch) in px.iter_mut().zip(c.to_array()) {
                        *p = (ch.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
                    }
                }
            });
        RgbImage::from_raw(cam.width, cam.height, buf)
            .unwrap_or_else(|| panic!("render_camera: buffer size mismatch (bug)"))
    }

    /// Colour seen along a ray (sRGB 0..1).
    pub fn shade_ray(&self, origin: Vec3, dir: Vec3) -> Vec3 {
        match self.trace(origin, dir, CAMERA_MAX_DISTANCE_M) {
            Some(hit) => {
                let c = self.shade_hit(&hit);
                let haze = 1.0 - (-hit.distance_m / HAZE_DISTANCE_M).exp();
                c.lerp(SKY_HORIZON, haze)
            }
            None if dir.z < 0.0 => SKY_HORIZON * 0.92,
            None => sky_colour(dir),
        }
    }

    fn shade_hit(&self, hit: &Hit) -> Vec3 {
        let seed = self.texture_seed();
        let p = hit.point;
        let albedo = match hit.surface {
            Surface::Ground { sample } => {
                let zone = sample.zone;
                let mut base = class_base_colour(hit.class);
                let kerb_face = hit.normal.z < 0.5;
                match zone {
                    GroundZone::Carriageway | GroundZone::Parking => {
                        base = match sample.marking {
                            Marking::White => Vec3::new(0.88, 0.88, 0.85),
                            Marking::Yellow => Vec3::new(0.90, 0.72, 0.15),
                            Marking::None => base,
                        };
                        let patch = value_noise2(seed ^ 11, p.x * 0.4, p.y * 0.4);
                        base *= 0.88 + 0.24 * patch;
                    }
                    GroundZone::Sidewalk | GroundZone::Median if kerb_face => {
                        base = Vec3::new(0.74, 0.73, 0.70);
                    }
                    GroundZone::Sidewalk => {
                        let (s, l) = (sample.s_m as f32, sample.lateral_m as f32);
                        let tile = 0.6;
                        let grout =
                            (s / tile).rem_euclid(1.0) < 0.06 || (l / tile).rem_euclid(1.0) < 0.06;
                        if grout {
                            base *= 0.78;
                        }
                        let ti = (s / tile).floor() as i64;
                        let tj = (l / tile).floor() as i64;
                        base *= 0.93 + 0.14 * cell3(seed ^ 12, ti, tj, 0);
                    }
                    GroundZone::Median => {
                        base *= 0.9 + 0.2 * value_noise2(seed ^ 13, p.x * 2.0, p.y * 2.0);
                    }
                    GroundZone::Terrain => {
                        let dirt = Vec3::new(0.50, 0.42, 0.28);
                        let m = value_noise2(seed ^ 14, p.x * 0.15, p.y * 0.15);
                        let m = ((m - 0.45) * 3.0).clamp(0.0, 1.0) * 0.7;
                        base = base.lerp(dirt, m);
                        base *= 0.85 + 0.3 * value_noise2(seed ^ 15, p.x * 3.0, p.y * 3.0);
                    }
                }
                // Fine grain (5 cm).
                let g = cell3(
                    seed ^ 16,
                    (p.x * 20.0).floor() as i64,
                    (p.y * 20.0).floor() as i64,
                    0,
                );
                base * (0.94 + 0.12 * g)
            }
            Surface::Object {
                material,
                instance,
                local_point,
                local_normal,
                shape,
            } => object_albedo(
                seed,
                hit.class,
                material,
                instance,
                local_point,
                local_normal,
                shape,
            ),
        };
        let n = hit.normal;
        let sun = self.sun_dir();
        let ambient = 0.40 + 0.12 * n.z.max(0.0);
        let mut diffuse = 0.62 * n.dot(sun).max(0.0);
        if diffuse > 0.0 && hit.distance_m < SHADOW_MAX_DISTANCE_M {
            let start = hit.point + n * 0.02;
            if self.occluded(start, sun, SHADOW_RAY_LENGTH_M) {
                diffuse = 0.0;
            }
        }
        albedo * (ambient + diffuse)
    }
}

/// Albedo of a primitive surface. Texture coordinates are in the primitive frame, so textures
/// move with their object.
fn object_albedo(
    seed: u64,
    class: WorldClass,
    material: Material,
    instance: u32,
    lp: Vec3,
    ln: Vec3,
    shape: Shape,
) -> Vec3 {
    let ih = mix64(seed ^ 0xA11CE ^ u64::from(instance));
    // Brightness-only tint per instance keeps the class's chromaticity.
    let tint = 0.82 + 0.3 * unit_f32(ih);
    let half = shape.local_half_extents();
    let grain = value_noise3(
        seed ^ u64::from(instance),
        lp.x * 4.0,
        lp.y * 4.0,
        lp.z * 4.0,
    );
    let base = class_base_colour(class);
    match material {
        Material::Plain => {
            let base = if class == WorldClass::TrafficSign {
                let plate = Vec3::from_array(SIGN_PLATES[(ih % SIGN_PLATES.len() as u64) as usize]);
                if ln.x.abs() > 0.5 {
                    plate
                } else {
                    class_base_colour(WorldClass::Pole)
                }
            } else {
                base * tint
            };
            base * (0.93 + 0.14 * grain)
        }
        Material::Cabin => {
            let z_rel = (lp.z + half.z) / (2.0 * half.z).max(1e-3);
            let side = ln.z.abs() < 0.5;
            let along = if ln.x.abs() > 0.5 {
                lp.y.abs() / half.y.max(1e-3)
            } else {
                lp.x.abs() / half.x.max(1e-3)
            };
            let window = side && (0.2..0.85).contains(&z_rel) && along < 0.8;
            let pillar = window && (lp.x * 1.3).rem_euclid(1.0) < 0.08 && half.x > 3.0;
            if window && !pillar {
                GLASS * (0.9 + 0.3 * grain)
            } else {
                base * tint * (0.93 + 0.14 * grain)
            }
        }
        Material::Facade => {
            let facade = Vec3::from_array(FACADES[(ih % FACADES.len() as u64) as usize]);
            if ln.z.abs() > 0.5 {
                return facade * 0.7 * (0.9 + 0.2 * grain);
            }
            let u = if ln.x.abs() > 0.5 { lp.y } else { lp.x };
            let v = lp.z + half.z;
            let storey = 3.2;
            let bay = 3.0;
            let window = v > 1.2
                && (v / storey).rem_euclid(1.0) > 0.3
                && (v / storey).rem_euclid(1.0) < 0.8
                && ((u + half.x) / bay).rem_euclid(1.0) > 0.25
                && ((u + half.x) / bay).rem_euclid(1.0) < 0.75;
            if window {
                let lit = cell3(
                    seed ^ u64::from(instance),
                    (u / bay).floor() as i64,
                    (v / storey).floor() as i64,
                    7,
                );
                GLASS * (0.8 + 0.8 * lit)
            } else {
                facade * (0.9 + 0.2 * grain)
            }
        }
        Material::Foliage => {
            let n = value_noise3(
                seed ^ 21 ^ u64::from(instance),
                lp.x * 3.0,
                lp.y * 3.0,
                lp.z * 3.0,
            );
            let fine = cell3(
                seed ^ 22,
                (lp.x * 12.0) as i64,
                (lp.y * 12.0) as i64,
                (lp.z * 12.0) as i64,
            );
            base * tint * (0.65 + 0.45 * n + 0.2 * fine)
        }
        Material::Bark => {
            let streak = cell3(
                seed ^ 23,
                (lp.z * 2.0) as i64,
                ((lp.y.atan2(lp.x) + 4.0) * 8.0) as i64,
                0,
            );
            base * (0.8 + 0.3 * streak)
        }
        Material::Striped => {
            let stripe = if class == WorldClass::TrafficCone {
                let z_rel = (lp.z + half.z) / (2.0 * half.z).max(1e-3);
                (0.45..0.65).contains(&z_rel)
            } else {
                ((lp.x + lp.z) / 0.5).rem_euclid(1.0) < 0.5
            };
            if stripe {
                if class == WorldClass::TrafficCone {
                    Vec3::new(0.92, 0.92, 0.90)
                } else {
                    Vec3::new(0.90, 0.40, 0.10)
                }
            } else {
                base * (0.93 + 0.14 * grain)
            }
        }
        Material::Skin => Vec3::new(0.80, 0.62, 0.50) * (0.85 + 0.2 * unit_f32(ih >> 7)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::{Part, WorldConfig};
    use glam::{DQuat, DVec3};

    /// A camera 1.5 m above the ego origin looking along ego +x (OpenCV axes).
    fn forward_camera(world: &World, t: f64) -> Pose {
        let ego_from_cam = Pose::new(
            DQuat::from_mat3(&glam::DMat3::from_cols(
                DVec3::new(0.0, -1.0, 0.0),
                DVec3::new(0.0, 0.0, -1.0),
                DVec3::new(1.0, 0.0, 0.0),
            )),
            DVec3::new(0.0, 0.0, 1.5),
        );
        world.global_from_ego(t) * ego_from_cam
    }

    fn small_cam() -> PinholeCamera {
        PinholeCamera {
            fx: 200.0,
            fy: 200.0,
            cx: 160.0,
            cy: 90.0,
            width: 320,
            height: 180,
        }
    }

    fn chroma(c: [u8; 3]) -> Vec3 {
        let v = Vec3::new(f32::from(c[0]), f32::from(c[1]), f32::from(c[2]));
        v / v.element_sum().max(1.0)
    }

    #[test]
    fn images_are_deterministic_and_not_blank() {
        let config = WorldConfig {
            seed: 2,
            ..WorldConfig::default()
        };
        let world = World::generate(&config);
        let cam = small_cam();
        let pose = forward_camera(&world, 3.0);
        let a = render_camera(&world, 3.0, &pose, &cam);
        let b = render_camera(&World::generate(&config), 3.0, &pose, &cam);
        assert_eq!(a.as_raw(), b.as_raw());
        // A different thread count gives the same bytes.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .expect("pool");
        let c = pool.install(|| render_camera(&world, 3.0, &pose, &cam));
        assert_eq!(a.as_raw(), c.as_raw());
        // Sky at the top row, ground at the bottom row.
        let top = a.get_pixel(160, 0).0;
        let bottom = a.get_pixel(160, 179).0;
        assert!(top[2] > top[0], "top pixel {top:?} is not sky-blue");
        assert_ne!(top, bottom);
        let distinct: std::collections::BTreeSet<[u8; 3]> = a.pixels().map(|p| p.0).collect();
        assert!(
            distinct.len() > 500,
            "only {} distinct colours",
            distinct.len()
        );
    }

    #[test]
    fn a_car_in_front_of_the_camera_renders_in_the_car_colour_family() {
        let mut world = World::generate(&WorldConfig::empty(1));
        let t = 0.0;
        let ego = world.global_from_ego(t);
        // A 4 x 2 x 1.6 m car-coloured box 10 m ahead of the ego.
        let base = ego.transform_point(DVec3::new(10.0, 0.0, 0.0));
        let part = Part {
            shape: Shape::Box {
                half_extents_m: Vec3::new(2.0, 1.0, 0.8),
            },
            offset_m: Vec3::new(0.0, 0.0, 0.8),
            class: WorldClass::Car,
            material: Material::Plain,
        };
        world.add_static_object(
            WorldClass::Car,
            [4.0, 2.0, 1.6],
            vec![part],
            base,
            ego.yaw_rad(),
        );
        let cam = small_cam();
        let pose = forward_camera(&world, t);
        let img = render_camera(&world, t, &pose, &cam);
        // The box centre (8 m in front of the near face, 0.7 m below the camera) projects near
        // (160, 90 + 200 * 0.7 / 8) = (160, 107.5).
        let px = img.get_pixel(160, 107).0;
        let expected = class_base_colour(WorldClass::Car);
        let got = chroma(px);
        let want = expected / expected.element_sum();
        assert!(
            (got - want).length() < 0.06,
            "pixel {px:?}: chroma {got} vs car {want}"
        );
        // Just above the roof (1.6 m high box, camera at 1.5 m): not car.
        let above = chroma(img.get_pixel(160, 40).0);
        assert!(
            (above - want).length() > 0.06,
            "above the car still car-coloured"
        );
        // Its voxels are labelled car: the Occ3D voxel at ego (10, 0, 0.8) is inside the box.
        let grid = occ_core::VoxelGridSpec::OCC3D;
        let labels = crate::voxelize::voxelize(&world, t, &ego, &grid);
        let idx = grid
            .index_floor(DVec3::new(10.0, 0.0, 0.8))
            .expect("inside the grid");
        assert_eq!(labels[grid.linear_index(idx)], Some(WorldClass::Car));
        let above = grid
            .index_floor(DVec3::new(10.0, 0.0, 2.2))
            .expect("inside the grid");
        assert_eq!(labels[grid.linear_index(above)], None);
        // The same pixel without the car is road, not car coloured.
        let bare = World::generate(&WorldConfig::empty(1));
        let img = render_camera(&bare, t, &pose, &cam);
        let road = chroma(img.get_pixel(160, 107).0);
        assert!((road - want).length() > 0.06, "road pixel looks like a car");
    }
}
