//! Mapping between voxel grids (data-formats.md §0 grids, §2.2 Occ3D, §3.3 SemanticKITTI):
//! one containment relation (a voxel belongs to the voxel holding its centre) used both ways:
//! pooling dataset labels onto a coarser model grid for training ([`resample_labels`] for
//! Occ3D, [`resample_kitti_labels`] for SemanticKITTI) and mapping a model-grid prediction back
//! onto the dataset's grid for `eval` ([`model_to_occ3d`], [`model_to_kitti`]).

use occ_core::VoxelGridSpec;
use occ_core::classes::{KITTI_IGNORE, OCC3D_FREE};

/// For each axis of `from`, the index of the `to` voxel that contains each `from` voxel's
/// **centre** (`None` outside `to`). Voxels are half-open `[lo, lo + size)`; 1e-9 voxel of
/// slack sends a centre exactly on a face to the upper voxel even when rounding lands just
/// below it. This one containment relation is used in both directions: pooling labels onto a
/// model grid ([`resample_labels`], [`resample_kitti_labels`]) and mapping
/// predictions back ([`upsample_by_containment`]).
pub fn grid_axes(from: &VoxelGridSpec, to: &VoxelGridSpec) -> [Vec<Option<usize>>; 3] {
    std::array::from_fn(|a| {
        (0..from.dims[a])
            .map(|i| {
                let centre = from.lower_m[a] + (i as f64 + 0.5) * from.voxel_size_m;
                let k = ((centre - to.lower_m[a]) / to.voxel_size_m + 1e-9).floor();
                (k >= 0.0 && (k as usize) < to.dims[a]).then_some(k as usize)
            })
            .collect()
    })
}

/// [`grid_axes`] from the Occ3D grid ([`VoxelGridSpec::OCC3D`]) to `grid`.
pub fn occ3d_to_grid_axes(grid: &VoxelGridSpec) -> [Vec<Option<usize>>; 3] {
    grid_axes(&VoxelGridSpec::OCC3D, grid)
}

/// Calls `f(from_index, to_index)` (C-order linear indices) for every `from` voxel whose centre
/// lies in a `to` voxel ([`grid_axes`]), `from` voxels in C order.
pub fn for_each_contained(
    from: &VoxelGridSpec,
    to: &VoxelGridSpec,
    mut f: impl FnMut(usize, usize),
) {
    let [_, sy, sz] = from.dims;
    let [_, gy, gz] = to.dims;
    let [mx, my, mz] = grid_axes(from, to);
    for (i, kx) in mx.iter().enumerate() {
        let Some(kx) = kx else { continue };
        for (j, ky) in my.iter().enumerate() {
            let Some(ky) = ky else { continue };
            for (k, kz) in mz.iter().enumerate() {
                let Some(kz) = kz else { continue };
                f((i * sy + j) * sz + k, (kx * gy + ky) * gz + kz);
            }
        }
    }
}

/// Maps classes on a coarse `grid` onto a `fine` grid: each `fine` voxel takes the class of the
/// `grid` voxel containing its centre ([`for_each_contained`]), `outside` where no `grid` voxel
/// does (nearest-neighbour upsampling; the identity when the grids are equal).
///
/// # Panics
/// If `coarse` does not hold `grid.num_voxels()` values.
pub fn upsample_by_containment(
    coarse: &[u8],
    grid: &VoxelGridSpec,
    fine: &VoxelGridSpec,
    outside: u8,
) -> Vec<u8> {
    assert_eq!(
        coarse.len(),
        grid.num_voxels(),
        "upsample_by_containment: {} values for a {:?} grid",
        coarse.len(),
        grid.dims
    );
    if grid == fine {
        return coarse.to_vec();
    }
    let mut out = vec![outside; fine.num_voxels()];
    for_each_contained(fine, grid, |f, c| out[f] = coarse[c]);
    out
}

