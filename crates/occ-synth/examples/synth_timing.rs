//! Times the synthetic pipeline the dataset writers need, per call and for a whole set, and
//! optionally writes preview images.
//!
//! `cargo run -p occ-synth --release --example synth_timing -- [num_scenes] [num_keyframes] [preview_dir]`
//!
//! Per keyframe: 6 cameras at 400x225, one LIDAR_TOP scan, Occ3D labels, LiDAR and camera
//! masks (pixel stride 4). Also one full-resolution 1600x900 CAM_FRONT render.

use std::time::Instant;

use occ_core::VoxelGridSpec;
use occ_core::classes::OCC3D_PALETTE;
use occ_synth::lidar::LidarSpec;
use occ_synth::rig::{KittiRig, NuScenesRig};
use occ_synth::voxelize::{LidarScan, occ3d_mask_camera, occ3d_semantics};
use occ_synth::{World, WorldConfig, camera_observed_mask, lidar_observed_mask};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let num_scenes: u64 = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(10);
    let num_keyframes: usize = args.get(2).and_then(|a| a.parse().ok()).unwrap_or(20);
    let preview = args.get(3).cloned();
    println!("rayon threads: {}", rayon::current_num_threads());
    let rig = NuScenesRig::nuscenes().with_image_size(400, 225);
    let full_rig = NuScenesRig::nuscenes();
    let grid = VoxelGridSpec::OCC3D;
    let spec = LidarSpec::nuscenes_lidar_top();
    let mut t_gen = 0.0;
    let mut t_snap = 0.0;
    let mut t_cam = 0.0;
    let mut t_lidar = 0.0;
    let mut t_vox = 0.0;
    let mut t_lmask = 0.0;
    let mut t_cmask = 0.0;
    let mut n_points = 0usize;
    let mut n_obs = [0usize; 2];
    let total = Instant::now();
    for seed in 0..num_scenes {
        let t0 = Instant::now();
        let world = World::generate(&WorldConfig {
            seed,
            ..WorldConfig::default()
        });
        t_gen += t0.elapsed().as_secs_f64();
        for k in 0..num_keyframes {
            let t = k as f64 * 0.5;
            let ego = world.global_from_ego(t);
            let t0 = Instant::now();
            let snap = world.snapshot(t);
            t_snap += t0.elapsed().as_secs_f64();
            let t0 = Instant::now();
            let cams = rig.global_from_cameras(&ego);
            let images: Vec<_> = cams.iter().map(|(p, c)| snap.render_camera(p, c)).collect();
            t_cam += t0.elapsed().as_secs_f64();
            let t0 = Instant::now();
            let global_from_lidar = ego * rig.lidar.ego_from_lidar;
            let points = snap.cast_lidar(&global_from_lidar, &spec);
            t_lidar += t0.elapsed().as_secs_f64();
            n_points += points.len();
            let t0 = Instant::now();
            let labels = snap.voxelize(&ego, &grid);
            t_vox += t0.elapsed().as_secs_f64();
            let t0 = Instant::now();
            let lidar = lidar_observed_mask(
                &grid,
                &ego,
                &[LidarScan {
                    global_from_lidar,
                    points: &points,
                }],
            );
            t_lmask += t0.elapsed().as_secs_f64();
            let t0 = Instant::now();
            let camera = camera_observed_mask(&labels, &grid, &ego, &cams, 4);
            t_cmask += t0.elapsed().as_secs_f64();
            let mc = occ3d_mask_camera(&camera, &lidar);
            n_obs[0] += lidar.iter().filter(|&&v| v != 0).count();
            n_obs[1] += mc.iter().filter(|&&v| v != 0).count();
            if let Some(dir) = &preview
                && k % 6 == 0
            {
                let sem = occ3d_semantics(&labels);
                write_preview(dir, seed, k, &images, &sem, &mc, &grid, &points);
            }
        }
        if let Some(dir) = &preview {
            let t = 4.0;
            let ego = world.global_from_ego(t);
            let (p, c) = full_rig.global_from_cameras(&ego)[0];
            let img = world.snapshot(t).render_camera(&p, &c);
            let _ = img.save(format!("{dir}/scene{seed:02}_full_front.png"));
        }
    }
    let wall = total.elapsed().as_secs_f64();
    let n = (num_scenes as usize * num_keyframes) as f64;
    println!("scenes {num_scenes} x keyframes {num_keyframes}: total {wall:.2} s");
    println!(
        "  generate world  {:8.2} ms / scene",
        1e3 * t_gen / num_scenes as f64
    );
    println!("  snapshot        {:8.2} ms / keyframe", 1e3 * t_snap / n);
    println!("  6 cams 400x225  {:8.2} ms / keyframe", 1e3 * t_cam / n);
    println!(
        "  lidar scan      {:8.2} ms / keyframe ({:.0} points)",
        1e3 * t_lidar / n,
        n_points as f64 / n
    );
    println!("  voxelize occ3d  {:8.2} ms / keyframe", 1e3 * t_vox / n);
    println!("  lidar mask      {:8.2} ms / keyframe", 1e3 * t_lmask / n);
    println!("  camera mask s4  {:8.2} ms / keyframe", 1e3 * t_cmask / n);
    println!(
        "  observed: mask_lidar {:.1}%, mask_camera {:.1}%",
        100.0 * n_obs[0] as f64 / n / grid.num_voxels() as f64,
        100.0 * n_obs[1] as f64 / n / grid.num_voxels() as f64
    );
    // KITTI: image_2, HDL-64 scan and the SSC grid in the velodyne frame.
    let world = World::generate(&WorldConfig {
        seed: 3,
        ..WorldConfig::default()
    });
    let kitti = KittiRig::sequence_00();
    let ego = world.global_from_ego(2.0);
    let snap = world.snapshot(2.0);
    let t0 = Instant::now();
    let img = snap.render_camera(&(ego * kitti.ego_from_cam2()), &kitti.image_2);
    println!(
        "  kitti image_2   {:8.2} ms (1241x376)",
        1e3 * t0.elapsed().as_secs_f64()
    );
    let global_from_velo = ego * kitti.ego_from_velo();
    let t0 = Instant::now();
    let scan = snap.cast_lidar(&global_from_velo, &LidarSpec::kitti_hdl64());
    println!(
        "  kitti hdl64     {:8.2} ms ({} points)",
        1e3 * t0.elapsed().as_secs_f64(),
        scan.len()
    );
    let t0 = Instant::now();
    let labels = snap.voxelize(&global_from_velo, &VoxelGridSpec::KITTI);
    println!(
        "  kitti voxelize  {:8.2} ms (256x256x32)",
        1e3 * t0.elapsed().as_secs_f64()
    );
    let t0 = Instant::now();
    let scans = [LidarScan {
        global_from_lidar: global_from_velo,
        points: &scan,
    }];
    let observed = lidar_observed_mask(&VoxelGridSpec::KITTI, &global_from_velo, &scans);
    println!(
        "  kitti lidar mask{:8.2} ms",
        1e3 * t0.elapsed().as_secs_f64()
    );
    let occupied = labels.iter().filter(|l| l.is_some()).count();
    let seen = observed.iter().filter(|&&v| v != 0).count();
    println!("  kitti occupied {occupied} voxels, observed {seen}");
    if let Some(dir) = &preview {
        let _ = img.save(format!("{dir}/kitti_image_2.png"));
    }
    drop(snap);
    // Full resolution.
    let world = World::generate(&WorldConfig {
        seed: 1,
        ..WorldConfig::default()
    });
    let ego = world.global_from_ego(3.0);
    let snap = world.snapshot(3.0);
    for (p, c) in full_rig.global_from_cameras(&ego).iter().take(2) {
        let t0 = Instant::now();
        let img = snap.render_camera(p, c);
        println!(
            "  1600x900 render {:8.2} ms ({}x{})",
            1e3 * t0.elapsed().as_secs_f64(),
            img.width(),
            img.height()
        );
    }
}

