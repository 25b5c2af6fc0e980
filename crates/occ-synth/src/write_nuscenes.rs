//! Writes a synthetic nuScenes v1.0 + Occ3D-nuScenes dataset (data-formats.md §5.1-5.2) that
//! the official devkit loads and that our own readers treat exactly like the real one.
//!
//! Per scene one procedural [`World`] is generated; the ego drives through it and every
//! keyframe (2 Hz) gets: 6 camera JPEGs (each at its own timestamp, a few ms apart like the real
//! rig, with its own ego pose), a LIDAR_TOP `.pcd.bin` at the sample timestamp, and an Occ3D
//! `labels.npz` voxelised in the ego frame of the LiDAR keyframe with ray-cast masks.
//! Scene names are official ones (mini_train/mini_val for up to 10 scenes, train/val lists
//! beyond), so the official split logic assigns them unchanged (§1.6). Everything is derived
//! from the seed: same seed and options give byte-identical files.

use std::path::Path;
use std::time::Instant;

use image::RgbImage;
use indicatif::ProgressBar;
use occ_core::{PinholeCamera, Pose, VoxelGridSpec};
use occ_data::atomic::write_atomic;
use occ_data::npz::NpzCompression;
use occ_data::nuscenes::{
    self, CalibratedSensor, EgoPose, Log, Map, NuScenesTables, Sample, SampleData, Scene, Sensor,
    Version,
};
use occ_data::occ3d::{Occ3dLabels, gt_path};
use occ_data::{OccDataError, Result};

use crate::camera::render_camera;
use crate::lidar::{LidarSpec, cast_lidar};
use crate::noise::mix64;
use crate::rig::{NuScenesRig, resize_intrinsics};
use crate::tokens::TokenGen;
use crate::voxelize::{
    LidarScan, camera_observed_mask, lidar_observed_mask, occ3d_mask_camera, occ3d_semantics,
    voxelize,
};
use crate::world::{World, WorldConfig};

/// Keyframe period of nuScenes samples (2 Hz), microseconds.
const KEYFRAME_PERIOD_US: i64 = 500_000;
/// First sample timestamp of scene 0 (2018-08-01 08:00 UTC, µs since the Unix epoch).
const FIRST_TIMESTAMP_US: i64 = 1_533_110_400_000_000;
/// Gap between the start times of consecutive scenes (µs): scenes never overlap in time.
const SCENE_SPACING_US: i64 = 3_600_000_000;
/// Camera trigger offsets after the LiDAR keyframe, per channel (µs), as the real rig fires
/// its cameras while the LiDAR sweeps past them.
const CAMERA_OFFSETS_US: [(&str, i64); 6] = [
    ("CAM_FRONT", 12_000),
    ("CAM_FRONT_RIGHT", 20_000),
    ("CAM_BACK_RIGHT", 28_000),
    ("CAM_BACK", 37_000),
    ("CAM_BACK_LEFT", 45_000),
    ("CAM_FRONT_LEFT", 4_000),
];
/// The real semantic-prior map tokens per location (data-formats.md §1.2, map).
const MAP_TOKENS: [(&str, &str); 2] = [
    ("singapore-onenorth", "53992ee3023e5494b90c316c183be829"),
    ("boston-seaport", "36092f0b03a857c6a3403e25b4b7aab3"),
];
/// Keyframes before and after a keyframe whose LiDAR scans make up its `mask_lidar` (real
/// Occ3D accumulates the LiDAR of the whole sequence; ±1 s gives a dense mask nearby).
const LIDAR_MASK_NEIGHBOURS: usize = 2;
/// Camera rays per image width used to build `mask_camera`: a ray every `width / 200` pixels
/// (stride 2 at 400x225, 8 at 1600x900) leaves no radial gaps inside the 40 m grid.
const MASK_RAYS_PER_ROW: u32 = 200;

