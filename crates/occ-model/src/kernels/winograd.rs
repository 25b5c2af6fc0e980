//! Winograd F(2x2x2, 3x3x3) for the stride-1 3x3x3 convolutions of the 3D encoder,
//! `pre_process_net` and the head's `final_conv` (official-spec.md §6.1, §7).
//!
//! A convolution output tile of 2x2x2 voxels reads a 4x4x4 input tile. In the Winograd domain
//! (Lavin & Gray, "Fast Algorithms for Convolutional Neural Networks", 2016) the tile becomes
//! 64 numbers per channel, `V = B^T d B` along each axis, the kernel 64 numbers per channel pair,
//! `U = G g G^T`, and the convolution one independent product per domain point `xi`:
//! `M[xi] = V[xi] U[xi]` (`[tiles, c_in] x [c_in, c_out]`, a plain GEMM), followed by the output
//! transform `Y = A^T M A`. That is 64 multiply-adds per 8 outputs and channel pair instead of
//! 216 (3.375x fewer), plus transforms that cost `O(c)` per tile.
//!
//! The matrices (1D, correlation as PyTorch's `conv3d` computes it):
//! - `B^T = [[1, 0, -1, 0], [0, 1, 1, 0], [0, -1, 1, 0], [0, 1, 0, -1]]`
//! - `G = [[1, 0, 0], [1/2, 1/2, 1/2], [1/2, -1/2, 1/2], [0, 0, 1]]`
//! - `A^T = [[1, 1, 1, 0], [0, 1, -1, -1]]`
//!
//! Every coefficient is 0, ±1 or ±1/2, so the transforms round only in their additions; the
//! kernel transform runs in f64 on the folded weights before the one rounding to f32. The result
//! is the same convolution up to float rounding (against an f64 sum: 1.2-1.7x the error of the
//! direct sum, `kernels::tests::winograd_error_stays_near_the_direct_sum`). Larger tiles (F(4, 3): 8x fewer products)
//! need coefficients up to 8 and 1/24 and lose several more digits in 3D, so they are not used.
//!
//! Layout: [`ClVolume`]s (channels-last, one-voxel zero border). A task takes one pair of output
//! z-planes and a band of tile rows along y (about [`TARGET_TILES`] tiles) and works through it
//! in blocks of [`BLOCK_TILES`] tiles, so that a block's `V` and `M` stay in the core's cache:
//! the input transform writes each tile's `[64, c_in]` block of `V`, the 64 GEMMs (one per
//! domain point, the tiles' rows a block apart) write `M`, and the output transform adds bias,
//! ReLU and residual and writes the 8 output voxels. The transforms take `LANES` channels at a
//! time (a 64 x 8 tile that stays in L1) and are compiled for the CPU's SIMD width at run time
//! (pulp's dispatch: AVX2 + FMA, or AVX-512). Only even dims are tiled (the official grids are
//! 200x200x16, 100x100x8, 50x50x4); [`super::conv3d::FoldedConv3d`] takes its direct path
//! otherwise.
//!
//! A residual block's `conv1` and `downsample` read the same input
//! ([`WinogradWeights::forward_shared`]): each tile block is transformed once and multiplied
//! with both kernels.
//!
//! Measured (criterion `conv3d/k3s1_64to64`, `[1, 64, 8, 100, 100]`, 2 threads, AMD EPYC
//! without AVX-512): 57 ms against 106 ms for the direct implicit GEMM; the GEMMs take about
//! half of it, the transforms about a third.

use rayon::prelude::*;

use super::epilogue::Epilogue;
use super::gemm::gemm_strided;
use super::volume::ClVolume;

/// Winograd domain points per tile (4 per axis).
const POINTS: usize = 64;
/// Tiles per task (the unit of parallel work); whole tile rows are taken, so a task holds
/// `ceil(TARGET_TILES / tiles_per_row)` rows. A task runs in blocks of [`BLOCK_TILES`].
pub const TARGET_TILES: usize = 96;
/// Tiles transformed and multiplied together inside a task (the `m` of each of the 64 GEMMs):
/// their `V` and `M` blocks
/// (`64 * (c_in + c_out)` values a tile) should stay in the core's L2 cache.
pub const BLOCK_TILES: usize = 32;
/// Padding (f32 values, one cache line) after each tile's block of `V` and `M`.
const PAD: usize = 16;

