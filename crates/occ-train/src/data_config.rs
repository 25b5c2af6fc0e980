//! The dataset settings of a run ([`DataConfig`]: version folder, Occ3D root, cameras,
//! augmentation, depth targets) and the nuScenes version lookup [`resolve_version`]. The data
//! sources ([`crate::data`]) and the training config ([`crate::trainer::config`]) both use them,
//! so they live apart from either.

use std::path::Path;

use crate::{OccTrainError, Result};

/// The nuScenes version folder of `data_root` for `version` (`auto` = the first of
/// [`Version::ALL`](occ_data::nuscenes::Version::ALL) present).
///
/// # Errors
/// [`OccTrainError::Config`] when `auto` finds no version folder.
pub fn resolve_version(data_root: &Path, version: &str) -> Result<String> {
    if version != "auto" {
        return Ok(version.to_string());
    }
    use occ_data::nuscenes::Version;
    Version::find(data_root)
        .map(|v| v.as_str().to_string())
        .ok_or_else(|| {
            OccTrainError::Config(format!(
                "no nuScenes version folder ({}) under {}",
                Version::all_names(),
                data_root.display()
            ))
        })
}

/// Dataset settings of [`train`](crate::trainer::train).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DataConfig {
    /// nuScenes version folder (`v1.0-trainval`, `v1.0-mini`, ...), or `auto` (default): the
    /// first of [`occ_data::nuscenes::Version::ALL`] present under the data root.
    pub version: String,
    /// Occ3D root relative to the data root (holding `gts/`).
    pub occ_dir: String,
    /// Official camera indices fed to the model; `None` = the first `num_cams`.
    pub cams: Option<Vec<usize>>,
    /// Random image augmentation.
    pub augment: bool,
    /// LiDAR depth supervision.
    pub depth: bool,
}

impl Default for DataConfig {
    fn default() -> Self {
        Self {
            version: "auto".into(),
            occ_dir: ".".into(),
            cams: None,
            augment: true,
            depth: true,
        }
    }
}

impl DataConfig {
    /// The official camera indices fed to a model of `num_cams` cameras: [`Self::cams`], or
    /// the first `num_cams` when it is `None`.
    pub fn cams_or_first(&self, num_cams: usize) -> Vec<usize> {
        self.cams.clone().unwrap_or_else(|| (0..num_cams).collect())
    }
}