/// Options of a synthetic nuScenes + Occ3D dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct NuScenesSynthConfig {
    /// Seed: same seed and options give byte-identical files.
    pub seed: u64,
    /// Number of scenes. Up to 10 are written as `v1.0-mini` with the official mini scene names
    /// (8 train, 2 val), more as `v1.0-trainval` with names from the official train/val lists.
    pub num_scenes: usize,
    /// How many of the scenes are val scenes (written last). `None`: a fifth (at least one,
    /// at most 2 in `v1.0-mini`). `Some(num_scenes)` writes a val-only set, such as the
    /// held-out benchmark whose seed no training set uses.
    pub val_scenes: Option<usize>,
    /// Keyframes per scene (2 Hz). At least 7 give a +3 s forecasting window.
    pub keyframes_per_scene: usize,
    /// Written image size (width, height); the intrinsics are scaled from 1600x900.
    pub image_size: (u32, u32),
    /// JPEG quality (1..=100).
    pub jpeg_quality: u8,
    /// A rig as real cars have it: the ego pitches and rolls with its motion and the road
    /// ([`WorldConfig::ego_tilt`]), each scene's cameras are mounted up to 1° and 1 cm off
    /// their nominal pose ([`NuScenesRig::with_mounting_deviations`]), and the images carry
    /// sensor noise ([`add_sensor_noise`]). Off: a level ego and the nominal rig, the world the
    /// demo and the committed results were made in.
    pub realistic_rig: bool,
    /// World options; the seed is replaced per scene.
    pub world: WorldConfig,
}

impl Default for NuScenesSynthConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            num_scenes: 10,
            val_scenes: None,
            keyframes_per_scene: 20,
            image_size: (400, 225),
            jpeg_quality: 90,
            realistic_rig: false,
            world: WorldConfig::default(),
        }
    }
}

/// What was written.
#[derive(Debug, Clone)]
pub struct SynthSummary {
    /// nuScenes version folder (or `SemanticKITTI`).
    pub version: String,
    /// Scene (sequence) names with their split.
    pub scenes: Vec<(String, String)>,
    /// Keyframes (labelled frames) written.
    pub keyframes: usize,
    /// Files written.
    pub files: usize,
    /// Bytes written.
    pub bytes: u64,
    /// Wall time (seconds).
    pub elapsed_secs: f64,
}

/// The version and the official scene names a synthetic set of `n` scenes uses, val last:
/// `val` of them (default a fifth, at least one) from the official val list.
///
/// # Errors
/// More val scenes than `n`, or than the official list of that version holds.
pub fn plan_scenes(
    n: usize,
    val: Option<usize>,
) -> std::result::Result<(Version, Vec<&'static str>), String> {
    let (mini, val) = match val {
        None => {
            let v = if n >= 2 { (n / 5).max(1) } else { 0 };
            if n <= 10 {
                (true, v.min(2))
            } else {
                (false, v)
            }
        }
        Some(v) if v > n => return Err(format!("val_scenes {v} exceeds num_scenes {n}")),
        Some(v) => (
            n - v <= nuscenes::splits::mini_train().len()
                && v <= nuscenes::splits::mini_val().len(),
            v,
        ),
    };
    let (train_listed, val_listed) = if mini {
        (
            nuscenes::splits::mini_train().len(),
            nuscenes::splits::mini_val().len(),
        )
    } else {
        (
            nuscenes::splits::train().len(),
            nuscenes::splits::val().len(),
        )
    };
    if val > val_listed || n - val > train_listed {
        return Err(format!(
            "{} train + {val} val scenes: the official lists hold {train_listed} + {val_listed}",
            n - val
        ));
    }
    Ok(if mini {
        let mut names: Vec<&str> = nuscenes::splits::mini_train()
            .into_iter()
            .take(n - val)
            .collect();
        names.extend(nuscenes::splits::mini_val().into_iter().take(val));
        (Version::Mini, names)
    } else {
        let mut names: Vec<&str> = nuscenes::splits::train()
            .into_iter()
            .take(n - val)
            .collect();
        names.extend(nuscenes::splits::val().into_iter().take(val));
        (Version::Trainval, names)
    })
}

