//! Loading, validating, indexing and writing a nuScenes v1.0 release
//! (data-formats.md §1.1-1.4).
//!
//! [`NuScenes::load`] reads all 13 tables of `<dataroot>/<version>/`, builds a token index per
//! table and resolves, once, every reference the pipeline follows, so later accessors cannot
//! meet a dangling token. It checks more than the devkit does at load time (which checks only
//! calibrated sensors, keyframe samples and annotations, §1.3): a dataset that loads here has
//! no dangling `prev`/`next`, ego pose, scene or log reference either. It also sanity-checks
//! the geometry the pipeline uses (§1.4): every `calibrated_sensor` and `ego_pose` rotation is a
//! unit `[w, x, y, z]` quaternion, every translation finite and within
//! [`occ_core::geometry::MAX_TRANSLATION_M`], every camera intrinsic matrix a pinhole `K` with
//! positive focal lengths, and annotation boxes finite; a bad value is an
//! [`OccDataError::BadRecord`] naming the table, token and field.
//! [`NuScenesTables`] is the plain 13-table container that the synthetic generator fills and
//! writes with [`NuScenesTables::write`].

use std::path::{Path, PathBuf};

use occ_core::geometry::{
    check_finite, check_intrinsics, check_translation, check_unit_quaternion,
};
use occ_core::{PinholeCamera, Pose};
use rayon::prelude::*;
use serde::Serialize;
use serde::de::DeserializeOwned;

use super::splits::Version;
use super::tables::*;
use crate::atomic::write_atomic_with;
use crate::{OccDataError, Result};

/// The path of one table: `<dataroot>/<version>/<table>.json`.
pub fn table_path(dataroot: &Path, version: Version, table: &str) -> PathBuf {
    dataroot
        .join(version.as_str())
        .join(format!("{table}.json"))
}

/// All 13 tables of a release, records in file order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NuScenesTables {
    /// `category.json`.
    pub category: Vec<Category>,
    /// `attribute.json`.
    pub attribute: Vec<Attribute>,
    /// `visibility.json`.
    pub visibility: Vec<Visibility>,
    /// `instance.json`.
    pub instance: Vec<Instance>,
    /// `sensor.json`.
    pub sensor: Vec<Sensor>,
    /// `calibrated_sensor.json`.
    pub calibrated_sensor: Vec<CalibratedSensor>,
    /// `ego_pose.json`.
    pub ego_pose: Vec<EgoPose>,
    /// `log.json`.
    pub log: Vec<Log>,
    /// `scene.json`.
    pub scene: Vec<Scene>,
    /// `sample.json`.
    pub sample: Vec<Sample>,
    /// `sample_data.json`.
    pub sample_data: Vec<SampleData>,
    /// `sample_annotation.json`.
    pub sample_annotation: Vec<SampleAnnotation>,
    /// `map.json`.
    pub map: Vec<Map>,
}

fn read_table<T: Record + DeserializeOwned + Send>(dir: &Path) -> Result<Vec<T>> {
    let path = dir.join(format!("{}.json", T::TABLE));
    let bytes = std::fs::read(&path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            OccDataError::MissingTable {
                table: T::TABLE.to_owned(),
                path: path.clone(),
            }
        } else {
            OccDataError::io(&path, e)
        }
    })?;
    serde_json::from_slice(&bytes).map_err(|source| OccDataError::Json { path, source })
}

fn write_table<T: Record + Serialize>(dir: &Path, records: &[T]) -> Result<()> {
    let path = dir.join(format!("{}.json", T::TABLE));
    write_atomic_with(&path, |w| {
        // `indent=0` layout of the real files: one key per line, no indentation.
        let mut ser = serde_json::Serializer::with_formatter(
            &mut *w,
            serde_json::ser::PrettyFormatter::with_indent(b""),
        );
        records.serialize(&mut ser).map_err(std::io::Error::other)?;
        std::io::Write::write_all(w, b"\n")
    })
}

impl NuScenesTables {
    /// Reads the 13 tables of `<dataroot>/<version>/` without validating references.
    ///
    /// # Errors
    /// [`OccDataError::Invalid`] for an unsupported version or a missing version folder,
    /// [`OccDataError::MissingTable`] for the first missing table (devkit load order),
    /// [`OccDataError::Json`] naming the file that does not parse.
    pub fn read(dataroot: impl AsRef<Path>, version: &str) -> Result<Self> {
        let version = Version::parse(version)?;
        let dir = dataroot.as_ref().join(version.as_str());
        if !dir.is_dir() {
            return Err(OccDataError::invalid(
                &dir,
                "nuScenes version folder not found",
            ));
        }
        for table in TABLE_NAMES {
            let path = dir.join(format!("{table}.json"));
            if !path.is_file() {
                return Err(OccDataError::MissingTable {
                    table: table.to_owned(),
                    path,
                });
            }
        }
        // The three big tables parse in parallel with the rest.
        let ((sample_data, ego_pose), (sample_annotation, small)) = rayon::join(
            || rayon::join(|| read_table(&dir), || read_table(&dir)),
            || rayon::join(|| read_table(&dir), || Self::read_small(&dir)),
        );
        let mut tables = small?;
        tables.sample_data = sample_data?;
        tables.ego_pose = ego_pose?;
        tables.sample_annotation = sample_annotation?;
        Ok(tables)
    }

