//! Ray casting against the world: analytic primitives (yaw-oriented boxes, vertical cylinders,
//! spheres), a 2-D uniform grid of primitive indices over the ground plane (BEV cells)
//! traversed with a 2-D DDA, and the two-level ground height field of [`crate::road`].
//!
//! [`Snapshot`] is the world frozen at one time: the static primitives and their grid are built
//! once per world, the moving ones once per snapshot. [`Snapshot::trace`] returns the nearest
//! hit. Everything is `f32` in world metres and free of shared mutable state, so rays can be
//! cast from many threads with bit-identical results.

use glam::{DVec2, Vec2, Vec3};

use crate::classes::WorldClass;
use crate::road::{GroundSample, GroundZone, KERB_HEIGHT_M, Marking, RoadNetwork};

/// Rays shorter than this are ignored (self-intersection guard, metres).
const T_EPS: f32 = 1e-4;

/// The shape of a primitive, in its own frame (centre at the origin, z up).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// An axis-aligned box in the primitive frame (the frame is yawed in the world).
    Box {
        /// Half extents along local x (length), y (width), z (height), metres.
        half_extents_m: Vec3,
    },
    /// A vertical cylinder.
    Cylinder {
        /// Radius (metres).
        radius_m: f32,
        /// Half height (metres).
        half_height_m: f32,
    },
    /// A sphere.
    Sphere {
        /// Radius (metres).
        radius_m: f32,
    },
}

impl Shape {
    /// Half extents of the shape's local bounding box (metres).
    pub fn local_half_extents(&self) -> Vec3 {
        match *self {
            Shape::Box { half_extents_m } => half_extents_m,
            Shape::Cylinder {
                radius_m,
                half_height_m,
            } => Vec3::new(radius_m, radius_m, half_height_m),
            Shape::Sphere { radius_m } => Vec3::splat(radius_m),
        }
    }
}

/// How a surface is textured by the camera (does not change its class).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Material {
    /// Uniform colour with fine noise.
    Plain,
    /// A vehicle cabin: windows on the sides, roof in body colour.
    Cabin,
    /// A building facade with a window grid.
    Facade,
    /// Leaves.
    Foliage,
    /// Tree bark.
    Bark,
    /// Horizontal white bands (cones, barriers).
    Striped,
    /// Skin (heads).
    Skin,
}

/// A posed primitive in world coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Primitive {
    /// The shape.
    pub shape: Shape,
    /// Centre of the shape (world metres).
    pub center: Vec3,
    /// Cosine of the yaw of the primitive frame.
    pub cos_yaw: f32,
    /// Sine of the yaw of the primitive frame.
    pub sin_yaw: f32,
    /// Semantic class.
    pub class: WorldClass,
    /// Texture.
    pub material: Material,
    /// Id of the object the primitive belongs to (texture seed, stable over time).
    pub instance: u32,
}

/// Result of a ray/primitive test in the primitive frame.
#[derive(Debug, Clone, Copy)]
struct LocalHit {
    t: f32,
    normal: Vec3,
    point: Vec3,
}

impl Primitive {
    /// Builds a primitive with world yaw `yaw_rad`.
    pub fn new(
        shape: Shape,
        center: Vec3,
        yaw_rad: f32,
        class: WorldClass,
        material: Material,
        instance: u32,
    ) -> Self {
        Self {
            shape,
            center,
            cos_yaw: yaw_rad.cos(),
            sin_yaw: yaw_rad.sin(),
            class,
            material,
            instance,
        }
    }

    /// World → local rotation of a vector (inverse yaw).
    #[inline]
    pub fn to_local(&self, v: Vec3) -> Vec3 {
        Vec3::new(
            self.cos_yaw * v.x + self.sin_yaw * v.y,
            -self.sin_yaw * v.x + self.cos_yaw * v.y,
            v.z,
        )
    }

    /// Local → world rotation of a vector.
    #[inline]
    pub fn to_world(&self, v: Vec3) -> Vec3 {
        Vec3::new(
            self.cos_yaw * v.x - self.sin_yaw * v.y,
            self.sin_yaw * v.x + self.cos_yaw * v.y,
            v.z,
        )
    }

