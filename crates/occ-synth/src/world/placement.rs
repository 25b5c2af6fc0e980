//! Placement of static objects along the road network: parked vehicles in the parking bays,
//! street furniture and trees on the sidewalks, building blocks, green and construction sites
//! beyond them, and vegetation scattered on open terrain.

use std::f64::consts::PI;

use glam::DVec2;
use rand::RngExt;

use super::assets::{
    build_barrier, build_bin, build_building, build_bush, build_car, build_cone,
    build_construction, build_fence, build_hedge, build_sign, build_street_light, build_trailer,
    build_tree, build_truck,
};
use super::generator::{Footprint, Generator};
use crate::road::{GroundZone, KERB_HEIGHT_M, Road, RoadNetwork};

impl Generator {
    pub(super) fn place_parked(&mut self, net: &RoadNetwork) {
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

    pub(super) fn place_static(&mut self, net: &RoadNetwork, bounds: (DVec2, DVec2)) {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::classes::WorldClass;
    use crate::world::{Motion, World, WorldConfig};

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
