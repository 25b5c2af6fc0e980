//! Roads of the synthetic world: analytic centrelines made of straight and circular pieces,
//! cross sections (lanes, optional median and parking strip, sidewalk with a kerb) and the
//! ground query that gives the class, height and lane marking of the ground at any point.
//!
//! The ground is a height field with two levels: the carriageway and parking strips lie at
//! z = 0 (global z of the ego pose, data-formats.md §1.2 "z is always 0"); sidewalks, medians
//! and terrain are raised by [`KERB_HEIGHT_M`]. Ground classes follow Occ3D's flat classes
//! (data-formats.md §2.3): driveable_surface, other_flat, sidewalk, terrain.

use glam::DVec2;

use crate::classes::WorldClass;

/// Height of sidewalks, medians and terrain above the carriageway (metres).
pub const KERB_HEIGHT_M: f64 = 0.15;
/// Width of a painted line (metres).
const LINE_WIDTH_M: f64 = 0.15;
/// Dashed lines: period and painted length (metres).
const DASH_PERIOD_M: f64 = 9.0;
const DASH_LENGTH_M: f64 = 3.0;
/// Spacing of the transverse lines of parking bays (metres).
const PARKING_BAY_M: f64 = 6.0;
/// Maximum sagitta of the chords that approximate arcs in the ground index (metres).
const CHORD_SAGITTA_M: f64 = 0.01;
/// Cell size of the ground index (metres).
const GROUND_CELL_M: f64 = 8.0;

/// A piece of a centreline: a straight (curvature 0) or a circular arc.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Piece {
    /// Start point (world metres).
    pub start: DVec2,
    /// Heading at the start (radians, counter-clockwise from world +x).
    pub heading_rad: f64,
    /// Length along the curve (metres).
    pub length_m: f64,
    /// Signed curvature (1/metres, positive = turning left).
    pub curvature_per_m: f64,
    /// Arc length of the path at the start of this piece (metres).
    pub s_start_m: f64,
}

impl Piece {
    /// Position and heading at arc length `ds` from the start of this piece (any real `ds`).
    pub fn eval(&self, ds: f64) -> (DVec2, f64) {
        let k = self.curvature_per_m;
        let h0 = self.heading_rad;
        if k.abs() < 1e-12 {
            (self.start + ds * DVec2::new(h0.cos(), h0.sin()), h0)
        } else {
            let h = h0 + k * ds;
            let offset = DVec2::new((h.sin() - h0.sin()) / k, (h0.cos() - h.cos()) / k);
            (self.start + offset, h)
        }
    }
}

/// A point on a path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathPoint {
    /// Position (world metres).
    pub position: DVec2,
    /// Heading (radians).
    pub heading_rad: f64,
    /// Signed curvature (1/metres).
    pub curvature_per_m: f64,
}

impl PathPoint {
    /// Unit tangent.
    pub fn tangent(&self) -> DVec2 {
        DVec2::new(self.heading_rad.cos(), self.heading_rad.sin())
    }

    /// Unit normal pointing to the left of the direction of travel.
    pub fn left(&self) -> DVec2 {
        DVec2::new(-self.heading_rad.sin(), self.heading_rad.cos())
    }
}

/// A G1-continuous curve of [`Piece`]s parameterised by arc length. Beyond its ends it is
/// extended by straight lines along the end tangents.
#[derive(Debug, Clone, PartialEq)]
pub struct Path {
    start: DVec2,
    start_heading_rad: f64,
    pieces: Vec<Piece>,
    length_m: f64,
}

impl Path {
    /// An empty path starting at `start` with heading `heading_rad`.
    pub fn new(start: DVec2, heading_rad: f64) -> Self {
        Self {
            start,
            start_heading_rad: heading_rad,
            pieces: Vec::new(),
            length_m: 0.0,
        }
    }

