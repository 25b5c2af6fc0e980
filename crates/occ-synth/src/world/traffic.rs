//! Traffic: the ego and the moving vehicles and two-wheelers spawned per road, direction and
//! lane, their car-following simulation (intelligent driver model: desired-speed schedules,
//! stops, slowing in curves) and the dropping of vehicles that collide at junctions.

use std::collections::BTreeMap;

use glam::DVec2;
use rand::RngExt;

use super::assets::{Built, VehicleKind, build_trailer, build_vehicle};
use super::generator::{Footprint, Generator};
use super::{EGO_START_S_M, Motion, TRACK_DT_SECS, Track};
use crate::road::{Road, RoadNetwork};

/// Comfortable lateral acceleration that limits speeds in curves (m/s²).
const LATERAL_ACCEL_MPS2: f64 = 2.0;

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

impl Generator {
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
    pub(super) fn place_traffic(&mut self, net: &RoadNetwork) -> Track {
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
    use crate::classes::WorldClass;
    use crate::world::{ObjectBox, World, WorldConfig};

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
}