    fn read_small(dir: &Path) -> Result<Self> {
        Ok(Self {
            category: read_table(dir)?,
            attribute: read_table(dir)?,
            visibility: read_table(dir)?,
            instance: read_table(dir)?,
            sensor: read_table(dir)?,
            calibrated_sensor: read_table(dir)?,
            ego_pose: Vec::new(),
            log: read_table(dir)?,
            scene: read_table(dir)?,
            sample: read_table(dir)?,
            sample_data: Vec::new(),
            sample_annotation: Vec::new(),
            map: read_table(dir)?,
        })
    }

    /// Writes every table to `<dataroot>/<version>/<table>.json`, each atomically, in the
    /// real files' layout (`indent=0` JSON, real key order). Writes no lidarseg/panoptic table.
    ///
    /// # Errors
    /// [`OccDataError::Invalid`] for an unsupported version, [`OccDataError::Io`] naming the
    /// file that could not be written.
    pub fn write(&self, dataroot: impl AsRef<Path>, version: &str) -> Result<()> {
        let version = Version::parse(version)?;
        let dir = dataroot.as_ref().join(version.as_str());
        write_table(&dir, &self.category)?;
        write_table(&dir, &self.attribute)?;
        write_table(&dir, &self.visibility)?;
        write_table(&dir, &self.instance)?;
        write_table(&dir, &self.sensor)?;
        write_table(&dir, &self.calibrated_sensor)?;
        write_table(&dir, &self.ego_pose)?;
        write_table(&dir, &self.log)?;
        write_table(&dir, &self.scene)?;
        write_table(&dir, &self.sample)?;
        write_table(&dir, &self.sample_data)?;
        write_table(&dir, &self.sample_annotation)?;
        write_table(&dir, &self.map)
    }
}

/// A token -> record-index map kept as a sorted permutation (8 bytes per record instead of a
/// copy of every token).
#[derive(Debug, Clone, Default)]
struct TokenIndex(Vec<usize>);

impl TokenIndex {
    fn build<T: Record + Sync>(records: &[T], path: &Path) -> Result<Self> {
        let mut order: Vec<usize> = (0..records.len()).collect();
        order.par_sort_unstable_by(|&a, &b| records[a].token().cmp(records[b].token()));
        for pair in order.windows(2) {
            let token = records[pair[0]].token();
            if token == records[pair[1]].token() {
                return Err(OccDataError::invalid(
                    path,
                    format!("duplicate token {token:?} in table `{}`", T::TABLE),
                ));
            }
        }
        Ok(Self(order))
    }

    fn find<T: Record>(&self, records: &[T], token: &str) -> Option<usize> {
        let pos = self
            .0
            .binary_search_by(|&i| records[i].token().cmp(token))
            .ok()?;
        Some(self.0[pos])
    }
}

/// One token index per table that anything refers to.
#[derive(Debug, Clone, Default)]
struct Indices {
    category: TokenIndex,
    attribute: TokenIndex,
    visibility: TokenIndex,
    instance: TokenIndex,
    sensor: TokenIndex,
    calibrated_sensor: TokenIndex,
    ego_pose: TokenIndex,
    log: TokenIndex,
    scene: TokenIndex,
    sample: TokenIndex,
    sample_data: TokenIndex,
    sample_annotation: TokenIndex,
}

/// A loaded, validated nuScenes release.
#[derive(Debug, Clone)]
pub struct NuScenes {
    dataroot: PathBuf,
    version: Version,
    tables: NuScenesTables,
    idx: Indices,
    /// Per sample_data: index of its calibrated_sensor, ego_pose, sample, and sensor.
    sd_calibrated_sensor: Vec<usize>,
    sd_ego_pose: Vec<usize>,
    sd_sensor: Vec<usize>,
    /// Per sample: (sensor index, sample_data index) of its keyframe files, sorted by channel.
    sample_keyframes: Vec<Vec<(usize, usize)>>,
    /// Per sample: index of its scene.
    sample_scene: Vec<usize>,
    /// Per scene: its sample indices sorted by timestamp (stable).
    scene_samples: Vec<Vec<usize>>,
}

/// Resolves references of one table into another, producing `DanglingToken` errors.
struct Resolver<'a> {
    dir: &'a Path,
}

impl Resolver<'_> {
    fn path(&self, table: &str) -> PathBuf {
        self.dir.join(format!("{table}.json"))
    }

    /// Index of `token` in `targets`; a dangling token names `table.field`.
    fn resolve<T: Record>(
        &self,
        table: &str,
        field: &str,
        token: &str,
        targets: &[T],
        index: &TokenIndex,
    ) -> Result<usize> {
        index
            .find(targets, token)
            .ok_or_else(|| OccDataError::DanglingToken {
                table: table.to_owned(),
                field: field.to_owned(),
                token: token.to_owned(),
                target: T::TABLE.to_owned(),
                path: self.path(table),
            })
    }

    /// Like [`Self::resolve`] but `""` (a chain end) is accepted.
    fn resolve_opt<T: Record>(
        &self,
        table: &str,
        field: &str,
        token: &str,
        targets: &[T],
        index: &TokenIndex,
    ) -> Result<()> {
        if !token.is_empty() {
            self.resolve(table, field, token, targets, index)?;
        }
        Ok(())
    }
}

/// A [`OccDataError::BadRecord`] for `field` of `record`, showing the value.
fn bad_record<T: Record>(
    dir: &Path,
    record: &T,
    field: &'static str,
    value: &dyn std::fmt::Debug,
    reason: impl std::fmt::Display,
) -> OccDataError {
    OccDataError::BadRecord {
        table: T::TABLE,
        token: record.token().to_owned(),
        field,
        reason: format!("{value:?} {reason}"),
        path: dir.join(format!("{}.json", T::TABLE)),
    }
}

