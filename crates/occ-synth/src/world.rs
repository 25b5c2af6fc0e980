//! The procedural driving world: generation from a seed and motion over time.
//!
//! A world is a road network grown around the ego's route (straights, gentle curves and 90°
//! turns at cross junctions, side roads), lined with sidewalks, buildings, vegetation and
//! street furniture, and populated by agents that move on their own: vehicles in lanes in both
//! directions (car-following with the intelligent driver model, slowing and stopping, turning
//! with the road), parked vehicles, pedestrians walking along and across roads, cyclists and
//! motorcyclists. Objects are unions of analytic primitives ([`crate::raycast::Shape`]) with a
//! pose at every time `t` (seconds from scene start).
//!
//! Frames: the world frame is the nuScenes *global* frame (x, y on the ground, z up, ground at
//! z = 0, data-formats.md §1.2 `ego_pose` "z is always 0"); [`World::global_from_ego`] is the
//! ego pose (ego x forward, y left, z up, §1.4) with z = 0 and a continuous yaw.
//!
//! Everything is a pure function of [`WorldConfig`]: one `ChaCha8Rng` seeded with
//! `WorldConfig::seed` is consumed sequentially during generation, never afterwards.

use std::collections::BTreeMap;
use std::f64::consts::{FRAC_PI_2, PI, TAU};

use glam::{DQuat, DVec2, DVec3, Vec2, Vec3};
use occ_core::Pose;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::classes::WorldClass;
use crate::raycast::{BevGrid, Material, Primitive, Shape, Snapshot};
use crate::road::{CrossSection, GroundSample, GroundZone, KERB_HEIGHT_M, Path, Road, RoadNetwork};

/// Time step of the motion simulation and of the stored tracks (seconds).
pub const TRACK_DT_SECS: f64 = 0.05;
/// Arc length of the ego's start on the main road (metres): there is road behind the ego.
const EGO_START_S_M: f64 = 45.0;
/// Cell size of the BEV acceleration grid (metres).
const BEV_CELL_M: f32 = 3.0;
/// Margin of terrain around the road network in which objects are placed (metres).
const WORLD_MARGIN_M: f64 = 40.0;
/// Comfortable lateral acceleration that limits speeds in curves (m/s²).
const LATERAL_ACCEL_MPS2: f64 = 2.0;

/// Everything that determines a world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorldConfig {
    /// Seed of the generator: equal configs give bit-identical worlds.
    pub seed: u64,
    /// Length of the scene (seconds); motion is simulated over it (and extrapolated beyond).
    pub duration_secs: f64,
    /// Upper bound of the ego's desired speed (m/s).
    pub max_ego_speed_mps: f64,
    /// Moving vehicles per 100 m of lane.
    pub vehicle_density: f64,
    /// Fraction of parking bays that hold a parked vehicle (0..1).
    pub parked_fraction: f64,
    /// Pedestrians per 100 m of sidewalk (per side).
    pub pedestrian_density: f64,
    /// Cyclists and motorcyclists per 100 m of road.
    pub cyclist_density: f64,
    /// Multiplier of buildings, vegetation and street furniture (0 = bare roads).
    pub static_density: f64,
    /// Probability that a stretch of the ego's route ends in a 90° turn.
    pub turn_probability: f64,
    /// Left-hand traffic (Singapore) when `Some(true)`, right-hand (Boston) when `Some(false)`,
    /// chosen from the seed when `None`.
    pub drive_on_left: Option<bool>,
}

impl Default for WorldConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            duration_secs: 20.0,
            max_ego_speed_mps: 12.0,
            vehicle_density: 1.2,
            parked_fraction: 0.5,
            pedestrian_density: 3.0,
            cyclist_density: 0.4,
            static_density: 1.0,
            turn_probability: 0.5,
            drive_on_left: None,
        }
    }
}

impl WorldConfig {
    /// A world with roads only: no buildings, vegetation, furniture or agents (tests).
    pub fn empty(seed: u64) -> Self {
        Self {
            seed,
            vehicle_density: 0.0,
            parked_fraction: 0.0,
            pedestrian_density: 0.0,
            cyclist_density: 0.0,
            static_density: 0.0,
            ..Self::default()
        }
    }
}

/// One primitive of an object, in the object frame (origin on the ground at the footprint
/// centre, x forward / along the object's length, y left, z up).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Part {
    /// The shape.
    pub shape: Shape,
    /// Centre of the shape in the object frame (metres).
    pub offset_m: Vec3,
    /// Semantic class.
    pub class: WorldClass,
    /// Texture.
    pub material: Material,
}

/// How an object moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Motion {
    /// Fixed in the world.
    Static {
        /// Object-frame origin (world metres).
        base_m: DVec3,
        /// Yaw (radians).
        yaw_rad: f64,
    },
    /// Follows a track of the world, `s_offset_m` behind the track's reference point (trailers).
    Track {
        /// Index into the world's tracks.
        track: usize,
        /// Distance behind the track position along the path (metres).
        s_offset_m: f64,
    },
}

/// An object: parts, a category and a motion.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    /// Unique id (stable over time; texture seed and instance id).
    pub id: u32,
    /// Category (the class of its main part).
    pub class: WorldClass,
    /// Bounding-box size: length (x), width (y), height (z), metres.
    pub size_m: [f64; 3],
    /// The primitives in the object frame.
    pub parts: Vec<Part>,
    /// Motion.
    pub motion: Motion,
}

/// An annotation box of an object at one time (nuScenes `sample_annotation` style).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectBox {
    /// Object id.
    pub object_id: u32,
    /// Category.
    pub class: WorldClass,
    /// Box centre (global metres; z at half height).
    pub center_m: DVec3,
    /// Size as nuScenes writes it: width, length, height (metres).
    pub size_wlh_m: [f64; 3],
    /// Yaw of the box's length axis (radians, global).
    pub yaw_rad: f64,
    /// Velocity (global m/s).
    pub velocity_mps: DVec2,
    /// Whether the object moves at all during the scene.
    pub is_dynamic: bool,
}

/// A trajectory along a path: arc length sampled every [`TRACK_DT_SECS`].
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    /// The path followed.
    pub path: Path,
    /// Signed lateral offset from the path (metres, left positive).
    pub lateral_offset_m: f64,
    /// +1 along increasing arc length, -1 against it.
    pub direction: f64,
    /// Height of the ground the track runs on (metres).
    pub base_height_m: f64,
    /// Arc length at `i * TRACK_DT_SECS`.
    pub s_m: Vec<f64>,
    /// Whether the track is shown outside `[0, path length]` (the ego: always).
    pub unbounded: bool,
}

impl Track {
    /// Arc length at time `t` (linear between samples, constant-speed extrapolation outside).
    pub fn s_at(&self, t_secs: f64) -> f64 {
        let n = self.s_m.len();
        if n == 0 {
            return 0.0;
        }
        if n == 1 {
            return self.s_m[0];
        }
        let x = t_secs / TRACK_DT_SECS;
        let i = (x.floor() as i64).clamp(0, n as i64 - 2) as usize;
        let f = x - i as f64;
        self.s_m[i] + (self.s_m[i + 1] - self.s_m[i]) * f
    }

    /// Position of the object-frame origin and yaw at time `t`, `s_offset_m` behind the track
    /// point; `None` when the object is off its path (not in the world at that time).
    pub fn pose_at(&self, t_secs: f64, s_offset_m: f64) -> Option<(DVec3, f64)> {
        let s = self.s_at(t_secs) - self.direction * s_offset_m;
        if !self.unbounded && !(0.0..=self.path.length_m()).contains(&s) {
            return None;
        }
        let p = self.path.eval(s);
        let xy = p.position + self.lateral_offset_m * p.left();
        let yaw = if self.direction >= 0.0 {
            p.heading_rad
        } else {
            p.heading_rad + PI
        };
        Some((xy.extend(self.base_height_m), wrap_angle(yaw)))
    }
}

/// Wraps an angle to `(-π, π]`.
pub fn wrap_angle(a: f64) -> f64 {
    let w = a.rem_euclid(TAU);
    if w > PI { w - TAU } else { w }
}

/// The generated world.
#[derive(Debug, Clone)]
pub struct World {
    config: WorldConfig,
    network: RoadNetwork,
    objects: Vec<Object>,
    tracks: Vec<Track>,
    ego: Track,
    drive_on_left: bool,
    sun_dir: Vec3,
    static_prims: Vec<Primitive>,
    static_grid: BevGrid,
    dynamic_objects: Vec<usize>,
    max_z_m: f32,
    bounds_m: (DVec2, DVec2),
}

impl World {
    /// Generates the world of `config`.
    pub fn generate(config: &WorldConfig) -> World {
        assert!(
            config.duration_secs > 0.0 && config.duration_secs.is_finite(),
            "WorldConfig: duration_secs must be positive (got {})",
            config.duration_secs
        );
        Generator::new(config).run()
    }

    /// The configuration the world was generated from.
    pub fn config(&self) -> &WorldConfig {
        &self.config
    }

    /// Whether traffic keeps left.
    pub fn drive_on_left(&self) -> bool {
        self.drive_on_left
    }

    /// The roads (index 0 is the ego's route).
    pub fn roads(&self) -> &[Road] {
        self.network.roads()
    }

    /// The road network with its ground index.
    pub fn network(&self) -> &RoadNetwork {
        &self.network
    }

    /// All objects (static and moving).
    pub fn objects(&self) -> &[Object] {
        &self.objects
    }

    /// The ego's trajectory.
    pub fn ego_track(&self) -> &Track {
        &self.ego
    }

    /// World area holding objects: lower and upper corner (metres).
    pub fn bounds_m(&self) -> (DVec2, DVec2) {
        self.bounds_m
    }

    /// Unit vector towards the sun.
    pub fn sun_dir(&self) -> Vec3 {
        self.sun_dir
    }

    /// The ground at global `(x, y)`.
    pub fn ground_at(&self, x: f64, y: f64) -> GroundSample {
        self.network.sample(DVec2::new(x, y), true)
    }

    /// The ego pose `global_from_ego` at time `t` (z = 0, yaw only).
    pub fn global_from_ego(&self, t_secs: f64) -> Pose {
        let (p, yaw) = self.ego.pose_at(t_secs, 0.0).unwrap_or((DVec3::ZERO, 0.0));
        Pose::new(DQuat::from_rotation_z(yaw), DVec3::new(p.x, p.y, 0.0))
    }