/// The kernel transform `U = G g G^T` of a 3x3x3 convolution, `[64, c_in, c_out]` row-major with
/// domain point `xi = (i * 4 + j) * 4 + l` (`i` along z, `j` along y, `l` along x).
#[derive(Debug, Clone)]
pub struct WinogradWeights {
    cin: usize,
    cout: usize,
    u: Vec<f32>,
}

/// `G` applied to one kernel line `(g0, g1, g2)`: the 4 domain values.
fn g_line(g0: f64, g1: f64, g2: f64) -> [f64; 4] {
    [g0, 0.5 * (g0 + g1 + g2), 0.5 * (g0 - g1 + g2), g2]
}

impl WinogradWeights {
    /// From folded weights in f64, `[27, c_in, c_out]` row-major with tap `(a * 3 + b) * 3 + e`
    /// (`a` along z, `b` along y, `e` along x), the layout of `FoldedConv3d`.
    pub fn from_taps(w: &[f64], cin: usize, cout: usize) -> Self {
        let p = cin * cout;
        assert_eq!(w.len(), 27 * p, "WinogradWeights: weight size");
        let mut u = vec![0.0f32; POINTS * p];
        // each (c_in, c_out) pair is independent: split the pairs over the threads
        const CHUNK: usize = 256;
        let mut planes: Vec<&mut [f32]> = u.chunks_mut(p).collect();
        let n_chunks = p.div_ceil(CHUNK);
        let results: Vec<Vec<[f32; POINTS]>> = (0..n_chunks)
            .into_par_iter()
            .map(|ch| {
                let q0 = ch * CHUNK;
                let q1 = (q0 + CHUNK).min(p);
                (q0..q1)
                    .map(|q| {
                        let g = |a: usize, b: usize, e: usize| w[((a * 3 + b) * 3 + e) * p + q];
                        // along x, then y, then z
                        let mut t1 = [[[0.0f64; 4]; 3]; 3]; // [a][b][l]
                        for (a, t1a) in t1.iter_mut().enumerate() {
                            for (b, t1ab) in t1a.iter_mut().enumerate() {
                                *t1ab = g_line(g(a, b, 0), g(a, b, 1), g(a, b, 2));
                            }
                        }
                        let mut t2 = [[[0.0f64; 4]; 4]; 3]; // [a][j][l]
                        for a in 0..3 {
                            for l in 0..4 {
                                let v = g_line(t1[a][0][l], t1[a][1][l], t1[a][2][l]);
                                for j in 0..4 {
                                    t2[a][j][l] = v[j];
                                }
                            }
                        }
                        let mut out = [0.0f32; POINTS];
                        for j in 0..4 {
                            for l in 0..4 {
                                let v = g_line(t2[0][j][l], t2[1][j][l], t2[2][j][l]);
                                for i in 0..4 {
                                    out[(i * 4 + j) * 4 + l] = v[i] as f32;
                                }
                            }
                        }
                        out
                    })
                    .collect()
            })
            .collect();
        for (ch, vals) in results.into_iter().enumerate() {
            for (k, point_vals) in vals.into_iter().enumerate() {
                let q = ch * CHUNK + k;
                for (xi, v) in point_vals.into_iter().enumerate() {
                    planes[xi][q] = v;
                }
            }
        }
        Self { cin, cout, u }
    }

    /// Whether a volume of these dims can be tiled (every dim even and non-zero).
    pub fn tiles(dims: [usize; 3]) -> bool {
        dims.iter().all(|&d| d > 0 && d % 2 == 0)
    }

    /// `epilogue(conv(x) + bias)` with padding 1, into a new volume of the same dims.
    ///
    /// # Panics
    /// When the dims are not all even ([`Self::tiles`]) or the channels do not match.
    pub fn forward(&self, x: &ClVolume, bias: &[f32], ep: Epilogue<'_>) -> ClVolume {
        Self::forward_shared(
            x,
            &[SharedInput {
                weights: self,
                bias,
                ep,
            }],
        )
        .pop()
        .expect("one convolution")
    }

