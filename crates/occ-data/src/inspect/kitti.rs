//! SemanticKITTI checks of [`inspect`](super::inspect): per sequence the `image_2/` images,
//! `poses.txt` / `times.txt`, `calib.txt` and `voxels/` files, the official split, and the SSC
//! histogram of every readable `.label` (data-formats.md §3.1).

use std::collections::{BTreeMap, BTreeSet};
use std::io::ErrorKind;
use std::path::Path;

use occ_core::classes::{
    KITTI_CLASS_NAMES, KITTI_IGNORE, KITTI_LEARNING_MAP, KITTI_NUM_CLASSES, kitti_ssc_lut,
};
use rayon::prelude::*;

use super::report::{
    ImageSizeCount, Inconsistency, InconsistencyKind, KittiReport, KittiSequenceReport,
    KittiSplitCounts, histogram, percent,
};
use crate::camera_input::decode_image;
use crate::error::error_chain;
use crate::kitti::velodyne::read_velodyne;
use crate::kitti::{
    KITTI_NUM_VOXELS, KittiCalib, KittiLayout, KittiSplit, LABEL_FILE_BYTES, PACKED_FILE_BYTES,
    VoxelFile, frame_name, kitti_samples, read_bits, read_label, read_poses, read_times,
    sequence_name,
};
use crate::{OccDataError, Result};

fn kitti_split_name(split: Option<KittiSplit>) -> &'static str {
    match split {
        Some(KittiSplit::Train) => "train",
        Some(KittiSplit::Val) => "val",
        Some(KittiSplit::Test) => "test",
        None => "none",
    }
}

/// The frames with a six-digit `<FFFFFF>.<ext>` file in `dir`, ascending.
fn list_frames(dir: &Path, ext: &str) -> std::io::Result<Vec<u32>> {
    let mut frames = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let name = entry?.file_name();
        let Some(stem) = name
            .to_str()
            .and_then(|n| n.strip_suffix(ext))
            .and_then(|n| n.strip_suffix('.'))
        else {
            continue;
        };
        if stem.len() == 6
            && stem.bytes().all(|b| b.is_ascii_digit())
            && let Ok(frame) = stem.parse()
        {
            frames.push(frame);
        }
    }
    frames.sort_unstable();
    Ok(frames)
}

fn list_sequences(layout: &KittiLayout) -> Result<Vec<u32>> {
    let dir = layout.root().join("sequences");
    let entries = std::fs::read_dir(&dir).map_err(|e| OccDataError::io(&dir, e))?;
    let mut sequences = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| OccDataError::io(&dir, e))?;
        let name = entry.file_name();
        let Some(name) = name.to_str() else { continue };
        match name.parse::<u32>() {
            Ok(sequence) if entry.path().is_dir() && sequence_name(sequence) == name => {
                sequences.push(sequence);
            }
            _ => log::debug!("skipping {}: not a sequence folder", entry.path().display()),
        }
    }
    sequences.sort_unstable();
    Ok(sequences)
}

/// A labelled frame whose `.label` (and `.invalid`, if present) the histogram reads.
#[derive(Debug, Clone, Copy)]
struct LabelJob {
    sequence: u32,
    frame: u32,
    has_invalid: bool,
}

#[derive(Default)]
struct FrameStats {
    classes: [u64; KITTI_NUM_CLASSES],
    ignore: u64,
    invalid: u64,
    unknown: BTreeMap<u16, u64>,
}