    /// A straight path from `a` to `b`.
    pub fn straight(a: DVec2, b: DVec2) -> Self {
        let d = b - a;
        let mut path = Self::new(a, d.y.atan2(d.x));
        path.push_straight(d.length());
        path
    }

    /// Total length (metres).
    pub fn length_m(&self) -> f64 {
        self.length_m
    }

    /// The pieces in order.
    pub fn pieces(&self) -> &[Piece] {
        &self.pieces
    }

    /// The end point of the path.
    pub fn end(&self) -> PathPoint {
        self.eval(self.length_m)
    }

    /// Appends a straight of `length_m`.
    pub fn push_straight(&mut self, length_m: f64) {
        self.push_arc(length_m, 0.0);
    }

    /// Appends an arc of `length_m` with signed curvature `curvature_per_m`.
    pub fn push_arc(&mut self, length_m: f64, curvature_per_m: f64) {
        assert!(
            length_m >= 0.0,
            "Path::push_arc: negative length {length_m}"
        );
        let end = self.end();
        self.pieces.push(Piece {
            start: end.position,
            heading_rad: end.heading_rad,
            length_m,
            curvature_per_m,
            s_start_m: self.length_m,
        });
        self.length_m += length_m;
    }

    /// Position, heading and curvature at arc length `s_m` (extrapolated straight outside
    /// `[0, length]`).
    pub fn eval(&self, s_m: f64) -> PathPoint {
        let Some(first) = self.pieces.first() else {
            let h = self.start_heading_rad;
            return PathPoint {
                position: self.start + s_m * DVec2::new(h.cos(), h.sin()),
                heading_rad: h,
                curvature_per_m: 0.0,
            };
        };
        if s_m <= 0.0 {
            let (p, h) = first.eval(s_m);
            return PathPoint {
                position: p,
                heading_rad: h,
                curvature_per_m: 0.0,
            };
        }
        if s_m >= self.length_m {
            let last = self.pieces[self.pieces.len() - 1];
            let (p, h) = last.eval(last.length_m);
            let extra = s_m - self.length_m;
            return PathPoint {
                position: p + extra * DVec2::new(h.cos(), h.sin()),
                heading_rad: h,
                curvature_per_m: 0.0,
            };
        }
        let idx = self
            .pieces
            .partition_point(|p| p.s_start_m <= s_m)
            .saturating_sub(1);
        let piece = self.pieces[idx];
        let (p, h) = piece.eval(s_m - piece.s_start_m);
        PathPoint {
            position: p,
            heading_rad: h,
            curvature_per_m: piece.curvature_per_m,
        }
    }

    /// The point at arc length `s_m` shifted by `lateral_m` to the left.
    pub fn offset_point(&self, s_m: f64, lateral_m: f64) -> DVec2 {
        let p = self.eval(s_m);
        p.position + lateral_m * p.left()
    }

    /// Largest |curvature| over `[s_from, s_to]` (either order), sampled every 2 m.
    pub fn max_abs_curvature(&self, s_from: f64, s_to: f64) -> f64 {
        let (a, b) = if s_from <= s_to {
            (s_from, s_to)
        } else {
            (s_to, s_from)
        };
        let mut k_max = 0.0f64;
        let mut s = a;
        loop {
            k_max = k_max.max(self.eval(s).curvature_per_m.abs());
            if s >= b {
                break;
            }
            s = (s + 2.0).min(b);
        }
        k_max
    }

    /// Chords approximating the path: `(a, b, s_a)` with sagitta below `sagitta_m`.
    fn chords(&self, sagitta_m: f64) -> Vec<(DVec2, DVec2, f64)> {
        let mut out = Vec::new();
        for piece in &self.pieces {
            if piece.length_m <= 0.0 {
                continue;
            }
            let n = if piece.curvature_per_m.abs() < 1e-12 {
                1
            } else {
                // sagitta ≈ L² k / 8.
                let max_len = (8.0 * sagitta_m / piece.curvature_per_m.abs()).sqrt();
                (piece.length_m / max_len).ceil().max(1.0) as usize
            };
            let step = piece.length_m / n as f64;
            for i in 0..n {
                let (a, _) = piece.eval(i as f64 * step);
                let (b, _) = piece.eval((i + 1) as f64 * step);
                out.push((a, b, piece.s_start_m + i as f64 * step));
            }
        }
        out
    }
}