    /// Several convolutions of the same input (a residual block's `conv1` and `downsample`):
    /// each tile block's input transform runs once and feeds every convolution's GEMMs and
    /// output transform. One output volume per convolution, in order.
    ///
    /// # Panics
    /// When the dims are not all even ([`Self::tiles`]), the channels do not match, or `convs`
    /// is empty.
    pub fn forward_shared(x: &ClVolume, convs: &[SharedInput<'_>]) -> Vec<ClVolume> {
        assert!(Self::tiles(x.dims), "Winograd: dims must be even");
        assert!(!convs.is_empty(), "Winograd: no convolution");
        for conv in convs {
            assert_eq!(x.channels, conv.weights.cin, "Winograd: input channels");
            assert_eq!(conv.bias.len(), conv.weights.cout, "Winograd: bias size");
            if let Some(r) = conv.ep.residual {
                assert!(
                    r.dims == x.dims && r.channels == conv.weights.cout,
                    "Winograd: residual shape"
                );
            }
        }
        let mut outs: Vec<ClVolume> = convs
            .iter()
            .map(|conv| ClVolume::zeros(x.dims, conv.weights.cout))
            .collect();
        let [_, py, px] = outs[0].padded();
        let [d, h, w] = x.dims;
        let tiles_x = w / 2;
        let rows_per_task = TARGET_TILES.div_ceil(tiles_x).clamp(1, h / 2);
        // task k: tile z `k / bands`, tile rows from `(k % bands) * rows_per_task`, and that
        // band of every output
        let bands = (h / 2).div_ceil(rows_per_task);
        let mut per_out: Vec<_> = outs
            .iter_mut()
            .map(|out| plane_bands(out, rows_per_task).into_iter())
            .collect();
        let tasks: Vec<Task<'_>> = (0..d / 2 * bands)
            .map(|k| Task {
                tz: k / bands,
                ty0: (k % bands) * rows_per_task,
                planes: per_out
                    .iter_mut()
                    .map(|b| b.next().expect("equal bands per output"))
                    .collect(),
            })
            .collect();
        drop(per_out);
        tasks
            .into_par_iter()
            .for_each_init(Scratch::default, |scratch, task| {
                Self::run_task(x, convs, [py, px], task, scratch);
            });
        outs
    }

    fn run_task(
        x: &ClVolume,
        convs: &[SharedInput<'_>],
        [py, px]: [usize; 2],
        task: Task<'_>,
        s: &mut Scratch,
    ) {
        let cin = x.channels;
        let tiles_x = (px - 2) / 2;
        let rows = task.planes[0][0].len() / (2 * px * convs[0].weights.cout);
        let n = rows * tiles_x;
        // tile-major blocks `[64, c]` per tile, padded by one cache line so that the GEMMs'
        // rows (one per tile, a block apart) do not all map to the same cache sets
        let vb = POINTS * cin + PAD;
        let block = BLOCK_TILES.min(n);
        s.v.resize(block * vb, 0.0);
        // the element-wise loops are compiled for the CPU's SIMD width by pulp's dispatch
        let arch = super::simd_arch();
        let mut planes = task.planes;
        let mut t0 = 0;
        while t0 < n {
            let t1 = (t0 + block).min(n);
            let geo = TaskGeometry {
                tz: task.tz,
                ty0: task.ty0,
                tiles: t0..t1,
                tiles_x,
                py,
                px,
            };
            // 1. input transform: V[t][xi] = (B^T d B)[xi] of the 4x4x4 input tile of tile t
            arch.dispatch(InputTransform {
                x,
                v: &mut s.v,
                vb,
                geo: geo.clone(),
            });
            for (conv, [out0, out1]) in convs.iter().zip(planes.iter_mut()) {
                let wg = conv.weights;
                let cout = wg.cout;
                let mb = POINTS * cout + PAD;
                s.m.resize(block * mb, 0.0);
                // 2. one GEMM per domain point, over the tiles (rows a block apart)
                for xi in 0..POINTS {
                    gemm_strided(
                        [t1 - t0, cout, cin],
                        &mut s.m[xi * cout..],
                        mb,
                        false,
                        &s.v,
                        [xi * cin, vb, 1],
                        &wg.u[xi * cin * cout..][..cin * cout],
                        [0, cout, 1],
                    );
                }
                // 3. output transform Y = A^T M A, then bias, activation, residual
                arch.dispatch(OutputTransform {
                    m: &mut s.m,
                    mb,
                    cout,
                    geo: geo.clone(),
                    bias: conv.bias,
                    ep: &conv.ep,
                    planes: [&mut **out0, &mut **out1],
                });
            }
            t0 = t1;
        }
    }
}

/// One convolution of [`WinogradWeights::forward_shared`]: its weights, bias and epilogue.
pub struct SharedInput<'a> {
    /// The transformed kernel.
    pub weights: &'a WinogradWeights,
    /// `[c_out]`.
    pub bias: &'a [f32],
    /// Bias is added first, then the epilogue.
    pub ep: Epilogue<'a>,
}

/// Where a block of a task's tiles lies: tile z `tz`, tiles `tiles` counted row by row from
/// tile row `ty0` (`tiles_x` tiles a row), padded planes of `py x px` rows.
#[derive(Clone)]
struct TaskGeometry {
    tz: usize,
    ty0: usize,
    tiles: std::ops::Range<usize>,
    tiles_x: usize,
    py: usize,
    px: usize,
}

impl TaskGeometry {
    /// The block's tiles as `(k, ty, tx)`: index inside the block, tile row inside the task's
    /// band, tile column.
    #[inline(always)]
    fn each_tile(&self) -> impl Iterator<Item = (usize, usize, usize)> {
        let (first, tiles_x) = (self.tiles.start, self.tiles_x);
        self.tiles
            .clone()
            .map(move |t| (t - first, t / tiles_x, t % tiles_x))
    }
}

/// Step 1 of a task (a `pulp::WithSimd` op so that its loops get the dispatched target features).
struct InputTransform<'a> {
    x: &'a ClVolume,
    v: &'a mut [f32],
    vb: usize,
    geo: TaskGeometry,
}

