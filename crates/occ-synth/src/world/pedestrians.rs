//! Pedestrians: walkers along the sidewalks and across the roads with pauses, stopping in
//! front of scenery, and dropped where they start inside it or traffic would run them over.

use glam::DVec2;
use rand::RngExt;

use super::assets::{Built, build_pedestrian};
use super::generator::{Footprint, Generator};
use super::{Motion, TRACK_DT_SECS, Track};
use crate::road::{KERB_HEIGHT_M, Path, RoadNetwork};

/// A pedestrian walking a track.
#[derive(Debug, Clone)]
struct SimWalker {
    track: Track,
    body: Built,
}

impl Generator {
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

    pub(super) fn place_pedestrians(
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
}