/// Resamples Occ3D labels (`[200][200][16]`, [`VoxelGridSpec::OCC3D`]) onto `grid` by
/// **majority of the occupied**: each target voxel pools the Occ3D voxels whose centres it
/// contains ([`for_each_contained`]) and takes their most frequent non-free class (ties: the
/// lower class id), free (17) if all of them are free or it contains none. This is the
/// SemanticKITTI rule for its coarser label scales (majority vote ignoring empty) and keeps thin
/// layers such as the road surface, which sampling one point per coarse voxel would miss (the
/// tiny preset's 1 m voxels hold 2.5 x 2.5 x 2.5 Occ3D voxels). The identity when `grid` is the
/// Occ3D grid.
pub fn resample_labels(occ3d: &[u8], grid: &VoxelGridSpec) -> Vec<u8> {
    if *grid == VoxelGridSpec::OCC3D {
        return occ3d.to_vec();
    }
    const CLASSES: usize = occ_core::classes::OCC3D_NUM_CLASSES;
    let free = occ_core::classes::OCC3D_FREE;
    let mut counts = vec![[0u16; CLASSES]; grid.num_voxels()];
    for_each_contained(&VoxelGridSpec::OCC3D, grid, |src, dst| {
        let c = occ3d[src];
        if c != free && usize::from(c) < CLASSES {
            let n = &mut counts[dst][usize::from(c)];
            *n = n.saturating_add(1);
        }
    });
    counts
        .iter()
        .map(|n| {
            let (best, &count) = n
                .iter()
                .enumerate()
                .rev()
                .max_by_key(|&(_, c)| *c)
                .unwrap_or((usize::from(free), &0));
            if count == 0 { free } else { best as u8 }
        })
        .collect()
}

/// Resamples an SSC target on the SemanticKITTI grid ([`VoxelGridSpec::KITTI`], classes 0..19,
/// 255 ignore) onto `grid` by the rule MonoScene uses for its coarser label scales
/// (`_downsample_label`): each target voxel pools the KITTI voxels whose centres it contains;
/// if more than [`EMPTY_FRACTION`] of them are empty (0) or ignored (255) it is empty when
/// empty outnumbers ignore, else ignore; otherwise it takes the most frequent class among
/// 1..19 (ties: the lower id). A voxel that pools nothing is ignore. The identity on the KITTI
/// grid.
pub fn resample_kitti_labels(target: &[u8], grid: &VoxelGridSpec) -> Vec<u8> {
    let kitti = VoxelGridSpec::KITTI;
    if *grid == kitti {
        return target.to_vec();
    }
    const CLASSES: usize = occ_core::classes::KITTI_NUM_CLASSES;
    // per target voxel: counts of classes 0..19, then ignore (index 20)
    let mut counts = vec![[0u32; CLASSES + 1]; grid.num_voxels()];
    for_each_contained(&kitti, grid, |src, dst| {
        counts[dst][usize::from(target[src]).min(CLASSES)] += 1;
    });
    counts
        .iter()
        .map(|n| {
            let total: u32 = n.iter().sum();
            let (empty, ignore) = (n[0], n[CLASSES]);
            if total == 0 {
                return KITTI_IGNORE;
            }
            if f64::from(empty + ignore) > EMPTY_FRACTION * f64::from(total) {
                return if empty > ignore { 0 } else { KITTI_IGNORE };
            }
            let (best, _) = n[1..CLASSES]
                .iter()
                .enumerate()
                .rev()
                .max_by_key(|&(_, c)| *c)
                .unwrap_or((0, &0));
            best as u8 + 1
        })
        .collect()
}

/// Share of empty + ignored voxels above which a pooled voxel is not occupied
/// ([`resample_kitti_labels`]; MonoScene's 0.95).
pub const EMPTY_FRACTION: f64 = 0.95;

/// Maps one horizon of model-grid classes onto the SemanticKITTI grid: each KITTI voxel takes
/// the class of the model voxel containing its centre, empty (0) outside the model grid
/// (nearest-neighbour upsampling; the identity on the KITTI grid).
///
/// # Panics
/// If `model` does not hold `grid.num_voxels()` values.
pub fn model_to_kitti(model: &[u8], grid: &VoxelGridSpec) -> Vec<u8> {
    upsample_by_containment(model, grid, &VoxelGridSpec::KITTI, 0)
}