impl pulp::WithSimd for InputTransform<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let Self { x, v, vb, geo } = self;
        let TaskGeometry {
            tz, ty0, py, px, ..
        } = geo;
        let cin = x.channels;
        let mut d = [[0.0f32; LANES]; POINTS];
        for (k, ty, tx) in geo.each_tile() {
            let tile = &mut v[k * vb..][..POINTS * cin];
            let (z0, y0, x0) = (2 * tz, 2 * (ty0 + ty), 2 * tx);
            let full = cin / LANES * LANES;
            for c0 in (0..full).step_by(LANES) {
                input_chunk::<true>(x, tile, [z0, y0, x0], [py, px], c0, &mut d);
            }
            if full < cin {
                input_chunk::<false>(x, tile, [z0, y0, x0], [py, px], full, &mut d);
            }
        }
    }
}

/// The input transform of channels `c0 .. c0 + LANES` (fewer at the end of the row unless
/// `FULL`) of the tile whose padded input corner is `corner`, into the tile's `V` block; `d`
/// is scratch.
#[inline(always)]
fn input_chunk<const FULL: bool>(
    x: &ClVolume,
    tile: &mut [f32],
    [z0, y0, x0]: [usize; 3],
    [py, px]: [usize; 2],
    c0: usize,
    d: &mut [Lane; POINTS],
) {
    let cin = x.channels;
    let w = if FULL { LANES } else { cin - c0 };
    // d: the 4x4x4 input values of these channels, `(a * 4 + b) * 4 + e` (z, y, x)
    for a in 0..4 {
        for b in 0..4 {
            // padded input rows (z0 + a, y0 + b, x0 .. x0 + 4)
            let r = ((z0 + a) * py + y0 + b) * px + x0;
            let line = &x.data[x.row_offset(r)..][..4 * cin];
            for e in 0..4 {
                d[(a * 4 + b) * 4 + e] = load::<FULL>(&line[e * cin + c0..], w);
            }
        }
    }
    transform_tile::<4>(d, bt4);
    for (xi, val) in d.iter().enumerate() {
        store::<FULL>(&mut tile[xi * cin + c0..], val, w);
    }
}

/// Step 3 of a task: the output transform, bias, activation and residual, into the task's two
/// output plane bands.
struct OutputTransform<'a, 'b> {
    m: &'a mut [f32],
    mb: usize,
    cout: usize,
    geo: TaskGeometry,
    bias: &'a [f32],
    ep: &'a Epilogue<'b>,
    planes: [&'a mut [f32]; 2],
}

impl pulp::WithSimd for OutputTransform<'_, '_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let Self {
            m,
            mb,
            cout,
            geo,
            bias,
            ep,
            planes: [out0, out1],
        } = self;
        let TaskGeometry {
            tz, ty0, py, px, ..
        } = geo;
        let mut d = [[0.0f32; LANES]; POINTS];
        for (k, ty, tx) in geo.each_tile() {
            let tile = &m[k * mb..][..POINTS * cout];
            let full = cout / LANES * LANES;
            let at = OutputAt {
                tz,
                ty: ty0 + ty,
                local_y: ty,
                tx,
                py,
                px,
            };
            for c0 in (0..full).step_by(LANES) {
                let planes = [&mut *out0, &mut *out1];
                output_chunk::<true>(tile, cout, c0, bias, ep, &at, planes, &mut d);
            }
            if full < cout {
                let planes = [&mut *out0, &mut *out1];
                output_chunk::<false>(tile, cout, full, bias, ep, &at, planes, &mut d);
            }
        }
    }
}