    /// World-frame axis-aligned bounding box `(min, max)`.
    pub fn aabb(&self) -> (Vec3, Vec3) {
        let h = self.shape.local_half_extents();
        let ex = match self.shape {
            Shape::Box { .. } => Vec3::new(
                (self.cos_yaw * h.x).abs() + (self.sin_yaw * h.y).abs(),
                (self.sin_yaw * h.x).abs() + (self.cos_yaw * h.y).abs(),
                h.z,
            ),
            _ => h,
        };
        (self.center - ex, self.center + ex)
    }

    /// Whether world point `p` lies inside the primitive.
    pub fn contains(&self, p: Vec3) -> bool {
        let l = self.to_local(p - self.center);
        match self.shape {
            Shape::Box { half_extents_m: h } => {
                l.x.abs() <= h.x && l.y.abs() <= h.y && l.z.abs() <= h.z
            }
            Shape::Cylinder {
                radius_m,
                half_height_m,
            } => l.x * l.x + l.y * l.y <= radius_m * radius_m && l.z.abs() <= half_height_m,
            Shape::Sphere { radius_m } => l.length_squared() <= radius_m * radius_m,
        }
    }

    /// Nearest intersection with `t` in `(T_EPS, t_max)` of the ray `o + t d`.
    #[inline]
    fn intersect(&self, o: Vec3, d: Vec3, t_max: f32) -> Option<LocalHit> {
        let lo = self.to_local(o - self.center);
        let ld = self.to_local(d);
        match self.shape {
            Shape::Box { half_extents_m: h } => {
                let inv = ld.recip();
                let t0 = (-h - lo) * inv;
                let t1 = (h - lo) * inv;
                let tmin = t0.min(t1);
                let tmax = t0.max(t1);
                let t_near = tmin.max_element();
                let t_far = tmax.min_element();
                if !(t_near <= t_far && t_near > T_EPS && t_near < t_max) {
                    return None;
                }
                let normal = if t_near == tmin.x {
                    Vec3::new(-ld.x.signum(), 0.0, 0.0)
                } else if t_near == tmin.y {
                    Vec3::new(0.0, -ld.y.signum(), 0.0)
                } else {
                    Vec3::new(0.0, 0.0, -ld.z.signum())
                };
                Some(LocalHit {
                    t: t_near,
                    normal,
                    point: lo + ld * t_near,
                })
            }
            Shape::Cylinder {
                radius_m: r,
                half_height_m: hh,
            } => {
                let mut best: Option<LocalHit> = None;
                let a = ld.x * ld.x + ld.y * ld.y;
                if a > 1e-12 {
                    let b = lo.x * ld.x + lo.y * ld.y;
                    let c = lo.x * lo.x + lo.y * lo.y - r * r;
                    let disc = b * b - a * c;
                    if disc >= 0.0 {
                        let t = (-b - disc.sqrt()) / a;
                        if t > T_EPS && t < t_max {
                            let p = lo + ld * t;
                            if p.z.abs() <= hh {
                                best = Some(LocalHit {
                                    t,
                                    normal: Vec3::new(p.x / r, p.y / r, 0.0),
                                    point: p,
                                });
                            }
                        }
                    }
                }
                if ld.z.abs() > 1e-12 {
                    let cap_z = if ld.z < 0.0 { hh } else { -hh };
                    let t = (cap_z - lo.z) / ld.z;
                    let limit = best.map_or(t_max, |h| h.t);
                    if t > T_EPS && t < limit {
                        let p = lo + ld * t;
                        if p.x * p.x + p.y * p.y <= r * r {
                            best = Some(LocalHit {
                                t,
                                normal: Vec3::new(0.0, 0.0, cap_z.signum()),
                                point: p,
                            });
                        }
                    }
                }
                best
            }
            Shape::Sphere { radius_m: r } => {
                let b = lo.dot(ld);
                let c = lo.length_squared() - r * r;
                let a = ld.length_squared();
                let disc = b * b - a * c;
                if disc < 0.0 {
                    return None;
                }
                let t = (-b - disc.sqrt()) / a;
                if !(t > T_EPS && t < t_max) {
                    return None;
                }
                let p = lo + ld * t;
                Some(LocalHit {
                    t,
                    normal: p / r,
                    point: p,
                })
            }
        }
    }
}

