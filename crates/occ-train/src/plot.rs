//! The loss-curve PNG of a run (`loss.png`), drawn with the `image` crate from `metrics.jsonl`:
//! total, occupancy, alignment and depth losses against the step, each with a 20-step moving
//! average, on a shared linear axis with light grid lines. No text rendering (the legend is the
//! colour order: total black, occ blue, fsa red, depth green).

use std::path::Path;

use image::{Rgb, RgbImage};

use crate::{OccTrainError, Result};

const W: u32 = 800;
const H: u32 = 400;
const MARGIN: u32 = 30;

/// Series keys and colours.
pub const SERIES: [(&str, [u8; 3]); 4] = [
    ("loss", [0, 0, 0]),
    ("loss_occ", [30, 90, 220]),
    ("loss_fsa", [220, 40, 40]),
    ("loss_depth", [20, 160, 60]),
];

/// One curve: `(step, value)` points and an RGB colour.
pub type Series = (Vec<(f64, f64)>, [u8; 3]);

fn line(img: &mut RgbImage, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: [u8; 3]) {
    let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
    for i in 0..=n {
        let t = i as f64 / n as f64;
        let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
        if x >= 0.0 && y >= 0.0 && (x as u32) < W && (y as u32) < H {
            img.put_pixel(x as u32, y as u32, Rgb(c));
        }
    }
}

/// Reads `metrics.jsonl` and writes the PNG.
///
/// # Errors
/// Unreadable metrics, PNG encoding/writing errors.
pub fn plot_metrics(metrics: &Path, png: &Path) -> Result<()> {
    let text = std::fs::read_to_string(metrics).map_err(|e| OccTrainError::io(metrics, e))?;
    let rows: Vec<serde_json::Value> = text
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let series: Vec<Series> = SERIES
        .iter()
        .map(|(k, c)| {
            let pts = rows
                .iter()
                .filter_map(|r| Some((r.get("step")?.as_f64()?, r.get(*k)?.as_f64()?)))
                .filter(|p| p.1.is_finite())
                .collect();
            (pts, *c)
        })
        .collect();
    plot_series(&series, png)
}

/// Draws `(x, y)` series (raw light, 20-point moving average dark) into a PNG.
///
/// # Errors
/// PNG encoding/writing errors.
pub fn plot_series(series: &[Series], png: &Path) -> Result<()> {
    let mut img = RgbImage::from_pixel(W, H, Rgb([255, 255, 255]));
    let all = series.iter().flat_map(|s| s.0.iter());
    let (mut x_lo, mut x_hi, mut y_hi) = (f64::INFINITY, f64::NEG_INFINITY, 0.0f64);
    for &(x, y) in all {
        x_lo = x_lo.min(x);
        x_hi = x_hi.max(x);
        y_hi = y_hi.max(y);
    }
    if !x_lo.is_finite() {
        x_lo = 0.0;
        x_hi = 1.0;
    }
    if x_hi <= x_lo {
        x_hi = x_lo + 1.0;
    }
    if y_hi <= 0.0 {
        y_hi = 1.0;
    }
    let (pw, ph) = (f64::from(W - 2 * MARGIN), f64::from(H - 2 * MARGIN));
    let map = |x: f64, y: f64| {
        (
            f64::from(MARGIN) + (x - x_lo) / (x_hi - x_lo) * pw,
            f64::from(H - MARGIN) - (y / y_hi).clamp(0.0, 1.0) * ph,
        )
    };
    for i in 0..=4 {
        let y = y_hi * f64::from(i) / 4.0;
        line(&mut img, map(x_lo, y), map(x_hi, y), [225, 225, 225]);
    }
    line(&mut img, map(x_lo, 0.0), map(x_hi, 0.0), [0, 0, 0]);
    line(&mut img, map(x_lo, 0.0), map(x_lo, y_hi), [0, 0, 0]);
    for (pts, c) in series {
        let light = c.map(|v| 255 - (255 - v) / 3);
        for p in pts.windows(2) {
            line(&mut img, map(p[0].0, p[0].1), map(p[1].0, p[1].1), light);
        }
        let k = 20usize;
        let avg: Vec<(f64, f64)> = (0..pts.len())
            .map(|i| {
                let lo = i.saturating_sub(k - 1);
                let win = &pts[lo..=i];
                (
                    pts[i].0,
                    win.iter().map(|p| p.1).sum::<f64>() / win.len() as f64,
                )
            })
            .collect();
        for p in avg.windows(2) {
            line(&mut img, map(p[0].0, p[0].1), map(p[1].0, p[1].1), *c);
        }
    }
    if let Some(parent) = png.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| OccTrainError::io(parent, e))?;
    }
    img.save(png).map_err(|e| OccTrainError::Image {
        path: png.to_path_buf(),
        source: e,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_a_png_with_curves() {
        let dir = tempfile::tempdir().expect("tempdir");
        let m = dir.path().join("metrics.jsonl");
        let lines: String = (1..=30)
            .map(|s| {
                format!(
                    "{{\"step\":{s},\"loss\":{},\"loss_occ\":1.0}}\n",
                    5.0 / f64::from(s)
                )
            })
            .collect();
        std::fs::write(&m, lines).expect("write");
        let png = dir.path().join("loss.png");
        plot_metrics(&m, &png).expect("plot");
        let img = image::open(&png).expect("png").to_rgb8();
        assert_eq!(img.dimensions(), (W, H));
        assert!(img.pixels().any(|p| p.0 == [0, 0, 0]));
        assert!(img.pixels().any(|p| p.0 == [30, 90, 220]));
    }
}
