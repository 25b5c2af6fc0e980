//! Hand-built tiny nuScenes releases for tests (data-formats.md §5.1 minimal layout): 6 cameras
//! + LIDAR_TOP, one calibration per channel, one ego pose per sample_data, one log and map.

use glam::{DMat3, DQuat, DVec3};

use super::tables::*;
use super::{CAMS_FORECASTOCC, LIDAR_TOP, NuScenesTables};

/// Real CAM_FRONT intrinsics (data-formats.md §1.2).
pub const K_FRONT: [[f64; 3]; 3] = [
    [1266.417203046554, 0.0, 816.2670197447984],
    [0.0, 1266.417203046554, 491.50706579294757],
    [0.0, 0.0, 1.0],
];

/// Yaw (radians, ego frame) of each camera's optical axis, in [`CAMS_FORECASTOCC`] order.
pub const CAM_YAWS: [f64; 6] = [0.96, 0.0, -0.96, 1.9, std::f64::consts::PI, -1.9];

/// `ego_from_cam` rotation of an OpenCV camera looking along ego yaw `yaw`, as `[w, x, y, z]`.
pub fn cam_rotation(yaw: f64) -> [f64; 4] {
    let z = DVec3::new(yaw.cos(), yaw.sin(), 0.0);
    let x = DVec3::new(yaw.sin(), -yaw.cos(), 0.0);
    let y = DVec3::new(0.0, 0.0, -1.0);
    let q = DQuat::from_mat3(&DMat3::from_cols(x, y, z)).normalize();
    [q.w, q.x, q.y, q.z]
}

/// A scene to build: its name and number of keyframes.
pub struct SceneSpec {
    pub name: &'static str,
    pub num_samples: usize,
}

/// Builds the tables. Scene `k` starts at `1.5e15 + k * 1e9` µs, keyframes every 0.5 s; the
/// ego drives +x at 2 m per keyframe. Tokens are readable (`s<k>_<i>`, `sd_<ch>_<k>_<i>`).
pub fn tiny_tables(scenes: &[SceneSpec]) -> NuScenesTables {
    let mut t = NuScenesTables::default();
    t.log.push(Log {
        token: "log0".into(),
        logfile: "n015-2018-07-18-11-07-57+0800".into(),
        vehicle: "n015".into(),
        date_captured: "2018-07-18".into(),
        location: "singapore-onenorth".into(),
    });
    t.map.push(Map {
        category: "semantic_prior".into(),
        token: "53992ee3023e5494b90c316c183be829".into(),
        filename: "maps/53992ee3023e5494b90c316c183be829.png".into(),
        log_tokens: vec!["log0".into()],
    });
    let channels: Vec<&str> = CAMS_FORECASTOCC
        .iter()
        .copied()
        .chain([LIDAR_TOP])
        .collect();
    for (c, ch) in channels.iter().enumerate() {
        let camera = c < 6;
        t.sensor.push(Sensor {
            token: format!("sensor_{ch}"),
            channel: (*ch).into(),
            modality: if camera { "camera" } else { "lidar" }.into(),
        });
        t.calibrated_sensor.push(CalibratedSensor {
            token: format!("cs_{ch}"),
            sensor_token: format!("sensor_{ch}"),
            translation: if camera {
                [1.5, 0.0, 1.5]
            } else {
                [0.943713, 0.0, 1.84023]
            },
            rotation: if camera {
                cam_rotation(CAM_YAWS[c])
            } else {
                [
                    0.7077955119163518,
                    -0.006492242056004365,
                    0.010646214713995808,
                    -0.7063073142877817,
                ]
            },
            camera_intrinsic: if camera { K_FRONT.to_vec() } else { Vec::new() },
        });
    }
    for (k, spec) in scenes.iter().enumerate() {
        let scene_token = format!("scene{k}");
        let token = |i: usize| format!("s{k}_{i}");
        let n = spec.num_samples;
        t.scene.push(Scene {
            token: scene_token.clone(),
            log_token: "log0".into(),
            nbr_samples: n as u32,
            first_sample_token: token(0),
            last_sample_token: token(n - 1),
            name: spec.name.into(),
            description: "tiny".into(),
        });
        for i in 0..n {
            let ts = 1_500_000_000_000_000 + k as i64 * 1_000_000_000 + i as i64 * 500_000;
            t.sample.push(Sample {
                token: token(i),
                timestamp: ts,
                prev: if i == 0 { String::new() } else { token(i - 1) },
                next: if i + 1 == n {
                    String::new()
                } else {
                    token(i + 1)
                },
                scene_token: scene_token.clone(),
            });
            for (c, ch) in channels.iter().enumerate() {
                let camera = c < 6;
                let sd = |i: usize| format!("sd_{ch}_{k}_{i}");
                let sd_ts = ts + if camera { 10_000 } else { 0 };
                t.ego_pose.push(EgoPose {
                    token: sd(i),
                    timestamp: sd_ts,
                    rotation: [1.0, 0.0, 0.0, 0.0],
                    translation: [100.0 + 2.0 * i as f64, 50.0 + 1000.0 * k as f64, 0.0],
                });
                t.sample_data.push(SampleData {
                    token: sd(i),
                    sample_token: token(i),
                    ego_pose_token: sd(i),
                    calibrated_sensor_token: format!("cs_{ch}"),
                    timestamp: sd_ts,
                    fileformat: if camera { "jpg" } else { "pcd" }.into(),
                    is_key_frame: true,
                    height: if camera { 900 } else { 0 },
                    width: if camera { 1600 } else { 0 },
                    filename: format!(
                        "samples/{ch}/n015-2018-07-18-11-07-57+0800__{ch}__{sd_ts}.{}",
                        if camera { "jpg" } else { "pcd.bin" }
                    ),
                    prev: if i == 0 { String::new() } else { sd(i - 1) },
                    next: if i + 1 == n { String::new() } else { sd(i + 1) },
                });
            }
        }
    }
    t
}
