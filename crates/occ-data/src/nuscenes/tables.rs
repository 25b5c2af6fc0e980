//! The 13 nuScenes v1.0 JSON tables as serde records (data-formats.md §1.2).
//!
//! Field order is the key order of the real files (e.g. `sample`: token, timestamp, prev, next,
//! scene_token), so serialising a record reproduces a real file's layout. Tokens are plain
//! `String`s (real tokens are 32 lowercase hex characters; any unique string is accepted).
//! Quaternions are `[w, x, y, z]`, translations metres, timestamps Unix microseconds.
//! Keys that the devkit adds in memory (`sample.data`, `sample.anns`, `sample_data.channel`,
//! `log.map_token`, ...) are not part of the files and not modelled here.

use serde::{Deserialize, Serialize};

/// A record of one nuScenes table.
pub trait Record {
    /// The table name (file stem), e.g. `sample_data`.
    const TABLE: &'static str;
    /// The record's unique token.
    fn token(&self) -> &str;
}

macro_rules! impl_record {
    ($($ty:ty => $table:literal),* $(,)?) => {
        $(impl Record for $ty {
            const TABLE: &'static str = $table;
            fn token(&self) -> &str {
                &self.token
            }
        })*
    };
}

/// `category.json`: an object category (e.g. `vehicle.car`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Category {
    /// Unique token.
    pub token: String,
    /// Category name, e.g. `vehicle.car`.
    pub name: String,
    /// Free-text description.
    pub description: String,
    /// lidarseg class index; present only in releases that ship lidarseg/panoptic.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub index: Option<u32>,
}

/// `attribute.json`: an instance property (e.g. `vehicle.moving`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Attribute {
    /// Unique token.
    pub token: String,
    /// Attribute name.
    pub name: String,
    /// Free-text description.
    pub description: String,
}

/// `visibility.json`: a visibility bin of an annotation (real tokens are `"1"`..`"4"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Visibility {
    /// Free-text description.
    pub description: String,
    /// Unique token.
    pub token: String,
    /// Level name, e.g. `v0-40`.
    pub level: String,
}

/// `instance.json`: one tracked object across a scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Instance {
    /// Unique token.
    pub token: String,
    /// The instance's category.
    pub category_token: String,
    /// Number of annotations of this instance.
    pub nbr_annotations: u32,
    /// First `sample_annotation` of the instance.
    pub first_annotation_token: String,
    /// Last `sample_annotation` of the instance.
    pub last_annotation_token: String,
}

/// `sensor.json`: a sensor channel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sensor {
    /// Unique token.
    pub token: String,
    /// Channel, e.g. `CAM_FRONT`, `LIDAR_TOP`.
    pub channel: String,
    /// `camera`, `lidar` or `radar`.
    pub modality: String,
}

/// `calibrated_sensor.json`: a sensor's calibration on one vehicle (sensor -> ego).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibratedSensor {
    /// Unique token.
    pub token: String,
    /// The calibrated sensor.
    pub sensor_token: String,
    /// Sensor origin in the ego frame (metres).
    pub translation: [f64; 3],
    /// Rotation sensor -> ego, `[w, x, y, z]`.
    pub rotation: [f64; 4],
    /// Row-major 3x3 intrinsic matrix for cameras; `[]` for lidar and radar.
    pub camera_intrinsic: Vec<[f64; 3]>,
}

/// `ego_pose.json`: the ego vehicle pose at a timestamp (ego -> global).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EgoPose {
    /// Unique token.
    pub token: String,
    /// Unix time (microseconds).
    pub timestamp: i64,
    /// Rotation ego -> global, `[w, x, y, z]`.
    pub rotation: [f64; 4],
    /// Ego origin in the global frame (metres; z is always 0 in real data).
    pub translation: [f64; 3],
}

/// `log.json`: one recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Log {
    /// Unique token.
    pub token: String,
    /// Log file name, e.g. `n015-2018-07-24-11-22-45+0800`.
    pub logfile: String,
    /// Vehicle name, e.g. `n015`.
    pub vehicle: String,
    /// Capture date `YYYY-MM-DD`.
    pub date_captured: String,
    /// Map location, e.g. `singapore-onenorth`.
    pub location: String,
}

/// `scene.json`: a ~20 s sequence of keyframes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    /// Unique token.
    pub token: String,
    /// The recording this scene comes from.
    pub log_token: String,
    /// Number of keyframe samples.
    pub nbr_samples: u32,
    /// First keyframe sample.
    pub first_sample_token: String,
    /// Last keyframe sample.
    pub last_sample_token: String,
    /// Scene name, e.g. `scene-0061` (decides the split, data-formats.md §1.6).
    pub name: String,
    /// Free-text description.
    pub description: String,
}

/// `sample.json`: a keyframe (2 Hz).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Unique token.
    pub token: String,
    /// Unix time (microseconds).
    pub timestamp: i64,
    /// Previous sample of the scene, `""` at the start.
    pub prev: String,
    /// Next sample of the scene, `""` at the end.
    pub next: String,
    /// The scene.
    pub scene_token: String,
}

