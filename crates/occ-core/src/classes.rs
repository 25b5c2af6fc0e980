//! Class tables: Occ3D-nuScenes (18 classes, data-formats.md §2.3, official-spec.md §9) and
//! SemanticKITTI (raw ids, `learning_map`, 20 classes, the SSC remap rule; data-formats.md §3.3).

/// Number of Occ3D classes including `free`.
pub const OCC3D_NUM_CLASSES: usize = 18;
/// The Occ3D `free` (empty) class.
pub const OCC3D_FREE: u8 = 17;

/// Occ3D class names, index = class id.
pub const OCC3D_CLASS_NAMES: [&str; OCC3D_NUM_CLASSES] = [
    "others",
    "barrier",
    "bicycle",
    "bus",
    "car",
    "construction_vehicle",
    "motorcycle",
    "pedestrian",
    "traffic_cone",
    "trailer",
    "truck",
    "driveable_surface",
    "other_flat",
    "sidewalk",
    "terrain",
    "manmade",
    "vegetation",
    "free",
];

/// The palette used by the Occ3D / ForecastOcc visualisations (RGB), index = class id.
pub const OCC3D_PALETTE: [[u8; 3]; OCC3D_NUM_CLASSES] = [
    [0, 0, 0],
    [255, 120, 50],
    [255, 192, 203],
    [255, 255, 0],
    [0, 150, 245],
    [0, 255, 255],
    [200, 180, 0],
    [255, 0, 0],
    [255, 240, 150],
    [135, 60, 0],
    [160, 32, 240],
    [255, 0, 255],
    [175, 0, 75],
    [75, 0, 75],
    [150, 240, 80],
    [230, 230, 250],
    [0, 175, 0],
    [255, 255, 255],
];

/// Number of SemanticKITTI SSC classes (0 = empty).
pub const KITTI_NUM_CLASSES: usize = 20;
/// The value used for ignored voxels after the SSC remap.
pub const KITTI_IGNORE: u8 = 255;

/// SemanticKITTI class names after `learning_map`, index = class id.
pub const KITTI_CLASS_NAMES: [&str; KITTI_NUM_CLASSES] = [
    "empty",
    "car",
    "bicycle",
    "motorcycle",
    "truck",
    "other-vehicle",
    "person",
    "bicyclist",
    "motorcyclist",
    "road",
    "parking",
    "sidewalk",
    "other-ground",
    "building",
    "fence",
    "vegetation",
    "trunk",
    "terrain",
    "pole",
    "traffic-sign",
];

/// RGB colours of the SemanticKITTI classes (the api's `color_map`, converted from BGR).
pub const KITTI_PALETTE: [[u8; 3]; KITTI_NUM_CLASSES] = [
    [255, 255, 255],
    [100, 150, 245],
    [100, 230, 245],
    [30, 60, 150],
    [80, 30, 180],
    [100, 80, 250],
    [255, 30, 30],
    [255, 40, 200],
    [150, 30, 90],
    [255, 0, 255],
    [255, 150, 255],
    [75, 0, 75],
    [175, 0, 75],
    [255, 200, 0],
    [255, 120, 50],
    [0, 175, 0],
    [135, 60, 0],
    [150, 240, 80],
    [255, 240, 150],
    [255, 0, 0],
];

/// `learning_map` of `semantic-kitti.yaml`: (raw id, class id).
pub const KITTI_LEARNING_MAP: [(u16, u8); 34] = [
    (0, 0),
    (1, 0),
    (10, 1),
    (11, 2),
    (13, 5),
    (15, 3),
    (16, 5),
    (18, 4),
    (20, 5),
    (30, 6),
    (31, 7),
    (32, 8),
    (40, 9),
    (44, 10),
    (48, 11),
    (49, 12),
    (50, 13),
    (51, 14),
    (52, 0),
    (60, 9),
    (70, 15),
    (71, 16),
    (72, 17),
    (80, 18),
    (81, 19),
    (99, 0),
    (252, 1),
    (253, 7),
    (254, 6),
    (255, 8),
    (256, 5),
    (257, 5),
    (258, 4),
    (259, 5),
];

/// `learning_map_inv`: class id -> raw id (the ids a prediction `.label` must contain).
pub const KITTI_LEARNING_MAP_INV: [u16; KITTI_NUM_CLASSES] = [
    0, 10, 11, 15, 18, 20, 30, 31, 32, 40, 44, 48, 49, 50, 51, 70, 71, 72, 80, 81,
];

/// Size of the official SSC lookup table (`max raw key + 100`).
pub const KITTI_SSC_LUT_LEN: usize = 259 + 100;

/// The SSC remap table of `evaluate_completion.py`: `learning_map` with every 0 entry set to
/// [`KITTI_IGNORE`] except raw 0 itself (raw 1, 52, 99 and unknown ids become ignore).
pub fn kitti_ssc_lut() -> [u8; KITTI_SSC_LUT_LEN] {
    let mut lut = [KITTI_IGNORE; KITTI_SSC_LUT_LEN];
    for (raw, class) in KITTI_LEARNING_MAP {
        if class != 0 {
            lut[usize::from(raw)] = class;
        }
    }
    lut[0] = 0;
    lut
}

/// Maps a raw SemanticKITTI id to its SSC class (255 = ignore), as the official evaluator does.
pub fn kitti_ssc_class(raw: u16) -> u8 {
    let lut = kitti_ssc_lut();
    lut.get(usize::from(raw)).copied().unwrap_or(KITTI_IGNORE)
}

/// Maps a raw SemanticKITTI id with plain `learning_map` (unknown ids -> `None`).
pub fn kitti_learning_map(raw: u16) -> Option<u8> {
    KITTI_LEARNING_MAP
        .iter()
        .find(|(r, _)| *r == raw)
        .map(|(_, c)| *c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ssc_lut_ignores_outliers_and_keeps_empty() {
        assert_eq!(kitti_ssc_class(0), 0);
        assert_eq!(kitti_ssc_class(1), KITTI_IGNORE);
        assert_eq!(kitti_ssc_class(52), KITTI_IGNORE);
        assert_eq!(kitti_ssc_class(99), KITTI_IGNORE);
        assert_eq!(kitti_ssc_class(10), 1);
        // Raw 255 is moving-motorcyclist, not ignore.
        assert_eq!(kitti_ssc_class(255), 8);
        assert_eq!(kitti_ssc_class(300), KITTI_IGNORE);
        assert_eq!(kitti_ssc_class(9999), KITTI_IGNORE);
    }

    #[test]
    fn inverse_map_round_trips_every_class() {
        for (class, raw) in KITTI_LEARNING_MAP_INV.iter().enumerate() {
            assert_eq!(kitti_learning_map(*raw), Some(class as u8), "raw {raw}");
        }
        assert_eq!(OCC3D_CLASS_NAMES[usize::from(OCC3D_FREE)], "free");
    }
}