    /// The ego velocity (global m/s) at time `t` (central difference over one track step).
    pub fn ego_velocity_mps(&self, t_secs: f64) -> DVec2 {
        let h = TRACK_DT_SECS / 2.0;
        let a = self.global_from_ego(t_secs - h).translation;
        let b = self.global_from_ego(t_secs + h).translation;
        ((b - a) / (2.0 * h)).truncate()
    }

    /// Object-frame origin and yaw of `object` at time `t`, `None` when it is absent.
    pub fn object_pose(&self, object: &Object, t_secs: f64) -> Option<(DVec3, f64)> {
        match object.motion {
            Motion::Static { base_m, yaw_rad } => Some((base_m, yaw_rad)),
            Motion::Track { track, s_offset_m } => self.tracks[track].pose_at(t_secs, s_offset_m),
        }
    }

    /// Boxes of every annotatable object (those with a nuScenes category) present at time `t`.
    pub fn annotations(&self, t_secs: f64) -> Vec<ObjectBox> {
        let h = TRACK_DT_SECS / 2.0;
        self.objects
            .iter()
            .filter(|o| o.class.nuscenes_category().is_some())
            .filter_map(|o| {
                let (base, yaw) = self.object_pose(o, t_secs)?;
                let velocity = match (
                    self.object_pose(o, t_secs - h),
                    self.object_pose(o, t_secs + h),
                ) {
                    (Some((a, _)), Some((b, _))) => ((b - a) / (2.0 * h)).truncate(),
                    _ => DVec2::ZERO,
                };
                let [l, w, hgt] = o.size_m;
                Some(ObjectBox {
                    object_id: o.id,
                    class: o.class,
                    center_m: base + DVec3::new(0.0, 0.0, hgt / 2.0),
                    size_wlh_m: [w, l, hgt],
                    yaw_rad: yaw,
                    velocity_mps: velocity,
                    is_dynamic: self.is_dynamic(o),
                })
            })
            .collect()
    }

    fn is_dynamic(&self, o: &Object) -> bool {
        match o.motion {
            Motion::Static { .. } => false,
            Motion::Track { track, .. } => {
                let s = &self.tracks[track].s_m;
                s.first()
                    .zip(s.last())
                    .is_some_and(|(a, b)| (a - b).abs() > 0.05)
            }
        }
    }

    /// Adds a static object (id assigned here) and rebuilds the acceleration grid.
    /// Returns the new object's id.
    pub fn add_static_object(
        &mut self,
        class: WorldClass,
        size_m: [f64; 3],
        parts: Vec<Part>,
        base_m: DVec3,
        yaw_rad: f64,
    ) -> u32 {
        let id = self.objects.len() as u32;
        self.objects.push(Object {
            id,
            class,
            size_m,
            parts,
            motion: Motion::Static { base_m, yaw_rad },
        });
        self.rebuild_static();
        id
    }

    fn rebuild_static(&mut self) {
        self.static_prims.clear();
        self.dynamic_objects.clear();
        for (i, o) in self.objects.iter().enumerate() {
            match o.motion {
                Motion::Static { base_m, yaw_rad } => {
                    pose_parts(o, base_m, yaw_rad, &mut self.static_prims);
                }
                Motion::Track { .. } => self.dynamic_objects.push(i),
            }
        }
        let mut max_z = 1.0f32;
        for o in &self.objects {
            for p in &o.parts {
                let top = p.offset_m.z + p.shape.local_half_extents().z;
                max_z = max_z.max(top + KERB_HEIGHT_M as f32 + 0.1);
            }
        }
        self.max_z_m = max_z;
        let (lo, hi) = self.bounds_m;
        let dims = [
            (((hi.x - lo.x) as f32) / BEV_CELL_M).ceil().max(1.0) as usize,
            (((hi.y - lo.y) as f32) / BEV_CELL_M).ceil().max(1.0) as usize,
        ];
        let origin = Vec2::new(lo.x as f32, lo.y as f32);
        self.static_grid = BevGrid::build(&self.static_prims, origin, BEV_CELL_M, dims);
    }

    /// The world frozen at time `t`: moving objects posed and indexed for ray casting.
    pub fn snapshot(&self, t_secs: f64) -> Snapshot<'_> {
        let mut dynamic_prims = Vec::new();
        for &i in &self.dynamic_objects {
            let o = &self.objects[i];
            if let Some((base, yaw)) = self.object_pose(o, t_secs) {
                pose_parts(o, base, yaw, &mut dynamic_prims);
            }
        }
        let g = &self.static_grid;
        let dynamic_grid = BevGrid::build(&dynamic_prims, g.origin(), g.cell_m(), g.dims());
        Snapshot {
            time_secs: t_secs,
            static_prims: &self.static_prims,
            static_grid: &self.static_grid,
            dynamic_prims,
            dynamic_grid,
            network: &self.network,
            max_z_m: self.max_z_m,
            sun_dir: self.sun_dir,
            texture_seed: self.config.seed,
        }
    }
}

/// Appends the world primitives of `object` posed at (`base`, `yaw`).
fn pose_parts(object: &Object, base: DVec3, yaw: f64, out: &mut Vec<Primitive>) {
    let (s, c) = yaw.sin_cos();
    for part in &object.parts {
        let o = part.offset_m.as_dvec3();
        let center = base + DVec3::new(c * o.x - s * o.y, s * o.x + c * o.y, o.z);
        out.push(Primitive::new(
            part.shape,
            center.as_vec3(),
            yaw as f32,
            part.class,
            part.material,
            object.id,
        ));
    }
}

// ---------------------------------------------------------------------------------------------
// Object catalogue. Each builder returns (category, size [l, w, h], parts).

fn bx(half: [f32; 3], center: [f32; 3], class: WorldClass, material: Material) -> Part {
    Part {
        shape: Shape::Box {
            half_extents_m: Vec3::from_array(half),
        },
        offset_m: Vec3::from_array(center),
        class,
        material,
    }
}

fn cyl(radius: f32, height: f32, center: [f32; 3], class: WorldClass, material: Material) -> Part {
    Part {
        shape: Shape::Cylinder {
            radius_m: radius,
            half_height_m: height / 2.0,
        },
        offset_m: Vec3::from_array(center),
        class,
        material,
    }
}

fn sphere(radius: f32, center: [f32; 3], class: WorldClass, material: Material) -> Part {
    Part {
        shape: Shape::Sphere { radius_m: radius },
        offset_m: Vec3::from_array(center),
        class,
        material,
    }
}

type Built = (WorldClass, [f64; 3], Vec<Part>);

/// Kinds of vehicles and two-wheelers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum VehicleKind {
    Car,
    Truck,
    Bus,
    /// A tractor towing a trailer (two objects).
    Articulated,
    Construction,
    Motorcycle,
    Bicycle,
}

fn build_car(rng: &mut ChaCha8Rng) -> Built {
    let l = rng.random_range(4.0..4.9f32);
    let w = rng.random_range(1.75..1.95f32);
    let h = rng.random_range(1.4..1.75f32);
    let belt = 0.9f32;
    let parts = vec![
        bx(
            [l / 2.0, w / 2.0, (belt - 0.18) / 2.0],
            [0.0, 0.0, (belt + 0.18) / 2.0],
            WorldClass::Car,
            Material::Plain,
        ),
        bx(
            [0.28 * l, 0.46 * w, (h - belt) / 2.0],
            [-0.06 * l, 0.0, (belt + h) / 2.0],
            WorldClass::Car,
            Material::Cabin,
        ),
    ];
    (
        WorldClass::Car,
        [f64::from(l), f64::from(w), f64::from(h)],
        parts,
    )
}

fn build_truck(rng: &mut ChaCha8Rng, l: f32) -> Built {
    let w = rng.random_range(2.3..2.55f32);
    let h = rng.random_range(3.0..3.7f32);
    let cab = 2.2f32;
    let cargo = l - cab - 0.3;
    let parts = vec![
        bx(
            [cab / 2.0, w / 2.0, 1.25],
            [l / 2.0 - cab / 2.0, 0.0, 0.4 + 1.25],
            WorldClass::Truck,
            Material::Cabin,
        ),
        bx(
            [cargo / 2.0, w / 2.0, (h - 1.0) / 2.0],
            [-l / 2.0 + cargo / 2.0, 0.0, (h + 1.0) / 2.0],
            WorldClass::Truck,
            Material::Plain,
        ),
        bx(
            [cargo / 2.0, w * 0.4, 0.35],
            [-l / 2.0 + cargo / 2.0, 0.0, 0.65],
            WorldClass::Truck,
            Material::Plain,
        ),
    ];
    (
        WorldClass::Truck,
        [f64::from(l), f64::from(w), f64::from(h)],
        parts,
    )
}

fn build_tractor(rng: &mut ChaCha8Rng) -> Built {
    let l = rng.random_range(5.8..6.6f32);
    let w = 2.5f32;
    let cab = 2.4f32;
    let parts = vec![
        bx(
            [cab / 2.0, w / 2.0, 1.35],
            [l / 2.0 - cab / 2.0, 0.0, 0.45 + 1.35],
            WorldClass::Truck,
            Material::Cabin,
        ),
        bx(
            [(l - cab) / 2.0, w * 0.42, 0.35],
            [-cab / 2.0, 0.0, 0.75],
            WorldClass::Truck,
            Material::Plain,
        ),
    ];
    (WorldClass::Truck, [f64::from(l), f64::from(w), 3.15], parts)
}

fn build_trailer(rng: &mut ChaCha8Rng) -> Built {
    let l = rng.random_range(9.0..12.5f32);
    let w = 2.5f32;
    let h = rng.random_range(3.6..4.0f32);
    let parts = vec![
        bx(
            [l / 2.0, w / 2.0, (h - 1.15) / 2.0],
            [0.0, 0.0, (h + 1.15) / 2.0],
            WorldClass::Trailer,
            Material::Plain,
        ),
        bx(
            [1.6, w * 0.45, 0.4],
            [-l / 2.0 + 1.8, 0.0, 0.65],
            WorldClass::Trailer,
            Material::Plain,
        ),
    ];
    (
        WorldClass::Trailer,
        [f64::from(l), f64::from(w), f64::from(h)],
        parts,
    )
}