/// A 2-D uniform grid over the ground plane holding primitive indices (CSR layout).
#[derive(Debug, Clone, PartialEq)]
pub struct BevGrid {
    origin: Vec2,
    cell_m: f32,
    dims: [usize; 2],
    starts: Vec<u32>,
    items: Vec<u32>,
}

impl BevGrid {
    /// Indexes `prims` in a grid with lower corner `origin`, cells of `cell_m` and `dims` cells.
    /// Primitives are clipped to the grid.
    pub fn build(prims: &[Primitive], origin: Vec2, cell_m: f32, dims: [usize; 2]) -> Self {
        assert!(
            cell_m > 0.0 && dims[0] > 0 && dims[1] > 0,
            "BevGrid: empty grid"
        );
        let num_cells = dims[0] * dims[1];
        let ranges: Vec<Option<[usize; 4]>> = prims
            .iter()
            .map(|p| {
                let (lo, hi) = p.aabb();
                let a = ((lo.truncate() - origin) / cell_m).floor();
                let b = ((hi.truncate() - origin) / cell_m).floor();
                if b.x < 0.0 || b.y < 0.0 || a.x >= dims[0] as f32 || a.y >= dims[1] as f32 {
                    return None;
                }
                Some([
                    a.x.max(0.0) as usize,
                    (b.x as usize).min(dims[0] - 1),
                    a.y.max(0.0) as usize,
                    (b.y as usize).min(dims[1] - 1),
                ])
            })
            .collect();
        let mut counts = vec![0u32; num_cells + 1];
        for r in ranges.iter().flatten() {
            for i in r[0]..=r[1] {
                for j in r[2]..=r[3] {
                    counts[i * dims[1] + j + 1] += 1;
                }
            }
        }
        for c in 1..=num_cells {
            counts[c] += counts[c - 1];
        }
        let starts = counts.clone();
        let mut fill = counts;
        let mut items = vec![0u32; starts[num_cells] as usize];
        for (idx, r) in ranges.iter().enumerate() {
            let Some(r) = r else { continue };
            for i in r[0]..=r[1] {
                for j in r[2]..=r[3] {
                    let cell = i * dims[1] + j;
                    items[fill[cell] as usize] = idx as u32;
                    fill[cell] += 1;
                }
            }
        }
        Self {
            origin,
            cell_m,
            dims,
            starts,
            items,
        }
    }

    /// Lower corner (world metres).
    pub fn origin(&self) -> Vec2 {
        self.origin
    }

    /// Cell size (metres).
    pub fn cell_m(&self) -> f32 {
        self.cell_m
    }

    /// Number of cells along x and y.
    pub fn dims(&self) -> [usize; 2] {
        self.dims
    }

    /// Primitive indices in cell `(i, j)`.
    #[inline]
    pub fn cell(&self, i: usize, j: usize) -> &[u32] {
        let c = i * self.dims[1] + j;
        &self.items[self.starts[c] as usize..self.starts[c + 1] as usize]
    }
}

/// What a ray hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Surface {
    /// The ground.
    Ground {
        /// The ground sample at the hit point.
        sample: GroundSample,
    },
    /// A primitive.
    Object {
        /// Its material.
        material: Material,
        /// Object id.
        instance: u32,
        /// Hit point in the primitive frame (relative to its centre).
        local_point: Vec3,
        /// Surface normal in the primitive frame.
        local_normal: Vec3,
        /// The primitive's shape.
        shape: Shape,
    },
}

