//! Semantic classes of the synthetic world and their explicit mappings to the Occ3D-nuScenes
//! ids 0..16 (data-formats.md §2.3; 17 = free is "no class") and to raw SemanticKITTI ids
//! (`learning_map` keys, data-formats.md §3.3).
//!
//! The world is finer than either label set (e.g. `Trunk` vs `Vegetation`, `Pole` vs `Building`,
//! rider vs two-wheeler) so both datasets can be written from the same scene.
//!
//! Mapping choices worth knowing:
//! - Riders (`Bicyclist`, `Motorcyclist`) map to Occ3D `bicycle` / `motorcycle`, following the
//!   nuScenes convention that a cyclist's box contains its rider; SemanticKITTI has dedicated
//!   rider ids (31, 32).
//! - `Bus`, `Trailer` and `ConstructionVehicle` map to SemanticKITTI `other-vehicle` (20).
//! - `Barrier` maps to SemanticKITTI `fence` (51); `TrafficCone` and `OtherObject` map to
//!   `other-object` (99), which the SSC remap turns into *ignore* (255), as real KITTI labels do.
//! - `Parking` is driveable surface in Occ3D and `parking` (44) in SemanticKITTI.
//! - Lane markings are a texture of `DriveableSurface`, not a class.

use occ_core::classes::{OCC3D_CLASS_NAMES, kitti_learning_map};
use serde::{Deserialize, Serialize};

/// A semantic class of the synthetic world. `#[repr(u8)]`: the discriminant is the world id.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[repr(u8)]
pub enum WorldClass {
    /// Carriageway asphalt (with lane markings as texture).
    DriveableSurface = 0,
    /// Parking strip along the kerb.
    Parking = 1,
    /// Raised median strips / traffic islands.
    OtherFlat = 2,
    /// Sidewalks including their kerbs.
    Sidewalk = 3,
    /// Grass and soil.
    Terrain = 4,
    /// Buildings.
    Building = 5,
    /// Fences and walls.
    Fence = 6,
    /// Street-light and sign poles.
    Pole = 7,
    /// Traffic-sign plates.
    TrafficSign = 8,
    /// Foliage of trees and bushes.
    Vegetation = 9,
    /// Tree trunks.
    Trunk = 10,
    /// Jersey barriers.
    Barrier = 11,
    /// Traffic cones.
    TrafficCone = 12,
    /// Passenger cars.
    Car = 13,
    /// Trucks (rigid, and tractors of articulated trucks).
    Truck = 14,
    /// Buses.
    Bus = 15,
    /// Trailers towed by trucks.
    Trailer = 16,
    /// Excavators and other construction machines.
    ConstructionVehicle = 17,
    /// Pedestrians.
    Pedestrian = 18,
    /// Bicycles.
    Bicycle = 19,
    /// A person riding a bicycle.
    Bicyclist = 20,
    /// Motorcycles.
    Motorcycle = 21,
    /// A person riding a motorcycle.
    Motorcyclist = 22,
    /// Anything else (bins, ...).
    OtherObject = 23,
}

/// Number of world classes.
pub const NUM_WORLD_CLASSES: usize = 24;

impl WorldClass {
    /// Every class, index = world id.
    pub const ALL: [WorldClass; NUM_WORLD_CLASSES] = [
        WorldClass::DriveableSurface,
        WorldClass::Parking,
        WorldClass::OtherFlat,
        WorldClass::Sidewalk,
        WorldClass::Terrain,
        WorldClass::Building,
        WorldClass::Fence,
        WorldClass::Pole,
        WorldClass::TrafficSign,
        WorldClass::Vegetation,
        WorldClass::Trunk,
        WorldClass::Barrier,
        WorldClass::TrafficCone,
        WorldClass::Car,
        WorldClass::Truck,
        WorldClass::Bus,
        WorldClass::Trailer,
        WorldClass::ConstructionVehicle,
        WorldClass::Pedestrian,
        WorldClass::Bicycle,
        WorldClass::Bicyclist,
        WorldClass::Motorcycle,
        WorldClass::Motorcyclist,
        WorldClass::OtherObject,
    ];

    /// The world id (the `#[repr(u8)]` discriminant).
    pub fn id(self) -> u8 {
        self as u8
    }

    /// The class with world id `id`, `None` when out of range.
    pub fn from_id(id: u8) -> Option<WorldClass> {
        Self::ALL.get(usize::from(id)).copied()
    }