fn build_bus(rng: &mut ChaCha8Rng) -> Built {
    let l = rng.random_range(10.5..12.5f32);
    let w = 2.55f32;
    let h = rng.random_range(3.0..3.35f32);
    let parts = vec![
        bx(
            [l / 2.0, w / 2.0, 0.55],
            [0.0, 0.0, 0.3 + 0.55],
            WorldClass::Bus,
            Material::Plain,
        ),
        bx(
            [l / 2.0, w / 2.0, (h - 1.4) / 2.0],
            [0.0, 0.0, (h + 1.4) / 2.0],
            WorldClass::Bus,
            Material::Cabin,
        ),
    ];
    (
        WorldClass::Bus,
        [f64::from(l), f64::from(w), f64::from(h)],
        parts,
    )
}

fn build_construction(rng: &mut ChaCha8Rng) -> Built {
    let l = rng.random_range(5.5..7.0f32);
    let w = rng.random_range(2.5..3.0f32);
    let c = WorldClass::ConstructionVehicle;
    let parts = vec![
        bx(
            [0.36 * l, w / 2.0, 0.45],
            [-0.1 * l, 0.0, 0.45],
            c,
            Material::Plain,
        ),
        bx(
            [0.3 * l, 0.45 * w, 0.6],
            [-0.15 * l, 0.0, 1.5],
            c,
            Material::Plain,
        ),
        bx(
            [0.6, 0.5, 0.55],
            [0.05 * l, 0.35 * w - 0.5, 2.65],
            c,
            Material::Cabin,
        ),
        bx(
            [0.22 * l, 0.2, 0.2],
            [0.28 * l, 0.0, 2.3],
            c,
            Material::Plain,
        ),
        bx(
            [0.45, 0.55, 0.45],
            [l / 2.0 - 0.45, 0.0, 0.7],
            c,
            Material::Plain,
        ),
    ];
    (c, [f64::from(l), f64::from(w), 3.2], parts)
}

fn build_two_wheeler(rng: &mut ChaCha8Rng, motor: bool) -> Built {
    let (vehicle, rider) = if motor {
        (WorldClass::Motorcycle, WorldClass::Motorcyclist)
    } else {
        (WorldClass::Bicycle, WorldClass::Bicyclist)
    };
    let (l, w, body_half_w, body_top) = if motor {
        (2.1f32, 0.8f32, 0.3, 1.0)
    } else {
        (1.75, 0.6, 0.1, 0.95)
    };
    let head_r = if motor { 0.15 } else { 0.11 };
    let h = rng.random_range(1.65..1.85f32);
    let parts = vec![
        bx(
            [l / 2.0, body_half_w, (body_top - 0.1) / 2.0],
            [0.0, 0.0, (body_top + 0.1) / 2.0],
            vehicle,
            Material::Plain,
        ),
        cyl(
            0.2,
            h - 0.3 - 0.9,
            [-0.15, 0.0, 0.9 + (h - 1.2) / 2.0],
            rider,
            Material::Plain,
        ),
        sphere(head_r, [-0.08, 0.0, h - head_r], rider, Material::Skin),
    ];
    (vehicle, [f64::from(l), f64::from(w), f64::from(h)], parts)
}

fn build_pedestrian(rng: &mut ChaCha8Rng) -> Built {
    let h = rng.random_range(1.55..1.9f32);
    let r = rng.random_range(0.19..0.26f32);
    let head = 0.11f32;
    let body = h - 2.0 * head;
    let parts = vec![
        cyl(
            r,
            body,
            [0.0, 0.0, body / 2.0],
            WorldClass::Pedestrian,
            Material::Plain,
        ),
        sphere(
            head,
            [0.0, 0.0, h - head],
            WorldClass::Pedestrian,
            Material::Skin,
        ),
    ];
    let d = f64::from(2.0 * r + 0.2);
    (WorldClass::Pedestrian, [d, d, f64::from(h)], parts)
}

fn build_vehicle(rng: &mut ChaCha8Rng, kind: VehicleKind) -> Built {
    match kind {
        VehicleKind::Car => build_car(rng),
        VehicleKind::Truck => {
            let l = rng.random_range(6.5..9.5f32);
            build_truck(rng, l)
        }
        VehicleKind::Bus => build_bus(rng),
        VehicleKind::Articulated => build_tractor(rng),
        VehicleKind::Construction => build_construction(rng),
        VehicleKind::Motorcycle => build_two_wheeler(rng, true),
        VehicleKind::Bicycle => build_two_wheeler(rng, false),
    }
}

fn build_tree(rng: &mut ChaCha8Rng, scale: f32) -> Built {
    let trunk_h = rng.random_range(1.8..3.5f32) * scale;
    let trunk_r = rng.random_range(0.12..0.28f32) * scale.sqrt();
    let crown = rng.random_range(1.4..3.0f32) * scale;
    let mut parts = vec![
        cyl(
            trunk_r,
            trunk_h + 0.5 * crown,
            [0.0, 0.0, (trunk_h + 0.5 * crown) / 2.0],
            WorldClass::Trunk,
            Material::Bark,
        ),
        sphere(
            crown,
            [0.0, 0.0, trunk_h + 0.75 * crown],
            WorldClass::Vegetation,
            Material::Foliage,
        ),
    ];
    if rng.random_bool(0.5) {
        let r2 = crown * rng.random_range(0.55..0.8);
        let a = rng.random_range(0.0..std::f32::consts::TAU);
        parts.push(sphere(
            r2,
            [
                0.6 * crown * a.cos(),
                0.6 * crown * a.sin(),
                trunk_h + 0.7 * crown + 0.6 * r2,
            ],
            WorldClass::Vegetation,
            Material::Foliage,
        ));
    }
    let d = f64::from(2.0 * crown);
    (
        WorldClass::Vegetation,
        [d, d, f64::from(trunk_h + 1.9 * crown)],
        parts,
    )
}

fn build_bush(rng: &mut ChaCha8Rng) -> Built {
    let r = rng.random_range(0.45..1.2f32);
    let parts = vec![sphere(
        r,
        [0.0, 0.0, 0.25 * r],
        WorldClass::Vegetation,
        Material::Foliage,
    )];
    let d = f64::from(2.0 * r);
    (WorldClass::Vegetation, [d, d, f64::from(1.25 * r)], parts)
}

/// A street light whose arm points along object +x.
fn build_street_light(rng: &mut ChaCha8Rng) -> Built {
    let h = rng.random_range(6.0..8.5f32);
    let c = WorldClass::Pole;
    let parts = vec![
        cyl(0.09, h, [0.0, 0.0, h / 2.0], c, Material::Plain),
        bx([0.8, 0.05, 0.05], [0.8, 0.0, h - 0.1], c, Material::Plain),
        bx([0.3, 0.15, 0.07], [1.5, 0.0, h - 0.2], c, Material::Plain),
    ];
    (c, [2.0, 0.3, f64::from(h)], parts)
}

/// A sign whose plate faces along object ±x.
fn build_sign(rng: &mut ChaCha8Rng) -> Built {
    let h = rng.random_range(2.1..2.6f32);
    let half = rng.random_range(0.3..0.45f32);
    let parts = vec![
        cyl(
            0.045,
            h,
            [0.0, 0.0, h / 2.0],
            WorldClass::Pole,
            Material::Plain,
        ),
        bx(
            [0.025, half, half],
            [0.05, 0.0, h + half - 0.05],
            WorldClass::TrafficSign,
            Material::Plain,
        ),
    ];
    (
        WorldClass::TrafficSign,
        [0.1, f64::from(2.0 * half), f64::from(h + 2.0 * half)],
        parts,
    )
}

fn build_building(frontage: f32, depth: f32, height: f32) -> Built {
    let parts = vec![bx(
        [frontage / 2.0, depth / 2.0, height / 2.0],
        [0.0, 0.0, height / 2.0 - KERB_HEIGHT_M as f32],
        WorldClass::Building,
        Material::Facade,
    )];
    (
        WorldClass::Building,
        [f64::from(frontage), f64::from(depth), f64::from(height)],
        parts,
    )
}

fn build_barrier(l: f32) -> Built {
    let parts = vec![bx(
        [l / 2.0, 0.3, 0.42],
        [0.0, 0.0, 0.42],
        WorldClass::Barrier,
        Material::Striped,
    )];
    (WorldClass::Barrier, [f64::from(l), 0.6, 0.84], parts)
}

fn build_cone() -> Built {
    let parts = vec![cyl(
        0.15,
        0.72,
        [0.0, 0.0, 0.36],
        WorldClass::TrafficCone,
        Material::Striped,
    )];
    (WorldClass::TrafficCone, [0.35, 0.35, 0.72], parts)
}

fn build_fence(l: f32, h: f32) -> Built {
    let parts = vec![bx(
        [l / 2.0, 0.04, h / 2.0],
        [0.0, 0.0, h / 2.0],
        WorldClass::Fence,
        Material::Plain,
    )];
    (WorldClass::Fence, [f64::from(l), 0.08, f64::from(h)], parts)
}

fn build_bin() -> Built {
    let parts = vec![bx(
        [0.3, 0.3, 0.5],
        [0.0, 0.0, 0.5],
        WorldClass::OtherObject,
        Material::Plain,
    )];
    (WorldClass::OtherObject, [0.6, 0.6, 1.0], parts)
}

fn build_hedge(l: f32, h: f32) -> Built {
    let parts = vec![bx(
        [l / 2.0, 0.5, h / 2.0],
        [0.0, 0.0, h / 2.0],
        WorldClass::Vegetation,
        Material::Foliage,
    )];
    (
        WorldClass::Vegetation,
        [f64::from(l), 1.0, f64::from(h)],
        parts,
    )
}

// ---------------------------------------------------------------------------------------------
// Generation.

/// An oriented rectangle on the ground (placement bookkeeping).
#[derive(Debug, Clone, Copy)]
struct Footprint {
    center: DVec2,
    half: DVec2,
    yaw: f64,
}

impl Footprint {
    fn axes(&self) -> [DVec2; 2] {
        let (s, c) = self.yaw.sin_cos();
        [DVec2::new(c, s), DVec2::new(-s, c)]
    }

    fn overlaps(&self, other: &Footprint) -> bool {
        let a = self.axes();
        let b = other.axes();
        let d = other.center - self.center;
        for axis in [a[0], a[1], b[0], b[1]] {
            let ra = self.half.x * a[0].dot(axis).abs() + self.half.y * a[1].dot(axis).abs();
            let rb = other.half.x * b[0].dot(axis).abs() + other.half.y * b[1].dot(axis).abs();
            if d.dot(axis).abs() >= ra + rb {
                return false;
            }
        }
        true
    }

