//! The integration tests of occ-train, one target (one link) with a module per topic.
//! `demo_repro` is a target of its own: it compares two trainings bit for bit, and burn's
//! random-number generator is process-wide (`Device::seed`), so a training running beside it
//! in the same process would draw from it between its seeding and its use.

#[cfg(feature = "gpu")]
mod backend_parity;
mod common;
mod geometry;
mod kitti;
mod loss_parity;
mod optim_parity;
mod precision;
mod predict;
mod run_folder;
mod training;
mod training_parity;
mod weights;