/// The nearest intersection of a ray with the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Distance along the (unit) ray direction (metres).
    pub distance_m: f32,
    /// Hit point (world metres).
    pub point: Vec3,
    /// Unit surface normal facing the ray origin (world).
    pub normal: Vec3,
    /// Semantic class.
    pub class: WorldClass,
    /// Surface details for shading.
    pub surface: Surface,
}

/// The world frozen at one time: everything needed to cast rays and voxelise.
#[derive(Debug, Clone)]
pub struct Snapshot<'w> {
    pub(crate) time_secs: f64,
    pub(crate) static_prims: &'w [Primitive],
    pub(crate) static_grid: &'w BevGrid,
    pub(crate) dynamic_prims: Vec<Primitive>,
    pub(crate) dynamic_grid: BevGrid,
    pub(crate) network: &'w RoadNetwork,
    pub(crate) max_z_m: f32,
    pub(crate) sun_dir: Vec3,
    pub(crate) texture_seed: u64,
}

impl<'w> Snapshot<'w> {
    /// Time of the snapshot (seconds from scene start).
    pub fn time_secs(&self) -> f64 {
        self.time_secs
    }

    /// Static primitives (buildings, vegetation, furniture, parked vehicles).
    pub fn static_primitives(&self) -> &[Primitive] {
        self.static_prims
    }

    /// Moving primitives posed at [`Self::time_secs`].
    pub fn dynamic_primitives(&self) -> &[Primitive] {
        &self.dynamic_prims
    }

    /// The road network (ground classes).
    pub fn network(&self) -> &RoadNetwork {
        self.network
    }

    /// Unit vector towards the sun (world).
    pub fn sun_dir(&self) -> Vec3 {
        self.sun_dir
    }

    /// Seed for texture noise.
    pub fn texture_seed(&self) -> u64 {
        self.texture_seed
    }

    /// The ground at world `(x, y)`.
    pub fn ground_at(&self, x: f64, y: f64, with_markings: bool) -> GroundSample {
        self.network.sample(DVec2::new(x, y), with_markings)
    }

    /// The nearest hit of the ray `origin + t * dir` (`dir` of unit length) with
    /// `t <= max_distance_m`, objects and ground together. `None` for sky.
    pub fn trace(&self, origin: Vec3, dir: Vec3, max_distance_m: f32) -> Option<Hit> {
        let mut t_end = max_distance_m;
        let mut t_start = 0.0f32;
        let t_ground0 = if dir.z < 0.0 && origin.z > 0.0 {
            -origin.z / dir.z
        } else {
            f32::MAX
        };
        t_end = t_end.min(t_ground0);
        if dir.z > 0.0 {
            t_end = t_end.min((self.max_z_m - origin.z) / dir.z);
        } else if origin.z > self.max_z_m {
            if dir.z >= 0.0 {
                t_end = -1.0;
            } else {
                t_start = (self.max_z_m - origin.z) / dir.z;
            }
        }
        let object = if t_end > t_start {
            self.trace_objects(origin, dir, t_start, t_end)
        } else {
            None
        };
        // The ground can only be hit below the raised level.
        let t_raised = if dir.z < 0.0 && origin.z > KERB_HEIGHT_M as f32 {
            (KERB_HEIGHT_M as f32 - origin.z) / dir.z
        } else {
            0.0
        };
        if let Some(hit) = object
            && hit.distance_m <= t_raised
        {
            return Some(hit);
        }
        let ground = self.trace_ground(origin, dir, t_raised, t_ground0, max_distance_m);
        match (object, ground) {
            (Some(o), Some(g)) => Some(if o.distance_m <= g.distance_m { o } else { g }),
            (o, g) => o.or(g),
        }
    }