    /// Sample points over the rectangle, at most `spacing` apart.
    fn samples(&self, spacing: f64) -> Vec<DVec2> {
        let [u, v] = self.axes();
        let nx = ((2.0 * self.half.x / spacing).ceil() as usize).max(1);
        let ny = ((2.0 * self.half.y / spacing).ceil() as usize).max(1);
        let mut out = Vec::with_capacity((nx + 1) * (ny + 1));
        for i in 0..=nx {
            for j in 0..=ny {
                let a = -self.half.x + 2.0 * self.half.x * i as f64 / nx as f64;
                let b = -self.half.y + 2.0 * self.half.y * j as f64 / ny as f64;
                out.push(self.center + u * a + v * b);
            }
        }
        out
    }
}

/// Footprints of placed objects with a coarse grid for overlap queries.
struct Occupancy {
    cell_m: f64,
    cells: BTreeMap<(i64, i64), Vec<usize>>,
    items: Vec<Footprint>,
}

impl Occupancy {
    fn new() -> Self {
        Self {
            cell_m: 10.0,
            cells: BTreeMap::new(),
            items: Vec::new(),
        }
    }

    fn cell_range(&self, f: &Footprint) -> (i64, i64, i64, i64) {
        let r = f.half.length();
        let a = ((f.center - r) / self.cell_m).floor();
        let b = ((f.center + r) / self.cell_m).floor();
        (a.x as i64, b.x as i64, a.y as i64, b.y as i64)
    }

    fn is_free(&self, f: &Footprint) -> bool {
        let (i0, i1, j0, j1) = self.cell_range(f);
        for i in i0..=i1 {
            for j in j0..=j1 {
                if let Some(list) = self.cells.get(&(i, j))
                    && list.iter().any(|&k| self.items[k].overlaps(f))
                {
                    return false;
                }
            }
        }
        true
    }

    fn insert(&mut self, f: Footprint) {
        let k = self.items.len();
        self.items.push(f);
        let (i0, i1, j0, j1) = self.cell_range(&f);
        for i in i0..=i1 {
            for j in j0..=j1 {
                self.cells.entry((i, j)).or_default().push(k);
            }
        }
    }
}

/// A 90° junction on the ego's route.
#[derive(Debug, Clone, Copy)]
struct Turn {
    corner: DVec2,
    heading_in: f64,
    heading_out: f64,
    radius_m: f64,
}

/// A vehicle (or two-wheeler) being simulated.
#[derive(Debug, Clone)]
struct SimVehicle {
    road: usize,
    lane_key: i32,
    direction: f64,
    lateral_m: f64,
    length_m: f64,
    s_m: f64,
    v_mps: f64,
    /// Desired speed: `(from time, speed)` pieces.
    schedule: Vec<(f64, f64)>,
    max_accel: f64,
    /// Objects riding this vehicle's track: (category, size, parts, s offset).
    bodies: Vec<(Built, f64)>,
    is_ego: bool,
}

impl SimVehicle {
    fn desired_speed(&self, t: f64) -> f64 {
        let mut v = self.schedule.first().map_or(0.0, |p| p.1);
        for &(t0, vd) in &self.schedule {
            if t >= t0 {
                v = vd;
            }
        }
        v
    }
}

/// A pedestrian walking a track.
#[derive(Debug, Clone)]
struct SimWalker {
    track: Track,
    body: Built,
}

struct Generator {
    config: WorldConfig,
    rng: ChaCha8Rng,
    drive_sign: f64,
    roads: Vec<Road>,
    turns: Vec<Turn>,
    objects: Vec<Object>,
    tracks: Vec<Track>,
    occupancy: Occupancy,
}

