//! The object catalogue: vehicles, two-wheelers with riders, pedestrians, vegetation, buildings
//! and street furniture as unions of primitives. Each builder returns (category, size
//! [l, w, h], parts).

use glam::Vec3;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::Part;
use crate::classes::WorldClass;
use crate::raycast::{Material, Shape};
use crate::road::KERB_HEIGHT_M;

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

pub(super) type Built = (WorldClass, [f64; 3], Vec<Part>);

/// Kinds of vehicles and two-wheelers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum VehicleKind {
    Car,
    Truck,
    Bus,
    /// A tractor towing a trailer (two objects).
    Articulated,
    Construction,
    Motorcycle,
    Bicycle,
}

pub(super) fn build_car(rng: &mut ChaCha8Rng) -> Built {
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

pub(super) fn build_truck(rng: &mut ChaCha8Rng, l: f32) -> Built {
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

pub(super) fn build_trailer(rng: &mut ChaCha8Rng) -> Built {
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

pub(super) fn build_construction(rng: &mut ChaCha8Rng) -> Built {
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

pub(super) fn build_pedestrian(rng: &mut ChaCha8Rng) -> Built {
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

pub(super) fn build_vehicle(rng: &mut ChaCha8Rng, kind: VehicleKind) -> Built {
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

pub(super) fn build_tree(rng: &mut ChaCha8Rng, scale: f32) -> Built {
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

pub(super) fn build_bush(rng: &mut ChaCha8Rng) -> Built {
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
pub(super) fn build_street_light(rng: &mut ChaCha8Rng) -> Built {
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
pub(super) fn build_sign(rng: &mut ChaCha8Rng) -> Built {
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

pub(super) fn build_building(frontage: f32, depth: f32, height: f32) -> Built {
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

pub(super) fn build_barrier(l: f32) -> Built {
    let parts = vec![bx(
        [l / 2.0, 0.3, 0.42],
        [0.0, 0.0, 0.42],
        WorldClass::Barrier,
        Material::Striped,
    )];
    (WorldClass::Barrier, [f64::from(l), 0.6, 0.84], parts)
}

pub(super) fn build_cone() -> Built {
    let parts = vec![cyl(
        0.15,
        0.72,
        [0.0, 0.0, 0.36],
        WorldClass::TrafficCone,
        Material::Striped,
    )];
    (WorldClass::TrafficCone, [0.35, 0.35, 0.72], parts)
}

pub(super) fn build_fence(l: f32, h: f32) -> Built {
    let parts = vec![bx(
        [l / 2.0, 0.04, h / 2.0],
        [0.0, 0.0, h / 2.0],
        WorldClass::Fence,
        Material::Plain,
    )];
    (WorldClass::Fence, [f64::from(l), 0.08, f64::from(h)], parts)
}

pub(super) fn build_bin() -> Built {
    let parts = vec![bx(
        [0.3, 0.3, 0.5],
        [0.0, 0.0, 0.5],
        WorldClass::OtherObject,
        Material::Plain,
    )];
    (WorldClass::OtherObject, [0.6, 0.6, 1.0], parts)
}

pub(super) fn build_hedge(l: f32, h: f32) -> Built {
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
