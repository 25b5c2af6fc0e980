//! The integration tests of occ-model, one target (one link) with a module per topic.

mod common;
mod geometry_f32;
mod import_pth;
mod official_layout;
mod parity_decoder_layer;
mod parity_depth_net;
mod parity_efficientnet;
mod parity_forecasting;
mod parity_forecastocc;
mod parity_head;
mod parity_pdcast;
mod parity_resnet3d_fpn3d;
mod parity_second_fpn;
mod parity_voxel_pool;
