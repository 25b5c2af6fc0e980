//! The road layout of a world: the ego's route (road 0) of straights, gentle curves and 90°
//! turns, the cross roads at its turns and the side roads crossing its straights.

use std::f64::consts::{FRAC_PI_2, PI};

use glam::DVec2;
use rand::RngExt;

use super::EGO_START_S_M;
use super::generator::Generator;
use crate::road::{CrossSection, Path, Road};

/// A 90° junction on the ego's route.
#[derive(Debug, Clone, Copy)]
pub(super) struct Turn {
    corner: DVec2,
    heading_in: f64,
    heading_out: f64,
    radius_m: f64,
}

impl Generator {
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

    /// The ego's route (road 0), the cross roads at its turns and side roads.
    pub(super) fn build_roads(&mut self) {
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
}
