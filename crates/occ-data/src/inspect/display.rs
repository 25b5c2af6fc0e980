//! The text summary of `forecastocc inspect`: the `Display` impls of the reports, with aligned
//! tables, class histograms and the inconsistencies grouped by kind.

use std::collections::BTreeMap;
use std::fmt::{self, Write as _};

use super::report::{
    ClassCount, DatasetReport, Inconsistency, InconsistencyKind, KittiReport, KittiSplitCounts,
    NuScenesReport, NuScenesVersionReport,
};

/// Inconsistencies of one kind that the text summary lists before eliding the rest.
const MAX_LISTED_PER_KIND: usize = 20;
/// Scenes listed one by one in the text summary (a trainval release has 850).
const MAX_LISTED_SCENES: usize = 20;

impl fmt::Display for Inconsistency {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

/// `1234567` -> `1,234,567`.
fn thousands(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::with_capacity(digits.len() + digits.len() / 3);
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

fn n(count: usize) -> String {
    thousands(count as u64)
}

/// Writes an aligned table; `align` holds one `l` (left) or `r` (right) per column.
fn table(
    f: &mut fmt::Formatter<'_>,
    align: &str,
    header: &[&str],
    rows: &[Vec<String>],
) -> fmt::Result {
    let mut widths: Vec<usize> = header.iter().map(|h| h.chars().count()).collect();
    for row in rows {
        for (w, cell) in widths.iter_mut().zip(row) {
            *w = (*w).max(cell.chars().count());
        }
    }
    let header: Vec<String> = header.iter().map(|h| (*h).to_owned()).collect();
    for row in std::iter::once(&header).chain(rows) {
        let mut line = String::from("    ");
        for (i, ((cell, &w), a)) in row.iter().zip(&widths).zip(align.chars()).enumerate() {
            let sep = if i == 0 { "" } else { "  " };
            if a == 'l' {
                let _ = write!(line, "{sep}{cell:<w$}");
            } else {
                let _ = write!(line, "{sep}{cell:>w$}");
            }
        }
        writeln!(f, "{}", line.trim_end())?;
    }
    Ok(())
}

fn histogram_table(
    f: &mut fmt::Formatter<'_>,
    classes: &[ClassCount],
    extra: &[(&str, u64, f64)],
) -> fmt::Result {
    let mut rows: Vec<Vec<String>> = classes
        .iter()
        .map(|c| {
            vec![
                c.id.to_string(),
                c.name.to_owned(),
                thousands(c.voxels),
                format!("{:.3}%", c.percent),
            ]
        })
        .collect();
    for &(name, voxels, pct) in extra {
        rows.push(vec![
            String::new(),
            name.to_owned(),
            thousands(voxels),
            format!("{pct:.3}%"),
        ]);
    }
    table(f, "rlrr", &["id", "class", "voxels", "share"], &rows)
}

fn inconsistency_list(
    f: &mut fmt::Formatter<'_>,
    title: &str,
    issues: &[Inconsistency],
) -> fmt::Result {
    if issues.is_empty() {
        return writeln!(f, "{title}: no inconsistencies found");
    }
    let plural = if issues.len() == 1 { "y" } else { "ies" };
    writeln!(f, "{title}: {} inconsistenc{plural}", n(issues.len()))?;
    let mut by_kind: BTreeMap<InconsistencyKind, Vec<&Inconsistency>> = BTreeMap::new();
    for issue in issues {
        by_kind.entry(issue.kind).or_default().push(issue);
    }
    for (kind, list) in by_kind {
        writeln!(f, "  {} ({}):", kind.label(), n(list.len()))?;
        for issue in list.iter().take(MAX_LISTED_PER_KIND) {
            writeln!(f, "    - {issue}")?;
        }
        if list.len() > MAX_LISTED_PER_KIND {
            writeln!(
                f,
                "    ... and {} more (see --json for all)",
                n(list.len() - MAX_LISTED_PER_KIND)
            )?;
        }
    }
    Ok(())
}

impl fmt::Display for DatasetReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DatasetReport::NuScenes(r) => r.fmt(f),
            DatasetReport::SemanticKitti(r) => r.fmt(f),
        }
    }
}

impl fmt::Display for NuScenesReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let names: Vec<&str> = self.versions.iter().map(|v| v.version.as_str()).collect();
        writeln!(
            f,
            "nuScenes dataroot {} ({})",
            self.dataroot.display(),
            names.join(", ")
        )?;
        for v in &self.versions {
            writeln!(f)?;
            v.fmt_summary(f)?;
        }
        for v in &self.versions {
            writeln!(f)?;
            inconsistency_list(f, &v.version, &v.inconsistencies)?;
        }
        Ok(())
    }
}