impl Generator {
    fn new(config: &WorldConfig) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let drive_on_left = config.drive_on_left.unwrap_or_else(|| rng.random_bool(0.5));
        Self {
            config: config.clone(),
            rng,
            drive_sign: if drive_on_left { 1.0 } else { -1.0 },
            roads: Vec::new(),
            turns: Vec::new(),
            objects: Vec::new(),
            tracks: Vec::new(),
            occupancy: Occupancy::new(),
        }
    }

    fn random_section(&mut self, main: bool) -> CrossSection {
        let lanes = if self.rng.random_bool(if main { 0.35 } else { 0.15 }) {
            2
        } else {
            1
        };
        let median = if lanes == 2 && self.rng.random_bool(0.35) {
            self.rng.random_range(1.2..3.0)
        } else {
            0.0
        };
        let parking = if self.rng.random_bool(0.5) {
            self.rng.random_range(2.2..2.6)
        } else {
            0.0
        };
        CrossSection {
            lanes_per_direction: lanes,
            lane_width_m: self.rng.random_range(3.0..3.6),
            median_width_m: median,
            parking_width_m: parking,
            sidewalk_width_m: self.rng.random_range(2.0..4.2),
        }
    }

    fn run(mut self) -> World {
        self.build_roads();
        let network = RoadNetwork::new(std::mem::take(&mut self.roads));
        let (lo, hi) = network.bounds();
        let bounds = (lo - WORLD_MARGIN_M, hi + WORLD_MARGIN_M);
        let sun_elev = self.rng.random_range(0.5..1.15f32);
        let sun_az = self.rng.random_range(0.0..std::f32::consts::TAU);
        let sun_dir = Vec3::new(
            sun_elev.cos() * sun_az.cos(),
            sun_elev.cos() * sun_az.sin(),
            sun_elev.sin(),
        );

        // Parked vehicles and scenery first: pedestrians walk around what they occupy.
        self.place_parked(&network);
        self.place_static(&network, bounds);
        let ego = self.place_traffic(&network);
        let drive_on_left = self.drive_sign > 0.0;
        let mut world = World {
            config: self.config,
            network,
            objects: self.objects,
            tracks: self.tracks,
            ego,
            drive_on_left,
            sun_dir,
            static_prims: Vec::new(),
            static_grid: BevGrid::build(&[], Vec2::ZERO, 1.0, [1, 1]),
            dynamic_objects: Vec::new(),
            max_z_m: 1.0,
            bounds_m: bounds,
        };
        world.rebuild_static();
        world
    }

    /// The ego's route (road 0), the cross roads at its turns and side roads.
    fn build_roads(&mut self) {
        let main_section = self.random_section(true);
        let heading0 = self.rng.random_range(-PI..PI);
        let mut path = Path::new(DVec2::ZERO, heading0);
        let needed =
            EGO_START_S_M + self.config.max_ego_speed_mps * self.config.duration_secs * 1.05 + 90.0;
        path.push_straight(EGO_START_S_M + self.rng.random_range(8.0..45.0));
        let mut cum_heading = 0.0f64;
        let outer = main_section.outer_half_width_m();
        while path.length_m() < needed {
            let r: f64 = self.rng.random();
            if r < self.config.turn_probability {
                // Alternate turns so the route never loops back onto itself.
                let sign = if cum_heading > 0.1 {
                    -1.0
                } else if cum_heading < -0.1 || self.rng.random_bool(0.5) {
                    1.0
                } else {
                    -1.0
                };
                let radius = (outer + self.rng.random_range(2.5..6.0)).max(9.0);
                let start = path.end();
                path.push_arc(radius * FRAC_PI_2, sign / radius);
                cum_heading += sign * FRAC_PI_2;
                self.turns.push(Turn {
                    corner: start.position + start.tangent() * radius,
                    heading_in: start.heading_rad,
                    heading_out: start.heading_rad + sign * FRAC_PI_2,
                    radius_m: radius,
                });
                path.push_straight(self.rng.random_range(45.0..90.0));
            } else if r < self.config.turn_probability + 0.3 {
                let angle = self.rng.random_range(0.25..0.7);
                let mut sign = if self.rng.random_bool(0.5) { 1.0 } else { -1.0 };
                if (cum_heading + sign * angle).abs() > FRAC_PI_2 + 1e-9 {
                    sign = -sign;
                }
                let radius = self.rng.random_range(60.0..160.0);
                path.push_arc(radius * angle, sign / radius);
                cum_heading += sign * angle;
                path.push_straight(self.rng.random_range(30.0..80.0));
            } else {
                path.push_straight(self.rng.random_range(40.0..90.0));
            }
        }
        let straights: Vec<(f64, f64)> = path
            .pieces()
            .iter()
            .filter(|p| p.curvature_per_m == 0.0)
            .map(|p| (p.s_start_m, p.length_m))
            .collect();
        self.roads.push(Road {
            path: path.clone(),
            section: main_section,
        });

        // Cross roads at the turns: the incoming street continues, the outgoing one extends back.
        for turn in self.turns.clone() {
            let t_in = DVec2::new(turn.heading_in.cos(), turn.heading_in.sin());
            let t_out = DVec2::new(turn.heading_out.cos(), turn.heading_out.sin());
            let ext_a = self.rng.random_range(40.0..75.0);
            let ext_b = self.rng.random_range(40.0..75.0);
            let section = self.random_section(false);
            self.roads.push(Road {
                path: Path::straight(
                    turn.corner - t_in * turn.radius_m,
                    turn.corner + t_in * ext_a,
                ),
                section,
            });
            let section = self.random_section(false);
            self.roads.push(Road {
                path: Path::straight(
                    turn.corner - t_out * ext_b,
                    turn.corner + t_out * turn.radius_m,
                ),
                section,
            });
        }

        // Side roads crossing straights of the route.
        let mut junction_s: Vec<f64> = Vec::new();
        for (s0, len) in straights {
            if len < 45.0 {
                continue;
            }
            let mut s = s0 + self.rng.random_range(18.0..40.0);
            while s < s0 + len - 18.0 {
                if self.rng.random_bool(0.55) && junction_s.iter().all(|&j| (j - s).abs() > 45.0) {
                    let p = path.eval(s);
                    let n = p.left();
                    let left = if self.rng.random_bool(0.75) {
                        self.rng.random_range(35.0..70.0)
                    } else {
                        0.0
                    };
                    let right = if left == 0.0 || self.rng.random_bool(0.7) {
                        self.rng.random_range(35.0..70.0)
                    } else {
                        0.0
                    };
                    let section = self.random_section(false);
                    self.roads.push(Road {
                        path: Path::straight(p.position - n * right, p.position + n * left),
                        section,
                    });
                    junction_s.push(s);
                }
                s += self.rng.random_range(45.0..90.0);
            }
        }
    }

    fn add_object(&mut self, built: Built, motion: Motion) -> u32 {
        let id = self.objects.len() as u32;
        let (class, size_m, parts) = built;
        self.objects.push(Object {
            id,
            class,
            size_m,
            parts,
            motion,
        });
        id
    }

    fn add_static(&mut self, built: Built, base: DVec2, z: f64, yaw: f64) -> u32 {
        self.add_object(
            built,
            Motion::Static {
                base_m: base.extend(z),
                yaw_rad: wrap_angle(yaw),
            },
        )
    }

    /// Tries to claim `footprint` where every sample point is in one of `zones`.
    fn claim(
        &mut self,
        net: &RoadNetwork,
        f: Footprint,
        zones: &[GroundZone],
        spacing: f64,
    ) -> bool {
        if !self.occupancy.is_free(&f) {
            return false;
        }
        if !f
            .samples(spacing)
            .iter()
            .all(|p| zones.contains(&net.sample(*p, false).zone))
        {
            return false;
        }
        self.occupancy.insert(f);
        true
    }

    // -- Traffic ----------------------------------------------------------------------------

    fn random_kind(&mut self) -> VehicleKind {
        let r: f64 = self.rng.random();
        match r {
            r if r < 0.70 => VehicleKind::Car,
            r if r < 0.79 => VehicleKind::Truck,
            r if r < 0.86 => VehicleKind::Bus,
            r if r < 0.91 => VehicleKind::Articulated,
            r if r < 0.94 => VehicleKind::Construction,
            _ => VehicleKind::Motorcycle,
        }
    }

    fn speed_schedule(&mut self, lo: f64, hi: f64, stop_p: f64) -> Vec<(f64, f64)> {
        let mut out = Vec::new();
        let mut t = 0.0;
        let end = self.config.duration_secs + 5.0;
        while t < end {
            let v = if !out.is_empty() && self.rng.random_bool(stop_p) {
                0.0
            } else {
                self.rng.random_range(lo..hi.max(lo + 1e-6))
            };
            out.push((t, v));
            t += self.rng.random_range(3.0..8.0);
        }
        out
    }

    fn new_sim(
        &mut self,
        net: &RoadNetwork,
        road: usize,
        direction: f64,
        lane: u32,
        s_m: f64,
        kind: VehicleKind,
    ) -> SimVehicle {
        let section = net.roads()[road].section;
        let side = direction * self.drive_sign;
        let mut lateral = side * section.lane_center_offset_m(lane);
        let (lo, hi, accel) = match kind {
            VehicleKind::Car => (7.0, 13.5, 2.0),
            VehicleKind::Truck => (6.0, 11.0, 1.2),
            VehicleKind::Bus => (5.0, 10.0, 1.2),
            VehicleKind::Articulated => (5.0, 9.5, 1.0),
            VehicleKind::Construction => (2.0, 5.0, 0.8),
            VehicleKind::Motorcycle => (7.0, 14.0, 2.5),
            VehicleKind::Bicycle => (3.0, 6.0, 1.0),
        };
        if kind == VehicleKind::Bicycle {
            lateral += side * (section.lane_width_m / 2.0 - 0.7);
        }
        let schedule = self.speed_schedule(lo, hi, 0.1);
        let body = build_vehicle(&mut self.rng, kind);
        let mut length = body.1[0];
        let mut bodies = vec![(body, 0.0)];
        if kind == VehicleKind::Articulated {
            // The track point is the centre of the whole combination: the tractor rides ahead
            // of it, the trailer behind, overlapping 1.2 m at the hitch.
            let trailer = build_trailer(&mut self.rng);
            let (tractor_len, trailer_len) = (length, trailer.1[0]);
            length = tractor_len + trailer_len - 1.2;
            bodies[0].1 = -(length / 2.0 - tractor_len / 2.0);
            bodies.push((trailer, length / 2.0 - trailer_len / 2.0));
        }
        let v = schedule[0].1;
        SimVehicle {
            road,
            lane_key: (side as i32) * (lane as i32 + 1),
            direction,
            lateral_m: lateral,
            length_m: length,
            s_m,
            v_mps: v,
            schedule,
            max_accel: accel,
            bodies,
            is_ego: false,
        }
    }

    /// Places moving vehicles, cyclists, parked vehicles and pedestrians, simulates them and
    /// returns the ego track.
    fn place_traffic(&mut self, net: &RoadNetwork) -> Track {
        let roads = net.roads().to_vec();
        let main = roads[0].section;
        let ego_lane = if main.lanes_per_direction > 1 {
            self.rng.random_range(0..main.lanes_per_direction)
        } else {
            0
        };
        let ego_schedule = {
            let max_v = self.config.max_ego_speed_mps;
            let style: f64 = self.rng.random();
            let (lo, hi) = if style < 0.15 {
                (0.0, 0.1f64.max(max_v * 0.3))
            } else if style < 0.4 {
                (max_v * 0.25, max_v * 0.6)
            } else {
                (max_v * 0.45, max_v)
            };
            self.speed_schedule(lo, hi, 0.12)
        };
        let ego_side = self.drive_sign;
        let mut sims = vec![SimVehicle {
            road: 0,
            lane_key: (ego_side as i32) * (ego_lane as i32 + 1),
            direction: 1.0,
            lateral_m: ego_side * main.lane_center_offset_m(ego_lane),
            length_m: 4.6,
            s_m: EGO_START_S_M,
            v_mps: ego_schedule[0].1,
            schedule: ego_schedule,
            max_accel: 1.8,
            bodies: Vec::new(),
            is_ego: true,
        }];

        // Moving vehicles and two-wheelers, per road, direction and lane.
        for (r, road) in roads.iter().enumerate() {
            let len = road.path.length_m();
            for direction in [1.0, -1.0] {
                for lane in 0..road.section.lanes_per_direction {
                    let mean_gap = 100.0 / self.config.vehicle_density.max(1e-6);
                    if self.config.vehicle_density <= 0.0 {
                        continue;
                    }
                    let mut s = self.rng.random_range(0.0..mean_gap.min(len));
                    while s < len {
                        let kind = self.random_kind();
                        let ego_lane_here = r == 0
                            && direction > 0.0
                            && lane == ego_lane
                            && (s - EGO_START_S_M).abs() < 18.0;
                        if !ego_lane_here {
                            let sim = self.new_sim(net, r, direction, lane, s, kind);
                            sims.push(sim);
                        }
                        s += 14.0 + self.rng.random_range(0.2..1.8) * mean_gap;
                    }
                }
                if self.config.cyclist_density > 0.0 {
                    let outer_lane = road.section.lanes_per_direction - 1;
                    let mean_gap = 100.0 / self.config.cyclist_density;
                    let mut s = self.rng.random_range(0.0..mean_gap.min(len));
                    while s < len {
                        let near_ego =
                            r == 0 && direction > 0.0 && (s - EGO_START_S_M).abs() < 25.0;
                        if !near_ego {
                            let kind = if self.rng.random_bool(0.6) {
                                VehicleKind::Bicycle
                            } else {
                                VehicleKind::Motorcycle
                            };
                            let sim = self.new_sim(net, r, direction, outer_lane, s, kind);
                            sims.push(sim);
                        }
                        s += 20.0 + self.rng.random_range(0.2..1.8) * mean_gap;
                    }
                }
            }
        }

        drop_initial_overlaps(&mut sims);
        // Simulate, drop vehicles that collide with others (cross traffic at junctions), repeat.
        let mut samples = simulate(&sims, &roads, self.config.duration_secs);
        for _ in 0..4 {
            let tracks: Vec<Track> = sims
                .iter()
                .zip(&samples)
                .map(|(v, s)| vehicle_track(v, &roads, s))
                .collect();
            let drop = colliding(&sims, &tracks, self.config.duration_secs);
            if drop.is_empty() {
                break;
            }
            let mut keep = vec![true; sims.len()];
            for i in drop {
                keep[i] = false;
            }
            let mut k = keep.iter();
            sims.retain(|_| *k.next().unwrap_or(&true));
            samples = simulate(&sims, &roads, self.config.duration_secs);
        }
        let mut ego_track = None;
        let mut vehicle_tracks = Vec::new();
        for (v, s) in sims.iter().zip(&samples) {
            let mut track = vehicle_track(v, &roads, s);
            if v.is_ego {
                track.unbounded = true;
                ego_track = Some(track);
                continue;
            }
            let ti = self.tracks.len();
            self.tracks.push(track.clone());
            vehicle_tracks.push((
                track,
                v.length_m,
                v.bodies.first().map_or(2.0, |b| b.0.1[1]),
            ));
            for (body, offset) in v.bodies.clone() {
                self.add_object(
                    body,
                    Motion::Track {
                        track: ti,
                        s_offset_m: offset,
                    },
                );
            }
        }
        let ego_track = ego_track.unwrap_or_else(|| {
            panic!("World generation: the ego vehicle was dropped from the simulation (bug)")
        });

        self.place_pedestrians(net, &ego_track, &vehicle_tracks);
        ego_track
    }

    fn place_parked(&mut self, net: &RoadNetwork) {
        if self.config.parked_fraction <= 0.0 {
            return;
        }
        let roads = net.roads().to_vec();
        for road in &roads {
            let sec = road.section;
            if sec.parking_width_m <= 0.0 {
                continue;
            }
            for side in [1.0, -1.0] {
                let direction = side * self.drive_sign;
                let lateral =
                    side * (sec.carriageway_half_width_m() + sec.parking_width_m / 2.0 - 0.1);
                let mut s = 3.0;
                while s < road.path.length_m() - 3.0 {
                    if !self.rng.random_bool(self.config.parked_fraction.min(1.0)) {
                        s += 6.0;
                        continue;
                    }
                    let r: f64 = self.rng.random();
                    let (built, bays) = if r < 0.85 {
                        (build_car(&mut self.rng), 1.0)
                    } else if r < 0.95 {
                        let l = self.rng.random_range(6.0..8.0f32);
                        (build_truck(&mut self.rng, l), 2.0)
                    } else {
                        (build_trailer(&mut self.rng), 2.0)
                    };
                    let sc = s + 3.0 * bays - 3.0;
                    let p = road.path.eval(sc);
                    let center = p.position + p.left() * lateral;
                    let yaw = p.heading_rad
                        + if direction < 0.0 { PI } else { 0.0 }
                        + self.rng.random_range(-0.03..0.03);
                    let half = DVec2::new(built.1[0] / 2.0, built.1[1] / 2.0);
                    let f = Footprint { center, half, yaw };
                    if self.claim(net, f, &[GroundZone::Parking], 1.0) {
                        self.add_static(built, center, 0.0, yaw);
                    }
                    s += 6.0 * bays;
                }
            }
        }
    }

    fn walk_schedule(
        &mut self,
        len: f64,
        start_s: f64,
        direction: f64,
        wait_secs: f64,
        speed: f64,
        pause_p: f64,
    ) -> Vec<f64> {
        let n = ((self.config.duration_secs + 2.0) / TRACK_DT_SECS).ceil() as usize + 1;
        let mut out = Vec::with_capacity(n);
        let mut s = start_s;
        let mut pause_until = wait_secs;
        let mut next_decision = wait_secs + self.rng.random_range(2.0..6.0);
        for i in 0..n {
            let t = i as f64 * TRACK_DT_SECS;
            out.push(s);
            if t >= next_decision {
                if self.rng.random_bool(pause_p) {
                    pause_until = t + self.rng.random_range(1.0..4.0);
                }
                next_decision = t + self.rng.random_range(3.0..7.0);
            }
            if t >= pause_until {
                s = (s + direction * speed * TRACK_DT_SECS).clamp(0.0, len);
            }
        }
        out
    }

    fn place_pedestrians(
        &mut self,
        net: &RoadNetwork,
        ego: &Track,
        vehicles: &[(Track, f64, f64)],
    ) {
        if self.config.pedestrian_density <= 0.0 {
            return;
        }
        let roads = net.roads().to_vec();
        let mut walkers: Vec<SimWalker> = Vec::new();
        for road in &roads {
            let sec = road.section;
            let len = road.path.length_m();
            for side in [1.0, -1.0] {
                let expected = len / 100.0 * self.config.pedestrian_density;
                let count =
                    expected.floor() as usize + usize::from(self.rng.random_bool(expected.fract()));
                for _ in 0..count {
                    let s0 = self.rng.random_range(0.0..len);
                    let lateral = side
                        * (sec.road_half_width_m()
                            + self
                                .rng
                                .random_range(0.4..(sec.sidewalk_width_m - 0.4).max(0.5)));
                    let direction = if self.rng.random_bool(0.5) { 1.0 } else { -1.0 };
                    let standing = self.rng.random_bool(0.15);
                    let speed = if standing {
                        0.0
                    } else {
                        self.rng.random_range(0.9..1.6)
                    };
                    let s = self.walk_schedule(len, s0, direction, 0.0, speed, 0.15);
                    let track = Track {
                        path: road.path.clone(),
                        lateral_offset_m: lateral,
                        direction,
                        base_height_m: KERB_HEIGHT_M,
                        s_m: s,
                        unbounded: false,
                    };
                    let body = build_pedestrian(&mut self.rng);
                    walkers.push(SimWalker { track, body });
                }
                // Pedestrians crossing this road.
                let crossings =
                    (len / 100.0 * self.config.pedestrian_density * 0.25).round() as usize;
                for _ in 0..crossings {
                    let sc = self.rng.random_range(0.0..len);
                    let p = road.path.eval(sc);
                    let half = sec.road_half_width_m() + 1.0;
                    let (a, b) = if side > 0.0 {
                        (-half, half)
                    } else {
                        (half, -half)
                    };
                    let path = Path::straight(p.position + p.left() * a, p.position + p.left() * b);
                    let wait = self
                        .rng
                        .random_range(0.0..self.config.duration_secs.max(1.0));
                    let speed = self.rng.random_range(1.1..1.7);
                    let s = self.walk_schedule(path.length_m(), 0.0, 1.0, wait, speed, 0.0);
                    let track = Track {
                        path,
                        lateral_offset_m: 0.0,
                        direction: 1.0,
                        base_height_m: 0.0,
                        s_m: s,
                        unbounded: false,
                    };
                    let body = build_pedestrian(&mut self.rng);
                    walkers.push(SimWalker { track, body });
                }
            }
        }
        // Walkers stop in front of scenery (poles, trees, bins) and are dropped when they
        // start inside it, or when any vehicle (or the ego) would run them over.
        let n_t = (self.config.duration_secs / 0.25).ceil() as usize + 1;
        for mut walker in walkers {
            if !self.stop_at_obstacles(&mut walker.track) {
                continue;
            }
            let mut hit = false;
            'time: for k in 0..n_t {
                let t = k as f64 * 0.25;
                let Some((wp, _)) = walker.track.pose_at(t, 0.0) else {
                    continue;
                };
                let wf = Footprint {
                    center: wp.truncate(),
                    half: DVec2::splat(0.5),
                    yaw: 0.0,
                };
                let ego_f = ego.pose_at(t, 0.0).map(|(p, y)| Footprint {
                    center: p.truncate(),
                    half: DVec2::new(3.5, 1.6),
                    yaw: y,
                });
                if ego_f.is_some_and(|f| f.overlaps(&wf)) {
                    hit = true;
                    break;
                }
                for (track, length, width) in vehicles {
                    if let Some((p, y)) = track.pose_at(t, 0.0) {
                        let f = Footprint {
                            center: p.truncate(),
                            half: DVec2::new(length / 2.0 + 1.0, width / 2.0 + 0.3),
                            yaw: y,
                        };
                        if f.overlaps(&wf) {
                            hit = true;
                            break 'time;
                        }
                    }
                }
            }
            if hit {
                continue;
            }
            let ti = self.tracks.len();
            self.tracks.push(walker.track);
            self.add_object(
                walker.body,
                Motion::Track {
                    track: ti,
                    s_offset_m: 0.0,
                },
            );
        }
    }

    /// Freezes a walker's track just before it would walk into occupied scenery; `false` when
    /// it starts inside scenery.
    fn stop_at_obstacles(&self, track: &mut Track) -> bool {
        const STEP: usize = 5;
        let mut last_free: Option<usize> = None;
        for i in (0..track.s_m.len()).step_by(STEP) {
            let t = i as f64 * TRACK_DT_SECS;
            let Some((p, _)) = track.pose_at(t, 0.0) else {
                continue;
            };
            let f = Footprint {
                center: p.truncate(),
                half: DVec2::splat(0.3),
                yaw: 0.0,
            };
            if !self.occupancy.is_free(&f) {
                let Some(j) = last_free else { return false };
                let s = track.s_m[j];
                for v in &mut track.s_m[j..] {
                    *v = s;
                }
                return true;
            }
            last_free = Some(i);
        }
        true
    }

    // -- Static scenery ---------------------------------------------------------------------

    fn place_static(&mut self, net: &RoadNetwork, bounds: (DVec2, DVec2)) {
        let density = self.config.static_density;
        if density <= 0.0 {
            return;
        }
        let roads = net.roads().to_vec();
        // Keep the ego's initial surroundings free of scenery overlapping the route.
        for road in &roads {
            for side in [1.0, -1.0] {
                self.place_roadside(net, road, side, density);
            }
        }
        // Scattered vegetation on open terrain.
        let area = (bounds.1.x - bounds.0.x) * (bounds.1.y - bounds.0.y);
        let count = (area / 500.0 * density) as usize;
        for _ in 0..count {
            let p = DVec2::new(
                self.rng.random_range(bounds.0.x..bounds.1.x),
                self.rng.random_range(bounds.0.y..bounds.1.y),
            );
            let built = if self.rng.random_bool(0.6) {
                let scale = self.rng.random_range(0.8..1.5);
                build_tree(&mut self.rng, scale)
            } else {
                build_bush(&mut self.rng)
            };
            let f = Footprint {
                center: p,
                half: DVec2::splat(built.1[0] / 2.0),
                yaw: 0.0,
            };
            if self.claim(net, f, &[GroundZone::Terrain], 1.0) {
                self.add_static(built, p, KERB_HEIGHT_M, 0.0);
            }
        }
    }

    fn place_roadside(&mut self, net: &RoadNetwork, road: &Road, side: f64, density: f64) {
        let sec = road.section;
        let len = road.path.length_m();
        let kerb = sec.road_half_width_m();
        let outer = sec.outer_half_width_m();
        let sidewalk = [GroundZone::Sidewalk];

        // Street lights near the kerb, arm over the road.
        let mut s = self.rng.random_range(0.0..15.0);
        while s < len {
            let p = road.path.eval(s);
            let c = p.position + p.left() * side * (kerb + 0.35);
            let f = Footprint {
                center: c,
                half: DVec2::splat(0.25),
                yaw: p.heading_rad,
            };
            if self.rng.random_bool((0.8 * density).min(1.0)) && self.claim(net, f, &sidewalk, 0.3)
            {
                let built = build_street_light(&mut self.rng);
                // Object +x points from the kerb towards the centreline.
                let yaw = (-side * p.left()).to_angle();
                self.add_static(built, c, KERB_HEIGHT_M, yaw);
            }
            s += self.rng.random_range(22.0..36.0);
        }
        // Traffic signs facing oncoming traffic.
        let mut s = self.rng.random_range(5.0..40.0);
        while s < len {
            let p = road.path.eval(s);
            let c = p.position + p.left() * side * (kerb + 0.5);
            let f = Footprint {
                center: c,
                half: DVec2::new(0.2, 0.45),
                yaw: p.heading_rad,
            };
            if self.claim(net, f, &sidewalk, 0.3) {
                let built = build_sign(&mut self.rng);
                let yaw = p.heading_rad
                    + if side * self.drive_sign > 0.0 {
                        PI
                    } else {
                        0.0
                    };
                self.add_static(built, c, KERB_HEIGHT_M, yaw);
            }
            s += self.rng.random_range(35.0..90.0) / density.max(0.1);
        }
        // Bins on the sidewalk.
        let mut s = self.rng.random_range(0.0..30.0);
        while s < len {
            let p = road.path.eval(s);
            let c = p.position + p.left() * side * (outer - 0.5);
            let f = Footprint {
                center: c,
                half: DVec2::splat(0.35),
                yaw: p.heading_rad,
            };
            if sec.sidewalk_width_m > 2.5 && self.claim(net, f, &sidewalk, 0.3) {
                let built = build_bin();
                self.add_static(built, c, KERB_HEIGHT_M, p.heading_rad);
            }
            s += self.rng.random_range(25.0..70.0) / density.max(0.1);
        }
        // Sidewalk trees.
        if sec.sidewalk_width_m >= 2.8 && self.rng.random_bool(0.5) {
            let mut s = self.rng.random_range(0.0..10.0);
            while s < len {
                let p = road.path.eval(s);
                let c = p.position + p.left() * side * (kerb + sec.sidewalk_width_m * 0.6);
                let f = Footprint {
                    center: c,
                    half: DVec2::splat(0.5),
                    yaw: 0.0,
                };
                if self.claim(net, f, &sidewalk, 0.3) {
                    let built = build_tree(&mut self.rng, 0.85);
                    self.add_static(built, c, KERB_HEIGHT_M, 0.0);
                }
                s += self.rng.random_range(8.0..16.0);
            }
        }

        // Blocks beyond the sidewalk: urban, suburban, green or a construction site.
        let mut s = 0.0;
        while s < len {
            let block_len = self.rng.random_range(40.0..90.0);
            let style: f64 = self.rng.random();
            let end = (s + block_len).min(len);
            if style < 0.45 * density.min(1.5) {
                self.place_buildings(net, road, side, s, end, true);
            } else if style < 0.7 {
                self.place_buildings(net, road, side, s, end, false);
            } else if style < 0.93 {
                self.place_green(net, road, side, s, end, density);
            } else {
                self.place_construction(net, road, side, s, end);
            }
            s = end;
        }
    }

    fn place_buildings(
        &mut self,
        net: &RoadNetwork,
        road: &Road,
        side: f64,
        s0: f64,
        s1: f64,
        urban: bool,
    ) {
        let outer = road.section.outer_half_width_m();
        let mut s = s0 + self.rng.random_range(0.0..4.0);
        while s < s1 {
            let (front, depth, height, setback, gap) = if urban {
                (
                    self.rng.random_range(9.0..28.0),
                    self.rng.random_range(10.0..22.0),
                    self.rng.random_range(7.0..24.0),
                    self.rng.random_range(0.6..3.0),
                    self.rng.random_range(0.5..4.0),
                )
            } else {
                (
                    self.rng.random_range(8.0..13.0),
                    self.rng.random_range(8.0..12.0),
                    self.rng.random_range(4.0..8.0),
                    self.rng.random_range(3.0..8.0),
                    self.rng.random_range(3.0..10.0),
                )
            };
            let sc = s + front / 2.0;
            let p = road.path.eval(sc);
            let center = p.position + p.left() * side * (outer + setback + depth / 2.0);
            let f = Footprint {
                center,
                half: DVec2::new(front / 2.0, depth / 2.0),
                yaw: p.heading_rad,
            };
            let inflated = Footprint {
                half: f.half + 0.3,
                ..f
            };
            if self.claim(net, inflated, &[GroundZone::Terrain], 2.0) {
                let built = build_building(front as f32, depth as f32, height as f32);
                self.add_static(built, center, KERB_HEIGHT_M, p.heading_rad);
                if !urban {
                    // A front fence or hedge between the house and the sidewalk.
                    let fc = p.position + p.left() * side * (outer + setback * 0.5);
                    let ff = Footprint {
                        center: fc,
                        half: DVec2::new(front / 2.0, 0.5),
                        yaw: p.heading_rad,
                    };
                    if self.rng.random_bool(0.6) && self.claim(net, ff, &[GroundZone::Terrain], 1.0)
                    {
                        let built = if self.rng.random_bool(0.5) {
                            build_fence(front as f32, self.rng.random_range(1.0..1.8))
                        } else {
                            build_hedge(front as f32, self.rng.random_range(0.8..1.6))
                        };
                        self.add_static(built, fc, KERB_HEIGHT_M, p.heading_rad);
                    }
                }
            }
            s += front + gap;
        }
    }

    fn place_green(
        &mut self,
        net: &RoadNetwork,
        road: &Road,
        side: f64,
        s0: f64,
        s1: f64,
        density: f64,
    ) {
        let outer = road.section.outer_half_width_m();
        let mut s = s0;
        while s < s1 {
            let p = road.path.eval(s);
            let lateral = outer + self.rng.random_range(1.0..18.0);
            let c = p.position + p.left() * side * lateral;
            let built = if self.rng.random_bool(0.55) {
                let scale = self.rng.random_range(0.8..1.4);
                build_tree(&mut self.rng, scale)
            } else {
                build_bush(&mut self.rng)
            };
            let f = Footprint {
                center: c,
                half: DVec2::splat(built.1[0] * 0.35),
                yaw: 0.0,
            };
            if self.claim(net, f, &[GroundZone::Terrain], 1.0) {
                self.add_static(built, c, KERB_HEIGHT_M, 0.0);
            }
            s += self.rng.random_range(2.0..7.0) / density.max(0.2);
        }
    }

    fn place_construction(&mut self, net: &RoadNetwork, road: &Road, side: f64, s0: f64, s1: f64) {
        let sec = road.section;
        let outer = sec.outer_half_width_m();
        // A machine on the terrain behind a line of barriers.
        let sc = 0.5 * (s0 + s1);
        let p = road.path.eval(sc);
        let built = build_construction(&mut self.rng);
        let depth = built.1[1];
        let c = p.position + p.left() * side * (outer + 3.0 + depth);
        let yaw = p.heading_rad + self.rng.random_range(-0.6..0.6);
        let f = Footprint {
            center: c,
            half: DVec2::new(built.1[0] / 2.0 + 0.5, built.1[1] / 2.0 + 0.5),
            yaw,
        };
        if self.claim(net, f, &[GroundZone::Terrain], 1.0) {
            self.add_static(built, c, KERB_HEIGHT_M, yaw);
        }
        let mut s = s0 + 2.0;
        while s < s1 - 2.0 {
            let p = road.path.eval(s);
            let bc = p.position + p.left() * side * (outer + 1.0);
            let built = build_barrier(2.0);
            let f = Footprint {
                center: bc,
                half: DVec2::new(1.0, 0.3),
                yaw: p.heading_rad,
            };
            if self.claim(net, f, &[GroundZone::Terrain], 0.5) {
                self.add_static(built, bc, KERB_HEIGHT_M, p.heading_rad);
            }
            s += 2.3;
        }
        // Cones along the kerb (on the parking strip when there is one, else on the sidewalk).
        let (lateral, zone, z) = if sec.parking_width_m > 0.0 {
            (
                sec.carriageway_half_width_m() + 0.5,
                GroundZone::Parking,
                0.0,
            )
        } else {
            (
                sec.road_half_width_m() + 0.4,
                GroundZone::Sidewalk,
                KERB_HEIGHT_M,
            )
        };
        let mut s = s0 + 1.0;
        while s < s1 - 1.0 {
            let p = road.path.eval(s);
            let cc = p.position + p.left() * side * lateral;
            let f = Footprint {
                center: cc,
                half: DVec2::splat(0.2),
                yaw: 0.0,
            };
            if self.claim(net, f, &[zone], 0.2) {
                self.add_static(build_cone(), cc, z, 0.0);
            }
            s += self.rng.random_range(2.5..4.0);
        }
    }
}