/// Maps one horizon of model-grid classes (`grid.dims`, `[x][y][z]` C order) onto the Occ3D
/// grid ([`VoxelGridSpec::OCC3D`], 200x200x16): each Occ3D voxel takes the class of the model
/// voxel that contains its **centre** ([`upsample_by_containment`]: voxels are
/// half-open `[lo, lo + size)` per axis, so a centre exactly on a model voxel face goes to the
/// upper voxel); Occ3D voxels whose centre lies outside the model grid are free (17). For a
/// coarser model grid every model voxel thus fills the block of Occ3D voxels whose centres it
/// contains (nearest-neighbour upsampling); the identity when `grid` is the Occ3D grid. The
/// training labels use the same containment the other way ([`resample_labels`]).
///
/// # Panics
/// If `model.len()` is not `grid.num_voxels()` (programmer error).
pub fn model_to_occ3d(model: &[u8], grid: &VoxelGridSpec) -> Vec<u8> {
    upsample_by_containment(model, grid, &VoxelGridSpec::OCC3D, OCC3D_FREE)
}

#[cfg(test)]
mod tests {
    use super::*;
    use occ_data::occ3d::OCC3D_SHAPE;
    use occ_model::ForecastOccConfig;

    #[test]
    fn kitti_labels_pool_by_occupied_majority_with_ignore() {
        // a 2x2x2 grid of 0.4 m voxels from the KITTI origin: each pools 2x2x2 KITTI voxels
        let grid = VoxelGridSpec {
            lower_m: [0.0, -25.6, -2.0],
            voxel_size_m: 0.4,
            dims: [2, 2, 2],
        };
        let kitti = VoxelGridSpec::KITTI;
        let [_, sy, sz] = kitti.dims;
        let mut target = vec![KITTI_IGNORE; kitti.num_voxels()];
        let at = |x: usize, y: usize, z: usize| (x * sy + y) * sz + z;
        // model voxel (0,0,0): two cars (1), one road (9), five empty -> car
        target[at(0, 0, 0)] = 1;
        target[at(1, 0, 0)] = 1;
        target[at(0, 1, 0)] = 9;
        for (x, y, z) in [(1, 1, 0), (0, 0, 1), (1, 0, 1), (0, 1, 1), (1, 1, 1)] {
            target[at(x, y, z)] = 0;
        }
        // model voxel (1,0,0): five empty, three ignore -> empty
        for (x, y, z) in [(2, 0, 0), (3, 0, 0), (2, 1, 0), (3, 1, 0), (2, 0, 1)] {
            target[at(x, y, z)] = 0;
        }
        // model voxel (1,1,0): one empty, seven ignore -> ignore
        target[at(2, 2, 0)] = 0;
        // model voxel (0,1,0): a tie road/sidewalk (9, 11), six ignore (75 %) -> the lower id
        target[at(0, 2, 0)] = 11;
        target[at(0, 3, 0)] = 9;
        let pooled = resample_kitti_labels(&target, &grid);
        assert_eq!(pooled.len(), 8);
        let idx = |x: usize, y: usize, z: usize| (x * 2 + y) * 2 + z;
        assert_eq!(pooled[idx(0, 0, 0)], 1);
        assert_eq!(pooled[idx(1, 0, 0)], 0);
        assert_eq!(pooled[idx(1, 1, 0)], KITTI_IGNORE);
        assert_eq!(pooled[idx(0, 1, 0)], 9);
        // only ignore pooled -> ignore
        assert_eq!(pooled[idx(0, 0, 1)], KITTI_IGNORE);
        assert_eq!(pooled[idx(1, 1, 1)], KITTI_IGNORE);
        // identity on the KITTI grid
        assert_eq!(resample_kitti_labels(&target, &kitti), target);
    }