/// Checks the rotation and translation of a pose-like record.
fn check_pose_fields<T: Record>(
    dir: &Path,
    record: &T,
    rotation: [f64; 4],
    translation: [f64; 3],
) -> Result<()> {
    check_unit_quaternion(rotation)
        .map_err(|e| bad_record(dir, record, "rotation", &rotation, e))?;
    check_translation(translation)
        .map_err(|e| bad_record(dir, record, "translation", &translation, e))
}

/// Geometry checks of one calibrated sensor (camera intrinsics only for cameras).
fn check_calibrated_sensor(dir: &Path, cs: &CalibratedSensor, camera: bool) -> Result<()> {
    check_pose_fields(dir, cs, cs.rotation, cs.translation)?;
    if camera && let [r0, r1, r2] = cs.camera_intrinsic.as_slice() {
        let k = [*r0, *r1, *r2];
        check_intrinsics(&k).map_err(|e| bad_record(dir, cs, "camera_intrinsic", &k, e))?;
    }
    Ok(())
}

/// Geometry checks of one annotation box: finite centre, unit rotation, finite non-negative
/// size.
fn check_annotation(dir: &Path, ann: &SampleAnnotation) -> Result<()> {
    check_pose_fields(dir, ann, ann.rotation, ann.translation)?;
    let bad = |reason: &dyn std::fmt::Display| bad_record(dir, ann, "size", &ann.size, reason);
    check_finite(&ann.size).map_err(|e| bad(&e))?;
    if ann.size.iter().any(|&v| v < 0.0) {
        return Err(bad(&"has a negative extent"));
    }
    Ok(())
}

impl NuScenes {
    /// Loads `<dataroot>/<version>/` (version: `v1.0-trainval`, `v1.0-mini` or `v1.0-test`),
    /// then validates it with [`NuScenes::from_tables`].
    ///
    /// # Errors
    /// As [`NuScenesTables::read`] and [`NuScenes::from_tables`].
    pub fn load(dataroot: impl AsRef<Path>, version: &str) -> Result<Self> {
        let tables = NuScenesTables::read(dataroot.as_ref(), version)?;
        Self::from_tables(dataroot, version, tables)
    }