pub(super) fn inspect_kitti(layout: &KittiLayout) -> Result<KittiReport> {
    let sequences = list_sequences(layout)?;
    log::info!(
        "inspecting {} SemanticKITTI sequences in {}",
        sequences.len(),
        layout.root().display()
    );
    let mut issues = Vec::new();
    let mut jobs = Vec::new();
    let reports: Vec<KittiSequenceReport> = sequences
        .iter()
        .map(|&s| inspect_sequence(layout, s, &mut issues, &mut jobs))
        .collect();

    let mut splits = Vec::new();
    for split in [
        Some(KittiSplit::Train),
        Some(KittiSplit::Val),
        Some(KittiSplit::Test),
        None,
    ] {
        let name = kitti_split_name(split);
        let of_split: Vec<_> = reports.iter().filter(|r| r.split == name).collect();
        if split.is_none() && of_split.is_empty() {
            continue;
        }
        splits.push(KittiSplitCounts {
            split: name,
            sequences: of_split.len(),
            frames: of_split.iter().map(|r| r.frames).sum(),
            labelled_frames: of_split.iter().map(|r| r.labelled_frames).sum(),
            samples: of_split.iter().map(|r| r.samples).sum(),
        });
    }

    log::info!("reading {} labelled frames", jobs.len());
    let lut = kitti_ssc_lut();
    let mut known = vec![false; usize::from(u16::MAX) + 1];
    for (raw, _) in KITTI_LEARNING_MAP {
        known[usize::from(raw)] = true;
    }
    let outcomes: Vec<_> = jobs
        .par_iter()
        .map(|job| frame_stats(layout, *job, &lut, &known))
        .collect();
    let mut total = FrameStats::default();
    let mut frames_read = 0usize;
    for (job, outcome) in jobs.iter().zip(outcomes) {
        let stats = match outcome {
            Ok(stats) => stats,
            Err(issue) => {
                issues.push(issue);
                continue;
            }
        };
        frames_read += 1;
        for (t, n) in total.classes.iter_mut().zip(stats.classes) {
            *t += n;
        }
        total.ignore += stats.ignore;
        total.invalid += stats.invalid;
        if !stats.unknown.is_empty() {
            let ids: Vec<String> = stats
                .unknown
                .iter()
                .map(|(raw, n)| format!("{raw} ({n} voxels)"))
                .collect();
            issues.push(Inconsistency::new(
                InconsistencyKind::UnknownRawId,
                format!(
                    "raw ids not in learning_map (read as ignore): {}: {}",
                    ids.join(", "),
                    layout
                        .voxel_path(job.sequence, job.frame, VoxelFile::Label)
                        .display()
                ),
            ));
        }
    }
    let voxels = frames_read as u64 * KITTI_NUM_VOXELS as u64;
    Ok(KittiReport {
        root: layout.root().to_path_buf(),
        sequences: reports,
        splits,
        histogram_frames: frames_read,
        voxels,
        histogram: histogram(&total.classes, &KITTI_CLASS_NAMES, voxels),
        ignore_voxels: total.ignore,
        ignore_percent: percent(total.ignore, voxels),
        invalid_voxels: total.invalid,
        invalid_percent: percent(total.invalid, voxels),
        inconsistencies: issues,
    })
}

fn frame_stats(
    layout: &KittiLayout,
    job: LabelJob,
    lut: &[u8],
    known: &[bool],
) -> std::result::Result<FrameStats, Inconsistency> {
    let unreadable = |e: OccDataError| {
        Inconsistency::new(
            InconsistencyKind::UnreadableFile,
            format!("unreadable voxel file: {}", error_chain(&e)),
        )
    };
    let raw = read_label(layout.voxel_path(job.sequence, job.frame, VoxelFile::Label))
        .map_err(unreadable)?;
    let invalid = if job.has_invalid {
        Some(
            read_bits(layout.voxel_path(job.sequence, job.frame, VoxelFile::Invalid))
                .map_err(unreadable)?,
        )
    } else {
        None
    };
    let mut stats = FrameStats::default();
    for (i, &r) in raw.iter().enumerate() {
        if !known.get(usize::from(r)).copied().unwrap_or(false) {
            *stats.unknown.entry(r).or_default() += 1;
        }
        if invalid.as_ref().and_then(|v| v.get(i)).copied() == Some(true) {
            stats.invalid += 1;
            continue;
        }
        let class = lut.get(usize::from(r)).copied().unwrap_or(KITTI_IGNORE);
        match stats.classes.get_mut(usize::from(class)) {
            Some(c) => *c += 1,
            None => stats.ignore += 1,
        }
    }
    Ok(stats)
}

/// Reads a per-frame text file and compares its entry count with the images of the sequence.
fn check_frame_file(
    what: &str,
    path: &Path,
    read: impl Fn(&Path) -> Result<usize>,
    images: Option<usize>,
    issues: &mut Vec<Inconsistency>,
) -> Option<usize> {
    if !path.is_file() {
        issues.push(Inconsistency::new(
            InconsistencyKind::MissingFile,
            format!("{what} is missing: {}", path.display()),
        ));
        return None;
    }
    match read(path) {
        Err(e) => {
            issues.push(Inconsistency::new(
                InconsistencyKind::UnreadableFile,
                format!("unreadable {what}: {}", error_chain(&e)),
            ));
            None
        }
        Ok(lines) => {
            if let Some(images) = images
                && images != lines
            {
                issues.push(Inconsistency::new(
                    InconsistencyKind::FrameCount,
                    format!(
                        "{what} has {lines} lines but image_2/ has {images} PNG images: {}",
                        path.display()
                    ),
                ));
            }
            Some(lines)
        }
    }
}