/// The track of a simulated vehicle.
fn vehicle_track(v: &SimVehicle, roads: &[Road], s: &[f64]) -> Track {
    Track {
        path: roads[v.road].path.clone(),
        lateral_offset_m: v.lateral_m,
        direction: v.direction,
        base_height_m: 0.0,
        s_m: s.to_vec(),
        unbounded: false,
    }
}

/// Removes vehicles spawned too close behind another one in the same lane (the ego stays).
fn drop_initial_overlaps(sims: &mut Vec<SimVehicle>) {
    let mut lanes: BTreeMap<(usize, i32), Vec<usize>> = BTreeMap::new();
    for (i, v) in sims.iter().enumerate() {
        lanes.entry((v.road, v.lane_key)).or_default().push(i);
    }
    let mut keep = vec![true; sims.len()];
    for members in lanes.values() {
        let mut order = members.clone();
        order.sort_by(|&a, &b| {
            let pa = sims[a].direction * sims[a].s_m;
            let pb = sims[b].direction * sims[b].s_m;
            pb.total_cmp(&pa).then(a.cmp(&b))
        });
        let mut leader: Option<usize> = None;
        for &i in &order {
            if let Some(l) = leader {
                let gap = sims[i].direction * (sims[l].s_m - sims[i].s_m)
                    - 0.5 * (sims[l].length_m + sims[i].length_m);
                let needed = 3.0 + 1.0 * sims[i].v_mps;
                if gap < needed {
                    if sims[i].is_ego {
                        keep[l] = false;
                    } else {
                        keep[i] = false;
                        continue;
                    }
                }
            }
            leader = Some(i);
        }
    }
    let mut k = keep.iter();
    sims.retain(|_| *k.next().unwrap_or(&true));
}