    fn trace_ground(
        &self,
        origin: Vec3,
        dir: Vec3,
        t_raised: f32,
        t_ground0: f32,
        max_distance_m: f32,
    ) -> Option<Hit> {
        if dir.z >= 0.0 || t_ground0 == f32::MAX {
            return None;
        }
        let at = |t: f32| origin + dir * t;
        let sample = |p: Vec3| {
            self.network
                .sample(DVec2::new(f64::from(p.x), f64::from(p.y)), true)
        };
        let up = Vec3::Z;
        if t_raised > 0.0 && t_raised <= max_distance_m {
            let p1 = at(t_raised);
            let g1 = sample(p1);
            if g1.zone.is_raised() {
                return Some(Hit {
                    distance_m: t_raised,
                    point: p1,
                    normal: up,
                    class: g1.zone.class(),
                    surface: Surface::Ground { sample: g1 },
                });
            }
        }
        if t_ground0 > max_distance_m {
            return None;
        }
        let p0 = at(t_ground0);
        let g0 = sample(p0);
        if !g0.zone.is_raised() {
            return Some(Hit {
                distance_m: t_ground0,
                point: p0,
                normal: up,
                class: g0.zone.class(),
                surface: Surface::Ground { sample: g0 },
            });
        }
        // The ray passed over low ground and entered raised ground below the kerb level: it hit
        // the kerb face between t_raised and t_ground0. Bisect for the crossing.
        let (mut lo, mut hi) = (t_raised.max(0.0), t_ground0);
        for _ in 0..10 {
            let mid = 0.5 * (lo + hi);
            if sample(at(mid)).zone.is_raised() {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        let p = at(hi);
        let g = sample(p);
        let horizontal = Vec3::new(-dir.x, -dir.y, 0.0).normalize_or(up);
        Some(Hit {
            distance_m: hi,
            point: p,
            normal: horizontal,
            class: g.zone.class(),
            surface: Surface::Ground { sample: g },
        })
    }

    /// Whether any primitive blocks the ray `origin + t * dir` (unit `dir`) before it climbs
    /// above the tallest primitive or travels `max_distance_m` (shadow rays).
    pub fn occluded(&self, origin: Vec3, dir: Vec3, max_distance_m: f32) -> bool {
        let mut t_end = max_distance_m;
        if dir.z > 0.0 {
            t_end = t_end.min((self.max_z_m - origin.z) / dir.z);
        }
        t_end > 0.0 && self.trace_objects(origin, dir, 0.0, t_end).is_some()
    }

    /// Nearest primitive hit with `t` in `[t_start, t_end]` by 2-D DDA over the BEV grid.
    fn trace_objects(&self, o: Vec3, d: Vec3, t_start: f32, t_end: f32) -> Option<Hit> {
        let grid = self.static_grid;
        let cell = grid.cell_m;
        let lo = grid.origin;
        let hi = lo + Vec2::new(grid.dims[0] as f32, grid.dims[1] as f32) * cell;
        // Clip to the grid rectangle.
        let mut t0 = t_start;
        let mut t1 = t_end;
        for a in 0..2 {
            let (oa, da, la, ha) = (o[a], d[a], lo[a], hi[a]);
            if da.abs() < 1e-12 {
                if oa < la || oa >= ha {
                    return None;
                }
            } else {
                let inv = 1.0 / da;
                let (mut ta, mut tb) = ((la - oa) * inv, (ha - oa) * inv);
                if ta > tb {
                    std::mem::swap(&mut ta, &mut tb);
                }
                t0 = t0.max(ta);
                t1 = t1.min(tb);
            }
        }
        if t0 > t1 {
            return None;
        }
        let p = o + d * t0;
        let mut ci = (((p.x - lo.x) / cell).floor() as i64).clamp(0, grid.dims[0] as i64 - 1);
        let mut cj = (((p.y - lo.y) / cell).floor() as i64).clamp(0, grid.dims[1] as i64 - 1);
        let step_i: i64 = if d.x >= 0.0 { 1 } else { -1 };
        let step_j: i64 = if d.y >= 0.0 { 1 } else { -1 };
        let delta_i = if d.x.abs() > 1e-12 {
            cell / d.x.abs()
        } else {
            f32::MAX
        };
        let delta_j = if d.y.abs() > 1e-12 {
            cell / d.y.abs()
        } else {
            f32::MAX
        };
        let next_boundary = |c: i64, step: i64, l: f32| l + (c + i64::from(step > 0)) as f32 * cell;
        let mut t_next_i = if d.x.abs() > 1e-12 {
            (next_boundary(ci, step_i, lo.x) - o.x) / d.x
        } else {
            f32::MAX
        };
        let mut t_next_j = if d.y.abs() > 1e-12 {
            (next_boundary(cj, step_j, lo.y) - o.y) / d.y
        } else {
            f32::MAX
        };
        let mut best_t = t1 + 1e-3;
        let mut best: Option<(LocalHit, &Primitive)> = None;
        loop {
            let (i, j) = (ci as usize, cj as usize);
            for &idx in grid.cell(i, j) {
                let prim = &self.static_prims[idx as usize];
                if let Some(h) = prim.intersect(o, d, best_t) {
                    best_t = h.t;
                    best = Some((h, prim));
                }
            }
            for &idx in self.dynamic_grid.cell(i, j) {
                let prim = &self.dynamic_prims[idx as usize];
                if let Some(h) = prim.intersect(o, d, best_t) {
                    best_t = h.t;
                    best = Some((h, prim));
                }
            }
            let t_exit = t_next_i.min(t_next_j);
            if best.is_some() && best_t <= t_exit {
                break;
            }
            if t_exit >= t1 {
                break;
            }
            if t_next_i < t_next_j {
                ci += step_i;
                t_next_i += delta_i;
                if ci < 0 || ci >= grid.dims[0] as i64 {
                    break;
                }
            } else {
                cj += step_j;
                t_next_j += delta_j;
                if cj < 0 || cj >= grid.dims[1] as i64 {
                    break;
                }
            }
        }
        let (h, prim) = best?;
        if h.t > t_end {
            return None;
        }
        let mut normal = prim.to_world(h.normal);
        if normal.dot(d) > 0.0 {
            normal = -normal;
        }
        Some(Hit {
            distance_m: h.t,
            point: o + d * h.t,
            normal,
            class: prim.class,
            surface: Surface::Object {
                material: prim.material,
                instance: prim.instance,
                local_point: h.point,
                local_normal: h.normal,
                shape: prim.shape,
            },
        })
    }

    /// All primitives (static then dynamic) whose bounding box overlaps the world rectangle
    /// `[lo, hi]`, without duplicates, in a deterministic order.
    pub fn primitives_in_rect(&self, lo: Vec2, hi: Vec2) -> Vec<Primitive> {
        let grid = self.static_grid;
        let a = ((lo - grid.origin) / grid.cell_m).floor();
        let b = ((hi - grid.origin) / grid.cell_m).floor();
        let mut out = Vec::new();
        if !(b.x < 0.0 || b.y < 0.0 || a.x >= grid.dims[0] as f32 || a.y >= grid.dims[1] as f32) {
            let (i0, i1) = (a.x.max(0.0) as usize, (b.x as usize).min(grid.dims[0] - 1));
            let (j0, j1) = (a.y.max(0.0) as usize, (b.y as usize).min(grid.dims[1] - 1));
            let mut seen = vec![false; self.static_prims.len()];
            let mut indices = Vec::new();
            for i in i0..=i1 {
                for j in j0..=j1 {
                    for &idx in grid.cell(i, j) {
                        if !std::mem::replace(&mut seen[idx as usize], true) {
                            indices.push(idx);
                        }
                    }
                }
            }
            indices.sort_unstable();
            out.extend(indices.into_iter().map(|i| self.static_prims[i as usize]));
        }
        let overlaps = |p: &Primitive| {
            let (pl, ph) = p.aabb();
            pl.x <= hi.x && pl.y <= hi.y && ph.x >= lo.x && ph.y >= lo.y
        };
        out.retain(overlaps);
        out.extend(self.dynamic_prims.iter().filter(|p| overlaps(p)).copied());
        out
    }

    /// Zone of the ground at world `(x, y)` (no markings).
    pub fn ground_zone_at(&self, x: f64, y: f64) -> GroundZone {
        self.network.sample(DVec2::new(x, y), false).zone
    }

    /// Paint at world `(x, y)`.
    pub fn marking_at(&self, x: f64, y: f64) -> Marking {
        self.network.sample(DVec2::new(x, y), true).marking
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn prim(shape: Shape, center: Vec3, yaw: f32) -> Primitive {
        Primitive::new(shape, center, yaw, WorldClass::Car, Material::Plain, 0)
    }

    #[test]
    fn ray_box_hits_the_near_face_of_a_yawed_box() {
        let b = prim(
            Shape::Box {
                half_extents_m: Vec3::new(2.0, 1.0, 0.5),
            },
            Vec3::new(10.0, 0.0, 1.0),
            0.0,
        );
        let h = b
            .intersect(Vec3::new(0.0, 0.0, 1.0), Vec3::X, 100.0)
            .expect("hit");
        assert!((h.t - 8.0).abs() < 1e-5 && h.normal == Vec3::new(-1.0, 0.0, 0.0));
        // Rotated by 90°: the ray now meets the 1 m half width.
        let b = prim(b.shape, b.center, std::f32::consts::FRAC_PI_2);
        let h = b
            .intersect(Vec3::new(0.0, 0.0, 1.0), Vec3::X, 100.0)
            .expect("hit");
        assert!((h.t - 9.0).abs() < 1e-4, "t = {}", h.t);
        assert!((b.to_world(h.normal) - Vec3::new(-1.0, 0.0, 0.0)).length() < 1e-5);
        assert!(
            b.intersect(Vec3::new(0.0, 5.0, 1.0), Vec3::X, 100.0)
                .is_none()
        );
        assert!(
            b.intersect(Vec3::new(0.0, 0.0, 1.0), Vec3::X, 8.5)
                .is_none(),
            "beyond t_max"
        );
        assert!(b.contains(Vec3::new(10.0, 1.9, 1.2)) && !b.contains(Vec3::new(11.5, 0.0, 1.0)));
    }

    #[test]
    fn ray_cylinder_and_sphere() {
        let c = prim(
            Shape::Cylinder {
                radius_m: 0.5,
                half_height_m: 2.0,
            },
            Vec3::new(5.0, 0.0, 2.0),
            0.3,
        );
        let h = c
            .intersect(Vec3::new(0.0, 0.0, 1.0), Vec3::X, 100.0)
            .expect("side");
        assert!((h.t - 4.5).abs() < 1e-5);
        let h = c
            .intersect(Vec3::new(5.0, 0.1, 10.0), -Vec3::Z, 100.0)
            .expect("cap");
        assert!((h.t - 6.0).abs() < 1e-5 && h.normal.z == 1.0);
        let s = prim(
            Shape::Sphere { radius_m: 1.0 },
            Vec3::new(0.0, 5.0, 0.0),
            0.0,
        );
        let h = s.intersect(Vec3::ZERO, Vec3::Y, 100.0).expect("sphere");
        assert!((h.t - 4.0).abs() < 1e-5);
        assert!(s.intersect(Vec3::ZERO, Vec3::X, 100.0).is_none());
    }

    #[test]
    fn bev_grid_lists_every_overlapping_cell() {
        let prims = [
            prim(
                Shape::Box {
                    half_extents_m: Vec3::new(3.0, 0.5, 1.0),
                },
                Vec3::new(5.0, 5.0, 1.0),
                0.0,
            ),
            prim(
                Shape::Sphere { radius_m: 0.5 },
                Vec3::new(1.0, 1.0, 0.5),
                0.0,
            ),
        ];
        let g = BevGrid::build(&prims, Vec2::ZERO, 2.0, [5, 5]);
        // Box spans x in [2, 8] -> cells 1..=4 (clipped), y in [4.5, 5.5] -> cell 2.
        for i in 1..=4 {
            assert_eq!(g.cell(i, 2), &[0]);
        }
        assert!(g.cell(0, 2).is_empty());
        assert_eq!(g.cell(0, 0), &[1]);
    }
}