fn inspect_sequence(
    layout: &KittiLayout,
    sequence: u32,
    issues: &mut Vec<Inconsistency>,
    jobs: &mut Vec<LabelJob>,
) -> KittiSequenceReport {
    let name = sequence_name(sequence);
    let split = KittiSplit::of_sequence(sequence);
    let labelled_split = matches!(split, Some(KittiSplit::Train | KittiSplit::Val));
    log::info!("sequence {name} ({})", kitti_split_name(split));

    // image_2/: frames and sizes.
    let image_dir = layout.sequence_dir(sequence).join("image_2");
    let images = match list_frames(&image_dir, "png") {
        Ok(frames) => Some(frames),
        Err(e) => {
            let kind = if e.kind() == ErrorKind::NotFound {
                InconsistencyKind::MissingFile
            } else {
                InconsistencyKind::UnreadableFile
            };
            issues.push(Inconsistency::new(
                kind,
                format!(
                    "sequence {name} has no readable image_2/ folder ({e}): {}",
                    image_dir.display()
                ),
            ));
            None
        }
    };
    let frames = images.clone().unwrap_or_default();
    let dims: Vec<_> = frames
        .par_iter()
        .map(|&f| {
            let path = layout.image_path(sequence, f);
            // The whole image, not only its header (see check_camera_file).
            (f, decode_image(&path).map(|img| img.dimensions()))
        })
        .collect();
    let mut sizes: BTreeMap<(u32, u32), (usize, u32)> = BTreeMap::new();
    for (frame, dim) in dims {
        match dim {
            Ok(size) => sizes.entry(size).or_insert((0, frame)).0 += 1,
            Err(e) => issues.push(Inconsistency::new(
                InconsistencyKind::UnreadableFile,
                format!("image is unusable: {}", error_chain(&e)),
            )),
        }
    }
    if sizes.len() > 1 {
        let mut parts = Vec::new();
        for (&(w, h), &(n, first)) in &sizes {
            let mut part = format!("{w}x{h} ({n} images, first {})", frame_name(first));
            if n == 1 {
                part = format!("{w}x{h} (1 image, {})", frame_name(first));
            }
            parts.push(part);
        }
        issues.push(Inconsistency::new(
            InconsistencyKind::ImageSize,
            format!(
                "images of sequence {name} differ in size: {}: {}",
                parts.join(", "),
                image_dir.display()
            ),
        ));
    }
    let image_count = images.as_ref().map(Vec::len);

    // poses.txt, times.txt (their issues listed after the missing images they may point to).
    let mut frame_issues = Vec::new();
    let poses = check_frame_file(
        "poses.txt",
        &layout.poses_path(sequence),
        |p| read_poses(p).map(|v| v.len()),
        image_count,
        &mut frame_issues,
    );
    let times = check_frame_file(
        "times.txt",
        &layout.times_path(sequence),
        |p| read_times(p).map(|v| v.len()),
        image_count,
        &mut frame_issues,
    );
    // A frame that poses.txt / times.txt list but image_2/ lacks is named, not only counted.
    if let Some(images) = &images {
        let listed = poses.max(times).unwrap_or(0);
        let present: BTreeSet<u32> = images.iter().copied().collect();
        let missing: Vec<u32> = (0..listed as u32)
            .filter(|f| !present.contains(f))
            .collect();
        if let Some(&first) = missing.first() {
            let more = match missing.len() {
                1 => String::new(),
                n => format!(" (and {} more)", n - 1),
            };
            issues.push(Inconsistency::new(
                InconsistencyKind::MissingFile,
                format!(
                    "image of frame {} is missing{more}: {}",
                    frame_name(first),
                    layout.image_path(sequence, first).display()
                ),
            ));
        }
    }
    issues.append(&mut frame_issues);

    // calib.txt, when present: parsed (finite values, sane intrinsics, rigid Tr) as training
    // reads it. (Inspection does not need it, so a missing one is left to training to report.)
    let calib_path = layout.calib_path(sequence);
    if calib_path.is_file()
        && let Err(e) = KittiCalib::read(&calib_path)
    {
        issues.push(Inconsistency::new(
            InconsistencyKind::UnreadableFile,
            format!("unreadable calib.txt: {}", error_chain(&e)),
        ));
    }

    // voxels/.
    let voxels_dir = layout.voxels_dir(sequence);
    let mut with: BTreeMap<&'static str, BTreeSet<u32>> = BTreeMap::new();
    if voxels_dir.is_dir() {
        for file in VoxelFile::ALL {
            match layout.frames_with(sequence, file) {
                Ok(frames) => {
                    with.insert(file.extension(), frames.into_iter().collect());
                }
                Err(e) => issues.push(Inconsistency::new(
                    InconsistencyKind::UnreadableFile,
                    format!("cannot list voxels/: {}", error_chain(&e)),
                )),
            }
        }
    } else if labelled_split {
        issues.push(Inconsistency::new(
            InconsistencyKind::MissingFile,
            format!(
                "sequence {name} ({}) has no voxels/ folder: {}",
                kitti_split_name(split),
                voxels_dir.display()
            ),
        ));
    }
    let no_frames = BTreeSet::new();
    let frames_of = |file: VoxelFile| with.get(file.extension()).unwrap_or(&no_frames);
    // every voxel file present must be of the grid's size (the readers refuse others)
    for file in VoxelFile::ALL {
        let expected = match file {
            VoxelFile::Label => LABEL_FILE_BYTES,
            VoxelFile::Bin | VoxelFile::Invalid | VoxelFile::Occluded => PACKED_FILE_BYTES,
        } as u64;
        for &frame in frames_of(file) {
            let path = layout.voxel_path(sequence, frame, file);
            match std::fs::metadata(&path) {
                Ok(m) if m.len() == expected => {}
                Ok(m) => issues.push(Inconsistency::new(
                    InconsistencyKind::VoxelFileSize,
                    format!(
                        "frame {} of sequence {name}: .{} file has {} bytes, expected {expected} \
                         (the 256x256x32 grid): {}",
                        frame_name(frame),
                        file.extension(),
                        m.len(),
                        path.display()
                    ),
                )),
                Err(e) => issues.push(Inconsistency::new(
                    InconsistencyKind::UnreadableFile,
                    format!("{}: {e}", path.display()),
                )),
            }
        }
    }
    let labelled: Vec<u32> = frames_of(VoxelFile::Label).iter().copied().collect();
    if labelled_split {
        let all: BTreeSet<u32> = with.values().flatten().copied().collect();
        for &frame in &all {
            for file in VoxelFile::ALL {
                if !frames_of(file).contains(&frame) {
                    issues.push(Inconsistency::new(
                        InconsistencyKind::MissingVoxelFile,
                        format!(
                            "labelled frame {} of sequence {name} lacks its .{} file: {}",
                            frame_name(frame),
                            file.extension(),
                            layout.voxel_path(sequence, frame, file).display()
                        ),
                    ));
                }
            }
        }
    }
    // velodyne/: the scans of the labelled frames (LiDAR depth targets), when the folder exists.
    let velodyne_dir = layout.sequence_dir(sequence).join("velodyne");
    let velodyne_scans = velodyne_dir.is_dir().then(|| {
        let results: Vec<(u32, Result<usize>)> = labelled
            .par_iter()
            .map(|&f| {
                let path = layout.velodyne_path(sequence, f);
                (f, read_velodyne(&path).map(|p| p.len()))
            })
            .collect();
        let mut readable = 0;
        for (frame, r) in results {
            match r {
                Ok(_) => readable += 1,
                Err(OccDataError::Io { source, .. }) if source.kind() == ErrorKind::NotFound => {
                    issues.push(Inconsistency::new(
                        InconsistencyKind::MissingFile,
                        format!(
                            "labelled frame {} of sequence {name} has no velodyne scan: {}",
                            frame_name(frame),
                            layout.velodyne_path(sequence, frame).display()
                        ),
                    ))
                }
                Err(e) => issues.push(Inconsistency::new(
                    InconsistencyKind::UnreadableFile,
                    format!("velodyne scan is unusable: {}", error_chain(&e)),
                )),
            }
        }
        readable
    });
    let invalid = frames_of(VoxelFile::Invalid);
    jobs.extend(labelled.iter().map(|&frame| LabelJob {
        sequence,
        frame,
        has_invalid: invalid.contains(&frame),
    }));

    KittiSequenceReport {
        sequence,
        name,
        split: kitti_split_name(split),
        frames: frames.len(),
        labelled_frames: labelled.len(),
        samples: kitti_samples(sequence, &labelled).len(),
        poses,
        times,
        velodyne_scans,
        image_sizes: sizes
            .iter()
            .map(|(&(width, height), &(images, _))| ImageSizeCount {
                width,
                height,
                images,
            })
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::inspect::tests::{kinds, messages_of, write_images, write_pose_files};
    use crate::inspect::{DatasetReport, inspect};
    use crate::kitti::VoxelFrame;
    use image::RgbImage;

    /// A labelled frame: raw 40 (road) on voxels 0..100, raw 1 (outlier -> ignore) on
    /// 100..110, `extra_raw` on 110..113, invalid on 200..250.
    fn voxel_frame(extra_raw: u16) -> VoxelFrame {
        let mut labels = vec![0u16; KITTI_NUM_VOXELS];
        labels[..100].fill(40);
        labels[100..110].fill(1);
        labels[110..113].fill(extra_raw);
        let mut invalid = vec![false; KITTI_NUM_VOXELS];
        invalid[200..250].fill(true);
        VoxelFrame {
            occupancy: vec![false; KITTI_NUM_VOXELS],
            labels: Some(labels),
            invalid: Some(invalid),
            occluded: Some(vec![false; KITTI_NUM_VOXELS]),
        }
    }

    #[test]
    fn inspect_kitti_counts_and_inconsistencies() {
        let dir = tempfile::tempdir().expect("tempdir");
        // The MonoScene form: <root>/dataset/sequences.
        let layout = KittiLayout::new(dir.path().join("dataset"));

        // 08 (val): 31 frames, labels every 5th up to 30 -> one sample (frame 0); consistent.
        write_images(&layout, 8, 31, (8, 4));
        write_pose_files(&layout, 8, 31, 31);
        for f in (0..=30).step_by(5) {
            voxel_frame(10)
                .write(layout.voxels_dir(8), f)
                .expect("voxels");
        }
        // 00 (train): 11 frames, one of another size, poses.txt one line short; frame 5 lacks
        // .invalid, frame 10 holds the unknown raw id 7.
        write_images(&layout, 0, 11, (8, 4));
        RgbImage::new(9, 4)
            .save(layout.image_path(0, 7))
            .expect("png");
        write_pose_files(&layout, 0, 10, 11);
        voxel_frame(10)
            .write(layout.voxels_dir(0), 0)
            .expect("voxels");
        voxel_frame(10)
            .write(layout.voxels_dir(0), 5)
            .expect("voxels");
        std::fs::remove_file(layout.voxel_path(0, 5, VoxelFile::Invalid)).expect("rm");
        voxel_frame(7)
            .write(layout.voxels_dir(0), 10)
            .expect("voxels");
        // 11 (test): images and .bin only, which is what the test split has.
        write_images(&layout, 11, 3, (8, 4));
        write_pose_files(&layout, 11, 3, 3);
        std::fs::create_dir_all(layout.voxels_dir(11)).expect("mkdir");
        crate::kitti::write_bits(
            layout.voxel_path(11, 0, VoxelFile::Bin),
            &vec![false; KITTI_NUM_VOXELS],
        )
        .expect("bin");
        // ... and a .bin of the wrong size
        let short_bin = layout.voxel_path(11, 1, VoxelFile::Bin);
        std::fs::write(&short_bin, [0u8; 1000]).expect("short bin");
        // Not a sequence folder.
        std::fs::create_dir_all(layout.root().join("sequences/notes")).expect("mkdir");

        let report = inspect(dir.path()).expect("inspect");
        let DatasetReport::SemanticKitti(k) = &report else {
            panic!("not KITTI: {report:?}");
        };
        assert_eq!(k.root, layout.root());
        let seqs: Vec<_> = k
            .sequences
            .iter()
            .map(|s| {
                (
                    s.name.as_str(),
                    s.split,
                    s.frames,
                    s.labelled_frames,
                    s.samples,
                )
            })
            .collect();
        assert_eq!(
            seqs,
            [
                ("00", "train", 11, 3, 0),
                ("08", "val", 31, 7, 1),
                ("11", "test", 3, 0, 0)
            ]
        );
        let splits: Vec<_> = k
            .splits
            .iter()
            .map(|s| (s.split, s.sequences, s.frames, s.labelled_frames, s.samples))
            .collect();
        assert_eq!(
            splits,
            [
                ("train", 1, 11, 3, 0),
                ("val", 1, 31, 7, 1),
                ("test", 1, 3, 0, 0)
            ]
        );
        assert_eq!(
            (k.sequences[0].poses, k.sequences[0].times),
            (Some(10), Some(11))
        );

        // Histogram over 10 frames; frame 00/000005 has no .invalid so its 50 voxels are
        // plain empty voxels.
        assert_eq!(k.histogram_frames, 10);
        assert_eq!(k.voxels, 10 * KITTI_NUM_VOXELS as u64);
        assert_eq!(k.histogram[9].name, "road");
        assert_eq!(k.histogram[9].voxels, 1000);
        assert_eq!(k.histogram[1].voxels, 9 * 3, "raw 10 -> car");
        assert_eq!(k.ignore_voxels, 10 * 10 + 3, "raw 1 and unknown raw 7");
        assert_eq!(k.invalid_voxels, 9 * 50);
        let counted: u64 =
            k.histogram.iter().map(|c| c.voxels).sum::<u64>() + k.ignore_voxels + k.invalid_voxels;
        assert_eq!(counted, k.voxels);

        use InconsistencyKind::*;
        let lacking = messages_of(&report, MissingVoxelFile);
        let invalid_path = layout.voxel_path(0, 5, VoxelFile::Invalid);
        assert_eq!(
            lacking,
            [format!(
                "labelled frame 000005 of sequence 00 lacks its .invalid file: {}",
                invalid_path.display()
            )]
        );
        let unknown = messages_of(&report, UnknownRawId);
        assert_eq!(unknown.len(), 1);
        assert!(unknown[0].contains("7 (3 voxels)"), "{unknown:?}");
        assert!(unknown[0].ends_with("000010.label"), "{unknown:?}");
        let counts = messages_of(&report, FrameCount);
        assert_eq!(counts.len(), 1, "{counts:?}");
        assert!(counts[0].starts_with("poses.txt has 10 lines but image_2/ has 11"));
        let sizes = messages_of(&report, ImageSize);
        assert_eq!(sizes.len(), 1);
        assert!(sizes[0].contains("sequence 00") && sizes[0].contains("9x4 (1 image, 000007)"));
        let voxel_sizes = messages_of(&report, VoxelFileSize);
        assert_eq!(
            voxel_sizes,
            [format!(
                "frame 000001 of sequence 11: .bin file has 1000 bytes, expected {} (the \
                 256x256x32 grid): {}",
                KITTI_NUM_VOXELS / 8,
                short_bin.display()
            )]
        );
        assert_eq!(report.inconsistencies().len(), 5, "{:?}", kinds(&report));

        let text = report.to_string();
        println!("{text}");
        assert!(text.contains("SemanticKITTI: 5 inconsistencies"), "{text}");
        assert!(text.contains("ignore (255)"), "{text}");
        let json = serde_json::to_value(&report).expect("json");
        assert_eq!(json["format"], "semantic_kitti");
        assert_eq!(json["splits"][1]["samples"], 1);
    }

    #[test]
    fn a_consistent_kitti_sequence_has_no_inconsistencies() {
        let dir = tempfile::tempdir().expect("tempdir");
        let layout = KittiLayout::new(dir.path());
        write_images(&layout, 8, 6, (8, 4));
        write_pose_files(&layout, 8, 6, 6);
        voxel_frame(10)
            .write(layout.voxels_dir(8), 0)
            .expect("voxels");
        voxel_frame(10)
            .write(layout.voxels_dir(8), 5)
            .expect("voxels");
        let report = inspect(dir.path()).expect("inspect");
        assert!(report.inconsistencies().is_empty(), "{report}");
        assert!(
            report
                .to_string()
                .contains("SemanticKITTI: no inconsistencies found")
        );

        // velodyne/: a missing and a truncated scan of the labelled frames are named
        let scan = [[1.0f32, 2.0, 0.5, 0.3]; 3];
        crate::kitti::velodyne::write_velodyne(&layout.velodyne_path(8, 0), &scan).expect("scan");
        let report = inspect(dir.path()).expect("inspect");
        let text = messages_of(&report, InconsistencyKind::MissingFile).join("\n");
        assert!(
            text.contains("frame 000005") && text.contains("no velodyne scan"),
            "{text}"
        );
        let DatasetReport::SemanticKitti(k) = &report else {
            panic!("a KITTI report");
        };
        assert_eq!(k.sequences[0].velodyne_scans, Some(1));
        std::fs::write(layout.velodyne_path(8, 5), [0u8; 7]).expect("truncated");
        let report = inspect(dir.path()).expect("inspect");
        let text = messages_of(&report, InconsistencyKind::UnreadableFile).join("\n");
        assert!(
            text.contains("000005.bin") && text.contains("16-byte"),
            "{text}"
        );
    }
}