/// Writes a synthetic nuScenes v1.0 + Occ3D dataset to `out` (the dataroot).
///
/// # Errors
/// Invalid options, or any I/O error (naming the file).
pub fn write_nuscenes(
    config: &NuScenesSynthConfig,
    out: &Path,
    progress: &ProgressBar,
) -> Result<SynthSummary> {
    let start = Instant::now();
    if config.num_scenes == 0 || config.num_scenes > 850 {
        return Err(OccDataError::invalid(out, "num_scenes must be in 1..=850"));
    }
    if config.keyframes_per_scene < 2 {
        return Err(OccDataError::invalid(
            out,
            "keyframes_per_scene must be at least 2",
        ));
    }
    let (version, names) = plan_scenes(config.num_scenes, config.val_scenes)
        .map_err(|e| OccDataError::invalid(out, e))?;
    let base_rig = NuScenesRig::nuscenes();
    let (width, height) = config.image_size;
    if width < 16 || height < 16 {
        return Err(OccDataError::invalid(
            out,
            "image_size must be at least 16x16",
        ));
    }
    let mask_stride = (width / MASK_RAYS_PER_ROW).max(1);
    let mut tokens = TokenGen::new(config.seed);
    let mut tables = NuScenesTables::default();
    let mut stats = WriteStats::default();

    // Sensors: one record per channel.
    let mut sensor_tokens = Vec::new();
    for cam in &base_rig.cameras {
        let token = tokens.next();
        tables.sensor.push(Sensor {
            token: token.clone(),
            channel: cam.channel.clone(),
            modality: "camera".into(),
        });
        sensor_tokens.push(token);
    }
    let lidar_sensor_token = tokens.next();
    tables.sensor.push(Sensor {
        token: lidar_sensor_token.clone(),
        channel: nuscenes::LIDAR_TOP.into(),
        modality: "lidar".into(),
    });

    progress.set_length((config.num_scenes * config.keyframes_per_scene) as u64);
    let mut summary_scenes = Vec::new();
    let mut logs_by_location: Vec<(String, Vec<String>)> = Vec::new();
    for (scene_index, name) in names.iter().enumerate() {
        progress.set_message(name.to_string());
        let world_config = WorldConfig {
            seed: scene_seed(config.seed, scene_index),
            duration_secs: config.keyframes_per_scene as f64 * 0.5 + 1.0,
            ego_tilt: config.world.ego_tilt || config.realistic_rig,
            ..config.world.clone()
        };
        let rig = if config.realistic_rig {
            base_rig
                .clone()
                .with_mounting_deviations(mix64(world_config.seed ^ MOUNTING_SEED), 1.0)
        } else {
            base_rig.clone()
        };
        let world = World::generate(&world_config);
        let location = if world.drive_on_left() {
            "singapore-onenorth"
        } else {
            "boston-seaport"
        };
        let vehicle = if world.drive_on_left() {
            "n015"
        } else {
            "n008"
        };
        let base_us = FIRST_TIMESTAMP_US + scene_index as i64 * SCENE_SPACING_US;
        let logfile = log_file_name(vehicle, base_us, world.drive_on_left());

        let log_token = tokens.next();
        tables.log.push(Log {
            token: log_token.clone(),
            logfile: logfile.clone(),
            vehicle: vehicle.into(),
            date_captured: logfile[5..15].to_owned(),
            location: location.into(),
        });
        match logs_by_location.iter_mut().find(|(l, _)| l == location) {
            Some((_, logs)) => logs.push(log_token.clone()),
            None => logs_by_location.push((location.to_owned(), vec![log_token.clone()])),
        }

        // Calibrated sensors of this scene.
        let mut cam_calib_tokens = Vec::new();
        let scaled: Vec<PinholeCamera> = rig
            .cameras
            .iter()
            .map(|c| resize_intrinsics(&c.intrinsics, width, height))
            .collect();
        for (i, cam) in rig.cameras.iter().enumerate() {
            let token = tokens.next();
            let (rotation, translation) = cam.ego_from_cam.to_nuscenes();
            tables.calibrated_sensor.push(CalibratedSensor {
                token: token.clone(),
                sensor_token: sensor_tokens[i].clone(),
                translation,
                rotation,
                camera_intrinsic: scaled[i].matrix().to_vec(),
            });
            cam_calib_tokens.push(token);
        }
        let lidar_calib_token = tokens.next();
        let (rotation, translation) = rig.lidar.ego_from_lidar.to_nuscenes();
        tables.calibrated_sensor.push(CalibratedSensor {
            token: lidar_calib_token.clone(),
            sensor_token: lidar_sensor_token.clone(),
            translation,
            rotation,
            camera_intrinsic: Vec::new(),
        });

        // Tokens of the samples and of each channel's sample_data, known up front so that the
        // prev/next chains can be written in one pass.
        let k = config.keyframes_per_scene;
        let sample_tokens: Vec<String> = (0..k).map(|_| tokens.next()).collect();
        let channel_tokens: Vec<Vec<String>> = (0..=rig.cameras.len())
            .map(|_| (0..k).map(|_| tokens.next()).collect())
            .collect();
        let scene_token = tokens.next();
        let chain = |list: &[String], i: usize| -> (String, String) {
            let prev = if i == 0 {
                String::new()
            } else {
                list[i - 1].clone()
            };
            let next = list.get(i + 1).cloned().unwrap_or_default();
            (prev, next)
        };

        // Every keyframe's LiDAR scan, cast once: written as .pcd.bin and accumulated into the
        // neighbouring keyframes' mask_lidar.
        let spec = LidarSpec::nuscenes_lidar_top();
        let scans: Vec<(Pose, Vec<[f32; 5]>)> = (0..k)
            .map(|key| {
                let t = key as f64 * KEYFRAME_PERIOD_US as f64 * 1e-6;
                let pose = world.global_from_ego(t) * rig.lidar.ego_from_lidar;
                (pose, cast_lidar(&world, t, &pose, &spec))
            })
            .collect();
        for key in 0..k {
            let sample_us = base_us + key as i64 * KEYFRAME_PERIOD_US;
            let (prev, next) = chain(&sample_tokens, key);
            tables.sample.push(Sample {
                token: sample_tokens[key].clone(),
                timestamp: sample_us,
                prev,
                next,
                scene_token: scene_token.clone(),
            });

            // LiDAR keyframe at the sample timestamp: the Occ3D ego frame.
            let t_lidar = (sample_us - base_us) as f64 * 1e-6;
            let global_from_ego = world.global_from_ego(t_lidar);
            let (_, points) = &scans[key];
            let lidar_sd_token = channel_tokens[rig.cameras.len()][key].clone();
            let lidar_file = format!(
                "samples/{ch}/{logfile}__{ch}__{sample_us}.pcd.bin",
                ch = nuscenes::LIDAR_TOP
            );
            nuscenes::write_lidar_points(out.join(&lidar_file), points)?;
            stats.add_file(&out.join(&lidar_file));
            let (prev, next) = chain(&channel_tokens[rig.cameras.len()], key);
            push_sample_data(
                &mut tables,
                SampleData {
                    token: lidar_sd_token.clone(),
                    sample_token: sample_tokens[key].clone(),
                    ego_pose_token: lidar_sd_token.clone(),
                    calibrated_sensor_token: lidar_calib_token.clone(),
                    timestamp: sample_us,
                    fileformat: "pcd".into(),
                    is_key_frame: true,
                    height: 0,
                    width: 0,
                    filename: lidar_file,
                    prev,
                    next,
                },
                &global_from_ego,
            );

            // Cameras, each at its own trigger time and ego pose.
            let mut camera_views = Vec::with_capacity(rig.cameras.len());
            for (i, cam) in rig.cameras.iter().enumerate() {
                let offset = CAMERA_OFFSETS_US
                    .iter()
                    .find(|(ch, _)| *ch == cam.channel)
                    .map_or(0, |(_, o)| *o);
                let cam_us = sample_us + offset;
                let t_cam = (cam_us - base_us) as f64 * 1e-6;
                let global_from_ego_cam = world.global_from_ego(t_cam);
                let global_from_cam = global_from_ego_cam * cam.ego_from_cam;
                let mut image = render_camera(&world, t_cam, &global_from_cam, &scaled[i]);
                if config.realistic_rig {
                    add_sensor_noise(&mut image, mix64(world_config.seed ^ cam_us as u64));
                }
                let file = format!(
                    "samples/{ch}/{logfile}__{ch}__{cam_us}.jpg",
                    ch = cam.channel
                );
                write_jpeg(&out.join(&file), &image, config.jpeg_quality)?;
                stats.add_file(&out.join(&file));
                let sd_token = channel_tokens[i][key].clone();
                let (prev, next) = chain(&channel_tokens[i], key);
                push_sample_data(
                    &mut tables,
                    SampleData {
                        token: sd_token.clone(),
                        sample_token: sample_tokens[key].clone(),
                        ego_pose_token: sd_token,
                        calibrated_sensor_token: cam_calib_tokens[i].clone(),
                        timestamp: cam_us,
                        fileformat: "jpg".into(),
                        is_key_frame: true,
                        height,
                        width,
                        filename: file,
                        prev,
                        next,
                    },
                    &global_from_ego_cam,
                );
                camera_views.push((global_from_cam, scaled[i]));
            }

            // Occ3D ground truth in the ego frame of the LiDAR keyframe.
            let grid = VoxelGridSpec::OCC3D;
            let labels = voxelize(&world, t_lidar, &global_from_ego, &grid);
            // Occ3D accumulates LiDAR over the sequence: use the scans of the keyframes up to
            // LIDAR_MASK_NEIGHBOURS before and after this one.
            let lo = key.saturating_sub(LIDAR_MASK_NEIGHBOURS);
            let hi = (key + LIDAR_MASK_NEIGHBOURS + 1).min(k);
            let accumulated: Vec<LidarScan<'_>> = scans[lo..hi]
                .iter()
                .map(|(pose, points)| LidarScan {
                    global_from_lidar: *pose,
                    points,
                })
                .collect();
            let mask_lidar = lidar_observed_mask(&grid, &global_from_ego, &accumulated);
            let mask_cam =
                camera_observed_mask(&labels, &grid, &global_from_ego, &camera_views, mask_stride);
            let occ = Occ3dLabels {
                semantics: occ3d_semantics(&labels),
                mask_camera: occ3d_mask_camera(&mask_cam, &mask_lidar),
                mask_lidar,
            };
            let path = gt_path(out, name, &sample_tokens[key]);
            occ.write(&path, NpzCompression::Deflated)?;
            stats.add_file(&path);
            progress.inc(1);
        }

        tables.scene.push(Scene {
            token: scene_token,
            log_token,
            nbr_samples: k as u32,
            first_sample_token: sample_tokens[0].clone(),
            last_sample_token: sample_tokens[k - 1].clone(),
            name: (*name).to_owned(),
            description: format!(
                "synthetic {}, {} traffic, seed {}",
                location,
                if world.drive_on_left() {
                    "left-hand"
                } else {
                    "right-hand"
                },
                world_config.seed
            ),
        });
        summary_scenes.push((
            (*name).to_owned(),
            nuscenes::split_of(version, name).as_str().to_owned(),
        ));
    }

    // The semantic-prior map: the devkit requires an existing PNG per map record and that
    // every log is covered. Its raster is not used by ForecastOcc; a blank mask is written.
    for (location, logs) in logs_by_location {
        let token = MAP_TOKENS
            .iter()
            .find(|(l, _)| *l == location)
            .map_or_else(|| tokens.next(), |(_, t)| (*t).to_owned());
        let filename = format!("maps/{token}.png");
        write_png(&out.join(&filename), &RgbImage::new(64, 64))?;
        stats.add_file(&out.join(&filename));
        tables.map.push(Map {
            category: "semantic_prior".into(),
            token,
            filename,
            log_tokens: logs,
        });
    }
    tables.write(out, version.as_str())?;
    stats.files += 13;

    Ok(SynthSummary {
        version: version.as_str().to_owned(),
        scenes: summary_scenes,
        keyframes: config.num_scenes * config.keyframes_per_scene,
        files: stats.files,
        bytes: stats.bytes,
        elapsed_secs: start.elapsed().as_secs_f64(),
    })
}

