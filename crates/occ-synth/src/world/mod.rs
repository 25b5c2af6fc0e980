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
//!
//! Layout: this module holds the public types and [`World`]; generation lives in `generator`
//! (state, order of steps, placement bookkeeping), `road_layout`, `placement` (static objects),
//! `traffic`, `pedestrians` and `assets` (the object catalogue).

mod assets;
mod generator;
mod pedestrians;
mod placement;
mod road_layout;
mod traffic;

use std::f64::consts::{PI, TAU};

use glam::{DQuat, DVec2, DVec3, Vec2, Vec3};
use occ_core::Pose;
use serde::{Deserialize, Serialize};

use crate::classes::WorldClass;
use crate::raycast::{BevGrid, Material, Primitive, Shape, Snapshot};
use crate::road::{GroundSample, KERB_HEIGHT_M, Path, Road, RoadNetwork};

use generator::Generator;

/// Time step of the motion simulation and of the stored tracks (seconds).
pub const TRACK_DT_SECS: f64 = 0.05;
/// Arc length of the ego's start on the main road (metres): there is road behind the ego.
const EGO_START_S_M: f64 = 45.0;
/// Cell size of the BEV acceleration grid (metres).
const BEV_CELL_M: f32 = 3.0;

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
    /// The ego body pitches and rolls on its suspension ([`World::ego_tilt_rad`]) instead of
    /// staying level. The ground stays the plane z = 0 and the Occ3D grid stays level (the
    /// voxeliser's frame), so with a tilt of at most 1.5° a label at 40 m sits up to 1 m
    /// off the tilted ego frame's height: fine for testing geometry, a small label noise for
    /// training.
    pub ego_tilt: bool,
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
            ego_tilt: false,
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

    /// The ego pose `global_from_ego` at time `t`: z = 0, the track's yaw, and with
    /// [`WorldConfig::ego_tilt`] the pitch and roll of [`World::ego_tilt_rad`].
    pub fn global_from_ego(&self, t_secs: f64) -> Pose {
        let (p, yaw) = self.ego.pose_at(t_secs, 0.0).unwrap_or((DVec3::ZERO, 0.0));
        let mut rotation = DQuat::from_rotation_z(yaw);
        if self.config.ego_tilt {
            let (pitch, roll) = self.ego_tilt_rad(t_secs);
            rotation = (rotation * DQuat::from_rotation_y(pitch) * DQuat::from_rotation_x(roll))
                .normalize();
        }
        Pose::new(rotation, DVec3::new(p.x, p.y, 0.0))
    }

    /// `(pitch, roll)` of the ego body at time `t` (radians, about ego y and x; positive pitch
    /// lowers the nose, positive roll lowers the right side), each within ±1.5°: the nose dips
    /// 0.35° per m/s² of braking and rises under acceleration, the body rolls out of a turn by
    /// 0.45° per m/s² of lateral acceleration, and the road's unevenness adds two slow waves
    /// (0.25° of pitch over 6.1 s, 0.17° of roll over 4.3 s) whose phases come from the seed.
    pub fn ego_tilt_rad(&self, t_secs: f64) -> (f64, f64) {
        const H: f64 = 0.25;
        let planar = |t: f64| self.ego.pose_at(t, 0.0).unwrap_or((DVec3::ZERO, 0.0));
        let ((p0, y0), (p1, _), (p2, y2)) =
            (planar(t_secs - H), planar(t_secs), planar(t_secs + H));
        let speed_before = (p1 - p0).truncate().length() / H;
        let speed_after = (p2 - p1).truncate().length() / H;
        let accel = (speed_after - speed_before) / H;
        let speed = (p2 - p0).truncate().length() / (2.0 * H);
        let lateral = speed * wrap_angle(y2 - y0) / (2.0 * H);
        let phase = f64::from(crate::noise::unit_f32(crate::noise::mix64(
            self.config.seed ^ 0x7117,
        ))) * TAU;
        let limit = 1.5f64.to_radians();
        let pitch = -0.35f64.to_radians() * accel
            + 0.25f64.to_radians() * (TAU * t_secs / 6.1 + phase).sin();
        let roll = 0.45f64.to_radians() * lateral
            + 0.17f64.to_radians() * (TAU * t_secs / 4.3 + 2.0 * phase).sin();
        (pitch.clamp(-limit, limit), roll.clamp(-limit, limit))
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
}