/// `sample_data.json`: one sensor file (keyframe or sweep).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleData {
    /// Unique token.
    pub token: String,
    /// The sample (for sweeps: the one that follows closest in time).
    pub sample_token: String,
    /// Ego pose at this file's timestamp.
    pub ego_pose_token: String,
    /// Calibration of the sensor (also gives the channel).
    pub calibrated_sensor_token: String,
    /// Unix time (microseconds).
    pub timestamp: i64,
    /// `jpg` for cameras, `pcd` for lidar and radar.
    pub fileformat: String,
    /// Whether this file belongs to its sample's keyframe.
    pub is_key_frame: bool,
    /// Image height (pixels; 0 for lidar/radar).
    pub height: u32,
    /// Image width (pixels; 0 for lidar/radar).
    pub width: u32,
    /// Path relative to the dataroot (`samples/...` or `sweeps/...`).
    pub filename: String,
    /// Previous file of the same channel, `""` at the start.
    pub prev: String,
    /// Next file of the same channel, `""` at the end.
    pub next: String,
}

/// `sample_annotation.json`: one 3D box of an instance in a sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleAnnotation {
    /// Unique token.
    pub token: String,
    /// The annotated sample.
    pub sample_token: String,
    /// The annotated instance.
    pub instance_token: String,
    /// Visibility bin.
    pub visibility_token: String,
    /// Attributes.
    pub attribute_tokens: Vec<String>,
    /// Box centre in the global frame (metres).
    pub translation: [f64; 3],
    /// Box size `[width, length, height]` (metres).
    pub size: [f64; 3],
    /// Box rotation in the global frame, `[w, x, y, z]`.
    pub rotation: [f64; 4],
    /// Previous annotation of the instance, `""` at the start.
    pub prev: String,
    /// Next annotation of the instance, `""` at the end.
    pub next: String,
    /// Lidar points inside the box.
    pub num_lidar_pts: u32,
    /// Radar points inside the box.
    pub num_radar_pts: u32,
}

/// `map.json`: a rasterised semantic-prior map shared by logs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Map {
    /// Map category, `semantic_prior`.
    pub category: String,
    /// Unique token.
    pub token: String,
    /// PNG path relative to the dataroot, `maps/<hash>.png`.
    pub filename: String,
    /// Every log recorded on this map.
    pub log_tokens: Vec<String>,
}

impl_record! {
    Category => "category",
    Attribute => "attribute",
    Visibility => "visibility",
    Instance => "instance",
    Sensor => "sensor",
    CalibratedSensor => "calibrated_sensor",
    EgoPose => "ego_pose",
    Log => "log",
    Scene => "scene",
    Sample => "sample",
    SampleData => "sample_data",
    SampleAnnotation => "sample_annotation",
    Map => "map",
}

/// The 13 table names, in the order the devkit loads them (data-formats.md §1.2).
pub const TABLE_NAMES: [&str; 13] = [
    "category",
    "attribute",
    "visibility",
    "instance",
    "sensor",
    "calibrated_sensor",
    "ego_pose",
    "log",
    "scene",
    "sample",
    "sample_data",
    "sample_annotation",
    "map",
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_data_serialises_in_the_real_key_order() {
        let sd = SampleData {
            token: "t".into(),
            sample_token: "s".into(),
            ego_pose_token: "e".into(),
            calibrated_sensor_token: "c".into(),
            timestamp: 1,
            fileformat: "pcd".into(),
            is_key_frame: true,
            height: 0,
            width: 0,
            filename: "samples/LIDAR_TOP/x.pcd.bin".into(),
            prev: String::new(),
            next: String::new(),
        };
        let json = serde_json::to_string(&sd).expect("serialise");
        let keys: Vec<&str> = json
            .trim_matches(|c| c == '{' || c == '}')
            .split(',')
            .map(|kv| kv.split(':').next().unwrap_or("").trim_matches('"'))
            .collect();
        assert_eq!(
            keys,
            [
                "token",
                "sample_token",
                "ego_pose_token",
                "calibrated_sensor_token",
                "timestamp",
                "fileformat",
                "is_key_frame",
                "height",
                "width",
                "filename",
                "prev",
                "next"
            ]
        );
    }

    #[test]
    fn real_records_parse() {
        // Records as printed by the devkit tutorial / seen in the real v1.0 files.
        let ann: SampleAnnotation = serde_json::from_str(
            r#"{"token": "70aecbe9b64f4722ab3c230391a3beb8",
            "sample_token": "cd21dbfc3bd749c7b10a5c42562e0c42",
            "instance_token": "6dd2cbf4c24b4caeb625035869bca7b5", "visibility_token": "4",
            "attribute_tokens": ["4d8821270b4a47e3a8a300cbec48188e"],
            "translation": [373.214, 1130.48, 1.25], "size": [0.621, 0.669, 1.642],
            "rotation": [0.9831098797903927, 0.0, 0.0, -0.18301629506281616],
            "prev": "a1721876c0944cdd92ebc3c75d55d693", "next": "1e8e35d365a441a18dd5503a0ee1c208",
            "num_lidar_pts": 5, "num_radar_pts": 0}"#,
        )
        .expect("annotation");
        assert_eq!(ann.num_lidar_pts, 5);
        let cs: CalibratedSensor = serde_json::from_str(
            r#"{"token": "a", "sensor_token": "b", "translation": [0.943713, 0.0, 1.84023],
            "rotation": [0.7077955119163518, -0.006492242056004365, 0.010646214713995808,
            -0.7063073142877817], "camera_intrinsic": []}"#,
        )
        .expect("calibrated sensor");
        assert!(cs.camera_intrinsic.is_empty());
        let cat: Category =
            serde_json::from_str(r#"{"token": "c", "name": "vehicle.car", "description": "d"}"#)
                .expect("category");
        assert_eq!(cat.index, None);
        assert!(!serde_json::to_string(&cat).expect("json").contains("index"));
    }
}