/// Where an output tile goes: tile `(tz, ty, tx)`, `local_y` its tile row inside the task's
/// band, padded planes of `py x px` rows.
struct OutputAt {
    tz: usize,
    ty: usize,
    local_y: usize,
    tx: usize,
    py: usize,
    px: usize,
}

/// The output transform, bias, activation and residual of channels `c0 .. c0 + LANES` (fewer
/// at the end of the row unless `FULL`) of one tile's `M` block, into the output bands; `d` is
/// scratch.
#[inline(always)]
#[allow(clippy::too_many_arguments)] // the tile, its place, the epilogue and the scratch
fn output_chunk<const FULL: bool>(
    tile: &[f32],
    cout: usize,
    c0: usize,
    bias: &[f32],
    ep: &Epilogue<'_>,
    at: &OutputAt,
    [out0, out1]: [&mut [f32]; 2],
    d: &mut [Lane; POINTS],
) {
    let w = if FULL { LANES } else { cout - c0 };
    for (xi, val) in d.iter_mut().enumerate() {
        *val = load::<FULL>(&tile[xi * cout + c0..], w);
    }
    // each pass leaves its 2 outputs at positions 0 and 1 of its axis, and the next passes
    // only transform those
    transform_tile::<2>(d, at4);
    let b = load::<FULL>(&bias[c0..], w);
    let OutputAt {
        tz,
        ty,
        local_y,
        tx,
        py,
        px,
    } = *at;
    for (i, dst_plane) in [out0, out1].into_iter().enumerate() {
        for j in 0..2 {
            for l in 0..2 {
                // row inside the band: (2 local_y + j, 2 tx + l + 1); global padded row
                let local = (2 * local_y + j) * px + 2 * tx + l + 1;
                let global = ((2 * tz + i + 1) * py + 2 * ty + j + 1) * px + 2 * tx + l + 1;
                let res = ep
                    .residual
                    .map(|r| load::<FULL>(&r.data[r.row_offset(global) + c0..], w));
                let y = epilogue(&d[(i * 4 + j) * 4 + l], &b, ep, res.as_ref());
                store::<FULL>(&mut dst_plane[local * cout + c0..], &y, w);
            }
        }
    }
}

/// Channels transformed together (one AVX2 register of f32; the compiler keeps a tile of
/// `64 x LANES` values in L1 and vectorises the element-wise loops).
const LANES: usize = 8;
type Lane = [f32; LANES];

/// The first `w` values of `src` (the rest zero); `FULL`: all `LANES`.
#[inline(always)]
fn load<const FULL: bool>(src: &[f32], w: usize) -> Lane {
    if FULL {
        let full: &Lane = src[..LANES].try_into().expect("LANES values");
        *full
    } else {
        let mut v = [0.0f32; LANES];
        for (d, s) in v.iter_mut().zip(&src[..w]) {
            *d = *s;
        }
        v
    }
}

/// Writes the first `w` values of `v` to `dst`; `FULL`: all `LANES`.
#[inline(always)]
fn store<const FULL: bool>(dst: &mut [f32], v: &Lane, w: usize) {
    if FULL {
        let full: &mut Lane = (&mut dst[..LANES]).try_into().expect("LANES values");
        *full = *v;
    } else {
        for (d, s) in dst[..w].iter_mut().zip(v) {
            *d = *s;
        }
    }
}

/// `B^T` on one line: `[d0 - d2, d1 + d2, d2 - d1, d1 - d3]`.
#[inline(always)]
fn bt4(d: [&Lane; 4]) -> [Lane; 4] {
    let mut o = [[0.0f32; LANES]; 4];
    for k in 0..LANES {
        o[0][k] = d[0][k] - d[2][k];
        o[1][k] = d[1][k] + d[2][k];
        o[2][k] = d[2][k] - d[1][k];
        o[3][k] = d[1][k] - d[3][k];
    }
    o
}

