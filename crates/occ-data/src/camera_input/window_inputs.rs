//! The official `img_inputs` of a window (official-spec.md §8.3, §1.3): frame selection,
//! augmentation mode, and [`load_window_inputs`], which decodes, augments and normalises every
//! camera image and gathers the frame-major geometry.

use occ_core::Pose;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::NUM_CAMS;
use super::augmentation::{ImageAug, ImageAugConfig};
use super::decode::{check_size, decode_image_sized, image_dimensions};
use super::normalization::Normalization;
use crate::nuscenes::{CAMS_FORECASTOCC, NuScenes, SampleData};
use crate::window::Window;
use crate::{OccDataError, Result};

/// Which frames of a [`Window`] to load.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameSelection {
    /// `[t, t−1, t−2, t−3]` (inference, 4 frames).
    Test,
    /// `[t, t−1, t−2, t−3, +1 s, +2 s, +3 s]` (training, 7 frames).
    Train,
}

/// How augmentations are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AugMode {
    /// [`ImageAugConfig::test_aug`] for every camera.
    Test,
    /// [`ImageAugConfig::train_aug`] per camera (in model camera order) from
    /// `ChaCha8Rng::seed_from_u64(seed)`.
    Train {
        /// RNG seed for this window.
        seed: u64,
    },
}

impl AugMode {
    /// The augmentation of one image `width x height`: [`ImageAugConfig::test_aug`], or the
    /// first draw of [`ImageAugConfig::train_aug`] from `ChaCha8Rng::seed_from_u64(seed)` (the
    /// draw the first camera of a nuScenes window gets). For one-camera datasets (KITTI).
    pub fn choose(self, config: &ImageAugConfig, width: u32, height: u32) -> ImageAug {
        match self {
            AugMode::Test => config.test_aug(width, height),
            AugMode::Train { seed } => {
                config.train_aug(width, height, &mut ChaCha8Rng::seed_from_u64(seed))
            }
        }
    }
}

/// Camera-input settings.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CameraInputConfig {
    /// Augmentation hyper-parameters.
    pub aug: ImageAugConfig,
    /// Normalisation.
    pub norm: Normalization,
}

/// The official `img_inputs` of one window (without `bda`, which is the identity).
///
/// Layouts (official-spec.md §1.3), `N` = 6 cameras in [`CAMS_FORECASTOCC`] order, `F` frames
/// in window order ([`Window::frames`]):
/// - `imgs`: **camera-major** `[N·F, 3, h, w]`, image `cam·F + frame`;
/// - `sensor2egos`, `ego2globals`, `intrins`, `post_rots`, `post_trans`: **frame-major**,
///   entry `frame·N + cam`. Matrices are row-major f32.
#[derive(Debug, Clone, PartialEq)]
pub struct WindowInputs {
    /// Number of frames `F` (4 test, 7 train).
    pub num_frames: usize,
    /// Network input height `h`.
    pub height: usize,
    /// Network input width `w`.
    pub width: usize,
    /// Normalised images, camera-major `[N·F, 3, h, w]`.
    pub imgs: Vec<f32>,
    /// `ego_from_camera` of each camera at each frame (its own calibration), frame-major.
    pub sensor2egos: Vec<[[f32; 4]; 4]>,
    /// `global_from_ego` at each camera file's timestamp, frame-major.
    pub ego2globals: Vec<[[f32; 4]; 4]>,
    /// Raw intrinsics of the current frame, copied to every frame, frame-major.
    pub intrins: Vec<[[f32; 3]; 3]>,
    /// Augmentation `post_rot` per camera, copied to every frame, frame-major.
    pub post_rots: Vec<[[f32; 3]; 3]>,
    /// Augmentation `post_tran` per camera, copied to every frame, frame-major.
    pub post_trans: Vec<[f32; 3]>,
    /// The augmentation of each camera (model order).
    pub augs: [ImageAug; NUM_CAMS],
}

impl WindowInputs {
    /// Index of `(frame, cam)` in the frame-major geometry vectors.
    pub fn geometry_index(&self, frame: usize, cam: usize) -> usize {
        frame * NUM_CAMS + cam
    }