/// Car-following simulation (intelligent driver model) of all vehicles; returns each vehicle's
/// arc length at every [`TRACK_DT_SECS`] step over `duration + 2 s`.
fn simulate(sims: &[SimVehicle], roads: &[Road], duration_secs: f64) -> Vec<Vec<f64>> {
    const HEADWAY_SECS: f64 = 1.3;
    const MIN_GAP_M: f64 = 2.5;
    const COMFORT_DECEL: f64 = 2.5;
    let n_steps = ((duration_secs + 2.0) / TRACK_DT_SECS).ceil() as usize + 1;
    let mut lanes: BTreeMap<(usize, i32), Vec<usize>> = BTreeMap::new();
    for (i, v) in sims.iter().enumerate() {
        lanes.entry((v.road, v.lane_key)).or_default().push(i);
    }
    let mut s: Vec<f64> = sims.iter().map(|v| v.s_m).collect();
    let mut vel: Vec<f64> = sims.iter().map(|v| v.v_mps).collect();
    let mut out: Vec<Vec<f64>> = sims.iter().map(|_| Vec::with_capacity(n_steps)).collect();
    let mut accel = vec![0.0; sims.len()];
    for step in 0..n_steps {
        let t = step as f64 * TRACK_DT_SECS;
        for (i, o) in out.iter_mut().enumerate() {
            o.push(s[i]);
        }
        for members in lanes.values() {
            let mut order = members.clone();
            // Leaders first: largest progress along the direction of travel.
            order.sort_by(|&a, &b| {
                let pa = sims[a].direction * s[a];
                let pb = sims[b].direction * s[b];
                pb.total_cmp(&pa).then(a.cmp(&b))
            });
            for (rank, &i) in order.iter().enumerate() {
                let v = &sims[i];
                let path = &roads[v.road].path;
                let lookahead = 6.0 + 2.5 * vel[i];
                let k = path.max_abs_curvature(s[i], s[i] + v.direction * lookahead);
                let v_curve = if k > 1e-6 {
                    (LATERAL_ACCEL_MPS2 / k).sqrt()
                } else {
                    f64::MAX
                };
                let v0 = v.desired_speed(t).min(v_curve);
                let a_max = v.max_accel;
                let free = if v0 < 0.3 {
                    if vel[i] > 0.0 { -COMFORT_DECEL } else { 0.0 }
                } else {
                    a_max * (1.0 - (vel[i] / v0).powi(4))
                };
                let interaction = if rank > 0 {
                    let lead = order[rank - 1];
                    let gap =
                        v.direction * (s[lead] - s[i]) - 0.5 * (sims[lead].length_m + v.length_m);
                    let dv = vel[i] - vel[lead];
                    let s_star = MIN_GAP_M
                        + (vel[i] * HEADWAY_SECS
                            + vel[i] * dv / (2.0 * (a_max * COMFORT_DECEL).sqrt()))
                        .max(0.0);
                    -a_max * (s_star / gap.max(0.1)).powi(2)
                } else {
                    0.0
                };
                let a = free + interaction;
                accel[i] = a.clamp(-8.0, a_max);
            }
        }
        for i in 0..sims.len() {
            let v_new = (vel[i] + accel[i] * TRACK_DT_SECS).max(0.0);
            s[i] += sims[i].direction * 0.5 * (vel[i] + v_new) * TRACK_DT_SECS;
            vel[i] = v_new;
        }
    }
    out
}

