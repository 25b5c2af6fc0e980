//! What happens to an output tile of a folded convolution after its product (the direct and
//! the Winograd 3D convolutions of [`super::conv3d`] and [`super::winograd`] share it):
//! `act(x + bias)`, then `+ residual`, then ReLU, the order of a ResNet basic block
//! (official-spec.md §6.1).

use super::volume::ClVolume;

/// What happens to a tile after the product: `act(x + bias)`, then `+ residual`, then ReLU.
#[derive(Debug, Clone, Copy)]
pub struct Epilogue<'a> {
    /// ReLU before the residual (the conv module's own activation).
    pub relu: bool,
    /// Residual added after the activation (same geometry as the output).
    pub residual: Option<&'a ClVolume>,
    /// ReLU after the residual (the block's final activation).
    pub relu_after_residual: bool,
}

impl Epilogue<'_> {
    /// The module's own activation only.
    pub fn act(relu: bool) -> Self {
        Self {
            relu,
            residual: None,
            relu_after_residual: false,
        }
    }
}