    /// Indexes and validates tables that belong to `<dataroot>/<version>/` (paths in errors and
    /// from [`NuScenes::file_path`] refer to that folder).
    ///
    /// # Errors
    /// [`OccDataError::DanglingToken`] naming the table, field, token, target table and file
    /// for any unresolved reference; [`OccDataError::BadRecord`] for a rotation, translation,
    /// intrinsic matrix or box size that fails the module-level sanity checks;
    /// [`OccDataError::Invalid`] for duplicate tokens, a log that
    /// no map covers, a camera without a 3x3 intrinsic matrix, or two keyframe files of one
    /// channel in one sample.
    pub fn from_tables(
        dataroot: impl AsRef<Path>,
        version: &str,
        tables: NuScenesTables,
    ) -> Result<Self> {
        let version = Version::parse(version)?;
        let dataroot = dataroot.as_ref().to_path_buf();
        let dir = dataroot.join(version.as_str());
        let r = Resolver { dir: &dir };
        let t = &tables;
        let idx = Indices {
            category: TokenIndex::build(&t.category, &r.path(Category::TABLE))?,
            attribute: TokenIndex::build(&t.attribute, &r.path(Attribute::TABLE))?,
            visibility: TokenIndex::build(&t.visibility, &r.path(Visibility::TABLE))?,
            instance: TokenIndex::build(&t.instance, &r.path(Instance::TABLE))?,
            sensor: TokenIndex::build(&t.sensor, &r.path(Sensor::TABLE))?,
            calibrated_sensor: TokenIndex::build(
                &t.calibrated_sensor,
                &r.path(CalibratedSensor::TABLE),
            )?,
            ego_pose: TokenIndex::build(&t.ego_pose, &r.path(EgoPose::TABLE))?,
            log: TokenIndex::build(&t.log, &r.path(Log::TABLE))?,
            scene: TokenIndex::build(&t.scene, &r.path(Scene::TABLE))?,
            sample: TokenIndex::build(&t.sample, &r.path(Sample::TABLE))?,
            sample_data: TokenIndex::build(&t.sample_data, &r.path(SampleData::TABLE))?,
            sample_annotation: TokenIndex::build(
                &t.sample_annotation,
                &r.path(SampleAnnotation::TABLE),
            )?,
        };

        // calibrated_sensor -> sensor; cameras need a 3x3 K.
        let cs_sensor = t
            .calibrated_sensor
            .iter()
            .map(|cs| {
                let s = r.resolve(
                    CalibratedSensor::TABLE,
                    "sensor_token",
                    &cs.sensor_token,
                    &t.sensor,
                    &idx.sensor,
                )?;
                if t.sensor[s].modality == "camera" && cs.camera_intrinsic.len() != 3 {
                    return Err(OccDataError::invalid(
                        r.path(CalibratedSensor::TABLE),
                        format!(
                            "calibrated_sensor {:?} of camera {} has a camera_intrinsic with {} \
                             rows, expected 3",
                            cs.token,
                            t.sensor[s].channel,
                            cs.camera_intrinsic.len()
                        ),
                    ));
                }
                check_calibrated_sensor(&dir, cs, t.sensor[s].modality == "camera")?;
                Ok(s)
            })
            .collect::<Result<Vec<_>>>()?;

        // ego_pose geometry (a big table: checked in parallel, first bad record reported).
        if let Some(err) = t
            .ego_pose
            .par_iter()
            .find_map_first(|ep| check_pose_fields(&dir, ep, ep.rotation, ep.translation).err())
        {
            return Err(err);
        }

        // log <-> map.
        let mut log_mapped = vec![false; t.log.len()];
        for m in &t.map {
            for token in &m.log_tokens {
                log_mapped[r.resolve(Map::TABLE, "log_tokens", token, &t.log, &idx.log)?] = true;
            }
        }
        if let Some(i) = log_mapped.iter().position(|&mapped| !mapped) {
            return Err(OccDataError::invalid(
                r.path(Map::TABLE),
                format!(
                    "log {:?} is listed in no map record's log_tokens",
                    t.log[i].token
                ),
            ));
        }

        // scene -> log, first/last sample.
        for sc in &t.scene {
            r.resolve(Scene::TABLE, "log_token", &sc.log_token, &t.log, &idx.log)?;
            for (field, token) in [
                ("first_sample_token", &sc.first_sample_token),
                ("last_sample_token", &sc.last_sample_token),
            ] {
                r.resolve(Scene::TABLE, field, token, &t.sample, &idx.sample)?;
            }
        }

        // sample -> scene, prev/next.
        let mut sample_scene = Vec::with_capacity(t.sample.len());
        let mut scene_samples = vec![Vec::new(); t.scene.len()];
        for (i, s) in t.sample.iter().enumerate() {
            let sc = r.resolve(
                Sample::TABLE,
                "scene_token",
                &s.scene_token,
                &t.scene,
                &idx.scene,
            )?;
            r.resolve_opt(Sample::TABLE, "prev", &s.prev, &t.sample, &idx.sample)?;
            r.resolve_opt(Sample::TABLE, "next", &s.next, &t.sample, &idx.sample)?;
            sample_scene.push(sc);
            scene_samples[sc].push(i);
        }
        for samples in &mut scene_samples {
            samples.sort_by_key(|&i| t.sample[i].timestamp);
        }

        // sample_data -> sample, ego_pose, calibrated_sensor, prev/next (the big table).
        let resolved = t
            .sample_data
            .par_iter()
            .map(|sd| {
                let tb = SampleData::TABLE;
                let sample =
                    r.resolve(tb, "sample_token", &sd.sample_token, &t.sample, &idx.sample)?;
                let ego = r.resolve(
                    tb,
                    "ego_pose_token",
                    &sd.ego_pose_token,
                    &t.ego_pose,
                    &idx.ego_pose,
                )?;
                let cs = r.resolve(
                    tb,
                    "calibrated_sensor_token",
                    &sd.calibrated_sensor_token,
                    &t.calibrated_sensor,
                    &idx.calibrated_sensor,
                )?;
                r.resolve_opt(tb, "prev", &sd.prev, &t.sample_data, &idx.sample_data)?;
                r.resolve_opt(tb, "next", &sd.next, &t.sample_data, &idx.sample_data)?;
                Ok((sample, ego, cs))
            })
            .collect::<Result<Vec<_>>>()?;
        let mut sd_calibrated_sensor = Vec::with_capacity(resolved.len());
        let mut sd_ego_pose = Vec::with_capacity(resolved.len());
        let mut sd_sensor = Vec::with_capacity(resolved.len());
        let mut sample_keyframes = vec![Vec::new(); t.sample.len()];
        for (i, &(sample, ego, cs)) in resolved.iter().enumerate() {
            sd_calibrated_sensor.push(cs);
            sd_ego_pose.push(ego);
            sd_sensor.push(cs_sensor[cs]);
            if t.sample_data[i].is_key_frame {
                sample_keyframes[sample].push((cs_sensor[cs], i));
            }
        }
        for (s, keyframes) in sample_keyframes.iter_mut().enumerate() {
            keyframes.sort_by(|a, b| t.sensor[a.0].channel.cmp(&t.sensor[b.0].channel));
            if let Some(pair) = keyframes.windows(2).find(|p| p[0].0 == p[1].0) {
                return Err(OccDataError::invalid(
                    r.path(SampleData::TABLE),
                    format!(
                        "sample {:?} has two keyframe files of channel {} ({:?} and {:?})",
                        t.sample[s].token,
                        t.sensor[pair[0].0].channel,
                        t.sample_data[pair[0].1].token,
                        t.sample_data[pair[1].1].token
                    ),
                ));
            }
        }

        // instance and sample_annotation references.
        for inst in &t.instance {
            let tb = Instance::TABLE;
            r.resolve(
                tb,
                "category_token",
                &inst.category_token,
                &t.category,
                &idx.category,
            )?;
            for (field, token) in [
                ("first_annotation_token", &inst.first_annotation_token),
                ("last_annotation_token", &inst.last_annotation_token),
            ] {
                r.resolve(
                    tb,
                    field,
                    token,
                    &t.sample_annotation,
                    &idx.sample_annotation,
                )?;
            }
        }
        if let Some(err) = t
            .sample_annotation
            .par_iter()
            .find_map_first(|ann| check_annotation(&dir, ann).err())
        {
            return Err(err);
        }
        for ann in &t.sample_annotation {
            let tb = SampleAnnotation::TABLE;
            r.resolve(
                tb,
                "sample_token",
                &ann.sample_token,
                &t.sample,
                &idx.sample,
            )?;
            r.resolve(
                tb,
                "instance_token",
                &ann.instance_token,
                &t.instance,
                &idx.instance,
            )?;
            r.resolve_opt(
                tb,
                "visibility_token",
                &ann.visibility_token,
                &t.visibility,
                &idx.visibility,
            )?;
            for token in &ann.attribute_tokens {
                r.resolve(tb, "attribute_tokens", token, &t.attribute, &idx.attribute)?;
            }
            r.resolve_opt(
                tb,
                "prev",
                &ann.prev,
                &t.sample_annotation,
                &idx.sample_annotation,
            )?;
            r.resolve_opt(
                tb,
                "next",
                &ann.next,
                &t.sample_annotation,
                &idx.sample_annotation,
            )?;
        }

        Ok(Self {
            dataroot,
            version,
            tables,
            idx,
            sd_calibrated_sensor,
            sd_ego_pose,
            sd_sensor,
            sample_keyframes,
            sample_scene,
            scene_samples,
        })
    }