/// Appends a sample_data record and its ego pose (token = the sample_data token, as in the
/// real data).
fn push_sample_data(tables: &mut NuScenesTables, sd: SampleData, global_from_ego: &Pose) {
    let (rotation, translation) = global_from_ego.to_nuscenes();
    tables.ego_pose.push(EgoPose {
        token: sd.ego_pose_token.clone(),
        timestamp: sd.timestamp,
        rotation,
        translation: [translation[0], translation[1], 0.0],
    });
    tables.sample_data.push(sd);
}

/// Salt of the per-scene mounting deviations of a realistic rig.
const MOUNTING_SEED: u64 = 0x6D6F_756E_7473;
/// Standard deviation of a realistic rig's sensor noise, in 8-bit grey levels.
const SENSOR_NOISE_SIGMA: f32 = 2.5;

/// Sensor noise on a rendered image: independent per pixel and channel, roughly Gaussian (the
/// sum of four uniform hashes) with [`SENSOR_NOISE_SIGMA`] grey levels, a pure function of
/// `seed` and the pixel.
pub fn add_sensor_noise(image: &mut RgbImage, seed: u64) {
    // four uniforms on [-0.5, 0.5) sum to a variance of 1/3
    let scale = SENSOR_NOISE_SIGMA * 3f32.sqrt();
    for (i, v) in image.as_mut().iter_mut().enumerate() {
        let h = mix64(seed ^ mix64(i as u64));
        let n: f32 = (0..4)
            .map(|k| ((h >> (16 * k)) & 0xFFFF) as f32 / 65536.0 - 0.5)
            .sum();
        *v = (f32::from(*v) + scale * n).round().clamp(0.0, 255.0) as u8;
    }
}