    #[test]
    fn model_predictions_map_back_by_containment() {
        let grid = VoxelGridSpec {
            lower_m: [0.0, -25.6, -2.0],
            voxel_size_m: 25.6,
            dims: [2, 2, 1],
        };
        let model = [1u8, 2, 3, 4];
        let out = model_to_kitti(&model, &grid);
        let [_, sy, sz] = VoxelGridSpec::KITTI.dims;
        let at = |x: usize, y: usize, z: usize| (x * sy + y) * sz + z;
        assert_eq!(out[at(0, 0, 0)], 1);
        assert_eq!(out[at(0, 255, 0)], 2);
        assert_eq!(out[at(255, 0, 0)], 3);
        assert_eq!(out[at(255, 255, 0)], 4);
        // the grid's one z layer (-2 m to 23.6 m) holds every KITTI layer
        assert_eq!(out[at(128, 128, 31)], 4);
        let above = VoxelGridSpec {
            dims: [2, 2, 1],
            voxel_size_m: 25.6,
            lower_m: [0.0, -25.6, 3.0],
        };
        assert_eq!(
            model_to_kitti(&model, &above)[at(0, 0, 0)],
            0,
            "outside = empty"
        );
    }

    #[test]
    fn labels_pool_the_majority_of_the_occupied() {
        let grid = VoxelGridSpec {
            lower_m: [-8.0, -8.0, -1.0],
            voxel_size_m: 1.0,
            dims: [16, 16, 4],
        };
        let mut occ = vec![17u8; OCC3D_SHAPE.iter().product()];
        // model voxel (8, 8, 0) = x, y in [0, 1), z in [-1, 0): Occ3D centres i, j = 100, 101
        // (0.2, 0.6; 102's centre 1.0 is on the face and goes up), k = 0, 1 (-0.8, -0.4)
        let at = |i: usize, j: usize, k: usize| (i * 200 + j) * 16 + k;
        occ[at(100, 100, 0)] = 11;
        occ[at(101, 100, 0)] = 11;
        occ[at(100, 101, 1)] = 4;
        // a thin ground layer (k = 0 only) fills the whole bottom level of its model voxel
        let out = resample_labels(&occ, &grid);
        let m = |x: usize, y: usize, z: usize| (x * 16 + y) * 4 + z;
        assert_eq!(out[m(8, 8, 0)], 11);
        // ties go to the lower class id
        occ[at(101, 101, 1)] = 4;
        assert_eq!(resample_labels(&occ, &grid)[m(8, 8, 0)], 4);
        // (102, *, *) has centre x = 1.0 -> model x = 9
        let mut one = vec![17u8; OCC3D_SHAPE.iter().product()];
        one[at(102, 100, 0)] = 13;
        let out = resample_labels(&one, &grid);
        assert_eq!(out[m(9, 8, 0)], 13);
        assert_eq!(out.iter().filter(|&&c| c != 17).count(), 1);
    }

    #[test]
    fn labels_resample_by_voxel_centre() {
        let mut occ = vec![17u8; OCC3D_SHAPE.iter().product()];
        // Occ3D voxel containing (0.5, 0.5, 0.5): ((0.5 + 40) / 0.4, ..., (0.5 + 1) / 0.4)
        let (ix, iy, iz) = (101, 101, 3);
        occ[(ix * 200 + iy) * 16 + iz] = 4;
        let grid = VoxelGridSpec {
            lower_m: [-8.0, -8.0, -1.0],
            voxel_size_m: 1.0,
            dims: [16, 16, 4],
        };
        let out = resample_labels(&occ, &grid);
        assert_eq!(out.len(), 16 * 16 * 4);
        assert_eq!(out[(8 * 16 + 8) * 4 + 1], 4);
        assert_eq!(out.iter().filter(|&&c| c != 17).count(), 1);
        assert_eq!(resample_labels(&occ, &VoxelGridSpec::OCC3D), occ);
    }

