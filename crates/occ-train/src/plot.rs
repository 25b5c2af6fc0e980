//! The loss-curve plot of a run (`loss.svg`), drawn with `plotters` from `metrics.jsonl`: the
//! total loss and its terms (occupancy CE, alignment, depth BCE; each as it enters the total,
//! i.e. weighted) against the optimizer step, raw values light and a 20-step moving average
//! dark, on a logarithmic loss axis (the terms differ by orders of magnitude) with ticks, axis
//! titles, a legend and a title. The legend has its own panel right of the plot, so it never
//! covers a curve; tick labels are short decimals (steps as integers). SVG, so the text needs no
//! font here: the viewer draws it.

use std::path::Path;

use plotters::prelude::*;

use crate::{OccTrainError, Result};

const W: u32 = 1100;
const H: u32 = 480;
/// Width of the legend panel right of the plot.
const LEGEND_W: u32 = 270;

/// Moving-average window (steps).
pub const SMOOTHING: usize = 20;

/// Series keys of `metrics.jsonl`, legend labels and colours.
pub const SERIES: [(&str, &str, [u8; 3]); 5] = [
    ("loss", "total", [0, 0, 0]),
    ("loss_occ", "occupancy CE", [30, 90, 220]),
    ("loss_fsa", "alignment (FSA, x30 per layer)", [220, 40, 40]),
    ("loss_depth", "depth BCE (x0.05)", [20, 160, 60]),
    ("loss_semantic", "image semantic CE", [200, 120, 0]),
];

/// One curve: legend label, `(step, value)` points and an RGB colour.
pub type Series = (String, Vec<(f64, f64)>, [u8; 3]);

/// Reads `metrics.jsonl` and writes the plot (`title` on top). Terms that are zero or absent
/// at every step (the alignment loss of stage 1) are left out.
///
/// # Errors
/// Unreadable metrics, drawing or writing errors.
pub fn plot_metrics(metrics: &Path, svg: &Path, title: &str) -> Result<()> {
    let text = std::fs::read_to_string(metrics).map_err(|e| OccTrainError::io(metrics, e))?;
    let rows: Vec<serde_json::Value> = text
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let series: Vec<Series> = SERIES
        .iter()
        .map(|(key, label, c)| {
            let pts = rows
                .iter()
                .filter_map(|r| Some((r.get("step")?.as_f64()?, r.get(*key)?.as_f64()?)))
                .filter(|p| p.1.is_finite() && p.1 > 0.0)
                .collect();
            ((*label).to_owned(), pts, *c)
        })
        .filter(|s: &Series| !s.1.is_empty())
        .collect();
    plot_series(&series, svg, title)
}

/// A loss-axis tick label: at most three significant digits, without float noise
/// (`0.30000000000000004` is "0.3", `1000` is "1000").
fn tick_label(v: f64) -> String {
    if !v.is_finite() || v == 0.0 {
        return format!("{v}");
    }
    let digits = (2 - v.abs().log10().floor() as i32).max(0) as usize;
    let s = format!("{v:.digits$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        s
    }
}

/// Trailing moving average over [`SMOOTHING`] points.
fn moving_average(pts: &[(f64, f64)]) -> Vec<(f64, f64)> {
    (0..pts.len())
        .map(|i| {
            let win = &pts[i.saturating_sub(SMOOTHING - 1)..=i];
            (
                pts[i].0,
                win.iter().map(|p| p.1).sum::<f64>() / win.len() as f64,
            )
        })
        .collect()
}

