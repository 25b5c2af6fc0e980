//! Prints what each generated world contains: objects per class, moving agents, ego motion.
//!
//! `cargo run -p occ-synth --release --example world_stats -- [num_scenes]`

use std::collections::BTreeMap;

use occ_synth::{World, WorldConfig};

fn main() {
    let n: u64 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(10);
    for seed in 0..n {
        let world = World::generate(&WorldConfig {
            seed,
            ..WorldConfig::default()
        });
        let mut per_class: BTreeMap<&str, usize> = BTreeMap::new();
        for o in world.objects() {
            *per_class.entry(o.class.name()).or_default() += 1;
        }
        let boxes = world.annotations(5.0);
        let moving = boxes
            .iter()
            .filter(|b| b.velocity_mps.length() > 0.5)
            .count();
        let ego0 = world.global_from_ego(0.0);
        let ego1 = world.global_from_ego(world.config().duration_secs);
        let dist = (ego1.translation - ego0.translation).length();
        let turn = (ego1.yaw_rad() - ego0.yaw_rad()).to_degrees();
        let near = boxes
            .iter()
            .filter(|b| {
                (b.center_m - world.global_from_ego(5.0).translation)
                    .truncate()
                    .length()
                    < 40.0
            })
            .count();
        println!(
            "seed {seed}: roads {}, left {}, objects {}, annotated@5s {} (moving {moving}, within 40 m {near}), ego {dist:.0} m, turn {turn:.0} deg",
            world.roads().len(),
            world.drive_on_left(),
            world.objects().len(),
            boxes.len()
        );
        println!("    {per_class:?}");
    }
}