/// `A^T` on one line: `[m0 + m1 + m2, m1 - m2 - m3]` (rows 2 and 3 of the result unused).
#[inline(always)]
fn at4(m: [&Lane; 4]) -> [Lane; 4] {
    let mut o = [[0.0f32; LANES]; 4];
    for k in 0..LANES {
        o[0][k] = m[0][k] + m[1][k] + m[2][k];
        o[1][k] = m[1][k] - m[2][k] - m[3][k];
    }
    o
}

/// Applies a 1D transform along x, then y, then z of a 4x4x4 tile (index `(z * 4 + y) * 4 +
/// x`), in place. `OUTS` is how many of a pass's 4 results are kept: 4 for the input transform,
/// 2 for the output transform (whose results sit at positions 0 and 1; later passes transform
/// only those).
#[inline(always)]
fn transform_tile<const OUTS: usize>(d: &mut [Lane; POINTS], f: impl Fn([&Lane; 4]) -> [Lane; 4]) {
    // along x: every (z, y) line
    for zy in 0..16 {
        let o = f([&d[zy * 4], &d[zy * 4 + 1], &d[zy * 4 + 2], &d[zy * 4 + 3]]);
        for (k, val) in o.into_iter().take(OUTS).enumerate() {
            d[zy * 4 + k] = val;
        }
    }
    // along y: every z, the x positions still needed
    for z in 0..4 {
        for x in 0..OUTS {
            let r = |y: usize| (z * 4 + y) * 4 + x;
            let o = f([&d[r(0)], &d[r(1)], &d[r(2)], &d[r(3)]]);
            for (y, val) in o.into_iter().take(OUTS).enumerate() {
                d[r(y)] = val;
            }
        }
    }
    // along z: the (y, x) positions still needed
    for y in 0..OUTS {
        for x in 0..OUTS {
            let r = |z: usize| (z * 4 + y) * 4 + x;
            let o = f([&d[r(0)], &d[r(1)], &d[r(2)], &d[r(3)]]);
            for (z, val) in o.into_iter().take(OUTS).enumerate() {
                d[r(z)] = val;
            }
        }
    }
}

/// `epilogue(v + bias)`: module activation, residual, final ReLU.
#[inline(always)]
fn epilogue(v: &Lane, bias: &Lane, ep: &Epilogue<'_>, res: Option<&Lane>) -> Lane {
    let mut y = [0.0f32; LANES];
    for k in 0..LANES {
        let mut e = v[k] + bias[k];
        if ep.relu {
            e = e.max(0.0);
        }
        if let Some(res) = res {
            e += res[k];
        }
        if ep.relu_after_residual {
            e = e.max(0.0);
        }
        y[k] = e;
    }
    y
}

/// The output bands of `out`'s tasks, tile z major: padded planes 1..=d are the output planes,
/// plane pairs `(2 tz + 1, 2 tz + 2)` per tile z, and in each pair bands of `2 * rows_per_task`
/// of the padded rows 1..=h.
fn plane_bands(out: &mut ClVolume, rows_per_task: usize) -> Vec<[&mut [f32]; 2]> {
    let [pz, py, px] = out.padded();
    let c = out.channels;
    let plane = py * px * c;
    let band = 2 * rows_per_task * px * c;
    let start = out.margin * c;
    let interior = &mut out.data[start + plane..start + (pz - 1) * plane];
    let mut list = Vec::new();
    for pair in interior.chunks_mut(2 * plane) {
        let (p0, p1) = pair.split_at_mut(plane);
        let b0 = p0[px * c..(py - 1) * px * c].chunks_mut(band);
        let b1 = p1[px * c..(py - 1) * px * c].chunks_mut(band);
        list.extend(b0.zip(b1).map(|(s0, s1)| [s0, s1]));
    }
    list
}

/// One task: output tile z `tz`, tile rows `ty0..` and the two output plane bands they write.
struct Task<'a> {
    tz: usize,
    ty0: usize,
    /// Per output volume, its bands of the two output planes.
    planes: Vec<[&'a mut [f32]; 2]>,
}

/// Per-thread buffers, reused across tasks.
#[derive(Default)]
struct Scratch {
    v: Vec<f32>,
    m: Vec<f32>,
}