/// Draws `series` (positive values; raw light, moving average dark) into an SVG file.
///
/// # Errors
/// Drawing or writing errors.
pub fn plot_series(series: &[Series], svg: &Path, title: &str) -> Result<()> {
    let draw_err = |e: String| OccTrainError::Io {
        path: svg.to_path_buf(),
        source: std::io::Error::other(e),
    };
    let all = || series.iter().flat_map(|s| s.1.iter());
    let (x_lo, x_hi) = all().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
        (lo.min(p.0), hi.max(p.0))
    });
    let (y_lo, y_hi) = all().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
        (lo.min(p.1), hi.max(p.1))
    });
    let (x_lo, x_hi) = if !(x_lo.is_finite() && x_hi.is_finite()) {
        (0.0, 1.0)
    } else if x_hi > x_lo {
        (x_lo, x_hi)
    } else {
        (x_lo - 1.0, x_lo + 1.0)
    };
    // values are positive (the log axis); a flat or empty set still gets a decade around it
    let (y_lo, y_hi) = if !(y_lo.is_finite() && y_hi.is_finite() && y_lo > 0.0) {
        (0.1, 10.0)
    } else if y_hi > y_lo {
        (y_lo * 0.8, y_hi * 1.25)
    } else {
        (y_lo * 0.5, y_lo * 2.0)
    };
    if let Some(parent) = svg.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| OccTrainError::io(parent, e))?;
    }
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, (W, H)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw_err(e.to_string()))?;
        let root = root
            .titled(title, ("sans-serif", 20))
            .map_err(|e| draw_err(e.to_string()))?;
        let (plot_area, legend_area) = root.split_horizontally((W - LEGEND_W) as i32);
        let mut chart = ChartBuilder::on(&plot_area)
            .margin(12)
            .x_label_area_size(42)
            .y_label_area_size(72)
            .build_cartesian_2d(x_lo..x_hi, (y_lo..y_hi).log_scale())
            .map_err(|e| draw_err(e.to_string()))?;
        chart
            .configure_mesh()
            .x_desc("optimizer step")
            .y_desc("loss (log scale)")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_label_formatter(&|y| tick_label(*y))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| draw_err(e.to_string()))?;
        for (i, (label, pts, c)) in series.iter().enumerate() {
            let dark = RGBColor(c[0], c[1], c[2]);
            let light = RGBColor(
                255 - (255 - c[0]) / 3,
                255 - (255 - c[1]) / 3,
                255 - (255 - c[2]) / 3,
            );
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), light))
                .map_err(|e| draw_err(e.to_string()))?;
            chart
                .draw_series(LineSeries::new(moving_average(pts), dark.stroke_width(2)))
                .map_err(|e| draw_err(e.to_string()))?;
            // the legend, one row per series, in its own panel
            let y = 24 + 22 * i as i32;
            legend_area
                .draw(&PathElement::new(
                    vec![(8, y), (36, y)],
                    dark.stroke_width(2),
                ))
                .map_err(|e| draw_err(e.to_string()))?;
            legend_area
                .draw(&Text::new(
                    format!("{label} ({SMOOTHING}-step mean)"),
                    (42, y - 7),
                    ("sans-serif", 13),
                ))
                .map_err(|e| draw_err(e.to_string()))?;
        }
        root.present().map_err(|e| draw_err(e.to_string()))?;
    }
    occ_data::atomic::write_atomic(svg, text.as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_an_svg_with_axes_legend_and_title() {
        let dir = tempfile::tempdir().expect("tempdir");
        let m = dir.path().join("metrics.jsonl");
        let lines: String = (1..=30)
            .map(|s| {
                format!(
                    "{{\"step\":{s},\"loss\":{},\"loss_occ\":1.0,\"loss_fsa\":0.0}}\n",
                    5.0 / f64::from(s)
                )
            })
            .collect();
        std::fs::write(&m, lines).expect("write");
        let svg = dir.path().join("loss.svg");
        plot_metrics(&m, &svg, "stage 1 loss").expect("plot");
        let text = std::fs::read_to_string(&svg).expect("svg");
        assert!(text.starts_with("<svg"), "{}", &text[..40.min(text.len())]);
        for needle in [
            "stage 1 loss",
            "optimizer step",
            "loss (log scale)",
            "total (20-step mean)",
            "occupancy CE (20-step mean)",
        ] {
            assert!(text.contains(needle), "missing {needle:?}");
        }
        // the all-zero alignment term is left out of the legend
        assert!(!text.contains("alignment"));
        // the total curve is drawn in its colour
        assert!(text.contains("#000000"));
        assert!(text.contains("#1E5ADC"), "occupancy colour");
    }

    #[test]
    fn tick_labels_are_short_decimals() {
        assert_eq!(tick_label(0.7000000000000001), "0.7");
        assert_eq!(tick_label(0.30000000000000004), "0.3");
        assert_eq!(tick_label(0.05), "0.05");
        assert_eq!(tick_label(1.0), "1");
        assert_eq!(tick_label(20.0), "20");
        assert_eq!(tick_label(1000.0), "1000");
        assert_eq!(tick_label(0.00123456), "0.00123");
    }

    #[test]
    fn step_ticks_are_integers() {
        let dir = tempfile::tempdir().expect("tempdir");
        let m = dir.path().join("metrics.jsonl");
        let lines: String = (1..=300)
            .map(|s| format!("{{\"step\":{s},\"loss\":{}}}\n", 0.3 + 1.0 / f64::from(s)))
            .collect();
        std::fs::write(&m, lines).expect("write");
        let svg = dir.path().join("loss.svg");
        plot_metrics(&m, &svg, "t").expect("plot");
        let text = std::fs::read_to_string(&svg).expect("svg");
        assert!(!text.contains(".0<"), "a step tick with a decimal point");
        assert!(!text.contains("0000000"), "float noise in a tick label");
    }

    #[test]
    fn empty_metrics_still_give_a_plot() {
        let dir = tempfile::tempdir().expect("tempdir");
        let m = dir.path().join("metrics.jsonl");
        std::fs::write(&m, "").expect("write");
        let svg = dir.path().join("loss.svg");
        plot_metrics(&m, &svg, "empty").expect("plot");
        assert!(
            std::fs::read_to_string(&svg)
                .expect("svg")
                .contains("empty")
        );
    }
}
