//! The host geometry of a window, bit for bit against the official `prepare_inputs` on a rig
//! with pitch and roll (official-spec.md §1.5; fixture `prepare_inputs`,
//! `tools/parity/export_fixtures.py prepare_inputs`: 4 frames x 6 cameras, each camera with its
//! own ego pose, pitch and roll up to 1.5°, mountings up to 1° off).
//!
//! On a level ego with yaw-only cameras a transpose inverts the rotations exactly, so only such
//! a rig can tell `torch.inverse` from a rigid inverse; the fixture records how many float32
//! entries the rigid inverse gets wrong, and the test checks that it is many.

use occ_core::Pose;
use occ_data::camera_input::{ImageAug, WindowInputs};
use occ_train::data::window_geometry;

use crate::common::{fixture_arrays, floats};

/// `n` row-major float32 4x4 matrices from a fixture array.
fn mat4s(values: &[f64]) -> Vec<[[f32; 4]; 4]> {
    values
        .chunks_exact(16)
        .map(|m| std::array::from_fn(|r| std::array::from_fn(|c| m[4 * r + c] as f32)))
        .collect()
}

/// The fixture's camera inputs: only the poses matter to the geometry.
fn inputs(sensor2egos: Vec<[[f32; 4]; 4]>, ego2globals: Vec<[[f32; 4]; 4]>) -> WindowInputs {
    let eye3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let n = sensor2egos.len();
    WindowInputs {
        num_frames: n / 6,
        height: 0,
        width: 0,
        imgs: Vec::new(),
        sensor2egos,
        ego2globals,
        intrins: vec![eye3; n],
        post_rots: vec![eye3; n],
        post_trans: vec![[0.0; 3]; n],
        augs: [ImageAug {
            resize: 1.0,
            resize_dims: (1, 1),
            crop: (0, 0, 1, 1),
            flip: false,
            rotate_deg: 0.0,
        }; 6],
    }
}

/// Entries whose float32 bits differ.
fn differing(got: &[[[f64; 4]; 4]], want: &[[[f32; 4]; 4]]) -> usize {
    assert_eq!(got.len(), want.len());
    got.iter()
        .zip(want)
        .flat_map(|(g, w)| g.iter().flatten().zip(w.iter().flatten()))
        .filter(|(g, w)| (**g as f32).to_bits() != w.to_bits())
        .count()
}

#[test]
fn sensor2keyego_and_curr2adj_match_torch_inverse_bit_for_bit() {
    let io = fixture_arrays("prepare_inputs");
    let s2e = mat4s(&floats(&io["sensor2egos"]));
    let e2g = mat4s(&floats(&io["ego2globals"]));
    let want_s2k = mat4s(&floats(&io["sensor2keyego"]));
    let want_c2a = mat4s(&floats(&io["curr2adj"]));
    let (frames, cams) = (4, 6);
    assert_eq!(
        (s2e.len(), want_c2a.len()),
        (frames * cams, (frames - 1) * cams)
    );

    let geometry = window_geometry(&inputs(s2e, e2g), &[0, 1, 2, 3, 4, 5], frames);
    let s2k: Vec<[[f64; 4]; 4]> = geometry
        .cams
        .iter()
        .flatten()
        .map(|c| c.sensor2keyego)
        .collect();
    let c2a: Vec<[[f64; 4]; 4]> = geometry.curr2adj[..frames - 1]
        .iter()
        .flatten()
        .copied()
        .collect();
    assert_eq!(differing(&s2k, &want_s2k), 0, "sensor2keyego");
    assert_eq!(differing(&c2a, &want_c2a), 0, "curr2adj");
    // the last frame has no older neighbour
    let eye = occ_core::geometry::mat4_rows(&glam::DMat4::IDENTITY);
    assert!(geometry.curr2adj[frames - 1].iter().all(|m| *m == eye));

    // the rig is one that separates the two inverses
    let rigid = io["rigid_differs"].to_i64_vec().expect("int64")[0];
    assert!(
        rigid > 100,
        "a rigid inverse differs in only {rigid} entries"
    );
}

#[test]
fn the_loaders_pose_matrices_are_pyquaternions_in_float32() {
    // get_sensor_transforms: torch.Tensor(Quaternion(w, x, y, z).rotation_matrix)
    let io = fixture_arrays("prepare_inputs");
    let quats = |k: &str| -> Vec<[f64; 4]> {
        floats(&io[k])
            .chunks_exact(4)
            .map(|q| [q[0], q[1], q[2], q[3]])
            .collect()
    };
    let trans = |k: &str| -> Vec<[f64; 3]> {
        floats(&io[k])
            .chunks_exact(3)
            .map(|t| [t[0], t[1], t[2]])
            .collect()
    };
    let rows = |q: &[[f64; 4]], t: &[[f64; 3]]| -> Vec<[[f64; 4]; 4]> {
        q.iter()
            .zip(t)
            .map(|(q, t)| Pose::from_nuscenes(*q, *t).matrix_rows())
            .collect()
    };
    let (cq, ct) = (quats("cam_rotation"), trans("cam_translation"));
    let (eq, et) = (quats("ego_rotation"), trans("ego_translation"));
    let s2e = mat4s(&floats(&io["sensor2egos"]));
    let e2g = mat4s(&floats(&io["ego2globals"]));
    assert_eq!(differing(&rows(&cq, &ct), &s2e[..6]), 0, "sensor2ego");
    assert_eq!(differing(&rows(&eq, &et), &e2g), 0, "ego2global");
}