/// Indices of vehicles to drop because they overlap another vehicle at some time (cross traffic
/// meeting at junctions). The ego is never dropped; of a colliding pair the later one goes.
fn colliding(sims: &[SimVehicle], tracks: &[Track], duration_secs: f64) -> Vec<usize> {
    let n_t = (duration_secs / 0.25).ceil() as usize + 1;
    let mut drop = std::collections::BTreeSet::new();
    for k in 0..n_t {
        let t = k as f64 * 0.25;
        let feet: Vec<Option<Footprint>> = sims
            .iter()
            .zip(tracks)
            .map(|(v, tr)| {
                let mid = 0.0;
                let (p, y) = if v.is_ego {
                    let mut t2 = tr.clone();
                    t2.unbounded = true;
                    t2.pose_at(t, 0.0)?
                } else {
                    tr.pose_at(t, mid)?
                };
                let width = v.bodies.first().map_or(1.9, |b| b.0.1[1]);
                Some(Footprint {
                    center: p.truncate(),
                    half: DVec2::new(v.length_m / 2.0 + 0.5, width / 2.0 + 0.2),
                    yaw: y,
                })
            })
            .collect();
        for i in 0..sims.len() {
            let Some(fi) = feet[i] else { continue };
            if drop.contains(&i) {
                continue;
            }
            for j in (i + 1)..sims.len() {
                if drop.contains(&j) {
                    continue;
                }
                let Some(fj) = feet[j] else { continue };
                let same_lane =
                    sims[i].road == sims[j].road && sims[i].lane_key == sims[j].lane_key;
                if same_lane {
                    continue;
                }
                if fi.overlaps(&fj) {
                    let victim = if sims[j].is_ego { i } else { j };
                    drop.insert(victim);
                }
            }
        }
    }
    drop.into_iter().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generation_is_deterministic() {
        let config = WorldConfig {
            seed: 3,
            ..WorldConfig::default()
        };
        let a = World::generate(&config);
        let b = World::generate(&config);
        assert_eq!(a.objects(), b.objects());
        assert_eq!(a.global_from_ego(7.3), b.global_from_ego(7.3));
        assert!(
            a.objects().len() > 100,
            "only {} objects",
            a.objects().len()
        );
        let c = World::generate(&WorldConfig { seed: 4, ..config });
        assert_ne!(a.global_from_ego(7.3), c.global_from_ego(7.3));
    }

    #[test]
    fn ego_pose_is_level_smooth_and_within_the_speed_limit() {
        for seed in 0..6 {
            let world = World::generate(&WorldConfig {
                seed,
                ..WorldConfig::default()
            });
            let mut prev = world.global_from_ego(0.0);
            assert_eq!(prev.translation.z, 0.0);
            let dt = 0.1;
            for k in 1..=200 {
                let pose = world.global_from_ego(k as f64 * dt);
                let v = (pose.translation - prev.translation).length() / dt;
                assert!(
                    v <= world.config().max_ego_speed_mps + 0.5,
                    "seed {seed}: {v} m/s"
                );
                let dyaw = wrap_angle(pose.yaw_rad() - prev.yaw_rad()).abs();
                assert!(dyaw < 0.12, "seed {seed}: yaw jump {dyaw} rad in {dt} s");
                let up = pose.rotation * DVec3::Z;
                assert!((up.z - 1.0).abs() < 1e-12);
                prev = pose;
            }
        }
    }

    #[test]
    fn the_ego_turns_in_some_scenes_and_drives_in_most() {
        let mut turned = 0;
        let mut moved = 0;
        for seed in 0..12 {
            let world = World::generate(&WorldConfig {
                seed,
                ..WorldConfig::default()
            });
            let a = world.global_from_ego(0.0);
            let b = world.global_from_ego(20.0);
            if wrap_angle(b.yaw_rad() - a.yaw_rad()).abs() > 1.0 {
                turned += 1;
            }
            if (b.translation - a.translation).length() > 30.0 {
                moved += 1;
            }
        }
        assert!(turned >= 2, "only {turned} of 12 scenes turn by > 1 rad");
        assert!(moved >= 6, "only {moved} of 12 scenes drive > 30 m");
    }

    #[test]
    fn agents_move_independently_between_t_and_t_plus_one_second() {
        let world = World::generate(&WorldConfig {
            seed: 5,
            ..WorldConfig::default()
        });
        let t = 6.0;
        let before: BTreeMap<u32, ObjectBox> = world
            .annotations(t)
            .into_iter()
            .map(|b| (b.object_id, b))
            .collect();
        let after = world.annotations(t + 1.0);
        let mut moving_vehicles = 0;
        let mut moving_pedestrians = 0;
        for b in &after {
            let Some(a) = before.get(&b.object_id) else {
                continue;
            };
            let d = (b.center_m - a.center_m).length();
            if d > 0.5 && b.class == WorldClass::Pedestrian {
                moving_pedestrians += 1;
            }
            if d > 2.0 && b.class == WorldClass::Car {
                moving_vehicles += 1;
            }
            if !b.is_dynamic {
                assert_eq!(d, 0.0, "static object {} moved", b.object_id);
            }
        }
        assert!(moving_vehicles >= 3, "{moving_vehicles} moving cars");
        assert!(
            moving_pedestrians >= 3,
            "{moving_pedestrians} moving pedestrians"
        );
        // Some vehicles drive against the ego's direction.
        let ego_dir = world.ego_velocity_mps(t);
        let oncoming = after
            .iter()
            .filter(|b| b.velocity_mps.length() > 2.0 && b.velocity_mps.dot(ego_dir) < 0.0)
            .count();
        assert!(
            ego_dir.length() < 0.5 || oncoming > 0,
            "no oncoming traffic"
        );
    }

    #[test]
    fn vehicles_never_overlap_each_other_or_the_ego() {
        for seed in 0..12 {
            let world = World::generate(&WorldConfig {
                seed,
                ..WorldConfig::default()
            });
            let mut checked = 0;
            for k in 0..40 {
                let t = k as f64 * 0.5;
                let ego = world.global_from_ego(t);
                let ego_f = Footprint {
                    center: ego.translation.truncate(),
                    half: DVec2::new(2.3, 0.95),
                    yaw: ego.yaw_rad(),
                };
                let boxes: Vec<ObjectBox> = world
                    .annotations(t)
                    .into_iter()
                    .filter(|b| b.is_dynamic && b.class != WorldClass::Pedestrian)
                    .collect();
                let feet: Vec<Footprint> = boxes
                    .iter()
                    .map(|b| Footprint {
                        center: b.center_m.truncate(),
                        // Shrunk a little: footprints are bounding boxes of rounder shapes.
                        half: DVec2::new(b.size_wlh_m[1] / 2.0 - 0.3, b.size_wlh_m[0] / 2.0 - 0.1),
                        yaw: b.yaw_rad,
                    })
                    .collect();
                for (i, fi) in feet.iter().enumerate() {
                    assert!(
                        !fi.overlaps(&ego_f),
                        "seed {seed} t {t}: {:?} overlaps the ego",
                        boxes[i]
                    );
                    for (j, fj) in feet.iter().enumerate().skip(i + 1) {
                        let hitched = boxes[j].class == WorldClass::Trailer
                            && boxes[j].object_id == boxes[i].object_id + 1;
                        if hitched {
                            continue;
                        }
                        assert!(
                            !fi.overlaps(fj),
                            "seed {seed} t {t}: {:?} overlaps {:?}",
                            boxes[i],
                            boxes[j]
                        );
                        checked += 1;
                    }
                }
            }
            assert!(checked > 1000, "only {checked} pairs checked");
        }
    }

    #[test]
    fn objects_keep_off_the_carriageway_except_traffic() {
        let world = World::generate(&WorldConfig {
            seed: 9,
            ..WorldConfig::default()
        });
        for o in world.objects() {
            let Motion::Static { base_m, .. } = o.motion else {
                continue;
            };
            let zone = world.ground_at(base_m.x, base_m.y).zone;
            match o.class {
                WorldClass::Car | WorldClass::Truck | WorldClass::Trailer => {
                    assert_eq!(zone, GroundZone::Parking, "parked {:?}", o.class);
                }
                WorldClass::TrafficCone => {
                    assert!(matches!(zone, GroundZone::Parking | GroundZone::Sidewalk));
                }
                _ => assert!(
                    !matches!(zone, GroundZone::Carriageway | GroundZone::Parking),
                    "{:?} {} on {zone:?}",
                    o.class,
                    o.id
                ),
            }
        }
    }
}