    /// The dataset root (parent of the version folder; `filename`s are relative to it).
    pub fn dataroot(&self) -> &Path {
        &self.dataroot
    }

    /// The release version.
    pub fn version(&self) -> Version {
        self.version
    }

    /// All tables, records in file order.
    pub fn tables(&self) -> &NuScenesTables {
        &self.tables
    }

    /// Gives the tables back.
    pub fn into_tables(self) -> NuScenesTables {
        self.tables
    }

    fn not_found(&self, table: &str, token: &str) -> OccDataError {
        OccDataError::invalid(
            table_path(&self.dataroot, self.version, table),
            format!("no `{table}` record has token {token:?}"),
        )
    }

    fn find<T: Record>(&self, records: &[T], index: &TokenIndex, token: &str) -> Result<usize> {
        index
            .find(records, token)
            .ok_or_else(|| self.not_found(T::TABLE, token))
    }

    /// Scenes in file order.
    pub fn scenes(&self) -> &[Scene] {
        &self.tables.scene
    }

    /// The scene with `token`.
    ///
    /// # Errors
    /// [`OccDataError::Invalid`] when no scene has that token (likewise for every accessor
    /// below that takes a token).
    pub fn scene(&self, token: &str) -> Result<&Scene> {
        let t = &self.tables;
        Ok(&t.scene[self.find(&t.scene, &self.idx.scene, token)?])
    }

    /// The keyframe samples of a scene, sorted by timestamp.
    pub fn scene_samples(&self, scene_token: &str) -> Result<Vec<&Sample>> {
        let sc = self.find(&self.tables.scene, &self.idx.scene, scene_token)?;
        Ok(self.scene_samples[sc]
            .iter()
            .map(|&i| &self.tables.sample[i])
            .collect())
    }

    /// Samples in file order.
    pub fn samples(&self) -> &[Sample] {
        &self.tables.sample
    }

    /// The sample with `token`.
    pub fn sample(&self, token: &str) -> Result<&Sample> {
        let t = &self.tables;
        Ok(&t.sample[self.find(&t.sample, &self.idx.sample, token)?])
    }

    /// The scene a sample belongs to.
    pub fn scene_of_sample(&self, sample_token: &str) -> Result<&Scene> {
        let s = self.find(&self.tables.sample, &self.idx.sample, sample_token)?;
        Ok(&self.tables.scene[self.sample_scene[s]])
    }

    /// The keyframe files of a sample as `(channel, sample_data)`, sorted by channel name.
    pub fn sample_keyframes(&self, sample_token: &str) -> Result<Vec<(&str, &SampleData)>> {
        let t = &self.tables;
        let s = self.find(&t.sample, &self.idx.sample, sample_token)?;
        Ok(self.sample_keyframes[s]
            .iter()
            .map(|&(sensor, sd)| (t.sensor[sensor].channel.as_str(), &t.sample_data[sd]))
            .collect())
    }

    /// The keyframe file of `channel` in a sample.
    ///
    /// # Errors
    /// [`OccDataError::Invalid`] when the sample has no keyframe file of that channel.
    pub fn keyframe(&self, sample_token: &str, channel: &str) -> Result<&SampleData> {
        let t = &self.tables;
        let s = self.find(&t.sample, &self.idx.sample, sample_token)?;
        self.sample_keyframes[s]
            .iter()
            .find(|&&(sensor, _)| t.sensor[sensor].channel == channel)
            .map(|&(_, sd)| &t.sample_data[sd])
            .ok_or_else(|| {
                OccDataError::invalid(
                    table_path(&self.dataroot, self.version, SampleData::TABLE),
                    format!("sample {sample_token:?} has no keyframe file of channel {channel}"),
                )
            })
    }

    /// The sample_data record with `token`.
    pub fn sample_data(&self, token: &str) -> Result<&SampleData> {
        let t = &self.tables;
        Ok(&t.sample_data[self.sd_index(token)?])
    }

    fn sd_index(&self, token: &str) -> Result<usize> {
        self.find(&self.tables.sample_data, &self.idx.sample_data, token)
    }

    /// The sensor (channel, modality) that recorded a sample_data file.
    pub fn sensor_of(&self, sample_data_token: &str) -> Result<&Sensor> {
        Ok(&self.tables.sensor[self.sd_sensor[self.sd_index(sample_data_token)?]])
    }

    /// The calibration of the sensor that recorded a sample_data file.
    pub fn calibrated_sensor_of(&self, sample_data_token: &str) -> Result<&CalibratedSensor> {
        let i = self.sd_index(sample_data_token)?;
        Ok(&self.tables.calibrated_sensor[self.sd_calibrated_sensor[i]])
    }