/// The cross section of a road, symmetric about the centreline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CrossSection {
    /// Lanes in each direction.
    pub lanes_per_direction: u32,
    /// Lane width (metres).
    pub lane_width_m: f64,
    /// Width of the raised central median, 0 for none (metres).
    pub median_width_m: f64,
    /// Width of the parking strip on each side, 0 for none (metres).
    pub parking_width_m: f64,
    /// Width of the sidewalk on each side (metres).
    pub sidewalk_width_m: f64,
}

impl CrossSection {
    /// Distance from the centreline to the outer edge of the driving lanes (metres).
    pub fn carriageway_half_width_m(&self) -> f64 {
        self.median_width_m / 2.0 + f64::from(self.lanes_per_direction) * self.lane_width_m
    }

    /// Distance from the centreline to the kerb (metres).
    pub fn road_half_width_m(&self) -> f64 {
        self.carriageway_half_width_m() + self.parking_width_m
    }

    /// Distance from the centreline to the outer edge of the sidewalk (metres).
    pub fn outer_half_width_m(&self) -> f64 {
        self.road_half_width_m() + self.sidewalk_width_m
    }

    /// Unsigned distance from the centreline to the centre of lane `lane` (0 = innermost).
    pub fn lane_center_offset_m(&self, lane: u32) -> f64 {
        self.median_width_m / 2.0 + (f64::from(lane) + 0.5) * self.lane_width_m
    }

    /// The ground zone at unsigned distance `dist_m` from the centreline.
    pub fn zone_at(&self, dist_m: f64) -> GroundZone {
        if dist_m < self.median_width_m / 2.0 {
            GroundZone::Median
        } else if dist_m < self.carriageway_half_width_m() {
            GroundZone::Carriageway
        } else if dist_m < self.road_half_width_m() {
            GroundZone::Parking
        } else if dist_m < self.outer_half_width_m() {
            GroundZone::Sidewalk
        } else {
            GroundZone::Terrain
        }
    }
}

/// A road: a centreline and a cross section.
#[derive(Debug, Clone, PartialEq)]
pub struct Road {
    /// The centreline.
    pub path: Path,
    /// The cross section.
    pub section: CrossSection,
}

/// Zones of the ground surface.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum GroundZone {
    /// Driving lanes (z = 0).
    Carriageway,
    /// Parking strip (z = 0).
    Parking,
    /// Raised median.
    Median,
    /// Raised sidewalk.
    Sidewalk,
    /// Raised terrain (everything away from roads).
    Terrain,
}

impl GroundZone {
    /// Precedence when zones of several roads overlap (intersections): higher wins.
    fn precedence(self) -> u8 {
        match self {
            GroundZone::Carriageway => 4,
            GroundZone::Parking => 3,
            GroundZone::Median => 2,
            GroundZone::Sidewalk => 1,
            GroundZone::Terrain => 0,
        }
    }

    /// Surface height (metres).
    pub fn height_m(self) -> f64 {
        match self {
            GroundZone::Carriageway | GroundZone::Parking => 0.0,
            _ => KERB_HEIGHT_M,
        }
    }

    /// Whether the zone is raised by [`KERB_HEIGHT_M`].
    pub fn is_raised(self) -> bool {
        self.height_m() > 0.0
    }

    /// The world class of the zone.
    pub fn class(self) -> WorldClass {
        match self {
            GroundZone::Carriageway => WorldClass::DriveableSurface,
            GroundZone::Parking => WorldClass::Parking,
            GroundZone::Median => WorldClass::OtherFlat,
            GroundZone::Sidewalk => WorldClass::Sidewalk,
            GroundZone::Terrain => WorldClass::Terrain,
        }
    }
}