/// A per-scene seed derived from the dataset seed.
pub(crate) fn scene_seed(seed: u64, index: usize) -> u64 {
    mix64(seed ^ mix64(index as u64 + 1))
}

/// A log file name in the real pattern (`n015-2018-07-24-11-22-45+0800`): local time of the
/// start, with the location's UTC offset.
fn log_file_name(vehicle: &str, start_us: i64, singapore: bool) -> String {
    let offset_secs = if singapore { 8 * 3600 } else { -4 * 3600 };
    let secs = start_us / 1_000_000 + offset_secs;
    let days = secs / 86_400;
    let (y, m, d) = civil_from_days(days);
    let tod = secs % 86_400;
    let tz = if singapore { "+0800" } else { "-0400" };
    format!(
        "{vehicle}-{y:04}-{m:02}-{d:02}-{:02}-{:02}-{:02}{tz}",
        tod / 3600,
        (tod / 60) % 60,
        tod % 60
    )
}

/// Gregorian date of a day count since 1970-01-01 (H. Hinnant's algorithm).
fn civil_from_days(z: i64) -> (i64, i64, i64) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

/// Byte and file counters.
#[derive(Debug, Default)]
pub(crate) struct WriteStats {
    pub(crate) files: usize,
    pub(crate) bytes: u64,
}