#[allow(clippy::too_many_arguments)]
fn write_preview(
    dir: &str,
    seed: u64,
    k: usize,
    images: &[image::RgbImage],
    sem: &[u8],
    mask_camera: &[u8],
    grid: &VoxelGridSpec,
    points: &[[f32; 5]],
) {
    let _ = std::fs::create_dir_all(dir);
    // Cameras as a 3 x 2 mosaic in ForecastOcc order.
    let order = [2usize, 0, 1, 4, 3, 5];
    let (w, h) = (images[0].width(), images[0].height());
    let mut mosaic = image::RgbImage::new(3 * w, 2 * h);
    for (slot, &ci) in order.iter().enumerate() {
        let (ox, oy) = ((slot as u32 % 3) * w, (slot as u32 / 3) * h);
        for (x, y, p) in images[ci].enumerate_pixels() {
            mosaic.put_pixel(ox + x, oy + y, *p);
        }
    }
    let _ = mosaic.save(format!("{dir}/scene{seed:02}_k{k:02}_cams.png"));
    // BEV: top-most occupied voxel per column (x up, y left), dimmed where not in mask_camera.
    let [nx, ny, nz] = grid.dims;
    let mut bev = image::RgbImage::new(2 * ny as u32, nx as u32);
    for i in 0..nx {
        for j in 0..ny {
            let mut c = [0u8; 3];
            let mut seen = false;
            for kk in (0..nz).rev() {
                let n = grid.linear_index([i, j, kk]);
                if sem[n] != 17 {
                    c = OCC3D_PALETTE[usize::from(sem[n])];
                    seen = (0..nz).any(|z| mask_camera[grid.linear_index([i, j, z])] != 0);
                    break;
                }
            }
            let (px, py) = ((ny - 1 - j) as u32, (nx - 1 - i) as u32);
            bev.put_pixel(px, py, image::Rgb(c));
            let d = if seen { c } else { c.map(|v| v / 3) };
            bev.put_pixel(px + ny as u32, py, image::Rgb(d));
        }
    }
    // LiDAR points (sensor frame x right, y forward) on a separate BEV.
    let mut lid = image::RgbImage::new(400, 400);
    for p in points {
        let (u, v) = (200.0 + p[0] * 5.0, 200.0 - p[1] * 5.0);
        if (0.0..400.0).contains(&u) && (0.0..400.0).contains(&v) {
            let z = ((p[2] + 2.0) * 60.0).clamp(0.0, 255.0) as u8;
            lid.put_pixel(u as u32, v as u32, image::Rgb([z, 255 - z, 128]));
        }
    }
    let _ = bev.save(format!("{dir}/scene{seed:02}_k{k:02}_bev.png"));
    let _ = lid.save(format!("{dir}/scene{seed:02}_k{k:02}_lidar.png"));
}
