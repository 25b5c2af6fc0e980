//! The generator: its state (the one seeded RNG, consumed in a fixed order), the sequence of
//! generation steps that yields a [`World`], and the placement bookkeeping every step shares
//! (ground footprints, the occupancy grid, claiming ground, adding objects).

use std::collections::BTreeMap;

use glam::{DVec2, Vec2, Vec3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::assets::Built;
use super::road_layout::Turn;
use super::{Motion, Object, Track, World, WorldConfig, wrap_angle};
use crate::raycast::BevGrid;
use crate::road::{GroundZone, Road, RoadNetwork};

/// Margin of terrain around the road network in which objects are placed (metres).
const WORLD_MARGIN_M: f64 = 40.0;

/// An oriented rectangle on the ground (placement bookkeeping).
#[derive(Debug, Clone, Copy)]
pub(super) struct Footprint {
    pub(super) center: DVec2,
    pub(super) half: DVec2,
    pub(super) yaw: f64,
}

impl Footprint {
    fn axes(&self) -> [DVec2; 2] {
        let (s, c) = self.yaw.sin_cos();
        [DVec2::new(c, s), DVec2::new(-s, c)]
    }

    pub(super) fn overlaps(&self, other: &Footprint) -> bool {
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
pub(super) struct Occupancy {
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

    pub(super) fn is_free(&self, f: &Footprint) -> bool {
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

pub(super) struct Generator {
    pub(super) config: WorldConfig,
    pub(super) rng: ChaCha8Rng,
    pub(super) drive_sign: f64,
    pub(super) roads: Vec<Road>,
    pub(super) turns: Vec<Turn>,
    pub(super) objects: Vec<Object>,
    pub(super) tracks: Vec<Track>,
    pub(super) occupancy: Occupancy,
}

impl Generator {
    pub(super) fn new(config: &WorldConfig) -> Self {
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

    pub(super) fn run(mut self) -> World {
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

    pub(super) fn add_object(&mut self, built: Built, motion: Motion) -> u32 {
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

    pub(super) fn add_static(&mut self, built: Built, base: DVec2, z: f64, yaw: f64) -> u32 {
        self.add_object(
            built,
            Motion::Static {
                base_m: base.extend(z),
                yaw_rad: wrap_angle(yaw),
            },
        )
    }

    /// Tries to claim `footprint` where every sample point is in one of `zones`.
    pub(super) fn claim(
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
}
