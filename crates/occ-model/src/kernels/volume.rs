//! Channels-last volumes with a zero border for the CPU kernels (see the module docs of
//! [`crate::kernels`]), and their conversion from and to burn's `[n, c, z, y, x]` tensors.

use burn::prelude::*;
use rayon::prelude::*;

use super::fold::values_f32;

/// A `[z, y, x, c]` volume stored with a one-voxel zero border on every side (padded dims
/// `[z + 2, y + 2, x + 2]`) and `margin` zero rows before and after the padded volume, so that
/// any row index `r + o` with `r` a padded row and `|o| <= margin` is inside the buffer.
///
/// Invariant: the border rows and the margins hold zeros.
#[derive(Debug, Clone)]
pub struct ClVolume {
    /// Unpadded `[z, y, x]`.
    pub dims: [usize; 3],
    /// Channels (the fastest axis).
    pub channels: usize,
    /// Zero rows before (and after) the padded volume.
    pub margin: usize,
    /// `(2 * margin + rows) * channels` values.
    pub data: Vec<f32>,
}

impl ClVolume {
    /// All-zero volume.
    pub fn zeros(dims: [usize; 3], channels: usize) -> Self {
        let [pz, py, px] = dims.map(|d| d + 2);
        let margin = py * px + px + 1;
        Self {
            dims,
            channels,
            margin,
            data: vec![0.0; (2 * margin + pz * py * px) * channels],
        }
    }

    /// Padded dims `[z + 2, y + 2, x + 2]`.
    pub fn padded(&self) -> [usize; 3] {
        self.dims.map(|d| d + 2)
    }

    /// Number of padded rows (voxels incl. the border).
    pub fn rows(&self) -> usize {
        self.padded().iter().product()
    }

    /// Offset in `data` of padded row `r`.
    pub fn row_offset(&self, r: usize) -> usize {
        (self.margin + r) * self.channels
    }

    /// Padded row index of unpadded voxel `(z, y, x)`.
    pub fn row_of(&self, z: usize, y: usize, x: usize) -> usize {
        let [_, py, px] = self.padded();
        ((z + 1) * py + y + 1) * px + x + 1
    }

    /// Builds a volume from one `[c, z, y, x]` block (row-major).
    pub fn from_czyx(src: &[f32], channels: usize, dims: [usize; 3]) -> Self {
        let [d, h, w] = dims;
        assert_eq!(src.len(), channels * d * h * w, "ClVolume: source size");
        let mut v = Self::zeros(dims, channels);
        let [pz, py, px] = v.padded();
        let c = channels;
        let start = v.margin * c;
        let body = &mut v.data[start..start + pz * py * px * c];
        body.par_chunks_mut(py * px * c)
            .enumerate()
            .for_each(|(zp, plane)| {
                if zp == 0 || zp == pz - 1 {
                    return;
                }
                let z = zp - 1;
                for y in 0..h {
                    let base = ((y + 1) * px + 1) * c;
                    for ci in 0..c {
                        let s = &src[((ci * d + z) * h + y) * w..][..w];
                        let row = &mut plane[base + ci..];
                        for (x, &val) in s.iter().enumerate() {
                            row[x * c] = val;
                        }
                    }
                }
            });
        v
    }

    /// Writes the volume as one `[c, z, y, x]` block (row-major) into `dst`.
    pub fn write_czyx(&self, dst: &mut [f32]) {
        let [d, h, w] = self.dims;
        let c = self.channels;
        let plane = d * h * w;
        assert_eq!(dst.len(), c * plane, "ClVolume: destination size");
        // blocks of 16 channels (one cache line of a source row): every source line is read once
        const CB: usize = 16;
        dst.par_chunks_mut(CB * plane)
            .enumerate()
            .for_each(|(blk, out)| {
                let c0 = blk * CB;
                let nc = out.len() / plane;
                for z in 0..d {
                    for y in 0..h {
                        let r0 = self.row_of(z, y, 0);
                        let src = &self.data[self.row_offset(r0)..][..w * c];
                        let o = (z * h + y) * w;
                        for x in 0..w {
                            let s = &src[x * c + c0..][..nc];
                            for (j, &val) in s.iter().enumerate() {
                                out[j * plane + o + x] = val;
                            }
                        }
                    }
                }
            });
    }

    /// `[a, b]` along channels (same dims): one pass over the rows, borders and margins
    /// included (they are zero in both).
    pub fn concat_channels(a: &ClVolume, b: &ClVolume) -> ClVolume {
        assert_eq!(a.dims, b.dims, "ClVolume::concat_channels: dims differ");
        let (ca, cb) = (a.channels, b.channels);
        let mut out = Self::zeros(a.dims, ca + cb);
        const ROWS: usize = 4096;
        out.data
            .par_chunks_mut(ROWS * (ca + cb))
            .enumerate()
            .for_each(|(t, dst)| {
                let r0 = t * ROWS;
                for (i, row) in dst.chunks_mut(ca + cb).enumerate() {
                    let r = r0 + i;
                    row[..ca].copy_from_slice(&a.data[r * ca..(r + 1) * ca]);
                    row[ca..].copy_from_slice(&b.data[r * cb..(r + 1) * cb]);
                }
            });
        out
    }

    /// Sets the border rows to zero (after a computation wrote all rows).
    pub fn zero_border_rows(rows: &mut [f32], first_row: usize, padded: [usize; 3], c: usize) {
        let [pz, py, px] = padded;
        for (i, row) in rows.chunks_mut(c).enumerate() {
            let r = first_row + i;
            let z = r / (py * px);
            let rem = r % (py * px);
            let (y, x) = (rem / px, rem % px);
            if z == 0 || z == pz - 1 || y == 0 || y == py - 1 || x == 0 || x == px - 1 {
                row.fill(0.0);
            }
        }
    }
}

/// Values of a `[n, c, h, w]` tensor as channels-last `[n, h, w, c]` (rows of `c` values).
pub(crate) fn channels_last(x: Tensor<4>) -> Vec<f32> {
    let [_, c, h, w] = x.dims();
    let v = values_f32(x);
    let mut out = vec![0.0f32; v.len()];
    out.par_chunks_mut(h * w * c)
        .zip(v.par_chunks(c * h * w))
        .for_each(|(dst, src)| {
            for ch in 0..c {
                for p in 0..h * w {
                    dst[p * c + ch] = src[ch * h * w + p];
                }
            }
        });
    out
}

/// Splits `[n, c, z, y, x]` into `n` channels-last volumes.
pub fn volumes_from_tensor(x: Tensor<5>) -> Vec<ClVolume> {
    let [n, c, d, h, w] = x.dims();
    let data = values_f32(x);
    let item = c * d * h * w;
    (0..n)
        .map(|b| ClVolume::from_czyx(&data[b * item..(b + 1) * item], c, [d, h, w]))
        .collect()
}

/// Stacks equally shaped volumes into `[n, c, z, y, x]` on `device`.
pub fn volumes_to_tensor(vols: &[ClVolume], device: &Device) -> Tensor<5> {
    assert!(!vols.is_empty(), "volumes_to_tensor: no volumes");
    let [d, h, w] = vols[0].dims;
    let c = vols[0].channels;
    let item = c * d * h * w;
    let mut data = vec![0.0f32; vols.len() * item];
    for (v, out) in vols.iter().zip(data.chunks_mut(item)) {
        assert!(
            v.dims == vols[0].dims && v.channels == c,
            "volumes_to_tensor: shapes differ"
        );
        v.write_czyx(out);
    }
    Tensor::from_data(TensorData::new(data, [vols.len(), c, d, h, w]), device)
}