    /// The ego pose at a sample_data file's timestamp.
    pub fn ego_pose_of(&self, sample_data_token: &str) -> Result<&EgoPose> {
        Ok(&self.tables.ego_pose[self.sd_ego_pose[self.sd_index(sample_data_token)?]])
    }

    /// `ego_from_sensor` of a sample_data file (its calibrated sensor).
    pub fn ego_from_sensor(&self, sample_data_token: &str) -> Result<Pose> {
        let cs = self.calibrated_sensor_of(sample_data_token)?;
        Ok(Pose::from_nuscenes(cs.rotation, cs.translation))
    }

    /// `global_from_ego` at a sample_data file's timestamp (its ego pose).
    pub fn global_from_ego(&self, sample_data_token: &str) -> Result<Pose> {
        let ep = self.ego_pose_of(sample_data_token)?;
        Ok(Pose::from_nuscenes(ep.rotation, ep.translation))
    }

    /// The pinhole camera of a camera sample_data file (K from its calibration, size from the
    /// record's `width`/`height`).
    ///
    /// # Errors
    /// [`OccDataError::Invalid`] when the file is not from a camera.
    pub fn camera(&self, sample_data_token: &str) -> Result<PinholeCamera> {
        let i = self.sd_index(sample_data_token)?;
        let t = &self.tables;
        let sensor = &t.sensor[self.sd_sensor[i]];
        let k = &t.calibrated_sensor[self.sd_calibrated_sensor[i]].camera_intrinsic;
        match (sensor.modality.as_str(), k.as_slice()) {
            ("camera", [r0, r1, r2]) => {
                let sd = &t.sample_data[i];
                Ok(PinholeCamera::from_matrix(
                    &[*r0, *r1, *r2],
                    sd.width,
                    sd.height,
                ))
            }
            _ => Err(OccDataError::invalid(
                table_path(&self.dataroot, self.version, SampleData::TABLE),
                format!(
                    "sample_data {sample_data_token:?} is from {} ({}), not a camera",
                    sensor.channel, sensor.modality
                ),
            )),
        }
    }

    /// The absolute path of a sample_data file (`<dataroot>/<filename>`).
    pub fn file_path(&self, sample_data_token: &str) -> Result<PathBuf> {
        Ok(self
            .dataroot
            .join(&self.sample_data(sample_data_token)?.filename))
    }
}

#[cfg(test)]
mod tests {
    use super::super::testdata::{K_FRONT, SceneSpec, tiny_tables};
    use super::*;

    const MINI: &str = "v1.0-mini";

    fn two_scenes() -> NuScenesTables {
        tiny_tables(&[
            SceneSpec {
                name: "scene-0061",
                num_samples: 4,
            },
            SceneSpec {
                name: "scene-0103",
                num_samples: 3,
            },
        ])
    }

    #[test]
    fn write_then_load_round_trips_and_indexes() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut tables = two_scenes();
        // Samples out of time order in the file: scene_samples must sort them.
        tables.sample.swap(0, 2);
        tables.write(dir.path(), MINI).expect("write");
        assert!(!dir.path().join(MINI).join("lidarseg.json").exists());
        let text =
            std::fs::read_to_string(dir.path().join(MINI).join("sample.json")).expect("read");
        assert!(
            text.starts_with("[\n{\n\"token\": "),
            "indent=0 layout: {text:.40}"
        );