    /// A snake_case name.
    pub fn name(self) -> &'static str {
        match self {
            WorldClass::DriveableSurface => "driveable_surface",
            WorldClass::Parking => "parking",
            WorldClass::OtherFlat => "other_flat",
            WorldClass::Sidewalk => "sidewalk",
            WorldClass::Terrain => "terrain",
            WorldClass::Building => "building",
            WorldClass::Fence => "fence",
            WorldClass::Pole => "pole",
            WorldClass::TrafficSign => "traffic_sign",
            WorldClass::Vegetation => "vegetation",
            WorldClass::Trunk => "trunk",
            WorldClass::Barrier => "barrier",
            WorldClass::TrafficCone => "traffic_cone",
            WorldClass::Car => "car",
            WorldClass::Truck => "truck",
            WorldClass::Bus => "bus",
            WorldClass::Trailer => "trailer",
            WorldClass::ConstructionVehicle => "construction_vehicle",
            WorldClass::Pedestrian => "pedestrian",
            WorldClass::Bicycle => "bicycle",
            WorldClass::Bicyclist => "bicyclist",
            WorldClass::Motorcycle => "motorcycle",
            WorldClass::Motorcyclist => "motorcyclist",
            WorldClass::OtherObject => "other_object",
        }
    }

    /// The Occ3D-nuScenes class id (0..16; data-formats.md §2.3).
    pub fn occ3d_id(self) -> u8 {
        match self {
            WorldClass::OtherObject => 0,
            WorldClass::Barrier => 1,
            WorldClass::Bicycle | WorldClass::Bicyclist => 2,
            WorldClass::Bus => 3,
            WorldClass::Car => 4,
            WorldClass::ConstructionVehicle => 5,
            WorldClass::Motorcycle | WorldClass::Motorcyclist => 6,
            WorldClass::Pedestrian => 7,
            WorldClass::TrafficCone => 8,
            WorldClass::Trailer => 9,
            WorldClass::Truck => 10,
            WorldClass::DriveableSurface | WorldClass::Parking => 11,
            WorldClass::OtherFlat => 12,
            WorldClass::Sidewalk => 13,
            WorldClass::Terrain => 14,
            WorldClass::Building
            | WorldClass::Fence
            | WorldClass::Pole
            | WorldClass::TrafficSign => 15,
            WorldClass::Vegetation | WorldClass::Trunk => 16,
        }
    }

    /// The raw SemanticKITTI id written to `.label` files (data-formats.md §3.3).
    pub fn kitti_raw_id(self) -> u16 {
        match self {
            WorldClass::Car => 10,
            WorldClass::Bicycle => 11,
            WorldClass::Motorcycle => 15,
            WorldClass::Truck => 18,
            WorldClass::Bus | WorldClass::Trailer | WorldClass::ConstructionVehicle => 20,
            WorldClass::Pedestrian => 30,
            WorldClass::Bicyclist => 31,
            WorldClass::Motorcyclist => 32,
            WorldClass::DriveableSurface => 40,
            WorldClass::Parking => 44,
            WorldClass::Sidewalk => 48,
            WorldClass::OtherFlat => 49,
            WorldClass::Building => 50,
            WorldClass::Fence | WorldClass::Barrier => 51,
            WorldClass::Vegetation => 70,
            WorldClass::Trunk => 71,
            WorldClass::Terrain => 72,
            WorldClass::Pole => 80,
            WorldClass::TrafficSign => 81,
            WorldClass::TrafficCone | WorldClass::OtherObject => 99,
        }
    }

    /// The nuScenes `category.name` of an annotated object of this class, `None` for stuff and
    /// for classes nuScenes does not box (riders are part of their two-wheeler's box).
    pub fn nuscenes_category(self) -> Option<&'static str> {
        Some(match self {
            WorldClass::Car => "vehicle.car",
            WorldClass::Truck => "vehicle.truck",
            WorldClass::Bus => "vehicle.bus.rigid",
            WorldClass::Trailer => "vehicle.trailer",
            WorldClass::ConstructionVehicle => "vehicle.construction",
            WorldClass::Pedestrian => "human.pedestrian.adult",
            WorldClass::Bicycle => "vehicle.bicycle",
            WorldClass::Motorcycle => "vehicle.motorcycle",
            WorldClass::Barrier => "movable_object.barrier",
            WorldClass::TrafficCone => "movable_object.trafficcone",
            _ => return None,
        })
    }

    /// Whether this is a ground class (a zone of the ground surface, not a solid).
    pub fn is_ground(self) -> bool {
        matches!(
            self,
            WorldClass::DriveableSurface
                | WorldClass::Parking
                | WorldClass::OtherFlat
                | WorldClass::Sidewalk
                | WorldClass::Terrain
        )
    }

    /// Precedence when several classes share a voxel: higher wins. Agents beat street furniture,
    /// which beats static bulk (buildings, foliage), which beats the ground.
    pub fn voxel_priority(self) -> u8 {
        match self {
            WorldClass::DriveableSurface
            | WorldClass::Parking
            | WorldClass::OtherFlat
            | WorldClass::Sidewalk
            | WorldClass::Terrain => 0,
            WorldClass::Building => 1,
            WorldClass::Vegetation => 2,
            WorldClass::Fence => 3,
            WorldClass::Trunk => 4,
            WorldClass::OtherObject => 5,
            WorldClass::Pole | WorldClass::TrafficSign => 6,
            WorldClass::Barrier | WorldClass::TrafficCone => 7,
            WorldClass::Trailer
            | WorldClass::Truck
            | WorldClass::Bus
            | WorldClass::ConstructionVehicle
            | WorldClass::Car => 8,
            WorldClass::Bicycle | WorldClass::Motorcycle => 9,
            WorldClass::Pedestrian | WorldClass::Bicyclist | WorldClass::Motorcyclist => 10,
        }
    }

    /// The Occ3D class name of [`Self::occ3d_id`].
    pub fn occ3d_name(self) -> &'static str {
        OCC3D_CLASS_NAMES[usize::from(self.occ3d_id())]
    }

    /// The SemanticKITTI SSC class (after `learning_map`) of [`Self::kitti_raw_id`].
    pub fn kitti_class(self) -> u8 {
        kitti_learning_map(self.kitti_raw_id()).unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use occ_core::classes::{OCC3D_FREE, kitti_ssc_class};

    #[test]
    fn ids_round_trip_and_all_is_in_discriminant_order() {
        for (i, c) in WorldClass::ALL.iter().enumerate() {
            assert_eq!(usize::from(c.id()), i, "{c:?}");
            assert_eq!(WorldClass::from_id(c.id()), Some(*c));
        }
        assert_eq!(WorldClass::from_id(NUM_WORLD_CLASSES as u8), None);
    }

    #[test]
    fn occ3d_mapping_is_explicit() {
        use WorldClass::*;
        let expected = [
            (OtherObject, "others"),
            (Barrier, "barrier"),
            (Bicycle, "bicycle"),
            (Bicyclist, "bicycle"),
            (Bus, "bus"),
            (Car, "car"),
            (ConstructionVehicle, "construction_vehicle"),
            (Motorcycle, "motorcycle"),
            (Motorcyclist, "motorcycle"),
            (Pedestrian, "pedestrian"),
            (TrafficCone, "traffic_cone"),
            (Trailer, "trailer"),
            (Truck, "truck"),
            (DriveableSurface, "driveable_surface"),
            (Parking, "driveable_surface"),
            (OtherFlat, "other_flat"),
            (Sidewalk, "sidewalk"),
            (Terrain, "terrain"),
            (Building, "manmade"),
            (Fence, "manmade"),
            (Pole, "manmade"),
            (TrafficSign, "manmade"),
            (Vegetation, "vegetation"),
            (Trunk, "vegetation"),
        ];
        assert_eq!(expected.len(), NUM_WORLD_CLASSES);
        for (class, name) in expected {
            assert_eq!(class.occ3d_name(), name, "{class:?}");
            assert!(class.occ3d_id() < OCC3D_FREE);
        }
        // Every Occ3D class 0..16 is produced by some world class.
        for id in 0..OCC3D_FREE {
            assert!(
                WorldClass::ALL.iter().any(|c| c.occ3d_id() == id),
                "occ3d id {id} unused"
            );
        }
    }

    #[test]
    fn kitti_mapping_is_explicit_and_valid() {
        use WorldClass::*;
        let expected: [(WorldClass, u16); NUM_WORLD_CLASSES] = [
            (Car, 10),
            (Bicycle, 11),
            (Motorcycle, 15),
            (Truck, 18),
            (Bus, 20),
            (Trailer, 20),
            (ConstructionVehicle, 20),
            (Pedestrian, 30),
            (Bicyclist, 31),
            (Motorcyclist, 32),
            (DriveableSurface, 40),
            (Parking, 44),
            (Sidewalk, 48),
            (OtherFlat, 49),
            (Building, 50),
            (Fence, 51),
            (Barrier, 51),
            (Vegetation, 70),
            (Trunk, 71),
            (Terrain, 72),
            (Pole, 80),
            (TrafficSign, 81),
            (TrafficCone, 99),
            (OtherObject, 99),
        ];
        for (class, raw) in expected {
            assert_eq!(class.kitti_raw_id(), raw, "{class:?}");
            assert!(
                kitti_learning_map(raw).is_some(),
                "raw {raw} is not a learning_map key"
            );
        }
        assert_eq!(Car.kitti_class(), 1);
        assert_eq!(Terrain.kitti_class(), 17);
        // other-object is ignored by the SSC evaluator, every other class is evaluated.
        assert_eq!(kitti_ssc_class(TrafficCone.kitti_raw_id()), 255);
        assert_eq!(kitti_ssc_class(Bicyclist.kitti_raw_id()), 7);
    }

    #[test]
    fn ground_classes_have_lowest_priority() {
        for c in WorldClass::ALL {
            assert_eq!(c.is_ground(), c.voxel_priority() == 0, "{c:?}");
        }
        assert!(WorldClass::Pedestrian.voxel_priority() > WorldClass::Car.voxel_priority());
        assert!(WorldClass::Car.nuscenes_category().is_some());
        assert!(WorldClass::Bicyclist.nuscenes_category().is_none());
    }
}