impl NuScenesVersionReport {
    fn fmt_summary(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{}", self.version)?;
        writeln!(
            f,
            "  {} scenes, {} keyframes, {} official windows, {} sample_data",
            n(self.scenes.len()),
            n(self.keyframes),
            n(self.windows),
            n(self.sample_data)
        )?;
        let mut rows: Vec<Vec<String>> = self
            .splits
            .iter()
            .map(|s| {
                vec![
                    s.split.to_owned(),
                    n(s.scenes),
                    n(s.keyframes),
                    n(s.windows),
                ]
            })
            .collect();
        rows.push(vec![
            "total".to_owned(),
            n(self.scenes.len()),
            n(self.keyframes),
            n(self.windows),
        ]);
        table(
            f,
            "lrrr",
            &["split", "scenes", "keyframes", "windows"],
            &rows,
        )?;

        if self.scenes.len() <= MAX_LISTED_SCENES {
            writeln!(f, "  scenes:")?;
            let rows: Vec<Vec<String>> = self
                .scenes
                .iter()
                .map(|s| vec![s.name.clone(), s.split.to_owned(), n(s.keyframes)])
                .collect();
            table(f, "llr", &["scene", "split", "keyframes"], &rows)?;
        }

        writeln!(f, "  sample_data per channel:")?;
        let mut rows: Vec<Vec<String>> = self
            .channels
            .iter()
            .map(|c| vec![c.channel.clone(), n(c.keyframes), n(c.sweeps)])
            .collect();
        rows.push(vec![
            "total".to_owned(),
            n(self.channels.iter().map(|c| c.keyframes).sum()),
            n(self.channels.iter().map(|c| c.sweeps).sum()),
        ]);
        table(f, "lrr", &["channel", "keyframes", "sweeps"], &rows)?;
        writeln!(
            f,
            "  LiDAR: {} points in {} files",
            thousands(self.lidar_points),
            n(self.lidar_files)
        )?;

        let o = &self.occ3d;
        writeln!(
            f,
            "  Occ3D labels.npz: {} found ({} unreadable), {} missing",
            n(o.found),
            n(o.unreadable),
            n(o.missing)
        )?;
        if o.voxels > 0 {
            writeln!(
                f,
                "  semantics over {} readable files ({} voxels):",
                n(o.found - o.unreadable),
                thousands(o.voxels)
            )?;
            histogram_table(f, &o.histogram, &[])?;
            writeln!(
                f,
                "  mask_lidar set on {:.3}% of voxels, mask_camera on {:.3}% \
                 ({} camera voxels outside mask_lidar)",
                100.0 * o.mask_lidar_fraction,
                100.0 * o.mask_camera_fraction,
                thousands(o.camera_outside_lidar_voxels)
            )?;
        }
        Ok(())
    }
}

impl fmt::Display for KittiReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "SemanticKITTI root {}", self.root.display())?;
        writeln!(f, "  {} sequences", n(self.sequences.len()))?;
        let mut rows: Vec<Vec<String>> = self
            .splits
            .iter()
            .map(|s| {
                vec![
                    s.split.to_owned(),
                    n(s.sequences),
                    n(s.frames),
                    n(s.labelled_frames),
                    n(s.samples),
                ]
            })
            .collect();
        let sum = |g: fn(&KittiSplitCounts) -> usize| n(self.splits.iter().map(g).sum());
        rows.push(vec![
            "total".to_owned(),
            sum(|s| s.sequences),
            sum(|s| s.frames),
            sum(|s| s.labelled_frames),
            sum(|s| s.samples),
        ]);
        table(
            f,
            "lrrrr",
            &["split", "sequences", "frames", "labelled", "samples"],
            &rows,
        )?;

        writeln!(f, "  sequences:")?;
        let opt = |v: Option<usize>| v.map_or_else(|| "-".to_owned(), n);
        let rows: Vec<Vec<String>> = self
            .sequences
            .iter()
            .map(|s| {
                let sizes: Vec<String> = s
                    .image_sizes
                    .iter()
                    .map(|z| format!("{}x{} ({})", z.width, z.height, n(z.images)))
                    .collect();
                vec![
                    s.name.clone(),
                    s.split.to_owned(),
                    n(s.frames),
                    n(s.labelled_frames),
                    n(s.samples),
                    opt(s.poses),
                    opt(s.times),
                    opt(s.velodyne_scans),
                    if sizes.is_empty() {
                        "-".to_owned()
                    } else {
                        sizes.join(", ")
                    },
                ]
            })
            .collect();
        table(
            f,
            "llrrrrrrl",
            &[
                "seq",
                "split",
                "frames",
                "labelled",
                "samples",
                "poses",
                "times",
                "scans",
                "image sizes",
            ],
            &rows,
        )?;

        if self.voxels > 0 {
            writeln!(
                f,
                "  SSC classes over {} labelled frames ({} voxels):",
                n(self.histogram_frames),
                thousands(self.voxels)
            )?;
            histogram_table(
                f,
                &self.histogram,
                &[
                    ("ignore (255)", self.ignore_voxels, self.ignore_percent),
                    ("invalid", self.invalid_voxels, self.invalid_percent),
                ],
            )?;
        }
        writeln!(f)?;
        inconsistency_list(f, "SemanticKITTI", &self.inconsistencies)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thousands_separators() {
        assert_eq!(thousands(0), "0");
        assert_eq!(thousands(999), "999");
        assert_eq!(thousands(1000), "1,000");
        assert_eq!(thousands(12_345_678), "12,345,678");
    }
}
