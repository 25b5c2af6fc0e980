//! Where results are judged and shown: occupancy metrics in the conventions the field uses
//! (ForecastOcc, Occ3D, SemanticKITTI SSC; data-formats.md §2.5, §2.6, §3.4), the forecast
//! prediction layout and dataset-level evaluation (`metrics.json`, Table-I-shaped Markdown),
//! model-free reference baselines, pictures of voxel grids that a person can check by eye, and
//! a self-contained 3D viewer of them (one HTML file).

pub mod baselines;
pub mod bootstrap;
pub mod card;
pub mod evaluate;
pub mod figures;
pub mod metrics;
pub mod metrics_json;
pub mod predictions;
pub mod provenance;
pub mod report;
pub mod viewer;
pub mod viz;
