//! Pictures of voxel grids and camera images, for people who would rather look than read.
//!
//! The top-down view follows the ego frame of both datasets (data-formats.md §0): x (forward)
//! points up the image, y (left) points left, so the picture reads like a map seen from above
//! with the car driving upward. Each column shows the class of its highest occupied voxel,
//! brightened with height; the ego origin is marked with a small white triangle.

use image::{Rgb, RgbImage, imageops};
use occ_core::VoxelGridSpec;
use occ_core::classes::{
    KITTI_CLASS_NAMES, KITTI_IGNORE, KITTI_PALETTE, OCC3D_CLASS_NAMES, OCC3D_FREE, OCC3D_PALETTE,
};

/// Colour of a column whose observed voxels are all free.
const FREE_RGB: [u8; 3] = [24, 24, 28];
/// Colour of a column none of whose voxels is observed (masked out).
const UNOBSERVED_RGB: [u8; 3] = [70, 70, 78];
/// Background of figures and title bars.
const BACKGROUND_RGB: [u8; 3] = [16, 16, 20];
/// Text colour.
const TEXT_RGB: [u8; 3] = [235, 235, 235];
/// Height of a title bar above a tile (pixels, before text scaling).
const TITLE_BAR_PX: u32 = 14;

/// How to colour a dataset's classes.
#[derive(Debug, Clone, Copy)]
pub struct ClassTable {
    /// Class names, index = class id.
    pub names: &'static [&'static str],
    /// RGB colour per class.
    pub palette: &'static [[u8; 3]],
    /// The class that means "empty", drawn as background.
    pub empty: u8,
    /// A value that means "ignore", drawn as unobserved.
    pub ignore: Option<u8>,
}

/// Occ3D-nuScenes classes (17 = free).
pub const OCC3D_CLASSES: ClassTable = ClassTable {
    names: &OCC3D_CLASS_NAMES,
    palette: &OCC3D_PALETTE,
    empty: OCC3D_FREE,
    ignore: None,
};

/// SemanticKITTI SSC classes (0 = empty, 255 = ignore).
pub const KITTI_CLASSES: ClassTable = ClassTable {
    names: &KITTI_CLASS_NAMES,
    palette: &KITTI_PALETTE,
    empty: 0,
    ignore: Some(KITTI_IGNORE),
};

impl ClassTable {
    fn colour(&self, class: u8) -> [u8; 3] {
        self.palette
            .get(usize::from(class))
            .copied()
            .unwrap_or([255, 0, 128])
    }
}

/// Renders a top-down class map of a `[x][y][z]` C-order grid.
///
/// `mask` (same layout, non-zero = observed) hides unobserved voxels, as the Occ3D metric does.
/// Each voxel becomes `px_per_voxel`² pixels.
///
/// # Panics
/// If `semantics` (or `mask`) does not hold `grid.num_voxels()` values.
pub fn top_down(
    semantics: &[u8],
    mask: Option<&[u8]>,
    grid: &VoxelGridSpec,
    classes: &ClassTable,
    px_per_voxel: u32,
) -> RgbImage {
    let [nx, ny, nz] = grid.dims;
    assert_eq!(
        semantics.len(),
        grid.num_voxels(),
        "top_down: semantics does not match the grid"
    );
    if let Some(m) = mask {
        assert_eq!(
            m.len(),
            grid.num_voxels(),
            "top_down: mask does not match the grid"
        );
    }
    let s = px_per_voxel.max(1);
    let mut img = RgbImage::new(ny as u32 * s, nx as u32 * s);
    for i in 0..nx {
        for j in 0..ny {
            let mut colour = UNOBSERVED_RGB;
            for k in (0..nz).rev() {
                let idx = grid.linear_index([i, j, k]);
                if mask.is_some_and(|m| m[idx] == 0) {
                    continue;
                }
                let class = semantics[idx];
                if Some(class) == classes.ignore {
                    continue;
                }
                if class == classes.empty {
                    colour = FREE_RGB;
                    continue;
                }
                let brightness = 0.55 + 0.45 * (k as f64 + 1.0) / nz as f64;
                colour = classes
                    .colour(class)
                    .map(|c| (f64::from(c) * brightness).round() as u8);
                break;
            }
            let (col, row) = ((ny - 1 - j) as u32 * s, (nx - 1 - i) as u32 * s);
            for dy in 0..s {
                for dx in 0..s {
                    img.put_pixel(col + dx, row + dy, Rgb(colour));
                }
            }
        }
    }
    mark_ego(&mut img, grid, s);
    img
}