    /// The normalised image of `(cam, frame)`, `[3, h, w]`.
    ///
    /// # Panics
    /// If `cam >= 6` or `frame >= num_frames` (programmer error).
    pub fn image(&self, cam: usize, frame: usize) -> &[f32] {
        let size = 3 * self.height * self.width;
        let start = (cam * self.num_frames + frame) * size;
        &self.imgs[start..start + size]
    }
}

fn pose_rows_f32(pose: &Pose) -> [[f32; 4]; 4] {
    pose.matrix_rows().map(|row| row.map(|v| v as f32))
}

/// Loads the camera inputs of a window (official-spec.md §8.3): per camera the augmentation
/// is chosen from the current frame's image size and applied to all of that camera's frames.
///
/// # Errors
/// [`OccDataError::Io`]/[`OccDataError::Image`] naming an unreadable or truncated image,
/// [`OccDataError::Invalid`] for an image whose extension and content disagree, an image whose
/// size is not its `sample_data` record's (or not the current frame's), a missing camera
/// keyframe or a crop of zero size.
pub fn load_window_inputs(
    nusc: &NuScenes,
    window: &Window,
    frames: FrameSelection,
    mode: AugMode,
    config: &CameraInputConfig,
) -> Result<WindowInputs> {
    let all = window.frames();
    let frame_tokens: &[&str] = match frames {
        FrameSelection::Test => &all[..4],
        FrameSelection::Train => &all,
    };
    let num_frames = frame_tokens.len();
    // sample_data record of every (frame, cam).
    let mut sds: Vec<&SampleData> = Vec::with_capacity(num_frames * NUM_CAMS);
    for token in frame_tokens {
        for cam in CAMS_FORECASTOCC {
            sds.push(nusc.keyframe(token, cam)?);
        }
    }
    let sd_tokens: Vec<&str> = sds.iter().map(|sd| sd.token.as_str()).collect();
    let record = |sd: &SampleData| format!("sample_data {:?}", sd.token);
    // Augmentations from the current images' sizes, drawn camera by camera.
    let mut rng = match mode {
        AugMode::Test => None,
        AugMode::Train { seed } => Some(ChaCha8Rng::seed_from_u64(seed)),
    };
    let mut augs = Vec::with_capacity(NUM_CAMS);
    for sd in &sds[..NUM_CAMS] {
        let path = nusc.file_path(&sd.token)?;
        let (w, h) = image_dimensions(&path)?;
        // The intrinsics are for the record's size: another size is an error, not a resize.
        check_size(&path, (w, h), (sd.width, sd.height), &record(sd))?;
        let aug = match rng.as_mut() {
            None => config.aug.test_aug(w, h),
            Some(rng) => config.aug.train_aug(w, h, rng),
        };
        augs.push(aug);
    }
    let augs: [ImageAug; NUM_CAMS] = augs
        .try_into()
        .map_err(|_| OccDataError::invalid(nusc.dataroot(), "expected 6 camera augmentations"))?;
    let (out_w, out_h) = augs[0].output_dims();
    if out_w == 0 || out_h == 0 {
        return Err(OccDataError::invalid(
            nusc.dataroot(),
            "camera input crop has zero size",
        ));
    }
    // Images, camera-major.
    let jobs: Vec<(usize, usize)> = (0..NUM_CAMS)
        .flat_map(|cam| (0..num_frames).map(move |f| (cam, f)))
        .collect();
    let images = jobs
        .par_iter()
        .map(|&(cam, f)| {
            let (sd, current) = (sds[f * NUM_CAMS + cam], sds[cam]);
            let path = nusc.file_path(&sd.token)?;
            if (sd.width, sd.height) != (current.width, current.height) {
                // The augmentation (resize, crop, post_rot) was chosen for the current size.
                return Err(OccDataError::invalid(
                    &path,
                    format!(
                        "{} of {} is {}x{} but the current frame's {} is {}x{}",
                        record(sd),
                        CAMS_FORECASTOCC[cam],
                        sd.width,
                        sd.height,
                        record(current),
                        current.width,
                        current.height
                    ),
                ));
            }
            let img = decode_image_sized(&path, (sd.width, sd.height), &record(sd))?;
            Ok(config.norm.apply(&augs[cam].apply(&img)))
        })
        .collect::<Result<Vec<_>>>()?;
    let imgs = images.concat();
    // Geometry, frame-major.
    let mut sensor2egos = Vec::with_capacity(sd_tokens.len());
    let mut ego2globals = Vec::with_capacity(sd_tokens.len());
    for &sd in &sd_tokens {
        sensor2egos.push(pose_rows_f32(&nusc.ego_from_sensor(sd)?));
        ego2globals.push(pose_rows_f32(&nusc.global_from_ego(sd)?));
    }
    let mut intrins_cur = Vec::with_capacity(NUM_CAMS);
    for &sd in &sd_tokens[..NUM_CAMS] {
        intrins_cur.push(nusc.camera(sd)?.matrix().map(|row| row.map(|v| v as f32)));
    }
    let post: Vec<_> = augs.iter().map(ImageAug::post_rot_tran).collect();
    let intrins = intrins_cur.repeat(num_frames);
    let post_rots = post
        .iter()
        .map(|p| p.0)
        .collect::<Vec<_>>()
        .repeat(num_frames);
    let post_trans = post
        .iter()
        .map(|p| p.1)
        .collect::<Vec<_>>()
        .repeat(num_frames);
    Ok(WindowInputs {
        num_frames,
        height: out_h as usize,
        width: out_w as usize,
        imgs,
        sensor2egos,
        ego2globals,
        intrins,
        post_rots,
        post_trans,
        augs,
    })
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use image::{ImageFormat, RgbImage};

    use super::*;
    use crate::camera_input::ChannelOrder;
    use crate::nuscenes::testdata::{K_FRONT, SceneSpec, tiny_tables};
    use crate::window::build_windows;

    fn write_jpeg(path: &Path, w: u32, h: u32, rgb: [u8; 3]) {
        std::fs::create_dir_all(path.parent().expect("parent")).expect("mkdir");
        RgbImage::from_pixel(w, h, image::Rgb(rgb))
            .save(path)
            .expect("jpeg");
    }

    #[test]
    fn window_inputs_layout_is_camera_major_images_and_frame_major_geometry() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut tables = tiny_tables(&[SceneSpec {
            name: "scene-0061",
            num_samples: 8,
        }]);
        for sd in tables
            .sample_data
            .iter_mut()
            .filter(|s| s.fileformat == "jpg")
        {
            (sd.width, sd.height) = (160, 90);
        }
        // Camera c, sample i: solid grey level 20·c + 10·i (JPEG keeps flat colours exact
        // to within a level or two).
        for (c, cam) in CAMS_FORECASTOCC.iter().enumerate() {
            for i in 0..8 {
                let sd = tables
                    .sample_data
                    .iter()
                    .find(|s| s.token == format!("sd_{cam}_0_{i}"));
                let level = (20 * c + 10 * i) as u8;
                write_jpeg(
                    &dir.path().join(&sd.expect("sd").filename),
                    160,
                    90,
                    [level; 3],
                );
            }
        }
        let nusc = NuScenes::from_tables(dir.path(), "v1.0-mini", tables).expect("valid");
        let windows = build_windows(&nusc, crate::nuscenes::Split::Train).expect("windows");
        let window: &Window = &windows[1]; // current s0_1, past [s0_0, s0_0, s0_0]
        let config = CameraInputConfig {
            aug: ImageAugConfig {
                final_dim: (32, 64),
                ..ImageAugConfig::default()
            },
            norm: Normalization {
                channel_order: ChannelOrder::Rgb,
                mean: [0.0; 3],
                std: [1.0; 3],
            },
        };
        let inputs =
            load_window_inputs(&nusc, window, FrameSelection::Train, AugMode::Test, &config)
                .expect("inputs");
        assert_eq!(
            (inputs.num_frames, inputs.height, inputs.width),
            (7, 32, 64)
        );
        assert_eq!(inputs.imgs.len(), 6 * 7 * 3 * 32 * 64);
        let sample_of_frame = [1, 0, 0, 0, 3, 5, 7];
        for cam in 0..NUM_CAMS {
            for (f, &i) in sample_of_frame.iter().enumerate() {
                // Centre pixel of channel 0 (test aug keeps the image interior).
                let img = inputs.image(cam, f);
                let centre = img[16 * 64 + 32];
                let level = (20 * cam + 10 * i) as f32;
                assert!(
                    (centre - level).abs() <= 2.0,
                    "cam {cam} frame {f}: {centre} vs {level}"
                );
            }
        }
        for (f, &i) in sample_of_frame.iter().enumerate() {
            for cam in 0..NUM_CAMS {
                let g = inputs.geometry_index(f, cam);
                assert_eq!(g, f * 6 + cam);
                // Ego x = 100 + 2·i (testdata).
                assert!((inputs.ego2globals[g][0][3] - (100.0 + 2.0 * i as f32)).abs() < 1e-4);
                assert_eq!(inputs.intrins[g], K_FRONT.map(|r| r.map(|v| v as f32)));
                assert_eq!(inputs.post_rots[g], inputs.augs[cam].post_rot_tran().0);
            }
        }
        // sensor2ego of CAM_FRONT (camera 1): optical axis (third column) along ego +x.
        let s2e = inputs.sensor2egos[1];
        assert!((s2e[0][2] - 1.0).abs() < 1e-6 && (s2e[0][3] - 1.5).abs() < 1e-6);

        // Seeded train augmentation: reproducible per seed.
        let a = load_window_inputs(
            &nusc,
            window,
            FrameSelection::Test,
            AugMode::Train { seed: 9 },
            &config,
        )
        .expect("train");
        let b = load_window_inputs(
            &nusc,
            window,
            FrameSelection::Test,
            AugMode::Train { seed: 9 },
            &config,
        )
        .expect("train");
        assert_eq!(a.num_frames, 4);
        assert_eq!(a, b);

        // A corrupt image of the window is reported with its path.
        let sd = nusc.keyframe("s0_0", "CAM_BACK").expect("sd");
        let path = nusc.file_path(&sd.token).expect("path");
        std::fs::write(&path, b"\xFF\xD8garbage").expect("corrupt");
        let err = load_window_inputs(&nusc, window, FrameSelection::Test, AugMode::Test, &config)
            .expect_err("corrupt");
        assert!(err.to_string().ends_with(".jpg"), "{err}");
        assert!(
            matches!(&err, OccDataError::Image { path: p, .. } if *p == path),
            "{err}"
        );

        // See: an image of another size than its record was resized silently, with
        // intrinsics meant for the record's size. A past frame (decoded in full) ...
        write_jpeg(&path, 80, 45, [9; 3]);
        let err = load_window_inputs(&nusc, window, FrameSelection::Test, AugMode::Test, &config)
            .expect_err("past frame size");
        let msg = err.to_string();
        assert!(
            msg.contains(&format!(
                "image is 80x45 pixels but sample_data {:?} says 160x90",
                sd.token
            )),
            "{msg}"
        );
        assert!(msg.ends_with(&path.display().to_string()), "{msg}");
        // ... and a current frame (its header decides the augmentation).
        write_jpeg(&path, 160, 90, [9; 3]);
        let current = nusc.keyframe(&window.current, "CAM_FRONT").expect("sd");
        let current_path = nusc.file_path(&current.token).expect("path");
        write_jpeg(&current_path, 320, 180, [9; 3]);
        let err = load_window_inputs(&nusc, window, FrameSelection::Test, AugMode::Test, &config)
            .expect_err("current frame size");
        let msg = err.to_string();
        assert!(
            msg.contains("image is 320x180 pixels but sample_data"),
            "{msg}"
        );
        assert!(msg.ends_with(&current_path.display().to_string()), "{msg}");
        // A PNG saved under the .jpg name is named with both formats.
        RgbImage::new(160, 90)
            .save_with_format(&current_path, ImageFormat::Png)
            .expect("png");
        let err = load_window_inputs(&nusc, window, FrameSelection::Test, AugMode::Test, &config)
            .expect_err("png as jpg");
        assert!(
            err.to_string()
                .contains("extension .jpg says Jpeg but the content is Png"),
            "{err}"
        );
    }
}