impl WriteStats {
    pub(crate) fn add_file(&mut self, path: &Path) {
        self.files += 1;
        self.bytes += std::fs::metadata(path).map_or(0, |m| m.len());
    }
}

/// Encodes a JPEG (baseline, deterministic) and writes it atomically.
pub(crate) fn write_jpeg(path: &Path, image: &RgbImage, quality: u8) -> Result<()> {
    let mut bytes = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, quality)
        .encode_image(image)
        .map_err(|source| OccDataError::Image {
            path: path.to_owned(),
            source,
        })?;
    write_atomic(path, &bytes)
}

/// Encodes a PNG and writes it atomically.
pub(crate) fn write_png(path: &Path, image: &RgbImage) -> Result<()> {
    occ_data::atomic::write_png(path, image)
}

#[cfg(test)]
mod tests {
    use super::*;
    use occ_data::nuscenes::Split;

    #[test]
    fn scene_plan_uses_official_names_with_val_last() {
        let (v, names) = plan_scenes(10, None).unwrap();
        assert_eq!(v, Version::Mini);
        assert_eq!(names.len(), 10);
        assert_eq!(nuscenes::split_of(v, names[0]), Split::Train);
        assert_eq!(nuscenes::split_of(v, names[9]), Split::Val);
        let (v, names) = plan_scenes(3, None).unwrap();
        assert_eq!(
            names
                .iter()
                .filter(|n| nuscenes::split_of(v, n) == Split::Val)
                .count(),
            1
        );
        let (v, names) = plan_scenes(20, None).unwrap();
        assert_eq!(v, Version::Trainval);
        assert_eq!(
            names
                .iter()
                .filter(|n| nuscenes::split_of(v, n) == Split::Val)
                .count(),
            4
        );
        // a val-only set (the held-out benchmark) and the limits of the official lists
        let (v, names) = plan_scenes(20, Some(20)).unwrap();
        assert_eq!(v, Version::Trainval);
        assert!(names.iter().all(|n| nuscenes::split_of(v, n) == Split::Val));
        let (v, names) = plan_scenes(2, Some(2)).unwrap();
        assert_eq!(v, Version::Mini);
        assert!(names.iter().all(|n| nuscenes::split_of(v, n) == Split::Val));
        assert!(plan_scenes(4, Some(5)).is_err());
        assert!(plan_scenes(200, Some(151)).is_err());
        assert!(plan_scenes(850, Some(0)).is_err());
    }

    #[test]
    fn log_names_follow_the_real_pattern() {
        // 2018-08-01 08:00:00 UTC = 16:00 in Singapore, 04:00 in Boston.
        assert_eq!(
            log_file_name("n015", FIRST_TIMESTAMP_US, true),
            "n015-2018-08-01-16-00-00+0800"
        );
        assert_eq!(
            log_file_name("n008", FIRST_TIMESTAMP_US, false),
            "n008-2018-08-01-04-00-00-0400"
        );
        assert_eq!(civil_from_days(0), (1970, 1, 1));
    }
}