/// Draws a small white triangle pointing forward (up) at the ego origin, if inside the grid.
fn mark_ego(img: &mut RgbImage, grid: &VoxelGridSpec, px_per_voxel: u32) {
    let [nx, ny, _] = grid.dims;
    let ix = (-grid.lower_m[0] / grid.voxel_size_m).floor();
    let iy = (-grid.lower_m[1] / grid.voxel_size_m).floor();
    if ix < 0.0 || iy < 0.0 || ix >= nx as f64 || iy >= ny as f64 {
        return;
    }
    let row = ((nx as f64 - 1.0 - ix) * f64::from(px_per_voxel)) as i64;
    let col = ((ny as f64 - 1.0 - iy) * f64::from(px_per_voxel)) as i64;
    let size = (3 * px_per_voxel as i64).max(4);
    for dy in 0..size {
        for dx in -dy / 2..=dy / 2 {
            let (x, y) = (col + dx, row - size / 2 + dy);
            if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
                img.put_pixel(x as u32, y as u32, Rgb([255, 255, 255]));
            }
        }
    }
}

/// Draws ASCII `text` with the 8x8 bitmap font at `(x, y)`, each font pixel `scale`² pixels.
pub fn draw_text(img: &mut RgbImage, x: u32, y: u32, text: &str, rgb: [u8; 3], scale: u32) {
    use font8x8::UnicodeFonts as _;
    let scale = scale.max(1);
    for (n, ch) in text.chars().enumerate() {
        let glyph = font8x8::BASIC_FONTS.get(ch).unwrap_or([0; 8]);
        let x0 = x + n as u32 * 8 * scale;
        for (gy, bits) in glyph.iter().enumerate() {
            for gx in 0..8u32 {
                if bits & (1 << gx) == 0 {
                    continue;
                }
                for sy in 0..scale {
                    for sx in 0..scale {
                        let (px, py) = (x0 + gx * scale + sx, y + gy as u32 * scale + sy);
                        if px < img.width() && py < img.height() {
                            img.put_pixel(px, py, Rgb(rgb));
                        }
                    }
                }
            }
        }
    }
}

/// A picture with a title bar above it.
pub fn titled(title: &str, image: &RgbImage) -> RgbImage {
    let mut out = RgbImage::from_pixel(
        image.width(),
        image.height() + TITLE_BAR_PX,
        Rgb(BACKGROUND_RGB),
    );
    draw_text(&mut out, 3, 3, title, TEXT_RGB, 1);
    imageops::replace(&mut out, image, 0, i64::from(TITLE_BAR_PX));
    out
}

/// Resizes `image` to `width` keeping its aspect ratio.
pub fn fit_width(image: &RgbImage, width: u32) -> RgbImage {
    if image.width() == width {
        return image.clone();
    }
    let height =
        (u64::from(image.height()) * u64::from(width) / u64::from(image.width().max(1))) as u32;
    imageops::resize(image, width, height.max(1), imageops::FilterType::Triangle)
}

/// Lays images out in a grid of `columns`, row by row, with a gap of `gap` pixels.
pub fn grid_layout(images: &[RgbImage], columns: usize, gap: u32) -> RgbImage {
    let columns = columns.max(1);
    let rows: Vec<&[RgbImage]> = images.chunks(columns).collect();
    let col_w: Vec<u32> = (0..columns)
        .map(|c| {
            rows.iter()
                .filter_map(|r| r.get(c))
                .map(|i| i.width())
                .max()
                .unwrap_or(0)
        })
        .collect();
    let row_h: Vec<u32> = rows
        .iter()
        .map(|r| r.iter().map(|i| i.height()).max().unwrap_or(0))
        .collect();
    let width = col_w.iter().sum::<u32>() + gap * (columns as u32 + 1);
    let height = row_h.iter().sum::<u32>() + gap * (rows.len() as u32 + 1);
    let mut out = RgbImage::from_pixel(width.max(1), height.max(1), Rgb(BACKGROUND_RGB));
    let mut y = gap;
    for (r, row) in rows.iter().enumerate() {
        let mut x = gap;
        for (c, img) in row.iter().enumerate() {
            imageops::replace(&mut out, img, i64::from(x), i64::from(y));
            x += col_w[c] + gap;
        }
        y += row_h[r] + gap;
    }
    out
}