    #[test]
    fn demo_grid_pools_every_occ3d_voxel_once() {
        // the demo preset's 2 m voxels from (-40, -40, -1): 5 Occ3D voxels per model voxel along
        // x and y, and along z 5, 5, 5 and the top Occ3D layer (z centre 5.2 m) in [5, 7)
        let grid = occ_model::ForecastOccConfig::demo()
            .img_view_transformer
            .grid();
        let axes = occ3d_to_grid_axes(&grid);
        for (a, axis) in axes.iter().enumerate() {
            assert!(
                axis.iter().all(Option::is_some),
                "axis {a}: an Occ3D voxel is outside"
            );
            let mut per = vec![0usize; grid.dims[a]];
            for k in axis.iter().flatten() {
                per[*k] += 1;
            }
            let expected: Vec<usize> = if a < 2 { vec![5; 40] } else { vec![5, 5, 5, 1] };
            assert_eq!(per, expected, "axis {a}");
            // monotone: neighbouring Occ3D voxels go to the same or the next model voxel
            assert!(axis.windows(2).all(|w| w[1].unwrap() - w[0].unwrap() <= 1));
        }
        // a one-layer road at the bottom (k = 0) labels the bottom model layer everywhere, and a
        // car standing on it (k = 1..=3, majority of its model voxel's occupied) wins there
        let at = |i: usize, j: usize, k: usize| (i * 200 + j) * 16 + k;
        let mut occ = vec![17u8; OCC3D_SHAPE.iter().product()];
        for i in 0..200 {
            for j in 0..200 {
                occ[at(i, j, 0)] = 11;
            }
        }
        for k in 1..=3 {
            occ[at(0, 199, k)] = 4;
            occ[at(1, 199, k)] = 4;
        }
        let out = resample_labels(&occ, &grid);
        let m = |x: usize, y: usize, z: usize| (x * 40 + y) * 4 + z;
        assert_eq!(out[m(0, 39, 0)], 11, "25 road voxels beat 6 car voxels");
        for k in 1..=4 {
            occ[at(2, 199, k)] = 4;
            occ[at(3, 199, k)] = 4;
            occ[at(4, 199, k)] = 4;
            occ[at(0, 198, k)] = 4;
            occ[at(1, 198, k)] = 4;
        }
        // 6 + 3 x 4 + 2 x 4 = 26 car voxels beat the 25 road voxels
        assert_eq!(resample_labels(&occ, &grid)[m(0, 39, 0)], 4);
        let road = out.iter().enumerate().filter(|&(_, &c)| c == 11).count();
        assert_eq!(road, 40 * 40);
        assert!(
            out.iter()
                .enumerate()
                .all(|(v, &c)| (v % 4 == 0) == (c == 11) && (v % 4 == 0 || c == 17))
        );
    }

    #[test]
    fn each_occ3d_voxel_takes_the_model_voxel_holding_its_centre() {
        // a 4x4x2 model grid of 2 m voxels from (-4, -4, -1): x, y in [-4, 4), z in [-1, 3)
        let grid = VoxelGridSpec {
            lower_m: [-4.0, -4.0, -1.0],
            voxel_size_m: 2.0,
            dims: [4, 4, 2],
        };
        let mut model = vec![OCC3D_FREE; 4 * 4 * 2];
        // model voxel (2, 1, 0): x in [0, 2), y in [-2, 0), z in [-1, 1)
        model[(2 * 4 + 1) * 2] = 4;
        let out = model_to_occ3d(&model, &grid);
        assert_eq!(out.len(), 200 * 200 * 16);
        // Occ3D centres -40 + 0.4 i + 0.2: x in [0, 2) -> i = 100..=104; y in [-2, 0) ->
        // j = 95..=99; z centres -1 + 0.4 k + 0.2 in [-1, 1) -> k = 0..=4
        let expected: Vec<usize> = (100..105)
            .flat_map(|i| (95..100).flat_map(move |j| (0..5).map(move |k| (i * 200 + j) * 16 + k)))
            .collect();
        let got: Vec<usize> = (0..out.len()).filter(|&v| out[v] == 4).collect();
        assert_eq!(got, expected);
        // everything else is free, also outside the model grid
        assert!(out.iter().all(|&c| c == 4 || c == OCC3D_FREE));
        // the grid's extent: model x in [-4, 4) covers the Occ3D centres i = 90..=109 only
        let full = vec![7u8; 4 * 4 * 2];
        let out = model_to_occ3d(&full, &grid);
        let covered: Vec<usize> = (0..200)
            .filter(|&i| out[(i * 200 + 100) * 16] == 7)
            .collect();
        assert_eq!(covered, (90..110).collect::<Vec<_>>());
        // z: [-1, 3) covers k = 0..=9
        let zs: Vec<usize> = (0..16)
            .filter(|&k| out[(100 * 200 + 100) * 16 + k] == 7)
            .collect();
        assert_eq!(zs, (0..10).collect::<Vec<_>>());
        // identity on the Occ3D grid
        let ident: Vec<u8> = (0..200 * 200 * 16).map(|v| (v % 18) as u8).collect();
        assert_eq!(model_to_occ3d(&ident, &VoxelGridSpec::OCC3D), ident);
    }