/// Paint on the carriageway.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Marking {
    /// Bare surface.
    None,
    /// White paint.
    White,
    /// Yellow paint.
    Yellow,
}

/// The ground at one point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundSample {
    /// The zone.
    pub zone: GroundZone,
    /// Paint (only on carriageway and parking).
    pub marking: Marking,
    /// Index of the road that decided the zone, `None` on open terrain.
    pub road: Option<u32>,
    /// Arc length along that road (metres, 0 on open terrain).
    pub s_m: f64,
    /// Signed lateral offset from that road's centreline (metres, left positive).
    pub lateral_m: f64,
}

#[derive(Debug, Clone, Copy)]
struct Chord {
    a: DVec2,
    dir: DVec2,
    len: f64,
    s0: f64,
    road: u32,
}

/// Roads plus a uniform-grid index of their chords for fast ground queries.
#[derive(Debug, Clone)]
pub struct RoadNetwork {
    roads: Vec<Road>,
    chords: Vec<Chord>,
    origin: DVec2,
    dims: [usize; 2],
    starts: Vec<u32>,
    items: Vec<u32>,
}

impl RoadNetwork {
    /// Builds the ground index over `roads`.
    pub fn new(roads: Vec<Road>) -> Self {
        let mut chords = Vec::new();
        for (r, road) in roads.iter().enumerate() {
            for (a, b, s0) in road.path.chords(CHORD_SAGITTA_M) {
                let d = b - a;
                let len = d.length();
                if len <= 1e-9 {
                    continue;
                }
                chords.push(Chord {
                    a,
                    dir: d / len,
                    len,
                    s0,
                    road: r as u32,
                });
            }
        }
        let mut lo = DVec2::splat(f64::MAX);
        let mut hi = DVec2::splat(f64::MIN);
        for c in &chords {
            let reach = roads[c.road as usize].section.outer_half_width_m() + 1.0;
            for p in [c.a, c.a + c.dir * c.len] {
                lo = lo.min(p - reach);
                hi = hi.max(p + reach);
            }
        }
        if chords.is_empty() {
            lo = DVec2::ZERO;
            hi = DVec2::splat(GROUND_CELL_M);
        }
        let dims = [
            ((hi.x - lo.x) / GROUND_CELL_M).ceil().max(1.0) as usize,
            ((hi.y - lo.y) / GROUND_CELL_M).ceil().max(1.0) as usize,
        ];
        let mut per_cell: Vec<Vec<u32>> = vec![Vec::new(); dims[0] * dims[1]];
        let half_diag = GROUND_CELL_M * std::f64::consts::FRAC_1_SQRT_2;
        for (ci, c) in chords.iter().enumerate() {
            let reach = roads[c.road as usize].section.outer_half_width_m() + 0.5;
            let b = c.a + c.dir * c.len;
            let cmin = ((c.a.min(b) - reach - lo) / GROUND_CELL_M).floor();
            let cmax = ((c.a.max(b) + reach - lo) / GROUND_CELL_M).floor();
            for i in (cmin.x.max(0.0) as usize)..=(cmax.x as usize).min(dims[0] - 1) {
                for j in (cmin.y.max(0.0) as usize)..=(cmax.y as usize).min(dims[1] - 1) {
                    let centre = lo + (DVec2::new(i as f64, j as f64) + 0.5) * GROUND_CELL_M;
                    let (dist, _, _) = chord_distance(c, centre);
                    if dist <= reach + half_diag {
                        per_cell[i * dims[1] + j].push(ci as u32);
                    }
                }
            }
        }
        let mut starts = Vec::with_capacity(per_cell.len() + 1);
        let mut items = Vec::new();
        starts.push(0u32);
        for cell in per_cell {
            items.extend(cell);
            starts.push(items.len() as u32);
        }
        Self {
            roads,
            chords,
            origin: lo,
            dims,
            starts,
            items,
        }
    }