/// A legend of the classes flagged in `shown` (index = class id): swatch and name per line.
pub fn legend(classes: &ClassTable, shown: &[bool]) -> RgbImage {
    let entries: Vec<usize> = (0..classes.names.len())
        .filter(|&c| shown.get(c).copied().unwrap_or(false) && c != usize::from(classes.empty))
        .collect();
    let longest = entries
        .iter()
        .map(|&c| classes.names[c].len())
        .max()
        .unwrap_or(0) as u32;
    let line_h = 12;
    let mut img = RgbImage::from_pixel(
        20 + 8 * longest + 6,
        (entries.len() as u32 * line_h + 6).max(12),
        Rgb(BACKGROUND_RGB),
    );
    for (n, &c) in entries.iter().enumerate() {
        let y = 3 + n as u32 * line_h;
        for dy in 0..9 {
            for dx in 0..12 {
                img.put_pixel(3 + dx, y + dy, Rgb(classes.palette[c]));
            }
        }
        draw_text(&mut img, 18, y + 1, classes.names[c], TEXT_RGB, 1);
    }
    img
}

/// Which classes occur in `semantics` (index = class id, up to 256).
pub fn classes_present(semantics: &[u8]) -> Vec<bool> {
    let mut present = vec![false; 256];
    for &s in semantics {
        present[usize::from(s)] = true;
    }
    present
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_grid() -> VoxelGridSpec {
        VoxelGridSpec {
            lower_m: [-2.0, -2.0, -1.0],
            voxel_size_m: 1.0,
            dims: [4, 4, 2],
        }
    }

    #[test]
    fn top_down_puts_forward_up_and_left_left() {
        let g = small_grid();
        let mut sem = vec![OCC3D_FREE; g.num_voxels()];
        // A car voxel at the front-left corner (max x, max y), upper layer.
        sem[g.linear_index([3, 3, 1])] = 4;
        // Road on the ground at the back-right corner (min x, min y).
        sem[g.linear_index([0, 0, 0])] = 11;
        let img = top_down(&sem, None, &g, &OCC3D_CLASSES, 1);
        assert_eq!((img.width(), img.height()), (4, 4));
        assert_eq!(
            img.get_pixel(0, 0).0,
            OCC3D_PALETTE[4],
            "front-left is the top-left pixel"
        );
        let road = img.get_pixel(3, 3).0;
        assert!(
            road[0] > road[1] && road[2] > road[1],
            "road (magenta family) bottom-right: {road:?}"
        );
        assert!(
            road[0] < OCC3D_PALETTE[11][0],
            "lower layers are drawn darker"
        );
        assert_eq!(img.get_pixel(3, 0).0, FREE_RGB);
    }

    #[test]
    fn masked_voxels_are_not_drawn() {
        let g = small_grid();
        let mut sem = vec![OCC3D_FREE; g.num_voxels()];
        sem[g.linear_index([3, 3, 1])] = 4;
        let mask = vec![0u8; g.num_voxels()];
        let img = top_down(&sem, Some(&mask), &g, &OCC3D_CLASSES, 1);
        assert_eq!(img.get_pixel(0, 0).0, UNOBSERVED_RGB);
    }

    #[test]
    fn text_and_layout_produce_pixels_where_expected() {
        let mut img = RgbImage::new(40, 10);
        draw_text(&mut img, 0, 0, "A", [255, 255, 255], 1);
        assert!(img.pixels().any(|p| p.0 == [255, 255, 255]));
        let a = RgbImage::from_pixel(10, 5, Rgb([1, 2, 3]));
        let b = RgbImage::from_pixel(20, 8, Rgb([4, 5, 6]));
        let out = grid_layout(&[a, b.clone(), b], 2, 2);
        assert_eq!(out.width(), 2 + 20 + 2 + 20 + 2);
        assert_eq!(out.height(), 2 + 8 + 2 + 8 + 2);
        assert_eq!(out.get_pixel(2, 2).0, [1, 2, 3]);
    }
}