    #[test]
    fn tiny_grid_maps_to_the_central_block() {
        // the tiny preset: 16x16x4 at 1 m from (-8, -8, -1)
        let grid = ForecastOccConfig::tiny().img_view_transformer.grid();
        let model: Vec<u8> = (0..grid.num_voxels()).map(|v| (v % 17) as u8).collect();
        let out = model_to_occ3d(&model, &grid);
        // Occ3D voxel (i, j, k) centre -> model voxel floor((c + 8) / 1)
        for (i, j, k) in [(80, 80, 0), (99, 100, 3), (119, 81, 8), (85, 113, 9)] {
            let c = |n: usize, lo: f64| -40.0 + 0.4 * n as f64 + 0.2 - lo;
            let (kx, ky) = (c(i, -8.0).floor() as usize, c(j, -8.0).floor() as usize);
            let kz = (-1.0 + 0.4 * k as f64 + 0.2 + 1.0 + 1e-9).floor() as usize;
            assert_eq!(
                out[(i * 200 + j) * 16 + k],
                model[(kx * 16 + ky) * 4 + kz],
                "({i}, {j}, {k})"
            );
        }
        // outside the 16 m square and above 3 m: free
        assert_eq!(out[(79 * 200 + 100) * 16], OCC3D_FREE);
        assert_eq!(out[(120 * 200 + 100) * 16], OCC3D_FREE);
        assert_eq!(out[(100 * 200 + 100) * 16 + 10], OCC3D_FREE);
        let inside = out.iter().filter(|&&c| c != OCC3D_FREE).count();
        let model_free = model.iter().filter(|&&c| c == OCC3D_FREE).count();
        assert!(
            inside <= 40 * 40 * 10 && inside > 0,
            "{inside} {model_free}"
        );
    }

    #[test]
    fn demo_grid_covers_every_occ3d_voxel_and_round_trips_pooled_labels() {
        // the demo preset: 40x40x4 at 2 m from (-40, -40, -1), i.e. 5 Occ3D voxels (0.4 m) per
        // model voxel along x and y and a non-multiple along z (7 m top vs 5.4 m)
        let grid = ForecastOccConfig::demo().img_view_transformer.grid();
        // every Occ3D voxel takes a model voxel: nothing outside the grid stays free
        let full: Vec<u8> = (0..grid.num_voxels()).map(|v| (v % 17) as u8).collect();
        let out = model_to_occ3d(&full, &grid);
        assert!(out.iter().all(|&c| c != OCC3D_FREE));
        // the mapping is the pooling's inverse on labels that are constant per model voxel:
        // pooling the mapped volume gives the model labels back
        assert_eq!(resample_labels(&out, &grid), full);
        // spot checks of the nearest rule: Occ3D (i, j, k) -> floor((centre - lower) / 2)
        for (i, j, k) in [(0, 0, 0), (4, 5, 4), (199, 100, 15), (102, 97, 12)] {
            let c = |n: usize, lo: f64| -40.0 + 0.4 * n as f64 + 0.2 - lo;
            let kx = (c(i, -40.0) / 2.0).floor() as usize;
            let ky = (c(j, -40.0) / 2.0).floor() as usize;
            let kz = ((-1.0 + 0.4 * k as f64 + 0.2 + 1.0) / 2.0).floor() as usize;
            assert_eq!(
                out[(i * 200 + j) * 16 + k],
                full[(kx * 40 + ky) * 4 + kz],
                "({i}, {j}, {k})"
            );
        }
    }
}