    /// The roads.
    pub fn roads(&self) -> &[Road] {
        &self.roads
    }

    /// Lower and upper corners of the area covered by roads and their sidewalks (metres).
    pub fn bounds(&self) -> (DVec2, DVec2) {
        let hi = self.origin + DVec2::new(self.dims[0] as f64, self.dims[1] as f64) * GROUND_CELL_M;
        (self.origin, hi)
    }

    /// The ground at world point `p` (with lane markings when `with_markings`).
    pub fn sample(&self, p: DVec2, with_markings: bool) -> GroundSample {
        let terrain = GroundSample {
            zone: GroundZone::Terrain,
            marking: Marking::None,
            road: None,
            s_m: 0.0,
            lateral_m: 0.0,
        };
        let rel = (p - self.origin) / GROUND_CELL_M;
        if !(rel.x >= 0.0 && rel.y >= 0.0) {
            return terrain;
        }
        let (i, j) = (rel.x as usize, rel.y as usize);
        if i >= self.dims[0] || j >= self.dims[1] {
            return terrain;
        }
        let cell = i * self.dims[1] + j;
        let items = &self.items[self.starts[cell] as usize..self.starts[cell + 1] as usize];
        // Per road: the nearest chord (items are sorted by road because chords are).
        let mut best = terrain;
        let mut num_paved = 0u32;
        let mut k = 0;
        while k < items.len() {
            let road = self.chords[items[k] as usize].road;
            let mut dist_min = f64::MAX;
            let mut s_best = 0.0;
            let mut lat_best = 0.0;
            while k < items.len() && self.chords[items[k] as usize].road == road {
                let c = &self.chords[items[k] as usize];
                let (dist, s, lat) = chord_distance(c, p);
                if dist < dist_min {
                    dist_min = dist;
                    s_best = s;
                    lat_best = lat;
                }
                k += 1;
            }
            let zone = self.roads[road as usize].section.zone_at(dist_min);
            if matches!(zone, GroundZone::Carriageway | GroundZone::Parking) {
                num_paved += 1;
            }
            if zone.precedence() > best.zone.precedence() {
                best = GroundSample {
                    zone,
                    marking: Marking::None,
                    road: Some(road),
                    s_m: s_best,
                    lateral_m: lat_best,
                };
            }
        }
        if with_markings
            && num_paved == 1
            && let Some(r) = best.road
        {
            best.marking = marking(&self.roads[r as usize].section, best);
        }
        best
    }
}

/// Distance from `p` to a chord segment, arc length at the projection, signed lateral offset.
#[inline]
fn chord_distance(c: &Chord, p: DVec2) -> (f64, f64, f64) {
    let rel = p - c.a;
    let along = rel.dot(c.dir);
    let lateral = c.dir.perp_dot(rel);
    let t = along.clamp(0.0, c.len);
    let dist = if t == along {
        lateral.abs()
    } else {
        (rel - c.dir * t).length()
    };
    (dist, c.s0 + along, lateral)
}