        let nusc = NuScenes::load(dir.path(), MINI).expect("load");
        assert_eq!(nusc.tables(), &tables);
        assert_eq!(nusc.version(), Version::Mini);
        let names: Vec<_> = nusc.scenes().iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["scene-0061", "scene-0103"]);
        let samples: Vec<_> = nusc
            .scene_samples("scene0")
            .expect("scene")
            .iter()
            .map(|s| s.token.clone())
            .collect();
        assert_eq!(samples, ["s0_0", "s0_1", "s0_2", "s0_3"]);
        assert_eq!(
            nusc.scene_of_sample("s1_2").expect("scene").name,
            "scene-0103"
        );

        let keyframes = nusc.sample_keyframes("s0_1").expect("keyframes");
        assert_eq!(keyframes.len(), 7);
        assert!(
            keyframes.windows(2).all(|p| p[0].0 < p[1].0),
            "sorted by channel"
        );
        let front = nusc.keyframe("s0_1", "CAM_FRONT").expect("front");
        assert_eq!(front.token, "sd_CAM_FRONT_0_1");
        assert!(nusc.keyframe("s0_1", "RADAR_FRONT").is_err());

        let cs = nusc.calibrated_sensor_of(&front.token).expect("cs");
        assert_eq!(cs.token, "cs_CAM_FRONT");
        let ego_from_cam = nusc.ego_from_sensor(&front.token).expect("pose");
        assert_eq!(
            ego_from_cam,
            Pose::from_nuscenes(cs.rotation, cs.translation)
        );
        let global_from_ego = nusc.global_from_ego(&front.token).expect("pose");
        assert!((global_from_ego.translation.x - 102.0).abs() < 1e-12);
        let cam = nusc.camera(&front.token).expect("camera");
        assert_eq!(cam.matrix(), K_FRONT);
        assert_eq!((cam.width, cam.height), (1600, 900));
        let lidar = nusc.keyframe("s0_1", "LIDAR_TOP").expect("lidar");
        assert!(nusc.camera(&lidar.token).is_err(), "lidar is not a camera");
        assert_eq!(
            nusc.sensor_of(&lidar.token).expect("sensor").modality,
            "lidar"
        );
        let path = nusc.file_path(&lidar.token).expect("path");
        assert_eq!(path, dir.path().join(&lidar.filename));
        assert!(nusc.sample("nope").is_err());
    }

    #[test]
    fn a_missing_table_is_named() {
        let dir = tempfile::tempdir().expect("tempdir");
        two_scenes().write(dir.path(), MINI).expect("write");
        let path = dir.path().join(MINI).join("ego_pose.json");
        std::fs::remove_file(&path).expect("rm");
        match NuScenes::load(dir.path(), MINI) {
            Err(OccDataError::MissingTable { table, path: p }) => {
                assert_eq!(table, "ego_pose");
                assert_eq!(p, path);
            }
            other => panic!("expected MissingTable, got {other:?}"),
        }
        let err = NuScenes::load(dir.path(), "v1.0-trainval").expect_err("no folder");
        assert!(
            err.to_string().contains("version folder not found"),
            "{err}"
        );
        let err = NuScenes::load(dir.path(), "v2.0").expect_err("bad version");
        assert!(
            err.to_string().contains("unsupported nuScenes version"),
            "{err}"
        );
    }

    #[test]
    fn malformed_json_names_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        two_scenes().write(dir.path(), MINI).expect("write");
        let path = dir.path().join(MINI).join("scene.json");
        std::fs::write(&path, "[{\"token\": 3}]").expect("corrupt");
        let err = NuScenes::load(dir.path(), MINI).expect_err("bad json");
        assert!(
            matches!(&err, OccDataError::Json { path: p, .. } if *p == path),
            "{err}"
        );
    }

    /// Adds a category, an instance and one annotation of it in sample `s0_0`.
    fn push_annotation(t: &mut NuScenesTables, visibility_token: &str, size: [f64; 3]) {
        t.category.push(Category {
            token: "cat".into(),
            name: "vehicle.car".into(),
            description: String::new(),
            index: None,
        });
        t.instance.push(Instance {
            token: "inst".into(),
            category_token: "cat".into(),
            nbr_annotations: 1,
            first_annotation_token: "ann".into(),
            last_annotation_token: "ann".into(),
        });
        t.sample_annotation.push(SampleAnnotation {
            token: "ann".into(),
            sample_token: "s0_0".into(),
            instance_token: "inst".into(),
            visibility_token: visibility_token.into(),
            attribute_tokens: vec![],
            translation: [0.0; 3],
            size,
            rotation: [1.0, 0.0, 0.0, 0.0],
            prev: String::new(),
            next: String::new(),
            num_lidar_pts: 0,
            num_radar_pts: 0,
        });
    }

    fn dangling(edit: impl FnOnce(&mut NuScenesTables)) -> OccDataError {
        let mut tables = two_scenes();
        edit(&mut tables);
        NuScenes::from_tables("/data/nuscenes", MINI, tables).expect_err("dangling")
    }

    fn assert_dangling(err: OccDataError, want: [&str; 4]) {
        match &err {
            OccDataError::DanglingToken {
                table,
                field,
                token,
                target,
                path,
            } => {
                assert_eq!([table.as_str(), field, token, target], want);
                assert_eq!(
                    path,
                    &PathBuf::from(format!("/data/nuscenes/{MINI}/{}.json", want[0]))
                );
                let msg = err.to_string();
                assert!(msg.contains(&format!("{}.{}", want[0], want[1])), "{msg}");
            }
            other => panic!("expected DanglingToken, got {other:?}"),
        }
    }

    #[test]
    fn dangling_tokens_name_table_field_token_and_target() {
        let err = dangling(|t| t.sample_data[5].calibrated_sensor_token = "cs_X".into());
        assert_dangling(
            err,
            [
                "sample_data",
                "calibrated_sensor_token",
                "cs_X",
                "calibrated_sensor",
            ],
        );
        let err = dangling(|t| t.sample_data[3].ego_pose_token = "ep_X".into());
        assert_dangling(err, ["sample_data", "ego_pose_token", "ep_X", "ego_pose"]);
        let err = dangling(|t| t.sample_data[0].sample_token = "s_X".into());
        assert_dangling(err, ["sample_data", "sample_token", "s_X", "sample"]);
        let err = dangling(|t| t.calibrated_sensor[2].sensor_token = "sen_X".into());
        assert_dangling(
            err,
            ["calibrated_sensor", "sensor_token", "sen_X", "sensor"],
        );
        let err = dangling(|t| t.sample[1].scene_token = "sc_X".into());
        assert_dangling(err, ["sample", "scene_token", "sc_X", "scene"]);
        let err = dangling(|t| t.scene[1].last_sample_token = "s_Y".into());
        assert_dangling(err, ["scene", "last_sample_token", "s_Y", "sample"]);
        let err = dangling(|t| t.scene[0].log_token = "log_X".into());
        assert_dangling(err, ["scene", "log_token", "log_X", "log"]);
        let err = dangling(|t| t.map[0].log_tokens.push("log_Z".into()));
        assert_dangling(err, ["map", "log_tokens", "log_Z", "log"]);
        let err = dangling(|t| push_annotation(t, "4", [1.0; 3]));
        assert_dangling(
            err,
            ["sample_annotation", "visibility_token", "4", "visibility"],
        );
    }

    #[test]
    fn inconsistent_tables_are_rejected() {
        let mut tables = two_scenes();
        tables.map[0].log_tokens.clear();
        let err = NuScenes::from_tables("/d", MINI, tables).expect_err("unmapped log");
        assert!(err.to_string().contains("listed in no map"), "{err}");

        let mut tables = two_scenes();
        let dup = tables.sample[0].clone();
        tables.sample.push(dup);
        let err = NuScenes::from_tables("/d", MINI, tables).expect_err("duplicate");
        assert!(
            err.to_string().contains("duplicate token \"s0_0\""),
            "{err}"
        );

        let mut tables = two_scenes();
        tables.calibrated_sensor[0].camera_intrinsic.clear();
        let err = NuScenes::from_tables("/d", MINI, tables).expect_err("no K");
        assert!(err.to_string().contains("camera_intrinsic"), "{err}");

        let mut tables = two_scenes();
        let mut sweep_as_key = tables.sample_data[0].clone();
        sweep_as_key.token = "extra".into();
        tables.sample_data.push(sweep_as_key);
        let err = NuScenes::from_tables("/d", MINI, tables).expect_err("two keyframes");
        assert!(err.to_string().contains("two keyframe files"), "{err}");
    }

    fn bad_geometry(edit: impl FnOnce(&mut NuScenesTables)) -> OccDataError {
        let mut tables = two_scenes();
        edit(&mut tables);
        NuScenes::from_tables("/data/nuscenes", MINI, tables).expect_err("bad geometry")
    }

    /// Asserts a `BadRecord` naming `[table, token, field]`, with `reason_part` in the reason
    /// and the table's file last in the message.
    fn assert_bad_record(err: OccDataError, want: [&str; 3], reason_part: &str) {
        let msg = err.to_string();
        match &err {
            OccDataError::BadRecord {
                table,
                token,
                field,
                reason,
                path,
            } => {
                assert_eq!([*table, token.as_str(), *field], want, "{msg}");
                assert!(reason.contains(reason_part), "{msg}");
                let file = format!("/data/nuscenes/{MINI}/{}.json", want[0]);
                assert_eq!(path, &PathBuf::from(&file));
                assert!(msg.ends_with(&file), "{msg}");
                assert!(msg.contains(&format!("{:?}", want[1])), "{msg}");
            }
            other => panic!("expected BadRecord, got {other:?}"),
        }
    }

    // See: a zero quaternion was normalised to NaN and a 1e300 m translation accepted.
    #[test]
    fn absurd_calibration_and_ego_poses_name_table_token_and_field() {
        let cs = |i: usize| format!("cs_{}", super::super::CAMS_FORECASTOCC[i]);
        let err = bad_geometry(|t| t.calibrated_sensor[0].rotation = [0.0; 4]);
        assert_bad_record(
            err,
            ["calibrated_sensor", &cs(0), "rotation"],
            "unit quaternion",
        );
        let err = bad_geometry(|t| t.calibrated_sensor[1].rotation = [0.9, 0.1, 0.1, 0.1]);
        assert_bad_record(err, ["calibrated_sensor", &cs(1), "rotation"], "norm 0.91");
        let err = bad_geometry(|t| t.calibrated_sensor[2].translation[0] = 1e300);
        assert_bad_record(err, ["calibrated_sensor", &cs(2), "translation"], "1e300");
        let err = bad_geometry(|t| t.calibrated_sensor[6].translation[2] = f64::NAN);
        assert_bad_record(
            err,
            ["calibrated_sensor", "cs_LIDAR_TOP", "translation"],
            "not a finite number",
        );
        let err = bad_geometry(|t| t.calibrated_sensor[3].camera_intrinsic = vec![[0.0; 3]; 3]);
        assert_bad_record(
            err,
            ["calibrated_sensor", &cs(3), "camera_intrinsic"],
            "not a pinhole intrinsic matrix",
        );
        let err = bad_geometry(|t| t.calibrated_sensor[4].camera_intrinsic[1][1] = 0.0);
        assert_bad_record(
            err,
            ["calibrated_sensor", &cs(4), "camera_intrinsic"],
            "focal",
        );
        let err = bad_geometry(|t| t.calibrated_sensor[5].camera_intrinsic[0][2] = f64::INFINITY);
        assert_bad_record(
            err,
            ["calibrated_sensor", &cs(5), "camera_intrinsic"],
            "inf",
        );

        let err = bad_geometry(|t| t.ego_pose[9].rotation = [0.0; 4]);
        assert_bad_record(
            err,
            ["ego_pose", "sd_CAM_FRONT_RIGHT_0_1", "rotation"],
            "norm 0",
        );
        let err = bad_geometry(|t| t.ego_pose[12].translation = [1e300, 0.0, 0.0]);
        assert_bad_record(
            err,
            ["ego_pose", "sd_CAM_BACK_RIGHT_0_1", "translation"],
            "m from the origin",
        );
        let err = bad_geometry(|t| t.ego_pose[0].translation[1] = f64::NEG_INFINITY);
        assert_bad_record(
            err,
            ["ego_pose", "sd_CAM_FRONT_LEFT_0_0", "translation"],
            "inf",
        );
        // Real-data drift (~1e-9) is accepted; a lidar needs no intrinsics.
        let mut tables = two_scenes();
        tables.ego_pose[3].rotation[0] += 1e-7;
        assert!(NuScenes::from_tables("/d", MINI, tables).is_ok());
    }

    #[test]
    fn a_non_finite_annotation_box_is_a_bad_record() {
        let err = bad_geometry(|t| push_annotation(t, "", [1.0, f64::NAN, 1.0]));
        assert_bad_record(err, ["sample_annotation", "ann", "size"], "NaN");
    }
}