fn marking(section: &CrossSection, g: GroundSample) -> Marking {
    let d = g.lateral_m.abs();
    let s = g.s_m;
    let half_line = LINE_WIDTH_M / 2.0;
    let dashed = s.rem_euclid(DASH_PERIOD_M) < DASH_LENGTH_M;
    match g.zone {
        GroundZone::Carriageway => {
            let n = section.lanes_per_direction;
            let m = section.median_width_m / 2.0;
            if section.median_width_m <= 0.0 {
                if n >= 2 {
                    // Double solid centre line.
                    if (d - 0.15).abs() < half_line {
                        return Marking::Yellow;
                    }
                } else if d < half_line && dashed {
                    return Marking::White;
                }
            } else if (d - (m + 0.3)).abs() < half_line {
                return Marking::White;
            }
            for lane in 1..n {
                let b = m + f64::from(lane) * section.lane_width_m;
                if (d - b).abs() < half_line && dashed {
                    return Marking::White;
                }
            }
            let edge = section.carriageway_half_width_m() - 0.3;
            if (d - edge).abs() < half_line {
                return Marking::White;
            }
            Marking::None
        }
        GroundZone::Parking => {
            if s.rem_euclid(PARKING_BAY_M) < LINE_WIDTH_M {
                Marking::White
            } else {
                Marking::None
            }
        }
        _ => Marking::None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn section() -> CrossSection {
        CrossSection {
            lanes_per_direction: 1,
            lane_width_m: 3.5,
            median_width_m: 0.0,
            parking_width_m: 2.0,
            sidewalk_width_m: 3.0,
        }
    }

    #[test]
    fn arcs_are_g1_continuous_and_have_the_right_length() {
        let mut path = Path::new(DVec2::ZERO, 0.0);
        path.push_straight(10.0);
        let r = 12.0;
        path.push_arc(r * std::f64::consts::FRAC_PI_2, 1.0 / r);
        path.push_straight(5.0);
        let end = path.end();
        assert!((end.heading_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        assert!(
            (end.position - DVec2::new(22.0, 17.0)).length() < 1e-9,
            "{:?}",
            end.position
        );
        // Continuity at piece joints.
        for s in [10.0, 10.0 + r * std::f64::consts::FRAC_PI_2] {
            let a = path.eval(s - 1e-7);
            let b = path.eval(s + 1e-7);
            assert!((a.position - b.position).length() < 1e-5);
            assert!((a.heading_rad - b.heading_rad).abs() < 1e-5);
        }
        assert!((path.max_abs_curvature(0.0, 40.0) - 1.0 / r).abs() < 1e-12);
    }

    #[test]
    fn zones_follow_the_cross_section_and_intersections_are_road() {
        let a = Road {
            path: Path::straight(DVec2::new(-50.0, 0.0), DVec2::new(50.0, 0.0)),
            section: section(),
        };
        let b = Road {
            path: Path::straight(DVec2::new(0.0, -50.0), DVec2::new(0.0, 50.0)),
            section: section(),
        };
        let net = RoadNetwork::new(vec![a, b]);
        let zone = |x: f64, y: f64| net.sample(DVec2::new(x, y), false).zone;
        assert_eq!(zone(20.0, 1.0), GroundZone::Carriageway);
        assert_eq!(zone(20.0, -4.5), GroundZone::Parking);
        assert_eq!(zone(20.0, 6.0), GroundZone::Sidewalk);
        assert_eq!(zone(20.0, 9.0), GroundZone::Terrain);
        assert_eq!(zone(300.0, 0.0), GroundZone::Terrain);
        // Road b's carriageway wins over road a's sidewalk.
        assert_eq!(zone(1.0, 6.0), GroundZone::Carriageway);
        // A dashed centre line: painted at s in [0, 3) of each 9 m period.
        // Road a starts at x = -50, so s = x + 50: x = 23 is s = 73 (73 mod 9 = 1, painted),
        // x = 28 is s = 78 (78 mod 9 = 6, gap).
        assert_eq!(
            net.sample(DVec2::new(23.0, 0.0), true).marking,
            Marking::White
        );
        assert_eq!(
            net.sample(DVec2::new(28.0, 0.0), true).marking,
            Marking::None
        );
        assert_eq!(
            net.sample(DVec2::new(20.0, 1.0), true).marking,
            Marking::None
        );
        // Edge line 0.3 m inside the carriageway edge.
        assert_eq!(
            net.sample(DVec2::new(24.0, -3.2), true).marking,
            Marking::White
        );
        assert!(!GroundZone::Carriageway.is_raised() && GroundZone::Sidewalk.is_raised());
    }
}
